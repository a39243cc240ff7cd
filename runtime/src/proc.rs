//! What every pipeline process shares: command-line arguments, config resolution, the
//! health publisher, and the JSON summary each writes when it stops.

use serde::Serialize;
use sma_ipc::{self as ipc, IpcError, Publisher, Transport, TransportKind};
use sma_settings::config::{ClockMode, Config};
use sma_wire::Health;
use std::path::PathBuf;

/// Arguments common to the four processes.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct CommonArgs {
    /// Rig configuration (TOML).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Built-in scenario instead of a file (fig11 when neither is given).
    #[arg(long, short)]
    pub scenario: Option<String>,
    /// Override ipc.prefix (isolates runs from each other).
    #[arg(long)]
    pub ipc_prefix: Option<String>,
    /// Override ipc.root.
    #[arg(long)]
    pub ipc_root: Option<String>,
    /// Override run.duration_s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Override run.rate_hz.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Override run.clock (lockstep or realtime).
    #[arg(long, value_parser = parse_clock)]
    pub clock: Option<ClockMode>,
    /// Disable real-time settings for this run.
    #[arg(long)]
    pub no_rt: bool,
    /// Run until stopped (SIGTERM), ignoring run.duration_s: how the systemd units run.
    #[arg(long)]
    pub until_stopped: bool,
    /// Write a JSON summary here when the process stops.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// What carries the samples: iceoryx2 (the pipeline) or uds (Unix datagram sockets,
    /// what `smactl bench` compares it with).
    #[arg(long, value_parser = TransportKind::parse, default_value = "iceoryx2")]
    pub transport: TransportKind,
    /// daq-proc's first tick lands this far (ns) after a whole period of CLOCK_MONOTONIC
    /// (`smactl bench --interleave` runs two chains half a period apart).
    #[arg(long, default_value_t = 0, hide = true)]
    pub tick_phase_ns: u64,
    /// Serve the run live (bridge-proc: the Foxglove view and Zenoh, set up by `[live]`):
    /// sets pipeline.bridge, so `smactl up` starts bridge-proc and daq-proc waits for it.
    #[arg(long)]
    pub live: bool,
    /// An experiment run (`smactl calibrate` and `smactl tune` on a backend other than the
    /// in-process simulation): one controller over every channel, which is smactl, and no
    /// logger-proc.
    #[arg(long, hide = true)]
    pub experiment: bool,
}

fn parse_clock(s: &str) -> Result<ClockMode, String> {
    match s {
        "lockstep" => Ok(ClockMode::Lockstep),
        "realtime" => Ok(ClockMode::Realtime),
        _ => Err(format!("`{s}`: expected lockstep or realtime")),
    }
}

/// Why a run's configuration could not be had from the command line.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// Both `--config` and `--scenario`.
    #[error("give either --config or --scenario, not both")]
    Both,
    /// No built-in scenario of that name.
    #[error("no built-in scenario `{name}` (there are: {known})")]
    NoScenario {
        /// The name given.
        name: String,
        /// The built-in ones.
        known: String,
    },
    /// The file, or the file with the command line's overrides, is not valid.
    #[error(transparent)]
    Config(#[from] sma_settings::ConfigError),
    /// `--transport uds` with the logger in the run.
    #[error("{file}: pipeline.logger: logger-proc records over iceoryx2 only; with --transport uds set pipeline.logger = false")]
    UdsWithLogger {
        /// Where the configuration came from.
        file: String,
    },
}

/// Resolve `--config FILE` or `--scenario NAME` (fig11 when neither) into a validated config.
pub fn resolve_config(config: Option<&std::path::Path>, scenario_name: Option<&str>) -> Result<Config, LoadError> {
    use sma_settings::scenario;
    match (config, scenario_name) {
        (Some(_), Some(_)) => Err(LoadError::Both),
        (Some(p), None) => Ok(Config::load(p)?),
        (None, Some(n)) => scenario::find(n).map(|s| s.config()).ok_or_else(|| LoadError::NoScenario {
            name: n.to_string(),
            known: scenario::SCENARIOS.iter().map(|s| s.name).collect::<Vec<_>>().join(", "),
        }),
        (None, None) => Ok(scenario::find("fig11").expect("fig11 is built in").config()),
    }
}

