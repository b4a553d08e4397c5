//! `supervisor study`: the control-quality study (the paper's comparison, reproduced honestly).
//!
//! Runs the in-process simulation ([`delta_core::sim`], the same code the multi-process stack
//! runs, in one thread) for the three controllers on the three scenarios, prints the paper's
//! Table III / IV figures beside ours, and, with `--sweeps`, the levers that decide the
//! comparison: the velocity estimate, the ST-SMC gains (by the stated rule), the adaptation
//! gain, the initial estimate, projection and leakage, adapting one parameter or all.
//! The plant's mismatch is the configured one and is never changed by the study.
//!
//! Output: Markdown on stdout (and in `--out FILE`); docs/CONTROL_STUDY.md is written from it.

use std::fmt::Write as _;

use crate::cli::ArgsStudy;
use crate::outcome::{CommandError, CommandResult, Outcome};
use delta_core::config::{
    AdaptMode, ControllerKind, ScenarioKind, StSmcGains, StackConfig, VelocityEstimatorConfig,
};
use delta_core::control::{perturbation_lipschitz, rule_gains};
use delta_core::dynamics::DeltaModel;
use delta_core::params::THETA_M_TP;
use delta_core::sim::{SimOptions, SimResult, simulate_with};
use delta_core::trajectory::Trajectory;

/// The paper's figures (RMSE_T mm, RMSE_J deg) for ST-SMC, FF-ST-SMC, AFF-ST-SMC.
fn paper_figures(scenario: ScenarioKind) -> Option<[(f64, f64); 3]> {
    match scenario {
        // Table III.
        ScenarioKind::Nominal => Some([(0.5278, 0.1297), (0.1031, 0.025), (0.089, 0.0216)]),
        // Table IV.
        ScenarioKind::HighSpeed => Some([(0.8205, 0.2136), (0.2053, 0.0545), (0.193, 0.0514)]),
        ScenarioKind::PayloadStep | ScenarioKind::Hold | ScenarioKind::PickPlace => None,
    }
}

fn controller_index(kind: ControllerKind) -> usize {
    match kind {
        ControllerKind::StSmc => 0,
        ControllerKind::FfStSmc => 1,
        ControllerKind::AffStSmc => 2,
    }
}

/// One simulated run of the study.
#[derive(Debug, Clone)]
pub struct StudyRun {
    /// The law.
    pub controller: ControllerKind,
    /// The scenario.
    pub scenario: ScenarioKind,
    /// The result, or why the run stopped.
    pub outcome: Result<SimResult, String>,
}

fn run_one(
    cfg: &StackConfig,
    scenario: ScenarioKind,
    kind: ControllerKind,
    args: &ArgsStudy,
) -> StudyRun {
    run_one_delayed(cfg, scenario, kind, args, 0)
}

fn run_one_delayed(
    cfg: &StackConfig,
    scenario: ScenarioKind,
    kind: ControllerKind,
    args: &ArgsStudy,
    torque_delay_cycles: u32,
) -> StudyRun {
    let mut c = cfg.clone();
    c.run.scenario = scenario;
    c.run.controller = kind;
    c.run.duration_s = args.duration_s;
    let opts = SimOptions {
        controller: Some(kind),
        transient_s: args.transient_s,
        trace_decimation: None,
        torque_delay_cycles,
        ..SimOptions::default()
    };
    let outcome = match c.validate() {
        Ok(()) => simulate_with(&c, &opts).map_err(|e| e.to_string()),
        Err(e) => Err(e.to_string()),
    };
    StudyRun {
        controller: kind,
        scenario,
        outcome,
    }
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}

fn improvement(ours: f64, base: f64) -> String {
    if base > 0.0 {
        format!("{:+.1} %", 100.0 * (base - ours) / base)
    } else {
        "-".into()
    }
}

