//! `smactl report FILE.mcap --out DIR`: the plots a reviewer wants from a recording, and
//! `metrics.json` with the same per-channel figures as `smactl sim --json`.
//!
//! One pass over the file: every tick feeds the per-channel scores (the same
//! [`sma_law::score::StreamScore`] ctrl-proc uses) and a decimated copy (at most
//! [`MAX_POINTS`] points per series) feeds the plots. Per channel, `ch<NN>.png` holds the
//! paper's Figs. 8-13 views: reference and displacement, commanded and applied current, target
//! and estimated temperature, tracking error, and displacement against estimated temperature
//! (the hysteresis loops, over the scored window). `latency.png` is the end-to-end latency
//! distribution (pipeline recordings), `overview.png` the tracking figures of every channel.
//! `plots.json` lists every panel with its axis ranges, so a test (or a script) can check
//! what the pictures show.

use crate::plot::{draw_lines, ensure_font, Axes, Line};
use ctrl_proc::tick::ChannelFigures;
use plotters::prelude::*;
use serde::Serialize;
use sma_law::score::StreamScore;
use sma_settings::Config;
use sma_wire::{CtrlState, SupplyState};
use std::path::Path;

/// Points per plotted series, at most.
pub const MAX_POINTS: usize = 4000;

/// `metrics.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    /// The recording.
    pub file: String,
    /// Config name.
    pub name: String,
    /// Control rate (Hz).
    pub rate_hz: f64,
    /// Scored window start (s).
    pub score_from_s: f64,
    /// Ticks in the recording.
    pub ticks: u64,
    /// End-to-end latency percentiles (pipeline recordings).
    pub end_to_end: Option<sma_runtime::stats::Percentiles>,
    /// Per channel.
    pub channels: Vec<ChannelFigures>,
}

/// One panel of one PNG, with its axis ranges.
#[derive(Debug, Clone, Serialize)]
pub struct Panel {
    /// PNG file name.
    pub file: String,
    /// Panel title.
    pub title: String,
    /// x axis label.
    pub x_label: String,
    /// y axis label.
    pub y_label: String,
    /// x range.
    pub x: [f64; 2],
    /// y range.
    pub y: [f64; 2],
}

#[derive(Default, Clone)]
struct Series {
    t: Vec<f64>,
    r: Vec<f64>,
    y: Vec<f64>,
    t_hat: Vec<f64>,
    t_r: Vec<f64>,
    i_cmd: Vec<f64>,
    i_app: Vec<(f64, f64)>,
    loop_pts: Vec<(f64, f64)>,
}

fn range_of(v: impl Iterator<Item = f64>) -> [f64; 2] {
    let (lo, hi) = v.filter(|x| x.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    if !lo.is_finite() {
        return [0.0, 1.0];
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    [lo - pad, hi + pad]
}

fn pairs(x: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    x.iter().copied().zip(y.iter().copied()).collect()
}

/// Read `file`, write the PNGs, `metrics.json` and `plots.json` into `out`.
pub fn report(file: &Path, out: &Path, only: Option<&[usize]>) -> anyhow::Result<Metrics> {
    report_rig(file, out, only, None)
}

/// The recorded configuration and the topics' prefix of rig `rig` in a recording: a
/// recording of one rig has its configuration in the `recording` metadata and plain topics;
/// one made from several (`smactl record --rig '*'`) has `recording/<rig>` and topics
/// under `/<rig>`.
fn recorded_config(bytes: &[u8], file: &Path, rig: Option<&str>) -> anyhow::Result<(String, String)> {
    let mut single = None;
    let mut rigs: std::collections::BTreeMap<String, String> = Default::default();
    for rec in mcap::read::LinearReader::new(bytes).map_err(|e| anyhow::anyhow!("{}: not an MCAP file: {e}", file.display()))? {
        if let Ok(mcap::records::Record::Metadata(md)) = rec {
            if let Some(cfg) = md.metadata.get("config_toml") {
                if md.name == "recording" {
                    single = Some(cfg.clone());
                } else if let Some(r) = md.name.strip_prefix("recording/") {
                    rigs.insert(r.to_string(), cfg.clone());
                }
            }
        }
    }
    let names = || rigs.keys().cloned().collect::<Vec<_>>().join(", ");
    match (rig, single) {
        (Some(r), _) if rigs.contains_key(r) => Ok((rigs[r].clone(), format!("/{r}"))),
        (Some(r), Some(c)) if rigs.is_empty() => {
            let _ = r; // a one-rig file: its rig's name is not in its topics
            Ok((c, String::new()))
        }
        (Some(r), _) => anyhow::bail!("{}: no rig `{r}` in this recording (it holds: {})", file.display(), names()),
        (None, Some(c)) => Ok((c, String::new())),
        (None, None) if rigs.len() == 1 => {
            let (r, c) = rigs.into_iter().next().expect("one rig");
            Ok((c, format!("/{r}")))
        }
        (None, None) if rigs.len() > 1 => anyhow::bail!("{}: holds rigs {}: pick one with --rig", file.display(), names()),
        (None, None) => anyhow::bail!("{}: no recorded configuration (not a recording of this software?)", file.display()),
    }
}

/// One plot of a report: title, x label, y label, x range, y range and its named series.
type PlotSpec<'a> = (String, &'a str, &'a str, (f64, f64), [f64; 2], Vec<(&'a str, Vec<(f64, f64)>)>);

