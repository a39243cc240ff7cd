//! logger-proc: subscribes to every service of the pipeline and accounts for every sample by
//! `seq`: per service (and per publishing instance) it counts samples and sequence gaps.
//! Gaps are counted and reported, never silent. It runs at normal priority and never slows
//! the loop: its subscriber queues overflow (and show up as gaps) rather than block a
//! publisher. (The MCAP writer builds on this.)

use clap::Parser;
use serde::Serialize;
use shared::ipc::{self, names, In};
use shared::proc::{CommonArgs, HealthPub, LoopStats};
use shared::wire::{role, CtrlState, DaqFrame, Health, LoggerProgress, SimDac, SupplyCmd, SupplyState};
use std::process::ExitCode;
use std::time::Duration;

#[global_allocator]
static A: shared::alloc::Counting = shared::alloc::Counting;

#[derive(Parser)]
#[command(name = "logger-proc", about = "Recorder process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Write every sample of every service to this MCAP file.
    #[arg(long)]
    record: Option<std::path::PathBuf>,
}

/// One sample on its way to the writer thread (fixed size: the queue is preallocated).
#[derive(Clone, Copy)]
enum Rec {
    Daq(DaqFrame),
    Cmd(SupplyCmd),
    State(CtrlState),
    Sup(SupplyState),
    Dac(SimDac),
    Health(u8, Health),
    Stop,
}

/// Samples the writer may lag behind before the logger drops (and counts) them.
const QUEUE: usize = 8192;

/// How the writer thread splits and decimates.
struct WriterSettings {
    channels: usize,
    rate_hz: f64,
    overview_hz: f64,
    rotate_bytes: u64,
    rotate_s: f64,
}

/// The topics of one file (segment): the same ids in every segment.
struct Topics {
    daq: u16,
    cmd: u16,
    st: u16,
    sup: u16,
    dac: u16,
    health: Vec<u16>,
    overview: sma_recorder::OverviewTopics,
}

fn open_segment(
    path: &std::path::Path,
    k: u32,
    meta: &std::collections::BTreeMap<String, String>,
    health_topics: &[String],
    ws: &WriterSettings,
) -> Result<(sma_recorder::Recorder, Topics), String> {
    let p = sma_recorder::segment_path(path, k);
    let mut m = meta.clone();
    m.insert("segment".into(), k.to_string());
    if k > 0 {
        m.insert("previous_segment".into(), sma_recorder::segment_path(path, k - 1).display().to_string());
    }
    let mut r = sma_recorder::Recorder::create(&p, m).map_err(|e| e.to_string())?;
    let e = |x: sma_recorder::RecordError| x.to_string();
    let t = Topics {
        daq: r.channel::<DaqFrame>("/daq").map_err(e)?,
        cmd: r.channel::<SupplyCmd>("/supply/cmd").map_err(e)?,
        st: r.channel::<CtrlState>("/ctrl/state").map_err(e)?,
        sup: r.channel::<SupplyState>("/supply/state").map_err(e)?,
        dac: r.channel::<SimDac>("/sim/dac").map_err(e)?,
        health: health_topics.iter().map(|t| r.channel::<Health>(t)).collect::<Result<_, _>>().map_err(e)?,
        overview: sma_recorder::OverviewTopics::new(&mut r, ws.channels, ws.rate_hz, ws.overview_hz).map_err(e)?,
    };
    Ok((r, t))
}

