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
    /// otherwise lands on every wake-up (docs/performance.md). -1 leaves the kernel's setting alone.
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

/// The machine's online CPUs. Not `available_parallelism`, which counts only the CPUs the
/// calling thread may run on: in a process started by a pinned one (`taskset`, or a pinned
/// parent) it is 1, and every other CPU would look missing.
pub fn machine_cpus() -> usize {
    // SAFETY: sysconf has no preconditions
    let n = unsafe { nix::libc::sysconf(nix::libc::_SC_NPROCESSORS_ONLN) };
    if n > 0 {
        n as usize
    } else {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    }
}

/// Pin the calling thread to `cpus`, keeping its scheduling policy. The error names the CPU
/// that does not exist or the refused call.
pub fn pin_this_thread(cpus: &[usize]) -> Result<(), String> {
    let mut set = nix::sched::CpuSet::new();
    let n = machine_cpus();
    let missing: Vec<String> =
        cpus.iter().filter(|&&c| c >= n || set.set(c).is_err()).map(|c| format!("cpu {c} does not exist (this machine has {n})")).collect();
    if !missing.is_empty() {
        return Err(missing.join("; "));
    }
    nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set).map_err(|e| match e {
        nix::errno::Errno::EINVAL => {
            format!("sched_setaffinity to cpus {cpus:?} refused: none of them is in this process's cpuset (container or cgroup limits)")
        }
        e => format!("sched_setaffinity to cpus {cpus:?} failed ({e})"),
    })
}

/// Put the calling thread back on SCHED_OTHER (threads inherit the policy of the thread that
/// starts them).
fn set_this_thread_normal() {
    use thread_priority::unix::{set_thread_priority_and_policy, thread_native_id, NormalThreadSchedulePolicy, ThreadSchedulePolicy};
    let normal = ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other);
    if let Ok(p) = 0u8.try_into() {
        let _ = set_thread_priority_and_policy(thread_native_id(), thread_priority::ThreadPriority::Crossplatform(p), normal);
    }
}

/// Start the process's teardown thread: a SCHED_OTHER thread pinned to `cpus` that only
/// sleeps. The kernel frees a killed process's memory in the context of its last exiting
/// thread; on the loop's core a SCHED_OTHER thread always exits after the SCHED_FIFO loop
/// thread, so that work runs below every real-time task instead of at the loop's priority,
/// where it would hold off daq-proc's next sample and so the frame watchdog
/// (docs/safety.md).
fn spawn_teardown_thread(cpus: Vec<usize>) -> std::io::Result<()> {
    std::thread::Builder::new().name("teardown".into()).stack_size(64 * 1024).spawn(move || {
        crate::alloc::exempt_this_thread();
        if !cpus.is_empty() {
            let _ = pin_this_thread(&cpus); // apply() reports a CPU that does not exist
        }
        set_this_thread_normal();
        loop {
            std::thread::park();
        }
    })?;
    Ok(())
}

/// Real-time setup refused where the config requires it (`required = true`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RtError {
    /// Something could not be applied; each line says what and how to grant it.
    #[error("{process}: real-time setup incomplete (rt.required = true): {}", problems.join("; "))]
    Incomplete {
        /// The process.
        process: String,
        /// What failed, one line each.
        problems: Vec<String>,
    },
    /// A priority SCHED_FIFO does not have.
    #[error("{process}: SCHED_FIFO priority {priority} is out of range (1..99)")]
    Priority {
        /// The process.
        process: String,
        /// The configured priority.
        priority: u8,
    },
}

