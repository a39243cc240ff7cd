//! The MCAP recorder: one library for logger-proc and `smactl`.
//!
//! Every wire type is a padding-free little-endian `#[repr(C)]` struct of scalars and fixed
//! arrays, which is byte for byte a ROS 1 message; so each is declared with a `ros1msg`
//! schema (below) and its shared-memory bytes are copied straight into the file. Foxglove,
//! the Python `mcap-ros1-support` decoder and the JS decoders all read and plot it, e.g.
//! `/daq.y_m[3]` or `/ctrl/state.t_hat[0]`.
//!
//! Writer settings (docs/recordings.md): zstd on the writer's own thread
//! (`compression_threads(0)`) at a fast negative level by default ([`DEFAULT_ZSTD_LEVEL`]),
//! 4 MiB chunks, message indexes and CRCs on, a 1 MiB
//! buffered file, a flush (closing the current chunk) about once a second with `sync_data` on
//! a helper thread (the writer never waits for the disk), so
//! a crash or power loss costs at most the last second, and `finish()` on the way out.

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use sma_wire::{CtrlState, DaqFrame, Health, SimDac, SimTruth, SupplyCmd, SupplyState, MAX_CHANNELS};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A wire type's schema: its name and its ROS 1 message definition.
pub trait Schema: Copy {
    /// Schema name, e.g. `sma/DaqFrame`.
    const NAME: &'static str;
    /// The ROS 1 `.msg` text, field for field in the struct's order.
    fn definition() -> String;
}

fn arr(t: &str, name: &str) -> String {
    format!("{t}[{MAX_CHANNELS}] {name}\n")
}

impl Schema for DaqFrame {
    const NAME: &'static str = "sma/DaqFrame";
    fn definition() -> String {
        let mut s = String::from("uint64 seq\nuint64 t_sample_ns\nuint64 t_publish_ns\nfloat64 t_s\nuint32 n_channels\nuint32 flags\n");
        s += &arr("float64", "y_m");
        s += &arr("float64", "i_meas_a");
        s += &arr("uint16", "y_code");
        s += &arr("uint16", "i_code");
        s
    }
}

impl Schema for SupplyCmd {
    const NAME: &'static str = "sma/SupplyCmd";
    fn definition() -> String {
        let mut s = String::from(
            "uint64 seq\nuint64 t_sample_ns\nuint64 t_daq_publish_ns\nuint64 t_ctrl_recv_ns\nuint64 t_ctrl_publish_ns\nuint32 instance\nuint32 ch_begin\nuint32 ch_end\nuint32 pad\n",
        );
        s += &arr("float64", "i_cmd_a");
        s += &arr("float64", "t_hat_c");
        s += &arr("float64", "y_m");
        s
    }
}

impl Schema for CtrlState {
    const NAME: &'static str = "sma/CtrlState";
    fn definition() -> String {
        let mut s = String::from(
            "uint64 seq\nuint64 t_sample_ns\nuint64 compute_ns\nuint32 instance\nuint32 ch_begin\nuint32 ch_end\nuint32 pad\n",
        );
        for f in ["r", "y", "y_hat", "t_hat", "t_r", "u", "i_cmd", "eps"] {
            s += &arr("float64", f);
        }
        s
    }
}

impl Schema for SupplyState {
    const NAME: &'static str = "sma/SupplyState";
    fn definition() -> String {
        let mut s = String::from("uint64 seq\nuint64 t_sample_ns\nuint64 t_supply_recv_ns\nuint64 t_apply_ns\nuint32 n_channels\nuint32 fault\nuint64 rejected\n");
        s += &arr("float64", "i_applied_a");
        s += &arr("float64", "v_prog");
        s
    }
}

impl Schema for SimDac {
    const NAME: &'static str = "sma/SimDac";
    fn definition() -> String {
        let mut s = String::from("uint64 seq\nuint64 t_apply_ns\n");
        s += &arr("float64", "v_prog");
        s
    }
}

impl Schema for SimTruth {
    const NAME: &'static str = "sma/SimTruth";
    fn definition() -> String {
        let mut s = String::from("uint64 seq\nuint64 t_sample_ns\nfloat64 t_s\nuint32 n_channels\nuint32 pad\n");
        for f in ["t_wire_c", "xi", "i_wire_a", "y_true_m"] {
            s += &arr("float64", f);
        }
        s
    }
}

