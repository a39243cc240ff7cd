//! The configured rig for `smactl calibrate` and `smactl tune` when it is not the in-process
//! simulation: daq-proc and supply-proc are started as `smactl up` starts them, and smactl
//! takes the controller's place, answering every DAQ frame with a command. Every guard of
//! supply-proc stays in force: 0 A on every output before anything commands, commands
//! clamped to i_max, the frame and command watchdogs, the over-temperature and stroke
//! guards, 0 A when it stops. A guard that trips ends the experiment with its fault named:
//! an experiment that went on against 0 A outputs would measure nothing.
//!
//! On a board (`hw.backend = "comedi"`) the run is in real time; on the shared fake board
//! (`"fake"`) the config's clock decides, so the whole hardware path (board codes, ranges,
//! guards) can be run in lockstep in a test.

use crate::calibrate::{CalIo, Reading};
use crate::up::{self, Proc};
use sma_ipc::Transport;
use sma_runtime::proc::CommonArgs;
use sma_settings::config::ClockMode;
use sma_settings::Config;
use sma_wire::{names, DaqFrame, FaultSet, SupplyCmd, SupplyState};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Why the rig stopped answering an experiment.
#[derive(Debug, Clone, PartialEq)]
pub enum RigIoError {
    /// The pipeline could not be started (a binary missing, a port that would not open).
    Start(String),
    /// No DAQ frame within the wait (a process died or stalled); what its log says.
    NoFrame {
        /// The tick waited for.
        seq: u64,
        /// How long (s).
        waited_s: f64,
        /// The processes that have exited, with their status and last log lines.
        exited: String,
    },
    /// supply-proc latched a fault: every output is at 0 A.
    Fault {
        /// The tick.
        seq: u64,
        /// The faults.
        faults: FaultSet,
    },
    /// supply-proc rejected or clamped a command (above i_max, or not a number).
    Rejected {
        /// The tick.
        seq: u64,
        /// Commands rejected or clamped so far.
        count: u64,
    },
    /// A send or receive failed.
    Ipc(String),
}

impl std::fmt::Display for RigIoError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RigIoError::Start(why) => write!(f, "starting daq-proc and supply-proc: {why}"),
            RigIoError::NoFrame { seq, waited_s, exited } => {
                write!(f, "no DAQ frame {seq} within {waited_s:.1} s")?;
                if exited.is_empty() {
                    write!(f, " (daq-proc and supply-proc still run: stalled?)")
                } else {
                    write!(f, ": {exited}")
                }
            }
            RigIoError::Fault { seq, faults } => {
                write!(f, "supply-proc latched a fault at tick {seq} ({faults}): every output is at 0 A, the experiment stopped")?;
                if faults.contains(sma_wire::Fault::Stroke) {
                    // calibration drives the wire to its full stroke on purpose
                    write!(f, "; the calibration moves the wire through its whole stroke: set safety.y_max_m above it")?;
                }
                Ok(())
            }
            RigIoError::Rejected { seq, count } => write!(
                f,
                "supply-proc rejected or clamped {count} command(s) by tick {seq}: the experiment asked for more than controller.i_max allows"
            ),
            RigIoError::Ipc(why) => write!(f, "{why}"),
        }
    }
}

impl std::error::Error for RigIoError {}

/// smactl's ports in the run, declared before the node they live on so that they close first.
struct Ports {
    daq: <sma_ipc::Iox as Transport>::Sub<DaqFrame>,
    cmd_out: <sma_ipc::Iox as Transport>::Pub<SupplyCmd>,
    state_in: <sma_ipc::Iox as Transport>::Sub<SupplyState>,
    _tp: sma_ipc::Iox,
}

fn closed() -> RigIoError {
    RigIoError::Ipc("the experiment's ports are closed".into())
}

