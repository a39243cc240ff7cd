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
                let f = a[r][c] / d;
                for k in c..m {
                    a[r][k] -= f * a[c][k];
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn recovers_a_known_lag_and_ratio_with_a_second_component() {
        let t: Vec<f64> = (0..20_000).map(|k| k as f64 * 1e-3).collect();
        let (f, g) = (2.0, 2.0 / 10f64.sqrt());
        let r: Vec<f64> = t.iter().map(|&t| (2.0 * PI * f * t).sin() + 0.7 * (2.0 * PI * g * t).cos()).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&t| 0.5 + 1.3 * (2.0 * PI * f * t - 20f64.to_radians()).sin() + 0.2 * (2.0 * PI * g * t).sin())
            .collect();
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
