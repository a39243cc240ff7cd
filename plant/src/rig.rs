//! The simulated rig: many channels of supply + wire + lever + sensor, sub-stepped at a fixed
//! internal step under the control period with zero-order hold on the command
//! (docs/plant.md section 8). True temperature, phase fraction and current are available
//! through [`Rig::truth`] for scoring, never through [`Rig::sample`].

use crate::convection::{Convection, Fluid, HTable};
use crate::sensor::{Sensor, SensorParams};
use crate::supply::{Supply, SupplyModel, SupplyParams};
use crate::wire::{Wire, WireParams};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

/// Cooling media of the paper (and one beyond it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Medium {
    /// Still air.
    #[serde(rename = "still-air")]
    StillAir,
    /// Vortex-tube cooled air (about 8 m/s).
    #[serde(rename = "vortex-air")]
    VortexAir,
    /// Water at 0.167 m/s.
    #[serde(rename = "water-0.167")]
    Water0167,
    /// Water at 0.347 m/s.
    #[serde(rename = "water-0.347")]
    Water0347,
    /// Water at 0.415 m/s (the paper's Figs. 11-13).
    #[serde(rename = "water-0.415")]
    Water0415,
}

impl Medium {
    /// All media.
    pub const ALL: [Medium; 5] = [Medium::StillAir, Medium::VortexAir, Medium::Water0167, Medium::Water0347, Medium::Water0415];

    /// Config name.
    pub fn name(self) -> &'static str {
        match self {
            Medium::StillAir => "still-air",
            Medium::VortexAir => "vortex-air",
            Medium::Water0167 => "water-0.167",
            Medium::Water0347 => "water-0.347",
            Medium::Water0415 => "water-0.415",
        }
    }

    /// Parse a config name.
    pub fn from_name(s: &str) -> Option<Medium> {
        Medium::ALL.into_iter().find(|m| m.name() == s)
    }

    /// Fluid and flow speed (m/s).
    pub fn flow(self) -> (Fluid, f64) {
        match self {
            Medium::StillAir => (Fluid::Air, 0.0),
            Medium::VortexAir => (Fluid::Air, 8.0),
            Medium::Water0167 => (Fluid::Water, 0.167),
            Medium::Water0347 => (Fluid::Water, 0.347),
            Medium::Water0415 => (Fluid::Water, 0.415),
        }
    }

    /// The paper's Table 1 (alpha 1/s, beta) where it has a row.
    pub fn table1(self) -> Option<(f64, f64)> {
        match self {
            Medium::StillAir => Some((0.06, 1.99)),
            Medium::VortexAir => Some((0.60, 3.00)),
            Medium::Water0167 => Some((12.12, 2.69)),
            Medium::Water0347 => Some((30.76, 3.46)),
            Medium::Water0415 => None,
        }
    }

    /// The paper-matched multiplier on the convection correlation: the factor for which the
    /// paper's calibration procedure, run on this rig (`smactl calibrate`), returns Table 1's
    /// alpha (docs/plant.md's definition of the paper-matched presets). Derived by the
    /// ignored test `derive_paper_factors` in smactl's calibrate module (secant search,
    /// 1 kHz); at 0.415 m/s the 0.347 m/s factor is held, as the note prescribes outside the
    /// paper's two speeds.
    ///
    /// These are lower than the note's first-principles values (h = alpha * rho c d / 4,
    /// e.g. 1.06 x Churchill-Bernstein at 0.347 m/s) because the procedure's fall time also
    /// contains the latent heat released on A -> M and, in water, the supply's 25 ms decay:
    /// on the correlation's h it reads alpha 1.25x (water 0.347 m/s) to 2.1x (still air) too high.
    /// The measured rig's factors come from the same search with `SMA_RIG_MODEL=measured`.
    pub fn paper_factor(self, model: RigModel) -> f64 {
        match (model, self) {
            (RigModel::WideBand, Medium::StillAir) => 0.4444,
            (RigModel::WideBand, Medium::VortexAir) => 0.5145,
            (RigModel::WideBand, Medium::Water0167) => 0.3301,
            (RigModel::WideBand, Medium::Water0347 | Medium::Water0415) => 0.695,
            (RigModel::Measured, Medium::StillAir) => 0.5081,
            (RigModel::Measured, Medium::VortexAir) => 0.5855,
            (RigModel::Measured, Medium::Water0167) => 0.3853,
            (RigModel::Measured, Medium::Water0347 | Medium::Water0415) => 0.7921,
        }
    }
}

/// Preset variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// h scaled so the paper's calibration reproduces Table 1's alpha.
    #[default]
    Paper,
    /// h from the correlations.
    Physics,
}

impl Variant {
    /// Both variants.
    pub const ALL: [Variant; 2] = [Variant::Paper, Variant::Physics];

    /// Config name (the serde name).
    pub fn name(self) -> &'static str {
        match self {
            Variant::Paper => "paper",
            Variant::Physics => "physics",
        }
    }

    /// Parse a config name.
    pub fn from_name(s: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.name() == s)
    }
}

