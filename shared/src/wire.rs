//! Wire types: the fixed-layout samples the processes exchange.
//!
//! Every type is `#[repr(C)]`, `Copy`, free of implicit padding (explicit `_pad` fields; the
//! tests check each size equals the sum of its fields), sized by [`MAX_CHANNELS`] with a
//! runtime `n_channels`, and has a stable [`WireType::TYPE_NAME`] that includes
//! `MAX_CHANNELS`, so two binaries built with different limits refuse to connect. Every frame
//! carries `seq` and `t_sample_ns` (CLOCK_MONOTONIC at the DAQ sample); later stages add
//! their own stamps, so per-hop latency can be computed from a recording alone. A
//! padding-free little-endian struct of fixed-size arrays is also a valid ROS 1 message, so
//! the logger can copy these bytes straight into MCAP.
//!
//! This crate knows no transport: the IPC layer (sma-ipc) makes these types sendable over
//! iceoryx2 or Unix sockets through [`WireType`].

pub use crate::fault::{Fault, FaultSet};

/// A fixed-layout sample that can travel between processes as its bytes.
///
/// # Safety
/// Implementors are `#[repr(C)]`, `Copy`, without padding bytes, and every bit pattern is a
/// valid value (only integers and floats): what shared-memory transport, datagrams and the
/// ros1msg recording schemas rely on.
pub unsafe trait WireType: Copy + Send + Sync + core::fmt::Debug + 'static {
    /// Stable name across processes (iceoryx2 refuses to connect two different names).
    const TYPE_NAME: &'static str;

    /// All fields zero.
    fn zeroed() -> Self {
        // SAFETY: plain-old-data of integers and floats (trait contract); all-zero bytes are valid.
        unsafe { core::mem::zeroed() }
    }

    /// The value's bytes, as they lie in memory.
    fn as_bytes(&self) -> &[u8] {
        // SAFETY: padding-free plain data (trait contract), so every byte is initialised.
        unsafe { core::slice::from_raw_parts(self as *const Self as *const u8, core::mem::size_of::<Self>()) }
    }

    /// Overwrite `self` from exactly `size_of::<Self>()` bytes; false (and `self` unchanged)
    /// on a size mismatch.
    fn set_from_bytes(&mut self, b: &[u8]) -> bool {
        if b.len() != core::mem::size_of::<Self>() {
            return false;
        }
        // SAFETY: sizes match, and any bit pattern is a valid Self (trait contract).
        unsafe { core::ptr::copy_nonoverlapping(b.as_ptr(), self as *mut Self as *mut u8, b.len()) };
        true
    }
}

/// Compile-time channel limit: 64, or 256 with the `channels-256` feature.
pub const MAX_CHANNELS: usize = if cfg!(feature = "channels-256") { 256 } else { 64 };

/// One DAQ sample of every channel. Published by daq-proc each tick.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct DaqFrame {
    /// Tick number (0, 1, 2, ...).
    pub seq: u64,
    /// CLOCK_MONOTONIC at sampling (ns).
    pub t_sample_ns: u64,
    /// CLOCK_MONOTONIC just before publishing (ns).
    pub t_publish_ns: u64,
    /// Simulated (or hardware) time of the sample: seq x period (s).
    pub t_s: f64,
    /// Channels in use.
    pub n_channels: u32,
    /// Bit 0: the command for the previous tick arrived late (realtime) or not at all.
    pub flags: u32,
    /// Displacement at the pot (m), through the DAQ calibration.
    pub y_m: [f64; MAX_CHANNELS],
    /// Measured current (A).
    pub i_meas_a: [f64; MAX_CHANNELS],
    /// Raw pot ADC codes.
    pub y_code: [u16; MAX_CHANNELS],
    /// Raw current ADC codes.
    pub i_code: [u16; MAX_CHANNELS],
}

/// Current commands of one controller instance for one tick.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SupplyCmd {
    /// DAQ tick this answers.
    pub seq: u64,
    /// The DAQ frame's sample time (ns).
    pub t_sample_ns: u64,
    /// The DAQ frame's publish time (ns).
    pub t_daq_publish_ns: u64,
    /// CLOCK_MONOTONIC when the controller took the frame (ns).
    pub t_ctrl_recv_ns: u64,
    /// CLOCK_MONOTONIC just before publishing (ns).
    pub t_ctrl_publish_ns: u64,
    /// Controller instance id.
    pub instance: u32,
    /// First channel owned (inclusive).
    pub ch_begin: u32,
    /// Last channel owned (exclusive).
    pub ch_end: u32,
    /// Padding.
    pub _pad: u32,
    /// Commanded current (A), indexed by absolute channel; only [ch_begin, ch_end) is meaningful.
    pub i_cmd_a: [f64; MAX_CHANNELS],
    /// The controller's temperature estimate behind each command (supply-proc's
    /// over-temperature guard).
    pub t_hat_c: [f64; MAX_CHANNELS],
    /// The measured displacement (m) each command answers (supply-proc's stroke guard).
    pub y_m: [f64; MAX_CHANNELS],
}

