//! The configuration's parsing and validation as a user meets them: every error names its
//! file and key, every shipped config and built-in scenario loads and round-trips.

use sma_settings::config::*;
use sma_settings::scenario::SCENARIOS;
use std::path::Path;

#[test]
fn errors_name_the_key_as_it_stands_in_the_file() {
    let key = |text: &str| parse(text).unwrap_err().key;
    assert_eq!(key("[run]\nchannels = 2\n\n[[channel]]\nindex = 0\n\n[[channel]]\nindex = 1\nbogus = 2\n"), "channel[1].bogus");
    assert_eq!(key("[run]\nchannels = \"one\"\n"), "run.channels");
    // a missing field is named inside its table
    assert_eq!(key("[run]\nchannels = 2\n\n[[channel]]\ni_max = 5.0\n"), "channel[0].index");
    assert_eq!(key("[[rig.event]]\nt_inf = 30.0\n"), "rig.event[0].at_s");
}

#[test]
fn an_unknown_array_of_tables_names_its_path_not_a_doubled_dot() {
    let mut text = Config::default().to_toml();
    text.push_str("\n[[rig.events]]\nat_s = 1.0\n");
    let e = Config::parse(&text, "ev.toml", Path::new(".")).unwrap_err();
    assert_eq!(e.key, "rig.events", "{e}");
    assert!(!e.to_string().contains(".."), "{e}");
}

#[test]
fn rig_events_parse_round_trip_and_a_bad_one_is_named_by_index_and_key() {
    let mut text = Config::default().to_toml();
    text.push_str("\n[[rig.event]]\nat_s = 5.0\nmedium = \"still-air\"\n\n[[rig.event]]\nat_s = 8.0\nt_inf = 30.0\ny_offset_m = 0.001\n");
    let c = Config::parse(&text, "ev.toml", Path::new(".")).unwrap();
    assert_eq!(c.rig.event.len(), 2);
    assert_eq!(c.rig.event[0].medium, Some(sma_plant::Medium::StillAir));
    assert_eq!(c.rig.event[1].t_inf, Some(30.0));
    // what a run writes into its recording reads back the same
    assert_eq!(Config::parse(&c.to_toml(), "again.toml", Path::new(".")).unwrap().rig.event, c.rig.event);
    let bad = |extra: &str| {
        let mut t = Config::default().to_toml();
        t.push_str(extra);
        Config::parse(&t, "ev.toml", Path::new(".")).unwrap_err()
    };
    let e = bad("\n[[rig.event]]\nat_s = 1.0\nt_inf = 25.0\n\n[[rig.event]]\nat_s = 2.0\nbogus = 1\n");
    assert_eq!(e.key, "rig.event[1].bogus", "{e}");
    let e = bad("\n[[rig.event]]\nat_s = 3.0\nt_inf = 25.0\n\n[[rig.event]]\nat_s = 2.0\nt_inf = 30.0\n");
    assert_eq!(e.key, "rig.event[1].at_s", "{e}");
    assert!(e.to_string().contains("time order"), "{e}");
    let e = bad("\n[[rig.event]]\nat_s = 3.0\nt_inf = nan\n");
    assert_eq!(e.key, "rig.event[0].t_inf", "{e}");
    assert!(e.to_string().starts_with("ev.toml: rig.event[0].t_inf"), "{e}");
}

fn parse(s: &str) -> Result<Config, ConfigError> {
    Config::parse(s, "rig.toml", Path::new("."))
}

#[test]
fn empty_config_is_the_default_and_valid() {
    let c = parse("").unwrap();
    assert_eq!(c.run.channels, 1);
    assert_eq!(c.controller.kp.k, 13);
}

