//! supply-proc: the only process that drives outputs. It merges the controller instances'
//! commands per tick, validates them (finite, 0..i_max per channel, from the instance that
//! owns the channel), runs the safety core (guards, watchdogs, latch, reset:
//! `sma_safety::SafetyCore`), writes the outputs (the simulated DAC by default, or a comedi
//! board), stamps `t_apply`, and publishes `SupplyState`. On every way out (end of run,
//! SIGINT/SIGTERM, an error, a panic) it writes 0 A first.

use serde::Serialize;
use sma_ipc::{Publisher, Subscriber, Transport};
use sma_os::rt::{RtConfig, RtStatus};
use sma_runtime::stats::{Hops, Percentiles};
use sma_runtime::{LoopStats, Process, Stage, StageError, Tick, Turn};
use sma_safety::{Rejections, SafetyCore, Timing, Trip};
use sma_settings::{ClockMode, Config};
use sma_wire::{control, names, role, DaqFrame, SimDac, SupplyCmd, SupplyControl, SupplyState, MAX_CHANNELS};
use std::path::PathBuf;

/// What supply-proc reports when it stops.
#[derive(Serialize)]
pub struct Summary {
    pub role: &'static str,
    pub stats: LoopStats,
    pub applied_ticks: u64,
    pub incomplete_ticks: u64,
    pub rejected_nonfinite: u64,
    pub clamped_negative: u64,
    pub clamped_above_i_max: u64,
    pub rejected_wrong_owner: u64,
    pub watchdog_trips: u64,
    /// ... of them by the frame watchdog (frames arriving, commands not)
    pub watchdog_frame_trips: u64,
    /// Over-temperature guard trips (safety.t_hat_max_c).
    pub over_temp_trips: u64,
    /// Stroke-limit guard trips (safety.y_min_m / y_max_m).
    pub stroke_trips: u64,
    /// Independent thermal guard trips (safety.t_wire_max_c).
    pub wire_hot_trips: u64,
    /// The hottest the guard's wire model got (C; null with the guard off).
    pub wire_model_peak_c: Option<f64>,
    /// The guard's limit (C).
    pub t_wire_max_c: f64,
    /// Reset requests answered (cleared / refused).
    pub resets_cleared: u64,
    pub resets_refused: u64,
    pub fault: u32,
    pub end_to_end: Percentiles,
    /// (latency us, fraction of ticks above) for plots
    pub end_to_end_ccdf: Vec<(f64, f64)>,
    pub hop_daq_publish: Percentiles,
    pub hop_ctrl_receive: Percentiles,
    pub hop_ctrl_compute: Percentiles,
    pub hop_supply_receive: Percentiles,
    pub hop_apply: Percentiles,
    pub hop_transport: Percentiles,
    /// The histograms behind these figures, as (ns, count) pairs (`smactl bench` pools runs)
    pub histograms: std::collections::BTreeMap<&'static str, Vec<(u64, u64)>>,
    pub rt: sma_os::rt::RtStatus,
}

/// Processes that may send supply-proc requests at once (`smactl reset`).
pub const CONTROL_PUBLISHERS: usize = 4;

/// `SimDac::seq` of a write that answers no tick (start-up, watchdog, shutdown).
const NO_TICK: u64 = u64::MAX;

struct Outputs<P: Publisher<SimDac>> {
    dac: P,
    msg: SimDac,
    volts_per_amp: f64,
    /// The board's analog outputs (`hw.backend = "comedi"` or `"fake"`); the SimDac message
    /// is still published as the record of what was written (and, in lockstep, as the
    /// fake board's signal that the outputs of a tick are written).
    hw: Option<sma_hw::Outputs>,
}

