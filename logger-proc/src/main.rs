//! logger-proc's binary: the stage (`logger_proc::LoggerStage`) run by the stage runtime.

use clap::Parser;
use sma_runtime::proc::CommonArgs;
use std::process::ExitCode;

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "logger-proc", about = "Recorder process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Write every sample of every service to this MCAP file.
    #[arg(long)]
    record: Option<std::path::PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let p = logger_proc::LoggerProcess { record: args.record };
    sma_runtime::stage::exit("logger-proc", sma_runtime::stage::run(&args.common, p))
}
