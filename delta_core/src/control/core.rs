//! [`ControllerCore`]: reference + velocity estimate + law, as one allocation-free step that
//! the controller process and the in-process simulation both call, so they agree bit for bit.

use nalgebra::Vector3;

use super::{ControlError, ControlLaw, LawInput, VelocityEstimator, all_finite};
use crate::config::{ControllerKind, ModelConfig, StackConfig};
use crate::dynamics::DeltaModel;
use crate::kinematics::DeltaKinematics;
use crate::phases::{PhasePlan, RunPhase, Sequencer};

/// Everything one control cycle produced (published as the controller's state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerStep {
    /// Cycle index.
    pub k: u64,
    /// The commanded torque, before the gate, N m.
    pub tau_cmd_nm: Vector3<f64>,
    /// Reference angles `qd`, rad.
    pub qd_rad: Vector3<f64>,
    /// Reference velocity `qd_dot`, rad/s.
    pub qd_dot_radps: Vector3<f64>,
    /// Reference acceleration `qd_ddot`, rad/s^2.
    pub qd_ddot_radps2: Vector3<f64>,
    /// Reference plate position `Xd`, m.
    pub xd_m: Vector3<f64>,
    /// Plate position from the measured angles, `FK(q_meas)`, m.
    pub x_meas_m: Vector3<f64>,
    /// Cartesian error `Xd - FK(q_meas)`, m (paper eq. 24).
    pub e_x_m: Vector3<f64>,
    /// Joint error `qd - q_meas`, rad (paper eq. 6 and 25).
    pub e_q_rad: Vector3<f64>,
    /// The shared velocity estimate `q_dot_hat`, rad/s.
    pub qdot_est_radps: Vector3<f64>,
    /// Sliding variable `s = e_dot + lambda e`, rad/s.
    pub s: Vector3<f64>,
    /// The law's integral term before this cycle's update (N m; rad/s^2 for ST-SMC).
    pub w: Vector3<f64>,
    /// The parameters `[I_arm, m_tp, m_req]` the law used (the estimate for AFF-ST-SMC, the
    /// nominal values otherwise).
    pub theta_hat: Vector3<f64>,
    /// The run's phase of this cycle (the paper's protocol: always the task).
    pub phase: RunPhase,
    /// The first cycle of that phase.
    pub phase_start: u64,
}

/// Reference, shared velocity estimate, and the selected law.
#[derive(Debug, Clone)]
pub struct ControllerCore {
    kin: DeltaKinematics,
    model: DeltaModel,
    /// `[model]`'s friction, added as feedforward on the reference's velocity by the
    /// feedforward laws (FF-ST-SMC, AFF-ST-SMC); `None` for ST-SMC (no model) and when
    /// `[model]` sets no friction (then the torque is the law's, bit for bit).
    friction: Option<ModelConfig>,
    sequencer: Sequencer,
    estimator: VelocityEstimator,
    law: ControlLaw,
    lambda_per_s: f64,
    period_s: f64,
    /// `control.max_integration_step_periods`, at least 1.
    max_integration_step_periods: u64,
    /// The prediction horizon, `control.delay_compensation_periods` x period, s (0: off).
    prediction_horizon_s: f64,
    /// The torque commanded the cycle before, N m (acting during this period when the
    /// transport takes one period).
    last_tau_nm: Vector3<f64>,
    last_k: Option<u64>,
}

impl ControllerCore {
    /// The controller of `cfg.run.controller` on the scenario `cfg.run.scenario`, with the
    /// nominal model of `cfg.robot`, or for the feedforward laws `[model]`'s (`cfg.model`: its
    /// `theta` replaces the one computed from `[robot]`, and they add its friction at the
    /// reference's velocity, [`ModelConfig::friction_nm`]). ST-SMC has no model to identify
    /// and ignores `[model]` (its `M(q)` gain stays `[robot]`'s). The configuration should have passed
    /// [`StackConfig::validate`]; the values the controller relies on are checked again.
    pub fn new(cfg: &StackConfig) -> Result<Self, ControlError> {
        Self::with_kind(cfg, cfg.run.controller)
    }

