//! The wake-up of a publish-subscribe service: a futex word in a small shared-memory file
//! beside iceoryx2's, in place of an iceoryx2 event service.
//!
//! iceoryx2 0.10's inter-process event is a Unix datagram per notification plus a bitset in
//! shared memory: a hop then costs a `sendto` in the publisher and a socket receive in the
//! woken subscriber on top of the sample's own transport, which put every iceoryx2 hop
//! 1.7-5 us behind a plain Unix-socket hop carrying the whole payload. Its semaphore-based
//! event (`SemaphoreShmCountingBitSet`) waits with a deadline by polling and sleeping
//! (`AdaptiveWait`) on CLOCK_MONOTONIC, which a SCHED_FIFO loop must not do.
//!
//! A notification here is one atomic increment and, only while a subscriber sleeps, one
//! `FUTEX_WAKE`; a wait is one `FUTEX_WAIT_BITSET` with an absolute CLOCK_MONOTONIC deadline.
//! Nothing allocates after [`Wake::open`].
//!
//! The file is `/dev/shm/<prefix><service, '/' as '.'>.wake`, so that
//! `sma_ipc::IpcConfig::remove_leftovers` finds it. Every opener holds a shared
//! `flock` on it; the last one to close takes the lock exclusively and removes the file. An
//! opener checks, under its lock, that the name still leads to the file it opened (else a
//! closer removed it in between, and it opens again): all ports of a service always share
//! one word.

use std::ffi::CString;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU32, Ordering};

use nix::libc;

/// The shared words.
#[repr(C)]
struct Words {
    /// Incremented by every notification.
    seq: AtomicU32,
    /// Subscribers inside a futex wait: a notification makes the wake syscall only when
    /// this is not 0.
    waiters: AtomicU32,
}

const SIZE: usize = 64;

/// One port's handle on its service's wake-up word.
pub struct Wake {
    words: NonNull<Words>,
    fd: OwnedFd,
    /// The shm name (`/<file>`), for `shm_unlink`.
    name: CString,
    /// The same file's path under /dev/shm, for the inode check.
    path: String,
}

// SAFETY: the mapping is only accessed through atomics.
unsafe impl Send for Wake {}
// SAFETY: as above.
unsafe impl Sync for Wake {}

/// How a wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woken {
    /// A notification came (or the word had moved on before the wait began).
    Notified,
    /// The deadline passed.
    Deadline,
    /// A signal ended the wait.
    Interrupted,
}

/// A wake-up word that could not be set up: what failed, on which file, and the OS's reason.
#[derive(Debug, thiserror::Error)]
#[error("cannot {what} the wake-up word {path}: {source}")]
pub struct WakeError {
    /// `open`, `lock`, `size` or `map`.
    pub what: &'static str,
    /// The file under /dev/shm.
    pub path: String,
    /// The OS error.
    #[source]
    pub source: std::io::Error,
}

fn os_err(what: &'static str, path: &str) -> WakeError {
    WakeError { what, path: path.to_string(), source: std::io::Error::last_os_error() }
}

/// The file name (under /dev/shm) of `service`'s word with iceoryx2 prefix `prefix`.
pub fn file_name(prefix: &str, service: &str) -> String {
    format!("{prefix}{}.wake", service.replace('/', "."))
}

