//! Real-time setup of a process from its `[rt.<role>]` config: SCHED_FIFO priority, CPU
//! affinity, mlockall, pre-faulted stack. Missing privileges give one clear warning and the
//! process continues, or a refusal when the config says `required = true`.

use serde::{Deserialize, Serialize};

/// Real-time settings of one process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// Apply any of it at all.
    pub enabled: bool,
    /// SCHED_FIFO priority (1-99); 0 keeps the default scheduler.
    pub priority: u8,
    /// CPUs to pin to (empty: no pinning).
    pub cpus: Vec<usize>,
    /// Lock all current and future memory.
    pub mlockall: bool,
    /// Stack to pre-fault (KiB).
    pub prefault_stack_kb: usize,
    /// Refuse to run if any of it fails.
    pub required: bool,
    /// Hold this PM QoS CPU wake-up latency (µs) in /dev/cpu_dma_latency while the process
    /// runs, as cyclictest does: 0 keeps the CPUs out of deep idle states, whose exit latency
    /// otherwise lands on every wake-up (on the development VM: timer wake-up p50 90 us
    /// without, 24 us with). -1 leaves the kernel's setting alone.
    pub cpu_dma_latency_us: i32,
}

impl Default for RtConfig {
    fn default() -> Self {
        RtConfig {
            enabled: false,
            priority: 80,
            cpus: vec![1],
            mlockall: true,
            prefault_stack_kb: 512,
            required: false,
            cpu_dma_latency_us: 0,
        }
    }
}

/// What was actually applied.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RtStatus {
    /// SCHED_FIFO in force.
    pub fifo: bool,
    /// Pinned.
    pub pinned: bool,
    /// Memory locked.
    pub locked: bool,
    /// The PM QoS CPU latency held (µs), if any.
    pub cpu_dma_latency_us: Option<i32>,
    /// What failed, one line each.
    pub problems: Vec<String>,
}

#[inline(never)]
fn prefault_stack(kb: usize) {
    // touch `kb` KiB of stack so later deep calls do not page-fault
    const CHUNK: usize = 16 * 1024;
    fn touch(n: usize) {
        let mut buf = [0u8; CHUNK];
        for i in (0..CHUNK).step_by(4096) {
            buf[i] = 1;
        }
        std::hint::black_box(&buf);
        if n > 1 {
            touch(n - 1);
        }
    }
    touch(kb.div_ceil(16).max(1));
}

/// Write `us` to /dev/cpu_dma_latency and keep the file open for the rest of the process's
/// life: the kernel honours the request only while it is open, and drops it when the process
/// exits, however it exits.
fn hold_cpu_latency(us: i32) -> std::io::Result<()> {
    use std::io::Write;
    static HELD: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();
    if HELD.get().is_some() {
        return Ok(());
    }
    let mut f = std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency")?;
    f.write_all(&us.to_ne_bytes())?;
    let _ = HELD.set(f);
    Ok(())
}

/// Apply `cfg` to the calling thread/process. `name` is the process name for messages.
pub fn apply(cfg: &RtConfig, name: &str) -> Result<RtStatus, String> {
    let mut st = RtStatus::default();
    if !cfg.enabled {
        return Ok(st);
    }
    if cfg.mlockall {
        use nix::sys::mman::{mlockall, MlockAllFlags};
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => st.locked = true,
            Err(e) => st.problems.push(format!("mlockall failed ({e}): raise LimitMEMLOCK or run with CAP_IPC_LOCK")),
        }
    }
    if cfg.prefault_stack_kb > 0 {
        prefault_stack(cfg.prefault_stack_kb);
    }
    if cfg.cpu_dma_latency_us >= 0 {
        match hold_cpu_latency(cfg.cpu_dma_latency_us) {
            Ok(()) => st.cpu_dma_latency_us = Some(cfg.cpu_dma_latency_us),
            Err(e) => st.problems.push(format!("/dev/cpu_dma_latency: {e}")),
        }
    }
    if !cfg.cpus.is_empty() {
        let mut set = nix::sched::CpuSet::new();
        let n = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        let mut ok = true;
        for &c in &cfg.cpus {
            if c >= n || set.set(c).is_err() {
                st.problems.push(format!("cpu {c} does not exist (this machine has {n})"));
                ok = false;
            }
        }
        if ok {
            match nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set) {
                Ok(()) => st.pinned = true,
                Err(e) => st.problems.push(format!("sched_setaffinity failed ({e})")),
            }
        }
    }
    if cfg.priority > 0 {
        use thread_priority::unix::{set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadSchedulePolicy};
        use thread_priority::ThreadPriority;
        let prio = ThreadPriority::Crossplatform(cfg.priority.min(99).try_into().map_err(|e| format!("priority {}: {e:?}", cfg.priority))?);
        match set_thread_priority_and_policy(thread_native_id(), prio, ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo)) {
            Ok(()) => st.fifo = true,
            Err(e) => st.problems.push(format!("SCHED_FIFO priority {} refused ({e:?}): run as root or raise LimitRTPRIO", cfg.priority)),
        }
    }
    if !st.problems.is_empty() {
        let msg = format!("{name}: real-time setup incomplete: {}", st.problems.join("; "));
        if cfg.required {
            return Err(msg);
        }
        eprintln!("warning: {msg}; continuing without it");
    }
    Ok(st)
}
