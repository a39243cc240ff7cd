//! What `smactl bench` reports: per-path figures, segment pairs and their statistics, the
//! checks, and how segments pool.

use super::*;

/// Figures of one measured path.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct PathFigures {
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
    /// Latency samples.
    pub samples: u64,
    /// Deadline misses (per stage that missed).
    pub deadline_misses: u64,
    /// Sequence gaps (samples lost between stages).
    pub gaps: u64,
    /// Ticks never applied (with sharded controllers, one instance's command came after
    /// another's for the next tick, so that tick's outputs were never complete); each is
    /// also a deadline miss.
    #[serde(default)]
    pub unapplied: u64,
    /// Deadline misses by stage.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub stage_misses: BTreeMap<String, u64>,
    /// Per-hop percentiles (pipeline paths).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub hops: BTreeMap<String, Percentiles>,
    /// Complementary distribution for plots: (latency µs, fraction above).
    #[serde(default)]
    pub ccdf: Vec<(f64, f64)>,
}

impl PathFigures {
    pub(crate) fn from_percentiles(p: &Percentiles) -> PathFigures {
        PathFigures {
            p50_us: p.p50_us,
            p99_us: p.p99_us,
            p999_us: p.p999_us,
            p9999_us: p.p9999_us,
            max_us: p.max_us,
            samples: p.samples,
            ..PathFigures::default()
        }
    }
}

/// One point of the rate sweep.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepRow {
    /// Rate (Hz).
    pub rate_hz: f64,
    /// Deadline misses as % of ticks.
    pub deadline_miss_pct: f64,
    /// Sequence gaps.
    pub gaps: u64,
    /// End-to-end p99 (µs).
    pub p99_us: f64,
    /// End-to-end p50 (µs).
    pub p50_us: f64,
}

/// One pair of adjacent segments: the iceoryx2 pipeline and the socket chain run back to back
/// (which went first alternates from pair to pair, so a machine that drifts favours neither).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SegmentPair {
    /// iceoryx2 end-to-end p50 (µs).
    pub iceoryx2_p50_us: f64,
    /// iceoryx2 end-to-end p99 (µs).
    pub iceoryx2_p99_us: f64,
    /// Socket chain end-to-end p50 (µs).
    pub uds_p50_us: f64,
    /// Socket chain end-to-end p99 (µs).
    pub uds_p99_us: f64,
    /// The control work's p99 in the iceoryx2 segment (µs): the same code in both chains, so
    /// its difference between the two is the machine's, not the transport's.
    pub iceoryx2_compute_p99_us: f64,
    /// The control work's p99 in the socket segment (µs).
    pub uds_compute_p99_us: f64,
    /// End to end less the control work, p99, in the iceoryx2 segment (µs): the pipeline's
    /// own cost, without the noise the same control code brings to both.
    pub iceoryx2_transport_p99_us: f64,
    /// The same in the socket segment (µs).
    pub uds_transport_p99_us: f64,
    /// The socket chain ran first in this pair.
    pub uds_first: bool,
}

/// What the segment pairs say about the p99 comparison.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct PairSummary {
    /// Pairs measured.
    pub pairs: usize,
    /// Pairs whose iceoryx2 segment had the lower end-to-end p99.
    pub iceoryx2_p99_lower: usize,
    /// Median over the pairs of uds p99 / iceoryx2 p99.
    pub median_uds_over_iceoryx2_p99: f64,
    /// Smallest and largest of those ratios.
    pub range_uds_over_iceoryx2_p99: (f64, f64),
    /// Median over the pairs of the control work's p99, socket segment over iceoryx2 segment
    /// (the same code: how far the machine alone moved the two apart).
    pub median_compute_p99_ratio: f64,
    /// Two-sided sign-test p-value of "neither chain is ahead at p99" over the pairs.
    pub sign_test_p: f64,
    /// Pairs whose iceoryx2 segment had the lower p99 of end to end less the control work.
    pub iceoryx2_transport_p99_lower: usize,
    /// Median over the pairs of that p99, uds over iceoryx2.
    pub median_uds_over_iceoryx2_transport_p99: f64,
    /// Sign-test p-value for the transport comparison.
    pub transport_sign_test_p: f64,
}

