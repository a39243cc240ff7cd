//! Wall time of each in-process tick (rig and controller of every channel), for telling a
//! stall of the machine from our own work: `cargo run --release -p smactl --features examples --example
//! tick_cost -- CONFIG.toml` prints the percentiles and the ten slowest ticks.

use std::time::Instant;
fn main() {
    let Some(path) = std::env::args().nth(1) else {
        eprintln!("usage: tick_cost CONFIG.toml");
        std::process::exit(2);
    };
    let cfg = sma_settings::Config::load(std::path::Path::new(&path)).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(2)
    });
    let mut lp = smactl::sim::Loop::new(&cfg).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(2)
    });
    let n = (cfg.run.duration_s * cfg.run.rate_hz) as usize;
    let mut ts = Vec::with_capacity(n);
    let mut sink = |_r: &smactl::sim::TraceRow| {};
    for k in 0..n {
        let t = Instant::now();
        lp.tick(&mut sink);
        ts.push((t.elapsed().as_secs_f64() * 1e6, k));
    }
    let mut s = ts.clone();
    s.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
    let q = |p: f64| s[((s.len() - 1) as f64 * p) as usize].0;
    println!("ticks {} p50 {:.0} p99 {:.0} p999 {:.0} max {:.0} us", n, q(0.5), q(0.99), q(0.999), q(1.0));
    for x in s.iter().rev().take(10) {
        println!("  {:.0} us at tick {}", x.0, x.1);
    }
}
