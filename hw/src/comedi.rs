//! The comedi binding (feature `comedi`; links libcomedi, Debian: libcomedi-dev).
//!
//! The C surface is the handful of synchronous calls the pipeline needs: open/close, the
//! board layout queries, one-sample `comedi_data_read`/`comedi_data_write`, and the
//! calibration converters. Each `unsafe` block is one C call on a handle this type owns.

use crate::{Aref, Device, Direction, HwError, PhysRange, Polynomial, SubdeviceKind};
use std::ffi::{c_char, c_int, c_uint, c_void, CStr, CString};

#[repr(C)]
struct ComediRange {
    min: f64,
    max: f64,
    unit: c_uint,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct ComediPolynomial {
    coefficients: [f64; 4],
    expansion_origin: f64,
    order: c_uint,
}

#[link(name = "comedi")]
extern "C" {
    fn comedi_open(path: *const c_char) -> *mut c_void;
    fn comedi_close(dev: *mut c_void) -> c_int;
    fn comedi_errno() -> c_int;
    fn comedi_strerror(errnum: c_int) -> *const c_char;
    fn comedi_get_board_name(dev: *mut c_void) -> *const c_char;
    fn comedi_get_driver_name(dev: *mut c_void) -> *const c_char;
    fn comedi_get_n_subdevices(dev: *mut c_void) -> c_int;
    fn comedi_get_subdevice_type(dev: *mut c_void, sub: c_uint) -> c_int;
    fn comedi_get_n_channels(dev: *mut c_void, sub: c_uint) -> c_int;
    fn comedi_get_maxdata(dev: *mut c_void, sub: c_uint, chan: c_uint) -> c_uint;
    fn comedi_get_n_ranges(dev: *mut c_void, sub: c_uint, chan: c_uint) -> c_int;
    fn comedi_get_range(dev: *mut c_void, sub: c_uint, chan: c_uint, range: c_uint) -> *const ComediRange;
    fn comedi_data_read(dev: *mut c_void, sub: c_uint, chan: c_uint, range: c_uint, aref: c_uint, data: *mut c_uint) -> c_int;
    fn comedi_data_write(dev: *mut c_void, sub: c_uint, chan: c_uint, range: c_uint, aref: c_uint, data: c_uint) -> c_int;
    fn comedi_parse_calibration_file(path: *const c_char) -> *mut c_void;
    fn comedi_cleanup_calibration(cal: *mut c_void);
    fn comedi_get_softcal_converter(
        sub: c_uint,
        chan: c_uint,
        range: c_uint,
        dir: c_int,
        cal: *const c_void,
        out: *mut ComediPolynomial,
    ) -> c_int;
    fn comedi_get_hardcal_converter(
        dev: *mut c_void,
        sub: c_uint,
        chan: c_uint,
        range: c_uint,
        dir: c_int,
        out: *mut ComediPolynomial,
    ) -> c_int;
}

/// comedi's last error as text.
fn last_error() -> String {
    // SAFETY: comedi_errno reads a thread-local; comedi_strerror returns a pointer to a
    // static string (or null), which is copied out before any other comedi call.
    unsafe {
        let e = comedi_errno();
        let p = comedi_strerror(e);
        if p.is_null() {
            format!("comedi error {e}")
        } else {
            CStr::from_ptr(p).to_string_lossy().into_owned()
        }
    }
}

fn text(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: non-null pointers from comedi_get_*_name point to NUL-terminated strings owned
    // by the open device, valid while it is open (we hold &self).
    unsafe { CStr::from_ptr(p).to_string_lossy().into_owned() }
}

/// An open comedi device.
pub struct ComediDevice {
    path: String,
    dev: *mut c_void,
    cal: *mut c_void,
}

// SAFETY: the handle is used from one thread at a time (&mut for I/O); comedi handles are
// plain file descriptors plus read-only board info.
unsafe impl Send for ComediDevice {}

impl ComediDevice {
    /// Open `path`, and parse `calibration_file` when given (software-calibrated boards).
    pub fn open(path: &str, calibration_file: Option<&str>) -> Result<ComediDevice, HwError> {
        let c = CString::new(path).map_err(|_| HwError::Open { device: path.into(), why: "path contains a NUL byte".into() })?;
        if !std::path::Path::new(path).exists() {
            return Err(HwError::Open {
                device: path.into(),
                why: "no such device file (is the board's comedi driver loaded and configured? e.g. `modprobe ni_atmio` then `comedi_config /dev/comedi0 ni_atmio 0x220,5`)".into(),
            });
        }
        // SAFETY: c is a valid NUL-terminated string for the duration of the call.
        let dev = unsafe { comedi_open(c.as_ptr()) };
        if dev.is_null() {
            return Err(HwError::Open { device: path.into(), why: last_error() });
        }
        let mut d = ComediDevice { path: path.into(), dev, cal: std::ptr::null_mut() };
        if let Some(f) = calibration_file {
            let cf =
                CString::new(f).map_err(|_| HwError::Open { device: path.into(), why: "calibration path contains a NUL byte".into() })?;
            // SAFETY: cf is a valid C string; the result is owned by d and freed in Drop.
            d.cal = unsafe { comedi_parse_calibration_file(cf.as_ptr()) };
            if d.cal.is_null() {
                return Err(HwError::Open { device: path.into(), why: format!("cannot parse calibration file {f}: {}", last_error()) });
            }
        }
        Ok(d)
    }