/// The rig through daq-proc and supply-proc, with this process as the controller of every
/// channel: channel 0 gets the experiment's current, every other channel 0 A.
pub struct PipelineRig {
    cfg: Config,
    procs: Vec<Proc>,
    workdir: PathBuf,
    /// The ports and their node; taken (closed) before the run's IPC files are removed.
    ports: Option<Ports>,
    frame: DaqFrame,
    cmd: SupplyCmd,
    state: SupplyState,
    timer: sma_os::WaitTimer,
    dt: f64,
    /// The law's own temperature estimate from the config's (rough) alpha and beta, which
    /// supply-proc's over-temperature guard checks as it checks a controller's.
    t_hat: f64,
    ad: f64,
    bd: f64,
    /// The longest wait for a frame (s).
    wait_s: f64,
}

impl PipelineRig {
    /// Start daq-proc and supply-proc on `cfg` (its own file, `cfg.source`) at `rate_hz`
    /// with a private IPC prefix; their logs and summaries go to `workdir`. Returns once the first frame
    /// has arrived.
    pub fn start(cfg: &Config, rate_hz: f64, workdir: &Path) -> Result<PipelineRig, RigIoError> {
        let start_err = |e: String| RigIoError::Start(e);
        if cfg.source.is_empty() || !Path::new(&cfg.source).exists() {
            return Err(start_err(format!("the config must be a file the processes can read (got `{}`)", cfg.source)));
        }
        let bins = up::find_bins(&["daq-proc", "supply-proc"]).map_err(|e| start_err(e.to_string()))?;
        std::fs::create_dir_all(workdir).map_err(|e| start_err(format!("{}: {e}", workdir.display())))?;
        let prefix = format!("{}exp{}-", cfg.ipc.prefix, std::process::id());
        let common = CommonArgs {
            config: Some(PathBuf::from(&cfg.source)),
            ipc_prefix: Some(prefix.clone()),
            until_stopped: true,
            experiment: true,
            rate: Some(rate_hz),
            ..CommonArgs::default()
        };
        // what the processes will load: the same overrides, validated the same way (the
        // queue depth every port of the run must share is set by it)
        let run_cfg = common.load().map_err(|e| start_err(e.to_string()))?;
        sma_os::install_signal_handlers();
        let svc = |leaf| run_cfg.ipc.service(leaf);
        let tp = sma_ipc::Iox::open(&run_cfg.ipc, "smactl-experiment").map_err(|e| start_err(e.to_string()))?;
        // opened before the processes exist: daq-proc counts this subscriber, supply-proc
        // this publisher, before they start
        let daq = tp.subscriber::<DaqFrame>(&svc(names::DAQ), 1).map_err(|e| start_err(e.to_string()))?;
        let cmd_out = tp.publisher::<SupplyCmd>(&svc(names::SUPPLY_CMD), 1).map_err(|e| start_err(e.to_string()))?;
        let state_in = tp.polled_subscriber::<SupplyState>(&svc(names::SUPPLY_STATE), 1).map_err(|e| start_err(e.to_string()))?;
        let args = common.to_args();
        let mut procs = Vec::new();
        // supply-proc first: its outputs are at 0 A before daq-proc samples anything
        for (name, bin) in [("supply", "supply-proc"), ("daq", "daq-proc")] {
            match up::spawn(&bins, &args, workdir, name, bin, &[]) {
                Ok(p) => procs.push(p),
                Err(e) => {
                    up::stop_all(&mut procs, Duration::from_millis(800));
                    let _ = run_cfg.ipc.remove_leftovers();
                    return Err(start_err(e.to_string()));
                }
            }
        }
        let n = run_cfg.run.channels;
        let dt = 1.0 / run_cfg.run.rate_hz;
        let p = run_cfg.law_params(0);
        let ad = (-p.alpha * dt).exp();
        let mut cmd = SupplyCmd::zeroed();
        (cmd.instance, cmd.ch_begin, cmd.ch_end) = (0, 0, n as u32);
        // a lockstep run waits for its peers and then for us; realtime frames come every
        // period, so a few watchdog spans of silence mean a process is gone
        let wait_s = match run_cfg.run.clock {
            ClockMode::Lockstep => run_cfg.pipeline.lockstep_timeout_s,
            ClockMode::Realtime => (10.0 * dt).max(0.5),
        };
        let mut rig = PipelineRig {
            cfg: run_cfg.clone(),
            procs,
            workdir: workdir.to_path_buf(),
            ports: Some(Ports { daq, cmd_out, state_in, _tp: tp }),
            frame: DaqFrame::zeroed(),
            cmd,
            state: SupplyState::zeroed(),
            timer: sma_os::WaitTimer::new().map_err(|e| start_err(format!("timerfd: {e}")))?,
            dt,
            t_hat: 0.0,
            ad,
            bd: p.beta * (1.0 - ad) / p.alpha,
            wait_s,
        };
        // in real time this loop is the controller, and supply-proc's command watchdog expects
        // it to answer as one: the controller's real-time settings (after the processes are
        // started, so that they do not inherit them)
        if run_cfg.run.clock == ClockMode::Realtime {
            if let Err(e) = sma_os::rt::apply(&run_cfg.rt.ctrl_of(0), "smactl (experiment)") {
                rig.shut_down();
                return Err(start_err(e.to_string()));
            }
        }
        // the first frame waits for both processes to start and find their peers
        let first = run_cfg.pipeline.peer_timeout_s + wait_s;
        if let Err(e) = rig.next_frame(0, first) {
            rig.shut_down();
            return Err(e);
        }
        Ok(rig)
    }

