//! In-process simulation: the control law closed on the simulated rig in simulated time
//! (lockstep, as fast as it can). The same per-tick sequence as the pipeline: sample every
//! channel, run each channel's controller on its measurement and reference, hold the commands
//! on the supplies, advance the rig by one control period.

use serde::Serialize;
use sma_law::score;
use sma_law::{ControllerBank, KpModel, Reference, TickOutput};
use sma_plant::{Rig, Sample, Truth};
use sma_settings::Config;
use std::io::Write;
use std::time::Instant;

/// One tick of one channel, with the rig's hidden truth, for traces and recordings.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TraceRow {
    /// Time (s).
    pub t: f64,
    /// Channel.
    pub ch: usize,
    /// Controller telemetry.
    pub out: TickOutput,
    /// Measured current (A).
    pub i_meas: f64,
    /// Hidden truth after the tick's period.
    pub truth: Truth,
}

/// Settling of one step of a step reference.
#[derive(Debug, Clone, Serialize)]
pub struct StepSettle {
    /// Time of the step (s).
    pub t_step: f64,
    /// Step height (m).
    pub height_m: f64,
    /// Time after the step from which |y - r| stays within 5 % of the height until the next
    /// step (s); `None` if it never does.
    pub settle_s: Option<f64>,
    /// Error at the end of the hold as % of the height.
    pub final_error_pct: f64,
}

/// Per-channel figures.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelResult {
    /// Channel.
    pub channel: usize,
    /// RMS tracking error over the scored window, % of the reference's peak-to-peak.
    pub rms_error_pct_pp: f64,
    /// Phase lag at the reference's fundamental (deg), periodic references only.
    pub phase_lag_deg: Option<f64>,
    /// Amplitude ratio at the fundamental, periodic references only.
    pub amplitude_ratio: Option<f64>,
    /// Largest commanded current (A).
    pub max_current_a: f64,
    /// Smallest commanded current (A).
    pub min_current_a: f64,
    /// RMS tick-to-tick change of the commanded current (A) over the scored window.
    pub rms_current_step_a: f64,
    /// Highest true wire temperature (deg C).
    pub max_true_temp_c: f64,
    /// Step settling, step references only.
    pub steps: Vec<StepSettle>,
}

/// A whole run's figures.
#[derive(Debug, Clone, Serialize)]
pub struct SimResult {
    /// Scenario or config name.
    pub name: String,
    /// Control rate (Hz).
    pub rate_hz: f64,
    /// Simulated time (s).
    pub duration_s: f64,
    /// Ticks run.
    pub ticks: u64,
    /// Scored window start (s).
    pub score_from_s: f64,
    /// Simulated seconds per wall-clock second.
    pub sim_speed_x_realtime: f64,
    /// Per channel.
    pub channels: Vec<ChannelResult>,
    /// The independent thermal guard as supply-proc runs it (none when it is off).
    pub thermal_guard: Option<GuardResult>,
}

/// What the independent thermal guard saw over a run.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct GuardResult {
    /// The hottest modelled wire (C).
    pub peak_c: f64,
    /// The limit (C): `safety.t_wire_max_c`.
    pub t_wire_max_c: f64,
    /// The trip, if it tripped: tick, channel, modelled temperature (C). From then on every
    /// output is 0 A, as supply-proc writes it.
    pub trip: Option<(u64, usize, f64)>,
}

/// Observer of every tick (trace writers, recorders, tests).
pub trait TickSink {
    /// Called once per channel per tick.
    fn row(&mut self, row: &TraceRow);
}

impl<F: FnMut(&TraceRow)> TickSink for F {
    fn row(&mut self, row: &TraceRow) {
        self(row)
    }
}

/// A CSV trace writer (one row per channel per tick).
pub struct CsvTrace<W: Write> {
    w: W,
    err: Option<std::io::Error>,
}

impl<W: Write> CsvTrace<W> {
    /// Write the header and wrap the writer.
    pub fn new(mut w: W) -> std::io::Result<Self> {
        writeln!(w, "t_s,ch,r_m,y_m,y_hat_m,t_hat,t_r,u_a2,i_cmd_a,i_meas_a,i_true_a,t_true_c,xi_true,eps")?;
        Ok(CsvTrace { w, err: None })
    }
    /// Flush and report the first write error.
    pub fn finish(mut self) -> std::io::Result<()> {
        if let Some(e) = self.err.take() {
            return Err(e);
        }
        self.w.flush()
    }
}

