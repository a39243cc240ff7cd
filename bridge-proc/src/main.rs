//! bridge-proc's binary: the stage (`bridge_proc::BridgeStage`) run by the stage runtime.

use clap::Parser;
use sma_runtime::proc::CommonArgs;
use std::process::ExitCode;

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "bridge-proc", about = "Live view of the SMA pipeline: Foxglove WebSocket server and Zenoh bridge ([live] in the config)")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    sma_runtime::stage::exit("bridge-proc", sma_runtime::stage::run(&args.common, bridge_proc::BridgeProcess))
}
