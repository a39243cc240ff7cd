//! MCAP recordings read by an independent reader (PyPI `mcap` + `mcap-ros1-support`).

use serde_json::Value;
use sma_tests::{bin, Isolated};
use std::process::Command;

/// Make sure the independent reader is installed (PyPI is one of the reachable registries).
fn ensure_reader() {
    let ok = Command::new("python3").args(["-c", "import mcap, mcap_ros1"]).status().map(|s| s.success()).unwrap_or(false);
    if !ok {
        let st =
            Command::new("python3").args(["-m", "pip", "install", "-q", "mcap", "mcap-ros1-support"]).status().expect("python3 -m pip");
        assert!(st.success(), "could not install the independent MCAP reader (pip install mcap mcap-ros1-support)");
    }
}

fn check(path: &std::path::Path) -> Value {
    ensure_reader();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("py/check_mcap.py");
    let out = Command::new("python3").arg(&script).arg(path).output().expect("python3");
    assert!(
        out.status.success(),
        "the independent reader failed (pip install mcap mcap-ros1-support): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn every_topic_of_a_recording_decodes_with_one_message_per_tick_and_no_gaps() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("rec");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fig11.mcap");
    let json = dir.path().join("up.json");
    let out = Command::new(bin("smactl"))
        .args(["up", "--scenario", "fig11", "--record"])
        .arg(&file)
        .arg("--json")
        .arg(&json)
        .args(iso.args())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let ticks = 3500u64;
    let v = check(&file);
    println!("{v}");
    for (topic, schema) in [
        ("/daq", "sma/DaqFrame"),
        ("/supply/cmd", "sma/SupplyCmd"),
        ("/ctrl/state", "sma/CtrlState"),
        ("/supply/state", "sma/SupplyState"),
        ("/sim/dac", "sma/SimDac"),
        ("/sim/truth", "sma/SimTruth"),
    ] {
        let t = &v["topics"][topic];
        assert_eq!(t["schema"], schema, "{topic}");
        assert_eq!(t["distinct_seqs"].as_u64(), Some(ticks), "{topic}: {t}");
        assert_eq!(t["first_seq"].as_u64(), Some(0), "{topic}");
        assert_eq!(t["last_seq"].as_u64(), Some(ticks - 1), "{topic}");
        // one message per tick (sim/dac also carries supply-proc's 0 A writes, seq = 2^64-1)
        assert_eq!(t["count"].as_u64().unwrap() - t["no_tick"].as_u64().unwrap(), ticks, "{topic}: {t}");
    }
    assert!(v["topics"]["/sim/dac"]["no_tick"].as_u64().unwrap() >= 1, "the final 0 A write is recorded");
    assert!(v["topics"]["/health/supply"]["count"].as_u64().unwrap() >= 1);
    // the decimated overview: fig11 runs at 100 Hz, logger.overview_hz = 20 -> every 5th tick
    let o = &v["topics"]["/overview/ch00"];
    assert_eq!(o["schema"], "sma/Overview", "{o}");
    assert_eq!(o["count"].as_u64(), Some(ticks / 5), "{o}");
    assert_eq!(o["distinct_seqs"].as_u64(), Some(ticks / 5), "{o}");
    let rec = v["metadata"]["recording"].as_array().unwrap();
    for k in ["config_toml", "software", "host"] {
        assert!(rec.iter().any(|x| x == k), "metadata lacks {k}: {rec:?}");
    }
    assert!(v["metadata"]["logger_accounts"].is_array());
    let up: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(up["processes"]["logger"]["backlog_drops"].as_u64(), Some(0));
}

#[test]
fn replay_reproduces_a_fig11_recording_exactly_and_reports_a_changed_gamma() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("replay");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fig11.mcap");
    let out = Command::new(bin("smactl")).args(["up", "--scenario", "fig11", "--record"]).arg(&file).args(iso.args()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json = dir.path().join("r.json");
    let out = Command::new(bin("smactl")).arg("replay").arg(&file).arg("--json").arg(&json).output().unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["compared"].as_u64(), Some(3500));
    assert_eq!(r["differing"].as_u64(), Some(0));
    // a changed controller
    let mut cfg = sma_settings::scenario::find("fig11").unwrap().config();
    cfg.controller.gamma = 30.0;
    let changed = dir.path().join("gamma30.toml");
    std::fs::write(&changed, cfg.to_toml()).unwrap();
    let out = Command::new(bin("smactl")).arg("replay").arg(&file).arg("--config").arg(&changed).arg("--json").arg(&json).output().unwrap();
    assert!(out.status.success());
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    println!("gamma 30: {r}");
    assert!(r["differing"].as_u64().unwrap() > 0);
    assert!(r["max_abs_diff_a"].as_f64().unwrap() > 0.0);
}

