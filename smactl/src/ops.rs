//! Operating a running pipeline: `smactl status` (who is alive, their health figures and
//! faults, from the health services) and `smactl reset` (ask supply-proc to clear the faults
//! whose cause is gone).

use sma_ipc::{self as ipc, names, In};
use sma_settings::Config;
use sma_wire::{FaultSet, Health, SupplyControl};
use std::time::{Duration, Instant};

/// What `smactl status` found for one process.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ProcStatus {
    /// Health service leaf (daq, supply, ctrl0, ..., logger, bridge).
    pub name: String,
    /// Heard from within the window.
    pub alive: bool,
    /// The newest health sample.
    pub pid: Option<u32>,
    /// Ticks handled.
    pub ticks: Option<u64>,
    /// Deadline misses.
    pub deadline_misses: Option<u64>,
    /// Sequence gaps.
    pub gaps: Option<u64>,
    /// Worst cycle (us).
    pub worst_cycle_us: Option<f64>,
    /// Longest time between two consecutive ticks after the warm-up (ms): how long the
    /// process (daq-proc: the sampling) stood still at worst.
    pub max_interval_ms: Option<f64>,
    /// Heap allocations in the loop.
    pub loop_allocs: Option<u64>,
    /// Real-time settings in force.
    pub realtime: Option<bool>,
    /// Latched faults (supply-proc).
    pub faults: Vec<&'static str>,
}

/// Listen to every process's health service for `window` (they publish once a second).
pub fn status(cfg: &Config, window: Duration) -> anyhow::Result<Vec<ProcStatus>> {
    let node = ipc::node(&cfg.ipc, &format!("smactl-status-{}", std::process::id())).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut leaves = vec!["daq".to_string(), "supply".to_string()];
    leaves.extend((0..cfg.ctrl_ranges().len()).map(|i| format!("ctrl{i}")));
    leaves.push("logger".into());
    if cfg.pipeline.bridge {
        leaves.push("bridge".into());
    }
    let ins: Vec<In<Health>> = leaves
        .iter()
        .map(|l| In::<Health>::open(&node, &cfg.ipc.service(&format!("{}/{l}", names::HEALTH)), 1))
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut last: Vec<Option<Health>> = vec![None; ins.len()];
    let mut h = Health::zeroed();
    let end = Instant::now() + window;
    while Instant::now() < end {
        for (i, s) in ins.iter().enumerate() {
            while s.take(&mut h).map_err(|e| anyhow::anyhow!("{e}"))? {
                last[i] = Some(h);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(leaves
        .iter()
        .zip(&last)
        .map(|(l, h)| ProcStatus {
            name: l.clone(),
            alive: h.is_some(),
            pid: h.map(|h| h.pid),
            ticks: h.map(|h| h.ticks),
            deadline_misses: h.map(|h| h.deadline_misses),
            gaps: h.map(|h| h.gaps),
            worst_cycle_us: h.map(|h| h.worst_cycle_ns as f64 / 1e3),
            max_interval_ms: h.map(|h| h.max_interval_ns as f64 / 1e6),
            loop_allocs: h.map(|h| h.loop_allocs),
            realtime: h.map(|h| h.realtime != 0),
            faults: h.map(|h| FaultSet::from_bits(h.fault).iter().map(|f| f.name()).collect()).unwrap_or_default(),
        })
        .collect())
}

/// Print a status table.
pub fn print_status(v: &[ProcStatus]) {
    println!(
        "{:<8} {:>6} {:>8} {:>10} {:>8} {:>6} {:>10} {:>10} {:>7} {:>3}  faults",
        "process", "alive", "pid", "ticks", "misses", "gaps", "worst us", "max dt ms", "allocs", "rt"
    );
    let o = |x: Option<u64>| x.map(|v| v.to_string()).unwrap_or_else(|| "-".into());
    for p in v {
        println!(
            "{:<8} {:>6} {:>8} {:>10} {:>8} {:>6} {:>10} {:>10} {:>7} {:>3}  {}",
            p.name,
            if p.alive { "yes" } else { "NO" },
            p.pid.map(|x| x.to_string()).unwrap_or_else(|| "-".into()),
            o(p.ticks),
            o(p.deadline_misses),
            o(p.gaps),
            p.worst_cycle_us.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into()),
            p.max_interval_ms.map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into()),
            o(p.loop_allocs),
            p.realtime.map(|r| if r { "on" } else { "off" }).unwrap_or("-"),
            if p.faults.is_empty() { "-".to_string() } else { p.faults.join(", ") }
        );
    }
}

/// Ask supply-proc to clear the latched faults whose cause is gone; returns its answer.
pub fn reset(cfg: &Config, timeout: Duration) -> anyhow::Result<SupplyControl> {
    sma_ipc::control::request_reset(&cfg.ipc, &format!("smactl-reset-{}", std::process::id()), timeout).map_err(anyhow::Error::msg)
}
