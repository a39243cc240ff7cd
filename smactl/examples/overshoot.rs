//! What makes the paper's law overshoot in the fig11 case (Eq. 27 at 2 Hz, water 0.415 m/s,
//! 100 Hz, Table 1's 0.347 m/s calibration, alpha_m 80, gamma 20): each suspect removed alone,
//! on the measured rig and on the wide-band one (docs/plant.md section 10). Prints RMS % of
//! p-p, phase lag at the fundamental and amplitude ratio.
//!
//! `cargo run --release -p smactl --features examples --example overshoot [FILTER]` (about 20 s).

use sma_plant::supply::SupplyModel;
use sma_plant::RigModel;
use sma_settings::Config;

type Edit = fn(&mut Config);

fn main() -> anyhow::Result<()> {
    let base = sma_settings::scenario::find("fig11").expect("built-in fig11").config();
    let cases: [(&str, Edit); 16] = [
        ("rig: as configured", |_| {}),
        ("rig: first-order supply", |c| c.rig.supply.model = Some(SupplyModel::FirstOrder)),
        ("rig: supply without lag", |c| {
            c.rig.supply.model = Some(SupplyModel::FirstOrder);
            (c.rig.supply.tau_up, c.rig.supply.tau_down, c.rig.supply.slew) = (1e-5, 1e-5, 1e6);
        }),
        ("rig: stress coupling off (C x1000)", |c| c.rig.wire.c_stress *= 1000.0),
        ("rig: latent heat off", |c| c.rig.wire.latent = 0.0),
        ("rig: ideal sensor and supply noise", |c| {
            let (s, p) = (&mut c.rig.sensor, &mut c.rig.supply);
            (s.noise_v, s.drift_v, s.pickup_v, s.pot_step) = (0.0, 0.0, 0.0, 1e-9);
            (p.pickup_v, p.ripple_a, p.prog_lsb_v) = (0.0, 0.0, 0.0);
        }),
        ("rig: no hysteresis (bands 2 K apart)", |c| {
            let w = &mut c.rig.wire;
            let (ca, width) = (0.5 * (w.a_s + w.a_f), w.a_f - w.a_s);
            (w.a_s, w.a_f, w.m_s, w.m_f) = (ca - 0.5 * width, ca + 0.5 * width, ca - 2.0 + 0.5 * width, ca - 2.0 - 0.5 * width);
        }),
        ("rig: loop width halved", |c| {
            let w = &mut c.rig.wire;
            let d = 0.25 * ((w.a_s + w.a_f) - (w.m_s + w.m_f));
            (w.m_s, w.m_f) = (w.m_s + d, w.m_f + d);
        }),
        ("law: 1 kHz", |c| c.run.rate_hz = 1000.0),
        ("law: gamma 2", |c| c.controller.gamma = 2.0),
        ("law: gamma 200", |c| c.controller.gamma = 200.0),
        ("law: alpha_m 20", |c| c.controller.alpha_m = 20.0),
        ("law: beta the rig calibrates to", |c| {
            // `smactl calibrate` on each rig's 0.347 m/s paper-matched preset (test
            // calibration_on_paper_matched_presets_reproduces_table1_alpha)
            c.controller.beta = if c.rig.model == RigModel::Measured { 3.786 } else { 5.524 };
        }),
        ("law: beta x2", |c| c.controller.beta *= 2.0),
        ("law: KP headroom 20", |c| c.controller.kp.headroom = Some(20.0)),
        ("law: theta_max 1 mm", |c| c.controller.theta_max = 0.001),
    ];
    let only = std::env::args().nth(1);
    println!("{:<38} {:>24}   {:>24}", "fig11, the paper's law", "measured rig", "wide-band rig");
    println!("{:<38} {:>24}   {:>24}", "", "RMS %pp / lag deg / ratio", "RMS %pp / lag deg / ratio");
    for (name, edit) in cases {
        if only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let mut cells = Vec::new();
        for model in [RigModel::Measured, RigModel::WideBand] {
            let mut c = base.clone();
            c.rig.model = model;
            if model == RigModel::WideBand {
                // the wide-band rig's bands, so the kinetics edits act on them
                let (w, _) = c.rig.wire_for(0);
                (c.rig.wire.m_f, c.rig.wire.m_s, c.rig.wire.a_s, c.rig.wire.a_f, c.rig.wire.c_stress) =
                    (w.m_f, w.m_s, w.a_s, w.a_f, w.c_stress);
                c.rig.temperatures = Some(sma_plant::Temperatures::Wire);
            }
            edit(&mut c);
            let r = smactl::sim::run(&c, &mut |_: &smactl::sim::TraceRow| {})?;
            let ch = &r.channels[0];
            cells.push(format!(
                "{:.1} / {:.1} / {:.2}",
                ch.rms_error_pct_pp,
                ch.phase_lag_deg.unwrap_or(f64::NAN),
                ch.amplitude_ratio.unwrap_or(f64::NAN)
            ));
        }
        println!("{name:<38} {:>24}   {:>24}", cells[0], cells[1]);
    }
    Ok(())
}
