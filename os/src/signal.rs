//! SIGINT/SIGTERM as a stop flag that every loop polls; handlers installed without
//! SA_RESTART, so a blocked wait returns early and the loop can write 0 A and stop.

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: i32) {
    STOP.store(true, Ordering::SeqCst);
}

/// Install SIGINT/SIGTERM handlers that set the stop flag (without SA_RESTART, so a blocked
/// wait returns early).
pub fn install_signal_handlers() {
    use nix::sys::signal::{sigaction, SaFlags, SigAction, SigHandler, SigSet, Signal};
    let sa = SigAction::new(SigHandler::Handler(on_signal), SaFlags::empty(), SigSet::empty());
    for s in [Signal::SIGINT, Signal::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            let _ = sigaction(s, &sa);
        }
    }
}

/// Whether a stop was requested.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Wait (sleeping, never spinning) until `cond` holds or `timeout_s` passes; gives up early,
/// false, once a stop is requested.
pub fn wait_for(timeout_s: f64, mut cond: impl FnMut() -> bool) -> bool {
    let end = std::time::Instant::now() + std::time::Duration::from_secs_f64(timeout_s);
    while std::time::Instant::now() < end {
        if cond() {
            return true;
        }
        if stop_requested() {
            return false;
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    cond()
}

/// Request a stop (tests, internal fatal paths).
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}
