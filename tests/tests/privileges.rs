//! The pipeline without root. Run as an unprivileged user with no capabilities, `smactl up`
//! names after its summary, one line per process, what real-time setting each was refused
//! and how to grant it (the children's own warnings stay in their logs, which a user would
//! not open). Holding only CAP_SYS_NICE and CAP_IPC_LOCK, the same user gets SCHED_FIFO and
//! locked memory and loses no sample, and another unprivileged user cannot open its services.

use serde_json::Value;
use sma_tests::{bin, Isolated};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The unprivileged user the pipeline runs as, and another one.
const NOBODY: &str = "65534";
const OTHER: &str = "65533";

/// What each test here needs: root and util-linux's setpriv to drop to another user (else
/// None, and the test says it skipped), the serial lock, a directory the unprivileged user
/// can write with an IPC prefix and root inside it, and the realtime config's path.
fn unprivileged_setup(tag: &str) -> Option<(std::sync::MutexGuard<'static, ()>, tempfile::TempDir, Isolated, String)> {
    // /proc/self belongs to the process's effective user
    let root = std::fs::metadata("/proc/self").map(|m| m.uid() == 0).unwrap_or(false);
    if !root || Command::new("setpriv").arg("--version").output().is_err() {
        eprintln!("skipped: needs root and setpriv");
        return None;
    }
    let serial = sma_tests::serial();
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o777)).unwrap();
    let mut iso = Isolated::new(tag);
    iso.root = format!("{}/iox/", dir.path().display());
    let cfg = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/fish-wave-realtime.toml");
    Some((serial, dir, iso, cfg.to_str().unwrap().to_string()))
}

/// `smactl ARGS` as `user` holding exactly `caps` (e.g. "+sys_nice,+ipc_lock"; "-all": none).
fn as_user(user: &str, caps: &str, dir: &std::path::Path, args: &[&str], iso: &Isolated) -> Command {
    let mut c = Command::new("setpriv");
    c.args(["--reuid", user, "--regid", user, "--clear-groups"]);
    c.arg(format!("--inh-caps={caps}"));
    if caps == "-all" {
        c.arg("--bounding-set=-all");
    } else {
        c.arg(format!("--ambient-caps={caps}"));
    }
    c.arg("--").arg(bin("smactl")).args(args).args(iso.args()).current_dir(dir).env("HOME", dir);
    c
}

/// Kills the run if the test fails before it ends (it runs under SCHED_FIFO).
struct Run(Child);

impl Drop for Run {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn an_unprivileged_run_names_every_refused_real_time_setting_and_its_fix() {
    let Some((_serial, dir, iso, cfg)) = unprivileged_setup("unpriv") else { return };
    let cfg = cfg.as_str();
    let out = as_user(NOBODY, "-all", dir.path(), &["up", "--config", cfg, "--duration", "3"], &iso).output().unwrap();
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

/// The pid of `name` running with this test's IPC prefix, within `deadline`.
fn pid_of(name: &str, iso: &Isolated, deadline: Instant) -> Option<u32> {
    while Instant::now() < deadline {
        for e in std::fs::read_dir("/proc").unwrap().flatten() {
            let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let cmd = String::from_utf8_lossy(&cmd);
            let mut parts = cmd.split('\0');
            if parts.next().is_some_and(|exe| exe.ends_with(name)) && cmd.contains(&iso.prefix) {
                return Some(pid);
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    None
}

#[test]
fn with_only_cap_sys_nice_and_cap_ipc_lock_the_loops_get_fifo_and_locked_memory_and_no_other_user_gets_in() {
    let Some((_serial, dir, iso, cfg)) = unprivileged_setup("caps") else { return };
    let cfg = cfg.as_str();
    let json = dir.path().join("up.json");
    let json_s = json.to_str().unwrap();
    let run = as_user(NOBODY, "+sys_nice,+ipc_lock", dir.path(), &["up", "--config", cfg, "--duration", "6", "--json", json_s], &iso)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut run = Run(run);
    let deadline = Instant::now() + Duration::from_secs(20);
    for name in ["daq-proc", "ctrl-proc", "supply-proc"] {
        let pid = pid_of(name, &iso, deadline).unwrap_or_else(|| panic!("{name} did not start"));
        // the loop thread sets its policy after start-up: wait for it, bounded
        let (mut fifo, mut locked_kb) = (false, 0u64);
        while Instant::now() < deadline && !(fifo && locked_kb > 0) {
            let sched = std::fs::read_to_string(format!("/proc/{pid}/sched")).unwrap_or_default();
            // `policy : 1` is SCHED_FIFO
            fifo = sched.lines().any(|l| l.starts_with("policy") && l.split(':').nth(1).map(str::trim) == Some("1"));
            let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
            locked_kb = status
                .lines()
                .find(|l| l.starts_with("VmLck:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
            std::thread::sleep(Duration::from_millis(50));
        }
        assert!(fifo, "{name} (pid {pid}) is not under SCHED_FIFO");
        assert!(locked_kb > 0, "{name} (pid {pid}) has no locked memory");
    }
    // another unprivileged user cannot open the running pipeline's services
    let other = as_user(OTHER, "-all", dir.path(), &["status", "--config", cfg], &iso).output().unwrap();
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success(), "another user opened the pipeline: {}", String::from_utf8_lossy(&other.stdout));
    assert!(err.contains("is not open to this user"), "{err}");
    // the run itself: every sample recorded, none lost
    let t_end = Instant::now() + Duration::from_secs(30);
    while run.0.try_wait().unwrap().is_none() && Instant::now() < t_end {
        std::thread::sleep(Duration::from_millis(100));
    }
    let st = run.0.try_wait().unwrap().expect("smactl up ended within its 6 s run and 30 s of margin");
    assert!(st.success(), "smactl up failed");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let services = v["processes"]["logger"]["services"].as_array().unwrap();
    for s in services.iter().take(5) {
        assert_eq!(s["gaps"].as_u64(), Some(0), "{s}");
    }
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
}
