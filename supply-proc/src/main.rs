//! supply-proc: the only process that drives outputs. It merges the controller instances'
//! commands per tick, validates them (finite, 0..i_max per channel, from the instance that
//! owns the channel), writes the outputs (the simulated DAC by default), stamps `t_apply`,
//! and publishes `SupplyState`. Its watchdog forces every output to 0 A when commands stop
//! and latches the fault. On every way out (end of run, SIGINT/SIGTERM, error) it writes 0 A
//! first.

use clap::Parser;
use serde::Serialize;
use shared::config::ClockMode;
use shared::ipc::{self, names, In, Out};
use shared::proc::{CommonArgs, HealthPub, LoopStats};
use shared::tick::{latency_histogram, Percentiles, Rejections};
use shared::wire::{control, fault, role, DaqFrame, SimDac, SupplyCmd, SupplyControl, SupplyState, MAX_CHANNELS};
use std::process::ExitCode;

#[global_allocator]
static A: shared::alloc::Counting = shared::alloc::Counting;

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
    /// t_sample -> the DAQ frame's publish (sampling and copy into shared memory)
    hop_daq_publish: Percentiles,
    /// DAQ publish -> the controller has the frame (a cross-process wake-up)
    hop_ctrl_receive: Percentiles,
    /// controller has the frame -> it publishes the command (the control law of one tick)
    hop_ctrl_compute: Percentiles,
    /// controller publish -> supply-proc has every instance's command (a wake-up)
    hop_supply_receive: Percentiles,
    /// supply-proc has the commands -> output written (validation, merge, write)
    hop_apply: Percentiles,
    /// t_sample -> output written, less the control work of the command the output waited
    /// for: what the pipeline itself costs (wake-ups, transport, sampling, write)
    hop_transport: Percentiles,
    /// The histograms behind these figures, as (ns, count) pairs (`smactl bench` pools runs)
    histograms: std::collections::BTreeMap<&'static str, Vec<(u64, u64)>>,
    rt: shared::rt::RtStatus,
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
        let t = ipc::now_ns();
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
    ipc::install_signal_handlers();
    let n = cfg.run.channels;
    let ranges = cfg.ctrl_ranges();
    let n_inst = ranges.len();
    let i_max: Vec<f64> = (0..n).map(|ch| cfg.law_params(ch).i_max.min(cfg.rig.supply.i_max)).collect();
    let node = ipc::node(&cfg.ipc, "supply-proc").map_err(|e| e.to_string())?;
    let cmd_in = In::<SupplyCmd>::open(&node, &cfg.ipc.service(names::SUPPLY_CMD), n_inst).map_err(|e| e.to_string())?;
    let state_out = Out::<SupplyState>::open(&node, &cfg.ipc.service(names::SUPPLY_STATE), 1).map_err(|e| e.to_string())?;
    // the DAQ frames, for the frame watchdog (subscribed before the SimDac publisher exists:
    // daq-proc starts once it sees that publisher, and must count this subscriber by then)
    let daq_in = In::<DaqFrame>::open_polled(&node, &cfg.ipc.service(names::DAQ), 1).map_err(|e| e.to_string())?;
    let dac = Out::<SimDac>::open(&node, &cfg.ipc.service(names::SIM_DAC), 1).map_err(|e| e.to_string())?;
    let control_in =
        In::<SupplyControl>::open(&node, &cfg.ipc.service(names::SUPPLY_CONTROL), CONTROL_PUBLISHERS).map_err(|e| e.to_string())?;
    let control_out = Out::<SupplyControl>::open(&node, &cfg.ipc.service(names::SUPPLY_CONTROL_REPLY), 1).map_err(|e| e.to_string())?;
    let volts_per_amp = if hw.is_some() { cfg.hw.volts_per_amp } else { cfg.rig.supply.volts_per_amp };
    *outputs_slot = Some(Outputs { dac, msg: SimDac::zeroed(), volts_per_amp, hw });
    let outputs = outputs_slot.as_mut().expect("just set");
    outputs.zero();
    let rt = shared::rt::apply(&cfg.rt.supply, "supply-proc")?;
    let mut health = HealthPub::open(&node, &cfg, "supply", role::SUPPLY, rt.fifo).map_err(|e| e.to_string())?;
    shared::proc::notify_ready(&format!("supply: {n} outputs at 0 A, waiting for {n_inst} controller instance(s)"));

    let period_ns = (1e9 / cfg.run.rate_hz).round() as u64;
    let realtime = cfg.run.clock == ClockMode::Realtime;
    let watchdog_ns =
        if realtime { cfg.pipeline.watchdog_ticks as u64 * period_ns } else { (cfg.pipeline.lockstep_timeout_s * 1e9) as u64 };
    let n_ticks = (cfg.run.duration_s * cfg.run.rate_hz).round() as u64;
    let mut dump: Vec<f64> = if args.dump_commands.is_some() { Vec::with_capacity(n_ticks as usize * n) } else { Vec::new() };

    let hist = latency_histogram;
    let (mut h_e2e, mut h_dp, mut h_cr, mut h_cc, mut h_cs, mut h_sa) = (hist(), hist(), hist(), hist(), hist(), hist());
    let mut h_tr = hist();
    let mut stats = LoopStats::default();
    let mut merged = [0.0f64; MAX_CHANNELS];
    let mut have = vec![false; n_inst];
    let mut cur_seq: Option<u64> = None;
    let mut cur_done = false;
    let mut cur_t_sample = 0u64;
    let mut cur_recv;
    let mut cur_ctrl_pub = 0u64;
    // the control work of the command that left last (the one the output waited for)
    let mut cur_compute = 0u64;
    let mut state = SupplyState::zeroed();
    state.n_channels = n as u32;
    let mut rej = Rejections::default();
    let (mut owner, mut incomplete, mut trips, mut applied) = (0u64, 0u64, 0u64, 0u64);
    let mut fault_bits = 0u32;
    let mut last_apply_ns = ipc::now_ns();
    let mut last_seq_per_inst: Vec<Option<u64>> = vec![None; n_inst];
    let mut started = false;
    // The watchdog trips on time without a complete command AND on `watchdog_ticks` periods
    // of our own waits in a row that timed out without one. Time alone is not enough on a
    // loaded machine: after the whole CPU stalls (a VM losing its vCPU for 10 ms, an SMI),
    // supply-proc has the highest priority and wakes first, before daq-proc and ctrl-proc have
    // had a chance to deliver the overdue tick; a wait that ends late counts at most the time
    // it asked for plus one fine step. Twice the time asked let one stall fill most of the
    // window, since the first wait after a command asks for 2 1/8 periods (on the
    // development VM, 2-4 ms stalls tripped it in 8 of 8 20 s runs at 2 and 5 kHz); the time
    // asked alone left the fine steps' wake-up latency uncounted (daq-proc's kill: 5.6-6.1
    // ticks to 0 A instead of 5.0-5.3). At 5 kHz holes of 1.2 and 2.4 ms still trip the
    // 5-tick (1 ms) window: size `watchdog_ticks` for the machine. A controller that hangs or dies
    // keeps our waits timing out, so it still trips after `watchdog_ticks` periods.
    let watchdog_wait_ns: u64 = if realtime { cfg.pipeline.watchdog_ticks.max(1) as u64 * period_ns } else { 1 };
    let mut silent_ns: u64 = 0;
    // what the waits behind `silent_ns` overran their credit by: our own stalls, which the
    // watchdog does not count as the controller's silence (reported when it trips)
    let mut stalled_ns: u64 = 0;
    // The frame watchdog (realtime): DAQ frames keep coming but the commands for them do not,
    // so the controller is dead or hung, not the machine stalled; trips once
    // `pipeline.watchdog_frames` frames newer than the last complete tick are out (the first
    // of them is then a period overdue), 2-3 ticks after the last output. A stall of the
    // whole machine delays the frames too, and does not trip it.
    let watchdog_frames = if realtime { cfg.pipeline.watchdog_frames as u64 } else { 0 };
    let mut daq_frame = DaqFrame::zeroed();
    let mut last_daq_seq: Option<u64> = None;
    let mut last_applied_seq: Option<u64> = None;
    let mut frame_trips = 0u64;
    // the guards' view of every channel, for trips and for deciding a reset
    let mut last_t_hat = vec![0.0f64; n];
    let mut last_y = vec![0.0f64; n];
    let (mut over_temp_trips, mut stroke_trips, mut resets_cleared, mut resets_refused) = (0u64, 0u64, 0u64, 0u64);
    let safety = cfg.safety.clone();
    let mut req = SupplyControl::zeroed();
    let wait_ns = period_ns.clamp(100_000, 10_000_000);
    // Once a wait has timed out (a command is overdue) and until the watchdog trips, wait in
    // eighths of a period: the DAQ frames are polled, not waited on (their notifications
    // would wake us at every publish, ahead of ctrl-proc), so this is how soon the frame
    // watchdog sees a frame arrive. With whole-period waits a frame published a little late
    // was seen a period later: 3.1 ticks to 0 A instead of 2.1 (2 of 20 runs on the VM).
    // Never below 100 us: each of these wake-ups re-arms the CPU's earliest timer (about
    // 20 us of CPU on the development VM with the switches), and at 10 kHz eighths of a
    // period took a third of the core from a controller that had fallen behind after a
    // stall, which then never caught up.
    let fine_ns = (period_ns / 8).max(100_000).min(wait_ns);

    // the waits' deadline: a timerfd that a command's wake-up leaves armed (ipc::In::wait_until)
    let mut timer = ipc::WaitTimer::new().map_err(|e| format!("timerfd: {e}"))?;
    let mut watch = shared::proc::AllocWatch::default();
    // from here on, small allocations (iceoryx2's per-sample Rc) come from the locked pool
    shared::alloc::arm_pool();
    while !ipc::stop_requested() {
        let t_wait = ipc::now_ns();
        let watching = realtime && fault_bits & fault::WATCHDOG == 0;
        let deadline = if watching && silent_ns > 0 {
            t_wait + fine_ns
        } else if watching && started {
            // the next command is late only a period after the next sample, and the frame
            // that trips the frame watchdog comes then: waking earlier finds nothing to do
            // and takes the CPU from ctrl-proc (a timeout there used to start the fine
            // steps in the middle of a slow tick's control work). An eighth of a period
            // later still, the deadline is after the next DAQ tick, whose timer is armed:
            // arming ours then does not reprogram the CPU's clock event (ipc::Ticker)
            (cur_t_sample + 2 * period_ns + fine_ns).max(t_wait + fine_ns)
        } else {
            t_wait + wait_ns
        };
        if !cmd_in.wait_until(&mut timer, deadline) {
            // at most what it asked for and a fine step: a wait that ended later was a stall of ours
            let step_ns = deadline.saturating_sub(t_wait);
            let waited = ipc::now_ns() - t_wait;
            let credited = waited.min(step_ns + fine_ns);
            silent_ns = silent_ns.saturating_add(credited);
            stalled_ns = stalled_ns.saturating_add(waited - credited);
        }
        // each command is read where it lies in shared memory (no copy on the path to the write)
        while let Some(cmd) = cmd_in.take_ref().map_err(|e| e.to_string())? {
            watch.tick(stats.ticks, &health);
            if stats.ticks < shared::proc::WARMUP_TICKS {
                health.connect();
                state_out.update_connections();
                outputs.dac.update_connections();
            }
            let recv = ipc::now_ns();
            let inst = cmd.instance as usize;
            // owner check: the instance must exist and claim exactly its configured range
            if inst >= n_inst || [cmd.ch_begin as usize, cmd.ch_end as usize] != ranges[inst] {
                owner += 1;
                if owner == 1 {
                    eprintln!(
                        "supply-proc: rejected a command from instance {inst} claiming channels {}..{}: not its range",
                        cmd.ch_begin, cmd.ch_end
                    );
                }
                continue;
            }
            stats.gaps += shared::tick::gap(&mut last_seq_per_inst[inst], cmd.seq);
            started = true;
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
            // the guards' per-channel pass (and its messages) only when a channel is out
            // of bounds or NaN; the common case is one branch-free sweep
            let in_bounds = safety.holds(&cmd.t_hat_c[b..e], &cmd.y_m[b..e]);
            for ch in (b..e).filter(|_| !in_bounds) {
                let (t, y) = (cmd.t_hat_c[ch], cmd.y_m[ch]);
                if fault_bits & fault::OVER_TEMP == 0 && !(t <= safety.t_hat_max_c) {
                    fault_bits |= fault::OVER_TEMP;
                    over_temp_trips += 1;
                    outputs.zero();
                    eprintln!(
                        "supply-proc: over-temperature guard: channel {ch} estimated {t:.1} C > safety.t_hat_max_c = {} at tick {}: every output at 0 A, fault latched (smactl reset clears it once every channel is below {})",
                        safety.t_hat_max_c,
                        cmd.seq,
                        safety.t_hat_max_c - safety.reset_margin_c
                    );
                }
                if fault_bits & fault::STROKE == 0 && !(y >= safety.y_min_m && y <= safety.y_max_m) {
                    fault_bits |= fault::STROKE;
                    stroke_trips += 1;
                    outputs.zero();
                    eprintln!(
                        "supply-proc: stroke-limit guard: channel {ch} measured {:.2} mm outside [{:.2}, {:.2}] mm (safety.y_min_m, y_max_m) at tick {}: every output at 0 A, fault latched",
                        y * 1e3,
                        safety.y_min_m * 1e3,
                        safety.y_max_m * 1e3,
                        cmd.seq
                    );
                }
            }
            have[inst] = true;
            cur_recv = recv;
            if cmd.t_ctrl_publish_ns >= cur_ctrl_pub {
                cur_ctrl_pub = cmd.t_ctrl_publish_ns;
                cur_compute = cmd.t_ctrl_publish_ns.saturating_sub(cmd.t_ctrl_recv_ns);
            }
            if have.iter().all(|h| *h) {
                let seq = cur_seq.unwrap_or(0);
                let t_apply = if fault_bits != 0 {
                    outputs.zero_answer(seq);
                    ipc::now_ns()
                } else {
                    outputs.write(seq, &merged, n)?
                };
                applied += 1;
                last_apply_ns = t_apply;
                last_applied_seq = Some(seq);
                silent_ns = 0;
                stalled_ns = 0;
                h_cs.saturating_record(cur_recv.saturating_sub(cur_ctrl_pub).max(1));
                h_sa.saturating_record(t_apply.saturating_sub(cur_recv).max(1));
                h_e2e.saturating_record(t_apply.saturating_sub(cur_t_sample).max(1));
                h_tr.saturating_record(t_apply.saturating_sub(cur_t_sample).saturating_sub(cur_compute).max(1));
                if realtime && t_apply > cur_t_sample + period_ns {
                    stats.deadline_misses += 1;
                }
                if dump.len() + n <= dump.capacity() {
                    for m in merged.iter().take(n) {
                        dump.push(if fault_bits != 0 { 0.0 } else { *m });
                    }
                }
                state.seq = seq;
                state.t_sample_ns = cur_t_sample;
                state.t_supply_recv_ns = cur_recv;
                state.t_apply_ns = t_apply;
                state.fault = fault_bits;
                state.rejected = rej.total() + owner;
                for ch in 0..n {
                    let a = if fault_bits != 0 { 0.0 } else { merged[ch] };
                    state.i_applied_a[ch] = a;
                    state.v_prog[ch] = a * cfg.rig.supply.volts_per_amp;
                }
                state_out.send(&state).map_err(|e| e.to_string())?;
                stats.mark(t_apply);
                stats.ticks += 1;
                stats.worst_cycle_ns = stats.worst_cycle_ns.max(ipc::now_ns() - recv);
                cur_seq = Some(seq);
                cur_done = true;
                have.iter_mut().for_each(|h| *h = false);
                if seq + 1 >= n_ticks {
                    // the run is over: stop counting (peers now leave, and iceoryx2 allocates
                    // to rebuild its connection lists), outputs to 0 A
                    watch.freeze(&health);
                    outputs.zero();
                }
            }
            // what the reset checks against, and the upstream hops' histograms: after the
            // write, off the path they measure
            last_t_hat[b..e].copy_from_slice(&cmd.t_hat_c[b..e]);
            last_y[b..e].copy_from_slice(&cmd.y_m[b..e]);
            if cmd.t_ctrl_recv_ns >= cmd.t_daq_publish_ns && cmd.t_daq_publish_ns >= cmd.t_sample_ns {
                h_dp.saturating_record((cmd.t_daq_publish_ns - cmd.t_sample_ns).max(1));
                h_cr.saturating_record((cmd.t_ctrl_recv_ns - cmd.t_daq_publish_ns).max(1));
                h_cc.saturating_record((cmd.t_ctrl_publish_ns - cmd.t_ctrl_recv_ns).max(1));
            }
        }
        let now = ipc::now_ns();
        // reset requests: clear each latched fault whose cause is gone
        while control_in.take(&mut req).map_err(|e| e.to_string())? {
            if req.command != control::RESET {
                continue;
            }
            let mut refused = 0u32;
            if fault_bits & fault::WATCHDOG != 0 && !(started && now < last_apply_ns + watchdog_ns) {
                refused |= fault::WATCHDOG; // commands are still not arriving
            }
            if fault_bits & fault::OVER_TEMP != 0 && last_t_hat.iter().any(|t| !(*t < safety.t_hat_max_c - safety.reset_margin_c)) {
                refused |= fault::OVER_TEMP;
            }
            if fault_bits & fault::STROKE != 0 && last_y.iter().any(|y| !(*y >= safety.y_min_m && *y <= safety.y_max_m)) {
                refused |= fault::STROKE;
            }
            let cleared = fault_bits & !refused & !fault::PEER_LOST;
            fault_bits &= !cleared;
            if cleared != 0 {
                resets_cleared += 1;
                silent_ns = 0;
                stalled_ns = 0;
            }
            if refused != 0 {
                resets_refused += 1;
            }
            eprintln!(
                "supply-proc: reset request {}: cleared [{}]; still latched [{}]{}",
                req.seq,
                fault::Names(cleared),
                fault::Names(fault_bits),
                if refused != 0 { ": its cause is still present" } else { "" }
            );
            let ans = SupplyControl { seq: req.seq, command: req.command, fault: fault_bits, refused, answered: 1 };
            let _ = control_out.send(&ans);
        }
        // armed once the warm-up ticks are through (iceoryx2 connects lazily, first ticks are slow)
        let armed = started && applied >= shared::proc::WARMUP_TICKS;
        while daq_in.take(&mut daq_frame).map_err(|e| e.to_string())? {
            last_daq_seq = Some(daq_frame.seq);
        }
        if let (true, Some(d), Some(a)) =
            (armed && watchdog_frames > 0 && fault_bits & fault::WATCHDOG == 0, last_daq_seq, last_applied_seq)
        {
            // and a command overdue by a period: a controller working through a backlog (the
            // first ticks, while iceoryx2 connects) is behind on frames but still answering
            if d >= a + watchdog_frames && a + 1 < n_ticks && now >= last_apply_ns + period_ns {
                fault_bits |= fault::WATCHDOG;
                trips += 1;
                frame_trips += 1;
                outputs.zero();
                eprintln!(
                    "supply-proc: watchdog: DAQ frame {d} is out but no complete command since tick {a} ({:.1} ms): every output at 0 A, fault latched",
                    (now - last_apply_ns) as f64 / 1e6
                );
            }
        }
        if armed && fault_bits & fault::WATCHDOG == 0 && now > last_apply_ns + watchdog_ns && silent_ns >= watchdog_wait_ns {
            let finished = cur_seq.map(|s| s + 1 >= n_ticks).unwrap_or(false);
            if !finished {
                fault_bits |= fault::WATCHDOG;
                trips += 1;
                outputs.zero();
                eprintln!(
                    "supply-proc: watchdog: no complete command for {:.1} ms after tick {} ({:.2} ms of it stalls of supply-proc itself, not counted as silence): every output at 0 A, fault latched",
                    (now - last_apply_ns) as f64 / 1e6,
                    cur_seq.map(|s| s as i64).unwrap_or(-1),
                    stalled_ns as f64 / 1e6
                );
            }
        }
        health.tick(now, &stats, watch.base(), fault_bits);
    }
    // the loop is over: what follows is shutdown (the 0 A write below reaches subscribers
    // that may have left, and iceoryx2 allocates to rebuild its connection list)
    watch.freeze(&health);
    outputs.zero();
    shared::proc::notify_stopping("supply: stopping, outputs at 0 A");
    watch.finish(&mut stats, &health);
    health.publish(&stats, watch.base(), fault_bits);
    if let Some(p) = &args.dump_commands {
        let mut bytes = Vec::with_capacity(dump.len() * 8);
        for v in &dump {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(p, bytes).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    let summary = Summary {
        role: "supply",
        stats,
        applied_ticks: applied,
        incomplete_ticks: incomplete,
        rejected_nonfinite: rej.nonfinite,
        clamped_negative: rej.negative,
        clamped_above_i_max: rej.above_i_max,
        rejected_wrong_owner: owner,
        watchdog_trips: trips,
        watchdog_frame_trips: frame_trips,
        over_temp_trips,
        stroke_trips,
        resets_cleared,
        resets_refused,
        fault: fault_bits,
        end_to_end: Percentiles::of(&h_e2e),
        end_to_end_ccdf: shared::tick::ccdf(&h_e2e),
        hop_daq_publish: Percentiles::of(&h_dp),
        hop_ctrl_receive: Percentiles::of(&h_cr),
        hop_ctrl_compute: Percentiles::of(&h_cc),
        hop_supply_receive: Percentiles::of(&h_cs),
        hop_apply: Percentiles::of(&h_sa),
        hop_transport: Percentiles::of(&h_tr),
        histograms: [
            ("end_to_end", &h_e2e),
            ("daq_publish", &h_dp),
            ("ctrl_receive", &h_cr),
            ("ctrl_compute", &h_cc),
            ("supply_receive", &h_cs),
            ("apply", &h_sa),
            ("transport", &h_tr),
        ]
        .into_iter()
        .map(|(k, h)| (k, shared::tick::counts(h)))
        .collect(),
        rt,
    };
    shared::proc::write_summary(args.common.summary.as_deref(), &summary);
    eprintln!(
        "supply-proc: {applied} ticks applied, {} gaps, {} deadline misses, e2e p50 {:.1} us p99 {:.1} us, rejected/clamped {}, watchdog trips {trips}, {} heap allocations in the loop ({} pool blocks for {} publishes); outputs at 0 A",
        stats.gaps,
        stats.deadline_misses,
        h_e2e.value_at_quantile(0.5) as f64 / 1e3,
        h_e2e.value_at_quantile(0.99) as f64 / 1e3,
        rej.total() + owner,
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
