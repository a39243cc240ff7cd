//! Which iceoryx2 0.10 calls allocate. The pipeline's allocation accounting (allocations in
//! a tick loop == samples published) rests on these facts; an iceoryx2 upgrade that changes
//! them fails here first.

use sma_ipc::{In, IpcConfig, Out, Payload};
use sma_wire::DaqFrame;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

struct Counting;
static N: AtomicUsize = AtomicUsize::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        N.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static A: Counting = Counting;

/// Removes the test's iceoryx2 files even when an assertion fails.
struct Cleanup(IpcConfig);
impl Drop for Cleanup {
    fn drop(&mut self) {
        self.0.remove_leftovers();
    }
}

/// An iceoryx2 configuration of this test process alone (`tag` tells the probes apart).
fn isolated(tag: &str, service_root: &str) -> IpcConfig {
    IpcConfig {
        prefix: format!("{tag}{}_", std::process::id()),
        root: format!("/tmp/sma-test-{tag}-{}/", std::process::id()),
        service_root: service_root.into(),
        ..Default::default()
    }
}

fn count<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let a = N.load(Ordering::SeqCst);
    let r = f();
    (r, N.load(Ordering::SeqCst) - a)
}

fn our_send_allocates_once_for_iceoryx2s_loan_and_wait_and_take_never() {
    let cfg = isolated("probe", "p");
    let _cleanup = Cleanup(cfg.clone());
    {
        let node = sma_ipc::node(&cfg, "probe").unwrap();
        let out = Out::<DaqFrame>::open(&node, "p/daq", 1).unwrap();
        let inp = In::<DaqFrame>::open(&node, "p/daq", 1).unwrap();
        let mut f = DaqFrame::zeroed();
        for _ in 0..3 {
            out.send(&f).unwrap();
            inp.take(&mut f).unwrap();
            inp.wait(Duration::from_millis(1));
        }
        let (_, a_send) = count(|| out.send(&f).unwrap());
        let (_, a_wait) = count(|| inp.wait(Duration::from_millis(1)));
        let (_, a_take) = count(|| inp.take(&mut f).unwrap());
        let (_, a_wait_empty) = count(|| inp.wait(Duration::from_millis(1)));
        let (_, a_now) = count(sma_os::now_ns);
        let (_, a_subs) = count(|| out.subscribers());
        eprintln!("allocations: send {a_send}, wait {a_wait}, take {a_take}, wait-empty {a_wait_empty}, now {a_now}, subscribers {a_subs}");
        assert_eq!(a_send, 1, "Out::send: exactly iceoryx2's per-loan allocation");
        assert_eq!((a_wait, a_take, a_wait_empty, a_now, a_subs), (0, 0, 0, 0, 0));
    }
}

fn the_one_allocation_of_a_send_is_iceoryx2s_loan() {
    use iceoryx2::prelude::*;
    let cfg = isolated("probe2", "p");
    let _cleanup = Cleanup(cfg.clone());
    {
        let node = sma_ipc::node(&cfg, "probe2").unwrap();
        let sn: ServiceName = "p/x".try_into().unwrap();
        let ps = node
            .iceoryx()
            .service_builder(&sn)
            .publish_subscribe::<Payload<DaqFrame>>()
            .subscriber_max_buffer_size(256)
            .open_or_create()
            .unwrap();
        let publisher = ps.publisher_builder().create().unwrap();
        let sub = ps.subscriber_builder().buffer_size(256).create().unwrap();
        let ev = node.iceoryx().service_builder(&sn).event().open_or_create().unwrap();
        let notifier = ev.notifier_builder().create().unwrap();
        let _listener = ev.listener_builder().create().unwrap();
        let f = Payload(DaqFrame::zeroed());
        for _ in 0..3 {
            publisher.loan_uninit().unwrap().write_payload(f).send().unwrap();
            notifier.notify().unwrap();
            while let Some(s) = sub.receive().unwrap() {
                drop(s);
            }
        }
        let (s, a_loan) = count(|| publisher.loan_uninit().unwrap());
        let (s, a_write) = count(|| s.write_payload(f));
        let (_, a_send) = count(|| s.send().unwrap());
        let (_, a_notify) = count(|| notifier.notify().unwrap());
        let (_, a_copy) = count(|| publisher.send_copy(f).unwrap());
        let (_, a_notify_id) = count(|| notifier.notify_with_custom_event_id(EventId::new(0)).unwrap());
        eprintln!("allocations: loan {a_loan}, write {a_write}, send {a_send}, notify {a_notify}, send_copy {a_copy}, notify_with_id {a_notify_id}");
        // iceoryx2 0.10: SampleMutUninit::new -> ChunkMutSharedState::new -> Rc::new
        assert_eq!(a_loan, 1);
        assert_eq!((a_write, a_send, a_notify, a_notify_id), (0, 0, 0, 0));
        assert_eq!(a_copy, 1, "send_copy loans internally");
    }
}

