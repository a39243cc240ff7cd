//! The ports a stage uses, behind one trait so the same stage code runs over iceoryx2
//! shared memory ([`Iox`], what the pipeline uses) or Unix datagram sockets ([`Uds`], what
//! `smactl bench` compares it with). A stage is generic over [`Transport`]; nothing else in
//! it knows which one carries its samples.

use crate::IpcError;
use sma_os::WaitTimer;
use sma_wire::WireType;
use std::ops::Deref;

/// Which transport a process runs over (`--transport`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TransportKind {
    /// iceoryx2 shared memory with futex wake-ups.
    #[default]
    Iox,
    /// Unix datagram sockets, one per subscriber.
    Uds,
}

impl TransportKind {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            TransportKind::Iox => "iceoryx2",
            TransportKind::Uds => "uds",
        }
    }

    /// From the command line's name.
    pub fn parse(s: &str) -> Result<TransportKind, String> {
        match s {
            "iceoryx2" | "iox" => Ok(TransportKind::Iox),
            "uds" => Ok(TransportKind::Uds),
            _ => Err(format!("`{s}`: expected iceoryx2 or uds")),
        }
    }
}

/// The sending side of a service.
pub trait Publisher<T: WireType> {
    /// Service name.
    fn name(&self) -> &str;

    /// Send `value`; notify the subscribers only when `notify` (a sample that another one
    /// follows at once need not wake anyone). Returns the subscribers reached.
    fn publish(&self, value: &T, notify: bool) -> Result<usize, IpcError>;

    /// Send `value` and notify.
    fn send(&self, value: &T) -> Result<usize, IpcError> {
        self.publish(value, true)
    }

    /// Write the next sample where the transport sends it from: `write` gets it set to
    /// `template`, writes what differs, and returns whether to notify, or None to send
    /// nothing. Returns the subscribers reached.
    fn publish_in_place(&self, template: &T, write: impl FnOnce(&mut T) -> Option<bool>) -> Result<usize, IpcError>;

    /// Subscribers on the service now (start-up peer waits; may allocate).
    fn subscribers(&self) -> usize;

    /// Connect to subscribers that appeared since the last call (start-up and warm-up only).
    fn update_connections(&self);
}

/// The receiving side of a service.
pub trait Subscriber<T: WireType> {
    /// A sample lent where it lies.
    type Ref<'a>: Deref<Target = T>
    where
        Self: 'a;

    /// Service name.
    fn name(&self) -> &str;

    /// Take the next sample into `out` (non-blocking); false when none is waiting.
    fn take(&self, out: &mut T) -> Result<bool, IpcError>;

    /// Take the next sample and lend it (non-blocking); drop the reference before the next
    /// take or wait.
    fn take_ref(&self) -> Result<Option<Self::Ref<'_>>, IpcError>;

    /// Whether a sample is waiting (non-blocking).
    fn pending(&self) -> bool;

    /// Block until a sample is waiting or CLOCK_MONOTONIC reaches `deadline_ns` (at once
    /// when one is waiting). False on the deadline or a signal. `timer` holds the deadline
    /// armed across calls (see [`sma_os::WaitTimer`]).
    fn wait_until(&self, timer: &mut WaitTimer, deadline_ns: u64) -> bool;

    /// Release the sample last taken without taking another.
    fn release_taken(&self);

    /// Publishers on the service now (start-up peer waits; may allocate).
    fn publishers(&self) -> usize;
}

/// Where a process's ports come from.
pub trait Transport: Sized {
    /// A publisher of `T`.
    type Pub<T: WireType>: Publisher<T>;
    /// A subscriber of `T`.
    type Sub<T: WireType>: Subscriber<T>;

    /// Which transport this is.
    fn kind(&self) -> TransportKind;

    /// Open (or create) service `service` and a publisher on it; `max_publishers` is the
    /// most publishers it will ever have.
    fn publisher<T: WireType>(&self, service: &str, max_publishers: usize) -> Result<Self::Pub<T>, IpcError>;

    /// Open (or create) service `service` and a subscriber that can wait on it.
    fn subscriber<T: WireType>(&self, service: &str, max_publishers: usize) -> Result<Self::Sub<T>, IpcError>;

    /// A subscriber that is only polled from a loop woken by something else (its publisher
    /// need not wake it).
    fn polled_subscriber<T: WireType>(&self, service: &str, max_publishers: usize) -> Result<Self::Sub<T>, IpcError>;
}

/// iceoryx2: one node per process.
pub struct Iox {
    node: crate::Node,
}

impl Iox {
    /// A node named `name` under `cfg`'s prefix and root.
    pub fn open(cfg: &crate::IpcConfig, name: &str) -> Result<Iox, IpcError> {
        Ok(Iox { node: crate::node(cfg, name)? })
    }

    /// The node (for what only iceoryx2 has).
    pub fn node(&self) -> &crate::Node {
        &self.node
    }
}

impl Transport for Iox {
    type Pub<T: WireType> = crate::Out<T>;
    type Sub<T: WireType> = crate::In<T>;

    fn kind(&self) -> TransportKind {
        TransportKind::Iox
    }

    fn publisher<T: WireType>(&self, service: &str, max_publishers: usize) -> Result<crate::Out<T>, IpcError> {
        crate::Out::open(&self.node, service, max_publishers)
    }

    fn subscriber<T: WireType>(&self, service: &str, max_publishers: usize) -> Result<crate::In<T>, IpcError> {
        crate::In::open(&self.node, service, max_publishers)
    }

    fn polled_subscriber<T: WireType>(&self, service: &str, max_publishers: usize) -> Result<crate::In<T>, IpcError> {
        crate::In::open_polled(&self.node, service, max_publishers)
    }
}

impl<T: WireType> Publisher<T> for crate::Out<T> {
    fn name(&self) -> &str {
        crate::Out::name(self)
    }
    fn publish(&self, value: &T, notify: bool) -> Result<usize, IpcError> {
        crate::Out::publish(self, value, notify)
    }
    fn publish_in_place(&self, template: &T, write: impl FnOnce(&mut T) -> Option<bool>) -> Result<usize, IpcError> {
        crate::Out::publish_in_place(self, template, write)
    }
    fn subscribers(&self) -> usize {
        crate::Out::subscribers(self)
    }
    fn update_connections(&self) {
        crate::Out::update_connections(self)
    }
}

impl<T: WireType> Subscriber<T> for crate::In<T> {
    type Ref<'a> = std::cell::Ref<'a, T>;

    fn name(&self) -> &str {
        crate::In::name(self)
    }
    fn take(&self, out: &mut T) -> Result<bool, IpcError> {
        crate::In::take(self, out)
    }
    fn take_ref(&self) -> Result<Option<std::cell::Ref<'_, T>>, IpcError> {
        crate::In::take_ref(self)
    }
    fn pending(&self) -> bool {
        crate::In::pending(self)
    }
    fn wait_until(&self, timer: &mut WaitTimer, deadline_ns: u64) -> bool {
        crate::In::wait_until(self, timer, deadline_ns)
    }
    fn release_taken(&self) {
        crate::In::release_taken(self)
    }
    fn publishers(&self) -> usize {
        crate::In::publishers(self)
    }
}
