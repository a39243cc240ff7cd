//! The work of one tick in each pipeline stage, independent of the transport that carries
//! the samples. ctrl-proc and supply-proc run it over iceoryx2; `smactl bench` runs the very
//! same functions over Unix domain sockets, so the comparison measures the transport and not
//! two implementations.

use crate::config::Config;
use crate::wire::{CtrlState, DaqFrame, SupplyCmd, MAX_CHANNELS};
use hdrhistogram::Histogram;
use serde::Serialize;
use sma_law::score::StreamScore;
use sma_law::{ChannelController, Reference};
use sma_plant::Sample;
use std::ops::Range;

/// Copy one tick's samples into a DAQ frame.
pub fn fill_frame(frame: &mut DaqFrame, samples: &[Sample], k: u64, t_s: f64) {
    frame.seq = k;
    frame.t_s = t_s;
    for (ch, s) in samples.iter().enumerate() {
        frame.y_m[ch] = s.y;
        frame.i_meas_a[ch] = s.i;
        frame.y_code[ch] = s.y_code;
        frame.i_code[ch] = s.i_code;
    }
}

/// Samples lost between the previous sequence number seen (`last`, updated) and `seq`.
#[inline]
pub fn gap(last: &mut Option<u64>, seq: u64) -> u64 {
    let lost = match *last {
        Some(l) if seq > l + 1 => seq - l - 1,
        _ => 0,
    };
    *last = Some(seq);
    lost
}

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
    ctrls: Vec<ChannelController>,
    reference: Reference,
    scores: Vec<StreamScore>,
    max_i: Vec<f64>,
    score_from: f64,
}

impl CtrlTick {
    /// Controllers for `range` (warm-started as the config says).
    pub fn new(cfg: &Config, range: Range<usize>) -> Result<CtrlTick, String> {
        let reference = cfg.reference().map_err(|e| e.to_string())?;
        let ctrls = cfg.controllers(range.clone()).map_err(|e| e.to_string())?;
        let scores = range.clone().map(|_| StreamScore::new(reference.fundamental())).collect();
        Ok(CtrlTick { begin: range.start, max_i: vec![0.0; range.len()], ctrls, reference, scores, score_from: cfg.run.score_from_s })
    }