impl<W: Write> TickSink for CsvTrace<W> {
    fn row(&mut self, r: &TraceRow) {
        if self.err.is_some() {
            return;
        }
        let o = &r.out;
        if let Err(e) = writeln!(
            self.w,
            "{:.6},{},{:.7e},{:.7e},{:.7e},{:.5},{:.5},{:.5},{:.5},{:.4},{:.4},{:.3},{:.5},{:.4e}",
            r.t, r.ch, o.r, o.y, o.y_hat, o.t_hat, o.t_r, o.u, o.i_cmd, r.i_meas, r.truth.i, r.truth.t, r.truth.xi, o.eps
        ) {
            self.err = Some(e);
        }
    }
}

/// Writes the in-process run in the pipeline's recording format (the same topics and wire
/// types as logger-proc, time stamps in simulated nanoseconds), so `smactl replay` and the
/// review tools treat both alike.
pub struct SimRecorder {
    rec: sma_recorder::Recorder,
    ch: [u16; 5],
    /// `/sim/truth`, unless `logger.record_truth` is off.
    truth_ch: Option<u16>,
    overview: sma_recorder::OverviewTopics,
    daq: sma_wire::DaqFrame,
    cmd: sma_wire::SupplyCmd,
    st: sma_wire::CtrlState,
    sup: sma_wire::SupplyState,
    dac: sma_wire::SimDac,
    truth: sma_wire::SimTruth,
}

impl SimRecorder {
    /// Create `path` with the run's configuration as metadata.
    pub fn create(path: &std::path::Path, cfg: &Config) -> anyhow::Result<Self> {
        use sma_wire::*;
        let mut meta = std::collections::BTreeMap::new();
        meta.insert("config_toml".to_string(), cfg.to_toml());
        meta.insert("config_source".to_string(), cfg.source.clone());
        meta.insert("software".to_string(), format!("sma-control {} (smactl sim)", env!("CARGO_PKG_VERSION")));
        meta.insert("host".to_string(), nix::unistd::gethostname().map(|h| h.to_string_lossy().into_owned()).unwrap_or_default());
        meta.insert("clock".to_string(), "simulated".to_string());
        let mut rec = sma_recorder::Recorder::create_with(path, meta, cfg.logger.zstd_level)?;
        let ch = [
            rec.channel::<DaqFrame>("/daq")?,
            rec.channel::<SupplyCmd>("/supply/cmd")?,
            rec.channel::<CtrlState>("/ctrl/state")?,
            rec.channel::<SupplyState>("/supply/state")?,
            rec.channel::<SimDac>("/sim/dac")?,
        ];
        let truth_ch = if cfg.logger.record_truth { Some(rec.channel::<SimTruth>("/sim/truth")?) } else { None };
        let overview = sma_recorder::OverviewTopics::new(&mut rec, cfg.run.channels, cfg.run.rate_hz, cfg.logger.overview_hz)?;
        let n = cfg.run.channels as u32;
        let mut s = SimRecorder {
            rec,
            ch,
            truth_ch,
            overview,
            daq: DaqFrame::zeroed(),
            cmd: SupplyCmd::zeroed(),
            st: CtrlState::zeroed(),
            sup: SupplyState::zeroed(),
            dac: SimDac::zeroed(),
            truth: SimTruth::zeroed(),
        };
        s.daq.n_channels = n;
        s.truth.n_channels = n;
        s.cmd.ch_end = n;
        s.st.ch_end = n;
        s.sup.n_channels = n;
        Ok(s)
    }

