//! One channel-tick of the controller (K = 13: inverse, law, observer, model output,
//! adaptation), exact inverse vs. a bisection-inverse baseline, and the default controller
//! (the paper's law plus `sma_law::comp::Compensation::product`), in the same run.
//! `cargo bench -p sma-law --bench tick`

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use sma_law::{ChannelController, Compensation, LawParams, Reference};

fn warmed() -> (ChannelController, Reference) {
    warmed_with(Compensation::off())
}

fn warmed_with(comp: Compensation) -> (ChannelController, Reference) {
    let p = LawParams { dt: 1e-3, comp, ..LawParams::default() };
    let mut c = ChannelController::new(p).unwrap();
    let r = Reference::Eq27 { freq_hz: 2.0 };
    // a plausible measurement: the model's own prediction, slightly off
    for k in 0..5000 {
        let y = c.y_hat() * 1.1;
        c.step(y, r.value(k as f64 * 1e-3, 0));
    }
    (c, r)
}

fn bench(cr: &mut Criterion) {
    let mut g = cr.benchmark_group("channel_tick_k13");
    let (mut c, r) = warmed();
    let mut k = 5000u64;
    g.bench_function("exact_inverse", |b| {
        b.iter(|| {
            k += 1;
            let y = c.y_hat() * 1.1;
            black_box(c.step(black_box(y), r.value(k as f64 * 1e-3, 0)))
        })
    });
    let (mut c, r) = warmed();
    let mut k = 5000u64;
    g.bench_function("bisection_inverse_52", |b| {
        b.iter(|| {
            k += 1;
            let y = c.y_hat() * 1.1;
            black_box(c.step_bisection_baseline(black_box(y), r.value(k as f64 * 1e-3, 0), 52))
        })
    });
    let (mut c, r) = warmed_with(Compensation::product());
    let mut k = 5000u64;
    g.bench_function("default_controller", |b| {
        b.iter(|| {
            k += 1;
            let y = c.y_hat() * 1.1;
            black_box(c.tick(black_box(y), 12.0, &r, k as f64 * 1e-3, 0))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
