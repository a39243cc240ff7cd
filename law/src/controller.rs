//! One channel's adaptive controller (design.md section 4, the paper's law with its typos
//! corrected). Pure: no I/O, no clock, no allocation after [`ChannelController::new`].
//!
//! Per tick, given the displacement `y` measured at the tick and the reference `r`:
//! 1. adaptation: `eps = (y - y_hat)/m^2`, `m^2 = 1 + F^T F`, where `y_hat = H(T_hat)` and `F`
//!    are the model output and regressor for the current estimate (computed at the end of the
//!    previous tick, so `y` and `y_hat` refer to the same instant), then
//!    `theta += dt*gamma*eps*F` projected onto `[0, theta_max]` component-wise;
//! 2. inverse: `T_r = H^-1(r)` along the current memory, clamped to `[s_min, s_max]`;
//! 3. thermal law: `u = (alpha_m*(T_r - T_hat) + alpha*T_hat)/beta` clamped to `[0, i_max^2]`,
//!    `i = sqrt(u)`;
//! 4. observer: `dT_hat/dt = -alpha*T_hat + beta*u` integrated exactly over `dt` with the
//!    applied (clamped) `u`;
//! 5. model output `y_hat = H(T_hat)` and regressor `F` for the next tick's adaptation.
//!
//! This is the listed order of design.md (inverse, law, observer, model output, adaptation)
//! with the adaptation of step 6 carried to the start of the next tick, where the measurement
//! that belongs to the new `T_hat` is available.

use crate::kp::{KpBuildError, KpModel, OperatorRange};
use serde::{Deserialize, Serialize};

/// KP model settings of a controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KpSettings {
    /// Lower end of the model input (temperature above ambient, normalised).
    pub s_min: f64,
    /// Upper end of the model input; full austenite sits here.
    pub s_max: f64,
    /// Grid size K (N = K(K+1)/2 operators).
    pub k: usize,
    /// Operator range.
    pub range: OperatorRange,
    /// Initial uniform weight (m of displacement per operator).
    pub w0: f64,
}

impl Default for KpSettings {
    fn default() -> Self {
        // The paper: [-10, 60], K = 13, uniform weights 1/N (in inches: 0.0254 m / 91).
        KpSettings { s_min: -10.0, s_max: 60.0, k: 13, range: OperatorRange::Unit, w0: 0.0254 / 91.0 }
    }
}

/// Parameters of one channel's law.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LawParams {
    /// Observer cooling rate alpha (1/s).
    pub alpha: f64,
    /// Observer heating gain beta (model units per A^2 per s).
    pub beta: f64,
    /// Reference-model rate alpha_m = beta_m (1/s).
    pub alpha_m: f64,
    /// Adaptation gain gamma.
    pub gamma: f64,
    /// Current ceiling (A).
    pub i_max: f64,
    /// Projection bound of every weight (m).
    pub theta_max: f64,
    /// Control period (s).
    pub dt: f64,
    /// KP model.
    pub kp: KpSettings,
}

impl Default for LawParams {
    fn default() -> Self {
        LawParams {
            alpha: 30.76,
            beta: 3.46,
            alpha_m: 80.0,
            gamma: 20.0,
            i_max: 30.0,
            theta_max: 0.04,
            dt: 0.01,
            kp: KpSettings::default(),
        }
    }
}

/// Why a [`LawParams`] cannot build a controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LawBuildError {
    /// A parameter is not finite or out of its range; names the parameter.
    Param(&'static str),
    /// The KP settings are invalid.
    Kp(KpBuildError),
}

impl core::fmt::Display for LawBuildError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LawBuildError::Param(p) => write!(f, "parameter `{p}` is not finite or out of range"),
            LawBuildError::Kp(e) => write!(f, "kp model: {e}"),
        }
    }
}

impl std::error::Error for LawBuildError {}

impl LawParams {
    /// Check every parameter; names the first bad one.
    pub fn validate(&self) -> Result<(), LawBuildError> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if !pos(self.alpha) {
            return Err(LawBuildError::Param("alpha"));
        }
        if !pos(self.beta) {
            return Err(LawBuildError::Param("beta"));
        }
        if !pos(self.alpha_m) {
            return Err(LawBuildError::Param("alpha_m"));
        }
        if !nonneg(self.gamma) {
            return Err(LawBuildError::Param("gamma"));
        }
        if !pos(self.i_max) {
            return Err(LawBuildError::Param("i_max"));
        }
        if !pos(self.theta_max) {
            return Err(LawBuildError::Param("theta_max"));
        }
        if !pos(self.dt) {
            return Err(LawBuildError::Param("dt"));
        }
        if !nonneg(self.kp.w0) || self.kp.w0 > self.theta_max {
            return Err(LawBuildError::Param("kp.w0"));
        }
        Ok(())
    }
}

