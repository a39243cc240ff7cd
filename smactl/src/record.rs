//! `smactl record --zenoh ENDPOINT --out FILE.mcap`: record one rig, or every rig, from
//! another host through the rigs' bridges (bridge-proc's Zenoh side).
//!
//! The recorder asks each rig for its schemas (`sma/<rig>/schema/**`) and its run's
//! metadata (`sma/<rig>/recording`), subscribes to `sma/<rig>/**`, and writes every sample
//! with the sequence and log time its header carries, so the file reads like logger-proc's:
//! one rig's topics as they are (`/ctrl/state`), several rigs' prefixed by the rig
//! (`/rig0/ctrl/state`, each rig's metadata as `recording/<rig>`). `smactl report` reads
//! both (`--rig` picks a rig of a file holding several).

use sma_live::SchemaReply;
use sma_recorder::Recorder;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// What a recording from Zenoh wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordReport {
    /// The file.
    pub file: String,
    /// Rigs recorded.
    pub rigs: Vec<String>,
    /// Messages written, by (prefixed) topic.
    pub messages: BTreeMap<String, u64>,
    /// Samples dropped because the writer fell behind (bounded queue full).
    pub dropped: u64,
    /// Samples without a valid header, or of a topic no schema was had for.
    pub unreadable: u64,
    /// Seconds recorded.
    pub seconds: f64,
}

/// One sample on its way to the writer.
struct Got {
    key: String,
    payload: Vec<u8>,
    header: Option<Vec<u8>>,
}

/// What every rig answered: its schemas by topic and its metadata.
#[derive(Default)]
struct Rig {
    schemas: HashMap<String, SchemaReply>,
    metadata: Option<BTreeMap<String, String>>,
}

fn ask_rigs(session: &zenoh::Session, rig: &str, timeout: Duration, rigs: &mut BTreeMap<String, Rig>) -> anyhow::Result<()> {
    let replies =
        session.get(format!("sma/{rig}/schema/**")).timeout(timeout).wait().map_err(|e| anyhow::anyhow!("zenoh schema query: {e}"))?;
    while let Ok(r) = replies.recv() {
        let Ok(sample) = r.result() else { continue };
        let key = sample.key_expr().as_str().to_string();
        let Some(name) = key.strip_prefix("sma/").and_then(|k| k.split('/').next()) else { continue };
        if let Ok(s) = serde_json::from_slice::<SchemaReply>(&sample.payload().to_bytes()) {
            rigs.entry(name.to_string()).or_default().schemas.insert(s.topic.clone(), s);
        }
    }
    let replies =
        session.get(format!("sma/{rig}/recording")).timeout(timeout).wait().map_err(|e| anyhow::anyhow!("zenoh metadata query: {e}"))?;
    while let Ok(r) = replies.recv() {
        let Ok(sample) = r.result() else { continue };
        let key = sample.key_expr().as_str().to_string();
        let Some(name) = key.strip_prefix("sma/").and_then(|k| k.split('/').next()) else { continue };
        if let Ok(m) = serde_json::from_slice::<BTreeMap<String, String>>(&sample.payload().to_bytes()) {
            rigs.entry(name.to_string()).or_default().metadata = Some(m);
        }
    }
    Ok(())
}

/// How long a rig that answered the schema query may take to send its first sample before
/// the recording's length is counted for it from the subscription instead (a rig whose
/// bridge answered and then died must not hold the recording open).
const FIRST_SAMPLE_GRACE_S: f64 = 2.0;

/// How long past its length (wall time from its first sample) a recording waits for a rig's
/// late deliveries before it ends without them (a rig whose bridge died mid-recording).
const LATE_GRACE_S: f64 = 2.0;

/// How long a recording still takes a rig's samples after its first one stamped past the
/// length: its topics travel as separate keys, and one topic's last sample inside the
/// length may arrive just after another's first outside it.
const DRAIN_S: f64 = 0.2;

/// Which samples a recording of a given length keeps, and when it is done. The length counts
/// for each topic of each rig in the rig's own sample time from that topic's first sample:
/// the samples stamped within the length are kept however late they arrive, and a rig is
/// done once every topic it has sent has delivered one stamped past the length (and
/// [`DRAIN_S`] has passed). Counted in wall time, a loaded machine's late deliveries were
/// cut off at the end (a two-rig CI run kept 449 of a 100 Hz rig's 500 states in 5 s); a
/// clock started at the subscription took off the first half second of a bridge whose link
/// came up later; and one clock per rig, started by whichever topic came first, kept 471
/// states where the state topic's first sample was stamped 0.29 s after another topic's.
#[derive(Debug)]
struct Clock {
    subscribed: Instant,
    /// The length (s); None: until a signal.
    length: Option<f64>,
    /// The rigs that answered before the subscription, and what they have sent so far.
    rigs: BTreeMap<String, Option<RigClock>>,
}

