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

/// A command-line number that must be finite and positive: `value`, or an error naming the
/// flag, the value given and its `unit` (`--rate 0: must be a positive number of Hz`).
/// NaN and infinity are refused too.
pub fn positive(flag: &str, value: f64, unit: &str) -> anyhow::Result<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        anyhow::bail!("{flag} {value}: must be a positive number of {unit}")
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_flag_that_is_not_a_positive_number_is_named_with_its_value() {
        assert_eq!(super::positive("--rate", 1000.0, "Hz").unwrap(), 1000.0);
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = super::positive("--rate", v, "Hz").unwrap_err().to_string();
            assert_eq!(e, format!("--rate {v}: must be a positive number of Hz"));
        }
    }
}
