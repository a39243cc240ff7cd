//! daq-proc's stage: owns time. Each tick it samples every channel (the simulated rig is the
//! default ADC backend), stamps `seq` and `t_sample`, and publishes a `DaqFrame`.
//!
//! - `realtime`: absolute deadlines on two timerfds taking turns (`sma_os::Ticker`). At tick
//!   k it applies the newest DAC values (supply-proc's answer to tick k-1; a late or missing
//!   answer is a late command and the previous output is held), advances the rig by one
//!   period, samples, publishes.
//! - `lockstep`: samples, publishes, then waits (with a timeout) for the DAC answer to this
//!   very tick before advancing the rig: deterministic, as fast as the chain allows, and bit
//!   for bit the in-process simulation.

use crate::Source;
use serde::Serialize;
use sma_ipc::{Publisher, Subscriber, Transport};
use sma_os::rt::{RtConfig, RtStatus};
use sma_os::WaitTimer;
use sma_runtime::{LoopStats, Process, Stage, StageError, Tick, Timing, Turn};
use sma_settings::{ClockMode, Config};
use sma_wire::{names, role, DaqFrame, LoggerProgress, SimDac, SimTruth};

/// What daq-proc reports when it stops.
#[derive(Serialize)]
pub struct Summary {
    role: &'static str,
    clock: ClockMode,
    stats: LoopStats,
    late_commands: u64,
    rt: RtStatus,
    stopped_by_signal: bool,
    /// Wires stepped by the rig's helper thread (`rt.daq_rig_helper_cpus`; 0: none).
    helper_wires: usize,
}

/// daq-proc, as the runtime starts it.
pub struct DaqProcess {
    /// Where tick 0 lands after a whole period of CLOCK_MONOTONIC (ns).
    pub tick_phase_ns: u64,
    /// Safety drill (`smactl drill stuck-sensor`, simulated rig only): from this simulated
    /// time on, every channel's displacement reads what it read then, while the wire moves.
    pub freeze_sensor_from_s: Option<f64>,
}

/// The stuck-sensor drill: the displacement readings held from a time on.
struct Freeze {
    from_s: f64,
    held: Option<([f64; sma_wire::MAX_CHANNELS], [u16; sma_wire::MAX_CHANNELS])>,
}

impl Freeze {
    fn apply(&mut self, f: &mut DaqFrame) {
        if f.t_s < self.from_s {
            return;
        }
        let (y, code) = *self.held.get_or_insert((f.y_m, f.y_code));
        (f.y_m, f.y_code) = (y, code);
    }
}

/// The sampling stage over transport `T`.
pub struct DaqStage<T: Transport> {
    n: usize,
    n_inst: usize,
    logger: bool,
    bridge: bool,
    clock: ClockMode,
    rate_hz: f64,
    rt: RtConfig,
    rig_helper_cpus: Vec<usize>,
    timing: Timing,
    phase_ns: u64,
    lockstep_timeout_ns: u64,
    src: Source,
    daq: T::Pub<DaqFrame>,
    dac: T::Sub<SimDac>,
    /// The simulated rig's hidden state, beside each frame (simulated backend only).
    truth: Option<(T::Pub<SimTruth>, SimTruth)>,
    /// Lockstep flow control: daq-proc waits while the logger lags (realtime never waits).
    progress: Option<T::Sub<LoggerProgress>>,
    /// What every frame starts from; sampling fills in the rest of each.
    frame: DaqFrame,
    d: SimDac,
    prog: LoggerProgress,
    logger_seq: u64,
    late: u64,
    last_dac_seq: Option<u64>,
    ticker: Option<sma_os::Ticker>,
    k: u64,
    freeze: Option<Freeze>,
}

impl Process for DaqProcess {
    type Stage<T: Transport> = DaqStage<T>;

    fn node_name(&self) -> String {
        "daq-proc".into()
    }

