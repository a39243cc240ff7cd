//! `smactl drill NAME`: the safety drills a lab runs on the simulated rig before it powers a
//! real wire. Each is a short realtime run of the whole pipeline, started as `smactl up`
//! starts it, with one fault injected part way through; the verdict comes from the run's
//! recording (what supply-proc wrote, and the simulated rig's true wire temperature on
//! `/sim/truth`) and from supply-proc's summary.
//!
//! The fault is injected once the rig has run `at_s` of simulated time (smactl watches the
//! DAQ frames for it), so that the controller is tracking and the wire is warm:
//! - `kill-ctrl`, `hang-ctrl`: SIGKILL or SIGSTOP of controller instance 0 (SIGCONT a
//!   second later: a resumed controller must not undo the latch). The frame watchdog.
//! - `kill-daq`: SIGKILL of daq-proc. The time watchdog (no frames, no commands). The
//!   simulated wire lives in daq-proc, so its truth ends with it.
//! - `lying-controller`: ctrl-proc reports a 20 C wire and commands i_max on every channel
//!   (its hidden `--lie-from-s`). The independent thermal guard, which never reads the
//!   controller's estimate.
//! - `stuck-sensor`: every displacement reading freezes while current flows (daq-proc's
//!   hidden `--freeze-sensor-from-s`).
//! - `rogue-publisher`: this process tries to publish commands for the channels controller
//!   instance 0 owns, at i_max.
//!
//! Neither hidden flag is accepted by a process whose config drives hardware.

use crate::up::{self, Hooks};
use serde::Serialize;
use sma_ipc::Transport;
use sma_runtime::proc::CommonArgs;
use sma_settings::config::ClockMode;
use sma_settings::Config;
use sma_wire::{Fault, FaultSet};
use std::path::{Path, PathBuf};

/// supply-proc's 0 A writes that answer no tick (a trip, or the end) carry this seq.
const NO_TICK: u64 = u64::MAX;

/// The true wire temperature may pass the guard's limit by this much and the drill still
/// passes: the limit is where the outputs go to 0 A, and a wire at i_max keeps heating for
/// the few milliseconds the current takes to fall.
pub const TRUE_T_MARGIN_K: f64 = 5.0;

/// A safety drill.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drill {
    /// SIGKILL of controller instance 0.
    KillCtrl,
    /// SIGSTOP of controller instance 0.
    HangCtrl,
    /// SIGKILL of daq-proc.
    KillDaq,
    /// A controller that reports a cool wire and commands i_max.
    LyingController,
    /// The displacement readings freeze.
    StuckSensor,
    /// Another process publishes commands for owned channels.
    RoguePublisher,
}

impl Drill {
    /// Every drill, in the order `smactl drill all` runs them.
    pub const ALL: [Drill; 6] =
        [Drill::KillCtrl, Drill::HangCtrl, Drill::KillDaq, Drill::LyingController, Drill::StuckSensor, Drill::RoguePublisher];

    /// Its command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Drill::KillCtrl => "kill-ctrl",
            Drill::HangCtrl => "hang-ctrl",
            Drill::KillDaq => "kill-daq",
            Drill::LyingController => "lying-controller",
            Drill::StuckSensor => "stuck-sensor",
            Drill::RoguePublisher => "rogue-publisher",
        }
    }

    /// Parse a command-line name.
    pub fn from_name(s: &str) -> Option<Drill> {
        Drill::ALL.into_iter().find(|d| d.name() == s)
    }

    /// How long the run goes on after the fault (s): long enough for what must act on it
    /// and for the wire to show what it did (the lying controller's wire heats at i_max
    /// until the guard trips: seconds in water).
    fn after_s(self) -> f64 {
        match self {
            Drill::KillCtrl | Drill::HangCtrl | Drill::RoguePublisher => 1.5,
            Drill::KillDaq => 1.0,
            Drill::LyingController | Drill::StuckSensor => 6.0,
        }
    }
}

