//! Property tests of the Delta model over the workspace (kinematic round trips, Jacobians
//! against finite differences, the regressor identity, gravity as the gradient of the
//! potential) and the energy-conservation test of the dynamics.

use delta_core::dynamics::DeltaModel;
use delta_core::kinematics::DeltaKinematics;
use delta_core::params::RobotParams;
use delta_core::{Matrix3, Vector3};
use proptest::prelude::*;

fn kin() -> DeltaKinematics {
    DeltaKinematics::new(&RobotParams::paper())
}

fn model() -> DeltaModel {
    DeltaModel::new(&RobotParams::paper())
}

/// `b_i` of the constraint (`B = diag(b_i)`), recomputed here from the public positions:
/// `b_i = -d_i . c_i'` with `d_i` the forearm vector. `b_i > 0` on the elbow-out branch; its
/// size (relative to `L l`) measures the distance to the workspace border.
fn b_rel(q: &Vector3<f64>, x: &Vector3<f64>) -> [f64; 3] {
    let k = kin();
    let p = RobotParams::paper();
    let elbows = k.elbow_positions(q);
    let plate = k.plate_joint_positions(x);
    let mut out = [0.0; 3];
    for i in 0..3 {
        let u = p.arm_axis(i);
        let d = plate[i] - elbows[i];
        let dc = u * (-q[i].sin()) + Vector3::new(0.0, 0.0, q[i].cos());
        out[i] = -d.dot(&dc) / p.forearm_length_m;
    }
    out
}

/// `det A / (|d_1| |d_2| |d_3|)`: the distance from a parallel singularity.
fn a_rel(q: &Vector3<f64>, x: &Vector3<f64>) -> f64 {
    let k = kin();
    let elbows = k.elbow_positions(q);
    let plate = k.plate_joint_positions(x);
    let d: Vec<Vector3<f64>> = (0..3).map(|i| plate[i] - elbows[i]).collect();
    let a = Matrix3::from_rows(&[d[0].transpose(), d[1].transpose(), d[2].transpose()]);
    a.determinant() / (d[0].norm() * d[1].norm() * d[2].norm())
}

/// A joint configuration inside the well-conditioned workspace: FK succeeds, the elbow-out
/// branch, away from both kinds of singularity.
fn well_conditioned(q: &Vector3<f64>) -> Option<Vector3<f64>> {
    let x = kin().forward(q).ok()?;
    let b = b_rel(q, &x);
    (b.iter().all(|b| *b > 0.1) && a_rel(q, &x).abs() > 0.05).then_some(x)
}

fn joint_angles() -> impl Strategy<Value = Vector3<f64>> {
    (-0.8f64..1.0, -0.8f64..1.0, -0.8f64..1.0).prop_map(|(a, b, c)| Vector3::new(a, b, c))
}

fn velocities() -> impl Strategy<Value = Vector3<f64>> {
    (-8.0f64..8.0, -8.0f64..8.0, -8.0f64..8.0).prop_map(|(a, b, c)| Vector3::new(a, b, c))
}

fn accelerations() -> impl Strategy<Value = Vector3<f64>> {
    (-500.0f64..500.0, -500.0f64..500.0, -500.0f64..500.0)
        .prop_map(|(a, b, c)| Vector3::new(a, b, c))
}

/// A point in a cylinder around the home position (radius 0.15 m, z in [-0.52, -0.32] m).
fn plate_points() -> impl Strategy<Value = Vector3<f64>> {
    (
        0.0f64..0.15,
        -std::f64::consts::PI..std::f64::consts::PI,
        -0.52f64..-0.32,
    )
        .prop_map(|(r, a, z)| Vector3::new(r * a.cos(), r * a.sin(), z))
}

/// Central finite difference of the Jacobian along `qd`: `(J(q + h qd) - J(q - h qd)) / 2h`.
fn jacobian_along(q: &Vector3<f64>, qd: &Vector3<f64>, h: f64) -> Option<Matrix3<f64>> {
    let k = kin();
    let j_at = |q: Vector3<f64>| -> Option<Matrix3<f64>> {
        let x = k.forward(&q).ok()?;
        k.jacobian(&q, &x).ok()
    };
    Some((j_at(q + qd * h)? - j_at(q - qd * h)?) / (2.0 * h))
}

