//! The four cases that opened the controller issue, on today's rig: the paper's law (100 Hz)
//! against the default controller (1 kHz) with the product's untuned gains and with the
//! gains `smactl tune` derives on that rig (Table 1's alpha and beta of each medium in the law, as a
//! new user would start). `cargo run --release -p smactl --features examples --example issue_cases`
use sma_plant::{Medium, Variant};
use sma_settings::config::{ControllerMode, ReferenceConfig};
use sma_settings::Config;
use smactl::{sim, sweep};

fn rms(c: &Config) -> anyhow::Result<f64> {
    Ok(sim::run(c, &mut |_: &sim::TraceRow| {})?.channels[0].rms_error_pct_pp)
}

fn main() -> anyhow::Result<()> {
    let sine = |f: f64, periods: f64| {
        move |c: &mut Config| {
            let a = sweep::SweepArgs::default();
            let d = (periods / f).max(30.0);
            sweep::sine(c, a.offset_m, a.amplitude_m, f, d, d / 3.0);
        }
    };
    type Setup = Box<dyn Fn(&mut Config)>;
    let cases: Vec<(&str, Medium, Variant, Option<(f64, f64)>, Setup)> = vec![
        (
            "fig11 case, water 0.415 paper-matched, Eq. 27 at 2 Hz",
            Medium::Water0415,
            Variant::Paper,
            None,
            Box::new(|c: &mut Config| {
                c.reference = ReferenceConfig::Eq27 { freq_hz: 2.0 };
                c.run.duration_s = 35.0;
                c.run.score_from_s = 25.0;
            }),
        ),
        (
            "water 0.167 physics (calibrated), sine 1 Hz",
            Medium::Water0167,
            Variant::Physics,
            Some((f64::NAN, f64::NAN)),
            Box::new(sine(1.0, 30.0)),
        ),
        (
            "vortex air paper-matched, Eq. 27 at 0.1 Hz",
            Medium::VortexAir,
            Variant::Paper,
            Some((0.6, 3.0)),
            Box::new(|c: &mut Config| {
                c.reference = ReferenceConfig::Eq27 { freq_hz: 0.1 };
                c.run.duration_s = 200.0;
                c.run.score_from_s = 20.0;
            }),
        ),
        ("still air paper-matched, sine 0.01 Hz", Medium::StillAir, Variant::Paper, Some((0.06, 1.99)), Box::new(sine(0.01, 10.0))),
    ];
    println!("{:<55} {:>10} {:>14} {:>10}", "case", "paper", "default", "tuned");
    for (name, m, v, ab, setup) in cases {
        let a = sweep::SweepArgs { medium: m, variant: v, ..sweep::SweepArgs::default() };
        let mut out = Vec::new();
        for mode in [ControllerMode::Paper, ControllerMode::Default] {
            let mut c = sweep::base_config(&a, mode);
            if let Some((mut al, mut be)) = ab {
                if al.is_nan() {
                    // calibrated on the rig: Table 1's 0.167 m/s figures are the paper's wire,
                    // and the physics rig cools twice as fast, so the independent guard,
                    // sure the wire is hotter than it is, would stop every controller
                    let mut io = smactl::calibrate::SimCal::new(&c.rig, 1000.0).map_err(anyhow::Error::msg)?;
                    let r = smactl::calibrate::calibrate(&mut io, smactl::calibrate::CalSettings::default())?;
                    (al, be) = (r.alpha, r.beta);
                    c.safety.thermal.alpha_per_s = Some(0.7 * al);
                }
                c.controller.alpha = al;
                c.controller.beta = be;
            }
            setup(&mut c);
            out.push(rms(&c)?);
            if mode == ControllerMode::Default {
                let (_, comp, _) = smactl::tune::tune_sim(&c)?;
                c.controller.comp = sma_settings::controller::CompConfig::all_of(&comp);
                out.push(rms(&c)?);
            }
        }
        println!("{name:<55} {:>9.2}% {:>13.2}% {:>9.2}%", out[0], out[1], out[2]);
    }
    Ok(())
}
