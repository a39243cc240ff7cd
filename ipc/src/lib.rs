//! iceoryx2 plumbing shared by the processes: isolated configs, service names, ports that pair
//! each publish-subscribe service with its wake-up word ([`sma_os::wake`]), open errors that
//! name the service and the cause, a blocking receive with a deadline, and signal handling.
//!
//! Nothing here allocates after the ports are built: sending copies into a loaned sample or
//! lets the caller write it in place ([`Out::publish_in_place`]), receiving copies out of one
//! or lends it in place ([`In::take_ref`]), waiting is a futex wait with an absolute
//! deadline. (iceoryx2's own event services are not used: see [`sma_os::wake`] for why; nor is
//! the WaitSet, whose `wait_and_process_once_with_timeout` builds a `Vec` of triggered
//! descriptors on every call.)

use iceoryx2::config::Config as IoxConfig;
use iceoryx2::prelude::{
    ipc, FileName, NodeBuilder, NodeName, Path, PortFactory, SemanticString, ServiceName, SignalHandlingMode, ZeroCopySend,
};
use iceoryx2::service::marker::{CustomHeaderMarker, CustomPayloadMarker};
use iceoryx2::service::static_config::message_type_details::{TypeDetail, TypeVariant};
use std::cell::RefCell;
use std::fmt::Debug;
use std::marker::PhantomData;
use std::mem::{ManuallyDrop, MaybeUninit};
use std::sync::atomic::Ordering;
use std::time::Duration;

use sma_os::wake::{Wake, Woken};
use sma_os::{now_ns, WaitTimer};
use sma_wire::WireType;

pub use sma_wire::names;

pub mod control;
pub mod transport;
pub mod uds;

pub use transport::{Iox, Publisher, Subscriber, Transport, TransportKind};
pub use uds::Uds;

/// A wire type as iceoryx2 carries it: the same bytes (`repr(transparent)`), under the
/// type's own stable name, so that sma-wire itself needs no iceoryx2.
#[repr(transparent)]
#[derive(Debug, Clone, Copy)]
pub struct Payload<T: WireType>(pub T);

// SAFETY: T is repr(C) plain data without pointers and with a stable name (WireType's
// contract); Payload adds no bytes. (iceoryx2 derives TypeName from this impl.)
unsafe impl<T: WireType> ZeroCopySend for Payload<T> {
    unsafe fn type_name() -> &'static str {
        T::TYPE_NAME
    }
}

/// The iceoryx2 service variant used everywhere.
pub type Svc = ipc::Service;

/// Where the processes of one rig meet: iceoryx2 file prefix and root path, plus the
/// service-name root (e.g. `sma`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Prefix of every iceoryx2 file, in /dev/shm and under `root`.
    pub prefix: String,
    /// iceoryx2 root path (node and service files, event sockets).
    pub root: String,
    /// First component of every service name.
    pub service_root: String,
    /// How long a stall of a reader the subscriber queues ride out (s): each holds this
    /// much of the run's samples (see [`queue_depth_for`]). Longer costs shared memory.
    pub queue_s: f64,
}

impl Default for IpcConfig {
    fn default() -> Self {
        IpcConfig { prefix: "sma_".into(), root: "/tmp/sma-iox2/".into(), service_root: "sma".into(), queue_s: 0.1 }
    }
}

