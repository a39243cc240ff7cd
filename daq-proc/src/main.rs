//! daq-proc: owns time. Each tick it samples every channel (the simulated rig is the default
//! ADC backend), stamps `seq` and `t_sample`, publishes a `DaqFrame` and notifies.
//!
//! The ADC backend is the simulated rig (`hw.backend = "sim"`, the default) or a comedi
//! board (`hw.backend = "comedi"`, real time only): the same loop, the same frames.
//!
//! - `realtime`: absolute deadlines (clock_nanosleep, CLOCK_MONOTONIC, TIMER_ABSTIME). At tick
//!   k it applies the newest DAC values (supply-proc's answer to tick k-1; a late or missing
//!   answer is a deadline miss and the previous output is held), advances the rig by one
//!   period, samples, publishes.
//! - `lockstep`: samples, publishes, then waits (blocking, with a timeout) for the DAC answer
//!   to this very tick before advancing the rig: deterministic, as fast as the chain allows,
//!   and bit for bit the in-process simulation.

use clap::Parser;
use daq_proc::Source;
use serde::Serialize;
use sma_ipc::{self as ipc, In, Out};
use sma_runtime::proc::{CommonArgs, HealthPub, LoopStats};
use sma_settings::config::ClockMode;
use sma_wire::names;
use sma_wire::{role, DaqFrame, LoggerProgress, SimDac};
use std::process::ExitCode;
use std::time::Duration;

/// Sample tick `k` into the chunk the frame is sent in (no copy before the send:
/// [`ipc::Out::publish_in_place`]) and notify. Returns the frame's sample and publish stamps,
/// or the source's error (nothing is sent then).
fn sample_and_send(
    daq: &ipc::Out<DaqFrame>,
    template: &DaqFrame,
    src: &mut Source,
    k: u64,
    t_s: f64,
    flags: u32,
) -> Result<Result<(u64, u64), String>, String> {
    let mut out = Err(String::new());
    daq.publish_in_place(template, |f| {
        f.flags = flags;
        let t_sample = sma_os::now_ns();
        f.t_sample_ns = t_sample;
        if let Err(e) = src.sample(f, k, t_s) {
            out = Err(e);
            return None;
        }
        let t_publish = sma_os::now_ns();
        f.t_publish_ns = t_publish;
        out = Ok((t_sample, t_publish));
        Some(true)
    })
    .map_err(|e| e.to_string())?;
    Ok(out)
}

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "daq-proc", about = "DAQ sampling process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Serialize)]
struct Summary {
    role: &'static str,
    clock: ClockMode,
    stats: LoopStats,
    late_commands: u64,
    rt: sma_os::rt::RtStatus,
    stopped_by_signal: bool,
}