    fn tick(&mut self, k: u64, t: f64, samples: &[Sample], outs: &[TickOutput], rig: &Rig) -> anyhow::Result<()> {
        let volts_per_amp = rig.params().supply.volts_per_amp;
        let ns = (t * 1e9).round() as u64;
        let seq = k as u32;
        daq_proc::fill_frame(&mut self.daq, samples, k, t);
        self.daq.t_sample_ns = ns;
        self.daq.t_publish_ns = ns;
        self.cmd.seq = k;
        self.cmd.t_sample_ns = ns;
        self.cmd.t_daq_publish_ns = ns;
        self.st.seq = k;
        self.st.t_sample_ns = ns;
        self.sup.seq = k;
        self.sup.t_sample_ns = ns;
        self.dac.seq = k;
        self.truth.seq = k;
        self.truth.t_s = t;
        self.truth.t_sample_ns = ns;
        for (c, o) in outs.iter().enumerate() {
            self.cmd.i_cmd_a[c] = o.i_cmd;
            self.cmd.t_hat_c[c] = o.t_hat;
            self.cmd.y_m[c] = samples[c].y;
            ctrl_proc::tick::set_channel(&mut self.st, c, o);
            self.sup.i_applied_a[c] = o.i_cmd;
            self.sup.v_prog[c] = o.i_cmd * volts_per_amp;
            self.dac.v_prog[c] = o.i_cmd * volts_per_amp;
        }
        daq_proc::fill_truth(&mut self.truth, rig);
        self.rec.write(self.ch[0], seq, ns, &self.daq)?;
        self.rec.write(self.ch[1], seq, ns, &self.cmd)?;
        self.rec.write(self.ch[2], seq, ns, &self.st)?;
        self.overview.write(&mut self.rec, &self.st)?;
        self.rec.write(self.ch[3], seq, ns, &self.sup)?;
        self.rec.write(self.ch[4], seq, ns, &self.dac)?;
        if let Some(c) = self.truth_ch {
            self.rec.write(c, seq, ns, &self.truth)?;
        }
        Ok(())
    }

    /// Write the summary and close the file.
    pub fn finish(self) -> anyhow::Result<()> {
        Ok(self.rec.finish()?)
    }
}

/// Everything a run needs, built (and validated) from a config.
pub struct Loop {
    /// Config.
    pub cfg: Config,
    /// Reference.
    pub reference: Reference,
    /// Rig.
    pub rig: Rig,
    /// Every channel's controller, run a block of channels at a time.
    pub bank: ControllerBank,
    samples: Vec<Sample>,
    /// The samples' displacements and currents, as the bank reads them.
    ys: Vec<f64>,
    is: Vec<f64>,
    outs: Vec<TickOutput>,
    k: u64,
    /// Optional recording of every tick.
    pub recorder: Option<SimRecorder>,
    /// supply-proc's independent thermal guard, run on the same currents.
    guard: Option<sma_safety::ThermalGuard>,
    guard_written: Vec<f64>,
    guard_measured: Vec<f64>,
    guard_trip: Option<(u64, usize, f64)>,
}

impl Loop {
    /// Build the rig and every channel's controller (warm-started from the configured model
    /// file when there is one).
    pub fn new(cfg: &Config) -> anyhow::Result<Loop> {
        let reference = cfg.reference()?;
        let n = cfg.run.channels;
        let rig = Rig::new(&cfg.rig, n).map_err(|e| anyhow::anyhow!("{}: {e}", cfg.source))?;
        let ctrls = cfg.controllers(0..n)?;
        Ok(Loop {
            cfg: cfg.clone(),
            reference,
            rig,
            bank: ControllerBank::new(0, ctrls),
            samples: vec![Sample::default(); n],
            ys: vec![0.0; n],
            is: vec![0.0; n],
            outs: vec![TickOutput::default(); n],
            k: 0,
            recorder: None,
            guard: cfg.thermal_params().map(|p| sma_safety::ThermalGuard::new(p, n)),
            guard_written: vec![0.0; n],
            guard_measured: vec![0.0; n],
            guard_trip: None,
        })
    }

    /// Control period (s).
    pub fn dt(&self) -> f64 {
        1.0 / self.cfg.run.rate_hz
    }

    /// Ticks run so far.
    pub fn ticks(&self) -> u64 {
        self.k
    }

