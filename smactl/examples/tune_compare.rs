//! The product's default `[controller.comp]` against the one `smactl tune` derives, on the
//! sweep's rig: the fig11 case and 10 Hz at half the reachable amplitude.
//! `cargo run --release -p smactl --features examples --example tune_compare -- [MEDIUM] [wide-band|measured]`
use sma_plant::{Medium, RigModel};
use sma_settings::config::{ControllerMode, ReferenceConfig};
use smactl::sweep;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let medium = args.first().map(|m| Medium::from_name(m).expect("medium")).unwrap_or(Medium::Water0415);
    let model = match args.get(1).map(String::as_str) {
        Some("wide-band") => RigModel::WideBand,
        _ => RigModel::Measured,
    };
    let a = sweep::SweepArgs { medium, model, ..sweep::SweepArgs::default() };
    let default = sweep::base_config(&a, ControllerMode::Default);
    let (id, comp, rules) = smactl::tune::tune_sim(&default)?;
    eprintln!("{id:?}");
    for r in &rules {
        eprintln!("  {} = {:.5} ({})", r.key, r.value, r.why);
    }
    let mut tuned = default.clone();
    tuned.controller.comp = sma_settings::controller::CompConfig::all_of(&comp);
    // variants to try by hand: TUNE_SET="y_kp=1,preview_s=0.02"
    if let Ok(set) = std::env::var("TUNE_SET") {
        for kv in set.split(',') {
            smactl::tune::set_key(&mut tuned.controller.comp, kv)?;
        }
    }
    let paper = sweep::base_config(&a, ControllerMode::Paper);
    let mid = sweep::mid_stroke(&paper)?;
    let lim = sweep::limit(&paper, 10.0, mid, 20.0, 10.0)?;
    for (name, base) in [("default", &default), ("tuned", &tuned)] {
        let mut c = base.clone();
        c.reference = ReferenceConfig::Eq27 { freq_hz: 2.0 };
        c.run.duration_s = 35.0;
        c.run.score_from_s = 25.0;
        let r = sweep::tracking_row(&c, name, "eq27", 2.0, 0.15 * 0.0254)?;
        let mut c = base.clone();
        sweep::sine(&mut c, lim.1, 0.5 * lim.0, 10.0, 60.0, 10.0);
        let h = sweep::tracking_row(&c, name, "half-limit", 10.0, 0.5 * lim.0)?;
        println!(
            "{name:>8}: fig11 case {:.2} %  |  10 Hz half-limit {:.2} % ratio {:.3} lag {:.1} deg, current step {:.3} A",
            r.rms_error_pct_pp.unwrap(),
            h.rms_error_pct_pp.unwrap(),
            h.amplitude_ratio.unwrap_or(f64::NAN),
            h.phase_lag_deg.unwrap_or(f64::NAN),
            h.rms_current_step_a.unwrap()
        );
    }
    Ok(())
}