proptest! {
    #[test]
    fn when_ik_of_fk_expect_same_joint_angles(q in joint_angles()) {
        let Some(x) = well_conditioned(&q) else { return Err(TestCaseError::reject("ill-conditioned")) };
        let q2 = kin().inverse(&x).unwrap();
        prop_assert!((q - q2).amax() < 1e-12, "q = {q}, IK(FK(q)) = {q2}");
    }

    #[test]
    fn when_fk_of_ik_expect_same_point(x in plate_points()) {
        let Ok(q) = kin().inverse(&x) else { return Err(TestCaseError::reject("out of reach")) };
        let x2 = kin().forward(&q).unwrap();
        prop_assert!((x - x2).amax() < 1e-12, "x = {x}, FK(IK(x)) = {x2}");
    }

    #[test]
    fn when_ik_succeeds_anywhere_expect_fk_gives_the_point_back(
        x in (-0.7f64..0.7, -0.7f64..0.7, -0.9f64..0.5).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    ) {
        // Over a box much larger than the workspace (including points above the base): IK
        // either fails with an error or returns angles whose FK is the point.
        if let Ok(q) = kin().inverse(&x) {
            let x2 = kin().forward(&q);
            prop_assert!(x2.is_ok(), "x = {x}, q = {q}, FK: {x2:?}");
            let x2 = x2.unwrap();
            prop_assert!((x - x2).amax() < 1e-6, "x = {x}, FK(IK(x)) = {x2}");
        }
    }

    #[test]
    fn when_whole_cylinder_sampled_expect_reachable_and_well_conditioned(x in plate_points()) {
        // The cylinder used above is inside the workspace, away from singularities: the
        // round-trip test is not vacuous.
        let q = kin().inverse(&x).unwrap();
        prop_assert!(well_conditioned(&q).is_some(), "x = {x}, q = {q}");
    }

    #[test]
    fn when_jacobian_compared_with_finite_differences_expect_match(q in joint_angles()) {
        let Some(x) = well_conditioned(&q) else { return Err(TestCaseError::reject("ill-conditioned")) };
        let k = kin();
        let j = k.jacobian(&q, &x).unwrap();
        let h = 1e-6;
        for c in 0..3 {
            let mut e = Vector3::zeros();
            e[c] = h;
            let fd = (k.forward(&(q + e)).unwrap() - k.forward(&(q - e)).unwrap()) / (2.0 * h);
            let err = (j.column(c) - fd).amax();
            prop_assert!(err < 1e-8 * (1.0 + j.amax()), "column {c}: J = {j}, fd = {fd}");
        }
    }

    #[test]
    fn when_jacobian_dot_compared_with_finite_differences_expect_match(
        q in joint_angles(), qd in velocities()
    ) {
        let Some(x) = well_conditioned(&q) else { return Err(TestCaseError::reject("ill-conditioned")) };
        let k = kin();
        let j = k.jacobian(&q, &x).unwrap();
        let jdot = k.jacobian_dot(&q, &qd, &x, &(j * qd)).unwrap();
        let fd = jacobian_along(&q, &qd, 1e-7).unwrap();
        let err = (jdot - fd).amax();
        prop_assert!(err < 1e-6 * (1.0 + jdot.amax()), "Jdot = {jdot}, fd = {fd}");
        // `state` agrees with the separate calls.
        let st = k.state(&q, &qd).unwrap();
        prop_assert!((st.jdot - jdot).amax() <= 1e-14 * (1.0 + jdot.amax()));
    }

    #[test]
    fn when_regressor_times_theta_expect_inverse_dynamics(
        q in joint_angles(), qd in velocities(), qdd in accelerations()
    ) {
        if well_conditioned(&q).is_none() { return Err(TestCaseError::reject("ill-conditioned")) }
        let m = model();
        let y_theta = m.regressor(&q, &qd, &qdd).unwrap() * m.theta;
        let direct = m.mass_matrix(&q).unwrap() * qdd
            + m.coriolis_qd(&q, &qd).unwrap()
            + m.gravity(&q).unwrap();
        let scale = direct.amax().max(1e-3);
        prop_assert!((y_theta - direct).amax() < 1e-12 * scale, "Y Theta = {y_theta}, M qdd + C qd + G = {direct}");
        let id = m.inverse_dynamics(&q, &qd, &qdd).unwrap();
        prop_assert!((id - direct).amax() < 1e-12 * scale);
    }

    #[test]
    fn when_forward_dynamics_of_inverse_dynamics_expect_same_acceleration(
        q in joint_angles(), qd in velocities(), qdd in accelerations()
    ) {
        if well_conditioned(&q).is_none() { return Err(TestCaseError::reject("ill-conditioned")) }
        let m = model();
        let tau = m.inverse_dynamics(&q, &qd, &qdd).unwrap();
        let qdd2 = m.forward_dynamics(&q, &qd, &tau).unwrap();
        prop_assert!((qdd - qdd2).amax() < 1e-9 * (1.0 + qdd.amax()), "{qdd} vs {qdd2}");
    }

    #[test]
    fn when_mass_matrix_evaluated_expect_symmetric_positive_definite(q in joint_angles()) {
        if well_conditioned(&q).is_none() { return Err(TestCaseError::reject("ill-conditioned")) }
        let m = model().mass_matrix(&q).unwrap();
        prop_assert!((m - m.transpose()).amax() < 1e-15);
        let eig = m.symmetric_eigenvalues();
        prop_assert!(eig.iter().all(|e| *e >= model().theta[0] * (1.0 - 1e-12)), "{eig}");
    }

    #[test]
    fn when_gravity_compared_with_potential_gradient_expect_match(q in joint_angles()) {
        if well_conditioned(&q).is_none() { return Err(TestCaseError::reject("ill-conditioned")) }
        let m = model();
        let g = m.gravity(&q).unwrap();
        let h = 1e-6;
        for c in 0..3 {
            let mut e = Vector3::zeros();
            e[c] = h;
            let fd = (m.potential_energy(&(q + e)).unwrap() - m.potential_energy(&(q - e)).unwrap())
                / (2.0 * h);
            prop_assert!((g[c] - fd).abs() < 1e-7 * (1.0 + g.amax()), "G = {g}, dV/dq_{c} = {fd}");
        }
    }
}

