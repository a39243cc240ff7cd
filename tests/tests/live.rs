//! The live view, watched the way a lab would: `smactl up --clock realtime --live` with an
//! independent Foxglove-protocol client (Python `websockets`), an independent Zenoh client
//! (Python `eclipse-zenoh`) and `smactl record --zenoh` from other processes, each compared
//! with the run's own recording; remote commands with and without credentials; two rigs
//! recorded into one file; and a bridge killed with SIGKILL while its rig runs.

use serde_json::Value;
use sma_tests::{bin, Isolated};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The independent clients (PyPI is one of the reachable registries).
fn ensure_clients() {
    let ok = Command::new("python3").args(["-c", "import websockets, zenoh"]).status().map(|s| s.success()).unwrap_or(false);
    if !ok {
        let st = Command::new("python3")
            .args(["-m", "pip", "install", "-q", "websockets", "eclipse-zenoh==1.10.2"])
            .status()
            .expect("python3 -m pip");
        assert!(st.success(), "could not install the independent clients (pip install websockets eclipse-zenoh)");
    }
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("live").join(name)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// config/fig11.toml with a `[live]` section on ports of its own (and, with `commands`,
/// remote commands on a third port for user `operator`, password `s3cret`).
fn config(dir: &Path, name: &str, rig: &str, commands: bool) -> (PathBuf, u16, u16, u16) {
    let (fox, zen, cmd) = (free_port(), free_port(), free_port());
    let base = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/fig11.toml")).unwrap();
    let p = dir.join(format!("{name}.toml"));
    let mut live = format!("[live]\nrig = \"{rig}\"\nfoxglove = \"127.0.0.1:{fox}\"\nzenoh_listen = [\"tcp/127.0.0.1:{zen}\"]\n");
    if commands {
        std::fs::write(dir.join(format!("{name}-users.txt")), "operator:s3cret\n").unwrap();
        live += &format!("allow_remote_commands = true\ncommand_listen = \"tcp/127.0.0.1:{cmd}\"\nusers_file = \"{name}-users.txt\"\n");
    }
    std::fs::write(&p, format!("{base}\n{live}")).unwrap();
    (p, fox, zen, cmd)
}

/// One remote command by the independent Zenoh client.
fn command(endpoint: &str, key: &str, body: &str, creds: bool) -> Value {
    let mut a = vec![script("zenoh_command.py").display().to_string(), endpoint.into(), key.into(), body.into()];
    if creds {
        a.extend(["--user", "operator", "--password", "s3cret"].map(String::from));
    }
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    json_of(python(&a), "the Zenoh command client")
}

fn up(cfg: &Path, iso: &Isolated, duration: f64, dir: &Path, tag: &str) -> (Child, PathBuf, PathBuf) {
    let rec = dir.join(format!("{tag}.mcap"));
    let json = dir.join(format!("{tag}-up.json"));
    let child = Command::new(bin("smactl"))
        .args(["up", "--clock", "realtime", "--live", "--duration", &duration.to_string(), "--config"])
        .arg(cfg)
        .arg("--record")
        .arg(&rec)
        .arg("--json")
        .arg(&json)
        .arg("--workdir")
        .arg(dir.join(format!("{tag}-work")))
        .args(iso.args())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    (child, rec, json)
}

fn finish(child: Child, json: &Path) -> Value {
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

/// A run in which a process failed: smactl up says so in its status, and its summary
/// still has every other process's figures.
fn finish_failed(child: Child, json: &Path) -> Value {
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "a failed process should fail the run's status: {}", String::from_utf8_lossy(&out.stdout));
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

fn python(args: &[&str]) -> Child {
    Command::new("python3").args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

fn json_of(c: Child, what: &str) -> Value {
    let out = c.wait_with_output().unwrap();
    assert!(out.status.success(), "{what}: {}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{what}: {e}: {}", String::from_utf8_lossy(&out.stdout)))
}

/// A recording's messages on `topic`, by sequence: their payload bytes.
fn recorded(file: &Path, topic: &str) -> HashMap<u32, Vec<u8>> {
    let bytes = std::fs::read(file).unwrap();
    let mut m = HashMap::new();
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        if msg.channel.topic == topic {
            m.insert(msg.sequence, msg.data.to_vec());
        }
    }
    m
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

/// An overview message's fields (seq, t_sample_ns, then t_s, r, y, y_hat, t_hat, t_r, i_cmd).
fn fields(b: &[u8]) -> (u64, u64, [f64; 7]) {
    let u = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap());
    let mut f = [0.0; 7];
    for (k, x) in f.iter_mut().enumerate() {
        *x = f64::from_le_bytes(b[16 + 8 * k..24 + 8 * k].try_into().unwrap());
    }
    (u(0), u(8), f)
}

#[test]
fn foxglove_and_zenoh_clients_see_the_run_as_its_recording_holds_it() {
    let _serial = sma_tests::serial();
    ensure_clients();
    let iso = Isolated::new("live");
    let dir = tempfile::tempdir().unwrap();
    let (cfg, fox, zen, cmd) = config(dir.path(), "live", "rig0", true);
    // fig11 runs at 100 Hz with the overview at 20 Hz (logger.overview_hz): every 5th tick
    // the Zenoh client listens this long (the issue's check is 60 s: SMA_LIVE_ZENOH_S=60)
    let zenoh_s: f64 = std::env::var("SMA_LIVE_ZENOH_S").ok().and_then(|v| v.parse().ok()).unwrap_or(20.0);
    let (child, rec, json) = up(&cfg, &iso, zenoh_s + 12.0, dir.path(), "run");
    let endpoint = format!("tcp/127.0.0.1:{zen}");
    let fx = python(&[
        script("foxglove_client.py").to_str().unwrap(),
        &format!("ws://127.0.0.1:{fox}"),
        "--topic",
        "/overview/ch00",
        "--seconds",
        "5",
    ]);
    let zc = python(&[script("zenoh_client.py").to_str().unwrap(), &endpoint, "sma/rig0/overview/ch00", "--seconds", &zenoh_s.to_string()]);
    let zfile = dir.path().join("remote.mcap");
    let zrec = Command::new(bin("smactl"))
        .args(["record", "--zenoh", &endpoint, "--rig", "rig0", "--duration", "10", "--out"])
        .arg(&zfile)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let f = json_of(fx, "the Foxglove client");
    // remote commands: refused without credentials (on the open endpoint: answered and
    // logged; on the command endpoint the handshake itself fails), applied with them
    let hold = r#"{"channel": 0, "hold_m": 0.005, "from": "test"}"#;
    let open_try = command(&endpoint, "sma/rig0/cmd/reference", hold, false);
    let cmd_ep = format!("tcp/127.0.0.1:{cmd}");
    let no_creds = command(&cmd_ep, "sma/rig0/cmd/reference", hold, false);
    let held = command(&cmd_ep, "sma/rig0/cmd/reference", hold, true);
    let reset = command(&cmd_ep, "sma/rig0/cmd/reset", r#"{"from": "test"}"#, true);
    let z = json_of(zc, "the Zenoh client");
    let zr = zrec.wait_with_output().unwrap();
    assert!(zr.status.success(), "smactl record --zenoh: {}", String::from_utf8_lossy(&zr.stderr));
    let report = finish(child, &json);

    let overview = recorded(&rec, "/overview/ch00");
    // the whole run at 20 Hz
    assert!(overview.len() as f64 >= (zenoh_s + 12.0) * 20.0 - 1.0, "{} overview messages recorded", overview.len());

    // Foxglove: every topic advertised with the recordings' ros1msg schemas
    let adv = f["advertised"].as_array().unwrap();
    for (topic, schema) in [
        ("/daq", "sma/DaqFrame"),
        ("/supply/cmd", "sma/SupplyCmd"),
        ("/ctrl/state", "sma/CtrlState"),
        ("/supply/state", "sma/SupplyState"),
        ("/overview/ch00", "sma/Overview"),
        ("/health/supply", "sma/Health"),
    ] {
        let a = adv.iter().find(|a| a["topic"] == topic).unwrap_or_else(|| panic!("{topic} not advertised: {adv:?}"));
        assert_eq!(a["schemaName"], schema, "{a}");
        assert_eq!(a["encoding"], "ros1", "{a}");
        assert_eq!(a["schemaEncoding"], "ros1msg", "{a}");
    }
    let ov = adv.iter().find(|a| a["topic"] == "/overview/ch00").unwrap();
    assert_eq!(ov["schema"].as_str().unwrap(), <sma_recorder::Overview as sma_recorder::Schema>::definition());
    // at its rate (20 Hz for 5 s), each message decoding to the recorded one's fields
    let msgs = f["messages"]["/overview/ch00"].as_array().unwrap();
    assert!((95..=102).contains(&msgs.len()), "{} overview messages in 5 s at 20 Hz", msgs.len());
    for m in msgs {
        let live = unhex(m["payload_hex"].as_str().unwrap());
        let (seq, _, live_f) = fields(&live);
        let want = overview.get(&(seq as u32)).unwrap_or_else(|| panic!("tick {seq} not in the recording"));
        assert_eq!(fields(want), (seq, fields(want).1, live_f), "tick {seq}: live and recorded fields differ");
        assert_eq!(&live, want, "tick {seq}");
    }
    // and equal a lockstep run's of the same config (the fields but the sample clock: the
    // realtime run tracks exactly as lockstep does while no deadline is missed; the Foxglove
    // client's seconds end before the remote hold below changes channel 0)
    let lockstep = dir.path().join("lockstep.mcap");
    let out = Command::new(bin("smactl"))
        .args(["up", "--duration", &(zenoh_s + 12.0).to_string(), "--config"])
        .arg(&cfg)
        .arg("--record")
        .arg(&lockstep)
        .args(iso.args())
        .output()
        .unwrap();
    assert!(out.status.success(), "the lockstep run: {}", String::from_utf8_lossy(&out.stderr));
    let ls = recorded(&lockstep, "/overview/ch00");
    for m in msgs {
        let (seq, _, live_f) = fields(&unhex(m["payload_hex"].as_str().unwrap()));
        assert_eq!(fields(&ls[&(seq as u32)]).2, live_f, "tick {seq}: the live view and the lockstep recording differ");
    }
    println!("Foxglove client: {} /overview/ch00 messages in 5 s, each equal to the recording's and the lockstep run's", msgs.len());
    let seqs: Vec<u64> = msgs.iter().map(|m| fields(&unhex(m["payload_hex"].as_str().unwrap())).0).collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 5), "the live view skipped overview ticks: {seqs:?}");

    // Zenoh: at 20 Hz with none lost, the payload the recording's message
    let s = z["samples"].as_array().unwrap();
    let zseq: Vec<u64> = s.iter().map(|x| x["seq"].as_u64().expect("a header on every sample")).collect();
    assert!(zseq.len() as f64 >= zenoh_s * 20.0 - 1.0, "{} samples in {zenoh_s} s at 20 Hz", zseq.len());
    println!("Zenoh client: {} samples of /overview/ch00 in {zenoh_s} s, seq {}..{}, none lost", zseq.len(), zseq[0], zseq[zseq.len() - 1]);
    let lost: Vec<_> = zseq.windows(2).filter(|w| w[1] != w[0] + 5).collect();
    assert!(lost.is_empty(), "samples lost or repeated between: {lost:?}");
    for x in s {
        let want = overview.get(&(x["seq"].as_u64().unwrap() as u32)).expect("recorded");
        assert_eq!(&unhex(x["payload_hex"].as_str().unwrap()), want);
    }
    assert_eq!(z["schema"]["schema_name"], "sma/Overview");
    assert_eq!(z["schema"]["schema_encoding"], "ros1msg");

    // smactl record --zenoh from another process: a file smactl report reads
    let zov = recorded(&zfile, "/overview/ch00");
    assert!((190..=202).contains(&zov.len()), "{} overview messages in 10 s", zov.len());
    for (seq, b) in &zov {
        assert_eq!(overview.get(seq), Some(b), "tick {seq}");
    }
    let out = Command::new(bin("smactl")).arg("report").arg(&zfile).arg("--out").arg(dir.path().join("rep")).output().unwrap();
    assert!(out.status.success(), "smactl report of the Zenoh recording: {}", String::from_utf8_lossy(&out.stderr));
    let m: Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("rep/metrics.json")).unwrap()).unwrap();
    assert!(m["ticks"].as_u64().unwrap() > 900, "{m}");

    // the commands
    assert!(open_try["ok"].as_array().unwrap().is_empty(), "{open_try}");
    assert!(open_try["err"][0].as_str().unwrap().contains("refused"), "{open_try}");
    assert!(no_creds["ok"].as_array().unwrap().is_empty(), "a command without credentials was answered: {no_creds}");
    let ans: Value = serde_json::from_str(held["ok"][0].as_str().unwrap_or_else(|| panic!("{held}"))).unwrap();
    println!("without credentials on the open endpoint: {open_try}\non the command endpoint: {no_creds}\nwith them: {ans}");
    let (sent, applied) = (ans["sent_after_tick"].as_u64().unwrap(), ans["applied_at_tick"].as_u64().unwrap());
    assert!(applied > sent && applied - sent <= 3, "applied at tick {applied}, sent after tick {sent}: {ans}");
    let states = recorded(&rec, "/ctrl/state");
    let r0 = |seq: u64| -> f64 {
        let b = &states[&(seq as u32)];
        // SAFETY: a recorded CtrlState's bytes (any bit pattern is valid); unaligned read
        let st: sma_wire::CtrlState = unsafe { std::ptr::read_unaligned(b.as_ptr() as *const sma_wire::CtrlState) };
        st.r[0]
    };
    assert_ne!(r0(applied - 1), 0.005, "the hold showed before the tick the bridge reported");
    for seq in applied..applied + 200 {
        assert_eq!(r0(seq), 0.005, "tick {seq}: channel 0 not held");
    }
    assert!(reset["ok"][0].as_str().unwrap_or_else(|| panic!("{reset}")).contains("\"reset\":true"), "{reset}");
    let blog = std::fs::read_to_string(dir.path().join("run-work/bridge.log")).unwrap();
    assert!(blog.contains("refused remote command sma/rig0/cmd/reference") && blog.contains("unauthenticated"), "{blog}");
    assert!(blog.contains("remote command from `test`, authenticated") && blog.contains("hold channel 0 at 0.005 m"), "{blog}");
    assert!(blog.contains("remote reset from `test`"), "{blog}");

    // the bridge never held the loop back, and lost nothing at this rate
    let b = &report["processes"]["bridge"];
    assert_eq!(b["stats"]["gaps"].as_u64(), Some(0), "{b}");
    assert_eq!(b["stats"]["loop_allocs"].as_u64(), Some(0), "{b}");
    assert!(b["served"]["foxglove_clients_max"].as_u64().unwrap() >= 1, "{b}");
    assert_eq!(report["processes"]["supply"]["watchdog_trips"].as_u64(), Some(0));
}

