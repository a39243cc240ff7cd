//! Reference displacements r(t), per channel. Pure functions of time (SI: seconds, metres).

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Metres per inch.
pub const INCH: f64 = 0.0254;

/// A reference displacement. Every variant is evaluated by [`Reference::value`] without
/// allocation; a `Table` holds its samples (loaded once, e.g. from a CSV file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)] // variant fields are described on the variants
pub enum Reference {
    /// A constant.
    Constant { value: f64 },
    /// Piecewise-constant steps: `values[k]` holds from `times[k]` until `times[k+1]`;
    /// `values[0]` also holds before `times[0]`.
    Steps { times: Vec<f64>, values: Vec<f64> },
    /// `offset + amplitude * sin(2 pi f t + phase)`.
    Sine { offset: f64, amplitude: f64, freq_hz: f64, phase_rad: f64 },
    /// The paper's Eq. 27, in inches, scaled to metres:
    /// `0.25 + 0.15 (sin(2 pi (f/sqrt 10) t - pi/2) + cos(2 pi f t - pi))/2`.
    Eq27 { freq_hz: f64 },
    /// Linear chirp `offset + amplitude * sin(phi(t))`, frequency from `f0_hz` to `f1_hz` over
    /// `duration_s`, then held at `f1_hz`.
    Chirp { offset: f64, amplitude: f64, f0_hz: f64, f1_hz: f64, duration_s: f64 },
    /// Linear interpolation in a table of `(t, r)` samples sorted by time, held at the ends.
    Table { t: Vec<f64>, r: Vec<f64> },
    /// A travelling wave across channels: channel `c` gets
    /// `offset + amplitude * sin(2 pi f t - c * phase_step_rad)`.
    Wave { offset: f64, amplitude: f64, freq_hz: f64, phase_step_rad: f64 },
    /// `base`, with channels held at a constant (an operator's command): channel `c` holds
    /// `hold[c - first]` where that is a number, and follows `base` where it is NaN (or
    /// outside the list). Changing a hold is an assignment: no allocation.
    Held { base: Box<Reference>, first: usize, hold: Vec<f64> },
}

/// A reference that cannot be tracked as given.
#[derive(Debug, Clone, PartialEq)]
pub enum ReferenceError {
    /// A value is NaN or infinite (`index` for lists and table rows).
    NotFinite {
        /// Which value.
        name: &'static str,
        /// Its position, where it is one of many.
        index: Option<usize>,
    },
    /// A frequency or duration that must be positive.
    NotPositive {
        /// Which.
        name: &'static str,
    },
    /// Lists of different lengths, or empty.
    Lengths {
        /// What must match.
        what: &'static str,
    },
    /// Times going backwards at `index`.
    NotSorted {
        /// Which list.
        name: &'static str,
        /// Where.
        index: usize,
    },
    /// A CSV line that is not `time,value`.
    CsvLine {
        /// 1-based line.
        line: usize,
        /// The line, when it had two fields that are not numbers.
        text: Option<String>,
    },
}

impl core::fmt::Display for ReferenceError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ReferenceError::NotFinite { name, index: Some(i) } => write!(f, "{name}[{i}] is not finite"),
            ReferenceError::NotFinite { name, index: None } => write!(f, "{name} is not finite"),
            ReferenceError::NotPositive { name } => write!(f, "{name} must be a positive number"),
            ReferenceError::Lengths { what } => write!(f, "{what}, at least one"),
            ReferenceError::NotSorted { name, index } => write!(f, "{name} must be non-decreasing (at {index})"),
            ReferenceError::CsvLine { line, text: None } => write!(f, "line {line}: expected `time,value`"),
            ReferenceError::CsvLine { line, text: Some(t) } => write!(f, "line {line}: `{t}` is not two numbers"),
        }
    }
}

impl std::error::Error for ReferenceError {}