#[test]
fn unknown_key_is_named() {
    let e = parse("[controller]\nalpah = 3.0\n").unwrap_err();
    assert_eq!(e.file, "rig.toml");
    assert!(e.key.contains("controller"), "{e}");
    assert!(e.problem.contains("alpah"), "{e}");
    let e = parse("[rig.supply]\ntau = 1.0\n").unwrap_err();
    assert!(e.problem.contains("tau") && e.key.contains("rig.supply"), "{e}");
    let e = parse("[reference]\nkind = \"sine\"\noffset = 0.2\namplitude = 0.1\nfreq_hz = 1\nfreq = 2\n").unwrap_err();
    assert!(e.problem.contains("freq"), "{e}");
}

#[test]
fn negative_rate_is_named() {
    let e = parse("[run]\nrate_hz = -100.0\n").unwrap_err();
    assert_eq!(e.key, "run.rate_hz");
    assert!(e.to_string().starts_with("rig.toml: run.rate_hz: must be positive"), "{e}");
}

#[test]
fn i_max_above_the_supply_is_named() {
    let e = parse("[controller]\ni_max = 35.0\n").unwrap_err();
    assert_eq!(e.key, "controller.i_max");
    assert!(e.problem.contains("30"), "{e}");
    let e = parse("[run]\nchannels = 4\n[[channel]]\nindex = 2\ni_max = 31.0\n").unwrap_err();
    assert_eq!(e.key, "channel[0].i_max");
}

#[test]
fn a_compensation_written_as_config_keys_applies_back_to_itself_over_either_mode() {
    let tuned = sma_law::Compensation {
        preview_s: 0.025,
        ff_horizon_s: 0.0125,
        y_kp: 0.7,
        harmonic_lead_s: Some(0.02),
        adapt_gamma: Some(200.0),
        harmonic_gamma: Some(160.0),
        supply: Some(sma_law::SupplyModel { tau_s: 0.0276, slew_a_per_s: 485.0, tau_c_s: 0.009, use_measured_current: true }),
        ..sma_law::Compensation::product()
    };
    for c in [tuned, sma_law::Compensation { supply: None, ..tuned }] {
        let cc = sma_settings::controller::CompConfig::all_of(&c);
        for mut base in [sma_law::Compensation::off(), sma_law::Compensation::product()] {
            cc.apply(&mut base);
            assert_eq!(base, c);
        }
    }
}

#[test]
fn controller_modes_and_compensation_keys() {
    // a config file's default is the compensated controller; paper mode turns it all off
    let c = parse("").unwrap();
    assert_eq!(c.law_params(0).comp, sma_law::Compensation::product());
    let c = parse("[controller]\nmode = \"paper\"\n").unwrap();
    assert!(c.law_params(0).comp.is_off());
    // a tuned [controller.comp] switched to the paper's mode is the paper's law exactly
    let c = parse("[run]\nchannels = 2\n[controller]\nmode = \"paper\"\n[controller.comp]\npreview_s = 0.03\ny_kp = 0.7\n[[channel]]\nindex = 1\ncomp = { y_ki = 2.0 }\n").unwrap();
    assert!(c.law_params(0).comp.is_off() && c.law_params(1).comp.is_off());
    // keys over the mode, and per channel over those
    let c = parse("[run]\nchannels = 2\n[controller.comp]\npreview_s = 0.03\nsupply_inversion = false\n[[channel]]\nindex = 1\ncomp = { preview_s = 0.01, supply_inversion = true, supply_tau_s = 0.05 }\n").unwrap();
    let (p0, p1) = (c.law_params(0).comp, c.law_params(1).comp);
    assert_eq!((p0.preview_s, p0.supply), (0.03, None));
    assert_eq!(p1.preview_s, 0.01);
    assert_eq!(p1.supply.unwrap().tau_s, 0.05);
    // bad values name their key
    let e = parse("[controller.comp]\npreview_s = -1.0\n").unwrap_err();
    assert_eq!(e.key, "controller.comp.preview_s");
    let e = parse("[controller.comp]\nharmonic_lead_s = 2.0\n").unwrap_err();
    assert_eq!(e.key, "controller.comp.harmonic_lead_s");
    let e = parse("[controller.comp]\nadapt_gamma = 0.0\n").unwrap_err();
    assert_eq!(e.key, "controller.comp.adapt_gamma");
    let e = parse("[controller.comp]\nharmonic_gamma = -5.0\n").unwrap_err();
    assert_eq!(e.key, "controller.comp.harmonic_gamma");
    let e = parse("[controller.comp]\nsupply_tau_s = 0.0\n").unwrap_err();
    assert_eq!(e.key, "controller.comp.supply_tau_s");
    let e = parse("[run]\nchannels = 2\n[[channel]]\nindex = 1\ncomp = { y_kp = -2.0 }\n").unwrap_err();
    assert_eq!(e.key, "channel[0].comp.y_kp");
    let e = parse("[controller.comp]\npreveiw_s = 0.1\n").unwrap_err();
    assert!(e.problem.contains("preveiw_s"), "{e}");
}