fn a_peer_with_another_wire_layout_is_refused_naming_the_service() {
    // same type name as DaqFrame, different size: what a binary built with another
    // MAX_CHANNELS would bring
    #[repr(C)]
    #[derive(Debug, Clone, Copy)]
    struct Other {
        seq: u64,
        y: [f64; 32],
    }
    // SAFETY: repr(C) plain data without padding.
    unsafe impl sma_wire::WireType for Other {
        const TYPE_NAME: &'static str = <DaqFrame as sma_wire::WireType>::TYPE_NAME;
    }
    let cfg = isolated("wt", "sma");
    let _cleanup = Cleanup(cfg.clone());
    {
        let node = sma_ipc::node(&cfg, "a").unwrap();
        let _ok = Out::<DaqFrame>::open(&node, "sma/daq", 1).unwrap();
        let node2 = sma_ipc::node(&cfg, "b").unwrap();
        let e = In::<Other>::open(&node2, "sma/daq", 1).err().expect("must refuse");
        let msg = e.to_string();
        assert!(msg.contains("sma/daq") && msg.contains("incompatible wire type"), "{msg}");
    }
}

/// A publisher and a subscriber of DaqFrames on one isolated service, and the wait timer
/// and frame a test drives them with (bound in this order, the files go last).
fn loopback(tag: &str) -> (Cleanup, sma_ipc::Node, Out<DaqFrame>, In<DaqFrame>, sma_os::WaitTimer, DaqFrame) {
    let cfg = isolated(tag, "p");
    let cleanup = Cleanup(cfg.clone());
    let node = sma_ipc::node(&cfg, tag).unwrap();
    let out = Out::<DaqFrame>::open(&node, "p/daq", 1).unwrap();
    let inp = In::<DaqFrame>::open(&node, "p/daq", 1).unwrap();
    (cleanup, node, out, inp, sma_os::WaitTimer::new().unwrap(), DaqFrame::zeroed())
}

fn wait_until_ends_on_a_notification_or_its_deadline_and_allocates_nothing() {
    let (_cleanup, _node, out, inp, mut t, mut f) = loopback("wu");
    for _ in 0..3 {
        out.send(&f).unwrap();
        inp.take(&mut f).unwrap();
        inp.wait_until(&mut t, sma_os::now_ns() + 1_000_000);
    }
    // no notification: false, not before the deadline
    let t0 = sma_os::now_ns();
    let deadline = t0 + 5_000_000;
    let (got, a_timeout) = count(|| inp.wait_until(&mut t, deadline));
    let t1 = sma_os::now_ns();
    assert!(!got && t1 >= deadline, "timed out at +{} us", (t1 - t0) / 1000);
    // the same deadline again, now past: returns at once instead of blocking for ever
    assert!(!inp.wait_until(&mut t, deadline));
    assert!(sma_os::now_ns() - t1 < 1_000_000_000, "a past deadline does not block");
    // a notification ends a long wait, and the deadline armed stays for the next call
    out.send(&f).unwrap();
    let far = sma_os::now_ns() + 10_000_000_000;
    let (got, a_notified) = count(|| inp.wait_until(&mut t, far));
    assert!(got && sma_os::now_ns() < far);
    assert!(inp.take(&mut f).unwrap());
    let near = sma_os::now_ns() + 2_000_000;
    assert!(!inp.wait_until(&mut t, near), "re-armed to the nearer deadline");
    assert_eq!((a_timeout, a_notified), (0, 0), "wait_until allocates nothing");
}

