//! The baseline's measuring loop allocates nothing once constructed.
//!
//! A counting global allocator counts allocations made on the armed thread only (other test
//! threads do not disturb the count).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use delta_rt::timing::StageHist;
use supervisor::bench::baseline::{OverDeadline, SleepLoop};

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // try_with: the allocator may run while thread-locals are being torn down.
    let _ = ARMED.try_with(|a| {
        if a.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count_allocations(f: impl FnOnce()) -> u64 {
    COUNT.with(|c| c.set(0));
    ARMED.with(|a| a.set(true));
    f();
    ARMED.with(|a| a.set(false));
    COUNT.with(|c| c.get())
}

#[test]
fn when_sleep_loop_runs_expect_zero_allocations() {
    // Plain sleep (cyclictest's method) and sleep-then-spin (the controller's).
    for spin_ns in [0, 20_000] {
        let Ok(mut sut) = SleepLoop::new(100_000, spin_ns) else {
            panic!("cannot build the loop");
        };
        let mut result = Ok(());
        let n = count_allocations(|| result = sut.run_cycles(500));
        assert_eq!(result, Ok(()));
        // 500 periods: each woken (recorded) or skipped.
        assert_eq!(sut.latency().len() + sut.missed_periods(), 500);
        assert_eq!(n, 0, "spin {spin_ns} ns");
    }
}

#[test]
fn when_sleep_loop_marks_over_deadline_periods_expect_zero_allocations() {
    let Ok(mut sut) = SleepLoop::new(100_000, 20_000) else {
        panic!("cannot build the loop");
    };
    // A deadline of 0 ns: every period is over, so every mark is exercised.
    let over = OverDeadline::new(300, 0);
    let first = delta_rt::clock::monotonic_ns() + 100_000;
    let mut result = Ok(());
    let n = count_allocations(|| result = sut.run_from(first, 300, Some(&over)));
    assert_eq!(result, Ok(()));
    assert_eq!(over.count(), 300, "every period woke after a 0 ns deadline");
    assert_eq!(n, 0);
}

#[test]
fn when_histogram_records_any_value_expect_zero_allocations() {
    let mut sut = StageHist::new(1_000_000);
    let n = count_allocations(|| {
        for v in [0, 1, 999, 100_001, 1_000_001, u64::MAX] {
            sut.record_ns(v);
        }
    });
    assert_eq!(n, 0);
    assert_eq!(sut.len(), 6);
}

#[test]
fn when_counting_allocator_is_armed_expect_it_sees_an_allocation() {
    let n = count_allocations(|| {
        let v = std::hint::black_box(vec![1u8; 64]);
        drop(v);
    });
    assert_eq!(n, 1);
}
