//! Recorder throughput: messages per second written (compressed, into a file) at zstd's
//! level 1, the baseline, and the fast levels, on the pipeline's five full-rate topics at
//! 64 channels. At 10 kHz x 64 the logger needs 50 000 messages/s.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::collections::BTreeMap;

#[path = "../tests/synth/mod.rs"]
mod synth;

/// Ticks per iteration (five messages each, about 43 KB per tick of message data).
const TICKS: u64 = 2000;

fn write_at(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("rec-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut traffic = synth::Traffic::new(11, 10_000.0);
    let ticks: Vec<synth::Tick> = (0..TICKS)
        .map(|k| {
            let t = traffic.tick(k);
            synth::Tick { daq: t.daq, cmd: t.cmd, state: t.state, sup: t.sup, dac: t.dac }
        })
        .collect();
    let mut g = c.benchmark_group("recorder");
    g.throughput(Throughput::Elements(5 * TICKS));
    g.sample_size(20);
    for level in [1, -1, -3, -5] {
        let p = dir.join(format!("b{level}.mcap"));
        g.bench_function(format!("zstd {level}"), |b| {
            b.iter(|| {
                let mut r = sma_recorder::Recorder::create_with(&p, BTreeMap::new(), level).unwrap();
                let topics = synth::Topics::add(&mut r);
                for t in &ticks {
                    topics.write(&mut r, t);
                }
                r.finish().unwrap();
            })
        });
        let len = std::fs::metadata(&p).unwrap().len();
        let raw = TICKS as usize * tick_bytes();
        eprintln!("zstd {level}: ratio {:.2}", raw as f64 / len as f64);
    }
    g.finish();
    std::fs::remove_dir_all(&dir).unwrap();
}

fn tick_bytes() -> usize {
    use sma_wire::*;
    use std::mem::size_of;
    size_of::<DaqFrame>() + size_of::<SupplyCmd>() + size_of::<CtrlState>() + size_of::<SupplyState>() + size_of::<SimDac>()
}

criterion_group!(benches, write_at);
criterion_main!(benches);
