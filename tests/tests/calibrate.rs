//! `smactl calibrate` and `smactl tune` run on the backend the config names: the simulated
//! rig in smactl's process, or the hardware path through daq-proc and supply-proc with every
//! guard on, tried here on the shared fake board (the simulated rig wired behind a fake
//! AT-MIO-16XE-50's codes and ranges). A backend that cannot run them fails naming why and
//! writes nothing; and the user's path on a simulated rig: calibrate, tune, run.

use sma_hw::Device;
use sma_tests::{bin, serial, Isolated};
use std::path::{Path, PathBuf};
use std::process::Command;

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

/// config/fake-board.toml in simulated time, with the test's own IPC prefix and board file.
fn fake_board_config(iso: &Isolated, board: &Path, edit: impl Fn(String) -> String) -> String {
    let text = std::fs::read_to_string(config_dir().join("fake-board.toml")).unwrap();
    let text = text
        .replace("clock = \"realtime\"", "clock = \"lockstep\"")
        .replace("prefix = \"sma_\"", &format!("prefix = \"{}\"", iso.prefix))
        .replace("root = \"/tmp/sma-iox2/\"", &format!("root = \"{}\"", iso.root))
        .replace("device = \"/dev/shm/sma-fake-board\"", &format!("device = \"{}\"", board.display()));
    edit(text)
}

/// The code the fake board's output 0 holds, and the code of 0 V on its +-10 V range.
fn board_output(board: &Path) -> (u32, u32) {
    let dev = sma_hw::fake::SharedFakeDevice::open(board.to_str().unwrap()).unwrap();
    (dev.output_code(1, 0).unwrap(), 2048)
}

fn smactl(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(bin("smactl")).args(args).output().unwrap()
}

