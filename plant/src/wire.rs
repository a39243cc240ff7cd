//! One NiTi wire against a bias spring through a x4 lever (docs/plant.md sections 2, 3, 8).
//!
//! State: specific enthalpy `e = c T - H xi` (J/kg), martensite fraction `xi`, effective
//! temperature `x = T - sigma/C`, and the reversal references `(xi_rA, x_rA)`, `(xi_rM, x_rM)`.
//! Each step integrates `rho A L de/dt = i^2 R - h pi d L (T - T_inf) - eps sigma_SB pi d L (T^4 - T_inf^4)`
//! explicitly, then solves `c (x + sigma(xi(x))/C) - H xi(x) = e` for `x` by a bracketed
//! monotone root-solve, with `xi(x)` from the reversal-memory Liang-Rogers kinetics and
//! `sigma(xi)` from the closed-form force balance. That keeps latent heat and the
//! stress-temperature coupling energy-consistent at any step size.

use crate::convection::{Convection, HTable};
use serde::{Deserialize, Serialize};

/// Physical parameters of a wire and its load. Every key has its default (the 0.508 mm
/// Flexinol LT wire), so `[rig.wire]` names only what differs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WireParams {
    /// Diameter (m).
    pub d: f64,
    /// Austenite (reference) length (m).
    pub l_a: f64,
    /// Density (kg/m^3).
    pub rho: f64,
    /// Specific heat (J/kg K).
    pub c: f64,
    /// Latent heat (J/kg), released on A -> M.
    pub latent: f64,
    /// Resistivity, martensite (ohm m).
    pub rho_m: f64,
    /// Resistivity, austenite (ohm m).
    pub rho_a: f64,
    /// Zero-stress transformation temperatures (deg C).
    pub m_f: f64,
    /// Martensite start.
    pub m_s: f64,
    /// Austenite start.
    pub a_s: f64,
    /// Austenite finish.
    pub a_f: f64,
    /// Stress influence coefficient C_A = C_M (Pa/K).
    pub c_stress: f64,
    /// Young's modulus, austenite (Pa).
    pub e_a: f64,
    /// Young's modulus, martensite (Pa).
    pub e_m: f64,
    /// Maximum recoverable strain.
    pub eps_l: f64,
    /// Lever ratio.
    pub lever: f64,
    /// Bias spring rate at the long arm (N/m).
    pub k_spring: f64,
    /// Wire stress at full martensite from the preload (spring + pot string) (Pa).
    pub sigma0: f64,
    /// Lead resistance (ohm).
    pub r_lead: f64,
}

impl Default for WireParams {
    /// docs/plant.md section 4: Flexinol LT 0.020 in with transformation bands fitted to a
    /// measured LT wire (section 4.2).
    fn default() -> Self {
        WireParams {
            d: 0.508e-3,
            l_a: 0.200,
            rho: 6450.0,
            c: 837.0,
            latent: 24.2e3,
            rho_m: 80e-8,
            rho_a: 100e-8,
            m_f: 34.0,
            m_s: 66.0,
            a_s: 53.0,
            a_f: 93.0,
            c_stress: 8.0e6,
            e_a: 75e9,
            e_m: 28e9,
            eps_l: 0.04,
            lever: 4.0,
            k_spring: 80.0,
            sigma0: 70e6,
            r_lead: 0.05,
        }
    }
}

impl WireParams {
    /// These parameters with the datasheet's Flexinol LT table (M_f/M_s/A_s/A_f =
    /// 42/52/68/78 C) shifted by `shift` K as zero-stress values, with the stress rate used
    /// with it (10.3 MPa/K): the wide-band rig's narrow, separated bands
    /// (docs/plant.md section 4.2).
    pub fn with_lt_table(self, shift: f64) -> Self {
        WireParams { m_f: 42.0 + shift, m_s: 52.0 + shift, a_s: 68.0 + shift, a_f: 78.0 + shift, c_stress: 10.3e6, ..self }
    }

