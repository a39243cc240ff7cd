//! `[safety]`: the limits supply-proc's guards hold.

use serde::{Deserialize, Serialize};

/// `[safety]`: supply-proc's guards. Each trip forces every output to 0 A and latches a
/// fault, logged once; `smactl reset` clears it only when the cause is gone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Highest estimated wire temperature (the observer's T_hat) a command may come with.
    pub t_hat_max_c: f64,
    /// How far below `t_hat_max_c` every channel must be before a reset clears the fault.
    pub reset_margin_c: f64,
    /// Lowest measured displacement (m) before the stroke guard trips.
    pub y_min_m: f64,
    /// Highest measured displacement (m) before the stroke guard trips. The default is the
    /// simulated rig's full stroke (lever 4 x 4 % strain x 200 mm = 32 mm), which only a
    /// wrong reading exceeds; set your rig's safe stroke here.
    pub y_max_m: f64,
    /// Highest temperature (C) supply-proc's own model of a wire may reach (the independent
    /// thermal guard, `[safety.thermal]`); a reset needs every channel `reset_margin_c` below.
    pub t_wire_max_c: f64,
    /// The independent thermal guard's model.
    pub thermal: crate::thermal::ThermalConfig,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            t_hat_max_c: 120.0,
            reset_margin_c: 10.0,
            y_min_m: -0.003,
            y_max_m: 0.032,
            t_wire_max_c: 150.0,
            thermal: crate::thermal::ThermalConfig::default(),
        }
    }
}

impl SafetyConfig {
    /// Whether every channel's estimated temperature and measured displacement are inside the
    /// guards' bounds (false for a NaN): the check a supply stage makes before it writes. No
    /// early exit, so that the sweep compiles to straight vector compares.
    pub fn holds(&self, t_hat_c: &[f64], y_m: &[f64]) -> bool {
        t_hat_c.iter().zip(y_m).fold(true, |ok, (&t, &y)| ok & self.temperature_ok(t) & self.stroke_ok(y))
    }

    /// Whether one estimate is within the temperature limit (false for NaN).
    #[inline]
    pub fn temperature_ok(&self, t_hat_c: f64) -> bool {
        t_hat_c <= self.t_hat_max_c
    }

    /// Whether one displacement is within the stroke (false for NaN).
    #[inline]
    pub fn stroke_ok(&self, y_m: f64) -> bool {
        y_m >= self.y_min_m && y_m <= self.y_max_m
    }

    /// Check every value; the error is the key (under `safety.`) and the problem.
    pub fn validate(&self) -> Result<(), (&'static str, &'static str)> {
        if !(self.t_hat_max_c.is_finite() && self.reset_margin_c.is_finite() && self.reset_margin_c >= 0.0) {
            return Err(("t_hat_max_c", "t_hat_max_c and reset_margin_c must be numbers (reset_margin_c >= 0)"));
        }
        if !(self.y_min_m.is_finite() && self.y_max_m.is_finite() && self.y_min_m < self.y_max_m) {
            return Err(("y_max_m", "the stroke limits must be numbers with y_min_m < y_max_m"));
        }
        if !(self.t_wire_max_c.is_finite() && self.t_wire_max_c - self.reset_margin_c > 40.0) {
            return Err(("t_wire_max_c", "must be a temperature (C) at least 40 K above ambient after the reset margin"));
        }
        self.thermal.validate().map_err(|(k, why)| match k {
            "alpha_per_s" => ("thermal.alpha_per_s", why),
            "beta_k_per_a2s" => ("thermal.beta_k_per_a2s", why),
            _ => ("thermal.ambient_c", why),
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_guards_sweep_flags_any_channel_out_of_bounds_or_nan() {
        let s = SafetyConfig::default();
        let t = [40.0; 64];
        let y = [0.01; 64];
        assert!(s.holds(&t, &y));
        assert!(s.holds(&[], &[]));
        for (ch, tv, yv) in [(0, 121.0, 0.01), (63, 40.0, 0.033), (17, 40.0, -0.004), (5, f64::NAN, 0.01), (40, 40.0, f64::NAN)] {
            let (mut t2, mut y2) = (t, y);
            t2[ch] = tv;
            y2[ch] = yv;
            assert!(!s.holds(&t2, &y2), "channel {ch}: T_hat {tv}, y {yv}");
        }
        // the bounds themselves are inside
        let (mut t3, mut y3) = (t, y);
        t3[3] = s.t_hat_max_c;
        y3[4] = s.y_max_m;
        y3[5] = s.y_min_m;
        assert!(s.holds(&t3, &y3));
    }
}
