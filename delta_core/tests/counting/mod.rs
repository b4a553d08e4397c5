//! A counting global allocator for the allocation tests of one test binary each: it wraps
//! the system allocator and counts the allocations this thread makes while [`COUNTING`] is
//! set (per thread, so parallel tests do not interfere). Each test file installs it:
//! `#[global_allocator] static GLOBAL: counting::Counting = counting::Counting;`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting this thread's allocations while [`COUNTING`] is set.
pub struct Counting;

thread_local! {
    /// Whether this thread's allocations are being counted.
    pub static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// This thread's counted allocations (per thread, so parallel tests do not interfere).
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// Counts one allocation if this thread is counting.
fn count() {
    let on = COUNTING.try_with(|c| c.get()).unwrap_or(false);
    if on {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
    }
}

pub fn allocations() -> u64 {
    ALLOCATIONS.with(|n| n.get())
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
