//! logger-proc: subscribes to every service of the pipeline and accounts for every sample by
//! `seq`: per service (and per publishing instance) it counts samples and sequence gaps.
//! Gaps are counted and reported, never silent. It runs at normal priority and never slows
//! the loop: its subscriber queues overflow (and show up as gaps) rather than block a
//! publisher. (The MCAP writer builds on this.)

use clap::Parser;
use serde::Serialize;
use sma_ipc::{self as ipc, names, In};
use sma_runtime::proc::{CommonArgs, HealthPub, LoopStats};
use sma_wire::{role, CtrlState, DaqFrame, Health, LoggerProgress, SimDac, SupplyCmd, SupplyState};
use std::process::ExitCode;
use std::time::Duration;

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[derive(Parser)]
#[command(name = "logger-proc", about = "Recorder process of the SMA pipeline")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Write every sample of every service to this MCAP file.
    #[arg(long)]
    record: Option<std::path::PathBuf>,
}

/// What a sample in a batch is (the first byte of its record).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
#[repr(u8)]
enum Kind {
    Daq = 0,
    Cmd = 1,
    State = 2,
    Sup = 3,
    Dac = 4,
    Health = 5,
}

impl Kind {
    fn from_u8(b: u8) -> Option<Kind> {
        [Kind::Daq, Kind::Cmd, Kind::State, Kind::Sup, Kind::Dac, Kind::Health].get(b as usize).copied()
    }
    fn size(self) -> usize {
        use std::mem::size_of;
        match self {
            Kind::Daq => size_of::<DaqFrame>(),
            Kind::Cmd => size_of::<SupplyCmd>(),
            Kind::State => size_of::<CtrlState>(),
            Kind::Sup => size_of::<SupplyState>(),
            Kind::Dac => size_of::<SimDac>(),
            Kind::Health => size_of::<Health>(),
        }
    }
}

/// A record's header in a batch: kind u8, topic index u8 (the health topics), sequence u32
/// and log time u64, little-endian; the sample's bytes follow.
const HEAD: usize = 14;

/// Bytes per batch handed to the writer thread. The receive loop copies samples into a
/// batch back to back (each takes its own size, 0.5-4 KiB at 64 channels), hands it over
/// whole (one wake-up of the writer per batch, not per sample) and takes an empty one back.
/// Every batch is allocated and touched at start and recycled.
const BATCH_BYTES: usize = 1 << 20;

/// A batch is handed over once it is half full, or this old (so that the writer, and with
/// it the file, is never far behind at low rates).
const BATCH_AGE_NS: u64 = 100_000_000;

/// How often the realtime receive loop drains its subscribers. Their queues hold
/// `ipc.queue_s` of samples (0.1 s by default) and at least 256 (`ipc::queue_depth_for`),
/// so 5 ms leaves a 20x margin by default; waking on every
/// DAQ frame instead cost the logger about 40 % of a core at 10 kHz (top, 64 channels).
const POLL_NS: u64 = 5_000_000;

/// The receive loop's side of the hand-off: the batch being filled, the pool's return
/// path, and the count of samples dropped because the writer was too far behind.
struct Handoff {
    /// Recording at all (without a file every push is a no-op).
    enabled: bool,
    cur: Vec<u8>,
    cur_since_ns: u64,
    full: std::sync::mpsc::SyncSender<Vec<u8>>,
    free: std::sync::mpsc::Receiver<Vec<u8>>,
    /// Lockstep: wait for the writer instead of dropping (there is no deadline to protect).
    wait: bool,
    drops: u64,
}

/// The writer's ends of the hand-off: full batches in, empty batches back.
type WriterEnds = (std::sync::mpsc::Receiver<Vec<u8>>, std::sync::mpsc::SyncSender<Vec<u8>>);

