//! In-process closed loop (trajectory + law + gate + plant) with the default plant mismatch.

use delta_core::config::{ControllerKind, ScenarioKind, StackConfig};
use delta_core::params::THETA_M_TP;
use delta_core::sim::{SimOptions, simulate, simulate_with};

fn cfg(kind: ControllerKind, scenario: ScenarioKind, duration_s: f64) -> StackConfig {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.controller = kind;
    cfg.run.scenario = scenario;
    cfg.run.duration_s = duration_s;
    cfg
}

#[test]
fn when_each_law_runs_the_nominal_scenario_expect_bounded_error_and_torque() {
    for kind in ControllerKind::ALL {
        let r = simulate(&cfg(kind, ScenarioKind::Nominal, 4.0)).unwrap();
        assert_eq!(r.cycles, 4000);
        assert!(r.rmse_t_mm < 2.0, "{kind:?}: RMSE_T {} mm", r.rmse_t_mm);
        assert!(r.rmse_j_deg < 0.5, "{kind:?}: RMSE_J {} deg", r.rmse_j_deg);
        let after = r.rmse_t_after_mm.unwrap();
        assert!(after < 2.0, "{kind:?}: RMSE_T after transient {after} mm");
        assert!(
            r.max_abs_torque_nm <= 23.0,
            "{kind:?}: {}",
            r.max_abs_torque_nm
        );
        assert!(
            r.max_abs_torque_cmd_nm < 23.0,
            "{kind:?}: {}",
            r.max_abs_torque_cmd_nm
        );
        assert_eq!(r.saturated_cycles, 0, "{kind:?}");
    }
}

#[test]
fn when_adaptive_law_runs_expect_m_tp_estimate_to_approach_the_true_plate_mass() {
    let mut c = cfg(ControllerKind::AffStSmc, ScenarioKind::Nominal, 8.0);
    // The paper's start from 0, far from the truth, so that the approach is visible.
    c.control.aff_st_smc.m_tp_initial_kg = Some(0.0);
    let r = simulate(&c).unwrap();
    let truth = r.theta_true_final[THETA_M_TP];
    let nominal = c.robot.m_tp_kg() + c.plant.payload_kg;
    assert!((truth - nominal).abs() < 1e-12);
    let initial = 0.0;
    let estimate = r.theta_hat_final[THETA_M_TP];
    assert!(
        (estimate - truth).abs() < 0.25 * (initial - truth).abs(),
        "estimate {estimate} kg, true {truth} kg, initial {initial} kg"
    );
    assert!(r.m_tp_settling_s.is_some());
}

#[test]
fn when_payload_steps_expect_the_estimate_to_follow() {
    let c = cfg(ControllerKind::AffStSmc, ScenarioKind::PayloadStep, 10.0);
    let r = simulate(&c).unwrap();
    let truth = r.theta_true_final[THETA_M_TP];
    assert!(
        (truth - (c.robot.m_tp_kg() + c.plant.payload_kg + c.trajectory.payload_step_kg)).abs()
            < 1e-12
    );
    let estimate = r.theta_hat_final[THETA_M_TP];
    let before_step = c.robot.m_tp_kg() + c.plant.payload_kg;
    assert!(
        (estimate - truth).abs() < 0.5 * (before_step - truth).abs(),
        "estimate {estimate} kg, true {truth} kg"
    );
}

#[test]
fn when_projection_bound_is_tight_expect_the_estimate_never_beyond_it() {
    let mut c = cfg(ControllerKind::AffStSmc, ScenarioKind::Nominal, 3.0);
    c.control.aff_st_smc.theta_max[THETA_M_TP] = 0.1;
    let opts = SimOptions {
        trace_decimation: Some(1),
        ..SimOptions::default()
    };
    let r = simulate_with(&c, &opts).unwrap();
    let trace = r.trace.unwrap();
    assert_eq!(trace.len() as u64, r.cycles);
    assert!(trace.iter().all(|s| s.theta_hat[THETA_M_TP] <= 0.1));
    assert!(
        trace.iter().any(|s| s.theta_hat[THETA_M_TP] == 0.1),
        "bound never reached"
    );
}

#[test]
fn when_run_twice_expect_bit_identical_results() {
    let mut c = cfg(ControllerKind::AffStSmc, ScenarioKind::HighSpeed, 1.0);
    c.plant.noise_std_rad = 2e-5;
    let (a, b) = (simulate(&c).unwrap(), simulate(&c).unwrap());
    assert_eq!(a, b);
}

#[test]
fn when_each_law_runs_the_high_speed_scenario_expect_bounded_error() {
    for kind in ControllerKind::ALL {
        let r = simulate(&cfg(kind, ScenarioKind::HighSpeed, 3.0)).unwrap();
        assert!(r.rmse_t_mm < 5.0, "{kind:?}: RMSE_T {} mm", r.rmse_t_mm);
        assert!(r.max_abs_torque_nm <= 23.0);
    }
}
