//! The short version of `smactl soak`: a realtime run of the pipeline whose memory stays flat
//! and loses no sample (the 10-minute version is run by hand: `smactl soak --minutes 10`).

use sma_tests::{bin, serial, Isolated};
use std::process::Command;

#[test]
fn a_short_soak_keeps_memory_flat_and_loses_nothing() {
    let _g = serial();
    let iso = Isolated::new("soak");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("soak.json");
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/fish-wave-realtime.toml");
    let out = Command::new(bin("smactl"))
        .args(["soak", "--config", cfg, "--minutes", "0.25", "--json"])
        .arg(&json)
        .args(iso.args())
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["gaps"].as_u64(), Some(0), "{text}");
    assert_eq!(v["applied_ticks"].as_u64(), Some(15_000), "{text}");
    for p in ["daq", "ctrl0", "supply", "logger"] {
        let m = &v["memory"][p];
        assert!(m["samples"].as_u64().unwrap() >= 8, "{p} sampled once a second: {text}");
        assert!(m["growth_kb"].as_u64().unwrap() <= 1024, "{p} grew: {text}");
    }
    assert!(iso.shm_files().is_empty(), "left in /dev/shm: {:?}", iso.shm_files());
}
