//! The plant's default integration (RK4, 10 substeps per 1 ms period) against a 100-substep
//! reference, and the joint stops under a long torque-off.

use delta_core::config::{ControllerKind, ScenarioKind, StackConfig};
use delta_core::control::ControllerCore;
use delta_core::plant::Plant;
use delta_core::safety::limiter::Gate;
use delta_core::sim::simulate;
use nalgebra::Vector3;

/// The gated torques of 1 s of the AFF-ST-SMC closed loop on a 100-substep plant.
fn closed_loop_torques(scenario: ScenarioKind) -> Vec<Vector3<f64>> {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.scenario = scenario;
    cfg.run.controller = ControllerKind::AffStSmc;
    cfg.plant.substeps = 100;
    let mut core = ControllerCore::new(&cfg).unwrap();
    let mut plant = Plant::new(&cfg).unwrap();
    let gate = Gate::new(&cfg.safety);
    (0..1000u64)
        .map(|k| {
            let st = core.step(k, &plant.measure()).unwrap();
            let g = gate.check(&st.tau_cmd_nm);
            plant.step(&g.tau_nm).unwrap();
            g.tau_nm
        })
        .collect()
}

fn replay(scenario: ScenarioKind, substeps: u32, taus: &[Vector3<f64>]) -> Plant {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.scenario = scenario;
    cfg.plant.substeps = substeps;
    let mut plant = Plant::new(&cfg).unwrap();
    for tau in taus {
        plant.step(tau).unwrap();
    }
    plant
}

#[test]
fn when_default_substeps_replay_1_s_of_closed_loop_torque_expect_the_reference_state() {
    // Open loop (the replayed torques), so the difference is the integration error alone,
    // not the closed loop's sensitivity to one encoder quantum (4.8e-5 rad). Measured: 4e-9
    // rad at 2.5 G, 3e-6 rad at 10 G; 4 substeps give 2e-6 and 5e-5 rad.
    for (scenario, bound_rad) in [
        (ScenarioKind::Nominal, 1e-7),
        (ScenarioKind::HighSpeed, 1.5e-5),
    ] {
        let taus = closed_loop_torques(scenario);
        let reference = replay(scenario, 100, &taus);
        let sut = replay(
            scenario,
            StackConfig::paper_protocol().plant.substeps,
            &taus,
        );
        let dq = (sut.q_rad() - reference.q_rad()).amax();
        let dqd = (sut.qd_radps() - reference.qd_radps()).amax();
        assert!(dq < bound_rad, "{scenario:?}: |dq| = {dq} rad");
        assert!(dqd < 10.0 * bound_rad, "{scenario:?}: |dqd| = {dqd} rad/s");
    }
}

#[test]
fn when_default_substeps_run_the_closed_loop_expect_the_reference_rmse_within_1_percent() {
    // Closed loop, a 1e-9 rad difference can flip one quantised sample and the
    // sliding-mode laws react to it, so the runs part at the level of an encoder quantum
    // whatever the substeps: measured 0.5 % at most (FF-ST-SMC, 2.5 G), for 10 substeps and
    // for 4 alike.
    for kind in ControllerKind::ALL {
        let mut cfg = StackConfig::paper_protocol();
        cfg.run.controller = kind;
        cfg.run.duration_s = 3.0;
        let sut = simulate(&cfg).unwrap();
        cfg.plant.substeps = 100;
        let reference = simulate(&cfg).unwrap();
        let rel = (sut.rmse_t_mm - reference.rmse_t_mm).abs() / reference.rmse_t_mm;
        assert!(
            rel < 1e-2,
            "{kind:?}: {} mm vs {} mm",
            sut.rmse_t_mm,
            reference.rmse_t_mm
        );
    }
}
