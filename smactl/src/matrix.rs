//! `smactl matrix`: the paper's law (100 Hz) against the product's default controller
//! (1 kHz) on a grid of simulated rigs, each calibrated first and given a safe current from
//! its own calibration, the way a user would set up a new rig (calibrate, tune, run).
//!
//! The grid: every medium x both preset variants x wire diameters 0.254, 0.381 and 0.508 mm
//! (`--quick`: every medium, the paper-matched variant, the 0.508 mm wire), and on each rig
//! the paper's step sequence, Eq. 27 and sines at 25, 50 and 80 % of that rig's -3 dB
//! bandwidth. The bandwidth is the rig's own (no controller's): the frequency where the
//! best 0/i_max square wave can no longer move the wire by the sines' amplitude around
//! mid-stroke, found by bisection on `sweep::limit`.
//!
//! **The current rule.** Each wire's `i_max` is 1.3 x the full-stroke current its
//! calibration found (`sqrt(u_max)`), under the supply's rating: held, that current settles
//! the wire at 1.69 times the full-stroke temperature rise (about 143 C for a stroke that
//! ends near 93 C in 20 C surroundings), below `safety.t_wire_max_c`, whatever the
//! controller does; the paper's 30 A would boil a 0.254 mm wire in still air.

use crate::calibrate::{calibrate, CalSettings, SimCal};
use crate::sim;
use crate::sweep;
use serde::{Deserialize, Serialize};
use sma_plant::convection::Fluid;
use sma_plant::{Medium, RigParams, Variant};
use sma_settings::config::{ControllerMode, ReferenceConfig, Units};
use sma_settings::Config;

/// Wire diameters of the full grid (m).
pub const DIAMETERS_M: [f64; 3] = [0.254e-3, 0.381e-3, 0.508e-3];

/// The current rule's factor over the full-stroke current (see the module doc).
pub const I_MAX_OVER_FULL_STROKE: f64 = 1.3;

/// Sine amplitude and centre (m): the sweep's, 0.1 in around 0.25 in.
const AMP_M: f64 = 0.1 * 0.0254;
const MID_M: f64 = 0.25 * 0.0254;

/// One cell of the matrix, for one controller.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    /// Medium.
    pub medium: String,
    /// Preset variant.
    pub variant: String,
    /// Wire diameter (mm).
    pub wire_d_mm: f64,
    /// `steps`, `eq27`, `sine-25`, `sine-50`, `sine-80`.
    pub reference: String,
    /// The reference's frequency (Hz; Eq. 27's fast component; 0 for steps).
    pub freq_hz: f64,
    /// `paper` or `default`.
    pub config: String,
    /// RMS error, % of the reference's peak-to-peak, over the scored window.
    pub rms_error_pct_pp: f64,
    /// Phase lag at the fundamental (deg; periodic references).
    pub phase_lag_deg: Option<f64>,
    /// Amplitude ratio at the fundamental (periodic references).
    pub amplitude_ratio: Option<f64>,
    /// Largest commanded current (A).
    pub max_current_a: f64,
    /// The wire's i_max from its calibration (A).
    pub i_max_a: f64,
    /// The rig's -3 dB bandwidth at the sines' amplitude (Hz).
    pub bandwidth_hz: f64,
    /// The independent thermal guard tripped (the run's figures are then not the
    /// controller's).
    pub guard_tripped: bool,
}

/// One rig of the grid, calibrated.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RigSetup {
    /// Medium.
    pub medium: String,
    /// Variant.
    pub variant: String,
    /// Wire diameter (mm).
    pub wire_d_mm: f64,
    /// Calibrated alpha (1/s).
    pub alpha: f64,
    /// Calibrated beta.
    pub beta: f64,
    /// Full-stroke heating input (A^2).
    pub u_max: f64,
    /// i_max by the rule (A).
    pub i_max_a: f64,
    /// -3 dB bandwidth (Hz).
    pub bandwidth_hz: f64,
    /// What `smactl tune` identified on it (the default controller runs with the gains
    /// derived from this).
    #[serde(default)]
    pub tuned: Option<crate::tune::Identified>,
}

/// The whole result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Matrix {
    /// Every rig, calibrated.
    pub rigs: Vec<RigSetup>,
    /// Every cell x controller.
    pub rows: Vec<Row>,
}

/// The rigs of the grid.
pub fn grid(quick: bool) -> Vec<(Medium, Variant, f64)> {
    let mut g = Vec::new();
    for m in Medium::ALL {
        if quick {
            g.push((m, Variant::Paper, 0.508e-3));
            continue;
        }
        for v in [Variant::Paper, Variant::Physics] {
            for d in DIAMETERS_M {
                g.push((m, v, d));
            }
        }
    }
    g
}

