//! `smactl sweep`: the tracking frequency response on the simulated rig, for
//! - `paper`: the paper's configuration (its fig11 controller: alpha 30.76, beta 3.46,
//!   alpha_m 80, gamma 20) at 100 Hz with the paper's law alone;
//! - `default`: the same thermal parameters with this product's default controller
//!   (`controller.mode = "default"`, see `sma_law::comp`) at 1 kHz;
//! - `limit`: the rig's physical limit, the largest displacement amplitude any current
//!   waveform within 0..i_max reaches: 0/i_max square waves over a range of duty cycles (a
//!   bang-bang drive is the amplitude-maximising input of a rate-limited heater with passive
//!   cooling), the best of them.
//!
//! Beside the sine rows it runs the checks of the "beyond the paper" issue in the same
//! invocation: the paper's fig11 case (Eq. 27 at 2 Hz) in both configurations, a 60 s run at
//! 10 Hz with half the reachable amplitude around mid-stroke, and both of them with the supply
//! model's time constant mis-set by x2 and x0.5.

use crate::sim;
use serde::Serialize;
use sma_plant::{Medium, Rig, RigModel, Sample, Variant};
use sma_settings::config::{ControllerMode, ReferenceConfig, Units};
use sma_settings::Config;

/// Sweep settings.
#[derive(Debug, Clone)]
pub struct SweepArgs {
    /// Medium of the rig.
    pub medium: Medium,
    /// Preset variant.
    pub variant: Variant,
    /// Which rig.
    pub model: RigModel,
    /// Frequencies (Hz).
    pub freqs: Vec<f64>,
    /// Sine amplitude (m).
    pub amplitude_m: f64,
    /// Sine offset (m): mid-stroke.
    pub offset_m: f64,
    /// Length of each sine run (s).
    pub duration_s: f64,
    /// Scored window at the end of each run (s).
    pub score_last_s: f64,
    /// Control rate of the default configuration (Hz).
    pub rate_hz: f64,
    /// Skip the check runs (fig11 case, 10 Hz, mis-set supply model).
    pub no_checks: bool,
}

impl Default for SweepArgs {
    fn default() -> Self {
        SweepArgs {
            medium: Medium::Water0415,
            variant: Variant::Paper,
            model: RigModel::Measured,
            freqs: vec![0.5, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 14.0, 20.0],
            amplitude_m: 0.1 * 0.0254,
            offset_m: 0.25 * 0.0254,
            duration_s: 30.0,
            score_last_s: 10.0,
            rate_hz: 1000.0,
            no_checks: false,
        }
    }
}

/// One row of the sweep's JSON.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Frequency (Hz).
    pub freq_hz: f64,
    /// `paper`, `default`, `limit`, or a variant of `default` (`default-tau-x2`, ...).
    pub config: String,
    /// `sine`, `eq27` (the paper's fig11 reference), `half-limit` (the 10 Hz check).
    pub reference: String,
    /// Amplitude ratio at the fundamental (not for `limit`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub amplitude_ratio: Option<f64>,
    /// Phase lag at the fundamental (deg; not for `limit`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phase_lag_deg: Option<f64>,
    /// RMS error, % of the reference's peak-to-peak (not for `limit`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_error_pct_pp: Option<f64>,
    /// RMS tick-to-tick change of the commanded current (A; not for `limit`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_current_step_a: Option<f64>,
    /// Largest commanded current (A; not for `limit`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_current_a: Option<f64>,
    /// Smallest commanded current (A; not for `limit`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_current_a: Option<f64>,
    /// Reachable displacement amplitude (mm; `limit` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub amplitude_mm: Option<f64>,
    /// Centre of that oscillation (mm; `limit` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub center_mm: Option<f64>,
    /// Duty cycle of the best square wave (`limit` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub duty: Option<f64>,
    /// Reference amplitude (mm; tracking rows).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ref_amplitude_mm: Option<f64>,
    /// The independent thermal guard's hottest modelled wire (C; tracking rows).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub guard_peak_c: Option<f64>,
    /// Whether the guard tripped (every output at 0 A from then on, as supply-proc would).
    pub guard_tripped: bool,
    /// Run length and scored window (s).
    pub duration_s: f64,
    /// Control rate (Hz).
    pub rate_hz: f64,
}

