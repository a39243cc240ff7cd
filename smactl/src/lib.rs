//! The front door's library: in-process simulation, calibration, KP model tools.
//! `smactl` (src/main.rs) is a thin command-line layer over these.

pub mod calibrate;
pub mod kptool;
pub mod recover;
pub mod replay;
pub mod sim;
pub mod up;

use shared::scenario;
use shared::Config;
use std::path::Path;

/// Resolve a `--config FILE` or `--scenario NAME` pair into a validated configuration.
pub fn resolve_config(config: Option<&Path>, scenario_name: Option<&str>) -> anyhow::Result<Config> {
    match (config, scenario_name) {
        (Some(_), Some(_)) => anyhow::bail!("give either --config or --scenario, not both"),
        (Some(p), None) => Ok(Config::load(p)?),
        (None, Some(n)) => {
            let s = scenario::find(n).ok_or_else(|| {
                let names: Vec<_> = scenario::SCENARIOS.iter().map(|s| s.name).collect();
                anyhow::anyhow!("no built-in scenario `{n}` (there are: {})", names.join(", "))
            })?;
            Ok(s.config())
        }
        (None, None) => Ok(scenario::find("fig11").expect("fig11 is built in").config()),
    }
}
