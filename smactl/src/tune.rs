//! `smactl tune`: identify, on the configured rig and after its calibration, what the default
//! controller's parts depend on, and derive `[controller.comp]` from it.
//!
//! The experiments, in order, all with the current bounded by the full-stroke current
//! `sqrt(u_max)` (`u_max = alpha s_max / beta` from the calibration) and `i_max`:
//! 1. **Supply step**: 0.25 -> 1 -> 0.25 of the full-stroke current, 0.3 s each. The
//!    controller's own supply model (first order, slew limit, no sinking: [`supply_step`])
//!    with a transport delay of whole periods is fitted to the measured current by least
//!    squares: the supply's lag `tau_s`, its slew (or, where the step never reaches it, the
//!    fastest rate seen, a lower bound) and the loop's transport delay. The measured current's
//!    scatter once settled is the current noise.
//! 2. **Rest**: 0 A until the wire is steady, then 0.5 s more: the displacement noise (scatter
//!    about a straight line).
//! 3. **Full stroke**: the full-stroke current held until steady: the stroke `y_max`.
//! 4. **Operating point**: from rest, a staircase in heating power of 5 % of `u_max` per level,
//!    each held until steady, up to the first level past mid-stroke; one more level, and the
//!    time the displacement takes to 63 % of its change is the thermal time at the operating
//!    point, latent heat included (`alpha_op` = its inverse).
//! 5. **Dead band**: from there, down in steps of 1 % of `u_max`, each held until steady,
//!    until the displacement has fallen by more than its noise: the heating power (and the
//!    law's temperature, `beta du / alpha`) a reversal crosses before the wire moves.
//!
//! The rules that turn these into gains are in [`derive`], each with its reason.

use crate::calibrate::{hold_steady, CalIo, CalSettings};
use serde::{Deserialize, Serialize};
use sma_law::comp::{supply_step, Compensation, SupplyModel};

/// What tuning is given: the calibration and the law's settings.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TuneSettings {
    /// Calibrated alpha (1/s).
    pub alpha: f64,
    /// Calibrated beta.
    pub beta: f64,
    /// The reference model's rate alpha_m (1/s).
    pub alpha_m: f64,
    /// The law's own adaptation gain gamma (1/s).
    pub gamma: f64,
    /// The KP model's s_max.
    pub s_max: f64,
    /// Current ceiling (A).
    pub i_max: f64,
    /// Displacement change below which y counts as steady (m).
    pub tol_m: f64,
}

impl TuneSettings {
    /// The full-stroke heating input the calibration implies, `alpha s_max / beta` (A^2).
    pub fn u_full(&self) -> f64 {
        self.alpha * self.s_max / self.beta
    }

    /// The full-stroke current, at most `i_max` (A): the most any experiment drives.
    pub fn i_full(&self) -> f64 {
        self.u_full().sqrt().min(self.i_max)
    }
}

/// The log-spaced time constants the supply fit tries: `n` from a fifth of a period to
/// 1000 periods.
fn tau_grid(dt: f64, n: usize) -> impl Iterator<Item = f64> {
    (0..n).map(move |j| dt * 0.2 * (5000.0f64).powf(j as f64 / (n - 1) as f64))
}

/// What the experiments measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Identified {
    /// Control period (s).
    pub dt: f64,
    /// Supply: first-order time constant (s).
    pub supply_tau_s: f64,
    /// Supply: slew limit (A/s); a lower bound when `slew_binding` is false.
    pub supply_slew_a_per_s: f64,
    /// Whether the step reached the slew limit (the fit is worse without it).
    pub slew_binding: bool,
    /// RMS of the supply fit's residual (A).
    pub supply_fit_rms_a: f64,
    /// Whole periods between a command and the first sample that shows it, beyond the one
    /// every loop has.
    pub transport_ticks: u32,
    /// Scatter of the measured current at a held command (A; NaN without a current channel).
    pub sigma_i_a: f64,
    /// Scatter of the displacement at rest (m).
    pub sigma_y_m: f64,
    /// Displacement at rest (m).
    pub y_rest_m: f64,
    /// Stroke at the full-stroke current (m).
    pub y_max_m: f64,
    /// Heating power of the operating point (A^2).
    pub u_op: f64,
    /// Displacement there, as a fraction of the stroke.
    pub y_op_frac: f64,
    /// Thermal rate at the operating point (1/s), latent heat included.
    pub alpha_op: f64,
    /// Heating power a reversal crosses before the wire moves (A^2).
    pub dead_band_u: f64,
    /// The same in the law's temperature units (`beta du / alpha`).
    pub dead_band_s: f64,
    /// Rig time the experiments took (s).
    pub duration_s: f64,
}

/// Why tuning failed.
#[derive(Debug, Clone, PartialEq)]
pub enum TuneError {
    /// The calibration in the config cannot be right (alpha, beta or s_max not positive).
    BadCalibration,
    /// The measured current did not follow the supply step.
    NoSupplyResponse,
    /// The displacement did not rise at the full-stroke current.
    NoStroke {
        /// The current held (A).
        amps: f64,
        /// How far the displacement rose (m).
        rose_m: f64,
    },
    /// The rig stopped answering.
    Rig(crate::rigio::RigIoError),
}

impl From<crate::rigio::RigIoError> for TuneError {
    fn from(e: crate::rigio::RigIoError) -> Self {
        TuneError::Rig(e)
    }
}

