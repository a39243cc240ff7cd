//! The bench report as text and as a CCDF plot.

use super::*;

/// Print the report as a table.
pub fn print(r: &BenchReport) {
    println!(
        "smactl bench: {} channels at {} Hz, {} s per path{}, CPUs {:?}{}",
        r.channels,
        r.rate_hz,
        r.duration_s,
        if r.segments > 1 { format!(" (iceoryx2 and uds in {} alternating segments)", r.segments) } else { String::new() },
        r.cpus,
        {
            let mut s = String::new();
            if !r.daq_cpus.is_empty() && r.daq_cpus != r.cpus {
                s += &format!(", daq-proc on CPUs {:?}", r.daq_cpus);
            }
            if !r.rig_helper_cpus.is_empty() {
                s += &format!(" (half the rig's wires on a helper thread on CPUs {:?})", r.rig_helper_cpus);
            }
            if r.shards > 1 || r.ctrl_cpus.iter().any(|c| *c != r.cpus) {
                let c: Vec<String> = r.ctrl_cpus.iter().map(|c| format!("{c:?}")).collect();
                s += &format!(", {} controller instance(s) on CPUs {}", r.shards, c.join(" "));
            }
            s
        }
    );
    println!("machine: {}", r.machine);
    println!(
        "{:<16} {:>8} {:>9} {:>9} {:>9} {:>10} {:>9} {:>8} {:>6}",
        "path", "samples", "p50 us", "p99 us", "p99.9 us", "p99.99 us", "max us", "misses", "gaps"
    );
    let row = |name: &str, f: &PathFigures| {
        println!(
            "{:<16} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>10.1} {:>9.1} {:>8} {:>6}",
            name, f.samples, f.p50_us, f.p99_us, f.p999_us, f.p9999_us, f.max_us, f.deadline_misses, f.gaps
        )
    };
    row("floor", &r.floor);
    if let Some(c) = &r.cyclictest {
        row("cyclictest", c);
    }
    row("iceoryx2", &r.iceoryx2);
    if let Some(n) = &r.iceoryx2_nort {
        row("iceoryx2_nort", n);
    }
    if let Some(u) = &r.uds {
        row("uds", u);
    }
    let c = &r.compute;
    println!(
        "{:<16} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>10.1} {:>9.1}",
        "compute", c.samples, c.p50_us, c.p99_us, c.p999_us, c.p9999_us, c.max_us
    );
    for (name, f) in [("iceoryx2", Some(&r.iceoryx2)), ("uds", r.uds.as_ref())] {
        if let Some(f) = f {
            let parts: Vec<String> = ["daq_publish", "ctrl_receive", "ctrl_compute", "supply_receive", "apply", "transport"]
                .iter()
                .filter_map(|k| f.hops.get(*k).map(|h| format!("{k} {:.1}/{:.1}", h.p50_us, h.p99_us)))
                .collect();
            println!("hops {name} (p50/p99 us): {}", parts.join(", "));
            let m: Vec<String> = f.stage_misses.iter().map(|(k, v)| format!("{k} {v}")).collect();
            println!("misses {name} by stage: {}", m.join(", "));
            if f.unapplied > 0 {
                println!(
                    "{name}: {} tick(s) never applied (a controller instance's command overtaken by another's next one), counted as misses",
                    f.unapplied
                );
            }
        }
    }
    if let (Some(b), Some(x)) = (r.checks.iceoryx2_p99_below_uds, r.checks.uds_over_iceoryx2_p99) {
        println!(
            "check: iceoryx2 p99 {:.1} us {} uds p99 {:.1} us (uds/iceoryx2 = {x:.2})",
            r.iceoryx2.p99_us,
            if b { "<" } else { ">=" },
            r.uds.as_ref().map(|u| u.p99_us).unwrap_or(0.0)
        );
    }
    if let Some(ps) = &r.pair_summary {
        println!(
            "segment pairs: iceoryx2 p99 lower in {} of {} (sign test p = {:.2}); uds/iceoryx2 at p99 per pair: median {:.2} ({:.2} .. {:.2}); the control work's p99, uds/iceoryx2 segment: median {:.2}",
            ps.iceoryx2_p99_lower,
            ps.pairs,
            ps.sign_test_p,
            ps.median_uds_over_iceoryx2_p99,
            ps.range_uds_over_iceoryx2_p99.0,
            ps.range_uds_over_iceoryx2_p99.1,
            ps.median_compute_p99_ratio
        );
        println!(
            "segment pairs, end to end less the control work: iceoryx2 p99 lower in {} of {} (sign test p = {:.2}); uds/iceoryx2 median {:.2}",
            ps.iceoryx2_transport_p99_lower, ps.pairs, ps.transport_sign_test_p, ps.median_uds_over_iceoryx2_transport_p99
        );
    }
    println!(
        "check: iceoryx2 p50 {:.1} us {} 2 x floor p50 {:.1} + compute p50 {:.1} + 10 = {:.1} us",
        r.iceoryx2.p50_us,
        if r.checks.iceoryx2_p50_within_budget { "<=" } else { ">" },
        r.floor.p50_us,
        r.compute.p50_us,
        r.checks.p50_budget_us
    );
    if !r.sweep.is_empty() {
        println!("{:>9} {:>10} {:>6} {:>9} {:>9}", "rate Hz", "misses %", "gaps", "p50 us", "p99 us");
        for s in &r.sweep {
            println!("{:>9} {:>10.3} {:>6} {:>9.1} {:>9.1}", s.rate_hz, s.deadline_miss_pct, s.gaps, s.p50_us, s.p99_us);
        }
        match r
            .sweep
            .iter()
            .filter(|s| s.deadline_miss_pct < 0.1 && s.gaps == 0)
            .map(|s| s.rate_hz)
            .fold(None, |a: Option<f64>, x| Some(a.map_or(x, |a| a.max(x))))
        {
            Some(x) => println!("highest rate with under 0.1% deadline misses and no gaps: {x} Hz"),
            None => println!("no rate of the sweep ran with under 0.1% deadline misses and no gaps"),
        }
    }
}