#[test]
fn every_shipped_config_loads() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap().flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "toml") {
            Config::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 4, "{n} configs in {}", dir.display());
}

#[test]
fn logger_buffer_and_zstd_level_outside_their_ranges_are_named() {
    let e = parse("[logger]\nbuffer_mb = 2\n").unwrap_err();
    assert_eq!(e.key, "logger.buffer_mb");
    let e = parse("[ipc]\nqueue_s = 0.0\n").unwrap_err();
    assert_eq!(e.key, "ipc.queue_s");
    assert_eq!(parse("[logger]\nzstd_level = -7\n").unwrap().logger.zstd_level, -7);
    for bad in ["-51", "20"] {
        let e = parse(&format!("[logger]\nzstd_level = {bad}\n")).unwrap_err();
        assert_eq!(e.key, "logger.zstd_level");
        assert!(e.problem.contains(bad), "{e}");
    }
}

#[test]
fn kp_headroom_is_the_modes_unless_set_and_a_negative_one_is_named() {
    let grid_top = |toml: &str| parse(toml).unwrap().law_params(0).kp.s_max;
    assert_eq!(grid_top(""), 60.0 + DEFAULT_KP_HEADROOM);
    assert_eq!(grid_top("[controller]\nmode = \"paper\"\n"), 60.0);
    assert_eq!(grid_top("[controller]\nmode = \"paper\"\n[controller.kp]\nheadroom = 10.0\n"), 70.0);
    assert_eq!(grid_top("[controller.kp]\ns_max = 50.0\nheadroom = 0.0\n"), 50.0);
    let e = parse("[controller.kp]\nheadroom = -5.0\n").unwrap_err();
    assert_eq!(e.key, "controller.kp.headroom");
    assert!(e.problem.contains("-5"), "{e}");
}

#[test]
fn small_k_is_named() {
    let e = parse("[controller.kp]\nk = 1\n").unwrap_err();
    assert_eq!(e.key, "controller.kp.k");
}

#[test]
fn nan_anywhere_is_named() {
    let e = parse("[controller]\nalpha = nan\n").unwrap_err();
    assert_eq!(e.key, "controller.alpha");
    let e = parse("[rig.wire]\nd = inf\n").unwrap_err();
    assert_eq!(e.key, "rig.wire.d");
    let e = parse("[reference]\nkind = \"steps\"\ntimes_s = [0.0, nan]\nvalues = [0.1, 0.2]\n").unwrap_err();
    assert_eq!(e.key, "reference.times_s[1]");
}

#[test]
fn override_of_a_missing_channel_is_named() {
    let e = parse("[run]\nchannels = 2\n[[channel]]\nindex = 5\nalpha = 1.0\n").unwrap_err();
    assert_eq!(e.key, "channel[0].index");
}

#[test]
fn bad_channel_override_names_the_override() {
    let e = parse("[run]\nchannels = 2\n[[channel]]\nindex = 1\nbeta = -1.0\n").unwrap_err();
    assert_eq!(e.key, "channel[0].beta", "{e}");
}

#[test]
fn wrong_type_names_the_line() {
    let e = parse("[run]\nchannels = \"four\"\n").unwrap_err();
    assert!(e.problem.contains("line 2"), "{e}");
}

