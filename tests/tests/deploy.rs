//! systemd deployment: the units verify, and every process speaks sd_notify in order.

use sma_tests::{bin, bin_dir, Isolated};
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::Duration;

fn units_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/systemd")
}

#[test]
fn every_unit_passes_systemd_analyze_verify() {
    let _serial = sma_tests::serial();
    let _ = bin("daq-proc"); // make sure the binaries exist: verify checks ExecStart
    let dir = tempfile::tempdir().unwrap();
    let mut names = Vec::new();
    for e in std::fs::read_dir(units_dir()).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&p).unwrap();
        // point ExecStart at the freshly built binaries instead of /usr/local/bin
        let text = text.replace("/usr/local/bin/", &format!("{}/", bin_dir().display()));
        std::fs::write(dir.path().join(&name), &text).unwrap();
        if name.ends_with("@.service") {
            let inst = name.replace("@.service", "@0.service");
            std::fs::write(dir.path().join(&inst), &text).unwrap();
            names.push(inst);
        } else {
            names.push(name);
        }
    }
    names.sort();
    assert_eq!(
        names,
        ["sma-bridge.service", "sma-ctrl@0.service", "sma-daq.service", "sma-logger.service", "sma-supply.service", "sma.target"]
    );
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .args(&names)
        .current_dir(dir.path())
        .output()
        .expect("systemd-analyze (Debian's systemd package)");
    let err = String::from_utf8_lossy(&out.stderr);
    let ours: Vec<&str> = err.lines().filter(|l| l.contains("sma")).collect();
    assert!(out.status.success() && ours.is_empty(), "systemd-analyze verify: {}\n{err}", out.status);
    for n in ["sma-supply.service", "sma-daq.service", "sma-logger.service", "sma-ctrl@0.service", "sma-bridge.service"] {
        let t = std::fs::read_to_string(dir.path().join(n)).unwrap();
        for key in [
            "Type=notify",
            "WatchdogSec=",
            "Restart=on-failure",
            "RemoveIPC=no",
            "LimitMEMLOCK=",
            "/etc/sma/rig.toml",
            "User=sma",
            "NoNewPrivileges=yes",
            "ProtectSystem=strict",
        ] {
            assert!(t.contains(key), "{n} lacks {key}");
        }
        // only the loops get privileges, and only the two they need
        let caps = t.lines().find(|l| l.starts_with("AmbientCapabilities=")).unwrap_or("AmbientCapabilities=");
        let expected = if n == "sma-logger.service" || n == "sma-bridge.service" {
            "AmbientCapabilities="
        } else {
            "AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK"
        };
        assert_eq!(caps, expected, "{n}");
    }
}

#[test]
fn every_unit_rates_at_most_2_5_in_systemd_analyze_security() {
    for e in std::fs::read_dir(units_dir()).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|x| x.to_str()) != Some("service") {
            continue;
        }
        let out = Command::new("systemd-analyze").args(["security", "--offline=yes"]).arg(&p).output().expect("systemd-analyze");
        let text = String::from_utf8_lossy(&out.stdout);
        // "-> Overall exposure level for sma-supply.service: 1.6 OK"
        let level: f64 = text
            .lines()
            .find_map(|l| l.split("Overall exposure level for ").nth(1))
            .and_then(|rest| rest.split(": ").nth(1))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no exposure level for {}:\n{text}\n{}", p.display(), String::from_utf8_lossy(&out.stderr)));
        println!("{}: {level}", p.display());
        assert!(level <= 2.5, "{}: exposure {level}", p.display());
    }
}

fn listen(path: &std::path::Path) -> std::thread::JoinHandle<Vec<String>> {
    let sock = UnixDatagram::bind(path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    std::thread::spawn(move || {
        let mut msgs = Vec::new();
        let mut idle = 0;
        let mut buf = [0u8; 4096];
        while idle < 40 {
            match sock.recv(&mut buf) {
                Ok(n) => {
                    idle = 0;
                    msgs.push(String::from_utf8_lossy(&buf[..n]).into_owned());
                }
                Err(_) => idle += 1,
            }
        }
        msgs
    })
}

#[test]
fn every_process_notifies_ready_then_watchdog_and_status_then_stopping() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("notify");
    let dir = tempfile::tempdir().unwrap();
    let common: Vec<String> = ["--scenario", "fig11", "--clock", "realtime", "--duration", "2.5", "--no-rt"]
        .iter()
        .map(|s| s.to_string())
        .chain(iso.args())
        .collect();
    let roles = [("logger-proc", vec![]), ("supply-proc", vec![]), ("ctrl-proc", vec![]), ("daq-proc", vec![])];
    // build (if needed) before any listener starts its idle clock
    let paths: Vec<_> = roles.iter().map(|(b, _)| bin(b)).collect();
    let mut listeners = Vec::new();
    let mut children = Vec::new();
    for ((b, extra), path) in roles.iter().zip(&paths) {
        let sock = dir.path().join(format!("{b}.sock"));
        listeners.push((b.to_string(), listen(&sock)));
        let child = Command::new(path)
            .args(&common)
            .args(extra.iter().map(|s: &&str| s.to_string()))
            .env("NOTIFY_SOCKET", &sock)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        children.push(child);
        std::thread::sleep(Duration::from_millis(100));
    }
    // daq-proc ends the run; then stop the rest
    let daq = children.pop().unwrap();
    let mut daq = daq;
    assert!(daq.wait().unwrap().success());
    for c in children.iter_mut().rev() {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(c.id() as i32), nix::sys::signal::Signal::SIGTERM);
        assert!(c.wait().unwrap().success());
    }
    for (name, h) in listeners {
        let msgs = h.join().unwrap();
        let all = msgs.join(" | ");
        println!("{name}: {all}");
        let first = msgs.first().unwrap_or_else(|| panic!("{name} sent nothing"));
        assert!(first.contains("READY=1"), "{name}: first message {first:?}");
        let wd = msgs.iter().position(|m| m.contains("WATCHDOG=1")).unwrap_or_else(|| panic!("{name}: no WATCHDOG: {all}"));
        assert!(msgs.iter().any(|m| m.contains("STATUS=")), "{name}: no STATUS");
        let stop = msgs.iter().position(|m| m.contains("STOPPING=1")).unwrap_or_else(|| panic!("{name}: no STOPPING: {all}"));
        assert!(wd < stop, "{name}: WATCHDOG after STOPPING: {all}");
        assert!(!msgs[stop + 1..].iter().any(|m| m.contains("READY=1")), "{name}: READY after STOPPING");
    }
}
