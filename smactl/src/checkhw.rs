//! `smactl check-hw`: a dry run of the configured hardware. Opens every device the config
//! names, prints what it found (board, driver, subdevices with their channels, ranges and
//! maxdata), resolves every configured signal (range selection, calibration) and reads each
//! input once. It never writes an output.

use sma_hw::{Board, Device, SubdeviceKind};
use sma_settings::Config;

fn describe(d: &dyn Device) -> String {
    let mut out = format!("{}: board {}, driver {}, {} subdevices\n", d.path(), d.board_name(), d.driver_name(), d.n_subdevices());
    for s in 0..d.n_subdevices() {
        let kind = d.kind(s);
        let nch = d.n_channels(s).unwrap_or(0);
        out += &format!("  subdevice {s}: {kind:?}, {nch} channels");
        if matches!(kind, SubdeviceKind::AnalogIn | SubdeviceKind::AnalogOut) && nch > 0 {
            let md = d.maxdata(s, 0).unwrap_or(0);
            out += &format!(", maxdata {md}");
            let nr = d.n_ranges(s, 0).unwrap_or(0);
            let rs: Vec<String> = (0..nr)
                .filter_map(|r| {
                    d.range(s, 0, r).ok().map(|x| format!("{r}: [{}, {}]{}", x.min, x.max, if x.unit == 0 { " V" } else { "" }))
                })
                .collect();
            out += &format!(", ranges {}", rs.join(", "));
        }
        out += "\n";
    }
    out
}

/// Run the dry run; returns the report (printed by the caller).
pub fn check(cfg: &Config) -> anyhow::Result<String> {
    if cfg.hw.backend == sma_hw::Backend::Sim {
        anyhow::bail!(
            "{}: hw.backend is \"sim\" (the simulated rig): set hw.backend = \"comedi\" (or \"fake\") and the [[hw.channel]] signals to check hardware",
            cfg.source
        );
    }
    let mut board = Board::open(&cfg.hw, sma_hw::opener(&cfg.hw)).map_err(|e| anyhow::anyhow!("{}: {e}", cfg.source))?;
    let mut out = String::new();
    for d in board.devices() {
        out += &describe(d.as_ref());
    }
    let n = board.position.len();
    let (mut y, mut i, mut yc, mut ic) = (vec![0.0; n], vec![0.0; n], vec![0u32; n], vec![0u32; n]);
    board.read_all(&mut y, &mut i, &mut yc, &mut ic).map_err(|e| anyhow::anyhow!("reading the inputs once: {e}"))?;
    out += "channel  position (code, V, mm)              current (code, V, A)            output (range, 0 A code)\n";
    for ch in 0..n {
        let p = board.position[ch];
        let cur = match board.current[ch] {
            Some(q) => format!("{:>6} {:>9.4} V {:>8.3} A", ic[ch], q.volts(ic[ch]), i[ch]),
            None => "(not wired)".into(),
        };
        let o = board.output[ch];
        out += &format!(
            "{ch:>7}  {:>6} {:>9.4} V {:>9.3} mm   {cur:<30}  [{}, {}] V, {}\n",
            yc[ch],
            p.volts(yc[ch]),
            y[ch] * 1e3,
            o.phys.min,
            o.phys.max,
            o.code(0.0)
        );
    }
    out += "no output was written.\n";
    Ok(out)
}
