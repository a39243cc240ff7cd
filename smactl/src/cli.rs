//! The command line: one definition per subcommand and flag; help is generated from it.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "smactl", version, about = "Adaptive control of SMA wire actuators: simulate, calibrate, run the pipeline")]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) cmd: Cmd,
}

#[derive(Subcommand)]
pub(crate) enum Cmd {
    /// Run controller and simulated rig in one process, in simulated time.
    Sim {
        /// Rig configuration (TOML).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Built-in scenario (see `smactl scenarios`); fig11 when neither is given.
        #[arg(long, short)]
        scenario: Option<String>,
        /// Override the run length (s).
        #[arg(long)]
        duration: Option<f64>,
        /// Override the control rate (Hz).
        #[arg(long)]
        rate: Option<f64>,
        /// Write per-channel figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write the per-tick trace (CSV: r, y, y_hat, T_hat, T_r, u, i, true T and xi).
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Save channel 0's adapted KP model (MODEL.json) at the end.
        #[arg(long)]
        save_model: Option<PathBuf>,
        /// Write every commanded current (f64 little-endian, ticks x channels), to compare
        /// with supply-proc's --dump-commands.
        #[arg(long)]
        dump_commands: Option<PathBuf>,
        /// Record the run to MCAP, in the pipeline's recording format.
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// The main job: start the multi-process pipeline (simulated rig by default), wait, stop
    /// it with SIGTERM, print one summary.
    Up {
        #[command(flatten)]
        common: sma_runtime::proc::CommonArgs,
        /// Write the combined summary as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Where the processes' logs and summaries go (default: a fresh temporary directory).
        #[arg(long)]
        workdir: Option<PathBuf>,
        /// Have supply-proc write every applied command here (compare with `sim --dump-commands`).
        #[arg(long)]
        dump_commands: Option<PathBuf>,
        /// Record every sample of every service to this MCAP file (logger-proc).
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Latency benchmark: the realtime pipeline on the simulated rig against the timer floor
    /// (and cyclictest), the same chain over Unix domain sockets, and real-time settings off;
    /// optionally a rate sweep. Needs root (or CAP_SYS_NICE + CAP_IPC_LOCK) for SCHED_FIFO.
    Bench {
        /// Base configuration (default: the built-in fish-wave scenario).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Channels.
        #[arg(long, default_value_t = 64)]
        channels: usize,
        /// Control rate (Hz).
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// Length of each measured path (s).
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// CPUs the loop processes may run on, each allowed on all of them (comma-separated;
        /// default: the last CPU).
        #[arg(long, value_delimiter = ',')]
        cpus: Option<Vec<usize>>,
        /// CPUs of daq-proc alone (comma-separated; default: --cpus), e.g. 0 with --cpus 1
        /// puts the simulated rig on a core of its own.
        #[arg(long, value_delimiter = ',')]
        daq_cpus: Option<Vec<usize>>,
        /// CPUs of a helper thread of daq-proc that steps half the simulated rig's wires
        /// (rt.daq_rig_helper_cpus; for channel counts whose simulation does not fit a core).
        #[arg(long, value_delimiter = ',')]
        rig_helper_cpus: Option<Vec<usize>>,
        /// Controller instances, each with an equal block of the channels (sharded
        /// controllers, for channel counts one instance cannot serve in a period).
        #[arg(long, default_value_t = 1)]
        shards: usize,
        /// The CPU of each controller instance in turn (comma-separated, e.g. 0,1 puts
        /// instance 0 on CPU 0 and 1 on CPU 1; default: --cpus).
        #[arg(long, value_delimiter = ',')]
        ctrl_cpus: Option<Vec<usize>>,
        /// Also sweep the rate (iceoryx2 path, real-time on).
        #[arg(long)]
        sweep: bool,
        /// Rates of the sweep (Hz, comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "100,1000,5000,10000,20000")]
        sweep_rates: Vec<f64>,
        /// Length of each sweep point (s).
        #[arg(long, default_value_t = 10.0)]
        sweep_duration: f64,
        /// Leave out the real-time-off run.
        #[arg(long)]
        no_nort: bool,
        /// Leave out the Unix-socket chain.
        #[arg(long)]
        no_uds: bool,
        /// Run the iceoryx2 and socket chains in this many alternating segments of the
        /// duration (each at least 1 s), so that a noisy stretch of the machine lands on both;
        /// the report compares them pair by pair as well as pooled.
        #[arg(long, default_value_t = 12)]
        segments: usize,
        /// Run the iceoryx2 pipeline and the socket chain at the same time instead, the
        /// socket chain's ticks half a period after the pipeline's: both meet the same
        /// machine in every period (each then shares the CPU with the other's idle time).
        #[arg(long)]
        interleave: bool,
        /// Write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write a PNG of the latency distributions (CCDF).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Keep logs and summaries here (default: a temporary directory, removed after).
        #[arg(long)]
        workdir: Option<PathBuf>,
    },
    /// Which pipeline processes are alive, with their health figures and latched faults
    /// (from the health services; exits non-zero if one is missing or a fault is latched).
    Status {
        #[command(flatten)]
        common: sma_runtime::proc::CommonArgs,
        /// How long to listen (s; every process publishes its health once a second).
        #[arg(long, default_value_t = 1.5)]
        window: f64,
        /// Write the status as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Long realtime run of the pipeline sampling every process's memory once a second:
    /// passes when memory stays flat (growth under --growth-limit-kb after a 5 s warm-up) and
    /// no sample is lost.
    Soak {
        #[command(flatten)]
        common: sma_runtime::proc::CommonArgs,
        /// Length (minutes).
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        /// Largest RSS growth of any process that still counts as flat (KiB).
        #[arg(long, default_value_t = 1024)]
        growth_limit_kb: u64,
        /// Write the findings as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Safety drills on the simulated rig: a short realtime pipeline run with one fault
    /// injected (kill-ctrl, hang-ctrl, kill-daq, lying-controller, stuck-sensor,
    /// rogue-publisher, or all), judged from its recording: what tripped, how fast the
    /// outputs reached 0 A, and how hot the rig's true wire got.
    Drill {
        /// The drill, or `all`.
        name: String,
        #[command(flatten)]
        common: sma_runtime::proc::CommonArgs,
        /// The rig's medium (its Table 1 parameters go to the law); the config's otherwise.
        #[arg(long)]
        medium: Option<String>,
        /// Simulated time of the injection (s): the controller tracks, the wire is warm.
        #[arg(long, default_value_t = 2.0)]
        at: f64,
        /// Write the reports as JSON (one object, or a list for `all`).
        #[arg(long)]
        json: Option<PathBuf>,
        /// Keep each drill's logs, summaries and recording under DIR/NAME.
        #[arg(long)]
        workdir: Option<PathBuf>,
    },
    /// The paper's law (100 Hz) against the default controller (1 kHz) on a grid of
    /// simulated rigs (every medium x both variants x three wire diameters), each calibrated
    /// and given a safe current from its calibration, on steps, Eq. 27 and sines at 25, 50
    /// and 80 % of that rig's bandwidth.
    Matrix {
        /// Every medium, the paper-matched variant and the 0.508 mm wire only.
        #[arg(long)]
        quick: bool,
        /// Write the rigs and rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write a heat map of default/paper per cell (PNG).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Print (and plot) a matrix saved with --json instead of running one.
        #[arg(long)]
        from: Option<PathBuf>,
    },
    /// Tracking frequency response on the simulated rig: the paper's configuration (100 Hz,
    /// no compensation), this product's default (1 kHz, compensated) and the rig's physical
    /// limit (the best 0/i_max square wave), plus the fig11 case, a 10 Hz run at half the
    /// reachable amplitude and both with a mis-set supply model.
    Sweep {
        /// Medium of the simulated rig.
        #[arg(long, default_value = "water-0.415")]
        medium: String,
        /// Preset variant: paper or physics.
        #[arg(long, default_value = "paper")]
        variant: String,
        /// Which rig: measured or wide-band (docs/plant.md section 0).
        #[arg(long, default_value = "measured")]
        model: String,
        /// Frequencies (Hz), comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "0.5,1,2,3,5,7,10,14,20")]
        freqs: Vec<f64>,
        /// Sine amplitude (mm).
        #[arg(long, default_value_t = 2.54)]
        amplitude_mm: f64,
        /// Sine centre (mm): mid-stroke.
        #[arg(long, default_value_t = 6.35)]
        offset_mm: f64,
        /// Length of each sine run (s); the last 10 s are scored.
        #[arg(long, default_value_t = 30.0)]
        duration: f64,
        /// Control rate of the default configuration (Hz).
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// Only the sine rows (no fig11 case, 10 Hz check or mis-set supply model).
        #[arg(long)]
        no_checks: bool,
        /// Write the rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Plot amplitude and phase against frequency (PNG).
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// Ask supply-proc to clear its latched faults; each is cleared only once its cause is
    /// gone (commands flowing again, temperature estimates below the limit minus the margin,
    /// displacement within the stroke limits). Exits non-zero if any fault stays latched.
    Reset {
        #[command(flatten)]
        common: sma_runtime::proc::CommonArgs,
    },
    /// Dry run of the hardware backend: open the configured comedi devices, print what they
    /// are (board, channels, ranges, maxdata) and read each configured input once, without
    /// writing any output.
    CheckHw {
        /// Configuration with hw.backend = "comedi".
        #[arg(long, short)]
        config: PathBuf,
    },
    /// One stage of `smactl bench` (internal).
    #[command(hide = true)]
    BenchStage {
        role: String,
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        summary: PathBuf,
        /// The DAQ stage's ticks this far after the grid of whole periods (ns).
        #[arg(long, default_value_t = 0)]
        phase_ns: u64,
    },
    /// Run the paper's calibration procedure on the simulated rig: print alpha and beta and
    /// optionally write them into a config.
    Calibrate {
        /// Rig configuration whose [rig] is calibrated (and which --write updates).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Built-in scenario whose rig is calibrated.
        #[arg(long, short)]
        scenario: Option<String>,
        /// Calibrate every preset (paper-matched and physics) and print them beside Table 1.
        #[arg(long)]
        all_presets: bool,
        /// Write the configuration with the calibrated alpha and beta to this file.
        #[arg(long)]
        write: Option<PathBuf>,
        /// Write the results as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Identify, after the calibration, what the default controller depends on (the supply's
    /// lag and slew, the loop delay, the noise, the thermal rate at the operating point, the
    /// dead band after a reversal) and derive [controller.comp] from it.
    Tune {
        /// Rig configuration to tune (its controller.alpha and beta are the calibration).
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Built-in scenario whose rig is tuned.
        #[arg(long, short)]
        scenario: Option<String>,
        /// Write the configuration with the derived [controller.comp] to this file.
        #[arg(long)]
        write: Option<PathBuf>,
        /// Write what was identified and the rules as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Feed a recording's DAQ frames through the control law and check that it reproduces the
    /// recorded supply commands bit for bit (exit status 1 if not); with --config, replay
    /// through a changed controller and report the difference.
    Replay {
        /// The recording (MCAP).
        file: PathBuf,
        /// Replay through this configuration instead of the recorded one.
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Review plots and metrics of a recording: per channel the paper's Figs. 8-13 views
    /// (chNN.png), the latency distribution, an all-channels overview, and metrics.json with
    /// the same per-channel fields as `smactl sim --json`.
    Report {
        /// The recording (MCAP).
        file: PathBuf,
        /// Output directory.
        #[arg(long, short)]
        out: PathBuf,
        /// Only these channels' PNGs (comma-separated; metrics always cover every channel).
        #[arg(long, value_delimiter = ',')]
        channels: Option<Vec<usize>>,
        /// The rig to report on, in a file recorded from several (`smactl record --rig '*'`);
        /// a file holding one rig needs none.
        #[arg(long)]
        rig: Option<String>,
    },
    /// Record a running rig from another process or host through its bridge (bridge-proc,
    /// `smactl up --live`): every topic it serves, into one MCAP file `smactl report` reads.
    Record {
        /// The Zenoh endpoint of a rig's bridge (tcp/HOST:7447); repeat for several hosts.
        #[arg(long, required = true)]
        zenoh: Vec<String>,
        /// The rig (`live.rig` in its config), or '*' for every rig reachable (topics are
        /// then prefixed by the rig: /rig0/ctrl/state).
        #[arg(long, default_value = "*")]
        rig: String,
        /// The MCAP file to write.
        #[arg(long)]
        out: PathBuf,
        /// Keep for each rig the samples it stamped within this long of its own first sample
        /// (s), and stop once every rig has delivered them; without it, at Ctrl-C or SIGTERM.
        #[arg(long)]
        duration: Option<f64>,
        /// Write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Salvage every complete chunk (and the metadata) of a recording whose writer was
    /// killed, into a new indexed file; says how much was lost.
    Recover {
        /// The damaged recording.
        damaged: PathBuf,
        /// Where to write the recovered one.
        fixed: PathBuf,
        /// Write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// KP hysteresis model tools.
    Kp {
        #[command(subcommand)]
        cmd: KpCmd,
    },
    /// List the built-in scenarios, or print one as a TOML config.
    Scenarios {
        /// Print this scenario's configuration.
        #[arg(long)]
        show: Option<String>,
    },
}

#[derive(Subcommand)]
pub(crate) enum KpCmd {
    /// Evaluate a model on an input sequence (one value per line), from the memory of a wire
    /// far below s_min; prints one output per line.
    Eval {
        /// MODEL.json.
        #[arg(long)]
        model: PathBuf,
        /// Input file, one value per line.
        #[arg(long)]
        input: PathBuf,
    },
    /// Fit non-negative weights to a recorded trace (`smactl sim --trace`) or to two
    /// one-value-per-line files, and write MODEL.json.
    Fit {
        /// Trace CSV from `smactl sim --trace`.
        #[arg(long, conflicts_with_all = ["input", "output_values"])]
        trace: Option<PathBuf>,
        /// Channel to take from the trace.
        #[arg(long, default_value_t = 0)]
        channel: usize,
        /// Trace column used as model input.
        #[arg(long, default_value = "t_hat")]
        input_column: String,
        /// Trace column used as model output.
        #[arg(long, default_value = "y_m")]
        output_column: String,
        /// Input values, one per line (instead of --trace).
        #[arg(long, requires = "output_values")]
        input: Option<PathBuf>,
        /// Output values, one per line (instead of --trace).
        #[arg(long = "outputs")]
        output_values: Option<PathBuf>,
        /// Grid size K.
        #[arg(long, default_value_t = 13)]
        k: usize,
        /// Input range.
        #[arg(long, default_value_t = -10.0, allow_hyphen_values = true)]
        s_min: f64,
        /// Input range.
        #[arg(long, default_value_t = 60.0)]
        s_max: f64,
        /// Write the model here.
        #[arg(long, short)]
        out: PathBuf,
    },
}