impl Schema for Health {
    const NAME: &'static str = "sma/Health";
    fn definition() -> String {
        "uint32 pid\nuint32 role\nuint64 ticks\nuint64 deadline_misses\nuint64 worst_cycle_ns\nuint64 gaps\nuint64 loop_allocs\nuint64 max_interval_ns\nuint32 fault\nuint32 realtime\n".into()
    }
}

/// The bytes of a wire value.
pub fn as_bytes<T: Schema>(v: &T) -> &[u8] {
    // SAFETY: every `Schema` type is a padding-free `#[repr(C)]` struct of integers and
    // floats (checked by the size tests in sma_wire and below), so all its bytes are
    // initialised; the slice lives as long as `v`.
    unsafe { std::slice::from_raw_parts(v as *const T as *const u8, std::mem::size_of::<T>()) }
}

/// Recorder errors.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Creating or writing the file.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The MCAP writer refused.
    #[error("{path}: mcap: {source}")]
    Mcap {
        /// File.
        path: PathBuf,
        /// Cause.
        source: mcap::McapError,
    },
}

/// One channel's decimated view (topic `/overview/chNN`): what a reviewer plots over a long
/// run without loading every tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Overview {
    /// DAQ tick.
    pub seq: u64,
    /// DAQ sample time (ns).
    pub t_sample_ns: u64,
    /// Time (s) of the tick.
    pub t_s: f64,
    /// Reference (m).
    pub r: f64,
    /// Measured displacement (m).
    pub y: f64,
    /// Model prediction (m).
    pub y_hat: f64,
    /// Temperature estimate.
    pub t_hat: f64,
    /// Target temperature.
    pub t_r: f64,
    /// Commanded current (A).
    pub i_cmd: f64,
}

impl Overview {
    /// Channel `ch` of controller state `st`, whose ticks are `dt` s apart.
    pub fn of(st: &CtrlState, ch: usize, dt: f64) -> Overview {
        Overview {
            seq: st.seq,
            t_sample_ns: st.t_sample_ns,
            t_s: st.seq as f64 * dt,
            r: st.r[ch],
            y: st.y[ch],
            y_hat: st.y_hat[ch],
            t_hat: st.t_hat[ch],
            t_r: st.t_r[ch],
            i_cmd: st.i_cmd[ch],
        }
    }

    /// Whether tick `seq` carries an overview when one is taken every `every` ticks.
    pub fn due(seq: u64, every: u64) -> bool {
        seq.is_multiple_of(every)
    }

    /// Ticks between two overview messages at `overview_hz` (None when it is 0: no overview).
    pub fn every(rate_hz: f64, overview_hz: f64) -> Option<u64> {
        (overview_hz > 0.0).then(|| (rate_hz / overview_hz).round().max(1.0) as u64)
    }
}

impl Schema for Overview {
    const NAME: &'static str = "sma/Overview";
    fn definition() -> String {
        let mut s = String::from("uint64 seq\nuint64 t_sample_ns\n");
        for f in ["t_s", "r", "y", "y_hat", "t_hat", "t_r", "i_cmd"] {
            s += &format!("float64 {f}\n");
        }
        s
    }
}

/// The decimated overview topics of a recording, one per channel.
pub struct OverviewTopics {
    channels: Vec<u16>,
    every: u64,
    dt: f64,
}

impl OverviewTopics {
    /// Add `/overview/ch00`.. for `n` channels, one message per channel every
    /// `rate_hz / overview_hz` ticks (none when `overview_hz` is 0).
    pub fn new(r: &mut Recorder, n: usize, rate_hz: f64, overview_hz: f64) -> Result<OverviewTopics, RecordError> {
        let Some(every) = Overview::every(rate_hz, overview_hz) else {
            return Ok(OverviewTopics { channels: Vec::new(), every: u64::MAX, dt: 1.0 / rate_hz });
        };
        let channels = (0..n).map(|c| r.channel::<Overview>(&format!("/overview/ch{c:02}"))).collect::<Result<_, _>>()?;
        Ok(OverviewTopics { channels, every, dt: 1.0 / rate_hz })
    }

    /// Ticks between two overview messages.
    pub fn every(&self) -> u64 {
        self.every
    }