#[test]
fn calibrate_and_tune_run_through_daq_proc_and_supply_proc_on_the_fake_board() {
    let _one = serial();
    let iso = Isolated::new("fakecal");
    let dir = tempfile::tempdir().unwrap();
    let board = PathBuf::from(format!("/dev/shm/{}board", iso.prefix));
    let cfg = dir.path().join("fake.toml");
    std::fs::write(&cfg, fake_board_config(&iso, &board, |t| t)).unwrap();
    let (cal, cal_json, tuned, tune_json) =
        (dir.path().join("cal.toml"), dir.path().join("cal.json"), dir.path().join("tuned.toml"), dir.path().join("tune.json"));
    let out = smactl(&[
        "calibrate".as_ref(),
        "-c".as_ref(),
        cfg.as_os_str(),
        "--write".as_ref(),
        cal.as_os_str(),
        "--json".as_ref(),
        cal_json.as_os_str(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "calibrate on the fake board: {err}");
    assert!(err.contains("through daq-proc and supply-proc"), "{err}");
    // the same rig in smactl's own process: the board's 12-bit output (0.29 A a code) and
    // 16-bit inputs cost little
    let sim_cfg = dir.path().join("sim.toml");
    std::fs::write(&sim_cfg, fake_board_config(&iso, &board, |t| t.replace("backend = \"fake\"", "backend = \"sim\""))).unwrap();
    let sim_json = dir.path().join("sim.json");
    let out = smactl(&["calibrate".as_ref(), "-c".as_ref(), sim_cfg.as_os_str(), "--json".as_ref(), sim_json.as_os_str()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let read = |p: &Path| -> serde_json::Value { serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap() };
    let (hw, sim) = (read(&cal_json), read(&sim_json));
    for k in ["alpha", "beta", "u_max"] {
        let (a, b) = (hw[k].as_f64().unwrap(), sim[k].as_f64().unwrap());
        println!("{k}: fake board {a:.4}, in-process {b:.4}");
        assert!((a / b - 1.0).abs() < 0.03, "{k}: {a} through the fake board against {b} in-process");
    }
    // supply-proc wrote 0 A as it stopped, and nothing of the run is left in /dev/shm
    let (code, zero) = board_output(&board);
    assert_eq!(code, zero, "the fake board's output after calibrating");
    assert!(iso.shm_files().iter().all(|f| f.contains("board")), "left in /dev/shm: {:?}", iso.shm_files());

    let out = smactl(&[
        "tune".as_ref(),
        "-c".as_ref(),
        cal.as_os_str(),
        "--write".as_ref(),
        tuned.as_os_str(),
        "--json".as_ref(),
        tune_json.as_os_str(),
    ]);
    assert!(out.status.success(), "tune on the fake board: {}", String::from_utf8_lossy(&out.stderr));
    let id = &read(&tune_json)["identified"];
    let tau = id["supply_tau_s"].as_f64().unwrap();
    // the HP supply behind the fake board's output, identified through the current shunt
    assert!(tau > 0.015 && tau < 0.05 && tau != sma_law::SupplyModel::default().tau_s, "supply lag {tau}");
    assert!(id["y_max_m"].as_f64().unwrap() > 0.01, "{id}");
    let t = sma_settings::Config::load(&tuned).unwrap();
    assert_eq!(t.hw.backend, sma_hw::Backend::Fake, "the written config keeps its backend");
    assert_eq!(board_output(&board).0, 2048);
    let _ = std::fs::remove_file(&board);
}

#[test]
fn a_guard_that_trips_ends_the_experiment_names_the_fault_and_writes_nothing() {
    let _one = serial();
    let iso = Isolated::new("fakeguard");
    let dir = tempfile::tempdir().unwrap();
    let board = PathBuf::from(format!("/dev/shm/{}board", iso.prefix));
    // the stroke limit back at its default 32 mm, inside the wire's 32.7 mm full stroke
    let cfg = dir.path().join("fake.toml");
    std::fs::write(&cfg, fake_board_config(&iso, &board, |t| t.replace("y_max_m = 0.036", "y_max_m = 0.032"))).unwrap();
    let written = dir.path().join("cal.toml");
    let out = smactl(&["calibrate".as_ref(), "-c".as_ref(), cfg.as_os_str(), "--write".as_ref(), written.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
    assert!(err.contains("fake.toml") && err.contains("stroke limit") && err.contains("safety.y_max_m"), "{err}");
    assert!(!written.exists(), "a failed calibration wrote a config");
    assert_eq!(board_output(&board).0, 2048, "0 A after the trip");
    assert!(iso.shm_files().iter().all(|f| f.contains("board")), "left in /dev/shm: {:?}", iso.shm_files());
    let _ = std::fs::remove_file(&board);
}

#[test]
fn on_a_build_without_comedi_calibrate_and_tune_fail_naming_why_and_write_nothing() {
    let _one = serial();
    let cfg = config_dir().join("at-mio-16xe-50.toml");
    for cmd in ["calibrate", "tune"] {
        let dir = tempfile::tempdir().unwrap();
        let out_path = dir.path().join("written.toml");
        let out = smactl(&[cmd.as_ref(), "--config".as_ref(), cfg.as_os_str(), "--write".as_ref(), out_path.as_os_str()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{cmd}: {}", String::from_utf8_lossy(&out.stdout));
        assert!(err.contains("at-mio-16xe-50.toml") && err.contains("comedi support"), "{cmd}: {err}");
        assert!(!out_path.exists(), "{cmd} wrote a config");
        // the error names where the processes' logs were kept; they say why, and the test
        // leaves nothing behind in the temporary directory
        let logs = err.split("process logs in ").nth(1).and_then(|s| s.split(')').next()).map(std::path::PathBuf::from);
        let logs = logs.unwrap_or_else(|| panic!("{cmd}: the error names no log directory: {err}"));
        let daq = std::fs::read_to_string(logs.join("daq.log")).unwrap_or_default();
        assert!(daq.contains("comedi support"), "{cmd}: {} says {daq:?}", logs.display());
        let _ = std::fs::remove_dir_all(&logs);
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
