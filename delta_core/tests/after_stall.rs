//! What the laws do after a controller stall (docs/CONTROL_STUDY.md, "After a controller
//! stall"): the controller does not step for `n` periods, the plant holds the last torque,
//! and the first step after the stall sees a gap of `n + 1` periods
//! ([`delta_core::sim::ControllerStall`]).
//!
//! Every figure compares a run with the stall against the same run without it, over a window
//! of [`WINDOW_CYCLES`] cycles from the first step after the stall, at several positions of
//! the stall along one pick-and-place cycle (the worst position is reported). The gate's
//! fault tolerance is raised in these runs so that a command above `limit + tolerance` is
//! clamped (as the actuator would) instead of ending the run, and the command is still seen.
//!
//! The measurement table of the study:
//! `cargo test -p delta_core --release --test after_stall -- --ignored --nocapture`.

use delta_core::Vector3;
use delta_core::config::{ControllerKind, ScenarioKind, StackConfig};
use delta_core::control::{ControlError, ControllerCore};
use delta_core::params::THETA_M_TP;
use delta_core::sim::{ControllerStall, SimOptions, SimResult, TraceSample, simulate_with};
use delta_core::trajectory::Trajectory;

/// Length of the window after the stall, cycles (0.3 s: several closed-loop time constants
/// `1 / lambda` = 2.8 ms, and a third of a 2.5 G pick-and-place cycle).
const WINDOW_CYCLES: u64 = 300;

/// The stall starts this long after the run's start, s (the AFF estimate has mostly
/// converged from the nominal prior by then, see the study's transient).
const WARMUP_S: f64 = 1.0;

/// A stalled run has recovered once its Cartesian error stays within this distance of the
/// unstalled run's error, mm: the 2.5 G RMSE_T of the laws (0.014 to 0.037 mm), so below it
/// the stall's trace is lost in the tracking error itself.
const RECOVERY_TOLERANCE_MM: f64 = 0.04;

/// The worst, over the stall positions, of what one law did after a stall of one length.
#[derive(Debug, Clone, Copy, Default)]
struct StallFigures {
    /// `max |tau_cmd|` at the first step after the stall, N m.
    first_cmd_nm: f64,
    /// `max |tau_cmd|` over the window, N m.
    peak_cmd_nm: f64,
    /// `max |tau_cmd|` over the same window without the stall, N m.
    base_peak_cmd_nm: f64,
    /// `max |e_x|` over the window, mm.
    peak_e_mm: f64,
    /// `max |e_x|` over the same window without the stall, mm.
    base_peak_e_mm: f64,
    /// Cycles from the first step after the stall until the Cartesian error stays within
    /// [`RECOVERY_TOLERANCE_MM`] of the unstalled run's error for the rest of the window
    /// (`WINDOW_CYCLES` if it never does).
    recovery_cycles: u64,
    /// `|m_tp_hat - m_tp_hat without stall|` at the end of the window, kg (AFF only).
    m_tp_offset_kg: f64,
    /// Cycles of the window in which the gate clamped.
    clamped_cycles: u64,
}

/// A variant of the default configuration.
#[derive(Debug, Clone, Copy)]
struct Variant {
    /// `control.max_integration_step_periods`.
    max_int_periods: u32,
    /// `SimOptions::torque_delay_cycles`.
    delay_cycles: u32,
}

/// The default configuration.
const DEFAULT: Variant = Variant {
    max_int_periods: 1,
    delay_cycles: 0,
};

fn cfg(kind: ControllerKind, scenario: ScenarioKind, max_int_periods: u32) -> StackConfig {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.controller = kind;
    cfg.run.scenario = scenario;
    cfg.control.max_integration_step_periods = max_int_periods;
    // Clamp instead of faulting, so the command after the stall is measured.
    cfg.safety.limit_tolerance_nm = 1e6;
    cfg
}

fn run(
    cfg: &StackConfig,
    delay_cycles: u32,
    stall: Option<ControllerStall>,
) -> Result<SimResult, String> {
    let opts = SimOptions {
        trace_decimation: Some(1),
        controller_stall: stall,
        torque_delay_cycles: delay_cycles,
        ..SimOptions::default()
    };
    simulate_with(cfg, &opts).map_err(|e| e.to_string())
}

