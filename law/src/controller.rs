//! One channel's adaptive controller (docs/design.md section 4, the paper's law with its typos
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
//! This is the listed order of docs/design.md section 4 (inverse, law, observer, model output, adaptation)
//! with the adaptation of step 6 carried to the start of the next tick, where the measurement
//! that belongs to the new `T_hat` is available.

use crate::comp::{Compensation, SupplyState};
use crate::kp::{KpBuildError, KpModel, OperatorRange};
use crate::reference::Reference;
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
    /// What the product adds to the paper's law (all off in `paper` mode).
    #[serde(default)]
    pub comp: Compensation,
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
            comp: Compensation::off(),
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
        self.comp.validate().map_err(LawBuildError::Param)?;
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
    /// The thermal law's heating input u (A^2), after clamping to `[0, i_max^2]`. In the
    /// paper's law `u = i_cmd^2`; with supply inversion the command leads it.
    pub u: f64,
    /// Commanded current (A).
    pub i_cmd: f64,
    /// Normalised prediction error used by the adaptation.
    pub eps: f64,
}

/// One channel's controller state.
#[derive(Debug, Clone)]
pub struct ChannelController {
    lane: Lane,
    kp: KpModel,
    trig: Phases,
}

/// Everything of one channel's law but its KP model: the part a batch
/// ([`crate::batch::ControllerBank`]) keeps per channel while it lays the models out by
/// operator across channels. One channel's controller and one lane of a batch run the same
/// code on it, so they command the same currents.
#[derive(Debug, Clone)]
pub(crate) struct Lane {
    pub(crate) p: LawParams,
    /// `F^T F` of the regressor F at the current estimate (F itself is the model's operator
    /// outputs, read from its memory when the weights step: `KpModel::step_weights`).
    pub(crate) ff: f64,
    pub(crate) y_hat: f64,
    pub(crate) t_hat: f64,
    ad: f64,
    bd: f64,
    u_max: f64,
    /// Supply model (supply inversion on).
    supply: Option<SupplyState>,
    /// Integral of the displacement error (m).
    z: f64,
    /// Horizon of the feed-forward's difference (s).
    ff_h: f64,
    /// The feed-forward's scale at this control period
    /// ([`Compensation::feedforward_scale_at`]).
    ff_scale: f64,
    /// Displacement feedback gains at this period, proportional and integral
    /// ([`Compensation::feedback_gains_for`]).
    y_gains: (f64, f64),
    /// Learned harmonic corrections, one per known frequency of the reference.
    harm: [Harmonic; 2],
    /// Where the last tick's heating sat: +1 at `u_max`, -1 at 0, 0 between. The learners
    /// do not learn further in a direction the heating can no longer follow.
    sat: f64,
    /// The adaptation's step per unit of normalized error, `dt` times the law's own gain.
    gamma_dt: f64,
    /// The same with [`Compensation::harmonic_gain`]'s ([`Lane::gain`] picks).
    harm_gamma_dt: f64,
    /// The same with [`Compensation::adaptation_gain`]'s ([`Lane::gain`] picks).
    own_gamma_dt: f64,
    /// The periodic table ([`Compensation::periodic_rate`]).
    per: Periodic,
}

/// Where the periodic table stands for the reference's current frequency.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PeriodicState {
    /// The harmonic sinusoid runs; the heating's saturation is being counted.
    Watching,
    /// The table has taken over from the sinusoid.
    Active,
    /// The sinusoid keeps the frequency.
    Off,
}

/// The periodic table: a correction of the target temperature (K) in
/// [`crate::comp::PERIODIC_BINS`] bins over one period of the reference's frequency `f`,
/// learnt from the error period after period (iterative learning control).
#[derive(Debug, Clone)]
struct Periodic {
    f: f64,
    /// Time the frequency began (s).
    t0: f64,
    state: PeriodicState,
    /// Ticks, and ticks with the heating at a limit, in the watched period.
    ticks: u32,
    saturated: u32,
    table: [f64; crate::comp::PERIODIC_BINS],
}

impl Periodic {
    fn new() -> Periodic {
        Periodic { f: 0.0, t0: 0.0, state: PeriodicState::Off, ticks: 0, saturated: 0, table: [0.0; crate::comp::PERIODIC_BINS] }
    }

    /// Bin of time `t` and the fraction of the way to the next (linear interpolation and
    /// its transpose for learning).
    #[inline]
    fn bin(&self, t: f64) -> (usize, usize, f64) {
        let n = crate::comp::PERIODIC_BINS;
        let q = (t * self.f).rem_euclid(1.0) * n as f64;
        let i = q.floor();
        let b = (i as usize) % n;
        (b, (b + 1) % n, q - i)
    }
}

/// What the law asks of a KP model's current memory after the weights have stepped.
pub(crate) trait ModelView {
    /// [`KpModel::inverse`].
    fn inverse(&self, r: f64) -> f64;
    /// [`KpModel::inverse2`].
    fn inverse2(&self, r1: f64, r2: f64) -> (f64, f64);
    /// The major loop's stroke: the sum of the weights (Eq. 6 order) times the span.
    fn stroke(&self) -> f64;
}

impl ModelView for KpModel {
    #[inline]
    fn inverse(&self, r: f64) -> f64 {
        KpModel::inverse(self, r)
    }
    #[inline]
    fn inverse2(&self, r1: f64, r2: f64) -> (f64, f64) {
        KpModel::inverse2(self, r1, r2)
    }
    #[inline]
    fn stroke(&self) -> f64 {
        self.weights().iter().fold(0.0, |s, w| s + w) * self.range().span()
    }
}