/// Controller telemetry of one instance for one tick.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct CtrlState {
    /// DAQ tick.
    pub seq: u64,
    /// DAQ sample time (ns).
    pub t_sample_ns: u64,
    /// Control compute time for this tick (ns).
    pub compute_ns: u64,
    /// Instance id.
    pub instance: u32,
    /// First channel owned.
    pub ch_begin: u32,
    /// Last channel owned (exclusive).
    pub ch_end: u32,
    /// Padding.
    pub _pad: u32,
    /// Reference (m).
    pub r: [f64; MAX_CHANNELS],
    /// Measured displacement (m).
    pub y: [f64; MAX_CHANNELS],
    /// Model prediction (m).
    pub y_hat: [f64; MAX_CHANNELS],
    /// Temperature estimate.
    pub t_hat: [f64; MAX_CHANNELS],
    /// Target temperature.
    pub t_r: [f64; MAX_CHANNELS],
    /// Heating input u = i^2 (A^2).
    pub u: [f64; MAX_CHANNELS],
    /// Commanded current (A).
    pub i_cmd: [f64; MAX_CHANNELS],
    /// Normalised prediction error.
    pub eps: [f64; MAX_CHANNELS],
}

/// What supply-proc applied for one tick.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SupplyState {
    /// DAQ tick.
    pub seq: u64,
    /// DAQ sample time (ns).
    pub t_sample_ns: u64,
    /// CLOCK_MONOTONIC when the last command of the tick arrived (ns).
    pub t_supply_recv_ns: u64,
    /// CLOCK_MONOTONIC when the outputs were written (ns).
    pub t_apply_ns: u64,
    /// Channels in use.
    pub n_channels: u32,
    /// Fault bits ([`FaultSet::bits`]); nonzero means every output is 0 A.
    pub fault: u32,
    /// Commands rejected or clamped so far.
    pub rejected: u64,
    /// Applied current (A).
    pub i_applied_a: [f64; MAX_CHANNELS],
    /// Programming voltage written (V).
    pub v_prog: [f64; MAX_CHANNELS],
}

/// A request to supply-proc (`smactl reset`), and its answer on the reply service.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SupplyControl {
    /// Request number (the answer carries the same).
    pub seq: u64,
    /// [`control::RESET`].
    pub command: u32,
    /// Answer: fault bits after the request.
    pub fault: u32,
    /// Answer: the fault bits whose cause is still present (not cleared).
    pub refused: u32,
    /// Answer: 1 once supply-proc has handled the request.
    pub answered: u32,
}

/// [`SupplyControl`] commands.
pub mod control {
    /// Clear the latched faults whose cause is gone.
    pub const RESET: u32 = 1;
}

/// An operator's command to the controllers (a remote command through bridge-proc): hold a
/// channel's reference at a displacement, or let it follow the configured reference again.
/// The ctrl-proc instance owning the channel applies it before its next tick.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct CtrlCommand {
    /// Command number (for the log).
    pub seq: u64,
    /// [`ctrl_command::HOLD`] or [`ctrl_command::RELEASE`].
    pub command: u32,
    /// The channel.
    pub channel: u32,
    /// HOLD: the displacement to hold (m).
    pub value_m: f64,
}

/// [`CtrlCommand`] commands.
pub mod ctrl_command {
    /// Hold the channel's reference at `value_m`.
    pub const HOLD: u32 = 1;
    /// Follow the configured reference again.
    pub const RELEASE: u32 = 2;
    /// Publishers the service admits (bridge-proc, and room for a local tool).
    pub const PUBLISHERS: usize = 4;
}

/// The simulated DAC: supply-proc's programming voltages for the rig in daq-proc.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SimDac {
    /// DAQ tick the voltages answer.
    pub seq: u64,
    /// CLOCK_MONOTONIC when written (ns).
    pub t_apply_ns: u64,
    /// Programming voltage per channel (V).
    pub v_prog: [f64; MAX_CHANNELS],
}

/// The simulated rig's hidden state, published by daq-proc beside each frame (simulated
/// backend only): what a real rig cannot measure, so that a recording, a drill or a
/// reviewer can compare the controller's estimate with the truth.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct SimTruth {
    /// DAQ tick.
    pub seq: u64,
    /// The DAQ frame's sample time (ns).
    pub t_sample_ns: u64,
    /// Simulated time (s).
    pub t_s: f64,
    /// Channels in use.
    pub n_channels: u32,
    /// Padding.
    pub _pad: u32,
    /// True wire temperature (C).
    pub t_wire_c: [f64; MAX_CHANNELS],
    /// Martensite fraction.
    pub xi: [f64; MAX_CHANNELS],
    /// Current through the wire (A).
    pub i_wire_a: [f64; MAX_CHANNELS],
    /// True displacement at the pot (m), before the sensor chain.
    pub y_true_m: [f64; MAX_CHANNELS],
}

