//! ctrl-proc's model checkpoints: the adapted KP weights of every owned channel, saved to
//! `DIR/model-<ch>.json` every `pipeline.model_save_s` and at a clean stop, and loaded at
//! start-up (a warm start) when they exist, so that a restarted controller (after a crash,
//! `kill -9`, or an upgrade) does not adapt from scratch.
//!
//! The tick loop never does the I/O: a saver thread asks for a snapshot, the loop copies the
//! weights into a preallocated buffer at the end of a tick ([`Handoff::offer`], one atomic
//! load per tick, a copy when asked), and the saver writes the files (to a temporary name,
//! fsync, rename: a crash mid-write leaves the previous checkpoint). No lock, no allocation on
//! the loop's side.

use sma_law::model_file::ModelFile;
use sma_law::KpModel;
use std::cell::UnsafeCell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

const FREE: u8 = 0;
const ASKED: u8 = 1;
const FILLED: u8 = 2;

/// A single-slot snapshot handoff between the tick loop (producer) and the saver (consumer).
pub struct Handoff {
    state: AtomicU8,
    buf: UnsafeCell<Vec<f64>>,
}

// SAFETY: the buffer is written only by the producer between ASKED and FILLED and read only by
// the consumer between FILLED and FREE; the state's Release stores and Acquire loads order the
// accesses, so the two sides never touch it at once.
unsafe impl Sync for Handoff {}

impl Handoff {
    /// A handoff for snapshots of `len` values.
    pub fn new(len: usize) -> Self {
        Handoff { state: AtomicU8::new(FREE), buf: UnsafeCell::new(vec![0.0; len]) }
    }

    /// Producer (tick loop): when a snapshot was asked for, fill it with `fill`. Allocation-
    /// free; returns whether it filled one.
    #[inline]
    pub fn offer(&self, fill: impl FnOnce(&mut [f64])) -> bool {
        if self.state.load(Ordering::Acquire) != ASKED {
            return false;
        }
        // SAFETY: ASKED: the consumer does not touch the buffer until FILLED.
        fill(unsafe { &mut *self.buf.get() });
        self.state.store(FILLED, Ordering::Release);
        true
    }

    /// Consumer: ask for a snapshot (no-op while one is pending).
    pub fn ask(&self) {
        let _ = self.state.compare_exchange(FREE, ASKED, Ordering::AcqRel, Ordering::Acquire);
    }

    /// Consumer: if a snapshot is filled, hand it to `read` and free the slot.
    pub fn take<R>(&self, read: impl FnOnce(&[f64]) -> R) -> Option<R> {
        if self.state.load(Ordering::Acquire) != FILLED {
            return None;
        }
        // SAFETY: FILLED: the producer does not touch the buffer until ASKED again.
        let r = read(unsafe { &*self.buf.get() });
        self.state.store(FREE, Ordering::Release);
        Some(r)
    }
}

/// The file of channel `ch` in `dir`.
pub fn path(dir: &Path, ch: usize) -> PathBuf {
    dir.join(format!("model-{ch}.json"))
}

/// A checkpoint that could not be written: which file, and the OS's reason.
#[derive(Debug)]
pub struct CheckpointError {
    /// The file being written (the temporary one until the rename).
    pub path: PathBuf,
    /// Why.
    pub source: std::io::Error,
}

impl std::fmt::Display for CheckpointError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "checkpoint {}: {}", self.path.display(), self.source)
    }
}

impl std::error::Error for CheckpointError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.source)
    }
}

