//! The default controller's parts, each switched off alone, on the fig11 case (Eq. 27 at
//! 2 Hz, 35 s, the last 10 s scored) and on 60 s of a 10 Hz sine at half the amplitude the
//! rig can reach there: the table in docs/controller.md and in `sma_law::comp`.
//!
//! `cargo run --release -p smactl --features examples --example ablation [HEADROOM] [wide-band]` (water
//! 0.415 m/s, paper-matched, 1 kHz; about 30 s). HEADROOM sets `controller.kp.headroom`
//! (default: the default mode's); `wide-band` runs on the wide-band rig instead of the
//! measured one (docs/plant.md section 0).

use sma_settings::config::{ControllerMode, ReferenceConfig};
use sma_settings::Config;
use smactl::sweep::{self, SweepArgs};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let wide = args.iter().any(|a| a == "wide-band");
    let model = if wide { sma_plant::RigModel::WideBand } else { sma_plant::RigModel::Measured };
    let a = SweepArgs { model, ..SweepArgs::default() };
    let mut default = sweep::base_config(&a, ControllerMode::Default);
    if let Some(h) = args.iter().find(|a| *a != "wide-band") {
        default.controller.kp.headroom = Some(h.parse()?);
    }
    let paper = sweep::base_config(&a, ControllerMode::Paper);
    let mid = sweep::mid_stroke(&paper)?;
    let (amp10, center10, _) = sweep::limit(&paper, 10.0, mid, 10.0, 5.0)?;
    type Edit = fn(&mut Config);
    let parts: [(&str, Edit); 8] = [
        ("all on", |_| {}),
        ("reference preview off", |c| c.controller.comp.preview_s = Some(0.0)),
        ("feed-forward off", |c| c.controller.comp.feedforward = Some(false)),
        ("displacement feedback off", |c| {
            c.controller.comp.y_kp = Some(0.0);
            c.controller.comp.y_ki = Some(0.0);
        }),
        ("supply inversion off", |c| c.controller.comp.supply_inversion = Some(false)),
        ("harmonic learning off", |c| c.controller.comp.harmonic_rate = Some(0.0)),
        ("KP headroom off", |c| c.controller.kp.headroom = Some(0.0)),
        ("the paper's law (1 kHz)", |c| {
            c.controller.mode = ControllerMode::Paper;
            c.controller.kp.headroom = None;
        }),
    ];
    println!("{:<28} {:>34}   {:>34}", "", "fig11 case (2 Hz)", "10 Hz, half the reachable amplitude");
    println!("{:<28} {:>34}   {:>34}", "part", "RMS %pp / lag deg / ratio / dI A", "RMS %pp / lag deg / ratio / dI A");
    for (name, edit) in parts {
        let mut c = default.clone();
        edit(&mut c);
        c.reference = ReferenceConfig::Eq27 { freq_hz: 2.0 };
        c.run.duration_s = 35.0;
        c.run.score_from_s = 25.0;
        let f11 = sweep::tracking_row(&c, name, "eq27", 2.0, 0.15 * 0.0254)?;
        let mut c = default.clone();
        edit(&mut c);
        sweep::sine(&mut c, center10, 0.5 * amp10, 10.0, 60.0, 10.0);
        let t10 = sweep::tracking_row(&c, name, "half-limit", 10.0, 0.5 * amp10)?;
        let cell = |r: &sweep::Row| {
            format!(
                "{:.1} / {:.1} / {:.2} / {:.2}",
                r.rms_error_pct_pp.unwrap_or(f64::NAN),
                r.phase_lag_deg.unwrap_or(f64::NAN),
                r.amplitude_ratio.unwrap_or(f64::NAN),
                r.rms_current_step_a.unwrap_or(f64::NAN)
            )
        };
        println!("{name:<28} {:>34}   {:>34}", cell(&f11), cell(&t10));
    }
    Ok(())
}