/// Tracking bandwidths: the lowest frequency where the amplitude ratio falls below -3 dB or
/// the lag exceeds 45 degrees (linear interpolation between sweep points); `None` when the
/// sweep never leaves the band.
#[derive(Debug, Clone, Serialize)]
pub struct Bandwidth {
    /// `paper`, `default` or `limit`.
    pub config: String,
    /// -3 dB frequency (Hz) (for `limit`: where the reachable amplitude falls below the sweep's
    /// reference amplitude, so that no controller can track it).
    pub minus_3db_hz: Option<f64>,
    /// Where the phase error (lag or lead) first exceeds 45 degrees (Hz); not for `limit`.
    pub lag_45_hz: Option<f64>,
    /// Where the RMS error first exceeds 25 % of peak-to-peak (Hz): the fundamental's ratio
    /// and phase can look right while the waveform is not (not for `limit`).
    pub rms_25_hz: Option<f64>,
}

/// The whole result.
#[derive(Debug, Clone, Serialize)]
pub struct Sweep {
    /// Medium.
    pub medium: String,
    /// Rows.
    pub rows: Vec<Row>,
    /// Bandwidths of the sine rows.
    pub bandwidths: Vec<Bandwidth>,
}

/// The base config of `paper` or `default` on the sweep's rig.
pub fn base_config(a: &SweepArgs, mode: ControllerMode) -> Config {
    let mut c = sma_settings::scenario::find("fig11").expect("built-in fig11").config();
    c.rig.medium = a.medium;
    c.rig.variant = a.variant;
    c.rig.model = a.model;
    c.controller.mode = mode;
    if mode == ControllerMode::Default {
        c.run.rate_hz = a.rate_hz;
        c.name = "default".into();
    } else {
        c.name = "paper".into();
    }
    c
}

pub fn tracking_row(cfg: &Config, config: &str, reference: &str, freq: f64, ref_amp_m: f64) -> anyhow::Result<Row> {
    let res = sim::run(cfg, &mut |_: &sim::TraceRow| {})?;
    let c = &res.channels[0];
    Ok(Row {
        freq_hz: freq,
        config: config.into(),
        reference: reference.into(),
        amplitude_ratio: c.amplitude_ratio,
        phase_lag_deg: c.phase_lag_deg,
        rms_error_pct_pp: Some(c.rms_error_pct_pp),
        rms_current_step_a: Some(c.rms_current_step_a),
        max_current_a: Some(c.max_current_a),
        min_current_a: Some(c.min_current_a),
        amplitude_mm: None,
        center_mm: None,
        duty: None,
        ref_amplitude_mm: Some(ref_amp_m * 1e3),
        guard_peak_c: res.thermal_guard.map(|g| g.peak_c),
        guard_tripped: res.thermal_guard.is_some_and(|g| g.trip.is_some()),
        duration_s: cfg.run.duration_s,
        rate_hz: cfg.run.rate_hz,
    })
}

pub fn sine(cfg: &mut Config, offset_m: f64, amplitude_m: f64, freq: f64, duration: f64, score_last: f64) {
    cfg.reference =
        ReferenceConfig::Sine { offset: offset_m * 1e3, amplitude: amplitude_m * 1e3, freq_hz: freq, phase_deg: 0.0, units: Units::Mm };
    cfg.run.duration_s = duration;
    cfg.run.score_from_s = (duration - score_last).max(0.0);
}