/// What went wrong with a port, naming the service.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// An `[ipc]` setting iceoryx2 cannot use.
    #[error("ipc.{key} `{value}` is not valid: {why}")]
    Config {
        /// The key under `ipc.`.
        key: &'static str,
        /// Its value.
        value: String,
        /// iceoryx2's reason.
        why: String,
    },
    /// A node or service name iceoryx2 refuses.
    #[error("service `{service}`: bad name: {why}")]
    Name {
        /// The name.
        service: String,
        /// iceoryx2's reason.
        why: String,
    },
    /// The peer was built with another layout of the wire type (another MAX_CHANNELS).
    #[error("service `{service}`: incompatible wire type: the peer was built with a different layout (e.g. another MAX_CHANNELS) or version; rebuild every process from one tree")]
    IncompatibleType {
        /// The service.
        service: String,
    },
    /// The service has no room for another port.
    #[error(
        "service `{service}`: too many ports on the service ({why}): is another instance of this process running with the same ipc.prefix?"
    )]
    TooManyPorts {
        /// The service.
        service: String,
        /// iceoryx2's error.
        why: String,
    },
    /// The service exists with other settings.
    #[error("service `{service}`: incompatible service settings ({why}): the peer was built from another version")]
    IncompatibleSettings {
        /// The service.
        service: String,
        /// iceoryx2's error.
        why: String,
    },
    /// The pipeline's files belong to a user this process may not act as.
    #[error(
        "service `{service}`: the pipeline's IPC root `{root}` (owner uid {owner}, mode {mode:03o}) is not open to this user (uid {uid}): run as its owner, or as a member of its group when the services grant it"
    )]
    Access {
        /// The node or service being opened.
        service: String,
        /// `ipc.root`.
        root: String,
        /// Its owner.
        owner: u32,
        /// Its permission bits.
        mode: u32,
        /// This process's user.
        uid: u32,
    },
    /// Any other failure to open a node, service or port.
    #[error("service `{service}`: cannot open: {why}")]
    Open {
        /// The service (or node).
        service: String,
        /// iceoryx2's error.
        why: String,
    },
    /// A wake-up word could not be opened.
    #[error("service `{service}`: {source}")]
    Wake {
        /// The service.
        service: String,
        /// Why.
        #[source]
        source: sma_os::wake::WakeError,
    },
    /// A loan, send or receive failed.
    #[error("service `{service}`: {op} failed: {why}")]
    Io {
        /// The service.
        service: String,
        /// `loan`, `send` or `receive`.
        op: &'static str,
        /// iceoryx2's error.
        why: String,
    },
    /// A system call of the socket transport failed.
    #[error("service `{service}`: {what}: {source}")]
    Os {
        /// The service.
        service: String,
        /// What was being done.
        what: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A sample of the wrong size arrived.
    #[error("service `{service}`: a sample of {got} bytes, expected {want}: the peer was built with another layout; rebuild every process from one tree")]
    WrongSize {
        /// The service.
        service: String,
        /// Bytes received.
        got: usize,
        /// Bytes of the wire type.
        want: usize,
    },
}

impl IpcConfig {
    /// The iceoryx2 config: defaults (no config file lookup) with this prefix and root.
    pub fn iceoryx(&self) -> Result<IoxConfig, IpcError> {
        let mut cfg = IoxConfig::default();
        cfg.global.prefix = FileName::new(self.prefix.as_bytes()).map_err(|e| IpcError::Config {
            key: "prefix",
            value: self.prefix.clone(),
            why: format!("not a valid file name: {e:?}"),
        })?;
        let root = if self.root.ends_with('/') { self.root.clone() } else { format!("{}/", self.root) };
        cfg.global.set_root_path(&Path::new(root.as_bytes()).map_err(|e| IpcError::Config {
            key: "root",
            value: root.clone(),
            why: format!("not a valid path: {e:?}"),
        })?);
        Ok(cfg)
    }

    /// Full service name for `leaf`, e.g. `sma/daq`.
    pub fn service(&self, leaf: &str) -> String {
        format!("{}/{}", self.service_root, leaf)
    }

    /// Remove every file of this prefix from /dev/shm and the root path (after a run; never
    /// while a process of the run is alive).
    pub fn remove_leftovers(&self) -> usize {
        let mut n = 0;
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.prefix) && std::fs::remove_file(e.path()).is_ok() {
                    n += 1;
                }
            }
        }
        if std::path::Path::new(&self.root).exists() && std::fs::remove_dir_all(&self.root).is_ok() {
            n += 1;
        }
        n
    }

    /// Files of this prefix currently in /dev/shm.
    pub fn shm_files(&self) -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .map(|rd| rd.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.starts_with(&self.prefix)).collect())
            .unwrap_or_default()
    }
}

