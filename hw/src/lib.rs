//! Hardware backends for the SMA pipeline: analog inputs (string potentiometer, current
//! shunt) for daq-proc and analog outputs (the supply's programming input) for supply-proc.
//!
//! Everything but the C binding is pure Rust and always built: the configuration, the
//! [`Device`] trait that both the comedi binding and the [`fake::FakeDevice`] implement, the
//! conversion between ADC/DAC codes and volts (the board's calibration polynomials, or the
//! range's linear map), range selection, and [`Outputs`], which writes 0 A to every output
//! before anything else, on drop, and on every fault path.
//!
//! The comedi binding (`comedi` module) is behind the `comedi` cargo feature, so the default
//! build needs no C library; without it, opening a comedi device is a clear error.
#![warn(missing_docs)]

#[cfg(feature = "comedi")]
pub mod comedi;
pub mod fake;

use serde::{Deserialize, Serialize};

/// Which backend drives the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The simulated rig (default).
    #[default]
    Sim,
    /// A comedi analog-I/O board.
    Comedi,
    /// A fake AT-MIO-16XE-50 in shared memory with the simulated rig wired behind it
    /// ([`fake::SharedFakeDevice`]): the hardware path (board codes, 0 A first, every guard)
    /// without a board. `hw.device` (and any pin's `device`) names its file.
    Fake,
}

impl Backend {
    /// Whether samples come from a board's analog inputs (a real one or the shared fake).
    pub fn has_board(self) -> bool {
        self != Backend::Sim
    }
}

/// The device opener of `cfg`'s backend, for [`Board::open`]: the comedi binding, or the
/// shared fake board. The simulated rig has no board: opening one is an error.
pub fn opener(cfg: &HwConfig) -> impl FnMut(&str) -> Result<Box<dyn Device>, HwError> + '_ {
    move |path: &str| -> Result<Box<dyn Device>, HwError> {
        match cfg.backend {
            Backend::Comedi => open_comedi(path, cfg.calibration_file.as_deref()),
            Backend::Fake => Ok(Box::new(fake::SharedFakeDevice::open(path)?)),
            Backend::Sim => Err(HwError::Open { device: path.to_string(), why: "hw.backend = \"sim\" has no board".into() }),
        }
    }
}

/// Analog reference of a channel (comedi's AREF_*).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Aref {
    /// Referenced to ground (AREF_GROUND).
    #[default]
    Ground,
    /// Referenced to a common reference (AREF_COMMON).
    Common,
    /// Differential (AREF_DIFF): the paper's string-pot and shunt inputs.
    Diff,
    /// Other (AREF_OTHER).
    Other,
}

impl Aref {
    /// comedi's numeric code.
    pub fn code(self) -> u32 {
        match self {
            Aref::Ground => 0,
            Aref::Common => 1,
            Aref::Diff => 2,
            Aref::Other => 3,
        }
    }
}

/// One analog signal on the board.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pin {
    /// Device file (default: `hw.device`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    /// Subdevice index (`smactl check-hw` lists them).
    pub subdevice: u32,
    /// Channel on the subdevice.
    pub channel: u32,
    /// Range index; or leave it out and give `span_v`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<u32>,
    /// The voltage span the signal needs [lo, hi] (V): the narrowest range of the board that
    /// holds it is chosen (best resolution).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub span_v: Option<[f64; 2]>,
    /// Analog reference.
    #[serde(default)]
    pub aref: Aref,
}

/// The signals of one wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HwChannel {
    /// String potentiometer input.
    pub position: Pin,
    /// Voltage across the current shunt (optional: without it, the measured current is NaN).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current: Option<Pin>,
    /// Analog output to the supply's programming input.
    pub output: Pin,
}

/// `[hw]`: the hardware backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HwConfig {
    /// `sim` (default), `comedi`, or `fake` (the shared fake board with the simulated rig
    /// behind it).
    pub backend: Backend,
    /// Default device file.
    pub device: String,
    /// Potentiometer gain (V per m of displacement), as wired.
    pub pot_v_per_m: f64,
    /// Potentiometer output at zero displacement (V).
    pub pot_offset_v: f64,
    /// Current shunt (ohm): the paper's 0.02.
    pub shunt_ohm: f64,
    /// Supply programming scale (V per A): 0.0167 for the HP 6268B (40 V / 30 A, 0-0.5 V).
    pub volts_per_amp: f64,
    /// A comedi_calibrate / comedi_soft_calibrate file for software-calibrated boards
    /// (otherwise the board's hardware calibration or its ranges' linear map is used).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration_file: Option<String>,
    /// One entry per wire, in channel order.
    pub channel: Vec<HwChannel>,
}

