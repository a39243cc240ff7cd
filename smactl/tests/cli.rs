//! Bad configs fail with a clear message naming the file and key, and a non-zero exit, never
//! a panic.

use std::process::Command;

fn smactl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_smactl"))
}

fn expect_error(toml: &str, key: &str) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, toml).unwrap();
    let out = smactl().args(["sim", "--config"]).arg(&path).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "exit status for {toml:?}: {err}");
    assert!(err.contains("rig.toml") && err.contains(key), "message for {toml:?} names file and `{key}`: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn unknown_key_fails_naming_it() {
    expect_error("[controller]\ngama = 20.0\n", "gama");
}

#[test]
fn negative_rate_fails_naming_it() {
    expect_error("[run]\nrate_hz = -100\n", "run.rate_hz");
}

#[test]
fn i_max_above_the_supply_fails_naming_it() {
    expect_error("[controller]\ni_max = 31.0\n", "controller.i_max");
}

#[test]
fn k_below_two_fails_naming_it() {
    expect_error("[controller.kp]\nk = 1\n", "controller.kp.k");
}

#[test]
fn nan_fails_naming_where() {
    expect_error("[rig]\nt_inf = nan\n", "rig.t_inf");
    expect_error("[controller]\nbeta = nan\n", "controller.beta");
}

#[test]
fn missing_file_fails_cleanly() {
    let out = smactl().args(["sim", "--config", "/nonexistent/rig.toml"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/rig.toml"));
}

#[test]
fn sim_writes_json_with_the_promised_fields_and_a_trace() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("fig11.json");
    let trace = dir.path().join("fig11.csv");
    let out = smactl().args(["sim", "--scenario", "fig11", "--json"]).arg(&json).arg("--trace").arg(&trace).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["sim_speed_x_realtime"].as_f64().unwrap() > 1.0);
    let ch = &v["channels"][0];
    for k in ["rms_error_pct_pp", "phase_lag_deg", "amplitude_ratio", "max_current_a"] {
        assert!(ch[k].as_f64().is_some(), "field {k} in {ch}");
    }
    let text = std::fs::read_to_string(&trace).unwrap();
    let header = text.lines().next().unwrap();
    for col in ["r_m", "y_m", "y_hat_m", "t_hat", "t_r", "u_a2", "i_cmd_a", "t_true_c", "xi_true"] {
        assert!(header.split(',').any(|c| c == col), "trace column {col} in {header}");
    }
    assert_eq!(text.lines().count(), 1 + 3500);
}

#[test]
fn calibrate_writes_alpha_and_beta_into_a_config() {
    let dir = tempfile::tempdir().unwrap();
    let out_cfg = dir.path().join("calibrated.toml");
    let out = smactl().args(["calibrate", "--scenario", "fig10", "--write"]).arg(&out_cfg).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("alpha =") && text.contains("beta ="), "{text}");
    let cfg = sma_settings::Config::load(&out_cfg).unwrap();
    assert!((cfg.controller.alpha - 30.76).abs() / 30.76 < 0.1, "alpha {}", cfg.controller.alpha);
}

#[test]
fn a_bad_bench_rate_or_duration_fails_naming_the_flag_before_anything_starts() {
    let cases: [(&[&str], &str); 3] =
        [(&["--rate", "0"], "--rate 0"), (&["--duration", "nan"], "--duration NaN"), (&["--duration=-1"], "--duration -1")];
    for (args, flag) in cases {
        let out = smactl().arg("bench").args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(flag) && err.contains("must be a positive number"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn a_bad_sweep_flag_fails_naming_it_and_its_value() {
    let cases: [(&[&str], &str); 6] = [
        (&["--amplitude-mm", "0"], "--amplitude-mm 0: must be a positive number of mm"),
        (&["--medium", "water"], "--medium water: not a medium of the rig (there are: still-air, vortex-air, water-0.167"),
        (&["--freqs", "2,-1"], "--freqs -1: must be a positive number of Hz"),
        (&["--duration", "5"], "--duration 5: must be more than the 10 s the sweep scores"),
        (&["--variant", "Physics"], "--variant Physics: not a variant (there are: paper, physics)"),
        (&["--model", "wideband"], "--model wideband: not a rig model (there are: measured, wide-band)"),
    ];
    for (args, msg) in cases {
        let out = smactl().arg("sweep").args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}: {err}");
        assert!(err.contains(msg), "{args:?}: {err}");
    }
}

#[test]
fn a_bad_record_duration_fails_naming_it_before_any_connection() {
    let dir = tempfile::tempdir().unwrap();
    let out_file = dir.path().join("x.mcap");
    let out = smactl().args(["record", "--zenoh", "tcp/127.0.0.1:1", "--duration", "nan", "--out"]).arg(&out_file).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--duration NaN: must be a positive number of seconds"), "{err}");
    assert!(!out_file.exists(), "no file for a refused recording");
}
