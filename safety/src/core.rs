//! The supply stage's safety logic as one pure state machine: the guards on each command,
//! the two watchdogs, the latch, and reset. It reads no clock and does no I/O: the caller
//! passes CLOCK_MONOTONIC times in and acts on what comes back (a [`Trip`] means "write 0 A
//! on every output now, and log it"). supply-proc and the benchmark's supply stage drive the
//! same type, and the tests below drive it through every path.
//!
//! The rules (docs/safety.md explains them with the measurements behind them):
//! - **Guards.** A command whose controller estimate `t_hat` is above
//!   `safety.t_hat_max_c`, or whose measured displacement is outside
//!   `[safety.y_min_m, safety.y_max_m]`, trips [`Fault::OverTemp`] or [`Fault::Stroke`].
//!   NaN is out of bounds.
//! - **Time watchdog.** No complete command for `watchdog_ns` *and* `watchdog_wait_ns` of the
//!   loop's own timed-out waits trips [`Fault::Watchdog`]. A wait credits at most what it
//!   asked for plus one fine step: time the loop itself stood still (a stall of the machine)
//!   is not the controller's silence.
//! - **Frame watchdog** (realtime). `watchdog_frames` DAQ frames newer than the last
//!   complete tick, with the command a period overdue, trip [`Fault::Watchdog`]: the frames
//!   arrive, so the machine runs but the controller does not answer.
//! - **Latch.** Any fault holds every output at 0 A until a reset clears it.
//! - **Independent thermal guard** ([`crate::thermal`]). Before each write, the currents
//!   about to flow advance supply-proc's own model of every wire over the coming period; a
//!   channel past `safety.t_wire_max_c` trips [`Fault::WireHot`] and the write is 0 A. It
//!   needs nothing from the controller.
//! - **Reset.** Clears only the faults whose cause is gone: commands arriving again, every
//!   channel's estimate below `t_hat_max_c - reset_margin_c`, every displacement back inside
//!   the stroke, every modelled wire below `t_wire_max_c - reset_margin_c`.
//!   [`Fault::PeerLost`] is never cleared by a reset.
//!
//! Both watchdogs arm only after `warmup_ticks` applied ticks (iceoryx2 connects lazily, and
//! the first ticks are slow).

use crate::thermal::{ThermalGuard, ThermalParams};
use crate::SafetyConfig;
use sma_wire::{Fault, FaultSet, MAX_CHANNELS};
use std::ops::Range;

/// The timing the watchdogs work with, derived once from the run's rate and settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Realtime clock (false: lockstep, where only the time watchdog runs, on a long timeout).
    pub realtime: bool,
    /// One tick (ns).
    pub period_ns: u64,
    /// Time without a complete command before the time watchdog may trip (ns).
    pub watchdog_ns: u64,
    /// Credited time of the loop's own timed-out waits the time watchdog also needs (ns).
    pub watchdog_wait_ns: u64,
    /// The wait while nothing is overdue (ns).
    pub idle_wait_ns: u64,
    /// The wait while a command is overdue (ns): how soon a frame is seen.
    pub fine_ns: u64,
    /// Frames past the last complete tick that trip the frame watchdog (0: off).
    pub watchdog_frames: u64,
    /// Ticks in the run (the last one is not a silence to trip on).
    pub n_ticks: u64,
    /// Applied ticks before the watchdogs arm.
    pub warmup_ticks: u64,
}

impl Timing {
    /// From the run's settings: `rate_hz`, `duration_s`, `[pipeline]`'s `watchdog_ticks`,
    /// `watchdog_frames` and `lockstep_timeout_s`.
    pub fn new(
        realtime: bool,
        rate_hz: f64,
        duration_s: f64,
        watchdog_ticks: u32,
        watchdog_frames: u32,
        lockstep_timeout_s: f64,
        warmup_ticks: u64,
    ) -> Timing {
        let period_ns = ((1e9 / rate_hz).round() as u64).max(1);
        let idle_wait_ns = period_ns.clamp(100_000, 10_000_000);
        Timing {
            realtime,
            period_ns,
            watchdog_ns: if realtime { watchdog_ticks as u64 * period_ns } else { (lockstep_timeout_s * 1e9) as u64 },
            watchdog_wait_ns: if realtime { watchdog_ticks.max(1) as u64 * period_ns } else { 1 },
            idle_wait_ns,
            // never below 100 us: each of these wake-ups re-arms the CPU's earliest timer,
            // and at 10 kHz eighths of a period took a third of a core (docs/safety.md)
            fine_ns: (period_ns / 8).max(100_000).min(idle_wait_ns),
            watchdog_frames: if realtime { watchdog_frames as u64 } else { 0 },
            n_ticks: (duration_s * rate_hz).round() as u64,
            warmup_ticks,
        }
    }