    fn open<T: Transport>(self, cfg: &Config, tp: &T) -> Result<DaqStage<T>, StageError> {
        let n = cfg.run.channels;
        let src = Source::open(cfg, n).map_err(|e| StageError::Stage(e.to_string()))?;
        if self.freeze_sensor_from_s.is_some() && !cfg.simulated() {
            return Err(StageError::Config(format!(
                "--freeze-sensor-from-s is a safety drill for the simulated rig, and {} drives hardware (hw.backend)",
                cfg.source
            )));
        }
        let svc = |leaf| cfg.ipc.service(leaf);
        let daq = tp.publisher::<DaqFrame>(&svc(names::DAQ), 1)?;
        let dac = tp.subscriber::<SimDac>(&svc(names::SIM_DAC), 1)?;
        // only for a logger that records it (a drill's among them)
        let truth = if src.has_truth() && cfg.pipeline.logger && cfg.logger.record_truth {
            Some((tp.publisher::<SimTruth>(&svc(names::SIM_TRUTH), 1)?, SimTruth { n_channels: n as u32, ..SimTruth::zeroed() }))
        } else {
            None
        };
        let timing = Timing::of(cfg);
        let progress = if cfg.pipeline.logger && !timing.realtime {
            Some(tp.subscriber::<LoggerProgress>(&svc(names::LOGGER_PROGRESS), 1)?)
        } else {
            None
        };
        Ok(DaqStage {
            n,
            n_inst: cfg.ctrl_ranges().len(),
            logger: cfg.pipeline.logger,
            bridge: cfg.pipeline.bridge,
            clock: cfg.run.clock,
            rate_hz: cfg.run.rate_hz,
            rt: cfg.rt.daq.clone(),
            rig_helper_cpus: cfg.rt.daq_rig_helper_cpus.clone(),
            timing,
            phase_ns: self.tick_phase_ns,
            lockstep_timeout_ns: (cfg.pipeline.lockstep_timeout_s * 1e9) as u64,
            src,
            daq,
            dac,
            truth,
            progress,
            frame: DaqFrame { n_channels: n as u32, ..DaqFrame::zeroed() },
            d: SimDac::zeroed(),
            prog: LoggerProgress::zeroed(),
            logger_seq: 0,
            late: 0,
            last_dac_seq: None,
            ticker: None,
            k: 0,
            freeze: self.freeze_sensor_from_s.map(|from_s| Freeze { from_s, held: None }),
        })
    }
}

/// Sample tick `k` into the sample the frame is sent in (no copy before the send) and
/// notify. Returns the frame's sample and publish stamps, or the source's error (nothing is
/// sent then).
fn sample_and_send<P: Publisher<DaqFrame>>(
    daq: &P,
    template: &DaqFrame,
    src: &mut Source,
    k: u64,
    t_s: f64,
    flags: u32,
    freeze: Option<&mut Freeze>,
) -> Result<Result<(u64, u64), crate::SourceError>, StageError> {
    let mut out = Ok((0, 0));
    daq.publish_in_place(template, |f| {
        f.flags = flags;
        let t_sample = sma_os::now_ns();
        f.t_sample_ns = t_sample;
        if let Err(e) = src.sample(f, k, t_s) {
            out = Err(e);
            return None;
        }
        if let Some(fz) = freeze {
            fz.apply(f);
        }
        let t_publish = sma_os::now_ns();
        f.t_publish_ns = t_publish;
        out = Ok((t_sample, t_publish));
        Some(true)
    })?;
    Ok(out)
}

impl<T: Transport> DaqStage<T> {
    /// The rig's hidden state as of tick k's sample, after the frame has left (nobody
    /// waits for it: no notification).
    fn publish_truth(&mut self, k: u64, t_s: f64, t_sample: u64) -> Result<(), StageError> {
        let Some((p, template)) = &self.truth else { return Ok(()) };
        let src = &self.src;
        p.publish_in_place(template, |m| {
            m.seq = k;
            m.t_s = t_s;
            m.t_sample_ns = t_sample;
            src.truth(m);
            Some(false)
        })?;
        Ok(())
    }