    /// Run one tick; `sink` sees every channel's row.
    pub fn tick(&mut self, sink: &mut dyn TickSink) {
        let dt = self.dt();
        let t = self.k as f64 * dt;
        self.rig.sample(&mut self.samples);
        for ((y, i), s) in self.ys.iter_mut().zip(&mut self.is).zip(&self.samples) {
            (*y, *i) = (s.y, s.i);
        }
        self.bank.tick(&self.ys, &self.is, &self.reference, t, &mut self.outs);
        for (ch, out) in self.outs.iter().enumerate() {
            self.rig.set_current(ch, out.i_cmd);
        }
        if let Some(g) = self.guard.as_mut() {
            // supply-proc's check before its write; past the limit every output is 0 A for good
            let latched = self.guard_trip.is_some();
            for ((w, m), (o, s)) in self.guard_written.iter_mut().zip(&mut self.guard_measured).zip(self.outs.iter().zip(&self.samples)) {
                (*w, *m) = (o.i_cmd, s.i);
            }
            let written: &[f64] = if latched { &[] } else { &self.guard_written };
            let (ch, model_c) = g.check(written, &self.guard_measured, dt, dt);
            if !latched && g.too_hot(model_c) {
                self.guard_trip = Some((self.k, ch, model_c));
            }
            if self.guard_trip.is_some() {
                for ch in 0..self.outs.len() {
                    self.rig.set_current(ch, 0.0);
                }
            }
        }
        if let Some(r) = self.recorder.as_mut() {
            if let Err(e) = r.tick(self.k, t, &self.samples, &self.outs, &self.rig) {
                eprintln!("recording stopped: {e:#}");
                self.recorder = None;
            }
        }
        self.rig.advance(dt);
        for ch in 0..self.outs.len() {
            sink.row(&TraceRow { t, ch, out: self.outs[ch], i_meas: self.samples[ch].i, truth: self.rig.truth(ch) });
        }
        self.k += 1;
    }
}

/// Collects what scoring needs, per channel.
struct Scorer {
    score_from: f64,
    t: Vec<f64>,
    r: Vec<Vec<f64>>,
    y: Vec<Vec<f64>>,
    all_r: Vec<Vec<f64>>,
    all_y: Vec<Vec<f64>>,
    keep_all: bool,
    max_i: Vec<f64>,
    min_i: Vec<f64>,
    max_t: Vec<f64>,
    last_i: Vec<f64>,
    di2: Vec<f64>,
    ndi: Vec<u64>,
}

impl Scorer {
    fn row(&mut self, row: &TraceRow) {
        let ch = row.ch;
        self.max_i[ch] = self.max_i[ch].max(row.out.i_cmd);
        self.min_i[ch] = self.min_i[ch].min(row.out.i_cmd);
        self.max_t[ch] = self.max_t[ch].max(row.truth.t);
        if self.keep_all {
            self.all_r[ch].push(row.out.r);
            self.all_y[ch].push(row.out.y);
        }
        if row.t >= self.score_from - 1e-12 {
            if ch == 0 {
                self.t.push(row.t);
            }
            self.r[ch].push(row.out.r);
            self.y[ch].push(row.out.y);
            if self.last_i[ch].is_finite() {
                let d = row.out.i_cmd - self.last_i[ch];
                self.di2[ch] += d * d;
                self.ndi[ch] += 1;
            }
        }
        self.last_i[ch] = row.out.i_cmd;
    }
}

/// Run a configuration in simulated time; `sink` sees every row (trace writers, recorders).
pub fn run(cfg: &Config, sink: &mut dyn TickSink) -> anyhow::Result<SimResult> {
    run_keep(cfg, sink).map(|(r, _)| r)
}

/// As [`run`], also returning the loop (final controller and rig state).
pub fn run_keep(cfg: &Config, sink: &mut dyn TickSink) -> anyhow::Result<(SimResult, Loop)> {
    run_recorded(cfg, sink, None)
}

