//! Property test of the run's approach (`delta_core::phases`): for any start pose within the
//! soft joint limits from which the run may start, the approach's reference stays within
//! `approach.max_joint_speed_rad_s` and `approach.max_joint_accel_rad_s2` and ends at the
//! task's start pose, at rest, continuous into the settle phase and the task.

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::phases::{PhaseError, PhasePlan, RunPhase};
use proptest::prelude::*;

fn cfg(speed: f64, accel: f64) -> StackConfig {
    let mut cfg = StackConfig::default();
    cfg.approach.max_joint_speed_rad_s = speed;
    cfg.approach.max_joint_accel_rad_s2 = accel;
    cfg
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn when_the_robot_starts_anywhere_it_may_expect_the_approach_within_its_bounds_ending_at_rest(
        q in prop::array::uniform3(-1.4f64..1.4),
        speed in 0.05f64..3.0,
        accel in 0.2f64..20.0,
    ) {
        let cfg = cfg(speed, accel);
        let plan = PhasePlan::new(&cfg).unwrap();
        let q0 = Vector3::from(q);
        let t = match plan.begin(&q0) {
            Ok(t) => t,
            // Poses the robot cannot stand in (no forward kinematics), or moves through one,
            // are refused, with the reason: not a case of this property.
            Err(PhaseError::Pose(_) | PhaseError::Approach { .. }) => return Ok(()),
            Err(e) => panic!("{e}"),
        };
        let p_s = plan.period_s();
        let (k0, k1) = (t.k_approach(), t.k_settle());
        prop_assert_eq!(t.phase_at(k0.saturating_sub(1)), RunPhase::Hold);
        let start = plan.start_q_rad();
        // Sampled every period, and the quintic itself every tenth of one.
        for k in k0..k1 {
            let r = t.reference(&plan, k).unwrap();
            prop_assert_eq!(t.phase_at(k), RunPhase::Approach);
            prop_assert!(r.qd_radps.amax() <= speed * (1.0 + 1e-9), "k {} v {}", k, r.qd_radps);
            prop_assert!(r.qdd_radps2.amax() <= accel * (1.0 + 1e-6), "k {} a {}", k, r.qdd_radps2);
            // Inside the box between its ends: inside the soft limits.
            for j in 0..3 {
                let (lo, hi) = (q0[j].min(start[j]), q0[j].max(start[j]));
                prop_assert!(r.q_rad[j] >= lo - 1e-12 && r.q_rad[j] <= hi + 1e-12);
            }
        }
        let m = t.approach();
        for i in 0..=(10 * (k1 - k0)) {
            let (_, v, a) = m.eval(i as f64 * p_s / 10.0);
            prop_assert!(v.amax() <= speed * (1.0 + 1e-9) && a.amax() <= accel * (1.0 + 1e-6));
        }
        // At its end: the start pose, at rest, and so is the settle phase's reference.
        let end = t.reference(&plan, k1).unwrap();
        prop_assert_eq!(t.phase_at(k1), RunPhase::Settle);
        prop_assert!((end.q_rad - start).amax() < 1e-12);
        prop_assert_eq!(end.qd_radps, Vector3::zeros());
        prop_assert_eq!(end.qdd_radps2, Vector3::zeros());
        let (q_end, v_end, a_end) = m.eval(m.duration_s);
        prop_assert!((q_end - start).amax() < 1e-12);
        prop_assert_eq!((v_end, a_end), (Vector3::zeros(), Vector3::zeros()));
        // The task's first reference is that pose at rest too.
        let task0 = plan.motion().joint(0.0).unwrap();
        prop_assert!((task0.q_rad - start).amax() < 1e-9);
        prop_assert!(task0.qd_radps.amax() < 1e-9 && task0.qdd_radps2.amax() < 1e-6);
    }
}
