//! The stage runtime: the one place that owns what every pipeline process does around its
//! tick. A process implements [`Stage`] (open its ports and state, one turn of its loop,
//! make its outputs safe, summarise) and calls [`run`]; the runtime loads the config,
//! installs the signal handlers, opens the transport, applies the real-time settings,
//! publishes health, waits for the peers, tells systemd, arms the allocation watch and the
//! pool, drives the loop, and on every way out (end of run, SIGTERM, an error, a panic)
//! calls [`Stage::make_safe`] before anything else, then writes the summary.
//!
//! Stages are generic over the [`Transport`], so the same stage runs over iceoryx2 and
//! over Unix sockets (`--transport`).

use crate::proc::{notify_ready, notify_stopping, wait_for, write_summary, AllocWatch, CommonArgs, HealthPub, LoopStats, WARMUP_TICKS};
use serde::Serialize;
use sma_ipc::{Iox, IpcError, Transport, TransportKind, Uds};
use sma_os::rt::{RtConfig, RtStatus};
use sma_os::WaitTimer;
use sma_settings::{ClockMode, Config};
use sma_wire::Health;

/// What a turn of the loop decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Turn {
    /// Go on.
    Go,
    /// The run is over for this stage.
    Stop,
}

/// Why a stage could not start or stopped on an error; printed as one line by [`exit`].
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The configuration (or a command-line override) is not valid.
    #[error(transparent)]
    Load(#[from] crate::proc::LoadError),
    /// The configuration does not fit this process (its arguments).
    #[error("{0}")]
    Config(String),
    /// A port could not be opened or used.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Real-time setup was required and refused.
    #[error(transparent)]
    Rt(#[from] sma_os::rt::RtError),
    /// A peer did not appear in time.
    #[error("missing peer: {0}")]
    MissingPeer(String),
    /// Anything else the stage reports (its backend, its files).
    #[error("{0}")]
    Stage(String),
    /// The stage panicked (its outputs were made safe first).
    #[error("panic: {0}")]
    Panic(String),
}

impl From<String> for StageError {
    fn from(s: String) -> Self {
        StageError::Stage(s)
    }
}

/// The run's settings a stage's loop needs, derived once.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    /// Realtime clock (else lockstep).
    pub realtime: bool,
    /// One tick (ns).
    pub period_ns: u64,
    /// Ticks in the run.
    pub n_ticks: u64,
}

impl Timing {
    /// From the config.
    pub fn of(cfg: &Config) -> Timing {
        Timing {
            realtime: cfg.run.clock == ClockMode::Realtime,
            period_ns: ((1e9 / cfg.run.rate_hz).round() as u64).max(1),
            n_ticks: (cfg.run.duration_s * cfg.run.rate_hz).round() as u64,
        }
    }
}

/// What a turn gets from the runtime: the loop's statistics, health, allocation watch and
/// the deadline timer of its waits.
pub struct Tick<'a, T: Transport> {
    /// The loop's statistics (the stage counts ticks, gaps and misses here).
    pub stats: &'a mut LoopStats,
    /// The timerfd a wait's deadline is armed on (left armed across wake-ups).
    pub timer: &'a mut WaitTimer,
    health: &'a mut HealthPub<T::Pub<Health>>,
    watch: &'a mut AllocWatch,
}

impl<T: Transport> Tick<'_, T> {
    /// Call once per sample handled, before its work: arms the allocation watch after the
    /// warm-up, and during the warm-up connects the health publisher. Returns true while
    /// warming up (the stage then connects its own publishers: iceoryx2 sets up a new
    /// connection lazily on the next send, and that allocates).
    #[inline]
    pub fn warm_up(&mut self) -> bool {
        self.watch.tick(self.stats.ticks, self.health);
        let warming = self.stats.ticks < WARMUP_TICKS;
        if warming {
            self.health.connect();
        }
        warming
    }

    /// A tick was handled: marked at `t_mark_ns` (the loop's longest gap between ticks),
    /// its cycle from `t_start_ns` to now.
    #[inline]
    pub fn done(&mut self, t_mark_ns: u64, t_start_ns: u64) {
        self.stats.mark(t_mark_ns);
        self.stats.ticks += 1;
        self.stats.worst_cycle_ns = self.stats.worst_cycle_ns.max(sma_os::now_ns().saturating_sub(t_start_ns));
    }

    /// Publish health if a second has passed (no allocation).
    #[inline]
    pub fn health(&mut self, now_ns: u64, fault_bits: u32) {
        self.health.tick(now_ns, self.stats, self.watch.base(), fault_bits);
    }

    /// Stop counting allocations (the run's last tick: what follows is shutdown).
    pub fn freeze(&mut self) {
        self.watch.freeze(self.health);
    }
}

/// One process's part of the pipeline.
pub trait Stage<T: Transport>: Sized {
    /// What it reports when it stops (written as JSON with `--summary`).
    type Summary: Serialize;

    /// Its name in log lines and systemd status (`supply-proc`, `ctrl-proc-0`).
    fn name(&self) -> String;

