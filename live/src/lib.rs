//! sma-live: what the live view serves, independent of the engines that serve it.
//!
//! bridge-proc serves a running pipeline to Foxglove (WebSocket) and to other hosts
//! (Zenoh); `smactl record --zenoh` records it from elsewhere. Both sides agree here on the
//! `[live]` settings, the topics and their schemas (the recordings' own: a live message is
//! byte for byte the message a recording holds), the Zenoh key of each topic and the small
//! header every Zenoh sample carries as its attachment (its sequence and log time, which a
//! recording keeps beside the message).

use serde::{Deserialize, Serialize};
use sma_recorder::{Overview, Schema};
use sma_wire::{CtrlState, DaqFrame, Health, SimDac, SimTruth, SupplyCmd, SupplyState};

/// `[live]`: bridge-proc's servers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveConfig {
    /// The Foxglove WebSocket server's address (`host:port`; "" turns it off).
    pub foxglove: String,
    /// Zenoh endpoints the bridge listens on (`tcp/host:port`); other hosts connect here.
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoints the bridge connects to (a router, or another host's bridge).
    pub zenoh_connect: Vec<String>,
    /// The rig's name in every Zenoh key (`sma/<rig>/...`): letters, digits, `-` and `_`.
    pub rig: String,
    /// Accept commands from other hosts (hold a channel's reference, reset latched faults).
    /// Needs `users_file`: commands are taken only on `command_listen`, where Zenoh
    /// authenticates every peer against that file.
    pub allow_remote_commands: bool,
    /// The Zenoh endpoint commands are accepted on (user/password authenticated).
    pub command_listen: String,
    /// Zenoh's user/password dictionary for `command_listen`: one `user:password` a line.
    /// A relative path resolves against the config file's directory.
    pub users_file: String,
    /// Memory for samples on their way from the pipeline's services to the servers (MiB,
    /// at least 2): what lets a slow client or network cost counted drops, never the loop.
    pub queue_mb: usize,
    /// Messages each Foxglove client may have waiting (its oldest are dropped beyond).
    pub client_backlog: usize,
    /// Zenoh's multicast scouting (finding peers on the LAN without `zenoh_connect`); off by
    /// default so that a bridge talks only to the endpoints it is given.
    pub scouting: bool,
}

impl Default for LiveConfig {
    fn default() -> Self {
        LiveConfig {
            foxglove: "127.0.0.1:8765".into(),
            zenoh_listen: vec!["tcp/127.0.0.1:7447".into()],
            zenoh_connect: Vec::new(),
            rig: "rig0".into(),
            allow_remote_commands: false,
            command_listen: "tcp/127.0.0.1:7448".into(),
            users_file: String::new(),
            queue_mb: 16,
            client_backlog: 1024,
            scouting: false,
        }
    }
}

/// The endpoint forms bridge-proc's Zenoh build speaks.
fn endpoint_ok(e: &str) -> Result<(), String> {
    let Some(addr) = e.strip_prefix("tcp/") else {
        return Err(format!("`{e}` is not a Zenoh TCP endpoint (tcp/HOST:PORT, e.g. tcp/127.0.0.1:7447)"));
    };
    let (host, port) = addr.rsplit_once(':').ok_or_else(|| format!("`{e}` has no port (tcp/HOST:PORT)"))?;
    if host.is_empty() || port.parse::<u16>().is_err() {
        return Err(format!("`{e}`: expected tcp/HOST:PORT with a port 0-65535"));
    }
    Ok(())
}

/// A rig name that can stand in a key expression without matching others.
pub fn rig_name_ok(r: &str) -> bool {
    !r.is_empty() && r.len() <= 64 && r.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

impl LiveConfig {
    /// Check every value; the error is the key (under `live.`) and the problem.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !self.foxglove.is_empty() {
            let (host, port) = self
                .foxglove
                .rsplit_once(':')
                .ok_or(("foxglove", format!("`{}`: expected HOST:PORT, e.g. 127.0.0.1:8765", self.foxglove)))?;
            if host.is_empty() || port.parse::<u16>().is_err() {
                return Err(("foxglove", format!("`{}`: expected HOST:PORT with a port 0-65535", self.foxglove)));
            }
        }
        for e in &self.zenoh_listen {
            endpoint_ok(e).map_err(|m| ("zenoh_listen", m))?;
        }
        for e in &self.zenoh_connect {
            endpoint_ok(e).map_err(|m| ("zenoh_connect", m))?;
        }
        if !rig_name_ok(&self.rig) {
            return Err(("rig", format!("`{}`: use 1-64 letters, digits, `-` or `_` (it is part of every Zenoh key)", self.rig)));
        }
        endpoint_ok(&self.command_listen).map_err(|m| ("command_listen", m))?;
        if self.allow_remote_commands {
            if self.users_file.is_empty() {
                return Err((
                    "allow_remote_commands",
                    "needs live.users_file, Zenoh's user/password dictionary: commands are taken only from authenticated peers".into(),
                ));
            }
            if self.zenoh_listen.contains(&self.command_listen) {
                return Err(("command_listen", "must differ from every live.zenoh_listen endpoint (that one is unauthenticated)".into()));
            }
        }
        if !(2..=4096).contains(&self.queue_mb) {
            return Err(("queue_mb", format!("{} MiB: use 2 to 4096 (16 by default)", self.queue_mb)));
        }
        if !(16..=1_000_000).contains(&self.client_backlog) {
            return Err(("client_backlog", format!("{}: use 16 to 1000000 messages (1024 by default)", self.client_backlog)));
        }
        Ok(())
    }
}

