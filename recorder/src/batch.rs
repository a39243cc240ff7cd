//! The logger's batches: samples copied back to back into preallocated 1 MiB buffers by the
//! receive loop (no allocation, no lock: a pool of buffers over two bounded channels), and
//! the writer that turns batches into MCAP files, rotating them as configured and writing
//! the per-channel overview topics. A record is a 14-byte header (kind, topic index,
//! sequence, log time) and the sample's bytes.

use sma_wire::{CtrlState, DaqFrame, Health, SimDac, SimTruth, SupplyCmd, SupplyState};
use std::time::Duration;

/// What a sample in a batch is (the first byte of its record).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
#[repr(u8)]
pub enum Kind {
    /// DaqFrame.
    Daq = 0,
    /// SupplyCmd.
    Cmd = 1,
    /// CtrlState.
    State = 2,
    /// SupplyState.
    Sup = 3,
    /// SimDac.
    Dac = 4,
    /// Health.
    Health = 5,
    /// SimTruth (the simulated rig's hidden state).
    Truth = 6,
}

impl Kind {
    fn from_u8(b: u8) -> Option<Kind> {
        [Kind::Daq, Kind::Cmd, Kind::State, Kind::Sup, Kind::Dac, Kind::Health, Kind::Truth].get(b as usize).copied()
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
            Kind::Truth => size_of::<SimTruth>(),
        }
    }
}

/// A record's header in a batch: kind u8, topic index u8 (the health topics), sequence u32
/// and log time u64, little-endian; the sample's bytes follow.
pub const HEAD: usize = 14;

/// Bytes per batch handed to the writer thread. The receive loop copies samples into a
/// batch back to back (each takes its own size, 0.5-4 KiB at 64 channels), hands it over
/// whole (one wake-up of the writer per batch, not per sample) and takes an empty one back.
/// Every batch is allocated and touched at start and recycled.
pub const BATCH_BYTES: usize = 1 << 20;

/// A batch is handed over once it is half full, or this old (so that the writer, and with
/// it the file, is never far behind at low rates).
pub const BATCH_AGE_NS: u64 = 100_000_000;

/// The receive loop's side of the hand-off: the batch being filled, the pool's return
/// path, and the count of samples dropped because the writer was too far behind.
pub struct Handoff {
    /// Recording at all (without a file every push is a no-op).
    enabled: bool,
    cur: Vec<u8>,
    cur_since_ns: u64,
    full: std::sync::mpsc::SyncSender<Vec<u8>>,
    free: std::sync::mpsc::Receiver<Vec<u8>>,
    /// Lockstep: wait for the writer instead of dropping (there is no deadline to protect).
    wait: bool,
    drops: u64,
    /// A batch holding samples is handed over once it is this old (ns).
    age_ns: u64,
}

/// The writer's ends of the hand-off: full batches in, empty batches back.
pub type WriterEnds = (std::sync::mpsc::Receiver<Vec<u8>>, std::sync::mpsc::SyncSender<Vec<u8>>);

impl Handoff {
    /// A pool of `buffer_mb` MiB of batches; `None`: not recording (a pool of two).
    pub fn new(buffer_mb: Option<usize>, wait: bool) -> (Handoff, WriterEnds) {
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
        let h = Handoff {
            enabled: buffer_mb.is_some(),
            cur: batch(),
            cur_since_ns: 0,
            full: full_tx,
            free: free_rx,
            wait,
            drops: 0,
            age_ns: BATCH_AGE_NS,
        };
        (h, (full_rx, free_tx))
    }

    /// Copy one sample into the batch being filled (dropped, and counted, when the writer
    /// is too far behind and no empty batch is left).
    pub fn push<T: crate::Schema>(&mut self, kind: Kind, index: u8, seq: u64, log_time_ns: u64, v: &T) {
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
        self.cur.push(kind as u8);
        self.cur.push(index);
        self.cur.extend_from_slice(&(seq as u32).to_le_bytes());
        self.cur.extend_from_slice(&log_time_ns.to_le_bytes());
        self.cur.extend_from_slice(crate::as_bytes(v));
    }

    /// Hand batches over once they are `ns` old instead of [`BATCH_AGE_NS`] (a live view
    /// wants its samples sooner than a file does).
    pub fn set_age_ns(&mut self, ns: u64) {
        self.age_ns = ns;
    }

    /// Samples dropped so far because the consumer was too far behind.
    pub fn drops(&self) -> u64 {
        self.drops
    }

    /// After a poll: hand the batch over once it is half full or old enough.
    pub fn poll_done(&mut self, now_ns: u64) {
        // the batch's age counts from the first poll that found it holding samples
        if self.cur_since_ns == 0 && !self.cur.is_empty() {
            self.cur_since_ns = now_ns;
        }
        if self.cur.len() >= BATCH_BYTES / 2 || (!self.cur.is_empty() && now_ns >= self.cur_since_ns + self.age_ns) {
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
            self.cur_since_ns = 0;
            // never blocks: the channel has a slot for every batch of the pool
            let _ = self.full.send(batch);
        }
    }

