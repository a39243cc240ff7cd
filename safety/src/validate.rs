//! Command validation: every commanded current is finite and within `[0, i_max]` of its
//! channel before it reaches an output; what is changed is counted.

use serde::Serialize;
use sma_wire::{SupplyCmd, MAX_CHANNELS};
use std::ops::Range;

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