    /// Cross-section (m^2).
    pub fn area(&self) -> f64 {
        std::f64::consts::PI * self.d * self.d / 4.0
    }
    /// Mass (kg).
    pub fn mass(&self) -> f64 {
        self.rho * self.area() * self.l_a
    }
    /// Martensite length at preload (m).
    pub fn l_m(&self) -> f64 {
        self.l_a * (1.0 + self.eps_l + self.sigma0 / self.e_m)
    }
    /// Wire stress for fraction `xi` (closed-form quasi-static force balance).
    pub fn sigma(&self, xi: f64) -> f64 {
        let a = self.area();
        let kk = self.lever * self.lever * self.k_spring;
        let f0 = self.sigma0 * a;
        let e = self.e_a + xi * (self.e_m - self.e_a);
        (f0 + kk * (self.l_m() - self.l_a * (1.0 + self.eps_l * xi))) / (a + kk * self.l_a / e)
    }
    /// Wire length for fraction `xi` at stress `sigma`.
    pub fn length(&self, xi: f64, sigma: f64) -> f64 {
        let e = self.e_a + xi * (self.e_m - self.e_a);
        self.l_a * (1.0 + sigma / e + self.eps_l * xi)
    }
    /// Displacement at the pot (m): lever x wire contraction from the martensite length.
    pub fn displacement(&self, len: f64) -> f64 {
        self.lever * (self.l_m() - len)
    }
    /// Wire resistance (ohm) for fraction `xi` and length `len` (volume conserving: R ~ L^2).
    pub fn resistance(&self, xi: f64, len: f64) -> f64 {
        let rho_e = xi * self.rho_m + (1.0 - xi) * self.rho_a;
        rho_e * len * len / (self.area() * self.l_a)
    }
    /// Martensite remaining on heating from full martensite at effective temperature x.
    fn f_a(&self, x: f64) -> f64 {
        if x <= self.a_s {
            1.0
        } else if x >= self.a_f {
            0.0
        } else {
            0.5 * (1.0 + (std::f64::consts::PI * (x - self.a_s) / (self.a_f - self.a_s)).cos())
        }
    }
    /// Austenite remaining on cooling from full austenite at effective temperature x.
    fn g_m(&self, x: f64) -> f64 {
        if x >= self.m_s {
            1.0
        } else if x <= self.m_f {
            0.0
        } else {
            0.5 * (1.0 - (std::f64::consts::PI * (x - self.m_f) / (self.m_s - self.m_f)).cos())
        }
    }
    /// Check physical sanity; names the first bad field.
    pub fn validate(&self) -> Result<(), &'static str> {
        let pos = [
            ("d", self.d),
            ("l_a", self.l_a),
            ("rho", self.rho),
            ("c", self.c),
            ("rho_m", self.rho_m),
            ("rho_a", self.rho_a),
            ("c_stress", self.c_stress),
            ("e_a", self.e_a),
            ("e_m", self.e_m),
            ("eps_l", self.eps_l),
            ("lever", self.lever),
            ("sigma0", self.sigma0),
        ];
        for (n, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(n);
            }
        }
        for (n, v) in [("latent", self.latent), ("k_spring", self.k_spring), ("r_lead", self.r_lead)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(n);
            }
        }
        let ordered = self.m_f < self.m_s && self.a_s < self.a_f && self.m_f < self.a_s && self.m_s < self.a_f;
        if !ordered || self.m_s + self.m_f >= self.a_s + self.a_f || !self.a_f.is_finite() || !self.m_f.is_finite() {
            return Err("transformation temperatures (need m_f < m_s, a_s < a_f, m_f < a_s, m_s < a_f and the cooling band centred below the heating band)");
        }
        Ok(())
    }
}

/// The wire's state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WireState {
    /// Specific enthalpy c T - H xi (J/kg).
    pub e: f64,
    /// Martensite fraction.
    pub xi: f64,
    /// Effective temperature T - sigma/C (deg C).
    pub x: f64,
    /// True temperature (deg C).
    pub t: f64,
    /// Stress (Pa).
    pub sigma: f64,
    /// Length (m).
    pub len: f64,
    /// Martensite fraction at the start of the current heating branch.
    pub xi_ra: f64,
    /// Effective temperature there.
    pub x_ra: f64,
    /// Martensite fraction at the start of the current cooling branch.
    pub xi_rm: f64,
    /// Effective temperature there.
    pub x_rm: f64,
    /// Energy delivered (J): integral of Joule heating minus losses (for the energy audit).
    pub energy_in: f64,
    /// Joule heat delivered (J).
    pub joule: f64,
}

/// A wire: parameters, cooling, state.
#[derive(Debug, Clone)]
pub struct Wire {
    /// Parameters.
    pub p: WireParams,
    /// Cooling.
    pub cooling: Convection,
    /// Ambient temperature (deg C).
    pub t_inf: f64,
    /// State.
    pub s: WireState,
    // cached constants
    h_table: HTable,
    mass: f64,
    perimeter_len: f64,
}

