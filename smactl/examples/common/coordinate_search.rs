//! The coordinate search the floor examples share.

/// Lower `cost` over `x` in the box `[0, hi]` one coordinate at a time: each coordinate tries
/// a step up and a step down and keeps the first that lowers the cost; a pass without a gain
/// halves the step, from a quarter of `hi` until it falls to `min_frac` of `hi`. `best` is
/// the cost at the starting `x`; returns the cost at the `x` it leaves. It can stall where
/// no single coordinate helps, so what it finds bounds the optimum from above.
pub fn coordinate_search(x: &mut [f64], hi: f64, min_frac: f64, mut best: f64, mut cost: impl FnMut(&[f64]) -> f64) -> f64 {
    let mut step = 0.25 * hi;
    while step > min_frac * hi {
        let mut improved = false;
        for j in 0..x.len() {
            for s in [step, -step] {
                let old = x[j];
                x[j] = (old + s).clamp(0.0, hi);
                if x[j] == old {
                    continue;
                }
                let e = cost(x);
                if e < best {
                    best = e;
                    improved = true;
                    break;
                }
                x[j] = old;
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    best
}
