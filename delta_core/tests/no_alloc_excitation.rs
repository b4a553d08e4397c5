//! Sampling the identification's excitation must not allocate (it is to become a variant of
//! the shared motion type, sampled in the controller's loop): a counting global allocator
//! wraps the system one and counts allocations made by this thread while its flag is set.
//! The error path (a negative time) and the hold after the end are exercised too.

use std::hint::black_box;

use delta_core::identification::{FourierExcitation, default_centre_q_rad};
use delta_core::params::RobotParams;

mod counting;
use counting::{COUNTING, allocations};

#[global_allocator]
static GLOBAL: counting::Counting = counting::Counting;

#[test]
fn when_the_excitation_is_sampled_at_1_khz_expect_no_allocation() {
    let robot = RobotParams::paper();
    let centre = default_centre_q_rad(&robot).unwrap();
    let free: Vec<f64> = (0..21).map(|i| 0.05 * (f64::from(i) * 1.3).cos()).collect();
    let sut = FourierExcitation::from_free(&robot, centre, 0.2, 5, 2, &free).unwrap();
    let before = allocations();
    COUNTING.with(|c| c.set(true));
    let mut n_ok = 0u64;
    for k in 0..12_000u32 {
        let t_s = f64::from(k) * 1e-3;
        n_ok += u64::from(black_box(sut.joint(black_box(t_s))).is_ok());
        black_box(sut.joint(-1.0).is_err());
        black_box(sut.duration_s() + sut.start_q_rad().x);
    }
    COUNTING.with(|c| c.set(false));
    let allocations = allocations() - before;
    assert_eq!(
        n_ok, 12_000,
        "every sample is inside the workspace (the last 2 s: the hold)"
    );
    assert_eq!(allocations, 0, "sampling allocated {allocations} times");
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
