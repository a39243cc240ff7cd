//! One hop alone: a 1.6 KB `SupplyCmd` from a sender to a receiver on the same CPU, both
//! SCHED_FIFO (the receiver higher, so the notification switches to it at once, as
//! ctrl-proc -> supply-proc in the pipeline), once a millisecond, over the product's
//! iceoryx2 ports and over a Unix datagram socket; each between two processes and between
//! two threads of one process. Before each send the sender walks `TOUCH_KB` of memory (the
//! control work's footprint) and writes the command's 64 channels (into the chunk it is sent
//! in for iceoryx2, as ctrl-proc does). The four cases run in alternating segments and the
//! one-way latency (send stamp -> the receiver has read the payload) is printed per case.
//!
//! `sudo cargo run --release -p smactl --features examples --example hop -- [SAMPLES] [TOUCH_KB]`
//! (`HOP_RECEIVER_CPU=0` puts the receiver on CPU 0: a wake-up across CPUs)
//!
//! Between processes every switch changes the address space; between threads it does not.
//! On a machine whose CPUs cannot tag TLB entries by address space (no PCID, as on the
//! development VM: `dmesg | grep pcid`), each switch between processes empties the TLB, and
//! every page the receive path touches after it costs a page walk. The difference between
//! the two columns is what that costs each transport.

use sma_ipc::{self as ipc, In, IpcConfig, Out};
use sma_os::rt::RtConfig;
use sma_os::WaitTimer;
use sma_wire::WireType;
use sma_wire::{SupplyCmd, MAX_CHANNELS};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

const PERIOD_NS: u64 = 1_000_000;
const WARMUP: u64 = 200;
const SEGMENTS: usize = 4;
const SERVICE: &str = "hop/cmd";

#[derive(Clone, Copy, PartialEq)]
enum Transport {
    Iox,
    Uds,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::Iox => "iox",
            Transport::Uds => "uds",
        }
    }
}

/// The sender's CPU (the machine's last), and the receiver's: the same unless
/// `HOP_RECEIVER_CPU` names another (a wake-up across CPUs then).
fn cpu_of(receiver: bool) -> usize {
    let last = sma_os::rt::machine_cpus() - 1;
    let other = std::env::var("HOP_RECEIVER_CPU").ok().and_then(|v| v.parse().ok());
    if receiver {
        other.unwrap_or(last)
    } else {
        last
    }
}

/// SCHED_FIFO on its CPU for the sender or the receiver (above the sender, so that a
/// notification switches to it at once); `mlock` for a whole process.
fn rt(receiver: bool, mlock: bool) -> RtConfig {
    RtConfig {
        enabled: true,
        priority: if receiver { 85 } else { 80 },
        cpus: vec![cpu_of(receiver)],
        mlockall: mlock,
        prefault_stack_kb: if mlock { 256 } else { 0 },
        cpu_dma_latency_us: if mlock { 0 } else { -1 },
        ..RtConfig::default()
    }
}

fn ipc_config(tag: &str) -> IpcConfig {
    IpcConfig { prefix: format!("smahop{tag}_"), root: format!("/tmp/smahop{tag}/"), ..IpcConfig::default() }
}

