//! Fault tolerance of the realtime pipeline (1 kHz, 64 channels), measured from its recording:
//! kill -9 and SIGSTOP of ctrl-proc drive every output to 0 A within 3 ticks of the last
//! output (the frame watchdog) and latch the fault; a restarted ctrl-proc warm-starts from the checkpoints the killed one left, and with
//! `smactl reset` resumes tracking without restarting the others; `smactl reset` is refused while the cause is present; kill -9 of daq-proc also
//! ends at 0 A.

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use sma_tests::{bin, stall_explaining_trip_ms, stalls_explain_trips, trip_tick, Isolated};
use sma_wire::{Fault, SimDac};
use smactl::drill::own_stalls_ms;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const NO_TICK: u64 = u64::MAX;

fn spawn(bin_name: &str, cfg: &Path, iso: &Isolated, extra: &[&str], log: &Path) -> Child {
    let f = std::fs::File::create(log).unwrap();
    Command::new(bin(bin_name))
        .arg("--config")
        .arg(cfg)
        .args(iso.args())
        .arg("--until-stopped")
        .args(extra)
        .stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap()
}

/// The test's processes: killed when the test ends, however it ends (a failed assertion
/// must not leave a realtime pipeline running under SCHED_FIFO).
struct Procs(Vec<Child>);

impl Drop for Procs {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGCONT);
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn signal(c: &Child, s: Signal) {
    kill(Pid::from_raw(c.id() as i32), s).unwrap();
}

fn smactl(args: &[&str], cfg: &Path, iso: &Isolated) -> (bool, String) {
    let out = Command::new(bin("smactl")).args(args).arg("--config").arg(cfg).args(iso.args()).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

/// The first 0 A write that answers no tick after time `t_ns`, and the last output write
/// (answering a tick) before it: the gap in ticks of time, the last tick, and the times of
/// both writes.
fn zero_after(dac: &[SimDac], t_ns: u64, period_ns: u64) -> Option<(f64, u64, u64, u64)> {
    let z = dac.iter().position(|d| d.seq == NO_TICK && d.t_apply_ns > t_ns)?;
    let last = dac[..z].iter().rev().find(|d| d.seq != NO_TICK)?;
    Some(((dac[z].t_apply_ns - last.t_apply_ns) as f64 / period_ns as f64, last.seq, last.t_apply_ns, dac[z].t_apply_ns))
}

/// The DAQ frames sampled between two times, and the longest gap between consecutive
/// samples there (ns): a gap well over a period is the machine stalling, not the pipeline.
fn frames_between(daq: &[sma_wire::DaqFrame], t0: u64, t1: u64) -> (usize, u64) {
    let ts: Vec<u64> = daq.iter().map(|f| f.t_sample_ns).filter(|t| *t > t0 && *t < t1).collect();
    let gap = ts.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0).max(ts.first().map(|t| t - t0).unwrap_or(0));
    (ts.len(), gap)
}

/// At a point where no fault is injected: all four alive and no fault latched, except
/// time-watchdog trips on stalls of the machine. The development VM stops running its vCPU
/// for 5-100 ms at times (cyclictest alone sees 5.9 ms there), sometimes twice within a
/// second, and no command for that long is a fault the watchdog must catch. The test checks
/// each trip was that and clears it with `smactl reset`, up to three times a phase. Evidence
/// of a stall:
/// - supply-proc's newest trip is the time watchdog's. The frame watchdog trips first
///   whenever DAQ frames keep coming, so the frames had stopped too.
/// - daq-proc's longest time between two samples covers the watchdog's ticks (checked here
///   for the run so far, and for each trip's own tick from the recording at the end, by
///   [`sma_tests::stalls_explain_trips`]).
///
/// Any other fault, or a trip while daq-proc sampled on time, fails. Returns the ticks after
/// which the accepted trips came.
fn healthy_but_for_stalls(
    phase: &str,
    cfg: &sma_settings::Config,
    cfg_path: &Path,
    iso: &Isolated,
    supply_log: &Path,
    trips: &mut Vec<u64>,
) {
    let json = supply_log.with_file_name("status.json");
    let json_s = json.display().to_string();
    for _ in 0..3 {
        let (ok, st) = smactl(&["status", "--json", &json_s], cfg_path, iso);
        if ok {
            return;
        }
        let log = std::fs::read_to_string(supply_log).unwrap_or_default();
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap_or_default())
            .unwrap_or_else(|e| panic!("{phase}: all four alive, no fault: {st} (no status JSON: {e})\n{log}"));
        let procs = v.as_array().unwrap();
        let daq = procs.iter().find(|p| p["name"] == "daq").unwrap();
        let faults: Vec<&str> = procs.iter().flat_map(|p| p["faults"].as_array().unwrap().iter().map(|f| f.as_str().unwrap())).collect();
        let stood_still_ms = daq["max_interval_ms"].as_f64().unwrap_or(0.0);
        let explains = stall_explaining_trip_ms(cfg);
        let newest_trip = log.lines().rfind(|l| l.contains("supply-proc: watchdog: ")).unwrap_or("");
        let tick = trip_tick(newest_trip);
        assert!(
            procs.iter().all(|p| p["alive"] == true)
                && faults == ["watchdog"]
                && newest_trip.contains("no complete command for")
                && tick.is_some_and(|t| !trips.contains(&t))
                && stood_still_ms >= explains,
            "{phase}: all four alive, no fault but a time-watchdog trip on a stall of the sampling \
             (daq-proc stood still {stood_still_ms:.2} ms at most, {explains:.1} ms would explain a trip; \
             newest trip: {newest_trip:?}, trips accepted before after ticks {trips:?}): {st}\n{log}"
        );
        trips.push(tick.unwrap());
        eprintln!(
            "{phase}: a time-watchdog trip on a stall ({newest_trip}; daq-proc stood still {stood_still_ms:.2} ms at most); resetting\n{st}"
        );
        let (ok, out) = smactl(&["reset"], cfg_path, iso);
        assert!(ok, "{phase}: reset after the stall: {out}\n{log}");
        std::thread::sleep(Duration::from_millis(500));
    }
    let (ok, st) = smactl(&["status"], cfg_path, iso);
    assert!(ok, "{phase}: all four alive, no fault after three resets: {st}\n{}", std::fs::read_to_string(supply_log).unwrap_or_default());
}