fn writer_thread(
    path: std::path::PathBuf,
    meta: std::collections::BTreeMap<String, String>,
    health_topics: Vec<String>,
    ws: WriterSettings,
    rx: std::sync::mpsc::Receiver<Rec>,
) -> Result<(sma_recorder::Recorder, u64, u32), String> {
    // the receive loop must win the CPU against compression: lag here lands in the queue
    // (and, past QUEUE samples, in counted drops), never in lost samples upstream
    // SAFETY: setpriority on our own thread id; no memory is involved.
    unsafe {
        let tid = nix::libc::syscall(nix::libc::SYS_gettid) as nix::libc::id_t;
        nix::libc::setpriority(nix::libc::PRIO_PROCESS, tid, 10);
    }
    let mut segment = 0u32;
    let (mut r, mut t) = open_segment(&path, segment, &meta, &health_topics, &ws)?;
    let mut opened = std::time::Instant::now();
    let e = |x: sma_recorder::RecordError| x.to_string();
    let mut written = 0u64;
    loop {
        let m = match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(m) => Some(m),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            Err(_) => break,
        };
        let seq32 = |s: u64| s as u32;
        match m {
            None => {}
            Some(Rec::Daq(f)) => r.write(t.daq, seq32(f.seq), f.t_sample_ns, &f).map_err(e)?,
            Some(Rec::Cmd(f)) => r.write(t.cmd, seq32(f.seq), f.t_sample_ns, &f).map_err(e)?,
            Some(Rec::State(f)) => {
                r.write(t.st, seq32(f.seq), f.t_sample_ns, &f).map_err(e)?;
                t.overview.write(&mut r, &f).map_err(e)?;
            }
            Some(Rec::Sup(f)) => r.write(t.sup, seq32(f.seq), f.t_sample_ns, &f).map_err(e)?,
            Some(Rec::Dac(f)) => r.write(t.dac, seq32(f.seq), f.t_apply_ns, &f).map_err(e)?,
            Some(Rec::Health(i, f)) => r.write(t.health[i as usize], f.ticks as u32, ipc::now_ns(), &f).map_err(e)?,
            Some(Rec::Stop) => break,
        }
        if m.is_some() {
            written += 1;
        }
        r.maybe_sync().map_err(e)?;
        // rotation: by message data written (before compression), or by time
        let by_size = ws.rotate_bytes > 0 && r.message_bytes >= ws.rotate_bytes;
        let by_time = ws.rotate_s > 0.0 && opened.elapsed().as_secs_f64() >= ws.rotate_s;
        if by_size || by_time {
            segment += 1;
            let (nr, nt) = open_segment(&path, segment, &meta, &health_topics, &ws)?;
            let old = std::mem::replace(&mut r, nr);
            t = nt;
            opened = std::time::Instant::now();
            let old_path = old.path().to_path_buf();
            old.finish().map_err(e)?;
            eprintln!("logger-proc: recording continues in {} ({} finished)", r.path().display(), old_path.display());
        }
    }
    Ok((r, written, segment + 1))
}

/// Sample and gap counts of one service, per publishing instance.
#[derive(Debug, Clone, Serialize)]
struct Account {
    service: String,
    samples: u64,
    gaps: u64,
    #[serde(skip)]
    last: Vec<Option<u64>>,
}

impl Account {
    fn new(service: &str, publishers: usize) -> Self {
        Account { service: service.to_string(), samples: 0, gaps: 0, last: vec![None; publishers.max(1)] }
    }
    #[inline]
    fn see(&mut self, publisher: usize, seq: u64) {
        self.samples += 1;
        if seq == u64::MAX {
            return; // a write that answers no tick (supply-proc's 0 A writes)
        }
        let idx = publisher.min(self.last.len() - 1);
        let slot = &mut self.last[idx];
        match *slot {
            Some(l) if seq > l + 1 => self.gaps += seq - l - 1,
            None => self.gaps += seq, // ticks 0..seq never arrived
            _ => {}
        }
        *slot = Some(seq);
    }
}

#[derive(Serialize)]
struct Summary {
    role: &'static str,
    stats: LoopStats,
    services: Vec<Account>,
    record: Option<String>,
    /// Files written (more than one with logger.rotate_mb / rotate_s).
    segments: u32,
    recorded_messages: u64,
    backlog_drops: u64,
}

