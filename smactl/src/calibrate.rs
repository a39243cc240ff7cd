//! The paper's calibration procedure (section III.C), run on a rig through [`CalIo`]: the
//! simulated rig in this process ([`SimCal`]), or the configured backend through daq-proc
//! and supply-proc ([`crate::rigio::PipelineRig`]).
//!
//! From martensite, raise u = i^2 slowly until y stops rising: that gives y_max, u_max and
//! `alpha/beta = u_max/s_max`. Then cut the current and time the fall to 0.05 y_max:
//! `alpha = -ln(0.05)/dt_fall`; beta follows.
//!
//! "Slowly" depends on the wire's own time constant, which is what is being measured, so the
//! ramp runs twice. Pass 1 is a geometric staircase in u whose every level is held until y is
//! steady (adaptive window), then a cut-and-fall that gives a first alpha. Pass 2 cools to
//! rest, starts well below the onset seen in pass 1 (a quarter of it, and lower again while
//! its first level already moves), holds at least two fall times per level and climbs in
//! 2 % steps: a quasi-static heating branch. u_max is the first level whose
//! settled displacement reaches 99 % of the plateau. The final cut-and-fall from u_max held
//! to steady state gives alpha.

use serde::Serialize;

/// What calibration and tuning need from a rig.
pub trait CalIo {
    /// Hold current `amps`, advance one control period, return what the DAQ measured (or
    /// why the rig stopped answering: a process down, a guard tripped).
    fn tick(&mut self, amps: f64) -> Result<Reading, crate::rigio::RigIoError>;
    /// Control period (s).
    fn dt(&self) -> f64;
}

/// One sample of a rig under calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Displacement (m).
    pub y: f64,
    /// Measured current (A; NaN where the DAQ has no current channel).
    pub i: f64,
}

/// Hold `amps` until y is steady: at least `min_hold` s, then until the means of y over the
/// last two windows of max(`window_s`, elapsed/4) differ by less than `tol_m`, or `max_hold`
/// s have passed. Every sample's y goes to `seen`. Returns the last window's mean y and the
/// time held.
pub(crate) fn hold_steady<I: CalIo>(
    io: &mut I,
    amps: f64,
    min_hold: f64,
    window_s: f64,
    max_hold: f64,
    tol_m: f64,
    mut seen: impl FnMut(f64),
) -> Result<(f64, f64), crate::rigio::RigIoError> {
    let dt = io.dt();
    // prefix sums of y: window means in O(1)
    let mut cum: Vec<f64> = vec![0.0];
    loop {
        let y = io.tick(amps)?.y;
        seen(y);
        cum.push(cum[cum.len() - 1] + y);
        let n = cum.len() - 1;
        let elapsed = n as f64 * dt;
        if elapsed < min_hold.max(window_s) {
            continue;
        }
        let w = ((window_s.max(elapsed / 4.0)) / dt).round().max(1.0) as usize;
        if n >= 2 * w {
            let m1 = (cum[n] - cum[n - w]) / w as f64;
            let m0 = (cum[n - w] - cum[n - 2 * w]) / w as f64;
            if (m1 - m0).abs() < tol_m || elapsed >= max_hold {
                return Ok((m1, elapsed));
            }
        }
    }
}

/// Calibration settings.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CalSettings {
    /// The KP model's s_max (normalised temperature of full austenite).
    pub s_max: f64,
    /// Current ceiling (A).
    pub i_max: f64,
    /// Displacement change below which y counts as steady (m).
    pub tol_m: f64,
    /// Shortest hold of a level (s).
    pub min_hold_s: f64,
    /// Longest hold of a level (s).
    pub max_hold_s: f64,
}

impl Default for CalSettings {
    fn default() -> Self {
        CalSettings { s_max: 60.0, i_max: 30.0, tol_m: 60e-6, min_hold_s: 0.05, max_hold_s: 600.0 }
    }
}

/// The outcome.
#[derive(Debug, Clone, Serialize)]
pub struct CalResult {
    /// Displacement at rest before heating (m).
    pub y_rest: f64,
    /// Full stroke above rest (m).
    pub y_max: f64,
    /// Heating input at which y stops rising (A^2).
    pub u_max: f64,
    /// Time from the cut to 0.05 y_max (s).
    pub dt_fall: f64,
    /// alpha (1/s).
    pub alpha: f64,
    /// beta.
    pub beta: f64,
    /// Rig time the procedure took (s).
    pub duration_s: f64,
}

/// Why calibration failed.
#[derive(Debug, Clone, PartialEq)]
pub enum CalError {
    /// y never moved up to i_max.
    NoStroke,
    /// y did not fall back to 0.05 y_max within the longest hold.
    NoFall,
    /// The rig stopped answering.
    Rig(crate::rigio::RigIoError),
}

impl From<crate::rigio::RigIoError> for CalError {
    fn from(e: crate::rigio::RigIoError) -> Self {
        CalError::Rig(e)
    }
}

