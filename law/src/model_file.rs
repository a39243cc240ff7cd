//! The KP model file format (MODEL.json): `s_min`, `s_max`, `k`, `operator_range`
//! (`"unit"` or `"signed"`), `bias`, and `weights` in the paper's Eq. 6 order
//! (theta_11, theta_12 .. theta_1K, theta_22 .. theta_KK). Parsing the JSON text is the
//! caller's job (this crate does no I/O); this type carries the schema and its checks.

use crate::kp::{KpBuildError, KpModel, OperatorRange};
use serde::{Deserialize, Serialize};

/// A saved KP model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// Lower end of the input interval.
    pub s_min: f64,
    /// Upper end of the input interval.
    pub s_max: f64,
    /// Grid size K.
    pub k: usize,
    /// Operator range.
    pub operator_range: OperatorRange,
    /// Fixed output offset.
    #[serde(default)]
    pub bias: f64,
    /// Weights in Eq. 6 order, `k(k+1)/2` of them.
    pub weights: Vec<f64>,
}

impl ModelFile {
    /// Build the model (memory far below s_min).
    pub fn to_model(&self) -> Result<KpModel, KpBuildError> {
        KpModel::with_weights(self.s_min, self.s_max, self.k, self.operator_range, self.bias, self.weights.clone())
    }

    /// Capture a model's parameters (not its memory).
    pub fn from_model(m: &KpModel) -> Self {
        ModelFile { s_min: m.s_min(), s_max: m.s_max(), k: m.k(), operator_range: m.range(), bias: m.bias(), weights: m.weights().to_vec() }
    }
}
