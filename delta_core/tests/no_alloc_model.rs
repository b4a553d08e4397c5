//! The model's per-cycle functions must not allocate: a counting global allocator wraps the
//! system one and counts allocations made by this thread while its flag is set. Errors are
//! exercised too (an unreachable point, a singular configuration, NaN input): the error path
//! must not allocate either.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;

use delta_core::Vector3;
use delta_core::dynamics::DeltaModel;
use delta_core::params::RobotParams;

struct Counting;

thread_local! {
    /// Whether this thread's allocations are being counted.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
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

fn allocations() -> u64 {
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

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn when_model_functions_called_many_times_expect_no_allocation() {
    let p = RobotParams::paper();
    let sut = DeltaModel::new(&p);
    let kin = sut.kin;
    let before = allocations();
    COUNTING.with(|c| c.set(true));
    let mut n_ok = 0u64;
    for k in 0..2_000u32 {
        let s = f64::from(k) * 1e-3;
        let x = Vector3::new(
            0.1 * s.sin(),
            0.05 * (2.0 * s).cos(),
            p.z_home_m + 0.03 * s.cos(),
        );
        let qd = Vector3::new(s.cos(), -s.sin(), 0.5);
        let qdd = Vector3::new(10.0 * s, -5.0, 3.0);
        let Ok(q) = kin.inverse(black_box(&x)) else {
            continue;
        };
        let ok = kin.forward(&q).is_ok()
            && kin.jacobian(&q, &x).is_ok()
            && kin.inverse_jacobian(&q, &x).is_ok()
            && kin.jacobian_dot(&q, &qd, &x, &Vector3::zeros()).is_ok()
            && kin.state(&q, &qd).is_ok()
            && sut.mass_matrix(&q).is_ok()
            && sut.coriolis_qd(&q, &qd).is_ok()
            && sut.gravity(&q).is_ok()
            && sut.regressor(&q, &qd, &qdd).is_ok()
            && sut.inverse_dynamics(&q, &qd, &qdd).is_ok()
            && sut.forward_dynamics(&q, &qd, &qdd).is_ok()
            && sut.kinetic_energy(&q, &qd).is_ok()
            && sut.potential_energy(&q).is_ok();
        black_box(kin.elbow_positions(&q));
        n_ok += u64::from(ok);
        // Error paths.
        black_box(kin.inverse(&Vector3::new(0.0, 0.0, -2.0)).is_err());
        black_box(kin.forward(&Vector3::new(f64::NAN, 0.0, 0.0)).is_err());
        black_box(
            kin.jacobian(
                &Vector3::new(-std::f64::consts::FRAC_PI_2, -0.5, -0.5),
                &Vector3::new(0.0, -0.1, -0.72),
            )
            .is_err(),
        );
    }
    COUNTING.with(|c| c.set(false));
    let allocations = allocations() - before;
    assert_eq!(n_ok, 2_000, "every sample point is inside the workspace");
    assert_eq!(allocations, 0, "the model allocated {allocations} times");
}

#[test]
fn when_counting_and_a_vec_is_built_expect_allocation_seen() {
    // The counter above is able to see an allocation (the zero result is not vacuous).
    let before = allocations();
    COUNTING.with(|c| c.set(true));
    let v: Vec<u64> = black_box(vec![1, 2, 3]);
    COUNTING.with(|c| c.set(false));
    drop(v);
    assert!(allocations() > before);
}
