//! The paper's experiments on the paper-matched presets, with the paper's law exactly as
//! docs/design.md section 4 gives it, from a clean start (uniform weights, no prior knowledge).

use sma_settings::scenario;
use smactl::sim::{self, SimResult, TraceRow};

fn run(name: &str, edit: impl FnOnce(&mut sma_settings::Config)) -> SimResult {
    let mut cfg = scenario::find(name).unwrap().config();
    edit(&mut cfg);
    cfg.validate().unwrap();
    sim::run(&cfg, &mut |_: &TraceRow| {}).unwrap()
}

/// Both rigs (docs/plant.md section 0): the paper's cases must hold on each.
const MODELS: [sma_plant::RigModel; 2] = [sma_plant::RigModel::WideBand, sma_plant::RigModel::Measured];

#[test]
fn fig9_wrong_alpha_beta_tracks_within_5_percent_after_20_s() {
    for model in MODELS {
        let r = run("fig9", |c| c.rig.model = model);
        assert!(r.duration_s >= 120.0);
        let c = &r.channels[0];
        println!("fig9 {model:?}: rms {:.2} %pp, lag {:?}, ratio {:?}", c.rms_error_pct_pp, c.phase_lag_deg, c.amplitude_ratio);
        assert!(c.rms_error_pct_pp <= 5.0, "fig9 on {model:?}: RMS {:.2} % of p-p", c.rms_error_pct_pp);
    }
}

#[test]
fn fig11_2hz_in_water_tracks_within_25_percent_over_the_last_10_s() {
    let r = run("fig11", |_| {});
    let c = &r.channels[0];
    println!(
        "fig11: rms {:.2} %pp, lag {:.1} deg, ratio {:.3}, max {:.1} A",
        c.rms_error_pct_pp,
        c.phase_lag_deg.unwrap(),
        c.amplitude_ratio.unwrap(),
        c.max_current_a
    );
    assert_eq!(r.duration_s, 35.0);
    assert_eq!(r.score_from_s, 25.0);
    assert_eq!(r.rate_hz, 100.0);
    assert!(c.rms_error_pct_pp <= 25.0, "fig11 RMS {:.2} % of p-p", c.rms_error_pct_pp);
    // the rig as it stands: the paper's law overshoots after every reversal and lags
    // (docs/controller.md; whether NiTi does this is the rig-fidelity question)
    assert!(c.amplitude_ratio.unwrap() > 1.0);
    assert!(c.phase_lag_deg.unwrap() > 0.0);
}

/// The rig-fidelity work (docs/plant.md sections 0 and 10): on the measured rig (overlapping
/// bands with return-point memory, the HP supply's structure) the paper's law overshoots less
/// than on the wide-band one (1.37 against 1.72) and lags by what the paper blames on the
/// supply (10-45 deg); it does not reach the paper's "follows the reference except for the
/// phase lag" (ratio 0.85-1.2).
#[test]
fn on_the_measured_rig_the_paper_law_overshoots_less_and_lags_as_the_paper_says() {
    let wide = run("fig11", |c| c.rig.model = sma_plant::RigModel::WideBand);
    let measured = run("fig11", |c| c.rig.model = sma_plant::RigModel::Measured);
    let (w, m) = (&wide.channels[0], &measured.channels[0]);
    let (rw, rm) = (w.amplitude_ratio.unwrap(), m.amplitude_ratio.unwrap());
    let lag = m.phase_lag_deg.unwrap();
    println!(
        "fig11 wide-band: rms {:.2} %, ratio {rw:.3}; measured: rms {:.2} %, ratio {rm:.3}, lag {lag:.1} deg",
        w.rms_error_pct_pp, m.rms_error_pct_pp
    );
    assert!(rm < rw - 0.2, "ratio {rm:.3} on the measured rig vs {rw:.3}");
    assert!((10.0..=45.0).contains(&lag), "lag {lag:.1} deg");
    assert!(m.rms_error_pct_pp < w.rms_error_pct_pp);
}