/// The main comparison for one scenario, as Markdown.
fn scenario_table(out: &mut String, scenario: ScenarioKind, runs: &[StudyRun]) {
    let paper = paper_figures(scenario);
    let _ = writeln!(out, "\n### Scenario {}\n", scenario.as_str());
    let _ = writeln!(
        out,
        "| controller | RMSE_T mm | RMSE_J deg | RMSE_T mm after | RMSE_J deg after | max abs tau N m | m_tp final / true kg | m_tp settling s | paper RMSE_T mm | paper RMSE_J deg |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|");
    for r in runs.iter().filter(|r| r.scenario == scenario) {
        let (pt, pj) = paper.map_or(("-".into(), "-".into()), |p| {
            let (t, j) = p[controller_index(r.controller)];
            (format!("{t}"), format!("{j}"))
        });
        match &r.outcome {
            Ok(s) => {
                let m = if r.controller == ControllerKind::AffStSmc {
                    format!(
                        "{:.4} / {:.4}",
                        s.theta_hat_final[THETA_M_TP], s.theta_true_final[THETA_M_TP]
                    )
                } else {
                    format!("(nominal) / {:.4}", s.theta_true_final[THETA_M_TP])
                };
                let _ = writeln!(
                    out,
                    "| {} | {:.4} | {:.4} | {} | {} | {:.2} | {} | {} | {pt} | {pj} |",
                    r.controller.as_str(),
                    s.rmse_t_mm,
                    s.rmse_j_deg,
                    fmt_opt(s.rmse_t_after_mm, 4),
                    fmt_opt(s.rmse_j_after_deg, 4),
                    s.max_abs_torque_nm,
                    m,
                    fmt_opt(s.m_tp_settling_s, 2),
                );
            }
            Err(e) => {
                let _ = writeln!(
                    out,
                    "| {} | failed: {e} | | | | | | | {pt} | {pj} |",
                    r.controller.as_str()
                );
            }
        }
    }
    let get = |k: ControllerKind| {
        runs.iter()
            .find(|r| r.scenario == scenario && r.controller == k)
            .and_then(|r| r.outcome.as_ref().ok())
    };
    if let (Some(st), Some(ff), Some(aff)) = (
        get(ControllerKind::StSmc),
        get(ControllerKind::FfStSmc),
        get(ControllerKind::AffStSmc),
    ) {
        let _ = writeln!(
            out,
            "\nImprovement of AFF-ST-SMC (whole run, RMSE_T / RMSE_J): w.r.t. ST-SMC {} / {}, w.r.t. FF-ST-SMC {} / {}.",
            improvement(aff.rmse_t_mm, st.rmse_t_mm),
            improvement(aff.rmse_j_deg, st.rmse_j_deg),
            improvement(aff.rmse_t_mm, ff.rmse_t_mm),
            improvement(aff.rmse_j_deg, ff.rmse_j_deg),
        );
        if let (Some(a), Some(f), Some(s)) =
            (aff.rmse_t_after_mm, ff.rmse_t_after_mm, st.rmse_t_after_mm)
        {
            let _ = writeln!(
                out,
                "After the transient (RMSE_T): w.r.t. ST-SMC {}, w.r.t. FF-ST-SMC {}.",
                improvement(a, s),
                improvement(a, f)
            );
        }
        if let Some(p) = paper {
            let _ = writeln!(
                out,
                "Paper: w.r.t. ST-SMC {} / {}, w.r.t. FF-ST-SMC {} / {}.",
                improvement(p[2].0, p[0].0),
                improvement(p[2].1, p[0].1),
                improvement(p[2].0, p[1].0),
                improvement(p[2].1, p[1].1),
            );
        }
    }
}

/// The ST-SMC gains of the fair-baseline rule for `scenario`, and the Lipschitz bound used.
pub fn st_smc_rule(
    cfg: &StackConfig,
    scenario: ScenarioKind,
    margin: f64,
) -> anyhow::Result<(StSmcGains, f64)> {
    let model = DeltaModel::new(&cfg.robot);
    let traj = Trajectory::new(&cfg.trajectory, scenario, &cfg.robot)?;
    let l = perturbation_lipschitz(&model, &traj, cfg.period_s())?;
    Ok((rule_gains(l, margin), l))
}