/// [`report`] of rig `rig` of a recording made from several (None: the only one).
pub fn report_rig(file: &Path, out: &Path, only: Option<&[usize]>, rig: Option<&str>) -> anyhow::Result<Metrics> {
    let all = std::fs::read(file).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    let bytes = sma_recorder::safe_prefix(&all);
    if bytes.len() < all.len() {
        anyhow::bail!("{}: damaged after byte {} of {}: run `smactl recover` first", file.display(), bytes.len(), all.len());
    }
    let (cfg_text, prefix) = recorded_config(bytes, file, rig)?;
    let (t_state, t_supply) = (format!("{prefix}/ctrl/state"), format!("{prefix}/supply/state"));
    let cfg = Config::parse(&cfg_text, &format!("{} (recorded config)", file.display()), Path::new("."))?;
    let n = cfg.run.channels;
    let reference = cfg.reference()?;
    // decimation from the summary's message counts
    let summary = mcap::Summary::read(bytes).ok().flatten();
    let st_count: u64 = summary
        .as_ref()
        .and_then(|s| s.stats.as_ref().map(|st| (s, st)))
        .map(|(s, st)| {
            s.channels
                .iter()
                .filter(|(_, c)| c.topic == t_state)
                .map(|(id, _)| st.channel_message_counts.get(id).copied().unwrap_or(0))
                .sum()
        })
        .unwrap_or(0);
    let instances = cfg.ctrl_ranges().len().max(1) as u64;
    let ticks_guess = if st_count > 0 { st_count / instances } else { (cfg.run.duration_s * cfg.run.rate_hz).round() as u64 }.max(1);
    let dt = 1.0 / cfg.run.rate_hz;
    // time panels: the last five periods of a periodic reference (what the paper's figures
    // show), the whole run otherwise
    let t_end_guess = ticks_guess as f64 * dt;
    let window_s = match reference.fundamental() {
        Some((f, _)) if f > 0.0 => (5.0 / f).max(2.0).min(t_end_guess),
        _ => t_end_guess,
    };
    let t_window = t_end_guess - window_s;
    let window_ticks = (window_s * cfg.run.rate_hz).round().max(1.0) as usize;
    let every = window_ticks.div_ceil(MAX_POINTS).max(1) as u64;

    let mut series = vec![Series::default(); n];
    let mut scores: Vec<StreamScore> = (0..n).map(|_| StreamScore::new(reference.fundamental())).collect();
    let mut max_i = vec![0.0f64; n];
    let mut lat = sma_runtime::stats::latency_histogram();
    let mut ticks = 0u64;
    let decode = |data: &[u8], size: usize, topic: &str| -> anyhow::Result<()> {
        if data.len() != size {
            anyhow::bail!(
                "{}: topic {topic}: {}-byte messages where {size} were expected (recorded by another build?)",
                file.display(),
                data.len()
            );
        }
        Ok(())
    };
    for m in mcap::MessageStream::new(bytes)? {
        let m = m.map_err(|e| anyhow::anyhow!("{}: {e} (try smactl recover)", file.display()))?;
        let topic = m.channel.topic.as_str();
        match () {
            _ if topic == t_state => {
                decode(&m.data, std::mem::size_of::<CtrlState>(), "/ctrl/state")?;
                // SAFETY: CtrlState is a padding-free repr(C) struct of integers and floats (every
                // bit pattern valid); the length was checked; read_unaligned handles any offset.
                let st: CtrlState = unsafe { std::ptr::read_unaligned(m.data.as_ptr() as *const CtrlState) };
                let t = st.seq as f64 * dt;
                ticks = ticks.max(st.seq + 1);
                let keep = st.seq.is_multiple_of(every) && t >= t_window - 1e-12;
                for ch in st.ch_begin as usize..(st.ch_end as usize).min(n) {
                    if t >= cfg.run.score_from_s - 1e-12 {
                        scores[ch].add(t, st.r[ch], st.y[ch]);
                        if st.seq.is_multiple_of(every) && series[ch].loop_pts.len() < 4 * MAX_POINTS {
                            series[ch].loop_pts.push((st.t_hat[ch], st.y[ch] * 1e3));
                        }
                    }
                    max_i[ch] = max_i[ch].max(st.i_cmd[ch]);
                    if keep {
                        let s = &mut series[ch];
                        s.t.push(t);
                        s.r.push(st.r[ch] * 1e3);
                        s.y.push(st.y[ch] * 1e3);
                        s.t_hat.push(st.t_hat[ch]);
                        s.t_r.push(st.t_r[ch]);
                        s.i_cmd.push(st.i_cmd[ch]);
                    }
                }
            }
            _ if topic == t_supply => {
                decode(&m.data, std::mem::size_of::<SupplyState>(), "/supply/state")?;
                // SAFETY: as above, for SupplyState.
                let sp: SupplyState = unsafe { std::ptr::read_unaligned(m.data.as_ptr() as *const SupplyState) };
                if sp.t_apply_ns > sp.t_sample_ns {
                    lat.saturating_record(sp.t_apply_ns - sp.t_sample_ns);
                }
                let t = sp.seq as f64 * dt;
                if sp.seq.is_multiple_of(every) && t >= t_window - 1e-12 {
                    for (s, i) in series.iter_mut().zip(&sp.i_applied_a).take(n.min(sp.n_channels as usize)) {
                        s.i_app.push((t, *i));
                    }
                }
            }
            _ => {}
        }
    }
    if ticks == 0 {
        anyhow::bail!("{}: no /ctrl/state messages: nothing to report", file.display());
    }
    std::fs::create_dir_all(out)?;
    ensure_font()?;
    let mut panels: Vec<Panel> = Vec::new();
    let t_end = ticks as f64 * dt;
    let chans: Vec<usize> = match only {
        Some(l) => l.iter().copied().filter(|c| *c < n).collect(),
        None => (0..n).collect(),
    };
    for &ch in &chans {
        let s = &series[ch];
        let name = format!("ch{ch:02}.png");
        let path = out.join(&name);
        let err: Vec<f64> = s.y.iter().zip(&s.r).map(|(y, r)| y - r).collect();
        let disp_y = range_of(s.r.iter().chain(&s.y).copied());
        let cur_y = range_of(s.i_cmd.iter().copied().chain(s.i_app.iter().map(|p| p.1)).chain([0.0]));
        let temp_y = range_of(s.t_hat.iter().chain(&s.t_r).copied());
        let err_y = range_of(err.iter().copied());
        let loop_x = range_of(s.loop_pts.iter().map(|p| p.0));
        let loop_y = range_of(s.loop_pts.iter().map(|p| p.1));
        let x = (t_window.max(0.0), t_end);
        let last = if t_window > 0.0 { format!(" (last {:.1} s)", t_end - t_window) } else { String::new() };
        let spec: Vec<PlotSpec> = vec![
            (
                format!("channel {ch}: reference and displacement{}", last),
                "t (s)",
                "mm",
                x,
                disp_y,
                vec![("reference r", pairs(&s.t, &s.r)), ("displacement y", pairs(&s.t, &s.y))],
            ),
            (
                format!("channel {ch}: current{}", last),
                "t (s)",
                "A",
                x,
                cur_y,
                vec![("commanded", pairs(&s.t, &s.i_cmd)), ("applied", s.i_app.clone())],
            ),
            (
                format!("channel {ch}: temperature{}", last),
                "t (s)",
                "deg C",
                x,
                temp_y,
                vec![("target T_r", pairs(&s.t, &s.t_r)), ("estimate T_hat", pairs(&s.t, &s.t_hat))],
            ),
            (format!("channel {ch}: tracking error y - r{}", last), "t (s)", "mm", x, err_y, vec![("y - r", pairs(&s.t, &err))]),
            (
                format!("channel {ch}: hysteresis (from {:.1} s)", cfg.run.score_from_s),
                "estimated temperature (deg C)",
                "displacement (mm)",
                (loop_x[0], loop_x[1]),
                loop_y,
                vec![("y vs T_hat", s.loop_pts.clone())],
            ),
        ];
        {
            let (w, h) = (1200, 1500);
            let mut buf = crate::plot::rgb_buffer(w, h);
            {
                let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
                root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
                let areas = root.split_evenly((3, 2));
                for (area, (title, xl, yl, xr, yr, lines)) in areas.iter().zip(&spec) {
                    let ls: Vec<Line> = lines.iter().map(|(l, p)| Line { label: l, points: p }).collect();
                    let axes = Axes { title, x_label: xl, y_label: yl, x: *xr, y: (yr[0], yr[1]), log_x: false, log_y: false };
                    draw_lines(area, &axes, &ls).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
                }
                root.present().map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
            }
            crate::plot::write_png(&path, &buf, w, h)?;
        }
        for (title, xl, yl, xr, yr, _) in &spec {
            panels.push(Panel {
                file: name.clone(),
                title: title.clone(),
                x_label: xl.to_string(),
                y_label: yl.to_string(),
                x: [xr.0, xr.1],
                y: *yr,
            });
        }
    }
    let metrics: Vec<ChannelFigures> = (0..n)
        .map(|ch| {
            let ap = scores[ch].amplitude_phase();
            ChannelFigures {
                channel: ch,
                rms_error_pct_pp: scores[ch].rms_error_pct_pp(),
                phase_lag_deg: ap.map(|x| x.1),
                amplitude_ratio: ap.map(|x| x.0),
                max_current_a: max_i[ch],
                scored_samples: scores[ch].count(),
            }
        })
        .collect();
    // all channels at a glance
    {
        let rms: Vec<(f64, f64)> = metrics.iter().map(|m| (m.channel as f64, m.rms_error_pct_pp)).collect();
        let lag: Vec<(f64, f64)> = metrics.iter().filter_map(|m| m.phase_lag_deg.map(|l| (m.channel as f64, l))).collect();
        let maxi: Vec<(f64, f64)> = metrics.iter().map(|m| (m.channel as f64, m.max_current_a)).collect();
        let path = out.join("overview.png");
        let (w, h) = (1200, 900);
        let mut buf = crate::plot::rgb_buffer(w, h);
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| anyhow::anyhow!("overview.png: {e}"))?;
            let areas = root.split_evenly((3, 1));
            let xr = (-0.5, n as f64 - 0.5);
            let specs = [
                ("RMS tracking error per channel", "% of p-p", rms),
                ("phase lag at the fundamental per channel", "deg", lag),
                ("largest commanded current per channel", "A", maxi),
            ];
            for (area, (title, yl, pts)) in areas.iter().zip(specs.iter()) {
                let yr = range_of(pts.iter().map(|p| p.1).chain([0.0]));
                let axes = Axes { title, x_label: "channel", y_label: yl, x: xr, y: (yr[0], yr[1]), log_x: false, log_y: false };
                draw_lines(area, &axes, &[Line { label: "", points: pts }]).map_err(|e| anyhow::anyhow!("overview.png: {e}"))?;
                panels.push(Panel {
                    file: "overview.png".into(),
                    title: title.to_string(),
                    x_label: "channel".into(),
                    y_label: yl.to_string(),
                    x: [xr.0, xr.1],
                    y: yr,
                });
            }
            root.present().map_err(|e| anyhow::anyhow!("overview.png: {e}"))?;
        }
        crate::plot::write_png(&path, &buf, w, h)?;
    }
    let end_to_end = if lat.is_empty() { None } else { Some(sma_runtime::stats::Percentiles::of(&lat)) };
    if !lat.is_empty() {
        let c = sma_runtime::stats::ccdf(&lat);
        let min_y = (1.0 / lat.len() as f64).max(1e-7) * 0.5;
        let pts: Vec<(f64, f64)> = c.iter().map(|&(x, y)| (x, y.max(min_y))).collect();
        let xr = (pts.first().map(|p| p.0).unwrap_or(1.0).max(0.1) * 0.8, pts.last().map(|p| p.0).unwrap_or(10.0) * 1.5);
        let axes = Axes {
            title: "end-to-end latency t_sample -> t_apply (CCDF)",
            x_label: "latency (us)",
            y_label: "fraction of ticks above",
            x: xr,
            y: (min_y, 1.0),
            log_x: true,
            log_y: true,
        };
        crate::plot::line_chart(&out.join("latency.png"), 1000, 640, &axes, &[Line { label: "recorded", points: &pts }])?;
        panels.push(Panel {
            file: "latency.png".into(),
            title: axes.title.into(),
            x_label: axes.x_label.into(),
            y_label: axes.y_label.into(),
            x: [xr.0, xr.1],
            y: [min_y, 1.0],
        });
    }
    let m = Metrics {
        file: file.display().to_string(),
        name: cfg.name.clone(),
        rate_hz: cfg.run.rate_hz,
        score_from_s: cfg.run.score_from_s,
        ticks,
        end_to_end,
        channels: metrics,
    };
    std::fs::write(out.join("metrics.json"), serde_json::to_string_pretty(&m)?)?;
    std::fs::write(out.join("plots.json"), serde_json::to_string_pretty(&panels)?)?;
    Ok(m)
}