impl<P: Publisher<SimDac>> Outputs<P> {
    /// Write currents (A) to the outputs; returns t_apply.
    fn write(&mut self, seq: u64, amps: &[f64; MAX_CHANNELS], n: usize) -> Result<u64, StageError> {
        self.msg.seq = seq;
        for (v, a) in self.msg.v_prog.iter_mut().zip(&amps[..n]) {
            *v = a * self.volts_per_amp;
        }
        if let Some(hw) = self.hw.as_mut() {
            hw.write(&amps[..n]).map_err(|e| StageError::Stage(format!("writing the outputs: {e}")))?;
        }
        let t = sma_os::now_ns();
        self.msg.t_apply_ns = t;
        self.dac.send(&self.msg)?;
        Ok(t)
    }
    /// 0 A on every output as the answer to tick `seq`.
    fn zero_answer(&mut self, seq: u64) {
        if let Some(hw) = self.hw.as_mut() {
            if let Err(e) = hw.zero() {
                eprintln!("supply-proc: writing 0 A to the board failed: {e}");
            }
        }
        let z = [0.0; MAX_CHANNELS];
        if let Err(e) = self.write(seq, &z, MAX_CHANNELS) {
            eprintln!("supply-proc: writing 0 A failed: {e}");
        }
    }
    /// 0 A on every output, answering no tick (seq = u64::MAX).
    fn zero(&mut self) {
        self.zero_answer(NO_TICK);
    }
}

/// Log a trip (the outputs are already at 0 A).
fn log_trip(trip: &Trip, lim: &sma_safety::SafetyConfig) {
    match *trip {
        Trip::OverTemp { channel, t_hat_c, seq } => eprintln!(
            "supply-proc: over-temperature guard: channel {channel} estimated {t_hat_c:.1} C > safety.t_hat_max_c = {} at tick {seq}: every output at 0 A, fault latched (smactl reset clears it once every channel is below {})",
            lim.t_hat_max_c,
            lim.t_hat_max_c - lim.reset_margin_c
        ),
        Trip::Stroke { channel, y_m, seq } => eprintln!(
            "supply-proc: stroke-limit guard: channel {channel} measured {:.2} mm outside [{:.2}, {:.2}] mm (safety.y_min_m, y_max_m) at tick {seq}: every output at 0 A, fault latched",
            y_m * 1e3,
            lim.y_min_m * 1e3,
            lim.y_max_m * 1e3
        ),
        Trip::WireHot { channel, model_c, seq } => eprintln!(
            "supply-proc: thermal guard: channel {channel}'s wire would reach {model_c:.1} C on supply-proc's own model (the current it writes and measures) > safety.t_wire_max_c = {} at tick {seq}: every output at 0 A, fault latched (smactl reset clears it once every modelled wire is below {})",
            lim.t_wire_max_c,
            lim.t_wire_max_c - lim.reset_margin_c
        ),
        Trip::WatchdogFrames { daq_seq, last_applied, since_apply_ns } => eprintln!(
            "supply-proc: watchdog: DAQ frame {daq_seq} is out but no complete command since tick {last_applied} ({:.1} ms): every output at 0 A, fault latched",
            since_apply_ns as f64 / 1e6
        ),
        Trip::WatchdogTime { last_seq, since_apply_ns, stalled_ns } => eprintln!(
            "supply-proc: watchdog: no complete command for {:.1} ms after tick {} ({:.2} ms of it stalls of supply-proc itself, not counted as silence): every output at 0 A, fault latched",
            since_apply_ns as f64 / 1e6,
            last_seq.map(|s| s as i64).unwrap_or(-1),
            stalled_ns as f64 / 1e6
        ),
    }
}

/// supply-proc, as the runtime starts it.
pub struct SupplyProcess {
    /// Write every applied command (f64 little-endian, ticks x channels) here at the end.
    pub dump_commands: Option<PathBuf>,
}

