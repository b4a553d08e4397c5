//! Offline evidence of issue 29: the excitation tracked by FF-ST-SMC on the simulated plant
//! (its default encoder quantisation and noise), the fit, and the estimates against the
//! plant's true values, which are known from `[robot]` and `[plant]`.
//!
//! Run with `--nocapture` to see the tables (`when_noise_or_duration_change_expect_...`).

use std::sync::OnceLock;

use delta_core::Vector3;
use delta_core::config::{ControllerKind, ModelConfig, ScenarioKind, StackConfig};
use delta_core::control::{ControlLaw, LawInput, VelocityEstimator};
use delta_core::dynamics::DeltaModel;
use delta_core::identification::{
    ExcitationDesign, ExcitationDesignOptions, ExcitationLimits, FitOptions, FitReport, FitWarning,
    IdentError, IdentSample, IdentifiedModel, Parameter, check_excitation, default_centre_q_rad,
    design_excitation, fit, run_excitation_in_process, validate,
};
use delta_core::metrics::TrackingMetrics;
use delta_core::plant::Plant;
use delta_core::sim::{SimOptions, simulate_with};
use delta_core::trajectory::Trajectory;

/// The default design for the default configuration, computed once.
fn design() -> &'static ExcitationDesign {
    static DESIGN: OnceLock<ExcitationDesign> = OnceLock::new();
    DESIGN.get_or_init(|| {
        let cfg = StackConfig::default();
        let centre = default_centre_q_rad(&cfg.robot).unwrap();
        design_excitation(
            &cfg.robot,
            centre,
            &ExcitationLimits::from_config(&cfg),
            &ExcitationDesignOptions::default(),
        )
        .unwrap()
    })
}

/// The plant's true parameters, from `[robot]` and `[plant]` (MODEL.md, plant.rs):
/// `[I_arm i_arm_scale, m_tp + payload, m_req m_req_scale]`, viscous and Coulomb per joint.
fn truth(cfg: &StackConfig) -> IdentifiedModel {
    let r = &cfg.robot;
    let p = &cfg.plant;
    let theta = Vector3::new(
        r.i_arm_kgm2() * p.i_arm_scale,
        r.m_tp_kg() + p.payload_kg,
        r.m_req_kgm() * p.m_req_scale,
    );
    assert!((Plant::new(cfg).unwrap().theta_true() - theta).norm() < 1e-15);
    IdentifiedModel {
        theta,
        viscous_nms_per_rad: [p.viscous_friction_nms_per_rad; 3],
        coulomb_nm: [p.coulomb_friction_nm; 3],
    }
}

/// Relative errors of the estimates, `[theta (3) | viscous (3) | coulomb (3)]`, in %.
fn errors_percent(est: &IdentifiedModel, truth: &IdentifiedModel) -> [f64; 9] {
    let (e, t) = (est.as_vector(), truth.as_vector());
    std::array::from_fn(|c| 100.0 * (e[c] / t[c] - 1.0))
}

/// Prints the estimates against the truth (shown with `--nocapture`).
fn print_estimates(name: &str, r: &FitReport, truth: &IdentifiedModel) {
    let e = errors_percent(&r.model, truth);
    let (x, t, pct) = (r.model.as_vector(), truth.as_vector(), r.std_percent());
    println!(
        "{name}: condition number {:.1}, R^2 {:?}",
        r.condition_number, r.r_squared
    );
    for (c, p) in [
        "I_arm", "m_tp", "m_req", "b_1", "b_2", "b_3", "c_1", "c_2", "c_3",
    ]
    .iter()
    .enumerate()
    {
        println!(
            "  {p:6} estimate {:.6e} (std {:.2} %)  true {:.6e}  error {:+.3} %",
            x[c], pct[c], t[c], e[c]
        );
    }
}

fn worst(e: &[f64]) -> f64 {
    e.iter().fold(0.0, |m: f64, v| m.max(v.abs()))
}