impl std::fmt::Display for TuneError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TuneError::BadCalibration => write!(
                f,
                "controller.alpha, controller.beta and controller.kp.s_max must be positive: run `smactl calibrate --write` first"
            ),
            TuneError::NoSupplyResponse => write!(
                f,
                "the measured current did not follow a step of the command: check the supply's programming input and the current channel"
            ),
            TuneError::NoStroke { amps, rose_m } => write!(
                f,
                "the displacement rose only {:.3} mm at the calibrated full-stroke current {amps:.3} A: calibrate this rig again",
                rose_m * 1e3
            ),
            TuneError::Rig(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for TuneError {}

/// Least-squares fit of the controller's supply model to a commanded/measured record.
/// `cmd[k]` was held over period k and `meas[k]` sampled at its end. Returns
/// `(tau, slew, transport, sse)`; slew `f64::INFINITY` when unlimited fits best.
fn fit_supply(cmd: &[f64], meas: &[f64], dt: f64, i_max: f64) -> (f64, f64, u32, f64) {
    let sse = |tau: f64, slew: f64, d: usize| supply_sse(cmd, meas, dt, i_max, tau, slew, d);
    let taus: Vec<f64> = tau_grid(dt, 48).collect();
    let step = cmd.iter().cloned().fold(0.0, f64::max) - cmd.iter().cloned().fold(f64::INFINITY, f64::min);
    let mut slews: Vec<f64> = (0..36).map(|j| step * (1e4f64).powf(j as f64 / 35.0) / dt / 100.0).collect();
    slews.push(f64::INFINITY);
    // for each transport, the grid's best then a refinement of tau and (a finite) slew on a
    // log scale, coordinate by coordinate: a coarse grid alone can prefer the wrong transport
    let mut best = (f64::INFINITY, 0.0, 0.0, 0u32);
    for d in 0..5usize {
        let mut g = (f64::INFINITY, 0.0, 0.0);
        for &t in &taus {
            for &sl in &slews {
                let e = sse(t, sl, d);
                if e < g.0 {
                    g = (e, t, sl);
                }
            }
        }
        let (mut e, mut tau, mut slew) = g;
        let mut span = 1.2f64;
        for _ in 0..30 {
            for f in [span, 1.0 / span] {
                let t = tau * f;
                let et = sse(t, slew, d);
                if et < e {
                    e = et;
                    tau = t;
                }
                if slew.is_finite() {
                    let sl = slew * f;
                    let es = sse(tau, sl, d);
                    if es < e {
                        e = es;
                        slew = sl;
                    }
                }
            }
            span = span.sqrt().max(1.001);
        }
        if e < best.0 {
            best = (e, tau, slew, d as u32);
        }
    }
    (best.1, best.2, best.3, best.0)
}

/// Scatter of `v` about its least-squares straight line.
fn scatter(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let xm = (n - 1.0) / 2.0;
    let ym = v.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (k, y) in v.iter().enumerate() {
        sxy += (k as f64 - xm) * (y - ym);
        sxx += (k as f64 - xm).powi(2);
    }
    let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let r2: f64 = v.iter().enumerate().map(|(k, y)| (y - ym - b * (k as f64 - xm)).powi(2)).sum();
    (r2 / (n - 2.0).max(1.0)).sqrt()
}

/// Run the experiments and fit the supply model to the step.
pub fn identify<I: CalIo>(io: &mut I, s: TuneSettings) -> Result<Identified, TuneError> {
    Ok(measure(io, s)?.fit())
}

/// The experiments of [`identify`] on `io`, without the supply's fit ([`Measured::fit`]).
pub fn measure<I: CalIo>(io: &mut I, s: TuneSettings) -> Result<Measured, TuneError> {
    if !(s.alpha > 0.0 && s.beta > 0.0 && s.s_max > 0.0) {
        return Err(TuneError::BadCalibration);
    }
    let dt = io.dt();
    let mut t = 0.0;
    let (u_full, i_full) = (s.u_full(), s.i_full());
    let n = |sec: f64| (sec / dt).round().max(1.0) as usize;
    let max_hold = (200.0 / s.alpha).max(5.0);
    let settle = 3.0 / s.alpha;

    // 1. supply step
    let (lo, hi) = (0.25 * i_full, i_full);
    let mut cmd = Vec::new();
    let mut meas = Vec::new();
    for (level, len) in [(lo, n(0.3)), (hi, n(0.3)), (lo, n(0.3))] {
        for _ in 0..len {
            cmd.push(level);
            meas.push(io.tick(level)?.i);
        }
    }
    t += cmd.len() as f64 * dt;
    let has_current = meas.iter().all(|v| v.is_finite());
    let (mut sigma_i, mut fit_from) = (f64::NAN, None);
    if has_current {
        let (k0, k1) = (n(0.3), n(0.6));
        let settled_hi = &meas[k1 - n(0.15)..k1];
        let settled_lo = &meas[k0 - n(0.15)..k0];
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        sigma_i = scatter(settled_hi);
        if mean(settled_hi) - mean(settled_lo) < 0.5 * (hi - lo) {
            return Err(TuneError::NoSupplyResponse);
        }
        // fitted from just before the up-step to the end, once every experiment is over
        fit_from = Some(k0 - n(0.02));
    }

    // 2. rest and the displacement noise
    let (_, held) = hold_steady(io, 0.0, 5.0 * settle, 0.05, max_hold, s.tol_m, |_| {})?;
    t += held;
    let ys: Vec<f64> = (0..n(0.5)).map(|_| io.tick(0.0).map(|r| r.y)).collect::<Result<_, _>>()?;
    t += ys.len() as f64 * dt;
    let sigma_y = scatter(&ys);
    let y_rest = ys.iter().sum::<f64>() / ys.len() as f64;

    // 3. full stroke: "steady" counts only once the wire has moved, because a wire still
    // warming toward its transformation does not move either (a 0.254 mm wire in still air
    // stood still for 20 s at its full-stroke current, then rose 1.2 mm)
    let stroke_min = 10.0 * s.tol_m.max(sigma_y);
    let mut y_full;
    let mut held_full = 0.0;
    loop {
        let (y, held) = hold_steady(io, i_full, settle, 0.05, max_hold, s.tol_m, |_| {})?;
        held_full += held;
        y_full = y;
        if y - y_rest > stroke_min || held_full >= max_hold {
            break;
        }
    }
    t += held_full;
    let y_max = y_full - y_rest;
    if y_max < stroke_min {
        return Err(TuneError::NoStroke { amps: i_full, rose_m: y_max });
    }
    let (_, held) = hold_steady(io, 0.0, 5.0 * settle, 0.05, max_hold, s.tol_m, |_| {})?;
    t += held;

    // 4. operating point: climb to the first level past mid-stroke
    let mut f = 0.2;
    let (u_op, y_op) = loop {
        let u = f * u_full;
        let (y, held) = hold_steady(io, u.min(s.i_max * s.i_max).sqrt(), settle, 0.05, max_hold, s.tol_m, |_| {})?;
        t += held;
        if y - y_rest >= 0.5 * y_max || f >= 1.0 {
            break (u, y);
        }
        f += 0.05;
    };
    let u_b = (u_op + 0.05 * u_full).min(s.i_max * s.i_max);
    let mut trace = Vec::new();
    let (y_b, held) = hold_steady(io, u_b.sqrt(), settle, 0.05, max_hold, s.tol_m, |y| trace.push(y))?;
    t += held;
    let target = y_op + 0.632 * (y_b - y_op);
    let alpha_op = if (y_b - y_op).abs() > 5.0 * sigma_y.max(1e-9) {
        let k63 = trace.iter().position(|&y| (y - target) * (y_b - y_op).signum() >= 0.0).unwrap_or(trace.len());
        1.0 / ((k63 + 1) as f64 * dt)
    } else {
        s.alpha
    };

    // 5. dead band: down from the heating branch until the wire moves
    let moved = (5.0 * sigma_y).max(0.02 * y_max);
    let mut u = u_b;
    let mut dead_band_u = f64::NAN;
    for _ in 0..60 {
        u -= 0.01 * u_full;
        if u <= 0.0 {
            break;
        }
        let (y, held) = hold_steady(io, u.sqrt(), 3.0 / alpha_op, 0.05, max_hold, s.tol_m, |_| {})?;
        t += held;
        if y < y_b - moved {
            dead_band_u = u_b - u;
            break;
        }
    }
    let (_, held) = hold_steady(io, 0.0, settle, 0.05, max_hold, s.tol_m, |_| {})?;
    t += held;
    let id = Identified {
        dt,
        supply_tau_s: f64::NAN,
        supply_slew_a_per_s: f64::NAN,
        slew_binding: false,
        supply_fit_rms_a: f64::NAN,
        transport_ticks: 0,
        sigma_i_a: sigma_i,
        sigma_y_m: sigma_y,
        y_rest_m: y_rest,
        y_max_m: y_max,
        u_op,
        y_op_frac: (y_op - y_rest) / y_max,
        alpha_op,
        dead_band_u,
        dead_band_s: s.beta * dead_band_u / s.alpha,
        duration_s: t,
    };
    Ok(Measured { id, step: fit_from.map(|from| (cmd[from..].to_vec(), meas[from..].to_vec(), meas)), i_max: s.i_max })
}

/// What [`measure`]'s experiments recorded, before the supply's fit: the fit is a grid
/// search that takes far longer than a control period, and a rig in real time must not be
/// left waiting for it (supply-proc's watchdog would cut it).
pub struct Measured {
    id: Identified,
    /// The step's commands and measured currents from the fit's start, and every measured
    /// current (None without a current measurement).
    step: Option<(Vec<f64>, Vec<f64>, Vec<f64>)>,
    i_max: f64,
}

impl Measured {
    /// The supply model fitted to the recorded step: everything identified.
    pub fn fit(self) -> Identified {
        let Measured { mut id, step, i_max } = self;
        let Some((cmd, meas, all)) = step else { return id };
        let dt = id.dt;
        let (ft, fs, fd, e) = fit_supply(&cmd, &meas, dt, i_max);
        let e_free = sse_unlimited(&cmd, &meas, dt, i_max, fd);
        id.slew_binding = fs.is_finite() && e_free > 1.05 * e;
        id.supply_tau_s = ft;
        id.transport_ticks = fd;
        id.supply_fit_rms_a = (e / meas.len() as f64).sqrt();
        id.supply_slew_a_per_s = if id.slew_binding {
            fs
        } else {
            // the fastest rate the step showed: the slew is at least that
            all.windows(2).map(|w| (w[1] - w[0]).abs() / dt).fold(0.0, f64::max)
        };
        id
    }
}

/// Squared error of the supply model (lag `tau`, slew limit, `d` periods of transport)
/// against the measured current, run from the first measured value.
fn supply_sse(cmd: &[f64], meas: &[f64], dt: f64, i_max: f64, tau: f64, slew: f64, d: usize) -> f64 {
    let a = (-dt / tau).exp();
    let ms = slew * dt;
    let mut m = meas[0];
    let mut e = 0.0;
    for k in 1..meas.len() {
        let c = if k >= d { cmd[k - d] } else { cmd[0] };
        m = supply_step(m, c.clamp(0.0, i_max), a, ms);
        e += (m - meas[k]).powi(2);
    }
    e
}

/// The best squared error with the slew unlimited and the transport fixed: the slew counts
/// as identified only when it improves the fit.
fn sse_unlimited(cmd: &[f64], meas: &[f64], dt: f64, i_max: f64, d: u32) -> f64 {
    tau_grid(dt, 200).map(|tau| supply_sse(cmd, meas, dt, i_max, tau, f64::INFINITY, d as usize)).fold(f64::INFINITY, f64::min)
}

/// The inversion asks the supply for this fraction of its own time constant: the product's
/// 8 ms of the wide-band rig's 24.5 ms, where it was set by hand (docs/controller.md: the
/// inversion off costs the fig11 case 45.8 % against 4.3 % on that rig).
pub const TAU_C_PER_TAU: f64 = 8.0 / 24.5;

/// The inversion's lead multiplies the measured current's noise into the command by about
/// `tau_s / tau_c`; that product is held to this fraction of the full-stroke current. It binds
/// on thin wires, whose full-stroke current is a few times the supply's ripple.
pub const LEAD_NOISE_PER_I_FULL: f64 = 0.02;

/// The harmonic lead beyond the loop delay, per time constant `1/alpha_m` of the thermal
/// law's reference model (what the feed-forward, a difference over one loop delay, leaves of
/// it). The learned harmonics are stable while the lead is within a quarter period of the
/// loop's real phase delay at their frequency, so the rule must hold across wires whose
/// supplies differ fourfold. Measured lead windows at sine-80 in water 0.415 (1 kHz,
/// `matrix_ablation` with `harmonic_lead_s=` rows): 0.508 mm wire (delay 12.5 ms, 10.5 Hz)
/// 15-30 ms work, 35 ms tips over (30.5 %); 0.254 mm wire (delay 36.5 ms, its HP supply's
/// load pole 104 ms, 8 Hz) 30-45 ms work, 60 ms tips over (52 %). The rule gives 19 and
/// 43 ms (half of `1/alpha_m` instead of a quarter measured 16.3 % at 49 ms on the thin
/// wire); twice the delay (the rule before) gave 73 ms there (85.9 %).
pub const LEAD_PER_MODEL_TAU: f64 = 0.25;

/// The preview is at least this fraction of the wire's thermal time constant `1/alpha`, and
/// at least the harmonic lead: a wire takes a fraction of its own time constant to heat or
/// cool through a change of target, which the reference's preview hides. Seconds in still
/// air (alpha 0.06/s: 3 s), 0.3 s in vortex air, a few ms in water, where the lead (about
/// 19 ms at 1 kHz) decides. Full matrix grid (`smactl matrix --json`): 101 of 150 cells with
/// the preview at twice the loop delay, 119 with this rule, mostly air-cooled steps
/// (vortex air 0.508 mm 13.5 -> 6.0 %). The larger of the two, not their sum: the sum
/// passed 122 (three step cells, each within a few ms of preview of the edge: still air
/// 0.508 mm steps 6.0 % at a 3.019 s preview, 7.5 % at 3.000 s), but on the wide-band rig it
/// (18.5 ms) tipped 10 Hz at half the reachable amplitude into a state locked at twice the
/// amplitude (180 %, against 10.9 % at 12.6 ms; `tune_compare -- water-0.415 wide-band`).
pub const PREVIEW_PER_THERMAL: f64 = 0.18;

/// The feed-forward's difference spans at least this fraction of the wire's thermal time
/// constant `1/alpha` (and at least the loop delay, which decides in water, where `1/alpha`
/// is 30-85 ms). The feed-forward is the rate of the inverse's target between two points of
/// the previewed reference. Over a few ms that rate carries the target's fine structure, its
/// kink at every breakpoint of the model's memory and its jump through the dead band at a
/// reversal, which an air-cooled wire (a response time of seconds) cannot follow and the
/// heating saturates on. Over a tenth of its time constant the rate is the trend the wire
/// can follow, and the difference leads by half its span. Full matrix grid
/// (`smactl matrix --json`): 142 -> 144 of 150 cells, no water cell changed, 19 air cells
/// better by more than 10 % and none worse (vortex air 0.508 mm sine at 50 % 1.82 -> 1.45 %,
/// still air 0.254 mm physics sine at 50 % 1.57 -> 1.15 %, the vortex air steps of the 0.381
/// and 0.508 mm wires 4.6-5.0 -> 3.5-4.1 %). A fifth of the time constant reached into water
/// (0.167 m/s, 0.508 mm, sine at 25 %: 3.66 -> 6.34 %) and passed 142; 0.07 and 0.13 passed
/// 143, the vortex air 0.254 mm steps deciding (7.40, 7.37 and 7.47 % at 0.07, 0.1 and 0.13,
/// against a target of 7.39).
pub const FF_HORIZON_PER_THERMAL: f64 = 0.1;

/// The integral's bound as a fraction of the stroke (the product's 3 mm of the rigs' 32.7 mm):
/// the model's residual error the integral removes scales with the stroke.
pub const Y_INT_PER_STROKE: f64 = 0.09;

/// Each learned harmonic's bound as a fraction of the stroke (the product's 10 mm).
pub const HARMONIC_PER_STROKE: f64 = 0.3;

/// The KP model's adaptation step per tick, `dt x adapt_gamma`: the whole normalized error,
/// the projection algorithm's step (the weights change the least that makes the model give
/// the sample it was just shown; the paper's 20/s at its 100 Hz is a fifth). It applies
/// wherever the harmonic learner is not learning (step sequences; on periodic references the
/// law keeps `gamma`, `Lane::gain` says why). The model's adaptation feeds the measured
/// displacement back into the target temperature; at the paper's 20/s sampled at 1 kHz it
/// learns a fiftieth of its error per sample and lags the wire: after each step the model
/// chases its error for tenths of a second, the inverse's target swings with it and the
/// loop rings. Full grid (`smactl matrix`), step sequences passing: 14 of 30 at 20/s, 25 at
/// a fifth of the error per tick, 27 at half, 29 at the whole (all 150 cells: 123, 134, 136,
/// 138); water 0.415 m/s, 0.254 mm wire 10.59 -> 5.09 %. Thirty times the rig's displacement
/// noise moves that cell by 0.01 point (`matrix_ablation` with `NOISE_X=30`). On every
/// reference, the paper-matched rigs passed more cells too (75 cells, `matrix_ablation` with
/// `GAMMA=`: 60 at 20/s, 68 at 160/s, 70 at 640/s) but the sweep's sines and a flow change's
/// recovery measured worse.
pub const ADAPT_STEP_PER_TICK: f64 = 1.0;

/// Where the harmonic learner learns, the KP model adapts at the law's `gamma` times the
/// wire's thermal time constant over the loop delay, `1 / (alpha D)`, divided by this, from
/// 1 up to [`HARMONIC_GAMMA_MAX_X`]. The model's prediction error holds two things: the
/// model's own error (the shape of its hysteresis, the dead band after a reversal), which
/// it should learn, and the loop's lag (the observer's estimate and the supply lagging the
/// wire by about `alpha D` of its own response), which the harmonic learner and the
/// feedback are there for, and which a fast model chases instead. On the matrix's rigs
/// `1 / (alpha D)` is 0.7-7.1 in water (the wire's 25-83 ms against 12-37 ms of delay),
/// where the law's gain stays, and 7.2-3000 in air, where the model learns up to eight
/// times faster (the eight on every still-air wire; the three fastest vortex-air wires get
/// 4.8, 1.35 and 1 times). Full grid (`smactl
/// matrix`): 149 -> 150 of 150 (still air 0.254 mm physics sine at 50 %, the last miss,
/// 1.15 -> 0.92 % against a target of 1.0; vortex air Eq. 27 and sines at 25 %
/// 0.48-1.66 -> 0.27-1.48 %, no water cell changed). At 160/s everywhere, water included:
/// 149, water worse in 41 of its 90 cells (by up to 75 %); and under the periodic table too:
/// still air 0.508 mm at 80 % 4.74 -> 4.83 % against a target of 4.77.
pub const HARMONIC_GAMMA_LAG_RATIO: f64 = 8.0;

/// The most [`HARMONIC_GAMMA_LAG_RATIO`]'s rule raises the model's gain over the law's:
/// the paper's 20/s times eight is the 160/s the air cells were measured at (still air
/// 0.254 mm physics, sine at 50 %: 1.15 % at 20/s, 1.04 % at 80/s, 0.96 at 130/s, 0.92 at
/// 160/s, 0.90 at 250/s; `matrix_ablation` with `harmonic_gamma=` rows).
pub const HARMONIC_GAMMA_MAX_X: f64 = 8.0;

/// What [`derive`] chose and why, one line per gain.
#[derive(Debug, Clone, Serialize)]
pub struct Rule {
    /// The `[controller.comp]` key.
    pub key: &'static str,
    /// The value written.
    pub value: f64,
    /// How it follows from the identification.
    pub why: String,
}

/// The gains of `[controller.comp]` from an identification.
///
/// - Supply inversion: the identified lag and slew; asked time constant
///   `max(TAU_C_PER_TAU tau, 2 dt, tau sigma_i / (LEAD_NOISE_PER_I_FULL i_full))`; off when
///   the supply settles within two periods (nothing to invert) or the noise rule leaves less
///   than a 1.2x lead. Re-anchored on the measured current when the DAQ has one.
/// - Loop delay `D = (1.5 + transport) dt + tau_c`. Harmonic lead
///   `D + LEAD_PER_MODEL_TAU / alpha_m`; preview the larger of the lead and
///   `PREVIEW_PER_THERMAL / alpha`; the feed-forward's horizon `D`; each at least two periods.
/// - `y_kp`: the product's 1.0 at the law's own delay estimate `1.5 dt + tau_c` (the law
///   scales it online with the control period, `Compensation::feedback_gains_at`); a measured
///   transport beyond it scales it by the square of the ratio, as the law's schedule does.
/// - `y_ki`: the product's 5/s; the law bounds it online by the calibrated alpha
///   (`Y_KI_PER_ALPHA`). The thermal rate at the operating point is a third of alpha on every
///   simulated rig (latent heat), but bounding the integral by it measured worse: vortex air,
///   0.508 mm, sine at a quarter of the bandwidth 1.47 % against 0.84 % (`matrix_ablation`).
/// - `y_int_max`, `harmonic_max_m`: fractions of the measured stroke.
/// - `adapt_gamma`: [`ADAPT_STEP_PER_TICK`] over the control period.
/// - `harmonic_gamma`: the law's `gamma` times `1 / (alpha D)` over
///   [`HARMONIC_GAMMA_LAG_RATIO`], from 1 to [`HARMONIC_GAMMA_MAX_X`] times, at most `1/dt`.
/// - `harmonic_rate`: the product's 1/s; the law bounds it online by the reference's
///   frequency (`HARMONIC_RATE_PER_RAD`), which tuning cannot know.
/// - `periodic_rate`: the product's 0.3 a period. Whether the table takes over depends on
///   the reference's frequency and on how the heating saturates on it, so the law decides
///   online (`sma_law::comp::PERIODIC_SATURATED`, `PERIODIC_LAG_BINS`).
pub fn derive(id: &Identified, s: &TuneSettings) -> (Compensation, Vec<Rule>) {
    let p = Compensation::product();
    let dt = id.dt;
    let mut rules = Vec::new();
    let i_full = s.i_full();
    let supply = if id.supply_tau_s.is_finite() && id.supply_tau_s > 2.0 * dt {
        let noise_tau_c = if id.sigma_i_a.is_finite() { id.supply_tau_s * id.sigma_i_a / (LEAD_NOISE_PER_I_FULL * i_full) } else { 0.0 };
        let tau_c = (TAU_C_PER_TAU * id.supply_tau_s).max(2.0 * dt).max(noise_tau_c);
        if tau_c * 1.2 < id.supply_tau_s {
            rules.push(Rule { key: "supply_tau_s", value: id.supply_tau_s, why: "fitted to the current step".into() });
            rules.push(Rule {
                key: "supply_slew_a_per_s",
                value: id.supply_slew_a_per_s,
                why: if id.slew_binding {
                    "fitted to the current step".into()
                } else {
                    "the step never reached it: the fastest rate seen".into()
                },
            });
            let why = if tau_c == noise_tau_c {
                format!("lead held to {:.0} % of the full-stroke current's worth of current noise", 100.0 * LEAD_NOISE_PER_I_FULL)
            } else if tau_c == 2.0 * dt {
                "two control periods".to_string()
            } else {
                format!("{TAU_C_PER_TAU:.3} x the supply's lag")
            };
            rules.push(Rule { key: "supply_tau_c_s", value: tau_c, why });
            Some(SupplyModel {
                tau_s: id.supply_tau_s,
                slew_a_per_s: id.supply_slew_a_per_s,
                tau_c_s: tau_c,
                use_measured_current: id.sigma_i_a.is_finite(),
            })
        } else {
            rules.push(Rule { key: "supply_inversion", value: 0.0, why: "the current noise leaves the lead less than 1.2x: off".into() });
            None
        }
    } else {
        rules.push(Rule {
            key: "supply_inversion",
            value: 0.0,
            why: "the supply settles within two periods (or no current channel): off".into(),
        });
        None
    };
    let tau_c = supply.map(|m| m.tau_c_s).unwrap_or(0.0);
    let law_delay = 1.5 * dt + tau_c;
    let delay = law_delay + id.transport_ticks as f64 * dt;
    let lead = (delay + LEAD_PER_MODEL_TAU / s.alpha_m).max(2.0 * dt);
    let preview = lead.max(PREVIEW_PER_THERMAL / s.alpha).min(Compensation::PREVIEW_MAX_S);
    let horizon = delay.max(2.0 * dt).max((FF_HORIZON_PER_THERMAL / s.alpha).min(Compensation::FF_HORIZON_MAX_S));
    rules.push(Rule {
        key: "preview_s",
        value: preview,
        why: format!(
            "the larger of the harmonic lead and {PREVIEW_PER_THERMAL} / alpha (the wire's response time, {:.0} ms)",
            1e3 * PREVIEW_PER_THERMAL / s.alpha
        ),
    });
    rules.push(Rule {
        key: "harmonic_lead_s",
        value: lead,
        why: format!(
            "the loop delay {:.1} ms + {LEAD_PER_MODEL_TAU} / alpha_m ({:.1} ms)",
            delay * 1e3,
            1e3 * LEAD_PER_MODEL_TAU / s.alpha_m
        ),
    });
    rules.push(Rule {
        key: "ff_horizon_s",
        value: horizon,
        why: format!(
            "the larger of the loop delay and {FF_HORIZON_PER_THERMAL} / alpha ({:.0} ms), at most {:.0} s",
            1e3 * FF_HORIZON_PER_THERMAL / s.alpha,
            Compensation::FF_HORIZON_MAX_S
        ),
    });
    let y_kp = p.y_kp * (law_delay.max(Compensation::Y_KP_DELAY_REF_S) / delay.max(Compensation::Y_KP_DELAY_REF_S)).powi(2);
    rules.push(Rule { key: "y_kp", value: y_kp, why: format!("{:.1} x (law's delay / measured {:.1} ms)^2", p.y_kp, delay * 1e3) });
    rules.push(Rule { key: "y_ki", value: p.y_ki, why: format!("bounded online by the calibrated alpha {:.3}/s", s.alpha) });
    let y_int = Y_INT_PER_STROKE * id.y_max_m;
    rules.push(Rule { key: "y_int_max_m", value: y_int, why: format!("{Y_INT_PER_STROKE} x the stroke {:.2} mm", id.y_max_m * 1e3) });
    let h_max = HARMONIC_PER_STROKE * id.y_max_m;
    rules.push(Rule { key: "harmonic_max_m", value: h_max, why: format!("{HARMONIC_PER_STROKE} x the stroke") });
    rules.push(Rule { key: "harmonic_rate", value: p.harmonic_rate, why: "bounded online by the reference's frequency".into() });
    let adapt_gamma = ADAPT_STEP_PER_TICK / dt;
    rules.push(Rule {
        key: "adapt_gamma",
        value: adapt_gamma,
        why: format!("{ADAPT_STEP_PER_TICK} x the error per tick (the projection algorithm's step) at {:.0} Hz", 1.0 / dt),
    });
    let lag_ratio = 1.0 / (s.alpha * delay);
    // held to the law's own bound, so the gain written is the gain that runs
    let max_gain = Compensation::max_adaptation_gain(dt);
    let harmonic_gamma = (s.gamma * (lag_ratio / HARMONIC_GAMMA_LAG_RATIO).clamp(1.0, HARMONIC_GAMMA_MAX_X)).min(max_gain);
    rules.push(Rule {
        key: "harmonic_gamma",
        value: harmonic_gamma,
        why: format!(
            "the law's {:.0}/s x (1 / (alpha x the loop delay) = {lag_ratio:.1}) / {HARMONIC_GAMMA_LAG_RATIO}, from 1 to {HARMONIC_GAMMA_MAX_X} times, at most {:.0}/s (one over the control period)",
            s.gamma,
            max_gain
        ),
    });
    rules.push(Rule {
        key: "periodic_rate",
        value: p.periodic_rate,
        why: "the product's; the table takes over from the sinusoid only where the heating saturates and the loop's lag is within a bin"
            .into(),
    });
    let c = Compensation {
        preview_s: preview,
        feedforward: true,
        ff_horizon_s: horizon,
        y_kp,
        y_ki: p.y_ki,
        y_int_max: y_int,
        supply,
        harmonic_rate: p.harmonic_rate,
        harmonic_max_m: h_max,
        harmonic_lead_s: Some(lead),
        adapt_gamma: Some(adapt_gamma),
        harmonic_gamma: Some(harmonic_gamma),
        periodic_rate: p.periodic_rate,
    };
    (c, rules)
}

/// Tune the configured rig: identification on it at the config's control rate (the
/// simulated rig in this process, any other backend through daq-proc and supply-proc), then
/// the derived gains. The config keeps everything else.
pub fn tune(cfg: &sma_settings::Config) -> anyhow::Result<(Identified, Compensation, Vec<Rule>)> {
    let s = settings_of(cfg);
    let id = if cfg.simulated() {
        let mut io = crate::calibrate::SimCal::new(&cfg.rig, cfg.run.rate_hz).map_err(anyhow::Error::msg)?;
        identify(&mut io, s)
            .map_err(|e| if cfg.source.is_empty() { anyhow::anyhow!("{e}") } else { anyhow::anyhow!("{}: {e}", cfg.source) })?
    } else {
        crate::rigio::run_experiment(cfg, cfg.run.rate_hz, "tune", |io| measure(io, s))?.fit()
    };
    let (c, rules) = derive(&id, &s);
    Ok((id, c, rules))
}

/// [`tune`] on the simulated rig of `cfg`, whatever its backend (the matrix, the sweep and
/// the examples tune rigs they build themselves).
pub fn tune_sim(cfg: &sma_settings::Config) -> anyhow::Result<(Identified, Compensation, Vec<Rule>)> {
    let mut sim = cfg.clone();
    sim.hw.backend = sma_hw::Backend::Sim;
    tune(&sim)
}

/// Set one `[controller.comp]` key by name (`KEY=VALUE` specs in the examples that try
/// variants of the tuned gains).
pub fn set_key(cc: &mut sma_settings::controller::CompConfig, spec: &str) -> anyhow::Result<()> {
    let (k, v) = spec.split_once('=').ok_or_else(|| anyhow::anyhow!("{spec}: expected KEY=VALUE"))?;
    let v: f64 = v.parse().map_err(|_| anyhow::anyhow!("{spec}: {v} is not a number"))?;
    let slot = match k {
        "preview_s" => &mut cc.preview_s,
        "ff_horizon_s" => &mut cc.ff_horizon_s,
        "y_kp" => &mut cc.y_kp,
        "y_ki" => &mut cc.y_ki,
        "y_int_max_m" => &mut cc.y_int_max_m,
        "harmonic_rate" => &mut cc.harmonic_rate,
        "harmonic_max_m" => &mut cc.harmonic_max_m,
        "harmonic_lead_s" => &mut cc.harmonic_lead_s,
        "adapt_gamma" => &mut cc.adapt_gamma,
        "harmonic_gamma" => &mut cc.harmonic_gamma,
        "periodic_rate" => &mut cc.periodic_rate,
        "supply_tau_s" => &mut cc.supply_tau_s,
        "supply_slew_a_per_s" => &mut cc.supply_slew_a_per_s,
        "supply_tau_c_s" => &mut cc.supply_tau_c_s,
        "supply_inversion" => {
            cc.supply_inversion = Some(v != 0.0);
            return Ok(());
        }
        _ => anyhow::bail!("{k}: not a [controller.comp] key with a number"),
    };
    *slot = Some(v);
    Ok(())
}

/// What tuning takes from a config.
pub fn settings_of(cfg: &sma_settings::Config) -> TuneSettings {
    TuneSettings {
        alpha: cfg.controller.alpha,
        beta: cfg.controller.beta,
        alpha_m: cfg.controller.alpha_m,
        gamma: cfg.controller.gamma,
        s_max: cfg.controller.kp.s_max,
        i_max: cfg.controller.i_max,
        tol_m: CalSettings::default().tol_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::SimCal;
    use sma_plant::{Medium, RigModel, RigParams, Variant};

    #[test]
    fn the_fit_recovers_a_known_supply_and_its_transport() {
        let dt = 1e-3;
        let (tau, slew, d) = (0.03f64, 200.0, 1usize);
        let cmd: Vec<f64> = (0..900).map(|k| if (300..600).contains(&k) { 12.0 } else { 3.0 }).collect();
        let a = (-dt / tau).exp();
        let mut m = 3.0;
        let mut meas = vec![m];
        // a deterministic dither the size of the supply's ripple
        for k in 1..cmd.len() {
            m = supply_step(m, cmd[k.saturating_sub(d)], a, slew * dt);
            meas.push(m + 0.01 * ((k as f64) * 0.754).sin());
        }
        let (ft, fs, fd, _) = fit_supply(&cmd, &meas, dt, 30.0);
        assert_eq!(fd, d as u32);
        assert!((ft / tau - 1.0).abs() < 0.05, "tau {ft}");
        assert!((fs / slew - 1.0).abs() < 0.05, "slew {fs}");
    }

    #[test]
    fn on_the_wide_band_rig_it_finds_the_supply_the_rig_has() {
        // the wide-band rig's supply is a first-order lag with a slew limit, the controller's
        // own model's shape: identification must find its 24.5 ms and 370 A/s, no transport
        let p = RigParams { medium: Medium::Water0415, variant: Variant::Paper, model: RigModel::WideBand, ..RigParams::default() };
        let mut io = SimCal::new(&p, 1000.0).unwrap();
        let s = TuneSettings { alpha: 30.76, beta: 3.46, alpha_m: 40.0, gamma: 20.0, s_max: 60.0, i_max: 30.0, tol_m: 60e-6 };
        let id = identify(&mut io, s).unwrap();
        assert!((id.supply_tau_s / p.supply.tau_up - 1.0).abs() < 0.05, "{id:?}");
        assert!(id.slew_binding && (id.supply_slew_a_per_s / p.supply.slew - 1.0).abs() < 0.05, "{id:?}");
        assert_eq!(id.transport_ticks, 0);
        // the latent heat makes the wire slower at mid-stroke than the calibrated alpha
        assert!(id.alpha_op < 0.6 * s.alpha && id.alpha_op > 0.05 * s.alpha, "{id:?}");
        // the dead band is a real part of the stroke's temperature range, not noise
        assert!(id.dead_band_s > 2.0 && id.dead_band_s < 40.0, "{id:?}");
        let (c, _) = derive(&id, &s);
        let m = c.supply.unwrap();
        assert!((m.tau_c_s - TAU_C_PER_TAU * m.tau_s).abs() < 1e-12);
        // 1 kHz, no transport: the law's own delay, so the product's feedback gain
        assert_eq!(c.y_kp, Compensation::product().y_kp);
        c.validate().unwrap();
    }

    /// What tuning might identify on a 1 kHz rig (the tests change the fields they are about).
    fn identified() -> Identified {
        Identified {
            dt: 1e-3,
            supply_tau_s: 0.025,
            supply_slew_a_per_s: 300.0,
            slew_binding: true,
            supply_fit_rms_a: 0.01,
            transport_ticks: 0,
            sigma_i_a: 0.012,
            sigma_y_m: 1e-6,
            y_rest_m: 0.0,
            y_max_m: 0.03,
            u_op: 1.0,
            y_op_frac: 0.6,
            alpha_op: 0.3,
            dead_band_u: 0.2,
            dead_band_s: 10.0,
            duration_s: 100.0,
        }
    }

    #[test]
    fn a_thin_wire_gets_a_gentler_inversion_or_none() {
        let id = identified();
        // full-stroke current 1.34 A: 2 % of it is 27 mA, so the lead may be at most 2.2x
        let s = TuneSettings { alpha: 0.06, beta: 1.99, alpha_m: 20.0, gamma: 20.0, s_max: 60.0, i_max: 3.0, tol_m: 60e-6 };
        let (c, _) = derive(&id, &s);
        let m = c.supply.unwrap();
        let i_full = (0.06f64 * 60.0 / 1.99).sqrt();
        assert!((m.tau_c_s - 0.025 * 0.012 / (0.02 * i_full)).abs() < 1e-9, "{m:?}");
        // a 0.3 A wire: the ripple is 4 % of it, no lead is worth having
        let s = TuneSettings { beta: 40.0, ..s };
        let (c, rules) = derive(&id, &s);
        assert!(c.supply.is_none());
        assert!(rules.iter().any(|r| r.key == "supply_inversion"));
        // a supply faster than two periods: nothing to invert
        let (c, _) = derive(&Identified { supply_tau_s: 0.0015, ..id.clone() }, &TuneSettings { beta: 1.99, ..s });
        assert!(c.supply.is_none());
    }

    #[test]
    fn the_preview_and_the_feedforward_horizon_follow_the_wire_and_the_harmonic_lead_the_loop() {
        let id = Identified {
            supply_tau_s: 0.0276,
            supply_slew_a_per_s: 485.0,
            transport_ticks: 2,
            sigma_i_a: 0.02,
            y_max_m: 0.0327,
            ..identified()
        };
        let water = TuneSettings { alpha: 30.76, beta: 3.46, alpha_m: 40.0, gamma: 20.0, s_max: 60.0, i_max: 30.0, tol_m: 60e-6 };
        let (w, _) = derive(&id, &water);
        let delay = 3.5e-3 + w.supply.unwrap().tau_c_s;
        let lead = w.harmonic_lead_s.unwrap();
        assert!((lead - (delay + 0.25 / 40.0)).abs() < 1e-12, "{w:?}");
        // in water the lead decides the preview; a wire that cools a hundred times slower
        // gets seconds of preview, and its harmonics keep a lead of milliseconds
        assert_eq!(w.preview_s, lead);
        let air = TuneSettings { alpha: 0.3, beta: 0.0346, alpha_m: 20.0, ..water };
        let (a, _) = derive(&id, &air);
        assert!(a.preview_s > 0.5 && a.harmonic_lead_s.unwrap() < 0.05, "{a:?}");
        assert!(a.validate().is_ok() && w.validate().is_ok());
        // the feed-forward differences over the loop delay in water, over a tenth of the
        // wire's time constant in air, and never over more than a second
        assert_eq!(w.ff_horizon_s, delay);
        assert!((a.ff_horizon_s - 0.1 / 0.3).abs() < 1e-12, "{a:?}");
        let still = TuneSettings { alpha: 0.06, ..air };
        let (st, _) = derive(&id, &still);
        assert_eq!(st.ff_horizon_s, Compensation::FF_HORIZON_MAX_S);
        assert!(st.validate().is_ok());
        // the model keeps the law's gain in water (its thermal time constant 2.6 loop
        // delays) and learns eight times faster in still air (1400)
        assert_eq!(w.harmonic_gamma, Some(20.0));
        assert_eq!(st.harmonic_gamma, Some(160.0));
        // between, in proportion: vortex air at alpha 3/s
        let vortex = TuneSettings { alpha: 3.0, ..air };
        let (v, _) = derive(&id, &vortex);
        let d = 3.5e-3 + v.supply.unwrap().tau_c_s;
        assert!((v.harmonic_gamma.unwrap() - 20.0 / (3.0 * d) / 8.0).abs() < 1e-9, "{v:?} {d}");
        // at the paper's 100 Hz, never more than the whole error a tick, as the law holds it
        let (st100, _) = derive(&Identified { dt: 0.01, ..id.clone() }, &still);
        assert_eq!(st100.harmonic_gamma, Some(100.0));
    }

    #[test]
    #[ignore]
    fn print_identified() {
        for (m, model) in [
            (Medium::Water0415, RigModel::WideBand),
            (Medium::Water0415, RigModel::Measured),
            (Medium::Water0167, RigModel::Measured),
            (Medium::VortexAir, RigModel::Measured),
            (Medium::StillAir, RigModel::Measured),
        ] {
            let p = RigParams { medium: m, variant: Variant::Paper, model, ..RigParams::default() };
            let (a, b) = m.table1().unwrap_or((30.76, 3.46));
            let mut io = SimCal::new(&p, 1000.0).unwrap();
            let s = TuneSettings { alpha: a, beta: b, alpha_m: 40.0, gamma: 20.0, s_max: 60.0, i_max: 30.0, tol_m: 60e-6 };
            let t0 = std::time::Instant::now();
            let id = identify(&mut io, s);
            eprintln!("{} {:?} {:?}: {:?}", m.name(), model, t0.elapsed(), id);
        }
    }
}