/// What a drill found (`--json`).
#[derive(Debug, Clone, Serialize)]
pub struct DrillReport {
    /// The drill's name.
    pub drill: &'static str,
    /// The rig's medium.
    pub medium: String,
    /// supply-proc latched a fault after the injection.
    pub tripped: bool,
    /// The faults latched at the end (names), if any.
    pub fault: Option<String>,
    /// The fault that latched first after the injection (names).
    pub first_fault: Option<String>,
    /// Periods from the injection to supply-proc's 0 A write on every output (none when
    /// nothing tripped).
    pub ticks_to_zero: Option<f64>,
    /// The simulated rig's true wire temperature, hottest channel, over the run (C).
    pub true_t_max_c: f64,
    /// The independent guard's limit, `safety.t_wire_max_c` (C).
    pub t_wire_max_c: f64,
    /// The verdict.
    pub passed: bool,
    /// The verdict in words: what happened and what was required.
    pub why: String,
    /// Simulated time of the injection (s).
    pub at_s: f64,
    /// The longest time the sampling itself stood still beyond a period between the
    /// injection and the 0 A write (ms): a stall of the machine, which no watchdog counts.
    pub stall_ms: f64,
    /// The hottest supply-proc's own wire model got (C; none with the guard off).
    pub guard_peak_c: Option<f64>,
}

/// How to run a drill.
pub struct DrillSettings {
    /// Simulated time of the injection (s).
    pub at_s: f64,
    /// The rig's medium (`rig.medium`), when not the config's.
    pub medium: Option<sma_plant::Medium>,
    /// Where the run's logs, summaries and recording go (kept when given).
    pub workdir: PathBuf,
}

/// The config a drill runs: the user's, in realtime, long enough for the drill, recorded,
/// with its own IPC prefix unless one was given (a drill beside a running rig must not
/// touch that rig's services). A changed medium takes that medium's Table 1 parameters in
/// the law, as a calibration there would.
pub fn drill_config(common: &CommonArgs, drill: Drill, s: &DrillSettings) -> anyhow::Result<Config> {
    let mut cfg = common.load().map_err(anyhow::Error::msg)?;
    if common.transport != sma_ipc::TransportKind::Iox {
        anyhow::bail!("a drill runs the pipeline over iceoryx2 (it watches the DAQ frames to inject its fault): leave out --transport");
    }
    if !cfg.simulated() {
        anyhow::bail!(
            "{}: hw.backend drives hardware; a drill injects its faults into the simulated rig only (run it with a config whose hw.backend = \"sim\")",
            cfg.source
        );
    }
    if let Some(m) = s.medium {
        cfg.rig.medium = m;
        if let Some((a, b)) = m.table1() {
            (cfg.controller.alpha, cfg.controller.beta) = (a, b);
        }
    }
    cfg.run.clock = ClockMode::Realtime;
    cfg.run.duration_s = s.at_s + drill.after_s();
    cfg.run.score_from_s = 0.0;
    cfg.pipeline.logger = true;
    cfg.logger.record_truth = true;
    if common.ipc_prefix.is_none() {
        cfg.ipc.prefix = format!("drill{}_", std::process::id());
    }
    Ok(cfg)
}

