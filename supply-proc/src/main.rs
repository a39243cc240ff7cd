//! supply-proc: the only process that drives outputs. It merges the controller instances'
//! commands per tick, validates them (finite, 0..i_max per channel, from the instance that
//! owns the channel), writes the outputs (the simulated DAC by default), stamps `t_apply`,
//! and publishes `SupplyState`. Its watchdog forces every output to 0 A when commands stop
//! and latches the fault. On every way out (end of run, SIGINT/SIGTERM, error) it writes 0 A
//! first.

use clap::Parser;
use serde::Serialize;
use sma_ipc::{self as ipc, In, Out};
use sma_runtime::proc::{CommonArgs, HealthPub, LoopStats};
use sma_runtime::stats::{Hops, Percentiles};
use sma_safety::{Rejections, SafetyCore, Timing, Trip};
use sma_settings::config::ClockMode;
use sma_wire::names;
use sma_wire::{control, role, DaqFrame, FaultSet, SimDac, SupplyCmd, SupplyControl, SupplyState, MAX_CHANNELS};
use std::process::ExitCode;

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "supply-proc", about = "Power-supply command process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Write every applied command (f64 little-endian, ticks x channels) here at the end.
    #[arg(long)]
    dump_commands: Option<std::path::PathBuf>,
}

#[derive(Serialize)]
struct Summary {
    role: &'static str,
    stats: LoopStats,
    applied_ticks: u64,
    incomplete_ticks: u64,
    rejected_nonfinite: u64,
    clamped_negative: u64,
    clamped_above_i_max: u64,
    rejected_wrong_owner: u64,
    watchdog_trips: u64,
    /// ... of them by the frame watchdog (frames arriving, commands not)
    watchdog_frame_trips: u64,
    /// Over-temperature guard trips (safety.t_hat_max_c).
    over_temp_trips: u64,
    /// Stroke-limit guard trips (safety.y_min_m / y_max_m).
    stroke_trips: u64,
    /// Reset requests answered (cleared / refused).
    resets_cleared: u64,
    resets_refused: u64,
    fault: u32,
    end_to_end: Percentiles,
    /// (latency us, fraction of ticks above) for plots
    end_to_end_ccdf: Vec<(f64, f64)>,
    hop_daq_publish: Percentiles,
    hop_ctrl_receive: Percentiles,
    hop_ctrl_compute: Percentiles,
    hop_supply_receive: Percentiles,
    hop_apply: Percentiles,
    hop_transport: Percentiles,
    /// The histograms behind these figures, as (ns, count) pairs (`smactl bench` pools runs)
    histograms: std::collections::BTreeMap<&'static str, Vec<(u64, u64)>>,
    rt: sma_os::rt::RtStatus,
}

/// Processes that may send supply-proc requests at once (`smactl reset`).
pub const CONTROL_PUBLISHERS: usize = 4;

/// `SimDac::seq` of a write that answers no tick (start-up, watchdog, shutdown).
const NO_TICK: u64 = u64::MAX;

struct Outputs {
    dac: Out<SimDac>,
    msg: SimDac,
    volts_per_amp: f64,
    /// The board's analog outputs (`hw.backend = "comedi"`); the SimDac message is still
    /// published as the record of what was written.
    hw: Option<sma_hw::Outputs>,
}

