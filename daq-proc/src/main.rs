//! daq-proc's binary: the stage (`daq_proc::stage::DaqStage`) run by the stage runtime.

use clap::Parser;
use sma_runtime::proc::CommonArgs;
use std::process::ExitCode;

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "daq-proc", about = "DAQ sampling process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Safety drill on the simulated rig (`smactl drill stuck-sensor`): from this simulated
    /// time (s) on, the displacement readings stay what they were then.
    #[arg(long, hide = true)]
    freeze_sensor_from_s: Option<f64>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let p = daq_proc::stage::DaqProcess { tick_phase_ns: args.common.tick_phase_ns, freeze_sensor_from_s: args.freeze_sensor_from_s };
    sma_runtime::stage::exit("daq-proc", sma_runtime::stage::run(&args.common, p))
}
