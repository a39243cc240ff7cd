//! What the product's default controller adds to the paper's law. Every part is a plain
//! parameter with an "off" value, and [`Compensation::off`] (the `paper` mode) turns them all
//! off, so the paper's law stays a faithful reproduction. Pure, like the rest of the law.
//!
//! The parts, in the order a tick uses them:
//! - **preview** (`preview_s`): the reference is known ahead, so the inverse is taken of
//!   `r(t + preview_s)`; it hides the delays the loop cannot remove (the supply's remaining
//!   lag, the wire's heat-up).
//! - **displacement feedback around the inverse** (`y_kp`, `y_ki`): the target the inverse
//!   turns into a temperature is `r(t + preview) + y_kp e + y_ki int(e)`, `e = r(t) - y(t)`,
//!   so the KP model's error (the wide-band rig's dead band after each reversal, which the 5.8 K ridges
//!   and the slow adaptation only chase) is corrected through the inverse, where it is
//!   linearised by the model's slope. The integral is clamped to `y_int_max`. `y_kp` is the
//!   gain at the loop delay it was tuned at (1 kHz with the supply inversion's 8 ms:
//!   `1.5 dt + tau_c` = 9.5 ms, where the stability edge is `y_kp` 2-3); a slower loop gets it
//!   scaled, with `y_ki`, by the square of 9.5 ms over its own delay
//!   ([`Compensation::feedback_gains_at`]): at the paper's 100 Hz, `y_kp` 1 unscaled
//!   limit-cycles (fig11 case 119 % RMS).
//! - **reference-derivative feed-forward** (`feedforward`): the thermal law becomes
//!   `u = (alpha_m (T_r - T_hat) + alpha T_hat + dT_r/dt) / beta`, so T_hat follows a moving
//!   target without the reference model's lag `1/alpha_m`. A slower loop delivers that rate
//!   late, so it is scaled like the feedback, by the square of 9.5 ms over the loop's delay
//!   ([`Compensation::feedforward_scale_at`]): unscaled at 100 Hz, the fig11 case with alpha
//!   halved broke into a limit cycle late in the run.
//! - **supply inversion** (`supply`): a model of the supply (first order with time constant
//!   `tau_s`, slew limit, `0..i_max`, cannot sink) turns the wanted current into a command
//!   that brings the supply's output to it with the faster time constant `tau_c_s`; the model
//!   is re-anchored every tick on the measured current when there is one, so a mis-set
//!   `tau_s` changes only the lead's gain, never an integrated state. The observer is then fed
//!   the supply's modelled output, not the command.
//!
//! - **harmonic learning** (`harmonic_rate`): for references with known frequencies (sine,
//!   wave, Eq. 27's two components) a learned sinusoid per frequency is added to the target
//!   before the inverse (adaptive feed-forward cancellation, a repetitive-control relative).
//!   It is evaluated `harmonic_lead_s` ahead (the preview unless set apart): the lead that
//!   keeps its learning stable is the loop's delay, while a slow wire wants seconds of
//!   preview, and a learner evaluated that far ahead tips over. Where the heating is
//!   saturated in the error's direction the sinusoid only turns its phase and keeps its
//!   amplitude (the learner's anti-windup): more of that error cannot be delivered, but when
//!   the correction acts still moves where the saturation begins and ends.
//! - **the periodic table** (`periodic_rate`): where the heating spends most of a period
//!   at its limits (a wire driven near the edge of its bandwidth, cooling at 0 A for half of
//!   every period), one sinusoid can shift the correction but not shape when the heating
//!   starts and stops. There a table of the target temperature's correction over one
//!   period, learnt period after period (iterative learning control), takes over from the
//!   sinusoid ([`PERIODIC_BINS`] and the constants beside it say when and how).
//! - **the model's own adaptation gain** (`adapt_gamma`): the KP model learns at this rate
//!   instead of the law's `gamma` where the harmonic learner does not run (a step sequence,
//!   any reference without a known frequency). `smactl tune` sets it to one over the
//!   control period (the whole error per tick); the product's untuned default leaves it unset.
//!
//! The gains were set on the wide-band rig (docs/plant.md section 0). Measured effect of each
//! part there, switched off alone (water 0.415 m/s paper-matched, 1 kHz, fig11 case / 10 Hz
//! at half the reachable amplitude; RMS error % of p-p;
//! `cargo run --release -p smactl --features examples --example ablation -- wide-band`): all on 4.6 % / 10.9 %; preview off
//! 4.5 % / 212 %; feed-forward off 4.4 % (current step 0.74 A instead of 0.38 A) / 188 %;
//! displacement feedback off 8.6 % / 10.9 %; supply inversion off 7.5 % / 322 %; harmonic
//! learning off 10.4 % (amplitude ratio 1.43) / 11.0 %. The paper's law: 17.9 % (100 Hz) /
//! 39.5 %. Choices that measured
//! worse and were dropped: the feedback added to the target before the inverse (current
//! chatter 2.5-4 A RMS per tick: the target dithers across the model output, where the
//! inverse jumps across the dead band), a one-tick difference for the feed-forward
//! (chatter from the inverse's flat stretches; 10 ms and 20 ms horizons measured 0.54 A and
//! 0.28 A), and `y_kp` 2-3 (4.7-6.9 % at best, 85-97 % where it limit-cycles). On the
//! measured rig (the default) all on gives 1.6 % / 6.6 %; feed-forward and the feedback cost
//! accuracy at 10 Hz (4.4 % and 4.2 % without them) and the supply inversion earns little
//! (7.1 % without it): their constants describe the wide-band rig (docs/controller.md).
//! `smactl tune` derives them from the rig it runs on instead; `smactl sweep`
//! re-measures the all-on figures.

