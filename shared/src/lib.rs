//! The IPC contract and the configuration shared by every process: the rig configuration and
//! its validation, built-in scenarios, (with the pipeline) the wire types, service names and
//! real-time setup.
#![warn(missing_docs)]

pub mod alloc;
pub mod checkpoint;
pub mod config;
pub mod ipc;
pub mod proc;
pub mod rt;
pub mod scenario;
pub mod tick;
pub mod wake;
pub mod wire;

pub use config::{Config, ConfigError};
