//! Loop statistics every stage reports: sequence gaps, latency histograms and their
//! percentiles, and the histograms' buckets (so a benchmark pools runs exactly).

use hdrhistogram::Histogram;
use serde::Serialize;

/// Samples lost between the previous sequence number seen (`last`, updated) and `seq`.
#[inline]
pub fn gap(last: &mut Option<u64>, seq: u64) -> u64 {
    let lost = match *last {
        Some(l) if seq > l + 1 => seq - l - 1,
        _ => 0,
    };
    *last = Some(seq);
    lost
}

/// Latency percentiles of one histogram (µs), the shape every report uses.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct Percentiles {
    /// Samples recorded.
    pub samples: u64,
    /// Median (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// 99.9th percentile (µs).
    pub p999_us: f64,
    /// 99.99th percentile (µs).
    pub p9999_us: f64,
    /// Largest (µs).
    pub max_us: f64,
}

impl Percentiles {
    /// From a histogram of nanoseconds.
    pub fn of(h: &Histogram<u64>) -> Percentiles {
        let us = |v: u64| v as f64 / 1e3;
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            samples: h.len(),
            p50_us: us(h.value_at_quantile(0.5)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            p9999_us: us(h.value_at_quantile(0.9999)),
            max_us: us(h.max()),
        }
    }
}

/// A histogram of nanoseconds from 1 ns to 60 s at 3 significant digits (allocated once,
/// before a loop starts).
pub fn latency_histogram() -> Histogram<u64> {
    Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds")
}

/// A histogram's recorded buckets as (value ns, count) pairs: what a summary file carries so
/// that a benchmark can pool the histograms of several runs exactly (to its 3 significant
/// digits) instead of averaging their percentiles.
pub fn counts(h: &Histogram<u64>) -> Vec<(u64, u64)> {
    h.iter_recorded().map(|v| (v.value_iterated_to(), v.count_at_value())).collect()
}

/// Add [`counts`] back into a histogram.
pub fn add_counts(h: &mut Histogram<u64>, counts: &[(u64, u64)]) {
    for &(v, n) in counts {
        let _ = h.record_n(v.max(1), n);
    }
}

/// The complementary distribution of a histogram of nanoseconds, for plots: points
/// `(latency_us, fraction of samples above it)`, log-spaced, ending at the maximum.
pub fn ccdf(h: &Histogram<u64>) -> Vec<(f64, f64)> {
    let n = h.len() as f64;
    if n == 0.0 {
        return Vec::new();
    }
    let mut out = Vec::new();
    let mut below = 0u64;
    for v in h.iter_log(1000, 1.05) {
        below += v.count_since_last_iteration();
        let frac = 1.0 - below as f64 / n;
        out.push((h.highest_equivalent(v.value_iterated_to()) as f64 / 1e3, frac));
    }
    out.retain(|p| p.0 >= 0.1);
    out
}

/// The per-hop latency histograms of the sample-to-output path, recorded by the supply
/// stage from the stamps a command carries and its own receive and apply times. Every
/// histogram is allocated here, before the loop; recording allocates nothing.
pub struct Hops {
    /// t_sample -> output written.
    pub end_to_end: Histogram<u64>,
    /// t_sample -> the DAQ frame's publish (sampling and copy into the transport).
    pub daq_publish: Histogram<u64>,
    /// DAQ publish -> the controller has the frame (a cross-process wake-up).
    pub ctrl_receive: Histogram<u64>,
    /// The controller has the frame -> it publishes the command (the control law).
    pub ctrl_compute: Histogram<u64>,
    /// Controller publish -> the supply stage has every instance's command.
    pub supply_receive: Histogram<u64>,
    /// The supply stage has the commands -> output written (validation, merge, write).
    pub apply: Histogram<u64>,
    /// End to end less the control work of the command the output waited for: what the
    /// pipeline itself costs (wake-ups, transport, sampling, write).
    pub transport: Histogram<u64>,
}

impl Default for Hops {
    fn default() -> Self {
        Hops::new()
    }
}

impl Hops {
    /// Empty histograms.
    pub fn new() -> Hops {
        let h = latency_histogram;
        Hops { end_to_end: h(), daq_publish: h(), ctrl_receive: h(), ctrl_compute: h(), supply_receive: h(), apply: h(), transport: h() }
    }

    /// The upstream hops of one command, from its stamps (sample, DAQ publish, controller
    /// receive and publish; ns). Stamps out of order (a clock step) are skipped.
    #[inline]
    pub fn record_upstream(&mut self, t_sample: u64, t_daq_publish: u64, t_ctrl_recv: u64, t_ctrl_publish: u64) {
        if t_ctrl_publish >= t_ctrl_recv && t_ctrl_recv >= t_daq_publish && t_daq_publish >= t_sample {
            self.daq_publish.saturating_record((t_daq_publish - t_sample).max(1));
            self.ctrl_receive.saturating_record((t_ctrl_recv - t_daq_publish).max(1));
            self.ctrl_compute.saturating_record((t_ctrl_publish - t_ctrl_recv).max(1));
        }
    }

    /// One applied tick: sampled at `t_sample`, the last command published at
    /// `t_ctrl_publish` after `compute` ns of control work, received at `t_recv`, written at
    /// `t_apply` (ns).
    #[inline]
    pub fn record_apply(&mut self, t_sample: u64, t_ctrl_publish: u64, compute: u64, t_recv: u64, t_apply: u64) {
        self.supply_receive.saturating_record(t_recv.saturating_sub(t_ctrl_publish).max(1));
        self.apply.saturating_record(t_apply.saturating_sub(t_recv).max(1));
        self.end_to_end.saturating_record(t_apply.saturating_sub(t_sample).max(1));
        self.transport.saturating_record(t_apply.saturating_sub(t_sample).saturating_sub(compute).max(1));
    }

    /// The hops by name (without the end to end), in path order.
    pub fn named(&self) -> [(&'static str, &Histogram<u64>); 6] {
        [
            ("daq_publish", &self.daq_publish),
            ("ctrl_receive", &self.ctrl_receive),
            ("ctrl_compute", &self.ctrl_compute),
            ("supply_receive", &self.supply_receive),
            ("apply", &self.apply),
            ("transport", &self.transport),
        ]
    }

    /// Every histogram's buckets by name, end to end included (what a summary carries).
    pub fn counts(&self) -> std::collections::BTreeMap<&'static str, Vec<(u64, u64)>> {
        let mut m: std::collections::BTreeMap<_, _> = self.named().into_iter().map(|(k, h)| (k, counts(h))).collect();
        m.insert("end_to_end", counts(&self.end_to_end));
        m
    }
}
