//! The rig configuration (TOML): channels, rates, controller parameters, KP settings, limits,
//! references and the simulated rig's preset. Unknown keys are errors; every error names the
//! file, the key and the problem.

use serde::{Deserialize, Serialize};
use sma_law::{KpSettings, LawParams, Reference};
use sma_plant::RigParams;
use std::path::{Path, PathBuf};

/// A configuration error: where and what.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {key}: {problem}")]
pub struct ConfigError {
    /// The file (or `<built-in scenario NAME>`).
    pub file: String,
    /// Dotted key, e.g. `controller.alpha` or `channel[3].beta`.
    pub key: String,
    /// What is wrong.
    pub problem: String,
}

/// Clock mode of the multi-process pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Lockstep: simulated time advances when the previous tick's command has arrived.
    #[default]
    Lockstep,
    /// Realtime: absolute clock_nanosleep deadlines.
    Realtime,
}

/// `[run]`: channels, rate, duration, scoring window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Number of channels.
    pub channels: usize,
    /// Control (sampling) rate (Hz).
    pub rate_hz: f64,
    /// Run length (s).
    pub duration_s: f64,
    /// Start of the scored window (s); tracking figures cover [score_from_s, duration_s].
    pub score_from_s: f64,
    /// Clock mode of the pipeline.
    pub clock: ClockMode,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig { channels: 1, rate_hz: 100.0, duration_s: 35.0, score_from_s: 25.0, clock: ClockMode::Lockstep }
    }
}

use crate::controller::comp_key;
pub use crate::controller::{ChannelOverride, CompConfig, ControllerConfig, ControllerMode, KpConfig, DEFAULT_KP_HEADROOM};
pub use crate::reference::{ReferenceConfig, Units};

/// `[pipeline]`: how the processes share the work.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Channel ranges `[begin, end)` of each ctrl-proc instance; empty: one instance owns all.
    pub ctrl_instances: Vec<[usize; 2]>,
    /// Ticks without a complete command before supply-proc forces every output to 0 A.
    pub watchdog_ticks: u32,
    /// Realtime: DAQ frames out after the last complete tick before supply-proc forces every
    /// output to 0 A (frames arriving without their commands: the controller is dead or hung);
    /// 0 turns this watchdog off.
    pub watchdog_frames: u32,
    /// How long a process waits for its peers at start-up (s).
    pub peer_timeout_s: f64,
    /// Lockstep: how long daq-proc waits for the previous tick's command (s).
    pub lockstep_timeout_s: f64,
    /// Whether logger-proc is part of the run (daq-proc waits for it before the first tick).
    pub logger: bool,
    /// Whether bridge-proc (the live view, `[live]`) is part of the run: `smactl up` starts
    /// it and daq-proc waits for its subscription before the first tick, so a live view
    /// sees the run from its start (`smactl up --live` turns it on).
    pub bridge: bool,
    /// How often ctrl-proc checkpoints its adapted KP models when run with `--save-models`
    /// (s); 0: only at a clean stop.
    pub model_save_s: f64,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            ctrl_instances: Vec::new(),
            watchdog_ticks: 5,
            watchdog_frames: 2,
            peer_timeout_s: 10.0,
            lockstep_timeout_s: 2.0,
            logger: true,
            bridge: false,
            model_save_s: 10.0,
        }
    }
}