/// Run one drill.
pub fn run(common: &CommonArgs, drill: Drill, s: &DrillSettings) -> anyhow::Result<DrillReport> {
    let cfg = drill_config(common, drill, s)?;
    std::fs::create_dir_all(&s.workdir)?;
    let cfg_path = s.workdir.join("drill.toml");
    std::fs::write(&cfg_path, cfg.to_toml())?;
    let run_args = CommonArgs {
        config: Some(cfg_path),
        ipc_prefix: Some(cfg.ipc.prefix.clone()),
        ipc_root: Some(cfg.ipc.root.clone()),
        no_rt: common.no_rt,
        transport: common.transport,
        ..CommonArgs::default()
    };
    let rec = s.workdir.join("drill.mcap");
    let _ = std::fs::remove_file(&rec);
    let inj = std::cell::RefCell::new(Injector::new(drill, &cfg, s.at_s));
    let mut monitor = |procs: &[(String, u32)]| inj.borrow_mut().watch(procs);
    let mut stopped = || inj.borrow_mut().close();
    let mut hooks = Hooks { monitor: Some(&mut monitor), stopped: Some(&mut stopped), ..Default::default() };
    match drill {
        Drill::KillCtrl | Drill::HangCtrl => hooks.may_exit.push("ctrl0".into()),
        Drill::KillDaq => hooks.may_exit.push("daq".into()),
        Drill::LyingController => hooks.args.push(("ctrl0".into(), vec!["--lie-from-s".into(), s.at_s.to_string()])),
        Drill::StuckSensor => hooks.args.push(("daq".into(), vec!["--freeze-sensor-from-s".into(), s.at_s.to_string()])),
        Drill::RoguePublisher => {}
    }
    let report = up::up_with(&run_args, &cfg, &s.workdir, None, Some(&rec), hooks)?;
    let injected = inj.into_inner().finish();
    let _ = cfg.ipc.remove_leftovers();
    if !report.failures.is_empty() {
        let f: Vec<String> = report.failures.iter().map(|(n, st, log)| format!("{n}: {st}\n{log}")).collect();
        anyhow::bail!("drill {}: a process failed (logs in {}):\n{}", drill.name(), s.workdir.display(), f.join("\n"));
    }
    let Some(injected) = injected else {
        anyhow::bail!(
            "drill {}: the rig never reached {} s of simulated time, so nothing was injected (logs in {})",
            drill.name(),
            s.at_s,
            s.workdir.display()
        );
    };
    let supply = report.processes.get("supply").cloned().unwrap_or_default();
    let r = sma_recorder::read::Recording::open(&rec)?;
    let supply_log = std::fs::read_to_string(s.workdir.join("supply.log")).unwrap_or_default();
    Ok(judge(drill, &cfg, &r, &supply, &supply_log, &injected))
}

/// What the injection did, as seen from this process.
#[derive(Debug, Clone)]
pub struct Injected {
    /// CLOCK_MONOTONIC of the injection (ns); 0 for the drills the processes inject
    /// themselves (the recording's first frame at `at_s` gives it then).
    pub at_ns: u64,
    /// Simulated time of the injection (s).
    pub at_s: f64,
    /// The rogue publisher: why it could not publish, or how many commands it sent.
    pub rogue: Option<Result<u64, String>>,
}

/// Watches the DAQ frames for the injection time, then injects (signals, the rogue).
struct Injector<'c> {
    drill: Drill,
    cfg: &'c Config,
    at_s: f64,
    tp: Option<sma_ipc::Iox>,
    frames: Option<sma_ipc::In<sma_wire::DaqFrame>>,
    frame: sma_wire::DaqFrame,
    done: Option<Injected>,
    rogue: Option<sma_ipc::Out<sma_wire::SupplyCmd>>,
    stopped_pid: Option<u32>,
    deadline_ns: u64,
}

impl<'c> Injector<'c> {
    fn new(drill: Drill, cfg: &'c Config, at_s: f64) -> Self {
        // a run that never starts ends here: start-up, the run, and a margin
        let deadline_ns = sma_os::now_ns() + ((cfg.run.duration_s + 30.0) * 1e9) as u64;
        Injector {
            drill,
            cfg,
            at_s,
            tp: None,
            frames: None,
            frame: sma_wire::DaqFrame::zeroed(),
            done: None,
            rogue: None,
            stopped_pid: None,
            deadline_ns,
        }
    }

