//! Safety of the command path: whatever a controller (or an impostor) publishes, supply-proc
//! never lets a bad command reach an output.

use sma_ipc::{self as ipc, names, In, Out};
use sma_tests::{bin, Isolated};
use sma_wire::{SimDac, SupplyCmd};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn a_rogue_publisher_never_reaches_the_outputs() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("rogue");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sma_settings::scenario::find("fig11").unwrap().config();
    cfg.run.channels = 4;
    cfg.pipeline.ctrl_instances = vec![[0, 2], [2, 4]];
    cfg.pipeline.logger = false;
    cfg.controller.i_max = 20.0;
    cfg.run.clock = sma_settings::config::ClockMode::Realtime;
    cfg.ipc = iso.ipc();
    let p = dir.path().join("rogue.toml");
    std::fs::write(&p, cfg.to_toml()).unwrap();
    let summary = dir.path().join("supply.json");
    let mut supply = Command::new(bin("supply-proc"))
        .arg("--config")
        .arg(&p)
        .arg("--summary")
        .arg(&summary)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // act as both controller instances, and as an impostor
    let node = ipc::node(&cfg.ipc, "rogue").unwrap();
    let out = Out::<SupplyCmd>::open(&node, &cfg.ipc.service(names::SUPPLY_CMD), 2).unwrap();
    let dac = In::<SimDac>::open(&node, &cfg.ipc.service(names::SIM_DAC), 1).unwrap();
    let t = Instant::now();
    while out.subscribers() < 1 && t.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(10));
    }
    out.update_connections();
    std::thread::sleep(Duration::from_millis(50));
    let bad = [f64::NAN, -5.0, 1e9, f64::INFINITY, 12.0, f64::NEG_INFINITY, 25.0, -0.0];
    let mut seen_max = 0.0f64;
    let mut dacs = 0;
    let mut d = SimDac::zeroed();
    for k in 0..200u64 {
        for inst in 0..2u32 {
            let mut c = SupplyCmd::zeroed();
            c.seq = k;
            c.instance = inst;
            c.ch_begin = 2 * inst;
            c.ch_end = 2 * inst + 2;
            for ch in 0..4 {
                c.i_cmd_a[ch] = bad[(k as usize + ch) % bad.len()];
            }
            out.send(&c).unwrap();
        }
        // an impostor claiming every channel as instance 0
        let mut c = SupplyCmd::zeroed();
        c.seq = k;
        c.instance = 0;
        c.ch_end = 4;
        c.i_cmd_a = [29.0; 64];
        out.send(&c).unwrap();
        // and one claiming an instance that does not exist
        c.instance = 7;
        out.send(&c).unwrap();
        std::thread::sleep(Duration::from_micros(500));
        while dac.take(&mut d).unwrap() {
            dacs += 1;
            for ch in 0..4 {
                let amps = d.v_prog[ch] / cfg.rig.supply.volts_per_amp;
                assert!(amps.is_finite() && (0.0..=20.0 + 1e-9).contains(&amps), "tick {k} channel {ch}: {amps} A reached the output");
                seen_max = seen_max.max(amps);
            }
        }
    }
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(supply.id() as i32), nix::sys::signal::Signal::SIGTERM).unwrap();
    let st = supply.wait().unwrap();
    assert!(st.success());
    let mut log = String::new();
    std::io::Read::read_to_string(supply.stderr.as_mut().unwrap(), &mut log).unwrap();
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    println!("{dacs} outputs written, max {seen_max} A; {s}");
    assert!(dacs >= 150, "supply-proc wrote {dacs} outputs");
    assert!(seen_max > 0.0 && seen_max <= 20.0, "valid commands pass, clamped: {seen_max}");
    assert!(s["rejected_nonfinite"].as_u64().unwrap() > 0);
    assert!(s["clamped_negative"].as_u64().unwrap() > 0);
    assert!(s["clamped_above_i_max"].as_u64().unwrap() > 0);
    assert!(s["rejected_wrong_owner"].as_u64().unwrap() >= 200, "impostors counted: {}", s["rejected_wrong_owner"]);
    assert!(log.contains("rejected a command from instance"), "logged: {log}");
    assert_eq!(s["incomplete_ticks"].as_u64(), Some(0), "every tick had both instances' commands");
}