    /// The latest the time watchdog latches after the last complete command, when the loop
    /// itself never stands still: `watchdog_ns` and the first overdue wait (two periods and
    /// a fine step after the sample), then fine steps until `watchdog_wait_ns` is credited.
    pub fn time_watchdog_bound_ns(&self) -> u64 {
        self.watchdog_ns.max(2 * self.period_ns + self.fine_ns + self.watchdog_wait_ns) + 2 * self.fine_ns
    }
}

/// Why the outputs just went to 0 A: the fault latched and what tripped it, for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trip {
    /// A command's temperature estimate above the limit (or NaN).
    OverTemp {
        /// Channel.
        channel: usize,
        /// The estimate (C).
        t_hat_c: f64,
        /// The tick.
        seq: u64,
    },
    /// A measured displacement outside the stroke (or NaN).
    Stroke {
        /// Channel.
        channel: usize,
        /// The displacement (m).
        y_m: f64,
        /// The tick.
        seq: u64,
    },
    /// DAQ frames arriving without their commands.
    WatchdogFrames {
        /// The newest frame seen.
        daq_seq: u64,
        /// The last tick applied.
        last_applied: u64,
        /// Since that tick's output (ns).
        since_apply_ns: u64,
    },
    /// supply-proc's model of a wire past `safety.t_wire_max_c`.
    WireHot {
        /// Channel.
        channel: usize,
        /// The modelled temperature (C).
        model_c: f64,
        /// The tick whose currents would have carried it there.
        seq: u64,
    },
    /// No complete command in time.
    WatchdogTime {
        /// The tick last seen, if any.
        last_seq: Option<u64>,
        /// Since the last output (ns).
        since_apply_ns: u64,
        /// Of it, the loop's own stalls, not counted as silence (ns).
        stalled_ns: u64,
    },
}

impl Trip {
    /// The fault it latched.
    pub fn fault(&self) -> Fault {
        match self {
            Trip::OverTemp { .. } => Fault::OverTemp,
            Trip::Stroke { .. } => Fault::Stroke,
            Trip::WireHot { .. } => Fault::WireHot,
            Trip::WatchdogFrames { .. } | Trip::WatchdogTime { .. } => Fault::Watchdog,
        }
    }
}

/// The answer to a reset request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResetAnswer {
    /// Faults cleared.
    pub cleared: FaultSet,
    /// Faults kept because their cause is still present.
    pub refused: FaultSet,
    /// Faults latched after the request.
    pub latched: FaultSet,
}

/// What tripped and what was reset, over the run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct TripCounts {
    /// Watchdog trips (both kinds).
    pub watchdog: u64,
    /// Of them, by the frame watchdog.
    pub watchdog_frames: u64,
    /// Over-temperature guard trips.
    pub over_temp: u64,
    /// Stroke guard trips.
    pub stroke: u64,
    /// Independent thermal guard trips.
    pub wire_hot: u64,
    /// Reset requests that cleared something.
    pub resets_cleared: u64,
    /// Reset requests that kept something latched.
    pub resets_refused: u64,
}

/// The safety state of one supply stage.
#[derive(Debug, Clone)]
pub struct SafetyCore {
    limits: SafetyConfig,
    timing: Timing,
    faults: FaultSet,
    started: bool,
    applied: u64,
    last_apply_ns: u64,
    last_applied_seq: Option<u64>,
    last_daq_seq: Option<u64>,
    silent_ns: u64,
    stalled_ns: u64,
    last_t_hat: [f64; MAX_CHANNELS],
    last_y: [f64; MAX_CHANNELS],
    n: usize,
    counts: TripCounts,
    thermal: Option<ThermalGuard>,
    /// When the wire model was last advanced (ns).
    model_ns: u64,
}

