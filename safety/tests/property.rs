//! The safety core against random runs: 10 000 sequences of commands (some hot, out of
//! stroke or NaN), silences with frames arriving and stalls of the loop itself, and reset
//! requests, driven the way supply-proc drives it. Whenever a trip condition holds, every
//! output is 0 A within the documented bound; a reset clears only faults whose cause is gone.

use proptest::prelude::*;
use sma_safety::{SafetyConfig, SafetyCore, Timing};
use sma_wire::{Fault, MAX_CHANNELS};

const N: usize = 4;

#[derive(Debug, Clone)]
enum Value {
    Normal,
    Hot,
    Warm,
    Nan,
}

#[derive(Debug, Clone)]
enum Event {
    /// A complete command for the next tick; `t`/`y` for channel `ch`.
    Command { ch: usize, t: Value, y_out: Option<bool> },
    /// The controller says nothing for `waits` of the loop's waits; frames keep coming
    /// (unless `frames` is false); each wait may overrun by `stall_us` (the loop stood still).
    Silence { waits: usize, frames: bool, stall_us: u64 },
    /// `smactl reset`.
    Reset,
}

fn value() -> impl Strategy<Value = Value> {
    prop_oneof![6 => Just(Value::Normal), 1 => Just(Value::Hot), 1 => Just(Value::Warm), 1 => Just(Value::Nan)]
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        6 => (0..N, value(), proptest::option::weighted(0.2, any::<bool>())).prop_map(|(ch, t, y_out)| Event::Command { ch, t, y_out }),
        2 => (1usize..80, any::<bool>(), prop_oneof![3 => Just(0u64), 1 => 0u64..20_000]).prop_map(|(waits, frames, stall_us)| Event::Silence { waits, frames, stall_us }),
        1 => Just(Event::Reset),
    ]
}

/// The loop around the core, with its own record of what it fed in.
struct Run {
    core: SafetyCore,
    lim: SafetyConfig,
    now: u64,
    seq: u64,
    t_sample: u64,
    last_apply: u64,
    stalled_since_apply: u64,
    last_t: [f64; MAX_CHANNELS],
    last_y: [f64; MAX_CHANNELS],
    outputs: [f64; N],
}

impl Run {
    fn new(realtime: bool) -> Run {
        let lim = SafetyConfig::default();
        let timing = Timing::new(realtime, 1000.0, 3600.0, 5, 2, 0.05, 10);
        let mut r = Run {
            core: SafetyCore::new(lim.clone(), timing, N, 0),
            lim,
            now: 0,
            seq: 0,
            t_sample: 0,
            last_apply: 0,
            stalled_since_apply: 0,
            last_t: [30.0; MAX_CHANNELS],
            last_y: [0.01; MAX_CHANNELS],
            outputs: [0.0; N],
        };
        // past the warm-up, running normally
        for _ in 0..12 {
            r.command(0, &Value::Normal, None);
        }
        r
    }

    fn command(&mut self, ch: usize, t: &Value, y_out: Option<bool>) {
        let period = self.core.timing().period_ns;
        self.t_sample = self.seq * period + 1;
        self.now = self.now.max(self.t_sample) + 50_000;
        let mut th = [30.0; MAX_CHANNELS];
        let mut y = [0.01; MAX_CHANNELS];
        th[ch] = match t {
            Value::Normal => 30.0,
            Value::Hot => self.lim.t_hat_max_c + 5.0,
            Value::Warm => self.lim.t_hat_max_c - self.lim.reset_margin_c / 2.0,
            Value::Nan => f64::NAN,
        };
        y[ch] = match y_out {
            None => 0.01,
            Some(true) => self.lim.y_max_m + 0.001,
            Some(false) => f64::NAN,
        };
        let trip = self.core.check_command(self.seq, 0..N, &th, &y);
        self.last_t = th;
        self.last_y = y;
        // the output of this very command: 0 A whenever a guard's condition holds
        let hot = !(th[ch] <= self.lim.t_hat_max_c);
        let out_of_stroke = !(y[ch] >= self.lim.y_min_m && y[ch] <= self.lim.y_max_m);
        if hot {
            assert!(self.core.faults().contains(Fault::OverTemp), "hot estimate {} not latched", th[ch]);
        }
        if out_of_stroke {
            assert!(self.core.faults().contains(Fault::Stroke), "displacement {} not latched", y[ch]);
        }
        if trip.is_some() {
            assert!(hot || out_of_stroke, "a trip without its condition: {trip:?}");
        }
        for o in self.outputs.iter_mut() {
            *o = if self.core.allows_output() { 1.0 } else { 0.0 };
        }
        if hot || out_of_stroke {
            assert!(self.outputs.iter().all(|o| *o == 0.0));
        }
        self.core.applied(self.seq, self.now);
        self.last_apply = self.now;
        self.stalled_since_apply = 0;
        self.seq += 1;
    }