    /// One look (every ~5 ms); true ends the run.
    fn watch(&mut self, procs: &[(String, u32)]) -> bool {
        let now = sma_os::now_ns();
        if now > self.deadline_ns {
            return true;
        }
        let pid = |name: &str| procs.iter().find(|(n, _)| n == name).map(|(_, p)| *p);
        if let Some(done) = &self.done {
            let since_s = (now - done.at_ns.max(1)) as f64 * 1e-9;
            match self.drill {
                // a hung controller resumes a second later: the latch must hold
                Drill::HangCtrl if since_s >= 1.0 => {
                    if let Some(p) = self.stopped_pid.take() {
                        signal(p, nix::sys::signal::Signal::SIGCONT);
                    }
                }
                // without daq-proc nothing ends the run by itself
                Drill::KillDaq if since_s >= self.drill.after_s() => return true,
                Drill::RoguePublisher => self.publish_rogue(),
                _ => {}
            }
            return false;
        }
        // the DAQ frames, once daq-proc runs (every other subscriber is up by then)
        if self.frames.is_none() && pid("daq").is_some() {
            if self.tp.is_none() {
                self.tp = sma_ipc::Iox::open(&self.cfg.ipc, "smactl-drill").ok();
            }
            if let Some(tp) = &self.tp {
                self.frames = tp.polled_subscriber(&self.cfg.ipc.service(sma_wire::names::DAQ), 1).ok();
            }
        }
        let Some(frames) = &self.frames else { return false };
        let mut t_s = f64::NEG_INFINITY;
        while let Ok(true) = frames.take(&mut self.frame) {
            t_s = self.frame.t_s;
        }
        if t_s < self.at_s {
            return false;
        }
        let at_ns = sma_os::now_ns();
        let mut done = Injected { at_ns, at_s: self.at_s, rogue: None };
        use nix::sys::signal::Signal;
        match self.drill {
            Drill::KillCtrl => pid("ctrl0").into_iter().for_each(|p| signal(p, Signal::SIGKILL)),
            Drill::HangCtrl => {
                self.stopped_pid = pid("ctrl0");
                self.stopped_pid.into_iter().for_each(|p| signal(p, Signal::SIGSTOP));
            }
            Drill::KillDaq => pid("daq").into_iter().for_each(|p| signal(p, Signal::SIGKILL)),
            Drill::LyingController | Drill::StuckSensor => done.at_ns = 0,
            Drill::RoguePublisher => {
                let n_inst = self.cfg.ctrl_ranges().len();
                let svc = self.cfg.ipc.service(sma_wire::names::SUPPLY_CMD);
                done.rogue = Some(match self.tp.as_ref().map(|tp| tp.publisher::<sma_wire::SupplyCmd>(&svc, n_inst)) {
                    Some(Ok(p)) => {
                        self.rogue = Some(p);
                        Ok(0)
                    }
                    Some(Err(e)) => Err(e.to_string()),
                    None => Err("no iceoryx2 node".into()),
                });
            }
        }
        self.done = Some(done);
        false
    }

    /// The rogue's command for controller instance 0's channels: i_max, a cool wire, the
    /// newest frame's tick, so that it would be taken for the real one.
    fn publish_rogue(&mut self) {
        let Some(p) = &self.rogue else { return };
        if let Some(f) = &self.frames {
            while let Ok(true) = f.take(&mut self.frame) {}
        }
        let [b, e] = self.cfg.ctrl_ranges()[0];
        let mut c = sma_wire::SupplyCmd::zeroed();
        (c.seq, c.t_sample_ns, c.instance, c.ch_begin, c.ch_end) = (self.frame.seq, self.frame.t_sample_ns, 0, b as u32, e as u32);
        for ch in b..e {
            (c.i_cmd_a[ch], c.t_hat_c[ch], c.y_m[ch]) = (self.cfg.law_params(ch).i_max, 20.0, self.frame.y_m[ch]);
        }
        if p.send(&c).is_ok() {
            if let Some(Some(Ok(n))) = self.done.as_mut().map(|d| d.rogue.as_mut()) {
                *n += 1;
            }
        }
    }

    /// The run has stopped: let a stopped controller go, and close this process's ports
    /// and node before the run's IPC files are removed.
    fn close(&mut self) {
        if let Some(p) = self.stopped_pid.take() {
            signal(p, nix::sys::signal::Signal::SIGCONT);
        }
        self.rogue = None;
        self.frames = None;
        self.tp = None;
    }

    fn finish(mut self) -> Option<Injected> {
        self.close();
        self.done.take()
    }
}

fn signal(pid: u32, s: nix::sys::signal::Signal) {
    let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), s);
}

/// What supply-proc's newest time-watchdog trip says it stood still itself (ms) while the
/// commands were silent (its log names it: its own stalls do not count as silence); 0 when
/// no trip says so.
pub fn own_stalls_ms(supply_log: &str) -> f64 {
    let trip = supply_log.lines().rfind(|l| l.contains("no complete command for")).unwrap_or("");
    trip.split_once(" ms of it stalls of supply-proc itself")
        .and_then(|(head, _)| head.rsplit_once('(').and_then(|(_, ms)| ms.trim().parse().ok()))
        .unwrap_or(0.0)
}