/// The default mismatch, the large one of the brief, and one far from the default.
fn mismatch(name: &str) -> StackConfig {
    let mut cfg = StackConfig::default();
    let p = &mut cfg.plant;
    match name {
        "default" => {}
        "large" => {
            p.i_arm_scale = 1.3;
            p.m_req_scale = 0.7;
            p.payload_kg = 0.3;
            p.viscous_friction_nms_per_rad *= 2.0;
            p.coulomb_friction_nm *= 2.0;
        }
        "far" => {
            p.i_arm_scale = 0.6;
            p.m_req_scale = 1.6;
            p.payload_kg = 0.8;
            p.viscous_friction_nms_per_rad *= 5.0;
            p.coulomb_friction_nm *= 4.0;
        }
        other => panic!("no mismatch {other}"),
    }
    cfg
}

/// Excites `cfg`'s plant with FF-ST-SMC for `periods` periods and fits.
fn excite_and_fit(cfg: &StackConfig, periods: u32) -> (Vec<IdentSample>, FitReport) {
    let exc = design().excitation.with_periods(periods);
    let run = run_excitation_in_process(cfg, &exc, ControllerKind::FfStSmc).unwrap();
    assert_eq!(run.clamped_cycles, 0);
    let report = fit(&cfg.robot, &run.samples, &FitOptions::default()).unwrap();
    (run.samples, report)
}

#[test]
fn when_designed_expect_a_well_conditioned_feasible_and_deterministic_excitation() {
    let d = design();
    assert!(d.condition_number < 20.0, "{}", d.condition_number);
    let cfg = StackConfig::default();
    let limits = ExcitationLimits::from_config(&cfg);
    let model = DeltaModel::new(&cfg.robot);
    let peaks = check_excitation(&d.excitation, &model, &limits, cfg.period_s()).unwrap();
    for j in 0..3 {
        assert!(peaks.qd_max_rad_s[j] <= limits.max_joint_speed_rad_s);
        assert!(peaks.qdd_max_rad_s2[j] <= limits.max_joint_accel_rad_s2);
        assert!(peaks.tau_max_nm[j] <= limits.torque_budget_nm);
    }
    assert_eq!(d.excitation.duration_s(), 60.0);
    let again = design_excitation(
        &cfg.robot,
        d.excitation.start_q_rad(),
        &limits,
        &ExcitationDesignOptions::default(),
    )
    .unwrap();
    assert_eq!(&again, d);
}

#[test]
fn when_the_default_mismatch_is_identified_expect_theta_within_3_and_friction_within_10_percent() {
    let cfg = mismatch("default");
    let (_, r) = excite_and_fit(&cfg, 12);
    print_estimates("default mismatch", &r, &truth(&cfg));
    let e = errors_percent(&r.model, &truth(&cfg));
    assert!(worst(&e[..3]) < 3.0, "theta {e:?}");
    assert!(worst(&e[3..]) < 10.0, "friction {e:?}");
    assert!(r.describes_model(), "{:?}", r.warnings);
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    assert!(r.condition_number < 20.0);
    assert!(r.r_squared.iter().all(|v| *v > 0.999), "{:?}", r.r_squared);
}

#[test]
fn when_a_large_or_a_far_mismatch_is_identified_expect_the_same_accuracy() {
    for name in ["large", "far"] {
        let cfg = mismatch(name);
        let (_, r) = excite_and_fit(&cfg, 12);
        print_estimates(&format!("{name} mismatch"), &r, &truth(&cfg));
        let e = errors_percent(&r.model, &truth(&cfg));
        assert!(worst(&e[..3]) < 3.0, "{name}: theta {e:?}");
        assert!(worst(&e[3..]) < 10.0, "{name}: friction {e:?}");
        assert!(r.describes_model(), "{name}: {:?}", r.warnings);
    }
}

#[test]
fn when_the_fit_is_rendered_expect_a_snippet_the_config_loader_takes_as_it_is() {
    let cfg = mismatch("default");
    let (_, r) = excite_and_fit(&cfg, 4);
    let text = r.to_toml_snippet().unwrap();
    let loaded = StackConfig::from_toml_str(&text, Some("snippet.toml")).unwrap();
    assert_eq!(loaded.model, r.model.to_model_config());
    assert_eq!(loaded.model.delta_model(&loaded.robot).theta, r.model.theta);
    // Everything else keeps its default.
    assert_eq!(
        StackConfig {
            model: ModelConfig::default(),
            ..loaded
        },
        StackConfig::default()
    );
}

