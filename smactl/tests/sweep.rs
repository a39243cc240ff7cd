//! `smactl sweep`'s checks (the "beyond the paper" issue), in one sweep run on the simulated
//! rig: the fig11 case, the 10 Hz run at half the reachable amplitude, a mis-set supply model,
//! and the current bounds. Tolerances are the issue's; the figures are in docs/controller.md.

use serde_json::Value;
use std::process::Command;

fn rows() -> Vec<Value> {
    let dir = std::env::temp_dir().join(format!("smactl-sweep-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("sweep.json");
    let png = dir.join("sweep.png");
    let out = Command::new(env!("CARGO_BIN_EXE_smactl"))
        .args(["sweep", "--freqs", "1,2,10", "--json"])
        .arg(&json)
        .arg("--plot")
        .arg(&png)
        .output()
        .expect("run smactl sweep");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("tracking bandwidth"), "prints the bandwidth table: {stdout}");
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000, "writes the plot");
    let v: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    v.as_array().expect("a list of rows").clone()
}

fn find<'a>(rows: &'a [Value], config: &str, reference: &str, f: f64) -> &'a Value {
    rows.iter()
        .find(|r| r["config"] == config && r["reference"] == reference && (r["freq_hz"].as_f64().unwrap() - f).abs() < 1e-9)
        .unwrap_or_else(|| panic!("no row {config} {reference} {f} Hz"))
}

fn num(r: &Value, k: &str) -> f64 {
    r[k].as_f64().unwrap_or_else(|| panic!("{k} missing in {r}"))
}

#[test]
fn the_default_controller_beats_the_paper_and_tracks_10_hz() {
    let rows = rows();
    // every row has the schema's fields
    for r in &rows {
        assert!(r["freq_hz"].is_number() && r["config"].is_string());
        match r["config"].as_str().unwrap() {
            "limit" => assert!(r["amplitude_mm"].is_number()),
            _ => assert!(r["amplitude_ratio"].is_number() && r["phase_lag_deg"].is_number() && r["rms_error_pct_pp"].is_number()),
        }
    }
    // the fig11 case at 2 Hz: a third of the lag, half the error and at most 10 % p-p, no chatter
    let (p, d) = (find(&rows, "paper", "eq27", 2.0), find(&rows, "default", "eq27", 2.0));
    assert!(num(d, "phase_lag_deg").abs() <= num(p, "phase_lag_deg") / 3.0, "lag: paper {p} default {d}");
    assert!(num(d, "rms_error_pct_pp") <= 0.5 * num(p, "rms_error_pct_pp"), "rms: paper {p} default {d}");
    assert!(num(d, "rms_error_pct_pp") <= 10.0, "rms {d}");
    assert!(num(d, "rate_hz") >= 1000.0 && num(d, "rms_current_step_a") < 1.0, "current chatter {d}");
    // 10 Hz at half the reachable amplitude, 60 s, scored on the last 10 s
    let h = find(&rows, "default", "half-limit", 10.0);
    let lim = find(&rows, "limit", "bang-bang", 10.0);
    assert!((num(h, "ref_amplitude_mm") - 0.5 * num(lim, "amplitude_mm")).abs() < 1e-9);
    assert!(num(h, "duration_s") >= 60.0);
    assert!(num(h, "phase_lag_deg").abs() <= 20.0, "10 Hz lag {h}");
    assert!((0.9..=1.1).contains(&num(h, "amplitude_ratio")), "10 Hz ratio {h}");
    // a supply model off by x2 or x0.5 degrades gracefully: still tracks, no oscillation
    for v in ["default-tau-x2", "default-tau-x0.5"] {
        let e = find(&rows, v, "eq27", 2.0);
        assert!(num(e, "rms_error_pct_pp") <= 2.0 * num(d, "rms_error_pct_pp").max(5.0), "{v}: {e}");
        let t = find(&rows, v, "half-limit", 10.0);
        assert!((0.8..=1.25).contains(&num(t, "amplitude_ratio")) && num(t, "phase_lag_deg").abs() <= 30.0, "{v}: {t}");
        assert!(num(t, "rms_error_pct_pp") <= 3.0 * num(h, "rms_error_pct_pp"), "{v}: {t}");
    }
    // the compensated rows drive the wire hard but stay finite and non-negative (the clamp
    // to [0, i_max] is tested where it is applied, in sma-law and sma-safety); the 10 Hz
    // rows need the current's full range, so a cap that silently lowered i_max shows here
    for r in rows.iter().filter(|r| r["config"] != "limit") {
        assert!(num(r, "min_current_a") >= 0.0 && num(r, "max_current_a").is_finite(), "{r}");
    }
    assert!(num(h, "max_current_a") > 25.0, "10 Hz needs most of the 30 A: {h}");
}
