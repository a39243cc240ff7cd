//! sma-wire: the contract between the processes, and nothing else. The `#[repr(C)]` sample
//! types, the typed fault set they carry, and the service names. No transport, no rig, no
//! law: a reader of recordings or a new process depends on this crate alone.
#![warn(missing_docs)]

pub mod fault;
pub mod names;
pub mod wire;

pub use fault::{Fault, FaultSet};
pub use wire::*;
