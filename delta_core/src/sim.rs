//! The in-process closed loop: the same pieces as the multi-process stack, in the same order,
//! in one thread, as fast as the CPU allows.
//!
//! Per cycle k, for k in 0..cycles (the multi-process stack reproduces this order exactly):
//! 1. `y = plant.measure()` (sensor sample k),
//! 2. `st = core.step(k, &y)` (the controller),
//! 3. the supervisor's [`Monitor`] (the same one the gate runs, lockstep time `k * period`):
//!    sample k, the controller's phase when it changed, then command k, which it forwards
//!    through the limiter,
//! 4. `plant.step(&tau)` (one period with the forwarded torque held),
//! 5. metrics from `st.e_x_m`, `st.e_q_rad` ([`TrackingMetrics`], paper eq. 24-25), in the
//!    task phase only.
//!
//! With `run.phases` ([`crate::phases`]) the run lasts until the controller is done (at
//! most [`StackConfig::max_cycles`]); the gate's final stop is not simulated. The paper's
//! protocol (`run.phases = false`, what the study and `supervisor compare` run) is the task
//! alone, from cycle 0.
//!
//! A latched fault ends the run with [`SimError::GateFault`] (the stack would start its safe
//! stop there; a tracking figure after that point would mean nothing).

use nalgebra::Vector3;
use thiserror::Error;

use crate::config::{ControllerKind, ScenarioKind, StackConfig};
use crate::control::{ControlError, ControllerCore};
use crate::dynamics::DeltaModel;
use crate::metrics::TrackingMetrics;
use crate::params::THETA_M_TP;
use crate::phases::{PhasePlan, RunPhase};
use crate::plant::{Plant, PlantError};
use crate::safety::limiter::FaultReason;
use crate::safety::monitor::{Action, CommandIn, Input, Monitor, MonitorConfig, PhaseIn, SensorIn};

/// Default length of the initial transient excluded from the "after transient" RMSE, s.
/// Two seconds cover most of the adaptive estimate's convergence with the default gains
/// (see docs/CONTROL_STUDY.md) and several pick-and-place cycles.
pub const DEFAULT_TRANSIENT_S: f64 = 2.0;

/// Half-width of the settling band of the `m_tp` estimate, as a fraction of its final value.
pub const SETTLING_BAND_FRACTION: f64 = 0.05;

/// Why a simulation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum SimError {
    /// The controller could not be built.
    #[error("controller setup: {0}")]
    ControllerSetup(ControlError),
    /// The plant could not be built.
    #[error("plant setup: {0}")]
    PlantSetup(PlantError),
    /// A control step failed.
    #[error("controller failed at cycle {cycle}: {source}")]
    Control {
        /// Cycle index.
        cycle: u64,
        /// The error.
        source: ControlError,
    },
    /// The monitor latched a fault.
    #[error("gate fault at cycle {cycle}: {reason} (joint {joint})")]
    GateFault {
        /// Cycle index.
        cycle: u64,
        /// The reason.
        reason: FaultReason,
        /// 0-based joint index (0 for a fault of no joint).
        joint: u8,
    },
    /// The plant failed (left the workspace, ...).
    #[error("plant failed at cycle {cycle}: {source}")]
    Plant {
        /// Cycle index.
        cycle: u64,
        /// The error.
        source: PlantError,
    },
}

/// Options of a simulation that are not part of the stack's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// The law to run (defaults to `cfg.run.controller`).
    pub controller: Option<ControllerKind>,
    /// Length of the transient excluded from the "after transient" RMSE, s.
    pub transient_s: f64,
    /// Keep every n-th cycle in [`SimResult::trace`]; `None` keeps no trace.
    pub trace_decimation: Option<u32>,
    /// Transport delay of the torque, whole periods (a study experiment; 0 by default, as in
    /// the lockstep stack): the gated torque of cycle k is applied during period `k + d`, and
    /// the first command is held for the first `d` periods. Models what the realtime stack's
    /// sensor-to-actuator latency does to high-gain feedback.
    pub torque_delay_cycles: u32,
    /// A controller stall to emulate (a study and test experiment; `None` by default): the
    /// controller does not step for `cycles` periods from cycle `at_cycle` on, and the plant
    /// holds the last applied torque for them, as the realtime stack does when the controller
    /// process is descheduled (docs/CONTROL_STUDY.md, "After a controller stall").
    pub controller_stall: Option<ControllerStall>,
}

