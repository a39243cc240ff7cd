//! `smactl calibrate` and `smactl tune` on a config that drives hardware: until they run
//! through the hardware backend they refuse, naming the file, rather than write the
//! simulated rig's figures into the lab's config; and the user's path on a simulated rig:
//! calibrate, tune, run.

use sma_tests::bin;
use std::process::Command;

#[test]
fn calibrating_or_tuning_a_hardware_config_is_refused_and_writes_nothing() {
    let cfg = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/at-mio-16xe-50.toml");
    for cmd in ["calibrate", "tune"] {
        let dir = tempfile::tempdir().unwrap();
        let out_path = dir.path().join("written.toml");
        let out = Command::new(bin("smactl")).arg(cmd).arg("--config").arg(&cfg).arg("--write").arg(&out_path).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{cmd}: {}", String::from_utf8_lossy(&out.stdout));
        assert!(err.contains("at-mio-16xe-50.toml") && err.contains("hw.backend") && err.contains("nothing written"), "{cmd}: {err}");
        assert!(!out_path.exists(), "{cmd} wrote a config for hardware");
    }
}

/// Calibrate, tune, run, as a user sets up a new rig: the tuned config loads, carries the
/// identified supply (not the product's constants) and tracks the fig11 case at 1 kHz.
#[test]
fn calibrate_then_tune_writes_a_config_that_runs() {
    let dir = tempfile::tempdir().unwrap();
    let (cal, tuned, json) = (dir.path().join("cal.toml"), dir.path().join("tuned.toml"), dir.path().join("tune.json"));
    let run = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(bin("smactl")).args(args).output().unwrap();
        assert!(out.status.success(), "{:?}: {}", args, String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let os = |s: &str| std::ffi::OsString::from(s);
    run(&[&os("calibrate"), &os("-s"), &os("fig11"), &os("--write"), cal.as_os_str()]);
    // the default controller at 1 kHz on the calibrated rig
    let text = std::fs::read_to_string(&cal)
        .unwrap()
        .replace("mode = \"paper\"", "mode = \"default\"")
        .replace("rate_hz = 100.0", "rate_hz = 1000.0");
    std::fs::write(&cal, text).unwrap();
    let out = run(&[&os("tune"), &os("-c"), cal.as_os_str(), &os("--write"), tuned.as_os_str(), &os("--json"), json.as_os_str()]);
    assert!(out.contains("supply lag") && out.contains("controller.comp.preview_s"), "{out}");
    let cfg = sma_settings::Config::load(&tuned).unwrap();
    let p = cfg.law_params(0);
    let m = p.comp.supply.expect("the supply inversion stays on in water");
    // the measured rig's HP supply, fitted as a first-order lag: near its 24.5 ms, and not
    // the product's constant copied
    assert!(m.tau_s > 0.015 && m.tau_s < 0.05 && m.tau_s != sma_law::SupplyModel::default().tau_s, "{m:?}");
    let id: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!(id["identified"]["y_max_m"].as_f64().unwrap() > 0.01, "{id}");
    let sim_json = dir.path().join("sim.json");
    run(&[&os("sim"), &os("-c"), tuned.as_os_str(), &os("--json"), sim_json.as_os_str()]);
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&sim_json).unwrap()).unwrap();
    let rms = r["channels"][0]["rms_error_pct_pp"].as_f64().unwrap();
    assert!(rms < 3.0, "fig11 case with the tuned gains: {rms} % of p-p");
}