    fn layout_err(&self, what: String) -> HwError {
        HwError::Layout(format!("{}: {what}: {}", self.path, last_error()))
    }
}

impl Drop for ComediDevice {
    fn drop(&mut self) {
        // SAFETY: both pointers are owned by self, freed once here.
        unsafe {
            if !self.cal.is_null() {
                comedi_cleanup_calibration(self.cal);
            }
            comedi_close(self.dev);
        }
    }
}

impl Device for ComediDevice {
    fn path(&self) -> &str {
        &self.path
    }
    fn board_name(&self) -> String {
        // SAFETY: self.dev is an open handle.
        text(unsafe { comedi_get_board_name(self.dev) })
    }
    fn driver_name(&self) -> String {
        // SAFETY: self.dev is an open handle.
        text(unsafe { comedi_get_driver_name(self.dev) })
    }
    fn n_subdevices(&self) -> u32 {
        // SAFETY: self.dev is an open handle.
        unsafe { comedi_get_n_subdevices(self.dev) }.max(0) as u32
    }
    fn kind(&self, sub: u32) -> SubdeviceKind {
        // SAFETY: self.dev is an open handle; an out-of-range sub returns -1.
        match unsafe { comedi_get_subdevice_type(self.dev, sub) } {
            1 => SubdeviceKind::AnalogIn,
            2 => SubdeviceKind::AnalogOut,
            t => SubdeviceKind::Other(t),
        }
    }
    fn n_channels(&self, sub: u32) -> Result<u32, HwError> {
        // SAFETY: self.dev is an open handle; errors are reported as -1.
        let n = unsafe { comedi_get_n_channels(self.dev, sub) };
        if n < 0 {
            return Err(self.layout_err(format!("subdevice {sub}")));
        }
        Ok(n as u32)
    }
    fn maxdata(&self, sub: u32, chan: u32) -> Result<u32, HwError> {
        // SAFETY: self.dev is an open handle; errors are reported as 0.
        let m = unsafe { comedi_get_maxdata(self.dev, sub, chan) };
        if m == 0 {
            return Err(self.layout_err(format!("subdevice {sub} channel {chan} maxdata")));
        }
        Ok(m)
    }
    fn n_ranges(&self, sub: u32, chan: u32) -> Result<u32, HwError> {
        // SAFETY: self.dev is an open handle; errors are reported as -1.
        let n = unsafe { comedi_get_n_ranges(self.dev, sub, chan) };
        if n < 0 {
            return Err(self.layout_err(format!("subdevice {sub} channel {chan} ranges")));
        }
        Ok(n as u32)
    }
    fn range(&self, sub: u32, chan: u32, range: u32) -> Result<PhysRange, HwError> {
        // SAFETY: self.dev is an open handle; the returned pointer (or null) points into the
        // device's range table, valid while it is open; it is copied out at once.
        let r = unsafe { comedi_get_range(self.dev, sub, chan, range) };
        if r.is_null() {
            return Err(self.layout_err(format!("subdevice {sub} channel {chan} range {range}")));
        }
        // SAFETY: non-null, see above.
        let r = unsafe { &*r };
        Ok(PhysRange { min: r.min, max: r.max, unit: r.unit })
    }
    fn calibrated(&self, sub: u32, chan: u32, range: u32, dir: Direction) -> Option<Polynomial> {
        let d = if dir == Direction::ToPhysical { 0 } else { 1 };
        let mut p = ComediPolynomial { coefficients: [0.0; 4], expansion_origin: 0.0, order: 0 };
        // SAFETY: p is a valid out-pointer; self.cal (if non-null) is a parsed calibration
        // owned by self; self.dev is an open handle.
        let r = unsafe {
            if !self.cal.is_null() {
                comedi_get_softcal_converter(sub, chan, range, d, self.cal, &mut p)
            } else {
                comedi_get_hardcal_converter(self.dev, sub, chan, range, d, &mut p)
            }
        };
        (r == 0).then_some(Polynomial { coefficients: p.coefficients, origin: p.expansion_origin, order: p.order })
    }
    fn read(&mut self, sub: u32, chan: u32, range: u32, aref: Aref) -> Result<u32, HwError> {
        let mut v: c_uint = 0;
        // SAFETY: self.dev is an open handle; v is a valid out-pointer.
        let r = unsafe { comedi_data_read(self.dev, sub, chan, range, aref.code(), &mut v) };
        if r < 0 {
            return Err(HwError::Io { device: self.path.clone(), subdevice: sub, channel: chan, op: "read", why: last_error() });
        }
        Ok(v)
    }
    fn write(&mut self, sub: u32, chan: u32, range: u32, aref: Aref, code: u32) -> Result<(), HwError> {
        // SAFETY: self.dev is an open handle.
        let r = unsafe { comedi_data_write(self.dev, sub, chan, range, aref.code(), code) };
        if r < 0 {
            return Err(HwError::Io { device: self.path.clone(), subdevice: sub, channel: chan, op: "write", why: last_error() });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_device_is_a_clear_error() {
        let e = ComediDevice::open("/dev/comedi-does-not-exist", None).err().expect("must fail").to_string();
        assert!(e.contains("/dev/comedi-does-not-exist") && e.contains("no such device file"), "{e}");
    }
}