    /// Wait for the frame after the one held (`seq` of the first), at most `wait_s`.
    fn next_frame(&mut self, seq: u64, wait_s: f64) -> Result<(), RigIoError> {
        let t0 = sma_os::now_ns();
        let give_up = t0 + (wait_s * 1e9) as u64;
        loop {
            let daq = &self.ports.as_ref().ok_or_else(closed)?.daq;
            while daq.take(&mut self.frame).map_err(|e| RigIoError::Ipc(e.to_string()))? {
                if self.frame.seq >= seq {
                    return Ok(());
                }
            }
            let now = sma_os::now_ns();
            if now >= give_up || sma_os::stop_requested() {
                return Err(RigIoError::NoFrame { seq, waited_s: wait_s, exited: self.exited() });
            }
            // in short steps: a process that died must be noticed without waiting it all
            daq.wait_until(&mut self.timer, give_up.min(now + 100_000_000));
            if !self.exited().is_empty() {
                return Err(RigIoError::NoFrame { seq, waited_s: (sma_os::now_ns() - t0) as f64 / 1e9, exited: self.exited() });
            }
        }
    }

    /// The processes that have exited: name, status, the last lines of the log.
    fn exited(&mut self) -> String {
        let mut out = Vec::new();
        for p in self.procs.iter_mut() {
            if let Some(st) = p.exited() {
                out.push(format!("{} exited ({st}); its log {} ends:\n{}", p.name, p.log.display(), up::tail(&p.log, 5)));
            }
        }
        out.join("\n")
    }

    /// supply-proc's newest state: a latched fault or a rejected command ends the experiment.
    fn check_supply(&mut self) -> Result<(), RigIoError> {
        let state_in = &self.ports.as_ref().ok_or_else(closed)?.state_in;
        while state_in.take(&mut self.state).map_err(|e| RigIoError::Ipc(e.to_string()))? {}
        if self.state.fault != 0 {
            return Err(RigIoError::Fault { seq: self.state.seq, faults: FaultSet::from_bits(self.state.fault) });
        }
        if self.state.rejected > 0 {
            return Err(RigIoError::Rejected { seq: self.state.seq, count: self.state.rejected });
        }
        Ok(())
    }

    /// Stop the processes in the safe order (daq-proc, then supply-proc, which writes 0 A as
    /// it exits) and remove the run's IPC files. Returns what failed.
    pub fn stop(mut self) -> Result<(), RigIoError> {
        let failed = self.shut_down();
        if failed.is_empty() {
            Ok(())
        } else {
            Err(RigIoError::Start(format!("stopping: {failed} (logs in {})", self.workdir.display())))
        }
    }

