//! The multi-process pipeline: bit-exactness against the in-process simulation, safe
//! shutdown, clear failures, no allocation of our own in the tick loops, realtime gaps.

use serde_json::Value;
use sma_tests::{bin, Isolated};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn smactl(args: &[&str], iso: &Isolated) -> (std::process::Output, Value) {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("up.json");
    let out = Command::new(bin("smactl")).args(args).args(iso.args()).arg("--json").arg(&json).output().unwrap();
    let v = std::fs::read_to_string(&json).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or(Value::Null);
    (out, v)
}

/// fish-wave over two controller instances for 3 s, with disturbances from 1 s on: the
/// tunnel slows and warms, then the load, the alloy and the sensor's mount change. daq-proc
/// steps half the rig's wires on its helper thread (`smactl sim` ignores `[rt]`), which
/// must change no bit of what the pipeline commands.
fn two_instance_fish_wave(dir: &std::path::Path) -> std::path::PathBuf {
    use sma_plant::rig::RigEvent;
    let mut cfg = sma_settings::scenario::find("fish-wave").unwrap().config();
    cfg.pipeline.ctrl_instances = vec![[0, 32], [32, 64]];
    cfg.run.duration_s = 3.0;
    cfg.run.score_from_s = 1.0;
    cfg.rt.daq_rig_helper_cpus = vec![0];
    cfg.rig.event = vec![
        RigEvent { at_s: 1.0, medium: Some(sma_plant::Medium::Water0167), t_inf: Some(25.0), ..RigEvent::default() },
        RigEvent { at_s: 2.0, preload_scale: Some(1.2), temps_shift_k: Some(3.0), y_offset_m: Some(0.2e-3), ..RigEvent::default() },
    ];
    let p = dir.join("fish2.toml");
    std::fs::write(&p, cfg.to_toml()).unwrap();
    p
}

fn sim_commands(args: &[&str]) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("sim.bin");
    let out = Command::new(bin("smactl")).arg("sim").args(args).arg("--dump-commands").arg(&f).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::read(&f).unwrap()
}

fn up_commands(args: &[&str], iso: &Isolated) -> (Vec<u8>, Value) {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("up.bin");
    let f_s = f.display().to_string();
    let mut a = vec!["up"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--dump-commands", &f_s]);
    let (out, v) = smactl(&a, iso);
    assert!(out.status.success(), "smactl up failed:\n{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (std::fs::read(&f).unwrap(), v)
}

#[test]
fn lockstep_fig11_reproduces_the_in_process_simulation_bit_for_bit() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("bx11");
    let a = sim_commands(&["--scenario", "fig11"]);
    let (b, v) = up_commands(&["--scenario", "fig11"], &iso);
    assert_eq!(a.len(), 3500 * 8);
    assert!(a == b, "supply commands differ between smactl sim and the pipeline");
    // and every service accounted for
    for s in v["processes"]["logger"]["services"].as_array().unwrap().iter().take(5) {
        assert_eq!(s["gaps"].as_u64(), Some(0), "{s}");
    }
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
}

#[test]
fn lockstep_fish_wave_with_two_controllers_reproduces_the_simulation_bit_for_bit() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("bxfw");
    let dir = tempfile::tempdir().unwrap();
    let cfg = two_instance_fish_wave(dir.path());
    let c = cfg.display().to_string();
    let a = sim_commands(&["--config", &c]);
    let (b, v) = up_commands(&["--config", &c], &iso);
    assert_eq!(v["processes"]["daq"]["helper_wires"].as_u64(), Some(32), "{}", v["processes"]["daq"]);
    assert_eq!(a.len(), 3000 * 64 * 8);
    assert!(a == b, "supply commands differ between smactl sim and the two-instance pipeline with the rig split");
    // the events changed the run from 1 s on, and nothing before
    let mut calm = sma_settings::Config::load(&cfg).unwrap();
    calm.rig.event.clear();
    let calm_path = dir.path().join("calm.toml");
    std::fs::write(&calm_path, calm.to_toml()).unwrap();
    let z = sim_commands(&["--config", calm_path.to_str().unwrap()]);
    let at_1s = 1000 * 64 * 8;
    assert!(a[..at_1s] == z[..at_1s], "the same run until the first event");
    assert!(a[at_1s..] != z[at_1s..], "the events change what the controllers command");
    assert_eq!(v["processes"]["ctrl1"]["channels"], serde_json::json!([32, 64]));
}

