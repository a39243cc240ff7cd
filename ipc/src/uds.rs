//! The Unix-datagram transport: each subscriber binds a socket of its own in a run's
//! directory, each publisher sends every sample to every subscriber socket of its service
//! (found at start-up and on `update_connections`). A sample is one datagram of the wire
//! type's bytes; a full receiver queue drops it, as iceoryx2's safe overflow would, and
//! the subscriber counts it as a gap. A wait is `ppoll` on the socket and the deadline's timerfd: no busy wait.
//!
//! It exists so that `smactl bench` can run the very same stages over the usual
//! alternative to shared memory and compare the two.

use crate::transport::{Publisher, Subscriber, Transport, TransportKind};
use crate::{IpcConfig, IpcError};
use sma_os::WaitTimer;
use sma_wire::WireType;
use std::cell::{Ref, RefCell};
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

static PORT: AtomicU32 = AtomicU32::new(0);

fn uerr(service: &str, what: &str, e: std::io::Error) -> IpcError {
    IpcError::Os { service: service.to_string(), what: what.to_string(), source: e }
}

/// A run's sockets: one directory under the run's `ipc.root`, named by its prefix.
pub struct Uds {
    dir: PathBuf,
}

impl Uds {
    /// The directory of `cfg`'s run (created 0700 if missing).
    pub fn open(cfg: &IpcConfig) -> Result<Uds, IpcError> {
        let dir = uds_dir(cfg);
        std::fs::create_dir_all(&dir).map_err(|e| uerr("(uds)", &format!("creating {}", dir.display()), e))?;
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
        Ok(Uds { dir })
    }
}

/// Where a run's sockets live.
pub fn uds_dir(cfg: &IpcConfig) -> PathBuf {
    Path::new(&cfg.root).join(format!("{}uds", cfg.prefix))
}

fn file_stem(service: &str) -> String {
    service.replace('/', "~")
}

/// The socket (or marker) files of `service` of one kind (`sub` or `pub`) in `dir`.
fn ports(dir: &Path, service: &str, kind: &str) -> Vec<PathBuf> {
    let head = format!("{}.{kind}.", file_stem(service));
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| rd.flatten().filter(|e| e.file_name().to_string_lossy().starts_with(&head)).map(|e| e.path()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

fn own_file(dir: &Path, service: &str, kind: &str) -> PathBuf {
    let n = PORT.fetch_add(1, Ordering::Relaxed);
    dir.join(format!("{}.{kind}.{}.{n}", file_stem(service), std::process::id()))
}

impl Transport for Uds {
    type Pub<T: WireType> = UdsOut<T>;
    type Sub<T: WireType> = UdsIn<T>;

    fn kind(&self) -> TransportKind {
        TransportKind::Uds
    }

    fn publisher<T: WireType>(&self, service: &str, _max_publishers: usize) -> Result<UdsOut<T>, IpcError> {
        let marker = own_file(&self.dir, service, "pub");
        std::fs::write(&marker, b"").map_err(|e| uerr(service, "creating the publisher's marker", e))?;
        let tx = UnixDatagram::unbound().map_err(|e| uerr(service, "socket", e))?;
        let out = UdsOut {
            name: service.to_string(),
            dir: self.dir.clone(),
            marker,
            tx,
            peers: RefCell::new(Vec::new()),
            scratch: RefCell::new(T::zeroed()),
        };
        out.update_connections();
        Ok(out)
    }

    fn subscriber<T: WireType>(&self, service: &str, _max_publishers: usize) -> Result<UdsIn<T>, IpcError> {
        UdsIn::bind(&self.dir, service, true)
    }

    fn polled_subscriber<T: WireType>(&self, service: &str, _max_publishers: usize) -> Result<UdsIn<T>, IpcError> {
        UdsIn::bind(&self.dir, service, false)
    }
}

/// A publisher: sends to every subscriber socket it knows.
pub struct UdsOut<T: WireType> {
    name: String,
    dir: PathBuf,
    marker: PathBuf,
    tx: UnixDatagram,
    /// Subscriber sockets, found by `update_connections`.
    peers: RefCell<Vec<PathBuf>>,
    /// Where `publish_in_place` writes the sample before it is sent.
    scratch: RefCell<T>,
}

impl<T: WireType> UdsOut<T> {
    fn send_bytes(&self, b: &[u8]) -> usize {
        use nix::sys::socket::{sendto, MsgFlags, UnixAddr};
        let mut n = 0;
        for p in self.peers.borrow().iter() {
            // the address is built on the stack: no allocation per send
            match UnixAddr::new(p.as_path()) {
                Ok(a) if sendto(self.tx.as_raw_fd(), b, &a, MsgFlags::MSG_DONTWAIT).is_ok() => {
                    crate::SENDS.fetch_add(1, Ordering::Relaxed);
                    n += 1
                }
                // a full or vanished receiver: the sample is lost, and its subscriber counts
                // it as a gap in the sequence numbers
                _ => {}
            }
        }
        n
    }
}

impl<T: WireType> Drop for UdsOut<T> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.marker);
    }
}

impl<T: WireType> Publisher<T> for UdsOut<T> {
    fn name(&self) -> &str {
        &self.name
    }

