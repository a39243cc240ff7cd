//! Service names of the pipeline: the leaf under `ipc.service_root` (e.g. `sma/daq`).

/// DAQ frames.
pub const DAQ: &str = "daq";
/// Supply commands.
pub const SUPPLY_CMD: &str = "supply/cmd";
/// Controller telemetry.
pub const CTRL_STATE: &str = "ctrl/state";
/// Applied outputs.
pub const SUPPLY_STATE: &str = "supply/state";
/// Simulated DAC (supply-proc -> the rig in daq-proc).
pub const SIM_DAC: &str = "sim/dac";
/// The simulated rig's hidden state (daq-proc, simulated backend only).
pub const SIM_TRUTH: &str = "sim/truth";
/// Health of one process: `health/<name>`.
pub const HEALTH: &str = "health";
/// Commands to supply-proc (fault reset).
pub const SUPPLY_CONTROL: &str = "supply/control";
/// supply-proc's answers to [`SUPPLY_CONTROL`] requests.
pub const SUPPLY_CONTROL_REPLY: &str = "supply/control/reply";
/// logger-proc's progress (lockstep flow control).
pub const LOGGER_PROGRESS: &str = "logger/progress";
/// Operators' commands to the controllers ([`crate::CtrlCommand`]).
pub const CTRL_COMMAND: &str = "ctrl/command";