/// What one tick produced (all of it is telemetry; `i_cmd` is the command).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TickOutput {
    /// Reference used (m).
    pub r: f64,
    /// Measured displacement used (m).
    pub y: f64,
    /// Model prediction of `y` for this tick, before adaptation (m).
    pub y_hat: f64,
    /// Estimated temperature at this tick (model units), before the observer step.
    pub t_hat: f64,
    /// Target temperature from the inverse (model units).
    pub t_r: f64,
    /// Commanded heating input u = i^2 (A^2), after clamping.
    pub u: f64,
    /// Commanded current (A).
    pub i_cmd: f64,
    /// Normalised prediction error used by the adaptation.
    pub eps: f64,
}

/// One channel's controller state.
#[derive(Debug, Clone)]
pub struct ChannelController {
    p: LawParams,
    kp: KpModel,
    /// Regressor F at the current estimate.
    f: Vec<f64>,
    ff: f64,
    y_hat: f64,
    t_hat: f64,
    ad: f64,
    bd: f64,
    u_max: f64,
}

impl ChannelController {
    /// A controller from a clean start: uniform weights, memory of a wire far below s_min
    /// brought to the initial estimate `T_hat = 0` (ambient).
    pub fn new(p: LawParams) -> Result<Self, LawBuildError> {
        p.validate()?;
        let kp = KpModel::uniform(p.kp.s_min, p.kp.s_max, p.kp.k, p.kp.range, p.kp.w0).map_err(LawBuildError::Kp)?;
        Self::with_model(p, kp)
    }

    /// A controller that starts from a given (e.g. saved, adapted) model. The model's memory is
    /// reset to "far below s_min" and brought to `T_hat = 0`.
    pub fn with_model(p: LawParams, mut kp: KpModel) -> Result<Self, LawBuildError> {
        p.validate()?;
        let n = kp.n();
        for w in kp.weights_mut() {
            *w = w.clamp(0.0, p.theta_max);
        }
        kp.reset_memory();
        let ad = (-p.alpha * p.dt).exp();
        let bd = p.beta / p.alpha * (1.0 - ad);
        let mut c = ChannelController { p, kp, f: vec![0.0; n], ff: 0.0, y_hat: 0.0, t_hat: 0.0, ad, bd, u_max: p.i_max * p.i_max };
        c.y_hat = c.kp.update(c.t_hat);
        c.ff = c.kp.regressor(&mut c.f);
        Ok(c)
    }

    /// Parameters.
    pub fn params(&self) -> &LawParams {
        &self.p
    }
    /// The KP model (weights and memory).
    pub fn model(&self) -> &KpModel {
        &self.kp
    }
    /// Current temperature estimate.
    pub fn t_hat(&self) -> f64 {
        self.t_hat
    }
    /// Current model prediction.
    pub fn y_hat(&self) -> f64 {
        self.y_hat
    }

    /// Adaptation step: normalised gradient with projection onto `[0, theta_max]`.
    #[inline]
    fn adapt(&mut self, y: f64) -> f64 {
        let eps = (y - self.y_hat) / (1.0 + self.ff);
        let g = self.p.dt * self.p.gamma * eps;
        let tmax = self.p.theta_max;
        for (w, f) in self.kp.weights_mut().iter_mut().zip(&self.f) {
            *w = (*w + g * f).clamp(0.0, tmax);
        }
        eps
    }

    /// The thermal law for target `t_r`: clamped u and current.
    #[inline]
    fn thermal_law(&self, t_r: f64) -> (f64, f64) {
        let u = ((self.p.alpha_m * (t_r - self.t_hat) + self.p.alpha * self.t_hat) / self.p.beta).clamp(0.0, self.u_max);
        (u, u.sqrt())
    }

    /// Observer step with the applied `u`, then model output and regressor at the new estimate.
    #[inline]
    fn propagate(&mut self, u: f64) {
        self.t_hat = self.ad * self.t_hat + self.bd * u;
        self.y_hat = self.kp.update(self.t_hat);
        self.ff = self.kp.regressor(&mut self.f);
    }

    /// One tick: measured displacement `y` (m), reference `r` (m). Non-finite `y` is treated
    /// as a missing sample: no adaptation this tick, the law runs on the model alone.
    pub fn step(&mut self, y: f64, r: f64) -> TickOutput {
        let y_hat = self.y_hat;
        let t_hat = self.t_hat;
        let eps = if y.is_finite() { self.adapt(y) } else { 0.0 };
        let t_r = self.kp.inverse(r);
        let (u, i_cmd) = self.thermal_law(t_r);
        self.propagate(u);
        TickOutput { r, y, y_hat, t_hat, t_r, u, i_cmd, eps }
    }
}

