//! bridge-proc refusing to start: a bad `[live]` key, or a server address already taken,
//! stops it at once with the file and key (a live view that cannot serve is no live view),
//! before its subscription could let daq-proc start a run nobody would see.

use sma_runtime::startup;
use std::ffi::OsStr;

/// bridge-proc started on a config whose `[live]` table is `live`.
fn start(dir: &std::path::Path, tag: &str, live: &str) -> startup::Refusal {
    let cfg = dir.join(format!("{tag}.toml"));
    std::fs::write(&cfg, format!("[live]\n{live}\n")).unwrap();
    let args = [OsStr::new("--config"), cfg.as_os_str()];
    startup::start(env!("CARGO_BIN_EXE_bridge-proc"), tag, dir, &args)
}

#[test]
fn a_bad_live_key_is_named_with_its_file() {
    let dir = tempfile::tempdir().unwrap();
    let r = start(dir.path(), "key", "rig = \"tunnel/2\"");
    r.assert_refused("a rig name with a slash", &["key.toml", "live.rig", "tunnel/2"]);
}

#[test]
fn a_taken_foxglove_port_stops_the_start_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let z = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let r = start(dir.path(), "port", &format!("foxglove = \"127.0.0.1:{port}\"\nzenoh_listen = [\"tcp/127.0.0.1:{z}\"]"));
    r.assert_refused("a taken port", &["live.foxglove", &format!("127.0.0.1:{port}")]);
    drop(taken);
}
