//! Tracking scores of a recorded run: RMS error as % of the reference's peak-to-peak, and
//! amplitude ratio and phase lag at the reference's fundamental (least-squares fit of the
//! reference's own frequency components, so the two components of Eq. 27 do not leak into
//! each other).

/// RMS of `y - r` as a percentage of the peak-to-peak of `r`.
pub fn rms_error_pct_pp(r: &[f64], y: &[f64]) -> f64 {
    if r.is_empty() {
        return f64::NAN;
    }
    let (lo, hi) = r.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let ms = r.iter().zip(y).map(|(a, b)| (b - a) * (b - a)).sum::<f64>() / r.len() as f64;
    100.0 * ms.sqrt() / (hi - lo)
}

/// Least-squares fit of `x(t) = c + sum_k (a_k cos(w_k t) + b_k sin(w_k t))` for up to two
/// frequencies; returns `(amplitude, phase)` of each component, with
/// `a cos + b sin = A sin(w t + phase)`.
pub fn fit_harmonics(t: &[f64], x: &[f64], freqs: &[f64]) -> [(f64, f64); 2] {
    assert!(!freqs.is_empty() && freqs.len() <= 2);
    let m = 1 + 2 * freqs.len();
    let mut ata = [[0.0f64; 5]; 5];
    let mut atb = [0.0f64; 5];
    let mut row = [0.0f64; 5];
    for (&ti, &xi) in t.iter().zip(x) {
        row[0] = 1.0;
        for (k, f) in freqs.iter().enumerate() {
            let w = 2.0 * std::f64::consts::PI * f * ti;
            row[1 + 2 * k] = w.cos();
            row[2 + 2 * k] = w.sin();
        }
        for i in 0..m {
            atb[i] += row[i] * xi;
            for j in 0..m {
                ata[i][j] += row[i] * row[j];
            }
        }
    }
    let sol = solve(&mut ata, &mut atb, m);
    let mut out = [(0.0, 0.0); 2];
    for k in 0..freqs.len() {
        let (a, b) = (sol[1 + 2 * k], sol[2 + 2 * k]);
        out[k] = ((a * a + b * b).sqrt(), a.atan2(b));
    }
    out
}

fn solve(a: &mut [[f64; 5]; 5], b: &mut [f64; 5], m: usize) -> [f64; 5] {
    for c in 0..m {
        let piv = (c..m).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs())).unwrap();
        a.swap(c, piv);
        b.swap(c, piv);
        let d = a[c][c];
        if d.abs() < 1e-300 {
            continue;
        }
        for r in 0..m {
            if r != c {
                let pivot_row = a[c];
                let f = a[r][c] / d;
                for (x, p) in a[r][c..m].iter_mut().zip(&pivot_row[c..m]) {
                    *x -= f * p;
                }
                b[r] -= f * b[c];
            }
        }
    }
    let mut x = [0.0; 5];
    for i in 0..m {
        x[i] = if a[i][i].abs() < 1e-300 { 0.0 } else { b[i] / a[i][i] };
    }
    x
}

/// Amplitude ratio `|Y|/|R|` and phase lag (degrees, positive when `y` lags `r`, wrapped to
/// (-180, 180]) at `freq`, fitting `other` alongside when the reference has a second component.
pub fn amplitude_phase(t: &[f64], r: &[f64], y: &[f64], freq: f64, other: Option<f64>) -> (f64, f64) {
    let fr: &[f64] = &[freq, other.unwrap_or(0.0)];
    let fr = if other.is_some() { fr } else { &fr[..1] };
    let hr = fit_harmonics(t, r, fr)[0];
    let hy = fit_harmonics(t, y, fr)[0];
    let mut lag = (hr.1 - hy.1).to_degrees();
    while lag > 180.0 {
        lag -= 360.0;
    }
    while lag <= -180.0 {
        lag += 360.0;
    }
    (hy.0 / hr.0, lag)
}

/// Streaming version of the scores: O(1) memory per channel, no allocation per sample, so
/// the pipeline's controllers and the in-process simulation compute the same figures.
#[derive(Debug, Clone, Copy)]
pub struct StreamScore {
    freqs: [f64; 2],
    nf: usize,
    n: u64,
    sum_e2: f64,
    r_min: f64,
    r_max: f64,
    ata: [[f64; 5]; 5],
    atr: [f64; 5],
    aty: [f64; 5],
}

impl StreamScore {
    /// A scorer; `fundamental` and `other` as from [`crate::Reference::fundamental`].
    pub fn new(fundamental: Option<(f64, Option<f64>)>) -> Self {
        let (freqs, nf) = match fundamental {
            Some((f, Some(g))) => ([f, g], 2),
            Some((f, None)) => ([f, 0.0], 1),
            None => ([0.0, 0.0], 0),
        };
        StreamScore { freqs, nf, n: 0, sum_e2: 0.0, r_min: f64::MAX, r_max: f64::MIN, ata: [[0.0; 5]; 5], atr: [0.0; 5], aty: [0.0; 5] }
    }