/// Which rig (docs/plant.md section 0): the one fitted to measured wires, or the one before
/// that work, kept so a controller is tested on both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RigModel {
    /// Overlapping transformation bands fitted to a measured Flexinol LT wire, with
    /// return-point memory, and the HP supply's output-capacitor structure (the default).
    #[default]
    Measured,
    /// Narrow, separated bands from the datasheet's table (a dead band of the whole gap after
    /// every reversal), no memory, and a load-independent first-order supply: the rig before
    /// the fidelity work, kept so a controller is tested on both.
    WideBand,
}

impl RigModel {
    /// Both rig models.
    pub const ALL: [RigModel; 2] = [RigModel::Measured, RigModel::WideBand];

    /// Config name (the serde name).
    pub fn name(self) -> &'static str {
        match self {
            RigModel::Measured => "measured",
            RigModel::WideBand => "wide-band",
        }
    }

    /// Parse a config name.
    pub fn from_name(s: &str) -> Option<RigModel> {
        RigModel::ALL.into_iter().find(|m| m.name() == s)
    }
}

/// The measured rig's local hysteresis (docs/plant.md section 2): the measured Flexinol
/// loops' width at their tails, where only the last grains to transform are left.
pub const LOCAL_HYSTERESIS_K: f64 = 6.0;

/// Which transformation temperatures (docs/plant.md section 4.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Temperatures {
    /// `[rig.wire]`'s own m_f, m_s, a_s, a_f and c_stress (by default the measured LT fit).
    Wire,
    /// Flexinol LT table values taken as zero-stress values, C = 10.3 MPa/K.
    LtA,
    /// Flexinol LT table values minus 17 K (the table read as 172 MPa values).
    LtB,
    /// Flexinol HT.
    Ht,
}

/// Per-channel parameter spread, so 64 channels are not 64 copies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Spread {
    /// Whether channels differ at all.
    pub enabled: bool,
    /// Uniform shift of all four transformation temperatures, +- K.
    pub temps_k: f64,
    /// Film coefficient factor, +- fraction.
    pub h_frac: f64,
    /// Stress coefficient C, +- fraction.
    pub c_frac: f64,
    /// Recoverable strain, +- fraction.
    pub eps_l_frac: f64,
}

impl Default for Spread {
    fn default() -> Self {
        Spread { enabled: false, temps_k: 5.0, h_frac: 0.2, c_frac: 0.1, eps_l_frac: 0.1 }
    }
}

/// A disturbance the rig applies at a simulated time (`[[rig.event]]`): what changes while a
/// lab's rig runs, and what a controller must ride out. Every field but `at_s` is optional;
/// an event changes what it names and leaves the rest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RigEvent {
    /// Simulated time it happens (s); events come in time order.
    pub at_s: f64,
    /// A new cooling medium (a water-tunnel speed change, the pump stopping: still air).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub medium: Option<Medium>,
    /// A new ambient or water temperature (deg C).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_inf: Option<f64>,
    /// The bias spring's preload, as a multiple of `rig.wire.sigma0` (a load change).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preload_scale: Option<f64>,
    /// All four transformation temperatures shift by this much (K): ageing, or a wire of
    /// another batch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temps_shift_k: Option<f64>,
    /// The displacement sensor reads this much more than the wire moves (m): a pot that
    /// slipped on its mount.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y_offset_m: Option<f64>,
}

impl RigEvent {
    fn validate(&self, n: usize, prev_at: f64) -> Result<(), RigError> {
        let key = |k: &str| format!("event[{n}].{k}");
        if !(self.at_s.is_finite() && self.at_s >= 0.0) {
            return Err(rig_err(key("at_s"), "must be a time >= 0 (s)"));
        }
        if self.at_s < prev_at {
            return Err(rig_err(key("at_s"), "is before the event above it: give the events in time order"));
        }
        // (key, value, whether it is in range, what the range is)
        type Check = (&'static str, Option<f64>, fn(f64) -> bool, &'static str);
        let checks: [Check; 4] = [
            ("t_inf", self.t_inf, |v| (-5.0..=60.0).contains(&v), "must be a temperature between -5 and 60 deg C"),
            ("preload_scale", self.preload_scale, |v| (0.1..=5.0).contains(&v), "must be a factor between 0.1 and 5"),
            ("temps_shift_k", self.temps_shift_k, |v| v.abs() <= 50.0, "must be a shift within +-50 K"),
            ("y_offset_m", self.y_offset_m, |v| v.abs() <= 0.05, "must be an offset within +-0.05 m"),
        ];
        for (k, v, ok, problem) in checks {
            if let Some(v) = v {
                if !(v.is_finite() && ok(v)) {
                    return Err(rig_err(key(k), problem));
                }
            }
        }
        let changes = [self.t_inf, self.preload_scale, self.temps_shift_k, self.y_offset_m].iter().any(Option::is_some);
        if !changes && self.medium.is_none() {
            return Err(rig_err(format!("event[{n}]"), "changes nothing: give medium, t_inf, preload_scale, temps_shift_k or y_offset_m"));
        }
        Ok(())
    }
}