/// One row of a sweep: a label and the configuration change.
struct Variant {
    label: String,
    cfg: StackConfig,
}

/// Runs each variant for `kinds` on `scenarios` and prints RMSE_T (whole / after transient).
fn sweep_table(
    out: &mut String,
    title: &str,
    variants: &[Variant],
    kinds: &[ControllerKind],
    scenarios: &[ScenarioKind],
    args: &ArgsStudy,
    with_estimate: bool,
) {
    let _ = writeln!(out, "\n### {title}\n");
    let mut header = String::from("| variant |");
    let mut rule = String::from("|---|");
    for sc in scenarios {
        for k in kinds {
            let _ = write!(
                header,
                " {} {} RMSE_T mm (after) |",
                sc.as_str(),
                k.as_str()
            );
            rule.push_str("---|");
            if with_estimate {
                let _ = write!(header, " {} m_tp final kg / settling s |", sc.as_str());
                rule.push_str("---|");
            }
        }
    }
    let _ = writeln!(out, "{header}\n{rule}");
    for v in variants {
        let mut row = format!("| {} |", v.label);
        for sc in scenarios {
            for k in kinds {
                let r = run_one(&v.cfg, *sc, *k, args);
                match &r.outcome {
                    Ok(s) => {
                        let _ = write!(
                            row,
                            " {:.4} ({}) |",
                            s.rmse_t_mm,
                            fmt_opt(s.rmse_t_after_mm, 4)
                        );
                        if with_estimate {
                            let _ = write!(
                                row,
                                " {:.4} / {} |",
                                s.theta_hat_final[THETA_M_TP],
                                fmt_opt(s.m_tp_settling_s, 2)
                            );
                        }
                    }
                    Err(e) => {
                        let _ = write!(row, " failed: {e} |");
                        if with_estimate {
                            row.push_str(" - |");
                        }
                    }
                }
            }
        }
        let _ = writeln!(out, "{row}");
    }
}

fn variant(
    label: impl Into<String>,
    base: &StackConfig,
    f: impl FnOnce(&mut StackConfig),
) -> Variant {
    let mut cfg = base.clone();
    f(&mut cfg);
    Variant {
        label: label.into(),
        cfg,
    }
}

/// What the paper's ordering needs: the three laws (ST-SMC at both gain rules) under a
/// transport delay of the torque and under measurement noise, RMSE_T over the whole run.
fn ordering_table(out: &mut String, cfg: &StackConfig, args: &ArgsStudy) -> anyhow::Result<()> {
    let (g_rule, _) = st_smc_rule(cfg, ScenarioKind::HighSpeed, 1.0)?;
    let mut rule_cfg = cfg.clone();
    rule_cfg.control.st_smc = g_rule;
    let conditions: [(&str, u32, f64); 6] = [
        ("as simulated (no delay, no noise)", 0, 0.0),
        ("torque delay 1 period", 1, 0.0),
        ("torque delay 2 periods", 2, 0.0),
        ("noise 1e-4 rad", 0, 1e-4),
        ("noise 3e-4 rad", 0, 3e-4),
        ("delay 1 period + noise 1e-4 rad", 1, 1e-4),
    ];
    let scenarios = [ScenarioKind::Nominal, ScenarioKind::HighSpeed];
    let _ = writeln!(
        out,
        "\n## What the paper's ordering needs (RMSE_T mm over the whole run; ST-SMC at the \
         equal-feedback gains and at the theory-rule gains {:.1} / {:.0})\n",
        g_rule.k1, g_rule.k2
    );
    let mut header = String::from("| condition |");
    let mut rule = String::from("|---|");
    for sc in scenarios {
        for name in [
            "st-smc (equal)",
            "st-smc (theory)",
            "ff-st-smc",
            "aff-st-smc",
        ] {
            let _ = write!(header, " {} {name} |", sc.as_str());
            rule.push_str("---|");
        }
    }
    let _ = writeln!(out, "{header}\n{rule}");
    for (label, delay, noise) in conditions {
        let mut row = format!("| {label} |");
        for sc in scenarios {
            let runs = [
                (cfg, ControllerKind::StSmc),
                (&rule_cfg, ControllerKind::StSmc),
                (cfg, ControllerKind::FfStSmc),
                (cfg, ControllerKind::AffStSmc),
            ];
            for (base, kind) in runs {
                let mut c = base.clone();
                c.plant.noise_std_rad = noise;
                let r = run_one_delayed(&c, sc, kind, args, delay);
                match &r.outcome {
                    Ok(s) => {
                        let _ = write!(row, " {:.4} |", s.rmse_t_mm);
                    }
                    Err(e) => {
                        let _ = write!(row, " failed: {e} |");
                    }
                }
            }
        }
        let _ = writeln!(out, "{row}");
    }
    Ok(())
}

