//! Convective (and radiative) heat transfer from a thin wire in cross-flow or still air
//! (docs/plant.md section 5). Fluid properties are interpolated from Incropera's tables at
//! the film temperature, so h changes with the wire's own temperature: the controller's
//! constant alpha meets a state-dependent plant.

use serde::{Deserialize, Serialize};

/// Stefan-Boltzmann constant (W/m^2 K^4).
pub const SIGMA_SB: f64 = 5.670_374e-8;
const G: f64 = 9.81;

/// Cooling fluid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fluid {
    /// Air (radiation also counted).
    Air,
    /// Water.
    Water,
}

/// Thermal conductivity k (W/m K), kinematic viscosity nu (m^2/s), Prandtl number.
#[derive(Debug, Clone, Copy)]
pub struct Props {
    /// Thermal conductivity.
    pub k: f64,
    /// Kinematic viscosity.
    pub nu: f64,
    /// Prandtl number.
    pub pr: f64,
}

// (T_film K, k, nu, Pr): Incropera & DeWitt Table A.6 (saturated water) and A.4 (air, 1 atm).
const WATER: [(f64, f64, f64, f64); 8] = [
    (300.0, 0.613, 0.858e-6, 5.83),
    (310.0, 0.628, 0.700e-6, 4.62),
    (320.0, 0.640, 0.583e-6, 3.77),
    (330.0, 0.650, 0.497e-6, 3.15),
    (340.0, 0.660, 0.429e-6, 2.66),
    (350.0, 0.668, 0.375e-6, 2.29),
    (360.0, 0.674, 0.335e-6, 2.02),
    (373.0, 0.680, 0.291e-6, 1.76),
];
const AIR: [(f64, f64, f64, f64); 5] = [
    (300.0, 0.0263, 15.89e-6, 0.707),
    (350.0, 0.0300, 20.92e-6, 0.700),
    (400.0, 0.0338, 26.41e-6, 0.690),
    (450.0, 0.0373, 32.39e-6, 0.686),
    (500.0, 0.0407, 38.79e-6, 0.684),
];

fn interp(tab: &[(f64, f64, f64, f64)], t: f64) -> Props {
    let t = t.clamp(tab[0].0, tab[tab.len() - 1].0);
    let k = tab.partition_point(|r| r.0 <= t).clamp(1, tab.len() - 1);
    let (a, b) = (tab[k - 1], tab[k]);
    let w = (t - a.0) / (b.0 - a.0);
    Props { k: a.1 + w * (b.1 - a.1), nu: a.2 + w * (b.2 - a.2), pr: a.3 + w * (b.3 - a.3) }
}

impl Fluid {
    /// Properties at film temperature `t_film_k` (kelvin), clamped to the table.
    pub fn props(self, t_film_k: f64) -> Props {
        match self {
            Fluid::Air => interp(&AIR, t_film_k),
            Fluid::Water => interp(&WATER, t_film_k),
        }
    }
}

/// Churchill-Bernstein Nusselt number for cross-flow over a cylinder (Re Pr > 0.2).
pub fn nu_churchill_bernstein(re: f64, pr: f64) -> f64 {
    0.3 + 0.62 * re.sqrt() * pr.cbrt() / (1.0 + (0.4 / pr).powf(2.0 / 3.0)).powf(0.25) * (1.0 + (re / 282_000.0).powf(5.0 / 8.0)).powf(0.8)
}

/// Churchill-Chu Nusselt number for free convection from a horizontal cylinder.
pub fn nu_churchill_chu(ra: f64, pr: f64) -> f64 {
    let t = 0.60 + 0.387 * ra.max(0.0).powf(1.0 / 6.0) / (1.0 + (0.559 / pr).powf(9.0 / 16.0)).powf(8.0 / 27.0);
    t * t
}

/// How the film coefficient is computed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Convection {
    /// Fluid.
    pub fluid: Fluid,
    /// Flow speed (m/s); 0 means free convection (still fluid).
    pub speed: f64,
    /// Multiplier on the correlation (1 for the physics presets; the paper-matched presets
    /// scale the correlation so it reproduces Table 1's alpha at the reference film).
    pub factor: f64,
    /// Emissivity for radiation (air only; 0 to disable).
    pub emissivity: f64,
}

