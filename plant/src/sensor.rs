//! The measurement chain (docs/plant.md section 7): string pot quantisation, pot gain, white
//! noise, Ornstein-Uhlenbeck drift, 60 Hz pickup, and a 16-bit ADC with range and saturation;
//! plus the current shunt on a second ADC channel.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// An ADC channel: range and resolution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Adc {
    /// Lowest voltage (V).
    pub v_lo: f64,
    /// Highest voltage (V).
    pub v_hi: f64,
    /// Resolution in bits.
    pub bits: u32,
}

impl Adc {
    /// Full-scale code.
    pub fn max_code(&self) -> u32 {
        (1u32 << self.bits) - 1
    }
    /// Volts per code.
    pub fn lsb(&self) -> f64 {
        (self.v_hi - self.v_lo) / (1u64 << self.bits) as f64
    }
    /// Convert a voltage to a code (round, saturate).
    pub fn code(&self, v: f64) -> u16 {
        let c = ((v - self.v_lo) / self.lsb()).round();
        c.clamp(0.0, self.max_code() as f64) as u16
    }
    /// Convert a code back to volts.
    pub fn volts(&self, code: u16) -> f64 {
        self.v_lo + code as f64 * self.lsb()
    }
}

/// Sensor chain parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorParams {
    /// Pot quantisation step at the pot (m).
    pub pot_step: f64,
    /// Pot gain (V/m).
    pub k_pot: f64,
    /// Pot voltage at zero displacement (V).
    pub v_offset: f64,
    /// White noise (V rms).
    pub noise_v: f64,
    /// Drift (V rms of the OU process).
    pub drift_v: f64,
    /// Drift correlation time (s).
    pub drift_tau: f64,
    /// 60 Hz pickup on the pot signal (V amplitude).
    pub pickup_v: f64,
    /// Pot ADC.
    pub adc: Adc,
    /// Current shunt (ohm).
    pub shunt: f64,
    /// Current ADC.
    pub adc_current: Adc,
}

impl Default for SensorParams {
    fn default() -> Self {
        SensorParams {
            pot_step: 0.0008 * 0.0254,
            k_pot: 250.0,
            v_offset: 0.5,
            noise_v: 0.1e-3,
            drift_v: 1e-3,
            drift_tau: 300.0,
            pickup_v: 0.3e-3,
            adc: Adc { v_lo: 0.0, v_hi: 10.0, bits: 16 },
            shunt: 0.02,
            adc_current: Adc { v_lo: -1.0, v_hi: 1.0, bits: 16 },
        }
    }
}

impl SensorParams {
    /// Names the first bad field.
    pub fn validate(&self) -> Result<(), &'static str> {
        for (n, v) in [("pot_step", self.pot_step), ("k_pot", self.k_pot), ("drift_tau", self.drift_tau), ("shunt", self.shunt)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(n);
            }
        }
        for (n, v) in [("noise_v", self.noise_v), ("drift_v", self.drift_v), ("pickup_v", self.pickup_v), ("v_offset", self.v_offset)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(n);
            }
        }
        for (n, a) in [("adc", self.adc), ("adc_current", self.adc_current)] {
            if !(a.v_lo.is_finite() && a.v_hi.is_finite() && a.v_lo < a.v_hi && (8..=16).contains(&a.bits)) {
                return Err(n);
            }
        }
        Ok(())
    }

    /// Displacement (m) from a pot ADC code: the DAQ's calibration.
    pub fn displacement(&self, code: u16) -> f64 {
        (self.adc.volts(code) - self.v_offset) / self.k_pot
    }
    /// Current (A) from a shunt ADC code.
    pub fn current(&self, code: u16) -> f64 {
        self.adc_current.volts(code) / self.shunt
    }
}

/// One channel's measurement chain with its slow state (the drift) and the noise of the next
/// reading.
///
/// The noise, drift and pickup of a reading do not depend on the wire, so they are drawn when
/// the rig advances to the sample instant ([`Sensor::prepare`]), and a reading itself
/// ([`Sensor::read`]) is only quantisation and conversion: like a real ADC, whose conversion
/// result is ready at the sample instant, daq-proc's sampling then costs what a board read
/// would, not the simulator's random-number draws.
#[derive(Debug, Clone)]
pub struct Sensor {
    /// Parameters.
    pub p: SensorParams,
    drift: f64,
    line_phase: f64,
    /// Additive disturbance of the next position reading (V): white noise + drift + pickup.
    next_v: f64,
    /// Additive noise of the next current reading (V).
    next_vi: f64,
}

impl Sensor {
    /// A chain at zero drift; `line_phase` is the 60 Hz pickup's phase (rad). Call
    /// [`Sensor::prepare`] before the first reading.
    pub fn new(p: SensorParams, line_phase: f64) -> Self {
        Sensor { p, drift: 0.0, line_phase, next_v: 0.0, next_vi: 0.0 }
    }

    /// Advance the drift (an exact Ornstein-Uhlenbeck step of `dt` s) and draw the white noise
    /// of the reading at time `t` (s).
    pub fn prepare<R: Rng>(&mut self, rng: &mut R, t: f64, dt: f64) {
        let p = &self.p;
        let a = (-dt / p.drift_tau).exp();
        let n: f64 = rng.sample(StandardNormal);
        self.drift = self.drift * a + p.drift_v * (1.0 - a * a).max(0.0).sqrt() * n;
        let n1: f64 = rng.sample(StandardNormal);
        self.next_v = p.noise_v * n1 + self.drift + p.pickup_v * (2.0 * PI * 60.0 * t + self.line_phase).sin();
        let n2: f64 = rng.sample(StandardNormal);
        self.next_vi = p.noise_v * n2;
    }

    /// ADC codes (position, current) for the true pot displacement `y_pot` (m) and wire
    /// current `i` (A), with the disturbance drawn by the last [`Sensor::prepare`].
    #[inline]
    pub fn read(&self, y_pot: f64, i: f64) -> (u16, u16) {
        let p = &self.p;
        let y_q = p.pot_step * (y_pot / p.pot_step).round();
        let v = p.k_pot * y_q + p.v_offset + self.next_v;
        let vi = p.shunt * i + self.next_vi;
        (p.adc.code(v), p.adc_current.code(vi))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn adc_rounds_and_saturates() {
        let a = Adc { v_lo: 0.0, v_hi: 10.0, bits: 16 };
        assert_eq!(a.code(-1.0), 0);
        assert_eq!(a.code(20.0), 65535);
        let c = a.code(5.0);
        assert!((a.volts(c) - 5.0).abs() <= a.lsb() / 2.0);
    }

    #[test]
    fn quiet_chain_reads_back_the_quantised_displacement() {
        let p = SensorParams { noise_v: 0.0, drift_v: 0.0, pickup_v: 0.0, ..SensorParams::default() };
        let mut s = Sensor::new(p, 0.0);
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(1);
        s.prepare(&mut rng, 0.0, 1e-3);
        let (cy, ci) = s.read(0.01, 12.0);
        let y = p.displacement(cy);
        // error = pot quantisation (<= half a 20 um step) + ADC (<= half an LSB)
        assert!((y - 0.01).abs() <= p.pot_step / 2.0 + p.adc.lsb() / p.k_pot, "{y}");
        assert!((p.current(ci) - 12.0).abs() < 0.01);
    }
}