    fn shut_down(&mut self) -> String {
        // the last command is 0 A on every channel, whatever the experiment left
        self.cmd.i_cmd_a = [0.0; sma_wire::MAX_CHANNELS];
        let _ = self.publish();
        up::stop_all(&mut self.procs, Duration::from_millis(800));
        let mut failed = Vec::new();
        for p in self.procs.iter_mut() {
            if let Some(st) = p.exited() {
                // SIGTERM is how they are stopped: a clean exit either way
                if !st.starts_with("exit status 0") && !st.contains("SIGTERM") {
                    failed.push(format!("{} {st}", p.name));
                }
            }
        }
        self.procs.clear();
        self.ports = None;
        let _ = self.cfg.ipc.remove_leftovers();
        failed.join(", ")
    }

    fn publish(&mut self) -> Result<(), RigIoError> {
        let f = &self.frame;
        (self.cmd.seq, self.cmd.t_sample_ns, self.cmd.t_daq_publish_ns) = (f.seq, f.t_sample_ns, f.t_publish_ns);
        let now = sma_os::now_ns();
        (self.cmd.t_ctrl_recv_ns, self.cmd.t_ctrl_publish_ns) = (now, now);
        self.ports.as_ref().ok_or_else(closed)?.cmd_out.send(&self.cmd).map(|_| ()).map_err(|e| RigIoError::Ipc(e.to_string()))
    }
}

impl CalIo for PipelineRig {
    fn tick(&mut self, amps: f64) -> Result<Reading, RigIoError> {
        self.check_supply()?;
        let n = self.cfg.run.channels;
        self.cmd.i_cmd_a[0] = amps;
        let u = amps * amps;
        self.t_hat = self.ad * self.t_hat + self.bd * u;
        for ch in 0..n {
            self.cmd.t_hat_c[ch] = if ch == 0 { self.t_hat } else { 0.0 };
            self.cmd.y_m[ch] = self.frame.y_m[ch];
        }
        self.publish()?;
        let seq = self.frame.seq + 1;
        self.next_frame(seq, self.wait_s)?;
        Ok(Reading { y: self.frame.y_m[0], i: self.frame.i_meas_a[0] })
    }
    fn dt(&self) -> f64 {
        self.dt
    }
}

impl Drop for PipelineRig {
    fn drop(&mut self) {
        if !self.procs.is_empty() {
            self.shut_down();
        }
    }
}

/// Run experiment `f` (`doing`: "calibrate" or "tune") on the configured backend through
/// daq-proc and supply-proc at `rate_hz`, and stop them whatever it returned. The processes'
/// logs are kept in a temporary directory when something failed (the error names it) and
/// removed otherwise.
pub fn run_experiment<R, E: std::fmt::Display>(
    cfg: &Config,
    rate_hz: f64,
    doing: &str,
    f: impl FnOnce(&mut PipelineRig) -> Result<R, E>,
) -> anyhow::Result<R> {
    let dir = std::env::temp_dir().join(format!("smactl-{doing}-{}", std::process::id()));
    let name =
        |e: String| anyhow::anyhow!("{}: {doing} through daq-proc and supply-proc: {e} (process logs in {})", cfg.source, dir.display());
    eprintln!(
        "{doing}: on hw.backend = \"{}\" through daq-proc and supply-proc at {rate_hz} Hz, every guard on",
        format!("{:?}", cfg.hw.backend).to_lowercase()
    );
    let mut rig = PipelineRig::start(cfg, rate_hz, &dir).map_err(|e| name(e.to_string()))?;
    let out = f(&mut rig);
    let stopped = rig.stop();
    let out = out.map_err(|e| name(e.to_string()))?;
    stopped.map_err(|e| name(e.to_string()))?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(out)
}
