//! A fake device for tests and for trying a hardware configuration without a board: the
//! layout of the paper's National Instruments AT-MIO-16XE-50 (16 analog inputs at 16 bits
//! with eight ranges, 2 analog outputs at 12 bits, +-10 V), with settable input voltages and
//! a log of every operation.

use crate::{Aref, Device, Direction, HwError, PhysRange, Polynomial, SubdeviceKind};
use std::sync::{Arc, Mutex};

/// One operation on the fake device.
#[derive(Debug, Clone, PartialEq)]
pub enum Op {
    /// A conversion.
    Read {
        /// Subdevice.
        sub: u32,
        /// Channel.
        chan: u32,
        /// Range.
        range: u32,
    },
    /// A write.
    Write {
        /// Subdevice.
        sub: u32,
        /// Channel.
        chan: u32,
        /// Code.
        code: u32,
    },
}

/// The fake board.
#[derive(Debug, Clone)]
pub struct FakeDevice {
    path: String,
    /// Voltage at each analog input.
    pub inputs_v: Vec<f64>,
    /// Last code written to each analog output.
    pub outputs: Vec<u32>,
    /// A calibration polynomial returned for every channel (None: linear).
    pub calibration: Option<Polynomial>,
    /// Make writes to (subdevice, channel) fail.
    pub fail_writes_on: Option<(u32, u32)>,
    /// Every operation, in order (shared so tests can read it after the device is moved).
    pub log: Arc<Mutex<Vec<Op>>>,
}

const AI_RANGES: [(f64, f64); 8] = [(-10.0, 10.0), (-5.0, 5.0), (-1.0, 1.0), (-0.1, 0.1), (0.0, 10.0), (0.0, 5.0), (0.0, 1.0), (0.0, 0.1)];

impl FakeDevice {
    /// An AT-MIO-16XE-50 at `path`.
    pub fn at_mio_16xe_50(path: &str, log: Arc<Mutex<Vec<Op>>>) -> FakeDevice {
        FakeDevice { path: path.into(), inputs_v: vec![0.0; 16], outputs: vec![0; 2], calibration: None, fail_writes_on: None, log }
    }
    /// Put `v` volts on analog input `chan` (subdevice 0).
    pub fn set_input_volts(&mut self, sub: u32, chan: u32, v: f64) {
        assert_eq!(sub, 0, "analog inputs are subdevice 0");
        self.inputs_v[chan as usize] = v;
    }
    fn check(&self, sub: u32, chan: u32) -> Result<(), HwError> {
        let n = self.n_channels(sub)?;
        if chan >= n {
            return Err(HwError::Layout(format!("{}: subdevice {sub} has {n} channels", self.path)));
        }
        Ok(())
    }
}

impl Device for FakeDevice {
    fn path(&self) -> &str {
        &self.path
    }
    fn board_name(&self) -> String {
        "at-mio-16xe-50 (fake)".into()
    }
    fn driver_name(&self) -> String {
        "fake".into()
    }
    fn n_subdevices(&self) -> u32 {
        3
    }
    fn kind(&self, sub: u32) -> SubdeviceKind {
        match sub {
            0 => SubdeviceKind::AnalogIn,
            1 => SubdeviceKind::AnalogOut,
            _ => SubdeviceKind::Other(5),
        }
    }
    fn n_channels(&self, sub: u32) -> Result<u32, HwError> {
        match sub {
            0 => Ok(16),
            1 => Ok(2),
            2 => Ok(8),
            _ => Err(HwError::Layout(format!("{}: no subdevice {sub}", self.path))),
        }
    }
    fn maxdata(&self, sub: u32, chan: u32) -> Result<u32, HwError> {
        self.check(sub, chan)?;
        Ok(if sub == 0 {
            65535
        } else if sub == 1 {
            4095
        } else {
            1
        })
    }
    fn n_ranges(&self, sub: u32, chan: u32) -> Result<u32, HwError> {
        self.check(sub, chan)?;
        Ok(if sub == 0 { AI_RANGES.len() as u32 } else { 1 })
    }
    fn range(&self, sub: u32, chan: u32, range: u32) -> Result<PhysRange, HwError> {
        self.check(sub, chan)?;
        let (min, max) = match sub {
            0 => *AI_RANGES.get(range as usize).ok_or_else(|| HwError::Layout(format!("no range {range}")))?,
            1 if range == 0 => (-10.0, 10.0),
            _ => return Err(HwError::Layout(format!("{}: subdevice {sub} has no range {range}", self.path))),
        };
        Ok(PhysRange { min, max, unit: 0 })
    }
    fn calibrated(&self, _sub: u32, _chan: u32, _range: u32, _dir: Direction) -> Option<Polynomial> {
        self.calibration
    }
    fn read(&mut self, sub: u32, chan: u32, range: u32, _aref: Aref) -> Result<u32, HwError> {
        self.check(sub, chan)?;
        self.log.lock().expect("log").push(Op::Read { sub, chan, range });
        let r = self.range(sub, chan, range)?;
        let md = self.maxdata(sub, chan)? as f64;
        let v = self.inputs_v[chan as usize];
        Ok(((v - r.min) / (r.max - r.min) * md).round().clamp(0.0, md) as u32)
    }
    fn write(&mut self, sub: u32, chan: u32, _range: u32, _aref: Aref, code: u32) -> Result<(), HwError> {
        self.check(sub, chan)?;
        self.log.lock().expect("log").push(Op::Write { sub, chan, code });
        if self.fail_writes_on == Some((sub, chan)) {
            return Err(HwError::Io {
                device: self.path.clone(),
                subdevice: sub,
                channel: chan,
                op: "write",
                why: "injected failure".into(),
            });
        }
        self.outputs[chan as usize] = code;
        Ok(())
    }
}