/// fig11 through the pipeline with a guard limit the run crosses: the guard trips once,
/// latches, and every later output is 0 A (lockstep, so the tick of the trip is exact).
fn guarded_run(tag: &str, edit: impl Fn(&mut sma_settings::Config)) -> (serde_json::Value, Vec<f64>) {
    let _serial = sma_tests::serial();
    let iso = Isolated::new(tag);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sma_settings::scenario::find("fig11").unwrap().config();
    cfg.pipeline.logger = false;
    edit(&mut cfg);
    let p = dir.path().join("guard.toml");
    std::fs::write(&p, cfg.to_toml()).unwrap();
    let dump = dir.path().join("cmds.bin");
    let json = dir.path().join("up.json");
    let out = Command::new(bin("smactl"))
        .args(["up", "--config"])
        .arg(&p)
        .arg("--dump-commands")
        .arg(&dump)
        .arg("--json")
        .arg(&json)
        .args(iso.args())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let amps: Vec<f64> = std::fs::read(&dump).unwrap().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect();
    (v["processes"]["supply"].clone(), amps)
}

#[test]
fn the_over_temperature_guard_latches_zero_amps() {
    let (sup, amps) = guarded_run("overtemp", |c| c.safety.t_hat_max_c = 35.0);
    assert_eq!(sup["over_temp_trips"].as_u64(), Some(1), "{sup}");
    assert_eq!(sup["fault"].as_u64(), Some(sma_wire::Fault::OverTemp.bit() as u64), "latched to the end: {sup}");
    let first_zero_run = amps.iter().position(|a| *a > 0.0).expect("current flowed before the trip");
    let trip = amps[first_zero_run..].iter().position(|a| *a == 0.0).unwrap() + first_zero_run;
    assert!(trip < 3000, "fig11's estimate passes 35 C early (trip at tick {trip})");
    assert!(amps[trip..].iter().all(|a| *a == 0.0), "every output after the trip is 0 A");
}

#[test]
fn the_stroke_guard_latches_zero_amps() {
    let (sup, amps) = guarded_run("stroke", |c| c.safety.y_max_m = 0.008);
    assert_eq!(sup["stroke_trips"].as_u64(), Some(1), "{sup}");
    assert_eq!(sup["fault"].as_u64(), Some(sma_wire::Fault::Stroke.bit() as u64), "{sup}");
    let last_on = amps.iter().rposition(|a| *a > 0.0).unwrap();
    assert!(last_on < 1000, "no current after the trip near the start (last nonzero at tick {last_on})");
}

/// A controller that keeps commanding i_max while its estimate says the wire is cool (here:
/// an unreachable reference, and estimate and stroke limits it never reaches): the other
/// guards never trip, supply-proc's own wire model does, within a tenth of a second in
/// still air.
fn lying_controller(c: &mut sma_settings::Config) {
    c.reference = sma_settings::config::ReferenceConfig::Constant { value: 40.0, units: sma_settings::config::Units::Mm };
    c.rig.medium = sma_plant::Medium::StillAir;
    c.safety.t_hat_max_c = 1000.0;
    // the wire contracts fully: keep the stroke guard out of it too
    c.safety.y_max_m = 0.05;
}

#[test]
fn the_independent_thermal_guard_stops_a_controller_that_heats_a_wire_it_reports_cool() {
    let (sup, amps) = guarded_run("wirehot", |c| {
        lying_controller(c);
        c.run.duration_s = 5.0;
        c.run.score_from_s = 0.0;
    });
    assert_eq!(sup["over_temp_trips"].as_u64(), Some(0), "{sup}");
    assert_eq!(sup["wire_hot_trips"].as_u64(), Some(1), "{sup}");
    assert_eq!(sup["fault"].as_u64(), Some(sma_wire::Fault::WireHot.bit() as u64), "latched to the end: {sup}");
    let last_on = amps.iter().rposition(|a| *a > 0.0).expect("current flowed before the trip");
    assert!(last_on < 10, "30 A in still air reaches the limit within 0.1 s (last nonzero output at tick {last_on})");
    assert!(sup["wire_model_peak_c"].as_f64().unwrap() > sup["t_wire_max_c"].as_f64().unwrap());
}
