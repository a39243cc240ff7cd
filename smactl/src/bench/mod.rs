//! `smactl bench`: the pipeline's timing against the floor and the usual alternative, all
//! measured in one run on the same cores with the same priorities.
//!
//! Paths, run one after the other so that they do not disturb each other:
//! - `floor`: the scheduler's own wake-up latency for an absolute-deadline timer at the run's
//!   rate, priority and CPU (the cyclictest method), by a child process; beside it, when
//!   Debian's rt-tests is installed, `cyclictest` itself with the same settings.
//! - `iceoryx2`: the real pipeline (`smactl up` on the simulated rig, real-time clock).
//! - `iceoryx2_nort`: the same with every real-time setting off (default scheduler, no
//!   pinning, no mlockall).
//! - `uds`: the same three stages, with the same payloads (the wire structs' bytes), the same
//!   per-tick work on the path to the output (the same rig, the same
//!   [`ctrl_proc::tick::CtrlTick`], the same validation and safety guards before the write) and
//!   the same priorities and CPUs, over Unix datagram sockets: a blocking receive with a
//!   timeout of one period wakes each stage, as the pipeline's futex wait
//!   ([`sma_os::wake`]) does.
//!
//! Latency is t_sample -> t_apply (CLOCK_MONOTONIC across processes). A deadline miss is
//! counted per stage that missed: the DAQ waking more than one period late, or a tick's
//! output written more than one period after its sample (or never).

use crate::up;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use sma_ipc::TransportKind;
use sma_runtime::proc::CommonArgs;
use sma_runtime::stats::{ccdf, latency_histogram, Percentiles};
use sma_settings::config::{ClockMode, Config};
use sma_wire::MAX_CHANNELS;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// What `smactl bench` was asked to do.
#[derive(Debug, Clone)]
pub struct BenchArgs {
    /// Config file (default: the built-in fish-wave scenario).
    pub config: Option<PathBuf>,
    /// Channels.
    pub channels: usize,
    /// Control rate (Hz).
    pub rate_hz: f64,
    /// Length of each measured path (s).
    pub duration_s: f64,
    /// CPUs for the loop processes (default: the last CPU).
    pub cpus: Option<Vec<usize>>,
    /// CPUs of daq-proc (default: `cpus`).
    pub daq_cpus: Option<Vec<usize>>,
    /// CPUs of daq-proc's helper thread for the rig (none: no helper).
    pub rig_helper_cpus: Option<Vec<usize>>,
    /// Controller instances, each with an equal block of the channels.
    pub shards: usize,
    /// The CPU of each controller instance in turn (default: `cpus`).
    pub ctrl_cpus: Option<Vec<usize>>,
    /// Rates of the sweep (empty: no sweep).
    pub sweep: Vec<f64>,
    /// Length of each sweep point (s).
    pub sweep_duration_s: f64,
    /// Leave out the real-time-off run.
    pub skip_nort: bool,
    /// Leave out the Unix-socket chain.
    pub skip_uds: bool,
    /// Alternating segments for the iceoryx2 and socket chains (each at least
    /// [`MIN_SEGMENT_S`]; fewer when the duration is short).
    pub segments: usize,
    /// Run the iceoryx2 and socket chains at the same time, half a period apart, instead of
    /// in alternating segments.
    pub interleave: bool,
    /// Where logs, summaries and sockets go.
    pub workdir: PathBuf,
}

fn one() -> usize {
    1
}

/// The shortest segment `--segments` cuts a path into (s).
pub const MIN_SEGMENT_S: f64 = 1.0;

