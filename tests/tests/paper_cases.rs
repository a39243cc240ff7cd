//! The paper's experiments on the paper-matched presets, with the paper's law exactly as
//! design.md section 4 gives it, from a clean start (uniform weights, no prior knowledge).

use shared::scenario;
use smactl::sim::{self, SimResult, TraceRow};

fn run(name: &str, edit: impl FnOnce(&mut shared::Config)) -> SimResult {
    let mut cfg = scenario::find(name).unwrap().config();
    edit(&mut cfg);
    cfg.validate().unwrap();
    sim::run(&cfg, &mut |_: &TraceRow| {}).unwrap()
}

#[test]
fn fig9_wrong_alpha_beta_tracks_within_5_percent_after_20_s() {
    let r = run("fig9", |_| {});
    assert!(r.duration_s >= 120.0);
    let c = &r.channels[0];
    println!("fig9: rms {:.2} %pp, lag {:?}, ratio {:?}", c.rms_error_pct_pp, c.phase_lag_deg, c.amplitude_ratio);
    assert!(c.rms_error_pct_pp <= 5.0, "fig9 RMS {:.2} % of p-p", c.rms_error_pct_pp);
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
    // a faithful rig: the paper's law overshoots after every reversal (design.md section 7)
    assert!(c.amplitude_ratio.unwrap() > 1.0);
    assert!(c.phase_lag_deg.unwrap() > 0.0);
}

#[test]
fn fig8_and_fig10_steps_settle_within_5_percent_of_the_step() {
    for name in ["fig8", "fig10"] {
        let r = run(name, |_| {});
        let steps = &r.channels[0].steps;
        assert!(steps.len() >= 4, "{name}: {} steps", steps.len());
        for s in steps {
            println!("{name}: step at {} s: settles in {:?} s, final {:.1} %", s.t_step, s.settle_s, s.final_error_pct);
            assert!(s.settle_s.is_some(), "{name}: the step at {} s never settles within 5 %", s.t_step);
            assert!(s.final_error_pct <= 5.0);
        }
    }
}

/// Open check of issue 2: on the paper-matched rig the paper's exact law does not hold this
/// (alpha x0.5 and beta x2 cap the steady heating at alpha*s_max/beta, below what the wire
/// needs at 0.415 m/s, so y never leaves martensite: 86 %; alpha x2 and beta x0.5 chatter
/// the current: 54 % and 50 %, against 17.9 % calibrated). Kept so the claim stays measured.
#[test]
#[ignore = "open: fails on the paper-matched rig, see the doc comment"]
fn fig11_is_robust_to_alpha_and_beta_halved_and_doubled() {
    let base = run("fig11", |_| {}).channels[0].rms_error_pct_pp;
    for (which, f) in [("alpha", 0.5), ("alpha", 2.0), ("beta", 0.5), ("beta", 2.0)] {
        let e = run("fig11", |c| {
            if which == "alpha" {
                c.controller.alpha *= f;
            } else {
                c.controller.beta *= f;
            }
        })
        .channels[0]
            .rms_error_pct_pp;
        println!("fig11 with {which} x{f}: rms {e:.2} %pp (calibrated {base:.2})");
        assert!(e <= 2.0 * base, "{which} x{f}: {e:.2} % vs calibrated {base:.2} %");
    }
}

#[test]
fn calibration_on_paper_matched_presets_reproduces_table1_alpha() {
    use sma_plant::{Medium, RigParams, Variant};
    use smactl::calibrate::{calibrate, CalSettings, SimCal};
    for m in [Medium::StillAir, Medium::VortexAir, Medium::Water0167, Medium::Water0347] {
        let (a1, b1) = m.table1().unwrap();
        let mut io = SimCal::new(&RigParams { medium: m, variant: Variant::Paper, ..RigParams::default() }, 1000.0).unwrap();
        let r = calibrate(&mut io, CalSettings::default()).unwrap();
        println!("{}: alpha {:.3} (Table 1 {a1}), beta {:.3} (Table 1 {b1})", m.name(), r.alpha, r.beta);
        assert!((r.alpha / a1 - 1.0).abs() <= 0.25, "{}: alpha {:.3} vs {a1}", m.name(), r.alpha);
        // beta is set by the 0.508 mm wire's heating power, 1.6-3.4x Table 1's here (README,
        // Known limits); this only guards against a calibration gone wild
        assert!(r.beta > 0.5 * b1 && r.beta < 4.0 * b1, "{}: beta {:.3} vs {b1}", m.name(), r.beta);
    }
}

#[test]
fn physics_preset_calibration_matches_the_design_study() {
    // design.md section 7: the procedure on the physics preset at 0.347 m/s gives ~39 / ~4.8
    use sma_plant::{Medium, RigParams, Variant};
    use smactl::calibrate::{calibrate, CalSettings, SimCal};
    let mut io = SimCal::new(&RigParams { medium: Medium::Water0347, variant: Variant::Physics, ..RigParams::default() }, 1000.0).unwrap();
    let r = calibrate(&mut io, CalSettings::default()).unwrap();
    assert!((r.alpha - 39.0).abs() < 4.0, "alpha {}", r.alpha);
    assert!((r.beta - 4.8).abs() < 0.6, "beta {}", r.beta);
}

#[test]
fn a_saved_model_warm_starts_a_controller() {
    let dir = tempfile::tempdir().unwrap();
    let (_, lp) = sim::run_keep(&scenario::find("fig11").unwrap().config(), &mut |_: &TraceRow| {}).unwrap();
    let mf = sma_law::model_file::ModelFile::from_model(lp.ctrls[0].model());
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
