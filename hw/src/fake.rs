//! Fake devices with the layout of the paper's National Instruments AT-MIO-16XE-50 (16
//! analog inputs at 16 bits with eight ranges, 2 analog outputs at 12 bits, +-10 V):
//!
//! - [`FakeDevice`], in one process, for unit tests: settable input voltages, a log of every
//!   operation, injectable write failures;
//! - [`SharedFakeDevice`] (`hw.backend = "fake"`): the board's inputs and outputs live in a
//!   small file in shared memory (the device path, e.g. `/dev/shm/sma-fake-board`), so
//!   supply-proc writes its outputs and daq-proc reads its inputs as on a real board, each
//!   process with its own handle, while daq-proc wires the simulated rig behind it (the
//!   outputs program the rig's supply, the rig's sensor drives the inputs). That is the
//!   hardware path, codes and guards included, without a board.

use crate::{Aref, Device, Direction, HwError, PhysRange, Polynomial, SubdeviceKind};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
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
const N_AI: u32 = 16;
const N_AO: u32 = 2;
const AO_MAXDATA: u32 = 4095;

/// The layout's part of [`Device`], the same in both fakes (each has a `path` field).
macro_rules! layout_methods {
    () => {
        fn n_subdevices(&self) -> u32 {
            3
        }
        fn kind(&self, sub: u32) -> SubdeviceKind {
            layout::kind(sub)
        }
        fn n_channels(&self, sub: u32) -> Result<u32, HwError> {
            layout::n_channels(&self.path, sub)
        }
        fn maxdata(&self, sub: u32, chan: u32) -> Result<u32, HwError> {
            layout::maxdata(&self.path, sub, chan)
        }
        fn n_ranges(&self, sub: u32, chan: u32) -> Result<u32, HwError> {
            layout::n_ranges(&self.path, sub, chan)
        }
        fn range(&self, sub: u32, chan: u32, range: u32) -> Result<PhysRange, HwError> {
            layout::range(&self.path, sub, chan, range)
        }
    };
}

/// The AT-MIO-16XE-50's layout, shared by both fakes.
mod layout {
    use super::*;

    pub fn kind(sub: u32) -> SubdeviceKind {
        match sub {
            0 => SubdeviceKind::AnalogIn,
            1 => SubdeviceKind::AnalogOut,
            _ => SubdeviceKind::Other(5),
        }
    }
    pub fn n_channels(path: &str, sub: u32) -> Result<u32, HwError> {
        match sub {
            0 => Ok(N_AI),
            1 => Ok(N_AO),
            2 => Ok(8),
            _ => Err(HwError::Layout(format!("{path}: no subdevice {sub}"))),
        }
    }
    pub fn check(path: &str, sub: u32, chan: u32) -> Result<(), HwError> {
        let n = n_channels(path, sub)?;
        if chan >= n {
            return Err(HwError::Layout(format!("{path}: subdevice {sub} has {n} channels")));
        }
        Ok(())
    }
    pub fn maxdata(path: &str, sub: u32, chan: u32) -> Result<u32, HwError> {
        check(path, sub, chan)?;
        Ok(match sub {
            0 => 65535,
            1 => AO_MAXDATA,
            _ => 1,
        })
    }
    pub fn n_ranges(path: &str, sub: u32, chan: u32) -> Result<u32, HwError> {
        check(path, sub, chan)?;
        Ok(if sub == 0 { AI_RANGES.len() as u32 } else { 1 })
    }
    pub fn range(path: &str, sub: u32, chan: u32, range: u32) -> Result<PhysRange, HwError> {
        check(path, sub, chan)?;
        let (min, max) = match sub {
            0 => *AI_RANGES.get(range as usize).ok_or_else(|| HwError::Layout(format!("no range {range}")))?,
            1 if range == 0 => (-10.0, 10.0),
            _ => return Err(HwError::Layout(format!("{path}: subdevice {sub} has no range {range}"))),
        };
        Ok(PhysRange { min, max, unit: 0 })
    }
    /// The code an input of `range` converts `v` volts to (saturating at the range's ends).
    pub fn convert(path: &str, sub: u32, chan: u32, range: u32, v: f64) -> Result<u32, HwError> {
        let r = self::range(path, sub, chan, range)?;
        let md = maxdata(path, sub, chan)? as f64;
        let v = if v.is_finite() { v } else { r.min };
        Ok(((v - r.min) / (r.max - r.min) * md).round().clamp(0.0, md) as u32)
    }
}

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
        layout::check(&self.path, sub, chan)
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
    layout_methods!();
    fn calibrated(&self, _sub: u32, _chan: u32, _range: u32, _dir: Direction) -> Option<Polynomial> {
        self.calibration
    }
    fn read(&mut self, sub: u32, chan: u32, range: u32, _aref: Aref) -> Result<u32, HwError> {
        self.check(sub, chan)?;
        self.log.lock().expect("log").push(Op::Read { sub, chan, range });
        layout::convert(&self.path, sub, chan, range, self.inputs_v[chan as usize])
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

/// Marks a shared fake board's file as laid out (and its outputs set to 0 V).
const SHARED_MAGIC: u64 = 0x534d_4146_414b_4531; // "SMAFAKE1"
/// Bytes of the shared board: magic, 16 input voltages (f64 bits), 2 output codes.
const SHARED_LEN: usize = 8 + 8 * N_AI as usize + 4 * N_AO as usize;

/// The fake board in shared memory (`hw.backend = "fake"`): every process that opens the same
/// path sees the same inputs and outputs, so supply-proc's writes reach daq-proc's simulated
/// rig and the rig's sensor reaches daq-proc's reads, through the board's codes and ranges.
pub struct SharedFakeDevice {
    path: String,
    base: std::ptr::NonNull<u8>,
}

// The mapping is plain memory read and written through atomics only.
unsafe impl Send for SharedFakeDevice {}

impl std::fmt::Debug for SharedFakeDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SharedFakeDevice").field("path", &self.path).finish()
    }
}