/// A rig's clock: when its first sample of any topic arrived, and per topic the sample time
/// (ns) of its first sample and when its first stamped past the length arrived.
#[derive(Debug)]
struct RigClock {
    arrived: Instant,
    topics: BTreeMap<String, (u64, Option<Instant>)>,
}

impl Clock {
    fn new(subscribed: Instant, length: Option<f64>, rigs: impl IntoIterator<Item = String>) -> Clock {
        Clock { subscribed, length, rigs: rigs.into_iter().map(|r| (r, None)).collect() }
    }

    /// A sample of `rig`'s `topic` stamped `log_time_ns` arrived at `now`: whether it lies
    /// within the length of that topic's first sample and is kept (every sample without a
    /// length). A rig that came up after the start is kept whole and does not hold the
    /// recording open.
    fn keep(&mut self, rig: &str, topic: &str, log_time_ns: u64, now: Instant) -> bool {
        let Some(d) = self.length else { return true };
        let Some(slot) = self.rigs.get_mut(rig) else { return true };
        let rc = slot.get_or_insert_with(|| RigClock { arrived: now, topics: BTreeMap::new() });
        if !rc.topics.contains_key(topic) {
            rc.topics.insert(topic.to_string(), (log_time_ns, None));
        }
        let (t0, past) = rc.topics.get_mut(topic).expect("inserted above");
        // a topic's samples may arrive a little out of order: earlier ones are kept
        let inside = (log_time_ns.saturating_sub(*t0) as f64) < d * 1e9;
        if !inside && past.is_none() {
            *past = Some(now);
        }
        inside
    }

    /// Whether every rig's length is recorded at `now` (never without a length): each of
    /// its topics delivered a sample stamped past it, the last of them at least [`DRAIN_S`]
    /// ago, or (its deliveries stopped) the length and the grace have passed since its first
    /// sample; a rig that never sent, the length and at least the first sample's grace from
    /// the subscription.
    fn done(&self, now: Instant) -> bool {
        let Some(d) = self.length else { return false };
        let since = |t: Instant| now.saturating_duration_since(t).as_secs_f64();
        self.rigs.values().all(|r| match r {
            Some(rc) => {
                let all_past = rc.topics.values().all(|(_, p)| p.is_some_and(|p| since(p) >= DRAIN_S));
                all_past || since(rc.arrived) >= d + LATE_GRACE_S
            }
            None => since(self.subscribed) >= d.max(FIRST_SAMPLE_GRACE_S),
        })
    }
}