/// One learned harmonic correction `a cos(w t) + b sin(w t)` (m) at frequency `f` (Hz; 0
/// for none).
#[derive(Debug, Clone, Copy, Default)]
struct Harmonic {
    f: f64,
    a: f64,
    b: f64,
}

impl Harmonic {
    /// One step of the learner along the error's projection `(da, db)`. Where the heating
    /// is saturated in the error's direction (`saturated`), more of this error cannot be
    /// delivered and adding it would wind the sinusoid up against the limit (to 9.8 mm on a
    /// 2.54 mm sine, before any anti-windup); but when the correction acts still decides
    /// where the saturation begins and ends. So there the sinusoid only turns, by the step's
    /// component along its phase over its amplitude, which it keeps. Freezing it instead left the
    /// lag the saturated half-cycles cause in place: still air, 0.381 mm, sine at 80 % of
    /// the rig's bandwidth 13.9 % frozen, 7.8 % turning (docs/controller.md).
    #[inline]
    fn learn(&mut self, da: f64, db: f64, saturated: bool) {
        if !saturated {
            self.a += da;
            self.b += db;
            return;
        }
        let n2 = self.a * self.a + self.b * self.b;
        if n2 > 0.0 {
            // k is the tangent of the turn; 1 - k^2 / 2 is 1 / sqrt(1 + k^2) to within k^4 / 2,
            // below round-off at the k of a tick (rate dt |e| / |h|), without a square root
            let k = (self.a * db - self.b * da) / n2;
            let s = 1.0 - 0.5 * k * k;
            (self.a, self.b) = ((self.a - k * self.b) * s, (self.b + k * self.a) * s);
        }
    }
}

/// The cosines and sines a harmonic correction needs at one tick, kept with the arguments
/// they were computed for: the channels of a batch usually share the reference's
/// frequencies, the tick's time and their lead, and then compute them once.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Phases {
    slots: [PhaseSlot; 2],
}

#[derive(Debug, Clone, Copy)]
struct PhaseSlot {
    /// `(f, t, lead, ff_h)` bit patterns the values belong to.
    key: [u64; 4],
    /// cos and sin at `t`, at `t + lead` and at `t + lead + ff_h`.
    cs: [f64; 6],
}

impl Default for PhaseSlot {
    fn default() -> Self {
        // NaN bits never equal a frequency's that is used (f > 0 is checked first)
        PhaseSlot { key: [f64::NAN.to_bits(); 4], cs: [0.0; 6] }
    }
}

impl Phases {
    #[inline]
    fn get(&mut self, k: usize, wf: f64, f: f64, t: f64, lead: f64, ff_h: f64) -> [f64; 6] {
        let key = [f.to_bits(), t.to_bits(), lead.to_bits(), ff_h.to_bits()];
        let s = &mut self.slots[k];
        // element by element: an array compare loads the just-built key as one vector, a
        // store-forwarding stall on every lane
        if !(s.key[0] == key[0] && s.key[1] == key[1] && s.key[2] == key[2] && s.key[3] == key[3]) {
            let (s0, c0) = (wf * t).sin_cos();
            let (s1, c1) = (wf * (t + lead)).sin_cos();
            let (s2, c2) = (wf * (t + lead + ff_h)).sin_cos();
            *s = PhaseSlot { key, cs: [c0, s0, c1, s1, c2, s2] };
        }
        s.cs
    }
}

/// What one tick of the law takes in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInput {
    /// Measured displacement (m); NaN for a missing sample.
    pub y: f64,
    /// Measured supply current (A); NaN when there is none.
    pub i_meas: f64,
    /// Reference now (m), what `y` is compared with.
    pub r: f64,
    /// Reference `preview_s` ahead (m), what the inverse is taken of.
    pub r_preview: f64,
    /// Reference `preview_s + max(dt, comp.ff_horizon_s)` ahead (m), for the feed-forward's
    /// derivative.
    pub r_preview_next: f64,
    /// Time of the sample (s), the phase of the harmonic correction.
    pub t: f64,
    /// The reference's known frequencies (Hz; 0 for none), from [`Reference::fundamental`].
    pub freqs: [f64; 2],
}

/// The reference's known frequencies as [`TickInput::freqs`] carries them.
#[inline]
pub(crate) fn reference_freqs(reference: &Reference) -> [f64; 2] {
    match reference.fundamental() {
        Some((f, other)) => [f, other.unwrap_or(0.0)],
        None => [0.0; 2],
    }
}

/// The model-reference thermal law's heating (A^2) for target `t_r` moving at `dt_r` from
/// the estimate `t_hat`, clamped to `[0, u_max]`: one expression for a channel and for a
/// batch's lanes.
#[inline(always)]
pub(crate) fn heating(alpha_m: f64, alpha: f64, beta: f64, u_max: f64, t_hat: f64, t_r: f64, dt_r: f64) -> f64 {
    ((alpha_m * (t_r - t_hat) + alpha * t_hat + dt_r) / beta).clamp(0.0, u_max)
}

