//! The simulated SMA rig (docs/plant.md): physically based and structurally different from
//! the controller's own model. No KP operators, no constant alpha or beta, no instantaneous
//! current: latent heat, stress-dependent transformation temperatures, reversal-memory
//! Liang-Rogers kinetics with minor loops, a x4 lever against a bias spring, a first-order
//! slew-limited supply that cannot sink, and a noisy, drifting, quantising sensor chain.
#![warn(missing_docs)]

pub mod convection;
pub mod rig;
pub mod sensor;
pub mod supply;
pub mod wire;

pub use rig::{
    AdvancePlan, Medium, Rig, RigChannel, RigError, RigEvent, RigModel, RigParams, Sample, Spread, Temperatures, Truth, Variant,
};