impl SafetyCore {
    /// A stage of `n` channels, started at `now_ns` with no fault.
    pub fn new(limits: SafetyConfig, timing: Timing, n: usize, now_ns: u64) -> SafetyCore {
        SafetyCore {
            limits,
            timing,
            faults: FaultSet::EMPTY,
            started: false,
            applied: 0,
            last_apply_ns: now_ns,
            last_applied_seq: None,
            last_daq_seq: None,
            silent_ns: 0,
            stalled_ns: 0,
            last_t_hat: [0.0; MAX_CHANNELS],
            last_y: [0.0; MAX_CHANNELS],
            n: n.min(MAX_CHANNELS),
            counts: TripCounts::default(),
            thermal: None,
            model_ns: now_ns,
        }
    }

    /// With the independent thermal guard, its parameters resolved for this backend.
    pub fn with_thermal(mut self, p: ThermalParams) -> SafetyCore {
        self.thermal = Some(ThermalGuard::new(p, self.n));
        self
    }

    /// The wire model, when the guard runs.
    pub fn thermal(&self) -> Option<&ThermalGuard> {
        self.thermal.as_ref()
    }

    /// Before tick `seq`'s write of `written` (0 A instead while a fault is latched), with
    /// `measured` the last measured currents (NaN: no current input) and `dt_s` the time
    /// since the last check: advance the wire model ([`ThermalGuard::check`]), and trip
    /// [`Fault::WireHot`] if any channel could be above `t_wire_max_c` by the next check a
    /// period from now; the caller then writes 0 A instead. `now_ns` stamps the step for a
    /// reset's cooling.
    pub fn wire_model(&mut self, seq: u64, written: &[f64], measured: &[f64], dt_s: f64, now_ns: u64) -> Option<Trip> {
        let written = if self.faults.is_empty() { written } else { &[] };
        let g = self.thermal.as_mut()?;
        self.model_ns = now_ns;
        let period_s = self.timing.period_ns as f64 * 1e-9;
        let (channel, model_c) = g.check(written, measured, dt_s, period_s);
        if g.too_hot(model_c) && self.faults.insert(Fault::WireHot) {
            self.counts.wire_hot += 1;
            return Some(Trip::WireHot { channel, model_c, seq });
        }
        None
    }

    /// The latched faults.
    pub fn faults(&self) -> FaultSet {
        self.faults
    }

    /// Whether outputs may follow the commands (no fault latched).
    #[inline]
    pub fn allows_output(&self) -> bool {
        self.faults.is_empty()
    }

    /// The trips and resets so far.
    pub fn counts(&self) -> TripCounts {
        self.counts
    }

    /// The timing in force.
    pub fn timing(&self) -> &Timing {
        &self.timing
    }

    /// The limits in force.
    pub fn limits(&self) -> &SafetyConfig {
        &self.limits
    }

    /// When the loop's next wait for a command should end, starting at `t_wait_ns`, with
    /// `t_sample_ns` the sample time of the tick in progress.
    ///
    /// While watching and nothing is overdue, the next command is late only a period after
    /// the next sample, so waking earlier finds nothing to do and takes the CPU from the
    /// controller; an eighth of a period later still, the deadline comes after the next DAQ
    /// tick, whose timer is already armed, so arming this one reprograms nothing. Once a
    /// wait has timed out, fine steps, so a frame that arrives without its command is seen
    /// soon.
    pub fn next_deadline(&self, t_wait_ns: u64, t_sample_ns: u64) -> u64 {
        let t = &self.timing;
        let watching = t.realtime && !self.faults.contains(Fault::Watchdog);
        if watching && self.silent_ns > 0 {
            t_wait_ns + t.fine_ns
        } else if watching && self.started {
            (t_sample_ns + 2 * t.period_ns + t.fine_ns).max(t_wait_ns + t.fine_ns)
        } else {
            t_wait_ns + t.idle_wait_ns
        }
    }

