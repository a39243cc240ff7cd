//! ctrl-proc's binary: the stage (`ctrl_proc::stage::CtrlStage`) run by the stage runtime.

use clap::Parser;
use sma_runtime::proc::CommonArgs;
use std::process::ExitCode;

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "ctrl-proc", about = "Per-channel adaptive controller process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Which `pipeline.ctrl_instances` entry this process runs (0 when there is one).
    #[arg(long, default_value_t = 0)]
    instance: usize,
    /// Keep each owned channel's adapted KP model in DIR/model-<ch>.json: loaded at start-up
    /// when present (a warm start), saved every `pipeline.model_save_s` and when stopping.
    #[arg(long)]
    save_models: Option<std::path::PathBuf>,
    /// Safety drill on the simulated rig (`smactl drill lying-controller`): from this
    /// simulated time (s) on, report a 20 C wire and command i_max on every channel.
    #[arg(long, hide = true)]
    lie_from_s: Option<f64>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let p = ctrl_proc::stage::CtrlProcess { instance: args.instance, save_models: args.save_models, lie_from_s: args.lie_from_s };
    sma_runtime::stage::exit("ctrl-proc", sma_runtime::stage::run(&args.common, p))
}
