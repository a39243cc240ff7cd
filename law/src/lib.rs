//! The per-channel adaptive control law of Webb, Wilson, Lagoudas and Rediniotis
//! (AIAA J. 38(2), 2000), as corrected in docs/design.md section 4.
//!
//! Everything here is pure: no I/O, no clock, no locks, and no allocation after a controller
//! is built, so the same code runs in-process ([`controller::ChannelController`] driven by
//! `smactl sim`), in the multi-process pipeline (ctrl-proc) and in replay, with identical
//! results for identical inputs.
// `!(x > lo)` and its kin are how this crate rejects NaN together with an out-of-range
// value; the `partial_cmp` form clippy proposes would hide that NaN is the point.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
#![warn(missing_docs)]

pub mod batch;
pub mod comp;
pub mod controller;
pub mod kp;
pub mod model_file;
pub mod reference;
pub mod score;

pub use batch::ControllerBank;
pub use comp::{Compensation, SupplyModel};
pub use controller::{ChannelController, KpSettings, LawParams, TickInput, TickOutput};
pub use kp::{KpModel, OperatorRange};
pub use reference::{Reference, ReferenceError};
