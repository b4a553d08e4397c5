//! A counting global allocator: proves that a real-time loop does not allocate.
//!
//! Each binary of the stack installs it:
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;
//! ```
//!
//! The loop thread calls [`arm`] once start-up is over and [`disarm`] after its last cycle;
//! only allocations (`alloc`, `alloc_zeroed`, `realloc`) made *by that thread while armed* are
//! counted, so start-up, logging after the run and other threads do not pollute the figure.
//!
//! While armed, the thread also keeps up to 512 freed blocks of at most 4 KiB and hands
//! them out again for the same layout (a tiny pool): iceoryx2 0.10 boxes a small shared state
//! for every loaned sample (`ChunkMutSharedState`, one per `send_copy`), which would otherwise
//! be one `malloc` + `free` per publication. [`count`] is what reached the system allocator
//! (must be 0 per cycle after start-up); [`recycled`] is what the pool served.
//! The counter costs one thread-local read per allocation (a `const` thread-local without a
//! destructor, so reading it never allocates).
//!
//! The counter is process-wide: arm one thread per process (the loop thread).
//!
//! [`disarm`] returns `None` when the allocator is not installed in this binary (e.g. in a
//! library test), so "0 allocations" is never claimed without having been counted.

use core::alloc::{GlobalAlloc, Layout};
use core::cell::Cell;
use core::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::alloc::System;

/// The system allocator plus a counter of the allocations made by armed threads.
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

static INSTALLED: AtomicBool = AtomicBool::new(false);
static COUNT: AtomicU64 = AtomicU64::new(0);
static RECYCLED: AtomicU64 = AtomicU64::new(0);
/// `DELTA_ALLOC_TRACE=1` (read by [`arm`]): every allocation counted in the steady state
/// prints its backtrace to stderr (a diagnostic to find one; it costs the loop its timing).
static TRACE: AtomicBool = AtomicBool::new(false);

/// Blocks an armed thread keeps for reuse instead of freeing them. iceoryx2 frees its
/// per-sample states in bursts when a subscriber with a deep buffer (the recorder's) releases
/// many samples at once: 32 slots were measured too few for that (2 allocations per cycle in
/// the supervisor with a recorder attached), 512 enough.
const CACHE_SLOTS: usize = 512;
/// Largest block kept for reuse, bytes.
const CACHE_MAX_BYTES: usize = 4096;

/// `(address, size, align)`; address 0 is an empty slot.
type Slot = (usize, usize, usize);

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    /// A stack of kept blocks: `CACHE[..TOP]` are in use.
    static CACHE: [Cell<Slot>; CACHE_SLOTS] = const { [const { Cell::new((0, 0, 0)) }; CACHE_SLOTS] };
    static TOP: Cell<usize> = const { Cell::new(0) };
}

fn armed() -> bool {
    ARMED.try_with(Cell::get).unwrap_or(false)
}

/// Takes a cached block of exactly `layout` (armed threads only): searched from the most
/// recently kept one down (one step in the usual case: one layout dominates).
fn take_cached(layout: Layout) -> Option<*mut u8> {
    let top = TOP.try_with(Cell::get).ok()?;
    CACHE
        .try_with(|c| {
            let i = (0..top).rev().find(|&i| {
                let (a, sz, al) = c[i].get();
                a != 0 && sz == layout.size() && al == layout.align()
            })?;
            let addr = c[i].get().0;
            // Move the top entry into the hole.
            c[i].set(c[top - 1].get());
            c[top - 1].set((0, 0, 0));
            let _ = TOP.try_with(|t| t.set(top - 1));
            Some(addr as *mut u8)
        })
        .ok()
        .flatten()
}

/// Keeps a freed small block for reuse (armed threads only); false when the cache is full.
fn keep_cached(ptr: *mut u8, layout: Layout) -> bool {
    if layout.size() > CACHE_MAX_BYTES {
        return false;
    }
    let Ok(top) = TOP.try_with(Cell::get) else {
        return false;
    };
    if top >= CACHE_SLOTS {
        return false;
    }
    CACHE
        .try_with(|c| {
            c[top].set((ptr as usize, layout.size(), layout.align()));
            let _ = TOP.try_with(|t| t.set(top + 1));
            true
        })
        .unwrap_or(false)
}

