//! Remote commands: an operator on another host holds a channel's reference or resets the
//! latched faults, through Zenoh queries to `sma/<rig>/cmd/reference` and
//! `sma/<rig>/cmd/reset` (body: [`RemoteCommand`] as JSON; the reply says what happened).
//!
//! Off unless `live.allow_remote_commands`. Commands are taken only on a Zenoh session of
//! their own, listening on `live.command_listen`, whose transport authenticates every peer
//! against `live.users_file` (Zenoh's user/password authentication): a peer without valid
//! credentials never completes the handshake there. The open session (`live.zenoh_listen`,
//! where anyone may watch) answers every command with a refusal. Every accepted and refused
//! command is logged (the journal, under systemd) with where it came from.
//!
//! The commands go to the pipeline the way a local operator's would: a hold through the
//! controllers' command service (ctrl-proc applies it before its next frame), a reset
//! through supply-proc's control service, which clears only the faults whose cause is gone
//! (the same request `smactl reset` makes).

use sma_ipc::control::{request_reset, CommandOut};
use sma_ipc::{names, In, IpcConfig};
use sma_live::RemoteCommand;
use sma_wire::{CtrlState, FaultSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

/// How long a hold may take to show in the controller's state before the reply says so.
const CONFIRM_WITHIN: Duration = Duration::from_secs(2);

/// The command side, while it runs.
pub struct Commands {
    _refuse: Queryable<()>,
    accept: Option<(Queryable<()>, Session)>,
    worker: Option<std::thread::JoinHandle<()>>,
    stop: Arc<AtomicBool>,
}

fn log(line: &str) {
    eprintln!("bridge-proc: {line}");
}

fn body(q: &Query) -> String {
    q.payload().map(|p| String::from_utf8_lossy(&p.to_bytes()).into_owned()).unwrap_or_default()
}

impl Commands {
    /// Refuse commands on the open session; with `allow`, take them on an authenticated
    /// session of their own on `listen`, checked against `users_file`.
    #[allow(clippy::too_many_arguments)]
    pub fn start(
        open: &Session,
        open_endpoints: &[String],
        rig: &str,
        allow: bool,
        listen: &str,
        users_file: &std::path::Path,
        ipc: IpcConfig,
        channels: usize,
        ctrl_instances: usize,
    ) -> Result<Commands, String> {
        let key = format!("sma/{rig}/cmd/**");
        let why = if allow {
            format!("commands are taken only on the authenticated endpoint {listen}")
        } else {
            "remote commands are off (live.allow_remote_commands = false)".to_string()
        };
        let on = open_endpoints.join(", ");
        let refuse = open
            .declare_queryable(&key)
            .callback(move |q| {
                log(&format!("refused remote command {} `{}` from an unauthenticated peer on {on}: {why}", q.key_expr(), body(&q)));
                let _ = q.reply_err(format!("refused: {why}")).wait();
            })
            .wait()
            .map_err(|e| format!("zenoh command queryable: {e}"))?;
        if !allow {
            return Ok(Commands { _refuse: refuse, accept: None, worker: None, stop: Arc::new(AtomicBool::new(false)) });
        }
        // checked here, where it is used, not with the config: a recording's config read back
        // elsewhere (smactl report) has no business with this PC's password file
        if !users_file.is_file() {
            return Err(format!(
                "live.users_file: {}: no such file (Zenoh's user:password dictionary for remote commands)",
                users_file.display()
            ));
        }
        let mut cfg = zenoh::Config::from_json5(&sma_live::session_json5(&[listen.to_string()], &[], false))
            .map_err(|e| format!("live.command_listen: {e}"))?;
        let dict = serde_json::to_string(&users_file.display().to_string()).unwrap_or_default();
        cfg.insert_json5("transport/auth/usrpwd/dictionary_file", &dict).map_err(|e| format!("live.users_file: {e}"))?;
        let session =
            zenoh::open(cfg).wait().map_err(|e| format!("live.command_listen: cannot open the command session on {listen}: {e}"))?;
        // a bounded queue to the worker: a flood of commands is refused, never queued without end
        let (tx, rx) = sync_channel::<Query>(16);
        let listen_s = listen.to_string();
        let accept = session
            .declare_queryable(&key)
            .callback(move |q| {
                if let Err(TrySendError::Full(q)) = tx.try_send(q) {
                    log(&format!("refused remote command {} from an authenticated peer on {listen_s}: busy", q.key_expr()));
                    let _ = q.reply_err("refused: busy (too many commands at once)").wait();
                }
            })
            .wait()
            .map_err(|e| format!("zenoh command queryable: {e}"))?;
        let listen_s = listen.to_string();
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        let worker = std::thread::Builder::new()
            .name("live-commands".into())
            .spawn(move || work(rx, ipc, channels, ctrl_instances, listen_s, st))
            .map_err(|e| format!("the command thread: {e}"))?;
        Ok(Commands { _refuse: refuse, accept: Some((accept, session)), worker: Some(worker), stop })
    }

    /// Stop taking commands.
    pub fn stop(mut self) {
        if let Some((q, s)) = self.accept.take() {
            drop(q);
            let _ = s.close().wait();
        }
        self.stop.store(true, Ordering::Relaxed);
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// The next command, or None once the bridge stops.
fn next(rx: &Receiver<Query>, stop: &AtomicBool) -> Option<Query> {
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(q) => return Some(q),
            Err(RecvTimeoutError::Timeout) if !stop.load(Ordering::Relaxed) => continue,
            Err(_) => return None,
        }
    }
}

/// The pipeline's side of the commands, on a thread of its own (its own iceoryx2 node).
fn work(rx: Receiver<Query>, ipc: IpcConfig, channels: usize, ctrl_instances: usize, on: String, stop: Arc<AtomicBool>) {
    let name = format!("bridge-proc-cmd-{}", std::process::id());
    let ports = CommandOut::open(&ipc, &name).and_then(|out| {
        let node = sma_ipc::node(&ipc, &format!("{name}-state"))?;
        let st = In::<CtrlState>::open_polled(&node, &ipc.service(names::CTRL_STATE), ctrl_instances)?;
        Ok((out, st, node))
    });
    let (mut out, state, _node) = match ports {
        Ok(p) => p,
        Err(e) => {
            log(&format!("remote commands unavailable: {e}"));
            while let Some(q) = next(&rx, &stop) {
                let _ = q.reply_err(format!("refused: the bridge cannot reach the pipeline: {e}")).wait();
            }
            return;
        }
    };
    let mut st = CtrlState::zeroed();
    let newest = |state: &In<CtrlState>, st: &mut CtrlState| -> Option<u64> {
        let mut seq = None;
        while let Ok(true) = state.take(st) {
            seq = Some(st.seq);
        }
        seq
    };
    let mut last_seq = 0u64;
    while let Some(q) = next(&rx, &stop) {
        let what = q.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
        let text = body(&q);
        let cmd: Result<RemoteCommand, String> =
            if text.trim().is_empty() { Ok(RemoteCommand::default()) } else { serde_json::from_str(&text).map_err(|e| e.to_string()) };
        let origin = |c: &RemoteCommand| {
            if c.from.is_empty() {
                format!("an authenticated peer on {on}")
            } else {
                format!("`{}`, authenticated on {on}", c.from)
            }
        };
        let result: Result<String, String> = match (&what[..], cmd) {
            (_, Err(e)) => Err(format!("the body is not a command: {e}")),
            ("reset", Ok(c)) => {
                let o = origin(&c);
                match request_reset(&ipc, &format!("{name}-reset"), Duration::from_secs(2)) {
                    Ok(a) => {
                        let left: Vec<&str> = FaultSet::from_bits(a.fault).iter().map(|f| f.name()).collect();
                        let refused: Vec<&str> = FaultSet::from_bits(a.refused).iter().map(|f| f.name()).collect();
                        log(&format!(
                            "remote reset from {o}: latched now [{}], kept for their cause [{}]",
                            left.join(", "),
                            refused.join(", ")
                        ));
                        Ok(serde_json::json!({"reset": true, "latched": left, "refused": refused}).to_string())
                    }
                    Err(e) => Err(e.to_string()),
                }
            }
            ("reference", Ok(c)) => {
                let o = origin(&c);
                match (c.channel, c.hold_m, c.release) {
                    (None, _, _) => Err("`channel` is missing".into()),
                    (Some(ch), _, _) if ch as usize >= channels => Err(format!("channel {ch} does not exist (the rig has {channels})")),
                    (Some(_), Some(h), _) if !(h.is_finite() && h >= 0.0) => Err(format!("hold_m {h}: a displacement in m, >= 0")),
                    (Some(_), None, false) => Err("give `hold_m` (m) or `release: true`".into()),
                    (Some(_), Some(_), true) => Err("give `hold_m` or `release`, not both".into()),
                    (Some(ch), hold, _) => {
                        last_seq = newest(&state, &mut st).unwrap_or(last_seq);
                        let sent_after = last_seq;
                        match out.send(ch, hold) {
                            Err(e) => Err(e.to_string()),
                            Ok(_) => {
                                // the first controller state that shows it
                                let end = Instant::now() + CONFIRM_WITHIN;
                                let mut applied = None;
                                while Instant::now() < end && applied.is_none() {
                                    while let Ok(true) = state.take(&mut st) {
                                        last_seq = st.seq;
                                        let owns = (st.ch_begin..st.ch_end).contains(&ch);
                                        let shows = match hold {
                                            Some(h) => st.r[ch as usize] == h,
                                            None => st.seq > sent_after + 1,
                                        };
                                        if owns && shows && st.seq > sent_after {
                                            applied = Some(st.seq);
                                            break;
                                        }
                                    }
                                    std::thread::sleep(Duration::from_millis(1));
                                }
                                let what = hold.map(|h| format!("hold channel {ch} at {h} m")).unwrap_or(format!("release channel {ch}"));
                                match applied {
                                    Some(m) => {
                                        log(&format!(
                                            "remote command from {o}: {what}, applied at tick {m} (sent after tick {sent_after})"
                                        ));
                                        Ok(serde_json::json!({"applied": true, "channel": ch, "hold_m": hold, "sent_after_tick": sent_after, "applied_at_tick": m}).to_string())
                                    }
                                    None => Err(format!("{what}: sent, but no controller showed it within {} s", CONFIRM_WITHIN.as_secs())),
                                }
                            }
                        }
                    }
                }
            }
            (other, Ok(_)) => Err(format!("no command `{other}` (reference, reset)")),
        };
        match result {
            Ok(r) => {
                let _ = q.reply(q.key_expr().clone(), r).wait();
            }
            Err(e) => {
                log(&format!("refused remote command {} `{text}` from an authenticated peer on {on}: {e}", q.key_expr()));
                let _ = q.reply_err(format!("refused: {e}")).wait();
            }
        }
    }
}
