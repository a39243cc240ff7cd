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
    let mut cfg = shared::scenario::find("fig11").unwrap().config();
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
    let t_kill = shared::ipc::now_ns();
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
