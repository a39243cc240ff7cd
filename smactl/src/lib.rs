//! The front door's library: in-process simulation, calibration, KP model tools.
//! `smactl` (src/main.rs) is a thin command-line layer over these.

pub mod bench;
pub mod calibrate;
pub mod checkhw;
pub mod drill;
pub mod kptool;
pub mod matrix;
pub mod ops;
pub mod plot;
pub mod record;
pub mod recover;
pub mod replay;
pub mod report;
pub mod rigio;
pub mod sim;
pub mod soak;
pub mod sweep;
pub mod tune;
pub mod up;

use sma_settings::Config;
use std::path::Path;

/// Resolve a `--config FILE` or `--scenario NAME` pair (fig11 when neither) into a validated
/// configuration: `sma_runtime::proc::resolve_config`, the one the processes use.
pub fn resolve_config(config: Option<&Path>, scenario_name: Option<&str>) -> anyhow::Result<Config> {
    sma_runtime::proc::resolve_config(config, scenario_name).map_err(anyhow::Error::msg)
}