/// Hands every kept block back to `System` (`disarm`).
fn flush_cache() {
    let top = TOP.try_with(|t| t.replace(0)).unwrap_or(0);
    let _ = CACHE.try_with(|c| {
        for slot in c.iter().take(top) {
            let (addr, size, align) = slot.replace((0, 0, 0));
            if addr != 0
                && let Ok(layout) = Layout::from_size_align(size, align)
            {
                // SAFETY: the block came from `System` with this layout and is no longer used.
                unsafe { System.dealloc(addr as *mut u8, layout) };
            }
        }
    });
}

/// With [`TRACE`] on and the warm-up over: the backtrace of this counted allocation, printed
/// with the thread disarmed (what printing allocates is neither counted nor traced).
#[cold]
fn trace_counted(layout: Layout) {
    if !TRACE.load(Ordering::Relaxed) || WARM_BASE.load(Ordering::Relaxed) == u64::MAX {
        return;
    }
    let _ = ARMED.try_with(|a| a.set(false));
    eprintln!(
        "counted allocation of {} bytes in the steady state:\n{}",
        layout.size(),
        std::backtrace::Backtrace::force_capture()
    );
    let _ = ARMED.try_with(|a| a.set(true));
}

#[inline]
fn note_installed() {
    if !INSTALLED.load(Ordering::Relaxed) {
        INSTALLED.store(true, Ordering::Relaxed);
    }
}

// SAFETY: every block comes from `System` with the layout it is later freed with: a cached
// block is only handed out again for exactly the same size and alignment, and the cache is
// flushed back to `System` by `disarm`. The bookkeeping touches only atomics and const
// thread-locals (which never allocate).
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_installed();
        if armed() {
            if let Some(p) = take_cached(layout) {
                RECYCLED.fetch_add(1, Ordering::Relaxed);
                return p;
            }
            COUNT.fetch_add(1, Ordering::Relaxed);
            trace_counted(layout);
        }
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_installed();
        if armed() {
            if let Some(p) = take_cached(layout) {
                RECYCLED.fetch_add(1, Ordering::Relaxed);
                // SAFETY: `p` is a block of `layout.size()` bytes owned by the caller now.
                unsafe { core::ptr::write_bytes(p, 0, layout.size()) };
                return p;
            }
            COUNT.fetch_add(1, Ordering::Relaxed);
            trace_counted(layout);
        }
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if armed() && keep_cached(ptr, layout) {
            return;
        }
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_installed();
        if armed() {
            COUNT.fetch_add(1, Ordering::Relaxed);
            trace_counted(layout);
        }
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// True once [`CountingAlloc`] has served an allocation (it is this binary's allocator).
pub fn installed() -> bool {
    INSTALLED.load(Ordering::Relaxed)
}

/// Cycles of a loop's warm-up: [`warm_up`] marks the steady state from this cycle on. The
/// first cycles fill the recycling pool (one block per sample in flight) and touch lazily
/// initialised state once; from then on a loop must not allocate at all.
pub const WARM_UP_CYCLES: u64 = 100;

/// [`COUNT`] when the warm-up ended; `u64::MAX`: not yet.
static WARM_BASE: AtomicU64 = AtomicU64::new(u64::MAX);

/// Starts counting the calling thread's allocations (the counters are reset).
pub fn arm() {
    TRACE.store(
        std::env::var_os("DELTA_ALLOC_TRACE").is_some_and(|v| v == "1"),
        Ordering::Relaxed,
    );
    COUNT.store(0, Ordering::Relaxed);
    RECYCLED.store(0, Ordering::Relaxed);
    WARM_BASE.store(u64::MAX, Ordering::Relaxed);
    let _ = ARMED.try_with(|a| a.set(true));
}