fn cycle_of(s: &TraceSample, period_s: f64) -> u64 {
    (s.t_s / period_s).round() as u64
}

/// The figures of one stall of `n` cycles at cycle `at`.
fn measure_one(
    cfg0: &StackConfig,
    delay_cycles: u32,
    at: u64,
    n: u32,
) -> Result<StallFigures, String> {
    let mut cfg = cfg0.clone();
    let period_s = cfg.period_s();
    let first = at + u64::from(n);
    let end = first + WINDOW_CYCLES;
    cfg.run.duration_s = end as f64 * period_s;
    let base = run(&cfg, delay_cycles, None)?;
    let stalled = run(
        &cfg,
        delay_cycles,
        Some(ControllerStall {
            at_cycle: at,
            cycles: n,
        }),
    )?;
    let (Some(bt), Some(st)) = (base.trace.as_ref(), stalled.trace.as_ref()) else {
        return Err("no trace".into());
    };
    let mut f = StallFigures::default();
    let mut last_out: Option<u64> = None;
    let limit = cfg.safety.torque_limit_nm;
    let window = |s: &&TraceSample| cycle_of(s, period_s) >= first;
    f.base_peak_e_mm = bt
        .iter()
        .filter(window)
        .map(|b| b.e_x_m.norm() * 1e3)
        .fold(0.0, f64::max);
    for s in st.iter().filter(window) {
        let k = cycle_of(s, period_s);
        let b = bt
            .get(k as usize)
            .ok_or_else(|| format!("no baseline sample {k}"))?;
        let cmd = s.tau_cmd_nm.amax();
        if k == first {
            f.first_cmd_nm = cmd;
        }
        f.peak_cmd_nm = f.peak_cmd_nm.max(cmd);
        f.base_peak_cmd_nm = f.base_peak_cmd_nm.max(b.tau_cmd_nm.amax());
        f.peak_e_mm = f.peak_e_mm.max(s.e_x_m.norm() * 1e3);
        if (s.e_x_m - b.e_x_m).norm() * 1e3 > RECOVERY_TOLERANCE_MM {
            last_out = Some(k);
        }
        if cmd > limit {
            f.clamped_cycles += 1;
        }
        if k + 1 == end {
            f.m_tp_offset_kg = (s.theta_hat[THETA_M_TP] - b.theta_hat[THETA_M_TP]).abs();
        }
    }
    f.recovery_cycles = last_out.map_or(0, |k| (k + 1 - first).min(WINDOW_CYCLES));
    Ok(f)
}

/// The stall positions: `positions` cycles spread over one pick-and-place cycle after the
/// warm-up.
fn stall_positions(cfg: &StackConfig, positions: u64) -> Result<Vec<u64>, String> {
    let traj = Trajectory::new(&cfg.trajectory, cfg.run.scenario, &cfg.robot)
        .map_err(|e| e.to_string())?;
    let period_s = cfg.period_s();
    let cycle_cycles = (2.0 * traj.half_period_s() / period_s).round() as u64;
    let start = (WARMUP_S / period_s).round() as u64;
    Ok((0..positions)
        .map(|i| start + i * cycle_cycles / positions)
        .collect())
}

/// The worst figures over the stall positions.
fn measure(
    kind: ControllerKind,
    scenario: ScenarioKind,
    n: u32,
    v: Variant,
    positions: u64,
) -> Result<StallFigures, String> {
    let cfg = cfg(kind, scenario, v.max_int_periods);
    let mut w = StallFigures::default();
    for at in stall_positions(&cfg, positions)? {
        let f = measure_one(&cfg, v.delay_cycles, at, n)?;
        w.first_cmd_nm = w.first_cmd_nm.max(f.first_cmd_nm);
        w.peak_cmd_nm = w.peak_cmd_nm.max(f.peak_cmd_nm);
        w.base_peak_cmd_nm = w.base_peak_cmd_nm.max(f.base_peak_cmd_nm);
        w.peak_e_mm = w.peak_e_mm.max(f.peak_e_mm);
        w.base_peak_e_mm = w.base_peak_e_mm.max(f.base_peak_e_mm);
        w.recovery_cycles = w.recovery_cycles.max(f.recovery_cycles);
        w.m_tp_offset_kg = w.m_tp_offset_kg.max(f.m_tp_offset_kg);
        w.clamped_cycles = w.clamped_cycles.max(f.clamped_cycles);
    }
    Ok(w)
}