    // A datagram wakes its receiver whether asked to or not; `notify` has no cheaper form
    // here, so every sample is sent as it comes.
    fn publish(&self, value: &T, _notify: bool) -> Result<usize, IpcError> {
        Ok(self.send_bytes(value.as_bytes()))
    }

    fn publish_in_place(&self, template: &T, write: impl FnOnce(&mut T) -> Option<bool>) -> Result<usize, IpcError> {
        let mut s = self.scratch.borrow_mut();
        *s = *template;
        match write(&mut s) {
            Some(_) => Ok(self.send_bytes(s.as_bytes())),
            None => Ok(0),
        }
    }

    fn subscribers(&self) -> usize {
        self.update_connections();
        self.peers.borrow().len()
    }

    fn update_connections(&self) {
        *self.peers.borrow_mut() = ports(&self.dir, &self.name, "sub");
    }
}

/// A subscriber: its own bound socket.
pub struct UdsIn<T: WireType> {
    name: String,
    dir: PathBuf,
    path: PathBuf,
    rx: UnixDatagram,
    /// The sample last taken (what `take_ref` lends).
    held: RefCell<T>,
    /// Receive buffer, one byte longer than the type so a wrong size is seen.
    buf: RefCell<Vec<u8>>,
    waits: bool,
}

impl<T: WireType> UdsIn<T> {
    fn bind(dir: &Path, service: &str, waits: bool) -> Result<UdsIn<T>, IpcError> {
        let path = own_file(dir, service, "sub");
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).map_err(|e| uerr(service, &format!("binding {}", path.display()), e))?;
        rx.set_nonblocking(true).map_err(|e| uerr(service, "non-blocking", e))?;
        // room for the queue a stall must ride out, as the iceoryx2 queues (root may force
        // it past rmem_max; otherwise the kernel caps it)
        let want = (crate::queue_depth() * std::mem::size_of::<T>().max(1)).min(i32::MAX as usize) as i32;
        let fd = rx.as_raw_fd();
        for opt in [nix::libc::SO_RCVBUFFORCE, nix::libc::SO_RCVBUF] {
            // SAFETY: an int option on our own socket.
            let r = unsafe {
                nix::libc::setsockopt(fd, nix::libc::SOL_SOCKET, opt, (&want as *const i32).cast(), std::mem::size_of::<i32>() as u32)
            };
            if r == 0 {
                break;
            }
        }
        Ok(UdsIn {
            name: service.to_string(),
            dir: dir.to_path_buf(),
            path,
            rx,
            held: RefCell::new(T::zeroed()),
            buf: RefCell::new(vec![0u8; std::mem::size_of::<T>() + 1]),
            waits,
        })
    }

    /// One datagram into `held`; a datagram of the wrong size is an error naming the service.
    fn recv(&self) -> Result<bool, IpcError> {
        let mut buf = self.buf.borrow_mut();
        match self.rx.recv(&mut buf) {
            Ok(n) => {
                if self.held.borrow_mut().set_from_bytes(&buf[..n]) {
                    Ok(true)
                } else {
                    Err(IpcError::WrongSize { service: self.name.clone(), got: n, want: std::mem::size_of::<T>() })
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock || e.kind() == std::io::ErrorKind::Interrupted => Ok(false),
            Err(e) => Err(uerr(&self.name, "receive", e)),
        }
    }
}

impl<T: WireType> Drop for UdsIn<T> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

impl<T: WireType> Subscriber<T> for UdsIn<T> {
    type Ref<'a> = Ref<'a, T>;

    fn name(&self) -> &str {
        &self.name
    }

    fn take(&self, out: &mut T) -> Result<bool, IpcError> {
        let got = self.recv()?;
        if got {
            *out = *self.held.borrow();
        }
        Ok(got)
    }

    fn take_ref(&self) -> Result<Option<Ref<'_, T>>, IpcError> {
        Ok(if self.recv()? { Some(self.held.borrow()) } else { None })
    }

    fn pending(&self) -> bool {
        use nix::sys::socket::{recv, MsgFlags};
        let mut one = [0u8; 1];
        recv(self.rx.as_raw_fd(), &mut one, MsgFlags::MSG_PEEK | MsgFlags::MSG_DONTWAIT).is_ok()
    }

    fn wait_until(&self, timer: &mut WaitTimer, deadline_ns: u64) -> bool {
        if !self.waits {
            return false;
        }
        // no peek first: ppoll reports a waiting datagram at once, one system call fewer
        let _ = timer.arm(deadline_ns);
        let mut fds = [
            nix::libc::pollfd { fd: self.rx.as_raw_fd(), events: nix::libc::POLLIN, revents: 0 },
            nix::libc::pollfd { fd: timer.as_raw_fd(), events: nix::libc::POLLIN, revents: 0 },
        ];
        // SAFETY: two pollfds we own, no timeout (the timer is armed), no signal mask change.
        let r = unsafe { nix::libc::ppoll(fds.as_mut_ptr(), 2, std::ptr::null(), std::ptr::null()) };
        if r > 0 && fds[0].revents & nix::libc::POLLIN != 0 {
            return true;
        }
        if fds[1].revents & nix::libc::POLLIN != 0 {
            timer.expired();
        }
        false
    }

    fn release_taken(&self) {}

    fn publishers(&self) -> usize {
        ports(&self.dir, &self.name, "pub").len()
    }
}