/// The configuration every path runs: the realtime pipeline on the simulated rig.
pub fn bench_config(a: &BenchArgs) -> anyhow::Result<Config> {
    let mut cfg = sma_runtime::proc::resolve_config(a.config.as_deref(), if a.config.is_none() { Some("fish-wave") } else { None })
        .map_err(anyhow::Error::msg)?;
    if a.channels == 0 || a.channels > MAX_CHANNELS {
        anyhow::bail!("--channels {}: must be 1..{MAX_CHANNELS}", a.channels);
    }
    crate::positive("--rate", a.rate_hz, "Hz")?;
    crate::positive("--duration", a.duration_s, "seconds")?;
    cfg.run.channels = a.channels;
    cfg.channel.retain(|c| c.index < a.channels);
    cfg.run.rate_hz = a.rate_hz;
    cfg.run.duration_s = a.duration_s;
    cfg.run.score_from_s = a.duration_s * 0.5;
    cfg.run.clock = ClockMode::Realtime;
    cfg.pipeline.logger = false;
    if a.shards == 0 || a.shards > a.channels {
        anyhow::bail!("--shards {}: must be 1..{} (the channels)", a.shards, a.channels);
    }
    // one instance over every channel is what an empty list means
    cfg.pipeline.ctrl_instances = if a.shards == 1 { Vec::new() } else { shard_ranges(a.channels, a.shards) };
    let n_cpu = sma_os::rt::machine_cpus();
    let cpus = a.cpus.clone().unwrap_or_else(|| vec![n_cpu - 1]);
    for r in [&mut cfg.rt.daq, &mut cfg.rt.ctrl, &mut cfg.rt.supply] {
        r.enabled = true;
        r.cpus = cpus.clone();
        r.mlockall = true;
    }
    if let Some(c) = &a.daq_cpus {
        cfg.rt.daq.cpus = c.clone();
    }
    if let Some(c) = &a.rig_helper_cpus {
        cfg.rt.daq_rig_helper_cpus = c.clone();
    }
    if let Some(c) = &a.ctrl_cpus {
        if c.is_empty() {
            anyhow::bail!("--ctrl-cpus: give at least one CPU");
        }
        // each instance on one CPU of the list in turn (one list: every instance there)
        cfg.rt.ctrl_instance_cpus = (0..cfg.ctrl_ranges().len()).map(|i| vec![c[i % c.len()]]).collect();
    }
    cfg.ipc.prefix = format!("smabench{}_", std::process::id());
    cfg.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(cfg)
}

/// `n` channels in `shards` contiguous blocks whose sizes differ by at most one.
pub fn shard_ranges(n: usize, shards: usize) -> Vec<[usize; 2]> {
    (0..shards).map(|i| [i * n / shards, (i + 1) * n / shards]).collect()
}

fn machine() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo.lines().find_map(|l| l.strip_prefix("model name").map(|r| r.trim_start_matches([' ', '\t', ':']).to_string()));
    let n = sma_os::rt::machine_cpus();
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").map(|s| s.trim().to_string()).unwrap_or_default();
    let virt = Command::new("systemd-detect-virt")
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .filter(|s| !s.is_empty() && s != "none");
    let preempt = std::fs::read_to_string("/sys/kernel/realtime").map(|s| s.trim() == "1").unwrap_or(false);
    format!(
        "{} ({n} CPUs), Linux {kernel}{}{}",
        model.unwrap_or_else(|| "unknown CPU".into()),
        if preempt { " PREEMPT_RT" } else { "" },
        virt.map(|v| format!(", virtualised ({v})")).unwrap_or_default()
    )
}

fn self_exe() -> anyhow::Result<PathBuf> {
    std::env::current_exe().context("cannot find smactl's own executable")
}

fn spawn_stage(role: &str, cfg_path: &Path, dir: &Path, phase_ns: u64) -> anyhow::Result<(Child, PathBuf)> {
    let summary = dir.join(format!("{role}.json"));
    let _ = std::fs::remove_file(&summary);
    let log = std::fs::File::create(dir.join(format!("{role}.log")))?;
    let child = Command::new(self_exe()?)
        .args(["bench-stage", role, "--config"])
        .arg(cfg_path)
        .arg("--dir")
        .arg(dir)
        .arg("--summary")
        .arg(&summary)
        .arg("--phase-ns")
        .arg(phase_ns.to_string())
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("cannot start bench stage {role}"))?;
    Ok((child, summary))
}