#[test]
fn fig8_and_fig10_steps_settle_within_5_percent_of_the_step() {
    // docs/controller.md gives 3.2-4.0 s (fig8) and 0.6-6.9 s (fig10) on the wide-band rig,
    // 1.2-2.8 s and 0.6-2.9 s on the measured one; the rig is seeded, so these hold to the
    // step, with a margin for a change in the last digit of the law
    for model in MODELS {
        for (name, settle_max_s) in [("fig8", 4.5), ("fig10", 7.5)] {
            let r = run(name, |c| c.rig.model = model);
            let steps = &r.channels[0].steps;
            assert!(steps.len() >= 4, "{name}: {} steps", steps.len());
            for s in steps {
                println!("{name} {model:?}: step at {} s: settles in {:?} s, final {:.1} %", s.t_step, s.settle_s, s.final_error_pct);
                let settle =
                    s.settle_s.unwrap_or_else(|| panic!("{name} on {model:?}: the step at {} s never settles within 5 %", s.t_step));
                assert!(
                    settle <= settle_max_s,
                    "{name} on {model:?}: the step at {} s settles in {settle:.2} s (documented at most {settle_max_s})",
                    s.t_step
                );
                assert!(s.final_error_pct <= 5.0);
            }
        }
    }
}

/// Open check of issue 2, for the paper's exact law: it does not hold on the paper-matched rig.
/// At steady state the law heats at `u = alpha*T_r/beta`, and the inverse clamps `T_r` to
/// `s_max`, so it can never heat harder than `alpha*s_max/beta`: 267 A^2 with alpha x0.5 or
/// beta x2, below the 310-324 A^2 at which this wire starts to contract in 0.415 m/s water
/// (held 400 s: no stroke at 17.6 A, 0.2 mm at 18.0 A, full at 19.1 A; the `fall_probe`
/// example), so y never leaves martensite (86 %). On Table 1's own figures (533 A^2 for
/// full stroke at 0.347 m/s) the ceiling would be half the full-stroke power as well.
/// alpha x2 and beta x0.5 double the loop gain at 100 Hz beside the supply's 24.5 ms lag
/// and chatter the current: 54 % and 50 %, against 17.9 % calibrated.
/// The product's answer is the next test. Kept so the claim stays measured.
#[test]
#[ignore = "open: fails on the paper-matched rig, see the doc comment"]
fn fig11_is_robust_to_alpha_and_beta_halved_and_doubled() {
    let (base, cases) = misset_alpha_beta("fig11", |_| {});
    for (which, f, e) in cases {
        assert!(e <= 2.0 * base, "{which} x{f}: {e:.2} % vs calibrated {base:.2} %");
    }
}

