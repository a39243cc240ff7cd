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
    /// Width of the local hysteresis (K): with it set, the kinetics keep every reversal
    /// point (return-point memory, minor loops close where they began) and a branch leaves
    /// its reversal point flat, reaching half the major curve's slope this many kelvin after
    /// the reversal and all of it at twice that; unset, the scaled-branch kinetics without
    /// memory (the wide-band rig). The rig's model sets it when the config does not
    /// (docs/plant.md section 2).
    pub local_hysteresis_k: Option<f64>,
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
            local_hysteresis_k: None,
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
    /// The major curve's value at `x` in the given direction: martensite left on heating
    /// (`F_A`), austenite left on cooling (`G_M`).
    fn major(&self, heating: bool, x: f64) -> f64 {
        if heating {
            self.f_a(x)
        } else {
            self.g_m(x)
        }
    }

    /// The branch leaving `o` (x, xi) in the given direction towards the far end of the
    /// major curve: the major curve scaled through `o`, entered over `2 w` kelvin (half way
    /// at `w`). `at_o` is [`WireParams::major`] at `o`.
    fn open_branch(&self, o: (f64, f64), at_o: f64, heating: bool, w: f64, x: f64) -> f64 {
        let scaled = if at_o <= 1e-12 {
            o.1
        } else if heating {
            o.1 * (self.f_a(x) / at_o).min(1.0)
        } else {
            1.0 - (1.0 - o.1) * (self.g_m(x) / at_o).min(1.0)
        };
        o.1 + smoothstep((x - o.0).abs() / (2.0 * w)) * (scaled - o.1)
    }

    /// What a solve computes once of the open reversal points: the major curve at the last
    /// one, and how far its branch would move by the reversal before it had it no target.
    pub fn top(&self, open: &[(f64, f64)], heating: bool, w: f64) -> (f64, f64) {
        match open {
            [.., t, o] => {
                let at_o = self.major(heating, o.0);
                (at_o, self.open_branch(*o, at_o, heating, w, t.0) - o.1)
            }
            [o] => (self.major(heating, o.0), 0.0),
            [] => (0.0, 0.0),
        }
    }

    /// Return-point memory kinetics (docs/plant.md section 2): the fraction at effective
    /// temperature `x` on the branch in the given direction, given the open reversal points
    /// (oldest first; the last began the current branch). A branch heads back to the
    /// reversal before its own and closes the minor loop exactly there; past it both points
    /// are forgotten and the branch they interrupted continues. Returns the fraction and how
    /// many reversal points stay open. `top` is [`WireParams::top`] of the same points.
    pub fn branch(&self, open: &[(f64, f64)], heating: bool, w: f64, top: (f64, f64), x: f64) -> (f64, usize) {
        let mut n = open.len();
        let beyond = |a: f64, b: f64| if heating { a >= b } else { a <= b };
        while n >= 2 && beyond(x, open[n - 2].0) {
            n -= 2;
        }
        let xi = self.branch_from(open, n, Some(top), heating, w, x);
        // where a loop closed, the interrupted branch goes on from the closing point: with
        // every reversal remembered it passes through it, but a memory that had to forget a
        // loop can leave the closing point off it, and the wire must not jump there
        if n < open.len() {
            let t = open[n];
            let on_parent = self.branch_from(open, n, None, heating, w, t.0);
            if (on_parent - t.1).abs() > 1e-6 {
                let mut re: [(f64, f64); 2] = [(0.0, 0.0); 2];
                let k = if n >= 2 {
                    re = [open[n - 2], t];
                    2
                } else {
                    re[0] = t;
                    1
                };
                return (self.branch_from(&re[..k], k, None, heating, w, x).clamp(0.0, 1.0), n);
            }
        }
        (xi.clamp(0.0, 1.0), n)
    }

    /// The fraction at `x` on the branch of the first `n` open reversal points (`top` of all
    /// of `open` when `n` is all of them, else computed).
    fn branch_from(&self, open: &[(f64, f64)], n: usize, top: Option<(f64, f64)>, heating: bool, w: f64, x: f64) -> f64 {
        if n == 0 {
            // on a major curve
            if heating {
                self.f_a(x)
            } else {
                1.0 - self.g_m(x)
            }
        } else {
            let o = open[n - 1];
            let (at_o, landing) = match top {
                Some(t) if n == open.len() => t,
                _ => self.top(&open[..n], heating, w),
            };
            let free = self.open_branch(o, at_o, heating, w, x);
            if n >= 2 {
                // head for the earlier reversal t: the open branch's shape, scaled to land on t
                let t = open[n - 2];
                let (u, d) = (free - o.1, t.1 - o.1);
                if landing.abs() > 1e-12 {
                    o.1 + d * (u / landing).clamp(0.0, 1.0)
                } else {
                    o.1 + d * smoothstep((x - o.0) / (t.0 - o.0))
                }
            } else {
                free
            }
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
        if let Some(w) = self.local_hysteresis_k {
            if !(w.is_finite() && w > 0.0 && w < 50.0) {
                return Err("local_hysteresis_k");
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

/// Reversal points the return-point memory keeps; deeper nesting forgets the innermost loop
/// under each new reversal (a converging oscillation nests loops that never close, so a rig
/// does reach it: 53 times over four of the issue cases' runs).
pub const MAX_REVERSALS: usize = 16;

/// `s` in [0, 1] -> a flat start and a flat arrival.
fn smoothstep(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// The next point of the state solve's bracketed root search in `(lo, hi)`: inverse
/// quadratic interpolation through the last three points once there are three and it lands
/// inside the bracket (the residual is smooth, so nearly every solve then meets its tolerance
/// on the second iteration, where regula falsi took two to four), else regula falsi on the
/// ends' weights, else bisection.
fn next_iterate(lo: f64, hi: f64, w_lo: f64, w_hi: f64, last: &[(f64, f64); 3]) -> f64 {
    let [(xa, fa), (xb, fb), (xc, fc)] = *last;
    // NaN placeholders fail every comparison, so the first iteration skips this
    if fa != fb && fa != fc && fb != fc {
        let q = xa * fb * fc / ((fa - fb) * (fa - fc)) + xb * fa * fc / ((fb - fa) * (fb - fc)) + xc * fa * fb / ((fc - fa) * (fc - fb));
        if q > lo && q < hi {
            return q;
        }
    }
    let x = if w_hi - w_lo > 0.0 { lo - w_lo * (hi - lo) / (w_hi - w_lo) } else { 0.5 * (lo + hi) };
    if x > lo && x < hi {
        x
    } else {
        0.5 * (lo + hi)
    }
}

/// The Anderson-Bjorck factor for the weight of a bracket end kept while the other end moved
/// from residual `f_prev` to `f` (same sign): how much the residual shrank, or a half when it
/// did not.
fn anderson_bjorck(f: f64, f_prev: f64) -> f64 {
    let m = 1.0 - f / f_prev;
    if m > 0.0 {
        m
    } else {
        0.5
    }
}

/// The state solve's tolerance on the residual of `c (x + sigma/C) - H xi = e` (J/kg): about
/// 1e-10 K, so the state matches its enthalpy to round-off (the energy audit's 1e-6).
const STATE_TOL: f64 = 1e-7;

/// The tolerance of Heun's predictor solve (J/kg), about 1e-6 K: its state only gives the
/// step's end power, where an error of this size moves the step's energy by parts in 1e11 of
/// the step, far below the method's own error, and the predictor's solve then stops after
/// its first iteration on most steps.
const PREDICTOR_TOL: f64 = 1e-3;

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
    /// Return-point memory: the reversal points still open, oldest first, as (x, xi); the
    /// last is where the current branch began. A wire starts on the major heating curve and
    /// every reversal opens one point and every closed loop forgets two, so the current
    /// branch heats exactly when an even number is open.
    pub reversals: [(f64, f64); MAX_REVERSALS],
    /// How many of `reversals` are open.
    pub open: usize,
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
    top_memo: TopMemo,
}

/// [`WireParams::top`] of the last solve and what it was computed from. The open reversal
/// points change only at a reversal or a closed loop, so most solves (two per step) find it
/// here instead of spending two cosines on it (`cargo bench -p sma-plant --features bench`:
/// 2-6 % of a rig tick). Keyed by value, never invalidated, so no change of state or
/// parameters can leave it stale, and the solve's arithmetic is the same bit for bit.
#[derive(Debug, Clone, Copy)]
struct TopMemo {
    heating: bool,
    open: usize,
    last: [(f64, f64); 2],
    w: f64,
    temps: [f64; 4],
    top: (f64, f64),
}

impl TopMemo {
    const EMPTY: TopMemo = TopMemo { heating: false, open: usize::MAX, last: [(0.0, 0.0); 2], w: 0.0, temps: [0.0; 4], top: (0.0, 0.0) };

    /// `p.top(stack, heating, w)`, from the memo when its inputs are the same: `top` reads
    /// only the last two open points and the four transformation temperatures.
    fn top(&mut self, p: &WireParams, stack: &[(f64, f64)], heating: bool, w: f64) -> (f64, f64) {
        let n = stack.len();
        let last = [if n >= 2 { stack[n - 2] } else { (0.0, 0.0) }, if n >= 1 { stack[n - 1] } else { (0.0, 0.0) }];
        let temps = [p.a_s, p.a_f, p.m_s, p.m_f];
        if !(self.open == n && self.heating == heating && self.w == w && self.last == last && self.temps == temps) {
            *self = TopMemo { heating, open: n, last, w, temps, top: p.top(stack, heating, w) };
        }
        self.top
    }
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
            reversals: [(0.0, 0.0); MAX_REVERSALS],
            open: 0,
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
            top_memo: TopMemo::EMPTY,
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
        self.solve_to(PREDICTOR_TOL);
        let p_in2 = i * i * self.resistance();
        let p_out2 = self.heat_loss();
        self.s = saved;
        let p_in = 0.5 * (p_in1 + p_in2);
        let de = dt * (p_in - 0.5 * (p_out1 + p_out2));
        self.s.energy_in += de;
        self.s.joule += dt * p_in;
        self.s.e += de / self.mass;
        self.solve_to(STATE_TOL);
    }

    /// New surroundings (a change of medium or of its temperature), given as their film
    /// coefficient's table built beforehand (`HTable::new(cooling, d, t_inf)`, which
    /// carries the cooling and ambient): the tables change places, so the old one is handed
    /// back, not freed, and the step that applies the change neither allocates nor spends
    /// the table's two thousand evaluations. The wire's own state is untouched.
    pub fn swap_surroundings(&mut self, table: &mut HTable) {
        std::mem::swap(&mut self.h_table, table);
        (self.cooling, self.t_inf) = self.h_table.surroundings();
    }

    /// A new bias-spring preload (Pa). The wire's enthalpy, so its temperature, is kept; the
    /// stress and with it the transformation coordinate move (Clausius-Clapeyron), and the
    /// state is solved again, so a wire held mid-transformation transforms on the spot.
    pub fn set_preload(&mut self, sigma0: f64) {
        self.p.sigma0 = sigma0;
        self.solve();
    }

    /// All four transformation temperatures shift by `dk` (K), and with them every point the
    /// wire's memory holds: the alloy changed, not the wire's place on its loops.
    pub fn shift_temperatures(&mut self, dk: f64) {
        self.p.m_f += dk;
        self.p.m_s += dk;
        self.p.a_s += dk;
        self.p.a_f += dk;
        self.s.x_ra += dk;
        self.s.x_rm += dk;
        for r in &mut self.s.reversals[..self.s.open] {
            r.0 += dk;
        }
    }

    /// Set the enthalpy directly (tests) and re-solve the state.
    pub fn set_enthalpy(&mut self, e: f64) {
        self.s.e = e;
        self.solve();
    }

    fn solve(&mut self) {
        self.solve_to(STATE_TOL)
    }

    /// Solve the state for its enthalpy, to a residual below `tol` (J/kg).
    fn solve_to(&mut self, tol: f64) {
        let p = self.p;
        let xi0 = self.s.xi;
        let x_old = self.s.x;
        // With xi unchanged the state is explicit.
        let x0 = (self.s.e + p.latent * xi0) / p.c - p.sigma(xi0) / p.c_stress;
        let heating = x0 > x_old;
        let memory = p.local_hysteresis_k;
        if memory.is_some() && heating != self.s.open.is_multiple_of(2) && x0 != x_old {
            // a reversal: the current point opens the new branch
            if self.s.open == MAX_REVERSALS {
                // full: forget the innermost loop under the new reversal, which began at the
                // current point. Forgetting the outermost instead left the branches below it
                // anchored nowhere, and when the wire later wiped its inner loops out down to
                // there its martensite fraction jumped (0.04-0.12 in one step, 1.4 mm in a tick)
                self.s.open -= 2;
            }
            self.s.reversals[self.s.open] = (x_old, xi0);
            self.s.open += 1;
        }
        // Without memory each branch is the major curve scaled through the point where the
        // branch began (docs/plant.md section 2): with separated bands the divisor is 1 and
        // this is the Liang-Rogers branch; with overlapping bands it keeps the branch
        // continuous.
        let (f_ra, g_rm) = match memory {
            None => (p.f_a(self.s.x_ra).max(1e-12), p.g_m(self.s.x_rm).max(1e-12)),
            Some(_) => (1.0, 1.0),
        };
        let stack = &self.s.reversals[..self.s.open];
        let memo = &mut self.top_memo;
        let top = memory.map_or((0.0, 0.0), |w| memo.top(&p, stack, heating, w));
        // the fraction at x and how many reversal points stay open there; every evaluation
        // below is of this, and the one at the solution is kept rather than made again
        let branch_at = |x: f64| -> (f64, usize) {
            match memory {
                Some(w) => p.branch(stack, heating, w, top, x),
                None if heating => (xi0.min(self.s.xi_ra * (p.f_a(x) / f_ra).min(1.0)), self.s.open),
                None => (xi0.max(1.0 - (1.0 - self.s.xi_rm) * (p.g_m(x) / g_rm).min(1.0)), self.s.open),
            }
        };
        let at_x0 = branch_at(x0);
        let (x, (xi, still_open)) = if at_x0.0 == xi0 {
            (x0, (xi0, at_x0.1))
        } else {
            // bracket [x_old, x0] (heating) or [x0, x_old] (cooling); f increasing in x. The
            // state is on its branch, so the branch at x_old is the state's own fraction: a
            // reversal opens there, and a loop the step could close lies beyond x_old. Taking
            // it from the state spares one branch evaluation in four
            let at_old = (xi0, self.s.open);
            let (mut lo, mut hi, at_lo, at_hi) = if heating { (x_old, x0, at_old, at_x0) } else { (x0, x_old, at_x0, at_old) };
            let mut f_lo = self.residual(lo, at_lo.0);
            let mut f_hi = self.residual(hi, at_hi.0);
            // the last three points evaluated, oldest first; the first is a placeholder until
            // the first iteration has made three
            let mut last = [(f64::NAN, f64::NAN), (lo, f_lo), (hi, f_hi)];
            // the ends' weights: their residuals, scaled down while the other end moves
            let (mut w_lo, mut w_hi) = (f_lo, f_hi);
            let mut side = 0i8;
            let mut x = 0.5 * (lo + hi);
            // overwritten by the first of the (at least one) iterations
            let mut at = at_lo;
            for _ in 0..100 {
                x = next_iterate(lo, hi, w_lo, w_hi, &last);
                at = branch_at(x);
                let f = self.residual(x, at.0);
                if f.abs() < tol || hi - lo < 1e-11 {
                    break;
                }
                last = [last[1], last[2], (x, f)];
                // a retained end's weight falls by the Anderson-Bjorck factor, so regula falsi
                // does not creep up on the root from one side
                if f < 0.0 {
                    if side == -1 {
                        w_hi *= anderson_bjorck(f, f_lo);
                    }
                    (lo, f_lo, w_lo, side) = (x, f, f, -1);
                } else {
                    if side == 1 {
                        w_lo *= anderson_bjorck(f, f_hi);
                    }
                    (hi, f_hi, w_hi, side) = (x, f, f, 1);
                }
            }
            (x, at)
        };
        // loops closed on the way are forgotten (wiping-out)
        if let Some(w) = memory {
            let n = still_open;
            // a loop closed off the branch it interrupted (a forgotten loop in between):
            // that branch now begins at the closing point, as `branch` took it this step
            if n >= 1 && n < self.s.open {
                let t = self.s.reversals[n];
                let parent = &self.s.reversals[..n];
                if (p.branch_from(parent, n, None, heating, w, t.0) - t.1).abs() > 1e-6 {
                    self.s.reversals[n - 1] = t;
                }
            }
            self.s.open = n;
        }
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

    /// A wire with return-point memory, moved by its enthalpy alone (no current, no cooling)
    /// so its temperature goes exactly where a test sends it.
    fn memory_wire() -> Wire {
        let p = WireParams { local_hysteresis_k: Some(6.0), ..WireParams::default() };
        Wire::new(p, Convection { factor: 0.0, ..water(0.0, 0.0) }, 20.0)
    }

    /// Move the wire's effective temperature to `x` in 0.01 K steps of enthalpy.
    fn drive_to(w: &mut Wire, x: f64) {
        for _ in 0..1_000_000 {
            let gap = x - w.s.x;
            if gap.abs() < 0.01 {
                return;
            }
            let e = w.s.e + w.p.c * 0.01 * gap.signum();
            w.set_enthalpy(e);
        }
        panic!("could not reach x = {x}");
    }

    #[test]
    fn the_solves_next_point_stays_in_its_bracket_and_interpolates_once_it_has_three() {
        // first iteration (placeholder point): the secant of the ends
        let first = [(f64::NAN, f64::NAN), (0.0, -1.0), (2.0, 1.0)];
        assert_eq!(next_iterate(0.0, 2.0, -1.0, 1.0, &first), 1.0);
        // degenerate weights: bisection
        assert_eq!(next_iterate(0.0, 2.0, 1.0, 1.0, &first), 1.0);
        assert_eq!(next_iterate(0.0, 2.0, -1.0, -1.0, &first), 1.0);
        // three points of x = g(f) quadratic: the root g(0) exactly
        let g = |f: f64| 0.3 + 0.5 * f + 0.2 * f * f;
        let three = [(g(-1.0), -1.0), (g(0.5), 0.5), (g(-0.2), -0.2)];
        assert!((next_iterate(g(-1.0), g(0.5), -1.0, 0.5, &three) - 0.3).abs() < 1e-15);
        // an interpolant outside the bracket falls back to regula falsi inside it
        let wild = [(0.0, -1.0), (1.9, 1e-3), (1.95, 2e-3)];
        let x = next_iterate(1.0, 1.5, -0.5, 0.5, &wild);
        assert!(x > 1.0 && x < 1.5, "{x}");
        // a retained end's weight falls with the other end's progress, and halves without it
        assert_eq!(anderson_bjorck(-0.25, -1.0), 0.75);
        assert_eq!(anderson_bjorck(-2.0, -1.0), 0.5);
    }

    #[test]
    fn the_memo_of_the_branch_top_changes_no_bit_of_the_state() {
        // nested minor loops in water (the currents reverse at several depths), the alloy
        // shifted half way: a wire that forgets its memo before every step stays identical
        let p = WireParams { local_hysteresis_k: Some(6.0), ..WireParams::default() };
        let mut w = Wire::new(p, water(0.347, 1.0), 20.0);
        let mut fresh = w.clone();
        let mut reused = 0;
        for k in 0..40_000 {
            let t = k as f64 * 2e-4;
            let i = 20.0 + 8.0 * (std::f64::consts::TAU * t).sin() + 5.0 * (std::f64::consts::TAU * 6.3 * t).sin();
            if k == 20_000 {
                w.shift_temperatures(5.0);
                fresh.shift_temperatures(5.0);
            }
            let before = w.top_memo.top;
            fresh.top_memo = TopMemo::EMPTY;
            w.step(i, 2e-4);
            fresh.step(i, 2e-4);
            reused += (w.top_memo.top == before) as usize;
            assert_eq!(format!("{:?}", w.s), format!("{:?}", fresh.s), "step {k}");
        }
        assert!(w.s.open >= 2 && reused > 10_000, "loops were open ({}) and the memo served ({reused})", w.s.open);
    }

    #[test]
    fn with_memory_a_minor_loop_closes_where_it_began_and_the_major_curve_goes_on() {
        let mut w = memory_wire();
        let mut plain = memory_wire();
        drive_to(&mut w, 73.0);
        let (x_r, xi_r) = (w.s.x, w.s.xi);
        assert!((0.4..0.6).contains(&xi_r), "{xi_r}");
        // a reversal, 15 K down (into the cooling band: martensite comes back) ...
        drive_to(&mut w, 58.0);
        assert!(w.s.xi > xi_r + 0.01, "cooling 15 K moved the wire back: {} vs {xi_r}", w.s.xi);
        // ... and back up: the loop closes on the reversal point
        drive_to(&mut w, x_r);
        assert!((w.s.xi - xi_r).abs() < 2e-3, "{} vs {xi_r}", w.s.xi);
        // further on, the wire is where one heated straight through would be
        drive_to(&mut w, 85.0);
        drive_to(&mut plain, 85.0);
        assert!((w.s.xi - plain.s.xi).abs() < 2e-3, "{} vs {}", w.s.xi, plain.s.xi);
        assert_eq!(w.s.open, 0, "the closed loop is forgotten");
    }

    #[test]
    fn with_memory_a_branch_leaves_its_reversal_flat() {
        // reversed at 60 C, inside both bands: the first kelvin back moves the wire far less
        // than the major cooling curve's slope there would
        let mut w = memory_wire();
        drive_to(&mut w, 60.0);
        let xi_r = w.s.xi;
        drive_to(&mut w, 59.0);
        let first = w.s.xi - xi_r;
        drive_to(&mut w, 49.0);
        let later = (w.s.xi - xi_r) / 11.0;
        assert!(first >= 0.0 && first < 0.1 * later, "first kelvin {first}, mean over 11 K {later}");
    }

    #[test]
    fn with_memory_small_oscillations_do_not_ratchet() {
        // a thousand +-0.5 K cycles (ripple, noise) around a point inside both bands
        let mut w = memory_wire();
        drive_to(&mut w, 62.5);
        drive_to(&mut w, 61.5);
        drive_to(&mut w, 62.5);
        let xi0 = w.s.xi;
        for _ in 0..1000 {
            drive_to(&mut w, 61.5);
            drive_to(&mut w, 62.5);
        }
        assert!((w.s.xi - xi0).abs() < 1e-6, "{} vs {xi0}", w.s.xi);
        assert!(w.s.open <= 3, "{} open reversals", w.s.open);
        // and nested loops deeper than the memory holds do not break it
        for k in 0..(2 * MAX_REVERSALS) {
            drive_to(&mut w, 62.0 + 10.0 / (k + 1) as f64);
            drive_to(&mut w, 62.0 - 10.0 / (k + 1) as f64);
        }
        assert!(w.s.open <= MAX_REVERSALS && (0.0..=1.0).contains(&w.s.xi));
    }

    #[test]
    fn nested_loops_deeper_than_the_memory_leave_the_wire_continuous() {
        // a converging oscillation nests loops that never close until the memory is full
        // several times over, then one sweep out through all of them in 0.01 K steps: the
        // martensite fraction follows the temperature, it never jumps
        let mut w = memory_wire();
        drive_to(&mut w, 62.0);
        for k in 0..(3 * MAX_REVERSALS) {
            let a = 12.0 * 0.93f64.powi(k as i32);
            drive_to(&mut w, 62.0 + a);
            drive_to(&mut w, 62.0 - a);
        }
        let mut worst: f64 = 0.0;
        for target in [85.0, 40.0] {
            for _ in 0..1_000_000 {
                let gap = target - w.s.x;
                if gap.abs() < 0.01 {
                    break;
                }
                let xi = w.s.xi;
                w.set_enthalpy(w.s.e + w.p.c * 0.01 * gap.signum());
                worst = worst.max((w.s.xi - xi).abs());
            }
        }
        // the major curves' steepest slope is a few % per kelvin: 0.01 K moves xi by well
        // under 1e-3; forgetting the outermost loop made it jump by 0.04-0.12
        assert!(worst < 2e-3, "largest change of xi in one 0.01 K step: {worst}");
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