impl PairSummary {
    /// The summary of `pairs` (None without pairs).
    pub fn of(pairs: &[SegmentPair]) -> Option<PairSummary> {
        if pairs.is_empty() {
            return None;
        }
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let n = v.len();
            if n % 2 == 1 {
                v[n / 2]
            } else {
                0.5 * (v[n / 2 - 1] + v[n / 2])
            }
        };
        let ratios: Vec<f64> = pairs.iter().map(|p| p.uds_p99_us / p.iceoryx2_p99_us).collect();
        let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lower = pairs.iter().filter(|p| p.iceoryx2_p99_us < p.uds_p99_us).count();
        // ties (equal p99 to the histogram's resolution) count for neither side
        let decided = pairs.iter().filter(|p| p.iceoryx2_p99_us != p.uds_p99_us).count();
        let t_lower = pairs.iter().filter(|p| p.iceoryx2_transport_p99_us < p.uds_transport_p99_us).count();
        let t_decided = pairs.iter().filter(|p| p.iceoryx2_transport_p99_us != p.uds_transport_p99_us).count();
        Some(PairSummary {
            pairs: pairs.len(),
            iceoryx2_p99_lower: lower,
            median_uds_over_iceoryx2_p99: median(ratios),
            range_uds_over_iceoryx2_p99: (lo, hi),
            median_compute_p99_ratio: median(pairs.iter().map(|p| p.uds_compute_p99_us / p.iceoryx2_compute_p99_us).collect()),
            sign_test_p: sign_test(lower, decided),
            iceoryx2_transport_p99_lower: t_lower,
            median_uds_over_iceoryx2_transport_p99: median(
                pairs.iter().map(|p| p.uds_transport_p99_us / p.iceoryx2_transport_p99_us).collect(),
            ),
            transport_sign_test_p: sign_test(t_lower, t_decided),
        })
    }
}

/// Two-sided sign test: the probability, with each of `n` pairs a fair coin, of a split at
/// least as uneven as `k` of `n`.
pub fn sign_test(k: usize, n: usize) -> f64 {
    if n == 0 {
        return 1.0;
    }
    let extreme = k.min(n - k);
    // P(X <= extreme) for X ~ Binomial(n, 1/2), summed in logs (n can be large)
    let ln_choose = |n: usize, r: usize| -> f64 { (1..=r).map(|i| ((n - r + i) as f64 / i as f64).ln()).sum() };
    let tail: f64 = (0..=extreme).map(|r| (ln_choose(n, r) - n as f64 * std::f64::consts::LN_2).exp()).sum();
    (2.0 * tail).min(1.0)
}

/// The verdicts the benchmark states about itself.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checks {
    /// iceoryx2 end-to-end p99 below the Unix-socket chain's.
    pub iceoryx2_p99_below_uds: Option<bool>,
    /// uds p99 / iceoryx2 p99.
    pub uds_over_iceoryx2_p99: Option<f64>,
    /// 2 x floor p50 + compute p50 + 10 µs: what two cross-process wake-ups and the control
    /// work of one tick cost.
    pub p50_budget_us: f64,
    /// iceoryx2 end-to-end p50 within that budget.
    pub iceoryx2_p50_within_budget: bool,
}