impl Default for HwConfig {
    fn default() -> Self {
        HwConfig {
            backend: Backend::Sim,
            device: "/dev/comedi0".into(),
            pot_v_per_m: 250.0,
            pot_offset_v: 0.5,
            shunt_ohm: 0.02,
            volts_per_amp: 0.0167,
            calibration_file: None,
            channel: Vec::new(),
        }
    }
}

impl HwConfig {
    /// Check the section for `channels` wires and `i_max` (A); errors name the key.
    pub fn validate(&self, channels: usize, i_max: f64) -> Result<(), (String, String)> {
        if self.backend == Backend::Sim {
            return Ok(());
        }
        let e = |k: String, m: &str| Err((k, m.to_string()));
        for (k, v) in [("pot_v_per_m", self.pot_v_per_m), ("shunt_ohm", self.shunt_ohm), ("volts_per_amp", self.volts_per_amp)] {
            if !(v.is_finite() && v > 0.0) {
                return e(format!("hw.{k}"), "must be a positive number");
            }
        }
        if !self.pot_offset_v.is_finite() {
            return e("hw.pot_offset_v".into(), "must be a number");
        }
        if self.channel.len() != channels {
            return e(
                "hw.channel".into(),
                &format!("{} [[hw.channel]] entries for {channels} channels (run.channels): give one per wire", self.channel.len()),
            );
        }
        let mut outs: Vec<(String, u32, u32)> = Vec::new();
        for (i, c) in self.channel.iter().enumerate() {
            for (name, p) in [("position", Some(&c.position)), ("current", c.current.as_ref()), ("output", Some(&c.output))] {
                let Some(p) = p else { continue };
                match (p.range, p.span_v) {
                    (Some(_), Some(_)) => return e(format!("hw.channel[{i}].{name}"), "give range or span_v, not both"),
                    (None, None) => return e(format!("hw.channel[{i}].{name}"), "give range (an index) or span_v = [lo, hi]"),
                    (None, Some([lo, hi])) if !(lo.is_finite() && hi.is_finite() && lo < hi) => {
                        return e(format!("hw.channel[{i}].{name}.span_v"), "must be [lo, hi] with lo < hi")
                    }
                    _ => {}
                }
            }
            let o = &c.output;
            let dev = o.device.clone().unwrap_or_else(|| self.device.clone());
            if outs.iter().any(|x| x.0 == dev && x.1 == o.subdevice && x.2 == o.channel) {
                return e(format!("hw.channel[{i}].output"), "this output is already driven by another channel");
            }
            outs.push((dev, o.subdevice, o.channel));
            if let Some([lo, hi]) = o.span_v {
                if lo > 0.0 || hi < i_max * self.volts_per_amp {
                    return e(
                        format!("hw.channel[{i}].output.span_v"),
                        &format!("must hold 0 V (0 A) and {:.4} V (i_max {i_max} A x volts_per_amp)", i_max * self.volts_per_amp),
                    );
                }
            }
        }
        Ok(())
    }
}

/// What went wrong talking to a device.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HwError {
    /// The device could not be opened.
    #[error("cannot open {device}: {why}")]
    Open {
        /// Device file.
        device: String,
        /// Reason.
        why: String,
    },
    /// This build has no comedi support.
    #[error(
        "{device}: this build has no comedi support: rebuild with `cargo build --release --features sma-hw/comedi` (needs libcomedi-dev)"
    )]
    NotBuilt {
        /// Device file.
        device: String,
    },
    /// A subdevice, channel or range that the board does not have, or of the wrong kind.
    #[error("{0}")]
    Layout(String),
    /// A read or write failed.
    #[error("{device}: subdevice {subdevice} channel {channel}: {op} failed: {why}")]
    Io {
        /// Device file.
        device: String,
        /// Subdevice.
        subdevice: u32,
        /// Channel.
        channel: u32,
        /// "read" or "write".
        op: &'static str,
        /// Reason.
        why: String,
    },
}

/// Kind of a subdevice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum SubdeviceKind {
    /// Analog input.
    AnalogIn,
    /// Analog output.
    AnalogOut,
    /// Anything else (digital I/O, counters, calibration).
    Other(i32),
}

