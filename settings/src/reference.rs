//! `[reference]`: what the channels track, in the units the file gives.

use serde::{Deserialize, Serialize};
use sma_law::reference::INCH;
use std::path::PathBuf;

/// Units of displacements in the `[reference]` table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    /// Metres.
    M,
    /// Millimetres.
    Mm,
    /// Inches (the paper's unit).
    #[default]
    In,
}

impl Units {
    /// Metres per unit.
    pub fn scale(self) -> f64 {
        match self {
            Units::M => 1.0,
            Units::Mm => 1e-3,
            Units::In => INCH,
        }
    }
}

/// `[reference]`: what the channels track. Displacements are at the pot, in `units`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum ReferenceConfig {
    /// A constant.
    Constant {
        /// Value.
        value: f64,
        /// Units.
        #[serde(default)]
        units: Units,
    },
    /// Step sequence: `values[k]` from `times_s[k]`.
    Steps {
        /// Switching times (s).
        times_s: Vec<f64>,
        /// Levels.
        values: Vec<f64>,
        /// Units.
        #[serde(default)]
        units: Units,
    },
    /// Sine.
    Sine {
        /// Mean.
        offset: f64,
        /// Amplitude.
        amplitude: f64,
        /// Frequency (Hz).
        freq_hz: f64,
        /// Phase (deg).
        #[serde(default)]
        phase_deg: f64,
        /// Units.
        #[serde(default)]
        units: Units,
    },
    /// The paper's Eq. 27 (always in inches by definition).
    Eq27 {
        /// Frequency f (Hz).
        freq_hz: f64,
    },
    /// Linear chirp.
    Chirp {
        /// Mean.
        offset: f64,
        /// Amplitude.
        amplitude: f64,
        /// Start frequency (Hz).
        f0_hz: f64,
        /// End frequency (Hz).
        f1_hz: f64,
        /// Sweep length (s).
        duration_s: f64,
        /// Units.
        #[serde(default)]
        units: Units,
    },
    /// A CSV file of `time_s,value` rows (path relative to the config file).
    Csv {
        /// File.
        path: PathBuf,
        /// Units of the value column.
        #[serde(default)]
        units: Units,
    },
    /// Travelling wave across channels.
    Wave {
        /// Mean.
        offset: f64,
        /// Amplitude.
        amplitude: f64,
        /// Frequency (Hz).
        freq_hz: f64,
        /// Phase step from one channel to the next (deg).
        phase_step_deg: f64,
        /// Units.
        #[serde(default)]
        units: Units,
    },
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        ReferenceConfig::Eq27 { freq_hz: 2.0 }
    }
}