/// Total energy `T + V` of the model at a state.
fn energy(m: &DeltaModel, q: &Vector3<f64>, qd: &Vector3<f64>) -> f64 {
    m.kinetic_energy(q, qd).unwrap() + m.potential_energy(q).unwrap()
}

/// One classical RK4 step of `qdd = forward_dynamics(q, qd, 0)`.
fn rk4_step(m: &DeltaModel, q: &mut Vector3<f64>, qd: &mut Vector3<f64>, dt: f64) {
    let tau = Vector3::zeros();
    let f = |q: &Vector3<f64>, qd: &Vector3<f64>| m.forward_dynamics(q, qd, &tau).unwrap();
    let k1q = *qd;
    let k1v = f(q, qd);
    let k2q = *qd + k1v * (dt / 2.0);
    let k2v = f(&(*q + k1q * (dt / 2.0)), &k2q);
    let k3q = *qd + k2v * (dt / 2.0);
    let k3v = f(&(*q + k2q * (dt / 2.0)), &k3q);
    let k4q = *qd + k3v * dt;
    let k4v = f(&(*q + k3q * dt), &k4q);
    *q += (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (dt / 6.0);
    *qd += (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (dt / 6.0);
}

/// A configuration released at rest about 0.35 rad from the hanging equilibrium (all
/// q_i = -1.625 rad, the arms pointing down, found by minimising V). Released from the working
/// area instead, the free fall reaches a singular configuration within 0.5 s (a real robot
/// meets its joint stops first), so the energy test swings around the stable equilibrium.
fn released_q() -> Vector3<f64> {
    Vector3::new(-1.275, -1.825, -1.525)
}

#[test]
fn when_released_without_torque_expect_energy_conserved() {
    let m = model();
    let mut q = released_q();
    let mut qd = Vector3::zeros();
    let e0 = energy(&m, &q, &qd);
    let dt = 1e-4;
    let mut max_dev: f64 = 0.0;
    let mut max_kinetic: f64 = 0.0;
    let mut max_excursion: f64 = 0.0;
    for _ in 0..20_000 {
        rk4_step(&m, &mut q, &mut qd, dt);
        max_dev = max_dev.max((energy(&m, &q, &qd) - e0).abs());
        max_kinetic = max_kinetic.max(m.kinetic_energy(&q, &qd).unwrap());
        max_excursion = max_excursion.max((q - released_q()).amax());
    }
    // The motion is real: the arms swing by more than 0.3 rad.
    assert!(max_excursion > 0.3, "excursion {max_excursion} rad");
    // Relative to the energy exchanged (not to V's arbitrary zero, which is larger here).
    let drift = max_dev / max_kinetic;
    assert!(
        drift < 1e-9,
        "relative energy drift {drift:e} (E0 = {e0} J, T_max = {max_kinetic} J)"
    );
}

#[test]
fn when_sign_of_arm_gravity_flipped_expect_energy_not_conserved() {
    // The energy test above is able to see a wrong gravity sign: with m_req's term
    // reversed (q positive downward by mistake) the same simulation drifts.
    let mut m = model();
    let mut q = released_q();
    let mut qd = Vector3::zeros();
    let e0 = energy(&m, &q, &qd);
    let true_m_req = m.theta[2];
    m.theta[2] = -true_m_req; // dynamics with the wrong sign ...
    let mut max_kinetic: f64 = 0.0;
    for _ in 0..5_000 {
        rk4_step(&m, &mut q, &mut qd, 1e-4);
        max_kinetic = max_kinetic.max(m.kinetic_energy(&q, &qd).unwrap());
    }
    m.theta[2] = true_m_req; // ... measured with the right energy
    let dev = (energy(&m, &q, &qd) - e0).abs();
    assert!(
        dev > 1e-3 * max_kinetic,
        "deviation {dev} J, T_max = {max_kinetic} J"
    );
}