    /// Run the control law of every owned channel on `frame`, writing the commands into
    /// `cmd` and the telemetry into `st`. Allocation-free.
    pub fn step(&mut self, frame: &DaqFrame, cmd: &mut SupplyCmd, st: &mut CtrlState) {
        let scored = frame.t_s >= self.score_from - 1e-12;
        for (i, c) in self.ctrls.iter_mut().enumerate() {
            let ch = self.begin + i;
            let o = c.tick(frame.y_m[ch], frame.i_meas_a[ch], &self.reference, frame.t_s, ch);
            cmd.i_cmd_a[ch] = o.i_cmd;
            cmd.t_hat_c[ch] = o.t_hat;
            cmd.y_m[ch] = frame.y_m[ch];
            st.set_channel(ch, &o);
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

    /// The controllers (for saving their models).
    pub fn controllers(&self) -> &[ChannelController] {
        &self.ctrls
    }

    /// Restart owned channel `ch` (absolute index) from `model`'s weights (a warm start).
    pub fn warm_start(&mut self, ch: usize, model: sma_law::KpModel) -> Result<(), String> {
        let i = ch.checked_sub(self.begin).filter(|i| *i < self.ctrls.len()).ok_or_else(|| format!("channel {ch} is not owned"))?;
        let p = *self.ctrls[i].params();
        self.ctrls[i] = ChannelController::with_model(p, model).map_err(|e| format!("channel {ch}: {e}"))?;
        Ok(())
    }

    /// Number of weights of all owned channels together.
    pub fn weight_count(&self) -> usize {
        self.ctrls.iter().map(|c| c.model().n()).sum()
    }

    /// Copy every owned channel's weights, channel after channel, into `out`
    /// (`weight_count()` long). Allocation-free.
    #[inline]
    pub fn weights_into(&self, out: &mut [f64]) {
        let mut off = 0;
        for c in &self.ctrls {
            let w = c.model().weights();
            out[off..off + w.len()].copy_from_slice(w);
            off += w.len();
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

/// Counts of what command validation rejected or clamped.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Rejections {
    /// NaN or infinite commands (applied as 0 A).
    pub nonfinite: u64,
    /// Negative commands (applied as 0 A).
    pub negative: u64,
    /// Commands above the channel's i_max (applied as i_max).
    pub above_i_max: u64,
}

impl Rejections {
    /// Validate one command: finite, within [0, i_max]; counts what it changes.
    #[inline]
    pub fn clamp(&mut self, v: f64, i_max: f64) -> f64 {
        if !v.is_finite() {
            self.nonfinite += 1;
            0.0
        } else if v < 0.0 {
            self.negative += 1;
            0.0
        } else if v > i_max {
            self.above_i_max += 1;
            i_max
        } else {
            v
        }
    }

    /// Validate channels `range` of `cmd` into `merged`.
    pub fn merge(&mut self, cmd: &SupplyCmd, range: Range<usize>, i_max: &[f64], merged: &mut [f64; MAX_CHANNELS]) {
        for ch in range {
            merged[ch] = self.clamp(cmd.i_cmd_a[ch], i_max[ch]);
        }
    }

    /// Everything rejected or clamped.
    pub fn total(&self) -> u64 {
        self.nonfinite + self.negative + self.above_i_max
    }
}

/// Latency percentiles of one histogram (µs), the shape every report uses.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct Percentiles {
    /// Samples recorded.
    pub samples: u64,
    /// Median (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// 99.9th percentile (µs).
    pub p999_us: f64,
    /// 99.99th percentile (µs).
    pub p9999_us: f64,
    /// Largest (µs).
    pub max_us: f64,
}

impl Percentiles {
    /// From a histogram of nanoseconds.
    pub fn of(h: &Histogram<u64>) -> Percentiles {
        let us = |v: u64| v as f64 / 1e3;
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            samples: h.len(),
            p50_us: us(h.value_at_quantile(0.5)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            p9999_us: us(h.value_at_quantile(0.9999)),
            max_us: us(h.max()),
        }
    }
}

/// A histogram of nanoseconds from 1 ns to 60 s at 3 significant digits (allocated once,
/// before a loop starts).
pub fn latency_histogram() -> Histogram<u64> {
    Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds")
}

/// A histogram's recorded buckets as (value ns, count) pairs: what a summary file carries so
/// that a benchmark can pool the histograms of several runs exactly (to its 3 significant
/// digits) instead of averaging their percentiles.
pub fn counts(h: &Histogram<u64>) -> Vec<(u64, u64)> {
    h.iter_recorded().map(|v| (v.value_iterated_to(), v.count_at_value())).collect()
}

/// Add [`counts`] back into a histogram.
pub fn add_counts(h: &mut Histogram<u64>, counts: &[(u64, u64)]) {
    for &(v, n) in counts {
        let _ = h.record_n(v.max(1), n);
    }
}

/// The complementary distribution of a histogram of nanoseconds, for plots: points
/// `(latency_us, fraction of samples above it)`, log-spaced, ending at the maximum.
pub fn ccdf(h: &Histogram<u64>) -> Vec<(f64, f64)> {
    let n = h.len() as f64;
    if n == 0.0 {
        return Vec::new();
    }
    let mut out = Vec::new();
    let mut below = 0u64;
    for v in h.iter_log(1000, 1.05) {
        below += v.count_since_last_iteration();
        let frac = 1.0 - below as f64 / n;
        out.push((h.highest_equivalent(v.value_iterated_to()) as f64 / 1e3, frac));
    }
    out.retain(|p| p.0 >= 0.1);
    out
}