#[test]
fn the_same_stages_over_iceoryx2_and_unix_sockets_apply_the_same_commands_bit_for_bit() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("bxtr");
    let dir = tempfile::tempdir().unwrap();
    // two controller instances, without the logger (it records over iceoryx2 only)
    let mut cfg = sma_settings::Config::load(&two_instance_fish_wave(dir.path())).unwrap();
    cfg.pipeline.logger = false;
    let p = dir.path().join("fish2-nolog.toml");
    std::fs::write(&p, cfg.to_toml()).unwrap();
    let c = p.display().to_string();
    let (iox, v_iox) = up_commands(&["--config", &c], &iso);
    let (uds, v_uds) = up_commands(&["--config", &c, "--transport", "uds"], &iso);
    assert_eq!(iox.len(), 3000 * 64 * 8);
    assert!(iox == uds, "the same stages applied different commands over the two transports");
    let sim = sim_commands(&["--config", &c]);
    assert!(iox == sim, "and both equal the in-process simulation");
    for v in [&v_iox, &v_uds] {
        assert_eq!(v["processes"]["supply"]["applied_ticks"].as_u64(), Some(3000));
        assert_eq!(v["processes"]["supply"]["stats"]["gaps"].as_u64(), Some(0));
    }
    // the socket transport takes nothing from the heap in the loop either
    for p in ["daq", "ctrl0", "ctrl1", "supply"] {
        assert_eq!(v_uds["processes"][p]["stats"]["loop_allocs"].as_u64(), Some(0), "{p} over uds: {}", v_uds["processes"][p]["stats"]);
    }
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
}

fn assert_no_heap_allocation_in_loops(v: &Value, procs: &[&str]) {
    for p in procs {
        let s = &v["processes"][p]["stats"];
        let (a, q, n) =
            (s["loop_allocs"].as_u64().unwrap(), s["loop_pool_allocs"].as_u64().unwrap(), s["loop_publishes"].as_u64().unwrap());
        println!("{p}: {a} heap allocations, {q} pool blocks, {n} publishes");
        assert_eq!(a, 0, "{p}: {a} calls into the heap allocator inside the tick loop");
        // iceoryx2 0.10 takes one pool block per published sample (its Rc), our code none;
        // a few more come from its receive path when several publishers feed one subscriber
        assert!(q >= n && q <= n + n / 20 + 5, "{p}: {q} pool blocks for {n} publishes");
    }
}

#[test]
fn tick_loops_never_call_the_heap_allocator() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("alloc");
    let (out, v) = smactl(&["up", "--scenario", "fig11"], &iso);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_no_heap_allocation_in_loops(&v, &["daq", "ctrl0", "supply", "logger"]);
    let iso = Isolated::new("alloc2");
    let dir = tempfile::tempdir().unwrap();
    let cfg = two_instance_fish_wave(dir.path());
    let (out, v) = smactl(&["up", "--config", &cfg.display().to_string()], &iso);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_no_heap_allocation_in_loops(&v, &["daq", "ctrl0", "ctrl1", "supply", "logger"]);
}

#[test]
fn sigterm_to_up_stops_every_process_at_0_a_and_cleans_dev_shm() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("term");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("up.json");
    let work = dir.path().join("work");
    let mut child = Command::new(bin("smactl"))
        .args(["up", "--scenario", "fig11", "--clock", "realtime", "--duration", "30", "--no-rt"])
        .args(iso.args())
        .arg("--json")
        .arg(&json)
        .arg("--workdir")
        .arg(&work)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // running: files exist
    let t = Instant::now();
    while iso.shm_files().is_empty() && t.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(1500));
    assert!(!iso.shm_files().is_empty(), "the run never started");
    let t0 = Instant::now();
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), nix::sys::signal::Signal::SIGTERM).unwrap();
    let st = child.wait().unwrap();
    // reported, not asserted: a loaded machine may take longer; what the user relies on is
    // that the run stopped on the signal (far short of its 3000 ticks), every process exited
    // cleanly and the outputs were left at 0 A
    println!("stopped in {:?}", t0.elapsed());
    assert!(st.success(), "exit {st:?}");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["interrupted"], Value::Bool(true));
    let applied = v["processes"]["supply"]["applied_ticks"].as_u64().unwrap();
    assert!(applied > 0 && applied < 3000, "stopped by the signal, not at the end of the run: {applied} ticks");
    assert!(v["failures"].as_array().unwrap().is_empty(), "{}", v["failures"]);
    // supply-proc wrote 0 A on its way out
    let log = std::fs::read_to_string(work.join("supply.log")).unwrap();
    assert!(log.contains("outputs at 0 A"), "{log}");
    // no process of the run is left, nothing in /dev/shm
    let ps = Command::new("pgrep").args(["-f", &iso.prefix]).output().unwrap();
    assert!(String::from_utf8_lossy(&ps.stdout).trim().is_empty(), "processes left: {}", String::from_utf8_lossy(&ps.stdout));
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
}

