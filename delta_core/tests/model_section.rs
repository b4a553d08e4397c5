//! `[model]` in the controllers (issue 29): the nominal model and the friction feedforward
//! of FF-ST-SMC and AFF-ST-SMC come from it; ST-SMC has no model. In process
//! (`delta_core::sim`, deterministic), on a plant that differs from the nominal model.

use delta_core::config::{ControllerKind, ModelConfig, StackConfig};
use delta_core::sim::simulate;

/// The paper's protocol on the nominal scenario, 5 s, a plant far from the nominal model.
fn mismatched() -> StackConfig {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.duration_s = 5.0;
    let p = &mut cfg.plant;
    p.i_arm_scale = 1.3;
    p.m_req_scale = 0.7;
    p.payload_kg = 0.3;
    p.viscous_friction_nms_per_rad *= 2.0;
    p.coulomb_friction_nm *= 2.0;
    cfg
}

/// The plant's true values as a `[model]` section (from `[robot]` and `[plant]`).
fn true_model(cfg: &StackConfig) -> ModelConfig {
    let (r, p) = (&cfg.robot, &cfg.plant);
    ModelConfig {
        theta: Some([
            r.i_arm_kgm2() * p.i_arm_scale,
            r.m_tp_kg() + p.payload_kg,
            r.m_req_kgm() * p.m_req_scale,
        ]),
        viscous_nms_per_rad: Some([p.viscous_friction_nms_per_rad; 3]),
        coulomb_nm: Some([p.coulomb_friction_nm; 3]),
    }
}

fn rmse_t_mm(cfg: &StackConfig, kind: ControllerKind) -> f64 {
    let mut cfg = cfg.clone();
    cfg.run.controller = kind;
    simulate(&cfg).unwrap().rmse_t_mm
}

#[test]
fn when_the_model_section_gives_the_plants_true_values_expect_ff_st_smc_to_track_better() {
    let nominal = mismatched();
    let mut given = nominal.clone();
    given.model = true_model(&nominal);
    let (before, after) = (
        rmse_t_mm(&nominal, ControllerKind::FfStSmc),
        rmse_t_mm(&given, ControllerKind::FfStSmc),
    );
    println!("FF-ST-SMC RMSE_T: nominal model {before:.5} mm, true [model] {after:.5} mm");
    assert!(after < 0.8 * before, "{after} vs {before}");
    // The friction feedforward alone helps too.
    let mut friction_only = nominal.clone();
    friction_only.model = ModelConfig {
        theta: None,
        ..true_model(&nominal)
    };
    let f = rmse_t_mm(&friction_only, ControllerKind::FfStSmc);
    println!("FF-ST-SMC RMSE_T: friction feedforward only {f:.5} mm");
    assert!(f < before, "{f} vs {before}");
}

#[test]
fn when_the_model_section_is_given_expect_st_smc_unchanged_and_aff_st_smc_to_start_from_it() {
    let nominal = mismatched();
    let mut given = nominal.clone();
    given.model = true_model(&nominal);
    let st = |c: &StackConfig| {
        let mut c = c.clone();
        c.run.controller = ControllerKind::StSmc;
        simulate(&c).unwrap()
    };
    let (a, b) = (st(&nominal), st(&given));
    assert_eq!(a.rmse_t_mm.to_bits(), b.rmse_t_mm.to_bits());
    assert_eq!(a.max_abs_torque_nm.to_bits(), b.max_abs_torque_nm.to_bits());

    let aff = |c: &StackConfig| rmse_t_mm(c, ControllerKind::AffStSmc);
    let (before, after) = (aff(&nominal), aff(&given));
    println!("AFF-ST-SMC RMSE_T: nominal model {before:.5} mm, true [model] {after:.5} mm");
    assert!(after < before, "{after} vs {before}");
}

#[test]
fn when_the_model_section_is_empty_expect_every_law_bit_for_bit_as_without_it() {
    let cfg = mismatched();
    let mut empty = cfg.clone();
    empty.model = ModelConfig::default();
    for kind in [
        ControllerKind::StSmc,
        ControllerKind::FfStSmc,
        ControllerKind::AffStSmc,
    ] {
        assert_eq!(
            rmse_t_mm(&cfg, kind).to_bits(),
            rmse_t_mm(&empty, kind).to_bits()
        );
    }
}
