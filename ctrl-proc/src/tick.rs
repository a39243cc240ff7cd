//! The control work of one tick for one controller instance's channels, independent of the
//! transport that carries the frames and commands.

use serde::Serialize;
use sma_law::score::StreamScore;
use sma_law::{ChannelController, ControllerBank, Reference, TickOutput};
use sma_settings::Config;
use sma_wire::{CtrlState, DaqFrame, SupplyCmd};
use std::ops::Range;

/// A warm start that could not be made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WarmStartError {
    /// The channel is not this instance's.
    NotOwned {
        /// The channel.
        channel: usize,
    },
    /// The law refused the model (another grid).
    Law {
        /// The channel.
        channel: usize,
        /// Why.
        why: sma_law::controller::LawBuildError,
    },
}

impl std::fmt::Display for WarmStartError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WarmStartError::NotOwned { channel } => write!(f, "channel {channel} is not owned by this instance"),
            WarmStartError::Law { channel, why } => write!(f, "channel {channel}: {why}"),
        }
    }
}

impl std::error::Error for WarmStartError {}

/// Tracking figures of one channel, as `smactl sim --json` reports them.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelFigures {
    /// Channel.
    pub channel: usize,
    /// RMS tracking error over the scored window (% of the reference's peak-to-peak).
    pub rms_error_pct_pp: f64,
    /// Phase lag at the reference's fundamental (deg), periodic references only.
    pub phase_lag_deg: Option<f64>,
    /// Amplitude ratio at the fundamental, periodic references only.
    pub amplitude_ratio: Option<f64>,
    /// Largest commanded current (A).
    pub max_current_a: f64,
    /// Ticks scored.
    pub scored_samples: u64,
}

/// One controller instance's channels: the control law, the reference and the running scores.
pub struct CtrlTick {
    begin: usize,
    /// The owned channels' laws, run a block of channels at a time.
    bank: ControllerBank,
    outs: Vec<TickOutput>,
    reference: Reference,
    /// The reference with the operators' holds ([`CtrlTick::command`]); used while any
    /// channel is held, so that a run without commands takes the configured one's path.
    held: Reference,
    any_held: bool,
    scores: Vec<StreamScore>,
    max_i: Vec<f64>,
    score_from: f64,
}

impl CtrlTick {
    /// Controllers for `range` (warm-started as the config says).
    pub fn new(cfg: &Config, range: Range<usize>) -> Result<CtrlTick, sma_settings::ConfigError> {
        let reference = cfg.reference()?;
        let ctrls = cfg.controllers(range.clone())?;
        let scores = range.clone().map(|_| StreamScore::new(reference.fundamental())).collect();
        Ok(CtrlTick {
            begin: range.start,
            max_i: vec![0.0; range.len()],
            outs: vec![TickOutput::default(); range.len()],
            bank: ControllerBank::new(range.start, ctrls),
            held: reference.clone().holdable(range.start, range.len()),
            any_held: false,
            reference,
            scores,
            score_from: cfg.run.score_from_s,
        })
    }

    /// Run the control law of every owned channel on `frame`, writing the commands into
    /// `cmd` and the telemetry into `st`. Allocation-free.
    pub fn step(&mut self, frame: &DaqFrame, cmd: &mut SupplyCmd, st: &mut CtrlState) {
        let scored = frame.t_s >= self.score_from - 1e-12;
        let (b, e) = (self.begin, self.begin + self.outs.len());
        let r = if self.any_held { &self.held } else { &self.reference };
        self.bank.tick(&frame.y_m[b..e], &frame.i_meas_a[b..e], r, frame.t_s, &mut self.outs);
        for (i, o) in self.outs.iter().enumerate() {
            let ch = self.begin + i;
            cmd.i_cmd_a[ch] = o.i_cmd;
            cmd.t_hat_c[ch] = o.t_hat;
            cmd.y_m[ch] = frame.y_m[ch];
            set_channel(st, ch, o);
            if scored {
                self.scores[i].add(frame.t_s, o.r, o.y);
            }
            if o.i_cmd > self.max_i[i] {
                self.max_i[i] = o.i_cmd;
            }
        }
        cmd.seq = frame.seq;
        cmd.t_sample_ns = frame.t_sample_ns;
        cmd.t_daq_publish_ns = frame.t_publish_ns;
        st.seq = frame.seq;
        st.t_sample_ns = frame.t_sample_ns;
    }

    /// Apply an operator's command (allocation-free): hold a channel's reference at a
    /// displacement, or release it. Returns false for a channel this instance does not own
    /// (another instance's) or a command it does not know.
    pub fn command(&mut self, c: &sma_wire::CtrlCommand) -> bool {
        let ch = c.channel as usize;
        let ok = match c.command {
            sma_wire::ctrl_command::HOLD => self.held.set_hold(ch, Some(c.value_m)),
            sma_wire::ctrl_command::RELEASE => self.held.set_hold(ch, None),
            _ => false,
        };
        self.any_held = self.held.any_held();
        ok
    }

    /// Owned channel `i` (counted from the first owned) as a controller of its own
    /// (allocates).
    pub fn controller(&self, i: usize) -> ChannelController {
        self.bank.controller(i)
    }

    /// The controllers, each on its own (for saving their models; allocates).
    pub fn controllers(&self) -> Vec<ChannelController> {
        self.bank.controllers()
    }

    /// Restart owned channel `ch` (absolute index) from `model`'s weights (a warm start).
    pub fn warm_start(&mut self, ch: usize, model: sma_law::KpModel) -> Result<(), WarmStartError> {
        let i = ch.checked_sub(self.begin).filter(|i| *i < self.bank.len()).ok_or(WarmStartError::NotOwned { channel: ch })?;
        let p = *self.bank.params(i);
        let c = ChannelController::with_model(p, model).map_err(|e| WarmStartError::Law { channel: ch, why: e })?;
        self.bank.replace(i, c);
        Ok(())
    }

    /// Number of weights of all owned channels together.
    pub fn weight_count(&self) -> usize {
        (0..self.bank.len()).map(|i| self.bank.weight_count(i)).sum()
    }

    /// Copy every owned channel's weights, channel after channel, into `out`
    /// (`weight_count()` long). Allocation-free.
    #[inline]
    pub fn weights_into(&self, out: &mut [f64]) {
        let mut off = 0;
        for i in 0..self.bank.len() {
            let n = self.bank.weight_count(i);
            self.bank.weights_into(i, &mut out[off..off + n]);
            off += n;
        }
    }

    /// Per-channel tracking figures so far.
    pub fn figures(&self) -> Vec<ChannelFigures> {
        self.scores
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let ap = s.amplitude_phase();
                ChannelFigures {
                    channel: self.begin + i,
                    rms_error_pct_pp: s.rms_error_pct_pp(),
                    phase_lag_deg: ap.map(|x| x.1),
                    amplitude_ratio: ap.map(|x| x.0),
                    max_current_a: self.max_i[i],
                    scored_samples: s.count(),
                }
            })
            .collect()
    }
}

/// Store one channel's tick telemetry (the one mapping from the law's output to the wire).
#[inline]
pub fn set_channel(st: &mut CtrlState, ch: usize, o: &sma_law::TickOutput) {
    st.r[ch] = o.r;
    st.y[ch] = o.y;
    st.y_hat[ch] = o.y_hat;
    st.t_hat[ch] = o.t_hat;
    st.t_r[ch] = o.t_r;
    st.u[ch] = o.u;
    st.i_cmd[ch] = o.i_cmd;
    st.eps[ch] = o.eps;
}