fn wait_child(c: &mut Child, within: Duration) -> Option<std::process::ExitStatus> {
    let end = Instant::now() + within;
    loop {
        if let Ok(Some(st)) = c.try_wait() {
            return Some(st);
        }
        if Instant::now() >= end {
            let _ = c.kill();
            return c.wait().ok();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn read_json(p: &Path) -> anyhow::Result<Value> {
    let t = std::fs::read_to_string(p).with_context(|| format!("no summary at {}", p.display()))?;
    Ok(serde_json::from_str(&t)?)
}

fn stage_log_tail(dir: &Path, role: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{role}.log"))).unwrap_or_default().lines().rev().take(3).collect::<Vec<_>>().join(" | ")
}

/// The floor: a child at the DAQ's priority and CPU sleeping to absolute deadlines.
fn run_floor(cfg_path: &Path, cfg: &Config, dir: &Path) -> anyhow::Result<PathFigures> {
    let (mut c, summary) = spawn_stage("floor", cfg_path, dir, 0)?;
    let st = wait_child(&mut c, Duration::from_secs_f64(cfg.run.duration_s + 30.0));
    if !st.is_some_and(|s| s.success()) {
        anyhow::bail!("floor measurement failed: {}", stage_log_tail(dir, "floor"));
    }
    Ok(serde_json::from_value(read_json(&summary)?)?)
}

/// cyclictest with the same rate, priority and CPU, when it is installed.
fn run_cyclictest(cfg: &Config) -> Option<PathFigures> {
    let period_us = (1e6 / cfg.run.rate_hz).round().max(1.0) as u64;
    let loops = (cfg.run.duration_s * cfg.run.rate_hz).round() as u64;
    let cpu = cfg.rt.daq.cpus.first().copied().unwrap_or(0);
    let out = Command::new("cyclictest")
        .args(["-m", "-q", "-p", &cfg.rt.daq.priority.to_string(), "-a", &cpu.to_string(), "-i", &period_us.to_string()])
        .args(["-l", &loops.to_string(), "-h", "20000"])
        .stdin(Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut h = latency_histogram();
    let mut max_us = 0.0f64;
    let mut overflows = 0u64;
    for l in text.lines() {
        if let Some(v) = l.strip_prefix("# Max Latencies:") {
            max_us = v.split_whitespace().next().and_then(|x| x.parse().ok()).unwrap_or(0.0);
        } else if let Some(v) = l.strip_prefix("# Histogram Overflows:") {
            overflows = v.split_whitespace().next().and_then(|x| x.parse().ok()).unwrap_or(0);
        } else if !l.starts_with('#') {
            let mut it = l.split_whitespace();
            if let (Some(a), Some(b)) = (it.next(), it.next()) {
                if let (Ok(us), Ok(n)) = (a.parse::<u64>(), b.parse::<u64>()) {
                    if n > 0 {
                        let _ = h.record_n((us * 1000).max(1), n);
                    }
                }
            }
        }
    }
    if overflows > 0 {
        let _ = h.record_n(20_000_000, overflows);
    }
    let mut f = PathFigures::from_percentiles(&Percentiles::of(&h));
    f.max_us = f.max_us.max(max_us);
    f.deadline_misses = h.count_between(period_us * 1000 + 1, u64::MAX);
    f.ccdf = ccdf(&h);
    Some(f)
}

fn u(v: &Value, path: &[&str]) -> u64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_u64().unwrap_or(0)
}

/// The iceoryx2 pipeline through `smactl up`.
fn run_iceoryx2(
    cfg_path: &Path,
    cfg: &Config,
    dir: &Path,
    no_rt: bool,
    rate: Option<f64>,
    duration: Option<f64>,
) -> anyhow::Result<(PathFigures, Hists)> {
    run_chain(cfg_path, cfg, dir, TransportKind::Iox, 0, no_rt, rate, duration)
}

/// The Unix-socket chain: the same three processes, the same stage code, over Unix
/// datagram sockets (`--transport uds`); daq-proc's ticks `phase_ns` after the grid of
/// whole periods.
fn run_uds(cfg_path: &Path, cfg: &Config, dir: &Path, phase_ns: u64) -> anyhow::Result<(PathFigures, Hists)> {
    // a prefix of its own: with --interleave both chains run at once
    let mut c = cfg.clone();
    c.ipc.prefix = format!("{}u", cfg.ipc.prefix);
    run_chain(cfg_path, &c, dir, TransportKind::Uds, phase_ns, false, None, None)
}

/// One chain through `smactl up`, over `transport`.
#[allow(clippy::too_many_arguments)]
fn run_chain(
    cfg_path: &Path,
    cfg: &Config,
    dir: &Path,
    transport: TransportKind,
    tick_phase_ns: u64,
    no_rt: bool,
    rate: Option<f64>,
    duration: Option<f64>,
) -> anyhow::Result<(PathFigures, Hists)> {
    let common = CommonArgs {
        config: Some(cfg_path.to_path_buf()),
        no_rt,
        rate,
        duration,
        ipc_prefix: Some(cfg.ipc.prefix.clone()),
        transport,
        tick_phase_ns,
        ..CommonArgs::default()
    };
    let run_cfg = common.load().map_err(anyhow::Error::msg)?;
    let report = up::up(&common, &run_cfg, dir, None, None)?;
    if !report.failures.is_empty() {
        let f: Vec<String> = report.failures.iter().map(|(n, s, l)| format!("{n}: {s}: {l}")).collect();
        anyhow::bail!("{} chain failed: {}", transport.name(), f.join("; "));
    }
    let p = &report.processes;
    let sup = p.get("supply").ok_or_else(|| anyhow::anyhow!("no supply-proc summary"))?;
    let e2e: Percentiles = serde_json::from_value(sup["end_to_end"].clone())?;
    let mut f = PathFigures::from_percentiles(&e2e);
    let n_ticks = (run_cfg.run.duration_s * run_cfg.run.rate_hz).round() as u64;
    let applied = u(sup, &["applied_ticks"]);
    for (name, v) in p.iter() {
        let m = u(v, &["stats", "deadline_misses"]);
        f.gaps += u(v, &["stats", "gaps"]);
        f.stage_misses.insert(name.clone(), m);
        // a controller's miss is a late command, which supply-proc's count already holds
        if !name.starts_with("ctrl") {
            f.deadline_misses += m;
        }
    }
    f.unapplied = n_ticks.saturating_sub(applied);
    f.deadline_misses += f.unapplied;
    for k in ["hop_daq_publish", "hop_ctrl_receive", "hop_ctrl_compute", "hop_supply_receive", "hop_apply", "hop_transport"] {
        if let Ok(h) = serde_json::from_value::<Percentiles>(sup[k].clone()) {
            f.hops.insert(k.trim_start_matches("hop_").to_string(), h);
        }
    }
    f.ccdf = serde_json::from_value(sup["end_to_end_ccdf"].clone()).unwrap_or_default();
    let hists = serde_json::from_value(sup["histograms"].clone()).unwrap_or_default();
    Ok((f, hists))
}

/// Run the benchmark.
pub fn run(a: &BenchArgs) -> anyhow::Result<BenchReport> {
    let cfg = bench_config(a)?;
    std::fs::create_dir_all(&a.workdir)?;
    let cfg_path = a.workdir.join("bench.toml");
    std::fs::write(&cfg_path, cfg.to_toml())?;
    sma_os::install_signal_handlers();
    let step = |s: &str| eprintln!("bench: {s} ({} channels, {} Hz, {} s)", cfg.run.channels, cfg.run.rate_hz, cfg.run.duration_s);

    step("floor: timer wake-up latency");
    let floor = run_floor(&cfg_path, &cfg, &a.workdir)?;
    let cyclictest = if which("cyclictest") {
        step("cyclictest");
        run_cyclictest(&cfg)
    } else {
        eprintln!("bench: cyclictest not installed (Debian: apt-get install rt-tests): floor from smactl's own timer loop only");
        None
    };
    // the two chains in alternating segments, so that a noisy stretch of a shared machine
    // lands on both (run one after the other, the same build once measured the same control
    // work 58 us at p50 in one path and 93 us in the other)
    // (with --interleave both run at once, half a period apart: one segment)
    let with_uds = !a.skip_uds;
    let interleave = a.interleave && with_uds;
    let segments = if interleave { 1 } else { a.segments.clamp(1, ((cfg.run.duration_s / MIN_SEGMENT_S).floor() as usize).max(1)) };
    let period_ns = (1e9 / cfg.run.rate_hz).round() as u64;
    let (seg_path, seg_cfg) = if segments == 1 {
        (cfg_path.clone(), cfg.clone())
    } else {
        let mut c = cfg.clone();
        c.run.duration_s = cfg.run.duration_s / segments as f64;
        c.run.score_from_s = c.run.duration_s * 0.5;
        let p = a.workdir.join("bench-segment.toml");
        std::fs::write(&p, c.to_toml())?;
        (p, c)
    };
    let (mut iox_parts, mut uds_parts) = (Vec::new(), Vec::new());
    let mut pairs = Vec::new();
    for i in 0..segments {
        if sma_os::stop_requested() {
            break;
        }
        let seg = |what: &str| {
            if segments > 1 {
                step(&format!("{what}, segment {} of {segments} ({:.1} s)", i + 1, seg_cfg.run.duration_s))
            } else {
                step(what)
            }
        };
        if interleave {
            // daq-proc ticks on the grid of whole periods, the socket chain's DAQ half a
            // period after it: each tick's chain runs while the other's is idle, and a noisy
            // stretch of the machine lands on both ticks of every period. Both run the same
            // number of ticks, so what one runs alone at the start the other runs alone at
            // the end.
            step("iceoryx2 pipeline and Unix-domain-socket chain at once, half a period apart, real-time on");
            let d = a.workdir.join("uds-0");
            let (x, y) = std::thread::scope(|sc| {
                let u = sc.spawn(|| run_uds(&seg_path, &seg_cfg, &d, period_ns / 2));
                let x = run_iceoryx2(&seg_path, &seg_cfg, &a.workdir.join("iceoryx2-0"), false, None, None);
                (x, u.join())
            });
            iox_parts.push(x?);
            uds_parts.push(y.map_err(|_| anyhow::anyhow!("the Unix-socket chain's thread panicked"))??);
            break;
        }
        // which chain goes first alternates (iceoryx2 first in even pairs): a machine that
        // speeds up or slows down through the run favours neither
        let uds_first = with_uds && i % 2 == 1;
        let run_uds_segment = |uds_parts: &mut Vec<(PathFigures, Hists)>| -> anyhow::Result<()> {
            seg("Unix-domain-socket chain, real-time on");
            uds_parts.push(run_uds(&seg_path, &seg_cfg, &a.workdir.join(format!("uds-{i}")), 0)?);
            Ok(())
        };
        if uds_first {
            run_uds_segment(&mut uds_parts)?;
        }
        if sma_os::stop_requested() {
            break;
        }
        seg("iceoryx2 pipeline, real-time on");
        iox_parts.push(run_iceoryx2(&seg_path, &seg_cfg, &a.workdir.join(format!("iceoryx2-{i}")), false, None, None)?);
        if with_uds && !uds_first && !sma_os::stop_requested() {
            run_uds_segment(&mut uds_parts)?;
        }
        if let (Some((x, _)), Some((y, _))) = (iox_parts.last(), uds_parts.last()) {
            if iox_parts.len() == uds_parts.len() {
                let hop_p99 = |f: &PathFigures, k: &str| f.hops.get(k).map_or(f64::NAN, |h| h.p99_us);
                pairs.push(SegmentPair {
                    iceoryx2_p50_us: x.p50_us,
                    iceoryx2_p99_us: x.p99_us,
                    uds_p50_us: y.p50_us,
                    uds_p99_us: y.p99_us,
                    iceoryx2_compute_p99_us: hop_p99(x, "ctrl_compute"),
                    uds_compute_p99_us: hop_p99(y, "ctrl_compute"),
                    iceoryx2_transport_p99_us: hop_p99(x, "transport"),
                    uds_transport_p99_us: hop_p99(y, "transport"),
                    uds_first,
                });
            }
        }
    }
    if iox_parts.is_empty() {
        anyhow::bail!("stopped before the iceoryx2 pipeline was measured");
    }
    let iox = pool(iox_parts);
    let uds = if uds_parts.is_empty() { None } else { Some(pool(uds_parts)) };
    let compute = iox.hops.get("ctrl_compute").cloned().unwrap_or_default();
    let nort = if a.skip_nort || sma_os::stop_requested() {
        None
    } else {
        step("iceoryx2 pipeline, real-time off");
        Some(run_iceoryx2(&cfg_path, &cfg, &a.workdir.join("iceoryx2_nort"), true, None, None)?.0)
    };
    let mut sweep = Vec::new();
    for &r in &a.sweep {
        if sma_os::stop_requested() {
            break;
        }
        eprintln!("bench: sweep {r} Hz, {} s", a.sweep_duration_s);
        let dir = a.workdir.join(format!("sweep-{r}"));
        let (f, _) = run_iceoryx2(&cfg_path, &cfg, &dir, false, Some(r), Some(a.sweep_duration_s))?;
        let ticks = (a.sweep_duration_s * r).round().max(1.0);
        sweep.push(SweepRow {
            rate_hz: r,
            deadline_miss_pct: 100.0 * f.deadline_misses as f64 / ticks,
            gaps: f.gaps,
            p99_us: f.p99_us,
            p50_us: f.p50_us,
        });
    }
    let budget = 2.0 * floor.p50_us + compute.p50_us + 10.0;
    let checks = Checks {
        iceoryx2_p99_below_uds: uds.as_ref().map(|u| iox.p99_us < u.p99_us),
        uds_over_iceoryx2_p99: uds.as_ref().map(|u| u.p99_us / iox.p99_us),
        p50_budget_us: budget,
        iceoryx2_p50_within_budget: iox.p50_us <= budget,
    };
    let leftovers = cfg.ipc.shm_files();
    if !leftovers.is_empty() {
        eprintln!("bench: warning: {} file(s) left in /dev/shm: {}", leftovers.len(), leftovers.join(", "));
    }
    Ok(BenchReport {
        rate_hz: cfg.run.rate_hz,
        channels: cfg.run.channels,
        duration_s: cfg.run.duration_s,
        machine: machine(),
        cpus: cfg.rt.supply.cpus.clone(),
        daq_cpus: cfg.rt.daq.cpus.clone(),
        rig_helper_cpus: cfg.rt.daq_rig_helper_cpus.clone(),
        shards: cfg.ctrl_ranges().len(),
        ctrl_cpus: (0..cfg.ctrl_ranges().len()).map(|i| cfg.rt.ctrl_of(i).cpus).collect(),
        max_channels: MAX_CHANNELS,
        floor,
        cyclictest,
        iceoryx2: iox,
        iceoryx2_nort: nort,
        uds,
        segments,
        interleaved: interleave,
        compute,
        checks,
        pair_summary: if pairs.len() > 1 { PairSummary::of(&pairs) } else { None },
        pairs: if pairs.len() > 1 { pairs } else { Vec::new() },
        sweep,
    })
}

fn which(prog: &str) -> bool {
    std::env::var_os("PATH").is_some_and(|p| std::env::split_paths(&p).any(|d| d.join(prog).is_file()))
}

// ---------------------------------------------------------------------------------------
// The floor (hidden subcommand `smactl bench-stage floor`): a process of its own, so that
// it runs with the same real-time settings as the stages, on their CPU.

/// Run one benchmark stage (a child of `smactl bench`): `floor`, the timer loop.
pub fn stage(role: &str, cfg_path: &Path, _dir: &Path, summary: &Path, _phase_ns: u64) -> anyhow::Result<()> {
    if role != "floor" {
        anyhow::bail!("unknown bench stage `{role}` (floor; the chains run the pipeline's own processes)");
    }
    let cfg = Config::load(cfg_path).map_err(|e| anyhow::anyhow!("{e}"))?;
    sma_os::install_signal_handlers();
    let period_ns = (1e9 / cfg.run.rate_hz).round() as u64;
    let n_ticks = (cfg.run.duration_s * cfg.run.rate_hz).round() as u64;
    sma_os::rt::apply(&cfg.rt.daq, "bench floor")?;
    let mut h = latency_histogram();
    let mut misses = 0;
    let t0 = sma_os::now_ns() + 10 * period_ns;
    for k in 0..n_ticks {
        if sma_os::stop_requested() {
            break;
        }
        let deadline = t0 + k * period_ns;
        sma_os::sleep_until_ns(deadline);
        let lat = sma_os::now_ns().saturating_sub(deadline);
        h.saturating_record(lat.max(1));
        if lat > period_ns {
            misses += 1;
        }
    }
    let mut f = PathFigures::from_percentiles(&Percentiles::of(&h));
    f.deadline_misses = misses;
    f.ccdf = ccdf(&h);
    std::fs::write(summary, serde_json::to_string_pretty(&f)?)?;
    Ok(())
}

mod print;
mod report;
pub use print::{plot, print};
pub use report::*;