impl Reference {
    /// The reference of `channel` at time `t`.
    pub fn value(&self, t: f64, channel: usize) -> f64 {
        match self {
            Reference::Constant { value } => *value,
            Reference::Steps { times, values } => {
                let k = times.partition_point(|&x| x <= t);
                values[k.saturating_sub(1).min(values.len() - 1)]
            }
            Reference::Sine { offset, amplitude, freq_hz, phase_rad } => offset + amplitude * (2.0 * PI * freq_hz * t + phase_rad).sin(),
            Reference::Eq27 { freq_hz } => {
                let f = *freq_hz;
                INCH * (0.25 + 0.15 * ((2.0 * PI * (f / 10f64.sqrt()) * t - PI / 2.0).sin() + (2.0 * PI * f * t - PI).cos()) / 2.0)
            }
            Reference::Chirp { offset, amplitude, f0_hz, f1_hz, duration_s } => {
                let phase = if t <= *duration_s {
                    2.0 * PI * (f0_hz * t + 0.5 * (f1_hz - f0_hz) / duration_s * t * t)
                } else {
                    2.0 * PI * (f0_hz * duration_s + 0.5 * (f1_hz - f0_hz) * duration_s + f1_hz * (t - duration_s))
                };
                offset + amplitude * phase.sin()
            }
            Reference::Table { t: ts, r } => {
                let k = ts.partition_point(|&x| x <= t);
                if k == 0 {
                    r[0]
                } else if k >= ts.len() {
                    r[r.len() - 1]
                } else {
                    let (t0, t1) = (ts[k - 1], ts[k]);
                    let w = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
                    r[k - 1] + w * (r[k] - r[k - 1])
                }
            }
            Reference::Wave { offset, amplitude, freq_hz, phase_step_rad } => {
                offset + amplitude * (2.0 * PI * freq_hz * t - channel as f64 * phase_step_rad).sin()
            }
            Reference::Held { base, first, hold } => match hold.get(channel.wrapping_sub(*first)) {
                Some(h) if h.is_finite() => *h,
                _ => base.value(t, channel),
            },
        }
    }

    /// `self` with room to hold channels `first..first + n` (none held yet).
    pub fn holdable(self, first: usize, n: usize) -> Reference {
        Reference::Held { base: Box::new(self), first, hold: vec![f64::NAN; n] }
    }

    /// Hold channel `channel` at `value` (None: follow the base again). Returns whether the
    /// reference has room for that channel ([`Reference::holdable`]) and the value is finite.
    pub fn set_hold(&mut self, channel: usize, value: Option<f64>) -> bool {
        let Reference::Held { first, hold, .. } = self else { return false };
        let Some(slot) = hold.get_mut(channel.wrapping_sub(*first)) else { return false };
        match value {
            Some(v) if v.is_finite() => *slot = v,
            Some(_) => return false,
            None => *slot = f64::NAN,
        }
        true
    }

    /// Whether any channel is held.
    pub fn any_held(&self) -> bool {
        matches!(self, Reference::Held { hold, .. } if hold.iter().any(|h| h.is_finite()))
    }

    /// Whether every channel gets the same value (all but the travelling wave).
    pub fn same_for_every_channel(&self) -> bool {
        match self {
            Reference::Wave { .. } => false,
            Reference::Held { base, hold, .. } => base.same_for_every_channel() && hold.iter().all(|h| !h.is_finite()),
            _ => true,
        }
    }

    /// Principal frequency (Hz) at which amplitude ratio and phase lag are scored, and any
    /// further component frequencies that must be fitted alongside it.
    pub fn fundamental(&self) -> Option<(f64, Option<f64>)> {
        match self {
            Reference::Sine { freq_hz, .. } | Reference::Wave { freq_hz, .. } => Some((*freq_hz, None)),
            // Eq. 27 has two incommensurate components; its named frequency f is the faster,
            // the one the paper scores its phase lag at.
            Reference::Eq27 { freq_hz } => Some((*freq_hz, Some(freq_hz / 10f64.sqrt()))),
            Reference::Held { base, .. } => base.fundamental(),
            _ => None,
        }
    }