use serde::{Deserialize, Serialize};

/// The harmonic learner's rate at a frequency is at most this fraction of the frequency
/// (rad/s): adaptive feed-forward cancellation is a gradient on the error's projection only
/// while the learned sinusoid changes little over one of its periods. The configured rate
/// (1/s) was chosen at 2 Hz and above, where this bound does not bind; at the slow
/// references of air-cooled rigs (0.01-0.1 Hz) the learner ran many times faster than a
/// period and became a resonant feedback: still air, 0.508 mm wire, a sine at a quarter of
/// the rig's bandwidth (0.012 Hz): 14.9 % RMS unbounded, 0.17 % with this bound and
/// [`Y_KI_PER_ALPHA`] (the paper's law: 0.26 %; `cargo run --release -p smactl --features examples --example
/// matrix_ablation`). A phase advance for the learner, from an online estimate of the
/// loop's lag, was tried and dropped: it gained little once bounded, and unbounded it tipped
/// a marginal case (the wide-band rig at 100 Hz with alpha halved) into chatter.
pub const HARMONIC_RATE_PER_RAD: f64 = 0.3;

/// The displacement feedback's integral rate is at most this multiple of the wire's
/// calibrated cooling rate alpha: an integral that outruns the slowest way the wire can
/// move (passive cooling) winds up over every down-stroke. The configured 5/s was set in
/// water (alpha 30/s), where this bound does not bind. Measured on a build of this work that
/// also had a phase-advanced harmonic learner (since dropped): in vortex-cooled air (alpha
/// 0.6/s, 0.508 mm wire, sine at a quarter of the rig's bandwidth) the bound took the RMS
/// error from 1.22 % to 0.84 %, in still air (alpha 0.06/s, Eq. 27) from 4.20 % to 0.36 %
/// (`cargo run --release -p smactl --features examples --example matrix_ablation`; now 0.71 % and 0.21 %).
pub const Y_KI_PER_ALPHA: f64 = 1.0;

/// The product's periodic learning rate ([`Compensation::periodic_rate`]), 0.3 of the error
/// a period. Measured on still air 0.381 mm, sine at 80 % of the bandwidth, the table on
/// from the start in place of the sinusoid, unsmoothed and learning at t itself: 0.1 ->
/// 6.35 %, 0.3 -> 5.40 %, 0.6 -> 11.7 % (the table overshoots); the sinusoid alone 7.63 %.
pub const PERIODIC_RATE: f64 = 0.3;