impl Lane {
    fn new(p: LawParams) -> Lane {
        let ad = (-p.alpha * p.dt).exp();
        let bd = p.beta / p.alpha * (1.0 - ad);
        Lane {
            p,
            ff: 0.0,
            y_hat: 0.0,
            t_hat: 0.0,
            ad,
            bd,
            u_max: p.i_max * p.i_max,
            supply: p.comp.supply.map(|m| SupplyState::new(m, p.dt)),
            z: 0.0,
            ff_h: p.comp.ff_horizon_s.max(p.dt),
            ff_scale: p.comp.feedforward_scale_at(p.dt),
            y_gains: p.comp.feedback_gains_for(p.dt, p.alpha),
            harm: [Harmonic::default(); 2],
            sat: 0.0,
            gamma_dt: p.dt * p.gamma,
            harm_gamma_dt: p.dt * p.comp.harmonic_gain(p.gamma, p.dt),
            own_gamma_dt: p.dt * p.comp.adaptation_gain(p.gamma, p.dt),
            per: Periodic::new(),
        }
    }

    /// The tick's input at time `t` for a measurement `y`, `i_meas`: the reference now,
    /// `preview_s` ahead and the feed-forward's horizon beyond, each through `value` (the
    /// reference of this lane's channel at a time).
    #[inline]
    pub(crate) fn input(&self, y: f64, i_meas: f64, t: f64, freqs: [f64; 2], mut value: impl FnMut(f64) -> f64) -> TickInput {
        let r = value(t);
        let pv = self.p.comp.preview_s;
        let r_preview = if pv > 0.0 { value(t + pv) } else { r };
        let r_preview_next = if self.p.comp.feedforward { value(t + pv + self.ff_h) } else { r_preview };
        TickInput { y, i_meas, r, r_preview, r_preview_next, t, freqs }
    }

    /// The normalised prediction error of measurement `y` and the weights' gradient step
    /// along the regressor, `(eps, dt gamma eps)`; `None` for a missing sample (no
    /// adaptation this tick). `freqs` are the reference's known frequencies: where the
    /// harmonic learner learns them the model adapts at [`Compensation::harmonic_gamma`]
    /// (the law's own gain unless set, and the law's own while the periodic table carries
    /// the reference), elsewhere at [`Compensation::adapt_gamma`]. Both learners feed on the
    /// same error, and in water a model that learns a good part of it within one period
    /// takes the periodic part the harmonic learner is there for, and together they measured
    /// worse (water 0.415, tuned, sines of 2-7 Hz 1.4-2.7 % -> 2.6-5.0 % with the model at
    /// 200/s, and a 1 Hz sine 5-10 s after the flow fell to 0.167 m/s 5.3 % -> 7.0 %), while
    /// a step sequence, which the harmonic learner never sees, wants the fast model
    /// (docs/controller.md). In air the error is the model's own and the fast model wins
    /// (`smactl tune`'s rule for `harmonic_gamma`).
    #[inline]
    pub(crate) fn gain(&self, y: f64, freqs: [f64; 2]) -> Option<(f64, f64)> {
        if !y.is_finite() {
            return None;
        }
        let eps = (y - self.y_hat) / (1.0 + self.ff);
        let gamma_dt = if !self.harmonics_learn(freqs) {
            self.own_gamma_dt
        } else if self.table_carries(freqs) {
            self.gamma_dt
        } else {
            self.harm_gamma_dt
        };
        Some((eps, gamma_dt * eps))
    }

    /// Whether the harmonic learner learns on a reference whose known frequencies are
    /// `freqs`: it is on, and the reference has a first frequency (the rest may be 0).
    #[inline]
    fn harmonics_learn(&self, freqs: [f64; 2]) -> bool {
        self.p.comp.harmonic_rate > 0.0 && freqs[0] > 0.0
    }

    /// Whether the periodic table runs on a reference whose known frequencies are `freqs`:
    /// it is on, and the reference has exactly one frequency.
    #[inline]
    fn periodic_on(&self, freqs: [f64; 2]) -> bool {
        self.p.comp.periodic_rate > 0.0 && freqs[0] > 0.0 && freqs[1] == 0.0
    }

    /// Whether the table has taken this reference's frequency over from the sinusoid (not
    /// one it learnt on an earlier reference).
    #[inline]
    fn table_carries(&self, freqs: [f64; 2]) -> bool {
        self.periodic_on(freqs) && self.per.state == PeriodicState::Active && self.per.f == freqs[0]
    }

    /// Learn and evaluate the harmonic correction: returns its value at the harmonic lead
    /// (the preview unless set apart) and at the feed-forward's horizon beyond it.
    #[inline]
    fn harmonics(&mut self, x: &TickInput, trig: &mut Phases) -> (f64, f64) {
        let c = self.p.comp;
        if c.harmonic_rate <= 0.0 {
            return (0.0, 0.0);
        }
        let e = if x.y.is_finite() { x.r - x.y } else { 0.0 };
        let (mut now, mut next) = (0.0, 0.0);
        let w = 2.0 * std::f64::consts::PI;
        let lead = c.harmonic_lead();
        let carried = self.table_carries(x.freqs);
        for (k, &f) in x.freqs.iter().enumerate() {
            let hk = &mut self.harm[k];
            if f != hk.f {
                // a new frequency (or none): start over
                *hk = Harmonic { f, ..Harmonic::default() };
            }
            if f.is_nan() || f <= 0.0 {
                continue;
            }
            if k == 0 && carried {
                // the table carries this frequency (it was seeded with the sinusoid)
                continue;
            }
            let wf = w * f;
            let [c0, s0, c1, s1, c2, s2] = trig.get(k, wf, f, x.t, lead, self.ff_h);
            // the learned sinusoid must move slowly against its own period (the averaging
            // that makes the error's projection a gradient): at most a fixed fraction of
            // the frequency, whatever the configured rate
            let rate = c.harmonic_rate.min(crate::comp::HARMONIC_RATE_PER_RAD * wf);
            let g = 2.0 * rate * self.p.dt * e;
            hk.learn(g * c0, g * s0, e * self.sat > 0.0);
            let amp = (hk.a * hk.a + hk.b * hk.b).sqrt();
            if amp > c.harmonic_max_m {
                let s = c.harmonic_max_m / amp;
                hk.a *= s;
                hk.b *= s;
            }
            now += hk.a * c1 + hk.b * s1;
            next += hk.a * c2 + hk.b * s2;
        }
        (now, next)
    }