/// Everything that defines the simulated rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigParams {
    /// Which rig: `measured` (default) or `wide-band`.
    pub model: RigModel,
    /// Cooling medium.
    pub medium: Medium,
    /// Paper-matched or physics film coefficient.
    pub variant: Variant,
    /// Ambient (water or air) temperature (deg C).
    pub t_inf: f64,
    /// Internal integration step (s).
    pub dt: f64,
    /// Transformation temperature option; unset, the model decides (`wire` for `measured`,
    /// `lt-a` for `wide-band`).
    pub temperatures: Option<Temperatures>,
    /// Per-channel spread.
    pub spread: Spread,
    /// Seed of noise, line phase and spread.
    pub seed: u64,
    /// Explicit multiplier on the convection correlation (overrides the variant's).
    pub convection_factor: Option<f64>,
    /// Wire and load.
    pub wire: WireParams,
    /// Supply.
    pub supply: SupplyParams,
    /// Sensor chain.
    pub sensor: SensorParams,
    /// Disturbances applied while the rig runs (`[[rig.event]]`), in time order.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub event: Vec<RigEvent>,
}

impl Default for RigParams {
    fn default() -> Self {
        RigParams {
            model: RigModel::Measured,
            medium: Medium::Water0415,
            variant: Variant::Paper,
            t_inf: 20.0,
            dt: 2e-4,
            temperatures: None,
            spread: Spread::default(),
            seed: 1,
            convection_factor: None,
            wire: WireParams::default(),
            supply: SupplyParams::default(),
            sensor: SensorParams::default(),
            event: Vec::new(),
        }
    }
}

/// A rig parameter that is not valid: its key under `rig.` and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RigError {
    /// Dotted key under `rig.`, e.g. `wire.d` or `spread.h_frac`.
    pub key: String,
    /// What is wrong with it.
    pub problem: &'static str,
}

impl std::fmt::Display for RigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "rig.{}: {}", self.key, self.problem)
    }
}

impl std::error::Error for RigError {}

fn rig_err(key: impl Into<String>, problem: &'static str) -> RigError {
    RigError { key: key.into(), problem }
}

impl RigParams {
    /// Check every value; the error names the first bad key.
    pub fn validate(&self) -> Result<(), RigError> {
        if !(self.t_inf.is_finite() && (-5.0..=60.0).contains(&self.t_inf)) {
            return Err(rig_err("t_inf", "must be a temperature between -5 and 60 deg C"));
        }
        if let Some(f) = self.convection_factor {
            if !(f.is_finite() && f > 0.0) {
                return Err(rig_err("convection_factor", "must be a positive number"));
            }
        }
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= 1e-3) {
            return Err(rig_err("dt", "internal step must be in (0, 1 ms]"));
        }
        self.wire.validate().map_err(|f| rig_err(format!("wire.{f}"), "not a valid value"))?;
        self.supply.validate().map_err(|f| rig_err(format!("supply.{f}"), "not a valid value"))?;
        self.sensor.validate().map_err(|f| rig_err(format!("sensor.{f}"), "not a valid value"))?;
        for (n, v) in [
            ("temps_k", self.spread.temps_k),
            ("h_frac", self.spread.h_frac),
            ("c_frac", self.spread.c_frac),
            ("eps_l_frac", self.spread.eps_l_frac),
        ] {
            if !(v.is_finite() && v >= 0.0 && (n == "temps_k" || v < 0.9)) {
                return Err(rig_err(format!("spread.{n}"), "not a valid value"));
            }
        }
        let mut prev = 0.0;
        for (n, e) in self.event.iter().enumerate() {
            e.validate(n, prev)?;
            prev = e.at_s;
        }
        Ok(())
    }

    /// The temperature option in force.
    pub fn temperatures(&self) -> Temperatures {
        self.temperatures.unwrap_or(match self.model {
            RigModel::Measured => Temperatures::Wire,
            RigModel::WideBand => Temperatures::LtA,
        })
    }

    /// The supply parameters in force (the model's supply unless `supply.model` is set).
    pub fn supply(&self) -> SupplyParams {
        let model = self.supply.model.unwrap_or(match self.model {
            RigModel::Measured => SupplyModel::Hp6268b,
            RigModel::WideBand => SupplyModel::FirstOrder,
        });
        SupplyParams { model: Some(model), ..self.supply }
    }

    /// The cooling model of this preset.
    pub fn convection(&self) -> Convection {
        let (fluid, speed) = self.medium.flow();
        let emissivity = if fluid == Fluid::Air { 0.5 } else { 0.0 };
        let physics = Convection { fluid, speed, factor: 1.0, emissivity };
        if let Some(f) = self.convection_factor {
            return Convection { factor: f, ..physics };
        }
        match self.variant {
            Variant::Physics => physics,
            Variant::Paper => Convection { factor: self.medium.paper_factor(self.model), ..physics },
        }
    }

    /// Wire parameters of `channel` (temperature option and spread applied).
    pub fn wire_for(&self, channel: usize) -> (WireParams, f64) {
        let mut w = self.wire;
        let table = match self.temperatures() {
            Temperatures::Wire => None,
            Temperatures::LtA => Some(0.0),
            Temperatures::LtB => Some(-17.0),
            Temperatures::Ht => Some(20.0),
        };
        if let Some(shift) = table {
            w = w.with_lt_table(shift);
        }
        if self.model == RigModel::Measured && w.local_hysteresis_k.is_none() {
            w.local_hysteresis_k = Some(LOCAL_HYSTERESIS_K);
        }
        let mut h_factor = 1.0;
        let mut dt = 0.0;
        if self.spread.enabled {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(self.seed ^ 0x5eed_0000 ^ (channel as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let mut u = || 2.0 * rng.random::<f64>() - 1.0;
            dt += self.spread.temps_k * u();
            h_factor *= 1.0 + self.spread.h_frac * u();
            w.c_stress *= 1.0 + self.spread.c_frac * u();
            w.eps_l *= 1.0 + self.spread.eps_l_frac * u();
        }
        w.m_f += dt;
        w.m_s += dt;
        w.a_s += dt;
        w.a_f += dt;
        (w, h_factor)
    }
}

/// What the DAQ sees of one channel at a sample instant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Sample {
    /// Pot ADC code.
    pub y_code: u16,
    /// Current-shunt ADC code.
    pub i_code: u16,
    /// Displacement from the code through the DAQ calibration (m).
    pub y: f64,
    /// Measured current (A).
    pub i: f64,
}

