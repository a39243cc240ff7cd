//! `[logger]`: how logger-proc records, and the zstd levels a recording may use.

use serde::{Deserialize, Serialize};

/// The zstd level recordings are written at unless configured (`[logger] zstd_level`).
///
/// zstd's negative ("fast") levels trade a little ratio for speed, and at 10 kHz x 64 the
/// logger needs 50 000 messages/s (88 MB/s of message data) on a machine whose loops already
/// use most of both cores; `cargo bench -p sma-recorder --features bench` measures the levels against level
/// 1 (docs/recordings.md).
pub const DEFAULT_ZSTD_LEVEL: i32 = -3;

/// The zstd levels a recording may be written at: zstd's fast levels down to -50, and 1-19
/// (0 is zstd's default, level 3).
pub const ZSTD_LEVELS: std::ops::RangeInclusive<i32> = -50..=19;

/// `[logger]`: how logger-proc records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoggerConfig {
    /// Start a new file after this much message data (MB before compression; the file is
    /// smaller by zstd's ratio: 1.85-1.96x for a 64-channel 10 kHz run; 0: never).
    pub rotate_mb: f64,
    /// Start a new file after this long (s; 0: never).
    pub rotate_s: f64,
    /// Rate of the decimated per-channel overview topics `/overview/chNN` (Hz; 0: none).
    pub overview_hz: f64,
    /// zstd level of the chunks: -50 to -1 are zstd's fast levels, 1 to 19 the usual ones
    /// (0: zstd's default, 3). Every level reads back the same; lower is faster and bigger.
    pub zstd_level: i32,
    /// Memory for samples on their way to the MCAP writer (MiB, at least 4): what lets the
    /// recording ride out a writer that falls behind (a busy CPU, a slow disk) without
    /// dropping samples. Allocated and touched at start. 64 MiB hold at least 0.36 s of a
    /// 64-channel 10 kHz run (88 MB/s of message data), ten times that at 1 kHz.
    pub buffer_mb: usize,
    /// Record the simulated rig's hidden state (`/sim/truth`: true wire temperature,
    /// martensite fraction, current and displacement per channel) beside the samples; a
    /// simulated run only. It adds a quarter to the message data (2 KiB a tick at 64
    /// channels); off, daq-proc does not publish it either.
    pub record_truth: bool,
}

impl Default for LoggerConfig {
    fn default() -> Self {
        LoggerConfig { rotate_mb: 0.0, rotate_s: 0.0, overview_hz: 20.0, zstd_level: DEFAULT_ZSTD_LEVEL, buffer_mb: 64, record_truth: true }
    }
}

impl LoggerConfig {
    /// Check every value; the error is the key (under `logger.`) and the problem.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        for (k, v) in [("rotate_mb", self.rotate_mb), ("rotate_s", self.rotate_s), ("overview_hz", self.overview_hz)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((k, "must be 0 (off) or a positive number".into()));
            }
        }
        if !ZSTD_LEVELS.contains(&self.zstd_level) {
            return Err((
                "zstd_level",
                format!("{} is not a zstd level: use {ZSTD_LEVELS:?} ({DEFAULT_ZSTD_LEVEL} by default)", self.zstd_level),
            ));
        }
        if !(4..=65536).contains(&self.buffer_mb) {
            return Err(("buffer_mb", format!("{} MiB: use 4 to 65536 (64 by default)", self.buffer_mb)));
        }
        Ok(())
    }
}