/// A physical range of a channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PhysRange {
    /// Lowest value.
    pub min: f64,
    /// Highest value.
    pub max: f64,
    /// comedi's unit code (0 = volts, 1 = mA, 2 = none).
    pub unit: u32,
}

/// Direction of a conversion polynomial.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Code to volts (inputs).
    ToPhysical,
    /// Volts to code (outputs).
    FromPhysical,
}

/// comedi's conversion polynomial: value = sum c_i (x - origin)^i.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Polynomial {
    /// Coefficients (up to cubic).
    pub coefficients: [f64; 4],
    /// Expansion origin.
    pub origin: f64,
    /// Order (highest power used).
    pub order: u32,
}

impl Polynomial {
    /// The linear map of a range: code 0 -> min, maxdata -> max (or its inverse).
    pub fn linear(r: PhysRange, maxdata: u32, dir: Direction) -> Polynomial {
        let span = r.max - r.min;
        let md = maxdata as f64;
        match dir {
            Direction::ToPhysical => Polynomial { coefficients: [r.min, span / md, 0.0, 0.0], origin: 0.0, order: 1 },
            Direction::FromPhysical => Polynomial { coefficients: [0.0, md / span, 0.0, 0.0], origin: r.min, order: 1 },
        }
    }
    /// Evaluate at `x`.
    pub fn eval(&self, x: f64) -> f64 {
        let d = x - self.origin;
        let mut acc = 0.0;
        for i in (0..=self.order.min(3) as usize).rev() {
            acc = acc * d + self.coefficients[i];
        }
        acc
    }
}

/// The analog-I/O operations the backends need (comedi's model: subdevices of channels,
/// each with ranges and a maximum code).
pub trait Device {
    /// Device file.
    fn path(&self) -> &str;
    /// Board name.
    fn board_name(&self) -> String;
    /// Driver name.
    fn driver_name(&self) -> String;
    /// Number of subdevices.
    fn n_subdevices(&self) -> u32;
    /// Kind of subdevice `sub`.
    fn kind(&self, sub: u32) -> SubdeviceKind;
    /// Channels on `sub`.
    fn n_channels(&self, sub: u32) -> Result<u32, HwError>;
    /// Largest code of `chan`.
    fn maxdata(&self, sub: u32, chan: u32) -> Result<u32, HwError>;
    /// Ranges of `chan`.
    fn n_ranges(&self, sub: u32, chan: u32) -> Result<u32, HwError>;
    /// Range `range` of `chan`.
    fn range(&self, sub: u32, chan: u32, range: u32) -> Result<PhysRange, HwError>;
    /// The board's calibrated conversion, when it has one (else the range's linear map is used).
    fn calibrated(&self, sub: u32, chan: u32, range: u32, dir: Direction) -> Option<Polynomial>;
    /// One conversion.
    fn read(&mut self, sub: u32, chan: u32, range: u32, aref: Aref) -> Result<u32, HwError>;
    /// Write one code.
    fn write(&mut self, sub: u32, chan: u32, range: u32, aref: Aref, code: u32) -> Result<(), HwError>;
    /// A fake board's wiring: the code an output holds (a real board cannot say: None).
    fn output_code(&self, _sub: u32, _chan: u32) -> Option<u32> {
        None
    }
    /// A fake board's wiring: put `v` volts on an analog input (a real board's inputs are
    /// driven by the rig: an error).
    fn drive_input(&mut self, sub: u32, chan: u32, _v: f64) -> Result<(), HwError> {
        Err(HwError::Layout(format!("{}: subdevice {sub} channel {chan} is driven by the rig, not by software", self.path())))
    }
}

/// Open the device at `path` with the real binding (the `comedi` feature).
pub fn open_comedi(path: &str, calibration_file: Option<&str>) -> Result<Box<dyn Device>, HwError> {
    #[cfg(feature = "comedi")]
    {
        Ok(Box::new(comedi::ComediDevice::open(path, calibration_file)?))
    }
    #[cfg(not(feature = "comedi"))]
    {
        let _ = calibration_file;
        Err(HwError::NotBuilt { device: path.to_string() })
    }
}

/// The narrowest range of `chan` that holds [lo, hi] (best resolution for the signal).
pub fn select_range(dev: &dyn Device, sub: u32, chan: u32, lo: f64, hi: f64) -> Result<u32, HwError> {
    let n = dev.n_ranges(sub, chan)?;
    let mut best: Option<(u32, f64)> = None;
    for r in 0..n {
        let pr = dev.range(sub, chan, r)?;
        if pr.unit == 0 && pr.min <= lo && pr.max >= hi {
            let w = pr.max - pr.min;
            if best.is_none_or(|b| w < b.1) {
                best = Some((r, w));
            }
        }
    }
    best.map(|b| b.0).ok_or_else(|| {
        HwError::Layout(format!(
            "{}: subdevice {sub} channel {chan}: no voltage range holds [{lo}, {hi}] V (`smactl check-hw` lists the ranges)",
            dev.path()
        ))
    })
}