#[test]
fn kill_9_of_the_logger_costs_the_loop_nothing_and_recover_keeps_all_but_the_last_second() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("kill9");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.mcap");
    let json = dir.path().join("up.json");
    // 1 kHz x 64 channels, realtime
    let child = Command::new(bin("smactl"))
        .args(["up", "--scenario", "fish-wave", "--clock", "realtime", "--duration", "5", "--no-rt", "--record"])
        .arg(&file)
        .arg("--json")
        .arg(&json)
        .args(iso.args())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(3500));
    let pg = Command::new("pgrep").args(["-f", &format!("logger-proc.*{}", iso.prefix)]).output().unwrap();
    let pid: i32 = String::from_utf8_lossy(&pg.stdout).lines().next().expect("logger running").trim().parse().unwrap();
    let t_kill = sma_os::now_ns();
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGKILL).unwrap();
    let _ = child.wait_with_output().unwrap();
    let up: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let failures = up["failures"].as_array().unwrap();
    assert_eq!(failures.len(), 1, "{failures:?}");
    assert_eq!(failures[0][0], "logger");
    // the loop ran to its end without a gap
    assert_eq!(up["processes"]["supply"]["applied_ticks"].as_u64(), Some(5000));
    assert_eq!(up["processes"]["supply"]["stats"]["gaps"].as_u64(), Some(0));
    assert_eq!(up["processes"]["daq"]["stats"]["ticks"].as_u64(), Some(5000));
    // recover
    let fixed = dir.path().join("fixed.mcap");
    let rj = dir.path().join("rec.json");
    let out = Command::new(bin("smactl")).arg("recover").arg(&file).arg(&fixed).arg("--json").arg(&rj).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&rj).unwrap()).unwrap();
    assert_eq!(r["was_complete"], Value::Bool(false));
    let lost_s = (t_kill as f64 - r["last_log_time_ns"].as_f64().unwrap()) / 1e9;
    println!("recovered {} messages; lost {lost_s:.3} s before the kill; {}", r["messages"], String::from_utf8_lossy(&out.stdout));
    assert!(lost_s < 1.0, "lost {lost_s:.3} s");
    assert!(r["metadata_records"].as_u64().unwrap() >= 1, "the recording metadata survives");
    // and the independent reader reads the recovered file, every tick contiguous from 0
    let v = check(&fixed);
    let daq = &v["topics"]["/daq"];
    assert_eq!(daq["first_seq"].as_u64(), Some(0));
    assert_eq!(daq["distinct_seqs"].as_u64().unwrap(), daq["last_seq"].as_u64().unwrap() + 1);
}

#[test]
fn sim_records_the_same_format_and_replays_bit_for_bit() {
    let _serial = sma_tests::serial();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("sim.mcap");
    let out = Command::new(bin("smactl")).args(["sim", "--scenario", "fig11", "--record"]).arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v = check(&file);
    for topic in ["/daq", "/supply/cmd", "/ctrl/state", "/supply/state", "/sim/dac"] {
        assert_eq!(v["topics"][topic]["distinct_seqs"].as_u64(), Some(3500), "{topic}");
    }
    let out = Command::new(bin("smactl")).arg("replay").arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
    assert!(String::from_utf8_lossy(&out.stdout).contains("all 3500 commands identical"));
}

/// The recorded configuration of a scenario, edited, written to a file.
fn scenario_config(dir: &std::path::Path, name: &str, edit: impl Fn(String) -> String) -> std::path::PathBuf {
    let out = Command::new(bin("smactl")).args(["scenarios", "--show", name]).output().unwrap();
    assert!(out.status.success());
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, edit(String::from_utf8(out.stdout).unwrap())).unwrap();
    p
}

