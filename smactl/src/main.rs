//! smactl: the front door. See `smactl --help`.

use anyhow::Context;
use clap::Parser;
use cli::{Cli, Cmd, KpCmd};
use sma_settings::scenario;
use smactl::sim::{self, CsvTrace, SimResult, TraceRow};
use std::process::ExitCode;

mod cli;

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
    if let Some(g) = &res.thermal_guard {
        match g.trip {
            None => println!("thermal guard: hottest modelled wire {:.0} C of {:.0}", g.peak_c, g.t_wire_max_c),
            Some((k, ch, t)) => println!(
                "thermal guard TRIPPED at tick {k}: channel {ch}'s modelled wire {t:.0} C > {:.0}; every output at 0 A from then on",
                g.t_wire_max_c
            ),
        }
    }
}

/// What `smactl calibrate` and `smactl tune` ran on: the simulated rig's medium and preset,
/// or the backend the config drives.
fn rig_name(cfg: &sma_settings::Config) -> String {
    match cfg.hw.backend {
        sma_hw::Backend::Sim => format!("{} ({:?})", cfg.rig.medium.name(), cfg.rig.variant),
        sma_hw::Backend::Fake => format!("the fake board's rig, {} ({:?})", cfg.rig.medium.name(), cfg.rig.variant),
        sma_hw::Backend::Comedi => format!("the rig of {} (comedi)", cfg.source),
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
            daq_cpus,
            rig_helper_cpus,
            shards,
            ctrl_cpus,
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
                daq_cpus,
                rig_helper_cpus,
                shards,
                ctrl_cpus,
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
        Cmd::Record { zenoh, rig, out, duration, json } => {
            let r = smactl::record::record(&zenoh, &rig, &out, duration)?;
            let total: u64 = r.messages.values().sum();
            println!(
                "{}: {total} messages of {} topic(s) from rig(s) {} in {:.1} s; {} dropped (writer behind), {} unreadable",
                r.file,
                r.messages.len(),
                r.rigs.join(", "),
                r.seconds,
                r.dropped,
                r.unreadable
            );
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&r)?).with_context(|| format!("cannot write {}", p.display()))?;
            }
        }
        Cmd::Report { file, out, channels, rig } => {
            let m = smactl::report::report_rig(&file, &out, channels.as_deref(), rig.as_deref())?;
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
            let bad: Vec<&str> =
                st.iter().filter(|p| !p.alive && p.name != "logger" && p.name != "bridge").map(|p| p.name.as_str()).collect();
            if !bad.is_empty() {
                anyhow::bail!("not heard from: {}", bad.join(", "));
            }
            if st.iter().any(|p| !p.faults.is_empty()) {
                anyhow::bail!("a fault is latched (smactl reset clears it once its cause is gone)");
            }
        }
        Cmd::Sweep { medium, variant, model, freqs, amplitude_mm, offset_mm, duration, rate, no_checks, json, plot } => {
            let medium = medium_arg(&medium)?;
            use sma_plant::{RigModel, Variant};
            let variant = named("--variant", &variant, "a variant", Variant::from_name(&variant), Variant::ALL.map(Variant::name))?;
            let model = named("--model", &model, "a rig model", RigModel::from_name(&model), RigModel::ALL.map(RigModel::name))?;
            if freqs.is_empty() {
                anyhow::bail!("--freqs: give at least one frequency");
            }
            for f in &freqs {
                smactl::positive("--freqs", *f, "Hz")?;
            }
            smactl::positive("--amplitude-mm", amplitude_mm, "mm")?;
            smactl::positive("--rate", rate, "Hz")?;
            if !offset_mm.is_finite() {
                anyhow::bail!("--offset-mm {offset_mm}: must be a number of mm");
            }
            // the score is the last 10 s, after the learners have settled
            if !(duration > 10.0) {
                anyhow::bail!("--duration {duration}: must be more than the 10 s the sweep scores");
            }
            let a = smactl::sweep::SweepArgs {
                medium,
                variant,
                model,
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
        Cmd::Drill { name, common, medium, at, json, workdir } => {
            use smactl::drill::{self, Drill, DrillSettings};
            let drills: Vec<Drill> = match name.as_str() {
                "all" => Drill::ALL.to_vec(),
                n => vec![Drill::from_name(n).ok_or_else(|| {
                    let known: Vec<&str> = Drill::ALL.iter().map(|d| d.name()).collect();
                    anyhow::anyhow!("no drill `{n}` (there are: {}, all)", known.join(", "))
                })?],
            };
            let medium = medium.as_deref().map(medium_arg).transpose()?;
            smactl::positive("--at", at, "seconds (the injection time)")?;
            let mut reports = Vec::new();
            for d in drills {
                let dir = drill::workdir(d, workdir.as_deref());
                let s = DrillSettings { at_s: at, medium, workdir: dir.clone() };
                let r = drill::run(&common, d, &s);
                if workdir.is_none() {
                    let _ = std::fs::remove_dir_all(&dir);
                }
                let r = r?;
                drill::print(&r);
                reports.push(r);
            }
            if let Some(p) = json {
                let text =
                    if reports.len() == 1 { serde_json::to_string_pretty(&reports[0])? } else { serde_json::to_string_pretty(&reports)? };
                std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
            }
            let failed: Vec<&str> = reports.iter().filter(|r| !r.passed).map(|r| r.drill).collect();
            if !failed.is_empty() {
                anyhow::bail!("drill(s) failed: {}", failed.join(", "));
            }
        }
        Cmd::Matrix { quick, json, plot, from } => {
            let m = match from {
                Some(f) => serde_json::from_str(&std::fs::read_to_string(&f).with_context(|| format!("cannot read {}", f.display()))?)
                    .with_context(|| format!("{}: not a matrix written by smactl matrix --json", f.display()))?,
                None => smactl::matrix::run(quick, &mut |r| {
                    eprintln!(
                        "{} {} {:.3} mm: alpha {:.3} beta {:.3}, i_max {:.2} A, bandwidth {:.4} Hz",
                        r.medium, r.variant, r.wire_d_mm, r.alpha, r.beta, r.i_max_a, r.bandwidth_hz
                    )
                })?,
            };
            smactl::matrix::print(&m);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&m)?).with_context(|| format!("cannot write {}", p.display()))?;
            }
            if let Some(p) = plot {
                smactl::matrix::plot(&m, &p)?;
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
                let mf = sma_law::model_file::ModelFile::from_model(lp.bank.controller(0).model());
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
                        let mut io = SimCal::new(&p, rate).map_err(anyhow::Error::msg)?;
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
                let r = if cfg.simulated() {
                    calibrate(&mut SimCal::new(&cfg.rig, rate).map_err(anyhow::Error::msg)?, settings)?
                } else {
                    smactl::rigio::run_experiment(&cfg, rate, "calibrate", |io| calibrate(io, settings))?
                };
                println!(
                    "calibrated {}: alpha = {:.3} 1/s, beta = {:.3}  (y_max {:.2} mm, u_max {:.1} A^2 = {:.2} A, fall {:.3} s, {:.0} s of rig time)",
                    rig_name(&cfg),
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
                    if cfg.hw.backend.has_board() {
                        // the guard's cooling rate is the lab's decision (less if the flow may
                        // stop), so it is pointed out, not written
                        println!(
                            "note: safety.thermal.alpha_per_s is {}; 0.7 of this alpha is {:.1} 1/s (docs/safety.md)",
                            cfg.safety.thermal.alpha_per_s.map(|a| format!("{a}")).unwrap_or_else(|| "unset".into()),
                            0.7 * r.alpha
                        );
                    }
                }
            }
        }
        Cmd::Tune { config, scenario, write, json } => {
            let cfg = smactl::resolve_config(config.as_deref(), scenario.as_deref())?;
            let (id, comp, rules) = smactl::tune::tune(&cfg)?;
            println!(
                "identified on {} at {} Hz ({:.0} s of rig time): supply lag {:.1} ms, slew {:.0} A/s{}, transport {} periods, current noise {:.1} mA, displacement noise {:.2} um, stroke {:.2} mm, thermal rate at {:.0} % of the stroke {:.3}/s (calibrated alpha {:.3}), dead band after a reversal {:.1} A^2 ({:.1} law units)",
                rig_name(&cfg),
                cfg.run.rate_hz,
                id.duration_s,
                id.supply_tau_s * 1e3,
                id.supply_slew_a_per_s,
                if id.slew_binding { "" } else { " (not reached: a lower bound)" },
                id.transport_ticks,
                id.sigma_i_a * 1e3,
                id.sigma_y_m * 1e6,
                id.y_max_m * 1e3,
                100.0 * id.y_op_frac,
                id.alpha_op,
                cfg.controller.alpha,
                id.dead_band_u,
                id.dead_band_s
            );
            for r in &rules {
                println!("  controller.comp.{:<20} = {:<10.5} {}", r.key, r.value, r.why);
            }
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&serde_json::json!({"identified": id, "rules": rules}))?)
                    .with_context(|| format!("cannot write {}", p.display()))?;
            }
            if let Some(p) = write {
                let mut out = cfg.clone();
                out.controller.comp = sma_settings::controller::CompConfig::all_of(&comp);
                std::fs::write(&p, out.to_toml()).with_context(|| format!("cannot write {}", p.display()))?;
                println!("wrote {} with [controller.comp]", p.display());
                if cfg.controller.mode == sma_settings::config::ControllerMode::Paper {
                    println!("note: controller.mode is \"paper\"; the written gains take effect with mode = \"default\"");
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
                    "recovered {} messages covering {span:.3} s and {} metadata records into {}; lost: whatever came after the last complete chunk, at most the recorder's 1 s flush interval (the unfinished last chunk){}",
                    r.messages,
                    r.metadata_records,
                    fixed.display(),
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

/// `found`, what `flag`'s `value` names, or an error naming the flag, the value and every
/// name there is (`what`: "a medium of the rig").
fn named<T, const N: usize>(flag: &str, value: &str, what: &str, found: Option<T>, names: [&str; N]) -> anyhow::Result<T> {
    found.ok_or_else(|| anyhow::anyhow!("{flag} {value}: not {what} (there are: {})", names.join(", ")))
}

/// `--medium`'s value as one of the rig's media, or an error listing them.
fn medium_arg(m: &str) -> anyhow::Result<sma_plant::Medium> {
    use sma_plant::Medium;
    named("--medium", m, "a medium of the rig", Medium::from_name(m), Medium::ALL.map(Medium::name))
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
