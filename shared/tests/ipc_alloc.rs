//! Which iceoryx2 calls allocate? (probe; the pipeline's own no-allocation test builds on it)

use shared::ipc::{In, IpcConfig, Out};
use shared::wire::DaqFrame;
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

fn count<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let a = N.load(Ordering::SeqCst);
    let r = f();
    (r, N.load(Ordering::SeqCst) - a)
}

#[test]
fn probe() {
    let cfg = IpcConfig { prefix: format!("probe{}_", std::process::id()), root: format!("/tmp/sma-test-{}/", std::process::id()), service_root: "p".into() };
    {
        let node = shared::ipc::node(&cfg, "probe").unwrap();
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
        let (_, a_now) = count(shared::ipc::now_ns);
        let (_, a_subs) = count(|| out.subscribers());
        eprintln!("allocations: send {a_send}, wait {a_wait}, take {a_take}, wait-empty {a_wait_empty}, now {a_now}, subscribers {a_subs}");
    }
    cfg.remove_leftovers();
}

#[test]
fn probe_send_parts() {
    use iceoryx2::prelude::*;
    let cfg = IpcConfig { prefix: format!("probe2{}_", std::process::id()), root: format!("/tmp/sma-test2-{}/", std::process::id()), service_root: "p".into() };
    {
        let node = shared::ipc::node(&cfg, "probe2").unwrap();
        let sn: ServiceName = "p/x".try_into().unwrap();
        let ps = node.service_builder(&sn).publish_subscribe::<DaqFrame>().subscriber_max_buffer_size(256).open_or_create().unwrap();
        let publisher = ps.publisher_builder().create().unwrap();
        let sub = ps.subscriber_builder().buffer_size(256).create().unwrap();
        let ev = node.service_builder(&sn).event().open_or_create().unwrap();
        let notifier = ev.notifier_builder().create().unwrap();
        let _listener = ev.listener_builder().create().unwrap();
        let f = DaqFrame::zeroed();
        for _ in 0..3 {
            publisher.loan_uninit().unwrap().write_payload(f).send().unwrap();
            notifier.notify().unwrap();
            while let Some(s) = sub.receive().unwrap() { drop(s); }
        }
        let (s, a_loan) = count(|| publisher.loan_uninit().unwrap());
        let (s, a_write) = count(|| s.write_payload(f));
        let (_, a_send) = count(|| s.send().unwrap());
        let (_, a_notify) = count(|| notifier.notify().unwrap());
        let (_, a_copy) = count(|| publisher.send_copy(f).unwrap());
        let (_, a_notify_id) = count(|| notifier.notify_with_custom_event_id(EventId::new(0)).unwrap());
        eprintln!("allocations: loan {a_loan}, write {a_write}, send {a_send}, notify {a_notify}, send_copy {a_copy}, notify_with_id {a_notify_id}");
    }
    cfg.remove_leftovers();
}
