//! The control-quality results that matter (issue 4, docs/CONTROL_STUDY.md), held with the
//! default configuration: the estimate stays within its bounds, no law reaches the 23 N m
//! limit on the paper's trajectories, and the measured ranking holds with a margin that
//! noise or a small code change cannot flip. Runs are shorter than the study's 10 s where the
//! result is the same.

use delta_core::config::{AdaptMode, ControllerKind, ScenarioKind, StackConfig};
use delta_core::params::THETA_M_TP;
use delta_core::sim::{SimOptions, SimResult, simulate_with};

/// Length of each scenario's runs here, s (the payload step is at half of it).
fn duration_s(scenario: ScenarioKind) -> f64 {
    match scenario {
        ScenarioKind::Nominal => 5.0,
        ScenarioKind::HighSpeed => 4.0,
        ScenarioKind::PayloadStep => 8.0,
        ScenarioKind::Hold | ScenarioKind::PickPlace => unreachable!("not a scenario of the paper"),
    }
}

/// Transient excluded from the "after" figures: the study's 2 s, except for the payload step,
/// where "after" is the last 2 s of the run (the recovery after the step at half time).
fn transient_s(scenario: ScenarioKind) -> f64 {
    match scenario {
        ScenarioKind::PayloadStep => duration_s(scenario) - 2.0,
        _ => 2.0,
    }
}

fn cfg(kind: ControllerKind, scenario: ScenarioKind) -> StackConfig {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.controller = kind;
    cfg.run.scenario = scenario;
    cfg.run.duration_s = duration_s(scenario);
    cfg
}

fn run(cfg: &StackConfig, trace: bool) -> SimResult {
    let opts = SimOptions {
        transient_s: transient_s(cfg.run.scenario),
        trace_decimation: trace.then_some(1),
        ..SimOptions::default()
    };
    simulate_with(cfg, &opts).unwrap_or_else(|e| {
        panic!(
            "{} on {}: {e}",
            cfg.run.controller.as_str(),
            cfg.run.scenario.as_str()
        )
    })
}

const SCENARIOS: [ScenarioKind; 3] = [
    ScenarioKind::Nominal,
    ScenarioKind::HighSpeed,
    ScenarioKind::PayloadStep,
];

#[test]
fn when_adapting_in_every_scenario_and_mode_expect_the_estimate_within_its_bounds() {
    for scenario in SCENARIOS {
        for adapt in [AdaptMode::MTp, AdaptMode::All] {
            let mut c = cfg(ControllerKind::AffStSmc, scenario);
            c.run.duration_s = c.run.duration_s.min(6.0);
            let aff = &mut c.control.aff_st_smc;
            aff.adapt = adapt;
            if adapt == AdaptMode::All {
                // The study's per-parameter gains, scaled by (theta_i / m_tp)^2.
                let theta = c.robot.theta();
                let xi = aff.xi[THETA_M_TP];
                aff.xi = [
                    xi * (theta[0] / theta[1]).powi(2),
                    xi,
                    xi * (theta[2] / theta[1]).powi(2),
                ];
            }
            let (min, max) = (aff.theta_min, aff.theta_max);
            let r = run(&c, true);
            let trace = r.trace.as_ref().expect("trace requested");
            assert_eq!(trace.len() as u64, r.cycles);
            for s in trace {
                for i in 0..3 {
                    let v = s.theta_hat[i];
                    assert!(
                        v.is_finite() && v >= min[i] && v <= max[i],
                        "{scenario:?} {adapt:?}: theta_hat[{i}] = {v} at {} s outside [{}, {}]",
                        s.t_s,
                        min[i],
                        max[i]
                    );
                }
            }
        }
    }
}