    /// Hand over what is left, waiting for the writer, and close the writer's input.
    pub fn finish(mut self) -> u64 {
        self.wait = true;
        self.hand_over();
        self.drops
    }
}

/// The records of a batch: (kind, topic index, sequence, log time, sample bytes).
pub fn records(mut b: &[u8]) -> impl Iterator<Item = Result<(Kind, u8, u32, u64, &[u8]), String>> {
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
pub struct WriterSettings {
    /// Channels in use.
    pub channels: usize,
    /// The run's rate (Hz).
    pub rate_hz: f64,
    /// Rate of the overview topics (Hz; 0: none).
    pub overview_hz: f64,
    /// New file after this much message data (bytes; 0: never).
    pub rotate_bytes: u64,
    /// New file after this long (s; 0: never).
    pub rotate_s: f64,
    /// zstd level.
    pub zstd_level: i32,
    /// Record the simulated rig's hidden state (`/sim/truth`; simulated backend only).
    pub sim_truth: bool,
}

/// The topics of one file (segment): the same ids in every segment.
struct Topics {
    daq: u16,
    cmd: u16,
    st: u16,
    sup: u16,
    dac: u16,
    truth: Option<u16>,
    health: Vec<u16>,
    overview: crate::OverviewTopics,
}

fn open_segment(
    path: &std::path::Path,
    k: u32,
    meta: &std::collections::BTreeMap<String, String>,
    health_topics: &[String],
    ws: &WriterSettings,
) -> Result<(crate::Recorder, Topics), String> {
    let p = crate::segment_path(path, k);
    let mut m = meta.clone();
    m.insert("segment".into(), k.to_string());
    if k > 0 {
        m.insert("previous_segment".into(), crate::segment_path(path, k - 1).display().to_string());
    }
    let mut r = crate::Recorder::create_with(&p, m, ws.zstd_level).map_err(|e| e.to_string())?;
    let e = |x: crate::RecordError| x.to_string();
    let t = Topics {
        daq: r.channel::<DaqFrame>("/daq").map_err(e)?,
        cmd: r.channel::<SupplyCmd>("/supply/cmd").map_err(e)?,
        st: r.channel::<CtrlState>("/ctrl/state").map_err(e)?,
        sup: r.channel::<SupplyState>("/supply/state").map_err(e)?,
        dac: r.channel::<SimDac>("/sim/dac").map_err(e)?,
        truth: if ws.sim_truth { Some(r.channel::<SimTruth>("/sim/truth").map_err(e)?) } else { None },
        health: health_topics.iter().map(|t| r.channel::<Health>(t)).collect::<Result<_, _>>().map_err(e)?,
        overview: crate::OverviewTopics::new(&mut r, ws.channels, ws.rate_hz, ws.overview_hz).map_err(e)?,
    };
    Ok((r, t))
}

/// The writer thread's work: every batch into the file (rotating as configured) until
/// the receive loop closes its end. Returns the last file (unfinished, for the logger's
/// accounts), the messages written and the number of files.
pub fn write_batches(
    path: std::path::PathBuf,
    meta: std::collections::BTreeMap<String, String>,
    health_topics: Vec<String>,
    ws: WriterSettings,
    (rx, back): WriterEnds,
) -> Result<(crate::Recorder, u64, u32), String> {
    let mut segment = 0u32;
    let (mut r, mut t) = open_segment(&path, segment, &meta, &health_topics, &ws)?;
    let mut opened = std::time::Instant::now();
    let e = |x: crate::RecordError| x.to_string();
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
                Kind::Truth => t.truth.ok_or("a /sim/truth sample in a recording without the topic")?,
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

#[cfg(test)]
mod tests {
    use super::*;
    use sma_wire::{CtrlState, DaqFrame, Health};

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
        h.poll_done(1_000);
        assert!(rx.try_recv().is_err());
        // old enough: handed over
        h.poll_done(1_000 + BATCH_AGE_NS);
        let b = rx.try_recv().expect("a batch");
        let recs: Vec<_> = records(&b).collect::<Result<_, _>>().unwrap();
        assert_eq!(recs.len(), 3);
        assert_eq!((recs[0].0, recs[0].2, recs[0].3), (Kind::Daq, 3, 1003));
        assert_eq!(recs[0].4, crate::as_bytes(&daq(3)));
        assert_eq!((recs[1].0, recs[1].2, recs[1].3), (Kind::State, 7, 99));
        assert_eq!(recs[1].4, crate::as_bytes(&st));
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