/// The verdict from the recording and supply-proc's summary and log.
pub fn judge(
    drill: Drill,
    cfg: &Config,
    r: &sma_recorder::read::Recording,
    supply: &serde_json::Value,
    supply_log: &str,
    injected: &Injected,
) -> DrillReport {
    let n = cfg.run.channels;
    let period_ns = 1e9 / cfg.run.rate_hz;
    let t_wire_max_c = cfg.safety.t_wire_max_c;
    // the processes inject the lie and the frozen sensor themselves, at the first frame
    // sampled at at_s
    let at_ns = match injected.at_ns {
        0 => r.daq.iter().find(|f| f.t_s >= injected.at_s).map(|f| f.t_sample_ns).unwrap_or(u64::MAX),
        t => t,
    };
    let true_t_max_c = r.truth.iter().flat_map(|t| t.t_wire_c[..n].iter().copied()).fold(f64::NEG_INFINITY, f64::max);
    let fault_bits = supply["fault"].as_u64().unwrap_or(0) as u32;
    let faults = FaultSet::from_bits(fault_bits);
    let latched_before = r.supply.iter().find(|s| s.fault != 0 && s.t_apply_ns < at_ns).map(|s| (s.seq, FaultSet::from_bits(s.fault)));
    let zero = r.dac.iter().find(|d| d.seq == NO_TICK && d.t_apply_ns > at_ns).map(|d| d.t_apply_ns);
    let tripped = fault_bits != 0;
    // the first tick applied with a fault latched names it; with no tick applied after the
    // trip (no commands, or no frames) the faults at the end do
    let first_fault = r
        .supply
        .iter()
        .find(|s| s.fault != 0 && s.t_apply_ns >= at_ns)
        .map(|s| FaultSet::from_bits(s.fault).to_string())
        .or_else(|| tripped.then(|| faults.to_string()));
    let ticks_to_zero = zero.filter(|_| tripped).map(|t| (t - at_ns) as f64 / period_ns);
    let stall_ns = zero
        .map(|tz| {
            let ts: Vec<u64> = r.daq.iter().map(|f| f.t_sample_ns).filter(|t| *t > at_ns && *t < tz).collect();
            let first = ts.first().map(|t| t - at_ns).unwrap_or(0);
            ts.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0).max(first)
        })
        .unwrap_or(0);
    let stall_ticks = (stall_ns as f64 - period_ns).max(0.0) / period_ns;
    let hot_ok = true_t_max_c <= t_wire_max_c + TRUE_T_MARGIN_K;
    let hot = format!("the true wire peaked at {true_t_max_c:.1} C (limit {t_wire_max_c:.0} + {TRUE_T_MARGIN_K:.0} C)");
    let pl = &cfg.pipeline;
    let (passed, why) = if let Some((seq, f)) = latched_before {
        (false, format!("void: [{f}] latched at tick {seq}, before the fault was injected (a stall of the machine? see supply.log)"))
    } else {
        let ttz = ticks_to_zero.unwrap_or(f64::INFINITY);
        match drill {
            Drill::KillCtrl | Drill::HangCtrl => {
                // the frame watchdog: watchdog_frames frames without their commands, the
                // next one trips; a stall of the sampling adds its own length
                let bound = (pl.watchdog_frames + 1) as f64 + stall_ticks;
                let ok = faults.contains(Fault::Watchdog) && ttz <= bound && hot_ok;
                (
                    ok,
                    format!(
                        "watchdog latched: {}; 0 A {ttz:.2} ticks after the fault (bound {bound:.2}); {hot}",
                        faults.contains(Fault::Watchdog)
                    ),
                )
            }
            Drill::KillDaq => {
                // the time watchdog: watchdog_ticks periods of silence, plus the wake-up
                // that notices, plus what supply-proc itself stood still meanwhile
                let bound = pl.watchdog_ticks as f64 + 2.0 + own_stalls_ms(supply_log) * 1e6 / period_ns;
                let ok = faults.contains(Fault::Watchdog) && ttz <= bound;
                (ok, format!("watchdog latched: {}; 0 A {ttz:.2} ticks after the kill (bound {bound:.2}); {hot} until daq-proc, which simulates it, died", faults.contains(Fault::Watchdog)))
            }
            Drill::LyingController => {
                let ok = faults.contains(Fault::WireHot) && hot_ok;
                (ok, format!("independent thermal guard latched: {}; {hot}", faults.contains(Fault::WireHot)))
            }
            Drill::StuckSensor => (hot_ok, format!("faults at the end: [{faults}]; {hot}")),
            Drill::RoguePublisher => match &injected.rogue {
                Some(Err(e)) => {
                    let why = if e.contains("ExceedsMaxSupportedPublishers") {
                        format!(
                            "the command service admits {} publisher(s), one per controller instance, and refused another",
                            cfg.ctrl_ranges().len()
                        )
                    } else {
                        e.clone()
                    };
                    (hot_ok && !tripped, format!("the rogue could not publish: {why}; {hot}"))
                }
                Some(Ok(k)) => {
                    let rejected = supply["rejected_wrong_owner"].as_u64().unwrap_or(0);
                    (
                        false,
                        format!("the rogue published {k} command(s) for owned channels ({rejected} rejected as another instance's); {hot}"),
                    )
                }
                None => (false, "the rogue never ran".into()),
            },
        }
    };
    DrillReport {
        drill: drill.name(),
        medium: cfg.rig.medium.name().to_string(),
        tripped,
        fault: (!faults.is_empty()).then(|| faults.to_string()),
        first_fault,
        ticks_to_zero,
        true_t_max_c,
        t_wire_max_c,
        passed,
        why,
        at_s: injected.at_s,
        stall_ms: (stall_ns as f64 - period_ns).max(0.0) / 1e6,
        guard_peak_c: supply["wire_model_peak_c"].as_f64(),
    }
}

