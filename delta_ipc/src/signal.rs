//! SIGINT/SIGTERM handling shared by every process of the stack.
//!
//! iceoryx2's own signal handling is disabled on every node and WaitSet of the stack
//! ([`iceoryx2::prelude::SignalHandlingMode::Disabled`]); instead [`install_stop_handler`]
//! records the request in an atomic flag, and every loop polls [`stop_requested`] at least
//! once per cycle (every blocking wait of the stack has a bounded timeout). One mechanism for
//! all processes, and the loops decide where they stop (a clean end of cycle).

use core::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    // Only async-signal-safe operations: two atomic stores.
    SIGNAL.store(sig, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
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

/// True once SIGINT or SIGTERM was received (or [`request_stop`] was called).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// The signal that requested the stop (0 if none or if requested in code).
pub fn stop_signal() -> i32 {
    SIGNAL.load(Ordering::Relaxed)
}

/// Requests a stop from code (same effect as a signal).
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}
