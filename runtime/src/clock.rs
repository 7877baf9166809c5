//! CLOCK_MONOTONIC time and absolute-deadline sleeps.

/// Now, in CLOCK_MONOTONIC nanoseconds.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid, writable timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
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
        let ts = libc::timespec {
            tv_sec: (until / 1_000_000_000) as libc::time_t,
            tv_nsec: (until % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: ts is valid; a null remainder is allowed with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if crate::signals::stop_requested() || (!far && r != libc::EINTR) {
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