/// The supply stage over transport `T`.
pub struct SupplyStage<T: Transport> {
    n: usize,
    ranges: Vec<[usize; 2]>,
    i_max: Vec<f64>,
    rig_volts_per_amp: f64,
    rt: RtConfig,
    realtime: bool,
    period_ns: u64,
    n_ticks: u64,
    cmd_in: T::Sub<SupplyCmd>,
    state_out: T::Pub<SupplyState>,
    daq_in: T::Sub<DaqFrame>,
    control_in: T::Sub<SupplyControl>,
    control_out: T::Pub<SupplyControl>,
    outputs: Outputs<T::Pub<SimDac>>,
    safety: SafetyCore,
    hops: Hops,
    merged: [f64; MAX_CHANNELS],
    /// When the wire model last advanced (ns; 0: not yet).
    model_ns: u64,
    // the tick being merged: which instances have answered it, and its stamps
    have: Vec<bool>,
    cur_seq: Option<u64>,
    cur_done: bool,
    cur_t_sample: u64,
    cur_ctrl_pub: u64,
    // the control work of the command that left last (the one the output waited for)
    cur_compute: u64,
    state: SupplyState,
    rej: Rejections,
    wrong_owner: u64,
    incomplete: u64,
    applied: u64,
    last_seq_per_inst: Vec<Option<u64>>,
    daq_frame: DaqFrame,
    req: SupplyControl,
    dump: Vec<f64>,
    /// Where the dump goes, created at start so that a path that cannot be written stops
    /// the run before it starts instead of losing its commands at the end.
    dump_out: Option<(PathBuf, std::fs::File)>,
}

impl Process for SupplyProcess {
    type Stage<T: Transport> = SupplyStage<T>;

    fn node_name(&self) -> String {
        "supply-proc".into()
    }

    fn open<T: Transport>(self, cfg: &Config, tp: &T) -> Result<SupplyStage<T>, StageError> {
        // hardware first: 0 A on every output before anything else exists
        let hw = if cfg.hw.backend.has_board() {
            let board =
                sma_hw::Board::open(&cfg.hw, sma_hw::opener(&cfg.hw)).map_err(|e| StageError::Stage(format!("{}: {e}", cfg.source)))?;
            Some(sma_hw::Outputs::new(board).map_err(|e| StageError::Stage(format!("writing 0 A at start: {e}")))?)
        } else {
            None
        };
        let dump_out = match self.dump_commands {
            Some(p) => {
                let f = std::fs::File::create(&p).map_err(|e| StageError::Stage(format!("--dump-commands {}: {e}", p.display())))?;
                Some((p, f))
            }
            None => None,
        };
        let n = cfg.run.channels;
        let ranges = cfg.ctrl_ranges();
        let n_inst = ranges.len();
        let svc = |leaf| cfg.ipc.service(leaf);
        let cmd_in = tp.subscriber::<SupplyCmd>(&svc(names::SUPPLY_CMD), n_inst)?;
        let state_out = tp.publisher::<SupplyState>(&svc(names::SUPPLY_STATE), 1)?;
        // the DAQ frames, for the frame watchdog (subscribed before the SimDac publisher
        // exists: daq-proc starts once it sees that publisher, and must count this
        // subscriber by then)
        let daq_in = tp.polled_subscriber::<DaqFrame>(&svc(names::DAQ), 1)?;
        let dac = tp.publisher::<SimDac>(&svc(names::SIM_DAC), 1)?;
        let control_in = tp.subscriber::<SupplyControl>(&svc(names::SUPPLY_CONTROL), CONTROL_PUBLISHERS)?;
        let control_out = tp.publisher::<SupplyControl>(&svc(names::SUPPLY_CONTROL_REPLY), 1)?;
        let volts_per_amp = if hw.is_some() { cfg.hw.volts_per_amp } else { cfg.rig.supply.volts_per_amp };
        let mut outputs = Outputs { dac, msg: SimDac::zeroed(), volts_per_amp, hw };
        outputs.zero();
        let realtime = cfg.run.clock == ClockMode::Realtime;
        let pl = &cfg.pipeline;
        let timing = Timing::new(
            realtime,
            cfg.run.rate_hz,
            cfg.run.duration_s,
            pl.watchdog_ticks,
            pl.watchdog_frames,
            pl.lockstep_timeout_s,
            sma_runtime::WARMUP_TICKS,
        );
        let dump = if dump_out.is_some() { Vec::with_capacity(timing.n_ticks as usize * n) } else { Vec::new() };
        let mut state = SupplyState::zeroed();
        state.n_channels = n as u32;
        Ok(SupplyStage {
            n,
            i_max: (0..n).map(|ch| cfg.law_params(ch).i_max.min(cfg.rig.supply.i_max)).collect(),
            rig_volts_per_amp: cfg.rig.supply.volts_per_amp,
            rt: cfg.rt.supply.clone(),
            realtime,
            period_ns: timing.period_ns,
            n_ticks: timing.n_ticks,
            safety: {
                let core = SafetyCore::new(cfg.safety.clone(), timing, n, sma_os::now_ns());
                match cfg.thermal_params() {
                    Some(p) => core.with_thermal(p),
                    None => core,
                }
            },
            cmd_in,
            state_out,
            daq_in,
            control_in,
            control_out,
            outputs,
            hops: Hops::new(),
            merged: [0.0; MAX_CHANNELS],
            model_ns: 0,
            have: vec![false; n_inst],
            cur_seq: None,
            cur_done: false,
            cur_t_sample: 0,
            cur_ctrl_pub: 0,
            cur_compute: 0,
            state,
            rej: Rejections::default(),
            wrong_owner: 0,
            incomplete: 0,
            applied: 0,
            last_seq_per_inst: vec![None; n_inst],
            daq_frame: DaqFrame::zeroed(),
            req: SupplyControl::zeroed(),
            dump,
            dump_out,
            ranges,
        })
    }
}

