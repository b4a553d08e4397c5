//! Sampling a motion must not allocate: it runs in the 1 kHz loop (issue 28). A counting
//! global allocator wraps the system one and counts the allocations (and reallocations)
//! this thread makes while the flag is set (the pattern of `no_alloc_control.rs`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;

use delta_core::Vector3;
use delta_core::config::{ScenarioKind, StackConfig, Waypoint};
use delta_core::motion::{Motion, MotionError};

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// This thread's count: tests run in parallel threads, each counts its own.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_one() {
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    }
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Samples `m` as the loop does (joint, Cartesian, next rest, payload) every `period_s` for
/// `cycles` cycles, plus the error path, with counting on; returns the allocations.
fn allocations_sampling(m: &Motion, period_s: f64, cycles: u64) -> u64 {
    let before = ALLOCATIONS.with(Cell::get);
    COUNTING.with(|c| c.set(true));
    let mut sum = 0.0;
    let mut errors = 0u64;
    for k in 0..cycles {
        let t = k as f64 * period_s;
        match m.joint(black_box(t)) {
            Ok(j) => sum += j.q_rad[0] + j.qdd_radps2[1],
            Err(_) => errors += 1,
        }
        sum += m.cartesian(black_box(t)).xd_mps.norm();
        sum += m.next_rest_s(black_box(t));
        sum += m.payload_kg_at(black_box(t));
    }
    // The error path allocates nothing either.
    for t in [-1.0, f64::NAN, f64::INFINITY] {
        if let Err(e) = m.joint(black_box(t)) {
            assert_eq!(e, MotionError::InvalidTime);
        }
        sum += m.cartesian(black_box(t)).x_m.z + m.next_rest_s(black_box(t));
    }
    COUNTING.with(|c| c.set(false));
    black_box(sum);
    assert_eq!(errors, 0, "{}: the motion failed in the loop", m.name());
    ALLOCATIONS.with(Cell::get) - before
}

fn motions() -> Vec<Motion> {
    let mut cfg = StackConfig::default();
    let robot = cfg.robot;
    cfg.motion.waypoints = (0..200)
        .map(|i| {
            let a = i as f64 * 0.37;
            Waypoint {
                x_m: 0.1 * a.cos(),
                y_m: 0.1 * a.sin(),
                z_m: -0.45 + 0.02 * (i % 3) as f64,
                dwell_s: if i % 5 == 0 { 0.01 } else { 0.0 },
            }
        })
        .collect();
    vec![
        Motion::paper(&cfg.trajectory, ScenarioKind::Nominal, &robot).unwrap(),
        Motion::paper(&cfg.trajectory, ScenarioKind::HighSpeed, &robot).unwrap(),
        Motion::hold(Vector3::new(-0.2, -0.3, -0.1), &robot).unwrap(),
        Motion::waypoints(&cfg.motion, &robot).unwrap(),
        Motion::pick_place(&cfg.motion, &robot).unwrap(),
    ]
}

#[test]
fn when_every_motion_is_sampled_in_the_loop_expect_no_allocation() {
    let motions = motions();
    for m in &motions {
        // The whole motion and beyond its end (a path holds its last point).
        let cycles = m.duration_s().map_or(5000, |d| (d * 1e3) as u64 + 500);
        assert_eq!(allocations_sampling(m, 1e-3, cycles), 0, "{}", m.name());
    }
}

#[test]
fn when_the_counter_sees_an_allocation_expect_it_counted() {
    // The counter itself works: a fresh Vec under counting is one allocation.
    let before = ALLOCATIONS.with(Cell::get);
    COUNTING.with(|c| c.set(true));
    let v: Vec<u64> = black_box(Vec::with_capacity(16));
    COUNTING.with(|c| c.set(false));
    drop(v);
    assert_eq!(ALLOCATIONS.with(Cell::get) - before, 1);
}