const BOTH: [ScenarioKind; 2] = [ScenarioKind::Nominal, ScenarioKind::HighSpeed];
const ALL: [ControllerKind; 3] = ControllerKind::ALL;
const AFF: [ControllerKind; 1] = [ControllerKind::AffStSmc];

/// The control-quality study's sweeps: one lever at a time (docs/CONTROL_STUDY.md).
fn sweeps(out: &mut String, cfg: &StackConfig, args: &ArgsStudy) -> anyhow::Result<()> {
    for lever in [
        sweep_velocity,
        sweep_st_smc_gains,
        sweep_xi,
        sweep_initial_estimate,
        sweep_projection,
        sweep_adapted,
    ] {
        lever(out, cfg, args)?;
    }
    Ok(())
}

/// The study's lever: The velocity estimate (shared by all three laws), without and with measurement noise.
fn sweep_velocity(out: &mut String, cfg: &StackConfig, args: &ArgsStudy) -> anyhow::Result<()> {
    // 1. Velocity estimate (shared by all three laws).
    let estimators = [
        (
            "backward difference",
            VelocityEstimatorConfig::BackwardDifference,
        ),
        ("error difference", VelocityEstimatorConfig::ErrorDifference),
        (
            "filtered 100 Hz",
            VelocityEstimatorConfig::Filtered { cutoff_hz: 100.0 },
        ),
        (
            "filtered 300 Hz",
            VelocityEstimatorConfig::Filtered { cutoff_hz: 300.0 },
        ),
        (
            "Levant L = 1e3",
            VelocityEstimatorConfig::Levant {
                lipschitz_radps2: 1e3,
            },
        ),
        (
            "Levant L = 1e4",
            VelocityEstimatorConfig::Levant {
                lipschitz_radps2: 1e4,
            },
        ),
    ];
    let variants: Vec<Variant> = estimators
        .iter()
        .map(|(label, v)| variant(*label, cfg, |c| c.control.velocity = *v))
        .collect();
    sweep_table(
        out,
        "Lever: velocity estimate (all laws share it)",
        &variants,
        &ALL,
        &BOTH,
        args,
        false,
    );

    // 1b. The same with measurement noise (the plant's default has none).
    let variants: Vec<Variant> = estimators
        .iter()
        .map(|(label, v)| {
            variant(format!("{label}, noise 1e-4 rad"), cfg, |c| {
                c.control.velocity = *v;
                c.plant.noise_std_rad = 1e-4;
            })
        })
        .collect();
    sweep_table(
        out,
        "Lever: velocity estimate with 1e-4 rad measurement noise",
        &variants,
        &ALL,
        &[ScenarioKind::Nominal],
        args,
        false,
    );
    Ok(())
}

