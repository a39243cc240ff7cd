//! The default controller's parts, each switched off alone, on the matrix's rigs
//! (`smactl matrix`): which part costs accuracy where. `cargo run --release -p smactl
//! --example matrix_ablation -- MEDIUM [D_MM] [product|KEY=VALUE,...]` (default still-air,
//! 0.508 mm; the rig's tuned gains, `smactl tune`'s, unless a row says otherwise).

use sma_settings::config::ControllerMode;
use sma_settings::Config;
use smactl::matrix;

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
    let refs = matrix::references(setup.bandwidth_hz, setup.alpha);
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
        } else {
            for kv in spec.split(',') {
                smactl::tune::set_key(&mut c.controller.comp, kv)?;
            }
        }
        print!("{:<22}", spec);
        for (_, _, r, dur, from) in &refs {
            let res = matrix::run_cell(&c, ControllerMode::Default, r, *dur, *from)?;
            print!(" {:>9.2}", res.channels[0].rms_error_pct_pp);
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
            print!(" {:>9.2}", res.channels[0].rms_error_pct_pp);
        }
        println!();
    }
    Ok(())
}
