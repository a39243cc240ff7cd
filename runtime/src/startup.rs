//! A stage started the way its systemd unit starts it, on input it must refuse: for the
//! stage crates' own startup tests. The start gets a shared-memory prefix and root of its
//! own, is bounded in time, and what it left in shared memory is collected and removed, so
//! a refusal that still created services (or one that hangs waiting for a pipeline) fails
//! its test instead of leaking into the next.

use std::ffi::OsStr;
use std::path::Path;
use std::process::Command;

/// How long a start may take to refuse (s): one that waits for a pipeline instead of failing
/// is stopped then (`timeout`'s status 124).
pub const REFUSAL_WITHIN_S: u32 = 20;

/// What a refused start did.
#[derive(Debug)]
pub struct Refusal {
    /// The stage's name, for the messages.
    pub name: String,
    /// Exit status (`None`: killed by a signal).
    pub code: Option<i32>,
    /// Everything it wrote to stderr.
    pub stderr: String,
    /// Shared-memory files it left under its prefix (iceoryx2's per-prefix node counter,
    /// `*.global_mgmt`, which it keeps by design, is not counted).
    pub left: Vec<String>,
}

/// Start `bin` (a stage binary, `env!("CARGO_BIN_EXE_...")`) with `args` and the common
/// `--ipc-prefix`, `--ipc-root` (under `dir`) and `--no-rt` flags; `tag` makes the prefix
/// unique among a test binary's starts.
pub fn start(bin: &str, tag: &str, dir: &Path, args: &[&OsStr]) -> Refusal {
    let name = Path::new(bin).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| bin.to_string());
    let ipc = sma_ipc::IpcConfig {
        prefix: format!("t{}_{}_{tag}_", std::process::id(), name.replace('-', "")),
        root: format!("{}/ipc/", dir.display()),
        ..Default::default()
    };
    let out = Command::new("timeout")
        .arg(REFUSAL_WITHIN_S.to_string())
        .arg(bin)
        .args(args)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root, "--no-rt"])
        .output()
        .unwrap_or_else(|e| panic!("cannot start {bin} under timeout: {e}"));
    let left = ipc.shm_files().into_iter().filter(|f| !f.ends_with(".global_mgmt")).collect();
    ipc.remove_leftovers();
    Refusal { name, code: out.status.code(), stderr: String::from_utf8_lossy(&out.stderr).into_owned(), left }
}

impl Refusal {
    /// Panics unless the start stopped on its own, failed, left nothing in shared memory and
    /// said every one of `words` in its error; `what` says what it was given.
    pub fn assert_refused(&self, what: &str, words: &[&str]) {
        let (name, err) = (&self.name, &self.stderr);
        assert_ne!(self.code, Some(124), "{name} did not stop within {REFUSAL_WITHIN_S} s: {err}");
        assert!(self.code.is_some_and(|c| c != 0), "{name} started with {what}: {err}");
        for w in words {
            assert!(err.contains(w), "{name}'s error does not say `{w}`: {err}");
        }
        assert!(self.left.is_empty(), "{name} left in /dev/shm: {:?}", self.left);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_start_that_fails_is_a_refusal_and_one_that_succeeds_is_not() {
        let dir = tempfile::tempdir().unwrap();
        let r = start("false", "f", dir.path(), &[]);
        assert_eq!(r.name, "false");
        r.assert_refused("nothing", &[]);
        let ok = start("true", "t", dir.path(), &[]);
        let caught = std::panic::catch_unwind(|| ok.assert_refused("nothing", &[]));
        assert!(caught.is_err(), "a start that succeeded passed as refused");
        let silent = start("false", "w", dir.path(), &[]);
        let caught = std::panic::catch_unwind(|| silent.assert_refused("nothing", &["run.rate_hz"]));
        assert!(caught.is_err(), "a refusal that does not name the key passed");
    }
}