/// A controller stall emulated by [`simulate_with`]: cycles `at_cycle .. at_cycle + cycles`
/// have no controller step (no measurement is read, no metrics are taken, no trace sample is
/// kept), the plant holds the torque applied in the last period before them (zero before the
/// first command) and the torque-delay queue is frozen; the next step is
/// `core.step(at_cycle + cycles, ..)`, which sees a gap of `cycles + 1` periods.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerStall {
    /// First cycle without a controller step.
    pub at_cycle: u64,
    /// Number of periods without a controller step.
    pub cycles: u32,
}

impl ControllerStall {
    /// True if cycle `k` falls inside the stall.
    pub fn covers(&self, k: u64) -> bool {
        k >= self.at_cycle && k - self.at_cycle < u64::from(self.cycles)
    }
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            controller: None,
            transient_s: DEFAULT_TRANSIENT_S,
            trace_decimation: None,
            torque_delay_cycles: 0,
            controller_stall: None,
        }
    }
}

/// One decimated sample of a run, for plots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    /// Sample time `k * period`, s.
    pub t_s: f64,
    /// Measured angles, rad.
    pub q_meas_rad: Vector3<f64>,
    /// Reference angles, rad.
    pub qd_rad: Vector3<f64>,
    /// Cartesian error, m.
    pub e_x_m: Vector3<f64>,
    /// Applied (gated) torque, N m.
    pub tau_nm: Vector3<f64>,
    /// Commanded torque, before the gate, N m.
    pub tau_cmd_nm: Vector3<f64>,
    /// Sliding variable, rad/s.
    pub s: Vector3<f64>,
    /// Parameters used by the law.
    pub theta_hat: Vector3<f64>,
}

/// The outcome of a simulated run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimResult {
    /// The law.
    pub controller: ControllerKind,
    /// The scenario.
    pub scenario: ScenarioKind,
    /// Number of cycles run (every phase).
    pub cycles: u64,
    /// Cycles of each run phase, by [`RunPhase::index`] (the paper's protocol: the task's
    /// only).
    pub phase_cycles: [u64; 6],
    /// RMSE_T over the whole run, mm (eq. 24).
    pub rmse_t_mm: f64,
    /// RMSE_J over the whole run, deg (eq. 25).
    pub rmse_j_deg: f64,
    /// The transient excluded below, s.
    pub transient_s: f64,
    /// RMSE_T after the transient, mm (`None` if the run is not longer than it).
    pub rmse_t_after_mm: Option<f64>,
    /// RMSE_J after the transient, deg.
    pub rmse_j_after_deg: Option<f64>,
    /// Largest applied (gated) torque on any joint, N m.
    pub max_abs_torque_nm: f64,
    /// Largest commanded torque on any joint, before the gate, N m.
    pub max_abs_torque_cmd_nm: f64,
    /// Cycles in which the gate clamped at least one joint.
    pub saturated_cycles: u64,
    /// The law's parameter vector at the end `[I_arm, m_tp, m_req]`.
    pub theta_hat_final: Vector3<f64>,
    /// The plant's true parameters at the end (with the payload).
    pub theta_true_final: Vector3<f64>,
    /// Time after which the `m_tp` estimate stays within +-5 % of its final value, s
    /// (AFF-ST-SMC only; measured from the start of the run).
    pub m_tp_settling_s: Option<f64>,
    /// Decimated trace, if requested.
    pub trace: Option<Vec<TraceSample>>,
}

/// Runs `cfg` (its controller and scenario) with the default options.
pub fn simulate(cfg: &StackConfig) -> Result<SimResult, SimError> {
    simulate_with(cfg, &SimOptions::default())
}

