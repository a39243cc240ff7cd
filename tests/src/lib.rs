//! Helpers for the multi-process integration tests: locate (or build) the process binaries,
//! give every test its own iceoryx2 prefix and root, and clean /dev/shm afterwards.

use std::path::PathBuf;
use std::process::Command;
use std::sync::Once;

/// target/<profile>/, where cargo puts the workspace's binaries.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>
    exe.parent().and_then(|p| p.parent()).expect("target dir").to_path_buf()
}

static BUILD: Once = Once::new();

/// Path of a workspace binary, building the pipeline's binaries once if they are missing.
pub fn bin(name: &str) -> PathBuf {
    BUILD.call_once(|| {
        let dir = bin_dir();
        let names = ["smactl", "daq-proc", "ctrl-proc", "supply-proc", "logger-proc", "bridge-proc"];
        if names.iter().any(|n| !dir.join(n).exists()) {
            let release = dir.ends_with("release");
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let mut c = Command::new(cargo);
            c.args([
                "build",
                "-p",
                "smactl",
                "-p",
                "daq-proc",
                "-p",
                "ctrl-proc",
                "-p",
                "supply-proc",
                "-p",
                "logger-proc",
                "-p",
                "bridge-proc",
            ]);
            if release {
                c.arg("--release");
            }
            let st = c.status().expect("cargo build");
            assert!(st.success(), "building the pipeline binaries failed");
        }
    });
    bin_dir().join(name)
}

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Hold for the length of a test that runs the pipeline's processes: on a 2-core machine,
/// several pipelines at once add CPU contention that is not what these tests measure.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A unique iceoryx2 prefix and root for one test; removes its files when dropped.
pub struct Isolated {
    /// Prefix (`--ipc-prefix`).
    pub prefix: String,
    /// Root (`--ipc-root`).
    pub root: String,
}

impl Isolated {
    /// A fresh prefix named after the test.
    pub fn new(tag: &str) -> Self {
        let prefix = format!("t{}_{}_", std::process::id(), tag);
        let root = format!("/tmp/sma-tests/{prefix}/");
        Isolated { prefix, root }
    }
    /// The IPC config these name.
    pub fn ipc(&self) -> sma_ipc::IpcConfig {
        sma_ipc::IpcConfig { prefix: self.prefix.clone(), root: self.root.clone(), service_root: "sma".into(), ..Default::default() }
    }
    /// `--ipc-prefix P --ipc-root R`.
    pub fn args(&self) -> Vec<String> {
        vec!["--ipc-prefix".into(), self.prefix.clone(), "--ipc-root".into(), self.root.clone()]
    }
    /// Files of this prefix in /dev/shm right now.
    pub fn shm_files(&self) -> Vec<String> {
        self.ipc().shm_files()
    }
}

impl Drop for Isolated {
    fn drop(&mut self) {
        self.ipc().remove_leftovers();
    }
}

/// How long the sampling must stand still to explain a time-watchdog trip (ms): the last
/// complete command can come up to a period after its sample.
pub fn stall_explaining_trip_ms(cfg: &sma_settings::Config) -> f64 {
    (cfg.pipeline.watchdog_ticks as f64 - 1.0) * 1e3 / cfg.run.rate_hz
}

/// The tick after which a time-watchdog trip came, from supply-proc's message
/// ("no complete command for X ms after tick N ...").
pub fn trip_tick(msg: &str) -> Option<u64> {
    let rest = &msg[msg.find("after tick ")? + "after tick ".len()..];
    rest.split(|c: char| !c.is_ascii_digit()).next()?.parse().ok()
}

/// Each accepted trip, checked against the recording: within the watchdog's ticks after the
/// trip's tick, daq-proc published two consecutive frames at least the stall that explains a
/// trip apart.
pub fn stalls_explain_trips(daq: &[sma_wire::DaqFrame], trips: &[u64], cfg: &sma_settings::Config, log: &str) {
    let explains_ns = (stall_explaining_trip_ms(cfg) * 1e6) as u64;
    for &tick in trips {
        // the frames from the trip's tick on, as many as the watchdog's ticks and two more
        // (by order: a stall can make daq-proc skip ticks)
        let from = daq.iter().position(|f| f.seq >= tick).unwrap_or(daq.len());
        let near = &daq[from..daq.len().min(from + cfg.pipeline.watchdog_ticks as usize + 2)];
        assert!(near.len() >= 2, "the recording holds the frames after the trip's tick {tick}\n{log}");
        let gap = near.windows(2).map(|w| w[1].t_publish_ns.saturating_sub(w[0].t_publish_ns)).max().unwrap_or(0);
        assert!(
            gap >= explains_ns,
            "the trip after tick {tick} came while daq-proc published on time (longest gap there {:.2} ms, {:.1} ms would explain it)\n{log}",
            gap as f64 / 1e6,
            explains_ns as f64 / 1e6
        );
    }
}