/// A pin resolved against its device: range index and conversions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resolved {
    /// Index of the device in the opened list.
    pub dev: usize,
    /// Subdevice.
    pub sub: u32,
    /// Channel.
    pub chan: u32,
    /// Range index.
    pub range: u32,
    /// Analog reference.
    pub aref: Aref,
    /// Largest code.
    pub maxdata: u32,
    /// The range.
    pub phys: PhysRange,
    /// Conversion in this pin's direction.
    pub poly: Polynomial,
}

impl Resolved {
    /// Volts of an input code.
    pub fn volts(&self, code: u32) -> f64 {
        self.poly.eval(code as f64)
    }
    /// The code for `v` volts (outputs), rounded and held within 0..maxdata.
    pub fn code(&self, v: f64) -> u32 {
        let c = self.poly.eval(if v.is_finite() { v } else { 0.0 }).round();
        c.clamp(0.0, self.maxdata as f64) as u32
    }
}

/// The opened devices and every configured pin, resolved.
pub struct Board {
    devs: Vec<Box<dyn Device>>,
    /// Position inputs, per wire.
    pub position: Vec<Resolved>,
    /// Current inputs, per wire.
    pub current: Vec<Option<Resolved>>,
    /// Outputs, per wire.
    pub output: Vec<Resolved>,
    cfg: HwConfig,
}

fn resolve(devs: &[Box<dyn Device>], idx: usize, p: &Pin, want: SubdeviceKind, what: &str) -> Result<Resolved, HwError> {
    let d = &devs[idx];
    let kind = d.kind(p.subdevice);
    if kind != want {
        return Err(HwError::Layout(format!(
            "{what}: {} subdevice {} is {:?}, not {:?} (`smactl check-hw` lists the subdevices)",
            d.path(),
            p.subdevice,
            kind,
            want
        )));
    }
    let nch = d.n_channels(p.subdevice)?;
    if p.channel >= nch {
        return Err(HwError::Layout(format!("{what}: {} subdevice {} has {nch} channels, not {}", d.path(), p.subdevice, p.channel + 1)));
    }
    let range = match (p.range, p.span_v) {
        (Some(r), _) => {
            let n = d.n_ranges(p.subdevice, p.channel)?;
            if r >= n {
                return Err(HwError::Layout(format!(
                    "{what}: {} subdevice {} channel {} has {n} ranges, not range {r}",
                    d.path(),
                    p.subdevice,
                    p.channel
                )));
            }
            r
        }
        (None, Some([lo, hi])) => {
            select_range(d.as_ref(), p.subdevice, p.channel, lo, hi).map_err(|e| HwError::Layout(format!("{what}: {e}")))?
        }
        (None, None) => return Err(HwError::Layout(format!("{what}: give range or span_v"))),
    };
    let maxdata = d.maxdata(p.subdevice, p.channel)?;
    let phys = d.range(p.subdevice, p.channel, range)?;
    let dir = if want == SubdeviceKind::AnalogOut { Direction::FromPhysical } else { Direction::ToPhysical };
    let poly = d.calibrated(p.subdevice, p.channel, range, dir).unwrap_or_else(|| Polynomial::linear(phys, maxdata, dir));
    Ok(Resolved { dev: idx, sub: p.subdevice, chan: p.channel, range, aref: p.aref, maxdata, phys, poly })
}

