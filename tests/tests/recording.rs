//! MCAP recordings read by an independent reader (PyPI `mcap` + `mcap-ros1-support`).

use serde_json::Value;
use sma_tests::{bin, Isolated};
use std::process::Command;

/// Make sure the independent reader is installed (PyPI is one of the reachable registries).
fn ensure_reader() {
    let ok = Command::new("python3").args(["-c", "import mcap, mcap_ros1"]).status().map(|s| s.success()).unwrap_or(false);
    if !ok {
        let st = Command::new("python3").args(["-m", "pip", "install", "-q", "mcap", "mcap-ros1-support"]).status().expect("python3 -m pip");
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
    for (topic, schema) in
        [("/daq", "sma/DaqFrame"), ("/supply/cmd", "sma/SupplyCmd"), ("/ctrl/state", "sma/CtrlState"), ("/supply/state", "sma/SupplyState"), ("/sim/dac", "sma/SimDac")]
    {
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