#[test]
fn a_rotated_recording_splits_into_readable_files_and_a_restart_never_overwrites() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("rotate");
    let dir = tempfile::tempdir().unwrap();
    // a new file every 8 MB of message data (about 900 ticks; each file closes with its own
    // summary and footer)
    let cfg = scenario_config(dir.path(), "fig11", |t| t.replace("rotate_mb = 0.0", "rotate_mb = 8.0"));
    let file = dir.path().join("fig11.mcap");
    let run = || {
        let out =
            Command::new(bin("smactl")).args(["up", "--config"]).arg(&cfg).arg("--record").arg(&file).args(iso.args()).output().unwrap();
        assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    };
    run();
    let mut segs: Vec<std::path::PathBuf> = vec![file.clone()];
    segs.extend((1..).map(|k| dir.path().join(format!("fig11-{k:03}.mcap"))).take_while(|p| p.exists()));
    assert!(segs.len() >= 3, "a 3500-tick recording (about 32 MB of messages) is split at 8 MB: {segs:?}");
    let mut seqs = 0u64;
    for (k, p) in segs.iter().enumerate() {
        let v = check(p);
        seqs += v["topics"]["/daq"]["distinct_seqs"].as_u64().unwrap_or(0);
        let rec = v["metadata"]["recording"].as_array().unwrap();
        assert!(rec.iter().any(|x| x == "segment") && rec.iter().any(|x| x == "config_toml"), "segment {k}: {rec:?}");
    }
    assert_eq!(seqs, 3500, "every tick in exactly one file");
    // a second run (a restarted logger) with the same path starts a new file beside the old
    let before = std::fs::read(&file).unwrap();
    run();
    assert_eq!(std::fs::read(&file).unwrap(), before, "the first recording is untouched");
    let again = dir.path().join("fig11-r1.mcap");
    assert!(again.exists(), "the new run went to {}", again.display());
    assert!(check(&again)["topics"]["/daq"]["distinct_seqs"].as_u64().unwrap() > 0);
}

#[test]
fn report_of_a_fig11_recording_shows_what_the_run_did() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fig11.mcap");
    let json = dir.path().join("sim.json");
    let out =
        Command::new(bin("smactl")).args(["sim", "--scenario", "fig11", "--record"]).arg(&file).arg("--json").arg(&json).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rep = dir.path().join("report");
    let out = Command::new(bin("smactl")).arg("report").arg(&file).arg("--out").arg(&rep).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // metrics.json: the same figures as smactl sim --json
    let sim: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let m: Value = serde_json::from_str(&std::fs::read_to_string(rep.join("metrics.json")).unwrap()).unwrap();
    let (a, b) = (&sim["channels"][0], &m["channels"][0]);
    for k in ["rms_error_pct_pp", "phase_lag_deg", "amplitude_ratio", "max_current_a"] {
        let (x, y) = (a[k].as_f64().unwrap(), b[k].as_f64().unwrap());
        assert!((x - y).abs() <= 1e-9 * x.abs().max(1.0), "{k}: sim {x}, report {y}");
    }
    assert_eq!(m["ticks"].as_u64(), Some(3500));
    // the plots: files exist and their axes cover what the rig can do
    for f in ["ch00.png", "overview.png"] {
        let len = std::fs::metadata(rep.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 20_000, "{f}: {len} bytes");
    }
    let panels: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(rep.join("plots.json")).unwrap()).unwrap();
    let panel = |t: &str| panels.iter().find(|p| p["title"].as_str().unwrap().contains(t)).unwrap_or_else(|| panic!("no panel {t}"));
    let rng = |p: &Value, k: &str| (p[k][0].as_f64().unwrap(), p[k][1].as_f64().unwrap());
    // the rig's stroke: lever 4 x 4 % strain x 200 mm = 32 mm at most; fig11's reference spans about 3-9 mm
    let (lo, hi) = rng(panel("reference and displacement"), "y");
    assert!(lo > -1.0 && hi < 32.0 && hi - lo > 5.0, "displacement axis {lo}..{hi} mm");
    let (t0, t1) = rng(panel("reference and displacement"), "x");
    assert!(t1 <= 35.0 + 1e-9 && t1 > 34.9 && t0 >= 30.0, "time axis {t0}..{t1} s: the last periods of a 35 s run");
    let (lo, hi) = rng(panel("current"), "y");
    assert!(lo >= -2.0 && hi <= 30.0 * 1.06 && hi > 10.0, "current axis {lo}..{hi} A within 0..i_max");
    let (lo, hi) = rng(panel("temperature"), "y");
    assert!(lo > -20.0 && hi < 150.0, "temperature axis {lo}..{hi}");
    let (lo, hi) = rng(panel("hysteresis"), "y");
    assert!(lo > -1.0 && hi < 32.0, "hysteresis displacement axis {lo}..{hi} mm");
    let (lo, hi) = rng(panel("tracking error"), "y");
    assert!(lo < 0.0 && hi > 0.0 && hi - lo < 20.0, "error axis {lo}..{hi} mm");
}