impl Board {
    /// Open the devices of `cfg` with `open` (the comedi binding, or a fake) and resolve every
    /// pin. Errors name the channel and signal.
    pub fn open(cfg: &HwConfig, mut open: impl FnMut(&str) -> Result<Box<dyn Device>, HwError>) -> Result<Board, HwError> {
        let mut paths: Vec<String> = Vec::new();
        let mut devs: Vec<Box<dyn Device>> = Vec::new();
        let mut index = |p: &Pin, devs: &mut Vec<Box<dyn Device>>| -> Result<usize, HwError> {
            let path = p.device.clone().unwrap_or_else(|| cfg.device.clone());
            if let Some(i) = paths.iter().position(|x| *x == path) {
                return Ok(i);
            }
            devs.push(open(&path)?);
            paths.push(path);
            Ok(devs.len() - 1)
        };
        let (mut position, mut current, mut output) = (Vec::new(), Vec::new(), Vec::new());
        for (i, c) in cfg.channel.iter().enumerate() {
            let di = index(&c.position, &mut devs)?;
            position.push(resolve(&devs, di, &c.position, SubdeviceKind::AnalogIn, &format!("hw.channel[{i}].position"))?);
            current.push(match &c.current {
                Some(p) => {
                    let di = index(p, &mut devs)?;
                    Some(resolve(&devs, di, p, SubdeviceKind::AnalogIn, &format!("hw.channel[{i}].current"))?)
                }
                None => None,
            });
            let di = index(&c.output, &mut devs)?;
            let o = resolve(&devs, di, &c.output, SubdeviceKind::AnalogOut, &format!("hw.channel[{i}].output"))?;
            if !(o.phys.min <= 0.0 && o.phys.max >= 0.0) {
                return Err(HwError::Layout(format!("hw.channel[{i}].output: the range {:?} cannot output 0 V", o.phys)));
            }
            output.push(o);
        }
        Ok(Board { devs, position, current, output, cfg: cfg.clone() })
    }

    /// The opened devices.
    pub fn devices(&self) -> &[Box<dyn Device>] {
        &self.devs
    }

    /// Read every wire's displacement (m) and current (A) into `y` and `i`, with the raw
    /// codes; the first failure is returned (the caller treats it as a fault).
    pub fn read_all(&mut self, y: &mut [f64], i: &mut [f64], y_code: &mut [u32], i_code: &mut [u32]) -> Result<(), HwError> {
        for ch in 0..self.position.len() {
            let p = self.position[ch];
            let c = self.devs[p.dev].read(p.sub, p.chan, p.range, p.aref)?;
            y_code[ch] = c;
            y[ch] = (p.volts(c) - self.cfg.pot_offset_v) / self.cfg.pot_v_per_m;
            match self.current[ch] {
                Some(q) => {
                    let c = self.devs[q.dev].read(q.sub, q.chan, q.range, q.aref)?;
                    i_code[ch] = c;
                    i[ch] = q.volts(c) / self.cfg.shunt_ohm;
                }
                None => i[ch] = f64::NAN,
            }
        }
        Ok(())
    }

    /// Write `amps[ch]` to every output (clamped into the output range by the code; a
    /// missing, negative or non-finite value writes 0 A).
    pub fn write_amps(&mut self, amps: &[f64]) -> Result<(), HwError> {
        let mut first: Option<HwError> = None;
        for (ch, o) in self.output.iter().enumerate() {
            let a = amps.get(ch).copied().unwrap_or(0.0);
            let a = if a.is_finite() && a > 0.0 { a } else { 0.0 };
            let code = o.code(a * self.cfg.volts_per_amp);
            // keep going on an error: every other output must still get its value
            if let Err(e) = self.devs[o.dev].write(o.sub, o.chan, o.range, o.aref, code) {
                first.get_or_insert(e);
            }
        }
        first.map_or(Ok(()), Err)
    }

    /// 0 A on every output.
    pub fn zero(&mut self) -> Result<(), HwError> {
        self.write_amps(&[])
    }

    /// A fake board's wiring: the volts output `ch` holds (None on a real board).
    pub fn output_volts(&self, ch: usize) -> Option<f64> {
        let o = self.output.get(ch)?;
        let code = self.devs[o.dev].output_code(o.sub, o.chan)?;
        Some(Polynomial::linear(o.phys, o.maxdata, Direction::ToPhysical).eval(code as f64))
    }

    /// A fake board's wiring: drive every wire's inputs as its sensors would, the
    /// potentiometer at displacement `y[ch]` (m) and the shunt at current `i[ch]` (A).
    pub fn drive_inputs(&mut self, y: &[f64], i: &[f64]) -> Result<(), HwError> {
        for ch in 0..self.position.len() {
            let p = self.position[ch];
            let v = self.cfg.pot_offset_v + self.cfg.pot_v_per_m * y.get(ch).copied().unwrap_or(0.0);
            self.devs[p.dev].drive_input(p.sub, p.chan, v)?;
            if let Some(q) = self.current[ch] {
                self.devs[q.dev].drive_input(q.sub, q.chan, self.cfg.shunt_ohm * i.get(ch).copied().unwrap_or(0.0))?;
            }
        }
        Ok(())
    }
}