    /// Add a sample at time `t`.
    #[inline]
    pub fn add(&mut self, t: f64, r: f64, y: f64) {
        self.n += 1;
        self.sum_e2 += (y - r) * (y - r);
        self.r_min = self.r_min.min(r);
        self.r_max = self.r_max.max(r);
        if self.nf == 0 {
            return;
        }
        let m = 1 + 2 * self.nf;
        let mut row = [0.0f64; 5];
        row[0] = 1.0;
        for k in 0..self.nf {
            let w = 2.0 * std::f64::consts::PI * self.freqs[k] * t;
            row[1 + 2 * k] = w.cos();
            row[2 + 2 * k] = w.sin();
        }
        for i in 0..m {
            self.atr[i] += row[i] * r;
            self.aty[i] += row[i] * y;
            for j in 0..m {
                self.ata[i][j] += row[i] * row[j];
            }
        }
    }

    /// Samples added.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// RMS error as % of the reference's peak-to-peak.
    pub fn rms_error_pct_pp(&self) -> f64 {
        if self.n == 0 {
            return f64::NAN;
        }
        100.0 * (self.sum_e2 / self.n as f64).sqrt() / (self.r_max - self.r_min)
    }

    /// Amplitude ratio and phase lag (deg) at the fundamental, if the reference is periodic
    /// and enough samples were seen.
    pub fn amplitude_phase(&self) -> Option<(f64, f64)> {
        if self.nf == 0 || self.n < 10 {
            return None;
        }
        let m = 1 + 2 * self.nf;
        let (mut a1, mut b1) = (self.ata, self.atr);
        let sr = solve(&mut a1, &mut b1, m);
        let (mut a2, mut b2) = (self.ata, self.aty);
        let sy = solve(&mut a2, &mut b2, m);
        let amp = |s: &[f64; 5]| ((s[1] * s[1] + s[2] * s[2]).sqrt(), s[1].atan2(s[2]));
        let (ar, pr) = amp(&sr);
        let (ay, py) = amp(&sy);
        let mut lag = (pr - py).to_degrees();
        while lag > 180.0 {
            lag -= 360.0;
        }
        while lag <= -180.0 {
            lag += 360.0;
        }
        Some((ay / ar, lag))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn streaming_and_batch_scores_agree() {
        let t: Vec<f64> = (0..5000).map(|k| k as f64 * 2e-3).collect();
        let r: Vec<f64> = t.iter().map(|&t| (2.0 * PI * 2.0 * t).sin() + 0.5 * (2.0 * PI * 0.63 * t).cos()).collect();
        let y: Vec<f64> = t.iter().map(|&t| 0.1 + 1.2 * (2.0 * PI * 2.0 * t - 0.3).sin() + 0.4 * (2.0 * PI * 0.63 * t).cos()).collect();
        let mut s = StreamScore::new(Some((2.0, Some(0.63))));
        for i in 0..t.len() {
            s.add(t[i], r[i], y[i]);
        }
        let (a, p) = amplitude_phase(&t, &r, &y, 2.0, Some(0.63));
        let (a2, p2) = s.amplitude_phase().unwrap();
        assert!((a - a2).abs() < 1e-9 && (p - p2).abs() < 1e-7);
        assert!((rms_error_pct_pp(&r, &y) - s.rms_error_pct_pp()).abs() < 1e-9);
    }

    #[test]
    fn recovers_a_known_lag_and_ratio_with_a_second_component() {
        let t: Vec<f64> = (0..20_000).map(|k| k as f64 * 1e-3).collect();
        let (f, g) = (2.0, 2.0 / 10f64.sqrt());
        let r: Vec<f64> = t.iter().map(|&t| (2.0 * PI * f * t).sin() + 0.7 * (2.0 * PI * g * t).cos()).collect();
        let y: Vec<f64> =
            t.iter().map(|&t| 0.5 + 1.3 * (2.0 * PI * f * t - 20f64.to_radians()).sin() + 0.2 * (2.0 * PI * g * t).sin()).collect();
        let (ratio, lag) = amplitude_phase(&t, &r, &y, f, Some(g));
        assert!((ratio - 1.3).abs() < 1e-6, "{ratio}");
        assert!((lag - 20.0).abs() < 1e-6, "{lag}");
    }

    #[test]
    fn rms_of_a_constant_offset() {
        let r = [0.0, 1.0, 0.0, 1.0];
        let y = [0.1, 1.1, 0.1, 1.1];
        assert!((rms_error_pct_pp(&r, &y) - 10.0).abs() < 1e-9);
    }
}