/// The physical limit at `freq` around displacement `mid`: a 0/i_max square wave (the
/// amplitude-maximising drive of a slew-limited heater with passive cooling) whose duty cycle
/// is trimmed once a cycle by a slow integral on the cycle's mean displacement, so that the
/// oscillation stays centred on `mid` (open loop, the wire's mean position creeps: a fixed
/// duty cycle does not hold it inside the transformation band). Returns (amplitude m, centre
/// m, mean duty) over the last `score_last_s` of `duration_s`: the amplitude is the mean of
/// the scored cycles' half peak-to-peak.
pub fn limit(cfg: &Config, freq: f64, mid: f64, duration_s: f64, score_last_s: f64) -> anyhow::Result<(f64, f64, f64)> {
    let dt = 1e-4;
    let i_max = cfg.rig.supply.i_max;
    let mut rig = Rig::new(&cfg.rig, 1).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut s = [Sample::default()];
    let n = (duration_s / dt).round() as u64;
    let from = (duration_s - score_last_s).max(0.0);
    let mut duty = 0.5;
    let (mut lo, mut hi, mut sum, mut cnt) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0u64);
    let mut cycle = 0u64;
    let (mut amp_sum, mut cen_sum, mut duty_sum, mut scored) = (0.0, 0.0, 0.0, 0u64);
    for i in 0..n {
        let t = i as f64 * dt;
        let c = (t * freq).floor() as u64;
        if c != cycle {
            // one cycle done: score it, trim the duty on its mean
            if t - 1.0 / freq >= from && cnt > 0 {
                amp_sum += 0.5 * (hi - lo);
                cen_sum += sum / cnt as f64;
                duty_sum += duty;
                scored += 1;
            }
            if cnt > 0 {
                duty = (duty + LIMIT_TRIM_PER_M * (mid - sum / cnt as f64)).clamp(0.0, 1.0);
            }
            (lo, hi, sum, cnt) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0);
            cycle = c;
        }
        rig.set_current(0, if (t * freq).fract() < duty { i_max } else { 0.0 });
        rig.advance(dt);
        rig.sample(&mut s);
        lo = lo.min(s[0].y);
        hi = hi.max(s[0].y);
        sum += s[0].y;
        cnt += 1;
    }
    if scored == 0 {
        anyhow::bail!("limit at {freq} Hz: no complete cycle in the scored window");
    }
    let k = scored as f64;
    Ok((amp_sum / k, cen_sum / k, duty_sum / k))
}

/// Duty-cycle trim per metre of mean displacement error per cycle.
const LIMIT_TRIM_PER_M: f64 = 2.0;
/// Length and scored window of a limit run (s).
const LIMIT_RUN_S: f64 = 10.0;
const LIMIT_SCORED_S: f64 = 5.0;

/// Mid-stroke: the middle of the full stroke a slow square wave covers.
pub fn mid_stroke(cfg: &Config) -> anyhow::Result<f64> {
    let dt = 1e-3;
    let mut rig = Rig::new(&cfg.rig, 1).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut s = [Sample::default()];
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 0..8000 {
        let t = i as f64 * dt;
        rig.set_current(0, if (t * 0.5).fract() < 0.5 { cfg.rig.supply.i_max } else { 0.0 });
        rig.advance(dt);
        rig.sample(&mut s);
        if t > 2.0 {
            lo = lo.min(s[0].y);
            hi = hi.max(s[0].y);
        }
    }
    Ok(0.5 * (lo + hi))
}

fn limit_row(freq: f64, (amp, center, duty): (f64, f64, f64), duration_s: f64) -> Row {
    Row {
        freq_hz: freq,
        config: "limit".into(),
        reference: "bang-bang".into(),
        amplitude_ratio: None,
        phase_lag_deg: None,
        rms_error_pct_pp: None,
        rms_current_step_a: None,
        max_current_a: None,
        min_current_a: None,
        amplitude_mm: Some(amp * 1e3),
        center_mm: Some(center * 1e3),
        duty: Some(duty),
        ref_amplitude_mm: None,
        guard_peak_c: None,
        guard_tripped: false,
        duration_s,
        rate_hz: 1e4,
    }
}

/// First frequency where `bad(row)` holds, interpolated linearly on `value(row)` crossing
/// `threshold` between the previous and that point.
fn crossing(rows: &[&Row], value: impl Fn(&Row) -> f64, threshold: f64, above_is_bad: bool) -> Option<f64> {
    let bad = |v: f64| if above_is_bad { v > threshold } else { v < threshold };
    for (i, r) in rows.iter().enumerate() {
        let v = value(r);
        if bad(v) {
            if i == 0 {
                return Some(r.freq_hz);
            }
            let (f0, v0) = (rows[i - 1].freq_hz, value(rows[i - 1]));
            let w = ((threshold - v0) / (v - v0)).clamp(0.0, 1.0);
            return Some(f0 + w * (r.freq_hz - f0));
        }
    }
    None
}

