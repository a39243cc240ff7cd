//! `smactl matrix`'s parts on a few of its rigs: each wire gets a current from its own
//! calibration (a thin wire in still air is never driven at the supply's 30 A), and on a slow
//! air-cooled rig the default controller now tracks a sine better than the paper's law
//! (before its harmonic learner and integral were bounded by the rig's own rates it was
//! ten times worse there).

use sma_plant::{Medium, Variant};
use sma_settings::config::ControllerMode;
use smactl::matrix;

#[test]
fn each_wire_gets_a_current_from_its_own_calibration() {
    let (thin, cal) = matrix::calibrated(Medium::StillAir, Variant::Paper, 0.254e-3).unwrap();
    // 1.3 x the current that holds the wire at full stroke
    assert!((thin.controller.i_max - 1.3 * cal.u_max.sqrt()).abs() < 1e-9);
    assert!(thin.controller.i_max < 1.0, "a 0.254 mm wire in still air: {:.2} A", thin.controller.i_max);
    let (thick, _) = matrix::calibrated(Medium::Water0415, Variant::Paper, 0.508e-3).unwrap();
    assert!((20.0..=30.0).contains(&thick.controller.i_max), "0.508 mm in water 0.415 m/s: {:.2} A", thick.controller.i_max);
}

#[test]
fn on_a_slow_rig_the_default_controller_tracks_a_sine_better_than_the_papers_law() {
    let (cfg, setup) = matrix::set_up(Medium::VortexAir, Variant::Paper, 0.508e-3).unwrap();
    let refs = matrix::references(setup.bandwidth_hz, setup.alpha);
    let (_, f, sine, dur, from) = refs.iter().find(|r| r.0 == "sine-25").unwrap();
    let paper = matrix::run_cell(&cfg, ControllerMode::Paper, sine, *dur, *from).unwrap().channels[0].rms_error_pct_pp;
    let default = matrix::run_cell(&cfg, ControllerMode::Default, sine, *dur, *from).unwrap().channels[0].rms_error_pct_pp;
    println!("vortex air, sine at {f:.3} Hz: paper {paper:.2} %, default {default:.2} %");
    assert!(default < 0.8 * paper, "vortex air at {f:.3} Hz: default {default:.2} % against the paper's {paper:.2} %");
}