/// How errors and progress name one rig of the grid.
fn rig_label(medium: Medium, variant: Variant, d_m: f64) -> String {
    format!("{} {} {:.3} mm", medium.name(), variant_name(variant), d_m * 1e3)
}

fn variant_name(v: Variant) -> &'static str {
    match v {
        Variant::Paper => "paper",
        Variant::Physics => "physics",
    }
}

/// Calibrate one rig and find its current and bandwidth.
pub fn set_up(medium: Medium, variant: Variant, d_m: f64) -> anyhow::Result<(Config, RigSetup)> {
    let (mut cfg, cal) = calibrated(medium, variant, d_m)?;
    let i_max = cfg.controller.i_max;
    // tuned at the default controller's rate, as `smactl tune` on this config would
    let mut at = cfg.clone();
    at.run.rate_hz = 1000.0;
    let where_ = rig_label(medium, variant, d_m);
    let (id, comp, _) = crate::tune::tune_sim(&at).map_err(|e| anyhow::anyhow!("{where_}: tuning: {e}"))?;
    cfg.controller.comp = sma_settings::controller::CompConfig::all_of(&comp);
    let bw = bandwidth(&cfg, i_max, cal.alpha)?;
    let setup = RigSetup {
        medium: medium.name().into(),
        variant: variant_name(variant).into(),
        wire_d_mm: d_m * 1e3,
        alpha: cal.alpha,
        beta: cal.beta,
        u_max: cal.u_max,
        i_max_a: i_max,
        bandwidth_hz: bw,
        tuned: Some(id),
    };
    Ok((cfg, setup))
}

/// One rig's config after its calibration: alpha, beta, the current rule's i_max, and the
/// paper's reference-model rate for its medium.
pub fn calibrated(medium: Medium, variant: Variant, d_m: f64) -> anyhow::Result<(Config, crate::calibrate::CalResult)> {
    let mut cfg = Config { rig: RigParams { medium, variant, ..RigParams::default() }, ..Config::default() };
    cfg.rig.wire.d = d_m;
    let where_ = rig_label(medium, variant, d_m);
    let mut io = SimCal::new(&cfg.rig, 1000.0).map_err(|e| anyhow::anyhow!("{where_}: {e}"))?;
    let settings = CalSettings { s_max: cfg.controller.kp.s_max, i_max: cfg.rig.supply.i_max, ..CalSettings::default() };
    let cal = calibrate(&mut io, settings).map_err(|e| anyhow::anyhow!("{where_}: calibration: {e}"))?;
    let i_max = (I_MAX_OVER_FULL_STROKE * cal.u_max.sqrt()).min(cfg.rig.supply.i_max);
    cfg.controller.alpha = cal.alpha;
    cfg.controller.beta = cal.beta;
    cfg.controller.i_max = i_max;
    // the paper's own reference-model rates: 20 in air, 40 in water
    cfg.controller.alpha_m = if medium.flow().0 == Fluid::Water { 40.0 } else { 20.0 };
    cfg.controller.gamma = 20.0;
    // the independent guard's cooling from this wire's calibration, as for a new wire in
    // the lab (the same 0.7 margin as its default takes of Table 1): Table 1's alpha is the
    // paper's wire and presets, and a physics-variant rig in water cools three times faster
    // than it (the guard, sure the wire was hotter than it was, stopped both laws)
    cfg.safety.thermal.alpha_per_s = Some(0.7 * cal.alpha);
    Ok((cfg, cal))
}

/// The reachable amplitude of the best 0/i_max square wave at `f` around mid-stroke.
fn reach(cfg: &Config, i_max: f64, f: f64) -> anyhow::Result<f64> {
    let mut c = cfg.clone();
    c.rig.supply.i_max = i_max;
    let run_s = (8.0 / f).max(4.0);
    Ok(sweep::limit(&c, f, MID_M, run_s, 0.5 * run_s)?.0)
}