impl ChannelController {
    /// [`ChannelController::step`] with the inverse found by `iters` bisections of the input
    /// interval instead of exactly: the baseline the benchmark compares the exact inverse
    /// against. Not for control (its target temperature is only as good as `iters`).
    pub fn step_bisection_baseline(&mut self, y: f64, r: f64, iters: u32) -> TickOutput {
        let y_hat = self.y_hat;
        let t_hat = self.t_hat;
        let eps = if y.is_finite() { self.adapt(y) } else { 0.0 };
        let t_r = self.kp.inverse_bisection(r, iters);
        let (u, i_cmd) = self.thermal_law(t_r);
        self.propagate(u);
        TickOutput { r, y, y_hat, t_hat, t_r, u, i_cmd, eps }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observer_matches_the_analytic_solution() {
        let p = LawParams { alpha: 12.0, beta: 2.5, dt: 0.001, gamma: 0.0, ..LawParams::default() };
        let mut c = ChannelController::new(p).unwrap();
        // hold u constant by asking for a reference far above the reachable range
        // (T_r = s_max, and the law's u is then a function of T_hat only); instead drive the
        // observer directly through propagate with constant u.
        let u = 100.0;
        let steps = 500;
        for _ in 0..steps {
            c.propagate(u);
        }
        let t = steps as f64 * p.dt;
        let exact = p.beta / p.alpha * u * (1.0 - (-p.alpha * t).exp());
        assert!((c.t_hat() - exact).abs() < 1e-10, "{} vs {}", c.t_hat(), exact);
        // and the decay with u = 0
        let t0 = c.t_hat();
        for _ in 0..steps {
            c.propagate(0.0);
        }
        let exact = t0 * (-p.alpha * t).exp();
        assert!((c.t_hat() - exact).abs() < 1e-10);
    }

    #[test]
    fn projection_keeps_every_weight_in_bounds() {
        let p = LawParams { gamma: 1e6, theta_max: 0.002, dt: 0.01, ..LawParams::default() };
        let mut c = ChannelController::new(p).unwrap();
        let (mut hit_lo, mut hit_hi) = (false, false);
        for k in 0..2000 {
            // violently wrong measurements in both directions
            let y = if (k / 50) % 2 == 0 { 1.0 } else { -1.0 };
            c.step(y, 0.005 + 0.004 * ((k as f64) * 0.05).sin());
            for w in c.model().weights() {
                assert!((0.0..=0.002).contains(w), "weight {w} escaped [0, theta_max]");
            }
            hit_lo |= c.model().weights().contains(&0.0);
            hit_hi |= c.model().weights().contains(&0.002);
        }
        // both bounds were actually reached
        assert!(hit_lo && hit_hi);
    }

    #[test]
    fn current_is_clamped_to_zero_and_i_max() {
        let p = LawParams { i_max: 7.0, ..LawParams::default() };
        let mut c = ChannelController::new(p).unwrap();
        let o = c.step(0.0, 10.0); // unreachable: T_r = s_max, big positive u
        assert_eq!(o.i_cmd, 7.0);
        assert_eq!(o.u, 49.0);
        for _ in 0..300 {
            c.step(0.0, 10.0);
        }
        let o = c.step(0.0, -1.0); // below reach: T_r = s_min, negative u clamps to 0
        assert_eq!(o.i_cmd, 0.0);
        assert_eq!(o.u, 0.0);
    }

    #[test]
    fn bad_parameters_name_themselves() {
        let p = LawParams { beta: f64::NAN, ..LawParams::default() };
        assert_eq!(ChannelController::new(p).unwrap_err(), LawBuildError::Param("beta"));
        let p = LawParams { dt: -1.0, ..LawParams::default() };
        assert_eq!(ChannelController::new(p).unwrap_err(), LawBuildError::Param("dt"));
        let mut p = LawParams::default();
        p.kp.k = 1;
        assert!(matches!(ChannelController::new(p), Err(LawBuildError::Kp(KpBuildError::GridSize(1)))));
    }

    #[test]
    fn adaptation_reduces_a_constant_model_error() {
        // a plant that is exactly the controller's observer plus a scaled KP output
        let p = LawParams { alpha: 30.0, beta: 3.5, alpha_m: 40.0, gamma: 20.0, dt: 0.001, ..LawParams::default() };
        let mut c = ChannelController::new(p).unwrap();
        let mut truth = KpModel::uniform(-10.0, 60.0, 13, OperatorRange::Unit, 1.5 * p.kp.w0).unwrap();
        let (mut t, ad, bd) = (0.0, (-p.alpha * p.dt).exp(), p.beta / p.alpha * (1.0 - (-p.alpha * p.dt).exp()));
        let mut err_first = 0.0;
        let mut err_last = 0.0;
        let n = 40_000;
        for k in 0..n {
            let time = k as f64 * p.dt;
            let r = 0.008 + 0.004 * (2.0 * std::f64::consts::PI * 0.5 * time).sin();
            let y = truth.update(t);
            let o = c.step(y, r);
            t = ad * t + bd * o.u;
            // the model's prediction error is what the gradient law drives down
            let e = (y - o.y_hat).abs();
            if k < 500 {
                err_first += e;
            }
            if k >= n - 500 {
                err_last += e;
            }
        }
        assert!(err_last < 0.2 * err_first, "first {err_first} last {err_last}");
    }
}
