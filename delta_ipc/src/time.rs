//! The time base of the contract: every `t_*_ns` field of a payload is `u64` nanoseconds of
//! `CLOCK_MONOTONIC`, the same clock in every process of the machine, so time stamps taken in
//! different processes can be subtracted. The waits of [`crate::services`] measure their
//! deadlines on it too. Sleeping to an instant is the runtime's (`delta_rt::clock`).

/// Now, monotonic ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_never_goes_back() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(b >= a);
    }
}