/// Bins of the periodic table over one period of the reference.
pub const PERIODIC_BINS: usize = 64;

/// The periodic table takes over from the harmonic sinusoid only where the supply's time
/// constant and the harmonic lead together are below one bin of the period
/// (`(tau_s + lead) f < 1 / PERIODIC_BINS`). The table's gain over the sinusoid is its fine
/// structure in phase; a loop whose own lag spans more than a bin smears that structure,
/// and the table then learns against the loop instead of through it. Measured on the
/// matrix's cells whose heating saturates (below): in still air the lag is 0.001-0.0095 of
/// the period, and the table gained; in vortex air and water it is 0.021 and more, and the
/// table lost or went unstable (vortex air 0.254 mm, sine at 80 % of the bandwidth,
/// 9.4 -> 27.8 %; water 0.167 m/s, 0.381 mm, 4.2 -> 87.7 %).
pub const PERIODIC_LAG_BINS: f64 = 1.0;

/// The sinusoid runs for this many periods of a new frequency; the table takes over at the
/// end of them if the heating sat at a limit for at least [`PERIODIC_SATURATED`] of the
/// last period's ticks. The first period is the warm-up, whose saturation says nothing.
pub const PERIODIC_WATCH_PERIODS: f64 = 2.0;

/// See [`PERIODIC_WATCH_PERIODS`]. Measured over the second period with the sinusoid on, on
/// the still-air rigs: 0.02-0.48 at 25 and 50 % of the bandwidth, 0.70-0.87 at 80 %.
pub const PERIODIC_SATURATED: f64 = 0.55;

/// The error at time t is learnt into the bin this many periods ahead of t. Measured as
/// for [`PERIODIC_RATE`], smoothed: at t itself 5.15 %, 0.05 ahead 4.84 %; unsmoothed, 0.03
/// behind (a delay) 5.68 % against 5.40 % at t. Chosen by that measurement; no model of
/// the saturated loop here predicts its sign.
pub const PERIODIC_AHEAD_PERIODS: f64 = 0.05;

/// Each period the table is smoothed this many times towards its neighbours' mean (one bin
/// at a time, a low-pass over phase): without it the bins' independent noise grows each
/// period. Measured as for [`PERIODIC_RATE`], learning 0.05 ahead: 0 -> 5.34 %, 1 -> 4.95 %,
/// 3 -> 4.84 %.
pub const PERIODIC_SMOOTH_PER_PERIOD: f64 = 3.0;

/// The supply model used to invert the supply's lag.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupplyModel {
    /// First-order time constant of the supply (s).
    pub tau_s: f64,
    /// Slew limit of the supply (A/s).
    pub slew_a_per_s: f64,
    /// Time constant the inversion asks of the supply's output (s), below `tau_s`.
    pub tau_c_s: f64,
    /// Re-anchor the model on the measured current each tick (when the sample has one).
    pub use_measured_current: bool,
}

impl Default for SupplyModel {
    /// The wide-band rig's supply (docs/plant.md section 6): 24.5 ms, 370 A/s. The measured
    /// rig's HP structure (a load pole behind the output capacitor) is not this model's shape.
    fn default() -> Self {
        SupplyModel { tau_s: 0.0245, slew_a_per_s: 370.0, tau_c_s: 0.008, use_measured_current: true }
    }
}

