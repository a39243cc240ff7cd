//! `smactl kp eval` and `smactl kp fit`: evaluate a saved KP model on an input sequence, and
//! fit non-negative weights to a recorded (input, output) sequence.

use sma_law::kp::{KpModel, OperatorRange};
use sma_law::model_file::ModelFile;

/// Evaluate `model` on `inputs`, starting from the memory of a wire far below s_min.
pub fn eval(model: &ModelFile, inputs: &[f64]) -> Result<Vec<f64>, String> {
    let mut m = model.to_model().map_err(|e| e.to_string())?;
    m.reset_memory();
    Ok(inputs.iter().map(|&t| m.update(t)).collect())
}

/// Parse one number per line (blank lines and `#` comments skipped); errors name the line.
pub fn parse_column(text: &str, what: &str) -> Result<Vec<f64>, String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let v: f64 = l.parse().map_err(|_| format!("{what}: line {}: `{l}` is not a number", n + 1))?;
        if !v.is_finite() {
            return Err(format!("{what}: line {}: `{l}` is not a finite number", n + 1));
        }
        out.push(v);
    }
    Ok(out)
}

/// Settings of a fit.
#[derive(Debug, Clone, Copy)]
pub struct FitSettings {
    /// Input range.
    pub s_min: f64,
    /// Input range.
    pub s_max: f64,
    /// Grid size.
    pub k: usize,
    /// Operator range.
    pub range: OperatorRange,
    /// Fixed bias (not fitted).
    pub bias: f64,
    /// Coordinate-descent sweeps.
    pub sweeps: usize,
}

impl Default for FitSettings {
    fn default() -> Self {
        FitSettings { s_min: -10.0, s_max: 60.0, k: 13, range: OperatorRange::Unit, bias: 0.0, sweeps: 2000 }
    }
}

/// Result of a fit.
#[derive(Debug, Clone)]
pub struct Fit {
    /// The model.
    pub model: ModelFile,
    /// RMS residual over the samples.
    pub rms_residual: f64,
    /// Samples used.
    pub samples: usize,
}

/// Fit non-negative weights so that the model driven by `inputs` (from far below s_min)
/// reproduces `outputs` in the least-squares sense.
pub fn fit(inputs: &[f64], outputs: &[f64], s: FitSettings) -> Result<Fit, String> {
    if inputs.len() != outputs.len() {
        return Err(format!("{} inputs but {} outputs", inputs.len(), outputs.len()));
    }
    if inputs.len() < 2 {
        return Err("need at least two samples".into());
    }
    let mut m = KpModel::uniform(s.s_min, s.s_max, s.k, s.range, 0.0).map_err(|e| e.to_string())?;
    let n = m.n();
    let mut g = vec![0.0; n * n];
    let mut b = vec![0.0; n];
    let mut f = vec![0.0; n];
    let mut yy = 0.0;
    for (&t, &y) in inputs.iter().zip(outputs) {
        m.update(t);
        m.regressor(&mut f);
        let target = y - s.bias;
        yy += target * target;
        for i in 0..n {
            if f[i] == 0.0 {
                continue;
            }
            b[i] += f[i] * target;
            for j in 0..n {
                g[i * n + j] += f[i] * f[j];
            }
        }
    }
    // projected coordinate descent on 1/2 th' G th - b' th, th >= 0
    let mut th = vec![0.0; n];
    for _ in 0..s.sweeps {
        let mut change = 0.0f64;
        for i in 0..n {
            let gii = g[i * n + i];
            if gii <= 0.0 {
                continue;
            }
            let grad: f64 = (0..n).map(|j| g[i * n + j] * th[j]).sum::<f64>() - b[i];
            let new = (th[i] - grad / gii).max(0.0);
            change = change.max((new - th[i]).abs());
            th[i] = new;
        }
        if change < 1e-15 {
            break;
        }
    }
    // residual: y'y - 2 b'th + th'G th
    let mut q = 0.0;
    for i in 0..n {
        for j in 0..n {
            q += th[i] * g[i * n + j] * th[j];
        }
    }
    let bt: f64 = b.iter().zip(&th).map(|(a, c)| a * c).sum();
    let rss = (yy - 2.0 * bt + q).max(0.0);
    Ok(Fit {
        model: ModelFile { s_min: s.s_min, s_max: s.s_max, k: s.k, operator_range: s.range, bias: s.bias, weights: th },
        rms_residual: (rss / inputs.len() as f64).sqrt(),
        samples: inputs.len(),
    })
}

/// Read the (input, output) columns of a trace CSV written by `smactl sim --trace`.
pub fn columns_from_trace(text: &str, channel: usize, input: &str, output: &str) -> Result<(Vec<f64>, Vec<f64>), String> {
    let mut lines = text.lines();
    let header = lines.next().ok_or("empty trace")?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |name: &str| {
        cols.iter().position(|c| *c == name).ok_or_else(|| format!("the trace has no column `{name}` (it has {})", cols.join(", ")))
    };
    let (ci, co) = (find(input)?, find(output)?);
    let cc = find("ch")?;
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for (n, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        let get = |k: usize| -> Result<f64, String> {
            f.get(k).and_then(|s| s.trim().parse().ok()).ok_or_else(|| format!("trace line {}: bad or missing field {}", n + 2, k + 1))
        };
        if get(cc)? as usize != channel {
            continue;
        }
        a.push(get(ci)?);
        b.push(get(co)?);
    }
    if a.is_empty() {
        return Err(format!("the trace has no rows for channel {channel}"));
    }
    Ok((a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_recovers_a_known_model() {
        let k = 7;
        let n = k * (k + 1) / 2;
        let truth: Vec<f64> = (0..n).map(|i| if i % 3 == 0 { 0.0 } else { 0.5 + (i % 5) as f64 * 0.1 }).collect();
        let mf = ModelFile { s_min: -10.0, s_max: 60.0, k, operator_range: OperatorRange::Unit, bias: 0.0, weights: truth.clone() };
        // rich input: decaying oscillation with many reversals
        let inputs: Vec<f64> = (0..20_000)
            .map(|i| {
                let t = i as f64 * 0.001;
                25.0 + 35.0 * (-t / 12.0).exp() * (2.0 * std::f64::consts::PI * 0.7 * t).sin() + 10.0 * (t * 0.31).sin()
            })
            .collect();
        let outputs = eval(&mf, &inputs).unwrap();
        let f = fit(&inputs, &outputs, FitSettings { k, sweeps: 20_000, ..FitSettings::default() }).unwrap();
        assert!(f.rms_residual < 1e-6, "residual {}", f.rms_residual);
        let again = eval(&f.model, &inputs).unwrap();
        let worst = again.iter().zip(&outputs).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-4, "worst {worst}");
        assert!(f.model.weights.iter().all(|w| *w >= 0.0));
    }

    #[test]
    fn eval_starts_far_below_s_min() {
        let mf = ModelFile {
            s_min: 0.0,
            s_max: 20.0,
            k: 3,
            operator_range: OperatorRange::Unit,
            bias: 0.0,
            weights: vec![0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        };
        let out = eval(&mf, &[5.0, 15.0, 20.0, 12.0, 4.0]).unwrap();
        assert_eq!(out, vec![0.0, 0.5, 1.0, 1.0, 0.4]);
    }

    #[test]
    fn parse_column_names_the_bad_line() {
        let e = parse_column("1\n2\nx\n", "T.txt").unwrap_err();
        assert!(e.contains("line 3"), "{e}");
    }
}