    /// Lockstep: at most LAG frames ahead of the logger (its queues hold them all); a
    /// logger that stopped answering costs the recording, not the run.
    fn wait_for_logger(&mut self, timer: &mut WaitTimer) -> Result<(), StageError> {
        const LAG: u64 = 64;
        let Some(p) = &self.progress else { return Ok(()) };
        let k = self.k;
        let give_up = sma_os::now_ns() + self.lockstep_timeout_ns;
        while k > self.logger_seq + LAG {
            while p.take(&mut self.prog)? {
                self.logger_seq = self.logger_seq.max(self.prog.daq_seq);
            }
            let now = sma_os::now_ns();
            if k <= self.logger_seq + LAG || now >= give_up || sma_os::stop_requested() || p.publishers() == 0 {
                break;
            }
            p.wait_until(timer, give_up.min(now + 10_000_000));
        }
        Ok(())
    }

    /// Lockstep: the answer to tick k, within the lockstep timeout; false when a stop was
    /// requested meanwhile.
    fn wait_for_answer(&mut self, timer: &mut WaitTimer, t_publish: u64) -> Result<bool, StageError> {
        let k = self.k;
        let give_up = t_publish + self.lockstep_timeout_ns;
        loop {
            let mut got = false;
            while self.dac.take(&mut self.d)? {
                got |= self.d.seq == k;
            }
            if got {
                return Ok(true);
            }
            if sma_os::stop_requested() {
                return Ok(false);
            }
            if sma_os::now_ns() >= give_up {
                return Err(StageError::Stage(format!(
                    "lockstep: no answer to tick {k} on service `{}` within {} s (supply-proc or ctrl-proc stopped?)",
                    self.dac.name(),
                    self.lockstep_timeout_ns as f64 / 1e9
                )));
            }
            self.dac.wait_until(timer, give_up);
        }
    }
}

impl<T: Transport> Stage<T> for DaqStage<T> {
    type Summary = Summary;

    fn name(&self) -> String {
        "daq-proc".into()
    }

    fn health_id(&self) -> (String, u32) {
        ("daq".into(), role::DAQ)
    }

    fn rt_config(&self, _cfg: &Config) -> RtConfig {
        self.rt.clone()
    }

    // every controller instance, supply-proc (its frame watchdog), the logger and the
    // bridge subscribed, supply-proc publishing
    fn missing_peers(&self) -> Option<String> {
        let want = self.n_inst + 1 + self.logger as usize + self.bridge as usize;
        let (subs, pubs) = (self.daq.subscribers(), self.dac.publishers());
        (subs < want || pubs < 1).then(|| {
            format!(
                "service `{}` has {subs} of {want} subscribers (ctrl-proc x{}{} and supply-proc) and service `{}` has {pubs} publisher(s) (supply-proc)",
                self.daq.name(),
                self.n_inst,
                match (self.logger, self.bridge) {
                    (true, true) => ", logger-proc, bridge-proc",
                    (true, false) => ", logger-proc",
                    (false, true) => ", bridge-proc",
                    _ => "",
                },
                self.dac.name()
            )
        })
    }

    fn connected(&mut self) -> String {
        // after the real-time setup, which the helper inherits
        let mut helper = String::new();
        if !self.rig_helper_cpus.is_empty() {
            match self.src.start_split(self.rig_helper_cpus.clone()) {
                Ok(()) if self.src.helper_wires() > 0 => {
                    helper =
                        format!(", {} of the rig's wires on a helper thread on CPUs {:?}", self.src.helper_wires(), self.rig_helper_cpus)
                }
                Ok(()) => {}
                Err(e) => eprintln!("warning: daq-proc: no helper thread for the rig ({e}): every wire on the loop's thread"),
            }
        }
        self.daq.update_connections();
        std::thread::sleep(std::time::Duration::from_millis(20));
        format!("daq: {} channels at {} Hz, {:?} clock, peers up{helper}", self.n, self.rate_hz, self.clock)
    }