/// The additions to the paper's law (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Compensation {
    /// Preview of the reference (s); 0 is off.
    pub preview_s: f64,
    /// Reference-derivative feed-forward in the thermal law.
    pub feedforward: bool,
    /// Horizon of the feed-forward's difference quotient (s), at least one period: the KP
    /// inverse is piecewise linear with flat stretches, so a one-tick difference jumps.
    pub ff_horizon_s: f64,
    /// Proportional displacement feedback around the inverse (m per m); 0 is off.
    pub y_kp: f64,
    /// Integral displacement feedback around the inverse (1/s); 0 is off.
    pub y_ki: f64,
    /// Bound of the integral term (m).
    pub y_int_max: f64,
    /// Supply inversion; `None` is off.
    pub supply: Option<SupplyModel>,
    /// Learning rate of the harmonic correction for periodic references (1/s); 0 is off.
    /// At each of the reference's known frequencies it learns a sinusoid `a cos + b sin`
    /// added to the target before the inverse, driven by the error's projection on that
    /// frequency (adaptive feed-forward cancellation). Being a pure sinusoid it never reverses
    /// the temperature's direction between the reference's own reversals, which matters on a
    /// wire with a dead band after every reversal.
    pub harmonic_rate: f64,
    /// Bound of each learned harmonic's amplitude (m).
    pub harmonic_max_m: f64,
    /// Time ahead the learned harmonics are evaluated at (s), the phase lead that keeps
    /// their learning stable across the loop's delay; `None` is the preview's. Separate from
    /// the preview because the two want different times on a slow wire: the preview hides
    /// the wire's own response time (seconds in still air), while a learner evaluated that
    /// far ahead leads past its phase margin and tips over.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub harmonic_lead_s: Option<f64>,
    /// The KP model's adaptation gain (1/s) in place of the law's `gamma` where the harmonic
    /// learner is not learning (references without a known frequency, or `harmonic_rate`
    /// 0); `None` keeps the law's. The normalized gradient moves the model's output by
    /// `dt gamma ff/(1 + ff)` of its error each tick, so the paper's 20/s at its 100 Hz
    /// learns a fifth of the error per sample and the same 20/s sampled at 1 kHz a
    /// fiftieth. Capped at `1/dt` (a step never past the error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adapt_gamma: Option<f64>,
    /// The KP model's adaptation gain (1/s) in place of the law's `gamma` where the harmonic
    /// learner learns (a reference with known frequencies) and the periodic table has not
    /// taken over; `None` keeps the law's. `smactl tune` raises it above the law's on wires
    /// whose thermal time constant is long against the loop's delay
    /// ([`Compensation::harmonic_gain`] and tune's rule say why).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub harmonic_gamma: Option<f64>,
    /// The periodic table's learning rate: the fraction of the error (through the model's
    /// mean slope) each bin learns per period; 0 is off, at most 1. Only on
    /// single-frequency references, and only where [`PERIODIC_LAG_BINS`] and
    /// [`PERIODIC_SATURATED`] let it take over from the harmonic sinusoid.
    #[serde(default)]
    pub periodic_rate: f64,
}

impl Default for Compensation {
    fn default() -> Self {
        Compensation::product()
    }
}

impl Compensation {
    /// Everything off: the paper's law.
    pub const fn off() -> Self {
        Compensation {
            preview_s: 0.0,
            feedforward: false,
            ff_horizon_s: 0.0,
            y_kp: 0.0,
            y_ki: 0.0,
            y_int_max: 0.0,
            supply: None,
            harmonic_rate: 0.0,
            harmonic_max_m: 0.0,
            harmonic_lead_s: None,
            adapt_gamma: None,
            harmonic_gamma: None,
            periodic_rate: 0.0,
        }
    }

    /// The product's default.
    pub fn product() -> Self {
        Compensation {
            preview_s: 0.02,
            feedforward: true,
            ff_horizon_s: 0.02,
            y_kp: 1.0,
            y_ki: 5.0,
            y_int_max: 0.003,
            supply: Some(SupplyModel::default()),
            harmonic_rate: 1.0,
            harmonic_max_m: 0.01,
            harmonic_lead_s: None,
            adapt_gamma: None,
            harmonic_gamma: None,
            periodic_rate: PERIODIC_RATE,
        }
    }

    /// Longest preview (s): a few thermal time constants of the slowest rig the product
    /// knows (still air, 1/alpha about 17 s for a 0.508 mm wire); beyond that a preview
    /// is a configuration mistake, not a lead.
    pub const PREVIEW_MAX_S: f64 = 30.0;

    /// Longest feed-forward horizon (s): a difference over more than a second is no longer a
    /// rate of the reference but its trend over the slowest wire's response.
    pub const FF_HORIZON_MAX_S: f64 = 1.0;