/// Bandwidths from the sine rows.
pub fn bandwidths(rows: &[Row], ref_amp_mm: f64) -> Vec<Bandwidth> {
    let mut out = Vec::new();
    for config in ["paper", "default"] {
        let rs: Vec<&Row> = rows.iter().filter(|r| r.config == config && r.reference == "sine").collect();
        out.push(Bandwidth {
            config: config.into(),
            minus_3db_hz: crossing(&rs, |r| r.amplitude_ratio.unwrap_or(0.0), 10f64.powf(-3.0 / 20.0), false),
            lag_45_hz: crossing(&rs, |r| r.phase_lag_deg.unwrap_or(180.0).abs(), 45.0, true),
            rms_25_hz: crossing(&rs, |r| r.rms_error_pct_pp.unwrap_or(f64::INFINITY), 25.0, true),
        });
    }
    let rs: Vec<&Row> = rows.iter().filter(|r| r.config == "limit" && r.reference == "bang-bang").collect();
    out.push(Bandwidth {
        config: "limit".into(),
        minus_3db_hz: crossing(&rs, |r| r.amplitude_mm.unwrap_or(0.0), ref_amp_mm, false),
        lag_45_hz: None,
        rms_25_hz: None,
    });
    out
}

/// Run the sweep.
pub fn run(a: &SweepArgs) -> anyhow::Result<Sweep> {
    let paper = base_config(a, ControllerMode::Paper);
    let mut default = base_config(a, ControllerMode::Default);
    // the default controller runs as a user would run it: tuned on this rig first
    let (_, comp, rules) = crate::tune::tune_sim(&default)?;
    default.controller.comp = sma_settings::controller::CompConfig::all_of(&comp);
    let gains: Vec<String> = rules.iter().map(|r| format!("{} {:.4}", r.key, r.value)).collect();
    eprintln!("sweep: the default controller tuned on this rig (smactl tune): {}", gains.join(", "));
    let mut rows = Vec::new();
    let mid = mid_stroke(&paper)?;
    for &f in &a.freqs {
        eprintln!("sweep: {f} Hz");
        for (name, base) in [("paper", &paper), ("default", &default)] {
            let mut c = base.clone();
            sine(&mut c, a.offset_m, a.amplitude_m, f, a.duration_s, a.score_last_s);
            rows.push(tracking_row(&c, name, "sine", f, a.amplitude_m)?);
        }
        rows.push(limit_row(f, limit(&paper, f, mid, LIMIT_RUN_S, LIMIT_SCORED_S)?, LIMIT_RUN_S));
    }
    if !a.no_checks {
        eprintln!("sweep: checks (fig11 case, 10 Hz at half the limit, mis-set supply model)");
        let lim10 = match rows.iter().find(|r| r.config == "limit" && r.freq_hz == 10.0) {
            Some(r) => (r.amplitude_mm.unwrap_or(0.0) * 1e-3, r.center_mm.unwrap_or(0.0) * 1e-3),
            None => {
                let l = limit(&paper, 10.0, mid, LIMIT_RUN_S, LIMIT_SCORED_S)?;
                rows.push(limit_row(10.0, l, LIMIT_RUN_S));
                (l.0, l.1)
            }
        };
        // the tuned supply model mis-set: its lag, then its slew, x2 and x0.5
        let variants: [(&str, f64, f64); 5] = [
            ("default", 1.0, 1.0),
            ("default-tau-x2", 2.0, 1.0),
            ("default-tau-x0.5", 0.5, 1.0),
            ("default-slew-x2", 1.0, 2.0),
            ("default-slew-x0.5", 1.0, 0.5),
        ];
        // the paper's fig11 case: Eq. 27 at 2 Hz, 35 s, the last 10 s scored
        let eq27 = |c: &mut Config| {
            c.reference = ReferenceConfig::Eq27 { freq_hz: 2.0 };
            c.run.duration_s = 35.0;
            c.run.score_from_s = 25.0;
        };
        let mut c = paper.clone();
        eq27(&mut c);
        rows.push(tracking_row(&c, "paper", "eq27", 2.0, 0.15 * 0.0254)?);
        for (name, x, y) in variants {
            let mut c = default.clone();
            eq27(&mut c);
            mis_set_supply(&mut c, x, y);
            rows.push(tracking_row(&c, name, "eq27", 2.0, 0.15 * 0.0254)?);
        }
        // 10 Hz, half the amplitude reachable around mid-stroke, 60 s, the last 10 s scored
        for (name, x, y) in variants {
            let mut c = default.clone();
            sine(&mut c, lim10.1, 0.5 * lim10.0, 10.0, 60.0, 10.0);
            mis_set_supply(&mut c, x, y);
            rows.push(tracking_row(&c, name, "half-limit", 10.0, 0.5 * lim10.0)?);
        }
    }
    let bandwidths = bandwidths(&rows, a.amplitude_m * 1e3);
    Ok(Sweep { medium: a.medium.name().into(), rows, bandwidths })
}

