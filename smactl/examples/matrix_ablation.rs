//! The default controller's parts, each switched off alone, on the matrix's rigs
//! (`smactl matrix`): which part costs accuracy where. `cargo run --release -p smactl
//! --example matrix_ablation -- MEDIUM [D_MM] [tuned|product|KEY=VALUE,...]` (default still-air,
//! 0.508 mm; the rig's tuned gains, `smactl tune`'s, unless a row says otherwise).

use sma_settings::config::ControllerMode;
use sma_settings::Config;
use smactl::matrix;

/// One cell: the RMS error, or with DETAIL=1 also the amplitude ratio, the lag and the
/// largest current.
fn cell(res: &smactl::sim::SimResult) {
    let c = &res.channels[0];
    if std::env::var("DETAIL").is_ok() {
        print!(
            " {:>6.2}/{:.2}/{:.0}/{:.2}A",
            c.rms_error_pct_pp,
            c.amplitude_ratio.unwrap_or(f64::NAN),
            c.phase_lag_deg.unwrap_or(f64::NAN),
            c.max_current_a
        );
    } else {
        print!(" {:>9.2}", c.rms_error_pct_pp);
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let medium = sma_plant::Medium::from_name(args.first().map(String::as_str).unwrap_or("still-air")).expect("a medium");
    let d = args.get(1).map(|s| s.parse::<f64>()).transpose()?.unwrap_or(0.508) * 1e-3;
    let (cfg, setup) = matrix::set_up(medium, sma_plant::Variant::Paper, d)?;
    println!("{setup:?}");
    type Edit = fn(&mut Config);
    let parts: [(&str, Edit); 8] = [
        ("all on", |_| {}),
        ("preview off", |c| c.controller.comp.preview_s = Some(0.0)),
        ("feed-forward off", |c| c.controller.comp.feedforward = Some(false)),
        ("feedback off", |c| {
            c.controller.comp.y_kp = Some(0.0);
            c.controller.comp.y_ki = Some(0.0);
        }),
        ("supply inversion off", |c| c.controller.comp.supply_inversion = Some(false)),
        ("harmonics off", |c| c.controller.comp.harmonic_rate = Some(0.0)),
        ("headroom off", |c| c.controller.kp.headroom = Some(0.0)),
        ("fb+harm+headroom off", |c| {
            c.controller.comp.y_kp = Some(0.0);
            c.controller.comp.y_ki = Some(0.0);
            c.controller.comp.harmonic_rate = Some(0.0);
            c.controller.kp.headroom = Some(0.0);
        }),
    ];
    // REFS=sine-80,steps runs only those references
    let only: Option<Vec<String>> = std::env::var("REFS").ok().map(|v| v.split(',').map(String::from).collect());
    let refs: Vec<_> = matrix::references(setup.bandwidth_hz, setup.alpha)
        .into_iter()
        .filter(|r| only.as_ref().is_none_or(|o| o.contains(&r.0)))
        .collect();
    print!("{:<22}", "part");
    for (name, ..) in &refs {
        print!(" {name:>9}");
    }
    println!();
    print!("{:<22}", "paper's law 100 Hz");
    for (_, _, r, dur, from) in &refs {
        let res = matrix::run_cell(&cfg, ControllerMode::Paper, r, *dur, *from)?;
        print!(" {:>9.2}", res.channels[0].rms_error_pct_pp);
    }
    println!();
    // further rows from the command line, each KEY=VALUE[,KEY=VALUE...] over the tuned
    // gains, or `product` for the untuned defaults
    for spec in args.iter().skip(2) {
        let mut c = cfg.clone();
        if spec == "product" {
            c.controller.comp = Default::default();
        } else if spec != "tuned" {
            for kv in spec.split(',') {
                smactl::tune::set_key(&mut c.controller.comp, kv)?;
            }
        }
        print!("{:<22}", spec);
        for (_, _, r, dur, from) in &refs {
            let res = matrix::run_cell(&c, ControllerMode::Default, r, *dur, *from)?;
            cell(&res);
        }
        println!();
    }
    if args.len() > 2 {
        return Ok(());
    }
    for (name, edit) in parts {
        let mut c = cfg.clone();
        edit(&mut c);
        print!("{name:<22}");
        for (_, _, r, dur, from) in &refs {
            let res = matrix::run_cell(&c, ControllerMode::Default, r, *dur, *from)?;
            cell(&res);
        }
        println!();
    }
    Ok(())
}
