//! logger-proc: subscribes to every service and records it to MCAP, never holding the loop
//! back. In realtime it polls its subscribers every few milliseconds (no publisher wakes
//! it) and copies the samples into batches a writer thread compresses and writes
//! (`sma_recorder::batch`); a writer that falls behind costs counted drops, never
//! back-pressure. In lockstep it keeps pace with daq-proc frame by frame and publishes its
//! progress, so daq-proc never runs more than the queues hold ahead of it. Every sample is
//! accounted for by `seq`.

use serde::Serialize;
use sma_ipc::{Publisher, Subscriber, Transport};
use sma_os::rt::{RtConfig, RtStatus};
use sma_recorder::batch::{self, Handoff, WriterEnds, WriterSettings};
use sma_runtime::{LoopStats, Process, Stage, StageError, Tick, Turn};
use sma_settings::{ClockMode, Config};
use sma_tap::{Account, Tap, TapSpec};
use sma_wire::{names, role, LoggerProgress};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

/// How often the realtime receive loop drains its subscribers. Their queues hold
/// `ipc.queue_s` of samples (0.1 s by default) and at least 256 (`ipc::queue_depth_for`),
/// so 5 ms leaves a 20x margin by default; waking on every
/// DAQ frame instead cost the logger about 40 % of a core at 10 kHz (top, 64 channels).
const POLL_NS: u64 = 5_000_000;

/// What logger-proc reports when it stops.
#[derive(Serialize)]
pub struct Summary {
    role: &'static str,
    stats: LoopStats,
    services: Vec<Account>,
    record: Option<String>,
    /// Files written (more than one with logger.rotate_mb / rotate_s).
    segments: u32,
    recorded_messages: u64,
    backlog_drops: u64,
    rt: RtStatus,
}

/// logger-proc, as the runtime starts it.
pub struct LoggerProcess {
    /// Record every sample of every service to this MCAP file.
    pub record: Option<PathBuf>,
}

type Writer = std::thread::JoinHandle<Result<(sma_recorder::Recorder, u64, u32), String>>;

/// What the recording's writer thread is started with: the file, the run's metadata, the
/// health topics, its settings and its ends of the hand-off.
type PendingWriter = (PathBuf, BTreeMap<String, String>, Vec<String>, WriterSettings, WriterEnds);

/// The recording stage over transport `T`.
pub struct LoggerStage<T: Transport> {
    lockstep: bool,
    rt: RtConfig,
    n_ticks: u64,
    tap: Tap<T>,
    progress_out: T::Pub<LoggerProgress>,
    progress: LoggerProgress,
    handoff: Option<Handoff>,
    /// The writer's settings until its thread starts (at the first turn, after the
    /// real-time setup, so it shares the logger's CPUs but never its priority).
    pending_writer: Option<PendingWriter>,
    writer: Option<Writer>,
    record_path: Option<PathBuf>,
    grid: sma_tap::PollGrid,
}

/// A restarted logger never overwrites the recording of the run before: it starts a new
/// file beside it (the old one stays readable; `smactl recover` mends it if it was cut).
fn fresh_path(p: &std::path::Path) -> PathBuf {
    if !p.exists() {
        return p.to_path_buf();
    }
    let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let ext = p.extension().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mcap".into());
    let fresh = (1..).map(|n| p.with_file_name(format!("{stem}-r{n}.{ext}"))).find(|c| !c.exists()).expect("a free name");
    eprintln!("logger-proc: {} exists: recording to {}", p.display(), fresh.display());
    fresh
}