/// The whole report (the `--json` file).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    /// Control rate (Hz).
    pub rate_hz: f64,
    /// Channels.
    pub channels: usize,
    /// Length of each path (s).
    pub duration_s: f64,
    /// The machine it ran on.
    pub machine: String,
    /// CPUs the loop processes were pinned to (supply-proc's; `daq_cpus` and `ctrl_cpus`
    /// where those differ).
    pub cpus: Vec<usize>,
    /// CPUs daq-proc was pinned to.
    #[serde(default)]
    pub daq_cpus: Vec<usize>,
    /// CPUs of daq-proc's helper thread for the rig (empty: none).
    #[serde(default)]
    pub rig_helper_cpus: Vec<usize>,
    /// Controller instances, each with an equal block of the channels.
    #[serde(default = "one")]
    pub shards: usize,
    /// CPUs each controller instance was pinned to.
    #[serde(default)]
    pub ctrl_cpus: Vec<Vec<usize>>,
    /// The wire types' channel limit of this build (64, or 256 with sma-wire's
    /// `channels-256` feature).
    #[serde(default)]
    pub max_channels: usize,
    /// Timer wake-up latency (the floor).
    pub floor: PathFigures,
    /// cyclictest with the same settings, when installed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cyclictest: Option<PathFigures>,
    /// The iceoryx2 pipeline, real-time settings on.
    pub iceoryx2: PathFigures,
    /// The iceoryx2 pipeline, real-time settings off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iceoryx2_nort: Option<PathFigures>,
    /// The same chain over Unix domain sockets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uds: Option<PathFigures>,
    /// Segments the iceoryx2 and socket chains ran in, alternating (their figures pool them).
    #[serde(default = "one")]
    pub segments: usize,
    /// The two chains ran at the same time, half a period apart (`--interleave`).
    #[serde(default)]
    pub interleaved: bool,
    /// The control work of one tick (all channels of one instance), in the iceoryx2 run.
    pub compute: Percentiles,
    /// Verdicts.
    pub checks: Checks,
    /// The adjacent iceoryx2 and socket segments, pair by pair (with `segments` > 1).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pairs: Vec<SegmentPair>,
    /// What the pairs say about the p99 comparison.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pair_summary: Option<PairSummary>,
    /// Rate sweep (with --sweep).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sweep: Vec<SweepRow>,
}

/// A path's histograms by name (`end_to_end` and the hops), as (ns, count) pairs.
pub(crate) type Hists = BTreeMap<String, Vec<(u64, u64)>>;