impl Handoff {
    /// A pool of `buffer_mb` MiB of batches; `None`: not recording (a pool of two).
    fn new(buffer_mb: Option<usize>, wait: bool) -> (Handoff, WriterEnds) {
        let n = buffer_mb.unwrap_or(0).max(2);
        let (full_tx, full_rx) = std::sync::mpsc::sync_channel(n);
        let (free_tx, free_rx) = std::sync::mpsc::sync_channel(n);
        let batch = || {
            // touched now, so that the recording's first burst costs no page faults (and
            // the logger's resident size does not grow during the run)
            let mut v = vec![1u8; BATCH_BYTES];
            v.clear();
            v
        };
        for _ in 1..n {
            free_tx.send(batch()).expect("the pool's channel holds every batch");
        }
        let h = Handoff { enabled: buffer_mb.is_some(), cur: batch(), cur_since_ns: 0, full: full_tx, free: free_rx, wait, drops: 0 };
        (h, (full_rx, free_tx))
    }

    fn push<T: sma_recorder::Schema>(&mut self, kind: Kind, index: u8, seq: u64, log_time_ns: u64, v: &T) {
        if !self.enabled {
            return;
        }
        let need = HEAD + std::mem::size_of::<T>();
        if self.cur.len() + need > BATCH_BYTES {
            self.hand_over();
            if self.cur.len() + need > BATCH_BYTES {
                self.drops += 1;
                return;
            }
        }
        if self.cur.is_empty() {
            self.cur_since_ns = sma_os::now_ns();
        }
        self.cur.push(kind as u8);
        self.cur.push(index);
        self.cur.extend_from_slice(&(seq as u32).to_le_bytes());
        self.cur.extend_from_slice(&log_time_ns.to_le_bytes());
        self.cur.extend_from_slice(sma_recorder::as_bytes(v));
    }

    /// After a poll: hand the batch over once it is half full or old enough.
    fn poll_done(&mut self, now_ns: u64) {
        if self.cur.len() >= BATCH_BYTES / 2 || (!self.cur.is_empty() && now_ns >= self.cur_since_ns + BATCH_AGE_NS) {
            self.hand_over();
        }
    }

    /// Hand the current batch over if an empty one can take its place; otherwise keep
    /// filling it (and drop once it is full).
    fn hand_over(&mut self) {
        if self.cur.is_empty() {
            return;
        }
        let next = if self.wait { self.free.recv().ok() } else { self.free.try_recv().ok() };
        if let Some(next) = next {
            let batch = std::mem::replace(&mut self.cur, next);
            // never blocks: the channel has a slot for every batch of the pool
            let _ = self.full.send(batch);
        }
    }

    /// Hand over what is left, waiting for the writer, and close the writer's input.
    fn finish(mut self) -> u64 {
        self.wait = true;
        self.hand_over();
        self.drops
    }
}

/// The records of a batch: (kind, topic index, sequence, log time, sample bytes).
fn records(mut b: &[u8]) -> impl Iterator<Item = Result<(Kind, u8, u32, u64, &[u8]), String>> {
    std::iter::from_fn(move || {
        if b.is_empty() {
            return None;
        }
        let kind = b.first().copied().and_then(Kind::from_u8);
        let n = kind.map_or(usize::MAX, |k| HEAD + k.size());
        let Some(kind) = kind.filter(|_| b.len() >= n) else {
            let left = b.len();
            b = &[];
            return Some(Err(format!("a batch record is cut or of unknown kind ({left} bytes left)")));
        };
        let seq = u32::from_le_bytes(b[2..6].try_into().expect("4 bytes"));
        let t = u64::from_le_bytes(b[6..14].try_into().expect("8 bytes"));
        let r = (kind, b[1], seq, t, &b[HEAD..n]);
        b = &b[n..];
        Some(Ok(r))
    })
}