/// Runs `cfg` with explicit options.
pub fn simulate_with(cfg: &StackConfig, opts: &SimOptions) -> Result<SimResult, SimError> {
    let kind = opts.controller.unwrap_or(cfg.run.controller);
    let mut core = ControllerCore::with_kind(cfg, kind).map_err(SimError::ControllerSetup)?;
    let mut plant = Plant::new(cfg).map_err(SimError::PlantSetup)?;
    // Lockstep time; no wait ever times out here (the peer timeout is unreachable). The
    // torque gate only: the motion limits and the applied-torque check guard a robot and its
    // plant process (this model applies exactly what is gated, after `torque_delay_cycles`),
    // and a study of bad gains must see the torque limit's verdict, as before.
    let plan =
        PhasePlan::new(cfg).map_err(|e| SimError::ControllerSetup(ControlError::Motion(e)))?;
    let mut monitor = Monitor::new(
        MonitorConfig {
            motion: None,
            applied: None,
            ..MonitorConfig::lockstep(cfg, u64::MAX)
        },
        DeltaModel::new(&cfg.robot),
    )
    .with_phases(plan);
    let period_ns = cfg.run.period_ns;
    let cycles = crate::phases::max_cycles(cfg);
    let period_s = cfg.period_s();
    let transient_cycles = (opts.transient_s / period_s).round().max(0.0) as u64;

    let mut all = TrackingMetrics::new();
    let mut after = TrackingMetrics::new();
    let mut max_tau: f64 = 0.0;
    let mut max_cmd: f64 = 0.0;
    let mut saturated_cycles = 0;
    let mut theta_hat_final = core.model().theta;
    let adaptive = kind == ControllerKind::AffStSmc;
    let mut m_tp_history: Vec<f64> = Vec::with_capacity(if adaptive { cycles as usize } else { 0 });
    let delay = opts.torque_delay_cycles as usize;
    let mut delayed: std::collections::VecDeque<Vector3<f64>> =
        std::collections::VecDeque::with_capacity(delay + 1);
    let mut trace = opts
        .trace_decimation
        .map(|d| Vec::with_capacity((cycles / u64::from(d.max(1)) + 1) as usize));

    // The torque applied in the last period, held through an emulated controller stall.
    let mut held_nm = Vector3::zeros();
    let mut phase: Option<(RunPhase, u64)> = None;
    let mut phase_cycles = [0u64; 6];
    let mut cycles_run = 0;

    for k in 0..cycles {
        cycles_run = k + 1;
        if opts.controller_stall.is_some_and(|s| s.covers(k)) {
            plant
                .step(&held_nm)
                .map_err(|source| SimError::Plant { cycle: k, source })?;
            continue;
        }
        let y = plant.measure();
        let t_ns = k * period_ns;
        let sample = SensorIn {
            seq: k,
            t_sample_ns: t_ns,
            q_rad: [y[0], y[1], y[2]],
            ..SensorIn::default()
        };
        if let Some(f) = monitor.step(t_ns, Input::Sensor(sample)).fault {
            return Err(gate_fault(&f));
        }
        let st = core
            .step(k, &y)
            .map_err(|source| SimError::Control { cycle: k, source })?;
        if phase != Some((st.phase, st.phase_start)) {
            phase = Some((st.phase, st.phase_start));
            let p = PhaseIn {
                seq: k,
                phase: st.phase,
                start: st.phase_start,
            };
            if let Some(f) = monitor.step(t_ns, Input::Phase(p)).fault {
                return Err(gate_fault(&f));
            }
            if st.phase == RunPhase::Task {
                plant.set_task_start(st.phase_start);
            }
        }
        if st.phase == RunPhase::Done {
            cycles_run = k;
            break; // the controller is done: the gate's final stop follows
        }
        phase_cycles[st.phase.index()] += 1;
        let cmd = CommandIn {
            seq: k,
            t_sample_ns: t_ns,
            tau_nm: [st.tau_cmd_nm[0], st.tau_cmd_nm[1], st.tau_cmd_nm[2]],
            law_error: false,
            stale: false,
        };
        let step = monitor.step(t_ns, Input::Command(cmd));
        let gated_nm = match (step.action, step.fault) {
            (
                Action::Forward {
                    tau_nm, clamped, ..
                },
                _,
            ) => {
                saturated_cycles += u64::from(clamped);
                Vector3::from(tau_nm)
            }
            (_, Some(f)) => return Err(gate_fault(&f)),
            // Nothing forwarded, no fault: the plant holds the last torque (as the stack's).
            (_, None) => held_nm,
        };
        delayed.push_back(gated_nm);
        let applied = if delayed.len() > delay {
            delayed.pop_front().unwrap_or(gated_nm)
        } else {
            delayed.front().copied().unwrap_or(gated_nm)
        };
        plant
            .step(&applied)
            .map_err(|source| SimError::Plant { cycle: k, source })?;
        held_nm = applied;

        if let (Some(tr), Some(d)) = (trace.as_mut(), opts.trace_decimation)
            && k % u64::from(d.max(1)) == 0
        {
            tr.push(TraceSample {
                t_s: k as f64 * period_s,
                q_meas_rad: y,
                qd_rad: st.qd_rad,
                e_x_m: st.e_x_m,
                tau_nm: gated_nm,
                tau_cmd_nm: st.tau_cmd_nm,
                s: st.s,
                theta_hat: st.theta_hat,
            });
        }
        if st.phase != RunPhase::Task {
            continue;
        }
        all.add(&st.e_x_m, &st.e_q_rad);
        if k - st.phase_start >= transient_cycles {
            after.add(&st.e_x_m, &st.e_q_rad);
        }
        max_tau = max_tau.max(gated_nm.amax());
        max_cmd = max_cmd.max(st.tau_cmd_nm.amax());
        theta_hat_final = st.theta_hat;
        if adaptive {
            m_tp_history.push(st.theta_hat[THETA_M_TP]);
        }
    }

    let m_tp_settling_s = adaptive
        .then(|| settling_time_s(&m_tp_history, period_s))
        .flatten();
    Ok(SimResult {
        controller: kind,
        scenario: cfg.run.scenario,
        cycles: cycles_run,
        phase_cycles,
        rmse_t_mm: all.rmse_t_mm().unwrap_or(0.0),
        rmse_j_deg: all.rmse_j_deg().unwrap_or(0.0),
        transient_s: opts.transient_s,
        rmse_t_after_mm: after.rmse_t_mm(),
        rmse_j_after_deg: after.rmse_j_deg(),
        max_abs_torque_nm: max_tau,
        max_abs_torque_cmd_nm: max_cmd,
        saturated_cycles,
        theta_hat_final,
        theta_true_final: plant.theta_true(),
        m_tp_settling_s,
        trace,
    })
}

/// The simulation's error for a latched fault.
fn gate_fault(f: &crate::safety::monitor::Fault) -> SimError {
    SimError::GateFault {
        cycle: f.cycle,
        reason: f.reason,
        joint: f.joint().unwrap_or(0),
    }
}

/// Time after which `history` (one value per period) stays within
/// [`SETTLING_BAND_FRACTION`] of its final value; `None` for an empty history.
pub fn settling_time_s(history: &[f64], period_s: f64) -> Option<f64> {
    let last = *history.last()?;
    let band = (SETTLING_BAND_FRACTION * last.abs()).max(1e-12);
    let first_inside = history
        .iter()
        .rposition(|v| (v - last).abs() > band)
        .map_or(0, |i| i + 1);
    Some(first_inside as f64 * period_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_history_enters_the_band_expect_that_time() {
        let h = [0.0, 0.1, 0.2, 0.24, 0.25, 0.251, 0.25];
        assert_eq!(settling_time_s(&h, 1.0), Some(3.0));
        assert_eq!(settling_time_s(&[], 1.0), None);
    }
}