/// One path measured in several segments, pooled: histograms merged, counts summed. A
/// single segment comes back as it was.
pub(crate) fn pool(mut parts: Vec<(PathFigures, Hists)>) -> PathFigures {
    if parts.len() == 1 {
        return parts.remove(0).0;
    }
    let mut merged: BTreeMap<String, hdrhistogram::Histogram<u64>> = BTreeMap::new();
    for (_, h) in &parts {
        for (k, c) in h {
            sma_runtime::stats::add_counts(merged.entry(k.clone()).or_insert_with(latency_histogram), c);
        }
    }
    let e2e = merged.remove("end_to_end").unwrap_or_else(latency_histogram);
    let mut out = PathFigures::from_percentiles(&Percentiles::of(&e2e));
    out.ccdf = ccdf(&e2e);
    for (f, _) in &parts {
        out.deadline_misses += f.deadline_misses;
        out.gaps += f.gaps;
        out.unapplied += f.unapplied;
        for (k, m) in &f.stage_misses {
            *out.stage_misses.entry(k.clone()).or_default() += m;
        }
    }
    out.hops = merged.iter().map(|(k, h)| (k.clone(), Percentiles::of(h))).collect();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(latencies_us: &[u64], misses: u64) -> (PathFigures, Hists) {
        let mut h = latency_histogram();
        for &l in latencies_us {
            h.record(l * 1000).unwrap();
        }
        let mut f = PathFigures::from_percentiles(&Percentiles::of(&h));
        f.deadline_misses = misses;
        f.stage_misses.insert("daq".into(), misses);
        let c = sma_runtime::stats::counts(&h);
        (f, [("end_to_end".to_string(), c.clone()), ("apply".to_string(), c)].into_iter().collect())
    }

    #[test]
    fn segments_pool_their_histograms_not_their_percentiles() {
        // a quiet segment and a noisy one: the pooled median is the median of all samples
        let quiet: Vec<u64> = (0..900).map(|_| 50).collect();
        let noisy: Vec<u64> = (0..100).map(|_| 400).collect();
        let p = pool(vec![part(&quiet, 1), part(&noisy, 3)]);
        assert_eq!(p.samples, 1000);
        assert!((p.p50_us - 50.0).abs() < 0.1, "p50 {}", p.p50_us);
        assert!((p.p99_us - 400.0).abs() < 1.0, "p99 {}", p.p99_us);
        assert_eq!(p.deadline_misses, 4);
        assert_eq!(p.stage_misses["daq"], 4);
        assert_eq!(p.hops["apply"].samples, 1000);
        assert!(!p.ccdf.is_empty());
        // one segment is returned as measured
        let one = pool(vec![part(&quiet, 2)]);
        assert_eq!((one.samples, one.deadline_misses), (900, 2));
    }

    #[test]
    fn the_sign_test_gives_the_binomial_tails() {
        assert_eq!(sign_test(6, 12), 1.0);
        // 0 of 12: 2 x 1/4096; 2 of 12: 2 x (1 + 12 + 66)/4096
        assert!((sign_test(0, 12) - 2.0 / 4096.0).abs() < 1e-12);
        assert!((sign_test(2, 12) - 2.0 * 79.0 / 4096.0).abs() < 1e-12);
        assert_eq!(sign_test(10, 12), sign_test(2, 12));
        assert_eq!(sign_test(0, 0), 1.0);
        assert!(sign_test(0, 400) < 1e-100 && sign_test(0, 400) >= 0.0);
    }

    #[test]
    fn the_pair_summary_counts_wins_and_takes_medians() {
        // the transport p99 (end to end less the control work) in each pair
        let pair = |iox: f64, uds: f64, ci: f64, cu: f64| SegmentPair {
            iceoryx2_p50_us: 1.0,
            iceoryx2_p99_us: iox,
            uds_p50_us: 1.0,
            uds_p99_us: uds,
            iceoryx2_compute_p99_us: ci,
            uds_compute_p99_us: cu,
            iceoryx2_transport_p99_us: iox - ci,
            uds_transport_p99_us: uds - cu,
            uds_first: false,
        };
        let s = PairSummary::of(&[
            pair(100.0, 120.0, 50.0, 50.0),
            pair(200.0, 180.0, 80.0, 40.0),
            pair(100.0, 110.0, 10.0, 30.0),
            pair(100.0, 100.0, 1.0, 1.0),
        ])
        .unwrap();
        assert_eq!((s.pairs, s.iceoryx2_p99_lower), (4, 2));
        // ratios 1.2, 0.9, 1.1, 1.0: median 1.05
        assert!((s.median_uds_over_iceoryx2_p99 - 1.05).abs() < 1e-12);
        assert_eq!(s.range_uds_over_iceoryx2_p99, (0.9, 1.2));
        // compute ratios 1, 0.5, 3, 1: median 1
        assert_eq!(s.median_compute_p99_ratio, 1.0);
        // the tie counts for neither side: 2 of 3 decided
        assert_eq!(s.sign_test_p, sign_test(2, 3));
        // transport 50/70, 120/140, 90/80, 99/99: iceoryx2 lower in 2, ratios 1.4, 1.17, 0.89, 1
        assert_eq!(s.iceoryx2_transport_p99_lower, 2);
        assert!((s.median_uds_over_iceoryx2_transport_p99 - (140.0 / 120.0 + 1.0) / 2.0).abs() < 1e-12);
        assert_eq!(s.transport_sign_test_p, sign_test(2, 3));
        assert!(PairSummary::of(&[]).is_none());
    }
}
