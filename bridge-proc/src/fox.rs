//! The Foxglove side: a WebSocket server (the Foxglove SDK's) advertising every served topic
//! with the recordings' ros1msg schemas. A topic costs nothing until a client subscribes
//! to it (the SDK then has a sink for the channel); each client's backlog is bounded by
//! the SDK, which drops its oldest messages when a client falls behind.

use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use sma_live::{Topic, ENCODING, SCHEMA_ENCODING};
use std::sync::Arc;

/// The running server and one channel per topic (in the catalogue's order).
pub struct Fox {
    server: Option<WebSocketServerHandle>,
    chans: Vec<Arc<RawChannel>>,
    _ctx: Arc<Context>,
    /// CLOCK_REALTIME minus CLOCK_MONOTONIC at start (ns): Foxglove's log times are Unix
    /// time, the pipeline's are monotonic.
    unix_minus_mono_ns: i128,
    /// The address it listens on.
    pub addr: String,
}

impl Fox {
    /// Bind `addr` (`host:port`) and advertise `topics`. The error says what could not bind.
    pub fn start(addr: &str, backlog: usize, name: &str, topics: &[Topic]) -> Result<Fox, String> {
        let (host, port) = addr.rsplit_once(':').ok_or_else(|| format!("live.foxglove: `{addr}` is not HOST:PORT"))?;
        let port: u16 = port.parse().map_err(|_| format!("live.foxglove: `{addr}`: bad port"))?;
        // a context of its own: nothing else in the process logs to these channels
        let ctx = Context::new();
        let chans = topics
            .iter()
            .map(|t| {
                ChannelBuilder::new(&t.name)
                    .context(&ctx)
                    .message_encoding(ENCODING)
                    .schema(Schema::new(t.schema_name, SCHEMA_ENCODING, t.schema.clone().into_bytes()))
                    .build_raw()
                    .map_err(|e| format!("foxglove channel {}: {e}", t.name))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let server = WebSocketServer::new()
            .name(name)
            .context(&ctx)
            .bind(host, port)
            .message_backlog_size(backlog)
            .start_blocking()
            .map_err(|e| format!("live.foxglove: cannot serve on {addr}: {e}"))?;
        let addr = format!("{host}:{}", server.port());
        let unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as i128).unwrap_or(0);
        Ok(Fox { server: Some(server), chans, _ctx: ctx, unix_minus_mono_ns: unix - sma_os::now_ns() as i128, addr })
    }

    /// Whether a client subscribes to topic `i`.
    #[inline]
    pub fn wanted(&self, i: usize) -> bool {
        self.chans[i].has_sinks()
    }

    /// Send one message of topic `i`, logged at `t_mono_ns` (CLOCK_MONOTONIC).
    pub fn log(&self, i: usize, bytes: &[u8], t_mono_ns: u64) {
        let unix = (t_mono_ns as i128 + self.unix_minus_mono_ns).max(0) as u64;
        self.chans[i].log_with_meta(bytes, PartialMetadata { log_time: Some(unix) });
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.server.as_ref().map(|s| s.client_count()).unwrap_or(0)
    }

    /// Close the server (its clients see the connection end).
    pub fn stop(&mut self) {
        if let Some(s) = self.server.take() {
            // the shutdown handle's wait is bounded by the SDK; a hung client cannot hold us
            let _ = s.stop();
        }
    }
}
