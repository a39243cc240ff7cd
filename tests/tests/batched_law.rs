//! The batched law (`sma_law::ControllerBank`, what `smactl sim`, ctrl-proc and replay run)
//! commands what each channel's own controller (`sma_law::ChannelController`, the scalar
//! reference) commands, bit for bit, tick after tick, closed on the simulated rig: on the
//! paper's four cases with both laws, and on the 64-wire fish wave.

use sma_law::ChannelController;
use sma_plant::{Rig, Sample};
use sma_settings::controller::ControllerMode;
use sma_settings::{scenario, Config};
use smactl::sim::{Loop, TraceRow};

/// Run `cfg` for `ticks` through `smactl sim`'s loop and, beside it, through one scalar
/// controller per channel on a rig of its own; returns the number of channels that ran in
/// blocks and the ticks compared.
fn compare(cfg: &Config, ticks: u64) -> (usize, u64) {
    let n = cfg.run.channels;
    let mut lp = Loop::new(cfg).unwrap();
    let mut ctrls: Vec<ChannelController> = cfg.controllers(0..n).unwrap();
    let mut rig = Rig::new(&cfg.rig, n).unwrap();
    let reference = cfg.reference().unwrap();
    let mut samples = vec![Sample::default(); n];
    let dt = 1.0 / cfg.run.rate_hz;
    let mut batched = vec![0u64; n];
    for k in 0..ticks {
        lp.tick(&mut |row: &TraceRow| batched[row.ch] = row.out.i_cmd.to_bits());
        let t = k as f64 * dt;
        rig.sample(&mut samples);
        for (ch, c) in ctrls.iter_mut().enumerate() {
            let o = c.tick(samples[ch].y, samples[ch].i, &reference, t, ch);
            assert_eq!(
                batched[ch],
                o.i_cmd.to_bits(),
                "{}: tick {k} channel {ch}: batched {} A, alone {} A",
                cfg.name,
                f64::from_bits(batched[ch]),
                o.i_cmd
            );
            rig.set_current(ch, o.i_cmd);
        }
        rig.advance(dt);
    }
    (lp.bank.batched(), ticks)
}

#[test]
fn the_paper_cases_on_sixteen_wires_command_what_each_wire_alone_commands() {
    for name in ["fig8", "fig9", "fig10", "fig11"] {
        for mode in [ControllerMode::Paper, ControllerMode::Default] {
            let mut cfg = scenario::find(name).unwrap().config();
            cfg.run.channels = 16;
            cfg.controller.mode = mode;
            cfg.validate().unwrap();
            // 30 s of simulated time at the case's rate: steps, reversals, saturation
            let ticks = (30.0 * cfg.run.rate_hz) as u64;
            let (batched, compared) = compare(&cfg, ticks);
            assert_eq!(batched, 16, "{name}: all sixteen wires in one block");
            println!("{name} {mode:?}: {compared} ticks x 16 wires equal");
        }
    }
}

#[test]
fn the_fish_wave_commands_what_each_wire_alone_commands() {
    let cfg = scenario::find("fish-wave").unwrap().config();
    assert_eq!(cfg.run.channels, 64);
    // 3 s at 1 kHz: three periods of the body wave, 64 wires with their own spread
    let (batched, compared) = compare(&cfg, 3000);
    assert_eq!(batched, 64);
    println!("fish-wave: {compared} ticks x 64 wires equal");
}