impl CommonArgs {
    /// The configuration with the command-line overrides applied and validated.
    pub fn load(&self) -> Result<Config, LoadError> {
        let mut cfg = resolve_config(self.config.as_deref(), self.scenario.as_deref())?;
        if let Some(p) = &self.ipc_prefix {
            cfg.ipc.prefix = p.clone();
        }
        if let Some(r) = &self.ipc_root {
            cfg.ipc.root = r.clone();
        }
        if let Some(d) = self.duration {
            cfg.run.duration_s = d;
            if cfg.run.score_from_s >= d {
                cfg.run.score_from_s = (d - 10.0).max(0.0).min(d * 0.5);
            }
        }
        if let Some(c) = self.clock {
            cfg.run.clock = c;
        }
        if let Some(r) = self.rate {
            cfg.run.rate_hz = r;
        }
        if self.until_stopped {
            // about 31 700 years at 1 kHz: the tick counter never reaches it
            cfg.run.duration_s = 1e12;
        }
        if self.no_rt {
            for r in [&mut cfg.rt.daq, &mut cfg.rt.ctrl, &mut cfg.rt.supply, &mut cfg.rt.logger, &mut cfg.rt.bridge] {
                r.enabled = false;
            }
        }
        if self.live {
            cfg.pipeline.bridge = true;
        }
        if self.experiment {
            cfg.pipeline.logger = false;
            cfg.pipeline.bridge = false;
            cfg.pipeline.ctrl_instances.clear();
            cfg.rt.ctrl_instance_cpus.clear();
        }
        cfg.validate()?;
        if self.transport == TransportKind::Uds && cfg.pipeline.logger {
            return Err(LoadError::UdsWithLogger { file: cfg.source.clone() });
        }
        // every process of the run loads the same config and rate, so they all open the
        // services with the same queue depth (iceoryx2 refuses a mismatch)
        sma_ipc::set_queue_depth(sma_ipc::queue_depth_for(cfg.run.rate_hz, cfg.ipc.queue_s));
        Ok(cfg)
    }

    /// The arguments as a command line (for `smactl up` to pass on).
    pub fn to_args(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(c) = &self.config {
            v.extend(["--config".to_string(), c.display().to_string()]);
        }
        if let Some(s) = &self.scenario {
            v.extend(["--scenario".to_string(), s.clone()]);
        }
        if let Some(p) = &self.ipc_prefix {
            v.extend(["--ipc-prefix".to_string(), p.clone()]);
        }
        if let Some(r) = &self.ipc_root {
            v.extend(["--ipc-root".to_string(), r.clone()]);
        }
        if let Some(d) = self.duration {
            v.extend(["--duration".to_string(), d.to_string()]);
        }
        if let Some(r) = self.rate {
            v.extend(["--rate".to_string(), r.to_string()]);
        }
        if let Some(c) = self.clock {
            v.extend(["--clock".to_string(), if c == ClockMode::Realtime { "realtime" } else { "lockstep" }.to_string()]);
        }
        if self.no_rt {
            v.push("--no-rt".to_string());
        }
        if self.until_stopped {
            v.push("--until-stopped".to_string());
        }
        if self.transport != TransportKind::Iox {
            v.extend(["--transport".to_string(), self.transport.name().to_string()]);
        }
        if self.live {
            v.push("--live".to_string());
        }
        if self.experiment {
            v.push("--experiment".to_string());
        }
        if self.tick_phase_ns != 0 {
            v.extend(["--tick-phase-ns".to_string(), self.tick_phase_ns.to_string()]);
        }
        v
    }
}

