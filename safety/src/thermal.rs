//! The independent thermal guard: a lumped model of each wire, driven only by the current
//! supply-proc itself writes (and measures, where the backend gives a measurement), so a
//! controller with a wrong model, a bad warm start or a bug that reports a cool wire while it
//! commands i_max cannot heat a wire past `safety.t_wire_max_c` (docs/safety.md).
//!
//! Per channel `dT/dt = -alpha (T - T_amb) + beta i^2`, integrated exactly over each step.
//! Conservative by construction: latent heat (which slows a real wire in its band) is left
//! out, `beta` is the austenite's (the higher resistivity), and `alpha` defaults to 0.7 of
//! the calibrated cooling rate (the paper's procedure reads alpha about 1.4x the lumped
//! value). The current is the one measured where the backend measures it (it carries the
//! supply's own lag, so a controller's start-up burst is not mistaken for a held current),
//! else the one written. The supply stage advances the model before it writes, over the
//! coming period, so a write that would carry a wire past the limit is 0 A instead.

use serde::{Deserialize, Serialize};
use sma_wire::MAX_CHANNELS;

/// `[safety.thermal]`: the independent thermal guard's model of each wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThermalConfig {
    /// Run the guard at all.
    pub enabled: bool,
    /// Cooling rate of the model (1/s). Unset: 0.7 of the paper's Table 1 alpha of the
    /// simulated rig's medium; a hardware backend must set it (0.7 of `smactl calibrate`'s
    /// alpha on that rig, less if the flow may stop).
    pub alpha_per_s: Option<f64>,
    /// Heating per A^2 (K per A^2 s): resistivity / (density x specific heat x area^2), with
    /// the austenite's resistivity. 4.51 for 0.508 mm Flexinol (100 uOhm cm, 6450 kg/m^3,
    /// 837 J/kg K).
    pub beta_k_per_a2s: f64,
    /// Ambient (C). Unset: the simulated rig's `rig.t_inf`, or 25 C with hardware.
    pub ambient_c: Option<f64>,
}

impl Default for ThermalConfig {
    fn default() -> Self {
        ThermalConfig { enabled: true, alpha_per_s: None, beta_k_per_a2s: 4.51, ambient_c: None }
    }
}

impl ThermalConfig {
    /// Check what is set; the error is the key under `safety.thermal.` and the problem.
    pub fn validate(&self) -> Result<(), (&'static str, &'static str)> {
        if let Some(a) = self.alpha_per_s {
            if !(a.is_finite() && a > 0.0) {
                return Err(("alpha_per_s", "must be a positive cooling rate (1/s)"));
            }
        }
        if !(self.beta_k_per_a2s.is_finite() && self.beta_k_per_a2s > 0.0) {
            return Err(("beta_k_per_a2s", "must be a positive heating rate (K per A^2 s)"));
        }
        if let Some(t) = self.ambient_c {
            if !(t.is_finite() && (-20.0..=80.0).contains(&t)) {
                return Err(("ambient_c", "must be a temperature between -20 and 80 C"));
            }
        }
        Ok(())
    }
}

/// The current the guard reckons with on a channel: the measured one when there is a
/// measurement (NaN: none), else the one written.
#[inline]
fn flowing(written_a: f64, measured_a: f64) -> f64 {
    if measured_a.is_finite() {
        measured_a.max(0.0)
    } else {
        written_a
    }
}

/// The guard's parameters once resolved against the run's backend.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalParams {
    /// Cooling rate (1/s).
    pub alpha_per_s: f64,
    /// Heating per A^2 (K per A^2 s).
    pub beta_k_per_a2s: f64,
    /// Ambient (C).
    pub ambient_c: f64,
    /// The limit (C): `safety.t_wire_max_c`.
    pub t_max_c: f64,
    /// Below this every channel must be before a reset clears the fault (C).
    pub reset_below_c: f64,
}

/// The model of every channel's wire.
#[derive(Debug, Clone)]
pub struct ThermalGuard {
    p: ThermalParams,
    /// Modelled temperature above ambient (K).
    theta: [f64; MAX_CHANNELS],
    n: usize,
    cached_dt: f64,
    decay: f64,
    gain: f64,
    peak_c: f64,
}