/// The JSON a schema query (`sma/<rig>/schema/...`) answers with, one reply per topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SchemaReply {
    /// The topic (`/daq`).
    pub topic: String,
    /// Schema name (`sma/DaqFrame`).
    pub schema_name: String,
    /// `ros1msg`.
    pub schema_encoding: String,
    /// `ros1`.
    pub message_encoding: String,
    /// The message definition.
    pub schema: String,
}

/// A Zenoh peer session's settings as JSON5 (what `zenoh::Config::from_json5` reads):
/// listening on `listen`, connecting to `connect`, multicast scouting on or off.
pub fn session_json5(listen: &[String], connect: &[String], scouting: bool) -> String {
    let list = |v: &[String]| format!("[{}]", v.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(", "));
    format!(
        r#"{{ mode: "peer", listen: {{ endpoints: {} }}, connect: {{ endpoints: {} }}, scouting: {{ multicast: {{ enabled: {scouting} }} }} }}"#,
        list(listen),
        list(connect)
    )
}

/// One served topic: its name and schema.
#[derive(Debug, Clone, PartialEq)]
pub struct Topic {
    /// Topic, as in a recording (`/daq`, `/overview/ch00`).
    pub name: String,
    /// Schema name (`sma/DaqFrame`).
    pub schema_name: &'static str,
    /// The ROS 1 message definition.
    pub schema: String,
}

impl Topic {
    fn of<T: Schema>(name: impl Into<String>) -> Topic {
        Topic { name: name.into(), schema_name: T::NAME, schema: T::definition() }
    }
}

/// Message encoding of every topic.
pub const ENCODING: &str = "ros1";
/// Schema encoding of every topic.
pub const SCHEMA_ENCODING: &str = "ros1msg";

/// What a run serves, in a fixed order: the full-rate topics, the health topics
/// (`health_topics`, e.g. `/health/daq`), then one overview topic per channel.
pub fn catalogue(channels: usize, health_topics: &[String], truth: bool) -> Vec<Topic> {
    let mut v = vec![
        Topic::of::<DaqFrame>("/daq"),
        Topic::of::<SupplyCmd>("/supply/cmd"),
        Topic::of::<CtrlState>("/ctrl/state"),
        Topic::of::<SupplyState>("/supply/state"),
        Topic::of::<SimDac>("/sim/dac"),
    ];
    if truth {
        v.push(Topic::of::<SimTruth>("/sim/truth"));
    }
    v.extend(health_topics.iter().map(|h| Topic::of::<Health>(h.clone())));
    v.extend((0..channels).map(|c| Topic::of::<Overview>(overview_topic(c))));
    v
}

/// The overview topic of channel `c`.
pub fn overview_topic(c: usize) -> String {
    format!("/overview/ch{c:02}")
}

/// The Zenoh key of `topic` on rig `rig`: `sma/<rig>/<topic without its leading slash>`.
pub fn key(rig: &str, topic: &str) -> String {
    format!("sma/{rig}/{}", topic.trim_start_matches('/'))
}

/// Where `topic`'s schema is queryable: `sma/<rig>/schema/<topic without its slash>`.
pub fn schema_key(rig: &str, topic: &str) -> String {
    format!("sma/{rig}/schema/{}", topic.trim_start_matches('/'))
}

/// Where the run's metadata (the recording's `recording` record, as JSON) is queryable.
pub fn recording_key(rig: &str) -> String {
    format!("sma/{rig}/recording")
}

/// Where commands go: `sma/<rig>/cmd/<what>` (`reference`, `reset`).
pub fn command_key(rig: &str, what: &str) -> String {
    format!("sma/{rig}/cmd/{what}")
}