    /// A wait that began at `t_wait_ns` with deadline `deadline_ns` ended at `now_ns`
    /// without a command: credit it as silence, at most what it asked for plus a fine step.
    pub fn wait_timed_out(&mut self, t_wait_ns: u64, deadline_ns: u64, now_ns: u64) {
        let asked = deadline_ns.saturating_sub(t_wait_ns);
        let waited = now_ns.saturating_sub(t_wait_ns);
        let credited = waited.min(asked + self.timing.fine_ns);
        self.silent_ns = self.silent_ns.saturating_add(credited);
        self.stalled_ns = self.stalled_ns.saturating_add(waited - credited);
    }

    /// The guards on one instance's command for tick `seq`, channels `range`: `t_hat_c`
    /// and `y_m` are indexed by absolute channel. Returns the first trip (the caller writes
    /// 0 A and logs it); at most one trip per fault while it is latched.
    ///
    /// The common case is one sweep without early exit (vector compares); the per-channel
    /// pass runs only when a channel is out of bounds.
    pub fn check_command(&mut self, seq: u64, range: Range<usize>, t_hat_c: &[f64], y_m: &[f64]) -> Option<Trip> {
        self.started = true;
        let (b, e) = (range.start.min(self.n), range.end.min(self.n));
        self.last_t_hat[b..e].copy_from_slice(&t_hat_c[b..e]);
        self.last_y[b..e].copy_from_slice(&y_m[b..e]);
        if self.limits.holds(&t_hat_c[b..e], &y_m[b..e]) {
            return None;
        }
        let mut first = None;
        for ch in b..e {
            let (t, y) = (t_hat_c[ch], y_m[ch]);
            if !self.limits.temperature_ok(t) && self.faults.insert(Fault::OverTemp) {
                self.counts.over_temp += 1;
                first = first.or(Some(Trip::OverTemp { channel: ch, t_hat_c: t, seq }));
            }
            if !self.limits.stroke_ok(y) && self.faults.insert(Fault::Stroke) {
                self.counts.stroke += 1;
                first = first.or(Some(Trip::Stroke { channel: ch, y_m: y, seq }));
            }
        }
        first
    }

    /// Tick `seq`'s outputs were written at `t_apply_ns` (0 A if a fault was latched).
    pub fn applied(&mut self, seq: u64, t_apply_ns: u64) {
        self.applied += 1;
        self.last_apply_ns = t_apply_ns;
        self.last_applied_seq = Some(seq);
        self.silent_ns = 0;
        self.stalled_ns = 0;
    }

    /// A DAQ frame `daq_seq` was seen.
    pub fn frame_seen(&mut self, daq_seq: u64) {
        self.last_daq_seq = Some(daq_seq);
    }

    fn armed(&self) -> bool {
        self.started && self.applied >= self.timing.warmup_ticks
    }

    /// Run both watchdogs at `now_ns`, with `current_seq` the tick last seen in a command.
    /// Returns the trip, if one happened now.
    pub fn check_watchdogs(&mut self, now_ns: u64, current_seq: Option<u64>) -> Option<Trip> {
        let t = self.timing;
        if !self.armed() || self.faults.contains(Fault::Watchdog) {
            return None;
        }
        let since_apply_ns = now_ns.saturating_sub(self.last_apply_ns);
        if let (true, Some(d), Some(a)) = (t.watchdog_frames > 0, self.last_daq_seq, self.last_applied_seq) {
            // and a command overdue by a period: a controller working through a backlog
            // is behind on frames but still answering
            if d >= a + t.watchdog_frames && a + 1 < t.n_ticks && since_apply_ns >= t.period_ns {
                self.faults.insert(Fault::Watchdog);
                self.counts.watchdog += 1;
                self.counts.watchdog_frames += 1;
                return Some(Trip::WatchdogFrames { daq_seq: d, last_applied: a, since_apply_ns });
            }
        }
        let finished = current_seq.is_some_and(|s| s + 1 >= t.n_ticks);
        if since_apply_ns > t.watchdog_ns && self.silent_ns >= t.watchdog_wait_ns && !finished {
            self.faults.insert(Fault::Watchdog);
            self.counts.watchdog += 1;
            return Some(Trip::WatchdogTime { last_seq: current_seq, since_apply_ns, stalled_ns: self.stalled_ns });
        }
        None
    }