impl Wire {
    /// A wire in full martensite at ambient temperature.
    pub fn new(p: WireParams, cooling: Convection, t_inf: f64) -> Self {
        let xi = 1.0;
        let sigma = p.sigma(xi);
        let t = t_inf;
        let x = t - sigma / p.c_stress;
        let len = p.length(xi, sigma);
        let s = WireState {
            e: p.c * t - p.latent * xi,
            xi,
            x,
            t,
            sigma,
            len,
            xi_ra: 1.0,
            x_ra: x,
            xi_rm: 1.0,
            x_rm: x,
            energy_in: 0.0,
            joule: 0.0,
        };
        Wire {
            p,
            cooling,
            t_inf,
            s,
            h_table: HTable::new(cooling, p.d, t_inf),
            mass: p.mass(),
            perimeter_len: std::f64::consts::PI * p.d * p.l_a,
        }
    }

    /// Current resistance of the wire alone (ohm).
    pub fn resistance(&self) -> f64 {
        self.p.resistance(self.s.xi, self.s.len)
    }

    /// Displacement at the pot (m).
    pub fn displacement(&self) -> f64 {
        self.p.displacement(self.s.len)
    }

    /// Film coefficient at the current state.
    pub fn h(&self) -> f64 {
        self.h_table.at(self.s.t)
    }

    /// Heat loss (W) at the current state.
    pub fn heat_loss(&self) -> f64 {
        // radiation is part of h, linearised exactly: h_r (T - T_inf) = eps sigma (T^4 - T_inf^4)
        self.h() * self.perimeter_len * (self.s.t - self.t_inf)
    }

    fn residual(&self, x: f64, xi: f64) -> f64 {
        self.p.c * (x + self.p.sigma(xi) / self.p.c_stress) - self.p.latent * xi - self.s.e
    }

    /// Advance by `dt` with current `i` (A) through the wire: Heun's method on the enthalpy
    /// (second order, so halving the step moves the stroke by well under 0.1 %), each stage
    /// followed by the exact state solve; the reversal memory is only updated by the final one.
    pub fn step(&mut self, i: f64, dt: f64) {
        self.step_ramp(i, i, dt)
    }

    /// As [`Wire::step`] with the current going from `i0` to `i1` over the step (the supply's
    /// output at the step's start and end), so the supply's own motion costs no accuracy.
    pub fn step_ramp(&mut self, i0: f64, i: f64, dt: f64) {
        let p_in1 = i0 * i0 * self.resistance();
        let p_out1 = self.heat_loss();
        let saved = self.s;
        self.s.e += dt * (p_in1 - p_out1) / self.mass;
        self.solve();
        let p_in2 = i * i * self.resistance();
        let p_out2 = self.heat_loss();
        self.s = saved;
        let p_in = 0.5 * (p_in1 + p_in2);
        let de = dt * (p_in - 0.5 * (p_out1 + p_out2));
        self.s.energy_in += de;
        self.s.joule += dt * p_in;
        self.s.e += de / self.mass;
        self.solve();
    }

    /// Set the enthalpy directly (tests) and re-solve the state.
    pub fn set_enthalpy(&mut self, e: f64) {
        self.s.e = e;
        self.solve();
    }