impl Wake {
    /// Open (or create) the word of `service` (its full iceoryx2 name) under `prefix`.
    pub fn open(prefix: &str, service: &str) -> Result<Wake, WakeError> {
        let file = file_name(prefix, service);
        let path = format!("/dev/shm/{file}");
        let name = CString::new(format!("/{file}")).map_err(|_| WakeError {
            what: "name",
            path: file.clone(),
            source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "the service name holds a NUL byte"),
        })?;
        for _ in 0..100 {
            // SAFETY: a NUL-terminated name we own; the result is checked.
            let raw = unsafe { libc::shm_open(name.as_ptr(), libc::O_CREAT | libc::O_RDWR | libc::O_CLOEXEC, 0o600) };
            if raw < 0 {
                return Err(os_err("open", &path));
            }
            // SAFETY: a descriptor just returned to us, owned by nothing else.
            let fd = unsafe { OwnedFd::from_raw_fd(raw) };
            // SAFETY: our descriptor; blocks only while a closer holds the lock exclusively.
            if unsafe { libc::flock(fd.as_raw_fd(), libc::LOCK_SH) } != 0 {
                return Err(os_err("lock", &path));
            }
            if !same_file(&fd, &path) {
                continue; // removed by its last closer after our open: open the new one
            }
            // growing to SIZE zero-fills; a file of that size already keeps its words
            // SAFETY: our descriptor.
            if unsafe { libc::ftruncate(fd.as_raw_fd(), SIZE as libc::off_t) } != 0 {
                return Err(os_err("size", &path));
            }
            // SAFETY: a fresh shared mapping of SIZE bytes of our descriptor; checked.
            let p =
                unsafe { libc::mmap(std::ptr::null_mut(), SIZE, libc::PROT_READ | libc::PROT_WRITE, libc::MAP_SHARED, fd.as_raw_fd(), 0) };
            if p == libc::MAP_FAILED {
                return Err(os_err("map", &path));
            }
            let words = NonNull::new(p.cast::<Words>()).ok_or_else(|| WakeError {
                what: "map",
                path: path.clone(),
                source: std::io::Error::other("mmap returned null"),
            })?;
            return Ok(Wake { words, fd, name, path });
        }
        Err(WakeError { what: "open", path, source: std::io::Error::other("the file kept being removed while it was being opened") })
    }

    fn words(&self) -> &Words {
        // SAFETY: mapped for our lifetime, page-aligned, and only touched through atomics.
        unsafe { self.words.as_ref() }
    }

    /// The word's current value: read it before looking for a sample, then wait on it.
    pub fn seq(&self) -> u32 {
        self.words().seq.load(Ordering::SeqCst)
    }

    /// Wake every subscriber waiting on this service (after the sample is delivered).
    pub fn notify(&self) {
        post(&self.words().seq, &self.words().waiters, 0);
    }

    /// Sleep while the word still holds `seen` (read with [`Wake::seq`]), until a
    /// notification or the CLOCK_MONOTONIC time `deadline_ns`.
    pub fn wait(&self, seen: u32, deadline_ns: u64) -> Woken {
        // a shared (not private) futex: the word is in a file other processes map
        wait(&self.words().seq, &self.words().waiters, seen, deadline_ns, 0)
    }
}

/// Move `seq` on and wake its waiters. `private` is 0, or `FUTEX_PRIVATE_FLAG` for a word
/// only this process maps.
fn post(seq: &AtomicU32, waiters: &AtomicU32, private: i32) {
    seq.fetch_add(1, Ordering::SeqCst);
    // a waiter increments `waiters` before the kernel compares `seq`: either we see it
    // here, or its compare sees our increment and it does not sleep
    if waiters.load(Ordering::SeqCst) != 0 {
        // SAFETY: a futex word that outlives the call; no timeout or second word.
        unsafe {
            libc::syscall(
                libc::SYS_futex,
                seq as *const AtomicU32,
                libc::FUTEX_WAKE | private,
                i32::MAX,
                std::ptr::null::<libc::timespec>(),
                0,
                0,
            )
        };
    }
}

/// Sleep while `seq` holds `seen`, until a [`post`] or the CLOCK_MONOTONIC time `deadline_ns`.
fn wait(seq: &AtomicU32, waiters: &AtomicU32, seen: u32, deadline_ns: u64, private: i32) -> Woken {
    let ts = libc::timespec { tv_sec: (deadline_ns / 1_000_000_000) as _, tv_nsec: (deadline_ns % 1_000_000_000) as _ };
    waiters.fetch_add(1, Ordering::SeqCst);
    // FUTEX_WAIT_BITSET takes an absolute deadline, on CLOCK_MONOTONIC without
    // FUTEX_CLOCK_REALTIME
    // SAFETY: a futex word that outlives the call, a timespec we own.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex,
            seq as *const AtomicU32,
            libc::FUTEX_WAIT_BITSET | private,
            seen,
            &ts as *const libc::timespec,
            0usize,
            libc::FUTEX_BITSET_MATCH_ANY,
        )
    };
    let err = if r == 0 { 0 } else { std::io::Error::last_os_error().raw_os_error().unwrap_or(0) };
    waiters.fetch_sub(1, Ordering::SeqCst);
    match err {
        0 | libc::EAGAIN => Woken::Notified,
        libc::ETIMEDOUT => Woken::Deadline,
        _ => Woken::Interrupted,
    }
}

/// A wake-up word between the threads of one process, as [`Wake`] is between processes: a
/// post is an atomic increment and a `FUTEX_WAKE` only while a thread sleeps on it; a wait
/// has an absolute CLOCK_MONOTONIC deadline. Its increment and reads are sequentially
/// consistent, so what a thread wrote before a post is seen by a thread that saw the post.
#[derive(Debug, Default)]
pub struct Signal {
    seq: AtomicU32,
    waiters: AtomicU32,
}