    /// The time ahead the learned harmonics are evaluated at (s).
    pub fn harmonic_lead(&self) -> f64 {
        self.harmonic_lead_s.unwrap_or(self.preview_s)
    }

    /// The largest adaptation gain (1/s) at control period `dt`: a gain the whole normalized
    /// error per tick, so a step never goes past the error.
    pub fn max_adaptation_gain(dt: f64) -> f64 {
        1.0 / dt
    }

    /// `set` where set, held to [`Self::max_adaptation_gain`]; else the law's `gamma`.
    fn gain_or(set: Option<f64>, gamma: f64, dt: f64) -> f64 {
        set.map_or(gamma, |g| g.min(Self::max_adaptation_gain(dt)))
    }

    /// The adaptation gain (1/s) a law whose own is `gamma` runs at control period `dt`:
    /// [`Compensation::adapt_gamma`] where set, at most `1/dt`; else `gamma` unchanged.
    pub fn adaptation_gain(&self, gamma: f64, dt: f64) -> f64 {
        Self::gain_or(self.adapt_gamma, gamma, dt)
    }

    /// The adaptation gain (1/s) a law whose own is `gamma` runs at control period `dt` while
    /// the harmonic learner learns: [`Compensation::harmonic_gamma`] where set, at most
    /// `1/dt`; else `gamma` unchanged. Where the periodic table carries the reference the
    /// law keeps `gamma` (`Lane::gain`): two learners of one periodic error fight, as the
    /// table and a learning sinusoid did (docs/controller.md).
    pub fn harmonic_gain(&self, gamma: f64, dt: f64) -> f64 {
        Self::gain_or(self.harmonic_gamma, gamma, dt)
    }

    /// The loop delay `y_kp` is the gain at (s): 1.5 periods of 1 kHz (the sample-and-hold's
    /// half period plus one period of computation and transport) plus the default supply
    /// inversion's 8 ms.
    pub const Y_KP_DELAY_REF_S: f64 = 0.0095;

    /// How much a loop at control period `dt` scales the displacement feedback: 1 up to
    /// [`Self::Y_KP_DELAY_REF_S`] of loop delay `1.5 dt + tau_c` (`tau_c` is the supply
    /// inversion's asked time constant, 0 without it), their ratio beyond (never above 1).
    fn delay_scale(&self, dt: f64) -> f64 {
        let lag = self.supply.map(|m| m.tau_c_s).unwrap_or(0.0);
        let delay = 1.5 * dt + lag;
        if delay > Self::Y_KP_DELAY_REF_S {
            Self::Y_KP_DELAY_REF_S / delay
        } else {
            1.0
        }
    }

    /// The displacement feedback's gains used at control period `dt`, `(y_kp, y_ki)`: both
    /// scaled by the square of the delay the set gains were tuned at
    /// ([`Self::Y_KP_DELAY_REF_S`]) over the loop's; a faster loop keeps them. The square is
    /// measured, not derived: at 100 Hz (ratio 0.41) the proportional gain scaled by the
    /// ratio alone still limit-cycled the fig11 case with alpha halved (71 %), scaled by its
    /// square it held 3.4 %.
    pub fn feedback_gains_at(&self, dt: f64) -> (f64, f64) {
        let k = self.delay_scale(dt);
        (self.y_kp * k * k, self.y_ki * k * k)
    }

    /// How much a loop at control period `dt` scales the reference-rate feed-forward: as the
    /// displacement feedback, by the square of the reference delay over the loop's (1 at
    /// 1 kHz with the default inversion, 0.17 at 100 Hz). The feed-forward is the inverse's
    /// temperature rate, and a slow loop delivers it late: at 100 Hz on the wide-band rig
    /// with the calibrated alpha halved, the fig11 case at full feed-forward grew a current
    /// oscillation over the run and broke into a 20-39 % limit cycle for alpha anywhere in
    /// 15.37-15.39 (alpha x0.5 is 15.38; 3.7 % there, by chance); scaled, it holds
    /// 2.9-3.0 % across them, and 7.3 % calibrated against 7.0 % at full feed-forward.
    pub fn feedforward_scale_at(&self, dt: f64) -> f64 {
        let k = self.delay_scale(dt);
        k * k
    }