    /// Everything of a tick between the weights' step and the model's update: harmonic
    /// correction, inverse, displacement feedback, thermal law, supply inversion and the
    /// observer. Leaves the new estimate in `t_hat`; the caller brings the model's memory to
    /// it and stores the new `y_hat` and `ff`. (A batch runs the three parts itself, the
    /// thermal law on all its lanes at once.)
    #[inline]
    pub(crate) fn control<M: ModelView>(&mut self, x: &TickInput, eps: f64, m: &M, trig: &mut Phases) -> TickOutput {
        let (t_r, dtr) = self.target(x, m, trig);
        let (u, i_want) = self.thermal_law(t_r, dtr);
        self.finish(x, eps, t_r, u, i_want)
    }

    /// The target temperature and its rate: harmonic correction, inverse and displacement
    /// feedback.
    #[inline]
    pub(crate) fn target<M: ModelView>(&mut self, x: &TickInput, m: &M, trig: &mut Phases) -> (f64, f64) {
        let (r1, r2) = self.targets(x, trig);
        // the feed-forward's second inverse is on the same memory: both in one pass over it
        let (t_ref, t_ref_next) = if self.p.comp.feedforward { m.inverse2(r1, r2) } else { (m.inverse(r1), 0.0) };
        self.target_from(x, || m.stroke(), t_ref, t_ref_next)
    }

    /// What the inverse is taken of: the previewed reference with the harmonic correction,
    /// and the same at the feed-forward's horizon beyond (used with feed-forward only).
    #[inline]
    pub(crate) fn targets(&mut self, x: &TickInput, trig: &mut Phases) -> (f64, f64) {
        // the inverse of the reference alone: feedback added before the inverse would dither
        // the target across the model's output, where the inverse jumps between the rising
        // and the falling branch (the width of the dead band) from one tick to the next
        let h = self.harmonics(x, trig);
        (x.r_preview + h.0, x.r_preview_next + h.1)
    }

    /// The target temperature and its rate from the inverse's temperatures `t_ref` and (with
    /// feed-forward) `t_ref_next`: displacement feedback around the inverse, with `stroke`
    /// giving the model's major-loop stroke ([`ModelView::stroke`]; asked for only with the
    /// feedback on).
    #[inline]
    pub(crate) fn target_from(&mut self, x: &TickInput, stroke: impl FnOnce() -> f64, t_ref: f64, t_ref_next: f64) -> (f64, f64) {
        let c = self.p.comp;
        // displacement feedback around the inverse, as a temperature correction scaled by the
        // model's mean slope (input range over major-loop stroke)
        let mut t_r = t_ref;
        let feedback = c.y_kp > 0.0 || c.y_ki > 0.0;
        let periodic = self.periodic_on(x.freqs);
        if feedback || periodic {
            let e = if x.y.is_finite() { x.r - x.y } else { 0.0 };
            let stroke = stroke();
            let g = if stroke > 0.0 { (self.p.kp.s_max - self.p.kp.s_min) / stroke } else { 0.0 };
            if feedback {
                let (y_kp, y_ki) = self.y_gains;
                if e * self.sat <= 0.0 {
                    self.z = (self.z + y_ki * e * self.p.dt).clamp(-c.y_int_max, c.y_int_max);
                }
                t_r = (t_ref + g * (y_kp * e + self.z)).clamp(self.p.kp.s_min, self.p.kp.s_max);
            }
            if periodic {
                t_r = (t_r + self.periodic(x, e, g)).clamp(self.p.kp.s_min, self.p.kp.s_max);
            }
        }
        // feed-forward of the reference's motion through the inverse, both ends on this
        // tick's memory (between ticks the memory moves, and the inverse of one r with it)
        let dtr = if c.feedforward { (t_ref_next - t_ref) / self.ff_h * self.ff_scale } else { 0.0 };
        (t_r, dtr)
    }

