//! The hardware path without hardware: `smactl check-hw` on the paper's board config must
//! fail with a message that names the device and what to do, and write nothing.

use std::process::Command;

#[test]
fn check_hw_without_a_board_fails_clearly() {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/at-mio-16xe-50.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_smactl")).args(["check-hw", "--config", cfg]).output().expect("run smactl");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "must fail without /dev/comedi0: {err}");
    assert!(err.contains("/dev/comedi0"), "names the device: {err}");
    if cfg!(feature = "comedi") {
        if std::path::Path::new("/dev/comedi0").exists() {
            return; // a machine with a board: nothing to assert about its absence
        }
        assert!(err.contains("no such device file") && err.contains("comedi_config"), "says what to do: {err}");
    } else {
        assert!(err.contains("no comedi support") && err.contains("--features sma-hw/comedi"), "says how to build it: {err}");
    }
}

#[test]
fn the_simulated_backend_is_not_checked_as_hardware() {
    let out = Command::new(env!("CARGO_BIN_EXE_smactl"))
        .args(["check-hw", "--config", concat!(env!("CARGO_MANIFEST_DIR"), "/../config/fig11.toml")])
        .output()
        .expect("run smactl");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("hw.backend is \"sim\""), "{err}");
}
