//! smactl: the front door. See `smactl --help`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use sma_settings::scenario;
use smactl::sim::{self, CsvTrace, SimResult, TraceRow};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "smactl", version, about = "Adaptive control of SMA wire actuators: simulate, calibrate, run the pipeline")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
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
        /// CPUs for daq, ctrl and supply (comma-separated; default: the last CPU).
        #[arg(long, value_delimiter = ',')]
        cpus: Option<Vec<usize>>,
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
enum KpCmd {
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

fn read(p: &std::path::Path) -> anyhow::Result<String> {
    std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))
}

fn kp(cmd: KpCmd) -> anyhow::Result<()> {
    use smactl::kptool;
    match cmd {
        KpCmd::Eval { model, input } => {
            let mf: sma_law::model_file::ModelFile =
                serde_json::from_str(&read(&model)?).map_err(|e| anyhow::anyhow!("{}: not a KP model file: {e}", model.display()))?;
            let xs = kptool::parse_column(&read(&input)?, &input.display().to_string()).map_err(anyhow::Error::msg)?;
            let ys = kptool::eval(&mf, &xs).map_err(|e| anyhow::anyhow!("{}: {e}", model.display()))?;
            let mut out = String::with_capacity(ys.len() * 24);
            for y in ys {
                out.push_str(&format!("{y:.17e}\n"));
            }
            print!("{out}");
        }
        KpCmd::Fit { trace, channel, input_column, output_column, input, output_values, k, s_min, s_max, out } => {
            let (xs, ys) = match (trace, input, output_values) {
                (Some(t), _, _) => kptool::columns_from_trace(&read(&t)?, channel, &input_column, &output_column)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", t.display()))?,
                (None, Some(i), Some(o)) => (
                    kptool::parse_column(&read(&i)?, &i.display().to_string()).map_err(anyhow::Error::msg)?,
                    kptool::parse_column(&read(&o)?, &o.display().to_string()).map_err(anyhow::Error::msg)?,
                ),
                _ => anyhow::bail!("give --trace FILE, or --input FILE and --outputs FILE"),
            };
            let f = kptool::fit(&xs, &ys, kptool::FitSettings { k, s_min, s_max, ..Default::default() }).map_err(anyhow::Error::msg)?;
            std::fs::write(&out, serde_json::to_string_pretty(&f.model)?).with_context(|| format!("cannot write {}", out.display()))?;
            println!(
                "fitted {} weights to {} samples: RMS residual {:.3e}; wrote {}",
                f.model.weights.len(),
                f.samples,
                f.rms_residual,
                out.display()
            );
        }
    }
    Ok(())
}

fn print_summary(res: &SimResult) {
    println!(
        "{}: {} channel(s), {:.0} Hz, {:.1} s simulated, scored from {:.1} s, {:.0}x real time",
        res.name,
        res.channels.len(),
        res.rate_hz,
        res.duration_s,
        res.score_from_s,
        res.sim_speed_x_realtime
    );
    println!("{:>3} {:>10} {:>9} {:>8} {:>8} {:>9} {:>9}", "ch", "rms %pp", "lag deg", "ratio", "max A", "dI rms A", "max T C");
    let show = |v: Option<f64>, p: usize| v.map(|x| format!("{x:.p$}")).unwrap_or_else(|| "-".into());
    for c in &res.channels {
        println!(
            "{:>3} {:>10.2} {:>9} {:>8} {:>8.2} {:>9.3} {:>9.1}",
            c.channel,
            c.rms_error_pct_pp,
            show(c.phase_lag_deg, 1),
            show(c.amplitude_ratio, 3),
            c.max_current_a,
            c.rms_current_step_a,
            c.max_true_temp_c
        );
        for s in &c.steps {
            println!(
                "      step at {:>6.1} s, {:+.3} mm: settles in {} s, final error {:.1} % of the step",
                s.t_step,
                s.height_m * 1e3,
                show(s.settle_s, 2),
                s.final_error_pct
            );
        }
    }
}

fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Bench {
            config,
            channels,
            rate,
            duration,
            cpus,
            sweep,
            sweep_rates,
            sweep_duration,
            no_nort,
            no_uds,
            segments,
            interleave,
            json,
            plot,
            workdir,
        } => {
            let dir = workdir.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("smactl-bench-{}", std::process::id())));
            let args = smactl::bench::BenchArgs {
                config,
                channels,
                rate_hz: rate,
                duration_s: duration,
                cpus,
                sweep: if sweep { sweep_rates } else { Vec::new() },
                sweep_duration_s: sweep_duration,
                skip_nort: no_nort,
                skip_uds: no_uds,
                segments,
                interleave,
                workdir: dir.clone(),
            };
            let res = smactl::bench::run(&args);
            if workdir.is_none() {
                let _ = std::fs::remove_dir_all(&dir);
            }
            let report = res?;
            smactl::bench::print(&report);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&report)?).with_context(|| format!("cannot write {}", p.display()))?;
            }
            if let Some(p) = plot {
                smactl::bench::plot(&report, &p)?;
                println!("wrote {}", p.display());
            }
        }
        Cmd::Report { file, out, channels } => {
            let m = smactl::report::report(&file, &out, channels.as_deref())?;
            let worst = m.channels.iter().map(|c| c.rms_error_pct_pp).fold(f64::NAN, f64::max);
            println!(
                "{}: {} ticks, {} channels; worst RMS error {:.2} % of p-p; wrote plots, metrics.json and plots.json to {}",
                m.file,
                m.ticks,
                m.channels.len(),
                worst,
                out.display()
            );
        }
        Cmd::Status { common, window, json } => {
            let cfg = common.load().map_err(anyhow::Error::msg)?;
            let st = smactl::ops::status(&cfg, std::time::Duration::from_secs_f64(window))?;
            smactl::ops::print_status(&st);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&st)?).with_context(|| format!("cannot write {}", p.display()))?;
            }
            let bad: Vec<&str> = st.iter().filter(|p| !p.alive && p.name != "logger").map(|p| p.name.as_str()).collect();
            if !bad.is_empty() {
                anyhow::bail!("not heard from: {}", bad.join(", "));
            }
            if st.iter().any(|p| !p.faults.is_empty()) {
                anyhow::bail!("a fault is latched (smactl reset clears it once its cause is gone)");
            }
        }
        Cmd::Sweep { medium, variant, freqs, amplitude_mm, offset_mm, duration, rate, no_checks, json, plot } => {
            let medium = sma_plant::Medium::from_name(&medium).ok_or_else(|| {
                anyhow::anyhow!("--medium {medium}: not a medium (still-air, vortex-air, water-0.167, water-0.347, water-0.415)")
            })?;
            let variant = match variant.as_str() {
                "paper" => sma_plant::Variant::Paper,
                "physics" => sma_plant::Variant::Physics,
                v => anyhow::bail!("--variant {v}: not a variant (paper, physics)"),
            };
            if freqs.is_empty() || freqs.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
                anyhow::bail!("--freqs: every frequency must be a positive number");
            }
            if !(amplitude_mm > 0.0 && offset_mm.is_finite() && duration > 10.0 && rate > 0.0) {
                anyhow::bail!("--amplitude-mm must be positive, --duration above 10 s, --rate positive");
            }
            let a = smactl::sweep::SweepArgs {
                medium,
                variant,
                freqs,
                amplitude_m: amplitude_mm * 1e-3,
                offset_m: offset_mm * 1e-3,
                duration_s: duration,
                score_last_s: 10.0,
                rate_hz: rate,
                no_checks,
            };
            let s = smactl::sweep::run(&a)?;
            smactl::sweep::print(&s);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&s.rows)?).with_context(|| format!("cannot write {}", p.display()))?;
            }
            if let Some(p) = plot {
                smactl::sweep::plot(&s, amplitude_mm, &p)?;
            }
        }
        Cmd::Soak { common, minutes, growth_limit_kb, json } => {
            let dir = std::env::temp_dir().join(format!("smactl-soak-{}", std::process::id()));
            let r = smactl::soak::soak(&common, minutes, &dir, growth_limit_kb);
            let _ = std::fs::remove_dir_all(&dir);
            let r = r?;
            smactl::soak::print(&r);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&r)?).with_context(|| format!("cannot write {}", p.display()))?;
            }
            if !r.ok {
                anyhow::bail!("soak failed");
            }
        }
        Cmd::Reset { common } => {
            let cfg = common.load().map_err(anyhow::Error::msg)?;
            let a = smactl::ops::reset(&cfg, std::time::Duration::from_secs(2))?;
            let names = |b: u32| sma_wire::FaultSet::from_bits(b).to_string();
            if a.fault == 0 {
                println!("reset: no fault latched; outputs follow the controllers again");
            } else {
                anyhow::bail!("reset refused for [{}]: the cause is still present (still latched: [{}])", names(a.refused), names(a.fault));
            }
        }
        Cmd::CheckHw { config } => {
            let cfg = sma_settings::Config::load(&config).map_err(|e| anyhow::anyhow!("{e}"))?;
            print!("{}", smactl::checkhw::check(&cfg)?);
        }
        Cmd::BenchStage { role, config, dir, summary, phase_ns } => smactl::bench::stage(&role, &config, &dir, &summary, phase_ns)?,
        Cmd::Up { common, json, workdir, dump_commands, record } => {
            let cfg = common.load().map_err(anyhow::Error::msg)?;
            let tmp;
            let dir = match &workdir {
                Some(d) => d.clone(),
                None => {
                    tmp = std::env::temp_dir().join(format!("smactl-up-{}", std::process::id()));
                    tmp.clone()
                }
            };
            let record = record.map(|p| if p.is_absolute() { p } else { std::env::current_dir().unwrap_or_default().join(p) });
            let report = smactl::up::up(&common, &cfg, &dir, dump_commands.as_deref(), record.as_deref())?;
            smactl::up::print(&report, &cfg);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&report)?).with_context(|| format!("cannot write {}", p.display()))?;
            }
            if workdir.is_none() {
                let _ = std::fs::remove_dir_all(&dir);
            }
            if !report.failures.is_empty() {
                anyhow::bail!("{} process(es) failed", report.failures.len());
            }
        }
        Cmd::Sim { config, scenario, duration, rate, json, trace, save_model, dump_commands, record: rec_path } => {
            let mut cfg = smactl::resolve_config(config.as_deref(), scenario.as_deref())?;
            if let Some(d) = duration {
                cfg.run.duration_s = d;
                if cfg.run.score_from_s >= d {
                    cfg.run.score_from_s = (d - 10.0).max(0.0);
                }
            }
            if let Some(r) = rate {
                cfg.run.rate_hz = r;
            }
            cfg.validate()?;
            let mut dump: Vec<u8> = Vec::new();
            let want_dump = dump_commands.is_some();
            let mut record = |row: &TraceRow| {
                if want_dump {
                    dump.extend_from_slice(&row.out.i_cmd.to_le_bytes());
                }
            };
            let (res, lp) = match &trace {
                Some(p) => {
                    let f = std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?;
                    let mut w = CsvTrace::new(std::io::BufWriter::new(f))?;
                    let res = sim::run_recorded(
                        &cfg,
                        &mut |row: &TraceRow| {
                            sim::TickSink::row(&mut w, row);
                            record(row);
                        },
                        rec_path.as_deref(),
                    )?;
                    w.finish().with_context(|| format!("writing {}", p.display()))?;
                    res
                }
                None => sim::run_recorded(&cfg, &mut record, rec_path.as_deref())?,
            };
            if let Some(p) = &dump_commands {
                std::fs::write(p, &dump).with_context(|| format!("cannot write {}", p.display()))?;
            }
            print_summary(&res);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&res)?).with_context(|| format!("cannot write {}", p.display()))?;
            }
            if let Some(p) = save_model {
                let mf = sma_law::model_file::ModelFile::from_model(lp.ctrls[0].model());
                std::fs::write(&p, serde_json::to_string_pretty(&mf)?).with_context(|| format!("cannot write {}", p.display()))?;
                println!("saved channel 0's adapted model to {}", p.display());
            }
        }
        Cmd::Calibrate { config, scenario, all_presets, write, json } => {
            use sma_plant::{Medium, RigParams, Variant};
            use smactl::calibrate::{calibrate, CalSettings, SimCal};
            let cfg = smactl::resolve_config(config.as_deref(), scenario.as_deref())?;
            let settings = CalSettings { s_max: cfg.controller.kp.s_max, i_max: cfg.controller.i_max, ..CalSettings::default() };
            let rate = cfg.run.rate_hz.max(1000.0);
            if all_presets {
                println!(
                    "{:<12} {:<8} {:>9} {:>7} {:>9} {:>7} {:>8} {:>8} {:>8}",
                    "medium", "variant", "alpha", "beta", "T1 alpha", "T1 beta", "d alpha", "d beta", "u_max"
                );
                let mut rows = Vec::new();
                for m in Medium::ALL {
                    for v in [Variant::Paper, Variant::Physics] {
                        let p = RigParams { medium: m, variant: v, ..cfg.rig.clone() };
                        let mut io = SimCal::new(&p, rate).map_err(|e| anyhow::anyhow!("rig.{e}"))?;
                        let r = calibrate(&mut io, settings)?;
                        let t1 = m.table1();
                        let pct =
                            |a: f64, b: Option<f64>| b.map(|b| format!("{:+.0}%", 100.0 * (a / b - 1.0))).unwrap_or_else(|| "-".into());
                        let num = |b: Option<f64>| b.map(|b| format!("{b:.2}")).unwrap_or_else(|| "-".into());
                        println!(
                            "{:<12} {:<8} {:>9.3} {:>7.3} {:>9} {:>7} {:>8} {:>8} {:>8.1}",
                            m.name(),
                            format!("{v:?}").to_lowercase(),
                            r.alpha,
                            r.beta,
                            num(t1.map(|t| t.0)),
                            num(t1.map(|t| t.1)),
                            pct(r.alpha, t1.map(|t| t.0)),
                            pct(r.beta, t1.map(|t| t.1)),
                            r.u_max
                        );
                        rows.push(
                            serde_json::json!({"medium": m.name(), "variant": format!("{v:?}").to_lowercase(), "result": r, "table1": t1}),
                        );
                    }
                }
                if let Some(p) = json {
                    std::fs::write(&p, serde_json::to_string_pretty(&rows)?)?;
                }
            } else {
                let mut io = SimCal::new(&cfg.rig, rate).map_err(|e| anyhow::anyhow!("rig.{e}"))?;
                let r = calibrate(&mut io, settings)?;
                println!(
                    "calibrated {} ({:?}): alpha = {:.3} 1/s, beta = {:.3}  (y_max {:.2} mm, u_max {:.1} A^2 = {:.2} A, fall {:.3} s, {:.0} s of rig time)",
                    cfg.rig.medium.name(),
                    cfg.rig.variant,
                    r.alpha,
                    r.beta,
                    r.y_max * 1e3,
                    r.u_max,
                    r.u_max.sqrt(),
                    r.dt_fall,
                    r.duration_s
                );
                if let Some(p) = json {
                    std::fs::write(&p, serde_json::to_string_pretty(&r)?)?;
                }
                if let Some(p) = write {
                    let mut out = cfg.clone();
                    out.controller.alpha = r.alpha;
                    out.controller.beta = r.beta;
                    std::fs::write(&p, out.to_toml()).with_context(|| format!("cannot write {}", p.display()))?;
                    println!("wrote {} with controller.alpha and controller.beta", p.display());
                }
            }
        }
        Cmd::Replay { file, config, json } => {
            let rec = sma_recorder::read::Recording::open(&file).map_err(anyhow::Error::msg)?;
            let cfg = match &config {
                Some(p) => sma_settings::Config::load(p)?,
                None => {
                    let text = rec.config_toml().ok_or_else(|| {
                        anyhow::anyhow!("{}: no recorded configuration (metadata `recording.config_toml`); give --config", file.display())
                    })?;
                    sma_settings::Config::parse(text, &format!("{} (recorded config)", file.display()), std::path::Path::new("."))?
                }
            };
            let r = smactl::replay::replay(&rec, &cfg)?;
            if r.differing == 0 {
                println!(
                    "replayed {} ticks x {} channels: all {} commands identical to the recording, bit for bit",
                    r.ticks, r.channels, r.compared
                );
            } else {
                println!(
                    "replayed {} ticks x {} channels: {} of {} commands differ; max |difference| {:.6} A, RMS {:.6} A",
                    r.ticks, r.channels, r.differing, r.compared, r.max_abs_diff_a, r.rms_diff_a
                );
                if let Some((t, ch, a, b)) = r.first_difference {
                    println!("first difference at tick {t}, channel {ch}: recorded {a} A, replayed {b} A");
                }
            }
            if r.ticks_without_command > 0 {
                println!("{} tick(s) had no complete recorded command (not compared)", r.ticks_without_command);
            }
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&r)?)?;
            }
            if r.differing > 0 && config.is_none() {
                anyhow::bail!("the recorded configuration does not reproduce the recorded commands");
            }
        }
        Cmd::Recover { damaged, fixed, json } => {
            let r = smactl::recover::recover(&damaged, &fixed)?;
            let span = (r.last_log_time_ns.saturating_sub(r.first_log_time_ns)) as f64 / 1e9;
            if r.was_complete {
                println!(
                    "{} was complete: copied {} messages ({span:.3} s) and {} metadata records to {}",
                    damaged.display(),
                    r.messages,
                    r.metadata_records,
                    fixed.display()
                );
            } else {
                println!(
                    "recovered {} messages covering {span:.3} s and {} metadata records into {}; lost: {} (the unfinished last chunk){}",
                    r.messages,
                    r.metadata_records,
                    fixed.display(),
                    "whatever came after the last complete chunk, at most the recorder's 1 s flush interval".to_string(),
                    r.stopped_by.as_ref().map(|s| format!(", reading stopped at: {s}")).unwrap_or_default()
                );
            }
            for (t, n) in &r.per_topic {
                println!("  {t}: {n}");
            }
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&r)?)?;
            }
        }
        Cmd::Kp { cmd } => kp(cmd)?,
        Cmd::Scenarios { show } => match show {
            Some(n) => {
                let s = scenario::find(&n).ok_or_else(|| anyhow::anyhow!("no built-in scenario `{n}`"))?;
                print!("{}", s.config().to_toml());
            }
            None => {
                for s in scenario::SCENARIOS {
                    println!("{:<10} {}", s.name, s.about);
                }
            }
        },
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("smactl: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
