//! `[controller]`, `[controller.kp]`, `[controller.comp]` and `[[channel]]`: the law's
//! parameters for every channel, the KP model's grid, the default controller's parts, and
//! per-channel overrides.

use serde::{Deserialize, Serialize};
use sma_law::kp::OperatorRange;
use sma_law::{KpSettings, LawParams};
use std::path::PathBuf;

/// `[controller]` (defaults for every channel) and `[[channel]]` overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Observer alpha (1/s).
    pub alpha: f64,
    /// Observer beta.
    pub beta: f64,
    /// Reference model rate.
    pub alpha_m: f64,
    /// Adaptation gain.
    pub gamma: f64,
    /// Current ceiling (A); at most the supply's rating.
    pub i_max: f64,
    /// Projection bound of the weights (m).
    pub theta_max: f64,
    /// `default` (the paper's law plus the product's compensation, see `sma_law::comp`) or
    /// `paper` (the paper's law alone, a faithful reproduction).
    pub mode: ControllerMode,
    /// Settings of the compensation parts, over the mode's defaults.
    pub comp: CompConfig,
    /// KP model.
    pub kp: KpConfig,
}

/// `controller.mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ControllerMode {
    /// The paper's law plus the product's compensation.
    #[default]
    Default,
    /// The paper's law alone.
    Paper,
}

/// `[controller.comp]` (and `channel[i].comp`): each part of the compensation, each optional
/// over the mode's defaults (`paper` mode: all off; `default` mode:
/// `sma_law::Compensation::product`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct CompConfig {
    /// Reference preview (s); 0 is off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preview_s: Option<f64>,
    /// Reference-derivative feed-forward.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedforward: Option<bool>,
    /// Horizon of the feed-forward's difference quotient (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ff_horizon_s: Option<f64>,
    /// Proportional displacement feedback around the inverse; 0 is off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y_kp: Option<f64>,
    /// Integral displacement feedback around the inverse (1/s); 0 is off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y_ki: Option<f64>,
    /// Bound of the integral term (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y_int_max_m: Option<f64>,
    /// Learning rate of the harmonic correction for periodic references (1/s); 0 is off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub harmonic_rate: Option<f64>,
    /// Bound of each learned harmonic (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub harmonic_max_m: Option<f64>,
    /// Time ahead the learned harmonics are evaluated at (s); unset is the preview's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub harmonic_lead_s: Option<f64>,
    /// The KP model's adaptation gain in this mode (1/s), in place of `controller.gamma`
    /// (which the paper's law keeps); at most one over the control period.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub adapt_gamma: Option<f64>,
    /// The KP model's adaptation gain in this mode where the harmonic learner learns (1/s),
    /// in place of `controller.gamma`; at most one over the control period.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub harmonic_gamma: Option<f64>,
    /// The periodic table's learning rate (fraction of the error per period, 0..1); 0 is off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub periodic_rate: Option<f64>,
    /// Supply inversion on or off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub supply_inversion: Option<bool>,
    /// Supply model: first-order time constant (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub supply_tau_s: Option<f64>,
    /// Supply model: slew limit (A/s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub supply_slew_a_per_s: Option<f64>,
    /// Time constant the inversion asks of the supply (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub supply_tau_c_s: Option<f64>,
    /// Re-anchor the supply model on the measured current each tick.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub use_measured_current: Option<bool>,
}

impl CompConfig {
    /// Every part of `c` set (what `smactl tune --write` puts into a config); `apply` of it
    /// over any mode's defaults gives `c` back.
    pub fn all_of(c: &sma_law::Compensation) -> CompConfig {
        CompConfig {
            preview_s: Some(c.preview_s),
            feedforward: Some(c.feedforward),
            ff_horizon_s: Some(c.ff_horizon_s),
            y_kp: Some(c.y_kp),
            y_ki: Some(c.y_ki),
            y_int_max_m: Some(c.y_int_max),
            harmonic_rate: Some(c.harmonic_rate),
            harmonic_max_m: Some(c.harmonic_max_m),
            harmonic_lead_s: c.harmonic_lead_s,
            adapt_gamma: c.adapt_gamma,
            harmonic_gamma: c.harmonic_gamma,
            periodic_rate: Some(c.periodic_rate),
            supply_inversion: Some(c.supply.is_some()),
            supply_tau_s: c.supply.map(|m| m.tau_s),
            supply_slew_a_per_s: c.supply.map(|m| m.slew_a_per_s),
            supply_tau_c_s: c.supply.map(|m| m.tau_c_s),
            use_measured_current: c.supply.map(|m| m.use_measured_current),
        }
    }