/// Create a node for `name` with our own signal handling (see [`install_signal_handlers`]).
pub fn node(cfg: &IpcConfig, name: &str) -> Result<Node, IpcError> {
    let ic = cfg.iceoryx()?;
    let nn: NodeName = name.try_into().map_err(|e| IpcError::Name { service: name.to_string(), why: format!("{e:?}") })?;
    let node =
        NodeBuilder::new().name(&nn).config(&ic).signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>().map_err(|e| {
            access_denied(cfg, name)
                .unwrap_or_else(|| IpcError::Open { service: name.to_string(), why: format!("cannot create the iceoryx2 node: {e:?}") })
        })?;
    Ok(Node { node: ManuallyDrop::new(node) })
}

/// When the IPC root exists but this user may not write into it (another user's pipeline),
/// the error that says so; iceoryx2 itself reports only an internal error.
fn access_denied(cfg: &IpcConfig, name: &str) -> Option<IpcError> {
    use nix::unistd::{access, AccessFlags};
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(&cfg.root).ok()?;
    access(cfg.root.as_str(), AccessFlags::W_OK | AccessFlags::X_OK).err()?;
    Some(IpcError::Access {
        service: name.to_string(),
        root: cfg.root.clone(),
        owner: m.uid(),
        mode: m.mode() & 0o7777,
        uid: nix::unistd::geteuid().as_raw(),
    })
}

/// Queue depth of every subscriber at rates up to 2.56 kHz: a subscriber (the logger, or a
/// controller after a stall) may lag this many samples before it loses any (and counts them
/// as gaps).
pub const BUFFER: usize = 256;

static QUEUE_DEPTH: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(BUFFER);

/// The subscriber queue depth for a run at `rate_hz` holding `queue_s` of samples
/// (`ipc.queue_s`, 0.1 s by default): a power of two, at least [`BUFFER`], at most
/// [`MAX_QUEUE`].
///
/// Sized in time, not samples, because what a queue must ride out is a stall of its
/// reader (a VM that stops a vCPU for tens of ms): at 10 kHz, 256 samples are only 25 ms.
/// The shared memory grows with the depth.
pub fn queue_depth_for(rate_hz: f64, queue_s: f64) -> usize {
    let ok = |v: f64| v.is_finite() && v > 0.0;
    let n = if ok(rate_hz) && ok(queue_s) { (rate_hz * queue_s).ceil().min(MAX_QUEUE as f64) as usize } else { 0 };
    n.next_power_of_two().clamp(BUFFER, MAX_QUEUE)
}

/// The deepest subscriber queue (1.6 s at 10 kHz).
pub const MAX_QUEUE: usize = 16384;

/// Set the queue depth of every service this process opens from now on (every process of a
/// run must use the same: `sma_runtime::CommonArgs::load` sets it from the run's rate).
pub fn set_queue_depth(n: usize) {
    QUEUE_DEPTH.store(n.max(1), Ordering::Relaxed);
}

/// The queue depth services are opened with.
pub fn queue_depth() -> usize {
    QUEUE_DEPTH.load(Ordering::Relaxed)
}

fn explain_open<E: Debug>(service: &str, e: E) -> IpcError {
    let why = format!("{e:?}");
    let service = service.to_string();
    if why.contains("IncompatibleTypes") {
        IpcError::IncompatibleType { service }
    } else if why.contains("DoesNotSupportRequestedAmountOf") || why.contains("ExceedsMax") {
        IpcError::TooManyPorts { service, why }
    } else if why.contains("IncompatibleOverflowBehavior") {
        IpcError::IncompatibleSettings { service, why }
    } else {
        IpcError::Open { service, why }
    }
}