/// Refuse to start a run whose recording could not be written: the writer opens the file
/// only once the pipeline runs, and a run that cannot be recorded must not start unrecorded.
/// A probe file beside it is created and removed, so nothing is left when it can.
fn writable_dir(p: &std::path::Path) -> Result<(), StageError> {
    let dir = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let probe = dir.join(format!(".{name}.probe-{}", std::process::id()));
    std::fs::File::create(&probe).map_err(|e| StageError::Stage(format!("--record {}: cannot write there: {e}", p.display())))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

impl Process for LoggerProcess {
    type Stage<T: Transport> = LoggerStage<T>;

    fn node_name(&self) -> String {
        "logger-proc".into()
    }

    fn open<T: Transport>(self, cfg: &Config, tp: &T) -> Result<LoggerStage<T>, StageError> {
        // every port is polled (no waits, so no publisher wakes the logger), except the
        // DAQ frames in lockstep, where the logger keeps pace with daq-proc frame by frame
        let lockstep = cfg.run.clock == ClockMode::Lockstep;
        let sim = cfg.simulated() && cfg.logger.record_truth;
        // before the tap: its DAQ subscription, last, is what lets daq-proc start
        let progress_out = tp.publisher::<LoggerProgress>(&cfg.ipc.service(names::LOGGER_PROGRESS), 1)?;
        let spec = TapSpec { daq_wakes: lockstep, truth: sim, health_leaves: TapSpec::loop_health_leaves(cfg) };
        let tap = Tap::open(cfg, tp, &spec)?;
        let record_path = self.record.as_deref().map(fresh_path);
        if let Some(p) = &record_path {
            writable_dir(p)?;
        }
        // lockstep has no deadline to protect: the hand-off to the writer may wait
        let (handoff, ends) = Handoff::new(record_path.as_ref().map(|_| cfg.logger.buffer_mb), lockstep);
        let pending_writer = record_path.as_ref().map(|p| {
            let ws = WriterSettings {
                channels: cfg.run.channels,
                rate_hz: cfg.run.rate_hz,
                overview_hz: cfg.logger.overview_hz,
                rotate_bytes: (cfg.logger.rotate_mb * 1e6) as u64,
                rotate_s: cfg.logger.rotate_s,
                zstd_level: cfg.logger.zstd_level,
                sim_truth: sim,
            };
            (p.clone(), sma_tap::run_metadata(cfg), tap.health_topics().to_vec(), ws, ends)
        });
        Ok(LoggerStage {
            lockstep,
            rt: cfg.rt.logger.clone(),
            n_ticks: (cfg.run.duration_s * cfg.run.rate_hz).round() as u64,
            tap,
            progress_out,
            progress: LoggerProgress::zeroed(),
            handoff: Some(handoff),
            pending_writer,
            writer: None,
            record_path,
            grid: sma_tap::PollGrid::new(POLL_NS),
        })
    }
}

impl<T: Transport> LoggerStage<T> {
    /// Drain every topic into the batches; returns the DAQ frames taken.
    fn drain(&mut self) -> Result<u64, StageError> {
        let Some(ho) = self.handoff.as_mut() else { return Ok(0) };
        let got = self.tap.drain(ho, sma_os::now_ns())?;
        if let Some(seq) = self.tap.last_daq_seq() {
            self.progress.daq_seq = seq;
        }
        Ok(got)
    }
}

impl<T: Transport> Stage<T> for LoggerStage<T> {
    type Summary = Summary;

    fn name(&self) -> String {
        "logger-proc".into()
    }

    fn health_id(&self) -> (String, u32) {
        ("logger".into(), role::LOGGER)
    }

    fn rt_config(&self, _cfg: &Config) -> RtConfig {
        self.rt.clone()
    }

    fn connected(&mut self) -> String {
        "logger: subscribed to every service".into()
    }

    fn turn(&mut self, t: &mut Tick<'_, T>) -> Result<Turn, StageError> {
        if let Some((p, meta, ht, ws, ends)) = self.pending_writer.take() {
            let w = std::thread::Builder::new()
                .name("mcap-writer".into())
                .spawn(move || {
                    // the receive loop must win the CPU against compression: lag here lands in the batches
                    // (and, past the pool, in counted drops), never in lost samples upstream. The writer
                    // never runs under SCHED_FIFO, even when `[rt.logger]` gives the receive loop a priority
                    // (it computes for as long as there is data: it must not hold a core).
                    // compression and file I/O allocate: they are not the receive loop's
                    sma_os::alloc::exempt_this_thread();
                    // SAFETY: sched_setscheduler and setpriority on our own thread id, with a param we own.
                    unsafe {
                        let tid = nix::libc::syscall(nix::libc::SYS_gettid) as nix::libc::pid_t;
                        let param = nix::libc::sched_param { sched_priority: 0 };
                        nix::libc::sched_setscheduler(tid, nix::libc::SCHED_OTHER, &param);
                        nix::libc::setpriority(nix::libc::PRIO_PROCESS, tid as nix::libc::id_t, 10);
                    }
                    batch::write_batches(p, meta, ht, ws, ends)
                })
                .map_err(|e| StageError::Stage(format!("the MCAP writer thread: {e}")))?;
            self.writer = Some(w);
        }
        if self.lockstep {
            self.tap.daq().wait_until(t.timer, sma_os::now_ns() + 50_000_000);
        } else {
            self.grid.sleep();
        }
        t.warm_up();
        let got = match self.handoff.as_mut() {
            Some(ho) => self.tap.poll(ho, t.stats)?,
            None => 0,
        };
        if let Some(seq) = self.tap.last_daq_seq() {
            self.progress.daq_seq = seq;
        }
        if t.stats.ticks >= self.n_ticks {
            // the run's last frame is in: stop counting (its peers now leave, and iceoryx2
            // allocates to rebuild its connection lists)
            t.freeze();
        }
        if got > 0 {
            let _ = self.progress_out.send(&self.progress);
        }
        t.stats.gaps = self.tap.gaps();
        t.health(sma_os::now_ns(), 0);
        Ok(Turn::Go)
    }

    fn finish(&mut self, mut stats: LoopStats, rt: RtStatus) -> Result<Summary, StageError> {
        // the last samples of the run
        std::thread::sleep(Duration::from_millis(50));
        stats.ticks += self.drain()?;
        stats.gaps = self.tap.gaps();
        let acc = self.tap.accounts();
        // the rest goes to the writer, which then sees its input close
        let drops = self.handoff.take().map(Handoff::finish).unwrap_or(0);
        let (mut recorded, mut segments) = (0, 0u32);
        if let Some(w) = self.writer.take() {
            let (mut rec, n, segs) =
                w.join().map_err(|_| StageError::Stage("the MCAP writer thread panicked".into()))?.map_err(StageError::Stage)?;
            (recorded, segments) = (n, segs);
            // the logger's accounting goes into the file too
            let mut m = BTreeMap::new();
            for a in &acc {
                m.insert(format!("{} samples", a.service), a.samples.to_string());
                m.insert(format!("{} gaps", a.service), a.gaps.to_string());
            }
            m.insert("backlog drops".to_string(), drops.to_string());
            rec.metadata("logger_accounts", m).map_err(|e| StageError::Stage(e.to_string()))?;
            rec.finish().map_err(|e| StageError::Stage(e.to_string()))?;
        }
        let line: Vec<String> = acc.iter().take(5).map(|a| format!("{} {} samples/{} gaps", a.service, a.samples, a.gaps)).collect();
        eprintln!(
            "logger-proc: {}; {} heap allocations in the loop ({} pool blocks for {} publishes)",
            line.join(", "),
            stats.loop_allocs,
            stats.loop_pool_allocs,
            stats.loop_publishes
        );
        Ok(Summary {
            role: "logger",
            stats,
            services: acc,
            record: self.record_path.as_ref().map(|p| p.display().to_string()),
            segments,
            recorded_messages: recorded,
            backlog_drops: drops,
            rt,
        })
    }
}