impl ThermalGuard {
    /// `n` wires at ambient.
    pub fn new(p: ThermalParams, n: usize) -> ThermalGuard {
        ThermalGuard {
            p,
            theta: [0.0; MAX_CHANNELS],
            n: n.min(MAX_CHANNELS),
            cached_dt: f64::NAN,
            decay: 1.0,
            gain: 0.0,
            peak_c: p.ambient_c,
        }
    }

    /// The parameters in force.
    pub fn params(&self) -> &ThermalParams {
        &self.p
    }

    /// Advance every channel by `dt_s` with `amps[ch]` flowing (a NaN counts as infinitely
    /// hot); returns the hottest channel and its modelled temperature (C). One sweep
    /// without early exit.
    pub fn step(&mut self, amps: &[f64], dt_s: f64) -> (usize, f64) {
        let n = amps.len();
        self.advance(n, |ch| amps[ch], |_| 0.0, dt_s, 0.0)
    }

    /// The check a supply stage makes before a write. Over the last `dt_s` the current that
    /// flowed is the measured one where `measured[ch]` is a number, else `written[ch]` (the
    /// measurement carries the supply's own lag, so a controller's start-up burst is not
    /// taken for a held current); `dt_s` is the time that has passed (a stall of the loop
    /// holds the current on, and counts). The temperature returned is where each wire could
    /// be by the next check, `ahead_s` from now, if `written[ch]` is written now: plus
    /// `beta written^2 ahead_s`, no cooling counted (at 100 Hz and 30 A in air, 40 K a tick
    /// that the lagging measurement does not show yet). An empty `written` is 0 A on every
    /// channel (the outputs while a fault is latched).
    pub fn check(&mut self, written: &[f64], measured: &[f64], dt_s: f64, ahead_s: f64) -> (usize, f64) {
        let w = |ch: usize| written.get(ch).copied().unwrap_or(0.0);
        let n = measured.len();
        self.advance(n, |ch| flowing(w(ch), measured[ch]), w, dt_s, ahead_s)
    }

    /// Advance channels `0..n` by `dt_s` with `past(ch)` flowing; the hottest channel and
    /// its temperature (C) with `next(ch)` written for `ahead_s` more.
    fn advance(&mut self, n: usize, past: impl Fn(usize) -> f64, next: impl Fn(usize) -> f64, dt_s: f64, ahead_s: f64) -> (usize, f64) {
        if dt_s != self.cached_dt {
            self.cached_dt = dt_s;
            self.decay = (-self.p.alpha_per_s * dt_s).exp();
            self.gain = self.p.beta_k_per_a2s / self.p.alpha_per_s * (1.0 - self.decay);
        }
        let n = self.n.min(n);
        let ahead = self.p.beta_k_per_a2s * ahead_s;
        let sq = |a: f64| if a.is_finite() { a * a } else { f64::INFINITY };
        let (mut hot, mut hot_theta) = (0, f64::NEG_INFINITY);
        for (ch, th) in self.theta[..n].iter_mut().enumerate() {
            *th = *th * self.decay + self.gain * sq(past(ch));
            let by_next = if ahead_s > 0.0 { *th + ahead * sq(next(ch)) } else { *th };
            if !(by_next <= hot_theta) {
                (hot, hot_theta) = (ch, by_next);
            }
        }
        let t = self.p.ambient_c + hot_theta.max(0.0);
        self.peak_c = self.peak_c.max(t);
        (hot, t)
    }

    /// Cool every channel for `dt_s` at 0 A (the outputs while a fault is latched).
    pub fn cool(&mut self, dt_s: f64) {
        let decay = (-self.p.alpha_per_s * dt_s.max(0.0)).exp();
        for th in &mut self.theta[..self.n] {
            *th *= decay;
        }
    }

    /// Whether a temperature (C) is past the limit (true for NaN).
    pub fn too_hot(&self, t_c: f64) -> bool {
        !(t_c <= self.p.t_max_c)
    }

