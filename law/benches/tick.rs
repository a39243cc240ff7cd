//! One channel-tick of the controller (K = 13: inverse, law, observer, model output,
//! adaptation), exact inverse vs. a bisection-inverse baseline, and the default controller
//! (the paper's law plus `sma_law::comp::Compensation::product`), in the same run; and both
//! laws on 64 channels at once (`sma_law::ControllerBank`, time per 64-channel tick: divide
//! by 64 for a channel-tick). `cargo bench -p sma-law --features bench --bench tick`

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use sma_law::{ChannelController, Compensation, ControllerBank, LawParams, Reference, TickOutput};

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

/// 64 channels warmed like [`warmed_with`]'s one, their cooling rates spread as a rig's
/// calibrated channels are.
fn warmed_bank(comp: Compensation) -> (ControllerBank, Reference) {
    let n = 64;
    let ctrls = (0..n)
        .map(|ch| {
            let mut p = LawParams { dt: 1e-3, comp, ..LawParams::default() };
            p.alpha *= 1.0 + 0.002 * ch as f64;
            ChannelController::new(p).unwrap()
        })
        .collect();
    let mut bank = ControllerBank::new(0, ctrls);
    let r = Reference::Eq27 { freq_hz: 2.0 };
    let mut out = vec![TickOutput::default(); n];
    let i = vec![12.0; n];
    let mut y = vec![0.0; n];
    for k in 0..5000 {
        for (c, y) in y.iter_mut().enumerate() {
            *y = bank.y_hat(c) * 1.1;
        }
        bank.tick(&y, &i, &r, k as f64 * 1e-3, &mut out);
    }
    (bank, r)
}

fn bench_bank(g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>, name: &str, comp: Compensation) {
    let (mut bank, r) = warmed_bank(comp);
    let n = bank.len();
    let mut out = vec![TickOutput::default(); n];
    let i = vec![12.0; n];
    let mut y = vec![0.0; n];
    let mut k = 5000u64;
    g.bench_function(name, |b| {
        b.iter(|| {
            k += 1;
            for (c, y) in y.iter_mut().enumerate() {
                *y = bank.y_hat(c) * 1.1;
            }
            bank.tick(black_box(&y), &i, &r, k as f64 * 1e-3, &mut out);
            black_box(&out);
        })
    });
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
    bench_bank(&mut g, "batched_paper_64", Compensation::off());
    bench_bank(&mut g, "batched_default_64", Compensation::product());
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
