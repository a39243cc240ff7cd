//! The simulated rig's wires stepped on two threads: a helper thread of daq-proc steps the
//! upper half of them while the loop's thread steps the rest, each tick.
//!
//! The simulated rig costs 1-4 us per wire and 1 kHz tick (five internal steps, each two
//! state solves that iterate through the transformation; `cargo bench -p sma-plant
//! --features bench`), so 256 wires need most of a core's millisecond, where a real board
//! samples in microseconds. The wires are independent within a step
//! ([`sma_plant::AdvancePlan`]), so the halves give every wire the same bits as one thread
//! (lockstep stays bit-exact with `smactl sim`). The handoff is two futex words with
//! deadlines ([`sma_os::wake::Signal`]); nothing allocates or locks per tick.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use sma_os::wake::{Signal, Woken};
use sma_plant::{AdvancePlan, Rig, RigChannel};

/// How long the loop waits for the helper's half before it gives up (the helper is then
/// stuck or starved; supply-proc's watchdog has taken the outputs to 0 A long before).
const HELPER_TIMEOUT_NS: u64 = 1_000_000_000;
/// How often an idle helper looks whether it should stop.
const IDLE_CHECK_NS: u64 = 200_000_000;

/// The helper thread's wires of one tick: where they are and the step to take.
#[derive(Clone, Copy)]
struct Job {
    chans: *mut RigChannel,
    len: usize,
    plan: Option<AdvancePlan>,
}

struct Shared {
    go: Signal,
    done: Signal,
    stop: AtomicBool,
    job: UnsafeCell<Job>,
}

// SAFETY: `job` is written by the loop's thread only before it posts `go` and read by the
// helper only after it saw that post; the channels it points to are touched by the loop's
// thread again only after the helper's `done` post. The signals' sequentially consistent
// increments and reads order those accesses.
unsafe impl Sync for Shared {}
// SAFETY: as above; the pointer is only followed under that protocol.
unsafe impl Send for Shared {}

/// The helper thread and the handoff to it.
pub struct RigSplit {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// The first wire the helper steps.
    from: usize,
    /// The helper missed its deadline once: its wires may still be in use, so the rig must
    /// not be stepped again (the stage stops).
    stuck: bool,
}

/// The helper did not finish its wires in time.
#[derive(Debug)]
pub struct HelperStuck {
    /// Wires it had.
    pub wires: usize,
}

impl std::fmt::Display for HelperStuck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the rig's helper thread (rt.daq_rig_helper_cpus) did not step its {} wires within {} s",
            self.wires,
            HELPER_TIMEOUT_NS as f64 / 1e9
        )
    }
}

impl RigSplit {
    /// Start the helper for the wires `n / 2..n`, pinned to `cpus`. It inherits the calling
    /// thread's scheduling (start it after the real-time setup, so it runs SCHED_FIFO at
    /// daq-proc's priority) and memory locking.
    pub fn start(n: usize, cpus: Vec<usize>) -> std::io::Result<RigSplit> {
        let shared = Arc::new(Shared {
            go: Signal::default(),
            done: Signal::default(),
            stop: AtomicBool::new(false),
            job: UnsafeCell::new(Job { chans: std::ptr::null_mut(), len: 0, plan: None }),
        });
        // read before the thread exists, so no post can come before it
        let seen = shared.go.seq();
        let s = shared.clone();
        let thread = std::thread::Builder::new().name("daq-rig".into()).spawn(move || helper(&s, seen, &cpus))?;
        Ok(RigSplit { shared, thread: Some(thread), from: n / 2, stuck: false })
    }

    /// Wires the helper steps of a rig of `n`.
    pub fn wires(&self, n: usize) -> usize {
        n.saturating_sub(self.from)
    }

    /// [`Rig::advance`] with the upper half of the wires stepped by the helper.
    pub fn advance(&mut self, rig: &mut Rig, dt: f64) -> Result<(), HelperStuck> {
        let wires = self.wires(rig.n_channels());
        if self.stuck {
            return Err(HelperStuck { wires });
        }
        let plan = rig.begin_advance(dt);
        let chans = rig.channels_mut();
        let from = self.from.min(chans.len());
        let (mine, theirs) = chans.split_at_mut(from);
        // SAFETY: the helper reads the job only after the post below (see `Shared`)
        unsafe { *self.shared.job.get() = Job { chans: theirs.as_mut_ptr(), len: theirs.len(), plan: Some(plan) } };
        let before = self.shared.done.seq();
        self.shared.go.post();
        plan.run(mine);
        let give_up = sma_os::now_ns() + HELPER_TIMEOUT_NS;
        while self.shared.done.seq() == before {
            if self.shared.done.wait(before, give_up) == Woken::Deadline && sma_os::now_ns() >= give_up {
                self.stuck = true;
                return Err(HelperStuck { wires });
            }
        }
        rig.finish_advance(&plan);
        Ok(())
    }
}

impl Drop for RigSplit {
    /// Stop the helper and wait for it: it may be inside a step of wires the rig owns, and
    /// the rig is dropped after this.
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.go.post();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn helper(s: &Shared, mut seen: u32, cpus: &[usize]) {
    if !cpus.is_empty() {
        if let Err(e) = sma_os::rt::pin_this_thread(cpus) {
            eprintln!("warning: daq-proc: the rig's helper thread stays unpinned: {e}");
        }
    }
    loop {
        s.go.wait(seen, sma_os::now_ns() + IDLE_CHECK_NS);
        if s.stop.load(Ordering::SeqCst) {
            return;
        }
        let now = s.go.seq();
        if now == seen {
            continue; // the idle deadline, or a signal
        }
        // one post per tick, and the next only after this one's `done`
        seen = now;
        // SAFETY: posted after the job was written (see `Shared`)
        let job = unsafe { *s.job.get() };
        if let Some(plan) = job.plan {
            // SAFETY: wires of the rig the loop's thread does not touch until `done` moves
            let chans = unsafe { std::slice::from_raw_parts_mut(job.chans, job.len) };
            plan.run(chans);
        }
        s.done.post();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sma_plant::{Medium, RigParams, Sample, Variant};

    #[test]
    fn the_split_rig_steps_every_wire_as_one_thread_does_and_its_helper_stops_with_it() {
        let p = RigParams { medium: Medium::Water0347, variant: Variant::Physics, ..RigParams::default() };
        let n = 6;
        let (mut one, mut two) = (Rig::new(&p, n).unwrap(), Rig::new(&p, n).unwrap());
        let mut split = RigSplit::start(n, vec![0]).unwrap();
        assert_eq!(split.wires(n), 3);
        let (mut a, mut b) = (vec![Sample::default(); n], vec![Sample::default(); n]);
        for k in 0..2000 {
            for ch in 0..n {
                let i = 18.0 + 9.0 * (k as f64 * 5e-3 + ch as f64).sin();
                one.set_current(ch, i);
                two.set_current(ch, i);
            }
            one.advance(1e-3);
            split.advance(&mut two, 1e-3).unwrap();
            one.sample(&mut a);
            two.sample(&mut b);
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "tick {k}");
        }
        assert!(two.truth(n - 1).xi < 0.9, "the helper's wires moved");
        let alive = split.thread.as_ref().map(|t| !t.is_finished());
        assert_eq!(alive, Some(true));
        drop(split); // joins: returns only once the helper has stopped
    }
}
