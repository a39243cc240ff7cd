//! `smactl up`: the main job. Starts the pipeline's processes (logger, supply, every
//! controller instance, then daq, so that nothing can command before a safe output exists and
//! no frame is published before its subscribers are up), waits for the run, stops them with
//! SIGTERM in a safe order, and prints one summary.
//!
//! A child that dies early is reported with its exit status, and the others are stopped at
//! once: daq first (no new frames), then the controllers, then supply-proc, which writes 0 A
//! on every output as it exits; the logger last so it sees everything.

use serde_json::Value;
use sma_runtime::proc::CommonArgs;
use sma_settings::Config;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// One started process.
pub(crate) struct Proc {
    pub(crate) name: String,
    child: Child,
    summary: PathBuf,
    pub(crate) log: PathBuf,
    status: Option<ExitStatus>,
}

impl Proc {
    /// How it ended, once it has (without waiting): None while it runs.
    pub(crate) fn exited(&mut self) -> Option<String> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status.as_ref().map(describe)
    }
}

/// Start process binary `bin` as `name`, with the common arguments, `extra`, and its summary
/// and log (stdout and stderr) in `workdir`.
pub(crate) fn spawn(bins: &Path, base_args: &[String], workdir: &Path, name: &str, bin: &str, extra: &[String]) -> anyhow::Result<Proc> {
    let summary = workdir.join(format!("{name}.json"));
    let log = workdir.join(format!("{name}.log"));
    let _ = std::fs::remove_file(&summary);
    let logf = std::fs::File::create(&log)?;
    let child = Command::new(bins.join(bin))
        .args(base_args)
        .args(extra)
        .arg("--summary")
        .arg(&summary)
        .stdin(Stdio::null())
        .stdout(logf.try_clone()?)
        .stderr(logf)
        .spawn()
        .map_err(|e| anyhow::anyhow!("cannot start {bin}: {e}"))?;
    Ok(Proc { name: name.to_string(), child, summary, log, status: None })
}

/// The process binaries `names`, beside smactl, or an error saying how to build them.
pub(crate) fn find_bins(names: &[&str]) -> anyhow::Result<PathBuf> {
    let bins = bin_dir();
    for b in names {
        if !bins.join(b).exists() {
            anyhow::bail!("{} not found beside smactl (build the workspace: cargo build --release)", bins.join(b).display());
        }
    }
    Ok(bins)
}

/// What `smactl up` found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct UpReport {
    /// Process summaries by name.
    pub processes: serde_json::Map<String, Value>,
    /// Processes that failed: (name, status, last lines of its log).
    pub failures: Vec<(String, String, String)>,
    /// Whether the run was stopped by a signal to smactl.
    pub interrupted: bool,
    /// Files of the run left in /dev/shm after cleanup.
    pub shm_leftovers: Vec<String>,
    /// Wall time of the run (s).
    pub wall_s: f64,
}

/// Where the process binaries live: beside the running executable (cargo puts them there).
pub fn bin_dir() -> PathBuf {
    std::env::current_exe().ok().and_then(|p| p.parent().map(Path::to_path_buf)).unwrap_or_else(|| PathBuf::from("."))
}

fn describe(st: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("killed by signal {s} ({})", nix::sys::signal::Signal::try_from(s).map(|x| x.as_str()).unwrap_or("?")),
        _ => "unknown status".into(),
    }
}

pub(crate) fn tail(p: &Path, lines: usize) -> String {
    let t = std::fs::read_to_string(p).unwrap_or_default();
    let v: Vec<&str> = t.lines().collect();
    v[v.len().saturating_sub(lines)..].join("\n")
}

fn term(p: &Proc) {
    if p.status.is_none() {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(p.child.id() as i32), nix::sys::signal::Signal::SIGTERM);
    }
}