/// Write `mf` to `path` atomically (temporary file, fsync, rename).
pub fn write_model(path: &Path, mf: &ModelFile) -> Result<(), CheckpointError> {
    let tmp = path.with_extension("json.tmp");
    let at = |p: &Path, source| CheckpointError { path: p.to_path_buf(), source };
    let text = serde_json::to_string_pretty(mf).map_err(|e| at(&tmp, std::io::Error::other(e)))?;
    let mut f = std::fs::File::create(&tmp).map_err(|e| at(&tmp, e))?;
    f.write_all(text.as_bytes()).and_then(|_| f.sync_all()).map_err(|e| at(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| at(path, e))
}

/// What start-up found for one channel.
#[derive(Debug)]
// one per channel, read once at start-up: the model's size costs nothing there
#[allow(clippy::large_enum_variant)]
pub enum Saved {
    /// No checkpoint.
    None,
    /// A usable model.
    Model(KpModel),
    /// A file that does not hold a usable model (moved aside to `*.bad`); the reason.
    Bad(String),
}

/// Load channel `ch`'s checkpoint from `dir`, if there is one. A file that cannot be used
/// (unreadable, not a model, a different grid than `template`) is moved aside to
/// `model-<ch>.json.bad`, so that a restart loop under systemd does not trip on it again.
pub fn load(dir: &Path, ch: usize, template: &KpModel) -> Saved {
    let p = path(dir, ch);
    if !p.exists() {
        return Saved::None;
    }
    let why = match sma_settings::config::load_model(&p) {
        Ok(m)
            if m.k() == template.k() && m.range() == template.range() && m.s_min() == template.s_min() && m.s_max() == template.s_max() =>
        {
            return Saved::Model(m)
        }
        Ok(m) => format!(
            "{}: a model of K = {} on [{}, {}], the controller's is K = {} on [{}, {}]",
            p.display(),
            m.k(),
            m.s_min(),
            m.s_max(),
            template.k(),
            template.s_min(),
            template.s_max()
        ),
        Err(e) => e.to_string(),
    };
    let _ = std::fs::rename(&p, p.with_extension("json.bad"));
    Saved::Bad(why)
}

/// The saver thread of channels `first..first + templates.len()`: every `every` (never when
/// zero) it asks `handoff` for a snapshot of the weights (channel after channel, each
/// `templates[i].weights.len()` long) and writes the files. Ends when `stop` is set.
pub fn spawn_saver(
    dir: PathBuf,
    first: usize,
    templates: Vec<ModelFile>,
    handoff: Arc<Handoff>,
    every: Duration,
    stop: Arc<AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new().name("model-saver".into()).spawn(move || {
        sma_os::alloc::exempt_this_thread();
        let mut last = std::time::Instant::now();
        let mut reported = false;
        while !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(50));
            if every.is_zero() {
                continue;
            }
            if last.elapsed() >= every {
                handoff.ask();
                last = std::time::Instant::now();
            }
            let res = handoff.take(|w| save_all(&dir, first, &templates, w));
            if let Some(Err(e)) = res {
                if !reported {
                    eprintln!("ctrl-proc: model checkpoint failed (the loop goes on; reported once): {e}");
                    reported = true;
                }
            }
        }
    })
}

/// Write every channel's file from a flat weight snapshot.
pub fn save_all(dir: &Path, first: usize, templates: &[ModelFile], weights: &[f64]) -> Result<(), CheckpointError> {
    let mut off = 0;
    for (i, t) in templates.iter().enumerate() {
        let n = t.weights.len();
        let mf = ModelFile { weights: weights[off..off + n].to_vec(), ..t.clone() };
        off += n;
        write_model(&path(dir, first + i), &mf)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn handoff_passes_a_snapshot_only_when_asked() {
        let h = Handoff::new(3);
        assert!(!h.offer(|b| b.fill(1.0)), "not asked: nothing copied");
        assert!(h.take(|b| b.to_vec()).is_none());
        h.ask();
        assert!(h.offer(|b| b.copy_from_slice(&[1.0, 2.0, 3.0])));
        assert!(!h.offer(|b| b.fill(9.0)), "filled: the loop does not overwrite it");
        assert_eq!(h.take(|b| b.to_vec()), Some(vec![1.0, 2.0, 3.0]));
        assert!(h.take(|b| b.to_vec()).is_none());
    }

    #[test]
    fn saved_models_load_back_and_bad_files_are_moved_aside() {
        let dir = tempfile::tempdir().unwrap();
        let m = KpModel::uniform(-10.0, 60.0, 13, sma_law::OperatorRange::Unit, 1e-4).unwrap();
        let mut t = ModelFile::from_model(&m);
        let w: Vec<f64> = (0..2 * t.weights.len()).map(|i| i as f64 * 1e-6).collect();
        let templates = vec![t.clone(), t.clone()];
        save_all(dir.path(), 4, &templates, &w).unwrap();
        match load(dir.path(), 5, &m) {
            Saved::Model(l) => assert_eq!(l.weights(), &w[91..]),
            other => panic!("{other:?}"),
        }
        assert!(matches!(load(dir.path(), 0, &m), Saved::None));
        // a torn or foreign file: named, moved aside, never loaded
        std::fs::write(path(dir.path(), 4), "{\"s_min\": -10").unwrap();
        match load(dir.path(), 4, &m) {
            Saved::Bad(why) => assert!(why.contains("model-4.json"), "{why}"),
            other => panic!("{other:?}"),
        }
        assert!(!path(dir.path(), 4).exists() && dir.path().join("model-4.json.bad").exists());
        t.k = 5;
        t.weights.truncate(15);
        write_model(&path(dir.path(), 6), &t).unwrap();
        assert!(matches!(load(dir.path(), 6, &m), Saved::Bad(w) if w.contains("K = 5")));
    }
}
