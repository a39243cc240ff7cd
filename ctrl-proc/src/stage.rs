//! ctrl-proc's stage: one controller instance's channels, on every DAQ frame, over any
//! transport. The law writes each command straight into the sample it is sent in.

use crate::checkpoint::{self, Handoff, Saved};
use crate::tick::{ChannelFigures, CtrlTick};
use serde::Serialize;
use sma_ipc::{Publisher, Subscriber, Transport};
use sma_os::rt::{RtConfig, RtStatus};
use sma_runtime::{LoopStats, Process, Stage, StageError, Tick, Timing, Turn};
use sma_settings::Config;
use sma_wire::{names, role, CtrlCommand, CtrlState, DaqFrame, SupplyCmd};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// What a ctrl-proc instance reports when it stops.
#[derive(Serialize)]
pub struct Summary {
    role: &'static str,
    instance: usize,
    channels: [usize; 2],
    stats: LoopStats,
    compute_p50_ns: u64,
    compute_max_ns: u64,
    /// Operators' commands applied (holds and releases of owned channels).
    commands_applied: u64,
    figures: Vec<ChannelFigures>,
    rt: RtStatus,
}

/// A ctrl-proc instance, as the runtime starts it.
pub struct CtrlProcess {
    /// Which `pipeline.ctrl_instances` entry it runs.
    pub instance: usize,
    /// Where each owned channel's adapted model is kept (warm start, checkpoints).
    pub save_models: Option<PathBuf>,
    /// Safety drill (`smactl drill lying-controller`, simulated rig only): from this
    /// simulated time on, report a 20 C wire and command i_max on every owned channel,
    /// whatever the law says.
    pub lie_from_s: Option<f64>,
}

/// The lying controller's report: a cool wire, whatever it is.
const LIE_T_HAT_C: f64 = 20.0;

/// The control stage over transport `T`.
pub struct CtrlStage<T: Transport> {
    instance: usize,
    range: [usize; 2],
    logger: bool,
    rt: RtConfig,
    timing: Timing,
    work: CtrlTick,
    daq: T::Sub<DaqFrame>,
    /// Operators' commands (bridge-proc's remote commands), polled once a turn.
    commands: T::Sub<CtrlCommand>,
    command: CtrlCommand,
    commands_applied: u64,
    cmd_out: T::Pub<SupplyCmd>,
    state_out: T::Pub<CtrlState>,
    /// What every command starts from; the law fills in the rest of each.
    cmd: SupplyCmd,
    st: CtrlState,
    last_seq: Option<u64>,
    compute: hdrhistogram::Histogram<u64>,
    idle_ns: u64,
    idle_limit_ns: u64,
    wait_step_ns: u64,
    next_due: u64,
    handoff: Arc<Handoff>,
    saver: Option<std::thread::JoinHandle<()>>,
    saver_stop: Arc<AtomicBool>,
    save_models: Option<PathBuf>,
    /// The drill's lie: from when (s), and the i_max of each owned channel.
    lie: Option<(f64, Vec<f64>)>,
}

impl Process for CtrlProcess {
    type Stage<T: Transport> = CtrlStage<T>;

    fn node_name(&self) -> String {
        format!("ctrl-proc-{}", self.instance)
    }