/// How the writer thread splits and decimates.
struct WriterSettings {
    channels: usize,
    rate_hz: f64,
    overview_hz: f64,
    rotate_bytes: u64,
    rotate_s: f64,
    zstd_level: i32,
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
    let mut r = sma_recorder::Recorder::create_with(&p, m, ws.zstd_level).map_err(|e| e.to_string())?;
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
    (rx, back): WriterEnds,
) -> Result<(sma_recorder::Recorder, u64, u32), String> {
    // the receive loop must win the CPU against compression: lag here lands in the batches
    // (and, past the pool, in counted drops), never in lost samples upstream. The writer
    // never runs under SCHED_FIFO, even when `[rt.logger]` gives the receive loop a priority
    // (it computes for as long as there is data: it must not hold a core).
    // SAFETY: sched_setscheduler and setpriority on our own thread id, with a param we own.
    unsafe {
        let tid = nix::libc::syscall(nix::libc::SYS_gettid) as nix::libc::pid_t;
        let param = nix::libc::sched_param { sched_priority: 0 };
        nix::libc::sched_setscheduler(tid, nix::libc::SCHED_OTHER, &param);
        nix::libc::setpriority(nix::libc::PRIO_PROCESS, tid as nix::libc::id_t, 10);
    }
    let mut segment = 0u32;
    let (mut r, mut t) = open_segment(&path, segment, &meta, &health_topics, &ws)?;
    let mut opened = std::time::Instant::now();
    let e = |x: sma_recorder::RecordError| x.to_string();
    let mut written = 0u64;
    loop {
        let mut batch = match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(b) => Some(b),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            Err(_) => break,
        };
        for rec in batch.iter().flat_map(|b| records(b)) {
            let (kind, index, seq, t_ns, bytes) = rec?;
            let topic = match kind {
                Kind::Daq => t.daq,
                Kind::Cmd => t.cmd,
                Kind::State => t.st,
                Kind::Sup => t.sup,
                Kind::Dac => t.dac,
                Kind::Health => *t.health.get(index as usize).ok_or_else(|| format!("no health topic {index}"))?,
            };
            r.write_bytes(topic, seq, t_ns, bytes).map_err(e)?;
            if kind == Kind::State {
                // SAFETY: `bytes` are a CtrlState's (records() sized them by their kind), a
                // struct of integers and floats for which any bytes are valid; unaligned read.
                let st: CtrlState = unsafe { std::ptr::read_unaligned(bytes.as_ptr() as *const CtrlState) };
                t.overview.write(&mut r, &st).map_err(e)?;
            }
            written += 1;
        }
        if let Some(mut b) = batch.take() {
            b.clear();
            // the receive loop may have gone (at the end of the run): nothing to return to
            let _ = back.send(b);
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
    sma_os::install_signal_handlers();
    let tp = ipc::Iox::open(&cfg.ipc, "logger-proc").map_err(|e| e.to_string())?;
    let node = tp.node();
    let n_inst = cfg.ctrl_ranges().len();
    let s = |leaf: &str| cfg.ipc.service(leaf);
    let e = |e: sma_ipc::IpcError| e.to_string();
    // daq last: daq-proc starts ticking when it sees this subscriber, so every other
    // subscription must already exist by then
    // every port is polled (no waits, so no publisher wakes the logger), except the
    // DAQ frames in lockstep, where the logger keeps pace with daq-proc frame by frame
    let lockstep = cfg.run.clock == sma_settings::config::ClockMode::Lockstep;
    let cmd = In::<SupplyCmd>::open_polled(&node, &s(names::SUPPLY_CMD), n_inst).map_err(e)?;
    let st = In::<CtrlState>::open_polled(&node, &s(names::CTRL_STATE), n_inst).map_err(e)?;
    let sup = In::<SupplyState>::open_polled(&node, &s(names::SUPPLY_STATE), 1).map_err(e)?;
    let dac = In::<SimDac>::open_polled(&node, &s(names::SIM_DAC), 1).map_err(e)?;
    let mut health_names: Vec<String> = vec!["daq".into(), "supply".into()];
    health_names.extend((0..n_inst).map(|i| format!("ctrl{i}")));
    let healths: Vec<In<Health>> = health_names
        .iter()
        .map(|h| In::<Health>::open_polled(&node, &s(&format!("{}/{h}", names::HEALTH)), 1))
        .collect::<Result<_, _>>()
        .map_err(e)?;
    let progress_out = sma_ipc::Out::<LoggerProgress>::open(&node, &s(names::LOGGER_PROGRESS), 1).map_err(e)?;
    let daq = if lockstep { In::<DaqFrame>::open(&node, &s(names::DAQ), 1) } else { In::<DaqFrame>::open_polled(&node, &s(names::DAQ), 1) }
        .map_err(e)?;
    let rt = sma_os::rt::apply(&cfg.rt.logger, "logger-proc").map_err(|e| e.to_string())?;
    let mut health = HealthPub::open(&tp, &cfg, "logger", role::LOGGER, rt.fifo).map_err(e)?;

    let health_topics: Vec<String> = health_names.iter().map(|h| format!("/health/{h}")).collect();
    // lockstep has no deadline to protect: the hand-off to the writer may wait
    let (mut handoff, writer_ends) = Handoff::new(args.record.as_ref().map(|_| cfg.logger.buffer_mb), lockstep);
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
            meta.insert("monotonic_ns_at_start".to_string(), sma_os::now_ns().to_string());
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
                zstd_level: cfg.logger.zstd_level,
            };
            Some(
                std::thread::Builder::new()
                    .name("mcap-writer".into())
                    .spawn(move || writer_thread(p, meta, ht, ws, writer_ends))
                    .map_err(|e| e.to_string())?,
            )
        }
        None => None,
    };
    let mut progress = LoggerProgress::zeroed();
    sma_runtime::proc::notify_ready("logger: subscribed to every service");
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
    let mut drain = |acc: &mut Vec<Account>, h_acc: &mut Vec<u64>, ho: &mut Handoff| -> Result<(u64, Option<LoggerProgress>), String> {
        let mut got = 0;
        while daq.take(&mut f_daq).map_err(e)? {
            acc[0].see(0, f_daq.seq);
            ho.push(Kind::Daq, 0, f_daq.seq, f_daq.t_sample_ns, &f_daq);
            got += 1;
        }
        if got > 0 {
            progress.daq_seq = f_daq.seq;
        }
        while cmd.take(&mut f_cmd).map_err(e)? {
            acc[1].see(f_cmd.instance as usize, f_cmd.seq);
            ho.push(Kind::Cmd, 0, f_cmd.seq, f_cmd.t_sample_ns, &f_cmd);
        }
        while st.take(&mut f_st).map_err(e)? {
            acc[2].see(f_st.instance as usize, f_st.seq);
            ho.push(Kind::State, 0, f_st.seq, f_st.t_sample_ns, &f_st);
        }
        while sup.take(&mut f_sup).map_err(e)? {
            acc[3].see(0, f_sup.seq);
            ho.push(Kind::Sup, 0, f_sup.seq, f_sup.t_sample_ns, &f_sup);
        }
        while dac.take(&mut f_dac).map_err(e)? {
            acc[4].see(0, f_dac.seq);
            ho.push(Kind::Dac, 0, f_dac.seq, f_dac.t_apply_ns, &f_dac);
        }
        for (i, h) in healths.iter().enumerate() {
            while h.take(&mut f_h).map_err(e)? {
                h_acc[i] += 1;
                ho.push(Kind::Health, i as u8, f_h.ticks, sma_os::now_ns(), &f_h);
            }
        }
        Ok((got, if got > 0 { Some(progress) } else { None }))
    };
    let n_ticks = (cfg.run.duration_s * cfg.run.rate_hz).round() as u64;
    let mut watch = sma_runtime::proc::AllocWatch::default();
    // from here on, small allocations (iceoryx2's per-sample Rc) come from the locked pool
    sma_os::alloc::arm_pool();
    let mut next_poll = sma_os::now_ns();
    while !sma_os::stop_requested() {
        if lockstep {
            daq.wait(Duration::from_millis(50));
        } else {
            // a fixed grid; a late wake-up starts it again from now (no burst of catch-up polls)
            next_poll = (next_poll + POLL_NS).max(sma_os::now_ns());
            sma_os::sleep_until_ns(next_poll);
        }
        watch.tick(stats.ticks, &health);
        if stats.ticks < sma_runtime::proc::WARMUP_TICKS {
            health.connect();
        }
        // `max dt` in the summaries: the longest time between two polls (a logger that was
        // held back for longer than its queues hold shows up here beside its gaps)
        let t_poll = sma_os::now_ns();
        stats.mark(t_poll);
        let (got, prog) = drain(&mut acc, &mut h_acc, &mut handoff)?;
        handoff.poll_done(sma_os::now_ns());
        stats.worst_cycle_ns = stats.worst_cycle_ns.max(sma_os::now_ns() - t_poll);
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
        health.tick(sma_os::now_ns(), &stats, watch.base(), 0);
    }
    // the loop is over: shutdown's own allocations (sd_notify, iceoryx2 tearing down
    // connections) are not the loop's
    watch.freeze(&health);
    sma_runtime::proc::notify_stopping("logger: stopping");
    // the last samples of the run
    std::thread::sleep(Duration::from_millis(50));
    stats.ticks += drain(&mut acc, &mut h_acc, &mut handoff)?.0;
    watch.finish(&mut stats, &health);
    stats.gaps = acc.iter().map(|a| a.gaps).sum();
    for (n, c) in health_names.iter().zip(&h_acc) {
        acc.push(Account { service: s(&format!("{}/{n}", names::HEALTH)), samples: *c, gaps: 0, last: vec![] });
    }
    drop(drain);
    // the rest goes to the writer, which then sees its input close
    let drops = handoff.finish();
    let mut recorded = 0;
    let mut segments = 0u32;
    if let Some(w) = writer {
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
    sma_runtime::proc::write_summary(args.common.summary.as_deref(), &summary);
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
    sma_runtime::proc::exit_with("logger-proc", run())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn daq(seq: u64) -> DaqFrame {
        let mut f = DaqFrame::zeroed();
        f.seq = seq;
        f.t_sample_ns = 1000 + seq;
        f.y_m[5] = seq as f64 * 0.25;
        f
    }

    #[test]
    fn batches_carry_every_sample_back_byte_for_byte() {
        let (mut h, (rx, back)) = Handoff::new(Some(4), false);
        let mut st = CtrlState::zeroed();
        st.seq = 7;
        st.t_hat[63] = 41.5;
        h.push(Kind::Daq, 0, 3, 1003, &daq(3));
        h.push(Kind::State, 0, 7, 99, &st);
        h.push(Kind::Health, 2, 11, 5, &Health::zeroed());
        // not half full and young: stays with the receive loop
        h.poll_done(sma_os::now_ns());
        assert!(rx.try_recv().is_err());
        // old enough: handed over
        h.poll_done(sma_os::now_ns() + BATCH_AGE_NS);
        let b = rx.try_recv().expect("a batch");
        let recs: Vec<_> = records(&b).collect::<Result<_, _>>().unwrap();
        assert_eq!(recs.len(), 3);
        assert_eq!((recs[0].0, recs[0].2, recs[0].3), (Kind::Daq, 3, 1003));
        assert_eq!(recs[0].4, sma_recorder::as_bytes(&daq(3)));
        assert_eq!((recs[1].0, recs[1].2, recs[1].3), (Kind::State, 7, 99));
        assert_eq!(recs[1].4, sma_recorder::as_bytes(&st));
        assert_eq!((recs[2].0, recs[2].1, recs[2].2), (Kind::Health, 2, 11));
        drop(back);
    }

    #[test]
    fn a_writer_that_falls_behind_costs_counted_drops_not_a_blocked_loop() {
        // 4 batches of 1 MiB, and a writer that never takes one
        let (mut h, (_rx, _back)) = Handoff::new(Some(4), false);
        let per_batch = BATCH_BYTES / (HEAD + std::mem::size_of::<DaqFrame>());
        let total = 10 * per_batch as u64;
        for k in 0..total {
            h.push(Kind::Daq, 0, k, k, &daq(k));
        }
        // the four batches hold what fitted; everything after is counted
        let kept = 4 * per_batch as u64;
        assert_eq!(h.drops, total - kept);
    }

    #[test]
    fn without_a_file_nothing_is_kept_or_handed_over() {
        let (mut h, (rx, _back)) = Handoff::new(None, false);
        h.push(Kind::Daq, 0, 1, 1, &daq(1));
        h.poll_done(u64::MAX);
        assert!(rx.try_recv().is_err());
        assert_eq!(h.finish(), 0);
    }

    #[test]
    fn a_cut_or_unknown_record_is_an_error_not_a_panic() {
        let (mut h, (rx, _back)) = Handoff::new(Some(4), false);
        h.push(Kind::Daq, 0, 1, 1, &daq(1));
        h.hand_over();
        let mut b = rx.try_recv().unwrap();
        b.truncate(b.len() - 1);
        assert!(records(&b).any(|r| r.is_err()));
        b[0] = 42;
        let first = records(&b).next().unwrap();
        assert!(first.unwrap_err().contains("unknown kind"));
        assert_eq!(records(&b).count(), 1, "an error ends the batch");
    }
}