/// `[rt]`: real-time settings per process.
///
/// The default priorities rise along the chain: daq 78 < ctrl 79 < supply 80. On a shared
/// core, a SCHED_FIFO task that wakes a higher-priority one is preempted at once, so each
/// stage's publish hands the CPU straight to the next stage, and the producer's bookkeeping
/// after its publish waits until the tick's output is written. With the opposite order the
/// woken stage waits for the producer to block (measured in docs/performance.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSection {
    /// daq-proc.
    pub daq: sma_os::rt::RtConfig,
    /// ctrl-proc (every instance).
    pub ctrl: sma_os::rt::RtConfig,
    /// supply-proc.
    pub supply: sma_os::rt::RtConfig,
    /// logger-proc (normally off: the logger must never compete with the loop).
    pub logger: sma_os::rt::RtConfig,
    /// bridge-proc: never SCHED_FIFO (priority 0); `cpus` gives it cores of its own.
    pub bridge: sma_os::rt::RtConfig,
    /// CPUs of each ctrl-proc instance, in `pipeline.ctrl_instances` order, in place of
    /// `rt.ctrl.cpus` (e.g. `[[1], [0]]` spreads two instances over two cores); empty: every
    /// instance uses `rt.ctrl.cpus`.
    pub ctrl_instance_cpus: Vec<Vec<usize>>,
    /// CPUs of a helper thread of daq-proc that steps the upper half of the simulated rig's
    /// wires each tick, beside daq-proc's own thread (for channel counts whose simulation does
    /// not fit one core's period); empty: daq-proc steps every wire itself.
    pub daq_rig_helper_cpus: Vec<usize>,
}

impl RtSection {
    /// The real-time settings of ctrl-proc instance `instance`.
    pub fn ctrl_of(&self, instance: usize) -> sma_os::rt::RtConfig {
        let mut c = self.ctrl.clone();
        if let Some(cpus) = self.ctrl_instance_cpus.get(instance) {
            c.cpus = cpus.clone();
        }
        c
    }
}

impl Default for RtSection {
    fn default() -> Self {
        let at = |priority| sma_os::rt::RtConfig { priority, ..sma_os::rt::RtConfig::default() };
        let bridge = sma_os::rt::RtConfig { priority: 0, cpus: Vec::new(), mlockall: false, ..sma_os::rt::RtConfig::default() };
        RtSection {
            daq: at(78),
            ctrl: at(79),
            supply: at(80),
            logger: sma_os::rt::RtConfig::default(),
            bridge,
            ctrl_instance_cpus: Vec::new(),
            daq_rig_helper_cpus: Vec::new(),
        }
    }
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Free-text name of the run (scenario name for built-ins).
    pub name: String,
    /// `[run]`.
    pub run: RunConfig,
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// `[[channel]]`.
    pub channel: Vec<ChannelOverride>,
    /// `[reference]`.
    pub reference: ReferenceConfig,
    /// `[rig]`: the simulated rig.
    pub rig: RigParams,
    /// `[pipeline]`.
    pub pipeline: PipelineConfig,
    /// `[logger]`.
    pub logger: sma_recorder::LoggerConfig,
    /// `[live]`: bridge-proc's servers (the live view).
    pub live: sma_live::LiveConfig,
    /// `[safety]`.
    pub safety: sma_safety::SafetyConfig,
    /// `[ipc]`.
    pub ipc: sma_ipc::IpcConfig,
    /// `[rt]`.
    pub rt: RtSection,
    /// `[hw]`: the hardware backend (`backend = "sim"` by default: the simulated rig).
    pub hw: sma_hw::HwConfig,
    /// Directory relative paths resolve against (not part of the file).
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// Where the configuration came from (not part of the file).
    #[serde(skip)]
    pub source: String,
}

/// Upper bound on channels (the wire types' limit).
pub use sma_wire::MAX_CHANNELS;

fn err(file: &str, key: impl Into<String>, problem: impl Into<String>) -> ConfigError {
    ConfigError { file: file.to_string(), key: key.into(), problem: problem.into() }
}

/// Find the first NaN or infinite float anywhere in a TOML tree.
fn find_non_finite(v: &toml::Value, path: &mut String) -> Option<String> {
    match v {
        toml::Value::Float(f) if !f.is_finite() => Some(path.clone()),
        toml::Value::Table(t) => {
            for (k, v) in t {
                let len = path.len();
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
                if let Some(p) = find_non_finite(v, path) {
                    return Some(p);
                }
                path.truncate(len);
            }
            None
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                let len = path.len();
                path.push_str(&format!("[{i}]"));
                if let Some(p) = find_non_finite(v, path) {
                    return Some(p);
                }
                path.truncate(len);
            }
            None
        }
        _ => None,
    }
}

