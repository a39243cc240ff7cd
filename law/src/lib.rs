//! The per-channel adaptive control law of Webb, Wilson, Lagoudas and Rediniotis
//! (AIAA J. 38(2), 2000), as corrected in docs/design.md section 4.
//!
//! Everything here is pure: no I/O, no clock, no locks, and no allocation after a controller
//! is built, so the same code runs in-process ([`controller::ChannelController`] driven by
//! `smactl sim`), in the multi-process pipeline (ctrl-proc) and in replay, with identical
//! results for identical inputs.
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
