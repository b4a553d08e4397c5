//! SIGINT/SIGTERM handling shared by every process of the stack.
//!
//! iceoryx2's own signal handling is disabled on every node and WaitSet of the stack
//! ([`iceoryx2::prelude::SignalHandlingMode::Disabled`]); instead [`install_stop_handler`]
//! records the request in the contract's stop flag (`delta_ipc::stop`, which the waits of
//! `delta_ipc` honour), and every loop polls [`stop_requested`] at least once per cycle (every
//! blocking wait of the stack has a bounded timeout). One mechanism for all processes, and the
//! loops decide where they stop (a clean end of cycle).

use core::sync::atomic::{AtomicI32, AtomicU32, Ordering};

pub use delta_ipc::stop::{request_stop, stop_requested, take_stop_request};

static SIGNAL: AtomicI32 = AtomicI32::new(0);
static SIGINTS: AtomicU32 = AtomicU32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    // Only async-signal-safe operations: atomics. The first signal is kept: it is the one that
    // requested the stop (a later SIGTERM of the supervisor does not hide a SIGINT).
    let _ = SIGNAL.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
    if sig == libc::SIGINT {
        SIGINTS.fetch_add(1, Ordering::SeqCst);
    }
    request_stop();
}

/// How many SIGINTs arrived (a second Ctrl-C during a safe stop asks for torque off now).
pub fn sigint_count() -> u32 {
    SIGINTS.load(Ordering::SeqCst)
}

/// Installs the handler for SIGINT and SIGTERM (without `SA_RESTART`, so blocking calls return
/// `EINTR` and loops see the request at once). Returns false if the kernel refused.
pub fn install_stop_handler() -> bool {
    let mut ok = true;
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction is valid; the handler only touches atomics.
        unsafe {
            let mut sa: libc::sigaction = core::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            sa.sa_flags = 0;
            ok &= libc::sigaction(sig, &sa, core::ptr::null_mut()) == 0;
        }
    }
    ok
}

/// The (first) signal that requested the stop (0 if none or if requested in code).
pub fn stop_signal() -> i32 {
    SIGNAL.load(Ordering::Relaxed)
}

/// The name of a stop signal: `SIGINT`, `SIGTERM` (what [`install_stop_handler`] catches), else
/// `signal`.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        _ => "signal",
    }
}

/// `Some("stopped by SIGTERM (signal 15)")` when a signal requested the stop: the line a process
/// of the stack logs at its end, so that who stopped it can be seen (the supervisor's SIGTERM,
/// or a terminal's SIGINT, which reaches only the supervisor since its children run in
/// process groups of their own).
pub fn stopped_by() -> Option<String> {
    let sig = stop_signal();
    (sig != 0).then(|| format!("stopped by {} (signal {sig})", signal_name(sig)))
}
