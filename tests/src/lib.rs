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