impl Convection {
    /// Film coefficient h (W/m^2 K) of a wire of diameter `d` at `t_wire` in fluid at `t_inf` (deg C),
    /// including the linearised radiation coefficient in air.
    pub fn h(&self, d: f64, t_wire: f64, t_inf: f64) -> f64 {
        let (tw, ti) = (t_wire + 273.15, t_inf + 273.15);
        let film = 0.5 * (tw + ti);
        let p = self.fluid.props(film);
        let nu = if self.speed > 0.0 {
            nu_churchill_bernstein(self.speed * d / p.nu, p.pr)
        } else {
            // Rayleigh number with beta = 1/T_film (ideal gas; for water a rough stand-in)
            let dt = (tw - ti).abs().max(1e-3);
            let alpha_th = p.nu / p.pr;
            let ra = G * (1.0 / film) * dt * d * d * d / (p.nu * alpha_th);
            nu_churchill_chu(ra, p.pr)
        };
        let h_conv = nu * p.k / d;
        let h_rad = if self.fluid == Fluid::Air && self.emissivity > 0.0 {
            self.emissivity * SIGMA_SB * (tw * tw + ti * ti) * (tw + ti)
        } else {
            0.0
        };
        self.factor * h_conv + h_rad
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn water_at_0347_matches_the_note() {
        // docs/plant.md section 5: 19 900 W/m^2K at a 310-K film for d = 0.508 mm
        let c = Convection { fluid: Fluid::Water, speed: 0.347, factor: 1.0, emissivity: 0.0 };
        // a wire at 40 C in 20 C water has a 303 K film; use 54.7/20 for 310 K
        let h = c.h(0.508e-3, 53.7, 20.0);
        assert!((h - 19_900.0).abs() < 300.0, "{h}");
    }

    #[test]
    fn still_air_with_radiation_is_in_the_notes_band() {
        let c = Convection { fluid: Fluid::Air, speed: 0.0, factor: 1.0, emissivity: 0.5 };
        for dt in [20.0, 40.0, 60.0] {
            let h = c.h(0.508e-3, 20.0 + dt, 20.0);
            assert!((38.0..=52.0).contains(&h), "dT {dt}: h {h}");
        }
    }

    #[test]
    fn table_matches_the_correlation() {
        let c = Convection { fluid: Fluid::Water, speed: 0.415, factor: 1.0, emissivity: 0.0 };
        let t = HTable::new(c, 0.508e-3, 20.0);
        for k in 0..400 {
            let tw = 20.0 + k as f64 * 0.37;
            let (a, b) = (t.at(tw), c.h(0.508e-3, tw, 20.0));
            assert!((a - b).abs() < 1e-4 * b, "{tw}: {a} vs {b}");
        }
    }

    #[test]
    fn forced_air_at_8_mps_is_vortex_cooling() {
        let c = Convection { fluid: Fluid::Air, speed: 8.0, factor: 1.0, emissivity: 0.0 };
        let h = c.h(0.508e-3, 40.0, 20.0);
        assert!((390.0..=450.0).contains(&h), "{h}");
    }
}

/// A tabulated film coefficient h(T_wire) for one wire diameter and ambient temperature:
/// the correlations cost a dozen `powf` calls, the sub-stepped rig needs h twice per step.
/// Linear interpolation at 0.25 K spacing is far inside the correlations' own accuracy.
#[derive(Debug, Clone)]
pub struct HTable {
    t0: f64,
    inv_step: f64,
    h: Vec<f64>,
    model: Convection,
    d: f64,
    t_inf: f64,
}

impl HTable {
    const STEP: f64 = 0.25;
    /// Tabulate from `t_inf - 20` to `t_inf + 480` K.
    pub fn new(model: Convection, d: f64, t_inf: f64) -> Self {
        let t0 = t_inf - 20.0;
        let n = (500.0 / Self::STEP) as usize + 1;
        let h = (0..n).map(|k| model.h(d, t0 + k as f64 * Self::STEP, t_inf)).collect();
        HTable { t0, inv_step: 1.0 / Self::STEP, h, model, d, t_inf }
    }
    /// The cooling model and ambient temperature (deg C) it tabulates.
    pub fn surroundings(&self) -> (Convection, f64) {
        (self.model, self.t_inf)
    }
    /// h at wire temperature `t` (deg C); outside the table, the correlation itself.
    #[inline]
    pub fn at(&self, t: f64) -> f64 {
        let x = (t - self.t0) * self.inv_step;
        if x >= 0.0 && x < (self.h.len() - 1) as f64 {
            let k = x as usize;
            let w = x - k as f64;
            self.h[k] + w * (self.h[k + 1] - self.h[k])
        } else {
            self.model.h(self.d, t, self.t_inf)
        }
    }
}
