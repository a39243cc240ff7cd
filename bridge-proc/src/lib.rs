//! bridge-proc: the live view of a running pipeline, for Foxglove (a WebSocket server) and
//! for other hosts (a Zenoh session), never holding the loop back.
//!
//! The stage's loop runs under SCHED_OTHER: every few milliseconds it drains every service
//! through a tap (polled subscribers: no publisher ever waits for or wakes the bridge) into
//! bounded batches, which a serving thread turns into Foxglove messages and Zenoh samples.
//! Whatever is slow downstream (a client, the network, this process itself) costs counted
//! samples: the services' safe overflow drops a lagging subscriber's oldest samples (gaps,
//! by seq), a full batch pool drops and counts the newest, and each Foxglove client's and
//! Zenoh's own queues drop beyond their bounds. Killing the bridge costs the loop nothing.

pub mod commands;
pub mod fox;
pub mod serve;
pub mod zen;

use serde::Serialize;
use sma_ipc::Transport;
use sma_os::rt::{RtConfig, RtStatus};
use sma_recorder::batch::Handoff;
use sma_recorder::Overview;
use sma_runtime::{LoopStats, Process, Stage, StageError, Tick, Turn};
use sma_settings::Config;
use sma_tap::{Account, Tap, TapSpec};
use sma_wire::role;

/// How often the loop drains the services: their queues hold at least 256 samples
/// (`ipc::queue_depth_for`), 25 ms at 10 kHz, so 5 ms leaves a fivefold margin.
const POLL_NS: u64 = 5_000_000;

/// How old a batch may get before the serving thread has it: what a live view lags by at
/// most, beyond the poll.
const LIVE_BATCH_AGE_NS: u64 = 20_000_000;

/// What bridge-proc reports when it stops.
#[derive(Serialize)]
pub struct Summary {
    role: &'static str,
    stats: LoopStats,
    services: Vec<Account>,
    /// Samples dropped because the serving thread was too far behind (the batch pool full).
    queue_drops: u64,
    served: serve::ServeReport,
    foxglove: Option<String>,
    zenoh_listen: Vec<String>,
    rig: String,
    rt: RtStatus,
}

/// bridge-proc, as the runtime starts it.
pub struct BridgeProcess;

type Server = std::thread::JoinHandle<Result<serve::ServeReport, String>>;

/// The bridge's stage over transport `T`.
pub struct BridgeStage<T: Transport> {
    rt: RtConfig,
    tap: Tap<T>,
    handoff: Option<Handoff>,
    server: Option<Server>,
    /// The serving threads still have to be moved onto the bridge's CPUs (after the
    /// runtime's real-time setup, which pins only the loop's thread).
    spread_cpus: bool,
    grid: sma_tap::PollGrid,
    foxglove: Option<String>,
    zenoh_listen: Vec<String>,
    rig: String,
    commands: Option<commands::Commands>,
}

/// Pin every thread of this process to the calling thread's CPUs (the engines' runtimes
/// started their threads before the loop's thread was pinned).
fn spread_affinity() -> Result<(), String> {
    use nix::sched::{sched_getaffinity, sched_setaffinity};
    use nix::unistd::Pid;
    let set = sched_getaffinity(Pid::from_raw(0)).map_err(|e| format!("sched_getaffinity: {e}"))?;
    let tasks = std::fs::read_dir("/proc/self/task").map_err(|e| format!("/proc/self/task: {e}"))?;
    for t in tasks.flatten() {
        if let Some(tid) = t.file_name().to_str().and_then(|s| s.parse::<i32>().ok()) {
            // a thread that has just exited is no error
            let _ = sched_setaffinity(Pid::from_raw(tid), &set);
        }
    }
    Ok(())
}

impl Process for BridgeProcess {
    type Stage<T: Transport> = BridgeStage<T>;

    fn node_name(&self) -> String {
        "bridge-proc".into()
    }