impl Config {
    /// Read and validate a configuration file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| err(&file, "(file)", format!("cannot read: {e}")))?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Config::parse(&text, &file, &base)
    }

    /// Parse and validate configuration text; `file` names it in errors, `base_dir` resolves
    /// relative paths.
    pub fn parse(text: &str, file: &str, base_dir: &Path) -> Result<Config, ConfigError> {
        let value: toml::Value = toml::from_str(text).map_err(|e| toml_error(file, text, &e))?;
        if let Some(k) = find_non_finite(&value, &mut String::new()) {
            return Err(err(file, k, "NaN or infinity is not a valid value"));
        }
        let mut cfg: Config = toml::from_str(text).map_err(|e| toml_error(file, text, &e))?;
        cfg.base_dir = base_dir.to_path_buf();
        cfg.source = file.to_string();
        cfg.validate()?;
        Ok(cfg)
    }

    /// Check every value; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let f = self.source.as_str();
        let r = &self.run;
        if r.channels == 0 || r.channels > MAX_CHANNELS {
            return Err(err(f, "run.channels", format!("must be between 1 and {MAX_CHANNELS} (got {})", r.channels)));
        }
        if !(r.rate_hz > 0.0) {
            return Err(err(f, "run.rate_hz", format!("must be positive (got {})", r.rate_hz)));
        }
        if r.rate_hz > 50_000.0 {
            return Err(err(f, "run.rate_hz", format!("at most 50 kHz is supported (got {})", r.rate_hz)));
        }
        if !(r.duration_s > 0.0) {
            return Err(err(f, "run.duration_s", format!("must be positive (got {})", r.duration_s)));
        }
        if !(r.score_from_s >= 0.0 && r.score_from_s < r.duration_s) {
            return Err(err(f, "run.score_from_s", "must be at least 0 and below run.duration_s"));
        }
        self.rig.validate().map_err(|e| err(f, format!("rig.{}", e.key), e.problem))?;
        let c = &self.controller;
        if c.kp.k < 2 || c.kp.k > sma_law::kp::K_MAX {
            return Err(err(f, "controller.kp.k", format!("must be between 2 and {} (got {})", sma_law::kp::K_MAX, c.kp.k)));
        }
        if !(c.kp.s_min < c.kp.s_max) {
            return Err(err(f, "controller.kp.s_min", "must be below controller.kp.s_max"));
        }
        if let Some(h) = c.kp.headroom {
            if !(h.is_finite() && h >= 0.0) {
                return Err(err(f, "controller.kp.headroom", format!("must be 0 or more model units (got {h})")));
            }
        }
        if c.i_max > self.rig.supply.i_max {
            return Err(err(f, "controller.i_max", format!("{} A is above the supply's rating of {} A", c.i_max, self.rig.supply.i_max)));
        }
        for ch in 0..r.channels {
            let p = self.law_params(ch);
            p.validate().map_err(|e| {
                let name = match e {
                    sma_law::controller::LawBuildError::Param(n) => n,
                    _ => "kp",
                };
                let key = match self.channel.iter().position(|o| o.index == ch) {
                    Some(i) if override_sets(&self.channel[i], name) => format!("channel[{i}].{}", comp_key(name)),
                    _ => format!("controller.{}", comp_key(name)),
                };
                err(f, key, format!("not a valid value for channel {ch}"))
            })?;
        }
        for (i, o) in self.channel.iter().enumerate() {
            if o.index >= r.channels {
                return Err(err(
                    f,
                    format!("channel[{i}].index"),
                    format!("channel {} does not exist (run.channels = {})", o.index, r.channels),
                ));
            }
            if let Some(v) = o.i_max {
                if v > self.rig.supply.i_max {
                    return Err(err(f, format!("channel[{i}].i_max"), format!("{v} A is above the supply's rating")));
                }
            }
        }
        self.reference()?;
        let pl = &self.pipeline;
        let inst = self.ctrl_ranges();
        let mut owner: Vec<Option<usize>> = vec![None; r.channels];
        for (i, [b, e]) in inst.iter().copied().enumerate() {
            if b >= e || e > r.channels {
                return Err(err(
                    f,
                    format!("pipeline.ctrl_instances[{i}]"),
                    format!("[{b}, {e}) is not a channel range within 0..{}", r.channels),
                ));
            }
            for (ch, o) in owner.iter_mut().enumerate().take(e).skip(b) {
                if let Some(j) = *o {
                    return Err(err(
                        f,
                        format!("pipeline.ctrl_instances[{i}]"),
                        format!("channel {ch} is claimed by instances {j} and {i}"),
                    ));
                }
                *o = Some(i);
            }
        }
        if let Some(ch) = owner.iter().position(Option::is_none) {
            return Err(err(f, "pipeline.ctrl_instances", format!("channel {ch} has no controller instance")));
        }
        self.logger.validate().map_err(|(k, m)| err(f, format!("logger.{k}"), m))?;
        self.live.validate().map_err(|(k, m)| err(f, format!("live.{k}"), m))?;
        if self.rt.bridge.priority != 0 {
            return Err(err(
                f,
                "rt.bridge.priority",
                "bridge-proc never runs under SCHED_FIFO: leave it at 0 (give it cores with rt.bridge.cpus)",
            ));
        }
        self.safety.validate().map_err(|(k, m)| err(f, format!("safety.{k}"), m))?;
        if !(pl.model_save_s.is_finite() && pl.model_save_s >= 0.0) {
            return Err(err(f, "pipeline.model_save_s", "must be 0 (only at stop) or a positive number of seconds"));
        }
        if pl.watchdog_ticks == 0 {
            return Err(err(f, "pipeline.watchdog_ticks", "must be at least 1"));
        }
        if !(pl.peer_timeout_s > 0.0) || !(pl.lockstep_timeout_s > 0.0) {
            return Err(err(f, "pipeline.peer_timeout_s", "timeouts must be positive"));
        }
        for (n, rt) in [
            ("daq", &self.rt.daq),
            ("ctrl", &self.rt.ctrl),
            ("supply", &self.rt.supply),
            ("logger", &self.rt.logger),
            ("bridge", &self.rt.bridge),
        ] {
            if rt.priority > 99 {
                return Err(err(f, format!("rt.{n}.priority"), "SCHED_FIFO priorities are 1..99"));
            }
            if rt.cpu_dma_latency_us < -1 {
                return Err(err(f, format!("rt.{n}.cpu_dma_latency_us"), "must be -1 (leave alone) or a latency in us >= 0"));
            }
        }
        let n_cpu = sma_os::rt::machine_cpus();
        let ci = &self.rt.ctrl_instance_cpus;
        if !ci.is_empty() && ci.len() != inst.len() {
            return Err(err(
                f,
                "rt.ctrl_instance_cpus",
                format!("{} CPU lists for {} ctrl-proc instance(s) (pipeline.ctrl_instances): give one per instance", ci.len(), inst.len()),
            ));
        }
        // every CPU list names CPUs this machine has
        let cpus_exist = |key: String, cpus: &[usize]| match cpus.iter().find(|c| **c >= n_cpu) {
            Some(c) => Err(err(f, key, format!("CPU {c} does not exist here (CPUs 0..{})", n_cpu - 1))),
            None => Ok(()),
        };
        for (i, cpus) in ci.iter().enumerate() {
            cpus_exist(format!("rt.ctrl_instance_cpus[{i}]"), cpus)?;
        }
        cpus_exist("rt.daq_rig_helper_cpus".into(), &self.rt.daq_rig_helper_cpus)?;
        if !self.rt.daq_rig_helper_cpus.is_empty() && self.hw.backend == sma_hw::Backend::Comedi {
            return Err(err(f, "rt.daq_rig_helper_cpus", "a helper steps the simulated rig's wires, and hw.backend = \"comedi\" has none"));
        }
        if self.hw.backend != sma_hw::Backend::Sim {
            let i_max = (0..self.run.channels).map(|ch| self.law_params(ch).i_max).fold(0.0, f64::max);
            self.hw.validate(self.run.channels, i_max).map_err(|(k, m)| err(f, k, m))?;
            // the fake board's rig is simulated, so its time may be stepped; a board's is not
            if self.run.clock != ClockMode::Realtime && self.hw.backend == sma_hw::Backend::Comedi {
                return Err(err(f, "run.clock", "a hardware backend runs in real time: set clock = \"realtime\""));
            }
            if self.safety.thermal.enabled && self.safety.thermal.alpha_per_s.is_none() {
                return Err(err(
                    f,
                    "safety.thermal.alpha_per_s",
                    "a hardware backend needs the thermal guard's cooling rate: 0.7 of the alpha `smactl calibrate` reads on this rig (or safety.thermal.enabled = false)",
                ));
            }
        }
        if self.ipc.prefix.is_empty() || self.ipc.prefix.contains('/') {
            return Err(err(f, "ipc.prefix", "must be a non-empty file-name prefix"));
        }
        if !(self.ipc.queue_s.is_finite() && self.ipc.queue_s > 0.0 && self.ipc.queue_s <= 10.0) {
            return Err(err(f, "ipc.queue_s", "must be a time in seconds, above 0 and at most 10"));
        }
        Ok(())
    }

    /// The independent thermal guard's parameters for this run (None when it is off): the
    /// simulated rig's medium gives the default cooling rate (0.7 of the paper's Table 1
    /// alpha; water at 0.415 m/s takes 0.347 m/s's) and ambient, a hardware backend its
    /// configured values (validated to be there).
    pub fn thermal_params(&self) -> Option<sma_safety::ThermalParams> {
        let t = &self.safety.thermal;
        if !t.enabled {
            return None;
        }
        let sim = self.hw.backend == sma_hw::Backend::Sim;
        let table1 = || self.rig.medium.table1().or(sma_plant::Medium::Water0347.table1()).map(|(a, _)| 0.7 * a).unwrap_or(0.04);
        let alpha_per_s = t.alpha_per_s.unwrap_or_else(table1);
        let ambient_c = t.ambient_c.unwrap_or(if sim { self.rig.t_inf } else { 25.0 });
        Some(sma_safety::ThermalParams {
            alpha_per_s,
            beta_k_per_a2s: t.beta_k_per_a2s,
            ambient_c,
            t_max_c: self.safety.t_wire_max_c,
            reset_below_c: self.safety.t_wire_max_c - self.safety.reset_margin_c,
        })
    }

    /// `live.users_file`, resolved against the config file's directory.
    pub fn live_users_file(&self) -> PathBuf {
        self.base_dir.join(&self.live.users_file)
    }

    /// Whether the rig is the simulated one (`hw.backend = "sim"`), which has a hidden
    /// truth to publish and record.
    pub fn simulated(&self) -> bool {
        self.hw.backend == sma_hw::Backend::Sim
    }

    /// Channel ranges of the controller instances (one over all channels when none are given).
    pub fn ctrl_ranges(&self) -> Vec<[usize; 2]> {
        if self.pipeline.ctrl_instances.is_empty() {
            vec![[0, self.run.channels]]
        } else {
            self.pipeline.ctrl_instances.clone()
        }
    }

    /// The law parameters of channel `ch` (controller defaults plus overrides).
    pub fn law_params(&self, ch: usize) -> LawParams {
        let c = &self.controller;
        let mut p = LawParams {
            alpha: c.alpha,
            beta: c.beta,
            alpha_m: c.alpha_m,
            gamma: c.gamma,
            i_max: c.i_max,
            theta_max: c.theta_max,
            dt: 1.0 / self.run.rate_hz,
            kp: KpSettings {
                s_min: c.kp.s_min,
                s_max: c.kp.s_max + c.kp.headroom_for(c.mode),
                k: c.kp.k,
                range: c.kp.operator_range,
                w0: c.kp.w0,
            },
            comp: match c.mode {
                ControllerMode::Paper => sma_law::Compensation::off(),
                ControllerMode::Default => sma_law::Compensation::product(),
            },
        };
        // the paper's law has no compensation: a `[controller.comp]` (one `smactl tune`
        // wrote, say) applies to the default mode only, so switching a tuned config to
        // `mode = "paper"` gives the paper's law exactly
        let compensated = c.mode == ControllerMode::Default;
        if compensated {
            c.comp.apply(&mut p.comp);
        }
        for o in self.channel.iter().filter(|o| o.index == ch) {
            p.alpha = o.alpha.unwrap_or(p.alpha);
            p.beta = o.beta.unwrap_or(p.beta);
            p.alpha_m = o.alpha_m.unwrap_or(p.alpha_m);
            p.gamma = o.gamma.unwrap_or(p.gamma);
            p.i_max = o.i_max.unwrap_or(p.i_max);
            if let (true, Some(cc)) = (compensated, &o.comp) {
                cc.apply(&mut p.comp);
            }
        }
        p
    }

    /// The controllers of channels `range` (one per channel, in order): a clean start, or a
    /// warm start from `controller.kp.model` when the config names a saved model. The one
    /// place the pipeline, the in-process simulation and replay build them.
    pub fn controllers(&self, range: std::ops::Range<usize>) -> Result<Vec<sma_law::ChannelController>, ConfigError> {
        let f = self.source.as_str();
        let warm = match &self.controller.kp.model {
            Some(p) => Some(load_model(&self.base_dir.join(p)).map_err(|m| err(f, "controller.kp.model", m.to_string()))?),
            None => None,
        };
        range
            .map(|ch| {
                let p = self.law_params(ch);
                match &warm {
                    Some(m) => sma_law::ChannelController::with_model(p, m.clone()),
                    None => sma_law::ChannelController::new(p),
                }
                .map_err(|e| err(f, "controller", format!("channel {ch}: {e}")))
            })
            .collect()
    }

    /// The reference in SI (reads a CSV file if the reference is one).
    pub fn reference(&self) -> Result<Reference, ConfigError> {
        let f = self.source.as_str();
        let r = match &self.reference {
            ReferenceConfig::Constant { value, units } => Reference::Constant { value: value * units.scale() },
            ReferenceConfig::Steps { times_s, values, units } => {
                Reference::Steps { times: times_s.clone(), values: values.iter().map(|v| v * units.scale()).collect() }
            }
            ReferenceConfig::Sine { offset, amplitude, freq_hz, phase_deg, units } => Reference::Sine {
                offset: offset * units.scale(),
                amplitude: amplitude * units.scale(),
                freq_hz: *freq_hz,
                phase_rad: phase_deg.to_radians(),
            },
            ReferenceConfig::Eq27 { freq_hz } => Reference::Eq27 { freq_hz: *freq_hz },
            ReferenceConfig::Chirp { offset, amplitude, f0_hz, f1_hz, duration_s, units } => Reference::Chirp {
                offset: offset * units.scale(),
                amplitude: amplitude * units.scale(),
                f0_hz: *f0_hz,
                f1_hz: *f1_hz,
                duration_s: *duration_s,
            },
            ReferenceConfig::Csv { path, units } => {
                let full = self.base_dir.join(path);
                let text =
                    std::fs::read_to_string(&full).map_err(|e| err(f, "reference.path", format!("cannot read {}: {e}", full.display())))?;
                match Reference::table_from_csv(&text) {
                    Ok(Reference::Table { t, r }) => Reference::Table { t, r: r.iter().map(|v| v * units.scale()).collect() },
                    Ok(_) => unreachable!("table_from_csv returns a table"),
                    Err(e) => return Err(err(f, "reference.path", format!("{}: {e}", full.display()))),
                }
            }
            ReferenceConfig::Wave { offset, amplitude, freq_hz, phase_step_deg, units } => Reference::Wave {
                offset: offset * units.scale(),
                amplitude: amplitude * units.scale(),
                freq_hz: *freq_hz,
                phase_step_rad: phase_step_deg.to_radians(),
            },
        };
        r.validate().map_err(|m| err(f, "reference", m.to_string()))?;
        Ok(r)
    }

    /// Serialise back to TOML (for `calibrate --write` and recordings).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises")
    }
}