/// The supply's outputs on hardware: 0 A is written to every output when this is built
/// (before anything can command), when it is dropped (normal exit, error return, and a
/// panic's unwinding), and by [`Outputs::zero`] on every fault path.
pub struct Outputs {
    board: Board,
}

impl Outputs {
    /// Take the board and write 0 A to every output at once.
    pub fn new(mut board: Board) -> Result<Outputs, HwError> {
        board.zero()?;
        Ok(Outputs { board })
    }
    /// Write currents (A).
    pub fn write(&mut self, amps: &[f64]) -> Result<(), HwError> {
        self.board.write_amps(amps)
    }
    /// 0 A on every output.
    pub fn zero(&mut self) -> Result<(), HwError> {
        self.board.zero()
    }
    /// The board.
    pub fn board(&self) -> &Board {
        &self.board
    }
}

impl Drop for Outputs {
    fn drop(&mut self) {
        let _ = self.board.zero();
    }
}

#[cfg(test)]
mod tests {
    use super::fake::{FakeDevice, Op};
    use super::*;

    fn pin(sub: u32, chan: u32, range: Option<u32>, span: Option<[f64; 2]>, aref: Aref) -> Pin {
        Pin { device: None, subdevice: sub, channel: chan, range, span_v: span, aref }
    }

    fn cfg(n: usize) -> HwConfig {
        HwConfig {
            backend: Backend::Comedi,
            channel: (0..n as u32)
                .map(|c| HwChannel {
                    position: pin(0, 2 * c, None, Some([0.0, 10.0]), Aref::Diff),
                    current: Some(pin(0, 2 * c + 1, None, Some([-0.5, 0.5]), Aref::Diff)),
                    output: pin(1, c, Some(0), None, Aref::Ground),
                })
                .collect(),
            ..HwConfig::default()
        }
    }