/// A service's payload as iceoryx2 sees it here: bytes, of the wire type's size, alignment
/// and name (its [`TypeDetail`], which iceoryx2 compares when a port opens the service, so
/// a peer with another layout is still refused).
///
/// Why not iceoryx2's typed ports (`publish_subscribe::<Payload<T>>()`): iceoryx2 is
/// generic over the payload and the service variant, and Rust compiles a generic function
/// again in every crate that uses it, so each process binary, smactl and each test crate
/// compiled its own copy of the service builders, the ports and the TOML code of
/// iceoryx2's configuration (about three quarters of a process binary's code, about 20 s
/// of compile each on a 2-core machine). With one payload type every iceoryx2 function is
/// compiled once, in this crate, behind the non-generic [`RawOut`] and [`RawIn`]; the typed
/// [`Out`] and [`In`] only cast the bytes. This is iceoryx2's interface for payloads whose
/// type is described at run time (what its C and C++ bindings use).
type Bytes = [CustomPayloadMarker];
type Factory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, Bytes, CustomHeaderMarker>;
type Loan = iceoryx2::sample_mut_uninit::SampleMutUninit<Svc, [MaybeUninit<CustomPayloadMarker>], CustomHeaderMarker>;
type Received = iceoryx2::sample::Sample<Svc, Bytes, CustomHeaderMarker>;

/// An iceoryx2 node of this process (one per process).
pub struct Node {
    // dropped by hand in Drop, here: see RawOut
    node: ManuallyDrop<iceoryx2::node::Node<Svc>>,
}

impl Node {
    /// The iceoryx2 node, for what only iceoryx2 has (its typed ports, in tests).
    pub fn iceoryx(&self) -> &iceoryx2::node::Node<Svc> {
        &self.node
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        // SAFETY: dropped once, here, and never used after
        unsafe { ManuallyDrop::drop(&mut self.node) }
    }
}

impl Debug for Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Node({})", self.node.name().as_str())
    }
}

fn pubsub(node: &Node, name: &str, max_publishers: usize, payload: &TypeDetail) -> Result<Factory, IpcError> {
    let sn: ServiceName = name.try_into().map_err(|e| IpcError::Name { service: name.to_string(), why: format!("{e:?}") })?;
    let b = node.node.service_builder(&sn).publish_subscribe::<Bytes>().user_header::<CustomHeaderMarker>();
    // SAFETY: every port of the service is built here with the same details, and the
    // chunks are read and written only as the type they describe (Out and In)
    let b = unsafe {
        b.__internal_set_payload_type_details(payload)
            .__internal_set_user_header_type_details(&TypeDetail::new::<()>(TypeVariant::FixedSize))
    };
    b.max_publishers(max_publishers)
        .max_subscribers(8)
        .subscriber_max_buffer_size(queue_depth())
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| explain_open(name, e))
}

fn wake(node: &Node, name: &str) -> Result<Wake, IpcError> {
    Wake::open(&node.node.config().global.prefix.to_string(), name).map_err(|e| IpcError::Wake { service: name.to_string(), source: e })
}

/// The chunk loaned ahead of its send, and whether it holds a template already
/// ([`Out::publish_in_place`]).
struct Spare {
    loan: Loan,
    filled: bool,
}

/// The iceoryx2 side of an [`Out`]: a publisher of chunks of one size.
struct OutPorts {
    factory: Factory,
    /// The next sample's chunk, loaned after the previous send (see [`Out::publish`]);
    /// before the publisher, so that it is dropped first.
    spare: RefCell<Option<Spare>>,
    publisher: iceoryx2::port::publisher::Publisher<Svc, Bytes, CustomHeaderMarker>,
}

/// A publisher of one service's chunks, with its wake-up word ([`sma_os::wake`]).
pub struct RawOut {
    name: String,
    // dropped by hand (Drop below): a field with iceoryx2's own drop glue would have that
    // glue compiled in every crate that drops an Out
    ports: ManuallyDrop<OutPorts>,
    wake: Wake,
}

impl Drop for RawOut {
    fn drop(&mut self) {
        // SAFETY: dropped once, here, and never used after
        unsafe { ManuallyDrop::drop(&mut self.ports) }
    }
}