    /// [`Self::feedback_gains_at`] on a wire that cools at `alpha` (1/s, the calibrated
    /// thermal rate): the integral is never faster than the wire cools
    /// ([`Y_KI_PER_ALPHA`]).
    pub fn feedback_gains_for(&self, dt: f64, alpha: f64) -> (f64, f64) {
        let (kp, ki) = self.feedback_gains_at(dt);
        (kp, ki.min(Y_KI_PER_ALPHA * alpha))
    }

    /// True when every part is off.
    pub fn is_off(&self) -> bool {
        *self == Compensation::off()
    }

    /// Check every parameter; names the first bad one.
    pub fn validate(&self) -> Result<(), &'static str> {
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !nonneg(self.preview_s) || self.preview_s > Self::PREVIEW_MAX_S {
            return Err("comp.preview_s");
        }
        if let Some(l) = self.harmonic_lead_s {
            if !nonneg(l) || l > 1.0 {
                return Err("comp.harmonic_lead_s");
            }
        }
        if self.adapt_gamma.is_some_and(|g| !positive(g)) {
            return Err("comp.adapt_gamma");
        }
        if self.harmonic_gamma.is_some_and(|g| !positive(g)) {
            return Err("comp.harmonic_gamma");
        }
        if !nonneg(self.ff_horizon_s) || self.ff_horizon_s > Self::FF_HORIZON_MAX_S {
            return Err("comp.ff_horizon_s");
        }
        if !nonneg(self.y_kp) {
            return Err("comp.y_kp");
        }
        if !nonneg(self.y_ki) {
            return Err("comp.y_ki");
        }
        if !nonneg(self.y_int_max) {
            return Err("comp.y_int_max");
        }
        if !nonneg(self.harmonic_rate) {
            return Err("comp.harmonic_rate");
        }
        if !nonneg(self.harmonic_max_m) {
            return Err("comp.harmonic_max_m");
        }
        if !(nonneg(self.periodic_rate) && self.periodic_rate <= 1.0) {
            return Err("comp.periodic_rate");
        }
        if let Some(s) = &self.supply {
            if !positive(s.tau_s) {
                return Err("comp.supply.tau_s");
            }
            if !positive(s.slew_a_per_s) {
                return Err("comp.supply.slew_a_per_s");
            }
            if !positive(s.tau_c_s) {
                return Err("comp.supply.tau_c_s");
            }
        }
        Ok(())
    }
}

/// One period of the supply model: output `i0` toward the set current `i_set`, the
/// first-order lag's decay `a = exp(-dt / tau_s)`, the slew limit's `max_step = slew dt`, no
/// sinking below 0 A. The law's inversion and `smactl tune`'s identification share it, so the
/// model that is fitted is the model that is inverted.
#[inline]
pub fn supply_step(i0: f64, i_set: f64, a: f64, max_step: f64) -> f64 {
    let target = i_set + (i0 - i_set) * a;
    (i0 + (target - i0).clamp(-max_step, max_step)).max(0.0)
}

/// The supply model's state inside a controller.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SupplyState {
    m: SupplyModel,
    /// Modelled output current (A).
    pub i: f64,
    a: f64,
    gain: f64,
    max_step: f64,
}

impl SupplyState {
    pub(crate) fn new(m: SupplyModel, dt: f64) -> Self {
        let a = (-dt / m.tau_s).exp();
        let ac = (-dt / m.tau_c_s).exp();
        SupplyState { m, i: 0.0, a, gain: (1.0 - ac) / (1.0 - a), max_step: m.slew_a_per_s * dt }
    }

