//! The IPC contract and the configuration shared by every process: the rig configuration and
//! its validation, built-in scenarios, (with the pipeline) the wire types, service names and
//! real-time setup.
#![warn(missing_docs)]

pub mod config;
pub mod scenario;

pub use config::{Config, ConfigError};