/// Receive `n` samples (after the warm-up) and return their one-way latencies (ns).
fn receive(t: Transport, tag: &str, sock: &Path, n: u64) -> Result<Vec<u64>, String> {
    let mut lat = Vec::with_capacity(n as usize);
    // SAFETY: sched_getcpu has no preconditions
    let on = unsafe { nix::libc::sched_getcpu() };
    if on != cpu_of(true) as i32 {
        return Err(format!("the receiver runs on CPU {on}, not {}", cpu_of(true)));
    }
    let total = n + WARMUP;
    let mut sink = 0.0f64;
    let mut account = |cmd: &SupplyCmd, t_in: u64, lat: &mut Vec<u64>| {
        // read what supply-proc's guards read: every channel's estimate and stroke
        sink += cmd.t_hat_c.iter().sum::<f64>() + cmd.y_m.iter().sum::<f64>();
        if cmd.seq >= WARMUP {
            lat.push(t_in.saturating_sub(cmd.t_ctrl_publish_ns));
        }
        cmd.seq + 1 >= total
    };
    match t {
        Transport::Iox => {
            let cfg = ipc_config(tag);
            let node = ipc::node(&cfg, "hop_recv").map_err(|e| e.to_string())?;
            let rx = In::<SupplyCmd>::open(&node, &cfg.service(SERVICE), 1).map_err(|e| e.to_string())?;
            let mut timer = WaitTimer::new().map_err(|e| e.to_string())?;
            std::fs::write(sock, b"ready").map_err(|e| e.to_string())?;
            let mut idle = 0;
            'outer: while idle < 2000 {
                // as supply-proc: the deadline falls after the sender's next tick
                if !rx.wait_until(&mut timer, sma_os::now_ns() + PERIOD_NS * 3 / 2) {
                    idle += 1;
                }
                while let Some(cmd) = rx.take_ref().map_err(|e| e.to_string())? {
                    idle = 0;
                    let t_in = sma_os::now_ns();
                    if account(&cmd, t_in, &mut lat) {
                        break 'outer;
                    }
                }
            }
        }
        Transport::Uds => {
            let _ = std::fs::remove_file(sock);
            let rx = UnixDatagram::bind(sock).map_err(|e| format!("{}: {e}", sock.display()))?;
            rx.set_read_timeout(Some(Duration::from_nanos(PERIOD_NS * 3 / 2))).map_err(|e| e.to_string())?;
            let mut buf = vec![0u8; 64 * 1024];
            let mut cmd = SupplyCmd::zeroed();
            let mut idle = 0;
            while idle < 2000 {
                match rx.recv(&mut buf) {
                    Ok(k) if cmd.set_from_bytes(&buf[..k]) => {
                        idle = 0;
                        let t_in = sma_os::now_ns();
                        if account(&cmd, t_in, &mut lat) {
                            break;
                        }
                    }
                    _ => idle += 1,
                }
            }
        }
    }
    std::hint::black_box(sink);
    Ok(lat)
}