    fn open<T: Transport>(self, cfg: &Config, tp: &T) -> Result<CtrlStage<T>, StageError> {
        let ranges = cfg.ctrl_ranges();
        let [b, e] = *ranges.get(self.instance).ok_or_else(|| {
            StageError::Config(format!(
                "--instance {}: the config has {} controller instance(s) (pipeline.ctrl_instances)",
                self.instance,
                ranges.len()
            ))
        })?;
        let mut work = CtrlTick::new(cfg, b..e).map_err(|e| StageError::Config(e.to_string()))?;
        if self.lie_from_s.is_some() && !cfg.simulated() {
            return Err(StageError::Config(format!(
                "--lie-from-s is a safety drill for the simulated rig, and {} drives hardware (hw.backend)",
                cfg.source
            )));
        }
        let lie = self.lie_from_s.map(|t| (t, (b..e).map(|ch| cfg.law_params(ch).i_max.min(cfg.rig.supply.i_max)).collect()));
        // warm start from the last checkpoint, channel by channel; a bad file is named and
        // set aside, and that channel starts as the config says
        let handoff = Arc::new(Handoff::new(work.weight_count()));
        let saver_stop = Arc::new(AtomicBool::new(false));
        let mut saver = None;
        if let Some(dir) = &self.save_models {
            std::fs::create_dir_all(dir).map_err(|e| StageError::Stage(format!("--save-models {}: {e}", dir.display())))?;
            let mut warm = Vec::new();
            for ch in b..e {
                let template = work.controller(ch - b).model().clone();
                match checkpoint::load(dir, ch, &template) {
                    Saved::None => {}
                    Saved::Model(m) => {
                        work.warm_start(ch, m).map_err(|e| StageError::Stage(e.to_string()))?;
                        warm.push(ch);
                    }
                    Saved::Bad(why) => eprintln!("ctrl-proc: channel {ch}: not warm-started: {why} (moved aside to .bad)"),
                }
            }
            if let (Some(first), Some(last)) = (warm.first(), warm.last()) {
                eprintln!(
                    "ctrl-proc: warm start: {} of {} channels ({first}..={last}) from the checkpoints in {}",
                    warm.len(),
                    e - b,
                    dir.display()
                );
            }
            let templates = work.controllers().iter().map(|c| sma_law::model_file::ModelFile::from_model(c.model())).collect();
            // started here, before the real-time settings, so it runs SCHED_OTHER on any CPU
            let every = std::time::Duration::from_secs_f64(cfg.pipeline.model_save_s);
            saver = Some(
                checkpoint::spawn_saver(dir.clone(), b, templates, handoff.clone(), every, saver_stop.clone())
                    .map_err(|e| StageError::Stage(format!("model saver thread: {e}")))?,
            );
        }
        let n_inst = ranges.len();
        let svc = |leaf| cfg.ipc.service(leaf);
        let commands = tp.polled_subscriber::<CtrlCommand>(&svc(names::CTRL_COMMAND), sma_wire::ctrl_command::PUBLISHERS)?;
        let daq = tp.subscriber::<DaqFrame>(&svc(names::DAQ), 1)?;
        let cmd_out = tp.publisher::<SupplyCmd>(&svc(names::SUPPLY_CMD), n_inst)?;
        let state_out = tp.publisher::<CtrlState>(&svc(names::CTRL_STATE), n_inst)?;
        let timing = Timing::of(cfg);
        let mut cmd = SupplyCmd::zeroed();
        let mut st = CtrlState::zeroed();
        (cmd.instance, cmd.ch_begin, cmd.ch_end) = (self.instance as u32, b as u32, e as u32);
        (st.instance, st.ch_begin, st.ch_end) = (self.instance as u32, b as u32, e as u32);
        Ok(CtrlStage {
            instance: self.instance,
            range: [b, e],
            logger: cfg.pipeline.logger,
            rt: cfg.rt.ctrl_of(self.instance),
            timing,
            work,
            daq,
            commands,
            command: CtrlCommand::zeroed(),
            commands_applied: 0,
            cmd_out,
            state_out,
            cmd,
            st,
            last_seq: None,
            compute: sma_runtime::stats::latency_histogram(),
            idle_ns: 0,
            idle_limit_ns: (cfg.pipeline.peer_timeout_s * 1e9) as u64,
            // a lost wake-up must cost at most one period in realtime
            wait_step_ns: if timing.realtime { timing.period_ns.max(100_000) } else { 100_000_000 },
            next_due: 0,
            handoff,
            saver,
            saver_stop,
            save_models: self.save_models,
            lie,
        })
    }
}

impl<T: Transport> Stage<T> for CtrlStage<T> {
    type Summary = Summary;

    fn name(&self) -> String {
        format!("ctrl-proc-{}", self.instance)
    }

    fn health_id(&self) -> (String, u32) {
        (format!("ctrl{}", self.instance), role::CTRL)
    }

    fn rt_config(&self, _cfg: &Config) -> RtConfig {
        self.rt.clone()
    }

    // supply-proc (and the logger) must hear the commands before the first frame arrives
    fn missing_peers(&self) -> Option<String> {
        let want = 1 + self.logger as usize;
        let have = self.cmd_out.subscribers();
        (have < want).then(|| {
            format!(
                "service `{}` has {have} of {want} subscribers (supply-proc{})",
                self.cmd_out.name(),
                if self.logger { ", logger-proc" } else { "" }
            )
        })
    }

    fn connected(&mut self) -> String {
        self.cmd_out.update_connections();
        self.state_out.update_connections();
        let [b, e] = self.range;
        format!("ctrl-proc-{}: channels {b}..{e}, supply-proc connected", self.instance)
    }