    /// Whether every channel has cooled below the reset margin.
    pub fn cool_enough(&self) -> bool {
        self.theta[..self.n].iter().all(|th| self.p.ambient_c + th < self.p.reset_below_c)
    }

    /// The hottest modelled temperature now (C).
    pub fn hottest_c(&self) -> f64 {
        self.p.ambient_c + self.theta[..self.n].iter().fold(0.0f64, |m, &t| m.max(t))
    }

    /// The hottest modelled temperature so far (C).
    pub fn peak_c(&self) -> f64 {
        self.peak_c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> ThermalParams {
        ThermalParams { alpha_per_s: 15.0, beta_k_per_a2s: 4.51, ambient_c: 20.0, t_max_c: 150.0, reset_below_c: 140.0 }
    }

    #[test]
    fn held_current_settles_at_beta_i2_over_alpha_above_ambient() {
        let mut g = ThermalGuard::new(params(), 2);
        let mut last = (0, 0.0);
        for _ in 0..10_000 {
            last = g.step(&[10.0, 0.0], 1e-3);
        }
        let expected = 20.0 + 4.51 * 100.0 / 15.0;
        assert_eq!(last.0, 0);
        assert!((last.1 - expected).abs() < 1e-9, "{} vs {expected}", last.1);
        // the exact update does not depend on the step: one 10 s step lands there too
        let mut h = ThermalGuard::new(params(), 1);
        assert!((h.step(&[10.0], 10.0).1 - expected).abs() < 1e-6);
    }

    #[test]
    fn a_step_to_30_a_crosses_the_limit_when_the_lumped_balance_says() {
        // theta(t) = beta i^2/alpha (1 - e^-alpha t): 150 C from 20 C at 30 A after
        // -ln(1 - 130 alpha / (beta 900)) / alpha = 43.8 ms
        let p = params();
        let t_cross = -(1.0 - 130.0 * p.alpha_per_s / (p.beta_k_per_a2s * 900.0)).ln() / p.alpha_per_s;
        let mut g = ThermalGuard::new(p, 1);
        let mut t = 0.0;
        loop {
            let hot = g.step(&[30.0], 1e-4).1;
            if g.too_hot(hot) {
                break;
            }
            t += 1e-4;
            assert!(t < 1.0, "never crossed");
        }
        assert!((t - t_cross).abs() < 2e-4, "{t} vs {t_cross}");
        assert!(g.peak_c() > 150.0);
    }

    #[test]
    fn nan_current_is_too_hot_and_cooling_needs_the_margin() {
        let mut g = ThermalGuard::new(params(), 3);
        let (ch, t) = g.step(&[1.0, f64::NAN, 1.0], 1e-3);
        assert_eq!(ch, 1);
        assert!(g.too_hot(t));
        let mut g = ThermalGuard::new(params(), 1);
        for _ in 0..1000 {
            g.step(&[30.0], 1e-3);
        }
        assert!(!g.cool_enough());
        // at 0 A it cools with alpha: below 140 C after ln(theta0 / 120) / alpha
        let mut waited = 0.0;
        while !g.cool_enough() {
            g.cool(1e-3);
            waited += 1e-3;
        }
        let theta0 = 4.51 * 900.0 / 15.0;
        assert!((waited - (theta0 / 120.0f64).ln() / 15.0).abs() < 2e-3, "{waited}");
        assert!(g.hottest_c() < 140.0);
    }

    #[test]
    fn validation_names_the_key() {
        assert_eq!(ThermalConfig { alpha_per_s: Some(0.0), ..Default::default() }.validate().unwrap_err().0, "alpha_per_s");
        assert_eq!(ThermalConfig { beta_k_per_a2s: f64::NAN, ..Default::default() }.validate().unwrap_err().0, "beta_k_per_a2s");
        assert_eq!(ThermalConfig { ambient_c: Some(200.0), ..Default::default() }.validate().unwrap_err().0, "ambient_c");
        assert!(ThermalConfig::default().validate().is_ok());
    }
}