fn run() -> Result<(), String> {
    let args = Args::parse();
    let cfg = args.common.load()?;
    sma_os::install_signal_handlers();
    let n = cfg.run.channels;
    let dt = 1.0 / cfg.run.rate_hz;
    let period_ns = (1e9 / cfg.run.rate_hz).round() as u64;
    let n_ticks = (cfg.run.duration_s * cfg.run.rate_hz).round() as u64;
    let mut src = Source::open(&cfg, n)?;

    let node = ipc::node(&cfg.ipc, "daq-proc").map_err(|e| e.to_string())?;
    let n_inst = cfg.ctrl_ranges().len();
    let daq = Out::<DaqFrame>::open(&node, &cfg.ipc.service(names::DAQ), 1).map_err(|e| e.to_string())?;
    let dac = In::<SimDac>::open(&node, &cfg.ipc.service(names::SIM_DAC), 1).map_err(|e| e.to_string())?;
    let realtime = cfg.run.clock == ClockMode::Realtime;
    // lockstep flow control: wait while the logger lags (realtime never waits for it)
    let progress = if cfg.pipeline.logger && !realtime {
        Some(In::<LoggerProgress>::open(&node, &cfg.ipc.service(names::LOGGER_PROGRESS), 1).map_err(|e| e.to_string())?)
    } else {
        None
    };
    let rt = sma_os::rt::apply(&cfg.rt.daq, "daq-proc")?;
    let mut health = HealthPub::open(&node, &cfg, "daq", role::DAQ, rt.fifo).map_err(|e| e.to_string())?;

    // peers: every controller instance, supply-proc (its frame watchdog) and the logger
    // subscribed, supply-proc publishing
    let want_subs = n_inst + 1 + cfg.pipeline.logger as usize;
    let ok = sma_runtime::proc::wait_for(cfg.pipeline.peer_timeout_s, || daq.subscribers() >= want_subs && dac.publishers() >= 1);
    if !ok {
        if sma_os::stop_requested() {
            return Ok(());
        }
        return Err(format!(
            "missing peer: service `{}` has {} of {} subscribers (ctrl-proc x{}{}) and service `{}` has {} publisher(s) (supply-proc) after {} s",
            daq.name(),
            daq.subscribers(),
            want_subs,
            n_inst,
            if cfg.pipeline.logger { " + logger-proc" } else { "" },
            dac.name(),
            dac.publishers(),
            cfg.pipeline.peer_timeout_s
        ));
    }
    daq.update_connections();
    std::thread::sleep(Duration::from_millis(20));
    sma_runtime::proc::notify_ready(&format!("daq: {n} channels at {} Hz, {:?} clock, peers up", cfg.run.rate_hz, cfg.run.clock));

    // what every frame starts from; sampling fills in the rest of each (sample_and_send)
    let frame = DaqFrame { n_channels: n as u32, ..DaqFrame::zeroed() };
    let mut d = SimDac::zeroed();
    let mut stats = LoopStats::default();
    let mut late = 0u64;
    let lockstep_timeout = Duration::from_secs_f64(cfg.pipeline.lockstep_timeout_s);
    let mut error: Option<String> = None;

    let mut watch = sma_runtime::proc::AllocWatch::default();
    // from here on, small allocations (iceoryx2's per-sample Rc) come from the locked pool
    sma_os::alloc::arm_pool();
    // on the grid of whole periods of CLOCK_MONOTONIC (another loop can then tick a known
    // fraction of a period apart: smactl bench --interleave)
    let t0 = sma_os::grid_tick(sma_os::now_ns() + 5 * period_ns, period_ns, 0);
    let mut ticker = sma_os::Ticker::new(t0, period_ns).map_err(|e| format!("timerfd: {e}"))?;
    let mut last_dac_seq: Option<u64> = None;
    let mut prog = LoggerProgress::zeroed();
    let mut logger_seq = 0u64;
    for k in 0..n_ticks {
        if sma_os::stop_requested() {
            break;
        }
        watch.tick(k, &health);
        if k < sma_runtime::proc::WARMUP_TICKS {
            health.connect();
            daq.update_connections();
        }
        let (t_sample, t_publish): (u64, u64);
        if realtime {
            let deadline = ticker.wait(k);
            let wake = sma_os::now_ns();
            // newest DAC answer
            while dac.take(&mut d).map_err(|e| e.to_string())? {
                last_dac_seq = Some(d.seq);
                src.set_dac(&d, n);
            }
            dac.release_taken();
            let mut flags = 0;
            if k > 0 && last_dac_seq != Some(k - 1) {
                late += 1;
                flags = 1;
            }
            if k > 0 {
                src.advance(dt);
            }
            match sample_and_send(&daq, &frame, &mut src, k, k as f64 * dt, flags)? {
                Ok(t) => (t_sample, t_publish) = t,
                Err(e) => {
                    // no frame: supply-proc's watchdog takes every output to 0 A
                    error = Some(format!("tick {k}: {e}"));
                    break;
                }
            }
            let end = sma_os::now_ns();
            stats.worst_cycle_ns = stats.worst_cycle_ns.max(end - wake);
            // late when the frame left after its period: not when the send returned, which
            // on a shared core is after ctrl-proc and supply-proc have run (they preempt us
            // at the notification), so that at 10 kHz every tick counted as a miss
            if t_publish > deadline + period_ns {
                stats.deadline_misses += 1;
            }
        } else {
            if let Some(p) = &progress {
                // at most LAG frames ahead of the logger (its queues hold BUFFER)
                const LAG: u64 = 64;
                let give_up = sma_os::now_ns() + lockstep_timeout.as_nanos() as u64;
                while k > logger_seq + LAG {
                    while p.take(&mut prog).map_err(|e| e.to_string())? {
                        logger_seq = logger_seq.max(prog.daq_seq);
                    }
                    let now = sma_os::now_ns();
                    if k <= logger_seq + LAG || now >= give_up || sma_os::stop_requested() || p.publishers() == 0 {
                        break; // a logger that stopped answering costs the recording, not the run
                    }
                    p.wait(Duration::from_nanos((give_up - now).min(10_000_000)));
                }
            }
            (t_sample, t_publish) = sample_and_send(&daq, &frame, &mut src, k, k as f64 * dt, 0)??;
            // the answer to this tick, within the lockstep timeout
            let mut got = false;
            let give_up = t_publish + lockstep_timeout.as_nanos() as u64;
            loop {
                while dac.take(&mut d).map_err(|e| e.to_string())? {
                    if d.seq == k {
                        got = true;
                    }
                }
                if got || sma_os::stop_requested() {
                    break;
                }
                let now = sma_os::now_ns();
                if now >= give_up {
                    error = Some(format!(
                        "lockstep: no answer to tick {k} on service `{}` within {} s (supply-proc or ctrl-proc stopped?)",
                        dac.name(),
                        cfg.pipeline.lockstep_timeout_s
                    ));
                    break;
                }
                dac.wait(Duration::from_nanos(give_up - now));
            }
            if !got {
                break;
            }
            src.set_dac(&d, n);
            src.advance(dt);
            stats.worst_cycle_ns = stats.worst_cycle_ns.max(sma_os::now_ns() - t_sample);
        }
        stats.mark(t_sample);
        stats.ticks += 1;
        health.tick(t_publish, &stats, watch.base(), 0);
    }
    // the loop is over: shutdown's own allocations (sd_notify, iceoryx2 tearing down
    // connections) are not the loop's
    watch.freeze(&health);
    sma_runtime::proc::notify_stopping("daq: stopping");
    watch.finish(&mut stats, &health);
    health.publish(&stats, watch.base(), 0);
    let summary =
        Summary { role: "daq", clock: cfg.run.clock, stats, late_commands: late, rt, stopped_by_signal: sma_os::stop_requested() };
    sma_runtime::proc::write_summary(args.common.summary.as_deref(), &summary);
    eprintln!(
        "daq-proc: {} ticks, {} deadline misses, {} late commands, worst cycle {:.1} us, {} heap allocations in the loop ({} pool blocks for {} publishes)",
        stats.ticks,
        stats.deadline_misses,
        late,
        stats.worst_cycle_ns as f64 / 1e3,
        stats.loop_allocs,
        stats.loop_pool_allocs,
        stats.loop_publishes
    );
    match error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

fn main() -> ExitCode {
    sma_runtime::proc::exit_with("daq-proc", run())
}
