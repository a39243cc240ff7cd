//! sma-settings: the whole configuration of a rig, assembled from the sections each crate
//! owns (`[rig]` from sma-plant, `[hw]` from sma-hw, `[rt.*]` from sma-os, `[ipc]` from
//! sma-ipc, `[safety]` from sma-safety, `[logger]` from sma-recorder) plus the run,
//! controller, reference and pipeline sections, and validated as a whole: every error names
//! the file and the key. The built-in scenarios (the paper's experiments and fish-wave) are
//! configurations too.
#![warn(missing_docs)]

pub mod config;
pub mod controller;
pub mod reference;
pub mod scenario;

pub use config::{ClockMode, Config, ConfigError};