    /// The periodic table's correction of the target temperature at this tick (K; 0 unless
    /// the table has taken over), after watching or learning: `e` is the displacement error
    /// and `g` the model's mean slope (K per m).
    #[inline]
    fn periodic(&mut self, x: &TickInput, e: f64, g: f64) -> f64 {
        use crate::comp::{
            PERIODIC_AHEAD_PERIODS, PERIODIC_BINS, PERIODIC_LAG_BINS, PERIODIC_SATURATED, PERIODIC_SMOOTH_PER_PERIOD,
            PERIODIC_WATCH_PERIODS,
        };
        let c = self.p.comp;
        let f = x.freqs[0];
        let per = &mut self.per;
        if f != per.f {
            // a new frequency: the sinusoid first, the table only where the loop's own lag
            // is within a bin of the period
            let lag = (c.supply.map_or(0.0, |m| m.tau_s) + c.harmonic_lead()) * f;
            let state = if lag < PERIODIC_LAG_BINS / PERIODIC_BINS as f64 { PeriodicState::Watching } else { PeriodicState::Off };
            *per = Periodic { f, t0: x.t, state, ..Periodic::new() };
        }
        let n = PERIODIC_BINS as f64;
        match per.state {
            PeriodicState::Off => 0.0,
            PeriodicState::Watching => {
                let periods = (x.t - per.t0) * f;
                if periods < PERIODIC_WATCH_PERIODS {
                    if periods >= PERIODIC_WATCH_PERIODS - 1.0 {
                        per.ticks += 1;
                        per.saturated += u32::from(self.sat != 0.0);
                    }
                    return 0.0;
                }
                if (per.saturated as f64) < PERIODIC_SATURATED * per.ticks as f64 {
                    per.state = PeriodicState::Off;
                    return 0.0;
                }
                // taking over: the table starts as the sinusoid's correction, in temperature
                // through the mean slope, and the sinusoid stops
                per.state = PeriodicState::Active;
                let h = self.harm[0];
                let w = 2.0 * std::f64::consts::PI * f;
                let lead = c.harmonic_lead();
                for (b, v) in per.table.iter_mut().enumerate() {
                    let tb = b as f64 / n / f + lead;
                    *v = g * (h.a * (w * tb).cos() + h.b * (w * tb).sin());
                }
                self.harm[0] = Harmonic { f: h.f, ..Harmonic::default() };
                self.apply_periodic(x.t)
            }
            PeriodicState::Active => {
                // learn: the error now, into the bins a little ahead
                let (i, j, w) = per.bin(x.t + PERIODIC_AHEAD_PERIODS / f);
                let k = c.periodic_rate * n * self.p.dt * f * g * e;
                let lim = 0.5 * (self.p.kp.s_max - self.p.kp.s_min);
                per.table[i] = (per.table[i] + k * (1.0 - w)).clamp(-lim, lim);
                per.table[j] = (per.table[j] + k * w).clamp(-lim, lim);
                // smooth the bin half a period away (not the one being applied) towards its
                // neighbours
                let (i, ..) = per.bin(x.t);
                let m = (i + PERIODIC_BINS / 2) % PERIODIC_BINS;
                let mean = 0.5 * (per.table[(m + PERIODIC_BINS - 1) % PERIODIC_BINS] + per.table[(m + 1) % PERIODIC_BINS]);
                per.table[m] += PERIODIC_SMOOTH_PER_PERIOD * n * self.p.dt * f * (mean - per.table[m]);
                self.apply_periodic(x.t)
            }
        }
    }

    /// The table's value at time `t`, interpolated between its bins.
    #[inline]
    fn apply_periodic(&self, t: f64) -> f64 {
        let (i, j, w) = self.per.bin(t);
        self.per.table[i] * (1.0 - w) + self.per.table[j] * w
    }

    /// The rest of the tick once the thermal law has given the heating `u` and the current
    /// `i_want = sqrt(u)`: where the heating sits, the supply inversion, the observer.
    #[inline]
    pub(crate) fn finish(&mut self, x: &TickInput, eps: f64, t_r: f64, u: f64, i_want: f64) -> TickOutput {
        let (y_hat, t_hat) = (self.y_hat, self.t_hat);
        self.sat = if u >= self.u_max {
            1.0
        } else if u <= 0.0 {
            -1.0
        } else {
            0.0
        };
        let (i_cmd, u_applied) = match self.supply.as_mut() {
            Some(s) => s.command(i_want, x.i_meas, self.p.i_max),
            None => (i_want, u),
        };
        self.observe(u_applied);
        TickOutput { r: x.r, y: x.y, y_hat, t_hat, t_r, u, i_cmd, eps }
    }

    /// The thermal law for target `t_r` moving at `dt_r` (0 without feed-forward): clamped u
    /// and current.
    #[inline]
    fn thermal_law(&self, t_r: f64, dt_r: f64) -> (f64, f64) {
        let u = heating(self.p.alpha_m, self.p.alpha, self.p.beta, self.u_max, self.t_hat, t_r, dt_r);
        (u, u.sqrt())
    }

    /// The heating's ceiling `i_max^2` (A^2).
    #[inline]
    pub(crate) fn u_max(&self) -> f64 {
        self.u_max
    }

    /// Observer step with the applied `u`.
    #[inline]
    fn observe(&mut self, u: f64) {
        self.t_hat = self.ad * self.t_hat + self.bd * u;
    }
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
    pub fn with_model(mut p: LawParams, mut kp: KpModel) -> Result<Self, LawBuildError> {
        // the model's grid is the law's input range (the target temperature's clamp)
        p.kp.s_min = kp.s_min();
        p.kp.s_max = kp.s_max();
        p.kp.k = kp.k();
        p.validate()?;
        for w in kp.weights_mut() {
            *w = w.clamp(0.0, p.theta_max);
        }
        kp.reset_memory();
        let mut c = ChannelController { lane: Lane::new(p), kp, trig: Phases::default() };
        (c.lane.y_hat, c.lane.ff) = c.kp.update_with_norm(c.lane.t_hat);
        Ok(c)
    }

    /// A controller from its parts (a batch's lane and its model, memory and all).
    pub(crate) fn from_parts(lane: Lane, kp: KpModel) -> Self {
        ChannelController { lane, kp, trig: Phases::default() }
    }

    /// Its law without the model.
    pub(crate) fn lane(&self) -> &Lane {
        &self.lane
    }

    /// Its parts, for a batch to take in.
    pub(crate) fn into_parts(self) -> (Lane, KpModel) {
        (self.lane, self.kp)
    }