    fn open_fake(log: &std::sync::Arc<std::sync::Mutex<Vec<Op>>>) -> impl FnMut(&str) -> Result<Box<dyn Device>, HwError> + '_ {
        move |p: &str| Ok(Box::new(FakeDevice::at_mio_16xe_50(p, log.clone())) as Box<dyn Device>)
    }

    #[test]
    fn linear_conversion_round_trips_and_clamps() {
        let r = PhysRange { min: -10.0, max: 10.0, unit: 0 };
        let to = Polynomial::linear(r, 65535, Direction::ToPhysical);
        let from = Polynomial::linear(r, 65535, Direction::FromPhysical);
        assert_eq!(to.eval(0.0), -10.0);
        assert_eq!(to.eval(65535.0), 10.0);
        assert!((to.eval(32768.0) - 0.000152590219).abs() < 1e-9);
        for v in [-9.9, -1.0, 0.0, 0.3, 7.77] {
            let back = to.eval(from.eval(v).round());
            assert!((back - v).abs() <= 20.0 / 65535.0 / 2.0 + 1e-12, "{v} -> {back}");
        }
        let o = Resolved {
            dev: 0,
            sub: 1,
            chan: 0,
            range: 0,
            aref: Aref::Ground,
            maxdata: 4095,
            phys: r,
            poly: Polynomial::linear(r, 4095, Direction::FromPhysical),
        };
        assert_eq!(o.code(25.0), 4095, "above the range clamps to the top code");
        assert_eq!(o.code(-25.0), 0);
        assert_eq!(o.code(f64::NAN), o.code(0.0), "NaN writes the 0 V code");
    }

    #[test]
    fn a_calibration_polynomial_is_used_when_the_board_has_one() {
        let p = Polynomial { coefficients: [0.01, 2.0, 0.5, 0.0], origin: 1.0, order: 2 };
        // 0.01 + 2 (x-1) + 0.5 (x-1)^2 at x = 3
        assert!((p.eval(3.0) - (0.01 + 4.0 + 2.0)).abs() < 1e-12);
        let log = Default::default();
        let mut d = FakeDevice::at_mio_16xe_50("/dev/fake", log);
        d.calibration = Some(p);
        let b = Board::open(&cfg(1), |_| Ok(Box::new(d.clone()) as Box<dyn Device>)).unwrap();
        assert_eq!(b.position[0].poly, p);
    }

    #[test]
    fn range_selection_picks_the_narrowest_range_that_holds_the_span() {
        let log = Default::default();
        let d = FakeDevice::at_mio_16xe_50("/dev/fake", log);
        // AT-MIO-16XE-50 bipolar ranges: +-10, +-5, +-1, +-0.1; unipolar 0-10, 0-5, 0-1, 0-0.1
        let r = select_range(&d, 0, 0, 0.0, 10.0).unwrap();
        assert_eq!(d.range(0, 0, r).unwrap(), PhysRange { min: 0.0, max: 10.0, unit: 0 });
        let r = select_range(&d, 0, 0, -0.5, 0.5).unwrap();
        assert_eq!(d.range(0, 0, r).unwrap(), PhysRange { min: -1.0, max: 1.0, unit: 0 });
        let r = select_range(&d, 0, 0, 0.0, 0.05).unwrap();
        assert_eq!(d.range(0, 0, r).unwrap(), PhysRange { min: 0.0, max: 0.1, unit: 0 });
        let e = select_range(&d, 0, 0, -20.0, 20.0).unwrap_err().to_string();
        assert!(e.contains("no voltage range holds [-20, 20] V"), "{e}");
    }

    #[test]
    fn reads_convert_to_displacement_and_current() {
        let log = Default::default();
        let mut fake = FakeDevice::at_mio_16xe_50("/dev/fake", log);
        // pot at 0.5 V + 250 V/m x 4 mm = 1.5 V; shunt 0.02 ohm x 12 A = 0.24 V
        fake.set_input_volts(0, 0, 1.5);
        fake.set_input_volts(0, 1, 0.24);
        let mut b = Board::open(&cfg(1), |_| Ok(Box::new(fake.clone()) as Box<dyn Device>)).unwrap();
        let (mut y, mut i, mut yc, mut ic) = ([0.0], [0.0], [0u32], [0u32]);
        b.read_all(&mut y, &mut i, &mut yc, &mut ic).unwrap();
        // 0-10 V range, 16 bits: 153 uV per code -> 0.6 um; -1..1 V: 31 uV -> 1.5 mA
        assert!((y[0] - 0.004).abs() < 1e-6, "{}", y[0]);
        assert!((i[0] - 12.0).abs() < 2e-3, "{}", i[0]);
    }

    #[test]
    fn outputs_write_zero_first_and_last() {
        let log: std::sync::Arc<std::sync::Mutex<Vec<Op>>> = Default::default();
        let c = cfg(2);
        {
            let board = Board::open(&c, open_fake(&log)).unwrap();
            assert!(log.lock().unwrap().iter().all(|o| !matches!(o, Op::Write { .. })), "opening writes nothing");
            let mut out = Outputs::new(board).unwrap();
            out.write(&[10.0, 30.0]).unwrap();
        }
        let ops: Vec<Op> = log.lock().unwrap().iter().filter(|o| matches!(o, Op::Write { .. })).cloned().collect();
        assert_eq!(ops.len(), 6, "{ops:?}");
        // the 0 V code of a +-10 V, 12-bit output is 2048
        let zero = 2048;
        assert!(ops[..2].iter().all(|o| matches!(o, Op::Write { code, .. } if *code == zero)), "0 A first: {ops:?}");
        assert!(ops[4..].iter().all(|o| matches!(o, Op::Write { code, .. } if *code == zero)), "0 A on drop: {ops:?}");
        // 30 A x 16.7 mV/A = 0.501 V -> 2047.5 + 0.501 / (20 / 4095) = 2150.1
        assert!(matches!(ops[3], Op::Write { chan: 1, code: 2150, .. }), "{:?}", ops[3]);
    }

    #[test]
    fn a_panic_still_leaves_zero_on_every_output() {
        let log: std::sync::Arc<std::sync::Mutex<Vec<Op>>> = Default::default();
        let c = cfg(2);
        let board = Board::open(&c, open_fake(&log)).unwrap();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
            let mut out = Outputs::new(board).unwrap();
            out.write(&[25.0, 25.0]).unwrap();
            panic!("controller bug");
        }));
        assert!(r.is_err());
        let ops = log.lock().unwrap();
        let last: Vec<&Op> = ops.iter().filter(|o| matches!(o, Op::Write { .. })).rev().take(2).collect();
        assert!(last.iter().all(|o| matches!(o, Op::Write { code: 2048, .. })), "{last:?}");
    }

    #[test]
    fn a_failing_output_does_not_stop_the_others_from_getting_zero() {
        let log: std::sync::Arc<std::sync::Mutex<Vec<Op>>> = Default::default();
        let c = cfg(2);
        let mut fake = FakeDevice::at_mio_16xe_50("/dev/fake", log.clone());
        fake.fail_writes_on = Some((1, 0));
        let board = Board::open(&c, |_| Ok(Box::new(fake.clone()) as Box<dyn Device>)).unwrap();
        let e = Outputs::new(board).err().expect("the failing output is reported").to_string();
        assert!(e.contains("subdevice 1 channel 0: write failed"), "{e}");
        let ops = log.lock().unwrap();
        // the failed write to channel 0 came first, and channel 1 still got its 0 A
        assert_eq!(ops.last(), Some(&Op::Write { sub: 1, chan: 1, code: 2048 }), "{ops:?}");
    }

    #[test]
    fn layout_errors_name_the_channel_and_signal() {
        let log = Default::default();
        let mut c = cfg(2);
        c.channel[1].output.channel = 7;
        let e = Board::open(&c, open_fake(&log)).err().unwrap().to_string();
        assert!(e.contains("hw.channel[1].output") && e.contains("has 2 channels"), "{e}");
        let mut c = cfg(1);
        c.channel[0].position.subdevice = 1;
        let e = Board::open(&c, open_fake(&log)).err().unwrap().to_string();
        assert!(e.contains("hw.channel[0].position") && e.contains("AnalogOut, not AnalogIn"), "{e}");
    }

    #[test]
    fn validation_names_the_key() {
        let mut c = cfg(2);
        assert!(c.validate(2, 30.0).is_ok());
        assert_eq!(c.validate(3, 30.0).unwrap_err().0, "hw.channel");
        c.channel[1].output = c.channel[0].output.clone();
        assert_eq!(c.validate(2, 30.0).unwrap_err().0, "hw.channel[1].output");
        let mut c = cfg(1);
        c.channel[0].output = pin(1, 0, None, Some([0.0, 0.1]), Aref::Ground);
        let e = c.validate(1, 30.0).unwrap_err();
        assert_eq!(e.0, "hw.channel[0].output.span_v");
        assert!(e.1.contains("0.5010 V"), "{}", e.1);
    }

    #[test]
    fn without_the_feature_comedi_is_a_clear_error() {
        if cfg!(feature = "comedi") {
            return;
        }
        let e = open_comedi("/dev/comedi0", None).err().unwrap().to_string();
        assert!(e.contains("/dev/comedi0") && e.contains("--features sma-hw/comedi"), "{e}");
    }

    #[test]
    fn the_shared_fake_board_joins_two_processes_handles_through_codes_and_ranges() {
        // two handles on one file stand for supply-proc's board and daq-proc's
        let path = format!("/dev/shm/sma-hw-test-{}-board", std::process::id());
        let _ = std::fs::remove_file(&path);
        let mut c = cfg(1);
        c.backend = Backend::Fake;
        c.device = path.clone();
        let mut supply = Outputs::new(Board::open(&c, opener(&c)).unwrap()).unwrap();
        let mut daq = Board::open(&c, opener(&c)).unwrap();
        // a new board holds 0 V; Outputs wrote its 0 A code first (0 V is the nearest code)
        assert!(daq.output_volts(0).unwrap().abs() < 20.0 / 4095.0);
        supply.write(&[10.0]).unwrap();
        let v = daq.output_volts(0).unwrap();
        assert!((v - 10.0 * c.volts_per_amp).abs() <= 10.0 / 4095.0, "10 A -> {v} V");
        // the rig's sensor drives the inputs; the read goes through the 16-bit ranges
        daq.drive_inputs(&[0.012], &[7.5]).unwrap();
        let (mut y, mut i, mut yc, mut ic) = ([0.0], [0.0], [0u32], [0u32]);
        daq.read_all(&mut y, &mut i, &mut yc, &mut ic).unwrap();
        assert!((y[0] - 0.012).abs() < 10.0 / 65535.0 / c.pot_v_per_m, "y {}", y[0]);
        assert!((i[0] - 7.5).abs() < 2.0 / 65535.0 / c.shunt_ohm, "i {}", i[0]);
        // dropping the supply's outputs writes 0 A, which the other handle sees
        drop(supply);
        assert!(daq.output_volts(0).unwrap().abs() < 20.0 / 4095.0);
        // a real board's inputs cannot be driven
        let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let mut real = Board::open(&cfg(1), open_fake(&log)).unwrap();
        assert!(real.drive_inputs(&[0.0], &[0.0]).is_err() && real.output_volts(0).is_none());
        std::fs::remove_file(&path).unwrap();
    }
}