/// The rig's -3 dB bandwidth: where the reachable amplitude falls to the sines' amplitude
/// (bracketed by doubling from the calibrated alpha's corner, then 5 bisections in log
/// frequency: within 2.2 %).
fn bandwidth(cfg: &Config, i_max: f64, alpha: f64) -> anyhow::Result<f64> {
    let mut lo = alpha / (2.0 * std::f64::consts::PI);
    let mut hi = lo;
    if reach(cfg, i_max, lo)? >= AMP_M {
        hi = lo * 2.0;
        while reach(cfg, i_max, hi)? >= AMP_M {
            lo = hi;
            hi *= 2.0;
            if hi > 200.0 {
                return Ok(hi);
            }
        }
    } else {
        lo /= 2.0;
        while reach(cfg, i_max, lo)? < AMP_M {
            hi = lo;
            lo /= 2.0;
            if lo < 1e-4 {
                anyhow::bail!("{}: the wire cannot move {} mm even at {lo} Hz", cfg.rig.medium.name(), AMP_M * 1e3);
            }
        }
    }
    for _ in 0..5 {
        let mid = (lo * hi).sqrt();
        if reach(cfg, i_max, mid)? >= AMP_M {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok((lo * hi).sqrt())
}

/// The references of one rig: (name, frequency, reference, duration s, scored from s).
pub fn references(bw: f64, alpha: f64) -> Vec<(String, f64, ReferenceConfig, f64, f64)> {
    let mut v = Vec::new();
    // the paper's step sequence, each level held until the wire has settled (5 time
    // constants of its cooling, at least 4 s)
    let hold = (5.0 / alpha).max(4.0);
    let times: Vec<f64> = (0..6).map(|k| k as f64 * hold).collect();
    let steps = ReferenceConfig::Steps { times_s: times, values: vec![0.15, 0.30, 0.20, 0.35, 0.25, 0.15], units: Units::In };
    v.push(("steps".to_string(), 0.0, steps, 6.0 * hold, hold));
    // Eq. 27 with its fast component at a quarter of the bandwidth: six periods of its slow one
    let f27 = 0.25 * bw;
    let d27 = (6.0 * 3.16 / f27).max(20.0);
    v.push(("eq27".to_string(), f27, ReferenceConfig::Eq27 { freq_hz: f27 }, d27, d27 / 3.0));
    for pct in [25, 50, 80] {
        let f = bw * pct as f64 / 100.0;
        let d = (10.0 / f).max(20.0);
        let r = ReferenceConfig::Sine { offset: MID_M * 1e3, amplitude: AMP_M * 1e3, freq_hz: f, phase_deg: 0.0, units: Units::Mm };
        v.push((format!("sine-{pct}"), f, r, d, d * 0.6));
    }
    v
}

/// Run one controller on one cell.
pub fn run_cell(
    base: &Config,
    mode: ControllerMode,
    r: &ReferenceConfig,
    duration: f64,
    score_from: f64,
) -> anyhow::Result<sim::SimResult> {
    let mut c = base.clone();
    c.controller.mode = mode;
    c.run.rate_hz = if mode == ControllerMode::Paper { 100.0 } else { 1000.0 };
    c.reference = r.clone();
    c.run.duration_s = duration;
    c.run.score_from_s = score_from;
    sim::run(&c, &mut |_: &sim::TraceRow| {})
}

/// Run the matrix; `progress` hears of each rig as it is done.
pub fn run(quick: bool, progress: &mut dyn FnMut(&RigSetup)) -> anyhow::Result<Matrix> {
    let mut rigs = Vec::new();
    let mut rows = Vec::new();
    for (m, v, d) in grid(quick) {
        let (cfg, setup) = set_up(m, v, d)?;
        for (name, f, r, duration, from) in references(setup.bandwidth_hz, setup.alpha) {
            let row = |config: &str, rms: f64, lag: Option<f64>, ratio: Option<f64>, max_a: f64, tripped: bool| Row {
                medium: setup.medium.clone(),
                variant: setup.variant.clone(),
                wire_d_mm: setup.wire_d_mm,
                reference: name.clone(),
                freq_hz: f,
                config: config.into(),
                rms_error_pct_pp: rms,
                phase_lag_deg: lag,
                amplitude_ratio: ratio,
                max_current_a: max_a,
                i_max_a: setup.i_max_a,
                bandwidth_hz: setup.bandwidth_hz,
                guard_tripped: tripped,
            };
            for (mode, config) in [(ControllerMode::Paper, "paper"), (ControllerMode::Default, "default")] {
                let res = run_cell(&cfg, mode, &r, duration, from)?;
                let c = &res.channels[0];
                let tripped = res.thermal_guard.is_some_and(|g| g.trip.is_some());
                rows.push(row(config, c.rms_error_pct_pp, c.phase_lag_deg, c.amplitude_ratio, c.max_current_a, tripped));
            }
        }
        progress(&setup);
        rigs.push(setup);
    }
    Ok(Matrix { rigs, rows })
}

/// The check of a cell: default RMS <= max(0.5 x the paper's law's, 1.0 %pp).
pub fn cell_passes(paper_rms: f64, default_rms: f64) -> bool {
    default_rms <= (0.5 * paper_rms).max(1.0)
}

/// (paper row, default row) per cell, in grid order (rows of other configs, as older
/// files hold, are left out).
pub fn cells(m: &Matrix) -> Vec<(&Row, &Row)> {
    let mut out = Vec::new();
    let same =
        |a: &Row, b: &Row| a.medium == b.medium && a.variant == b.variant && a.wire_d_mm == b.wire_d_mm && a.reference == b.reference;
    for p in m.rows.iter().filter(|r| r.config == "paper") {
        if let Some(d) = m.rows.iter().find(|d| d.config == "default" && same(d, p)) {
            out.push((p, d));
        }
    }
    out
}

/// Print the table and the verdict.
pub fn print(m: &Matrix) {
    println!(
        "{:<12} {:<8} {:>6} {:>8} {:>9} {:>7} {:>10} {:>10} {:>7} {:>6}",
        "medium", "variant", "d mm", "ref", "f Hz", "i_max", "paper %pp", "default", "ratio", "pass"
    );
    let cs = cells(m);
    for (p, d) in &cs {
        println!(
            "{:<12} {:<8} {:>6.3} {:>8} {:>9.4} {:>7.2} {:>10.2} {:>10.2} {:>7.2} {:>6}",
            p.medium,
            p.variant,
            p.wire_d_mm,
            p.reference,
            p.freq_hz,
            p.i_max_a,
            p.rms_error_pct_pp,
            d.rms_error_pct_pp,
            d.rms_error_pct_pp / p.rms_error_pct_pp,
            if cell_passes(p.rms_error_pct_pp, d.rms_error_pct_pp) { "yes" } else { "NO" }
        );
    }
    let pass = cs.iter().filter(|(p, d)| cell_passes(p.rms_error_pct_pp, d.rms_error_pct_pp)).count();
    let media: std::collections::BTreeSet<&str> = cs.iter().map(|(p, _)| p.medium.as_str()).collect();
    println!("{pass} of {} cells pass (default RMS <= max(0.5 x paper, 1.0 %pp)), over {} media", cs.len(), media.len());
}

/// The heat map: default/paper RMS per cell, rigs down, references across.
pub fn plot(m: &Matrix, path: &std::path::Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    crate::plot::ensure_font()?;
    let cs = cells(m);
    let refs = ["steps", "eq27", "sine-25", "sine-50", "sine-80"];
    let rigs: Vec<String> = m.rigs.iter().map(|r| format!("{} {} {:.3}", r.medium, r.variant, r.wire_d_mm)).collect();
    let h = 80 + 22 * rigs.len() as u32;
    let (w, h) = (900, h.max(300));
    let mut buf = crate::plot::rgb_buffer(w, h);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption("default / paper RMS error (green: passes, red: does not)", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(230)
            .build_cartesian_2d(-0.5..refs.len() as f64 - 0.5, -0.5..rigs.len() as f64 - 0.5)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(refs.len())
            .y_labels(rigs.len())
            .x_label_formatter(&|x| {
                refs.get(x.round() as usize).filter(|_| (x - x.round()).abs() < 1e-6).map(|s| s.to_string()).unwrap_or_default()
            })
            .y_label_formatter(&|y| rigs.get(y.round() as usize).filter(|_| (y - y.round()).abs() < 1e-6).cloned().unwrap_or_default())
            .draw()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        for (p, d) in &cs {
            let Some(x) = refs.iter().position(|r| *r == p.reference) else { continue };
            let Some(y) = rigs.iter().position(|r| *r == format!("{} {} {:.3}", p.medium, p.variant, p.wire_d_mm)) else { continue };
            let ratio = d.rms_error_pct_pp / p.rms_error_pct_pp.max(1e-9);
            let ok = cell_passes(p.rms_error_pct_pp, d.rms_error_pct_pp);
            // green to red on log2 of the ratio
            let t = ((ratio.log2() + 2.0) / 4.0).clamp(0.0, 1.0);
            let color = if ok { RGBColor((80.0 + 100.0 * t) as u8, 190, 90) } else { RGBColor(220, (160.0 * (1.0 - t)) as u8, 70) };
            let (x, y) = (x as f64, y as f64);
            chart
                .draw_series(std::iter::once(Rectangle::new([(x - 0.48, y - 0.45), (x + 0.48, y + 0.45)], color.filled())))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            chart
                .draw_series(std::iter::once(Text::new(format!("{ratio:.2}"), (x - 0.1, y + 0.1), ("sans-serif", 13))))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    crate::plot::write_png(path, &buf, w, h)?;
    Ok(())
}
