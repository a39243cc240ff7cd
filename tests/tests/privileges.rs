//! What a user without privileges is told: the realtime pipeline run as an unprivileged user
//! with no capabilities names, after its summary, one line per process with what real-time
//! setting it was refused and how to grant it (the children's own warnings stay in their
//! logs, which a user would not open).

use sma_tests::{bin, Isolated};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::process::Command;

/// The unprivileged user the test runs the pipeline as.
const NOBODY: &str = "65534";

#[test]
fn an_unprivileged_run_names_every_refused_real_time_setting_and_its_fix() {
    // /proc/self belongs to the process's effective user
    let root = std::fs::metadata("/proc/self").map(|m| m.uid() == 0).unwrap_or(false);
    if !root || Command::new("setpriv").arg("--version").output().is_err() {
        // dropping to another user needs root and util-linux's setpriv
        eprintln!("skipped: needs root and setpriv");
        return;
    }
    let _serial = sma_tests::serial();
    let mut iso = Isolated::new("unpriv");
    // a root the unprivileged user can write (iceoryx2's and the wake files live there)
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o777)).unwrap();
    iso.root = format!("{}/", dir.path().display());
    let cfg = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/fish-wave-realtime.toml");
    let out = Command::new("setpriv")
        .args(["--reuid", NOBODY, "--regid", NOBODY, "--clear-groups", "--inh-caps=-all", "--bounding-set=-all", "--"])
        .arg(bin("smactl"))
        .arg("up")
        .arg("--config")
        .arg(&cfg)
        .args(["--duration", "3"])
        .args(iso.args())
        .current_dir(dir.path())
        .env("HOME", dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "smactl up as an unprivileged user failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    // the config asks SCHED_FIFO and mlockall of daq-proc, ctrl-proc and supply-proc
    for p in ["daq", "ctrl0", "supply"] {
        let lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with(&format!("warning: {p}: real-time setup refused"))).collect();
        assert_eq!(lines.len(), 1, "one line for {p}:\n{stdout}");
        for (what, fix) in [("SCHED_FIFO", "CAP_SYS_NICE"), ("mlockall", "CAP_IPC_LOCK"), ("SCHED_FIFO", "ulimit -r")] {
            assert!(lines[0].contains(what) && lines[0].contains(fix), "{p}: {what} and {fix} in {}", lines[0]);
        }
    }
    // the logger runs without real-time settings in this config: nothing to say of it
    assert!(!stdout.contains("warning: logger: real-time"), "{stdout}");
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
}