impl SharedFakeDevice {
    /// Open (creating it if need be) the shared board at `path`: a file on a shared-memory
    /// file system such as `/dev/shm`. A new board's outputs hold 0 V.
    pub fn open(path: &str) -> Result<SharedFakeDevice, HwError> {
        use std::num::NonZeroUsize;
        let open_err = |why: String| HwError::Open { device: path.to_string(), why };
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(|e| open_err(format!("{e} (a fake board is a file, e.g. /dev/shm/sma-fake-board)")))?;
        let len = file.metadata().map_err(|e| open_err(e.to_string()))?.len();
        if len < SHARED_LEN as u64 {
            file.set_len(SHARED_LEN as u64).map_err(|e| open_err(e.to_string()))?;
        }
        let n = NonZeroUsize::new(SHARED_LEN).expect("non-zero");
        let prot = nix::sys::mman::ProtFlags::PROT_READ | nix::sys::mman::ProtFlags::PROT_WRITE;
        // SAFETY: a fresh shared mapping of a file at least SHARED_LEN long; every access
        // below is an aligned atomic inside it
        let p = unsafe { nix::sys::mman::mmap(None, n, prot, nix::sys::mman::MapFlags::MAP_SHARED, &file, 0) }
            .map_err(|e| open_err(format!("mmap: {e}")))?;
        let dev = SharedFakeDevice { path: path.to_string(), base: p.cast() };
        if dev.magic().load(Ordering::Acquire) != SHARED_MAGIC {
            // the code nearest 0 V on the outputs' +-10 V
            let zero = (0.5 * AO_MAXDATA as f64).round() as u32;
            for c in 0..N_AO {
                dev.output(c).store(zero, Ordering::Release);
            }
            dev.magic().store(SHARED_MAGIC, Ordering::Release);
        }
        Ok(dev)
    }
    fn magic(&self) -> &AtomicU64 {
        // SAFETY: offset 0, 8-aligned (page-aligned base), inside the mapping
        unsafe { &*(self.base.as_ptr() as *const AtomicU64) }
    }
    fn input(&self, chan: u32) -> &AtomicU64 {
        debug_assert!(chan < N_AI);
        // SAFETY: offset 8 + 8 chan < SHARED_LEN, 8-aligned
        unsafe { &*(self.base.as_ptr().add(8 + 8 * chan as usize) as *const AtomicU64) }
    }
    fn output(&self, chan: u32) -> &AtomicU32 {
        debug_assert!(chan < N_AO);
        // SAFETY: offset 8 + 8 N_AI + 4 chan < SHARED_LEN, 4-aligned
        unsafe { &*(self.base.as_ptr().add(8 + 8 * N_AI as usize + 4 * chan as usize) as *const AtomicU32) }
    }
}

impl Drop for SharedFakeDevice {
    fn drop(&mut self) {
        // SAFETY: the mapping made in open, of that length, unmapped once
        let _ = unsafe { nix::sys::mman::munmap(self.base.cast(), SHARED_LEN) };
    }
}

impl Device for SharedFakeDevice {
    fn path(&self) -> &str {
        &self.path
    }
    fn board_name(&self) -> String {
        "at-mio-16xe-50 (fake, shared)".into()
    }
    fn driver_name(&self) -> String {
        "fake".into()
    }
    layout_methods!();
    fn calibrated(&self, _sub: u32, _chan: u32, _range: u32, _dir: Direction) -> Option<Polynomial> {
        None
    }
    fn read(&mut self, sub: u32, chan: u32, range: u32, _aref: Aref) -> Result<u32, HwError> {
        layout::check(&self.path, sub, chan)?;
        if sub != 0 {
            return Err(HwError::Layout(format!("{}: subdevice {sub} is not an analog input", self.path)));
        }
        let v = f64::from_bits(self.input(chan).load(Ordering::Acquire));
        layout::convert(&self.path, sub, chan, range, v)
    }
    fn write(&mut self, sub: u32, chan: u32, _range: u32, _aref: Aref, code: u32) -> Result<(), HwError> {
        layout::check(&self.path, sub, chan)?;
        if sub != 1 {
            return Err(HwError::Layout(format!("{}: subdevice {sub} is not an analog output", self.path)));
        }
        self.output(chan).store(code.min(AO_MAXDATA), Ordering::Release);
        Ok(())
    }
    fn output_code(&self, sub: u32, chan: u32) -> Option<u32> {
        (sub == 1 && chan < N_AO).then(|| self.output(chan).load(Ordering::Acquire))
    }
    fn drive_input(&mut self, sub: u32, chan: u32, v: f64) -> Result<(), HwError> {
        layout::check(&self.path, sub, chan)?;
        if sub != 0 {
            return Err(HwError::Layout(format!("{}: subdevice {sub} is not an analog input", self.path)));
        }
        self.input(chan).store(v.to_bits(), Ordering::Release);
        Ok(())
    }
}
