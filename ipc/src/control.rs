//! Requests to a running pipeline from outside its loop: asking supply-proc to reset its
//! latched faults (`smactl reset`, and bridge-proc's remote reset, so that both go through
//! supply-proc's own cause checks), and operators' commands to the controllers.

use crate::{names, In, IpcConfig, IpcError, Out};
use sma_wire::{control, ctrl_command, CtrlCommand, SupplyControl};
use std::time::{Duration, Instant};

/// Why a reset request got no answer.
#[derive(Debug, thiserror::Error)]
pub enum ResetError {
    /// A port could not be opened or used.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Nobody listens on the control service.
    #[error("supply-proc is not running (nobody listens on `{service}` with prefix {prefix})")]
    NoSupply {
        /// The service.
        service: String,
        /// The run's prefix.
        prefix: String,
    },
    /// supply-proc did not answer in time.
    #[error("supply-proc did not answer the reset request within {0:.1} s")]
    NoAnswer(f64),
}

/// Ask supply-proc to clear the latched faults whose cause is gone, from a node named
/// `node_name`; returns its answer (what is still latched, what it refused to clear).
pub fn request_reset(ipc: &IpcConfig, node_name: &str, timeout: Duration) -> Result<SupplyControl, ResetError> {
    let node = crate::node(ipc, node_name)?;
    let reply = In::<SupplyControl>::open(&node, &ipc.service(names::SUPPLY_CONTROL_REPLY), 1)?;
    let req_out = Out::<SupplyControl>::open(&node, &ipc.service(names::SUPPLY_CONTROL), 4)?;
    if !sma_os::wait_for(timeout.as_secs_f64(), || req_out.subscribers() >= 1 && reply.publishers() >= 1) {
        return Err(ResetError::NoSupply { service: req_out.name().to_string(), prefix: ipc.prefix.clone() });
    }
    // let supply-proc's reply publisher see our subscriber
    std::thread::sleep(Duration::from_millis(50));
    let seq = (sma_os::now_ns() & 0xffff_ffff) | 1;
    let req = SupplyControl { seq, command: control::RESET, fault: 0, refused: 0, answered: 0 };
    req_out.send(&req)?;
    let mut ans = SupplyControl::zeroed();
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        while reply.take(&mut ans)? {
            if ans.seq == seq && ans.answered == 1 {
                return Ok(ans);
            }
        }
        reply.wait(Duration::from_millis(20));
    }
    Err(ResetError::NoAnswer(timeout.as_secs_f64()))
}

/// The publishing end of the controllers' command service.
pub struct CommandOut {
    out: Out<CtrlCommand>,
    seq: u64,
    // the node outlives its port (declared after it)
    _node: crate::Node,
}

impl CommandOut {
    /// Open the command service of `ipc`'s run from a node named `node_name`.
    pub fn open(ipc: &IpcConfig, node_name: &str) -> Result<CommandOut, IpcError> {
        let node = crate::node(ipc, node_name)?;
        let out = Out::<CtrlCommand>::open(&node, &ipc.service(names::CTRL_COMMAND), ctrl_command::PUBLISHERS)?;
        Ok(CommandOut { out, seq: 0, _node: node })
    }

    /// Controller instances listening.
    pub fn listeners(&self) -> usize {
        self.out.subscribers()
    }

    /// Hold `channel` at `value_m` (Some) or release it (None).
    pub fn send(&mut self, channel: u32, value_m: Option<f64>) -> Result<u64, IpcError> {
        self.seq += 1;
        let c = CtrlCommand {
            seq: self.seq,
            command: if value_m.is_some() { ctrl_command::HOLD } else { ctrl_command::RELEASE },
            channel,
            value_m: value_m.unwrap_or(0.0),
        };
        self.out.send(&c)?;
        Ok(self.seq)
    }
}
