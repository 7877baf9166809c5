//! CLOCK_MONOTONIC time and absolute-deadline sleeps.

use rustix::io::Errno;
use rustix::thread::{clock_nanosleep_absolute, ClockId};
use rustix::time::Timespec;

/// Now, in CLOCK_MONOTONIC nanoseconds.
#[inline]
pub fn monotonic_ns() -> u64 {
    let ts = rustix::time::clock_gettime(ClockId::Monotonic);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` with
/// `clock_nanosleep(TIMER_ABSTIME)`; never a relative sleep, so periods do not
/// drift. A signal that asks the process to stop ends the sleep early.
pub fn sleep_until(deadline_ns: u64) {
    loop {
        // a stop request's signal wakes only the thread it lands on: a
        // thread asleep far ahead (before the epoch) looks again every
        // STOP_POLL_NS; the last sleep is to the deadline itself
        let now = monotonic_ns();
        let far = deadline_ns.saturating_sub(now) > 2 * STOP_POLL_NS;
        let until = if far { now + STOP_POLL_NS } else { deadline_ns };
        let ts = Timespec {
            tv_sec: (until / 1_000_000_000) as i64,
            tv_nsec: (until % 1_000_000_000) as i64,
        };
        let r = clock_nanosleep_absolute(ClockId::Monotonic, &ts);
        if crate::signals::stop_requested() || (!far && r != Err(Errno::INTR)) {
            return;
        }
    }
}

/// How often a long sleep looks for a stop request.
pub const STOP_POLL_NS: u64 = 100_000_000;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleeps_until_an_absolute_time() {
        let t0 = monotonic_ns();
        sleep_until(t0 + 2_000_000);
        assert!(monotonic_ns() >= t0 + 2_000_000);
        // a deadline in the past returns at once
        sleep_until(t0);
    }
}