/// Multiply the controller's supply-model time constant by `tau_x` and its slew limit by
/// `slew_x` (to test a mis-set model).
fn mis_set_supply(c: &mut Config, tau_x: f64, slew_x: f64) {
    let d = sma_law::SupplyModel::default();
    let cc = &mut c.controller.comp;
    if tau_x != 1.0 {
        cc.supply_tau_s = Some(cc.supply_tau_s.unwrap_or(d.tau_s) * tau_x);
    }
    if slew_x != 1.0 {
        cc.supply_slew_a_per_s = Some(cc.supply_slew_a_per_s.unwrap_or(d.slew_a_per_s) * slew_x);
    }
}

/// Print the result as tables.
pub fn print(s: &Sweep) {
    println!("tracking frequency response, {} (sine rows: amplitude ratio / phase lag deg / RMS % p-p)", s.medium);
    println!("{:>7}  {:>24}  {:>24}  {:>14}", "f (Hz)", "paper (100 Hz)", "default", "limit amp (mm)");
    let mut freqs: Vec<f64> = s.rows.iter().filter(|r| r.reference == "sine").map(|r| r.freq_hz).collect();
    freqs.dedup();
    let fmt = |r: Option<&Row>| match r {
        Some(r) => format!(
            "{:.2} / {:5.1} / {:5.1}",
            r.amplitude_ratio.unwrap_or(f64::NAN),
            r.phase_lag_deg.unwrap_or(f64::NAN),
            r.rms_error_pct_pp.unwrap_or(f64::NAN)
        ),
        None => "-".into(),
    };
    for f in freqs {
        let find =
            |c: &str| s.rows.iter().find(|r| r.freq_hz == f && r.config == c && (r.reference == "sine" || r.reference == "bang-bang"));
        println!(
            "{:>7.2}  {:>24}  {:>24}  {:>14}",
            f,
            fmt(find("paper")),
            fmt(find("default")),
            find("limit").map(|r| format!("{:.2}", r.amplitude_mm.unwrap_or(f64::NAN))).unwrap_or_default()
        );
    }
    let checks: Vec<&Row> = s.rows.iter().filter(|r| r.reference != "sine" && r.config != "limit").collect();
    if !checks.is_empty() {
        println!();
        println!(
            "{:<18} {:<11} {:>6} {:>8} {:>8} {:>8} {:>10} {:>9}",
            "config", "reference", "f (Hz)", "ratio", "lag deg", "RMS %pp", "dI rms A", "I max A"
        );
        for r in checks {
            println!(
                "{:<18} {:<11} {:>6.1} {:>8.3} {:>8.1} {:>8.2} {:>10.3} {:>9.1}",
                r.config,
                r.reference,
                r.freq_hz,
                r.amplitude_ratio.unwrap_or(f64::NAN),
                r.phase_lag_deg.unwrap_or(f64::NAN),
                r.rms_error_pct_pp.unwrap_or(f64::NAN),
                r.rms_current_step_a.unwrap_or(f64::NAN),
                r.max_current_a.unwrap_or(f64::NAN)
            );
        }
    }
    println!();
    println!("tracking bandwidth (Hz)    -3 dB    45 deg   RMS 25 %");
    for b in &s.bandwidths {
        let f = |x: Option<f64>| x.map(|v| format!("{v:.2}")).unwrap_or_else(|| "beyond the sweep".into());
        let (lag, rms) = if b.config == "limit" { ("-".to_string(), "-".to_string()) } else { (f(b.lag_45_hz), f(b.rms_25_hz)) };
        println!("{:<24} {:>8} {:>9} {:>10}", b.config, f(b.minus_3db_hz), lag, rms);
    }
    // supply-proc's independent thermal guard over the tracking rows (not the limit's
    // open-loop square waves, which probe the rig, not a controller)
    let peak = s.rows.iter().filter_map(|r| r.guard_peak_c).fold(f64::NAN, f64::max);
    let tripped: Vec<String> =
        s.rows.iter().filter(|r| r.guard_tripped).map(|r| format!("{} {} {} Hz", r.config, r.reference, r.freq_hz)).collect();
    if peak.is_finite() {
        println!();
        if tripped.is_empty() {
            println!("thermal guard: no trip in the tracking rows, hottest modelled wire {peak:.0} C");
        } else {
            println!("thermal guard TRIPPED (every output at 0 A from then on) in: {}", tripped.join(", "));
        }
    }
}

