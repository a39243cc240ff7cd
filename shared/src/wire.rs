//! Wire types: the fixed-layout samples the processes exchange over iceoryx2 shared memory.
//!
//! Every type is `#[repr(C)]`, `Copy`, free of implicit padding (explicit `_pad` fields; the
//! tests check each size equals the sum of its fields), sized by [`MAX_CHANNELS`] with a
//! runtime `n_channels`, and has a stable `type_name` that includes `MAX_CHANNELS`, so two
//! binaries built with different limits refuse to connect. Every frame carries `seq` and
//! `t_sample_ns` (CLOCK_MONOTONIC at the DAQ sample); later stages add their own stamps, so
//! per-hop latency can be computed from a recording alone. A padding-free little-endian struct
//! of fixed-size arrays is also a valid ROS 1 message, so the logger can copy these bytes
//! straight into MCAP.

use iceoryx2::prelude::*;

/// Compile-time channel limit.
pub const MAX_CHANNELS: usize = 64;

/// One DAQ sample of every channel. Published by daq-proc each tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sma::DaqFrame<64>")]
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
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sma::SupplyCmd<64>")]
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
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sma::CtrlState<64>")]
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
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sma::SupplyState<64>")]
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
    /// Fault bits ([`fault`]); nonzero means every output is 0 A.
    pub fault: u32,
    /// Commands rejected or clamped so far.
    pub rejected: u64,
    /// Applied current (A).
    pub i_applied_a: [f64; MAX_CHANNELS],
    /// Programming voltage written (V).
    pub v_prog: [f64; MAX_CHANNELS],
}

/// Fault bits of [`SupplyState::fault`].
pub mod fault {
    /// No command within the watchdog window.
    pub const WATCHDOG: u32 = 1;
    /// A controller stopped (its process is gone).
    pub const PEER_LOST: u32 = 2;
    /// A channel's estimated temperature went above `safety.t_hat_max_c`.
    pub const OVER_TEMP: u32 = 4;
    /// A channel's measured displacement left `[safety.y_min_m, safety.y_max_m]`.
    pub const STROKE: u32 = 8;

    const NAMES: [(u32, &str); 4] =
        [(WATCHDOG, "watchdog"), (PEER_LOST, "peer lost"), (OVER_TEMP, "over-temperature"), (STROKE, "stroke limit")];

    /// Names of the bits set in `bits`.
    pub fn names(bits: u32) -> Vec<&'static str> {
        NAMES.iter().filter(|(b, _)| bits & b != 0).map(|(_, n)| *n).collect()
    }

    /// The bits as a comma-separated list, without allocating (for the loop's log lines).
    pub struct Names(pub u32);

    impl core::fmt::Display for Names {
        fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
            let mut first = true;
            for (b, n) in NAMES {
                if self.0 & b != 0 {
                    write!(f, "{}{n}", if first { "" } else { ", " })?;
                    first = false;
                }
            }
            Ok(())
        }
    }
}

/// A request to supply-proc (`smactl reset`), and its answer on the reply service.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sma::SupplyControl")]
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

/// The simulated DAC: supply-proc's programming voltages for the rig in daq-proc.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sma::SimDac<64>")]
pub struct SimDac {
    /// DAQ tick the voltages answer.
    pub seq: u64,
    /// CLOCK_MONOTONIC when written (ns).
    pub t_apply_ns: u64,
    /// Programming voltage per channel (V).
    pub v_prog: [f64; MAX_CHANNELS],
}

/// A process's health, published at 1 Hz.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sma::Health")]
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
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sma::LoggerProgress")]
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
}

impl CtrlState {
    /// Store one channel's tick telemetry (the one mapping from the law's output to the wire).
    #[inline]
    pub fn set_channel(&mut self, ch: usize, o: &sma_law::TickOutput) {
        self.r[ch] = o.r;
        self.y[ch] = o.y;
        self.y_hat[ch] = o.y_hat;
        self.t_hat[ch] = o.t_hat;
        self.t_r[ch] = o.t_r;
        self.u[ch] = o.u;
        self.i_cmd[ch] = o.i_cmd;
        self.eps[ch] = o.eps;
    }
}

macro_rules! zeroed {
    ($t:ty) => {
        impl $t {
            /// All fields zero.
            pub fn zeroed() -> Self {
                // SAFETY: plain-old-data of integers and floats; all-zero bytes are valid.
                unsafe { core::mem::zeroed() }
            }
        }
    };
}
zeroed!(DaqFrame);
zeroed!(SupplyCmd);
zeroed!(CtrlState);
zeroed!(SupplyState);
zeroed!(SimDac);
zeroed!(Health);
zeroed!(LoggerProgress);
zeroed!(SupplyControl);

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
        assert_eq!(size_of::<CtrlState>(), 8 * 3 + 4 * 4 + 8 * M * 8);
        assert_eq!(size_of::<SupplyState>(), 8 * 4 + 4 * 2 + 8 + 8 * M * 2);
        assert_eq!(size_of::<SimDac>(), 8 * 2 + 8 * M);
        assert_eq!(size_of::<Health>(), 4 * 2 + 8 * 6 + 4 * 2);
        for a in [
            align_of::<DaqFrame>(),
            align_of::<SupplyCmd>(),
            align_of::<CtrlState>(),
            align_of::<SupplyState>(),
            align_of::<SimDac>(),
            align_of::<Health>(),
        ] {
            assert_eq!(a, 8);
        }
    }

    #[test]
    fn type_names_are_stable_and_carry_the_channel_limit() {
        let n = unsafe { <DaqFrame as ZeroCopySend>::type_name() };
        assert_eq!(n, "sma::DaqFrame<64>");
        assert!(unsafe { <SupplyCmd as ZeroCopySend>::type_name() }.contains(&MAX_CHANNELS.to_string()));
    }

    #[test]
    fn max_channels_is_at_least_64() {
        assert!(MAX_CHANNELS >= 64);
        assert_eq!(MAX_CHANNELS, crate::config::MAX_CHANNELS);
    }
}