    fn solve(&mut self) {
        let p = self.p;
        let xi0 = self.s.xi;
        let x_old = self.s.x;
        // With xi unchanged the state is explicit.
        let x0 = (self.s.e + p.latent * xi0) / p.c - p.sigma(xi0) / p.c_stress;
        let heating = x0 > x_old;
        // Each branch is the major curve scaled through the point where the branch began
        // (docs/plant.md section 2): with separated bands the divisor is 1 and this is the
        // Liang-Rogers branch; with overlapping bands it keeps the branch continuous.
        let f_ra = p.f_a(self.s.x_ra).max(1e-12);
        let g_rm = p.g_m(self.s.x_rm).max(1e-12);
        let xi_of = |x: f64| -> f64 {
            if heating {
                xi0.min(self.s.xi_ra * (p.f_a(x) / f_ra).min(1.0))
            } else {
                xi0.max(1.0 - (1.0 - self.s.xi_rm) * (p.g_m(x) / g_rm).min(1.0))
            }
        };
        let (x, xi) = if xi_of(x0) == xi0 {
            (x0, xi0)
        } else {
            // bracket [x_old, x0] (heating) or [x0, x_old] (cooling); f increasing in x
            let (mut lo, mut hi) = if heating { (x_old, x0) } else { (x0, x_old) };
            let mut f_lo = self.residual(lo, xi_of(lo));
            let mut f_hi = self.residual(hi, xi_of(hi));
            let mut side = 0i8;
            let mut x = 0.5 * (lo + hi);
            for _ in 0..100 {
                // Illinois regula falsi, falls back to bisection on a degenerate secant
                x = if f_hi - f_lo > 0.0 { lo - f_lo * (hi - lo) / (f_hi - f_lo) } else { 0.5 * (lo + hi) };
                if !(x > lo && x < hi) {
                    x = 0.5 * (lo + hi);
                }
                let f = self.residual(x, xi_of(x));
                if f.abs() < 1e-7 || hi - lo < 1e-11 {
                    break;
                }
                if f < 0.0 {
                    lo = x;
                    f_lo = f;
                    if side == -1 {
                        f_hi *= 0.5;
                    }
                    side = -1;
                } else {
                    hi = x;
                    f_hi = f;
                    if side == 1 {
                        f_lo *= 0.5;
                    }
                    side = 1;
                }
            }
            (x, xi_of(x))
        };
        if xi != xi0 {
            if heating {
                self.s.xi_rm = xi;
                self.s.x_rm = x;
            } else {
                self.s.xi_ra = xi;
                self.s.x_ra = x;
            }
        }
        self.s.xi = xi;
        self.s.x = x;
        self.s.sigma = p.sigma(xi);
        self.s.t = x + self.s.sigma / p.c_stress;
        self.s.len = p.length(xi, self.s.sigma);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::convection::Fluid;

    fn water(speed: f64, factor: f64) -> Convection {
        Convection { fluid: Fluid::Water, speed, factor, emissivity: 0.0 }
    }

    #[test]
    fn preload_and_stroke_match_the_note() {
        let p = WireParams::default();
        assert!((p.sigma(1.0) - 70e6).abs() < 1.0);
        let s_a = p.sigma(0.0);
        assert!((s_a - 121.6e6).abs() < 0.5e6, "{s_a}");
        let stroke = p.displacement(p.length(0.0, s_a)) - p.displacement(p.length(1.0, p.sigma(1.0)));
        assert!((stroke - 0.0327).abs() < 0.0005, "{stroke}");
    }

    #[test]
    fn energy_balance_closes_to_round_off_through_the_transformation() {
        let mut w = Wire::new(WireParams::default(), water(0.347, 1.0), 20.0);
        let e0 = w.mass * (w.p.c * w.s.t - w.p.latent * w.s.xi);
        let dt = 2e-4;
        for k in 0..20_000 {
            let i = if k < 5_000 {
                28.0
            } else if k < 10_000 {
                0.0
            } else if k < 12_000 {
                25.0
            } else {
                3.0
            };
            w.step(i, dt);
            // state consistent with the integrated enthalpy at every step
            let e_state = w.p.c * w.s.t - w.p.latent * w.s.xi;
            assert!((e_state - w.s.e).abs() < 1e-6, "step {k}: {e_state} vs {}", w.s.e);
        }
        let e1 = w.mass * (w.p.c * w.s.t - w.p.latent * w.s.xi);
        assert!(((e1 - e0) - w.s.energy_in).abs() < 1e-6 * w.s.joule, "{} vs {}", e1 - e0, w.s.energy_in);
    }

    fn adiabatic_heating_rates(p: WireParams) -> (f64, f64, Wire) {
        let mut w = Wire::new(p, Convection { factor: 0.0, ..water(0.0, 0.0) }, 20.0);
        let dt = 1e-4;
        let (mut t_out, mut n_out, mut t_in, mut n_in) = (0.0, 0, 0.0, 0);
        for _ in 0..10_000_000 {
            if w.s.t >= 120.0 {
                break;
            }
            let t0 = w.s.t;
            let xi0 = w.s.xi;
            w.step(10.0, dt);
            let rate = (w.s.t - t0) / dt;
            if xi0 == 1.0 && w.s.xi == 1.0 {
                t_out += rate;
                n_out += 1;
            } else if (0.2..0.8).contains(&w.s.xi) {
                t_in += rate;
                n_in += 1;
            }
        }
        let (r_out, r_in) = (t_out / n_out as f64, t_in / n_in as f64);
        (r_out, r_in, w)
    }

    #[test]
    fn latent_heat_stalls_the_temperature_inside_the_band() {
        // adiabatic (no cooling), constant current: outside the band T rises at P/(m c);
        // inside it the apparent heat capacity c + H |dxi/dT| slows it: H/c = 28.9 K spread
        // over the measured ~40 K band is about 1.7 c, over the datasheet's 10 K band about 4 c
        let (r_out, r_in, w) = adiabatic_heating_rates(WireParams::default());
        assert!(r_in < 0.7 * r_out && r_in > 0.4 * r_out, "measured bands: in band {r_in} K/s, outside {r_out} K/s");
        let (r_out_n, r_in_n, _) = adiabatic_heating_rates(WireParams::default().with_lt_table(0.0));
        assert!(r_in_n < 0.5 * r_out_n, "datasheet bands: in band {r_in_n} K/s, outside {r_out_n} K/s");
        // and the total energy is sensible heat plus latent heat
        let e = w.s.joule / w.mass;
        let expected = w.p.c * (w.s.t - 20.0) + w.p.latent;
        assert!((e - expected).abs() < 1e-6 * expected, "{e} vs {expected}");
    }

    /// Heat to half transformation, then cool at 0 A in small steps: the temperature drop
    /// before the fraction has moved back by 0.001, and the largest change of the fraction in
    /// one step after the reversal.
    fn dead_band_after_reversal(p: WireParams) -> (f64, f64) {
        let mut w = Wire::new(p, water(0.347, 1.0), 20.0);
        let dt = 2e-4;
        for _ in 0..100_000 {
            if w.s.xi <= 0.5 {
                break;
            }
            w.step(28.0, dt);
        }
        let (xi_rev, t_rev) = (w.s.xi, w.s.t);
        let mut biggest = 0.0f64;
        let mut drop = f64::NAN;
        for _ in 0..20_000 {
            let xi0 = w.s.xi;
            w.step(0.0, 2e-5);
            biggest = biggest.max((w.s.xi - xi0).abs());
            if drop.is_nan() && w.s.xi > xi_rev + 1e-3 {
                drop = t_rev - w.s.t;
            }
        }
        assert!(w.s.xi > 0.999, "cooling fully brings martensite back: {}", w.s.xi);
        (drop, biggest)
    }

    #[test]
    fn after_a_reversal_the_wire_moves_back_once_the_temperature_reaches_the_other_band() {
        // measured bands overlap: from half transformation (x = 73 C on heating) the cooling
        // band (top 66 C) is 7 K away, plus the stress's part; the datasheet's bands leave the
        // whole gap (73 -> 52 C)
        let (measured, jump) = dead_band_after_reversal(WireParams::default());
        assert!((4.0..=12.0).contains(&measured), "measured: {measured} K");
        assert!(jump < 2e-3, "the branch is continuous at the reversal: {jump}");
        let (datasheet, _) = dead_band_after_reversal(WireParams::default().with_lt_table(0.0));
        assert!(datasheet > 18.0 && datasheet > 2.0 * measured, "datasheet: {datasheet} K");
    }

    #[test]
    fn transformation_temperatures_shift_with_stress() {
        // a stiffer spring means more stress in austenite and a later finish
        let soft = WireParams { k_spring: 10.0, ..WireParams::default() };
        let stiff = WireParams { k_spring: 300.0, ..WireParams::default() };
        let finish = |p: WireParams| {
            let mut w = Wire::new(p, water(0.0, 0.0), 20.0); // adiabatic: every current finishes
            for _ in 0..1_000_000 {
                if w.s.xi <= 0.01 {
                    break;
                }
                w.step(5.0, 1e-4);
            }
            assert!(w.s.xi <= 0.01);
            w.s.t
        };
        assert!(finish(stiff) > finish(soft) + 5.0);
    }

    #[test]
    fn still_air_steady_state_follows_the_lumped_balance() {
        // 2 A held continuously in still air overheats to ~260 C (docs/plant.md section 8)
        let air = Convection { fluid: Fluid::Air, speed: 0.0, factor: 1.0, emissivity: 0.5 };
        let mut w = Wire::new(WireParams::default(), air, 20.0);
        for _ in 0..(300.0 / 0.01) as usize {
            w.step(2.0, 0.01);
        }
        assert!((200.0..=320.0).contains(&w.s.t), "{}", w.s.t);
    }
}
