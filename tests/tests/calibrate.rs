//! `smactl calibrate` on a config that drives hardware: until calibration runs through the
//! hardware backend it refuses, naming the file, rather than write the simulated rig's
//! alpha and beta into the lab's config.

use sma_tests::bin;
use std::process::Command;

#[test]
fn calibrating_a_hardware_config_is_refused_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("calibrated.toml");
    let cfg = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/at-mio-16xe-50.toml");
    let out = Command::new(bin("smactl")).arg("calibrate").arg("--config").arg(&cfg).arg("--write").arg(&out_path).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
    assert!(err.contains("at-mio-16xe-50.toml") && err.contains("hw.backend") && err.contains("nothing written"), "{err}");
    assert!(!out_path.exists(), "a calibration was written for a hardware config");
}
