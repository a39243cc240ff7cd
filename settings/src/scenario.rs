//! Built-in scenarios: the paper's experiments (docs/design.md section 5) and a 64-channel
//! fish body wave. Each is an ordinary [`Config`]; `smactl scenarios --show NAME` prints it
//! as TOML, a starting point for a user's own file.

use crate::config::{ClockMode, Config, ControllerConfig, ControllerMode, ReferenceConfig, RunConfig, Units};
use sma_plant::{Medium, RigParams, Spread, Variant};

/// A built-in scenario.
pub struct Scenario {
    /// Name.
    pub name: &'static str,
    /// One line on what it is.
    pub about: &'static str,
    build: fn() -> Config,
}

impl Scenario {
    /// The scenario's configuration.
    pub fn config(&self) -> Config {
        let mut c = (self.build)();
        c.name = self.name.to_string();
        c.source = format!("<built-in scenario {}>", self.name);
        c
    }
}

fn rig(medium: Medium) -> RigParams {
    RigParams { medium, variant: Variant::Paper, ..RigParams::default() }
}

fn paper_controller(alpha: f64, beta: f64, alpha_m: f64) -> ControllerConfig {
    ControllerConfig { alpha, beta, alpha_m, gamma: 20.0, mode: ControllerMode::Paper, ..ControllerConfig::default() }
}

fn fig8() -> Config {
    Config {
        run: RunConfig { channels: 1, rate_hz: 100.0, duration_s: 120.0, score_from_s: 0.0, clock: ClockMode::Lockstep },
        controller: paper_controller(0.60, 3.00, 20.0),
        reference: ReferenceConfig::Steps {
            times_s: vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0],
            values: vec![0.15, 0.30, 0.20, 0.35, 0.25, 0.15],
            units: Units::In,
        },
        rig: rig(Medium::VortexAir),
        ..Config::default()
    }
}

fn fig9() -> Config {
    Config {
        // 200 s: six periods of Eq. 27's slow component (31.6 s); the error still falls from
        // 5.1 % (20-100 s) to 4.2 % (after 100 s) as the weights adapt from a clean start
        run: RunConfig { channels: 1, rate_hz: 100.0, duration_s: 200.0, score_from_s: 20.0, clock: ClockMode::Lockstep },
        controller: paper_controller(2.0, 2.0, 20.0),
        reference: ReferenceConfig::Eq27 { freq_hz: 0.1 },
        rig: rig(Medium::VortexAir),
        ..Config::default()
    }
}

fn fig10() -> Config {
    Config {
        // 10 s holds: from a clean start on the paper-matched rig the first steps limit-cycle
        // by about +-3 mm for some 15 s while the weights adapt; with 10 s holds every step
        // settles (the first in about 7 s, the later ones in 1-2 s)
        run: RunConfig { channels: 1, rate_hz: 100.0, duration_s: 60.0, score_from_s: 0.0, clock: ClockMode::Lockstep },
        controller: paper_controller(30.76, 3.46, 40.0),
        reference: ReferenceConfig::Steps {
            times_s: vec![0.0, 10.0, 20.0, 30.0, 40.0, 50.0],
            values: vec![0.15, 0.30, 0.20, 0.35, 0.25, 0.15],
            units: Units::In,
        },
        rig: rig(Medium::Water0347),
        ..Config::default()
    }
}

fn fig11() -> Config {
    Config {
        run: RunConfig { channels: 1, rate_hz: 100.0, duration_s: 35.0, score_from_s: 25.0, clock: ClockMode::Lockstep },
        controller: paper_controller(30.76, 3.46, 80.0),
        reference: ReferenceConfig::Eq27 { freq_hz: 2.0 },
        rig: rig(Medium::Water0415),
        ..Config::default()
    }
}

fn fish_wave() -> Config {
    Config {
        run: RunConfig { channels: 64, rate_hz: 1000.0, duration_s: 20.0, score_from_s: 10.0, clock: ClockMode::Lockstep },
        // the product's default controller (the paper's law plus compensation)
        controller: ControllerConfig { mode: ControllerMode::Default, ..paper_controller(30.76, 3.46, 40.0) },
        reference: ReferenceConfig::Wave { offset: 0.25, amplitude: 0.1, freq_hz: 1.0, phase_step_deg: 360.0 / 32.0, units: Units::In },
        rig: RigParams {
            medium: Medium::Water0347,
            variant: Variant::Physics,
            spread: Spread { enabled: true, ..Spread::default() },
            ..RigParams::default()
        },
        ..Config::default()
    }
}

/// Every built-in scenario.
pub const SCENARIOS: &[Scenario] = &[
    Scenario { name: "fig8", about: "paper Fig. 8: steps in vortex-cooled air, alpha 0.60 beta 3.00, alpha_m 20", build: fig8 },
    Scenario { name: "fig9", about: "paper Fig. 9: Eq. 27 at 0.1 Hz, vortex air, wrong alpha = beta = 2, 200 s", build: fig9 },
    Scenario { name: "fig10", about: "paper Fig. 10: steps in water 0.347 m/s, alpha 30.76 beta 3.46, alpha_m 40", build: fig10 },
    Scenario {
        name: "fig11",
        about: "paper Figs. 11-13: Eq. 27 at 2 Hz in water 0.415 m/s, 0.347 m/s calibration, alpha_m 80, 100 Hz, 35 s",
        build: fig11,
    },
    Scenario {
        name: "fish-wave",
        about: "64 wires, 1 kHz, travelling body wave at 1 Hz, water 0.347 m/s physics preset with per-wire spread, default controller",
        build: fish_wave,
    },
];

/// Look a scenario up by name.
pub fn find(name: &str) -> Option<&'static Scenario> {
    SCENARIOS.iter().find(|s| s.name == name)
}
