//! `smactl replay`: feed a recording's DAQ frames through the control law (from the recorded
//! configuration, or a changed one) and compare the commands with the recorded ones, bit for
//! bit. A regression check for controller changes: the law is pure, so the same inputs must
//! give the same outputs.

use serde::Serialize;
use sma_law::{ControllerBank, TickOutput};
use sma_recorder::read::Recording;
use sma_settings::Config;

/// The comparison.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    /// Ticks replayed.
    pub ticks: usize,
    /// Channels per tick.
    pub channels: usize,
    /// Commands compared.
    pub compared: u64,
    /// Commands whose bits differ.
    pub differing: u64,
    /// Largest |replayed - recorded| (A).
    pub max_abs_diff_a: f64,
    /// RMS of replayed - recorded over all commands (A).
    pub rms_diff_a: f64,
    /// First difference: (tick, channel, recorded, replayed).
    pub first_difference: Option<(u64, usize, f64, f64)>,
    /// Ticks with no recorded command to compare against.
    pub ticks_without_command: u64,
}

/// Replay `rec` through controllers built from `cfg`.
pub fn replay(rec: &Recording, cfg: &Config) -> anyhow::Result<ReplayReport> {
    let n = cfg.run.channels;
    let reference = cfg.reference()?;
    let mut bank = ControllerBank::new(0, cfg.controllers(0..n)?);
    let mut outs = vec![TickOutput::default(); n];
    let ranges = cfg.ctrl_ranges();
    // recorded commands by tick, merged over the controller instances
    let max_seq = rec.daq.iter().map(|f| f.seq).max().unwrap_or(0) as usize;
    let mut recorded = vec![[f64::NAN; sma_wire::MAX_CHANNELS]; max_seq + 1];
    let mut have = vec![0usize; max_seq + 1];
    for c in &rec.cmd {
        let s = c.seq as usize;
        if s > max_seq {
            continue;
        }
        let [b, e] = ranges.get(c.instance as usize).copied().unwrap_or([c.ch_begin as usize, c.ch_end as usize]);
        recorded[s][b..e].copy_from_slice(&c.i_cmd_a[b..e]);
        have[s] += 1;
    }
    let mut frames: Vec<_> = rec.daq.iter().collect();
    frames.sort_by_key(|f| f.seq);
    let (mut compared, mut differing, mut missing) = (0u64, 0u64, 0u64);
    let (mut max_d, mut sum2) = (0.0f64, 0.0f64);
    let mut first = None;
    for f in frames {
        let s = f.seq as usize;
        let complete = have[s] >= ranges.len();
        if !complete {
            missing += 1;
        }
        bank.tick(&f.y_m[..n], &f.i_meas_a[..n], &reference, f.t_s, &mut outs);
        for (ch, o) in outs.iter().enumerate() {
            if complete {
                let r = recorded[s][ch];
                compared += 1;
                if o.i_cmd.to_bits() != r.to_bits() {
                    differing += 1;
                    let d = (o.i_cmd - r).abs();
                    max_d = max_d.max(d);
                    sum2 += d * d;
                    if first.is_none() {
                        first = Some((f.seq, ch, r, o.i_cmd));
                    }
                }
            }
        }
    }
    Ok(ReplayReport {
        ticks: rec.daq.len(),
        channels: n,
        compared,
        differing,
        max_abs_diff_a: max_d,
        rms_diff_a: if compared > 0 { (sum2 / compared as f64).sqrt() } else { 0.0 },
        first_difference: first,
        ticks_without_command: missing,
    })
}