/// fig11 after `setup`, calibrated and with alpha and beta each halved and doubled: the
/// calibrated RMS (% of p-p) and each mis-set case as (parameter, factor, RMS).
fn misset_alpha_beta(label: &str, setup: impl Fn(&mut sma_settings::Config)) -> (f64, [(&'static str, f64, f64); 4]) {
    let base = run("fig11", &setup).channels[0].rms_error_pct_pp;
    println!("{label}: rms {base:.2} %pp calibrated");
    let cases = [("alpha", 0.5), ("alpha", 2.0), ("beta", 0.5), ("beta", 2.0)].map(|(which, f)| {
        let e = run("fig11", |c| {
            setup(c);
            if which == "alpha" {
                c.controller.alpha *= f;
            } else {
                c.controller.beta *= f;
            }
        })
        .channels[0]
            .rms_error_pct_pp;
        println!("{label} with {which} x{f}: rms {e:.2} %pp (calibrated {base:.2})");
        (which, f, e)
    });
    (base, cases)
}

/// The robustness the paper claims, delivered by the product's default controller
/// (compensation on, the KP grid 20 model units above s_max: `controller.kp.headroom`), at
/// 1 kHz and at the paper's own 100 Hz: the fig11 case with alpha and beta each halved and
/// doubled tracks within twice its calibrated error. Without the headroom alpha x0.5 and
/// beta x2 fail at 1 kHz as the paper's law does (71 % and 64 % against 4.4 %); without the
/// displacement feedback's delay scaling (`Compensation::feedback_gains_at`) the default
/// controller limit-cycles at 100 Hz even calibrated (119 %).
#[test]
fn the_default_controller_tracks_fig11_with_alpha_and_beta_halved_and_doubled() {
    let wide = |c: &mut sma_settings::Config| c.rig.model = sma_plant::RigModel::WideBand;
    for rate in [1000.0, 100.0] {
        let (base, cases) = misset_alpha_beta(&format!("fig11 wide-band, default controller at {rate} Hz"), |c| {
            wide(c);
            c.controller.mode = sma_settings::config::ControllerMode::Default;
            c.run.rate_hz = rate;
        });
        // better than the paper's law (17.9 % at 100 Hz)
        assert!(base <= 10.0, "{rate} Hz calibrated {base:.2} %");
        for (which, f, e) in cases {
            assert!(e <= 2.0 * base, "{rate} Hz, {which} x{f}: {e:.2} % vs calibrated {base:.2} %");
        }
    }
    // the headroom is what holds the halved alpha: without it the wire stays short of the
    // reference
    let capped = run("fig11", |c| {
        wide(c);
        c.controller.mode = sma_settings::config::ControllerMode::Default;
        c.run.rate_hz = 1000.0;
        c.controller.kp.headroom = Some(0.0);
        c.controller.alpha *= 0.5;
    })
    .channels[0]
        .rms_error_pct_pp;
    println!("fig11 wide-band, default controller, no headroom, alpha x0.5: rms {capped:.2} %pp");
    assert!(capped > 40.0, "no headroom, alpha x0.5: {capped:.2} %");
}

/// The same claim re-measured on the measured rig (docs/controller.md, the two rigs): there
/// the default controller's calibrated error is a third of the wide-band one's, and the
/// mis-set cases do not stay within twice it (beta x2: 14 % against 1.6 %; the gains and the
/// headroom were set on the wide-band rig, the controller issue's tuning). What holds: in
/// every mis-set case it beats the paper's law with the same mis-set alpha or beta.
#[test]
fn on_the_measured_rig_the_default_controller_beats_the_paper_law_in_every_misset_case() {
    let (base, cases) = misset_alpha_beta("fig11 measured, default controller at 1000 Hz", |c| {
        c.controller.mode = sma_settings::config::ControllerMode::Default;
        c.run.rate_hz = 1000.0;
    });
    let (paper_base, paper) = misset_alpha_beta("fig11 measured, the paper's law at 100 Hz", |_| {});
    assert!(base < paper_base, "calibrated {base:.2} % vs the paper's law {paper_base:.2} %");
    for ((which, f, e), (_, _, p)) in cases.into_iter().zip(paper) {
        assert!(e < p, "{which} x{f}: default {e:.2} % vs the paper's law {p:.2} %");
    }
}

#[test]
fn calibration_on_paper_matched_presets_reproduces_table1_alpha() {
    use sma_plant::{Medium, RigParams, Variant};
    use smactl::calibrate::{calibrate, CalSettings, SimCal};
    for (model, m) in
        MODELS.into_iter().flat_map(|model| [Medium::StillAir, Medium::VortexAir, Medium::Water0167, Medium::Water0347].map(|m| (model, m)))
    {
        let (a1, b1) = m.table1().unwrap();
        let mut io = SimCal::new(&RigParams { medium: m, variant: Variant::Paper, model, ..RigParams::default() }, 1000.0).unwrap();
        let r = calibrate(&mut io, CalSettings::default()).unwrap();
        println!("{model:?} {}: alpha {:.3} (Table 1 {a1}), beta {:.3} (Table 1 {b1})", m.name(), r.alpha, r.beta);
        assert!((r.alpha / a1 - 1.0).abs() <= 0.05, "{model:?} {}: alpha {:.3} vs {a1}", m.name(), r.alpha);
        // beta is set by the 0.508 mm wire's heating power, 1.6-3.4x Table 1's on the wide-band
        // rig and 1.1-2.4x on the measured one (docs/controller.md, calibration); this only
        // guards against a calibration gone wild
        assert!(r.beta > 0.5 * b1 && r.beta < 4.0 * b1, "{}: beta {:.3} vs {b1}", m.name(), r.beta);
    }
}

#[test]
fn physics_preset_calibration_matches_the_design_study() {
    // an independent simulation of the same design (a Python model of the rig) read about
    // 39 / 4.8 with the same procedure on the physics preset at 0.347 m/s
    use sma_plant::{Medium, RigParams, Variant};
    use smactl::calibrate::{calibrate, CalSettings, SimCal};
    // (the design study simulated the wide-band rig)
    let p =
        RigParams { medium: Medium::Water0347, variant: Variant::Physics, model: sma_plant::RigModel::WideBand, ..RigParams::default() };
    let mut io = SimCal::new(&p, 1000.0).unwrap();
    let r = calibrate(&mut io, CalSettings::default()).unwrap();
    assert!((r.alpha - 39.0).abs() < 4.0, "alpha {}", r.alpha);
    assert!((r.beta - 4.8).abs() < 0.6, "beta {}", r.beta);
}

#[test]
fn a_saved_model_warm_starts_a_controller() {
    let dir = tempfile::tempdir().unwrap();
    let (_, lp) = sim::run_keep(&scenario::find("fig11").unwrap().config(), &mut |_: &TraceRow| {}).unwrap();
    let mf = sma_law::model_file::ModelFile::from_model(lp.bank.controller(0).model());
    let path = dir.path().join("model.json");
    std::fs::write(&path, serde_json::to_string(&mf).unwrap()).unwrap();
    let cold = run("fig11", |c| c.run.score_from_s = 0.0).channels[0].rms_error_pct_pp;
    let warm = run("fig11", |c| {
        c.run.score_from_s = 0.0;
        c.controller.kp.model = Some(path.clone());
    })
    .channels[0]
        .rms_error_pct_pp;
    println!("fig11 whole-run rms: cold {cold:.2} %, warm {warm:.2} %");
    assert!(warm < cold, "warm start {warm:.2} % should beat a clean start {cold:.2} %");
}

/// The independent thermal guard (docs/safety.md), as supply-proc runs it, in simulated
/// time: it never trips in the paper's cases or fish-wave, and a controller that holds
/// i_max (an unreachable reference) is cut before the rig's true wire temperature passes
/// `safety.t_wire_max_c` + 5 K, in every medium at the paper's 100 Hz and at 1 kHz. (30 A
/// held in water at 0.347 m/s and above settles at 108-115 C: there the guard lets it.)
#[test]
fn the_thermal_guard_stays_quiet_in_normal_running_and_cuts_a_wire_held_at_i_max() {
    for name in ["fig8", "fig9", "fig10", "fig11", "fish-wave"] {
        let r = run(name, |_| {});
        let g = r.thermal_guard.expect("the guard runs by default");
        println!("{name}: hottest modelled wire {:.1} C", g.peak_c);
        assert!(g.trip.is_none(), "{name}: the guard tripped: {:?}", g.trip);
    }
    for medium in sma_plant::Medium::ALL {
        for rate in [100.0, 1000.0] {
            let r = run("fig11", |c| {
                c.reference = sma_settings::config::ReferenceConfig::Constant { value: 40.0, units: sma_settings::config::Units::Mm };
                c.rig.medium = medium;
                c.run.rate_hz = rate;
                c.run.duration_s = 5.0;
                c.run.score_from_s = 0.0;
            });
            let g = r.thermal_guard.unwrap();
            let t_true = r.channels[0].max_true_temp_c;
            println!("{} at {rate} Hz, i_max held: true max {t_true:.1} C, guard {:?}", medium.name(), g.trip);
            assert!(t_true <= g.t_wire_max_c + 5.0, "{} at {rate} Hz: the wire reached {t_true:.1} C", medium.name());
            assert_eq!(r.channels[0].max_current_a, 30.0, "the controller did command i_max");
        }
    }
}