#[test]
fn when_defaults_run_the_paper_trajectories_expect_no_law_near_the_torque_limit_and_aff_first() {
    for scenario in SCENARIOS {
        let results: Vec<SimResult> = ControllerKind::ALL
            .iter()
            .map(|k| run(&cfg(*k, scenario), false))
            .collect();
        for r in &results {
            if scenario != ScenarioKind::PayloadStep {
                assert!(
                    r.max_abs_torque_cmd_nm < 23.0 && r.max_abs_torque_nm < 23.0,
                    "{:?} on {scenario:?}: {} N m commanded",
                    r.controller,
                    r.max_abs_torque_cmd_nm
                );
                assert_eq!(r.saturated_cycles, 0, "{:?} on {scenario:?}", r.controller);
            }
        }
        let (st, ff, aff) = (&results[0], &results[1], &results[2]);
        let after = |r: &SimResult| r.rmse_t_after_mm.expect("run longer than the transient");
        // Measured with these durations: AFF/FF after the transient 0.55 (2.5 G), 0.07 (10 G),
        // 0.08 (payload step, last 2 s); AFF/ST 0.69, 0.25, 0.11; whole run AFF/FF 0.64,
        // 0.10, 0.21 and AFF/ST 0.32, 0.23, 0.27. Margins: 0.8 and 0.9.
        assert!(
            after(aff) < 0.8 * after(ff),
            "{scenario:?}: AFF {} mm vs FF {} mm after the transient",
            after(aff),
            after(ff)
        );
        assert!(
            after(aff) < 0.9 * after(st),
            "{scenario:?}: AFF {} mm vs ST {} mm after the transient",
            after(aff),
            after(st)
        );
        // Over the whole run too (the fair prior removes the start-up transient).
        assert!(
            aff.rmse_t_mm < 0.8 * ff.rmse_t_mm && aff.rmse_t_mm < 0.9 * st.rmse_t_mm,
            "{scenario:?}: whole run AFF {} / FF {} / ST {} mm",
            aff.rmse_t_mm,
            ff.rmse_t_mm,
            st.rmse_t_mm
        );
    }
}

#[test]
fn when_the_payload_steps_expect_aff_to_recover_and_ff_not() {
    let aff = run(
        &cfg(ControllerKind::AffStSmc, ScenarioKind::PayloadStep),
        false,
    );
    let ff = run(
        &cfg(ControllerKind::FfStSmc, ScenarioKind::PayloadStep),
        false,
    );
    let (a, f) = (aff.rmse_t_after_mm.unwrap(), ff.rmse_t_after_mm.unwrap());
    // The last 2 s, from 2 s after the step (at 4 s). Measured: AFF 0.017 mm, FF 0.205 mm
    // (before the step both track at 0.013 to 0.025 mm).
    assert!(a < 0.05, "AFF RMSE_T over the last 2 s: {a} mm");
    assert!(a < 0.4 * f, "AFF {a} mm vs FF {f} mm over the last 2 s");
    let truth = aff.theta_true_final[THETA_M_TP];
    let estimate = aff.theta_hat_final[THETA_M_TP];
    assert!(
        (estimate - truth).abs() < 0.15 * 0.2,
        "estimate {estimate} kg after the step, truth {truth} kg"
    );
}

#[test]
fn when_targets_of_the_issue_are_checked_expect_aff_under_them_over_the_whole_run() {
    // Issue 4's targets: AFF RMSE_T <= 0.05 mm at 2.5 G and <= 0.10 mm at 10 G (whole run),
    // and the estimate settles faster at 10 G than at 2.5 G.
    let nominal = run(&cfg(ControllerKind::AffStSmc, ScenarioKind::Nominal), false);
    let high = run(
        &cfg(ControllerKind::AffStSmc, ScenarioKind::HighSpeed),
        false,
    );
    assert!(nominal.rmse_t_mm <= 0.05, "2.5 G: {} mm", nominal.rmse_t_mm);
    assert!(high.rmse_t_mm <= 0.10, "10 G: {} mm", high.rmse_t_mm);
    let (tn, th) = (
        nominal.m_tp_settling_s.unwrap(),
        high.m_tp_settling_s.unwrap(),
    );
    assert!(th < tn, "settling 10 G {th} s, 2.5 G {tn} s");
}