/// Every watchdog trip of a rig's supply-proc explained by the machine standing still, not by
/// anything of the live view: a time-watchdog trip by daq-proc's frames standing apart in
/// the rig's own recording, a frame-watchdog trip by the controller's longest interval
/// between ticks reaching the frames the watchdog waits. On this shared 2-vCPU VM two 100 Hz
/// rigs beside the rest of the suite saw one trip in a clean-clone CI run.
fn trips_are_stalls(rig: &str, r: &Value, cfg: &sma_settings::Config, rec: &Path, supply_log: &str) {
    let trips: Vec<&str> = supply_log.lines().filter(|l| l.contains("supply-proc: watchdog: ")).collect();
    assert_eq!(r["processes"]["supply"]["watchdog_trips"].as_u64(), Some(trips.len() as u64), "{rig}: trips against its log\n{supply_log}");
    if trips.is_empty() {
        return;
    }
    eprintln!("{rig}: {} watchdog trip(s), checked against the recording: {trips:?}", trips.len());
    // every trip is one of the two kinds, and a time trip names its tick: none goes unchecked
    let (mut time_trips, mut frame_trip) = (Vec::new(), false);
    for l in &trips {
        if l.contains("no complete command for") {
            time_trips.push(sma_tests::trip_tick(l).unwrap_or_else(|| panic!("{rig}: a time-watchdog trip without its tick: {l}")));
        } else if l.contains("is out but no complete command") {
            frame_trip = true;
        } else {
            panic!("{rig}: a watchdog trip of neither kind: {l}");
        }
    }
    if !time_trips.is_empty() {
        let recording = sma_recorder::read::Recording::open(rec).unwrap_or_else(|e| panic!("{rig}: {e}"));
        sma_tests::stalls_explain_trips(&recording.daq, &time_trips, cfg, supply_log);
    }
    if frame_trip {
        let period_ns = 1e9 / cfg.run.rate_hz;
        let stood = r["processes"]["ctrl0"]["stats"]["max_interval_ns"].as_f64().unwrap_or(0.0);
        assert!(
            stood >= (cfg.pipeline.watchdog_frames as f64 - 0.5) * period_ns,
            "{rig}: a frame-watchdog trip while the controller ticked on time (longest interval {:.2} ms)\n{supply_log}",
            stood / 1e6
        );
    }
}