#[test]
fn missing_csv_names_the_path() {
    let e = parse("[reference]\nkind = \"csv\"\npath = \"nope.csv\"\n").unwrap_err();
    assert_eq!(e.key, "reference.path");
    assert!(e.problem.contains("nope.csv"));
}

#[test]
fn two_controllers_claiming_one_channel_are_named() {
    let e = parse("[run]\nchannels = 8\n[pipeline]\nctrl_instances = [[0, 5], [4, 8]]\n").unwrap_err();
    assert_eq!(e.key, "pipeline.ctrl_instances[1]");
    assert!(e.problem.contains("channel 4") && e.problem.contains("instances 0 and 1"), "{e}");
    let e = parse("[run]\nchannels = 8\n[pipeline]\nctrl_instances = [[0, 4]]\n").unwrap_err();
    assert!(e.problem.contains("channel 4 has no controller"), "{e}");
}

#[test]
fn ctrl_instance_cpus_pin_each_instance_and_bad_lists_are_named() {
    let two = "[run]\nchannels = 8\n[pipeline]\nctrl_instances = [[0, 4], [4, 8]]\n";
    let c = parse(&format!("{two}[rt]\nctrl_instance_cpus = [[0], [0]]\n")).unwrap();
    assert_eq!((c.rt.ctrl_of(0).cpus, c.rt.ctrl_of(1).cpus), (vec![0], vec![0]));
    // without the key every instance keeps rt.ctrl's CPUs
    let c = parse(two).unwrap();
    assert_eq!(c.rt.ctrl_of(1), c.rt.ctrl);
    let e = parse(&format!("{two}[rt]\nctrl_instance_cpus = [[0]]\n")).unwrap_err();
    assert_eq!(e.key, "rt.ctrl_instance_cpus");
    assert!(e.problem.contains("1 CPU lists for 2"), "{e}");
    let e = parse(&format!("{two}[rt]\nctrl_instance_cpus = [[0], [4096]]\n")).unwrap_err();
    assert_eq!(e.key, "rt.ctrl_instance_cpus[1]");
    assert!(e.problem.contains("CPU 4096 does not exist"), "{e}");
}

#[test]
fn a_rig_helper_on_a_missing_cpu_or_for_hardware_is_refused_naming_the_key() {
    let c = parse("[rt]\ndaq_rig_helper_cpus = [0]\n").unwrap();
    assert_eq!(c.rt.daq_rig_helper_cpus, vec![0]);
    assert!(parse("").unwrap().rt.daq_rig_helper_cpus.is_empty(), "off unless configured");
    let e = parse("[rt]\ndaq_rig_helper_cpus = [4096]\n").unwrap_err();
    assert_eq!(e.key, "rt.daq_rig_helper_cpus");
    assert!(e.problem.contains("CPU 4096 does not exist"), "{e}");
    let e = parse("[rt]\ndaq_rig_helper_cpus = [0]\n[hw]\nbackend = \"comedi\"\n").unwrap_err();
    assert_eq!(e.key, "rt.daq_rig_helper_cpus");
    assert!(e.problem.contains("comedi"), "{e}");
}

#[test]
fn round_trips_through_toml() {
    let c =
        parse("[run]\nchannels = 3\n[reference]\nkind = \"wave\"\noffset = 0.2\namplitude = 0.05\nfreq_hz = 1.0\nphase_step_deg = 22.5\n")
            .unwrap();
    let again = parse(&c.to_toml()).unwrap();
    assert_eq!(again.run, c.run);
    assert_eq!(again.reference, c.reference);
    assert_eq!(again.rig, c.rig);
}

#[test]
fn every_scenario_is_a_valid_config_and_round_trips() {
    for s in SCENARIOS {
        let c = s.config();
        c.validate().unwrap_or_else(|e| panic!("{}: {e}", s.name));
        let again = Config::parse(&c.to_toml(), s.name, std::path::Path::new(".")).unwrap();
        assert_eq!(again.run, c.run, "{}", s.name);
        assert_eq!(again.rig, c.rig, "{}", s.name);
    }
}