#[test]
fn when_validated_on_the_papers_ellipse_expect_the_torque_predicted_within_a_few_percent() {
    let cfg = mismatch("default");
    let (_, r) = excite_and_fit(&cfg, 12);
    let mut sim_cfg = StackConfig::paper_protocol();
    sim_cfg.plant = cfg.plant.clone();
    sim_cfg.run.duration_s = 10.0;
    let run = simulate_with(
        &sim_cfg,
        &SimOptions {
            controller: Some(ControllerKind::FfStSmc),
            trace_decimation: Some(1),
            ..SimOptions::default()
        },
    )
    .unwrap();
    let samples: Vec<IdentSample> = run
        .trace
        .unwrap()
        .iter()
        .map(|s| IdentSample {
            t_s: s.t_s,
            q_rad: s.q_meas_rad,
            tau_nm: s.tau_nm,
        })
        .collect();
    let v = validate(&cfg.robot, &r.model, &samples, &FitOptions::default()).unwrap();
    // The task itself as a fit's source (what `--from` a task run would give).
    match fit(&cfg.robot, &samples, &FitOptions::default()) {
        Ok(f) => print_estimates("fit on the ellipse (10 s task)", &f, &truth(&cfg)),
        Err(e) => println!("fit on the ellipse (10 s task): {e}"),
    }
    let nominal = IdentifiedModel::from_model_config(&ModelConfig::default(), &cfg.robot);
    let v0 = validate(&cfg.robot, &nominal, &samples, &FitOptions::default()).unwrap();
    println!(
        "validation on the ellipse: identified rms {:?} N m, nominal {:?} N m, torque rms {:?}",
        v.rms_error_nm, v0.rms_error_nm, v.torque_rms_nm
    );
    for j in 0..3 {
        assert!(
            v.rms_error_nm[j] < 0.03 * v.torque_rms_nm[j],
            "joint {j}: {v:?}"
        );
        assert!(v.rms_error_nm[j] < 0.2 * v0.rms_error_nm[j], "joint {j}");
    }
}

#[test]
fn when_noise_or_duration_change_expect_estimates_that_degrade_gracefully() {
    let header = "| case | I_arm % | m_tp % | m_req % | viscous % (worst) | Coulomb % (worst) | cond | residual RMS N m (worst) |";
    let row = |name: String, r: &FitReport, cfg: &StackConfig| {
        let e = errors_percent(&r.model, &truth(cfg));
        let res = r.residual_rms_nm.iter().fold(0.0f64, |m, v| m.max(*v));
        let signed_worst = |s: &[f64]| {
            s.iter()
                .copied()
                .fold(0.0f64, |m, v| if v.abs() > m.abs() { v } else { m })
        };
        println!(
            "| {name} | {:+.3} | {:+.3} | {:+.3} | {:+.2} | {:+.2} | {:.1} | {:.5} |",
            e[0],
            e[1],
            e[2],
            signed_worst(&e[3..6]),
            signed_worst(&e[6..9]),
            r.condition_number,
            res
        );
        e
    };
    println!("{header}\n|---|---|---|---|---|---|---|---|");
    // The default noise is 0 (the 17-bit quantisation alone, std 1.4e-5 rad); 1e-5 rad is
    // about the quantisation's own deviation, then x2, x5, x10.
    for noise in [0.0, 1e-5, 2e-5, 5e-5, 1e-4] {
        let mut cfg = mismatch("default");
        cfg.plant.noise_std_rad = noise;
        let (_, r) = excite_and_fit(&cfg, 12);
        let e = row(format!("noise {noise:e} rad, 60 s"), &r, &cfg);
        assert!(worst(&e[..3]) < 3.0, "noise {noise}: {e:?}");
        if noise <= 2e-5 {
            assert!(worst(&e[3..]) < 10.0, "noise {noise}: {e:?}");
        }
    }
    // Shorter excitations (whole periods of 5 s), without and with noise.
    for noise in [0.0, 5e-5] {
        for periods in [4, 2, 1] {
            let mut cfg = mismatch("default");
            cfg.plant.noise_std_rad = noise;
            let (_, r) = excite_and_fit(&cfg, periods);
            let e = row(format!("noise {noise:e} rad, {} s", 5 * periods), &r, &cfg);
            assert!(worst(&e[..3]) < 3.0, "{periods} periods: {e:?}");
        }
    }
}

