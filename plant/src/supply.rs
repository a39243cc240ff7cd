//! The HP 6268B in remote constant-current programming (docs/plant.md section 6):
//! programming input in volts (16.7 mV/A), clamp to [0, min(30 A, V_max/R)], exact first-order
//! lag (separate up/down time constants; it cannot sink current), slew limit, 120 Hz ripple,
//! and 60 Hz pickup at the programming input.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// How the supply's output follows its programming input (docs/plant.md section 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SupplyModel {
    /// The series regulator's constant-current loop behind its output capacitor: the load
    /// current follows the regulated current through the pole `R_load C_out`, so the lag grows
    /// with the wire's resistance; the regulator cannot sink, so on down-programming the
    /// capacitor discharges through the wire; the programming source is quantised.
    #[default]
    Hp6268b,
    /// One exact first-order lag with a slew limit, independent of the load (the rig before
    /// the fidelity work, kept as the "wide-band" variant).
    FirstOrder,
}

/// Supply parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupplyParams {
    /// Which dynamics; unset, the rig's `model` decides (`hp6268b` for `measured`,
    /// `first-order` for `wide-band`).
    pub model: Option<SupplyModel>,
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
    /// `hp6268b`: output capacitor across the terminals (F).
    pub c_out: f64,
    /// `hp6268b`: time constant of the constant-current loop with its programming-input
    /// filter (s).
    pub tau_loop: f64,
    /// `hp6268b`: resolution of the programming source (V per step; 0 = continuous).
    pub prog_lsb_v: f64,
}

