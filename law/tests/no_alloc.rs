//! The per-tick path allocates nothing: a counting global allocator watches 10 000 ticks of
//! a controller closed on the simulated rig (controller, reference, rig advance and sample).

use sma_law::{ChannelController, LawParams, Reference};
use sma_plant::{Rig, RigParams, Sample};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Set on the thread under test: the test harness's own threads allocate too (a CI run
    /// counted 4 allocations that were not the loop's).
    static WATCHED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if WATCHED.with(|w| w.get()) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

#[test]
fn ten_thousand_closed_loop_ticks_allocate_nothing() {
    let n = 4;
    let p = LawParams { dt: 1e-3, ..LawParams::default() };
    let mut ctrls: Vec<ChannelController> = (0..n).map(|_| ChannelController::new(p).unwrap()).collect();
    let mut rig = Rig::new(&RigParams::default(), n).unwrap();
    let reference = Reference::Wave { offset: 0.006, amplitude: 0.002, freq_hz: 2.0, phase_step_rad: 0.3 };
    let mut samples = vec![Sample::default(); n];
    // warm-up outside the count (lazy statics, first-touch)
    for k in 0..10 {
        rig.sample(&mut samples);
        for (ch, c) in ctrls.iter_mut().enumerate() {
            let o = c.step(samples[ch].y, reference.value(k as f64 * 1e-3, ch));
            rig.set_current(ch, o.i_cmd);
        }
        rig.advance(1e-3);
    }
    WATCHED.with(|w| w.set(true));
    let before = ALLOCS.load(Ordering::SeqCst);
    let mut i_sum = 0.0;
    for k in 10..10_010 {
        rig.sample(&mut samples);
        for (ch, c) in ctrls.iter_mut().enumerate() {
            let o = c.step(samples[ch].y, reference.value(k as f64 * 1e-3, ch));
            i_sum += o.i_cmd;
            rig.set_current(ch, o.i_cmd);
        }
        rig.advance(1e-3);
    }
    let after = ALLOCS.load(Ordering::SeqCst);
    WATCHED.with(|w| w.set(false));
    assert!(i_sum > 0.0, "the loop did work");
    assert_eq!(after - before, 0, "allocations in 10 000 ticks");
}

#[test]
fn ten_thousand_batched_ticks_allocate_nothing() {
    // a block of 16 channels and 3 on their own, every part of the default controller on
    let n = 19;
    let p = LawParams { dt: 1e-3, comp: sma_law::Compensation::product(), ..LawParams::default() };
    let ctrls: Vec<ChannelController> = (0..n).map(|_| ChannelController::new(p).unwrap()).collect();
    let mut bank = sma_law::ControllerBank::new(0, ctrls);
    assert_eq!(bank.batched(), 16);
    let mut rig = Rig::new(&RigParams::default(), n).unwrap();
    let reference = Reference::Wave { offset: 0.006, amplitude: 0.002, freq_hz: 2.0, phase_step_rad: 0.3 };
    let mut samples = vec![Sample::default(); n];
    let (mut y, mut i) = (vec![0.0; n], vec![0.0; n]);
    let mut out = vec![sma_law::TickOutput::default(); n];
    let mut tick = |k: u64, rig: &mut Rig, out: &mut [sma_law::TickOutput]| {
        rig.sample(&mut samples);
        for (c, s) in samples.iter().enumerate() {
            (y[c], i[c]) = (s.y, s.i);
        }
        bank.tick(&y, &i, &reference, k as f64 * 1e-3, out);
        for (ch, o) in out.iter().enumerate() {
            rig.set_current(ch, o.i_cmd);
        }
        rig.advance(1e-3);
    };
    for k in 0..10 {
        tick(k, &mut rig, &mut out);
    }
    WATCHED.with(|w| w.set(true));
    let before = ALLOCS.load(Ordering::SeqCst);
    let mut i_sum = 0.0;
    for k in 10..10_010 {
        tick(k, &mut rig, &mut out);
        i_sum += out.iter().map(|o| o.i_cmd).sum::<f64>();
    }
    let after = ALLOCS.load(Ordering::SeqCst);
    WATCHED.with(|w| w.set(false));
    assert!(i_sum > 0.0, "the loop did work");
    assert_eq!(after - before, 0, "allocations in 10 000 batched ticks");
}