/// Send `n` samples (after the warm-up) once a period, walking `touch` bytes before each.
fn send(t: Transport, tag: &str, sock: &Path, n: u64, touch: &mut [u8]) -> Result<(), String> {
    let mut cmd = SupplyCmd::zeroed();
    cmd.ch_end = MAX_CHANNELS as u32;
    let cfg = ipc_config(tag);
    let mut iox = None;
    let mut uds = None;
    match t {
        Transport::Iox => {
            let node = ipc::node(&cfg, "hop_send").map_err(|e| e.to_string())?;
            let tx = Out::<SupplyCmd>::open(&node, &cfg.service(SERVICE), 1).map_err(|e| e.to_string())?;
            if !sma_runtime::proc::wait_for(5.0, || sock.exists() && tx.subscribers() >= 1) {
                return Err("the iceoryx2 receiver did not appear within 5 s".into());
            }
            tx.update_connections();
            iox = Some((node, tx));
        }
        Transport::Uds => {
            if !sma_runtime::proc::wait_for(5.0, || sock.exists()) {
                return Err(format!("{} did not appear within 5 s", sock.display()));
            }
            let tx = UnixDatagram::unbound().map_err(|e| e.to_string())?;
            tx.connect(sock).map_err(|e| e.to_string())?;
            uds = Some(tx);
        }
    }
    let t0 = sma_os::now_ns() + 20 * PERIOD_NS;
    // the tick's work: the memory walk, then every channel's command, estimate and stroke
    // written, as the control law writes them (into the chunk itself for iceoryx2, as
    // ctrl-proc does: Out::publish_in_place; into the value the socket copies otherwise)
    let fill = |c: &mut SupplyCmd, k: u64| {
        for ch in 0..MAX_CHANNELS {
            let x = (k as usize + ch) as f64;
            c.i_cmd_a[ch] = x * 1e-3;
            c.t_hat_c[ch] = 20.0 + x * 1e-6;
            c.y_m[ch] = x * 1e-7;
        }
        c.seq = k;
    };
    for k in 0..n + WARMUP {
        sma_os::sleep_until_ns(t0 + k * PERIOD_NS);
        for line in touch.chunks_mut(64) {
            line[0] = line[0].wrapping_add(1);
        }
        if let Some((_, tx)) = &iox {
            tx.publish_in_place(&cmd, |c| {
                fill(c, k);
                c.t_ctrl_publish_ns = sma_os::now_ns();
                Some(true)
            })
            .map_err(|e| e.to_string())?;
        }
        if let Some(tx) = &uds {
            fill(&mut cmd, k);
            cmd.t_ctrl_publish_ns = sma_os::now_ns();
            tx.send(cmd.as_bytes()).map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

/// Say what of the real-time settings did not take (the figures mean little then).
fn report(st: sma_os::rt::RtStatus) {
    for p in &st.problems {
        eprintln!("hop: {p}");
    }
}

fn read_latencies(p: &Path) -> Vec<u64> {
    std::fs::read(p).unwrap_or_default().chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().unwrap())).collect()
}

/// One segment of one case; returns its latencies.
fn run_case(t: Transport, processes: bool, n: u64, touch: &mut [u8], dir: &Path, seg: usize) -> Result<Vec<u64>, String> {
    let tag = format!("{}{}{}{}", std::process::id(), t.name(), if processes { "p" } else { "t" }, seg);
    let sock = dir.join(format!("{tag}.sock"));
    let out = dir.join(format!("{tag}.lat"));
    let lat = if processes {
        let mut child = std::process::Command::new(std::env::current_exe().map_err(|e| e.to_string())?)
            .args(["--recv", t.name(), &tag, &sock.to_string_lossy(), &n.to_string(), &out.to_string_lossy()])
            .spawn()
            .map_err(|e| e.to_string())?;
        send(t, &tag, &sock, n, touch)?;
        let st = child.wait().map_err(|e| e.to_string())?;
        if !st.success() {
            return Err(format!("receiver exited with {st}"));
        }
        read_latencies(&out)
    } else {
        let (tag2, sock2) = (tag.clone(), sock.clone());
        let h = std::thread::spawn(move || {
            report(sma_os::rt::apply(&rt(true, false), "hop receiver").map_err(|e| e.to_string())?);
            receive(t, &tag2, &sock2, n)
        });
        send(t, &tag, &sock, n, touch)?;
        h.join().map_err(|_| "receiver thread panicked".to_string())??
    };
    let _ = std::fs::remove_file(&sock);
    let _ = std::fs::remove_file(&out);
    // its /dev/shm files and its root directory
    ipc_config(&tag).remove_leftovers();
    Ok(lat)
}

fn pct(v: &mut [u64], p: f64) -> f64 {
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e3
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--recv") {
        // the receiver process: --recv TRANSPORT TAG SOCK N OUT
        let t = if args[2] == "iox" { Transport::Iox } else { Transport::Uds };
        let n: u64 = args[5].parse().unwrap_or(1000);
        let r = sma_os::rt::apply(&rt(true, true), "hop receiver").map_err(|e| e.to_string()).and_then(|st| {
            report(st);
            receive(t, &args[3], Path::new(&args[4]), n)
        });
        match r {
            Ok(lat) => {
                let bytes: Vec<u8> = lat.iter().flat_map(|v| v.to_le_bytes()).collect();
                std::fs::write(&args[6], bytes).expect("write latencies");
            }
            Err(e) => {
                eprintln!("hop receiver: {e}");
                std::process::exit(1);
            }
        }
        return;
    }
    let n: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let touch_kb: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(512);
    match sma_os::rt::apply(&rt(false, true), "hop sender") {
        Ok(st) => report(st),
        Err(e) => eprintln!("hop: {e}"),
    }
    let dir = PathBuf::from(format!("/tmp/smahop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("work dir");
    let mut touch = vec![0u8; touch_kb * 1024];
    let cases = [(Transport::Iox, true), (Transport::Uds, true), (Transport::Iox, false), (Transport::Uds, false)];
    let mut lat: Vec<Vec<u64>> = vec![Vec::new(); cases.len()];
    let per = (n / SEGMENTS as u64).max(1);
    for seg in 0..SEGMENTS {
        for (i, &(t, p)) in cases.iter().enumerate() {
            match run_case(t, p, per, &mut touch, &dir, seg) {
                Ok(v) => lat[i].extend(v),
                Err(e) => {
                    eprintln!("hop: {} between {}: {e}", t.name(), if p { "processes" } else { "threads" });
                    std::process::exit(1);
                }
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let (tx_cpu, rx_cpu) = (cpu_of(false), cpu_of(true));
    let cpus = if tx_cpu == rx_cpu { format!("both on CPU {tx_cpu}") } else { format!("sender on CPU {tx_cpu}, receiver on CPU {rx_cpu}") };
    println!("one hop, 1.6 KB SupplyCmd, {cpus}, {touch_kb} KB walked before each send, {} samples per case", per * SEGMENTS as u64);
    println!("{:<28} {:>8} {:>8} {:>8} {:>8}", "case (us)", "p50", "p90", "p99", "p99.9");
    for (i, &(t, p)) in cases.iter().enumerate() {
        let v = &mut lat[i];
        if v.is_empty() {
            continue;
        }
        let name = format!("{} between {}", t.name(), if p { "processes" } else { "threads" });
        println!("{:<28} {:>8.2} {:>8.2} {:>8.2} {:>8.2}", name, pct(v, 0.5), pct(v, 0.9), pct(v, 0.99), pct(v, 0.999));
    }
}