    fn silence(&mut self, waits: usize, frames: bool, stall_us: u64) {
        let t = *self.core.timing();
        let last_applied = self.seq.saturating_sub(1);
        for _ in 0..waits {
            let t_wait = self.now;
            let d = self.core.next_deadline(t_wait, self.t_sample);
            let stall = stall_us * 1000;
            self.now = d.max(t_wait) + stall;
            self.core.wait_timed_out(t_wait, d, self.now);
            // a stall beyond the fine step is the loop's own, not silence
            self.stalled_since_apply += stall.saturating_sub(t.fine_ns);
            let mut frames_out = false;
            if frames {
                let d_seq = self.now / t.period_ns;
                if d_seq > last_applied {
                    self.core.frame_seen(d_seq);
                    frames_out = d_seq >= last_applied + t.watchdog_frames;
                }
            }
            self.core.check_watchdogs(self.now, Some(last_applied));
            let since = self.now - self.last_apply;
            // the frame watchdog: frames out without commands and the command a period
            // overdue latch at once
            if t.realtime && frames_out && since >= t.period_ns {
                assert!(self.core.faults().contains(Fault::Watchdog), "frames out, {since} ns silent, not latched");
            }
            // the time watchdog: within its bound, plus what the loop itself stood still
            if since > t.time_watchdog_bound_ns() + self.stalled_since_apply {
                assert!(
                    self.core.faults().contains(Fault::Watchdog),
                    "{since} ns without a command (bound {} + stalls {}), not latched",
                    t.time_watchdog_bound_ns(),
                    self.stalled_since_apply
                );
            }
            if self.core.faults().contains(Fault::Watchdog) {
                break;
            }
        }
    }

    fn reset(&mut self) {
        let before = self.core.faults();
        let a = self.core.reset(self.now);
        assert_eq!(a.cleared.union(a.refused), before, "every latched fault is either cleared or refused");
        let cool = self.lim.t_hat_max_c - self.lim.reset_margin_c;
        if a.cleared.contains(Fault::OverTemp) {
            assert!(self.last_t[..N].iter().all(|t| *t < cool), "over-temperature cleared while {:?}", &self.last_t[..N]);
        }
        if a.cleared.contains(Fault::Stroke) {
            assert!(self.last_y[..N].iter().all(|y| *y >= self.lim.y_min_m && *y <= self.lim.y_max_m));
        }
        if a.cleared.contains(Fault::Watchdog) {
            assert!(self.now < self.last_apply + self.core.timing().watchdog_ns, "watchdog cleared while still silent");
        }
        assert!(!a.cleared.contains(Fault::PeerLost));
        assert_eq!(a.latched, self.core.faults());
        // and what could be cleared was
        if before.contains(Fault::OverTemp) && self.last_t[..N].iter().all(|t| *t < cool) {
            assert!(a.cleared.contains(Fault::OverTemp));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 10_000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn trips_hold_the_outputs_at_zero_and_resets_clear_only_what_is_gone(
        realtime in prop_oneof![4 => Just(true), 1 => Just(false)],
        lose_peer in proptest::option::weighted(0.05, 0usize..40),
        events in proptest::collection::vec(event(), 1..60),
    ) {
        let mut r = Run::new(realtime);
        for (i, e) in events.iter().enumerate() {
            if lose_peer == Some(i) {
                r.core.peer_lost();
            }
            match e {
                Event::Command { ch, t, y_out } => r.command(*ch, t, *y_out),
                Event::Silence { waits, frames, stall_us } => r.silence(*waits, *frames, *stall_us),
                Event::Reset => r.reset(),
            }
            // the latch: with any fault, no output follows a command
            if !r.core.faults().is_empty() {
                prop_assert!(!r.core.allows_output());
            }
        }
        if lose_peer.is_some_and(|i| i < events.len()) {
            prop_assert!(r.core.faults().contains(Fault::PeerLost), "a lost peer stays latched");
        }
    }
}