impl std::fmt::Display for CalError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CalError::NoStroke => write!(f, "the displacement never rose, up to i_max: check the wiring and the supply"),
            CalError::NoFall => write!(f, "the displacement did not fall back after the current was cut"),
            CalError::Rig(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for CalError {}

struct Run<'a, I: CalIo> {
    io: &'a mut I,
    s: CalSettings,
    t: f64,
}

impl<I: CalIo> Run<'_, I> {
    /// Hold `amps` until y is steady ([`hold_steady`]). Returns the settled y.
    fn hold(&mut self, amps: f64, min_hold: f64) -> Result<f64, CalError> {
        let (y, held) = hold_steady(self.io, amps, min_hold, self.s.min_hold_s, self.s.max_hold_s, self.s.tol_m, |_| {})?;
        self.t += held;
        Ok(y)
    }

    /// Staircase from `u0` by `ratio` per level; returns (levels as (u, settled y), plateau y).
    fn staircase(&mut self, u0: f64, ratio: f64, min_hold: f64, y_rest: f64) -> Result<(Vec<(f64, f64)>, f64), CalError> {
        let u_top = self.s.i_max * self.s.i_max;
        let mut u = u0;
        let mut levels = Vec::new();
        let mut flat = 0;
        let tol = self.s.tol_m;
        let moved = |y: f64| y - y_rest > 10.0 * tol;
        loop {
            let y = self.hold(u.sqrt(), min_hold)?;
            if let Some(&(_, y_prev)) = levels.last() {
                let rise = y - y_prev;
                if moved(y) && rise < 0.003 * (y - y_rest) {
                    flat += 1;
                } else {
                    flat = 0;
                }
            }
            levels.push((u, y));
            if flat >= 3 {
                return Ok((levels, y));
            }
            if u >= u_top {
                return if moved(y) { Ok((levels, y)) } else { Err(CalError::NoStroke) };
            }
            u = (u * ratio).min(u_top);
        }
    }

    /// Staircase from `u0` by `ratio` per level (each held `min_hold` and until steady) up to
    /// the first level whose settled displacement exceeds `y_moved`; returns that level's u.
    fn first_move(&mut self, u0: f64, ratio: f64, min_hold: f64, y_moved: f64) -> Result<f64, CalError> {
        let u_top = self.s.i_max * self.s.i_max;
        let mut u = u0;
        loop {
            let y = self.hold(u.sqrt(), min_hold)?;
            if y > y_moved {
                return Ok(u);
            }
            if u >= u_top {
                return Err(CalError::NoStroke);
            }
            u = (u * ratio).min(u_top);
        }
    }

    /// Cut the current and time the fall to `target`.
    fn fall_to(&mut self, target: f64) -> Result<f64, CalError> {
        let dt = self.io.dt();
        let mut t = 0.0;
        while t < self.s.max_hold_s {
            let y = self.io.tick(0.0)?.y;
            self.t += dt;
            t += dt;
            if y <= target {
                return Ok(t);
            }
        }
        Err(CalError::NoFall)
    }
}

/// Run the procedure.
pub fn calibrate<I: CalIo>(io: &mut I, s: CalSettings) -> Result<CalResult, CalError> {
    let mut run = Run { io, s, t: 0.0 };
    let y_rest = run.hold(0.0, 0.5)?;
    let moved_by = 10.0 * s.tol_m;
    // pass 1: quick staircase up to the first movement only (the wire is still near A_s
    // when the current is cut, so a fast march cannot overheat it), then time the fall back
    // to rest: a first time scale.
    let u1 = run.first_move(0.01, 1.05, 0.0, y_rest + moved_by)?;
    let fall1 = run.fall_to(y_rest + 2.0 * s.tol_m)?;
    let alpha1 = -(0.05f64).ln() / fall1;
    let settle = 5.0 / alpha1;
    let level_hold = 3.0 / alpha1;
    run.hold(0.0, settle)?;
    // pass 2a: coarse quasi-static staircase from far below to locate the onset. Pass 1
    // climbs faster than a slow medium heats (in still air it first saw movement at 10x
    // the power that holds the wire at full stroke), so a quarter of its level can still be
    // above the onset: then the first level moves at once, and the staircase starts again
    // from a quarter as low, from rest
    let mut u_from = u1 / 4.0;
    let u2 = loop {
        let u = run.first_move(u_from, 1.1, level_hold, y_rest + moved_by)?;
        if u > u_from || u_from < 1e-6 {
            break u;
        }
        run.hold(0.0, settle)?;
        u_from /= 4.0;
    };
    run.hold(0.0, settle)?;
    // pass 2b: fine quasi-static staircase from the last level that did not move
    let u_start = u2 / 1.1;
    run.hold(u_start.sqrt(), settle)?;
    let (levels, plateau) = run.staircase(u_start, 1.02, level_hold, y_rest)?;
    let y_max = plateau - y_rest;
    let u_max = levels.iter().find(|(_, y)| y - y_rest >= 0.99 * y_max).map(|l| l.0).unwrap_or(levels[levels.len() - 1].0);
    // from u_max held to steady state, cut and time the fall to 0.05 y_max
    run.hold(u_max.sqrt(), settle)?;
    let dt_fall = run.fall_to(y_rest + 0.05 * y_max)?;
    let alpha = -(0.05f64).ln() / dt_fall;
    let beta = alpha * s.s_max / u_max;
    Ok(CalResult { y_rest, y_max, u_max, dt_fall, alpha, beta, duration_s: run.t })
}