    /// As [`ControllerCore::new`], for another law than the configured one.
    pub fn with_kind(cfg: &StackConfig, kind: ControllerKind) -> Result<Self, ControlError> {
        let period_s = cfg.period_s();
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(ControlError::InvalidConfig("run.period_ns"));
        }
        let lambda_per_s = cfg.control.lambda_per_s;
        if !(lambda_per_s.is_finite() && lambda_per_s > 0.0) {
            return Err(ControlError::InvalidConfig("control.lambda_per_s"));
        }
        if cfg.control.max_integration_step_periods == 0 {
            return Err(ControlError::InvalidConfig(
                "control.max_integration_step_periods",
            ));
        }
        let horizon = cfg.control.delay_compensation_periods;
        if !(0.0..=crate::config::MAX_DELAY_COMPENSATION_PERIODS).contains(&horizon) {
            return Err(ControlError::InvalidConfig(
                "control.delay_compensation_periods",
            ));
        }
        let kin = DeltaKinematics::new(&cfg.robot);
        // ST-SMC has no model to identify: its `M(q)` input gain stays `[robot]`'s, so that
        // the baseline is the same law with or without `[model]` (docs/CONTROL_STUDY.md).
        let model = if kind == ControllerKind::StSmc {
            DeltaModel::new(&cfg.robot)
        } else {
            cfg.model.delta_model(&cfg.robot)
        };
        let has_friction =
            cfg.model.viscous_nms_per_rad.is_some() || cfg.model.coulomb_nm.is_some();
        let friction = (has_friction && kind != ControllerKind::StSmc).then_some(cfg.model);
        let plan = PhasePlan::new(cfg)?;
        let law = ControlLaw::new(kind, &cfg.control, &model.theta);
        Ok(Self {
            kin,
            model,
            friction,
            sequencer: Sequencer::new(plan),
            estimator: VelocityEstimator::new(&cfg.control.velocity),
            law,
            lambda_per_s,
            period_s,
            max_integration_step_periods: u64::from(cfg.control.max_integration_step_periods),
            prediction_horizon_s: horizon * period_s,
            last_tau_nm: Vector3::zeros(),
            last_k: None,
        })
    }

    /// The task's motion.
    pub fn motion(&self) -> &crate::motion::Motion {
        self.sequencer.plan().motion()
    }

    /// The run's phases as the controller runs them.
    pub fn sequencer(&self) -> &Sequencer {
        &self.sequencer
    }

    /// The controller's nominal model (`[model]`'s theta when given).
    pub fn model(&self) -> &DeltaModel {
        &self.model
    }

    /// The law and its state.
    pub fn law(&self) -> &ControlLaw {
        &self.law
    }

    /// One control cycle for sample `k` (taken at `t = k * period`): reference at `t`,
    /// errors, shared velocity estimate, law. `k` must increase from call to call. After a gap
    /// (lost samples, a stalled controller) the velocity estimate uses the elapsed time
    /// `(k - k_prev) * period`, and the law's integral states advance by
    /// `min(k - k_prev, control.max_integration_step_periods) * period` (the default cap, one
    /// period, keeps the discrete law's step whatever the gap; docs/CONTROL_STUDY.md, "After a
    /// controller stall"). Without a gap both are exactly one period. On error the
    /// controller's state is unchanged except for the estimator, and the caller should stop.
    ///
    /// The reference is the run's phase's ([`crate::phases`]): with `run.phases = false`, the
    /// task's at `t = k * period`, as in the paper's protocol.
    pub fn step(
        &mut self,
        k: u64,
        q_meas_rad: &Vector3<f64>,
    ) -> Result<ControllerStep, ControlError> {
        self.step_with(k, q_meas_rad, false)
    }

    /// [`ControllerCore::step`], with the supervisor's park request (`park_requested`: a stop
    /// was requested; the run parks from this cycle on, once).
    pub fn step_with(
        &mut self,
        k: u64,
        q_meas_rad: &Vector3<f64>,
        park_requested: bool,
    ) -> Result<ControllerStep, ControlError> {
        if !all_finite(q_meas_rad) {
            return Err(ControlError::NonFiniteMeasurement);
        }
        let gap_periods = match self.last_k {
            Some(last) if k <= last => return Err(ControlError::OutOfOrder { k, last }),
            Some(last) => k - last,
            None => 1,
        };
        let dt_s = gap_periods as f64 * self.period_s;
        let integration_dt_s =
            gap_periods.min(self.max_integration_step_periods) as f64 * self.period_s;
        if park_requested {
            self.sequencer.request_park();
        }
        let phase = self.sequencer.begin_cycle(k, q_meas_rad)?;
        let reference = phase.reference;
        let x_meas_m = self.kin.forward(q_meas_rad)?;
        let e_rad = reference.q_rad - q_meas_rad;
        let qdot_est_radps =
            self.estimator
                .update(q_meas_rad, &reference.q_rad, &reference.qd_radps, dt_s);
        let e_dot_radps = reference.qd_radps - qdot_est_radps;
        let s_radps = e_dot_radps + self.lambda_per_s * e_rad;
        // The law's view: now, or (transport-delay compensation) the state a horizon ahead,
        // about when this torque starts to act: the nominal model under the torque acting
        // meanwhile (the last one commanded), one Taylor step, and the reference there.
        let (q_law, law_ref, e_law, e_dot_law, s_law) = if self.prediction_horizon_s > 0.0 {
            let h = self.prediction_horizon_s;
            // The model's own torque: the friction feedforward is there to cancel the
            // plant's friction, which the rigid-body model does not include.
            let tau_rigid_nm = match &self.friction {
                Some(f) => self.last_tau_nm - f.friction_nm(&qdot_est_radps),
                None => self.last_tau_nm,
            };
            let qdd = self
                .model
                .forward_dynamics(q_meas_rad, &qdot_est_radps, &tau_rigid_nm)?;
            let q_p = q_meas_rad + h * qdot_est_radps + 0.5 * h * h * qdd;
            let ref_p = self.sequencer.reference_ahead(k, h, &reference)?;
            let e_p = ref_p.q_rad - q_p;
            let e_dot_p = ref_p.qd_radps - (qdot_est_radps + h * qdd);
            (q_p, ref_p, e_p, e_dot_p, e_dot_p + self.lambda_per_s * e_p)
        } else {
            (*q_meas_rad, reference, e_rad, e_dot_radps, s_radps)
        };
        let input = LawInput {
            q_meas_rad: q_law,
            reference: law_ref,
            e_rad: e_law,
            e_dot_radps: e_dot_law,
            s_radps: s_law,
            lambda_per_s: self.lambda_per_s,
            dt_s: integration_dt_s,
            adapt: phase.adapt,
        };
        let mut out = self.law.step(&self.model, &input)?;
        if let Some(f) = &self.friction {
            let tau_nm = out.tau_nm + f.friction_nm(&law_ref.qd_radps);
            if !all_finite(&tau_nm) {
                return Err(ControlError::NonFiniteOutput);
            }
            out.tau_nm = tau_nm;
        }
        self.last_tau_nm = out.tau_nm;
        self.last_k = Some(k);
        self.sequencer.observe(k, q_meas_rad);
        Ok(ControllerStep {
            k,
            tau_cmd_nm: out.tau_nm,
            qd_rad: reference.q_rad,
            qd_dot_radps: reference.qd_radps,
            qd_ddot_radps2: reference.qdd_radps2,
            xd_m: reference.x_m,
            x_meas_m,
            e_x_m: reference.x_m - x_meas_m,
            e_q_rad: e_rad,
            qdot_est_radps,
            s: s_radps,
            w: out.w,
            theta_hat: out.theta_hat,
            phase: phase.phase,
            phase_start: phase.phase_start,
        })
    }
}