/// Plot amplitude (ratio, and the limit as a ratio to the sweep's reference amplitude) and
/// phase lag against frequency.
pub fn plot(s: &Sweep, ref_amp_mm: f64, path: &std::path::Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    crate::plot::ensure_font()?;
    let pts = |config: &str, f: &dyn Fn(&Row) -> Option<f64>| -> Vec<(f64, f64)> {
        s.rows
            .iter()
            .filter(|r| r.config == config && (r.reference == "sine" || r.reference == "bang-bang"))
            .filter_map(|r| f(r).map(|v| (r.freq_hz, v)))
            .collect()
    };
    let amp_p = pts("paper", &|r| r.amplitude_ratio);
    let amp_d = pts("default", &|r| r.amplitude_ratio);
    let amp_l = pts("limit", &|r| r.amplitude_mm.map(|a| a / ref_amp_mm));
    let lag_p = pts("paper", &|r| r.phase_lag_deg);
    let lag_d = pts("default", &|r| r.phase_lag_deg);
    let fmax = s.rows.iter().map(|r| r.freq_hz).fold(1.0, f64::max) * 1.1;
    let fmin = s.rows.iter().map(|r| r.freq_hz).fold(f64::INFINITY, f64::min) * 0.9;
    let ymax = amp_p.iter().chain(&amp_d).chain(&amp_l).map(|p| p.1).fold(1.2, f64::max).min(10.0) * 1.1;
    let (w, h) = (1000, 800);
    let mut buf = crate::plot::rgb_buffer(w, h);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let (top, bottom) = root.split_vertically(400);
        let title = format!("Tracking amplitude, {} (reference {:.2} mm)", s.medium, ref_amp_mm);
        let ax = crate::plot::Axes {
            title: &title,
            x_label: "frequency (Hz)",
            y_label: "amplitude ratio (limit: reachable / reference)",
            x: (fmin, fmax),
            y: (0.05, ymax),
            log_x: true,
            log_y: true,
        };
        let band = [(fmin, 0.708), (fmax, 0.708)];
        crate::plot::draw_lines(
            &top,
            &ax,
            &[
                crate::plot::Line { label: "paper (100 Hz, no compensation)", points: &amp_p },
                crate::plot::Line { label: "default (1 kHz, compensated)", points: &amp_d },
                crate::plot::Line { label: "physical limit (bang-bang 0/30 A)", points: &amp_l },
                crate::plot::Line { label: "-3 dB", points: &band },
            ],
        )
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let lmax = lag_p.iter().chain(&lag_d).map(|p| p.1).fold(60.0, f64::max).min(360.0) * 1.1;
        let lmin = lag_p.iter().chain(&lag_d).map(|p| p.1).fold(-10.0, f64::min).max(-180.0) * 1.1;
        let ax = crate::plot::Axes {
            title: "Phase lag",
            x_label: "frequency (Hz)",
            y_label: "phase lag (deg)",
            x: (fmin, fmax),
            y: (lmin, lmax),
            log_x: true,
            log_y: false,
        };
        let l45 = [(fmin, 45.0), (fmax, 45.0)];
        crate::plot::draw_lines(
            &bottom,
            &ax,
            &[
                crate::plot::Line { label: "paper", points: &lag_p },
                crate::plot::Line { label: "default", points: &lag_d },
                crate::plot::Line { label: "", points: &[] }, // keeps the limit row's colour slot: 45 deg matches -3 dB
                crate::plot::Line { label: "45 deg", points: &l45 },
            ],
        )
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        root.present().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    crate::plot::write_png(path, &buf, w, h)?;
    Ok(())
}