impl<T: Transport> SupplyStage<T> {
    /// Every instance has answered tick `seq`: write the outputs (0 A while a fault is
    /// latched), publish what was applied.
    fn apply(&mut self, seq: u64, recv: u64) -> Result<(), StageError> {
        let n = self.n;
        self.check_wires(seq);
        let allowed = self.safety.allows_output();
        let t_apply = if allowed {
            self.outputs.write(seq, &self.merged, n)?
        } else {
            self.outputs.zero_answer(seq);
            sma_os::now_ns()
        };
        self.applied += 1;
        self.safety.applied(seq, t_apply);
        self.hops.record_apply(self.cur_t_sample, self.cur_ctrl_pub, self.cur_compute, recv, t_apply);
        if self.dump.len() + n <= self.dump.capacity() {
            self.dump.extend(self.merged[..n].iter().map(|m| if allowed { *m } else { 0.0 }));
        }
        let st = &mut self.state;
        st.seq = seq;
        st.t_sample_ns = self.cur_t_sample;
        st.t_supply_recv_ns = recv;
        st.t_apply_ns = t_apply;
        st.fault = self.safety.faults().bits();
        st.rejected = self.rej.total() + self.wrong_owner;
        for ch in 0..n {
            let a = if allowed { self.merged[ch] } else { 0.0 };
            st.i_applied_a[ch] = a;
            st.v_prog[ch] = a * self.rig_volts_per_amp;
        }
        self.state_out.send(&self.state)?;
        Ok(())
    }

    /// The independent thermal guard, before a write: the currents about to flow advance
    /// the wire model over the coming period (in realtime, over the time since the last
    /// step when that is longer: a stall holds the current on), and a wire that would pass
    /// `safety.t_wire_max_c` latches the fault, so the write is 0 A.
    fn check_wires(&mut self, seq: u64) {
        let n = self.n;
        let now = sma_os::now_ns();
        let period_s = self.period_ns as f64 * 1e-9;
        let dt_s =
            if self.realtime && self.model_ns > 0 { period_s.max(now.saturating_sub(self.model_ns) as f64 * 1e-9) } else { period_s };
        self.model_ns = now;
        if let Some(trip) = self.safety.wire_model(seq, &self.merged[..n], &self.daq_frame.i_meas_a[..n], dt_s, now) {
            self.outputs.zero();
            log_trip(&trip, self.safety.limits());
        }
    }