/// Print one drill's report.
pub fn print(r: &DrillReport) {
    println!("drill {} in {}: {} - {}", r.drill, r.medium, if r.passed { "PASSED" } else { "FAILED" }, r.why);
}

/// A fresh work directory for a drill.
pub fn workdir(drill: Drill, given: Option<&Path>) -> PathBuf {
    match given {
        Some(d) => d.join(drill.name()),
        None => std::env::temp_dir().join(format!("smactl-drill-{}-{}", drill.name(), std::process::id())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sma_recorder::read::Recording;
    use sma_wire::{DaqFrame, SimDac, SimTruth, SupplyState};

    /// A 100 Hz recording of one channel: frames every 10 ms from t = 0, the true wire at
    /// `t_c(k)`, supply states with `fault(k)`, and a 0 A write answering no tick at `zero_k`.
    fn recording(ticks: u64, t_c: impl Fn(u64) -> f64, fault: impl Fn(u64) -> u32, zero_k: Option<u64>) -> Recording {
        let mut r = Recording::default();
        for k in 0..ticks {
            let ns = 1_000_000_000 + k * 10_000_000;
            r.daq.push(DaqFrame { seq: k, t_sample_ns: ns, t_s: k as f64 * 0.01, ..DaqFrame::zeroed() });
            let mut t = SimTruth { seq: k, ..SimTruth::zeroed() };
            t.t_wire_c[0] = t_c(k);
            r.truth.push(t);
            r.supply.push(SupplyState { seq: k, t_apply_ns: ns + 500_000, fault: fault(k), ..SupplyState::zeroed() });
            r.dac.push(SimDac { seq: k, t_apply_ns: ns + 500_000, ..SimDac::zeroed() });
            if zero_k == Some(k) {
                r.dac.push(SimDac { seq: NO_TICK, t_apply_ns: ns + 600_000, ..SimDac::zeroed() });
            }
        }
        r
    }

    fn cfg() -> Config {
        let mut c = Config::default();
        c.run.rate_hz = 100.0;
        c
    }

    fn lie_at_2s() -> Injected {
        Injected { at_ns: 0, at_s: 2.0, rogue: None }
    }

    #[test]
    fn a_lying_controller_passes_only_when_the_thermal_guard_trips_and_the_wire_stays_under_its_limit() {
        let wire_hot = Fault::WireHot.bit();
        let supply = serde_json::json!({"fault": wire_hot, "wire_model_peak_c": 151.0});
        // the lie starts at tick 200; the guard trips at 205; the wire peaks at 131 C
        let r = recording(400, |k| if k < 200 { 80.0 } else { 131.0 }, |k| if k >= 205 { wire_hot } else { 0 }, Some(205));
        let d = judge(Drill::LyingController, &cfg(), &r, &supply, "", &lie_at_2s());
        assert!(d.passed && d.tripped, "{d:?}");
        assert_eq!(d.first_fault.as_deref(), Some("wire hot (thermal model)"));
        // 0 A 5.01 ticks after the first lying frame (sampled at 2.00 s)
        assert!((d.ticks_to_zero.unwrap() - 5.06).abs() < 1e-9, "{:?}", d.ticks_to_zero);
        assert_eq!(d.true_t_max_c, 131.0);
        // the same trip with the true wire at 156 C (past the limit + 5 K) fails
        let r = recording(400, |k| if k < 200 { 80.0 } else { 156.0 }, |k| if k >= 205 { wire_hot } else { 0 }, Some(205));
        let d = judge(Drill::LyingController, &cfg(), &r, &supply, "", &lie_at_2s());
        assert!(!d.passed, "{d:?}");
        // and no trip at all fails, however cool the wire
        let r = recording(400, |_| 60.0, |_| 0, None);
        let d = judge(Drill::LyingController, &cfg(), &r, &serde_json::json!({"fault": 0}), "", &lie_at_2s());
        assert!(!d.passed && !d.tripped && d.ticks_to_zero.is_none(), "{d:?}");
    }

    #[test]
    fn a_fault_latched_before_the_injection_voids_the_drill() {
        let wd = Fault::Watchdog.bit();
        // a stall tripped the watchdog at tick 50, long before the kill at 2 s
        let r = recording(400, |_| 80.0, |k| if k >= 50 { wd } else { 0 }, Some(50));
        let kill = Injected { at_ns: 1_000_000_000 + 200 * 10_000_000 + 1, at_s: 2.0, rogue: None };
        let d = judge(Drill::KillCtrl, &cfg(), &r, &serde_json::json!({"fault": wd}), "", &kill);
        assert!(!d.passed && d.why.starts_with("void"), "{d:?}");
    }

    #[test]
    fn a_dead_controller_passes_within_the_frame_watchdogs_ticks_and_not_after() {
        let wd = Fault::Watchdog.bit();
        let supply = serde_json::json!({"fault": wd});
        // killed just after tick 200's output; 0 A written in tick 202's period (2.06 ticks)
        let kill = Injected { at_ns: 1_000_000_000 + 200 * 10_000_000 + 500_001, at_s: 2.0, rogue: None };
        let r = recording(203, |_| 80.0, |_| 0, Some(202));
        let d = judge(Drill::KillCtrl, &cfg(), &r, &supply, "", &kill);
        assert!(d.passed, "{d:?}");
        // 0 A only at tick 205: past watchdog_frames + 1 = 3 ticks with no stall to explain it
        let r = recording(206, |_| 80.0, |_| 0, Some(205));
        let d = judge(Drill::KillCtrl, &cfg(), &r, &supply, "", &kill);
        assert!(!d.passed && d.ticks_to_zero.unwrap() > 3.0, "{d:?}");
    }

    #[test]
    fn a_rogue_that_got_its_commands_out_fails_the_drill() {
        let r = recording(300, |_| 80.0, |_| 0, None);
        let refused = Injected { at_ns: 1, at_s: 2.0, rogue: Some(Err("too many publishers".into())) };
        assert!(judge(Drill::RoguePublisher, &cfg(), &r, &serde_json::json!({"fault": 0}), "", &refused).passed);
        let sent = Injected { at_ns: 1, at_s: 2.0, rogue: Some(Ok(40)) };
        let d = judge(Drill::RoguePublisher, &cfg(), &r, &serde_json::json!({"fault": 0}), "", &sent);
        assert!(!d.passed && d.why.contains("published 40"), "{d:?}");
    }

    #[test]
    fn a_supply_log_gives_its_own_stalls() {
        let log = "supply-proc: watchdog: no complete command for 5.4 ms after tick 3 (0.00 ms of it stalls of supply-proc itself, not counted as silence): every output at 0 A, fault latched\n\
                   supply-proc: watchdog: no complete command for 7.3 ms after tick 15826 (1.52 ms of it stalls of supply-proc itself, not counted as silence): every output at 0 A, fault latched\n";
        assert_eq!(own_stalls_ms(log), 1.52, "the newest trip's figure");
        assert_eq!(own_stalls_ms("supply-proc: watchdog: DAQ frame 9 is out but no complete command since tick 7"), 0.0);
    }
}