/// The simulated rig as a calibration target.
pub struct SimCal {
    rig: sma_plant::Rig,
    dt: f64,
    buf: [sma_plant::Sample; 1],
}

impl SimCal {
    /// One channel of the given rig at `rate_hz`.
    pub fn new(p: &sma_plant::RigParams, rate_hz: f64) -> Result<Self, String> {
        Ok(SimCal { rig: sma_plant::Rig::new(p, 1).map_err(|e| e.to_string())?, dt: 1.0 / rate_hz, buf: [sma_plant::Sample::default()] })
    }
}

impl CalIo for SimCal {
    fn tick(&mut self, amps: f64) -> Result<Reading, crate::rigio::RigIoError> {
        self.rig.set_current(0, amps);
        self.rig.advance(self.dt);
        self.rig.sample(&mut self.buf);
        Ok(Reading { y: self.buf[0].y, i: self.buf[0].i })
    }
    fn dt(&self) -> f64 {
        self.dt
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sma_plant::{Medium, RigParams, Variant};

    #[test]
    fn in_still_air_u_max_is_where_full_stroke_begins_not_above_it() {
        // still air heats slower than pass 1 climbs: before pass 2a restarted lower, its
        // first level was already past the onset and u_max came out 2.3x the power that
        // holds the wire at full stroke
        let p = RigParams { medium: Medium::StillAir, variant: Variant::Paper, ..RigParams::default() };
        let mut io = SimCal::new(&p, 100.0).unwrap();
        let r = calibrate(&mut io, CalSettings::default()).unwrap();
        // the true displacement (no sensor noise or drift) after 400 s at u, as a fraction of
        // the full stroke
        let settled = |u: f64| {
            let mut rig = sma_plant::Rig::new(&p, 1).unwrap();
            let y0 = rig.truth(0).y;
            rig.set_current(0, u.sqrt());
            for _ in 0..400 {
                rig.advance(1.0);
            }
            rig.truth(0).y - y0
        };
        let full = settled(2.0 * r.u_max);
        let (below, at) = (settled(0.8 * r.u_max) / full, settled(r.u_max) / full);
        eprintln!("u_max {:.3} A^2: {:.1} % of the stroke held there, {:.1} % at 0.8 u_max", r.u_max, 100.0 * at, 100.0 * below);
        assert!(at > 0.9, "held at u_max: {:.1} % of the stroke", 100.0 * at);
        assert!(below < 0.9, "held at 0.8 u_max: {:.1} % of the stroke, so u_max is past the onset", 100.0 * below);
    }

    /// Prints the correlation multipliers that make the paper's procedure return Table 1's
    /// alpha on each medium (the paper-matched presets' factors). Slow; run by hand:
    /// `cargo test --release -p smactl derive_paper_factors -- --ignored --nocapture`, on the
    /// measured rig with `SMA_RIG_MODEL=measured` in the environment.
    #[test]
    #[ignore]
    fn derive_paper_factors() {
        let model = match std::env::var("SMA_RIG_MODEL").as_deref() {
            Ok("measured") => sma_plant::RigModel::Measured,
            _ => sma_plant::RigModel::WideBand,
        };
        for m in [Medium::StillAir, Medium::VortexAir, Medium::Water0167, Medium::Water0347] {
            let (a1, _) = m.table1().unwrap();
            let alpha_at = |f: f64| {
                let mut p = RigParams { medium: m, variant: Variant::Physics, model, ..RigParams::default() };
                p.convection_factor = Some(f);
                let mut io = SimCal::new(&p, 1000.0).unwrap();
                calibrate(&mut io, CalSettings::default()).unwrap().alpha
            };
            let (mut f0, mut f1) = (0.5, 1.0);
            let (mut g0, mut g1) = (alpha_at(f0).ln() - a1.ln(), alpha_at(f1).ln() - a1.ln());
            for _ in 0..8 {
                let mut f2 = (f1.ln() - g1 * (f1.ln() - f0.ln()) / (g1 - g0)).exp();
                if !(f2.is_finite() && f2 > 0.0) {
                    // a flat step of the secant: halve the bracket in log space instead
                    f2 = (0.5 * (f0.ln() + f1.ln())).exp();
                }
                f0 = f1;
                g0 = g1;
                f1 = f2;
                g1 = alpha_at(f1).ln() - a1.ln();
                if g1.abs() < 0.002 {
                    break;
                }
            }
            eprintln!("{:?} {}: factor {:.4} gives alpha {:.4} (Table 1 {a1})", model, m.name(), f1, (g1 + a1.ln()).exp());
        }
    }
}
