//! supply-proc told to keep its commands where it cannot write them: it refuses to start,
//! instead of running the whole experiment and losing them at the end.

use std::process::Command;

#[test]
fn an_unwritable_dump_path_stops_it_before_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let ipc = sma_ipc::IpcConfig {
        prefix: format!("t{}_supplystart_", std::process::id()),
        root: format!("{}/ipc/", dir.path().display()),
        ..Default::default()
    };
    let dump = dir.path().join("no-such-dir").join("commands.bin");
    // bounded: a start that waits for a pipeline instead of failing ends in 20 s (status 124)
    let out = Command::new("timeout")
        .arg("20")
        .arg(env!("CARGO_BIN_EXE_supply-proc"))
        .arg("--dump-commands")
        .arg(&dump)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root, "--no-rt"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    // iceoryx2 keeps one persistent node counter per prefix (`*.global_mgmt`) by design;
    // anything else would be a service the failed start left behind
    let left: Vec<String> = ipc.shm_files().into_iter().filter(|f| !f.ends_with(".global_mgmt")).collect();
    ipc.remove_leftovers();
    assert_ne!(out.status.code(), Some(124), "supply-proc did not stop within 20 s: {err}");
    assert!(!out.status.success(), "supply-proc started with an unwritable dump: {err}");
    assert!(err.contains("--dump-commands") && err.contains("no-such-dir"), "{err}");
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}
