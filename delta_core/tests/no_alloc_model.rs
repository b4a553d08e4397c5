//! The model's per-cycle functions must not allocate: a counting global allocator wraps the
//! system one and counts allocations made by this thread while its flag is set. Errors are
//! exercised too (an unreachable point, a singular configuration, NaN input): the error path
//! must not allocate either.

use std::hint::black_box;

use delta_core::Vector3;
use delta_core::dynamics::DeltaModel;
use delta_core::params::RobotParams;

mod counting;
use counting::{COUNTING, allocations};

#[global_allocator]
static GLOBAL: counting::Counting = counting::Counting;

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