fn a_quiet_publish_delivers_without_waking_and_a_waiting_sample_ends_a_wait() {
    let (_cleanup, node, out, inp, mut t, mut f) = loopback("qp");
    // a second handle on the service's wake-up word, to see every notification
    let probe = sma_os::wake::Wake::open(&node.iceoryx().config().global.prefix.to_string(), "p/daq").unwrap();
    let mut last = probe.seq();
    let mut notified = || {
        let moved = probe.seq() != last;
        last = probe.seq();
        moved
    };
    assert!(!inp.pending());
    for seq in 1..=3 {
        f.seq = seq;
        out.publish(&f, false).unwrap();
    }
    assert!(inp.pending(), "a quiet publish is delivered");
    assert!(!notified(), "and wakes nobody");
    f.seq = 4;
    out.publish(&f, true).unwrap();
    assert!(notified(), "the last one notifies");
    // a sample waiting ends a wait at once, however far its deadline
    let far = sma_os::now_ns() + 10_000_000_000;
    assert!(inp.wait_until(&mut t, far) && sma_os::now_ns() < far);
    let mut got = vec![];
    while inp.take(&mut f).unwrap() {
        got.push(f.seq);
    }
    assert_eq!(got, [1, 2, 3, 4], "every sample, in order");
    assert!(!inp.pending());
    // every sample taken: the next wait sleeps to its deadline, whatever came before it
    assert!(!inp.wait_until(&mut t, sma_os::now_ns() + 2_000_000), "no stale wake-up");
}

/// The line of /proc/self/maps whose range holds `addr` (empty when none does).
fn mapping_of(addr: usize) -> String {
    let maps = std::fs::read_to_string("/proc/self/maps").unwrap();
    maps.lines()
        .find(|l| {
            let range = l.split_whitespace().next().unwrap_or("");
            let (a, b) = range.split_once('-').unwrap_or(("0", "0"));
            let (a, b) = (usize::from_str_radix(a, 16).unwrap_or(0), usize::from_str_radix(b, 16).unwrap_or(0));
            a <= addr && addr < b
        })
        .unwrap_or("")
        .to_string()
}

fn take_ref_lends_each_sample_in_place_in_order_allocating_nothing_and_gives_it_back() {
    let (_cleanup, _node, out, inp, _t, mut f) = loopback("tr");
    // more samples than the publisher may have out at once (queue depth plus its loans),
    // so that a chunk never given back would end the publishes with an error
    let n = 4 * sma_ipc::queue_depth() as u64;
    let mut seen = 0u64;
    for seq in 0..n {
        f.seq = seq;
        f.y_m[3] = seq as f64 * 0.5;
        out.send(&f).unwrap();
        let (got, a) = count(|| inp.take_ref().unwrap().map(|s| (s.seq, s.y_m[3], &s.y_m as *const _ as usize)));
        let (s, y, at) = got.expect("a sample");
        assert_eq!((s, y), (seq, seq as f64 * 0.5), "the sample as sent");
        if seq == 0 {
            let map = mapping_of(at);
            assert!(map.contains("/dev/shm/"), "read in place in shared memory, not from a copy: {map}");
        }
        assert_eq!(a, 0, "take_ref allocates nothing");
        seen += 1;
    }
    assert_eq!(seen, n);
    assert!(inp.take_ref().unwrap().is_none(), "nothing left");
}