    fn open<T: Transport>(self, cfg: &Config, tp: &T) -> Result<BridgeStage<T>, StageError> {
        // the network engines' threads allocate as they please; the counts are the loop's
        sma_os::alloc::count_only_this_thread();
        let live = &cfg.live;
        // the servers first: a port in use ends the start here, before the bridge's DAQ
        // subscription lets daq-proc start a run that would not be served
        let truth = cfg.simulated() && cfg.pipeline.logger && cfg.logger.record_truth;
        let mut leaves = TapSpec::loop_health_leaves(cfg);
        if cfg.pipeline.logger {
            leaves.push("logger".into());
        }
        let health_topics: Vec<String> = leaves.iter().map(|l| format!("/health/{l}")).collect();
        let topics = sma_live::catalogue(cfg.run.channels, &health_topics, truth);
        let fox = if live.foxglove.is_empty() {
            None
        } else {
            Some(fox::Fox::start(&live.foxglove, live.client_backlog, &format!("sma {}", live.rig), &topics)?)
        };
        let zcfg = zen::session_config(&live.zenoh_listen, &live.zenoh_connect, live.scouting)?;
        let mut meta = sma_tap::run_metadata(cfg);
        meta.insert("rig".into(), live.rig.clone());
        let meta = serde_json::to_vec(&meta).map_err(|e| StageError::Stage(format!("metadata: {e}")))?;
        let zen = zen::Zen::start(zcfg, &live.rig, &topics, meta)?;
        let commands = commands::Commands::start(
            zen.session(),
            &live.zenoh_listen,
            &live.rig,
            live.allow_remote_commands,
            &live.command_listen,
            &cfg.live_users_file(),
            cfg.ipc.clone(),
            cfg.run.channels,
            cfg.ctrl_ranges().len(),
        )?;
        if live.allow_remote_commands {
            eprintln!("bridge-proc: remote commands on {} (authenticated: {})", live.command_listen, cfg.live_users_file().display());
        }
        let zen = Some(zen);
        if let Some(f) = &fox {
            eprintln!("bridge-proc: Foxglove live view on ws://{}", f.addr);
        }
        eprintln!("bridge-proc: Zenoh keys sma/{}/** on {}", live.rig, live.zenoh_listen.join(", "));
        let servers = serve::Servers {
            fox,
            zen,
            topics,
            channels: cfg.run.channels,
            every: Overview::every(cfg.run.rate_hz, cfg.logger.overview_hz),
            dt: 1.0 / cfg.run.rate_hz,
        };
        let (mut handoff, ends) = Handoff::new(Some(live.queue_mb), false);
        handoff.set_age_ns(LIVE_BATCH_AGE_NS);
        let server = std::thread::Builder::new()
            .name("live-serve".into())
            .spawn(move || servers.run(ends))
            .map_err(|e| StageError::Stage(format!("the serving thread: {e}")))?;
        let spec = TapSpec { daq_wakes: false, truth, health_leaves: leaves };
        let tap = Tap::open(cfg, tp, &spec)?;
        Ok(BridgeStage {
            rt: cfg.rt.bridge.clone(),
            tap,
            handoff: Some(handoff),
            server: Some(server),
            spread_cpus: cfg.rt.bridge.enabled && !cfg.rt.bridge.cpus.is_empty(),
            grid: sma_tap::PollGrid::new(POLL_NS),
            foxglove: (!live.foxglove.is_empty()).then(|| live.foxglove.clone()),
            zenoh_listen: live.zenoh_listen.clone(),
            rig: live.rig.clone(),
            commands: Some(commands),
        })
    }
}

impl<T: Transport> BridgeStage<T> {
    fn drain(&mut self) -> Result<u64, StageError> {
        let Some(ho) = self.handoff.as_mut() else { return Ok(0) };
        Ok(self.tap.drain(ho, sma_os::now_ns())?)
    }

    fn lost(&self) -> u64 {
        self.tap.gaps() + self.handoff.as_ref().map(Handoff::drops).unwrap_or(0)
    }
}

impl<T: Transport> Stage<T> for BridgeStage<T> {
    type Summary = Summary;

    fn name(&self) -> String {
        "bridge-proc".into()
    }

    fn health_id(&self) -> (String, u32) {
        ("bridge".into(), role::BRIDGE)
    }

    fn rt_config(&self, _cfg: &Config) -> RtConfig {
        self.rt.clone()
    }

    fn connected(&mut self) -> String {
        match &self.foxglove {
            Some(f) => format!("bridge: serving ws://{f} and Zenoh sma/{}/**", self.rig),
            None => format!("bridge: serving Zenoh sma/{}/**", self.rig),
        }
    }

    fn turn(&mut self, t: &mut Tick<'_, T>) -> Result<Turn, StageError> {
        if std::mem::take(&mut self.spread_cpus) {
            spread_affinity().map_err(StageError::Stage)?;
        }
        if self.server.as_ref().is_some_and(|s| s.is_finished()) {
            let why = match self.server.take().map(|s| s.join()) {
                Some(Ok(Err(e))) => e,
                _ => "stopped".into(),
            };
            return Err(StageError::Stage(format!("the serving thread ended: {why}")));
        }
        self.grid.sleep();
        t.warm_up();
        if let Some(ho) = self.handoff.as_mut() {
            self.tap.poll(ho, t.stats)?;
        }
        t.stats.gaps = self.lost();
        t.health(sma_os::now_ns(), 0);
        Ok(Turn::Go)
    }

    fn finish(&mut self, mut stats: LoopStats, rt: RtStatus) -> Result<Summary, StageError> {
        stats.ticks += self.drain()?;
        stats.gaps = self.lost();
        if let Some(c) = self.commands.take() {
            c.stop();
        }
        let queue_drops = self.handoff.take().map(Handoff::finish).unwrap_or(0);
        let served = match self.server.take().map(|s| s.join()) {
            Some(Ok(r)) => r.map_err(StageError::Stage)?,
            Some(Err(_)) => return Err(StageError::Stage("the serving thread panicked".into())),
            None => serve::ServeReport::default(),
        };
        eprintln!(
            "bridge-proc: {} Foxglove messages (at most {} clients), {} Zenoh samples; {} samples lost before serving ({} queue drops)",
            served.foxglove_messages, served.foxglove_clients_max, served.zenoh_samples, stats.gaps, queue_drops
        );
        Ok(Summary {
            role: "bridge",
            stats,
            services: self.tap.accounts(),
            queue_drops,
            served,
            foxglove: self.foxglove.clone(),
            zenoh_listen: self.zenoh_listen.clone(),
            rig: self.rig.clone(),
            rt,
        })
    }
}
