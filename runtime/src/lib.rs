//! sma-runtime: what every pipeline process does around its tick. The common arguments and
//! config loading, health publishing, systemd notification, the allocation watch over the
//! tick loop, loop statistics and the JSON summary.
#![warn(missing_docs)]

pub mod proc;
pub mod stage;
pub mod startup;
pub mod stats;

pub use proc::{AllocWatch, CommonArgs, HealthPub, LoopStats, WARMUP_TICKS};
pub use stage::{Process, Stage, StageError, Tick, Timing, Turn};