    /// Write the overview of the channels `st` carries, on every `every`-th tick.
    pub fn write(&self, r: &mut Recorder, st: &CtrlState) -> Result<(), RecordError> {
        if self.channels.is_empty() || !Overview::due(st.seq, self.every) {
            return Ok(());
        }
        for ch in st.ch_begin as usize..(st.ch_end as usize).min(self.channels.len()) {
            r.write(self.channels[ch], st.seq as u32, st.t_sample_ns, &Overview::of(st, ch, self.dt))?;
        }
        Ok(())
    }
}

/// The file of segment `k` of a rotated recording: `path` itself for segment 0, then
/// `<stem>-001.mcap`, `<stem>-002.mcap`, ... beside it.
pub fn segment_path(path: &Path, k: u32) -> PathBuf {
    if k == 0 {
        return path.to_path_buf();
    }
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into());
    let ext = path.extension().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mcap".into());
    path.with_file_name(format!("{stem}-{k:03}.{ext}"))
}

/// An open recording.
pub struct Recorder {
    path: PathBuf,
    w: Writer<BufWriter<File>>,
    sync_handle: File,
    /// Asks the syncer thread for an fsync (which can take a second under writeback
    /// pressure: the writer must not wait for it, or its queue overflows at high rates).
    syncer: Option<std::sync::mpsc::SyncSender<()>>,
    syncer_thread: Option<std::thread::JoinHandle<()>>,
    last_sync: Instant,
    sync_every: Duration,
    /// Messages written.
    pub messages: u64,
    /// Message bytes written (before compression).
    pub message_bytes: u64,
}

pub mod batch;
pub mod config;
pub use config::{LoggerConfig, DEFAULT_ZSTD_LEVEL, ZSTD_LEVELS};

impl Recorder {
    /// Create `path` and write `metadata` (e.g. the rig config, version, host) as a metadata
    /// record named `recording`, compressing at [`DEFAULT_ZSTD_LEVEL`].
    pub fn create(path: &Path, metadata: BTreeMap<String, String>) -> Result<Self, RecordError> {
        Self::create_with(path, metadata, DEFAULT_ZSTD_LEVEL)
    }

