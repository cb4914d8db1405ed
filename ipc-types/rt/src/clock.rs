//! Monotonic clock and absolute sleeps (CLOCK_MONOTONIC, ns), the time base of every stamp.

pub use chiron_ipc_types::monotonic_ns;

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute, so periods never drift);
/// returns at once if it has passed. Interrupted sleeps are resumed.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleep_until_never_returns_early() {
        let target = monotonic_ns() + 2_000_000;
        sleep_until(target);
        assert!(monotonic_ns() >= target);
        // A past deadline returns immediately (no hang).
        sleep_until(0);
    }
}
