//! The Zenoh side: a peer session that other hosts connect to, one publisher per served
//! topic under `sma/<rig>/...`, and the schemas queryable beside them.
//!
//! A publisher sends only while some subscriber matches it (Zenoh tells the bridge through
//! a matching listener), so a 10 kHz `/daq` costs nothing until another host asks for it.
//! Samples are put with congestion control `Drop`: a slow network or host loses samples
//! inside Zenoh instead of blocking the serving thread.

use sma_live::{SchemaReply, Topic, ENCODING, SCHEMA_ENCODING};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use zenoh::matching::MatchingListener;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

/// A Zenoh session's settings (peer mode on the given endpoints).
pub fn session_config(listen: &[String], connect: &[String], scouting: bool) -> Result<zenoh::Config, String> {
    zenoh::Config::from_json5(&sma_live::session_json5(listen, connect, scouting)).map_err(|e| format!("zenoh settings: {e}"))
}

/// The open session and its publishers, in the catalogue's order.
pub struct Zen {
    session: Session,
    pubs: Vec<Publisher<'static>>,
    matching: Vec<Arc<AtomicBool>>,
    _listeners: Vec<MatchingListener<()>>,
    _schemas: Queryable<()>,
    _recording: Queryable<()>,
}

impl Zen {
    /// Open the session on `cfg`'s endpoints and declare every topic of `rig`, its schemas
    /// and the run's metadata (`metadata`, JSON) as queryables.
    pub fn start(config: zenoh::Config, rig: &str, topics: &[Topic], metadata: Vec<u8>) -> Result<Zen, String> {
        let session = zenoh::open(config).wait().map_err(|e| format!("live.zenoh_listen: cannot open the Zenoh session: {e}"))?;
        let mut pubs = Vec::with_capacity(topics.len());
        let mut matching = Vec::with_capacity(topics.len());
        let mut listeners = Vec::with_capacity(topics.len());
        for t in topics {
            let p = session
                .declare_publisher(sma_live::key(rig, &t.name))
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(|e| format!("zenoh publisher {}: {e}", t.name))?;
            let flag = Arc::new(AtomicBool::new(false));
            let f = flag.clone();
            let l = p
                .matching_listener()
                .callback(move |s| f.store(s.matching(), Ordering::Relaxed))
                .wait()
                .map_err(|e| format!("zenoh matching listener {}: {e}", t.name))?;
            pubs.push(p);
            matching.push(flag);
            listeners.push(l);
        }
        let replies: Vec<(String, Vec<u8>)> = topics
            .iter()
            .map(|t| {
                let r = SchemaReply {
                    topic: t.name.clone(),
                    schema_name: t.schema_name.to_string(),
                    schema_encoding: SCHEMA_ENCODING.into(),
                    message_encoding: ENCODING.into(),
                    schema: t.schema.clone(),
                };
                (sma_live::schema_key(rig, &t.name), serde_json::to_vec(&r).unwrap_or_default())
            })
            .collect();
        let schemas = session
            .declare_queryable(format!("sma/{rig}/schema/**"))
            .callback(move |q| {
                // one reply per schema the query's key expression covers (`schema/**`: all)
                let asked = q.key_expr().clone();
                for (k, body) in &replies {
                    if zenoh::key_expr::KeyExpr::new(k.as_str()).map(|ke| asked.intersects(&ke)).unwrap_or(false) {
                        let _ = q.reply(k.as_str(), body.clone()).wait();
                    }
                }
            })
            .wait()
            .map_err(|e| format!("zenoh schema queryable: {e}"))?;
        let rec_key = sma_live::recording_key(rig);
        let k = rec_key.clone();
        let recording = session
            .declare_queryable(&rec_key)
            .callback(move |q| {
                let _ = q.reply(k.as_str(), metadata.clone()).wait();
            })
            .wait()
            .map_err(|e| format!("zenoh metadata queryable: {e}"))?;
        Ok(Zen { session, pubs, matching, _listeners: listeners, _schemas: schemas, _recording: recording })
    }

    /// Whether a subscriber anywhere matches topic `i`.
    #[inline]
    pub fn wanted(&self, i: usize) -> bool {
        self.matching[i].load(Ordering::Relaxed)
    }

    /// Put one sample of topic `i` with its header.
    pub fn put(&self, i: usize, bytes: &[u8], header: &[u8]) {
        // a full network queue drops (congestion control Drop); an error is a closed session
        let _ = self.pubs[i].put(bytes.to_vec()).attachment(header.to_vec()).wait();
    }

    /// The session (for the command side).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Close the session.
    pub fn stop(self) {
        drop(self._schemas);
        drop(self._recording);
        drop(self._listeners);
        drop(self.pubs);
        let _ = self.session.close().wait();
    }
}