/// A remote command's body (JSON), as a Zenoh query's payload to `sma/<rig>/cmd/reference`
/// (`channel` and `hold_m`, or `release`) or `sma/<rig>/cmd/reset` (no fields needed).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RemoteCommand {
    /// The channel (reference commands).
    pub channel: Option<u32>,
    /// Hold the channel's reference at this displacement (m).
    pub hold_m: Option<f64>,
    /// Let the channel follow the configured reference again.
    pub release: bool,
    /// Who sends it (free text, for the rig's log).
    pub from: String,
}

/// A data key's rig and topic (None for schema and command keys and foreign keys).
pub fn parse_key(key: &str) -> Option<(&str, String)> {
    let rest = key.strip_prefix("sma/")?;
    let (rig, topic) = rest.split_once('/')?;
    if topic.is_empty() || topic == "recording" || topic.starts_with("schema/") || topic.starts_with("cmd/") || !rig_name_ok(rig) {
        return None;
    }
    Some((rig, format!("/{topic}")))
}

/// Bytes of the header every Zenoh sample carries as its attachment.
pub const HEADER_LEN: usize = 12;

/// A sample's header: its sequence (a recording's message sequence: the tick, or a health
/// sample's tick count) and its log time (ns, CLOCK_MONOTONIC of the rig's PC).
pub fn header(seq: u32, log_time_ns: u64) -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[..4].copy_from_slice(&seq.to_le_bytes());
    h[4..].copy_from_slice(&log_time_ns.to_le_bytes());
    h
}

/// Read a header (None unless exactly [`HEADER_LEN`] bytes).
pub fn parse_header(b: &[u8]) -> Option<(u32, u64)> {
    if b.len() != HEADER_LEN {
        return None;
    }
    Some((u32::from_le_bytes(b[..4].try_into().ok()?), u64::from_le_bytes(b[4..].try_into().ok()?)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_name_the_rig_and_topic_and_read_back() {
        assert_eq!(key("rig0", "/overview/ch00"), "sma/rig0/overview/ch00");
        assert_eq!(schema_key("rig0", "/daq"), "sma/rig0/schema/daq");
        assert_eq!(parse_key("sma/rig0/overview/ch00"), Some(("rig0", "/overview/ch00".to_string())));
        assert_eq!(parse_key("sma/tunnel-2/health/ctrl1"), Some(("tunnel-2", "/health/ctrl1".to_string())));
        for not_data in ["sma/rig0/schema/daq", "sma/rig0/cmd/reset", "sma/rig0/recording", "other/rig0/daq", "sma/rig0", "sma/r*g/daq"] {
            assert_eq!(parse_key(not_data), None, "{not_data}");
        }
    }

    #[test]
    fn headers_read_back_and_reject_other_lengths() {
        assert_eq!(parse_header(&header(7, 1_234_567_890_123)), Some((7, 1_234_567_890_123)));
        assert_eq!(parse_header(&[0u8; 11]), None);
    }

    #[test]
    fn the_catalogue_carries_the_recordings_schemas() {
        let t = catalogue(2, &["/health/daq".to_string()], false);
        let names: Vec<&str> = t.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            names,
            ["/daq", "/supply/cmd", "/ctrl/state", "/supply/state", "/sim/dac", "/health/daq", "/overview/ch00", "/overview/ch01"]
        );
        assert_eq!(t[0].schema_name, "sma/DaqFrame");
        assert_eq!(t[0].schema, DaqFrame::definition());
        assert_eq!(t[7].schema_name, "sma/Overview");
    }

    #[test]
    fn bad_settings_name_their_key() {
        let bad = |f: fn(&mut LiveConfig)| {
            let mut c = LiveConfig::default();
            f(&mut c);
            c.validate().unwrap_err().0
        };
        assert_eq!(LiveConfig::default().validate(), Ok(()));
        assert_eq!(bad(|c| c.foxglove = "8765".into()), "foxglove");
        assert_eq!(bad(|c| c.zenoh_listen = vec!["udp/127.0.0.1:7447".into()]), "zenoh_listen");
        assert_eq!(bad(|c| c.zenoh_connect = vec!["tcp/127.0.0.1".into()]), "zenoh_connect");
        assert_eq!(bad(|c| c.rig = "rig/0".into()), "rig");
        assert_eq!(bad(|c| c.rig = "*".into()), "rig");
        assert_eq!(bad(|c| c.allow_remote_commands = true), "allow_remote_commands");
        assert_eq!(
            bad(|c| {
                c.allow_remote_commands = true;
                c.users_file = "users.txt".into();
                c.command_listen = c.zenoh_listen[0].clone();
            }),
            "command_listen"
        );
        assert_eq!(bad(|c| c.queue_mb = 1), "queue_mb");
        // the Foxglove server may be off
        let c = LiveConfig { foxglove: String::new(), ..LiveConfig::default() };
        assert_eq!(c.validate(), Ok(()));
    }
}
