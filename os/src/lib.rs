//! sma-os: the operating-system layer every process stands on. The counting allocator and its
//! locked pool, real-time setup (SCHED_FIFO, affinity, mlockall), futex wake-up words,
//! CLOCK_MONOTONIC clocks and timerfd timers, and the stop flag set by SIGINT/SIGTERM.
#![warn(missing_docs)]

pub mod alloc;
pub mod rt;
pub mod signal;
pub mod time;
pub mod wake;

pub use signal::{install_signal_handlers, request_stop, stop_requested, wait_for};
pub use time::{grid_tick, now_ns, sleep_until_ns, Ticker, WaitTimer};