    /// Check the reference for use: finite numbers, sorted tables, matching lengths.
    pub fn validate(&self) -> Result<(), ReferenceError> {
        use ReferenceError as E;
        let fin = |name: &'static str, index: Option<usize>, v: f64| if v.is_finite() { Ok(()) } else { Err(E::NotFinite { name, index }) };
        let positive = |name: &'static str, v: f64| if v.is_finite() && v > 0.0 { Ok(()) } else { Err(E::NotPositive { name }) };
        match self {
            Reference::Constant { value } => fin("value", None, *value),
            Reference::Steps { times, values } => {
                if values.is_empty() || times.len() != values.len() {
                    return Err(E::Lengths { what: "steps need equally many `times` and `values`" });
                }
                for (k, (t, v)) in times.iter().zip(values).enumerate() {
                    fin("times", Some(k), *t)?;
                    fin("values", Some(k), *v)?;
                }
                match times.windows(2).position(|w| w[1] < w[0]) {
                    Some(k) => Err(E::NotSorted { name: "times", index: k + 1 }),
                    None => Ok(()),
                }
            }
            Reference::Sine { offset, amplitude, freq_hz, phase_rad } => {
                fin("offset", None, *offset)?;
                fin("amplitude", None, *amplitude)?;
                fin("phase", None, *phase_rad)?;
                positive("freq", *freq_hz)
            }
            Reference::Eq27 { freq_hz } => positive("freq", *freq_hz),
            Reference::Chirp { offset, amplitude, f0_hz, f1_hz, duration_s } => {
                fin("offset", None, *offset)?;
                fin("amplitude", None, *amplitude)?;
                positive("f0", *f0_hz)?;
                positive("f1", *f1_hz)?;
                positive("duration", *duration_s)
            }
            Reference::Table { t, r } => {
                if t.is_empty() || t.len() != r.len() {
                    return Err(E::Lengths { what: "a table needs equally many times and values" });
                }
                for (k, (a, b)) in t.iter().zip(r).enumerate() {
                    fin("row time", Some(k + 1), *a)?;
                    fin("row value", Some(k + 1), *b)?;
                }
                match t.windows(2).position(|w| w[1] < w[0]) {
                    Some(k) => Err(E::NotSorted { name: "table times (row)", index: k + 2 }),
                    None => Ok(()),
                }
            }
            Reference::Wave { offset, amplitude, freq_hz, phase_step_rad } => {
                fin("offset", None, *offset)?;
                fin("amplitude", None, *amplitude)?;
                fin("phase_step", None, *phase_step_rad)?;
                positive("freq", *freq_hz)
            }
            Reference::Held { base, .. } => base.validate(),
        }
    }

    /// Parse a CSV table of `time_s,value_m` rows (a header line, blank lines and `#` comments
    /// are skipped). Errors name the line.
    pub fn table_from_csv(text: &str) -> Result<Reference, ReferenceError> {
        let mut t = Vec::new();
        let mut r = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut it = line.split([',', ';', '\t', ' ']).filter(|s| !s.is_empty());
            let (a, b) = match (it.next(), it.next()) {
                (Some(a), Some(b)) => (a, b),
                _ => return Err(ReferenceError::CsvLine { line: n + 1, text: None }),
            };
            match (a.parse::<f64>(), b.parse::<f64>()) {
                (Ok(a), Ok(b)) => {
                    t.push(a);
                    r.push(b);
                }
                _ if t.is_empty() && n == 0 => continue, // header
                _ => return Err(ReferenceError::CsvLine { line: n + 1, text: Some(line.to_string()) }),
            }
        }
        let tab = Reference::Table { t, r };
        tab.validate()?;
        Ok(tab)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq27_spans_the_papers_range() {
        let r = Reference::Eq27 { freq_hz: 2.0 };
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for k in 0..200_000 {
            let v = r.value(k as f64 * 1e-3, 0) / INCH;
            lo = lo.min(v);
            hi = hi.max(v);
        }
        assert!((lo - 0.10).abs() < 1e-3 && (hi - 0.40).abs() < 1e-3, "{lo} {hi}");
        // at t = 0: 0.25 + 0.15*(-1 + -1)/2 = 0.10 in
        assert!((r.value(0.0, 0) / INCH - 0.10).abs() < 1e-12);
    }

