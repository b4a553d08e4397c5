//! The monotonic clock and absolute-time sleeping (`CLOCK_MONOTONIC`).
//!
//! All stack times are `u64` nanoseconds of `CLOCK_MONOTONIC`, which is the same clock in every
//! process of the machine, so time stamps taken in different processes can be subtracted. The
//! reading itself, [`monotonic_ns`], is the contract's time base (`delta_ipc::time`, which its
//! waits need); sleeping to an instant is here.

pub use delta_ipc::time::monotonic_ns;

/// Outcome of an absolute sleep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SleepOutcome {
    /// The deadline was reached.
    Reached,
    /// A stop was requested (see [`crate::signal`]) while sleeping.
    StopRequested,
}

/// Sleeps until the monotonic time `t_ns` with `clock_nanosleep(TIMER_ABSTIME)`: no drift, no
/// accumulated error. Returns early when a stop is requested (SIGINT/SIGTERM).
pub fn sleep_until_ns(t_ns: u64) -> SleepOutcome {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with
        // TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if crate::signal::stop_requested() {
            return SleepOutcome::StopRequested;
        }
        if rc == 0 || rc != libc::EINTR {
            return SleepOutcome::Reached;
        }
    }
}

/// Sleeps until `spin_ns` before `t_ns`, then spins on the clock until `t_ns` (sleep-then-spin:
/// trades a little CPU for a much tighter wake-up). `spin_ns = 0` is a plain absolute sleep.
/// The thread always sleeps at least once per call when `spin_ns` is shorter than the time
/// left, which keeps a SCHED_FIFO thread clear of the kernel's RT throttle.
pub fn sleep_then_spin_until_ns(t_ns: u64, spin_ns: u64) -> SleepOutcome {
    if spin_ns == 0 {
        return sleep_until_ns(t_ns);
    }
    if sleep_until_ns(t_ns.saturating_sub(spin_ns)) == SleepOutcome::StopRequested {
        return SleepOutcome::StopRequested;
    }
    while monotonic_ns() < t_ns {
        core::hint::spin_loop();
    }
    SleepOutcome::Reached
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_deadline_is_in_the_past_expect_immediate_return_reached() {
        assert_eq!(sleep_until_ns(1), SleepOutcome::Reached);
    }

    #[test]
    fn when_sleeping_until_t_expect_to_wake_not_before_t() {
        let t = monotonic_ns() + 2_000_000;
        assert_eq!(sleep_then_spin_until_ns(t, 500_000), SleepOutcome::Reached);
        assert!(monotonic_ns() >= t);
    }
}
