//! `smactl soak --minutes M`: the realtime pipeline for a long run, sampling every process's
//! resident memory once a second, to show that memory stays flat and no sample is lost.

use serde::Serialize;
use sma_runtime::proc::CommonArgs;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// One process's memory over the run.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Memory {
    /// RSS after the warm-up (KiB).
    pub rss_start_kb: u64,
    /// RSS at the last sample (KiB).
    pub rss_end_kb: u64,
    /// Highest RSS seen after the warm-up (KiB).
    pub rss_max_kb: u64,
    /// rss_max - rss_start (KiB).
    pub growth_kb: u64,
    /// Samples taken.
    pub samples: u64,
}

/// The soak's findings.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    /// Length (s).
    pub duration_s: f64,
    /// Per process.
    pub memory: BTreeMap<String, Memory>,
    /// Sequence gaps, all stages and the logger's services.
    pub gaps: u64,
    /// Deadline misses per stage.
    pub deadline_misses: BTreeMap<String, u64>,
    /// Ticks applied by supply-proc.
    pub applied_ticks: u64,
    /// Memory flat (growth under the limit) and no gaps.
    pub ok: bool,
    /// The growth limit used (KiB).
    pub growth_limit_kb: u64,
}

fn rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()).and_then(|v| v.parse().ok())
}

/// Run the soak: the config as given (realtime), for `minutes`; memory growth above
/// `growth_limit_kb` after a 5 s warm-up, or any gap, fails it.
pub fn soak(common: &CommonArgs, minutes: f64, workdir: &Path, growth_limit_kb: u64) -> anyhow::Result<SoakReport> {
    let mut common = common.clone();
    common.duration = Some(minutes * 60.0);
    common.clock = Some(sma_settings::config::ClockMode::Realtime);
    let cfg_run = common.load().map_err(anyhow::Error::msg)?;
    let start = Instant::now();
    let warm = Duration::from_secs_f64((5.0f64).min(minutes * 60.0 * 0.2));
    let mut last_sample = Instant::now() - Duration::from_secs(2);
    let mut mem: BTreeMap<String, Memory> = BTreeMap::new();
    let mut monitor = |procs: &[(String, u32)]| {
        if start.elapsed() < warm || last_sample.elapsed() < Duration::from_secs(1) {
            return false;
        }
        last_sample = Instant::now();
        for (name, pid) in procs {
            if let Some(kb) = rss_kb(*pid) {
                let m = mem.entry(name.clone()).or_default();
                if m.samples == 0 {
                    m.rss_start_kb = kb;
                }
                m.samples += 1;
                m.rss_end_kb = kb;
                m.rss_max_kb = m.rss_max_kb.max(kb);
                m.growth_kb = m.rss_max_kb.saturating_sub(m.rss_start_kb);
            }
        }
        false
    };
    let hooks = crate::up::Hooks { monitor: Some(&mut monitor), ..Default::default() };
    let report = crate::up::up_with(&common, &cfg_run, workdir, None, None, hooks)?;
    if !report.failures.is_empty() {
        let f: Vec<String> = report.failures.iter().map(|(n, s, l)| format!("{n}: {s}: {l}")).collect();
        anyhow::bail!("soak: a process failed: {}", f.join("; "));
    }
    let mut gaps = 0;
    let mut misses = BTreeMap::new();
    for (name, v) in &report.processes {
        gaps += v["stats"]["gaps"].as_u64().unwrap_or(0);
        misses.insert(name.clone(), v["stats"]["deadline_misses"].as_u64().unwrap_or(0));
    }
    let applied = report.processes.get("supply").and_then(|s| s["applied_ticks"].as_u64()).unwrap_or(0);
    let flat = mem.values().all(|m| m.growth_kb <= growth_limit_kb) && !mem.is_empty();
    Ok(SoakReport {
        duration_s: cfg_run.run.duration_s,
        memory: mem,
        gaps,
        deadline_misses: misses,
        applied_ticks: applied,
        ok: flat && gaps == 0,
        growth_limit_kb,
    })
}

/// Print the findings.
pub fn print(r: &SoakReport) {
    println!("soak: {:.0} s, {} ticks applied, {} gaps", r.duration_s, r.applied_ticks, r.gaps);
    println!("{:<8} {:>12} {:>12} {:>12} {:>10} {:>8}", "process", "RSS start kB", "RSS end kB", "RSS max kB", "growth kB", "samples");
    for (n, m) in &r.memory {
        println!("{n:<8} {:>12} {:>12} {:>12} {:>10} {:>8}", m.rss_start_kb, m.rss_end_kb, m.rss_max_kb, m.growth_kb, m.samples);
    }
    let ms: Vec<String> = r.deadline_misses.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("deadline misses: {}", ms.join(", "));
    println!("{}", if r.ok { "memory flat and no gaps" } else { "FAILED: memory grew past the limit or samples were lost" });
}