/// The study's lever: ST-SMC's gains by the stated rule, and the alternatives.
fn sweep_st_smc_gains(out: &mut String, cfg: &StackConfig, args: &ArgsStudy) -> anyhow::Result<()> {
    // 2. ST-SMC gains by the stated rule, and the alternatives.
    let (g_nom, l_nom) = st_smc_rule(cfg, ScenarioKind::Nominal, 1.0)?;
    let (g_hs, l_hs) = st_smc_rule(cfg, ScenarioKind::HighSpeed, 1.0)?;
    let _ = writeln!(
        out,
        "\nST-SMC rule: L (max |dF/dt| along the reference, nominal model) = {l_nom:.0} rad/s^3 at \
         2.5 G, {l_hs:.0} rad/s^3 at 10 G; k1 = 1.5 sqrt(L), k2 = 1.1 L gives {:.1} / {:.0} \
         (2.5 G) and {:.1} / {:.0} (10 G).",
        g_nom.k1, g_nom.k2, g_hs.k1, g_hs.k2
    );
    let model = DeltaModel::new(&cfg.robot);
    let traj = Trajectory::new(&cfg.trajectory, ScenarioKind::Nominal, &cfg.robot)?;
    let m_home = model.mass_matrix(&traj.start_q_rad())?;
    let m_bar = m_home.diagonal().mean();
    let ff = cfg.control.ff_st_smc;
    let mut st_variants = vec![
        variant("Table II literal (k1 = 0.05, k2 = 1.5)", cfg, |c| {
            c.control.st_smc = StSmcGains { k1: 0.05, k2: 1.5 }
        }),
        variant(
            format!(
                "FF's K2, K3 over the mean inertia {m_bar:.4} kg m^2 ({:.1}, {:.1})",
                ff.k2 / m_bar,
                ff.k3 / m_bar
            ),
            cfg,
            |c| {
                c.control.st_smc = StSmcGains {
                    k1: ff.k2 / m_bar,
                    k2: ff.k3 / m_bar,
                }
            },
        ),
    ];
    for (label, g) in [("rule at 2.5 G", g_nom), ("rule at 10 G", g_hs)] {
        st_variants.push(variant(
            format!("{label} ({:.1}, {:.0})", g.k1, g.k2),
            cfg,
            |c| c.control.st_smc = g,
        ));
    }
    for margin in [0.25, 4.0, 16.0] {
        let (g, _) = st_smc_rule(cfg, ScenarioKind::HighSpeed, margin)?;
        st_variants.push(variant(
            format!("rule at 10 G, L x {margin} ({:.1}, {:.0})", g.k1, g.k2),
            cfg,
            |c| c.control.st_smc = g,
        ));
    }
    st_variants.push(variant(
        format!(
            "configured default ({:.1}, {:.0})",
            cfg.control.st_smc.k1, cfg.control.st_smc.k2
        ),
        cfg,
        |_| {},
    ));
    sweep_table(
        out,
        "Lever: ST-SMC gains (k1, k2)",
        &st_variants,
        &[ControllerKind::StSmc],
        &BOTH,
        args,
        false,
    );
    Ok(())
}

/// The study's lever: AFF-ST-SMC's adaptation gain Xi (m_tp).
fn sweep_xi(out: &mut String, cfg: &StackConfig, args: &ArgsStudy) -> anyhow::Result<()> {
    // 3. Adaptation gain Xi (m_tp).
    let variants: Vec<Variant> = [0.01, 0.03, 0.1, 0.3, 0.5, 1.0, 3.0]
        .iter()
        .map(|xi| {
            variant(format!("Xi = {xi}"), cfg, |c| {
                c.control.aff_st_smc.xi[THETA_M_TP] = *xi
            })
        })
        .collect();
    sweep_table(
        out,
        "Lever: adaptation gain Xi (m_tp)",
        &variants,
        &AFF,
        &[
            ScenarioKind::Nominal,
            ScenarioKind::HighSpeed,
            ScenarioKind::PayloadStep,
        ],
        args,
        true,
    );
    Ok(())
}