/// A saved KP model that could not be used, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ModelLoadError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a model file.
    #[error("{path}: not a KP model file: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// The file holds a model the law cannot build.
    #[error("{path}: {why}")]
    Model {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
}

/// Read a saved KP model (MODEL.json); the error names the file.
pub fn load_model(path: &Path) -> Result<sma_law::KpModel, ModelLoadError> {
    let p = || path.to_path_buf();
    let text = std::fs::read_to_string(path).map_err(|source| ModelLoadError::Read { path: p(), source })?;
    let mf: sma_law::model_file::ModelFile = serde_json::from_str(&text).map_err(|source| ModelLoadError::Parse { path: p(), source })?;
    mf.to_model().map_err(|e| ModelLoadError::Model { path: p(), why: e.to_string() })
}

fn override_sets(o: &ChannelOverride, name: &str) -> bool {
    match name {
        "alpha" => o.alpha.is_some(),
        "beta" => o.beta.is_some(),
        "alpha_m" => o.alpha_m.is_some(),
        "gamma" => o.gamma.is_some(),
        "i_max" => o.i_max.is_some(),
        n => o.comp.as_ref().is_some_and(|c| c.sets(n)),
    }
}

/// Turn a TOML/serde error into one that names the key and line.
fn toml_error(file: &str, text: &str, e: &toml::de::Error) -> ConfigError {
    let msg = e.message().to_string();
    let (line, key) = match e.span() {
        Some(sp) => {
            let line = text[..sp.start.min(text.len())].matches('\n').count() + 1;
            (Some(line), key_at(text, sp.start, &msg))
        }
        None => (None, String::from("(document)")),
    };
    let problem = match line {
        Some(l) => format!("{msg} (line {l})"),
        None => msg,
    };
    err(file, key, problem)
}