    #[test]
    fn a_held_channel_holds_and_the_others_follow_the_base() {
        let base = Reference::Wave { offset: 0.006, amplitude: 0.002, freq_hz: 1.0, phase_step_rad: 0.5 };
        let mut r = base.clone().holdable(8, 4);
        assert!(!r.any_held());
        for (t, ch) in [(0.1, 8), (0.37, 9), (1.2, 11)] {
            assert_eq!(r.value(t, ch).to_bits(), base.value(t, ch).to_bits());
        }
        assert!(r.set_hold(9, Some(0.004)));
        assert!(r.any_held() && !r.same_for_every_channel());
        assert_eq!(r.value(0.37, 9), 0.004);
        assert_eq!(r.value(0.37, 10), base.value(0.37, 10));
        // outside its channels, and a value that is not a number, are refused
        assert!(!r.set_hold(12, Some(0.004)));
        assert!(!r.set_hold(7, Some(0.004)));
        assert!(!r.set_hold(10, Some(f64::NAN)));
        assert!(!base.clone().set_hold(9, Some(0.004)));
        assert!(r.set_hold(9, None));
        assert!(!r.any_held());
        assert_eq!(r.value(0.37, 9), base.value(0.37, 9));
        assert_eq!(r.fundamental(), base.fundamental());
    }

    #[test]
    fn steps_hold_and_switch() {
        let r = Reference::Steps { times: vec![0.0, 1.0, 2.0], values: vec![1.0, 2.0, 3.0] };
        assert_eq!(r.value(-1.0, 0), 1.0);
        assert_eq!(r.value(0.5, 0), 1.0);
        assert_eq!(r.value(1.0, 0), 2.0);
        assert_eq!(r.value(9.0, 0), 3.0);
    }

    #[test]
    fn wave_steps_phase_per_channel() {
        let r = Reference::Wave { offset: 0.0, amplitude: 1.0, freq_hz: 1.0, phase_step_rad: PI / 2.0 };
        assert!((r.value(0.0, 1) - (-1.0)).abs() < 1e-12);
        assert!((r.value(0.25, 1) - 0.0).abs() < 1e-12);
    }

    #[test]
    fn chirp_is_continuous_at_its_end() {
        let r = Reference::Chirp { offset: 0.0, amplitude: 1.0, f0_hz: 0.5, f1_hz: 4.0, duration_s: 10.0 };
        assert!((r.value(10.0 - 1e-9, 0) - r.value(10.0 + 1e-9, 0)).abs() < 1e-6);
    }

    #[test]
    fn csv_table_parses_and_reports_bad_lines() {
        let r = Reference::table_from_csv("t,r\n0,0.001\n1,0.003\n").unwrap();
        assert!((r.value(0.5, 0) - 0.002).abs() < 1e-15);
        let e = Reference::table_from_csv("0,1\n1,x\n").unwrap_err();
        assert_eq!(e, ReferenceError::CsvLine { line: 2, text: Some("1,x".into()) });
        assert!(e.to_string().contains("line 2"), "{e}");
        let e = Reference::table_from_csv("0,1\n2,1\n1,1\n").unwrap_err();
        assert_eq!(e, ReferenceError::NotSorted { name: "table times (row)", index: 3 });
        assert!(e.to_string().contains("at 3"), "{e}");
    }
}