/// The study's lever: AFF-ST-SMC's initial estimate of m_tp.
fn sweep_initial_estimate(
    out: &mut String,
    cfg: &StackConfig,
    args: &ArgsStudy,
) -> anyhow::Result<()> {
    // 4. Initial estimate.
    let m_nom = cfg.robot.m_tp_kg();
    let m_true = m_nom + cfg.plant.payload_kg;
    let variants: Vec<Variant> = [
        ("0 (paper)", 0.0),
        ("nominal m_tp", m_nom),
        ("true m_tp", m_true),
        ("2 x true m_tp", 2.0 * m_true),
    ]
    .iter()
    .map(|(label, m)| {
        variant(format!("{label} = {m:.4} kg"), cfg, |c| {
            c.control.aff_st_smc.m_tp_initial_kg = Some(*m)
        })
    })
    .collect();
    let mut variants = variants;
    variants.push(variant(
        "0 with Table II's Xi = 0.1 (the paper)",
        cfg,
        |c| {
            c.control.aff_st_smc.m_tp_initial_kg = Some(0.0);
            c.control.aff_st_smc.xi[THETA_M_TP] = 0.1;
        },
    ));
    sweep_table(
        out,
        "Lever: initial estimate of m_tp",
        &variants,
        &AFF,
        &[
            ScenarioKind::Nominal,
            ScenarioKind::HighSpeed,
            ScenarioKind::PayloadStep,
        ],
        args,
        true,
    );
    Ok(())
}

/// The study's lever: AFF-ST-SMC's projection and leakage (the payload-step scenario too).
fn sweep_projection(out: &mut String, cfg: &StackConfig, args: &ArgsStudy) -> anyhow::Result<()> {
    // 5. Projection and leakage (payload-step scenario too).
    let variants = vec![
        variant("default bounds, no leakage", cfg, |_| {}),
        variant("upper bound 0.15 kg (below the truth)", cfg, |c| {
            c.control.aff_st_smc.theta_max[THETA_M_TP] = 0.15
        }),
        variant("leakage 0.1 /s", cfg, |c| {
            c.control.aff_st_smc.leakage_per_s = 0.1
        }),
        variant("leakage 1 /s", cfg, |c| {
            c.control.aff_st_smc.leakage_per_s = 1.0
        }),
    ];
    sweep_table(
        out,
        "Lever: projection and leakage",
        &variants,
        &AFF,
        &[ScenarioKind::Nominal, ScenarioKind::PayloadStep],
        args,
        true,
    );
    Ok(())
}

/// The study's lever: AFF-ST-SMC adapting m_tp only, or all three parameters.
fn sweep_adapted(out: &mut String, cfg: &StackConfig, args: &ArgsStudy) -> anyhow::Result<()> {
    // 6. Adapt m_tp only, or all three parameters.
    let theta = cfg.robot.theta();
    let xi_m = cfg.control.aff_st_smc.xi[THETA_M_TP];
    let scaled = [
        xi_m * (theta[0] / theta[1]).powi(2),
        xi_m,
        xi_m * (theta[2] / theta[1]).powi(2),
    ];
    let variants = vec![
        variant("m_tp only (paper)", cfg, |_| {}),
        variant(
            format!(
                "all, Xi scaled by (theta_i / m_tp)^2 = [{:.2e}, {xi_m}, {:.2e}]",
                scaled[0], scaled[2]
            ),
            cfg,
            |c| {
                c.control.aff_st_smc.adapt = AdaptMode::All;
                c.control.aff_st_smc.xi = scaled;
            },
        ),
        variant(format!("all, one scalar Xi = {xi_m}"), cfg, |c| {
            c.control.aff_st_smc.adapt = AdaptMode::All;
            c.control.aff_st_smc.xi = [xi_m; 3];
        }),
    ];
    sweep_table(
        out,
        "Lever: adapt m_tp only or all of [I_arm, m_tp, m_req]",
        &variants,
        &AFF,
        &BOTH,
        args,
        true,
    );
    Ok(())
}