    /// [`Recorder::create`] at zstd level `zstd_level` (within [`ZSTD_LEVELS`]; a level
    /// outside is clamped into it).
    pub fn create_with(path: &Path, metadata: BTreeMap<String, String>, zstd_level: i32) -> Result<Self, RecordError> {
        let io = |source| RecordError::Io { path: path.to_path_buf(), source };
        let mc = |source| RecordError::Mcap { path: path.to_path_buf(), source };
        let file = File::create(path).map_err(io)?;
        let sync_handle = file.try_clone().map_err(io)?;
        let bg = file.try_clone().map_err(io)?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<()>(1);
        let syncer_thread = std::thread::Builder::new()
            .name("mcap-fsync".into())
            .spawn(move || {
                while rx.recv().is_ok() {
                    let _ = bg.sync_data();
                }
            })
            .map_err(io)?;
        let mut w = WriteOptions::new()
            // zstd, not lz4: lz4 wrote fewer messages per second than zstd's fast levels
            // (262 000 against 324 000-370 000) for a bigger file (ratio 1.63 against 1.85).
            // mcap 0.26 takes the level as a u32 and hands it to zstd `as i32`
            // (write.rs, `zstd_encoder`), so a negative level goes through the cast; the test
            // `a_fast_level_reaches_zstd` checks that it does.
            .compression(Some(Compression::Zstd))
            .compression_level(zstd_level.clamp(*ZSTD_LEVELS.start(), *ZSTD_LEVELS.end()) as u32)
            .compression_threads(0)
            .chunk_size(Some(4 << 20))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mc)?;
        w.write_metadata(&Metadata { name: "recording".into(), metadata }).map_err(mc)?;
        Ok(Recorder {
            path: path.to_path_buf(),
            w,
            sync_handle,
            syncer: Some(tx),
            syncer_thread: Some(syncer_thread),
            last_sync: Instant::now(),
            sync_every: Duration::from_secs(1),
            messages: 0,
            message_bytes: 0,
        })
    }

    /// Add a topic carrying `T`.
    pub fn channel<T: Schema>(&mut self, topic: &str) -> Result<u16, RecordError> {
        self.raw_channel(topic, T::NAME, &T::definition())
    }

    /// Add a topic whose ROS 1 schema is `schema_name` with definition `definition` (a
    /// schema learnt at run time, e.g. from a live bridge).
    pub fn raw_channel(&mut self, topic: &str, schema_name: &str, definition: &str) -> Result<u16, RecordError> {
        let mc = |source| RecordError::Mcap { path: self.path.clone(), source };
        let sid = self.w.add_schema(schema_name, "ros1msg", definition.as_bytes()).map_err(mc)?;
        let mc = |source| RecordError::Mcap { path: self.path.clone(), source };
        self.w.add_channel(sid, topic, "ros1", &BTreeMap::new()).map_err(mc)
    }

    /// Write one message.
    pub fn write<T: Schema>(&mut self, channel: u16, sequence: u32, log_time_ns: u64, v: &T) -> Result<(), RecordError> {
        self.write_bytes(channel, sequence, log_time_ns, as_bytes(v))
    }

    /// Write one message given as its bytes ([`as_bytes`] of the channel's type, e.g. copied
    /// through a buffer).
    pub fn write_bytes(&mut self, channel: u16, sequence: u32, log_time_ns: u64, bytes: &[u8]) -> Result<(), RecordError> {
        self.w
            .write_to_known_channel(
                &MessageHeader { channel_id: channel, sequence, log_time: log_time_ns, publish_time: log_time_ns },
                bytes,
            )
            .map_err(|source| RecordError::Mcap { path: self.path.clone(), source })?;
        self.messages += 1;
        self.message_bytes += bytes.len() as u64;
        Ok(())
    }

    /// Once a second: close the current chunk, flush and fsync (a crash then loses at most
    /// about a second).
    pub fn maybe_sync(&mut self) -> Result<(), RecordError> {
        if self.last_sync.elapsed() >= self.sync_every {
            self.sync()?;
        }
        Ok(())
    }

    /// Flush and fsync now.
    pub fn sync(&mut self) -> Result<(), RecordError> {
        self.last_sync = Instant::now();
        self.w.flush().map_err(|source| RecordError::Mcap { path: self.path.clone(), source })?;
        // fsync in the background; one pending request is enough
        if let Some(tx) = &self.syncer {
            let _ = tx.try_send(());
        }
        Ok(())
    }

    /// Write a metadata record (closes the current chunk).
    pub fn metadata(&mut self, name: &str, m: BTreeMap<String, String>) -> Result<(), RecordError> {
        self.w
            .write_metadata(&Metadata { name: name.into(), metadata: m })
            .map_err(|source| RecordError::Mcap { path: self.path.clone(), source })
    }

    /// Bytes in the file as of the last flush.
    pub fn file_len(&self) -> u64 {
        self.sync_handle.metadata().map(|m| m.len()).unwrap_or(0)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write the summary and footer.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.w.finish().map_err(|source| RecordError::Mcap { path: self.path.clone(), source })?;
        drop(self.syncer.take());
        if let Some(t) = self.syncer_thread.take() {
            let _ = t.join();
        }
        self.sync_handle.sync_data().map_err(|source| RecordError::Io { path: self.path.clone(), source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bytes a ROS 1 definition of scalars and fixed arrays occupies.
    fn ros1_size(def: &str) -> usize {
        def.lines()
            .map(|l| {
                let ty = l.split_whitespace().next().unwrap();
                let (base, n) = match ty.split_once('[') {
                    Some((b, rest)) => (b, rest.trim_end_matches(']').parse::<usize>().unwrap()),
                    None => (ty, 1),
                };
                let sz = match base {
                    "uint64" | "int64" | "float64" => 8,
                    "uint32" | "int32" | "float32" => 4,
                    "uint16" | "int16" => 2,
                    "uint8" | "int8" | "bool" => 1,
                    other => panic!("unexpected type {other}"),
                };
                sz * n
            })
            .sum()
    }

    #[test]
    fn every_schema_describes_exactly_the_structs_bytes() {
        use std::mem::size_of;
        assert_eq!(ros1_size(&DaqFrame::definition()), size_of::<DaqFrame>());
        assert_eq!(ros1_size(&SupplyCmd::definition()), size_of::<SupplyCmd>());
        assert_eq!(ros1_size(&CtrlState::definition()), size_of::<CtrlState>());
        assert_eq!(ros1_size(&SupplyState::definition()), size_of::<SupplyState>());
        assert_eq!(ros1_size(&SimDac::definition()), size_of::<SimDac>());
        assert_eq!(ros1_size(&SimTruth::definition()), size_of::<SimTruth>());
        assert_eq!(ros1_size(&Health::definition()), size_of::<Health>());
        assert_eq!(ros1_size(&Overview::definition()), size_of::<Overview>());
    }

    #[test]
    fn a_recording_reads_back_with_its_messages_and_metadata() {
        let dir = std::env::temp_dir().join(format!("rec-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.mcap");
        let mut r = Recorder::create(&p, BTreeMap::from([("rig".into(), "test".into())])).unwrap();
        let ch = r.channel::<DaqFrame>("/daq").unwrap();
        let mut f = DaqFrame::zeroed();
        for k in 0..100u64 {
            f.seq = k;
            f.y_m[3] = k as f64 * 0.5;
            r.write(ch, k as u32, 1000 + k, &f).unwrap();
        }
        r.finish().unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let mut n = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            assert_eq!(m.channel.topic, "/daq");
            assert_eq!(m.data.len(), std::mem::size_of::<DaqFrame>());
            let seq = u64::from_le_bytes(m.data[0..8].try_into().unwrap());
            assert_eq!(seq, n);
            n += 1;
        }
        assert_eq!(n, 100);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// The longest prefix of an MCAP file that is safe to hand to the `mcap` reader.
///
/// The reader trusts a chunk header's `uncompressed_size` and reserves that much memory
/// before decompressing, so one flipped bit in a damaged file can ask for terabytes and
/// abort the process (found by this crate's fuzz test). This walks the top-level records
/// and cuts the file at the first record that runs past the end or at the first chunk that
/// does not check out: uncompressed size above 256 MiB (far beyond the 4 MiB chunks written
/// here), an uncompressed chunk whose two sizes disagree, or a zstd chunk that does not
/// decompress to exactly its declared size under that cap. What follows the cut is treated
/// as damage, as after a crash.
pub fn safe_prefix(bytes: &[u8]) -> &[u8] {
    const MAGIC: usize = 8;
    const MAX_UNCOMPRESSED: u64 = 256 << 20;
    if bytes.len() < MAGIC {
        return bytes;
    }
    let u64_at = |i: usize| bytes.get(i..i + 8).map(|b| u64::from_le_bytes(b.try_into().unwrap()));
    let u32_at = |i: usize| bytes.get(i..i + 4).map(|b| u32::from_le_bytes(b.try_into().unwrap()));
    let mut pos = MAGIC;
    while pos < bytes.len() {
        if bytes.len() - pos == MAGIC && bytes[pos..] == bytes[..MAGIC] {
            return bytes; // the end magic after the footer
        }
        let (Some(&op), Some(len)) = (bytes.get(pos), u64_at(pos + 1)) else { return &bytes[..pos] };
        let body = pos + 9;
        let Some(end) = (body as u64).checked_add(len).filter(|e| *e <= bytes.len() as u64) else {
            return &bytes[..pos];
        };
        if op == 0x06 {
            // chunk: start u64, end u64, uncompressed_size u64, crc u32, compression str, records u64 + bytes
            let ok = (|| {
                let usize_ = u64_at(body + 16)?;
                let clen = u32_at(body + 28)? as usize;
                let comp = bytes.get(body + 32..body + 32 + clen)?;
                let rlen = u64_at(body + 32 + clen)?;
                let start = body + 40 + clen;
                let records = bytes.get(start..start.checked_add(usize::try_from(rlen).ok()?)?)?;
                if usize_ > MAX_UNCOMPRESSED {
                    return Some(false);
                }
                Some(match comp {
                    b"" => rlen == usize_ && records_sane(records),
                    // a corrupted zstd stream can make the reader's decompressor ask for
                    // absurd memory: decompress once here with a hard cap instead
                    b"zstd" => zstd::bulk::decompress(records, usize_ as usize)
                        .map(|d| d.len() as u64 == usize_ && records_sane(&d))
                        .unwrap_or(false),
                    _ => false, // this recorder writes only zstd or uncompressed chunks
                })
            })();
            if ok != Some(true) {
                return &bytes[..pos];
            }
        } else if !record_sane(op, &bytes[body..end as usize]) {
            return &bytes[..pos];
        }
        pos = end as usize;
    }
    bytes
}

/// Whether every record of a chunk's record stream is well-formed ([`record_sane`]).
fn records_sane(mut b: &[u8]) -> bool {
    while !b.is_empty() {
        let Some((&op, rest)) = b.split_first() else { return false };
        let Some(len) = rest.get(..8).map(|l| u64::from_le_bytes(l.try_into().unwrap())) else { return false };
        let Some(body) = usize::try_from(len).ok().and_then(|l| rest.get(8..8usize.checked_add(l)?)) else { return false };
        if op == 0x06 || !record_sane(op, body) {
            return false; // no chunk inside a chunk
        }
        b = &rest[8 + body.len()..];
    }
    true
}

/// A bounds-checked reader over one record's body.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let (h, t) = (self.0.get(..n)?, self.0.get(n..)?);
        self.0 = t;
        Some(h)
    }
    fn fixed(&mut self, n: usize) -> Option<()> {
        self.take(n).map(|_| ())
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4).map(|b| u32::from_le_bytes(b.try_into().unwrap()))
    }
    fn u64(&mut self) -> Option<u64> {
        self.take(8).map(|b| u64::from_le_bytes(b.try_into().unwrap()))
    }
    /// A u32-length-prefixed string or byte array.
    fn str(&mut self) -> Option<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    /// A u32-byte-length-prefixed map or array whose entries `entry` reads.
    fn group(&mut self, entry: impl Fn(&mut Fields<'a>) -> Option<()>) -> Option<()> {
        let n = self.u32()? as usize;
        let mut g = Fields(self.take(n)?);
        while !g.0.is_empty() {
            entry(&mut g)?;
        }
        Some(())
    }
    fn str_map(&mut self) -> Option<()> {
        self.group(|g| g.str().and_then(|_| g.str()).map(|_| ()))
    }
}

/// Whether a record's variable-length fields (strings, byte arrays, maps, arrays) all fit
/// inside its body: the mcap crate sizes its allocations from those lengths, and a
/// corrupted one made it ask for 8e18 bytes and abort. Opcodes per the MCAP specification.
fn record_sane(op: u8, body: &[u8]) -> bool {
    let mut f = Fields(body);
    let ok = match op {
        0x01 => f.str().and_then(|_| f.str()).map(|_| ()), // header
        0x02 => f.fixed(20),                               // footer
        0x03 => f.fixed(2).and_then(|_| f.str()).and_then(|_| f.str()).and_then(|_| f.str()).map(|_| ()), // schema
        0x04 => f.fixed(4).and_then(|_| f.str()).and_then(|_| f.str()).and_then(|_| f.str_map()), // channel
        0x05 => f.fixed(22),                               // message
        0x07 => f.fixed(2).and_then(|_| f.group(|g| g.fixed(16))), // message index
        0x08 => f.fixed(32).and_then(|_| f.group(|g| g.fixed(10))).and_then(|_| f.fixed(8)).and_then(|_| f.str()).and_then(|_| f.fixed(16)), // chunk index
        0x09 => f.fixed(16).and_then(|_| f.str()).and_then(|_| f.str()).and_then(|_| {
            let n = usize::try_from(f.u64()?).ok()?;
            f.take(n)?;
            f.fixed(4)
        }), // attachment
        0x0A => f.fixed(40).and_then(|_| f.str()).and_then(|_| f.str()).map(|_| ()), // attachment index
        0x0B => f.fixed(42).and_then(|_| f.group(|g| g.fixed(10))),                  // statistics
        0x0C => f.str().and_then(|_| f.str_map()),                                   // metadata
        0x0D => f.fixed(16).and_then(|_| f.str()).map(|_| ()),                       // metadata index
        0x0E => f.fixed(17),                                                         // summary offset
        0x0F => f.fixed(4),                                                          // data end
        _ => Some(()),                                                               // unknown: skipped by readers
    };
    ok.is_some()
}

/// Reading a recording back (replay, report, tests).
pub mod read {
    use super::Schema;
    use sma_wire::{DaqFrame, SimDac, SimTruth, SupplyCmd, SupplyState};
    use std::collections::BTreeMap;
    use std::path::Path;

    /// The parts of a recording that replay and review need.
    #[derive(Default)]
    pub struct Recording {
        /// Metadata records by name.
        pub metadata: BTreeMap<String, BTreeMap<String, String>>,
        /// DAQ frames in file order.
        pub daq: Vec<DaqFrame>,
        /// Supply commands in file order.
        pub cmd: Vec<SupplyCmd>,
        /// Supply states in file order.
        pub supply: Vec<SupplyState>,
        /// Output writes in file order (including the 0 A writes that answer no tick).
        pub dac: Vec<SimDac>,
        /// The simulated rig's hidden state per tick (empty for hardware recordings).
        pub truth: Vec<SimTruth>,
        /// Messages per topic.
        pub counts: BTreeMap<String, u64>,
    }

    /// A recording that cannot be read, naming the file.
    #[derive(Debug, thiserror::Error)]
    pub enum ReadError {
        /// The file could not be read.
        #[error("{path}: {source}")]
        Io {
            /// The file.
            path: std::path::PathBuf,
            /// The OS error.
            #[source]
            source: std::io::Error,
        },
        /// A record's lengths run past the end: the writer was cut off.
        #[error("{path}: damaged after byte {valid} of {len} (try smactl recover)")]
        Damaged {
            /// The file.
            path: std::path::PathBuf,
            /// Bytes that hold together.
            valid: usize,
            /// The file's length.
            len: usize,
        },
        /// The MCAP reader's own error.
        #[error("{path}: {why} (not an MCAP file, or a damaged one? try smactl recover)")]
        Mcap {
            /// The file.
            path: std::path::PathBuf,
            /// The reader's message.
            why: String,
        },
        /// A message of the wrong size for its schema.
        #[error("{path}: topic {topic}: a {got}-byte message where {schema} takes {want} bytes (recorded by another build?)")]
        WrongSize {
            /// The file.
            path: std::path::PathBuf,
            /// The topic.
            topic: String,
            /// The schema.
            schema: &'static str,
            /// Bytes in the message.
            got: usize,
            /// Bytes of the type.
            want: usize,
        },
    }

    fn decode<T: Schema>(data: &[u8], topic: &str, path: &Path) -> Result<T, ReadError> {
        if data.len() != std::mem::size_of::<T>() {
            return Err(ReadError::WrongSize {
                path: path.to_path_buf(),
                topic: topic.to_string(),
                schema: T::NAME,
                got: data.len(),
                want: std::mem::size_of::<T>(),
            });
        }
        // SAFETY: T is a padding-free repr(C) struct of integers and floats, for which every
        // bit pattern is valid; the length was checked; read_unaligned copes with any offset.
        Ok(unsafe { std::ptr::read_unaligned(data.as_ptr() as *const T) })
    }

    impl Recording {
        /// Read `path` (a complete recording; `smactl recover` repairs a damaged one first).
        pub fn open(path: &Path) -> Result<Recording, ReadError> {
            let all = std::fs::read(path).map_err(|source| ReadError::Io { path: path.to_path_buf(), source })?;
            Self::from_bytes(&all, path)
        }

        /// Read a recording held in memory (`path` names it in errors).
        pub fn from_bytes(all: &[u8], path: &Path) -> Result<Recording, ReadError> {
            let bytes = super::safe_prefix(all);
            if bytes.len() < all.len() {
                return Err(ReadError::Damaged { path: path.to_path_buf(), valid: bytes.len(), len: all.len() });
            }
            let mcap_err = |e: mcap::McapError| ReadError::Mcap { path: path.to_path_buf(), why: e.to_string() };
            let mut r = Recording::default();
            let stream = mcap::MessageStream::new(bytes).map_err(mcap_err)?;
            for m in stream {
                let m = m.map_err(mcap_err)?;
                let topic = m.channel.topic.as_str();
                *r.counts.entry(topic.to_string()).or_default() += 1;
                match topic {
                    "/daq" => r.daq.push(decode(&m.data, topic, path)?),
                    "/supply/cmd" => r.cmd.push(decode(&m.data, topic, path)?),
                    "/supply/state" => r.supply.push(decode(&m.data, topic, path)?),
                    "/sim/dac" => r.dac.push(decode(&m.data, topic, path)?),
                    "/sim/truth" => r.truth.push(decode(&m.data, topic, path)?),
                    _ => {}
                }
            }
            for rec in mcap::read::LinearReader::new(bytes).map_err(mcap_err)? {
                if let Ok(mcap::records::Record::Metadata(md)) = rec {
                    r.metadata.insert(md.name.clone(), md.metadata.clone());
                }
            }
            Ok(r)
        }

        /// The rig configuration the recording was made with (TOML text).
        pub fn config_toml(&self) -> Option<&str> {
            self.metadata.get("recording").and_then(|m| m.get("config_toml")).map(String::as_str)
        }
    }
}