fn reap(p: &mut Proc, within: Duration) {
    let end = Instant::now() + within;
    while p.status.is_none() {
        if let Ok(Some(st)) = p.child.try_wait() {
            p.status = Some(st);
            break;
        }
        if Instant::now() >= end {
            let _ = p.child.kill();
            p.status = p.child.wait().ok();
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Stop every process in the safe order, each within `grace`.
pub(crate) fn stop_all(procs: &mut [Proc], grace: Duration) {
    // daq first, then controllers, then supply (0 A on exit), logger last
    let rank = |n: &str| match n {
        n if n.starts_with("daq") => 0,
        n if n.starts_with("ctrl") => 1,
        n if n.starts_with("supply") => 2,
        _ => 3,
    };
    for r in 0..4 {
        for p in procs.iter().filter(|p| rank(&p.name) == r) {
            term(p);
        }
        for p in procs.iter_mut().filter(|p| rank(&p.name) == r) {
            reap(p, grace);
        }
    }
}

/// Run the pipeline. `common` carries the config selection and overrides; the processes get
/// the same arguments.
pub fn up(
    common: &CommonArgs,
    cfg: &Config,
    workdir: &Path,
    dump_commands: Option<&Path>,
    record: Option<&Path>,
) -> anyhow::Result<UpReport> {
    up_with(common, cfg, workdir, dump_commands, record, Hooks::default())
}

/// Called with every running process (name, pid) while a run lasts; true ends the run.
pub type Monitor<'a> = &'a mut dyn FnMut(&[(String, u32)]) -> bool;

/// What a caller of [`up_with`] adds to a plain run.
#[derive(Default)]
pub struct Hooks<'a> {
    /// Extra arguments for a process, by its name (`daq`, `ctrl0`, `supply`, `logger`).
    pub args: Vec<(String, Vec<String>)>,
    /// Processes whose exit, even by a signal, does not end the run (a drill kills them).
    pub may_exit: Vec<String>,
    /// Called with every running process (name, pid) about every 5 ms while the run
    /// lasts; returning true ends the run there.
    pub monitor: Option<Monitor<'a>>,
    /// Called once the processes have stopped, before the run's IPC files are removed
    /// (a caller holding ports of its own closes them here).
    pub stopped: Option<&'a mut dyn FnMut()>,
}

/// [`up`] with [`Hooks`]: `smactl soak` samples the processes' memory from the monitor,
/// `smactl drill` injects its fault there.
pub fn up_with(
    common: &CommonArgs,
    cfg: &Config,
    workdir: &Path,
    dump_commands: Option<&Path>,
    record: Option<&Path>,
    mut hooks: Hooks<'_>,
) -> anyhow::Result<UpReport> {
    let mut need = vec!["daq-proc", "ctrl-proc", "supply-proc", "logger-proc"];
    if cfg.pipeline.bridge {
        need.push("bridge-proc");
    }
    let bins = find_bins(&need)?;
    sma_os::install_signal_handlers();
    std::fs::create_dir_all(workdir)?;
    let base_args = common.to_args();
    let mut procs: Vec<Proc> = Vec::new();
    let start = Instant::now();
    let hook_args = std::mem::take(&mut hooks.args);
    let spawn = |name: &str, bin: &str, extra: &[String]| -> anyhow::Result<Proc> {
        let mut extra = extra.to_vec();
        extra.extend(hook_args.iter().filter(|(n, _)| n == name).flat_map(|(_, a)| a.iter().cloned()));
        spawn(&bins, &base_args, workdir, name, bin, &extra)
    };
    if record.is_some() && !cfg.pipeline.logger {
        anyhow::bail!("--record needs logger-proc, but pipeline.logger = false in {}", cfg.source);
    }
    if cfg.pipeline.logger {
        let extra: Vec<String> = match record {
            Some(p) => vec!["--record".into(), p.display().to_string()],
            None => vec![],
        };
        procs.push(spawn("logger", "logger-proc", &extra)?);
    }
    if cfg.pipeline.bridge {
        procs.push(spawn("bridge", "bridge-proc", &[])?);
    }
    let supply_extra: Vec<String> = match dump_commands {
        Some(p) => vec!["--dump-commands".into(), p.display().to_string()],
        None => vec![],
    };
    procs.push(spawn("supply", "supply-proc", &supply_extra)?);
    for i in 0..cfg.ctrl_ranges().len() {
        procs.push(spawn(&format!("ctrl{i}"), "ctrl-proc", &["--instance".into(), i.to_string()])?);
    }
    procs.push(spawn("daq", "daq-proc", &[])?);

    let mut failures = Vec::new();
    let mut interrupted = false;
    loop {
        std::thread::sleep(Duration::from_millis(5));
        let running: Vec<(String, u32)> = procs.iter().filter(|p| p.status.is_none()).map(|p| (p.name.clone(), p.child.id())).collect();
        if let Some(m) = hooks.monitor.as_mut() {
            if m(&running) {
                break;
            }
        }
        if sma_os::stop_requested() {
            interrupted = true;
            break;
        }
        let mut daq_done = false;
        let mut died = false;
        for p in procs.iter_mut() {
            if p.status.is_none() {
                if let Ok(Some(st)) = p.child.try_wait() {
                    p.status = Some(st);
                    if st.success() {
                        daq_done |= p.name == "daq";
                    } else if !hooks.may_exit.contains(&p.name) {
                        failures.push((p.name.clone(), describe(&st), tail(&p.log, 5)));
                        // the logger and the bridge are not part of the loop: losing one costs
                        // the recording or the live view, not the run
                        let watcher = p.name == "logger" || p.name == "bridge";
                        if watcher {
                            eprintln!("smactl: {} {}: the run goes on without it (its log: {})", p.name, describe(&st), p.log.display());
                        }
                        died |= !watcher;
                    }
                    // else a drill's doing: the run goes on without it
                }
            }
        }
        if daq_done || died {
            break;
        }
    }
    // let the last tick's messages land before stopping the rest
    if failures.is_empty() && !interrupted {
        std::thread::sleep(Duration::from_millis(30));
    }
    stop_all(&mut procs, Duration::from_millis(800));
    for p in &procs {
        if let Some(st) = &p.status {
            let by_us = !st.success() && st.code().is_none();
            let expected = hooks.may_exit.contains(&p.name);
            if !st.success() && !by_us && !expected && !failures.iter().any(|f| f.0 == p.name) {
                failures.push((p.name.clone(), describe(st), tail(&p.log, 5)));
            }
        }
    }
    if let Some(f) = hooks.stopped.as_mut() {
        f();
    }
    let removed = cfg.ipc.remove_leftovers();
    let _ = removed;
    let mut processes = serde_json::Map::new();
    for p in &procs {
        let v = std::fs::read_to_string(&p.summary).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or(Value::Null);
        processes.insert(p.name.clone(), v);
    }
    Ok(UpReport { processes, failures, interrupted, shm_leftovers: cfg.ipc.shm_files(), wall_s: start.elapsed().as_secs_f64() })
}

fn f(v: &Value, path: &[&str]) -> Option<f64> {
    let mut x = v;
    for k in path {
        x = x.get(k)?;
    }
    x.as_f64()
}

/// Print the one summary of a run.
pub fn print(report: &UpReport, cfg: &Config) {
    let p = &report.processes;
    println!(
        "{}: {} channel(s) at {:.0} Hz, {:?} clock, {:.1} s of rig time in {:.1} s{}",
        if cfg.name.is_empty() { "run" } else { &cfg.name },
        cfg.run.channels,
        cfg.run.rate_hz,
        cfg.run.clock,
        cfg.run.duration_s,
        report.wall_s,
        if report.interrupted { " (interrupted)" } else { "" }
    );
    // tracking
    println!("{:>3} {:>10} {:>9} {:>8} {:>8}", "ch", "rms %pp", "lag deg", "ratio", "max A");
    let mut rows: Vec<&Value> =
        p.iter().filter(|(k, _)| k.starts_with("ctrl")).flat_map(|(_, v)| v["figures"].as_array().into_iter().flatten()).collect();
    rows.sort_by_key(|r| r["channel"].as_u64().unwrap_or(0));
    let show = |v: Option<f64>, d: usize| v.map(|x| format!("{x:.d$}")).unwrap_or_else(|| "-".into());
    let many = rows.len() > 16;
    for r in rows.iter().filter(|r| !many || r["channel"].as_u64().unwrap_or(0) % 8 == 0) {
        println!(
            "{:>3} {:>10} {:>9} {:>8} {:>8}",
            r["channel"].as_u64().unwrap_or(0),
            show(r["rms_error_pct_pp"].as_f64(), 2),
            show(r["phase_lag_deg"].as_f64(), 1),
            show(r["amplitude_ratio"].as_f64(), 3),
            show(r["max_current_a"].as_f64(), 2)
        );
    }
    if many {
        let rms: Vec<f64> = rows.iter().filter_map(|r| r["rms_error_pct_pp"].as_f64()).collect();
        let mean = rms.iter().sum::<f64>() / rms.len().max(1) as f64;
        let worst = rms.iter().cloned().fold(f64::MIN, f64::max);
        println!("    (every 8th channel shown; all {}: mean rms {mean:.2} %pp, worst {worst:.2} %pp)", rows.len());
    }
    // stages
    println!(
        "{:<8} {:>9} {:>9} {:>7} {:>11} {:>10} {:>12} {:>14}",
        "stage", "ticks", "misses", "gaps", "worst us", "max dt ms", "heap allocs", "pool/publish"
    );
    for (name, v) in p.iter() {
        let s = &v["stats"];
        if s.is_null() {
            println!("{name:<8} (no summary)");
            continue;
        }
        let u = |k: &str| s[k].as_u64().unwrap_or(0);
        println!(
            "{:<8} {:>9} {:>9} {:>7} {:>11.1} {:>10.2} {:>12} {:>14}",
            name,
            u("ticks"),
            u("deadline_misses"),
            u("gaps"),
            s["worst_cycle_ns"].as_f64().unwrap_or(0.0) / 1e3,
            s["max_interval_ns"].as_f64().unwrap_or(0.0) / 1e6,
            u("loop_allocs"),
            format!("{}/{}", u("loop_pool_allocs"), u("loop_publishes"))
        );
    }
    if let Some(sup) = p.get("supply") {
        let e = &sup["end_to_end"];
        println!(
            "end-to-end latency (t_sample -> t_apply), {} samples: p50 {} us, p99 {} us, p99.9 {} us, max {} us",
            e["samples"],
            show(f(e, &["p50_us"]), 1),
            show(f(e, &["p99_us"]), 1),
            show(f(e, &["p999_us"]), 1),
            show(f(e, &["max_us"]), 1)
        );
        let guard = match sup["wire_model_peak_c"].as_f64() {
            Some(t) => format!(", thermal guard's hottest wire {t:.0} C of {:.0}", sup["t_wire_max_c"].as_f64().unwrap_or(f64::NAN)),
            None => ", thermal guard off".to_string(),
        };
        println!(
            "supply: {} ticks applied, {} rejected/clamped commands, {} watchdog trips{guard}, outputs at 0 A on exit",
            sup["applied_ticks"],
            sup["rejected_nonfinite"].as_u64().unwrap_or(0)
                + sup["clamped_negative"].as_u64().unwrap_or(0)
                + sup["clamped_above_i_max"].as_u64().unwrap_or(0)
                + sup["rejected_wrong_owner"].as_u64().unwrap_or(0),
            sup["watchdog_trips"]
        );
    }
    if let Some(lg) = p.get("logger") {
        if let Some(sv) = lg["services"].as_array() {
            let parts: Vec<String> =
                sv.iter().take(5).map(|s| format!("{} {}/{}", s["service"].as_str().unwrap_or("?"), s["samples"], s["gaps"])).collect();
            println!("logger (samples/gaps): {}", parts.join(", "));
        }
        if let Some(r) = lg["record"].as_str() {
            println!("recorded {} messages to {r} ({} dropped for backlog)", lg["recorded_messages"], lg["backlog_drops"]);
        }
    }
    if let Some(b) = p.get("bridge").filter(|b| !b.is_null()) {
        let sv = &b["served"];
        println!(
            "live view: {} Foxglove messages to at most {} client(s){}, {} Zenoh samples as sma/{}/**; {} samples lost before serving",
            sv["foxglove_messages"],
            sv["foxglove_clients_max"],
            b["foxglove"].as_str().map(|a| format!(" on ws://{a}")).unwrap_or_default(),
            sv["zenoh_samples"],
            b["rig"].as_str().unwrap_or("?"),
            b["stats"]["gaps"]
        );
    }
    for w in warnings(p, cfg) {
        println!("warning: {w}");
    }
    for (n, st, log) in &report.failures {
        println!("FAILED: {n}: {st}");
        for l in log.lines() {
            println!("    {l}");
        }
    }
    if !report.shm_leftovers.is_empty() {
        println!("warning: {} file(s) of the run left in /dev/shm", report.shm_leftovers.len());
    }
}

/// What a user should not miss in a run's summaries: real-time settings a process was
/// refused (one line per process, with how to grant them; the children's own warnings stay
/// in their logs), a controller whose work does not fit the period (realtime), and a latched
/// watchdog fault behind the tracking figures, with its kind.
pub fn warnings(p: &serde_json::Map<String, Value>, cfg: &Config) -> Vec<String> {
    let mut w = Vec::new();
    for (name, v) in p {
        let refused: Vec<&str> = v["rt"]["problems"].as_array().map(|a| a.iter().filter_map(Value::as_str).collect()).unwrap_or_default();
        if !refused.is_empty() {
            w.push(format!("{name}: real-time setup refused, it ran without: {}", refused.join("; ")));
        }
    }
    let period_us = 1e6 / cfg.run.rate_hz;
    if cfg.run.clock == sma_settings::config::ClockMode::Realtime {
        for (name, v) in p.iter().filter(|(k, _)| k.starts_with("ctrl")) {
            let c_us = v["compute_p50_ns"].as_f64().unwrap_or(0.0) / 1e3;
            let ticks = v["stats"]["ticks"].as_f64().unwrap_or(0.0);
            let late = v["stats"]["deadline_misses"].as_f64().unwrap_or(0.0);
            if c_us >= 0.7 * period_us {
                let ch = &v["channels"];
                w.push(format!(
                    "{name}'s control work for channels {}..{} takes {c_us:.1} us per tick at p50, {:.0} % of the {period_us:.0} us period ({:.0} % of its commands late): lower run.rate_hz, split the channels over more controller instances on other CPUs (pipeline.ctrl_instances, rt.ctrl_instance_cpus), or use the lighter paper's law (controller.mode = \"paper\")",
                    ch[0],
                    ch[1],
                    100.0 * c_us / period_us,
                    100.0 * late / ticks.max(1.0)
                ));
            }
        }
    }
    if let Some(n) = p.get("supply").and_then(|s| s["wire_hot_trips"].as_u64()).filter(|n| *n > 0) {
        w.push(format!(
            "supply-proc's thermal guard tripped {n} time(s): its own model of a wire, driven by the current flowing (measured, else written), passed safety.t_wire_max_c, whatever the controller's estimate said; every output was at 0 A from the trip on (supply-proc's log names the channel)"
        ));
    }
    if let Some((n, sup)) = p.get("supply").and_then(|s| Some((s["watchdog_trips"].as_u64()?, s))).filter(|(n, _)| *n > 0) {
        let frames = sup["watchdog_frame_trips"].as_u64().unwrap_or(0);
        let cause = match (frames, n - frames.min(n)) {
            (0, _) => "the time watchdog: no command reached supply-proc within its window".to_string(),
            (_, 0) => "the frame watchdog: the commands stopped answering the DAQ's frames".to_string(),
            (f, t) => format!("{f} by the frame watchdog (commands stopped answering the DAQ's frames), {t} by the time watchdog (no command within its window)"),
        };
        w.push(format!(
            "supply-proc's watchdog tripped {n} time(s), {cause}; a process held off the CPU (a refusal above, or a stall: see max dt) is the usual reason. Every output was at 0 A from the trip on, so the tracking figures above are not the controller's (`smactl reset` clears a latched fault in a running rig)"
        ));
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_controller_over_its_period_and_a_watchdog_trip_are_named() {
        let mut cfg = Config::default();
        cfg.run.rate_hz = 10_000.0;
        cfg.run.clock = sma_settings::config::ClockMode::Realtime;
        let p: serde_json::Map<String, Value> = serde_json::from_str(
            r#"{"ctrl0": {"compute_p50_ns": 127000, "channels": [0, 64], "stats": {"ticks": 1000, "deadline_misses": 440}},
                "ctrl1": {"compute_p50_ns": 30000, "channels": [64, 64], "stats": {"ticks": 1000, "deadline_misses": 0}},
                "supply": {"watchdog_trips": 1, "watchdog_frame_trips": 1}}"#,
        )
        .unwrap();
        let w = warnings(&p, &cfg);
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w[0].starts_with("ctrl0's control work for channels 0..64 takes 127.0 us per tick at p50, 127 % of the 100 us period (44 % of its commands late)"), "{}", w[0]);
        assert!(w[1].contains("watchdog tripped 1 time(s), the frame watchdog"), "{}", w[1]);
        // at 1 kHz the same work fits, and a run without a trip says nothing
        cfg.run.rate_hz = 1000.0;
        let p: serde_json::Map<String, Value> = serde_json::from_str(
            r#"{"ctrl0": {"compute_p50_ns": 127000, "channels": [0, 64], "stats": {}}, "supply": {"watchdog_trips": 0}}"#,
        )
        .unwrap();
        assert!(warnings(&p, &cfg).is_empty());
    }

    #[test]
    fn refused_real_time_settings_give_one_line_per_process_with_the_fix() {
        let cfg = Config::default();
        let fifo = "SCHED_FIFO priority 78 refused (OS(1)): grant CAP_SYS_NICE (setpriv --ambient-caps +sys_nice, or AmbientCapabilities= in the unit) or raise the real-time priority limit (ulimit -r, LimitRTPRIO=)";
        let lock = "mlockall refused (EPERM): grant CAP_IPC_LOCK";
        let p: serde_json::Map<String, Value> = serde_json::from_value(serde_json::json!({
            "daq": {"rt": {"fifo": false, "problems": [lock, fifo]}},
            "ctrl0": {"rt": {"fifo": true, "problems": []}, "stats": {}},
            "logger": {"rt": {"problems": [fifo]}},
            "supply": {"watchdog_trips": 0}
        }))
        .unwrap();
        let w = warnings(&p, &cfg);
        assert_eq!(w.len(), 2, "{w:?}");
        assert_eq!(w[0], format!("daq: real-time setup refused, it ran without: {lock}; {fifo}"));
        assert!(w[1].starts_with("logger: real-time setup refused") && w[1].contains("CAP_SYS_NICE"), "{}", w[1]);
    }
}