/// Perfect samples of a robot of parameters `x` on the excitation (inverse dynamics of the
/// true robot plus the given friction, no noise), or of motors without the Delta's gravity
/// and coupling (`motors_only`: `tau = I qdd + b qd + c sign(qd)`).
fn synthetic_samples(
    exc: &delta_core::identification::FourierExcitation,
    model: &IdentifiedModel,
    motors_only: bool,
) -> Vec<IdentSample> {
    let geometry = DeltaModel::new(&StackConfig::default().robot);
    let n = (exc.duration_s() / 1e-3).round() as usize;
    (0..n)
        .map(|k| {
            // The torque held over [t_k, t_k+1): the model at the middle of the period.
            let t_s = k as f64 * 1e-3;
            let (q, _, _) = exc.series(t_s);
            let (qm, qdm, qddm) = exc.series(t_s + 0.5e-3);
            let tau_nm = if motors_only {
                Vector3::from_fn(|j, _| {
                    model.theta[0] * qddm[j]
                        + model.viscous_nms_per_rad[j] * qdm[j]
                        + model.coulomb_nm[j] * qdm[j].signum()
                })
            } else {
                model.predict_nm(&geometry, &qm, &qdm, &qddm).unwrap()
            };
            IdentSample {
                t_s,
                q_rad: q,
                tau_nm,
            }
        })
        .collect()
}

#[test]
fn when_the_torque_is_exactly_the_model_expect_the_parameters_back() {
    let truth = truth(&mismatch("large"));
    let exc = design().excitation.with_periods(2);
    let r = fit(
        &StackConfig::default().robot,
        &synthetic_samples(&exc, &truth, false),
        &FitOptions::default(),
    )
    .unwrap();
    let e = errors_percent(&r.model, &truth);
    assert!(worst(&e) < 0.5, "{e:?}");
}

#[test]
fn when_the_motors_have_no_gravity_or_coupling_expect_a_warning_and_no_snippet() {
    // KickCAT's emulated drives: independent motors.
    let motors = IdentifiedModel {
        theta: Vector3::new(0.01, 0.0, 0.0),
        viscous_nms_per_rad: [0.02; 3],
        coulomb_nm: [0.05; 3],
    };
    let exc = design().excitation.with_periods(2);
    let r = fit(
        &StackConfig::default().robot,
        &synthetic_samples(&exc, &motors, true),
        &FitOptions::default(),
    )
    .unwrap();
    assert!(!r.describes_model(), "{:?} {:?}", r.model, r.warnings);
    assert!(
        r.warnings.iter().any(|w| matches!(
            w,
            FitWarning::NotPhysical {
                parameter: Parameter::MTp,
                ..
            }
        )),
        "{:?}",
        r.warnings
    );
    let err = r.to_toml_snippet().unwrap_err();
    assert!(matches!(err, IdentError::NotDescribed(_)), "{err}");
    assert!(
        err.to_string().contains("does not describe a Delta robot"),
        "{err}"
    );
}