impl RawOut {
    fn open(node: &Node, name: &str, max_publishers: usize, payload: &TypeDetail) -> Result<RawOut, IpcError> {
        let factory = pubsub(node, name, max_publishers, payload)?;
        let publisher = factory.publisher_builder().max_loaned_samples(2).create().map_err(|e| explain_open(name, e))?;
        let wake = wake(node, name)?;
        let ports = OutPorts { factory, spare: RefCell::new(None), publisher };
        Ok(RawOut { name: name.to_string(), ports: ManuallyDrop::new(ports), wake })
    }

    fn loan(&self) -> Result<Loan, IpcError> {
        // SAFETY: one element of a fixed-size payload (the service's type variant)
        unsafe { self.ports.publisher.loan_custom_payload(1) }.map_err(|e| IpcError::Io {
            service: self.name.clone(),
            op: "loan",
            why: format!("{e:?}"),
        })
    }

    /// The spare chunk (loaned now if there is none): where its payload lies, and whether
    /// it holds a template already.
    fn chunk(&self) -> Result<(*mut u8, bool), IpcError> {
        let mut spare = self.ports.spare.borrow_mut();
        if spare.is_none() {
            *spare = Some(Spare { loan: self.loan()?, filled: false });
        }
        let s = spare.as_mut().expect("loaned above");
        Ok((s.loan.payload_mut().as_mut_ptr() as *mut u8, s.filled))
    }

    /// Send the spare chunk (written through [`RawOut::chunk`]'s pointer) and notify when
    /// `notify`.
    fn send_chunk(&self, notify: bool) -> Result<usize, IpcError> {
        let spare = self.ports.spare.borrow_mut().take().expect("a chunk is loaned before it is sent");
        // SAFETY: the caller wrote the whole payload through the chunk's pointer
        let sample = unsafe { spare.loan.assume_init() };
        let n = sample.send().map_err(|e| IpcError::Io { service: self.name.clone(), op: "send", why: format!("{e:?}") })?;
        SENDS.fetch_add(1, Ordering::Relaxed);
        if notify {
            self.wake.notify();
        }
        Ok(n)
    }

    /// Give the spare chunk back unsent.
    fn discard_chunk(&self) {
        drop(self.ports.spare.borrow_mut().take());
    }

    /// Loan the next chunk, with `template` written into it when given. A loan that fails
    /// now is retried, and reported, by the next publish.
    fn reloan(&self, template: Option<&[u8]>) {
        let Ok(mut loan) = self.loan() else { return };
        let filled = template.is_some();
        if let Some(t) = template {
            let dst = loan.payload_mut();
            debug_assert_eq!(dst.len(), t.len());
            // SAFETY: the chunk holds the payload's size in bytes (the service's details)
            unsafe { std::ptr::copy_nonoverlapping(t.as_ptr(), dst.as_mut_ptr() as *mut u8, t.len()) };
        }
        *self.ports.spare.borrow_mut() = Some(Spare { loan, filled });
    }

    fn subscribers(&self) -> usize {
        self.ports.factory.dynamic_config().number_of_subscribers()
    }

    fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.ports.publisher.update_connections();
    }
}

/// A publisher of `T` with its service's wake-up word ([`sma_os::wake`]).
pub struct Out<T: WireType> {
    raw: RawOut,
    _t: PhantomData<T>,
}

/// The iceoryx2 side of an [`In`].
struct InPorts {
    factory: Factory,
    /// The sample last taken, released by the next wait or take (see [`In::take`]); before
    /// the subscriber, so that it is dropped first.
    held: RefCell<Option<Received>>,
    subscriber: iceoryx2::port::subscriber::Subscriber<Svc, Bytes, CustomHeaderMarker>,
}

/// A subscriber of one service's chunks, with its wake-up word ([`sma_os::wake`]).
pub struct RawIn {
    name: String,
    // dropped by hand, as RawOut's
    ports: ManuallyDrop<InPorts>,
    /// None for a polled port ([`In::open_polled`]).
    wake: Option<Wake>,
}