/// The hidden truth of one channel (for scoring and logging only).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Truth {
    /// True temperature (deg C).
    pub t: f64,
    /// Martensite fraction.
    pub xi: f64,
    /// Supply output current (A).
    pub i: f64,
    /// Wire stress (Pa).
    pub sigma: f64,
    /// True displacement at the pot (m), before the sensor chain.
    pub y: f64,
}

/// One channel of the rig.
#[derive(Debug, Clone)]
pub struct RigChannel {
    /// Supply.
    pub supply: Supply,
    /// Wire.
    pub wire: Wire,
    /// Sensor.
    pub sensor: Sensor,
    rng: Xoshiro256PlusPlus,
    /// Sub-steps spent above 100 deg C in water (boiling onset).
    pub boiling_steps: u64,
    /// Sub-steps spent above 150 deg C (wire training at risk).
    pub overheat_steps: u64,
    /// Highest true temperature seen (deg C).
    pub t_peak: f64,
    /// This channel's film-coefficient factor (the spread), kept for a change of medium.
    h_factor: f64,
    /// What the sensor reads beyond the wire's displacement (an event's `y_offset_m`).
    y_offset_m: f64,
}

/// One [`Rig::advance`] of every wire, planned by [`Rig::begin_advance`]: the sub-steps and
/// what they need, so any part of the channels can be stepped on its own.
#[derive(Debug, Clone, Copy)]
pub struct AdvancePlan {
    t0: f64,
    dt: f64,
    n: usize,
    h: f64,
    water: bool,
}

impl AdvancePlan {
    /// Step `channels` through the planned sub-steps, commands held, and draw their sensor
    /// noise for the end of the step.
    pub fn run(&self, channels: &mut [RigChannel]) {
        let t_end = self.t0 + self.dt;
        for c in channels {
            for k in 0..self.n {
                let t = self.t0 + k as f64 * self.h;
                let r = c.wire.resistance() + c.wire.p.r_lead;
                let i0 = c.supply.i_out;
                let i = c.supply.step(t, self.h, r);
                c.wire.step_ramp(i0, i, self.h);
                let tw = c.wire.s.t;
                if tw > c.t_peak {
                    c.t_peak = tw;
                }
                if self.water && tw > 100.0 {
                    c.boiling_steps += 1;
                }
                if tw > 150.0 {
                    c.overheat_steps += 1;
                }
            }
            c.sensor.prepare(&mut c.rng, t_end, self.dt);
        }
    }
}

/// The simulated rig.
#[derive(Debug, Clone)]
pub struct Rig {
    params: RigParams,
    channels: Vec<RigChannel>,
    t: f64,
    water: bool,
    /// The next `params.event` to apply.
    next_event: usize,
    /// Per event, the film tables of every channel in the surroundings it brings (empty for
    /// an event that keeps them), built with the rig so that applying it costs nothing.
    event_tables: Vec<Vec<HTable>>,
}

