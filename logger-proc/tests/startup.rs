//! logger-proc told to record where it cannot write: it refuses to start (a run that
//! cannot be recorded is not started unrecorded), naming the path.

use std::process::Command;

#[test]
fn an_unwritable_recording_path_stops_it_naming_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let ipc = sma_ipc::IpcConfig {
        prefix: format!("t{}_loggerstart_", std::process::id()),
        root: format!("{}/ipc/", dir.path().display()),
        ..Default::default()
    };
    let rec = dir.path().join("no-such-dir").join("run.mcap");
    // bounded: a start that waits for a pipeline instead of failing ends in 20 s (status 124)
    let out = Command::new("timeout")
        .arg("20")
        .arg(env!("CARGO_BIN_EXE_logger-proc"))
        .arg("--record")
        .arg(&rec)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root, "--no-rt"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    // iceoryx2 keeps one persistent node counter per prefix (`*.global_mgmt`) by design;
    // anything else would be a service the failed start left behind
    let left: Vec<String> = ipc.shm_files().into_iter().filter(|f| !f.ends_with(".global_mgmt")).collect();
    ipc.remove_leftovers();
    assert_ne!(out.status.code(), Some(124), "logger-proc did not stop within 20 s: {err}");
    assert!(!out.status.success(), "logger-proc started with an unwritable recording: {err}");
    assert!(err.contains("no-such-dir") && err.contains("cannot write there"), "{err}");
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}