    /// The command that brings the output toward `i_want` within one tick as the faster
    /// closed time constant would, clamped to `[0, i_max]`; advances the model with it and
    /// returns `(command, mean u = i^2 over the tick)`.
    pub(crate) fn command(&mut self, i_want: f64, i_meas: f64, i_max: f64) -> (f64, f64) {
        if self.m.use_measured_current && i_meas.is_finite() {
            self.i = i_meas.clamp(0.0, i_max);
        }
        let i0 = self.i;
        let i_set = (i0 + self.gain * (i_want - i0)).clamp(0.0, i_max);
        let i1 = supply_step(i0, i_set, self.a, self.max_step);
        self.i = i1;
        // mean of i^2 over the tick for a linear current ramp from i0 to i1
        let u = (i0 * i0 + i0 * i1 + i1 * i1) / 3.0;
        (i_set, u)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_periodic_rate_outside_zero_to_one_is_named() {
        for bad in [-0.1, 1.5, f64::NAN] {
            let c = Compensation { periodic_rate: bad, ..Compensation::product() };
            assert_eq!(c.validate(), Err("comp.periodic_rate"), "{bad}");
        }
        assert_eq!(Compensation { periodic_rate: 1.0, ..Compensation::product() }.validate(), Ok(()));
        assert_eq!(Compensation::off().periodic_rate, 0.0, "the paper's mode has no table");
    }

    #[test]
    fn the_adaptation_gain_replaces_the_laws_only_where_set_and_never_steps_past_the_error() {
        // unset (the paper's law, and the product's untuned default): the law's own, whatever it is
        assert_eq!(Compensation::off().adaptation_gain(20.0, 0.01), 20.0);
        assert_eq!(Compensation::off().adaptation_gain(500.0, 0.01), 500.0);
        assert_eq!(Compensation::product().adaptation_gain(20.0, 0.001), 20.0);
        let c = Compensation { adapt_gamma: Some(200.0), ..Compensation::product() };
        assert_eq!(c.adaptation_gain(20.0, 0.001), 200.0);
        // at 100 Hz a step of 2 x the error would overshoot it: held to one
        assert_eq!(c.adaptation_gain(20.0, 0.01), 100.0);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(Compensation { adapt_gamma: Some(bad), ..c }.validate(), Err("comp.adapt_gamma"));
        }
    }

    #[test]
    fn the_harmonic_learners_model_gain_is_the_laws_unless_set_and_never_steps_past_the_error() {
        assert_eq!(Compensation::off().harmonic_gain(20.0, 0.001), 20.0);
        assert_eq!(Compensation::product().harmonic_gain(20.0, 0.001), 20.0);
        // the gain on references without a frequency is another key
        let c = Compensation { adapt_gamma: Some(1000.0), ..Compensation::product() };
        assert_eq!(c.harmonic_gain(20.0, 0.001), 20.0);
        let c = Compensation { harmonic_gamma: Some(160.0), ..c };
        assert_eq!((c.harmonic_gain(20.0, 0.001), c.adaptation_gain(20.0, 0.001)), (160.0, 1000.0));
        assert_eq!(c.harmonic_gain(20.0, 0.01), 100.0);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(Compensation { harmonic_gamma: Some(bad), ..c }.validate(), Err("comp.harmonic_gamma"));
        }
    }

    #[test]
    fn feedback_gains_shrink_with_the_square_of_a_longer_loop_delay_and_never_grow() {
        let c = Compensation::product();
        // 1 kHz with the 8 ms inversion is the delay the gains were set at: unchanged
        assert_eq!(c.feedback_gains_at(0.001), (c.y_kp, c.y_ki));
        // faster loops keep them too
        assert_eq!(c.feedback_gains_at(0.0001), (c.y_kp, c.y_ki));
        // 100 Hz: delay 15 + 8 ms
        let k = (0.0095f64 / 0.023).powi(2);
        let (kp, ki) = c.feedback_gains_at(0.01);
        assert!((kp - c.y_kp * k).abs() < 1e-12 && (ki - c.y_ki * k).abs() < 1e-12, "{kp} {ki}");
        // without the supply inversion the delay is the sampling's alone: 100 Hz is 15 ms
        let bare = Compensation { supply: None, ..c };
        let k = (0.0095f64 / 0.015).powi(2);
        let (kp, _) = bare.feedback_gains_at(0.01);
        assert!((kp - c.y_kp * k).abs() < 1e-12, "{kp}");
        assert_eq!(bare.feedback_gains_at(0.001), (c.y_kp, c.y_ki));
    }
}
