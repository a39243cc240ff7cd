//! sma-safety: what stands between a command and a wire. Command validation, the guards'
//! limits, and (in [`core`]) the watchdogs, latch and reset as one pure state machine that
//! supply-proc and the benchmark's supply stage drive alike. Nothing here does I/O or reads
//! a clock: time comes in as arguments, so every path is unit-tested.
#![warn(missing_docs)]

pub mod config;
pub mod core;
pub mod thermal;
pub mod validate;

pub use crate::core::{ResetAnswer, SafetyCore, Timing, Trip, TripCounts};
pub use config::SafetyConfig;
pub use thermal::{ThermalConfig, ThermalGuard, ThermalParams};
pub use validate::Rejections;