    /// Parameters.
    pub fn params(&self) -> &LawParams {
        &self.lane.p
    }
    /// The KP model (weights and memory).
    pub fn model(&self) -> &KpModel {
        &self.kp
    }
    /// Current temperature estimate.
    pub fn t_hat(&self) -> f64 {
        self.lane.t_hat
    }
    /// Current model prediction.
    pub fn y_hat(&self) -> f64 {
        self.lane.y_hat
    }

    /// Adaptation step: normalised gradient with projection onto `[0, theta_max]`; 0 and no
    /// step for a missing sample.
    #[inline]
    fn adapt(&mut self, y: f64, freqs: [f64; 2]) -> f64 {
        match self.lane.gain(y, freqs) {
            Some((eps, g)) => {
                // the memory has not moved since the last propagate: F is the regressor there
                self.kp.step_weights(g, self.lane.p.theta_max);
                eps
            }
            None => 0.0,
        }
    }

    /// Observer step with the applied `u`, then model output and regressor at the new estimate.
    #[inline]
    fn propagate(&mut self, u: f64) {
        self.lane.observe(u);
        (self.lane.y_hat, self.lane.ff) = self.kp.update_with_norm(self.lane.t_hat);
    }

    /// One tick from a measured displacement `y` (m) and the reference `r` (m) alone: no
    /// preview, no feed-forward motion, no measured current, no known frequencies (with
    /// [`Compensation::off`], the paper's law exactly). Non-finite `y` is treated as a missing
    /// sample: no adaptation this tick, the law runs on the model alone.
    pub fn step(&mut self, y: f64, r: f64) -> TickOutput {
        self.step_input(TickInput { y, i_meas: f64::NAN, r, r_preview: r, r_preview_next: r, t: 0.0, freqs: [0.0; 2] })
    }

    /// One tick at time `t` of channel `ch` of `reference`: evaluates the reference now and
    /// `preview_s` ahead and runs [`ChannelController::step_input`]. The one entry point of
    /// the pipeline, the in-process simulation and replay.
    pub fn tick(&mut self, y: f64, i_meas: f64, reference: &Reference, t: f64, ch: usize) -> TickOutput {
        let x = self.lane.input(y, i_meas, t, reference_freqs(reference), |t| reference.value(t, ch));
        self.step_input(x)
    }

    /// One tick with everything the law may use (see the module doc and [`crate::comp`]).
    pub fn step_input(&mut self, x: TickInput) -> TickOutput {
        let eps = self.adapt(x.y, x.freqs);
        let o = self.lane.control(&x, eps, &self.kp, &mut self.trig);
        (self.lane.y_hat, self.lane.ff) = self.kp.update_with_norm(self.lane.t_hat);
        o
    }
}

impl ChannelController {
    /// [`ChannelController::step`] with the inverse found by `iters` bisections of the input
    /// interval instead of exactly: the baseline the benchmark compares the exact inverse
    /// against. Not for control (its target temperature is only as good as `iters`).
    pub fn step_bisection_baseline(&mut self, y: f64, r: f64, iters: u32) -> TickOutput {
        let y_hat = self.lane.y_hat;
        let t_hat = self.lane.t_hat;
        let eps = self.adapt(y, [0.0; 2]);
        let t_r = self.kp.inverse_bisection(r, iters);
        let (u, i_cmd) = self.lane.thermal_law(t_r, 0.0);
        self.propagate(u);
        TickOutput { r, y, y_hat, t_hat, t_r, u, i_cmd, eps }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::comp::SupplyModel;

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
        let first_last = model_error_first_and_last(Compensation::off());
        assert!(first_last.1 < 0.2 * first_last.0, "first {} last {}", first_last.0, first_last.1);
    }

    /// The model's mean prediction error over the first and the last 500 ticks of 40 s on a
    /// plant that is exactly the controller's observer plus a scaled KP output.
    fn model_error_first_and_last(comp: Compensation) -> (f64, f64) {
        let p = LawParams { alpha: 30.0, beta: 3.5, alpha_m: 40.0, gamma: 20.0, dt: 0.001, comp, ..LawParams::default() };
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
        (err_first, err_last)
    }

    #[test]
    fn the_model_adapts_at_the_laws_gain_where_the_harmonic_learner_learns() {
        let comp = Compensation { adapt_gamma: Some(200.0), ..Compensation::product() };
        let p = LawParams { dt: 0.001, gamma: 20.0, comp, ..LawParams::default() };
        let lane = Lane::new(p);
        let (_, steps) = lane.gain(0.001, [0.0; 2]).unwrap();
        let (_, sine) = lane.gain(0.001, [1.0, 0.0]).unwrap();
        assert!((steps / sine - 10.0).abs() < 1e-9, "{steps} {sine}");
        // with the harmonic learner off, the fast gain for every reference
        let lane = Lane::new(LawParams { comp: Compensation { harmonic_rate: 0.0, ..comp }, ..p });
        assert_eq!(lane.gain(0.001, [1.0, 0.0]), lane.gain(0.001, [0.0; 2]));
    }