/// A table header's dotted path and whether it is an array of tables (`[[x]]`).
fn header(line: &str) -> Option<(&str, bool)> {
    let t = line.split('#').next().unwrap_or("").trim();
    if let Some(inner) = t.strip_prefix("[[").and_then(|r| r.strip_suffix("]]")) {
        return Some((inner.trim(), true));
    }
    t.strip_prefix('[').and_then(|r| r.strip_suffix(']')).map(|inner| (inner.trim(), false))
}

/// The dotted key of the item at byte offset `at`, as a user finds it in the file: the
/// enclosing table with the index of an array-of-tables entry (`channel[2]`), then the key
/// on that line, or the field serde names when the error points at a table header.
fn key_at(text: &str, at: usize, msg: &str) -> String {
    let at = at.min(text.len());
    let line_start = text[..at].rfind('\n').map(|i| i + 1).unwrap_or(0);
    let line = text[line_start..].lines().next().unwrap_or("");
    // the table the line is in, counting the entries of arrays of tables
    let mut table = String::new();
    let mut entries: std::collections::BTreeMap<String, usize> = std::collections::BTreeMap::new();
    let mut path_of = |h: &str, array: bool| -> String {
        if array {
            let n = entries.entry(h.to_string()).and_modify(|n| *n += 1).or_insert(0);
            format!("{h}[{n}]")
        } else {
            h.to_string()
        }
    };
    for l in text[..line_start].lines() {
        if let Some((h, array)) = header(l) {
            table = path_of(h, array);
        }
    }
    let field = ["unknown field `", "missing field `", "unknown variant `"]
        .iter()
        .find_map(|p| msg.split_once(p).and_then(|(_, r)| r.split_once('`')).map(|(f, _)| f.to_string()));
    let join = |t: &str, k: &str| if t.is_empty() { k.to_string() } else { format!("{t}.{k}") };
    if let Some((h, array)) = header(line) {
        // an error at a header: a field of the parent table that does not exist
        // (`[[rig.event]]` with no such field: `rig.event`), or one missing in this table
        return match (&field, msg.starts_with("unknown field")) {
            (Some(f), true) if h == f || h.ends_with(&format!(".{f}")) => h.to_string(),
            (Some(f), false) if msg.starts_with("missing field") => join(&path_of(h, array), f),
            _ => path_of(h, array),
        };
    }
    let key = line.split('=').next().unwrap_or("").trim().trim_matches('"');
    match (&field, key.is_empty()) {
        (Some(f), _) if msg.starts_with("missing field") => join(&table, f),
        (_, false) => join(&table, key),
        (Some(f), true) => join(&table, f),
        (None, true) => {
            if table.is_empty() {
                "(document)".into()
            } else {
                table
            }
        }
    }
}