impl Rig {
    /// A rig of `n` channels, every wire in full martensite at ambient, every supply at 0 A.
    pub fn new(params: &RigParams, n: usize) -> Result<Rig, RigError> {
        params.validate()?;
        let base = params.convection();
        let mut master = Xoshiro256PlusPlus::seed_from_u64(params.seed);
        let line_phase = master.random::<f64>() * std::f64::consts::TAU;
        let channels = (0..n)
            .map(|ch| {
                let (wp, hf) = params.wire_for(ch);
                let cooling = Convection { factor: base.factor * hf, ..base };
                let ripple_phase = master.random::<f64>() * std::f64::consts::TAU;
                RigChannel {
                    supply: Supply::new(params.supply(), line_phase, ripple_phase),
                    wire: Wire::new(wp, cooling, params.t_inf),
                    sensor: Sensor::new(params.sensor, line_phase),
                    rng: Xoshiro256PlusPlus::seed_from_u64(params.seed.wrapping_add(1 + ch as u64).wrapping_mul(0xA24B_AED4_963E_E407)),
                    boiling_steps: 0,
                    overheat_steps: 0,
                    t_peak: params.t_inf,
                    h_factor: hf,
                    y_offset_m: 0.0,
                }
            })
            .collect::<Vec<RigChannel>>();
        let mut channels = channels;
        for c in &mut channels {
            c.sensor.prepare(&mut c.rng, 0.0, 0.0);
        }
        // the surroundings after each event, in order, and their tables per channel
        let mut env = params.clone();
        let event_tables = params
            .event
            .iter()
            .map(|e| {
                if e.medium.is_none() && e.t_inf.is_none() {
                    return Vec::new();
                }
                env.medium = e.medium.unwrap_or(env.medium);
                env.t_inf = e.t_inf.unwrap_or(env.t_inf);
                let b = env.convection();
                channels.iter().map(|c| HTable::new(Convection { factor: b.factor * c.h_factor, ..b }, c.wire.p.d, env.t_inf)).collect()
            })
            .collect();
        let mut rig = Rig { params: params.clone(), channels, t: 0.0, water: base.fluid == Fluid::Water, next_event: 0, event_tables };
        rig.apply_due_events();
        Ok(rig)
    }

    /// Apply every event due by now (each once, in order). Events land on the control
    /// period's grid: the first step that starts at or after `at_s` runs with the change,
    /// in `smactl sim` and in daq-proc alike.
    fn apply_due_events(&mut self) {
        while let Some(e) = self.params.event.get(self.next_event).copied() {
            // a time that is a whole number of periods must not miss its step by rounding
            if e.at_s > self.t + 1e-9 {
                break;
            }
            self.apply(self.next_event, &e);
            self.next_event += 1;
        }
    }

    fn apply(&mut self, k: usize, e: &RigEvent) {
        if let Some(m) = e.medium {
            self.params.medium = m;
        }
        if let Some(t) = e.t_inf {
            self.params.t_inf = t;
        }
        self.water = self.params.medium.flow().0 == Fluid::Water;
        for (ch, c) in self.channels.iter_mut().enumerate() {
            if let Some(table) = self.event_tables[k].get_mut(ch) {
                c.wire.swap_surroundings(table);
            }
            if let Some(scale) = e.preload_scale {
                c.wire.set_preload(self.params.wire.sigma0 * scale);
            }
            if let Some(dk) = e.temps_shift_k {
                c.wire.shift_temperatures(dk);
            }
            if let Some(y) = e.y_offset_m {
                c.y_offset_m = y;
            }
        }
    }