/// As [`run_keep`], recording every tick to `record` (MCAP) when given.
pub fn run_recorded(cfg: &Config, sink: &mut dyn TickSink, record: Option<&std::path::Path>) -> anyhow::Result<(SimResult, Loop)> {
    let mut lp = Loop::new(cfg)?;
    if let Some(p) = record {
        lp.recorder = Some(SimRecorder::create(p, cfg)?);
    }
    let n = cfg.run.channels;
    let n_ticks = (cfg.run.duration_s * cfg.run.rate_hz).round() as u64;
    let steps = matches!(lp.reference, Reference::Steps { .. });
    let mut sc = Scorer {
        score_from: cfg.run.score_from_s,
        t: Vec::new(),
        r: vec![Vec::new(); n],
        y: vec![Vec::new(); n],
        all_r: vec![Vec::new(); n],
        all_y: vec![Vec::new(); n],
        keep_all: steps,
        max_i: vec![0.0; n],
        min_i: vec![f64::INFINITY; n],
        max_t: vec![f64::MIN; n],
        last_i: vec![f64::NAN; n],
        di2: vec![0.0; n],
        ndi: vec![0; n],
    };
    let start = Instant::now();
    {
        let mut both = |row: &TraceRow| {
            sc.row(row);
            sink.row(row);
        };
        for _ in 0..n_ticks {
            lp.tick(&mut both);
        }
    }
    let wall = start.elapsed().as_secs_f64();
    if let Some(r) = lp.recorder.take() {
        r.finish()?;
    }
    let fund = lp.reference.fundamental();
    let dt = lp.dt();
    let channels = (0..n)
        .map(|ch| {
            let (ratio, lag) = match fund {
                Some((f, other)) if sc.t.len() > 10 => {
                    let (a, p) = score::amplitude_phase(&sc.t, &sc.r[ch], &sc.y[ch], f, other);
                    (Some(a), Some(p))
                }
                _ => (None, None),
            };
            let steps = match &lp.reference {
                Reference::Steps { times, values } => step_settling(times, values, &sc.all_r[ch], &sc.all_y[ch], dt),
                _ => Vec::new(),
            };
            ChannelResult {
                channel: ch,
                rms_error_pct_pp: score::rms_error_pct_pp(&sc.r[ch], &sc.y[ch]),
                phase_lag_deg: lag,
                amplitude_ratio: ratio,
                max_current_a: sc.max_i[ch],
                min_current_a: sc.min_i[ch],
                rms_current_step_a: if sc.ndi[ch] > 0 { (sc.di2[ch] / sc.ndi[ch] as f64).sqrt() } else { 0.0 },
                max_true_temp_c: sc.max_t[ch],
                steps,
            }
        })
        .collect();
    let res = SimResult {
        name: cfg.name.clone(),
        rate_hz: cfg.run.rate_hz,
        duration_s: n_ticks as f64 * dt,
        ticks: n_ticks,
        score_from_s: cfg.run.score_from_s,
        sim_speed_x_realtime: n_ticks as f64 * dt / wall.max(1e-9),
        channels,
        thermal_guard: lp.guard.as_ref().map(|g| GuardResult { peak_c: g.peak_c(), t_wire_max_c: g.params().t_max_c, trip: lp.guard_trip }),
    };
    Ok((res, lp))
}

/// Settling of each step (after the first level) of a step reference.
pub fn step_settling(times: &[f64], values: &[f64], r: &[f64], y: &[f64], dt: f64) -> Vec<StepSettle> {
    let n = r.len();
    let mut out = Vec::new();
    for k in 1..times.len() {
        let height = values[k] - values[k - 1];
        if height == 0.0 {
            continue;
        }
        let i0 = ((times[k] / dt).round() as usize).min(n);
        let i1 = if k + 1 < times.len() { ((times[k + 1] / dt).round() as usize).min(n) } else { n };
        if i1 <= i0 + 1 {
            continue;
        }
        let band = 0.05 * height.abs();
        // last index outside the band
        let last_out = (i0..i1).rev().find(|&i| (y[i] - r[i]).abs() > band);
        let settle = match last_out {
            None => Some(0.0),
            Some(i) if i + 1 < i1 => Some((i + 1 - i0) as f64 * dt),
            Some(_) => None,
        };
        let fe = 100.0 * (y[i1 - 1] - r[i1 - 1]).abs() / height.abs();
        out.push(StepSettle { t_step: times[k], height_m: height, settle_s: settle, final_error_pct: fe });
    }
    out
}

/// Load a MODEL.json file.
pub fn load_model(path: &std::path::Path) -> anyhow::Result<KpModel> {
    sma_settings::config::load_model(path).map_err(anyhow::Error::msg)
}