impl Default for SupplyParams {
    fn default() -> Self {
        SupplyParams {
            model: None,
            volts_per_amp: 0.0167,
            i_max: 30.0,
            v_max: 40.0,
            tau_up: 0.0245,
            tau_down: 0.0245,
            slew: 370.0,
            ripple_a: 0.014,
            pickup_v: 0.3e-3,
            c_out: C_OUT_DEFAULT,
            tau_loop: 0.004,
            prog_lsb_v: 0.5 / 2048.0,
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
        for (n, v) in [("c_out", self.c_out), ("tau_loop", self.tau_loop)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(n);
            }
        }
        for (n, v) in [("ripple_a", self.ripple_a), ("pickup_v", self.pickup_v), ("prog_lsb_v", self.prog_lsb_v)] {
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
    /// The dynamics in use.
    pub model: SupplyModel,
    /// Programming voltage held (V).
    pub v_prog: f64,
    /// Regulated current before ripple (A).
    pub i: f64,
    /// Output current including ripple (A).
    pub i_out: f64,
    /// `hp6268b`: current out of the regulator into capacitor and load (A).
    pub i_reg: f64,
    /// `hp6268b`: terminal (capacitor) voltage (V).
    pub v_out: f64,
    /// The 60 Hz pickup's and the 120 Hz ripple's phases as (sin, cos): both waves are
    /// made from one sine and cosine of the line's angle per step.
    line_phase: (f64, f64),
    ripple_phase: (f64, f64),
    cached_dt: f64,
    decay_loop: f64,
    decay_up: f64,
    decay_down: f64,
}

impl Supply {
    /// A supply at 0 A; `p.model` unset means [`SupplyModel::Hp6268b`] (a rig resolves it
    /// from its own model first, [`crate::RigParams::supply`]).
    pub fn new(p: SupplyParams, line_phase: f64, ripple_phase: f64) -> Self {
        Supply {
            model: p.model.unwrap_or_default(),
            p,
            v_prog: 0.0,
            i: 0.0,
            i_out: 0.0,
            i_reg: 0.0,
            v_out: 0.0,
            line_phase: line_phase.sin_cos(),
            ripple_phase: ripple_phase.sin_cos(),
            cached_dt: f64::NAN,
            decay_loop: 0.0,
            decay_up: 0.0,
            decay_down: 0.0,
        }
    }

    /// Advance by `dt` at time `t` driving a load of `r_load` ohms; returns the output current.
    pub fn step(&mut self, t: f64, dt: f64, r_load: f64) -> f64 {
        if dt != self.cached_dt {
            self.cached_dt = dt;
            self.decay_up = (-dt / self.p.tau_up).exp();
            self.decay_down = (-dt / self.p.tau_down).exp();
            self.decay_loop = (-dt / self.p.tau_loop).exp();
        }
        let p = &self.p;
        let r = r_load.max(1e-6);
        // sin(wt + a) and sin(2wt + b) of the line's angle wt
        let (s, c) = (2.0 * PI * 60.0 * t).sin_cos();
        let line = s * self.line_phase.1 + c * self.line_phase.0;
        let ripple = 2.0 * s * c * self.ripple_phase.1 + (1.0 - 2.0 * s * s) * self.ripple_phase.0;
        let pickup = p.pickup_v * line;
        match self.model {
            SupplyModel::FirstOrder => {
                let i_lim = p.i_max.min(p.v_max / r);
                let i_set = ((self.v_prog + pickup) / p.volts_per_amp).clamp(0.0, i_lim);
                let decay = if i_set > self.i { self.decay_up } else { self.decay_down };
                let target = i_set + (self.i - i_set) * decay;
                let max_step = p.slew * dt;
                self.i = (self.i + (target - self.i).clamp(-max_step, max_step)).max(0.0);
            }
            SupplyModel::Hp6268b => {
                let v_prog = if p.prog_lsb_v > 0.0 { (self.v_prog / p.prog_lsb_v).round() * p.prog_lsb_v } else { self.v_prog };
                let i_set = ((v_prog + pickup) / p.volts_per_amp).clamp(0.0, p.i_max);
                let i_reg0 = self.i_reg;
                self.i_reg = i_set + (self.i_reg - i_set) * self.decay_loop;
                // The capacitor integrates what the regulator gives minus what the wire takes,
                // with the regulated current taken as its mean over the step; exact for the
                // load pole R C_out, which changes with the wire's resistance.
                let i_mean = 0.5 * (i_reg0 + self.i_reg);
                let v_inf = i_mean * r;
                self.v_out = (v_inf + (self.v_out - v_inf) * (-dt / (r * p.c_out)).exp()).clamp(0.0, p.v_max);
                self.i = self.v_out / r;
            }
        }
        self.i_out = (self.i + p.ripple_a * ripple).max(0.0);
        self.i_out
    }
}

/// Output capacitance for which 0 -> 20 A into the cold wire (0.91 ohm with its leads)
/// rises 10-90 % in the paper's 0.054 s behind the 4 ms loop (test
/// `step_to_20a_rises_10_to_90_in_about_54_ms`).
pub const C_OUT_DEFAULT: f64 = 0.0264;

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> SupplyParams {
        SupplyParams { ripple_a: 0.0, pickup_v: 0.0, ..SupplyParams::default() }
    }

    fn rise_10_90(p: SupplyParams, r_load: f64) -> f64 {
        let mut s = Supply::new(p, 0.0, 0.0);
        s.v_prog = 20.0 * 0.0167;
        let dt = 1e-5;
        let (mut t10, mut t90) = (None, None);
        for k in 0..40_000 {
            let i = s.step(k as f64 * dt, dt, r_load);
            if t10.is_none() && i >= 2.0 {
                t10 = Some(k as f64 * dt);
            }
            if t90.is_none() && i >= 18.0 {
                t90 = Some(k as f64 * dt);
            }
        }
        t90.unwrap() - t10.unwrap()
    }

    #[test]
    fn step_to_20a_rises_10_to_90_in_about_54_ms() {
        // the paper's 0.054 s for 0 -> 20 A, into the cold wire with its leads (0.91 ohm)
        let hp = rise_10_90(SupplyParams { prog_lsb_v: 0.0, ..quiet() }, 0.91);
        assert!((0.0535..=0.0545).contains(&hp), "hp6268b 10-90 rise {hp}");
        let fo = rise_10_90(SupplyParams { model: Some(SupplyModel::FirstOrder), ..quiet() }, 0.91);
        assert!((0.050..=0.062).contains(&fo), "first-order 10-90 rise {fo}");
    }

    #[test]
    fn the_hp_supply_lags_more_into_a_hotter_wire_and_the_first_order_one_does_not() {
        let q = SupplyParams { prog_lsb_v: 0.0, ..quiet() };
        let (cold, hot) = (rise_10_90(q, 0.91), rise_10_90(q, 1.10));
        assert!(hot > 1.12 * cold, "R C_out grows with R: {cold} -> {hot}");
        let fo = SupplyParams { model: Some(SupplyModel::FirstOrder), ..quiet() };
        assert!((rise_10_90(fo, 0.91) - rise_10_90(fo, 1.10)).abs() < 1e-9);
    }

    #[test]
    fn down_programming_discharges_the_capacitor_through_the_wire() {
        // the regulator cannot sink: after 20 A -> 0 the current decays with R C_out, so a
        // lighter load (larger R) holds current longer
        let fall = |r: f64| {
            let mut s = Supply::new(SupplyParams { prog_lsb_v: 0.0, ..quiet() }, 0.0, 0.0);
            s.v_prog = 20.0 * 0.0167;
            let dt = 1e-5;
            for k in 0..100_000 {
                s.step(k as f64 * dt, dt, r);
            }
            s.v_prog = 0.0;
            let mut t = 0.0;
            while s.i > 2.0 {
                s.step(t, dt, r);
                t += dt;
            }
            t
        };
        let (a, b) = (fall(0.91), fall(1.8));
        assert!(b > 1.8 * a, "{a} vs {b}");
    }

    #[test]
    fn the_programming_source_is_quantised() {
        // a 12-bit +-10 V output divided down to the 0.5 V full scale: 11 bits over 0.5 V,
        // 0.24 mV or 14.6 mA per step, so 0.1 A of commands in 1 mA steps lands on 7 levels
        let mut s = Supply::new(quiet(), 0.0, 0.0);
        let mut levels = Vec::new();
        for k in 0..100 {
            s.v_prog = (10.0 + 0.001 * k as f64) * 0.0167;
            for j in 0..50_000 {
                s.step(j as f64 * 1e-5, 1e-5, 0.91);
            }
            levels.push((s.i * 1e4).round() as i64);
        }
        levels.dedup();
        assert!((6..=8).contains(&levels.len()), "{} levels: {levels:?}", levels.len());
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
        for k in 0..300_000 {
            s.step(k as f64 * 1e-5, 1e-5, 2.0);
            assert!(s.i >= 0.0 && s.i_out >= 0.0);
        }
        assert!(s.i < 1e-9);
    }

    #[test]
    fn slew_limits_small_fast_steps() {
        let p = SupplyParams { model: Some(SupplyModel::FirstOrder), tau_up: 1e-6, ..quiet() };
        let mut s = Supply::new(p, 0.0, 0.0);
        s.v_prog = 10.0 * 0.0167;
        s.step(0.0, 1e-3, 1.0);
        assert!((s.i - 0.37).abs() < 1e-9, "{}", s.i);
    }

    #[test]
    fn pickup_at_the_programming_input_is_60ma_per_mv() {
        // 1 mV / 16.7 mV/A = 60 mA amplitude at the set point, attenuated by the supply's
        // poles: first order, 6.5 Hz (0.11); hp6268b, the 4 ms loop and R C_out at 1 ohm (0.06)
        for (model, expected) in [(SupplyModel::FirstOrder, 0.060 * 0.107), (SupplyModel::Hp6268b, 0.060 * 0.056)] {
            let model = Some(model);
            let p = SupplyParams { model, pickup_v: 1e-3, ripple_a: 0.0, prog_lsb_v: 0.0, ..SupplyParams::default() };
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
            let amp = 0.5 * (hi - lo);
            assert!((amp - expected).abs() < 0.25 * expected, "{model:?}: {amp} vs {expected}");
        }
    }
}