/// Loop statistics every process keeps and reports.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct LoopStats {
    /// Ticks (frames) handled.
    pub ticks: u64,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Worst cycle (ns).
    pub worst_cycle_ns: u64,
    /// Sequence gaps.
    pub gaps: u64,
    /// Calls into the system allocator inside the loop after the warm-up ticks (must be 0).
    pub loop_allocs: u64,
    /// Blocks the real-time pool handed out inside the loop (iceoryx2 0.10 takes one per
    /// published sample for its per-sample `Rc`, and a few on receive; see [`sma_os::alloc`]).
    pub loop_pool_allocs: u64,
    /// Samples published inside the loop after the warm-up ticks.
    pub loop_publishes: u64,
    /// Heap allocations of the 1 Hz health publish inside the loop (not part of
    /// `loop_allocs`; iceoryx2 0.10 occasionally allocates there).
    pub health_allocs: u64,
    /// Longest time between two consecutive [`LoopStats::mark`]s after the warm-up ticks (ns).
    pub max_interval_ns: u64,
    #[serde(skip)]
    last_mark_ns: u64,
}

impl LoopStats {
    /// Note that a tick was handled at `now_ns` (call once per tick, before counting it):
    /// keeps the longest interval between two ticks that both come after the warm-up ticks.
    #[inline]
    pub fn mark(&mut self, now_ns: u64) {
        if self.ticks > WARMUP_TICKS && self.last_mark_ns != 0 {
            self.max_interval_ns = self.max_interval_ns.max(now_ns.saturating_sub(self.last_mark_ns));
        }
        self.last_mark_ns = now_ns;
    }
}

/// Ticks after which a loop's allocation count starts: iceoryx2 sets up connections to new
/// peers lazily on the first sends and receives.
pub const WARMUP_TICKS: u64 = 10;

/// Counts allocations and publishes from the end of the warm-up on.
#[derive(Debug, Clone, Copy, Default)]
pub struct AllocWatch {
    alloc_base: u64,
    pool_base: u64,
    send_base: u64,
    health_base: u64,
    armed: bool,
    frozen: Option<(u64, u64, u64, u64)>,
}

impl AllocWatch {
    /// Call once per tick with the tick count; arms itself after [`WARMUP_TICKS`].
    #[inline]
    pub fn tick<P: Publisher<Health>>(&mut self, ticks: u64, health: &HealthPub<P>) {
        if !self.armed && ticks >= WARMUP_TICKS {
            self.armed = true;
            self.alloc_base = sma_os::alloc::allocations();
            self.pool_base = sma_os::alloc::pool_allocations();
            self.send_base = ipc::sends();
            self.health_base = health.allocs();
        }
    }
    /// Base for [`HealthPub`] (0 before arming).
    pub fn base(&self) -> u64 {
        if self.armed {
            self.alloc_base
        } else {
            0
        }
    }
    /// Stop counting (at the run's last tick: what follows is shutdown, e.g. iceoryx2
    /// tearing down the connections of peers that exit).
    pub fn freeze<P: Publisher<Health>>(&mut self, health: &HealthPub<P>) {
        if self.armed && self.frozen.is_none() {
            self.frozen = Some((
                sma_os::alloc::allocations() - self.alloc_base,
                sma_os::alloc::pool_allocations() - self.pool_base,
                ipc::sends() - self.send_base,
                health.allocs() - self.health_base,
            ));
        }
    }
    /// Write the counts into `s`.
    pub fn finish<P: Publisher<Health>>(&self, s: &mut LoopStats, health: &HealthPub<P>) {
        let (a, q, p, h) = match self.frozen {
            Some(f) => f,
            None if self.armed => (
                sma_os::alloc::allocations() - self.alloc_base,
                sma_os::alloc::pool_allocations() - self.pool_base,
                ipc::sends() - self.send_base,
                health.allocs() - self.health_base,
            ),
            None => return,
        };
        s.loop_allocs = a - h;
        s.loop_pool_allocs = q;
        s.loop_publishes = p;
        s.health_allocs = h;
    }
}

/// Publishes [`Health`] at 1 Hz.
pub struct HealthPub<P: Publisher<Health>> {
    out: P,
    next_ns: u64,
    h: Health,
    allocs: u64,
    systemd: bool,
    name: String,
}

/// Whether systemd is listening (NOTIFY_SOCKET is set).
pub fn under_systemd() -> bool {
    std::env::var_os("NOTIFY_SOCKET").is_some()
}

/// Tell systemd the process is ready (services up, peers seen), with a status line.
pub fn notify_ready(status: &str) {
    if under_systemd() {
        let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Ready, sd_notify::NotifyState::Status(status)]);
    }
}

