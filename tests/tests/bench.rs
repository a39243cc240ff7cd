//! `smactl bench`, short: every path is measured, the JSON has the documented shape, the plot
//! is written, and nothing is left in /dev/shm.

use sma_tests::{bin, serial};
use std::process::Command;

#[test]
fn bench_measures_every_path_and_leaves_nothing_behind() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let png = dir.path().join("bench.png");
    let mut cmd = Command::new(bin("smactl"));
    cmd.args([
        "bench",
        "--channels",
        "8",
        "--rate",
        "1000",
        "--duration",
        "2",
        "--sweep",
        "--sweep-rates",
        "200,500",
        "--sweep-duration",
        "1",
    ])
    .arg("--plot")
    .arg(&png);
    let (text, v) = run_bench(cmd, &json);
    for path in ["floor", "iceoryx2", "iceoryx2_nort", "uds"] {
        let p = &v[path];
        for k in ["p50_us", "p99_us", "p999_us", "p9999_us", "max_us", "samples", "deadline_misses", "gaps"] {
            assert!(p[k].is_number(), "{path}.{k} missing: {text}");
        }
        // 2 s at 1 kHz: every tick measured (the floor and both chains)
        assert_eq!(p["samples"].as_u64(), Some(2000), "{path}: {text}");
        assert!(p["p50_us"].as_f64().unwrap() > 0.0 && p["p50_us"].as_f64() <= p["max_us"].as_f64(), "{path}: {text}");
    }
    for path in ["iceoryx2", "uds"] {
        assert_eq!(v[path]["gaps"].as_u64(), Some(0), "{path} lost samples: {text}");
        for hop in ["daq_publish", "ctrl_receive", "ctrl_compute", "supply_receive", "apply", "transport"] {
            assert!(v[path]["hops"][hop]["p50_us"].is_number(), "{path} hop {hop}: {text}");
        }
    }
    // 2 s: two pairs of 1 s segments, the socket chain first in the second
    assert_eq!(v["segments"].as_u64(), Some(2), "{text}");
    let pairs = v["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 2);
    assert_eq!(pairs.iter().map(|p| p["uds_first"].as_bool()).collect::<Vec<_>>(), [Some(false), Some(true)]);
    for p in pairs {
        for k in ["iceoryx2_p99_us", "uds_p99_us", "iceoryx2_transport_p99_us", "uds_transport_p99_us"] {
            assert!(p[k].as_f64().is_some_and(|x| x > 0.0), "pair {k}: {text}");
        }
        // the transport is end to end less the control work, so never above it (equal at
        // p99 when a stall of the machine, not the control work, makes the tail)
        assert!(p["iceoryx2_transport_p99_us"].as_f64() <= p["iceoryx2_p99_us"].as_f64(), "{text}");
    }
    assert_eq!(v["pair_summary"]["pairs"].as_u64(), Some(2));
    assert!(text.contains("segment pairs: iceoryx2 p99 lower in"), "{text}");
    assert!(v["compute"]["p50_us"].as_f64().unwrap() > 0.0);
    assert_eq!(v["rate_hz"].as_f64(), Some(1000.0));
    assert_eq!(v["channels"].as_u64(), Some(8));
    assert_eq!(v["duration_s"].as_f64(), Some(2.0));
    assert!(v["machine"].as_str().unwrap().contains("CPUs"));
    let sweep = v["sweep"].as_array().unwrap();
    assert_eq!(sweep.len(), 2);
    for (row, rate) in sweep.iter().zip([200.0, 500.0]) {
        assert_eq!(row["rate_hz"].as_f64(), Some(rate));
        for k in ["deadline_miss_pct", "gaps", "p99_us"] {
            assert!(row[k].is_number(), "sweep {rate}: {k}");
        }
    }
    let png_len = std::fs::metadata(&png).map(|m| m.len()).unwrap_or(0);
    assert!(png_len > 10_000, "plot written ({png_len} bytes)");
    let left = left_in_shm();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

#[test]
fn bench_interleaved_measures_both_chains_in_one_run() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let mut cmd = Command::new(bin("smactl"));
    // and with the channels sharded over two controller instances, and half the rig's wires
    // on daq-proc's helper thread (real time: the tick's step waits on the helper)
    cmd.args(["bench", "--channels", "8", "--rate", "1000", "--duration", "2", "--interleave", "--no-nort", "--shards", "2"]);
    cmd.args(["--rig-helper-cpus", "0"]);
    let (text, v) = run_bench(cmd, &json);
    assert!(text.contains("at once, half a period apart"), "{text}");
    assert!(text.contains("2 controller instance(s)"), "{text}");
    assert!(text.contains("half the rig's wires on a helper thread on CPUs [0]"), "{text}");
    assert_eq!(v["rig_helper_cpus"], serde_json::json!([0]), "{text}");
    assert_eq!(v["shards"].as_u64(), Some(2), "{text}");
    assert_eq!(v["interleaved"].as_bool(), Some(true), "{text}");
    assert_eq!(v["segments"].as_u64(), Some(1), "{text}");
    assert!(v["pairs"].is_null(), "no segment pairs when interleaved: {text}");
    for path in ["iceoryx2", "uds"] {
        // every tick of the 2 s at 1 kHz either applied and sampled, or (a shard's command
        // overtaken by the other's next one on this loaded machine) counted as unapplied
        let (samples, unapplied) = (v[path]["samples"].as_u64().unwrap(), v[path]["unapplied"].as_u64().unwrap());
        assert_eq!(samples + unapplied, 2000, "{path}: {text}");
        assert!(samples >= 1800, "{path}: {text}");
        assert_eq!(v[path]["gaps"].as_u64(), Some(0), "{path}: {text}");
        assert!(v[path]["hops"]["transport"]["p50_us"].as_f64().is_some_and(|x| x > 0.0), "{path}: {text}");
    }
    assert!(v["iceoryx2_nort"].is_null(), "{text}");
    let left = left_in_shm();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

#[test]
fn bench_refuses_more_shards_than_channels_naming_the_option() {
    let out = Command::new(bin("smactl")).args(["bench", "--channels", "4", "--shards", "5", "--duration", "1"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("--shards 5") && err.contains("1..4"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// The benchmark's files in /dev/shm.
fn left_in_shm() -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("smabench"))
        .collect()
}

/// Run `cmd` (a `smactl bench` with its options) with `--json json`: its output, checked for
/// success, and the report.
fn run_bench(mut cmd: Command, json: &std::path::Path) -> (String, serde_json::Value) {
    let out = cmd.arg("--json").arg(json).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    let v = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    (text, v)
}