#[test]
fn a_dead_or_hung_controller_takes_every_output_to_zero_within_the_watchdog_ticks() {
    let _serial = sma_tests::serial();
    let iso = Isolated::new("faults");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sma_settings::scenario::find("fish-wave").unwrap().config();
    cfg.run.clock = sma_settings::config::ClockMode::Realtime;
    for r in [&mut cfg.rt.daq, &mut cfg.rt.ctrl, &mut cfg.rt.supply] {
        r.enabled = true;
        r.cpus = vec![sma_os::rt::machine_cpus() - 1];
    }
    cfg.ipc = iso.ipc();
    cfg.pipeline.model_save_s = 1.0;
    // the watchdogs are under test: the thermal guard is not, and on a loaded machine a
    // stall during fish-wave's start-up burst (30 A held through it) can trip it, as it
    // should (docs/safety.md)
    cfg.safety.thermal.enabled = false;
    let models = dir.path().join("models");
    let models_s = models.display().to_string();
    let cfg_path = dir.path().join("faults.toml");
    std::fs::write(&cfg_path, cfg.to_toml()).unwrap();
    let rec = dir.path().join("faults.mcap");
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let rec_s = rec.display().to_string();
    let mut procs = Procs(vec![
        spawn("logger-proc", &cfg_path, &iso, &["--record", &rec_s], &log("logger")),
        spawn("supply-proc", &cfg_path, &iso, &[], &log("supply")),
        spawn("ctrl-proc", &cfg_path, &iso, &["--save-models", &models_s], &log("ctrl")),
        spawn("daq-proc", &cfg_path, &iso, &[], &log("daq")),
    ]);
    let (logger, supply, ctrl, daq) = (0, 1, 2, 3);
    std::thread::sleep(Duration::from_secs(3));
    let mut trips = Vec::new();
    healthy_but_for_stalls("before the kill", &cfg, &cfg_path, &iso, &log("supply"), &mut trips);

    // 1. kill -9 of the controller
    let t_kill = sma_os::now_ns();
    signal(&procs.0[ctrl], Signal::SIGKILL);
    let _ = procs.0[ctrl].wait();
    std::thread::sleep(Duration::from_millis(500));
    let (ok, st) = smactl(&["status"], &cfg_path, &iso);
    assert!(!ok && st.contains("watchdog"), "the watchdog fault is latched: {st}");
    let (ok, out) = smactl(&["reset"], &cfg_path, &iso);
    assert!(!ok && out.contains("refused") && out.contains("watchdog"), "no controller, no reset: {out}");
    // the killed controller left its checkpoints (saved every second, adapted weights)
    let w0 = cfg.controller.kp.w0;
    for ch in 0..64 {
        let m = sma_settings::config::load_model(&ctrl_proc::checkpoint::path(&models, ch))
            .unwrap_or_else(|e| panic!("checkpoint of channel {ch}: {e}"));
        assert!(m.weights().iter().any(|w| (w - w0).abs() > 1e-9), "channel {ch}: checkpoint holds adapted weights");
    }
    // restart the controller only; it warm-starts from them; reset once its commands flow
    procs.0[ctrl] = spawn("ctrl-proc", &cfg_path, &iso, &["--save-models", &models_s], &log("ctrl2"));
    std::thread::sleep(Duration::from_secs(2));
    let (ok, out) = smactl(&["reset"], &cfg_path, &iso);
    assert!(ok, "reset with the controller back: {out}");
    let t_reset = sma_os::now_ns();
    std::thread::sleep(Duration::from_secs(2));
    healthy_but_for_stalls("before the hang", &cfg, &cfg_path, &iso, &log("supply"), &mut trips);

    // 2. SIGSTOP of the controller (a hang)
    let t_stop = sma_os::now_ns();
    signal(&procs.0[ctrl], Signal::SIGSTOP);
    std::thread::sleep(Duration::from_millis(500));
    signal(&procs.0[ctrl], Signal::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    let (ok, out) = smactl(&["reset"], &cfg_path, &iso);
    assert!(ok, "reset after the hang ended: {out}");
    std::thread::sleep(Duration::from_secs(1));
    healthy_but_for_stalls("before daq-proc's kill", &cfg, &cfg_path, &iso, &log("supply"), &mut trips);

    // 3. kill -9 of daq-proc
    let t_daq = sma_os::now_ns();
    signal(&procs.0[daq], Signal::SIGKILL);
    let _ = procs.0[daq].wait();
    std::thread::sleep(Duration::from_millis(500));
    for i in [ctrl, supply, logger] {
        signal(&procs.0[i], Signal::SIGTERM);
    }
    for i in [ctrl, supply, logger] {
        let _ = procs.0[i].wait();
    }
    let supply_log = std::fs::read_to_string(log("supply")).unwrap();
    let ctrl2_log = std::fs::read_to_string(log("ctrl2")).unwrap();
    assert!(ctrl2_log.contains("warm start: 64 of 64 channels"), "the restarted controller warm-started: {ctrl2_log}");

    let r = sma_recorder::read::Recording::open(&rec).unwrap_or_else(|e| panic!("{e}\n{supply_log}"));
    stalls_explain_trips(&r.daq, &trips, &cfg, &supply_log);
    let period = (1e9 / cfg.run.rate_hz) as u64;
    let mut figures = Vec::new();
    for (what, t) in [("kill -9 ctrl-proc", t_kill), ("SIGSTOP ctrl-proc", t_stop), ("kill -9 daq-proc", t_daq)] {
        let (ticks, last, t_last, t_zero) =
            zero_after(&r.dac, t, period).unwrap_or_else(|| panic!("{what}: no 0 A write after it\n{supply_log}"));
        let (frames, gap) = frames_between(&r.daq, t_last, t_zero);
        figures.push(format!(
            "{what}: 0 A {ticks:.2} ticks after the last output (tick {last}); {frames} DAQ frames in between, longest sample gap {:.2} ms",
            gap as f64 / 1e6
        ));
        // ctrl-proc dead or hung: the frame watchdog (pipeline.watchdog_frames = 2: frames
        // arrive, commands do not), 2.05-2.3 ticks measured; the bound is 3 ticks,
        // plus how long the sampling itself stood still beyond a period in the meantime (the
        // VM stopping CPU 1, where every stage runs: no frame, no trip; a 5.88 ms gap once
        // made 6.31 ticks), measured from the recording's frames.
        // daq-proc dead: the time watchdog (watchdog_ticks = 5 periods, plus the wake-up that
        // notices), 5.1-5.8 ticks measured, plus what supply-proc itself stood still in the
        // meantime: its own stalls do not count as the controller's silence, and it names
        // them in the trip's message (a 1.5 ms stall of the VM once made 7.28 ticks).
        let bound = if what.contains("daq") {
            7.0 + own_stalls_ms(&supply_log) / (period as f64 / 1e6)
        } else {
            3.0 + gap.saturating_sub(period) as f64 / period as f64
        };
        let f = figures.last().unwrap();
        assert!(ticks <= bound, "{what}: 0 A only {ticks:.2} ticks after the last output (bound {bound:.2}): {f}\n{supply_log}");
        if !what.contains("daq") {
            assert!(frames <= 6, "{what}: {frames} frames sampled before 0 A: {f}\n{supply_log}");
        }
    }
    // while latched every applied output is 0 A; after the reset outputs follow the controller again
    let latched: Vec<_> = r.supply.iter().filter(|s| s.fault & Fault::Watchdog.bit() != 0).collect();
    assert!(!latched.is_empty(), "ticks applied while the fault was latched (the new controller before the reset)");
    assert!(latched.iter().all(|s| s.i_applied_a[..64].iter().all(|a| *a == 0.0)), "a latched fault writes 0 A only");
    let resumed: Vec<_> = r.supply.iter().filter(|s| s.t_apply_ns > t_reset && s.t_apply_ns < t_stop && s.fault == 0).collect();
    assert!(resumed.len() > 1000, "tracking resumed after the reset: {} ticks", resumed.len());
    assert!(resumed.iter().any(|s| s.i_applied_a[..64].iter().any(|a| *a > 1.0)), "currents flow again");
    println!("{}\n{supply_log}", figures.join("\n"));
}