impl Signal {
    /// The word's current value: read it before the event can happen, then wait on it.
    pub fn seq(&self) -> u32 {
        self.seq.load(Ordering::SeqCst)
    }

    /// Signal the event and wake every thread waiting for it.
    pub fn post(&self) {
        post(&self.seq, &self.waiters, libc::FUTEX_PRIVATE_FLAG);
    }

    /// Sleep while the word still holds `seen`, until a [`Signal::post`] or the
    /// CLOCK_MONOTONIC time `deadline_ns`.
    pub fn wait(&self, seen: u32, deadline_ns: u64) -> Woken {
        wait(&self.seq, &self.waiters, seen, deadline_ns, libc::FUTEX_PRIVATE_FLAG)
    }
}

/// Whether `path` still leads to the file open on `fd`.
fn same_file(fd: &OwnedFd, path: &str) -> bool {
    use std::os::unix::fs::MetadataExt;
    let mut st = std::mem::MaybeUninit::<libc::stat>::uninit();
    // SAFETY: our descriptor and a stat buffer we own, read only when fstat succeeded.
    if unsafe { libc::fstat(fd.as_raw_fd(), st.as_mut_ptr()) } != 0 {
        return false;
    }
    // SAFETY: initialised by the successful fstat.
    let st = unsafe { st.assume_init() };
    std::fs::metadata(path).is_ok_and(|m| m.ino() == st.st_ino && m.dev() == st.st_dev)
}

impl Drop for Wake {
    fn drop(&mut self) {
        // SAFETY: our own mapping of SIZE bytes, not used after this.
        unsafe { libc::munmap(self.words.as_ptr().cast(), SIZE) };
        // the last port of the service removes the file; the others keep their shared lock
        // SAFETY: our descriptor.
        if unsafe { libc::flock(self.fd.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 && same_file(&self.fd, &self.path) {
            // SAFETY: a NUL-terminated name we own.
            unsafe { libc::shm_unlink(self.name.as_ptr()) };
        }
        // closing the descriptor (OwnedFd) releases the lock
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn now() -> u64 {
        crate::time::now_ns()
    }

    #[test]
    fn a_notification_wakes_a_waiter_and_the_last_close_removes_the_file() {
        let prefix = format!("wk{}_", std::process::id());
        let a = Wake::open(&prefix, "t/a").unwrap();
        let b = Wake::open(&prefix, "t/a").unwrap();
        let path = format!("/dev/shm/{}", file_name(&prefix, "t/a"));
        assert!(std::path::Path::new(&path).exists());
        // nothing pending: the deadline ends the wait, not before it
        let seen = b.seq();
        let t0 = now();
        assert_eq!(b.wait(seen, t0 + 3_000_000), Woken::Deadline);
        assert!(now() >= t0 + 3_000_000);
        // a notification before the wait: it does not sleep
        a.notify();
        assert_eq!(b.wait(seen, now() + 1_000_000_000), Woken::Notified);
        // a notification during the wait wakes it long before its deadline
        let seen = b.seq();
        let t = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(20));
            a.notify();
            a
        });
        let t0 = now();
        assert_eq!(b.wait(seen, t0 + 5_000_000_000), Woken::Notified);
        assert!(now() - t0 < 2_000_000_000);
        let a = t.join().unwrap();
        drop(a);
        assert!(std::path::Path::new(&path).exists(), "removed while a port still had it open");
        drop(b);
        assert!(!std::path::Path::new(&path).exists(), "left behind by the last port");
    }

    #[test]
    fn a_signal_wakes_a_thread_of_the_process_and_carries_what_was_written_before_it() {
        let sig = std::sync::Arc::new(Signal::default());
        let seen = sig.seq();
        let t0 = now();
        assert_eq!(sig.wait(seen, t0 + 3_000_000), Woken::Deadline);
        assert!(now() >= t0 + 3_000_000);
        let data = std::sync::Arc::new(AtomicU32::new(0));
        let (s2, d2) = (sig.clone(), data.clone());
        let t = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(20));
            d2.store(7, Ordering::Relaxed);
            s2.post();
        });
        assert_eq!(sig.wait(seen, now() + 5_000_000_000), Woken::Notified);
        assert_ne!(sig.seq(), seen);
        assert_eq!(data.load(Ordering::Relaxed), 7);
        t.join().unwrap();
    }
}