#[test]
fn a_missing_peer_fails_with_a_message_naming_the_service() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("peer");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sma_settings::scenario::find("fig11").unwrap().config();
    cfg.pipeline.peer_timeout_s = 0.5;
    let p = dir.path().join("c.toml");
    std::fs::write(&p, cfg.to_toml()).unwrap();
    let out = Command::new(bin("daq-proc")).arg("--config").arg(&p).args(iso.args()).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("missing peer") && err.contains("sma/daq") && err.contains("ctrl-proc"), "{err}");
}

#[test]
fn a_crashed_controller_is_reported_and_the_rest_stop_safely() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("crash");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("up.json");
    let child = Command::new(bin("smactl"))
        .args(["up", "--scenario", "fig11", "--clock", "realtime", "--duration", "30", "--no-rt"])
        .args(iso.args())
        .arg("--json")
        .arg(&json)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2000));
    let pg = Command::new("pgrep").args(["-f", &format!("ctrl-proc.*{}", iso.prefix)]).output().unwrap();
    let pid: i32 = String::from_utf8_lossy(&pg.stdout).lines().next().expect("ctrl-proc running").trim().parse().unwrap();
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGKILL).unwrap();
    let t0 = Instant::now();
    let out = child.wait_with_output().unwrap();
    println!("the run ended {:?} after the kill", t0.elapsed());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success());
    assert!(text.contains("FAILED: ctrl0: killed by signal 9"), "{text}");
    assert!(text.contains("outputs at 0 A on exit"), "{text}");
    // the rest stopped because the controller died, not at the end of the 30 s run
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let applied = v["processes"]["supply"]["applied_ticks"].as_u64().unwrap_or(0);
    assert!(applied < 3000, "{applied} ticks applied: the run went on after the kill");
    assert!(iso.shm_files().is_empty(), "{:?}", iso.shm_files());
}

#[test]
fn realtime_64_channels_at_1_khz_runs_without_gaps() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("rt64");
    let (out, v) = smactl(&["up", "--scenario", "fish-wave", "--clock", "realtime", "--duration", "3", "--no-rt"], &iso);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("{}", String::from_utf8_lossy(&out.stdout));
    let sup = &v["processes"]["supply"];
    assert_eq!(sup["stats"]["gaps"].as_u64(), Some(0));
    assert!(sup["applied_ticks"].as_u64().unwrap() >= 2990);
    for s in v["processes"]["logger"]["services"].as_array().unwrap().iter().take(5) {
        assert_eq!(s["gaps"].as_u64(), Some(0), "{s}");
    }
    // deadline misses are counted per stage: a loaded 2-core machine without real-time
    // settings misses some, but a pipeline that keeps up answers most ticks within a period
    let ticks = sup["applied_ticks"].as_u64().unwrap();
    for stage in ["daq", "supply"] {
        let misses = v["processes"][stage]["stats"]["deadline_misses"].as_u64().expect("misses reported");
        assert!(misses <= ticks / 4, "{stage}: {misses} of {ticks} ticks late");
    }
}

#[test]
fn overlapping_controller_ranges_are_refused_before_anything_starts() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("ovl");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sma_settings::scenario::find("fish-wave").unwrap().config();
    cfg.pipeline.ctrl_instances = vec![[0, 40], [32, 64]];
    let text = cfg.to_toml();
    let p = dir.path().join("ovl.toml");
    std::fs::write(&p, text).unwrap();
    let out = Command::new(bin("smactl")).args(["up", "--config"]).arg(&p).args(iso.args()).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("pipeline.ctrl_instances[1]") && err.contains("channel 32 is claimed by instances 0 and 1"), "{err}");
}