    /// Reset requests: clear each latched fault whose cause is gone.
    fn answer_resets(&mut self, now: u64) -> Result<(), StageError> {
        while self.control_in.take(&mut self.req)? {
            if self.req.command != control::RESET {
                continue;
            }
            let a = self.safety.reset(now);
            eprintln!(
                "supply-proc: reset request {}: cleared [{}]; still latched [{}]{}",
                self.req.seq,
                a.cleared,
                a.latched,
                if a.refused.is_empty() { "" } else { ": its cause is still present" }
            );
            let r = &self.req;
            let ans = SupplyControl { seq: r.seq, command: r.command, fault: a.latched.bits(), refused: a.refused.bits(), answered: 1 };
            let _ = self.control_out.send(&ans);
        }
        Ok(())
    }
}

impl<T: Transport> Stage<T> for SupplyStage<T> {
    type Summary = Summary;

    fn name(&self) -> String {
        "supply-proc".into()
    }

    fn health_id(&self) -> (String, u32) {
        ("supply".into(), role::SUPPLY)
    }

    fn rt_config(&self, _cfg: &Config) -> RtConfig {
        self.rt.clone()
    }

    fn connected(&mut self) -> String {
        format!("supply: {} outputs at 0 A, waiting for {} controller instance(s)", self.n, self.ranges.len())
    }

    fn turn(&mut self, t: &mut Tick<'_, T>) -> Result<Turn, StageError> {
        let t_wait = sma_os::now_ns();
        let deadline = self.safety.next_deadline(t_wait, self.cur_t_sample);
        if !self.cmd_in.wait_until(t.timer, deadline) {
            self.safety.wait_timed_out(t_wait, deadline, sma_os::now_ns());
        }
        loop {
            // each command is read where it lies (no copy on the path to the write); the
            // lend ends before the tick is applied
            let Some(cmd) = self.cmd_in.take_ref()? else { break };
            if t.warm_up() {
                self.state_out.update_connections();
                self.outputs.dac.update_connections();
            }
            let recv = sma_os::now_ns();
            let inst = cmd.instance as usize;
            // owner check: the instance must exist and claim exactly its configured range
            if inst >= self.ranges.len() || [cmd.ch_begin as usize, cmd.ch_end as usize] != self.ranges[inst] {
                self.wrong_owner += 1;
                if self.wrong_owner == 1 {
                    eprintln!(
                        "supply-proc: rejected a command from instance {inst} claiming channels {}..{}: not its range",
                        cmd.ch_begin, cmd.ch_end
                    );
                }
                continue;
            }
            t.stats.gaps += sma_runtime::stats::gap(&mut self.last_seq_per_inst[inst], cmd.seq);
            match self.cur_seq {
                Some(s) if cmd.seq == s => {}
                Some(s) if cmd.seq < s => continue, // stale
                _ => {
                    if self.cur_seq.is_some() && !self.cur_done {
                        self.incomplete += 1;
                    }
                    self.cur_done = false;
                    self.cur_seq = Some(cmd.seq);
                    self.have.iter_mut().for_each(|h| *h = false);
                    self.cur_t_sample = cmd.t_sample_ns;
                    self.cur_ctrl_pub = 0;
                    self.cur_compute = 0;
                }
            }
            let [b, e] = self.ranges[inst];
            self.rej.merge(&cmd, b..e, &self.i_max, &mut self.merged);
            if let Some(trip) = self.safety.check_command(cmd.seq, b..e, &cmd.t_hat_c, &cmd.y_m) {
                self.outputs.zero();
                log_trip(&trip, self.safety.limits());
            }
            self.have[inst] = true;
            if cmd.t_ctrl_publish_ns >= self.cur_ctrl_pub {
                self.cur_ctrl_pub = cmd.t_ctrl_publish_ns;
                self.cur_compute = cmd.t_ctrl_publish_ns.saturating_sub(cmd.t_ctrl_recv_ns);
            }
            let stamps = (cmd.t_sample_ns, cmd.t_daq_publish_ns, cmd.t_ctrl_recv_ns, cmd.t_ctrl_publish_ns);
            drop(cmd);
            if self.have.iter().all(|h| *h) {
                let seq = self.cur_seq.unwrap_or(0);
                self.apply(seq, recv)?;
                let t_apply = self.state.t_apply_ns;
                if self.realtime && t_apply > self.cur_t_sample + self.period_ns {
                    t.stats.deadline_misses += 1;
                }
                t.done(t_apply, recv);
                self.cur_done = true;
                self.have.iter_mut().for_each(|h| *h = false);
                if seq + 1 >= self.n_ticks {
                    // the run is over: stop counting (peers now leave, and iceoryx2
                    // allocates to rebuild its connection lists), outputs to 0 A
                    t.freeze();
                    self.outputs.zero();
                }
            }
            // the upstream hops' histograms: after the write, off the path they measure
            self.hops.record_upstream(stamps.0, stamps.1, stamps.2, stamps.3);
        }
        let now = sma_os::now_ns();
        self.answer_resets(now)?;
        while self.daq_in.take(&mut self.daq_frame)? {
            self.safety.frame_seen(self.daq_frame.seq);
        }
        if let Some(trip) = self.safety.check_watchdogs(now, self.cur_seq) {
            self.outputs.zero();
            log_trip(&trip, self.safety.limits());
        }
        t.health(now, self.safety.faults().bits());
        Ok(Turn::Go)
    }

