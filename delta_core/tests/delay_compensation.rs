//! `control.delay_compensation_periods`: the law evaluated for the state a horizon ahead
//! (docs/CONTROL_STUDY.md, "Compensating the transport delay"), measured in the
//! in-process simulation under a transport delay of the torque (`torque_delay_cycles`).
//! Deterministic (no clock, no noise): the figures are the same on every machine.

use delta_core::config::{ControllerKind, ScenarioKind, StackConfig};
use delta_core::control::{ControlError, ControllerCore};
use delta_core::sim::{SimOptions, simulate_with};

/// RMSE_T over 5 s of `kind` on `scenario`, the torque applied `delay` periods late, with
/// a prediction horizon of `horizon` periods; `None` when the run stopped (a gate fault).
fn rmse_t_mm(
    kind: ControllerKind,
    scenario: ScenarioKind,
    delay: u32,
    horizon: f64,
) -> Option<f64> {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.controller = kind;
    cfg.run.scenario = scenario;
    cfg.run.duration_s = 5.0;
    cfg.control.delay_compensation_periods = horizon;
    let opts = SimOptions {
        torque_delay_cycles: delay,
        ..SimOptions::default()
    };
    simulate_with(&cfg, &opts).ok().map(|r| r.rmse_t_mm)
}

#[test]
fn when_aff_runs_two_periods_late_expect_the_compensation_to_keep_it_sub_0_1_mm() {
    // Two periods: a drive applying at SYNC0 a torque that left just after the SYNC0 it could
    // have met (docs/ETHERCAT.md). Uncompensated AFF-ST-SMC loses the path (2.2 mm over 10 s
    // in the study, a gate fault at 10 G).
    let plain = rmse_t_mm(ControllerKind::AffStSmc, ScenarioKind::Nominal, 2, 0.0);
    let comp = rmse_t_mm(ControllerKind::AffStSmc, ScenarioKind::Nominal, 2, 1.0)
        .expect("compensated AFF-ST-SMC ran to the end");
    println!("AFF nominal, delay 2: plain {plain:?} mm, compensated {comp:.4} mm");
    assert!(comp < 0.1, "compensated {comp} mm");
    assert!(
        plain.is_none_or(|p| p > 10.0 * comp),
        "plain {plain:?}, compensated {comp}"
    );
}

#[test]
fn when_aff_runs_one_period_late_at_10_g_expect_the_compensation_to_help() {
    let plain = rmse_t_mm(ControllerKind::AffStSmc, ScenarioKind::HighSpeed, 1, 0.0)
        .expect("plain ran to the end");
    let comp = rmse_t_mm(ControllerKind::AffStSmc, ScenarioKind::HighSpeed, 1, 1.0)
        .expect("compensated ran to the end");
    println!("AFF high-speed, delay 1: plain {plain:.4} mm, compensated {comp:.4} mm");
    assert!(comp < 0.8 * plain, "plain {plain}, compensated {comp}");
}

#[test]
fn when_aff_runs_one_period_late_at_2_5_g_expect_half_a_period_of_horizon_to_help() {
    // The horizon that helps most is shorter than the delay (the velocity estimate lags).
    let plain = rmse_t_mm(ControllerKind::AffStSmc, ScenarioKind::Nominal, 1, 0.0)
        .expect("plain ran to the end");
    let half = rmse_t_mm(ControllerKind::AffStSmc, ScenarioKind::Nominal, 1, 0.5)
        .expect("compensated ran to the end");
    println!("AFF nominal, delay 1: plain {plain:.4} mm, horizon 0.5 {half:.4} mm");
    assert!(half < 0.85 * plain, "plain {plain}, horizon 0.5 {half}");
}

#[test]
fn when_the_horizon_is_out_of_range_expect_config_and_controller_to_reject_it() {
    for bad in [-0.5, 2.5, f64::NAN, f64::INFINITY] {
        let mut cfg = StackConfig::paper_protocol();
        cfg.control.delay_compensation_periods = bad;
        let e = cfg.validate().expect_err("refused").to_string();
        assert!(
            e.contains("control.delay_compensation_periods"),
            "{bad}: {e}"
        );
        assert_eq!(
            ControllerCore::new(&cfg).err(),
            Some(ControlError::InvalidConfig(
                "control.delay_compensation_periods"
            )),
            "{bad}"
        );
    }
}