    #[test]
    fn the_harmonic_gain_applies_while_the_sinusoid_learns_and_the_laws_under_the_table() {
        let comp = Compensation { adapt_gamma: Some(1000.0), harmonic_gamma: Some(160.0), ..Compensation::product() };
        let p = LawParams { dt: 0.001, gamma: 20.0, comp, ..LawParams::default() };
        let lane = Lane::new(p);
        let (_, steps) = lane.gain(0.001, [0.0; 2]).unwrap();
        let (_, sine) = lane.gain(0.001, [1.0, 0.0]).unwrap();
        let (_, eq27) = lane.gain(0.001, [1.0, 0.1]).unwrap();
        assert!((steps / sine - 1000.0 / 160.0).abs() < 1e-9 && sine == eq27, "{steps} {sine} {eq27}");
        // the slow wire's sine the table takes over: from then on, the law's 20/s
        let (c, _) = periodic_pair(slow_wire(), 0.05, 3.0, |_, _| 0.006);
        assert_eq!(c.lane.per.state, PeriodicState::Active);
        let mut lane = Lane::new(LawParams { comp: Compensation { harmonic_gamma: Some(160.0), ..c.lane.p.comp }, ..c.lane.p });
        lane.per = c.lane.per.clone();
        let (_, carried) = lane.gain(0.001, [0.05, 0.0]).unwrap();
        let (_, other) = lane.gain(0.001, [0.07, 0.0]).unwrap();
        assert!((other / carried - 8.0).abs() < 1e-9, "{carried} {other}");
    }

    #[test]
    fn the_default_controllers_own_adaptation_gain_learns_faster_than_the_laws() {
        // the paper's step per tick at 1 kHz (200/s) against the law's 20/s, the paper's law otherwise
        let slow = model_error_first_and_last(Compensation::off());
        let fast = model_error_first_and_last(Compensation { adapt_gamma: Some(200.0), ..Compensation::off() });
        assert!(fast.0 < 0.5 * slow.0, "first 0.5 s: {} at 200/s against {} at 20/s", fast.0, slow.0);
    }

    #[test]
    fn a_saturated_harmonic_learner_turns_its_sinusoid_and_keeps_its_amplitude() {
        // the error's projection at 45 degrees, the sinusoid at 0: saturated, it turns to the
        // error's phase and stays 1 mm; unsaturated, it takes the whole step
        let mut h = Harmonic { f: 1.0, a: 1e-3, b: 0.0 };
        for _ in 0..20_000 {
            h.learn(1e-6, 1e-6, true);
        }
        // kept to within k^4 a step (k of 1e-3 at the start here), and never grown
        let amp = h.a.hypot(h.b);
        assert!(amp <= 1e-3 && amp > 1e-3 * (1.0 - 1e-9), "amplitude {amp}");
        assert!((h.b.atan2(h.a) - std::f64::consts::FRAC_PI_4).abs() < 1e-6, "phase {}", h.b.atan2(h.a));
        let mut u = Harmonic { f: 1.0, a: 1e-3, b: 0.0 };
        u.learn(1e-6, 2e-6, false);
        assert_eq!((u.a, u.b), (1e-3 + 1e-6, 2e-6));
        // nothing learned has no phase to turn
        let mut z = Harmonic { f: 1.0, ..Harmonic::default() };
        z.learn(1e-6, 1e-6, true);
        assert_eq!((z.a, z.b), (0.0, 0.0));
    }

    /// A controller with the product's compensation and one without the periodic table,
    /// ticked for `periods` of a sine at `f` Hz on measurements `y(t, r)`: both, and the
    /// first tick at which their commands differed (None: never).
    fn periodic_pair(p: LawParams, f: f64, periods: f64, y: impl Fn(f64, f64) -> f64) -> (ChannelController, Option<usize>) {
        let p = LawParams { dt: 1e-3, comp: Compensation::product(), ..p };
        let mut on = ChannelController::new(p).unwrap();
        let mut off = ChannelController::new(LawParams { comp: Compensation { periodic_rate: 0.0, ..p.comp }, ..p }).unwrap();
        let r = Reference::Sine { offset: 0.006, amplitude: 0.004, freq_hz: f, phase_rad: 0.0 };
        let mut first = None;
        for k in 0..(periods / f / p.dt) as usize {
            let t = k as f64 * p.dt;
            let yk = y(t, r.value(t, 0));
            let (a, b) = (on.tick(yk, f64::NAN, &r, t, 0), off.tick(yk, f64::NAN, &r, t, 0));
            if a != b && first.is_none() {
                first = Some(k);
            }
        }
        (on, first)
    }

    /// An air-cooled wire's law with 1 A to spare: holding mid-range takes a fraction of
    /// i_max^2, swinging it at the reference model's rate takes several times i_max^2.
    fn slow_wire() -> LawParams {
        LawParams { alpha: 0.1, beta: 5.0, alpha_m: 1.0, i_max: 1.0, ..LawParams::default() }
    }

    #[test]
    fn the_periodic_table_takes_over_after_two_periods_where_the_heating_saturates() {
        // a slow wire (air-cooled) with little current to spare, asked for a sine it cannot
        // follow: the heating sits at i_max and at 0 A, and the loop's lag (24.5 ms supply,
        // 20 ms lead) is far below a bin of the 20 s period
        let (c, first) = periodic_pair(slow_wire(), 0.05, 3.0, |_, _| 0.006);
        assert_eq!(c.lane.per.state, PeriodicState::Active);
        let k = first.expect("the table changed nothing");
        assert!((40_000..40_010).contains(&k), "the table acted at tick {k}, not after the two watched periods");
        // the sinusoid handed over its correction and stopped
        assert_eq!((c.lane.harm[0].a, c.lane.harm[0].b), (0.0, 0.0));
        assert!(c.lane.per.table.iter().any(|v| *v != 0.0));
    }

