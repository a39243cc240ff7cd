//! bridge-proc refusing to start: a bad `[live]` key, or a server address already taken,
//! stops it at once with the file and key (a live view that cannot serve is no live view),
//! before its subscription could let daq-proc start a run nobody would see.

use std::process::Command;

fn start(dir: &std::path::Path, tag: &str, live: &str) -> (std::process::Output, Vec<String>) {
    let ipc = sma_ipc::IpcConfig {
        prefix: format!("t{}_bridgestart_{tag}_", std::process::id()),
        root: format!("{}/ipc/", dir.display()),
        ..Default::default()
    };
    let cfg = dir.join(format!("{tag}.toml"));
    std::fs::write(&cfg, format!("[live]\n{live}\n")).unwrap();
    // bounded: a start that waits for a pipeline instead of failing ends in 20 s (status 124)
    let out = Command::new("timeout")
        .arg("20")
        .arg(env!("CARGO_BIN_EXE_bridge-proc"))
        .arg("--config")
        .arg(&cfg)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root, "--no-rt"])
        .output()
        .unwrap();
    // iceoryx2 keeps one persistent node counter per prefix (`*.global_mgmt`) by design
    let left: Vec<String> = ipc.shm_files().into_iter().filter(|f| !f.ends_with(".global_mgmt")).collect();
    ipc.remove_leftovers();
    (out, left)
}

#[test]
fn a_bad_live_key_is_named_with_its_file() {
    let dir = tempfile::tempdir().unwrap();
    let (out, left) = start(dir.path(), "key", "rig = \"tunnel/2\"");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(124), "bridge-proc did not stop within 20 s: {err}");
    assert!(!out.status.success());
    assert!(err.contains("key.toml") && err.contains("live.rig") && err.contains("tunnel/2"), "{err}");
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

#[test]
fn a_taken_foxglove_port_stops_the_start_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let z = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (out, left) = start(dir.path(), "port", &format!("foxglove = \"127.0.0.1:{port}\"\nzenoh_listen = [\"tcp/127.0.0.1:{z}\"]"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(124), "bridge-proc did not stop within 20 s: {err}");
    assert!(!out.status.success());
    assert!(err.contains("live.foxglove") && err.contains(&format!("127.0.0.1:{port}")), "{err}");
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    drop(taken);
}