/// A process's health, published at 1 Hz.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct Health {
    /// Process id.
    pub pid: u32,
    /// [`role`].
    pub role: u32,
    /// Ticks handled.
    pub ticks: u64,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Worst cycle (ns).
    pub worst_cycle_ns: u64,
    /// Sequence gaps seen.
    pub gaps: u64,
    /// Allocations inside the tick loop since start-up.
    pub loop_allocs: u64,
    /// Longest time between two consecutive ticks handled after the warm-up (ns): a stall
    /// of the machine or of the process shows here (daq-proc: between samples).
    pub max_interval_ns: u64,
    /// Fault bits (supply-proc).
    pub fault: u32,
    /// 1 when real-time settings are in force.
    pub realtime: u32,
}

/// logger-proc's progress: the newest DAQ frame it has taken. In lockstep daq-proc waits
/// while the logger lags (there is no deadline to protect); in realtime nothing waits for it.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct LoggerProgress {
    /// Newest DAQ seq taken.
    pub daq_seq: u64,
}

/// Roles in [`Health::role`].
pub mod role {
    /// daq-proc.
    pub const DAQ: u32 = 1;
    /// ctrl-proc.
    pub const CTRL: u32 = 2;
    /// supply-proc.
    pub const SUPPLY: u32 = 3;
    /// logger-proc.
    pub const LOGGER: u32 = 4;
    /// bridge-proc.
    pub const BRIDGE: u32 = 5;
}

/// Each type's stable name (with the channel limit, `<64>` or `<256>`, for the types sized
/// by it), and an inherent `zeroed()` so callers need not import the trait.
macro_rules! wire_types {
    (@name $name:literal sized) => {
        if cfg!(feature = "channels-256") { concat!($name, "<256>") } else { concat!($name, "<64>") }
    };
    (@name $name:literal) => { $name };
    ($($t:ident = $name:literal $($sized:ident)?),* $(,)?) => {$(
        // SAFETY: repr(C), integers and floats only, no padding (sizes tested below).
        unsafe impl WireType for $t {
            const TYPE_NAME: &'static str = wire_types!(@name $name $($sized)?);
        }
        impl $t {
            /// All fields zero.
            pub fn zeroed() -> Self {
                <Self as WireType>::zeroed()
            }
        }
    )*};
}

wire_types! {
    DaqFrame = "sma::DaqFrame" sized,
    SupplyCmd = "sma::SupplyCmd" sized,
    CtrlState = "sma::CtrlState" sized,
    SupplyState = "sma::SupplyState" sized,
    SupplyControl = "sma::SupplyControl",
    CtrlCommand = "sma::CtrlCommand",
    SimDac = "sma::SimDac" sized,
    SimTruth = "sma::SimTruth" sized,
    Health = "sma::Health",
    LoggerProgress = "sma::LoggerProgress",
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, size_of};

    const M: usize = MAX_CHANNELS;

    #[test]
    fn sizes_equal_the_sum_of_fields_so_there_is_no_padding() {
        assert_eq!(size_of::<DaqFrame>(), 8 * 3 + 8 + 4 * 2 + 8 * M * 2 + 2 * M * 2);
        assert_eq!(size_of::<SupplyCmd>(), 8 * 5 + 4 * 4 + 8 * M * 3);
        assert_eq!(size_of::<SupplyControl>(), 8 + 4 * 4);
        assert_eq!(size_of::<CtrlCommand>(), 8 + 4 * 2 + 8);
        assert_eq!(size_of::<CtrlState>(), 8 * 3 + 4 * 4 + 8 * M * 8);
        assert_eq!(size_of::<SupplyState>(), 8 * 4 + 4 * 2 + 8 + 8 * M * 2);
        assert_eq!(size_of::<SimDac>(), 8 * 2 + 8 * M);
        assert_eq!(size_of::<SimTruth>(), 8 * 3 + 4 * 2 + 8 * M * 4);
        assert_eq!(size_of::<Health>(), 4 * 2 + 8 * 6 + 4 * 2);
        for a in [
            align_of::<DaqFrame>(),
            align_of::<SupplyCmd>(),
            align_of::<CtrlState>(),
            align_of::<SupplyState>(),
            align_of::<SimDac>(),
            align_of::<SimTruth>(),
            align_of::<Health>(),
        ] {
            assert_eq!(a, 8);
        }
    }

    #[test]
    fn type_names_are_stable_and_carry_the_channel_limit() {
        assert_eq!(DaqFrame::TYPE_NAME, format!("sma::DaqFrame<{MAX_CHANNELS}>"));
        for n in [SupplyCmd::TYPE_NAME, CtrlState::TYPE_NAME, SupplyState::TYPE_NAME, SimDac::TYPE_NAME, SimTruth::TYPE_NAME] {
            assert!(n.contains(&MAX_CHANNELS.to_string()), "{n}");
        }
    }

    #[test]
    fn bytes_round_trip_and_refuse_a_wrong_size() {
        let mut f = DaqFrame::zeroed();
        f.seq = 7;
        f.y_m[3] = 1.5;
        let mut g = DaqFrame::zeroed();
        assert!(g.set_from_bytes(f.as_bytes()));
        assert_eq!((g.seq, g.y_m[3]), (7, 1.5));
        assert!(!g.set_from_bytes(&f.as_bytes()[1..]), "one byte short");
        assert_eq!(g.seq, 7, "a refused copy leaves the value as it was");
    }
}