    /// Apply the set fields over `c`.
    pub fn apply(&self, c: &mut sma_law::Compensation) {
        c.preview_s = self.preview_s.unwrap_or(c.preview_s);
        c.feedforward = self.feedforward.unwrap_or(c.feedforward);
        c.ff_horizon_s = self.ff_horizon_s.unwrap_or(c.ff_horizon_s);
        c.y_kp = self.y_kp.unwrap_or(c.y_kp);
        c.y_ki = self.y_ki.unwrap_or(c.y_ki);
        c.y_int_max = self.y_int_max_m.unwrap_or(c.y_int_max);
        c.harmonic_rate = self.harmonic_rate.unwrap_or(c.harmonic_rate);
        c.harmonic_max_m = self.harmonic_max_m.unwrap_or(c.harmonic_max_m);
        c.harmonic_lead_s = self.harmonic_lead_s.or(c.harmonic_lead_s);
        c.adapt_gamma = self.adapt_gamma.or(c.adapt_gamma);
        c.harmonic_gamma = self.harmonic_gamma.or(c.harmonic_gamma);
        c.periodic_rate = self.periodic_rate.unwrap_or(c.periodic_rate);
        let on = self.supply_inversion.unwrap_or(c.supply.is_some());
        if on {
            let mut m = c.supply.unwrap_or_default();
            m.tau_s = self.supply_tau_s.unwrap_or(m.tau_s);
            m.slew_a_per_s = self.supply_slew_a_per_s.unwrap_or(m.slew_a_per_s);
            m.tau_c_s = self.supply_tau_c_s.unwrap_or(m.tau_c_s);
            m.use_measured_current = self.use_measured_current.unwrap_or(m.use_measured_current);
            c.supply = Some(m);
        } else {
            c.supply = None;
        }
    }

    /// Whether the field the law names `name` (`comp.x`) is set here.
    pub(crate) fn sets(&self, name: &str) -> bool {
        match name {
            "comp.preview_s" => self.preview_s.is_some(),
            "comp.ff_horizon_s" => self.ff_horizon_s.is_some(),
            "comp.y_kp" => self.y_kp.is_some(),
            "comp.harmonic_rate" => self.harmonic_rate.is_some(),
            "comp.harmonic_max_m" => self.harmonic_max_m.is_some(),
            "comp.harmonic_lead_s" => self.harmonic_lead_s.is_some(),
            "comp.adapt_gamma" => self.adapt_gamma.is_some(),
            "comp.harmonic_gamma" => self.harmonic_gamma.is_some(),
            "comp.periodic_rate" => self.periodic_rate.is_some(),
            "comp.y_ki" => self.y_ki.is_some(),
            "comp.y_int_max" => self.y_int_max_m.is_some(),
            "comp.supply.tau_s" => self.supply_tau_s.is_some(),
            "comp.supply.slew_a_per_s" => self.supply_slew_a_per_s.is_some(),
            "comp.supply.tau_c_s" => self.supply_tau_c_s.is_some(),
            _ => false,
        }
    }
}

/// The config key of a law parameter name (`comp.supply.tau_s` is `comp.supply_tau_s`).
pub(crate) fn comp_key(name: &str) -> String {
    match name {
        "comp.y_int_max" => "comp.y_int_max_m".into(),
        n if n.starts_with("comp.supply.") => format!("comp.supply_{}", &n["comp.supply.".len()..]),
        n => n.into(),
    }
}

impl Default for ControllerConfig {
    /// The law's own defaults (one place for the numbers: `sma_law::LawParams::default`).
    fn default() -> Self {
        let d = LawParams::default();
        ControllerConfig {
            alpha: d.alpha,
            beta: d.beta,
            alpha_m: d.alpha_m,
            gamma: d.gamma,
            i_max: d.i_max,
            theta_max: d.theta_max,
            mode: ControllerMode::Default,
            comp: CompConfig::default(),
            kp: KpConfig::default(),
        }
    }
}

/// `[controller.kp]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KpConfig {
    /// Lower end of the input range.
    pub s_min: f64,
    /// Normalised temperature of full austenite (model units): the calibration's
    /// normalisation (`alpha/beta = u_max/s_max`) and, without headroom, the top of the KP grid.
    pub s_max: f64,
    /// Model units the KP grid, and so the target temperature, reach above `s_max`. Without
    /// it the law can never heat a wire harder than `alpha*s_max/beta` at steady state, so
    /// alpha set too low or beta too high leaves the wire short of its stroke. Unset: 20 in
    /// `default` mode (the grid is `[s_min, s_max + 20]`), 0 in `paper` mode (the paper's grid).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub headroom: Option<f64>,
    /// Grid size K.
    pub k: usize,
    /// `unit` or `signed`.
    pub operator_range: OperatorRange,
    /// Initial uniform weight (m).
    pub w0: f64,
    /// Warm start from a saved model (MODEL.json), relative to the config file.
    pub model: Option<PathBuf>,
}

impl Default for KpConfig {
    fn default() -> Self {
        let d = KpSettings::default();
        KpConfig { s_min: d.s_min, s_max: d.s_max, headroom: None, k: d.k, operator_range: d.range, w0: d.w0, model: None }
    }
}

/// `controller.kp.headroom` of `default` mode when the config leaves it unset.
pub const DEFAULT_KP_HEADROOM: f64 = 20.0;

impl KpConfig {
    /// The headroom in effect for `mode` (see [`KpConfig::headroom`]).
    pub fn headroom_for(&self, mode: ControllerMode) -> f64 {
        self.headroom.unwrap_or(match mode {
            ControllerMode::Default => DEFAULT_KP_HEADROOM,
            ControllerMode::Paper => 0.0,
        })
    }
}

/// `[[channel]]`: per-channel overrides of the controller parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ChannelOverride {
    /// Channel index.
    pub index: usize,
    /// alpha.
    pub alpha: Option<f64>,
    /// beta.
    pub beta: Option<f64>,
    /// alpha_m.
    pub alpha_m: Option<f64>,
    /// gamma.
    pub gamma: Option<f64>,
    /// i_max.
    pub i_max: Option<f64>,
    /// Compensation settings over `[controller.comp]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub comp: Option<CompConfig>,
}
