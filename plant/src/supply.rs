//! The HP 6268B in remote constant-current programming (docs/plant.md section 6):
//! programming input in volts (16.7 mV/A), clamp to [0, min(30 A, V_max/R)], exact first-order
//! lag (separate up/down time constants; it cannot sink current), slew limit, 120 Hz ripple,
//! and 60 Hz pickup at the programming input.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Supply parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupplyParams {
    /// Programming scale (V per A).
    pub volts_per_amp: f64,
    /// Current rating (A).
    pub i_max: f64,
    /// Voltage compliance (V).
    pub v_max: f64,
    /// First-order time constant when rising (s).
    pub tau_up: f64,
    /// First-order time constant when falling (s); the output capacitor discharges into the load.
    pub tau_down: f64,
    /// Slew limit (A/s).
    pub slew: f64,
    /// 120 Hz ripple amplitude (A).
    pub ripple_a: f64,
    /// 60 Hz pickup at the programming input (V amplitude).
    pub pickup_v: f64,
}

impl Default for SupplyParams {
    fn default() -> Self {
        SupplyParams {
            volts_per_amp: 0.0167,
            i_max: 30.0,
            v_max: 40.0,
            tau_up: 0.0245,
            tau_down: 0.0245,
            slew: 370.0,
            ripple_a: 0.014,
            pickup_v: 0.3e-3,
        }
    }
}

impl SupplyParams {
    /// Names the first bad field.
    pub fn validate(&self) -> Result<(), &'static str> {
        for (n, v) in [
            ("volts_per_amp", self.volts_per_amp),
            ("i_max", self.i_max),
            ("v_max", self.v_max),
            ("tau_up", self.tau_up),
            ("tau_down", self.tau_down),
            ("slew", self.slew),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(n);
            }
        }
        for (n, v) in [("ripple_a", self.ripple_a), ("pickup_v", self.pickup_v)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(n);
            }
        }
        Ok(())
    }
}

/// Supply state.
#[derive(Debug, Clone)]
pub struct Supply {
    /// Parameters.
    pub p: SupplyParams,
    /// Programming voltage held (V).
    pub v_prog: f64,
    /// Regulated current before ripple (A).
    pub i: f64,
    /// Output current including ripple (A).
    pub i_out: f64,
    line_phase: f64,
    ripple_phase: f64,
    cached_dt: f64,
    decay_up: f64,
    decay_down: f64,
}

impl Supply {
    /// A supply at 0 A.
    pub fn new(p: SupplyParams, line_phase: f64, ripple_phase: f64) -> Self {
        Supply { p, v_prog: 0.0, i: 0.0, i_out: 0.0, line_phase, ripple_phase, cached_dt: f64::NAN, decay_up: 0.0, decay_down: 0.0 }
    }

    /// Advance by `dt` at time `t` driving a load of `r_load` ohms; returns the output current.
    pub fn step(&mut self, t: f64, dt: f64, r_load: f64) -> f64 {
        if dt != self.cached_dt {
            self.cached_dt = dt;
            self.decay_up = (-dt / self.p.tau_up).exp();
            self.decay_down = (-dt / self.p.tau_down).exp();
        }
        let p = &self.p;
        let v = self.v_prog + p.pickup_v * (2.0 * PI * 60.0 * t + self.line_phase).sin();
        let i_lim = p.i_max.min(p.v_max / r_load.max(1e-6));
        let i_set = (v / p.volts_per_amp).clamp(0.0, i_lim);
        let decay = if i_set > self.i { self.decay_up } else { self.decay_down };
        let target = i_set + (self.i - i_set) * decay;
        let max_step = p.slew * dt;
        self.i = (self.i + (target - self.i).clamp(-max_step, max_step)).max(0.0);
        self.i_out = (self.i + p.ripple_a * (2.0 * PI * 120.0 * t + self.ripple_phase).sin()).max(0.0);
        self.i_out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> SupplyParams {
        SupplyParams { ripple_a: 0.0, pickup_v: 0.0, ..SupplyParams::default() }
    }

    #[test]
    fn step_to_20a_rises_10_to_90_in_about_54_ms() {
        let mut s = Supply::new(quiet(), 0.0, 0.0);
        s.v_prog = 20.0 * 0.0167;
        let dt = 1e-5;
        let (mut t10, mut t90) = (None, None);
        for k in 0..20_000 {
            let i = s.step(k as f64 * dt, dt, 1.0);
            if t10.is_none() && i >= 2.0 {
                t10 = Some(k as f64 * dt);
            }
            if t90.is_none() && i >= 18.0 {
                t90 = Some(k as f64 * dt);
            }
        }
        let rise = t90.unwrap() - t10.unwrap();
        assert!((0.050..=0.062).contains(&rise), "10-90 rise {rise}");
    }

    #[test]
    fn clamps_to_rating_and_compliance_and_never_sinks() {
        let mut s = Supply::new(quiet(), 0.0, 0.0);
        s.v_prog = 1.0; // 60 A programmed
        for k in 0..100_000 {
            s.step(k as f64 * 1e-5, 1e-5, 0.5);
        }
        assert!((s.i - 30.0).abs() < 1e-9);
        for k in 0..100_000 {
            s.step(k as f64 * 1e-5, 1e-5, 2.0); // 40 V / 2 ohm = 20 A
        }
        assert!((s.i - 20.0).abs() < 1e-6);
        s.v_prog = -1.0;
        for k in 0..100_000 {
            s.step(k as f64 * 1e-5, 1e-5, 2.0);
            assert!(s.i >= 0.0 && s.i_out >= 0.0);
        }
        assert!(s.i < 1e-9);
    }

    #[test]
    fn slew_limits_small_fast_steps() {
        let p = SupplyParams { tau_up: 1e-6, ..quiet() };
        let mut s = Supply::new(p, 0.0, 0.0);
        s.v_prog = 10.0 * 0.0167;
        s.step(0.0, 1e-3, 1.0);
        assert!((s.i - 0.37).abs() < 1e-9, "{}", s.i);
    }

    #[test]
    fn pickup_at_the_programming_input_is_60ma_per_mv() {
        let p = SupplyParams { pickup_v: 1e-3, ripple_a: 0.0, ..SupplyParams::default() };
        let mut s = Supply::new(p, 0.0, 0.0);
        s.v_prog = 10.0 * 0.0167;
        let dt = 1e-5;
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for k in 0..200_000 {
            s.step(k as f64 * dt, dt, 1.0);
            if k > 100_000 {
                lo = lo.min(s.i);
                hi = hi.max(s.i);
            }
        }
        // 1 mV / 16.7 mV/A = 60 mA amplitude at the set point, attenuated by the 6.5 Hz pole
        let amp = 0.5 * (hi - lo);
        assert!(amp > 0.005 && amp < 0.06, "{amp}");
    }
}
