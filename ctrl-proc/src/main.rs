//! ctrl-proc: one instance owns a channel range. It blocks on the DAQ event (with a
//! deadline, never spinning), runs each owned channel's controller step from the control
//! library, and publishes `SupplyCmd` and `CtrlState` with the DAQ `seq` and `t_sample`.

use clap::Parser;
use ctrl_proc::tick::{ChannelFigures, CtrlTick};
use serde::Serialize;
use sma_ipc::{self as ipc, In, Out};
use sma_runtime::proc::{CommonArgs, HealthPub, LoopStats};
use sma_settings::config::ClockMode;
use sma_wire::names;
use sma_wire::{role, CtrlState, DaqFrame, SupplyCmd};
use std::process::ExitCode;
use std::time::Duration;

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "ctrl-proc", about = "Per-channel adaptive controller process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Which `pipeline.ctrl_instances` entry this process runs (0 when there is one).
    #[arg(long, default_value_t = 0)]
    instance: usize,
    /// Keep each owned channel's adapted KP model in DIR/model-<ch>.json: loaded at start-up
    /// when present (a warm start), saved every `pipeline.model_save_s` and when stopping.
    #[arg(long)]
    save_models: Option<std::path::PathBuf>,
}

#[derive(Serialize)]
struct Summary {
    role: &'static str,
    instance: usize,
    channels: [usize; 2],
    stats: LoopStats,
    compute_p50_ns: u64,
    compute_max_ns: u64,
    figures: Vec<ChannelFigures>,
    rt: sma_os::rt::RtStatus,
}