    /// Parameters.
    pub fn params(&self) -> &RigParams {
        &self.params
    }
    /// Number of channels.
    pub fn n_channels(&self) -> usize {
        self.channels.len()
    }
    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.t
    }
    /// Channel access (tests, calibration).
    pub fn channel(&self, ch: usize) -> &RigChannel {
        &self.channels[ch]
    }

    /// Hold programming voltage `v` (V) on channel `ch`'s supply input (the DAC output).
    pub fn set_program_volts(&mut self, ch: usize, v: f64) {
        self.channels[ch].supply.v_prog = if v.is_finite() { v } else { 0.0 };
    }

    /// Hold a current command (A) on channel `ch`, converted at the supply's programming scale.
    pub fn set_current(&mut self, ch: usize, amps: f64) {
        let v = amps * self.params.supply.volts_per_amp;
        self.set_program_volts(ch, v);
    }

    /// Advance by `dt` (s), sub-stepped at the internal step with the commands held (one
    /// step of `dt` when the control period is shorter than the internal step).
    pub fn advance(&mut self, dt: f64) {
        let plan = self.begin_advance(dt);
        plan.run(&mut self.channels);
        self.finish_advance(&plan);
    }

    /// The first part of [`Rig::advance`]: the events due now are applied and the step is
    /// planned. The wires are independent over a step, so the plan may then
    /// [run](AdvancePlan::run) on the channels in parts, on several threads
    /// ([`Rig::channels_mut`]), before [`Rig::finish_advance`]; every wire computes the same
    /// bits as in one [`Rig::advance`].
    pub fn begin_advance(&mut self, dt: f64) -> AdvancePlan {
        self.apply_due_events();
        let n = (dt / self.params.dt).ceil().max(1.0) as usize;
        AdvancePlan { t0: self.t, dt, n, h: dt / n as f64, water: self.water }
    }

    /// Every channel, for an [`AdvancePlan`] to run on in parts.
    pub fn channels_mut(&mut self) -> &mut [RigChannel] {
        &mut self.channels
    }

    /// The last part of [`Rig::advance`], once the plan has run on every channel.
    pub fn finish_advance(&mut self, plan: &AdvancePlan) {
        self.t = plan.t0 + plan.dt;
    }

    /// Sample every channel now into `out` (length >= channels): quantisation and conversion
    /// only (the sensor noise of this instant was drawn by [`Rig::advance`]).
    pub fn sample(&mut self, out: &mut [Sample]) {
        for (c, o) in self.channels.iter().zip(out.iter_mut()) {
            let y = c.wire.displacement() + c.y_offset_m;
            let (yc, ic) = c.sensor.read(y, c.supply.i_out);
            *o = Sample { y_code: yc, i_code: ic, y: c.sensor.p.displacement(yc), i: c.sensor.p.current(ic) };
        }
    }

    /// Hidden truth of channel `ch`.
    pub fn truth(&self, ch: usize) -> Truth {
        let c = &self.channels[ch];
        Truth { t: c.wire.s.t, xi: c.wire.s.xi, i: c.supply.i_out, sigma: c.wire.s.sigma, y: c.wire.displacement() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig(medium: Medium, variant: Variant) -> Rig {
        Rig::new(&RigParams { medium, variant, ..RigParams::default() }, 1).unwrap()
    }

    #[test]
    fn the_command_line_names_are_the_config_names() {
        // `--variant physics` and `variant = "physics"` must mean the same rig
        fn serde_name<T: serde::de::DeserializeOwned>(name: &str) -> Option<T> {
            T::deserialize(serde::de::value::StrDeserializer::<serde::de::value::Error>::new(name)).ok()
        }
        for v in Variant::ALL {
            assert_eq!(Variant::from_name(v.name()), Some(v));
            assert_eq!(serde_name::<Variant>(v.name()), Some(v));
        }
        for m in RigModel::ALL {
            assert_eq!(RigModel::from_name(m.name()), Some(m));
            assert_eq!(serde_name::<RigModel>(m.name()), Some(m));
        }
        for m in Medium::ALL {
            assert_eq!(serde_name::<Medium>(m.name()), Some(m));
        }
        assert_eq!(Variant::from_name("Physics"), None);
        assert_eq!(RigModel::from_name("wideband"), None);
    }

    #[test]
    fn a_rig_advanced_in_parts_is_the_rig_advanced_whole_bit_for_bit() {
        // what daq-proc does with a helper thread: the plan run on two halves of the wires
        let p = RigParams {
            medium: Medium::Water0347,
            variant: Variant::Physics,
            spread: Spread { enabled: true, ..Spread::default() },
            ..RigParams::default()
        };
        let (mut whole, mut parts) = (Rig::new(&p, 8).unwrap(), Rig::new(&p, 8).unwrap());
        let (mut a, mut b) = (vec![Sample::default(); 8], vec![Sample::default(); 8]);
        for k in 0..3000 {
            for ch in 0..8 {
                let i = 20.0 + 8.0 * (k as f64 * 6e-3 + ch as f64).sin();
                whole.set_current(ch, i);
                parts.set_current(ch, i);
            }
            whole.advance(1e-3);
            let plan = parts.begin_advance(1e-3);
            let (lo, hi) = parts.channels_mut().split_at_mut(3);
            plan.run(hi);
            plan.run(lo);
            parts.finish_advance(&plan);
            whole.sample(&mut a);
            parts.sample(&mut b);
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "tick {k}");
        }
        assert_eq!(whole.time(), parts.time());
        assert!(whole.truth(0).xi < 0.9, "the wires transformed");
    }

    #[test]
    fn paper_matched_cooling_is_slower_than_table1_alpha_suggests() {
        // the lumped alpha = 4h/(rho c d) of a paper-matched preset is below Table 1's,
        // because the calibration procedure that produced Table 1 over-reads alpha
        for m in [Medium::StillAir, Medium::VortexAir, Medium::Water0167, Medium::Water0347] {
            let p = RigParams { medium: m, ..RigParams::default() };
            let c = p.convection();
            let w = WireParams::default();
            let alpha = 4.0 * c.h(w.d, 55.0, 20.0) / (w.rho * w.c * w.d);
            let (a1, _) = m.table1().unwrap();
            assert!(alpha < a1 && alpha > 0.3 * a1, "{}: alpha {alpha} vs {a1}", m.name());
        }
    }

    #[test]
    fn water_0347_30a_pulse_strokes_in_about_a_tenth_of_a_second() {
        // docs/plant.md section 8: 90 % stroke in 0.09 s, relaxation to 10 % in 0.11 s
        let mut r = rig(Medium::Water0347, Variant::Paper);
        let y0 = r.truth(0).y;
        r.set_current(0, 30.0);
        let mut t90 = None;
        let stroke = 0.0327;
        for k in 0..500 {
            r.advance(1e-3);
            if t90.is_none() && r.truth(0).y - y0 > 0.9 * stroke {
                t90 = Some(k as f64 * 1e-3);
            }
        }
        let t90 = t90.expect("reached 90 % stroke");
        assert!((0.06..=0.2).contains(&t90), "t90 {t90}");
        let y_top = r.truth(0).y;
        r.set_current(0, 0.0);
        let mut t10 = None;
        for k in 0..1000 {
            r.advance(1e-3);
            if t10.is_none() && r.truth(0).y - y0 < 0.1 * (y_top - y0) {
                t10 = Some(k as f64 * 1e-3);
            }
        }
        let t10 = t10.expect("relaxed");
        assert!((0.05..=0.25).contains(&t10), "t10 {t10}");
    }

    #[test]
    fn still_air_4a_pulse_contracts_in_about_a_second_and_cools_in_tens() {
        let mut r = rig(Medium::StillAir, Variant::Physics);
        let y0 = r.truth(0).y;
        r.set_current(0, 4.0);
        for _ in 0..1500 {
            r.advance(1e-3);
        }
        let reached = r.truth(0).y - y0;
        assert!(reached > 0.5 * 0.0327, "reached {reached}");
        r.set_current(0, 0.0);
        let mut t10 = None;
        for k in 0..60_000 {
            r.advance(1e-3);
            if t10.is_none() && r.truth(0).y - y0 < 0.1 * reached {
                t10 = Some(k as f64 * 1e-3);
                break;
            }
        }
        let t10 = t10.expect("cooled");
        assert!((10.0..=40.0).contains(&t10), "t10 {t10}");
    }

    #[test]
    fn halving_the_step_changes_the_stroke_by_under_a_tenth_of_a_percent() {
        let run = |dt: f64| {
            let mut r = Rig::new(&RigParams { dt, medium: Medium::Water0347, ..RigParams::default() }, 1).unwrap();
            let mut ys = Vec::new();
            for k in 0..600 {
                let i = 19.0 + 11.0 * (2.0 * std::f64::consts::PI * 3.0 * k as f64 * 1e-3).sin();
                r.set_current(0, i);
                r.advance(1e-3);
                ys.push(r.truth(0).y);
            }
            ys
        };
        let a = run(2e-4);
        let b = run(1e-4);
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(worst < 0.001 * 0.0327, "worst difference {worst} m");
    }

    #[test]
    fn spread_makes_channels_differ_and_is_reproducible() {
        let p = RigParams { spread: Spread { enabled: true, ..Spread::default() }, ..RigParams::default() };
        let (a, _) = p.wire_for(0);
        let (b, _) = p.wire_for(1);
        assert_ne!(a.a_s, b.a_s);
        // reproducible: a second rig from the same params (a fresh parameter set, as another
        // process would build it) gives channel 5 the same wire; another seed does not
        let again = RigParams { spread: Spread { enabled: true, ..Spread::default() }, ..RigParams::default() };
        assert_eq!(p.wire_for(5), again.wire_for(5));
        let other = RigParams { seed: p.seed + 1, ..again.clone() };
        assert_ne!(p.wire_for(5).0.a_s, other.wire_for(5).0.a_s);
        let spread_k = p.spread.temps_k;
        assert!((p.wire_for(5).0.a_s - 53.0).abs() <= spread_k + 1e-9, "within the configured spread");
        // without spread: the measured rig's fit, the wide-band rig's datasheet value
        let (c, hc) = RigParams::default().wire_for(3);
        assert_eq!(c.a_s, 53.0);
        assert_eq!(RigParams { model: RigModel::WideBand, ..RigParams::default() }.wire_for(3).0.a_s, 68.0);
        assert_eq!(hc, 1.0);
    }

    #[test]
    fn sampling_never_exposes_the_truth_directly() {
        let mut r = rig(Medium::Water0415, Variant::Paper);
        r.set_current(0, 20.0);
        r.advance(0.2);
        let mut s = [Sample::default()];
        r.sample(&mut s);
        let t = r.truth(0);
        // the measurement is close to, but not equal to, the truth (quantised, noisy)
        assert!((s[0].y - t.y).abs() < 50e-6);
        assert_ne!(s[0].y, t.y);
    }

    /// A rig in `medium` with `events`, `ch` channels, held at `amps` for `secs` at 1 kHz;
    /// the true temperature and displacement at the end.
    fn hold(medium: Medium, events: Vec<RigEvent>, amps: f64, secs: f64) -> (f64, f64, Rig) {
        let mut r = Rig::new(&RigParams { medium, event: events, ..RigParams::default() }, 1).unwrap();
        r.set_current(0, amps);
        for _ in 0..(secs * 1000.0).round() as usize {
            r.advance(1e-3);
        }
        (r.truth(0).t, r.truth(0).y, r)
    }

    fn at(at_s: f64) -> RigEvent {
        RigEvent { at_s, ..RigEvent::default() }
    }

    #[test]
    fn the_water_stopping_lets_a_held_wire_run_hotter_from_that_moment() {
        // 6 A in water 0.415 m/s: the wire settles; the flow stops at 3 s (still air)
        let (t_water, _, _) = hold(Medium::Water0415, vec![], 6.0, 3.0);
        let ev = RigEvent { medium: Some(Medium::StillAir), ..at(3.0) };
        let (t_before, _, _) = hold(Medium::Water0415, vec![ev], 6.0, 3.0);
        assert_eq!(t_before, t_water, "nothing changes before the event's time");
        let (t_air, _, r) = hold(Medium::Water0415, vec![ev], 6.0, 4.0);
        let (t_still_water, _, _) = hold(Medium::Water0415, vec![], 6.0, 4.0);
        assert!(t_air > t_still_water + 20.0, "still air {t_air:.1} C against water {t_still_water:.1} C");
        assert_eq!(r.params().medium, Medium::StillAir);
    }

    #[test]
    fn warmer_water_warms_a_cold_wire_and_a_slipped_pot_reads_an_offset_the_wire_does_not_move() {
        let ev = RigEvent { t_inf: Some(35.0), y_offset_m: Some(0.5e-3), ..at(0.5) };
        let (t, y, mut r) = hold(Medium::Water0415, vec![ev], 0.0, 3.0);
        let (t0, y0, mut r0) = hold(Medium::Water0415, vec![], 0.0, 3.0);
        assert!((t - 35.0).abs() < 0.5 && (t0 - 20.0).abs() < 0.5, "{t} {t0}");
        assert!((y - y0).abs() < 1e-6, "the true displacement is the same cold wire's: {y} {y0}");
        let (mut s, mut s0) = ([Sample::default()], [Sample::default()]);
        r.sample(&mut s);
        r0.sample(&mut s0);
        assert!((s[0].y - s0[0].y - 0.5e-3).abs() < 60e-6, "measured {} against {}", s[0].y, s0[0].y);
    }

    #[test]
    fn a_heavier_preload_and_a_warmer_alloy_each_change_the_stroke_at_the_same_current() {
        // 20 A in water 0.415 m/s holds the wire mid-transformation (83 C, half the stroke)
        let (_, y_base, _) = hold(Medium::Water0415, vec![], 20.0, 4.0);
        let heavier = RigEvent { preload_scale: Some(1.5), ..at(1.0) };
        let (_, y_heavy, _) = hold(Medium::Water0415, vec![heavier], 20.0, 4.0);
        assert!(y_heavy > y_base + 0.2e-3, "preload x1.5: {y_heavy} against {y_base}");
        // the alloy 8 K warmer while the wire is cold, then 20 A: less austenite at the same
        // temperature, less stroke. (Shifted mid-heating, the fraction already transformed
        // stays: heating never makes martensite, and the wire keeps its place on the loop.)
        let heat_after_cold_second = |events: Vec<RigEvent>| {
            let mut r = Rig::new(&RigParams { medium: Medium::Water0415, event: events, ..RigParams::default() }, 1).unwrap();
            for k in 0..4000 {
                r.set_current(0, if k < 1000 { 0.0 } else { 20.0 });
                r.advance(1e-3);
            }
            r.truth(0).y
        };
        let y_cold_base = heat_after_cold_second(vec![]);
        let y_warm = heat_after_cold_second(vec![RigEvent { temps_shift_k: Some(8.0), ..at(0.5) }]);
        assert!(y_warm < y_cold_base - 2e-3, "+8 K: {y_warm} against {y_cold_base}");
    }

    #[test]
    fn a_bad_event_is_named_by_its_index_and_key() {
        let check = |events: Vec<RigEvent>| RigParams { event: events, ..RigParams::default() }.validate().unwrap_err().to_string();
        assert!(check(vec![RigEvent { t_inf: Some(f64::NAN), ..at(1.0) }]).starts_with("rig.event[0].t_inf: "));
        let e = check(vec![RigEvent { t_inf: Some(30.0), ..at(2.0) }, RigEvent { t_inf: Some(25.0), ..at(1.0) }]);
        assert!(e.starts_with("rig.event[1].at_s: ") && e.contains("time order"), "{e}");
        assert!(check(vec![at(1.0)]).starts_with("rig.event[0]: changes nothing"));
        assert!(check(vec![RigEvent { preload_scale: Some(0.0), ..at(1.0) }]).starts_with("rig.event[0].preload_scale"));
        assert!(check(vec![RigEvent { y_offset_m: Some(f64::INFINITY), ..at(f64::NAN) }]).starts_with("rig.event[0].at_s"));
    }
}