/// Counts the calling thread's allocations too, without resetting the counters: a helper
/// thread of a loop (the EtherCAT frame pump) arms itself so; what it allocates is added to
/// the loop thread's figure (the counter is process-wide), from the loop's [`arm`] on.
pub fn arm_helper_thread() {
    let _ = ARMED.try_with(|a| a.set(true));
}

/// Called by a loop with its cycle index `k`: at the first call with
/// `k >= WARM_UP_CYCLES` the steady state starts (the count so far is the warm-up's).
/// One relaxed atomic load per call.
pub fn warm_up(k: u64) {
    if k >= WARM_UP_CYCLES && WARM_BASE.load(Ordering::Relaxed) == u64::MAX {
        WARM_BASE.store(COUNT.load(Ordering::Relaxed), Ordering::Relaxed);
    }
}

/// [`disarm`], returning only the allocations of the steady state (after [`warm_up`]
/// marked it). `None`: not counted (the allocator is not installed, or the loop ended before
/// its warm-up did), so "0 allocations" is never claimed without having been counted.
pub fn disarm_steady() -> Option<u64> {
    let total = disarm()?;
    let base = WARM_BASE.load(Ordering::Relaxed);
    (base != u64::MAX).then(|| total.saturating_sub(base))
}

/// Stops counting on the calling thread and frees the blocks it kept for reuse; returns the
/// allocations that reached the system allocator since [`arm`], or `None` when the counting
/// allocator is not installed in this binary.
pub fn disarm() -> Option<u64> {
    let _ = ARMED.try_with(|a| a.set(false));
    flush_cache();
    installed().then(|| COUNT.load(Ordering::Relaxed))
}

/// The allocations that reached the system allocator so far (0 when not armed yet).
pub fn count() -> u64 {
    COUNT.load(Ordering::Relaxed)
}

/// The allocations served from blocks the armed thread freed earlier (no call into the
/// system allocator: iceoryx2 0.10 boxes a small shared state per loaned sample).
pub fn recycled() -> u64 {
    RECYCLED.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    // One test: `INSTALLED` is process-wide, so the two cases must run in this order.
    #[test]
    fn when_not_installed_expect_no_claim_and_when_called_armed_expect_counted() {
        // The test binary uses the system allocator: nothing is counted, nothing claimed.
        arm();
        let v: Vec<u64> = Vec::with_capacity(16);
        drop(v);
        assert_eq!(disarm(), None);

        arm();
        let layout = Layout::new::<[u64; 8]>();
        // SAFETY: a valid non-zero layout; the pointer is freed with the same layout.
        unsafe {
            let p = CountingAlloc.alloc(layout);
            assert!(!p.is_null());
            CountingAlloc.dealloc(p, layout);
        }
        assert_eq!(disarm(), Some(1));

        // Steady state: only what comes after the warm-up counts; none before it is claimed.
        arm();
        // SAFETY: as above.
        unsafe {
            let p = CountingAlloc.alloc(layout);
            CountingAlloc.dealloc(p, layout);
        }
        warm_up(WARM_UP_CYCLES - 1);
        assert_eq!(WARM_BASE.load(Ordering::Relaxed), u64::MAX);
        warm_up(WARM_UP_CYCLES);
        assert_eq!(disarm_steady(), Some(0));
        arm();
        assert_eq!(disarm_steady(), None, "never warmed up: not counted");

        // Freed while armed, allocated again with the same layout: served by the pool.
        arm();
        // SAFETY: as above; the second block is freed with its layout after disarm flushed
        // the pool (it is a fresh System block or the recycled one, both from System).
        unsafe {
            let p = CountingAlloc.alloc(layout);
            CountingAlloc.dealloc(p, layout);
            let q = CountingAlloc.alloc(layout);
            assert_eq!(p, q);
            assert_eq!((count(), recycled()), (1, 1));
            assert_eq!(disarm(), Some(1));
            CountingAlloc.dealloc(q, layout);
        }
    }
}