impl Outputs {
    /// Write currents (A) to the outputs; returns t_apply.
    fn write(&mut self, seq: u64, amps: &[f64; MAX_CHANNELS], n: usize) -> Result<u64, String> {
        self.msg.seq = seq;
        for ch in 0..n {
            self.msg.v_prog[ch] = amps[ch] * self.volts_per_amp;
        }
        if let Some(hw) = self.hw.as_mut() {
            hw.write(&amps[..n]).map_err(|e| e.to_string())?;
        }
        let t = sma_os::now_ns();
        self.msg.t_apply_ns = t;
        self.dac.send(&self.msg).map_err(|e| e.to_string())?;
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

fn run(args: &Args, outputs_slot: &mut Option<Outputs>) -> Result<(), String> {
    let cfg = args.common.load()?;
    // hardware first: 0 A on every output before anything else exists
    let hw = match cfg.hw.backend {
        sma_hw::Backend::Sim => None,
        sma_hw::Backend::Comedi => {
            let board = sma_hw::Board::open(&cfg.hw, |p| sma_hw::open_comedi(p, cfg.hw.calibration_file.as_deref()))
                .map_err(|e| format!("{}: {e}", cfg.source))?;
            Some(sma_hw::Outputs::new(board).map_err(|e| format!("writing 0 A at start: {e}"))?)
        }
    };
    sma_os::install_signal_handlers();
    let n = cfg.run.channels;
    let ranges = cfg.ctrl_ranges();
    let n_inst = ranges.len();
    let i_max: Vec<f64> = (0..n).map(|ch| cfg.law_params(ch).i_max.min(cfg.rig.supply.i_max)).collect();
    let ierr = |e: ipc::IpcError| e.to_string();
    let node = ipc::node(&cfg.ipc, "supply-proc").map_err(ierr)?;
    let svc = |leaf| cfg.ipc.service(leaf);
    let cmd_in = In::<SupplyCmd>::open(&node, &svc(names::SUPPLY_CMD), n_inst).map_err(ierr)?;
    let state_out = Out::<SupplyState>::open(&node, &svc(names::SUPPLY_STATE), 1).map_err(ierr)?;
    // the DAQ frames, for the frame watchdog (subscribed before the SimDac publisher exists:
    // daq-proc starts once it sees that publisher, and must count this subscriber by then)
    let daq_in = In::<DaqFrame>::open_polled(&node, &svc(names::DAQ), 1).map_err(ierr)?;
    let dac = Out::<SimDac>::open(&node, &svc(names::SIM_DAC), 1).map_err(ierr)?;
    let control_in = In::<SupplyControl>::open(&node, &svc(names::SUPPLY_CONTROL), CONTROL_PUBLISHERS).map_err(ierr)?;
    let control_out = Out::<SupplyControl>::open(&node, &svc(names::SUPPLY_CONTROL_REPLY), 1).map_err(ierr)?;
    let volts_per_amp = if hw.is_some() { cfg.hw.volts_per_amp } else { cfg.rig.supply.volts_per_amp };
    *outputs_slot = Some(Outputs { dac, msg: SimDac::zeroed(), volts_per_amp, hw });
    let outputs = outputs_slot.as_mut().expect("just set");
    outputs.zero();
    let rt = sma_os::rt::apply(&cfg.rt.supply, "supply-proc")?;
    let mut health = HealthPub::open(&node, &cfg, "supply", role::SUPPLY, rt.fifo).map_err(ierr)?;
    sma_runtime::proc::notify_ready(&format!("supply: {n} outputs at 0 A, waiting for {n_inst} controller instance(s)"));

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
    let (period_ns, n_ticks) = (timing.period_ns, timing.n_ticks);
    let mut safety = SafetyCore::new(cfg.safety.clone(), timing, n, sma_os::now_ns());
    let mut dump: Vec<f64> = if args.dump_commands.is_some() { Vec::with_capacity(n_ticks as usize * n) } else { Vec::new() };

    let mut hops = Hops::new();
    let mut stats = LoopStats::default();
    let mut merged = [0.0f64; MAX_CHANNELS];
    // the tick being merged: which instances have answered it, and its stamps
    let mut have = vec![false; n_inst];
    let mut cur_seq: Option<u64> = None;
    let mut cur_done = false;
    let mut cur_t_sample = 0u64;
    let mut cur_ctrl_pub = 0u64;
    // the control work of the command that left last (the one the output waited for)
    let mut cur_compute = 0u64;
    let mut state = SupplyState::zeroed();
    state.n_channels = n as u32;
    let mut rej = Rejections::default();
    let (mut wrong_owner, mut incomplete, mut applied) = (0u64, 0u64, 0u64);
    let mut last_seq_per_inst: Vec<Option<u64>> = vec![None; n_inst];
    let mut daq_frame = DaqFrame::zeroed();
    let mut req = SupplyControl::zeroed();

    // the waits' deadline: a timerfd that a command's wake-up leaves armed (ipc::In::wait_until)
    let mut timer = sma_os::WaitTimer::new().map_err(|e| format!("timerfd: {e}"))?;
    let mut watch = sma_runtime::AllocWatch::default();
    // from here on, small allocations (iceoryx2's per-sample Rc) come from the locked pool
    sma_os::alloc::arm_pool();
    while !sma_os::stop_requested() {
        let t_wait = sma_os::now_ns();
        let deadline = safety.next_deadline(t_wait, cur_t_sample);
        if !cmd_in.wait_until(&mut timer, deadline) {
            safety.wait_timed_out(t_wait, deadline, sma_os::now_ns());
        }
        // each command is read where it lies in shared memory (no copy on the path to the write)
        while let Some(cmd) = cmd_in.take_ref().map_err(ierr)? {
            watch.tick(stats.ticks, &health);
            if stats.ticks < sma_runtime::WARMUP_TICKS {
                health.connect();
                state_out.update_connections();
                outputs.dac.update_connections();
            }
            let recv = sma_os::now_ns();
            let inst = cmd.instance as usize;
            // owner check: the instance must exist and claim exactly its configured range
            if inst >= n_inst || [cmd.ch_begin as usize, cmd.ch_end as usize] != ranges[inst] {
                wrong_owner += 1;
                if wrong_owner == 1 {
                    eprintln!(
                        "supply-proc: rejected a command from instance {inst} claiming channels {}..{}: not its range",
                        cmd.ch_begin, cmd.ch_end
                    );
                }
                continue;
            }
            stats.gaps += sma_runtime::stats::gap(&mut last_seq_per_inst[inst], cmd.seq);
            match cur_seq {
                Some(s) if cmd.seq == s => {}
                Some(s) if cmd.seq < s => continue, // stale
                _ => {
                    if cur_seq.is_some() && !cur_done {
                        incomplete += 1;
                    }
                    cur_done = false;
                    cur_seq = Some(cmd.seq);
                    have.iter_mut().for_each(|h| *h = false);
                    cur_t_sample = cmd.t_sample_ns;
                    cur_ctrl_pub = 0;
                    cur_compute = 0;
                }
            }
            let [b, e] = ranges[inst];
            rej.merge(&cmd, b..e, &i_max, &mut merged);
            if let Some(trip) = safety.check_command(cmd.seq, b..e, &cmd.t_hat_c, &cmd.y_m) {
                outputs.zero();
                log_trip(&trip, safety.limits());
            }
            have[inst] = true;
            if cmd.t_ctrl_publish_ns >= cur_ctrl_pub {
                cur_ctrl_pub = cmd.t_ctrl_publish_ns;
                cur_compute = cmd.t_ctrl_publish_ns.saturating_sub(cmd.t_ctrl_recv_ns);
            }
            if have.iter().all(|h| *h) {
                let seq = cur_seq.unwrap_or(0);
                let allowed = safety.allows_output();
                let t_apply = if allowed {
                    outputs.write(seq, &merged, n)?
                } else {
                    outputs.zero_answer(seq);
                    sma_os::now_ns()
                };
                applied += 1;
                safety.applied(seq, t_apply);
                hops.record_apply(cur_t_sample, cur_ctrl_pub, cur_compute, recv, t_apply);
                if realtime && t_apply > cur_t_sample + period_ns {
                    stats.deadline_misses += 1;
                }
                if dump.len() + n <= dump.capacity() {
                    dump.extend(merged[..n].iter().map(|m| if allowed { *m } else { 0.0 }));
                }
                state.seq = seq;
                state.t_sample_ns = cur_t_sample;
                state.t_supply_recv_ns = recv;
                state.t_apply_ns = t_apply;
                state.fault = safety.faults().bits();
                state.rejected = rej.total() + wrong_owner;
                for ch in 0..n {
                    let a = if allowed { merged[ch] } else { 0.0 };
                    state.i_applied_a[ch] = a;
                    state.v_prog[ch] = a * cfg.rig.supply.volts_per_amp;
                }
                state_out.send(&state).map_err(ierr)?;
                stats.mark(t_apply);
                stats.ticks += 1;
                stats.worst_cycle_ns = stats.worst_cycle_ns.max(sma_os::now_ns() - recv);
                cur_done = true;
                have.iter_mut().for_each(|h| *h = false);
                if seq + 1 >= n_ticks {
                    // the run is over: stop counting (peers now leave, and iceoryx2 allocates
                    // to rebuild its connection lists), outputs to 0 A
                    watch.freeze(&health);
                    outputs.zero();
                }
            }
            // the upstream hops' histograms: after the write, off the path they measure
            hops.record_upstream(cmd.t_sample_ns, cmd.t_daq_publish_ns, cmd.t_ctrl_recv_ns, cmd.t_ctrl_publish_ns);
        }
        let now = sma_os::now_ns();
        // reset requests: clear each latched fault whose cause is gone
        while control_in.take(&mut req).map_err(ierr)? {
            if req.command != control::RESET {
                continue;
            }
            let a = safety.reset(now);
            eprintln!(
                "supply-proc: reset request {}: cleared [{}]; still latched [{}]{}",
                req.seq,
                a.cleared,
                a.latched,
                if a.refused.is_empty() { "" } else { ": its cause is still present" }
            );
            let ans = SupplyControl { seq: req.seq, command: req.command, fault: a.latched.bits(), refused: a.refused.bits(), answered: 1 };
            let _ = control_out.send(&ans);
        }
        while daq_in.take(&mut daq_frame).map_err(ierr)? {
            safety.frame_seen(daq_frame.seq);
        }
        if let Some(trip) = safety.check_watchdogs(now, cur_seq) {
            outputs.zero();
            log_trip(&trip, safety.limits());
        }
        health.tick(now, &stats, watch.base(), safety.faults().bits());
    }
    // the loop is over: what follows is shutdown (the 0 A write below reaches subscribers
    // that may have left, and iceoryx2 allocates to rebuild its connection list)
    watch.freeze(&health);
    outputs.zero();
    sma_runtime::proc::notify_stopping("supply: stopping, outputs at 0 A");
    watch.finish(&mut stats, &health);
    let faults: FaultSet = safety.faults();
    health.publish(&stats, watch.base(), faults.bits());
    if let Some(p) = &args.dump_commands {
        let bytes: Vec<u8> = dump.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(p, bytes).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    let c = safety.counts();
    let summary = Summary {
        role: "supply",
        stats,
        applied_ticks: applied,
        incomplete_ticks: incomplete,
        rejected_nonfinite: rej.nonfinite,
        clamped_negative: rej.negative,
        clamped_above_i_max: rej.above_i_max,
        rejected_wrong_owner: wrong_owner,
        watchdog_trips: c.watchdog,
        watchdog_frame_trips: c.watchdog_frames,
        over_temp_trips: c.over_temp,
        stroke_trips: c.stroke,
        resets_cleared: c.resets_cleared,
        resets_refused: c.resets_refused,
        fault: faults.bits(),
        end_to_end: Percentiles::of(&hops.end_to_end),
        end_to_end_ccdf: sma_runtime::stats::ccdf(&hops.end_to_end),
        hop_daq_publish: Percentiles::of(&hops.daq_publish),
        hop_ctrl_receive: Percentiles::of(&hops.ctrl_receive),
        hop_ctrl_compute: Percentiles::of(&hops.ctrl_compute),
        hop_supply_receive: Percentiles::of(&hops.supply_receive),
        hop_apply: Percentiles::of(&hops.apply),
        hop_transport: Percentiles::of(&hops.transport),
        histograms: hops.counts(),
        rt,
    };
    sma_runtime::proc::write_summary(args.common.summary.as_deref(), &summary);
    eprintln!(
        "supply-proc: {applied} ticks applied, {} gaps, {} deadline misses, e2e p50 {:.1} us p99 {:.1} us, rejected/clamped {}, watchdog trips {}, {} heap allocations in the loop ({} pool blocks for {} publishes); outputs at 0 A",
        stats.gaps,
        stats.deadline_misses,
        hops.end_to_end.value_at_quantile(0.5) as f64 / 1e3,
        hops.end_to_end.value_at_quantile(0.99) as f64 / 1e3,
        rej.total() + wrong_owner,
        c.watchdog,
        stats.loop_allocs,
        stats.loop_pool_allocs,
        stats.loop_publishes
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    let mut outputs = None;
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&args, &mut outputs)));
    // whatever happened: 0 A before anything else
    if let Some(o) = outputs.as_mut() {
        o.zero();
    }
    match r {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(e)) => {
            eprintln!("supply-proc: error: {e}; outputs at 0 A");
            ExitCode::from(1)
        }
        Err(_) => {
            eprintln!("supply-proc: panic; outputs at 0 A");
            ExitCode::from(101)
        }
    }
}
