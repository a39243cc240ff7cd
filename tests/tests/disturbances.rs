//! The default controller, tuned on the calm rig, through the disturbances a lab sees while
//! it runs (the rig's `[[rig.event]]`s): the water tunnel's flow dropping and coming back,
//! the water warming, a heavier load, a wire batch with shifted transformation temperatures.
//! Each on a 1 Hz sine in water at 1 kHz: five to ten seconds after the event the RMS error
//! (that 5 s window) is within 1.5x the settled error of the new condition, nothing trips,
//! and the current does not chatter (RMS tick-to-tick change under 1 A).

use sma_plant::{Medium, RigEvent};
use sma_settings::config::ControllerMode;
use sma_settings::Config;
use smactl::{sim, sweep};

const AT: f64 = 20.0;

fn base() -> Config {
    let a = sweep::SweepArgs::default();
    let mut c = sweep::base_config(&a, ControllerMode::Default);
    let (_, comp, _) = smactl::tune::tune_sim(&c).unwrap();
    c.controller.comp = sma_settings::controller::CompConfig::all_of(&comp);
    sweep::sine(&mut c, a.offset_m, a.amplitude_m, 1.0, 40.0, 5.0);
    c
}

/// RMS % of p-p, RMS current step (A), guard tripped, over [from, to] with `events`.
fn run(c: &Config, events: &[RigEvent], from: f64, to: f64) -> (f64, f64, bool) {
    let mut c = c.clone();
    c.rig.event = events.to_vec();
    c.run.duration_s = to;
    c.run.score_from_s = from;
    let r = sim::run(&c, &mut |_: &sim::TraceRow| {}).unwrap();
    let ch = &r.channels[0];
    (ch.rms_error_pct_pp, ch.rms_current_step_a, r.thermal_guard.is_some_and(|g| g.trip.is_some()))
}

#[test]
fn the_tuned_default_recovers_from_each_disturbance_within_ten_seconds() {
    let c = base();
    let ev = |at_s: f64| RigEvent { at_s, ..RigEvent::default() };
    let slow = RigEvent { medium: Some(Medium::Water0167), ..ev(AT) };
    let back = RigEvent { medium: Some(Medium::Water0415), ..ev(2.0 * AT) };
    let cases: Vec<(&str, Vec<RigEvent>, f64, Vec<RigEvent>)> = vec![
        // (name, events of the run, the one scored, events that make its new condition from
        // the start)
        ("flow 0.415 -> 0.167 m/s", vec![slow], AT, vec![RigEvent { at_s: 0.0, ..slow }]),
        ("flow 0.167 -> 0.415 m/s", vec![slow, back], 2.0 * AT, vec![]),
        (
            "t_inf +10 K",
            vec![RigEvent { t_inf: Some(c.rig.t_inf + 10.0), ..ev(AT) }],
            AT,
            vec![RigEvent { t_inf: Some(c.rig.t_inf + 10.0), ..ev(0.0) }],
        ),
        ("preload x1.2", vec![RigEvent { preload_scale: Some(1.2), ..ev(AT) }], AT, vec![RigEvent { preload_scale: Some(1.2), ..ev(0.0) }]),
        ("temps +5 K", vec![RigEvent { temps_shift_k: Some(5.0), ..ev(AT) }], AT, vec![RigEvent { temps_shift_k: Some(5.0), ..ev(0.0) }]),
    ];
    let mut failed = Vec::new();
    for (name, events, at, settled) in cases {
        let (after, di, tripped) = run(&c, &events, at + 5.0, at + 10.0);
        let (settled_rms, _, settled_trip) = run(&c, &settled, 35.0, 40.0);
        let ok = after <= 1.5 * settled_rms && !tripped && !settled_trip && di < 1.0;
        eprintln!(
            "{name:<24} 5-10 s after: {after:.2} %  settled: {settled_rms:.2} %  ratio {:.2}  dI rms {di:.3} A  trip {tripped}  {}",
            after / settled_rms,
            if ok { "ok" } else { "FAIL" }
        );
        if !ok {
            failed.push(name);
        }
    }
    assert!(failed.is_empty(), "not recovered: {failed:?}");
}