impl Drop for RawIn {
    fn drop(&mut self) {
        // SAFETY: dropped once, here, and never used after
        unsafe { ManuallyDrop::drop(&mut self.ports) }
    }
}

impl RawIn {
    fn open(node: &Node, name: &str, max_publishers: usize, payload: &TypeDetail, polled: bool) -> Result<RawIn, IpcError> {
        let factory = pubsub(node, name, max_publishers, payload)?;
        let subscriber = factory.subscriber_builder().buffer_size(queue_depth()).create().map_err(|e| explain_open(name, e))?;
        let wake = if polled { None } else { Some(wake(node, name)?) };
        let ports = InPorts { factory, held: RefCell::new(None), subscriber };
        Ok(RawIn { name: name.to_string(), ports: ManuallyDrop::new(ports), wake })
    }

    /// Release the sample last taken and take the next one, holding it; whether one came.
    fn receive(&self) -> Result<bool, IpcError> {
        self.release();
        match self.ports.subscriber.receive().map_err(|e| IpcError::Io {
            service: self.name.clone(),
            op: "receive",
            why: format!("{e:?}"),
        })? {
            Some(s) => {
                *self.ports.held.borrow_mut() = Some(s);
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// The payload of the sample held, where it lies.
    fn held(&self) -> Option<std::cell::Ref<'_, [u8]>> {
        std::cell::Ref::filter_map(self.ports.held.borrow(), |h| {
            h.as_ref().map(|s| {
                let p = s.payload();
                // SAFETY: CustomPayloadMarker is a byte
                unsafe { std::slice::from_raw_parts(p.as_ptr() as *const u8, p.len()) }
            })
        })
        .ok()
    }

    fn release(&self) {
        drop(self.ports.held.borrow_mut().take());
    }

    fn pending(&self) -> bool {
        self.ports.subscriber.has_samples().unwrap_or(false)
    }

    fn publishers(&self) -> usize {
        self.ports.factory.dynamic_config().number_of_publishers()
    }

    /// Release the sample last taken, read the service's word, and unless a sample is
    /// waiting already, sleep on it until a notification or `deadline_ns`. None for a
    /// polled port.
    ///
    /// The release comes first, not after the wake-up, so that it runs after the tick's
    /// work. Reading the word before looking for a sample loses no wake-up: a publish
    /// after the look moves the word on before it notifies.
    fn sleep(&self, deadline_ns: u64) -> Option<Woken> {
        let wake = self.wake.as_ref()?;
        self.release();
        let seen = wake.seq();
        if self.pending() {
            return Some(Woken::Notified);
        }
        Some(wake.wait(seen, deadline_ns))
    }
}

/// A subscriber of `T` with its service's wake-up word ([`sma_os::wake`]).
pub struct In<T: WireType> {
    raw: RawIn,
    _t: PhantomData<T>,
}

/// How iceoryx2 describes `T` on its service: what a typed port of `Payload<T>` would
/// register, so the check of a peer's layout is the same.
fn detail<T: WireType>() -> TypeDetail {
    TypeDetail::new::<Payload<T>>(TypeVariant::FixedSize)
}

impl<T: WireType> Out<T> {
    /// Open (or create) service `name` and a publisher on it. `max_publishers` is the most
    /// publishers the service will ever have (e.g. the number of controller instances).
    pub fn open(node: &Node, name: &str, max_publishers: usize) -> Result<Self, IpcError> {
        Ok(Out { raw: RawOut::open(node, name, max_publishers, &detail::<T>())?, _t: PhantomData })
    }

    /// Service name.
    pub fn name(&self) -> &str {
        &self.raw.name
    }

    /// Copy `value` into a loaned sample, send it, notify. Returns the subscribers reached.
    pub fn send(&self, value: &T) -> Result<usize, IpcError> {
        self.publish(value, true)
    }

    /// The spare chunk as a `T`, and whether it holds a template.
    #[inline]
    fn chunk(&self) -> Result<(*mut T, bool), IpcError> {
        let (p, filled) = self.raw.chunk()?;
        debug_assert_eq!(p as usize % std::mem::align_of::<T>(), 0, "iceoryx2 aligns the payload as its details say");
        Ok((p as *mut T, filled))
    }

    /// [`Out::send`], notifying only when `notify`: without the notification the sample is
    /// delivered and its subscribers take it at their next wake-up. For a sample that
    /// another one follows at once (a controller working through a backlog): no wake-up
    /// per sample, no syscall.
    ///
    /// The chunk written is the one loaned after the previous send: a loan (iceoryx2's
    /// chunk allocation and its bookkeeping) would otherwise sit between the command's time
    /// stamp and the next stage's wake-up. Loaned after the notification, it runs once the
    /// woken stage has taken the CPU and given it back (docs/performance.md). The first
    /// publish loans twice.
    pub fn publish(&self, value: &T, notify: bool) -> Result<usize, IpcError> {
        let (p, _) = self.chunk()?;
        // SAFETY: the chunk is T's size and alignment (the service's details), and T is
        // plain data (WireType)
        unsafe { p.write(*value) };
        let n = self.raw.send_chunk(notify)?;
        self.raw.reloan(None);
        Ok(n)
    }

    /// Write the next sample where it lies in shared memory and send it: `write` gets the
    /// payload of a chunk loaned after the previous send and set to `template` then, and
    /// must write every field that differs from it. It returns whether to notify (as
    /// `notify` of [`Out::publish`]), or None to send nothing (a sample that could not be
    /// made: the chunk goes back to the publisher). Returns the subscribers reached.
    ///
    /// Nothing is copied between `write` and the send. [`Out::publish`] copies the whole
    /// value into a chunk that a tick's work has pushed out of the cache; here that copy
    /// (the template's) happens after the notification, when the next chunk is set up
    /// (docs/performance.md).
    pub fn publish_in_place(&self, template: &T, write: impl FnOnce(&mut T) -> Option<bool>) -> Result<usize, IpcError> {
        let (p, filled) = self.chunk()?;
        if !filled {
            // SAFETY: as in publish
            unsafe { p.write(*template) };
        }
        // SAFETY: initialised above or by reloan; nothing else refers to the chunk until
        // it is sent or discarded below
        let n = match write(unsafe { &mut *p }) {
            Some(notify) => self.raw.send_chunk(notify)?,
            None => {
                self.raw.discard_chunk();
                0
            }
        };
        self.raw.reloan(Some(template.as_bytes()));
        Ok(n)
    }

    /// Subscribers currently on the service.
    pub fn subscribers(&self) -> usize {
        self.raw.subscribers()
    }

    /// Make new subscribers known to the publisher (call after peers appear).
    pub fn update_connections(&self) {
        self.raw.update_connections()
    }
}

impl<T: WireType> In<T> {
    /// Open (or create) service `name` and a subscriber on it.
    pub fn open(node: &Node, name: &str, max_publishers: usize) -> Result<Self, IpcError> {
        Ok(In { raw: RawIn::open(node, name, max_publishers, &detail::<T>(), false)?, _t: PhantomData })
    }

    /// A subscriber that never waits, for a port that is only polled (`take`) from a loop
    /// woken by something else. [`In::wait`] on it returns false at once. (Since nobody
    /// sleeps on the service's word for it, a notification costs its publisher no syscall
    /// on its account.)
    pub fn open_polled(node: &Node, name: &str, max_publishers: usize) -> Result<Self, IpcError> {
        Ok(In { raw: RawIn::open(node, name, max_publishers, &detail::<T>(), true)?, _t: PhantomData })
    }

    /// Service name.
    pub fn name(&self) -> &str {
        &self.raw.name
    }

    /// Publishers currently on the service.
    pub fn publishers(&self) -> usize {
        self.raw.publishers()
    }

    /// Take the next sample, copying it into `out`. Non-blocking.
    ///
    /// The sample's chunk goes back to its publisher at the next wait or take, not here:
    /// after a wake-up, the release (a push on the publisher's return queue) then runs after
    /// the tick's work instead of before its time stamp.
    pub fn take(&self, out: &mut T) -> Result<bool, IpcError> {
        match self.take_ref()? {
            Some(s) => {
                *out = *s;
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// Take the next sample and lend it where it lies in shared memory, without a copy
    /// (non-blocking). The sample goes back to its publisher at the next wait or take, as
    /// with [`In::take`]; the reference must be dropped before either (a `while let` loop
    /// does), or that call panics.
    pub fn take_ref(&self) -> Result<Option<std::cell::Ref<'_, T>>, IpcError> {
        if !self.raw.receive()? {
            return Ok(None);
        }
        Ok(self.raw.held().map(|b| {
            std::cell::Ref::map(b, |b| {
                debug_assert_eq!(b.len(), std::mem::size_of::<T>());
                // SAFETY: the chunk is T's size and alignment (the service's details), and
                // every bit pattern is a valid T (WireType)
                unsafe { &*(b.as_ptr() as *const T) }
            })
        }))
    }

    /// Whether a sample is waiting to be taken (non-blocking; false on an error).
    pub fn pending(&self) -> bool {
        self.raw.pending()
    }

    /// Block until a sample is waiting, a notification arrives or `timeout` passes (at once
    /// when a sample is waiting already). Returns false on timeout (or a signal).
    pub fn wait(&self, timeout: Duration) -> bool {
        self.raw.sleep(now_ns().saturating_add(timeout.as_nanos() as u64)) == Some(Woken::Notified)
    }

    /// Block until a notification arrives or the clock (CLOCK_MONOTONIC, [`now_ns`]) reaches
    /// `deadline_ns`, as [`In::wait`]. Returns false on the deadline (or a signal).
    ///
    /// The wait's own deadline is the futex's timer, which the kernel arms at the wait and
    /// cancels at the wake-up. `timer`, armed for the same time and left armed by a
    /// wake-up, keeps that from costing anything: cancelling the CPU's earliest timer
    /// reprograms its clock event (a VM exit on a virtual machine, docs/performance.md), and
    /// the futex's timer, queued after `timer`'s, is never the earliest. The timerfd is never read: the
    /// deadline itself does not depend on it. Re-arming happens on the next call, after
    /// the tick's work.
    pub fn wait_until(&self, timer: &mut WaitTimer, deadline_ns: u64) -> bool {
        // a timer the kernel refuses costs the reprogramming, not the deadline
        let _ = timer.arm(deadline_ns);
        match self.raw.sleep(deadline_ns) {
            Some(Woken::Notified) => true,
            Some(Woken::Deadline) => {
                timer.expired();
                false
            }
            _ => false,
        }
    }

    /// Release the sample last taken, without blocking (a loop that only polls this port
    /// calls it once per tick).
    pub fn release_taken(&self) {
        self.raw.release();
    }
}

pub(crate) static SENDS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Samples sent by this process so far (every [`Out::send`]).
pub fn sends() -> u64 {
    SENDS.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn queues_hold_a_tenth_of_a_second_within_their_bounds() {
        let d: Vec<usize> =
            [100.0, 1000.0, 2560.0, 5000.0, 10_000.0, 20_000.0, 1e6, f64::NAN, -1.0].iter().map(|r| queue_depth_for(*r, 0.1)).collect();
        assert_eq!(d, [256, 256, 256, 512, 1024, 2048, 16384, 256, 256]);
        // a longer queue_s: 0.3 s at 10 kHz is 3000 samples, so 4096
        assert_eq!(queue_depth_for(10_000.0, 0.3), 4096);
        assert_eq!(queue_depth_for(1000.0, 2.0), 2048);
        assert_eq!(queue_depth_for(10_000.0, f64::NAN), 256);
    }
}