/// Apply `cfg` to the calling thread/process. `name` is the process name for messages.
/// Threads the calling thread starts afterwards inherit its SCHED_FIFO policy: start helper
/// threads meant to stay SCHED_OTHER before calling it.
pub fn apply(cfg: &RtConfig, name: &str) -> Result<RtStatus, RtError> {
    let mut st = RtStatus::default();
    if !cfg.enabled {
        return Ok(st);
    }
    if let Err(e) = spawn_teardown_thread(cfg.cpus.clone()) {
        st.problems.push(format!("teardown thread: {e}"));
    }
    if cfg.mlockall {
        use nix::sys::mman::{mlockall, MlockAllFlags};
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => st.locked = true,
            Err(e) => st.problems.push(format!(
                "mlockall refused ({e}): grant CAP_IPC_LOCK (setpriv --ambient-caps +ipc_lock, or AmbientCapabilities= in the unit) or raise the locked-memory limit (ulimit -l, LimitMEMLOCK=)"
            )),
        }
    }
    if cfg.prefault_stack_kb > 0 {
        prefault_stack(cfg.prefault_stack_kb);
    }
    if cfg.cpu_dma_latency_us >= 0 {
        match hold_cpu_latency(cfg.cpu_dma_latency_us) {
            Ok(()) => st.cpu_dma_latency_us = Some(cfg.cpu_dma_latency_us),
            Err(e) => st.problems.push(format!(
                "/dev/cpu_dma_latency not held ({e}): it needs write access to that device (root, or a udev rule for the service's group), or set cpu_dma_latency_us = -1 in this process's [rt] section"
            )),
        }
    }
    if !cfg.cpus.is_empty() {
        match pin_this_thread(&cfg.cpus) {
            Ok(()) => st.pinned = true,
            Err(e) => st.problems.push(e),
        }
    }
    if cfg.priority > 0 {
        use thread_priority::unix::{set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadSchedulePolicy};
        use thread_priority::ThreadPriority;
        let prio = ThreadPriority::Crossplatform(
            cfg.priority.min(99).try_into().map_err(|_| RtError::Priority { process: name.to_string(), priority: cfg.priority })?,
        );
        match set_thread_priority_and_policy(thread_native_id(), prio, ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo)) {
            Ok(()) => st.fifo = true,
            Err(e) => st.problems.push(format!(
                "SCHED_FIFO priority {} refused ({e:?}): grant CAP_SYS_NICE (setpriv --ambient-caps +sys_nice, or AmbientCapabilities= in the unit) or raise the real-time priority limit (ulimit -r, LimitRTPRIO=)",
                cfg.priority
            )),
        }
    }
    if !st.problems.is_empty() {
        if cfg.required {
            return Err(RtError::Incomplete { process: name.to_string(), problems: st.problems });
        }
        eprintln!("warning: {name}: real-time setup incomplete: {}; continuing without it", st.problems.join("; "));
    }
    Ok(st)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The threads of this process named `name`: (tid, scheduling policy number from
    /// /proc/<tid>/stat field 41, allowed CPUs list).
    fn threads_named(name: &str) -> Vec<(String, String, String)> {
        let mut out = Vec::new();
        for e in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
            let dir = e.path();
            let comm = std::fs::read_to_string(dir.join("comm")).unwrap_or_default();
            if comm.trim() != name {
                continue;
            }
            let stat = std::fs::read_to_string(dir.join("stat")).unwrap();
            let after = &stat[stat.rfind(')').unwrap() + 2..];
            let policy = after.split(' ').nth(38).unwrap().to_string();
            let status = std::fs::read_to_string(dir.join("status")).unwrap();
            let cpus = status.lines().find(|l| l.starts_with("Cpus_allowed_list:")).unwrap().split(':').nth(1).unwrap().trim().to_string();
            out.push((e.file_name().to_string_lossy().to_string(), policy, cpus));
        }
        out
    }

    #[test]
    fn real_time_setup_leaves_a_sched_other_teardown_thread_on_the_loops_cpus() {
        let last = machine_cpus() - 1;
        // no priority, no locking: this checks the thread, in any test environment
        let cfg = RtConfig { enabled: true, priority: 0, cpus: vec![last], mlockall: false, prefault_stack_kb: 0, ..RtConfig::default() };
        let before = threads_named("teardown").len();
        std::thread::spawn(move || {
            let st = apply(&cfg, "test").unwrap();
            assert!(st.pinned, "{:?}", st.problems);
        })
        .join()
        .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(50));
        let t = threads_named("teardown");
        assert_eq!(t.len(), before + 1, "one teardown thread started: {t:?}");
        let (_, policy, cpus) = t.last().unwrap();
        assert_eq!(policy, "0", "SCHED_OTHER");
        assert_eq!(cpus, &last.to_string(), "pinned to the loop's CPU");
    }

    #[test]
    fn a_thread_pinned_to_one_cpu_can_still_pin_itself_to_another() {
        // a process started by a pinned parent inherits its one CPU; the config's CPUs must
        // still count as existing (they did not, when this counted available_parallelism)
        let n = machine_cpus();
        if n < 2 {
            return; // nothing to move to
        }
        let r = std::thread::spawn(move || {
            pin_this_thread(&[0]).expect("pin to CPU 0");
            assert_eq!(std::thread::available_parallelism().map(|p| p.get()).unwrap_or(0), 1);
            // SAFETY: sched_getcpu has no preconditions
            pin_this_thread(&[n - 1]).map(|_| unsafe { nix::libc::sched_getcpu() })
        })
        .join()
        .unwrap();
        assert_eq!(r, Ok(n as i32 - 1), "moved from CPU 0 to CPU {}", n - 1);
        let missing = pin_this_thread(&[n]).unwrap_err();
        assert!(missing.contains(&format!("cpu {n} does not exist (this machine has {n})")), "{missing}");
    }
}
