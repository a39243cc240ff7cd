//! The serving thread: every batch the stage hands over, turned into Foxglove messages and
//! Zenoh samples for the topics someone subscribes to, plus the per-channel overview
//! computed from the controller state exactly as a recording's writer computes it.

use crate::fox::Fox;
use crate::zen::Zen;
use serde::Serialize;
use sma_live::Topic;
use sma_recorder::batch::{records, Kind, WriterEnds};
use sma_recorder::{as_bytes, Overview};
use sma_wire::CtrlState;
use std::time::Duration;

/// What the serving thread did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ServeReport {
    /// Messages sent to Foxglove clients (every subscribed topic, overview included).
    pub foxglove_messages: u64,
    /// Samples put on Zenoh.
    pub zenoh_samples: u64,
    /// Most Foxglove clients connected at once.
    pub foxglove_clients_max: usize,
    /// Batches handled.
    pub batches: u64,
}

/// Where each sample kind's topic sits in the catalogue.
struct Index {
    truth: Option<usize>,
    health0: usize,
    overview0: usize,
    channels: usize,
}

impl Index {
    fn of(topics: &[Topic], channels: usize) -> Index {
        let pos = |n: &str| topics.iter().position(|t| t.name == n);
        Index {
            truth: pos("/sim/truth"),
            health0: topics.iter().position(|t| t.name.starts_with("/health/")).unwrap_or(topics.len()),
            overview0: pos("/overview/ch00").unwrap_or(topics.len()),
            channels,
        }
    }

    fn topic(&self, kind: Kind, index: u8) -> Option<usize> {
        Some(match kind {
            Kind::Daq => 0,
            Kind::Cmd => 1,
            Kind::State => 2,
            Kind::Sup => 3,
            Kind::Dac => 4,
            Kind::Truth => self.truth?,
            Kind::Health => self.health0 + index as usize,
        })
    }
}

/// The servers and how the overview is decimated.
pub struct Servers {
    /// The Foxglove server (None: `live.foxglove = ""`).
    pub fox: Option<Fox>,
    /// The Zenoh session.
    pub zen: Option<Zen>,
    /// The catalogue.
    pub topics: Vec<Topic>,
    /// Channels in the run.
    pub channels: usize,
    /// Ticks between overview messages (None: no overview).
    pub every: Option<u64>,
    /// One tick (s).
    pub dt: f64,
}

impl Servers {
    fn send(&self, i: usize, bytes: &[u8], seq: u32, t_ns: u64, rep: &mut ServeReport) {
        if let Some(f) = &self.fox {
            if f.wanted(i) {
                f.log(i, bytes, t_ns);
                rep.foxglove_messages += 1;
            }
        }
        if let Some(z) = &self.zen {
            if z.wanted(i) {
                z.put(i, bytes, &sma_live::header(seq, t_ns));
                rep.zenoh_samples += 1;
            }
        }
    }

    /// Serve batches until the stage closes its end; returns what was served.
    pub fn run(mut self, (rx, back): WriterEnds) -> Result<ServeReport, String> {
        let idx = Index::of(&self.topics, self.channels);
        let mut rep = ServeReport::default();
        loop {
            let batch = match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(b) => Some(b),
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
                Err(_) => break,
            };
            if let Some(f) = &self.fox {
                rep.foxglove_clients_max = rep.foxglove_clients_max.max(f.clients());
            }
            let Some(mut b) = batch else { continue };
            for rec in records(&b) {
                let (kind, index, seq, t_ns, bytes) = rec?;
                let Some(i) = idx.topic(kind, index) else { continue };
                self.send(i, bytes, seq, t_ns, &mut rep);
                if kind == Kind::State {
                    if let Some(every) = self.every {
                        // SAFETY: `bytes` are a CtrlState's (records() sized them by their
                        // kind), integers and floats for which any bytes are valid; unaligned read.
                        let st: CtrlState = unsafe { std::ptr::read_unaligned(bytes.as_ptr() as *const CtrlState) };
                        if Overview::due(st.seq, every) {
                            for ch in st.ch_begin as usize..(st.ch_end as usize).min(idx.channels) {
                                let o = Overview::of(&st, ch, self.dt);
                                self.send(idx.overview0 + ch, as_bytes(&o), st.seq as u32, st.t_sample_ns, &mut rep);
                            }
                        }
                    }
                }
            }
            rep.batches += 1;
            b.clear();
            // the stage may have gone (at the end of the run): nothing to return to
            let _ = back.send(b);
        }
        if let Some(f) = self.fox.as_mut() {
            f.stop();
        }
        if let Some(z) = self.zen.take() {
            z.stop();
        }
        Ok(rep)
    }
}