    #[test]
    fn a_table_learnt_on_a_sine_does_not_silence_the_sinusoid_on_a_later_reference() {
        // the table takes a 0.05 Hz sine over; then Eq. 27, whose faster component is the
        // same 0.05 Hz but which has two frequencies, where only the sinusoids learn
        let (mut c, _) = periodic_pair(slow_wire(), 0.05, 3.0, |_, _| 0.006);
        assert_eq!(c.lane.per.state, PeriodicState::Active);
        let r = Reference::Eq27 { freq_hz: 0.05 };
        for k in 60_000..62_000 {
            c.tick(0.006, f64::NAN, &r, k as f64 * 1e-3, 0);
        }
        let h = c.lane.harm[0];
        assert!(h.a != 0.0 || h.b != 0.0, "the first sinusoid stayed frozen: {h:?}");
    }

    #[test]
    fn the_periodic_table_stays_off_where_the_loop_lags_a_bin_or_the_heating_does_not_saturate() {
        // the same wire at 1 Hz, where it saturates more: 44.5 ms of lag is 2.8 bins of the
        // period
        let (c, first) = periodic_pair(slow_wire(), 1.0, 4.0, |_, _| 0.006);
        assert_eq!((c.lane.per.state, first), (PeriodicState::Off, None));
        assert_eq!(c.lane.per.ticks, 0, "turned off by the lag before any watching");
        // a water-cooled wire with current to spare, following the reference at 0.05 Hz
        let (c, first) = periodic_pair(LawParams::default(), 0.05, 3.0, |_, r| r);
        assert_eq!((c.lane.per.state, first), (PeriodicState::Off, None));
        let per = &c.lane.per;
        assert!(per.ticks >= 19_999 && (per.saturated as f64) < 0.55 * per.ticks as f64, "{} of {}", per.saturated, per.ticks);
    }

    #[test]
    fn paper_mode_tick_equals_the_paper_step() {
        // with every compensation part off, tick() is the paper's law bit for bit
        let p = LawParams { dt: 1e-3, ..LawParams::default() };
        let (mut a, mut b) = (ChannelController::new(p).unwrap(), ChannelController::new(p).unwrap());
        let r = Reference::Eq27 { freq_hz: 2.0 };
        for k in 0..3000 {
            let t = k as f64 * 1e-3;
            let y = 0.006 + 0.002 * (7.0 * t).sin();
            let oa = a.tick(y, 12.0, &r, t, 0);
            let ob = b.step(y, r.value(t, 0));
            assert_eq!(oa, ob, "tick {k}");
        }
    }

    #[test]
    fn compensation_never_commands_outside_zero_and_i_max() {
        // violent, noisy, non-finite inputs; every part on with strong gains
        let comp = Compensation { y_kp: 5.0, y_ki: 50.0, harmonic_rate: 20.0, ..Compensation::product() };
        let p = LawParams { dt: 1e-3, i_max: 12.0, comp, ..LawParams::default() };
        let mut c = ChannelController::new(p).unwrap();
        let r = Reference::Sine { offset: 0.006, amplitude: 0.004, freq_hz: 10.0, phase_rad: 0.0 };
        let mut seed = 12345u64;
        for k in 0..20_000 {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
            let y = match k % 97 {
                0 => f64::NAN,
                1 => 1.0,
                2 => -1.0,
                _ => 0.03 * u,
            };
            let i_meas = if k % 13 == 0 { f64::NAN } else { 40.0 * u - 5.0 };
            let o = c.tick(y, i_meas, &r, k as f64 * 1e-3, 0);
            assert!((0.0..=12.0).contains(&o.i_cmd), "tick {k}: {}", o.i_cmd);
            assert!(o.t_hat.is_finite() && o.t_r.is_finite());
        }
    }

    #[test]
    fn supply_inversion_brings_a_lagging_supply_to_the_wanted_current_sooner() {
        // a first-order 24.5 ms supply, asked for a step to 10 A: the inverted command gets the
        // output within 5 % several times sooner than the plain command
        let dt = 1e-3;
        let settle = |inv: bool| {
            let m = SupplyModel { use_measured_current: true, ..SupplyModel::default() };
            let mut s = SupplyState::new(m, dt);
            let a = (-dt / 0.0245f64).exp();
            let mut i = 0.0f64;
            for k in 0..500 {
                let cmd = if inv { s.command(10.0, i, 30.0).0 } else { 10.0 };
                assert!((0.0..=30.0).contains(&cmd));
                let target = cmd + (i - cmd) * a;
                i += (target - i).clamp(-370.0 * dt, 370.0 * dt);
                if (i - 10.0).abs() < 0.5 {
                    return k;
                }
            }
            500
        };
        let (plain, inverted) = (settle(false), settle(true));
        assert!(inverted * 2 < plain, "plain {plain} ticks, inverted {inverted} ticks");
    }

    #[test]
    fn bad_compensation_parameters_name_themselves() {
        let mut p = LawParams::default();
        p.comp.preview_s = -0.1;
        assert_eq!(ChannelController::new(p).unwrap_err(), LawBuildError::Param("comp.preview_s"));
        let mut p = LawParams { comp: Compensation::product(), ..LawParams::default() };
        p.comp.supply.as_mut().unwrap().tau_s = f64::NAN;
        assert_eq!(ChannelController::new(p).unwrap_err(), LawBuildError::Param("comp.supply.tau_s"));
        let mut p = LawParams::default();
        p.comp.harmonic_lead_s = Some(f64::INFINITY);
        assert_eq!(ChannelController::new(p).unwrap_err(), LawBuildError::Param("comp.harmonic_lead_s"));
        // seconds of preview are a slow wire's, not a mistake
        let mut p = LawParams::default();
        p.comp.preview_s = 3.0;
        assert!(ChannelController::new(p).is_ok());
    }
}