fn run() -> Result<(), String> {
    let args = Args::parse();
    let cfg = args.common.load()?;
    sma_os::install_signal_handlers();
    let ranges = cfg.ctrl_ranges();
    let [b, e] = *ranges.get(args.instance).ok_or_else(|| {
        format!("--instance {}: the config has {} controller instance(s) (pipeline.ctrl_instances)", args.instance, ranges.len())
    })?;
    let mut work = CtrlTick::new(&cfg, b..e)?;
    // warm start from the last checkpoint, channel by channel; a bad file is named and set
    // aside, and that channel starts as the config says
    let mut saver = None;
    let handoff = std::sync::Arc::new(ctrl_proc::checkpoint::Handoff::new(work.weight_count()));
    let saver_stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    if let Some(dir) = &args.save_models {
        std::fs::create_dir_all(dir).map_err(|e| format!("--save-models {}: {e}", dir.display()))?;
        let mut warm = Vec::new();
        for ch in b..e {
            let template = work.controllers()[ch - b].model().clone();
            match ctrl_proc::checkpoint::load(dir, ch, &template) {
                ctrl_proc::checkpoint::Saved::None => {}
                ctrl_proc::checkpoint::Saved::Model(m) => {
                    work.warm_start(ch, m)?;
                    warm.push(ch);
                }
                ctrl_proc::checkpoint::Saved::Bad(why) => {
                    eprintln!("ctrl-proc: channel {ch}: not warm-started: {why} (moved aside to .bad)");
                }
            }
        }
        if !warm.is_empty() {
            eprintln!(
                "ctrl-proc: warm start: {} of {} channels ({}..={}) from the checkpoints in {}",
                warm.len(),
                e - b,
                warm[0],
                warm[warm.len() - 1],
                dir.display()
            );
        }
        let templates = work.controllers().iter().map(|c| sma_law::model_file::ModelFile::from_model(c.model())).collect();
        // spawned before the real-time settings, so it runs SCHED_OTHER on any CPU
        let every = std::time::Duration::from_secs_f64(cfg.pipeline.model_save_s);
        saver = Some(
            ctrl_proc::checkpoint::spawn_saver(dir.clone(), b, templates, handoff.clone(), every, saver_stop.clone())
                .map_err(|e| format!("model saver thread: {e}"))?,
        );
    }

    let name = format!("ctrl-proc-{}", args.instance);
    let node = ipc::node(&cfg.ipc, &name).map_err(|e| e.to_string())?;
    let n_inst = ranges.len();
    let daq = In::<DaqFrame>::open(&node, &cfg.ipc.service(names::DAQ), 1).map_err(|e| e.to_string())?;
    let cmd_out = Out::<SupplyCmd>::open(&node, &cfg.ipc.service(names::SUPPLY_CMD), n_inst).map_err(|e| e.to_string())?;
    let state_out = Out::<CtrlState>::open(&node, &cfg.ipc.service(names::CTRL_STATE), n_inst).map_err(|e| e.to_string())?;
    let rt = sma_os::rt::apply(&cfg.rt.ctrl_of(args.instance), &name)?;
    let mut health = HealthPub::open(&node, &cfg, &format!("ctrl{}", args.instance), role::CTRL, rt.fifo).map_err(|e| e.to_string())?;

    // supply-proc (and the logger) must hear the commands before the first frame arrives
    let want = 1 + cfg.pipeline.logger as usize;
    if !sma_runtime::proc::wait_for(cfg.pipeline.peer_timeout_s, || cmd_out.subscribers() >= want) {
        if sma_os::stop_requested() {
            return Ok(());
        }
        return Err(format!(
            "missing peer: service `{}` has {} of {want} subscribers (supply-proc{}) after {} s",
            cmd_out.name(),
            cmd_out.subscribers(),
            if cfg.pipeline.logger { ", logger-proc" } else { "" },
            cfg.pipeline.peer_timeout_s
        ));
    }
    cmd_out.update_connections();
    state_out.update_connections();
    sma_runtime::proc::notify_ready(&format!("{name}: channels {b}..{e}, supply-proc connected"));

    let period_ns = (1e9 / cfg.run.rate_hz).round() as u64;
    let n_ticks = (cfg.run.duration_s * cfg.run.rate_hz).round() as u64;
    let realtime = cfg.run.clock == ClockMode::Realtime;
    // what every command starts from; the law fills in the rest of each (Out::publish_in_place)
    let mut cmd = SupplyCmd::zeroed();
    cmd.instance = args.instance as u32;
    cmd.ch_begin = b as u32;
    cmd.ch_end = e as u32;
    let mut st = CtrlState::zeroed();
    st.instance = args.instance as u32;
    st.ch_begin = b as u32;
    st.ch_end = e as u32;
    let mut stats = LoopStats::default();
    let mut last_seq: Option<u64> = None;
    let mut compute = sma_runtime::stats::latency_histogram();
    let idle_limit = Duration::from_secs_f64(cfg.pipeline.peer_timeout_s);
    // a lost wake-up must cost at most one period in realtime
    let wait_step = if realtime { Duration::from_nanos(period_ns.max(100_000)) } else { Duration::from_millis(100) };
    let mut idle = Duration::ZERO;

    let mut watch = sma_runtime::proc::AllocWatch::default();
    // from here on, small allocations (iceoryx2's per-sample Rc) come from the locked pool
    sma_os::alloc::arm_pool();
    let mut next_due = 0u64;
    // the waits' deadline: a timerfd that a frame's wake-up leaves armed (ipc::In::wait_until)
    let mut timer = sma_os::WaitTimer::new().map_err(|e| format!("timerfd: {e}"))?;
    while !sma_os::stop_requested() {
        // in realtime the wait ends half a period after the frame after next is due: never
        // in phase with a frame (a timeout there would delay the frame's wake-up), and
        // after the DAQ tick whose timer is armed, so that arming it does not reprogram the
        // CPU's clock event (sma_os::Ticker); a lost wake-up costs at most 1.5 periods
        let now = sma_os::now_ns();
        let step = if realtime && next_due > now { Duration::from_nanos(next_due - now) } else { wait_step };
        if !daq.wait_until(&mut timer, now + step.as_nanos() as u64) {
            // no frame: fall through to a receive anyway (a lost wake-up must not stall us)
            idle += step;
        }
        // each frame is read where it lies in shared memory (no copy before the law's work)
        while let Some(frame) = daq.take_ref().map_err(|e| e.to_string())? {
            idle = Duration::ZERO;
            watch.tick(stats.ticks, &health);
            if stats.ticks < sma_runtime::proc::WARMUP_TICKS {
                health.connect();
                cmd_out.update_connections();
                state_out.update_connections();
            }
            let t_recv = sma_os::now_ns();
            stats.gaps += sma_runtime::stats::gap(&mut last_seq, frame.seq);
            next_due = frame.t_sample_ns + 2 * period_ns + period_ns / 2;
            // the law writes the command straight into the chunk it is sent in
            let mut t_pub = 0;
            let mut last = true;
            cmd_out
                .publish_in_place(&cmd, |c| {
                    work.step(&frame, c, &mut st);
                    c.t_ctrl_recv_ns = t_recv;
                    t_pub = sma_os::now_ns();
                    c.t_ctrl_publish_ns = t_pub;
                    // working through a backlog (after a stall), only the newest command
                    // wakes supply-proc: woken for each one it took the CPU from this
                    // catch-up, and at 10 kHz the backlog then never cleared; it takes and applies every command in order when it wakes.
                    // A frame sampled less than half a period ago has no successor yet
                    // (daq-proc samples once per period), so the backlog probe (on the
                    // command's path) is skipped for it; a wrong guess
                    // costs supply-proc one early wake-up, no command
                    let fresh = realtime && t_pub < frame.t_sample_ns + period_ns / 2;
                    last = fresh || !daq.pending();
                    Some(last)
                })
                .map_err(|e| e.to_string())?;
            let c_ns = t_pub - t_recv;
            st.compute_ns = c_ns;
            state_out.publish(&st, last).map_err(|e| e.to_string())?;
            compute.saturating_record(c_ns.max(1));
            let done = sma_os::now_ns();
            stats.mark(t_recv);
            stats.ticks += 1;
            stats.worst_cycle_ns = stats.worst_cycle_ns.max(done - t_recv);
            // late when the command left after the frame's period (the sends return after
            // supply-proc, which preempts us at the notification, has applied it)
            if realtime && t_pub > frame.t_sample_ns + period_ns {
                stats.deadline_misses += 1;
            }
            health.tick(done, &stats, watch.base(), 0);
            handoff.offer(|buf| work.weights_into(buf));
            if frame.seq + 1 >= n_ticks {
                // the run's last frame: stop counting; stay up until stopped (leaving now
                // would make supply-proc tear down our connection while it may still be
                // waiting for another instance's last command)
                watch.freeze(&health);
            }
        }
        if idle >= idle_limit && daq.publishers() == 0 {
            break;
        }
    }
    // the loop is over: shutdown's own allocations (sd_notify, iceoryx2 tearing down
    // connections) are not the loop's
    watch.freeze(&health);
    sma_runtime::proc::notify_stopping(&format!("{name}: stopping"));
    watch.finish(&mut stats, &health);
    health.publish(&stats, watch.base(), 0);

    saver_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(t) = saver {
        let _ = t.join();
    }
    if let Some(dir) = &args.save_models {
        for (i, c) in work.controllers().iter().enumerate() {
            let mf = sma_law::model_file::ModelFile::from_model(c.model());
            ctrl_proc::checkpoint::write_model(&ctrl_proc::checkpoint::path(dir, b + i), &mf)?;
        }
    }
    let figures = work.figures();
    let summary = Summary {
        role: "ctrl",
        instance: args.instance,
        channels: [b, e],
        stats,
        compute_p50_ns: compute.value_at_quantile(0.5),
        compute_max_ns: compute.max(),
        figures,
        rt,
    };
    sma_runtime::proc::write_summary(args.common.summary.as_deref(), &summary);
    eprintln!(
        "{name}: channels {b}..{e}, {} frames, {} gaps, {} deadline misses, compute p50 {:.1} us, {} heap allocations in the loop ({} pool blocks for {} publishes)",
        stats.ticks,
        stats.gaps,
        stats.deadline_misses,
        compute.value_at_quantile(0.5) as f64 / 1e3,
        stats.loop_allocs,
        stats.loop_pool_allocs,
        stats.loop_publishes
    );
    Ok(())
}

fn main() -> ExitCode {
    sma_runtime::proc::exit_with("ctrl-proc", run())
}
