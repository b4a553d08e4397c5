//! The stop request every wait of the contract honours: [`crate::services::receive_seq`] and
//! [`crate::services::wait_until`] return when it is set, and the loops poll it once per cycle.
//!
//! It is one process-wide atomic flag. The stack's processes set it from their SIGINT/SIGTERM
//! handler (`delta_rt::signal`); a driver that uses only this crate calls [`request_stop`]
//! from its own (an atomic store: async-signal-safe).

use core::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

/// True once a stop was requested.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Requests a stop (async-signal-safe).
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// Takes the stop request: true if one was pending, and the flag is cleared (the supervisor's
/// gate takes each request once, so a later one, e.g. a second Ctrl-C, is seen again).
pub fn take_stop_request() -> bool {
    STOP.swap(false, Ordering::SeqCst)
}