#[test]
fn two_rigs_go_into_one_file_and_a_killed_bridge_costs_its_rig_nothing() {
    // the serial lock: beside another test's 1 kHz x 64 realtime pipeline on the same CPU,
    // these two 100 Hz rigs are starved past their watchdogs (seen once in CI), and that is
    // the test machine, not what a killed bridge costs
    let _serial = sma_tests::serial();
    let dir = tempfile::tempdir().unwrap();
    let (iso_a, iso_b) = (Isolated::new("liveA"), Isolated::new("liveB"));
    let (cfg_a, _, zen_a, _) = config(dir.path(), "a", "tank-a", false);
    let (cfg_b, _, zen_b, _) = config(dir.path(), "b", "tank-b", false);
    let (child_a, rec_a, json_a) = up(&cfg_a, &iso_a, 14.0, dir.path(), "a");
    let (child_b, rec_b, json_b) = up(&cfg_b, &iso_b, 14.0, dir.path(), "b");
    let both = dir.path().join("both.mcap");
    let out = Command::new(bin("smactl"))
        .args(["record", "--zenoh", &format!("tcp/127.0.0.1:{zen_a}"), "--zenoh", &format!("tcp/127.0.0.1:{zen_b}"), "--rig", "*"])
        .args(["--duration", "5", "--out"])
        .arg(&both)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // rig b's bridge dies mid-run
    let pid = Command::new("pgrep").args(["-f", &format!("bridge-proc.*{}", iso_b.prefix)]).output().unwrap();
    let pid: i32 = String::from_utf8_lossy(&pid.stdout).trim().lines().next().expect("rig b's bridge-proc").parse().unwrap();
    let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGKILL);
    let t_kill = Instant::now();
    let ra = finish(child_a, &json_a);
    let rb = finish_failed(child_b, &json_b);
    assert!(t_kill.elapsed() > Duration::from_secs(1), "the run should have outlived the bridge");

    for (rig, r, cfg, rec, tag) in [("tank-a", &ra, &cfg_a, &rec_a, "a"), ("tank-b", &rb, &cfg_b, &rec_b, "b")] {
        // every controller state from the first the recording got to its last, and 5 s of
        // them from that first: the length counts in each rig's own sample time from each
        // topic's first sample, late deliveries included (a CI run that counted wall time
        // kept 449, one that started the states' 5 s at another topic's first sample 471)
        let st = recorded(&both, &format!("/{rig}/ctrl/state"));
        assert!((500..=501).contains(&st.len()), "{rig}: {} controller states in 5 s at 100 Hz", st.len());
        let (first, last) = (st.keys().min().copied().unwrap_or(0), st.keys().max().copied().unwrap_or(0));
        assert_eq!(st.len() as u32, last - first + 1, "{rig}: states {first}..={last} with some missing");
        assert!(!recorded(&both, &format!("/{rig}/overview/ch00")).is_empty(), "{rig}");
        // the loop went on, whole
        let p = &r["processes"];
        let log = dir.path().join(format!("{tag}-work/supply.log"));
        let supply_log = std::fs::read_to_string(&log).unwrap_or_else(|e| panic!("{rig}: {}: {e}", log.display()));
        trips_are_stalls(rig, r, &sma_settings::Config::load(cfg).unwrap(), rec, &supply_log);
        for n in ["daq", "ctrl0", "supply", "logger"] {
            assert_eq!(p[n]["stats"]["gaps"].as_u64(), Some(0), "{rig} {n}");
            assert_eq!(p[n]["stats"]["ticks"].as_u64(), Some(1400), "{rig} {n}");
        }
    }
    assert!(rb["failures"].as_array().unwrap().iter().any(|f| f[0] == "bridge"), "the dead bridge is reported: {}", rb["failures"]);
    // report picks one rig of the two
    let out = Command::new(bin("smactl")).arg("report").arg(&both).arg("--out").arg(dir.path().join("r")).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("pick one with --rig"), "{}", String::from_utf8_lossy(&out.stderr));
    let out =
        Command::new(bin("smactl")).arg("report").arg(&both).args(["--rig", "tank-a", "--out"]).arg(dir.path().join("r")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}