/// The latency distributions as a CCDF plot (log-log), floor, iceoryx2 and sockets together.
pub fn plot(r: &BenchReport, path: &Path) -> anyhow::Result<()> {
    use crate::plot::{line_chart, Axes, Line};
    let mut lines =
        vec![Line { label: "floor (timer wake-up)", points: &r.floor.ccdf }, Line { label: "iceoryx2", points: &r.iceoryx2.ccdf }];
    if let Some(u) = &r.uds {
        lines.push(Line { label: "Unix domain sockets", points: &u.ccdf });
    }
    if let Some(n) = &r.iceoryx2_nort {
        lines.push(Line { label: "iceoryx2, real-time off", points: &n.ccdf });
    }
    if let Some(c) = &r.cyclictest {
        lines.push(Line { label: "cyclictest", points: &c.ccdf });
    }
    let max_x = lines.iter().flat_map(|l| l.points.iter().map(|p| p.0)).fold(10.0f64, f64::max) * 1.5;
    let min_y = lines.iter().flat_map(|l| l.points.iter().map(|p| p.1)).filter(|y| *y > 0.0).fold(1.0f64, f64::min).max(1e-7) * 0.5;
    // a CCDF ends at 0, which a log axis cannot show: keep the points above the floor of the axis
    let clipped: Vec<Vec<(f64, f64)>> = lines.iter().map(|l| l.points.iter().map(|&(x, y)| (x, y.max(min_y))).collect()).collect();
    let lines: Vec<Line> = lines.iter().zip(&clipped).map(|(l, c)| Line { label: l.label, points: c }).collect();
    let title = format!("latency CCDF: {} channels at {} Hz, {} s per path", r.channels, r.rate_hz, r.duration_s);
    line_chart(
        path,
        1000,
        640,
        &Axes {
            title: &title,
            x_label: "latency (us): t_sample -> t_apply; floor: wake-up - deadline",
            y_label: "fraction of ticks above",
            x: (1.0, max_x),
            y: (min_y, 1.0),
            log_x: true,
            log_y: true,
        },
        &lines,
    )
}
