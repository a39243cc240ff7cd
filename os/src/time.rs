//! Clocks and timers of the tick loops: CLOCK_MONOTONIC stamps, absolute sleeps, a timerfd
//! deadline that stays armed across wake-ups ([`WaitTimer`]), and the DAQ tick's two-timer
//! clock ([`Ticker`]). Nothing here allocates once built.

use crate::signal::stop_requested;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};

/// CLOCK_MONOTONIC in nanoseconds.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc_timespec();
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe {
        nix::libc::clock_gettime(nix::libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn libc_timespec() -> nix::libc::timespec {
    nix::libc::timespec { tv_sec: 0, tv_nsec: 0 }
}

/// Sleep until the absolute CLOCK_MONOTONIC time `t_ns` (clock_nanosleep, TIMER_ABSTIME).
pub fn sleep_until_ns(t_ns: u64) {
    let ts = nix::libc::timespec { tv_sec: (t_ns / 1_000_000_000) as _, tv_nsec: (t_ns % 1_000_000_000) as _ };
    loop {
        // SAFETY: plain syscall with a timespec we own.
        let r = unsafe { nix::libc::clock_nanosleep(nix::libc::CLOCK_MONOTONIC, nix::libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if r != nix::libc::EINTR || stop_requested() {
            break;
        }
    }
}

/// The deadline of `sma_ipc::In::wait_until`: a CLOCK_MONOTONIC timerfd, armed at an absolute time,
/// re-armed only when the deadline changes or after it fired.
pub struct WaitTimer {
    fd: OwnedFd,
    /// The deadline armed (ns), 0 when none is pending.
    armed_ns: u64,
}

impl WaitTimer {
    /// A new, unarmed timer (one per waiting loop, made before the loop: the wait itself
    /// makes no allocation).
    pub fn new() -> std::io::Result<WaitTimer> {
        // SAFETY: timerfd_create takes no pointers; a non-negative result is a descriptor
        // we own from here on.
        let fd = unsafe { nix::libc::timerfd_create(nix::libc::CLOCK_MONOTONIC, nix::libc::TFD_NONBLOCK | nix::libc::TFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: `fd` was just created and nothing else owns it.
        Ok(WaitTimer { fd: unsafe { OwnedFd::from_raw_fd(fd) }, armed_ns: 0 })
    }

    /// Arm for `deadline_ns` unless already armed for it; false when the kernel refused.
    ///
    /// Cheap, unless the timer becomes (or stops being) the CPU's earliest, which
    /// reprograms the clock event (a VM exit on a virtual machine; docs/performance.md).
    /// Loops on a shared core therefore arm their timeouts for after the next DAQ tick,
    /// whose timer is already armed ([`Ticker`]).
    pub fn arm(&mut self, deadline_ns: u64) -> bool {
        // 0 would disarm the timer; a deadline in the past fires at once
        let deadline_ns = deadline_ns.max(1);
        if deadline_ns == self.armed_ns {
            return true;
        }
        let its = nix::libc::itimerspec {
            it_interval: nix::libc::timespec { tv_sec: 0, tv_nsec: 0 },
            it_value: nix::libc::timespec { tv_sec: (deadline_ns / 1_000_000_000) as _, tv_nsec: (deadline_ns % 1_000_000_000) as _ },
        };
        // SAFETY: our descriptor, an itimerspec we own, no old value wanted.
        let r = unsafe { nix::libc::timerfd_settime(self.fd.as_raw_fd(), nix::libc::TFD_TIMER_ABSTIME, &its, std::ptr::null_mut()) };
        self.armed_ns = if r == 0 { deadline_ns } else { 0 };
        r == 0
    }

    /// Sleep until `deadline_ns` (CLOCK_MONOTONIC), on this timer: returns when it fired or
    /// a stop was requested; a timer the kernel refuses falls back to `clock_nanosleep`.
    pub fn sleep_until(&mut self, deadline_ns: u64) {
        if !self.arm(deadline_ns) {
            sleep_until_ns(deadline_ns);
            return;
        }
        let mut pfd = [nix::libc::pollfd { fd: self.fd.as_raw_fd(), events: nix::libc::POLLIN, revents: 0 }];
        loop {
            // SAFETY: one pollfd we own, no timeout (the timer is armed), no signal mask change.
            let r = unsafe { nix::libc::ppoll(pfd.as_mut_ptr(), 1, std::ptr::null(), std::ptr::null()) };
            if r > 0 || stop_requested() {
                break;
            }
        }
        self.consume();
    }

    /// The armed deadline has passed (the timer fired, unread): the next arm re-arms it.
    pub fn expired(&mut self) {
        self.armed_ns = 0;
    }

    fn consume(&mut self) {
        let mut n = 0u64;
        // SAFETY: reads 8 bytes into a u64 we own; non-blocking.
        unsafe { nix::libc::read(self.fd.as_raw_fd(), (&mut n as *mut u64).cast(), 8) };
        self.armed_ns = 0;
    }
}

impl AsRawFd for WaitTimer {
    /// The timerfd (readable once the armed deadline has passed), for waits that poll it
    /// beside another descriptor.
    fn as_raw_fd(&self) -> std::os::fd::RawFd {
        self.fd.as_raw_fd()
    }
}

/// The DAQ tick's clock: wakes at `t0 + k * period` on two timerfds taking turns, each armed
/// two ticks ahead as soon as it has fired.
///
/// A one-shot sleep (`clock_nanosleep`) arms the next tick's timer at the end of a tick,
/// after ctrl-proc and supply-proc have armed their timeouts for after that tick: the sleep
/// then becomes the CPU's earliest timer and reprograms the clock event, and so does each of
/// their re-arms, which moved the earliest timer (four reprograms per tick with the timer
/// interrupt). Here the next tick's timer is always
/// armed, so the only reprogram per tick is the timer interrupt's own.
pub struct Ticker {
    timers: [WaitTimer; 2],
    t0_ns: u64,
    period_ns: u64,
}

/// The first time at or after `earliest_ns` on the grid `phase_ns + m * period_ns` of
/// CLOCK_MONOTONIC: where a loop's tick 0 goes, so that loops started apart tick a known
/// fraction of a period apart (`smactl bench --interleave` runs two chains half a period
/// apart).
pub fn grid_tick(earliest_ns: u64, period_ns: u64, phase_ns: u64) -> u64 {
    let period_ns = period_ns.max(1);
    let phase = phase_ns % period_ns;
    phase + earliest_ns.saturating_sub(phase).div_ceil(period_ns) * period_ns
}

impl Ticker {
    /// A clock whose tick `k` is due at `t0_ns + k * period_ns`.
    pub fn new(t0_ns: u64, period_ns: u64) -> std::io::Result<Ticker> {
        let mut t = Ticker { timers: [WaitTimer::new()?, WaitTimer::new()?], t0_ns, period_ns };
        t.timers[0].arm(t0_ns);
        t.timers[1].arm(t0_ns + period_ns);
        Ok(t)
    }

    /// When tick `k` is due (ns).
    pub fn due(&self, k: u64) -> u64 {
        self.t0_ns + k * self.period_ns
    }

    /// Sleep until tick `k` is due (at once when it is past), then arm tick `k + 2` on the
    /// timer that fired. Returns the due time.
    pub fn wait(&mut self, k: u64) -> u64 {
        let due = self.due(k);
        let t = &mut self.timers[(k % 2) as usize];
        t.sleep_until(due);
        t.arm(due + 2 * self.period_ns);
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_start_on_the_grid_at_or_after_the_earliest_time() {
        // period 1000, phase 0: the next multiple, or the time itself when on the grid
        assert_eq!(grid_tick(12_345, 1000, 0), 13_000);
        assert_eq!(grid_tick(13_000, 1000, 0), 13_000);
        // phase 500 (taken modulo the period): half a period off that grid
        assert_eq!(grid_tick(12_345, 1000, 500), 12_500);
        assert_eq!(grid_tick(12_600, 1000, 1500), 13_500);
        // before the first grid point
        assert_eq!(grid_tick(100, 1000, 500), 500);
        assert_eq!(grid_tick(0, 1000, 0), 0);
        // a zero period is taken as 1 ns, not a division by zero
        assert_eq!(grid_tick(7, 0, 0), 7);
    }
}