/// Tell systemd the process is stopping.
pub fn notify_stopping(status: &str) {
    if under_systemd() {
        let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Stopping, sd_notify::NotifyState::Status(status)]);
    }
}

impl<P: Publisher<Health>> HealthPub<P> {
    /// Open `health/<name>`.
    pub fn open<T: Transport<Pub<Health> = P>>(tp: &T, cfg: &Config, name: &str, role: u32, realtime: bool) -> Result<Self, IpcError> {
        let out = tp.publisher::<Health>(&cfg.ipc.service(&format!("{}/{name}", ipc::names::HEALTH)), 1)?;
        let mut h = Health::zeroed();
        h.pid = std::process::id();
        h.role = role;
        h.realtime = realtime as u32;
        Ok(HealthPub { out, next_ns: 0, h, allocs: 0, systemd: under_systemd(), name: name.to_string() })
    }

    /// Connect to subscribers that appeared since start-up (call during the warm-up ticks:
    /// iceoryx2 sets up a new connection lazily on the next send, and that allocates).
    pub fn connect(&self) {
        self.out.update_connections();
    }

    /// Publish if a second has passed (no allocation).
    #[inline]
    pub fn tick(&mut self, now_ns: u64, s: &LoopStats, alloc_base: u64, fault: u32) {
        if now_ns < self.next_ns {
            return;
        }
        self.next_ns = now_ns + 1_000_000_000;
        self.publish(s, alloc_base, fault);
    }

    /// Heap allocations its publishes made so far.
    pub fn allocs(&self) -> u64 {
        self.allocs
    }

    /// Publish now.
    pub fn publish(&mut self, s: &LoopStats, alloc_base: u64, fault: u32) {
        let a0 = sma_os::alloc::allocations();
        self.h.ticks = s.ticks;
        self.h.deadline_misses = s.deadline_misses;
        self.h.worst_cycle_ns = s.worst_cycle_ns;
        self.h.gaps = s.gaps;
        self.h.max_interval_ns = s.max_interval_ns;
        self.h.loop_allocs = if alloc_base == 0 { 0 } else { sma_os::alloc::allocations().saturating_sub(alloc_base) };
        self.h.fault = fault;
        let _ = self.out.send(&self.h);
        if self.systemd {
            // the watchdog ping comes from the loop itself, so a hung loop is restarted
            let status = format!(
                "{}: {} ticks, {} deadline misses, {} gaps, worst cycle {} us{}",
                self.name,
                s.ticks,
                s.deadline_misses,
                s.gaps,
                s.worst_cycle_ns / 1000,
                if fault != 0 { ", FAULT latched (outputs 0 A)" } else { "" }
            );
            let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Watchdog, sd_notify::NotifyState::Status(&status)]);
        }
        self.allocs += sma_os::alloc::allocations() - a0;
    }
}

/// Write a process summary as JSON (after the loop; allocation is fine here).
pub fn write_summary<T: Serialize>(path: Option<&std::path::Path>, value: &T) {
    if let Some(p) = path {
        match serde_json::to_string_pretty(value) {
            Ok(s) => {
                if let Err(e) = std::fs::write(p, s) {
                    eprintln!("cannot write summary {}: {e}", p.display());
                }
            }
            Err(e) => eprintln!("cannot encode summary: {e}"),
        }
    }
}

pub use sma_os::wait_for;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_longest_interval_between_ticks_counts_from_the_end_of_the_warm_up() {
        let ms = 1_000_000u64;
        let mut s = LoopStats::default();
        let mut t = 0;
        // a slow warm-up (iceoryx2 connecting), and the step out of it, are not stalls
        for _ in 0..=WARMUP_TICKS {
            t += 50 * ms;
            s.mark(t);
            s.ticks += 1;
        }
        assert_eq!(s.max_interval_ns, 0);
        for dt in [1, 1, 1, 7, 1] {
            t += dt * ms;
            s.mark(t);
            s.ticks += 1;
        }
        assert_eq!(s.max_interval_ns, 7 * ms, "the 7 ms stall");
    }
}
