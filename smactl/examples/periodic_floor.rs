//! What the best periodic current can do on one of `smactl matrix`'s sine cells, found by
//! searching the current itself on the rig (docs/controller.md, "Every rig"): the heating
//! `u = i^2` over one period in `BINS` pieces, each within `[0, i_max^2]`, searched
//! coordinate by coordinate from the default controller's own periodic current, scored on
//! the wire's true displacement (no sensor noise) after two periods from the steady state
//! the default controller left. With `refine` the result is split into twice as many pieces
//! and searched again.
//!
//! `cargo run --release -p smactl --features examples --example periodic_floor -- MEDIUM D_MM [paper|physics] PCT [refine]`
//! (PCT: 25, 50 or 80, the cell's percentage of the rig's bandwidth).
//!
//! The search knows the rig exactly and has the whole period in hand, which no controller
//! has: where even it stays above the check's target, the target asks for about the best
//! this rig and its current limit allow. It is not a proof: a coordinate search can stall,
//! so what it reaches bounds the best periodic current's error from above, not from below.

#[path = "common/coordinate_search.rs"]
mod coordinate_search;

use coordinate_search::coordinate_search;
use sma_plant::{Medium, Rig, Variant};
use sma_settings::config::ControllerMode;
use sma_settings::config::ReferenceConfig;
use smactl::{matrix, sim};

const BINS: usize = 32;
const DT: f64 = 1e-3;

/// The RMS error (% of the sine's peak-to-peak) of the periodic heating `u` over the third
/// period from `warm`, and the rig at the end of it.
fn score(warm: &Rig, u: &[f64], f: f64, mid: f64, amp: f64, volts_per_amp: f64) -> (f64, Rig) {
    let mut r = warm.clone();
    let bins = u.len();
    let period = 1.0 / f;
    let n = (3.0 * period / DT).round() as usize;
    let n_scored = (period / DT).round() as usize;
    let mut e2 = 0.0;
    for k in 0..n {
        let t = r.time();
        let bin = (((t * f).fract() * bins as f64) as usize).min(bins - 1);
        r.set_program_volts(0, u[bin].sqrt() * volts_per_amp);
        r.advance(DT);
        if k >= n - n_scored {
            let e = mid + amp * (2.0 * std::f64::consts::PI * f * r.time()).sin() - r.truth(0).y;
            e2 += e * e;
        }
    }
    ((e2 / n_scored as f64).sqrt() / (2.0 * amp) * 100.0, r)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: periodic_floor MEDIUM D_MM paper|physics PCT [refine]";
    let medium = Medium::from_name(args.first().ok_or_else(|| anyhow::anyhow!(usage))?).ok_or_else(|| anyhow::anyhow!(usage))?;
    let d = args.get(1).ok_or_else(|| anyhow::anyhow!(usage))?.parse::<f64>()? * 1e-3;
    let variant = Variant::from_name(args.get(2).ok_or_else(|| anyhow::anyhow!(usage))?).ok_or_else(|| anyhow::anyhow!(usage))?;
    let pct: String = args.get(3).cloned().unwrap_or_else(|| "80".into());
    let (cfg, setup) = matrix::set_up(medium, variant, d)?;
    let (name, f, r, dur, from) = matrix::references(setup.bandwidth_hz, setup.alpha)
        .into_iter()
        .find(|c| c.0 == format!("sine-{pct}"))
        .ok_or_else(|| anyhow::anyhow!("no cell sine-{pct} (25, 50 or 80)"))?;
    let (mid, amp) = match r {
        ReferenceConfig::Sine { offset, amplitude, .. } => (offset * 1e-3, amplitude * 1e-3),
        _ => unreachable!("the sine cells are sines"),
    };
    let paper = matrix::run_cell(&cfg, ControllerMode::Paper, &r, dur, from)?.channels[0].rms_error_pct_pp;
    // the default controller's run: its current by phase over the scored window is where
    // the search starts, its final rig the steady state every candidate starts from
    let mut c = cfg.clone();
    c.controller.mode = ControllerMode::Default;
    c.run.rate_hz = 1000.0;
    c.reference = r.clone();
    c.run.duration_s = dur;
    c.run.score_from_s = from;
    let (mut sum, mut cnt) = ([0.0; BINS], [0usize; BINS]);
    let (res, lp) = sim::run_keep(&c, &mut |row: &sim::TraceRow| {
        if row.t >= from {
            let bin = (((row.t * f).fract() * BINS as f64) as usize).min(BINS - 1);
            sum[bin] += row.out.i_cmd * row.out.i_cmd;
            cnt[bin] += 1;
        }
    })?;
    let default = res.channels[0].rms_error_pct_pp;
    let u_max = cfg.controller.i_max * cfg.controller.i_max;
    let vpa = cfg.rig.supply.volts_per_amp;
    let mut u: Vec<f64> = (0..BINS).map(|b| (sum[b] / cnt[b].max(1) as f64).clamp(0.0, u_max)).collect();
    let warm = lp.rig;
    let (start, _) = score(&warm, &u, f, mid, amp, vpa);
    let mut best = coordinate_search(&mut u, u_max, 0.004, start, |u| score(&warm, u, f, mid, amp, vpa).0);
    let coarse = best;
    if args.get(4).map(String::as_str) == Some("refine") {
        // each piece split in two, the same current, searched again at the finer grid
        u = u.iter().flat_map(|&v| [v, v]).collect();
        best = coordinate_search(&mut u, u_max, 0.004, best, |u| score(&warm, u, f, mid, amp, vpa).0);
    }
    let at_limits = u.iter().filter(|&&v| v <= 0.0 || v >= u_max).count();
    println!(
        "{} {:?} {:.3} mm {name} at {f:.4} Hz: paper's law {paper:.2} %, default {default:.2} %, target {:.2} %; \
         default's current open-loop {start:.2} %, searched {coarse:.2} % ({BINS} pieces), {best:.2} % ({at_limits} of {} pieces at 0 or i_max {:.2} A)",
        medium.name(),
        variant,
        d * 1e3,
        (0.5 * paper).max(1.0),
        u.len(),
        cfg.controller.i_max
    );
    Ok(())
}
