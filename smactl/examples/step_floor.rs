//! How small the error of `smactl matrix`'s step cells can be on the rig itself: each step
//! taken by the fastest move the wire has (the current at i_max for a step up, at 0 A for a
//! step down, through the supply's own lag), started at its best time before the step, and
//! counted as perfect from the moment the wire reaches the new level. Beside it, both laws
//! on the same cell (docs/controller.md, "Every rig").
//!
//! `cargo run --release -p smactl --features examples --example step_floor -- [MEDIUM|all] [D_MM|all] [paper|physics|all] [--laws]`
//!
//! Why this is a floor: the rig is order-preserving (more heating at every instant never
//! leaves the wire cooler, and a hotter wire's displacement is never smaller along its
//! history), so from rest no command moves the wire toward the new level faster than the
//! extreme one; the only freedom left is when the move starts, and that is searched. The
//! error after the crossing is taken as zero and the sensor's noise is left out, both in the
//! controllers' favour. What it assumes: the wire rests at the old level before its move
//! (a move that overshoots or starts slowly only adds error).

#[path = "common/coordinate_search.rs"]
mod coordinate_search;

use coordinate_search::coordinate_search;
use sma_plant::{Medium, Rig, Variant};
use sma_settings::config::ControllerMode;
use smactl::matrix;

const DT: f64 = 1e-3;
const IN: f64 = 0.0254;
const LEVELS_IN: [f64; 6] = [0.15, 0.30, 0.20, 0.35, 0.25, 0.15];

