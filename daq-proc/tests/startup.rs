//! daq-proc started the way its systemd unit starts it, on a configuration it cannot run:
//! it stops before it samples anything, says which file and key, and leaves no shared memory.

use std::process::Command;

#[test]
fn a_bad_key_in_the_config_stops_it_naming_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rig.toml");
    std::fs::write(&cfg, "[run]\nrate_hz = -1000.0\n").unwrap();
    let ipc = sma_ipc::IpcConfig {
        prefix: format!("t{}_daqstart_", std::process::id()),
        root: format!("{}/ipc/", dir.path().display()),
        ..Default::default()
    };
    // bounded: a start that waits for a pipeline instead of failing ends in 20 s (status 124)
    let out = Command::new("timeout")
        .arg("20")
        .arg(env!("CARGO_BIN_EXE_daq-proc"))
        .arg("--config")
        .arg(&cfg)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root, "--no-rt"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    // iceoryx2 keeps one persistent node counter per prefix (`*.global_mgmt`) by design;
    // anything else would be a service the failed start left behind
    let left: Vec<String> = ipc.shm_files().into_iter().filter(|f| !f.ends_with(".global_mgmt")).collect();
    ipc.remove_leftovers();
    assert_ne!(out.status.code(), Some(124), "daq-proc did not stop within 20 s: {err}");
    assert!(!out.status.success(), "daq-proc ran on a negative rate: {err}");
    assert!(err.contains("rig.toml") && err.contains("run.rate_hz"), "the error names neither file nor key: {err}");
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}