fn publish_in_place_sends_the_template_with_what_was_written_and_a_discard_sends_nothing() {
    let (_cleanup, node, out, inp, _t, _f) = loopback("ip");
    let probe = sma_os::wake::Wake::open(&node.iceoryx().config().global.prefix.to_string(), "p/daq").unwrap();
    let mut template = DaqFrame::zeroed();
    template.n_channels = 7;
    template.y_m[40] = -1.0; // a field no write touches
                             // more samples than the publisher may have out at once, a quarter of them discarded:
                             // every chunk, sent or not, must come back
    let n = 4 * sma_ipc::queue_depth() as u64;
    let mut got = vec![];
    let mut allocs_after_warmup = 0;
    for seq in 0..n {
        let before = probe.seq();
        let (sent, a) = count(|| {
            out.publish_in_place(&template, |f| {
                // each chunk holds the template when it is lent, whatever went out in it before
                assert_eq!((f.n_channels, f.y_m[3], f.y_m[40]), (7, 0.0, -1.0), "the template, at sample {seq}");
                f.seq = seq;
                f.y_m[3] = seq as f64;
                if seq % 4 == 3 {
                    None
                } else {
                    Some(seq % 4 != 1)
                }
            })
            .unwrap()
        });
        if seq >= 8 {
            allocs_after_warmup += a;
        }
        assert_eq!(sent, if seq % 4 == 3 { 0 } else { 1 }, "subscribers reached by sample {seq}");
        assert_eq!(probe.seq() != before, seq % 4 == 0 || seq % 4 == 2, "notified as asked, at sample {seq}");
        while let Some(s) = inp.take_ref().unwrap() {
            assert_eq!((s.n_channels, s.y_m[3], s.y_m[40]), (7, s.seq as f64, -1.0), "what was written, on the template");
            got.push(s.seq);
        }
    }
    let want: Vec<u64> = (0..n).filter(|s| s % 4 != 3).collect();
    assert_eq!(got, want, "every sample not discarded, in order");
    // iceoryx2's per-loan allocation, as for Out::send (see above); nothing more
    assert!(allocs_after_warmup <= n as usize, "{allocs_after_warmup} allocations for {n} samples");
}

fn the_ticker_wakes_on_its_grid_catches_up_when_late_and_allocates_nothing() {
    let period = 50_000_000u64;
    let t0 = sma_os::now_ns() + period;
    let mut tk = sma_os::Ticker::new(t0, period).unwrap();
    // on time: never before the tick is due
    for k in 0..5 {
        let (due, a) = count(|| tk.wait(k));
        let now = sma_os::now_ns();
        assert_eq!(due, t0 + k * period);
        assert!(now >= due, "tick {k} woke {} us early", (due - now) / 1000);
        assert_eq!(a, 0, "Ticker::wait allocates nothing");
    }
    // three ticks late: ticks 5, 6 and 7 are due already and come at once, one per call
    // (every tick is produced, none skipped), then tick 8 waits for its time again
    std::thread::sleep(std::time::Duration::from_nanos(3 * period + period / 2));
    let t_late = sma_os::now_ns();
    for k in 5..8 {
        tk.wait(k);
    }
    // (a period of slack: the VM here has stalled for up to 35 ms)
    assert!(sma_os::now_ns() - t_late < period, "past ticks do not block");
    tk.wait(8);
    assert!(sma_os::now_ns() >= t0 + 8 * period);
}

/// One test, run in sequence: the allocation counter is process-wide, so parallel test
/// threads would count each other's allocations.
#[test]
fn iceoryx2_allocation_facts_and_wire_type_refusal() {
    our_send_allocates_once_for_iceoryx2s_loan_and_wait_and_take_never();
    the_one_allocation_of_a_send_is_iceoryx2s_loan();
    a_peer_with_another_wire_layout_is_refused_naming_the_service();
    wait_until_ends_on_a_notification_or_its_deadline_and_allocates_nothing();
    the_ticker_wakes_on_its_grid_catches_up_when_late_and_allocates_nothing();
    a_quiet_publish_delivers_without_waking_and_a_waiting_sample_ends_a_wait();
    take_ref_lends_each_sample_in_place_in_order_allocating_nothing_and_gives_it_back();
    publish_in_place_sends_the_template_with_what_was_written_and_a_discard_sends_nothing();
}