    fn turn(&mut self, t: &mut Tick<'_, T>) -> Result<Turn, StageError> {
        let (k, n, period_ns) = (self.k, self.n, self.timing.period_ns);
        if k >= self.timing.n_ticks {
            return Ok(Turn::Stop);
        }
        let dt = 1.0 / self.rate_hz;
        if t.warm_up() {
            self.daq.update_connections();
        }
        let (t_sample, t_publish);
        if self.timing.realtime {
            // tick 0 on the grid of whole periods of CLOCK_MONOTONIC (another loop can then
            // tick a known fraction of a period apart: smactl bench --interleave)
            if self.ticker.is_none() {
                let t0 = sma_os::grid_tick(sma_os::now_ns() + 5 * period_ns, period_ns, self.phase_ns);
                self.ticker = Some(sma_os::Ticker::new(t0, period_ns).map_err(|e| StageError::Stage(format!("timerfd: {e}")))?);
            }
            let deadline = self.ticker.as_mut().map(|tk| tk.wait(k)).unwrap_or(0);
            let wake = sma_os::now_ns();
            // the newest DAC answer
            while self.dac.take(&mut self.d)? {
                self.last_dac_seq = Some(self.d.seq);
                self.src.set_dac(&self.d, n);
            }
            self.dac.release_taken();
            let mut flags = 0;
            if k > 0 && self.last_dac_seq != Some(k - 1) {
                self.late += 1;
                flags = 1;
            }
            if k > 0 {
                self.src.advance(dt).map_err(|e| StageError::Stage(format!("tick {k}: {e}")))?;
            }
            // no frame on a sampling error: supply-proc's watchdog takes every output to 0 A
            (t_sample, t_publish) = sample_and_send(&self.daq, &self.frame, &mut self.src, k, k as f64 * dt, flags, self.freeze.as_mut())?
                .map_err(|e| StageError::Stage(format!("tick {k}: {e}")))?;
            t.done(t_sample, wake);
            self.publish_truth(k, k as f64 * dt, t_sample)?;
            // late when the frame left after its period: not when the send returned, which
            // on a shared core is after ctrl-proc and supply-proc have run (they preempt us
            // at the notification)
            if t_publish > deadline + period_ns {
                t.stats.deadline_misses += 1;
            }
        } else {
            self.wait_for_logger(t.timer)?;
            (t_sample, t_publish) = sample_and_send(&self.daq, &self.frame, &mut self.src, k, k as f64 * dt, 0, self.freeze.as_mut())?
                .map_err(|e| StageError::Stage(format!("tick {k}: {e}")))?;
            self.publish_truth(k, k as f64 * dt, t_sample)?;
            if !self.wait_for_answer(t.timer, t_publish)? {
                return Ok(Turn::Stop);
            }
            self.src.set_dac(&self.d, n);
            self.src.advance(dt).map_err(|e| StageError::Stage(format!("tick {k}: {e}")))?;
            t.done(t_sample, t_sample);
        }
        t.health(t_publish, 0);
        self.k += 1;
        Ok(Turn::Go)
    }

    fn finish(&mut self, stats: LoopStats, rt: RtStatus) -> Result<Summary, StageError> {
        eprintln!(
            "daq-proc: {} ticks, {} deadline misses, {} late commands, worst cycle {:.1} us, {} heap allocations in the loop ({} pool blocks for {} publishes)",
            stats.ticks,
            stats.deadline_misses,
            self.late,
            stats.worst_cycle_ns as f64 / 1e3,
            stats.loop_allocs,
            stats.loop_pool_allocs,
            stats.loop_publishes
        );
        Ok(Summary {
            role: "daq",
            clock: self.clock,
            stats,
            late_commands: self.late,
            rt,
            stopped_by_signal: sma_os::stop_requested(),
            helper_wires: self.src.helper_wires(),
        })
    }
}