    /// A controller's process is gone: latch [`Fault::PeerLost`] (no reset clears it).
    pub fn peer_lost(&mut self) -> bool {
        self.faults.insert(Fault::PeerLost)
    }

    /// A reset request at `now_ns`: clear each latched fault whose cause is gone.
    pub fn reset(&mut self, now_ns: u64) -> ResetAnswer {
        let n = self.n;
        let mut refused = FaultSet::EMPTY;
        if self.faults.contains(Fault::Watchdog) && !(self.started && now_ns < self.last_apply_ns + self.timing.watchdog_ns) {
            refused.insert(Fault::Watchdog);
        }
        let cool = self.limits.t_hat_max_c - self.limits.reset_margin_c;
        if self.faults.contains(Fault::OverTemp) && self.last_t_hat[..n].iter().any(|t| !(*t < cool)) {
            refused.insert(Fault::OverTemp);
        }
        if self.faults.contains(Fault::Stroke) && self.last_y[..n].iter().any(|y| !self.limits.stroke_ok(*y)) {
            refused.insert(Fault::Stroke);
        }
        if let Some(g) = self.thermal.as_mut() {
            // the outputs have been at 0 A since the last model step (no tick: no write)
            if !self.faults.is_empty() {
                g.cool(now_ns.saturating_sub(self.model_ns) as f64 * 1e-9);
                self.model_ns = now_ns;
            }
            if self.faults.contains(Fault::WireHot) && !g.cool_enough() {
                refused.insert(Fault::WireHot);
            }
        }
        if self.faults.contains(Fault::PeerLost) {
            refused.insert(Fault::PeerLost);
        }
        let cleared = self.faults.minus(refused);
        self.faults = self.faults.and(refused);
        // the silence credit stays: a watchdog reset needs commands that arrived recently
        // (which zeroed it), and a guard's reset must not restart the watchdog's window
        if !cleared.is_empty() {
            self.counts.resets_cleared += 1;
        }
        if !refused.is_empty() {
            self.counts.resets_refused += 1;
        }
        ResetAnswer { cleared, refused, latched: self.faults }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn limits() -> SafetyConfig {
        SafetyConfig::default()
    }

    /// 1 kHz realtime, 5-tick time watchdog, 2-frame frame watchdog, 10 warm-up ticks.
    fn rt() -> Timing {
        Timing::new(true, 1000.0, 100.0, 5, 2, 2.0, 10)
    }

    fn ok_cmd(c: &mut SafetyCore, seq: u64) -> Option<Trip> {
        let t = [30.0; MAX_CHANNELS];
        let y = [0.01; MAX_CHANNELS];
        c.check_command(seq, 0..4, &t, &y)
    }

    /// A core past its warm-up: ticks 0..20 applied a period apart, the last at 20 ms.
    fn running() -> SafetyCore {
        let mut c = SafetyCore::new(limits(), rt(), 4, 0);
        for k in 0..20 {
            assert_eq!(ok_cmd(&mut c, k), None);
            c.frame_seen(k);
            c.applied(k, (k + 1) * MS);
        }
        c
    }

    #[test]
    fn timing_follows_the_rate_and_the_clock_mode() {
        let t = rt();
        assert_eq!((t.period_ns, t.watchdog_ns, t.watchdog_wait_ns, t.fine_ns, t.n_ticks), (MS, 5 * MS, 5 * MS, 125_000, 100_000));
        let l = Timing::new(false, 1000.0, 1.0, 5, 2, 2.0, 10);
        assert_eq!((l.watchdog_ns, l.watchdog_wait_ns, l.watchdog_frames), (2_000_000_000, 1, 0));
        // at 10 kHz the fine step stays at 100 us, not an eighth of the period
        assert_eq!(Timing::new(true, 10_000.0, 1.0, 5, 2, 2.0, 10).fine_ns, 100_000);
    }

    #[test]
    fn a_hot_estimate_trips_over_temperature_once_and_blocks_the_outputs() {
        let mut c = running();
        let mut t = [30.0; MAX_CHANNELS];
        t[2] = 130.0;
        let y = [0.01; MAX_CHANNELS];
        let trip = c.check_command(20, 0..4, &t, &y);
        assert_eq!(trip, Some(Trip::OverTemp { channel: 2, t_hat_c: 130.0, seq: 20 }));
        assert!(!c.allows_output());
        assert_eq!(c.check_command(21, 0..4, &t, &y), None, "latched: no second trip");
        assert_eq!(c.counts().over_temp, 1);
    }

    #[test]
    fn nan_is_out_of_bounds_for_both_guards() {
        let mut c = running();
        let mut t = [30.0; MAX_CHANNELS];
        let mut y = [0.01; MAX_CHANNELS];
        t[0] = f64::NAN;
        y[3] = f64::NAN;
        assert!(c.check_command(20, 0..4, &t, &y).is_some());
        assert_eq!(c.faults(), FaultSet::of(Fault::OverTemp).union(Fault::Stroke.into()));
    }

    #[test]
    fn channels_outside_the_instance_are_not_checked() {
        let mut c = running();
        let mut t = [30.0; MAX_CHANNELS];
        t[3] = 500.0;
        let y = [0.01; MAX_CHANNELS];
        assert_eq!(c.check_command(20, 0..3, &t, &y), None);
        assert!(c.allows_output());
    }

    #[test]
    fn a_displacement_past_the_stroke_trips_the_stroke_guard() {
        let mut c = running();
        let t = [30.0; MAX_CHANNELS];
        let mut y = [0.01; MAX_CHANNELS];
        y[1] = 0.05;
        assert_eq!(c.check_command(20, 0..4, &t, &y), Some(Trip::Stroke { channel: 1, y_m: 0.05, seq: 20 }));
    }

    #[test]
    fn the_time_watchdog_needs_both_the_time_and_the_credited_waits() {
        let mut c = running();
        // 20 ms last apply; 6 ms later, but no timed-out wait credited: no trip
        assert_eq!(c.check_watchdogs(26 * MS, Some(19)), None);
        // waits that ended exactly at their deadlines
        let mut t = 20 * MS;
        let mut trip = None;
        while trip.is_none() && t < 40 * MS {
            let d = c.next_deadline(t, 19 * MS);
            c.wait_timed_out(t, d, d);
            t = d;
            trip = c.check_watchdogs(t, Some(19));
        }
        match trip {
            Some(Trip::WatchdogTime { since_apply_ns, stalled_ns, .. }) => {
                assert_eq!(stalled_ns, 0);
                assert!(since_apply_ns > 5 * MS && since_apply_ns <= c.timing().time_watchdog_bound_ns(), "{since_apply_ns}");
            }
            other => panic!("expected a time watchdog trip, got {other:?}"),
        }
        assert!(!c.allows_output());
    }

    #[test]
    fn a_stall_of_the_loop_itself_is_not_counted_as_silence() {
        let mut c = running();
        // one wait that asked for 2 ms and came back 30 ms later (the machine stood still)
        c.wait_timed_out(20 * MS, 22 * MS, 50 * MS);
        // credited 2 ms + one fine step, far from the 5 ms needed
        assert_eq!(c.check_watchdogs(50 * MS, Some(19)), None);
        assert!(c.allows_output());
    }

    #[test]
    fn the_frame_watchdog_trips_when_frames_arrive_without_commands() {
        let mut c = running();
        c.frame_seen(20);
        assert_eq!(c.check_watchdogs(21 * MS, Some(19)), None, "one frame out: not yet");
        c.frame_seen(21);
        assert_eq!(c.check_watchdogs(21 * MS - 1, Some(19)), None, "the command is not a period overdue yet");
        match c.check_watchdogs(21 * MS, Some(19)) {
            Some(Trip::WatchdogFrames { daq_seq: 21, last_applied: 19, .. }) => {}
            other => panic!("{other:?}"),
        }
        assert_eq!(c.counts().watchdog_frames, 1);
    }

    #[test]
    fn no_watchdog_before_the_warm_up_or_after_the_last_tick() {
        let mut c = SafetyCore::new(limits(), rt(), 4, 0);
        ok_cmd(&mut c, 0);
        c.applied(0, MS);
        c.frame_seen(50);
        c.wait_timed_out(MS, 100 * MS, 100 * MS);
        assert_eq!(c.check_watchdogs(100 * MS, Some(0)), None, "not armed during the warm-up");
        let mut d = running();
        d.wait_timed_out(20 * MS, 100 * MS, 100 * MS);
        assert_eq!(d.check_watchdogs(100 * MS, Some(99_999)), None, "the run is over");
    }

    #[test]
    fn lockstep_runs_only_the_time_watchdog_on_its_long_timeout() {
        let mut c = SafetyCore::new(limits(), Timing::new(false, 1000.0, 100.0, 5, 2, 2.0, 10), 4, 0);
        for k in 0..20 {
            ok_cmd(&mut c, k);
            c.applied(k, k * MS);
        }
        c.frame_seen(100);
        assert_eq!(c.check_watchdogs(30 * MS, Some(19)), None, "frames are not watched in lockstep");
        assert_eq!(c.next_deadline(30 * MS, 0), 31 * MS, "an idle wait of one period");
        c.wait_timed_out(30 * MS, 31 * MS, 31 * MS);
        assert!(c.check_watchdogs(2_100 * MS, Some(19)).is_some());
    }

    #[test]
    fn reset_clears_only_the_faults_whose_cause_is_gone() {
        let mut c = running();
        let mut t = [30.0; MAX_CHANNELS];
        let y = [0.01; MAX_CHANNELS];
        t[0] = 125.0;
        c.check_command(20, 0..4, &t, &y);
        // still hot: refused
        let a = c.reset(21 * MS);
        assert_eq!((a.cleared, a.refused), (FaultSet::EMPTY, FaultSet::of(Fault::OverTemp)));
        // cooled, but only to within the margin (115 > 120 - 10): still refused
        t[0] = 115.0;
        c.check_command(21, 0..4, &t, &y);
        assert_eq!(c.reset(22 * MS).refused, FaultSet::of(Fault::OverTemp));
        t[0] = 105.0;
        c.check_command(22, 0..4, &t, &y);
        c.applied(22, 22 * MS);
        let a = c.reset(23 * MS);
        assert_eq!((a.cleared, a.latched), (FaultSet::of(Fault::OverTemp), FaultSet::EMPTY));
        assert!(c.allows_output());
        assert_eq!((c.counts().resets_cleared, c.counts().resets_refused), (1, 2));
    }

    #[test]
    fn a_watchdog_reset_needs_commands_arriving_again() {
        let mut c = running();
        c.wait_timed_out(20 * MS, 30 * MS, 30 * MS);
        assert!(c.check_watchdogs(30 * MS, Some(19)).is_some());
        assert_eq!(c.reset(31 * MS).refused, FaultSet::of(Fault::Watchdog), "still silent");
        ok_cmd(&mut c, 30);
        c.applied(30, 32 * MS);
        assert_eq!(c.reset(33 * MS).cleared, FaultSet::of(Fault::Watchdog));
    }

    #[test]
    fn a_reset_in_a_silence_does_not_restart_the_watchdog_window() {
        let mut c = running();
        let mut t = [30.0; MAX_CHANNELS];
        t[0] = 125.0;
        c.check_command(20, 0..4, &t, &[0.01; MAX_CHANNELS]);
        t[0] = 30.0;
        c.check_command(20, 0..4, &t, &[0.01; MAX_CHANNELS]);
        c.applied(20, 21 * MS);
        c.wait_timed_out(21 * MS, 25 * MS, 25 * MS);
        assert_eq!(c.reset(25 * MS).cleared, FaultSet::of(Fault::OverTemp));
        c.wait_timed_out(25 * MS, 27 * MS, 27 * MS);
        assert!(matches!(c.check_watchdogs(27 * MS, Some(20)), Some(Trip::WatchdogTime { .. })), "4 + 2 ms credited");
    }

    #[test]
    fn a_lost_peer_is_never_reset() {
        let mut c = running();
        assert!(c.peer_lost());
        let a = c.reset(21 * MS);
        assert_eq!((a.cleared, a.refused), (FaultSet::EMPTY, FaultSet::of(Fault::PeerLost)));
        assert!(!c.allows_output());
    }

    #[test]
    fn waits_are_fine_steps_once_a_command_is_overdue_and_idle_after_a_trip() {
        let mut c = running();
        // nothing overdue: after the next sample's period and a fine step
        assert_eq!(c.next_deadline(20 * MS, 19 * MS), 21 * MS + 125_000);
        c.wait_timed_out(20 * MS, 21 * MS, 21 * MS);
        assert_eq!(c.next_deadline(21 * MS, 19 * MS), 21 * MS + 125_000);
        c.wait_timed_out(21 * MS, 30 * MS, 30 * MS);
        c.check_watchdogs(30 * MS, Some(19));
        assert_eq!(c.next_deadline(30 * MS, 19 * MS), 31 * MS, "tripped: idle waits");
    }

    fn thermal() -> ThermalParams {
        // water-like cooling, the 0.508 mm wire's heating, the default limit
        ThermalParams { alpha_per_s: 15.0, beta_k_per_a2s: 4.51, ambient_c: 20.0, t_max_c: 150.0, reset_below_c: 140.0 }
    }

    #[test]
    fn the_thermal_guard_trips_on_current_alone_whatever_the_estimate_says() {
        // a controller reporting a cool wire (T_hat 20 C) while commanding 30 A: the
        // estimate guard is content, the wire model is not
        let mut c = running().with_thermal(thermal());
        let amps = [30.0; 4];
        let mut tripped_at = None;
        for k in 20..200 {
            assert_eq!(c.check_command(k, 0..4, &[20.0; MAX_CHANNELS], &[0.01; MAX_CHANNELS]), None);
            // 30 A measured flowing, nothing about to be written (no look-ahead)
            if let Some(t) = c.wire_model(k, &[], &amps, 1e-3, (k + 1) * MS) {
                assert!(matches!(t, Trip::WireHot { model_c, .. } if model_c > 150.0 && model_c < 155.0), "{t:?}");
                assert_eq!(t.fault(), Fault::WireHot);
                tripped_at = Some(k);
                break;
            }
            c.applied(k, (k + 1) * MS);
        }
        // 150 C at 30 A from 20 C after 43.8 ms (the lumped balance): tick 20 + 43
        assert_eq!(tripped_at, Some(63));
        assert!(!c.allows_output());
        assert_eq!(c.counts().wire_hot, 1);
        // latched: 0 A from now on, and a second crossing does not log again
        assert_eq!(c.wire_model(64, &[], &amps, 1e-3, 65 * MS), None);
    }

    #[test]
    fn a_reset_clears_the_wire_fault_only_once_the_model_has_cooled_below_the_margin() {
        let mut c = running().with_thermal(thermal());
        let mut k = 20;
        while c.wire_model(k, &[], &[30.0; 4], 1e-3, (k + 1) * MS).is_none() {
            k += 1;
        }
        let t0 = (k + 1) * MS;
        // commands keep arriving (the watchdog is content); the model cools at 0 A
        let a = c.reset(t0 + MS);
        assert!(a.refused.contains(Fault::WireHot) && a.latched.contains(Fault::WireHot), "{a:?}");
        // from 150 C to 140 C at alpha 15: ln(130/120)/15 = 5.3 ms
        let a = c.reset(t0 + 4 * MS);
        assert!(a.refused.contains(Fault::WireHot), "{a:?}");
        let a = c.reset(t0 + 7 * MS);
        assert!(a.cleared.contains(Fault::WireHot) && c.allows_output(), "{a:?}");
        assert!(c.thermal().unwrap().hottest_c() < 140.0);
    }

    #[test]
    fn normal_currents_never_trip_the_thermal_guard() {
        // 20 A held for a minute settles at 20 + 4.51 x 400 / 15 = 140 C: under the limit
        let mut c = running().with_thermal(thermal());
        for k in 20..60_020 {
            assert_eq!(c.wire_model(k, &[20.0; 4], &[f64::NAN; 4], 1e-3, (k + 1) * MS), None);
        }
        // (peak: the settled 140.27 C plus the look-ahead of one more millisecond at 20 A)
        assert!((c.thermal().unwrap().peak_c() - 140.27 - 4.51 * 400.0 * 1e-3).abs() < 0.01, "{}", c.thermal().unwrap().peak_c());
        // without the guard configured nothing runs
        assert_eq!(running().wire_model(20, &[1e6; 4], &[f64::NAN; 4], 1.0, 21 * MS), None);
    }
}
