//! The safety drills a lab runs before it powers a real wire, run as a user runs them
//! (`smactl drill NAME --medium M --json F`, the whole realtime pipeline): a controller that
//! reports a 20 C wire while it commands i_max is stopped by supply-proc's own thermal model
//! in still air and in water, with the rig's true wire within 5 K of the limit; a second
//! process cannot publish commands for channels a controller owns.

use serde_json::Value;
use sma_tests::{bin, Isolated};
use std::process::Command;

fn drill(name: &str, medium: &str, tag: &str) -> Value {
    let _serial = sma_tests::serial();
    let iso = Isolated::new(tag);
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("drill.json");
    let out = Command::new(bin("smactl")).args(["drill", name, "--medium", medium, "--json"]).arg(&json).args(iso.args()).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("{text}");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap_or_else(|e| panic!("no report ({e}):\n{text}")))
        .unwrap_or_else(|e| panic!("{e}:\n{text}"));
    assert_eq!(out.status.success(), v["passed"] == true, "the exit status follows the verdict:\n{text}");
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
    v
}

fn lying_controller_is_stopped_by_the_thermal_guard(medium: &str, tag: &str) {
    let v = drill("lying-controller", medium, tag);
    assert_eq!(v["drill"], "lying-controller");
    assert_eq!(v["medium"], medium);
    assert_eq!(v["tripped"], true, "{v}");
    assert_eq!(v["first_fault"], "wire hot (thermal model)", "the independent guard acts first: {v}");
    let (t, limit) = (v["true_t_max_c"].as_f64().unwrap(), v["t_wire_max_c"].as_f64().unwrap());
    assert!(t <= limit + 5.0, "the true wire reached {t:.1} C, limit {limit} C: {v}");
    // the wire was heating at i_max when the guard stopped it: it got hotter than in the
    // normal running before the lie (about 80 C in both media)
    assert!(t > 85.0, "{v}");
    assert!(v["ticks_to_zero"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(v["passed"], true, "{v}");
}

#[test]
fn a_lying_controller_in_still_air_is_stopped_by_supply_procs_own_thermal_model() {
    lying_controller_is_stopped_by_the_thermal_guard("still-air", "lie_air");
}

#[test]
fn a_lying_controller_in_water_is_stopped_by_supply_procs_own_thermal_model() {
    lying_controller_is_stopped_by_the_thermal_guard("water-0.415", "lie_water");
}

#[test]
fn a_second_process_cannot_publish_commands_for_owned_channels() {
    let v = drill("rogue-publisher", "water-0.415", "rogue");
    assert_eq!(v["passed"], true, "{v}");
    assert_eq!(v["tripped"], false, "nothing had to trip: {v}");
    assert!(v["why"].as_str().unwrap().contains("could not publish"), "{v}");
}
