//! One 1 kHz tick of the simulated rig (five internal steps per wire, two state solves a
//! step) on 64 wires of the fish-wave rig (water 0.347 m/s, physics preset, per-wire
//! spread): driven through their transformation, which is where the solves iterate, and at
//! rest, where they do not. Time per 64-wire tick; divide by 64 for a wire-tick.
//! `cargo bench -p sma-plant --features bench --bench rig`

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use sma_plant::{Medium, Rig, RigParams, Sample, Spread, Variant};

const N: usize = 64;
/// Ticks of the current pattern (one period of its slowest component at 1 kHz).
const PATTERN: usize = 1000;

fn rig() -> Rig {
    let p = RigParams {
        medium: Medium::Water0347,
        variant: Variant::Physics,
        spread: Spread { enabled: true, ..Spread::default() },
        ..RigParams::default()
    };
    Rig::new(&p, N).unwrap()
}

/// Currents (A) per tick and wire that keep every wire moving through its transformation
/// band in water: a 1 Hz wave along the body with a faster ripple, as a controller's are.
fn pattern() -> Vec<[f64; N]> {
    (0..PATTERN)
        .map(|k| {
            let t = k as f64 * 1e-3;
            let mut row = [0.0; N];
            for (ch, i) in row.iter_mut().enumerate() {
                let wave = (std::f64::consts::TAU * t + 0.1 * ch as f64).sin();
                let ripple = (std::f64::consts::TAU * 7.0 * t).sin();
                *i = 20.0 + 8.0 * wave + 4.0 * ripple;
            }
            row
        })
        .collect()
}

fn tick(r: &mut Rig, currents: &[f64; N], out: &mut [Sample]) {
    for (ch, &i) in currents.iter().enumerate() {
        r.set_current(ch, i);
    }
    r.advance(1e-3);
    r.sample(out);
}

fn bench(cr: &mut Criterion) {
    let mut g = cr.benchmark_group("rig_tick_1khz");
    let currents = pattern();
    let mut out = vec![Sample::default(); N];
    g.bench_function("transforming_64", |b| {
        let mut r = rig();
        for row in currents.iter().cycle().take(3 * PATTERN) {
            tick(&mut r, row, &mut out);
        }
        let mut k = 0;
        b.iter(|| {
            tick(&mut r, &currents[k % PATTERN], &mut out);
            k += 1;
            black_box(&out);
        })
    });
    g.bench_function("resting_64", |b| {
        let mut r = rig();
        let zero = [0.0; N];
        b.iter(|| {
            tick(&mut r, &zero, &mut out);
            black_box(&out);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