/// The constant current that leaves the wire at `y` after `hold` s from `rig`'s state, and
/// the rig there (bisection: the end displacement grows with the current).
fn settle(rig: &Rig, y: f64, hold: f64, i_max: f64) -> (Rig, f64) {
    let n = (hold / DT).round() as usize;
    let run = |i: f64| {
        let mut r = rig.clone();
        r.set_current(0, i);
        for _ in 0..n {
            r.advance(DT);
        }
        r
    };
    let (mut lo, mut hi) = (0.0, i_max);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        if run(mid).truth(0).y < y {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let i = 0.5 * (lo + hi);
    (run(i), i)
}

/// The extreme move from rest at `a` toward `b`, started `lead` s before the step: the
/// squared error integrated until the wire reaches `b` (or `limit` s pass), and the rig there
/// with the time the move took.
fn extreme_move(rest: &Rig, a: f64, b: f64, lead: f64, i_ext: f64, limit: f64) -> (f64, Rig, f64) {
    let up = b > a;
    let mut r = rest.clone();
    r.set_current(0, i_ext);
    let (mut t, mut e2) = (0.0, 0.0);
    while t < limit {
        r.advance(DT);
        t += DT;
        let y = r.truth(0).y;
        if (up && y >= b) || (!up && y <= b) {
            break;
        }
        let target = if t < lead { a } else { b };
        e2 += (target - y) * (target - y) * DT;
    }
    (e2, r, t)
}

/// Pieces of the searched command of one step.
const PIECES: usize = 40;

/// The squared error of one step's window under the command `c` (PIECES pieces of `piece` s
/// from `lead` s before the step, then `c[PIECES]` held to the window's end `span` s after its
/// start), from rest at `a`, and the rig at the end.
fn window(rest: &Rig, a: f64, b: f64, c: &[f64], piece: f64, lead: f64, span: f64) -> (f64, Rig) {
    let mut r = rest.clone();
    let (mut t, mut e2) = (0.0, 0.0);
    while t < span - 0.5 * DT {
        let j = ((t / piece) as usize).min(PIECES);
        r.set_current(0, c[j]);
        r.advance(DT);
        t += DT;
        let target = if t < lead { a } else { b };
        let e = target - r.truth(0).y;
        e2 += e * e * DT;
    }
    (e2, r)
}

/// A command searched coordinate by coordinate for one step (what an oracle that knows the
/// rig's state and the whole reference could do), from the extreme move at its best lead: the
/// squared error of the window and the rig at its end.
#[allow(clippy::too_many_arguments)]
fn searched(rest: &Rig, a: f64, b: f64, t0: f64, best_lead: f64, i_hold_b: f64, i_max: f64, span_after: f64) -> (f64, Rig) {
    let piece = (t0 / 4.0).max(DT);
    let lead = (2.0 * t0).max(best_lead);
    let span = lead + span_after;
    let i_ext = if b > a { i_max } else { 0.0 };
    let i_hold_a = rest.truth(0).i;
    // start: hold, the extreme move from the best lead until its crossing, then the new hold
    let mut c: Vec<f64> = (0..=PIECES)
        .map(|j| {
            let t = j as f64 * piece;
            if t + piece <= lead - best_lead {
                i_hold_a
            } else if t < lead - best_lead + t0 && j < PIECES {
                i_ext
            } else {
                i_hold_b
            }
        })
        .collect();
    let (best, _) = window(rest, a, b, &c, piece, lead, span);
    coordinate_search(&mut c, i_max, 0.002, best, |c| window(rest, a, b, c, piece, lead, span).0);
    window(rest, a, b, &c, piece, lead, span)
}

/// The floor of one rig's step sequence (RMS, % of the reference's peak-to-peak), the best
/// lead of each step (s) and, with `oracle`, the searched command's RMS.
fn floor(medium: Medium, variant: Variant, d: f64, oracle: bool) -> anyhow::Result<(f64, Vec<f64>, Option<f64>)> {
    let (cfg, cal) = matrix::calibrated(medium, variant, d)?;
    let i_max = cfg.controller.i_max;
    // the matrix's step sequence (smactl/src/matrix.rs, `references`)
    let hold = (5.0 / cal.alpha).max(4.0);
    let mut rig = Rig::new(&cfg.rig, 1)?;
    let levels: Vec<f64> = LEVELS_IN.iter().map(|v| v * IN).collect();
    // from the cold start to the first level, as both controllers do
    (rig, _) = settle(&rig, levels[0], hold, i_max);
    let (mut sum_e2, mut leads, mut oracle_e2) = (0.0, Vec::new(), 0.0);
    for k in 1..levels.len() {
        let (a, b) = (levels[k - 1], levels[k]);
        let i_ext = if b > a { i_max } else { 0.0 };
        // the move started at the step sets the range of leads worth trying
        let (_, _, t0) = extreme_move(&rig, a, b, 0.0, i_ext, hold);
        let cost = |lead: f64| extreme_move(&rig, a, b, lead, i_ext, hold + lead).0;
        let grid = 40;
        let (mut best, mut best_e2) = (0.0, cost(0.0));
        for j in 1..=grid {
            let lead = t0 * j as f64 / grid as f64;
            let e2 = cost(lead);
            if e2 < best_e2 {
                (best, best_e2) = (lead, e2);
            }
        }
        // refine around the best grid point
        let h = t0 / grid as f64;
        for j in -10..=10 {
            let lead = (best + h * j as f64 / 10.0).clamp(0.0, t0);
            let e2 = cost(lead);
            if e2 < best_e2 {
                (best, best_e2) = (lead, e2);
            }
        }
        let (e2, moved, took) = extreme_move(&rig, a, b, best, i_ext, hold + best);
        sum_e2 += e2;
        leads.push(best);
        let after = hold - (took - best);
        if oracle {
            // the searched command's window ends where the next step's begins
            let (_, i_b) = settle(&moved, b, after.max(DT), i_max);
            let next_lead = 2.0 * t0;
            let (e2s, end) = searched(&rig, a, b, t0, best, i_b, i_max, hold - next_lead);
            oracle_e2 += e2s;
            rig = end;
        } else {
            // the rest of the hold at the new level, for the next step's start
            (rig, _) = settle(&moved, b, after.max(DT), i_max);
        }
    }
    let scored = hold * (levels.len() - 1) as f64;
    let pp = (0.35 - 0.15) * IN;
    let pct = |e2: f64| (e2 / scored).sqrt() / pp * 100.0;
    Ok((pct(sum_e2), leads, oracle.then(|| pct(oracle_e2))))
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let laws = args.iter().any(|a| a == "--laws");
    let oracle = args.iter().any(|a| a == "--oracle");
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let media: Vec<Medium> = match pos.first().map(|s| s.as_str()) {
        None | Some("all") => Medium::ALL.to_vec(),
        Some(m) => vec![Medium::from_name(m).ok_or_else(|| anyhow::anyhow!("unknown medium `{m}`"))?],
    };
    let diameters: Vec<f64> = match pos.get(1).map(|s| s.as_str()) {
        None | Some("all") => matrix::DIAMETERS_M.to_vec(),
        Some(d) => vec![d.parse::<f64>()? * 1e-3],
    };
    let variants = match pos.get(2).map(|s| s.as_str()) {
        None | Some("all") => Variant::ALL.to_vec(),
        Some(v) => vec![Variant::from_name(v).ok_or_else(|| anyhow::anyhow!("unknown variant `{v}` (paper, physics, all)"))?],
    };
    println!("medium        variant  d_mm  floor_%  leads_s                         paper_%  default_%  target_%");
    for &m in &media {
        for &v in &variants {
            for &d in &diameters {
                let (f, leads, searched) = floor(m, v, d, oracle)?;
                let leads: Vec<String> = leads.iter().map(|l| format!("{l:.3}")).collect();
                print!("{:<13} {:<8} {:.3} {:>7.2}  {:<31}", m.name(), format!("{v:?}").to_lowercase(), d * 1e3, f, leads.join(","));
                if let Some(o) = searched {
                    print!(" searched {o:>6.2}");
                }
                if laws {
                    let (cfg, setup) = matrix::set_up(m, v, d)?;
                    let (_, _, r, dur, from) = matrix::references(setup.bandwidth_hz, setup.alpha).swap_remove(0);
                    let p = matrix::run_cell(&cfg, ControllerMode::Paper, &r, dur, from)?.channels[0].rms_error_pct_pp;
                    let q = matrix::run_cell(&cfg, ControllerMode::Default, &r, dur, from)?.channels[0].rms_error_pct_pp;
                    print!(" {p:>7.2} {q:>10.2} {:>9.2}", (0.5 * p).max(1.0));
                }
                println!();
            }
        }
    }
    Ok(())
}