    /// Its health service leaf (`supply`, `ctrl0`) and role ([`sma_wire::role`]).
    fn health_id(&self) -> (String, u32);

    /// Its real-time settings.
    fn rt_config(&self, cfg: &Config) -> RtConfig;

    /// What is still missing of the peers it needs before its first tick (None: ready).
    /// Polled, sleeping, until `pipeline.peer_timeout_s`.
    fn missing_peers(&self) -> Option<String> {
        None
    }

    /// The peers are up: connect to them; returns systemd's status line.
    fn connected(&mut self) -> String;

    /// One turn of the loop: wait (every wait has a deadline) and handle what arrived.
    fn turn(&mut self, t: &mut Tick<'_, T>) -> Result<Turn, StageError>;

    /// Put the outputs in their safe state (supply-proc: 0 A on every output). Called on
    /// every way out, after a panic too; must not fail.
    fn make_safe(&mut self) {}

    /// After the loop: the figures it reports (may allocate and do I/O).
    fn finish(&mut self, stats: LoopStats, rt: RtStatus) -> Result<Self::Summary, StageError>;

    /// The fault bits its health carries (supply-proc's latched faults).
    fn fault_bits(&self) -> u32 {
        0
    }
}

/// A process: how it builds its stage over whichever transport the command line names.
pub trait Process {
    /// The stage over transport `T`.
    type Stage<T: Transport>: Stage<T>;

    /// Its iceoryx2 node name (`supply-proc`, `ctrl-proc-0`).
    fn node_name(&self) -> String;

    /// Open its ports and state. Runs before the real-time settings are applied, so helper
    /// threads it starts stay SCHED_OTHER.
    fn open<T: Transport>(self, cfg: &Config, tp: &T) -> Result<Self::Stage<T>, StageError>;
}

/// Load the config, open the transport `--transport` names, build the process's stage and
/// run it to the end.
pub fn run<P: Process>(common: &CommonArgs, process: P) -> Result<(), StageError> {
    let cfg = common.load()?;
    sma_os::install_signal_handlers();
    match common.transport {
        TransportKind::Iox => {
            let tp = Iox::open(&cfg.ipc, &process.node_name())?;
            let stage = process.open(&cfg, &tp)?;
            drive(common, &cfg, &tp, stage)
        }
        TransportKind::Uds => {
            let tp = Uds::open(&cfg.ipc)?;
            let stage = process.open(&cfg, &tp)?;
            drive(common, &cfg, &tp, stage)
        }
    }
}

fn drive<T: Transport, S: Stage<T>>(common: &CommonArgs, cfg: &Config, tp: &T, mut stage: S) -> Result<(), StageError> {
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| drive_loop(common, cfg, tp, &mut stage)));
    // whatever happened: the outputs safe before anything else
    stage.make_safe();
    match r {
        Ok(r) => r,
        Err(p) => {
            let what = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".into());
            Err(StageError::Panic(what))
        }
    }
}

fn drive_loop<T: Transport, S: Stage<T>>(common: &CommonArgs, cfg: &Config, tp: &T, stage: &mut S) -> Result<(), StageError> {
    let name = stage.name();
    let rt = sma_os::rt::apply(&stage.rt_config(cfg), &name)?;
    let (leaf, role) = stage.health_id();
    let mut health = HealthPub::open(tp, cfg, &leaf, role, rt.fifo)?;
    if !wait_for(cfg.pipeline.peer_timeout_s, || stage.missing_peers().is_none()) {
        if sma_os::stop_requested() {
            return Ok(());
        }
        let what = stage.missing_peers().unwrap_or_default();
        return Err(StageError::MissingPeer(format!("{what} after {} s", cfg.pipeline.peer_timeout_s)));
    }
    let status = stage.connected();
    notify_ready(&status);

    let mut stats = LoopStats::default();
    let mut watch = AllocWatch::default();
    let mut timer = WaitTimer::new().map_err(|e| StageError::Stage(format!("timerfd: {e}")))?;
    // from here on, small allocations (iceoryx2's per-sample Rc) come from the locked pool
    sma_os::alloc::arm_pool();
    let mut result = Ok(());
    while !sma_os::stop_requested() {
        let mut t = Tick::<T> { stats: &mut stats, timer: &mut timer, health: &mut health, watch: &mut watch };
        match stage.turn(&mut t) {
            Ok(Turn::Go) => {}
            Ok(Turn::Stop) => break,
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    // the loop is over: shutdown's own allocations (sd_notify, iceoryx2 tearing down
    // connections) are not the loop's
    watch.freeze(&health);
    stage.make_safe();
    notify_stopping(&format!("{name}: stopping"));
    watch.finish(&mut stats, &health);
    health.publish(&stats, watch.base(), stage.fault_bits());
    let summary = stage.finish(stats, rt)?;
    write_summary(common.summary.as_deref(), &summary);
    result
}

/// The end of every process's `main`: an error on one line, exit 1.
pub fn exit(name: &str, r: Result<(), StageError>) -> std::process::ExitCode {
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: error: {e}");
            std::process::ExitCode::from(if matches!(e, StageError::Panic(_)) { 101 } else { 1 })
        }
    }
}
