//! supply-proc's binary: the stage (`supply_proc::SupplyStage`) run by the stage runtime.

use clap::Parser;
use sma_runtime::proc::CommonArgs;
use std::process::ExitCode;

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "supply-proc", about = "Power-supply command process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Write every applied command (f64 little-endian, ticks x channels) here at the end.
    #[arg(long)]
    dump_commands: Option<std::path::PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let r = sma_runtime::stage::run(&args.common, supply_proc::SupplyProcess { dump_commands: args.dump_commands });
    sma_runtime::stage::exit("supply-proc", r)
}