fn run() -> Result<(), String> {
    let args = Args::parse();
    let cfg = args.common.load()?;
    ipc::install_signal_handlers();
    let node = ipc::node(&cfg.ipc, "logger-proc").map_err(|e| e.to_string())?;
    let n_inst = cfg.ctrl_ranges().len();
    let s = |leaf: &str| cfg.ipc.service(leaf);
    let e = |e: shared::ipc::IpcError| e.to_string();
    // daq last: daq-proc starts ticking when it sees this subscriber, so every other
    // subscription must already exist by then
    let cmd = In::<SupplyCmd>::open(&node, &s(names::SUPPLY_CMD), n_inst).map_err(e)?;
    let st = In::<CtrlState>::open(&node, &s(names::CTRL_STATE), n_inst).map_err(e)?;
    let sup = In::<SupplyState>::open(&node, &s(names::SUPPLY_STATE), 1).map_err(e)?;
    let dac = In::<SimDac>::open(&node, &s(names::SIM_DAC), 1).map_err(e)?;
    let mut health_names: Vec<String> = vec!["daq".into(), "supply".into()];
    health_names.extend((0..n_inst).map(|i| format!("ctrl{i}")));
    let healths: Vec<In<Health>> = health_names
        .iter()
        .map(|h| In::<Health>::open(&node, &s(&format!("{}/{h}", names::HEALTH)), 1))
        .collect::<Result<_, _>>()
        .map_err(e)?;
    let progress_out = shared::ipc::Out::<LoggerProgress>::open(&node, &s(names::LOGGER_PROGRESS), 1).map_err(e)?;
    let daq = In::<DaqFrame>::open(&node, &s(names::DAQ), 1).map_err(e)?;
    let rt = shared::rt::apply(&cfg.rt.logger, "logger-proc")?;
    let mut health = HealthPub::open(&node, &cfg, "logger", role::LOGGER, rt.fifo).map_err(e)?;

    let health_topics: Vec<String> = health_names.iter().map(|h| format!("/health/{h}")).collect();
    let (tx, rx) = std::sync::mpsc::sync_channel::<Rec>(QUEUE);
    // a restarted logger never overwrites the recording of the run before: it starts a new
    // file beside it (the old one stays readable; `smactl recover` mends it if it was cut)
    let record_path = args.record.as_ref().map(|p| {
        if !p.exists() {
            return p.clone();
        }
        let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let ext = p.extension().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mcap".into());
        let fresh = (1..).map(|n| p.with_file_name(format!("{stem}-r{n}.{ext}"))).find(|c| !c.exists()).expect("a free name");
        eprintln!("logger-proc: {} exists: recording to {}", p.display(), fresh.display());
        fresh
    });
    let writer = match &record_path {
        Some(p) => {
            let mut meta = std::collections::BTreeMap::new();
            meta.insert("config_toml".to_string(), cfg.to_toml());
            meta.insert("config_source".to_string(), cfg.source.clone());
            meta.insert("software".to_string(), format!("sma-control {}", env!("CARGO_PKG_VERSION")));
            meta.insert("host".to_string(), nix::unistd::gethostname().map(|h| h.to_string_lossy().into_owned()).unwrap_or_default());
            meta.insert("channels".to_string(), cfg.run.channels.to_string());
            meta.insert("rate_hz".to_string(), cfg.run.rate_hz.to_string());
            meta.insert("clock".to_string(), format!("{:?}", cfg.run.clock).to_lowercase());
            // both clocks at once: log times are CLOCK_MONOTONIC; recovery relates them to the file's mtime
            meta.insert("monotonic_ns_at_start".to_string(), ipc::now_ns().to_string());
            meta.insert(
                "unix_ns_at_start".to_string(),
                std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0).to_string(),
            );
            let (p, ht) = (p.clone(), health_topics.clone());
            let ws = WriterSettings {
                channels: cfg.run.channels,
                rate_hz: cfg.run.rate_hz,
                overview_hz: cfg.logger.overview_hz,
                rotate_bytes: (cfg.logger.rotate_mb * 1e6) as u64,
                rotate_s: cfg.logger.rotate_s,
            };
            Some(
                std::thread::Builder::new()
                    .name("mcap-writer".into())
                    .spawn(move || writer_thread(p, meta, ht, ws, rx))
                    .map_err(|e| e.to_string())?,
            )
        }
        None => None,
    };
    let recording = writer.is_some();
    // lockstep has no deadline to protect: the hand-off to the writer may wait
    let lockstep = cfg.run.clock == shared::config::ClockMode::Lockstep;
    let mut drops = 0u64;
    let mut push = |m: Rec| {
        if recording {
            if lockstep {
                let _ = tx.send(m);
            } else if tx.try_send(m).is_err() {
                drops += 1;
            }
        }
    };
    let mut progress = LoggerProgress::zeroed();
    shared::proc::notify_ready("logger: subscribed to every service");
    let mut acc = vec![
        Account::new(daq.name(), 1),
        Account::new(cmd.name(), n_inst),
        Account::new(st.name(), n_inst),
        Account::new(sup.name(), 1),
        Account::new(dac.name(), 1),
    ];
    let mut h_acc: Vec<u64> = vec![0; healths.len()];
    let (mut f_daq, mut f_cmd, mut f_st, mut f_sup, mut f_dac, mut f_h) =
        (DaqFrame::zeroed(), SupplyCmd::zeroed(), CtrlState::zeroed(), SupplyState::zeroed(), SimDac::zeroed(), Health::zeroed());
    let mut stats = LoopStats::default();
    // drains every topic; returns the DAQ frames taken and, when there were any, the progress
    // to publish (the caller publishes it, so that it can stop counting allocations first at
    // the run's end)
    let mut drain = |acc: &mut Vec<Account>, h_acc: &mut Vec<u64>| -> Result<(u64, Option<LoggerProgress>), String> {
        let mut got = 0;
        while daq.take(&mut f_daq).map_err(e)? {
            acc[0].see(0, f_daq.seq);
            push(Rec::Daq(f_daq));
            got += 1;
        }
        if got > 0 {
            progress.daq_seq = f_daq.seq;
        }
        while cmd.take(&mut f_cmd).map_err(e)? {
            acc[1].see(f_cmd.instance as usize, f_cmd.seq);
            push(Rec::Cmd(f_cmd));
        }
        while st.take(&mut f_st).map_err(e)? {
            acc[2].see(f_st.instance as usize, f_st.seq);
            push(Rec::State(f_st));
        }
        while sup.take(&mut f_sup).map_err(e)? {
            acc[3].see(0, f_sup.seq);
            push(Rec::Sup(f_sup));
        }
        while dac.take(&mut f_dac).map_err(e)? {
            acc[4].see(0, f_dac.seq);
            push(Rec::Dac(f_dac));
        }
        for (i, h) in healths.iter().enumerate() {
            while h.take(&mut f_h).map_err(e)? {
                h_acc[i] += 1;
                push(Rec::Health(i as u8, f_h));
            }
        }
        Ok((got, if got > 0 { Some(progress) } else { None }))
    };
    let n_ticks = (cfg.run.duration_s * cfg.run.rate_hz).round() as u64;
    let mut watch = shared::proc::AllocWatch::default();
    // from here on, small allocations (iceoryx2's per-sample Rc) come from the locked pool
    shared::alloc::arm_pool();
    while !ipc::stop_requested() {
        daq.wait(Duration::from_millis(50));
        watch.tick(stats.ticks, &health);
        if stats.ticks < shared::proc::WARMUP_TICKS {
            health.connect();
        }
        let (got, prog) = drain(&mut acc, &mut h_acc)?;
        stats.ticks += got;
        if stats.ticks >= n_ticks {
            // the run's last frame is in: stop counting (its peers now leave, and iceoryx2
            // allocates to rebuild its connection lists)
            watch.freeze(&health);
        }
        if let Some(p) = prog {
            let _ = progress_out.send(&p);
        }
        stats.gaps = acc.iter().map(|a| a.gaps).sum();
        health.tick(ipc::now_ns(), &stats, watch.base(), 0);
    }
    // the loop is over: shutdown's own allocations (sd_notify, iceoryx2 tearing down
    // connections) are not the loop's
    watch.freeze(&health);
    shared::proc::notify_stopping("logger: stopping");
    // the last samples of the run
    std::thread::sleep(Duration::from_millis(50));
    stats.ticks += drain(&mut acc, &mut h_acc)?.0;
    watch.finish(&mut stats, &health);
    stats.gaps = acc.iter().map(|a| a.gaps).sum();
    for (n, c) in health_names.iter().zip(&h_acc) {
        acc.push(Account { service: s(&format!("{}/{n}", names::HEALTH)), samples: *c, gaps: 0, last: vec![] });
    }
    drop(drain);
    let mut recorded = 0;
    let mut segments = 0u32;
    if let Some(w) = writer {
        let _ = tx.send(Rec::Stop);
        let (mut rec, n, segs) = w.join().map_err(|_| "the MCAP writer thread panicked".to_string())??;
        recorded = n;
        segments = segs;
        // the logger's accounting goes into the file too
        let mut m = std::collections::BTreeMap::new();
        for a in &acc {
            m.insert(format!("{} samples", a.service), a.samples.to_string());
            m.insert(format!("{} gaps", a.service), a.gaps.to_string());
        }
        m.insert("backlog drops".to_string(), drops.to_string());
        rec.metadata("logger_accounts", m).map_err(|e| e.to_string())?;
        rec.finish().map_err(|e| e.to_string())?;
    }
    let summary = Summary {
        role: "logger",
        stats,
        services: acc.clone(),
        record: record_path.as_ref().map(|p| p.display().to_string()),
        segments,
        recorded_messages: recorded,
        backlog_drops: drops,
    };
    shared::proc::write_summary(args.common.summary.as_deref(), &summary);
    let line: Vec<String> = acc.iter().take(5).map(|a| format!("{} {} samples/{} gaps", a.service, a.samples, a.gaps)).collect();
    eprintln!(
        "logger-proc: {}; {} heap allocations in the loop ({} pool blocks for {} publishes)",
        line.join(", "),
        stats.loop_allocs,
        stats.loop_pool_allocs,
        stats.loop_publishes
    );
    Ok(())
}

fn main() -> ExitCode {
    shared::proc::exit_with("logger-proc", run())
}