#[test]
fn when_the_motion_does_not_move_a_joint_expect_its_friction_named_not_identifiable() {
    let truth = truth(&mismatch("default"));
    let exc = design().excitation.with_periods(2).scaled([1.0, 1.0, 0.0]);
    let err = fit(
        &StackConfig::default().robot,
        &synthetic_samples(&exc, &truth, false),
        &FitOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            IdentError::NotIdentifiable {
                first: Parameter::Viscous(2) | Parameter::Coulomb(2),
                ..
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("is not identifiable from this motion"),
        "{err}"
    );
}

/// FF-ST-SMC on the paper's nominal scenario with `model` as its feedforward (theta, and the
/// friction on the reference's velocity), in process (the loop of `delta_core::sim`, with
/// the law's model given, which `ControllerCore` cannot take yet). RMSE_T, mm.
fn ff_st_smc_rmse_t_mm(plant_cfg: &StackConfig, model: &ModelConfig, duration_s: f64) -> f64 {
    let mut cfg = StackConfig::paper_protocol();
    cfg.plant = plant_cfg.plant.clone();
    cfg.run.duration_s = duration_s;
    let traj = Trajectory::new(&cfg.trajectory, ScenarioKind::Nominal, &cfg.robot).unwrap();
    let law_model = model.delta_model(&cfg.robot);
    let mut law = ControlLaw::new(ControllerKind::FfStSmc, &cfg.control, &law_model.theta);
    let mut estimator = VelocityEstimator::new(&cfg.control.velocity);
    let mut plant = Plant::new(&cfg).unwrap();
    let (dt, lambda) = (cfg.period_s(), cfg.control.lambda_per_s);
    let mut metrics = TrackingMetrics::new();
    for k in 0..cfg.cycles() {
        let y = plant.measure();
        let r = traj.joint(k as f64 * dt).unwrap();
        let qdot = estimator.update(&y, &r.q_rad, &r.qd_radps, dt);
        let e = r.q_rad - y;
        let e_dot = r.qd_radps - qdot;
        let input = LawInput {
            q_meas_rad: y,
            reference: r,
            e_rad: e,
            e_dot_radps: e_dot,
            s_radps: e_dot + lambda * e,
            lambda_per_s: lambda,
            dt_s: dt,
            adapt: true,
        };
        let tau = law.step(&law_model, &input).unwrap().tau_nm + model.friction_nm(&r.qd_radps);
        let lim = cfg.safety.torque_limit_nm;
        plant.step(&tau.map(|v| v.clamp(-lim, lim))).unwrap();
        let x = law_model.kin.forward(&y).unwrap();
        metrics.add(&(r.x_m - x), &e);
    }
    metrics.rmse_t_mm().unwrap()
}

#[test]
fn when_ff_st_smc_uses_the_identified_model_expect_it_within_1_2x_of_the_true_model() {
    let cfg = mismatch("default");
    let (_, r) = excite_and_fit(&cfg, 12);
    let duration_s = 10.0;
    // The loop reproduces delta_core::sim for the nominal model.
    let mut sim_cfg = StackConfig::paper_protocol();
    sim_cfg.plant = cfg.plant.clone();
    sim_cfg.run.duration_s = duration_s;
    sim_cfg.run.controller = ControllerKind::FfStSmc;
    let sim = delta_core::sim::simulate(&sim_cfg).unwrap();
    let nominal = ff_st_smc_rmse_t_mm(&cfg, &ModelConfig::default(), duration_s);
    assert!(
        (nominal - sim.rmse_t_mm).abs() < 1e-12 * sim.rmse_t_mm,
        "{nominal} {}",
        sim.rmse_t_mm
    );

    let true_model = truth(&cfg).to_model_config();
    let identified = r.model.to_model_config();
    let theta_only = ModelConfig {
        theta: identified.theta,
        ..ModelConfig::default()
    };
    let rmse_true = ff_st_smc_rmse_t_mm(&cfg, &true_model, duration_s);
    let rmse_ident = ff_st_smc_rmse_t_mm(&cfg, &identified, duration_s);
    let rmse_theta = ff_st_smc_rmse_t_mm(&cfg, &theta_only, duration_s);
    println!(
        "FF-ST-SMC RMSE_T (nominal scenario, {duration_s} s): nominal model {nominal:.5} mm, \
         identified theta only {rmse_theta:.5} mm, identified theta + friction {rmse_ident:.5} \
         mm, true values {rmse_true:.5} mm"
    );
    assert!(rmse_ident <= 1.2 * rmse_true, "{rmse_ident} vs {rmse_true}");
    assert!(rmse_ident < 0.8 * nominal, "{rmse_ident} vs {nominal}");
}
