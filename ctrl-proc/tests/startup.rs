//! ctrl-proc asked for a controller instance the configuration does not have (a unit file
//! out of step with the config): it stops before it commands anything, naming the key.

use std::process::Command;

#[test]
fn an_instance_the_config_lacks_stops_it_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let ipc = sma_ipc::IpcConfig {
        prefix: format!("t{}_ctrlstart_", std::process::id()),
        root: format!("{}/ipc/", dir.path().display()),
        ..Default::default()
    };
    // the built-in fig11 scenario has one controller instance
    // bounded: a start that waits for a pipeline instead of failing ends in 20 s (status 124)
    let out = Command::new("timeout")
        .arg("20")
        .arg(env!("CARGO_BIN_EXE_ctrl-proc"))
        .args(["--instance", "3", "--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root, "--no-rt"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    // iceoryx2 keeps one persistent node counter per prefix (`*.global_mgmt`) by design;
    // anything else would be a service the failed start left behind
    let left: Vec<String> = ipc.shm_files().into_iter().filter(|f| !f.ends_with(".global_mgmt")).collect();
    ipc.remove_leftovers();
    assert_ne!(out.status.code(), Some(124), "ctrl-proc did not stop within 20 s: {err}");
    assert!(!out.status.success(), "ctrl-proc ran as instance 3 of 1: {err}");
    assert!(err.contains("--instance 3") && err.contains("pipeline.ctrl_instances"), "{err}");
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}
