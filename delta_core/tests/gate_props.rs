//! Property tests of the supervisor's gate: whatever the controller sends (NaN, infinities,
//! huge values), the gated torque is finite and within the limit on every joint, in every
//! cycle; and the safe-stop torque is too, at any state.

use delta_core::config::SafetyConfig;
use delta_core::dynamics::DeltaModel;
use delta_core::params::RobotParams;
use delta_core::safety::limiter::{FaultReason, Gate, GateVerdict, safe_stop_torque};
use nalgebra::Vector3;
use proptest::prelude::*;

/// Any f64 at all, with the nasty ones well represented.
fn any_torque() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -30.0f64..30.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(f64::MAX),
        1 => Just(-f64::MAX),
        1 => Just(f64::MIN_POSITIVE),
        1 => Just(-0.0),
        2 => proptest::num::f64::ANY,
    ]
}

fn limit_and_tolerance() -> impl Strategy<Value = (f64, f64)> {
    (0.1f64..23.0, 0.0f64..5.0)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn gated_torque_is_finite_and_within_limit_for_any_command_sequence(
        (limit, tol) in limit_and_tolerance(),
        cmds in proptest::collection::vec((any_torque(), any_torque(), any_torque()), 1..64),
    ) {
        let cfg = SafetyConfig { torque_limit_nm: limit, limit_tolerance_nm: tol, ..SafetyConfig::default() };
        let sut = Gate::new(&cfg);
        for (a, b, c) in cmds {
            let cmd = Vector3::new(a, b, c);
            let out = sut.check(&cmd);
            for i in 0..3 {
                prop_assert!(out.tau_nm[i].is_finite());
                prop_assert!(out.tau_nm[i].abs() <= limit);
            }
            let any_nan = cmd.iter().any(|v| !v.is_finite());
            let over_tol = cmd.iter().any(|v| v.is_finite() && v.abs() > limit + tol);
            match out.verdict {
                GateVerdict::Pass => {
                    prop_assert!(!any_nan && cmd.iter().all(|v| v.abs() <= limit));
                    prop_assert_eq!(out.tau_nm, cmd);
                }
                GateVerdict::Clamped { joints_mask } => {
                    prop_assert!(!any_nan && !over_tol && joints_mask != 0);
                }
                GateVerdict::Fault { reason: FaultReason::NonFiniteTorque, joint } => {
                    prop_assert!(any_nan);
                    prop_assert!(!cmd[joint as usize].is_finite());
                    prop_assert_eq!(out.tau_nm, Vector3::zeros());
                }
                GateVerdict::Fault { reason: FaultReason::TorqueLimitExceeded, joint } => {
                    prop_assert!(!any_nan && over_tol);
                    prop_assert!(cmd[joint as usize].abs() > limit + tol);
                }
                GateVerdict::Fault { reason, .. } => {
                    prop_assert!(false, "unexpected reason {reason}");
                }
            }
        }
    }

    #[test]
    fn safe_stop_torque_is_finite_and_within_limit_at_any_state(
        q in (any_torque(), any_torque(), any_torque()),
        qd in (any_torque(), any_torque(), any_torque()),
        damping in 0.0f64..10.0,
    ) {
        let params = RobotParams::paper();
        let model = DeltaModel::new(&params);
        let gate = Gate::new(&SafetyConfig::default());
        let tau = safe_stop_torque(
            &model,
            &gate,
            &Vector3::new(q.0, q.1, q.2),
            &Vector3::new(qd.0, qd.1, qd.2),
            damping,
        );
        for v in tau.iter() {
            prop_assert!(v.is_finite() && v.abs() <= gate.limit_nm());
        }
    }
}

#[test]
fn when_robot_is_at_rest_at_home_expect_safe_stop_to_hold_gravity() {
    let params = RobotParams::paper();
    let model = DeltaModel::new(&params);
    let gate = Gate::new(&SafetyConfig::default());
    let q = model
        .kin
        .inverse(&Vector3::new(0.0, 0.0, params.z_home_m))
        .unwrap();
    let tau = safe_stop_torque(&model, &gate, &q, &Vector3::zeros(), 0.5);
    let g = model.gravity(&q).unwrap();
    assert!((tau - g).norm() < 1e-15, "tau {tau:?} g {g:?}");
    // Holding gravity: zero acceleration at rest.
    let qdd = model.forward_dynamics(&q, &Vector3::zeros(), &tau).unwrap();
    assert!(qdd.norm() < 1e-9, "{qdd:?}");
}