/// Record from `endpoints` into `out`: rig `rig` (`*`: every rig), for `duration` seconds
/// from each rig's first sample (None: until SIGINT or SIGTERM).
pub fn record(endpoints: &[String], rig: &str, out: &Path, duration: Option<f64>) -> anyhow::Result<RecordReport> {
    if rig != "*" && !sma_live::rig_name_ok(rig) {
        anyhow::bail!("--rig `{rig}`: a rig name (letters, digits, - and _) or '*' for every rig");
    }
    if endpoints.is_empty() {
        anyhow::bail!("--zenoh: give the endpoint of a rig's bridge (tcp/HOST:7447)");
    }
    if let Some(d) = duration {
        crate::positive("--duration", d, "seconds")?;
    }
    let cfg = zenoh::Config::from_json5(&sma_live::session_json5(&[], endpoints, false))
        .map_err(|e| anyhow::anyhow!("--zenoh {}: {e}", endpoints.join(", ")))?;
    let session = zenoh::open(cfg).wait().map_err(|e| anyhow::anyhow!("cannot open a Zenoh session to {}: {e}", endpoints.join(", ")))?;
    sma_os::install_signal_handlers();
    // the rigs: asked until one answers (a bridge may still be starting)
    let mut rigs: BTreeMap<String, Rig> = BTreeMap::new();
    let give_up = Instant::now() + Duration::from_secs(15);
    while rigs.values().all(|r| r.schemas.is_empty()) {
        ask_rigs(&session, rig, Duration::from_secs(2), &mut rigs)?;
        if rigs.values().all(|r| r.schemas.is_empty()) {
            if Instant::now() >= give_up || sma_os::stop_requested() {
                anyhow::bail!(
                    "no rig {} answered at {} within 15 s (is bridge-proc running: smactl up --live?)",
                    if rig == "*" { "at all".into() } else { format!("`{rig}`") },
                    endpoints.join(", ")
                );
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    let prefixed = rig == "*";
    // the samples: a bounded queue between Zenoh's threads and the writer
    let (tx, rx) = sync_channel::<Got>(1 << 16);
    let dropped = Arc::new(AtomicU64::new(0));
    let d = dropped.clone();
    let sub = session
        .declare_subscriber(format!("sma/{rig}/**"))
        .callback(move |s| {
            let g = Got {
                key: s.key_expr().as_str().to_string(),
                payload: s.payload().to_bytes().into_owned(),
                header: s.attachment().map(|a| a.to_bytes().into_owned()),
            };
            if let Err(TrySendError::Full(_)) = tx.try_send(g) {
                d.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;
    let mut meta = if prefixed {
        let mut m = BTreeMap::new();
        m.insert("software".to_string(), format!("sma-control {}", env!("CARGO_PKG_VERSION")));
        m.insert("source".to_string(), format!("zenoh {}", endpoints.join(", ")));
        m
    } else {
        rigs.get(rig).and_then(|r| r.metadata.clone()).unwrap_or_default()
    };
    meta.insert("recorded_from".to_string(), format!("zenoh {}", endpoints.join(", ")));
    let mut rec = Recorder::create(out, meta).map_err(|e| anyhow::anyhow!("{e}"))?;
    let started = Instant::now();
    let mut clock = Clock::new(started, duration, rigs.iter().filter(|(_, r)| !r.schemas.is_empty()).map(|(n, _)| n.clone()));
    let r = write_loop(&rx, &session, rig, prefixed, &mut rigs, &mut rec, &mut clock);
    drop(sub);
    let _ = session.close().wait();
    let (messages, unreadable) = r?;
    rec.finish().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(RecordReport {
        file: out.display().to_string(),
        rigs: rigs.iter().filter(|(_, r)| !r.schemas.is_empty()).map(|(n, _)| n.clone()).collect(),
        messages,
        dropped: dropped.load(Ordering::Relaxed),
        unreadable,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[allow(clippy::too_many_arguments)]
fn write_loop(
    rx: &Receiver<Got>,
    session: &zenoh::Session,
    rig: &str,
    prefixed: bool,
    rigs: &mut BTreeMap<String, Rig>,
    rec: &mut Recorder,
    clock: &mut Clock,
) -> anyhow::Result<(BTreeMap<String, u64>, u64)> {
    let mut channels: HashMap<String, u16> = HashMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut with_meta: Vec<String> = Vec::new();
    let mut unreadable = 0u64;
    let mut last_ask = Instant::now();
    loop {
        if sma_os::stop_requested() || clock.done(Instant::now()) {
            break;
        }
        let Ok(g) = rx.recv_timeout(Duration::from_millis(100)) else {
            rec.maybe_sync().map_err(|e| anyhow::anyhow!("{e}"))?;
            continue;
        };
        let Some((name, topic)) = sma_live::parse_key(&g.key) else { continue };
        let Some((seq, log_time)) = g.header.as_deref().and_then(sma_live::parse_header) else {
            unreadable += 1;
            continue;
        };
        if !clock.keep(name, &topic, log_time, Instant::now()) {
            continue;
        }
        let file_topic = if prefixed { format!("/{name}{topic}") } else { topic.clone() };
        let id = match channels.get(&file_topic) {
            Some(id) => *id,
            None => {
                // a rig that came up after the start: ask it (at most twice a second)
                if !rigs.get(name).is_some_and(|r| r.schemas.contains_key(&topic)) && last_ask.elapsed() > Duration::from_millis(500) {
                    last_ask = Instant::now();
                    ask_rigs(session, rig, Duration::from_secs(1), rigs)?;
                }
                let Some(s) = rigs.get(name).and_then(|r| r.schemas.get(&topic)) else {
                    unreadable += 1;
                    continue;
                };
                if prefixed && !with_meta.iter().any(|n| n == name) {
                    if let Some(m) = rigs.get(name).and_then(|r| r.metadata.clone()) {
                        rec.metadata(&format!("recording/{name}"), m).map_err(|e| anyhow::anyhow!("{e}"))?;
                    }
                    with_meta.push(name.to_string());
                }
                let id = rec.raw_channel(&file_topic, &s.schema_name, &s.schema).map_err(|e| anyhow::anyhow!("{e}"))?;
                channels.insert(file_topic.clone(), id);
                id
            }
        };
        rec.write_bytes(id, seq, log_time, &g.payload).map_err(|e| anyhow::anyhow!("{e}"))?;
        *counts.entry(file_topic).or_default() += 1;
        rec.maybe_sync().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok((counts, unreadable))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A clock of length `d` subscribed now to rigs `a` and `other`, and the instant `x` s
    /// after that.
    fn clock(d: Option<f64>, other: &str) -> (Clock, impl Fn(f64) -> Instant) {
        let t0 = Instant::now();
        (Clock::new(t0, d, ["a".to_string(), other.to_string()]), move |x: f64| t0 + Duration::from_secs_f64(x))
    }

    /// `ms` milliseconds as a sample time (ns).
    fn ms(ms: u64) -> u64 {
        ms * 1_000_000
    }

    #[test]
    fn the_length_counts_for_each_rig_in_its_own_sample_time_from_its_first_sample() {
        let (mut c, s) = clock(Some(5.0), "b");
        assert!(c.keep("a", "/ctrl/state", ms(1000), s(0.1)));
        assert!(c.keep("b", "/ctrl/state", ms(70_000), s(0.6))); // another clock, another start
        assert!(c.keep("late", "/ctrl/state", ms(3), s(0.7))); // came up after the start: kept, not waited for
        assert!(!c.done(s(5.2)), "no rig has sent a sample past its length");
        // a's sample stamped 4.99 s after its first arrives 1 s late: kept
        assert!(c.keep("a", "/ctrl/state", ms(5990), s(6.1)));
        assert!(!c.keep("a", "/ctrl/state", ms(6000), s(6.2)), "5 s after a's first: past the length");
        assert!(!c.done(s(6.2)), "b is still inside its length");
        assert!(c.keep("a", "/ctrl/state", ms(900), s(6.3)), "an earlier sample arriving out of order is kept");
        assert!(!c.keep("b", "/ctrl/state", ms(75_000), s(6.4)));
        assert!(!c.done(s(6.5)), "b's other topics may still bring samples inside");
        assert!(c.keep("b", "/ctrl/state", ms(74_990), s(6.5)));
        assert!(c.done(s(6.4 + DRAIN_S)));
        // without a length everything is kept, and the recording is never done by itself
        let (mut c, s) = clock(None, "b");
        assert!(c.keep("a", "/ctrl/state", ms(1000), s(0.1)) && c.keep("a", "/ctrl/state", ms(99_000), s(7.0)));
        assert!(!c.done(s(100.0)));
    }

    #[test]
    fn a_rig_whose_deliveries_stop_holds_the_recording_for_the_grace_past_its_length() {
        let (mut c, s) = clock(Some(5.0), "b");
        c.keep("a", "/ctrl/state", ms(0), s(0.0));
        c.keep("b", "/ctrl/state", ms(0), s(0.0));
        c.keep("a", "/ctrl/state", ms(5000), s(5.0));
        // b's bridge died at 3 s: b is waited for, a's drain is long over
        assert!(!c.done(s(5.0 + LATE_GRACE_S - 0.1)));
        assert!(c.done(s(5.0 + LATE_GRACE_S)));
    }

    #[test]
    fn a_rig_that_never_sends_holds_the_recording_for_the_grace_only() {
        let (mut c, s) = clock(Some(1.0), "silent");
        c.keep("a", "/ctrl/state", ms(0), s(0.0));
        c.keep("a", "/ctrl/state", ms(1000), s(1.0));
        assert!(!c.done(s(1.5)), "within the grace");
        assert!(!c.done(s(FIRST_SAMPLE_GRACE_S - 0.1)));
        assert!(c.done(s(FIRST_SAMPLE_GRACE_S)));
        // a long recording waits its length, not more
        let (mut c, s) = clock(Some(5.0), "silent");
        c.keep("a", "/ctrl/state", ms(0), s(0.0));
        c.keep("a", "/ctrl/state", ms(5000), s(5.0));
        assert!(!c.done(s(4.9)) && c.done(s(5.0 + DRAIN_S)));
    }

    #[test]
    fn each_topic_gets_the_whole_length_from_its_own_first_sample() {
        let (mut c, s) = clock(Some(5.0), "b");
        c.keep("b", "/ctrl/state", ms(0), s(0.0));
        c.keep("b", "/ctrl/state", ms(5000), s(5.0));
        // a's overview came first; its states start 0.29 s later in a's own sample time
        assert!(c.keep("a", "/overview/ch00", ms(1000), s(0.1)));
        assert!(c.keep("a", "/ctrl/state", ms(1290), s(0.4)));
        assert!(!c.keep("a", "/overview/ch00", ms(6000), s(5.1)), "the overview's 5 s are over");
        assert!(c.keep("a", "/ctrl/state", ms(6280), s(5.4)), "the states' 5 s are not");
        assert!(!c.done(s(5.5)), "a's states are still inside their length");
        assert!(!c.keep("a", "/ctrl/state", ms(6290), s(5.5)));
        assert!(!c.done(s(5.5 + DRAIN_S - 0.01)));
        assert!(c.done(s(5.5 + DRAIN_S)));
    }
}