const STALLS: [u32; 5] = [1, 2, 5, 10, 20];

fn row(kind: ControllerKind, scenario: ScenarioKind, n: u32, v: Variant, positions: u64) {
    let figures = match measure(kind, scenario, n, v, positions) {
        Ok(f) => format!(
            "{:.2} | {:.2} ({:.2}) | {} | {:.3} ({:.3}) | {} | {:.4}",
            f.first_cmd_nm,
            f.peak_cmd_nm,
            f.base_peak_cmd_nm,
            f.clamped_cycles,
            f.peak_e_mm,
            f.base_peak_e_mm,
            f.recovery_cycles,
            f.m_tp_offset_kg
        ),
        Err(e) => format!("failed: {e}"),
    };
    let cap = if v.max_int_periods == 1 {
        "1".to_string()
    } else {
        "none".to_string()
    };
    println!(
        "| {} | {} | {n} | {cap} | {} | {figures} |",
        scenario.as_str(),
        kind.as_str(),
        v.delay_cycles
    );
}

#[test]
#[ignore = "measurement for docs/CONTROL_STUDY.md; run with --release --ignored --nocapture"]
fn measure_the_laws_after_a_stall() {
    println!(
        "| scenario | law | stall cycles | integration cap periods | torque delay cycles | \
         first cmd N m | peak cmd N m (no stall) | clamped cycles | peak e_x mm (no stall) | \
         recovery cycles | m_tp offset kg |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let uncapped = Variant {
        max_int_periods: 1_000_000,
        ..DEFAULT
    };
    for scenario in [ScenarioKind::Nominal, ScenarioKind::HighSpeed] {
        for kind in ControllerKind::ALL {
            for n in STALLS {
                row(kind, scenario, n, uncapped, 8);
                row(kind, scenario, n, DEFAULT, 8);
            }
        }
    }
    println!("\nThe same with one period of torque delay, and 5-cycle stalls at 32 positions:");
    for scenario in [ScenarioKind::Nominal, ScenarioKind::HighSpeed] {
        for kind in ControllerKind::ALL {
            let delayed = Variant {
                delay_cycles: 1,
                ..DEFAULT
            };
            for n in [5, 10] {
                row(kind, scenario, n, delayed, 8);
            }
            row(kind, scenario, 5, DEFAULT, 32);
        }
    }
}

/// `(w after the first step after a gap - w before it, the same for the estimate, s)`.
type IntegralChange = (Vector3<f64>, Vector3<f64>, Vector3<f64>);

/// The laws' integral states after a gap of `gap` periods, with the cap `max_int_periods`.
fn integral_change_after_gap(
    kind: ControllerKind,
    gap: u64,
    max_int_periods: u32,
) -> Result<IntegralChange, ControlError> {
    let mut cfg = StackConfig::paper_protocol();
    cfg.control.max_integration_step_periods = max_int_periods;
    let mut core = ControllerCore::with_kind(&cfg, kind)?;
    // Off the reference on every joint, so that every component of s is non-zero.
    let q = core.motion().start_q_rad() + Vector3::new(2e-3, -1e-3, 3e-3);
    core.step(0, &q)?;
    let after_gap = core.step(gap, &q)?;
    let next = core.step(gap + 1, &q)?;
    Ok((
        next.w - after_gap.w,
        next.theta_hat - after_gap.theta_hat,
        after_gap.s,
    ))
}

#[test]
fn when_a_gap_expect_the_integral_states_to_advance_by_one_period_by_default() {
    let cfg = StackConfig::paper_protocol();
    let period_s = cfg.period_s();
    for kind in ControllerKind::ALL {
        let gain = match kind {
            ControllerKind::StSmc => cfg.control.st_smc.k2,
            ControllerKind::FfStSmc => cfg.control.ff_st_smc.k3,
            ControllerKind::AffStSmc => cfg.control.aff_st_smc.gains.k3,
        };
        let (dw, _, s) = integral_change_after_gap(kind, 20, 1).expect("steps");
        for i in 0..3 {
            assert!(s[i] != 0.0, "{kind:?}: s[{i}] = 0");
            let expected = gain * period_s * s[i].signum();
            assert!(
                (dw[i] - expected).abs() <= 1e-9 * gain.max(1.0),
                "{kind:?} joint {i}: w advanced by {} instead of {expected}",
                dw[i]
            );
        }
    }
}