    fn make_safe(&mut self) {
        self.outputs.zero();
    }

    fn fault_bits(&self) -> u32 {
        self.safety.faults().bits()
    }

    fn finish(&mut self, stats: LoopStats, rt: RtStatus) -> Result<Summary, StageError> {
        if let Some((p, f)) = &mut self.dump_out {
            use std::io::Write;
            let bytes: Vec<u8> = self.dump.iter().flat_map(|v| v.to_le_bytes()).collect();
            f.write_all(&bytes)
                .and_then(|_| f.sync_all())
                .map_err(|e| StageError::Stage(format!("--dump-commands {}: {e}", p.display())))?;
        }
        let c = self.safety.counts();
        let h = &self.hops;
        let rej = &self.rej;
        eprintln!(
            "supply-proc: {} ticks applied, {} gaps, {} deadline misses, e2e p50 {:.1} us p99 {:.1} us, rejected/clamped {}, watchdog trips {}, {} heap allocations in the loop ({} pool blocks for {} publishes); outputs at 0 A",
            self.applied,
            stats.gaps,
            stats.deadline_misses,
            h.end_to_end.value_at_quantile(0.5) as f64 / 1e3,
            h.end_to_end.value_at_quantile(0.99) as f64 / 1e3,
            rej.total() + self.wrong_owner,
            c.watchdog,
            stats.loop_allocs,
            stats.loop_pool_allocs,
            stats.loop_publishes
        );
        Ok(Summary {
            role: "supply",
            stats,
            applied_ticks: self.applied,
            incomplete_ticks: self.incomplete,
            rejected_nonfinite: rej.nonfinite,
            clamped_negative: rej.negative,
            clamped_above_i_max: rej.above_i_max,
            rejected_wrong_owner: self.wrong_owner,
            watchdog_trips: c.watchdog,
            watchdog_frame_trips: c.watchdog_frames,
            over_temp_trips: c.over_temp,
            stroke_trips: c.stroke,
            wire_hot_trips: c.wire_hot,
            wire_model_peak_c: self.safety.thermal().map(|g| g.peak_c()),
            t_wire_max_c: self.safety.limits().t_wire_max_c,
            resets_cleared: c.resets_cleared,
            resets_refused: c.resets_refused,
            fault: self.safety.faults().bits(),
            end_to_end: Percentiles::of(&h.end_to_end),
            end_to_end_ccdf: sma_runtime::stats::ccdf(&h.end_to_end),
            hop_daq_publish: Percentiles::of(&h.daq_publish),
            hop_ctrl_receive: Percentiles::of(&h.ctrl_receive),
            hop_ctrl_compute: Percentiles::of(&h.ctrl_compute),
            hop_supply_receive: Percentiles::of(&h.supply_receive),
            hop_apply: Percentiles::of(&h.apply),
            hop_transport: Percentiles::of(&h.transport),
            histograms: h.counts(),
            rt,
        })
    }
}