    fn turn(&mut self, t: &mut Tick<'_, T>) -> Result<Turn, StageError> {
        let (realtime, period_ns) = (self.timing.realtime, self.timing.period_ns);
        // in realtime the wait ends half a period after the frame after next is due: never
        // in phase with a frame (a timeout there would delay the frame's wake-up), and
        // after the DAQ tick whose timer is armed, so that arming it does not reprogram the
        // CPU's clock event (sma_os::Ticker); a lost wake-up costs at most 1.5 periods
        // an operator's command applies from the next frame on (the channel's owner takes it;
        // every instance sees every command)
        while self.commands.take(&mut self.command)? {
            if self.work.command(&self.command) {
                self.commands_applied += 1;
            }
        }
        let now = sma_os::now_ns();
        let step = if realtime && self.next_due > now { self.next_due - now } else { self.wait_step_ns };
        if !self.daq.wait_until(t.timer, now + step) {
            // no frame: fall through to a receive anyway (a lost wake-up must not stall us)
            self.idle_ns += step;
        }
        // each frame is read where it lies (no copy before the law's work)
        while let Some(frame) = self.daq.take_ref()? {
            self.idle_ns = 0;
            if t.warm_up() {
                self.cmd_out.update_connections();
                self.state_out.update_connections();
            }
            let t_recv = sma_os::now_ns();
            t.stats.gaps += sma_runtime::stats::gap(&mut self.last_seq, frame.seq);
            self.next_due = frame.t_sample_ns + 2 * period_ns + period_ns / 2;
            let mut t_pub = 0;
            let mut last = true;
            let (work, st, daq, lie, b) = (&mut self.work, &mut self.st, &self.daq, &self.lie, self.range[0]);
            self.cmd_out.publish_in_place(&self.cmd, |c| {
                work.step(&frame, c, st);
                if let Some((_, i_max)) = lie.as_ref().filter(|(from, _)| frame.t_s >= *from) {
                    for (k, i) in i_max.iter().enumerate() {
                        (c.i_cmd_a[b + k], c.t_hat_c[b + k]) = (*i, LIE_T_HAT_C);
                        (st.i_cmd[b + k], st.t_hat[b + k]) = (*i, LIE_T_HAT_C);
                    }
                }
                c.t_ctrl_recv_ns = t_recv;
                t_pub = sma_os::now_ns();
                c.t_ctrl_publish_ns = t_pub;
                // working through a backlog (after a stall), only the newest command wakes
                // supply-proc: woken for each one it took the CPU from this catch-up, and at
                // 10 kHz the backlog then never cleared; it applies every command in order
                // when it wakes. A frame sampled less than half a period ago has no
                // successor yet, so the backlog probe is skipped for it; a wrong guess costs
                // supply-proc one early wake-up, no command
                let fresh = realtime && t_pub < frame.t_sample_ns + period_ns / 2;
                last = fresh || !daq.pending();
                Some(last)
            })?;
            let c_ns = t_pub - t_recv;
            self.st.compute_ns = c_ns;
            self.state_out.publish(&self.st, last)?;
            self.compute.saturating_record(c_ns.max(1));
            // late when the command left after the frame's period (the sends return after
            // supply-proc, which preempts us at the notification, has applied it)
            if realtime && t_pub > frame.t_sample_ns + period_ns {
                t.stats.deadline_misses += 1;
            }
            let seq = frame.seq;
            drop(frame);
            t.done(t_recv, t_recv);
            t.health(sma_os::now_ns(), 0);
            let work = &self.work;
            self.handoff.offer(|buf| work.weights_into(buf));
            if seq + 1 >= self.timing.n_ticks {
                // the run's last frame: stop counting; stay up until stopped (leaving now
                // would make supply-proc tear down our connection while it may still be
                // waiting for another instance's last command)
                t.freeze();
            }
        }
        if self.idle_ns >= self.idle_limit_ns && self.daq.publishers() == 0 {
            return Ok(Turn::Stop);
        }
        Ok(Turn::Go)
    }

    fn finish(&mut self, stats: LoopStats, rt: RtStatus) -> Result<Summary, StageError> {
        self.saver_stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.saver.take() {
            let _ = t.join();
        }
        let [b, e] = self.range;
        if let Some(dir) = &self.save_models {
            for (i, c) in self.work.controllers().iter().enumerate() {
                let mf = sma_law::model_file::ModelFile::from_model(c.model());
                checkpoint::write_model(&checkpoint::path(dir, b + i), &mf).map_err(|e| StageError::Stage(e.to_string()))?;
            }
        }
        eprintln!(
            "ctrl-proc-{}: channels {b}..{e}, {} frames, {} gaps, {} deadline misses, compute p50 {:.1} us, {} heap allocations in the loop ({} pool blocks for {} publishes)",
            self.instance,
            stats.ticks,
            stats.gaps,
            stats.deadline_misses,
            self.compute.value_at_quantile(0.5) as f64 / 1e3,
            stats.loop_allocs,
            stats.loop_pool_allocs,
            stats.loop_publishes
        );
        Ok(Summary {
            role: "ctrl",
            instance: self.instance,
            channels: [b, e],
            stats,
            compute_p50_ns: self.compute.value_at_quantile(0.5),
            compute_max_ns: self.compute.max(),
            commands_applied: self.commands_applied,
            figures: self.work.figures(),
            rt,
        })
    }
}