#[test]
fn when_the_cap_is_raised_expect_the_integral_states_to_advance_over_the_whole_gap() {
    for kind in ControllerKind::ALL {
        let (dw_one, dtheta_one, _) = integral_change_after_gap(kind, 20, 1).expect("steps");
        let (dw_all, dtheta_all, _) = integral_change_after_gap(kind, 20, 1000).expect("steps");
        // The gap is 20 periods; both cores had the same state before the step after it.
        assert!((dw_all - 20.0 * dw_one).amax() <= 1e-9, "{kind:?}");
        assert!(
            (dtheta_all - 20.0 * dtheta_one).amax() <= 1e-9 * dtheta_all.amax().max(1e-12),
            "{kind:?}: {dtheta_all} vs 20 x {dtheta_one}"
        );
        if kind == ControllerKind::AffStSmc {
            assert!(dtheta_one[THETA_M_TP] != 0.0, "the estimate did not adapt");
        }
    }
}

#[test]
fn when_no_gap_expect_the_integration_cap_to_change_nothing() {
    for kind in ControllerKind::ALL {
        let mut a = cfg(kind, ScenarioKind::Nominal, 1);
        a.safety = StackConfig::paper_protocol().safety;
        a.run.duration_s = 1.0;
        let mut b = a.clone();
        b.control.max_integration_step_periods = 1000;
        let ra = run(&a, 0, None).expect("capped run");
        let rb = run(&b, 0, None).expect("uncapped run");
        assert_eq!(ra, rb, "{kind:?}");
    }
}

/// Stalls up to this long at 2.5 G keep the command under the limit (measured: at most
/// 11 N m after 20 cycles, 6.6 N m after 10, against the 23 N m limit).
const STALL_UNDER_LIMIT_CYCLES: u32 = 20;

/// After a 10-cycle stall at 2.5 G the error is back within the recovery tolerance of the
/// unstalled run within this many cycles (measured: at most 35; about 3x that here, 100
/// cycles = 36 closed-loop time constants `1 / lambda`).
const RECOVERY_BOUND_CYCLES: u64 = 100;

/// The Cartesian error after a 10-cycle stall at 2.5 G stays under this, mm (measured: at most
/// 0.80 mm).
const PEAK_ERROR_BOUND_MM: f64 = 2.0;

#[test]
fn when_stalled_at_2_5_g_expect_the_command_under_the_limit_and_the_error_to_recover() {
    let limit_nm = StackConfig::paper_protocol().safety.torque_limit_nm;
    for kind in ControllerKind::ALL {
        for n in [5, 10, STALL_UNDER_LIMIT_CYCLES] {
            let f = measure(kind, ScenarioKind::Nominal, n, DEFAULT, 4).expect("stall runs");
            println!("{kind:?}, {n}-cycle stall at 2.5 G: {f:?}");
            assert!(
                f.peak_cmd_nm < limit_nm && f.clamped_cycles == 0,
                "{kind:?}, {n} cycles: {f:?}"
            );
            if n <= 10 {
                assert!(
                    f.recovery_cycles <= RECOVERY_BOUND_CYCLES,
                    "{kind:?}, {n} cycles: {f:?}"
                );
                assert!(
                    f.peak_e_mm <= PEAK_ERROR_BOUND_MM,
                    "{kind:?}, {n} cycles: {f:?}"
                );
            }
        }
    }
}

#[test]
fn when_the_integration_cap_is_zero_expect_config_and_controller_to_reject_it() {
    let mut cfg = StackConfig::paper_protocol();
    cfg.control.max_integration_step_periods = 0;
    assert!(cfg.validate().is_err());
    assert_eq!(
        ControllerCore::new(&cfg).err(),
        Some(ControlError::InvalidConfig(
            "control.max_integration_step_periods"
        ))
    );
}