/// Runs the study and prints it; [`Outcome::Failure`] if a run of the main table failed.
pub fn run(args: &ArgsStudy, cfg: &StackConfig) -> CommandResult {
    if !(args.duration_s.is_finite() && args.duration_s > 0.0) {
        return Err(CommandError::bad_input(
            "--duration-s must be a finite number > 0",
        ));
    }
    let all_ok = study(args, cfg).map_err(|e| CommandError::failed(format!("{e:#}")))?;
    Ok(Outcome::success_if(all_ok))
}

/// The study itself; true when every run of the main table succeeded.
fn study(args: &ArgsStudy, cfg: &StackConfig) -> anyhow::Result<bool> {
    let mut out = String::new();
    let c = &cfg.control;
    let _ = writeln!(
        out,
        "## Control-quality study ({} s per run, transient {} s, lambda = {}, velocity: {:?})\n",
        args.duration_s, args.transient_s, c.lambda_per_s, c.velocity
    );
    let _ = writeln!(
        out,
        "Plant mismatch: payload {} kg, I_arm x {}, m_req x {}, viscous {} N m s/rad, Coulomb {} N m, \
         encoder {} bits, noise {} rad. Gains: ST-SMC k1 = {}, k2 = {}; FF/AFF K1 = {}, K2 = {}, K3 = {}; \
         Xi(m_tp) = {}, m_tp(0) = {} kg.",
        cfg.plant.payload_kg,
        cfg.plant.i_arm_scale,
        cfg.plant.m_req_scale,
        cfg.plant.viscous_friction_nms_per_rad,
        cfg.plant.coulomb_friction_nm,
        cfg.plant.encoder_bits,
        cfg.plant.noise_std_rad,
        c.st_smc.k1,
        c.st_smc.k2,
        c.ff_st_smc.k1,
        c.ff_st_smc.k2,
        c.ff_st_smc.k3,
        c.aff_st_smc.xi[THETA_M_TP],
        c.aff_st_smc.m_tp_initial_kg.unwrap_or(cfg.robot.m_tp_kg()),
    );
    let scenarios = [
        ScenarioKind::Nominal,
        ScenarioKind::HighSpeed,
        ScenarioKind::PayloadStep,
    ];
    let mut runs = Vec::new();
    for sc in scenarios {
        for k in ControllerKind::ALL {
            runs.push(run_one(cfg, sc, k, args));
        }
    }
    for sc in scenarios {
        scenario_table(&mut out, sc, &runs);
    }

    // The same comparison with ST-SMC at the gains of super-twisting theory (rule at 10 G).
    let (g_rule, l_rule) = st_smc_rule(cfg, ScenarioKind::HighSpeed, 1.0)?;
    let _ = writeln!(
        out,
        "\n## The same with ST-SMC at the theory-rule gains (k1 = 1.5 sqrt(L) = {:.1}, \
         k2 = 1.1 L = {:.0}, L = {l_rule:.0} rad/s^3 at 10 G)",
        g_rule.k1, g_rule.k2
    );
    let mut rule_cfg = cfg.clone();
    rule_cfg.control.st_smc = g_rule;
    let runs_rule: Vec<StudyRun> = runs
        .iter()
        .map(|r| {
            if r.controller == ControllerKind::StSmc {
                run_one(&rule_cfg, r.scenario, r.controller, args)
            } else {
                r.clone()
            }
        })
        .collect();
    for sc in scenarios {
        scenario_table(&mut out, sc, &runs_rule);
    }
    if args.sweeps {
        ordering_table(&mut out, cfg, args)?;
        let _ = writeln!(
            out,
            "\n## Lever sweeps (RMSE_T mm over the whole run, after the transient in brackets)"
        );
        sweeps(&mut out, cfg, args)?;
    }
    print!("{out}");
    if let Some(path) = &args.out {
        std::fs::write(path, &out)?;
    }
    Ok(runs.iter().all(|r| r.outcome.is_ok()))
}
