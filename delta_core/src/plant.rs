//! The simulated robot: the "true" Delta, which differs from the controller's nominal model in
//! documented, configurable ways (MODEL.md, "The plant is not the nominal model";
//! [`crate::config::PlantConfig`]).
//!
//! - True parameters `Theta_true = [I_arm * i_arm_scale, m_tp + payload, m_req * m_req_scale]`
//!   with the nominal values of [`crate::params::RobotParams`]; in the payload-step scenario
//!   `payload_step_kg` is added to the plate at cycle `round(payload_step_at_fraction *
//!   cycles)` (from that period on).
//! - Actuator friction `tau_f = b q_dot + F_c tanh(q_dot / v_s)` (viscous plus Coulomb). The
//!   Coulomb sign is smoothed with `tanh` over `v_s =` [`COULOMB_SMOOTHING_RADPS`] so that RK4
//!   integrates a Lipschitz right-hand side; at `|q_dot| > 3 v_s` the friction is within 0.5 %
//!   of the ideal Coulomb value.
//! - Dynamics `M(q) q_ddot + C(q, q_dot) q_dot + G(q) = sat(tau) - tau_f` (paper eq. 23 with
//!   the true parameters), integrated by classic RK4 with `substeps` steps per period; the
//!   torque is held constant over the period (zero-order hold) and saturated at
//!   `actuator_limit_nm` per joint.
//! - Mechanical joint stops: beyond `[q_min_rad, q_max_rad]` by `p` rad a joint feels
//!   `-k p - c q_dot` (stiffness `stop_stiffness_nm_per_rad`, damping
//!   `stop_damping_nms_per_rad`), clipped so that the stop only pushes; it is part of the RK4
//!   right-hand side. A robot left without torque (watchdog, safe stop) falls onto its lower
//!   stops and rests there, away from the singular configurations it would otherwise reach
//!   within about half a second.
//! - Cost: each RK4 stage evaluates the kinematics once ([`TrueDynamics::accel`]: one
//!   `sin_cos` per joint, FK, `A^-1` by its adjugate, `J`, `Jdot qdot` as a vector, a 3x3
//!   Cholesky by hand), instead of the generic model's separate FK, constraint and full
//!   `Jdot` matrix. It equals [`DeltaModel::forward_dynamics`] to rounding (unit test).
//! - Encoder: `q_meas = round((q + n) / delta) delta`, `delta = 2 pi / 2^bits` (bits = 0: no
//!   quantisation), with `n` white Gaussian noise of `noise_std_rad` from a ChaCha8 generator
//!   seeded with `noise_seed`. The noise of cycle k is drawn once, when cycle k begins, so
//!   [`Plant::measure`] is a pure function of the state and runs are deterministic.
//!
//! Nothing allocates after [`Plant::new`].

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use thiserror::Error;

use nalgebra::Matrix3;

use crate::config::{PlantConfig, ScenarioKind, StackConfig};
use crate::dynamics::DeltaModel;
use crate::kinematics::{DeltaKinematics, KinematicsError};
use crate::params::{GRAVITY_MPS2, RobotParams, THETA_I_ARM, THETA_M_REQ, THETA_M_TP};
use crate::trajectory::TrajectoryError;

/// Velocity scale of the `tanh` smoothing of Coulomb friction, rad/s.
pub const COULOMB_SMOOTHING_RADPS: f64 = 0.01;

/// Why the plant cannot be built or stepped.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum PlantError {
    /// The state left the workspace or reached a singular configuration.
    #[error("the robot left its workspace: {0}")]
    Kinematics(#[from] KinematicsError),
    /// The start point is not on a feasible reference.
    #[error("reference trajectory: {0}")]
    Trajectory(#[from] TrajectoryError),
    /// The run's motion cannot be built (the robot starts at its start).
    #[error("the run's motion: {0}")]
    Motion(#[from] crate::motion::MotionError),
    /// A torque given to the plant was NaN or infinite.
    #[error("non-finite torque given to the plant")]
    NonFiniteTorque,
    /// The integration produced a non-finite state (it is not kept).
    #[error("the integration produced a non-finite state")]
    NonFiniteState,
    /// The step length is not a finite positive number.
    #[error("invalid step length")]
    InvalidStep,
    /// A configuration value the plant needs is invalid.
    #[error("invalid plant configuration: {0}")]
    InvalidConfig(&'static str),
    /// The true robot's forward dynamics cannot be evaluated at a state the integration
    /// reached (a singular or non-assemblable configuration, which the joint stops should
    /// prevent); the state is not kept.
    #[error("the plant's forward dynamics failed during integration: {0}")]
    ForwardDynamics(KinematicsError),
}

/// Relative singularity thresholds of the fast evaluation, the same as the kinematics'
/// (`|b_i| / (|d_i| L)` and `|det A| / (|d_1| |d_2| |d_3|)`).
const SINGULAR_TOL: f64 = 1e-9;
/// FK: `sin^2` of the angle between two sides of the triangle of sphere centres below which
/// they count as collinear (as in the kinematics).
const COLLINEAR_SIN2_TOL: f64 = 1e-18;

/// The true robot's right-hand side `q_ddot = M^-1 (tau - tau_f + tau_stop - C q_dot - G)`
/// (paper eq. 23 with the true parameters), evaluated with one kinematic state per call.
///
/// Same model and conventions as [`DeltaModel`] and [`DeltaKinematics`] (see their module
/// docs for `c_i`, `d_i`, `A`, `B`); what is shared here:
/// - one `sin_cos` per joint gives `c_i`, `c_i'` and `c_i'' = -(c_i - rho u_i)`;
/// - `A^-1 = [d_2 x d_3 | d_3 x d_1 | d_1 x d_2] / det A` (adjugate), `J = -A^-1 B`;
/// - only the vector `Jdot q_dot` is needed: `Jdot q_dot = -A^-1 v` with
///   `v_i = |Xdot - c_i' qdot_i|^2 - (d_i . c_i'') qdot_i^2` (`Adot Xdot + Bdot qdot`);
/// - `C q_dot + G = m_tp J^T (Jdot q_dot + g e_z) + g m_req cos(q)`;
/// - `M = I_arm 1 + m_tp J^T J` is factorised by a hand-written 3x3 Cholesky.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TrueDynamics {
    rear_arm_length_m: f64,
    forearm_length_m: f64,
    rho_m: f64,
    u: [Vector3<f64>; 3],
    theta: Vector3<f64>,
    viscous_nms_per_rad: f64,
    coulomb_nm: f64,
    q_min_rad: f64,
    q_max_rad: f64,
    stop_stiffness_nm_per_rad: f64,
    stop_damping_nms_per_rad: f64,
}

impl TrueDynamics {
    fn new(robot: &RobotParams, p: &PlantConfig, theta: Vector3<f64>) -> Self {
        Self {
            rear_arm_length_m: robot.rear_arm_length_m,
            forearm_length_m: robot.forearm_length_m,
            rho_m: robot.rho_m(),
            u: [robot.arm_axis(0), robot.arm_axis(1), robot.arm_axis(2)],
            theta,
            viscous_nms_per_rad: p.viscous_friction_nms_per_rad,
            coulomb_nm: p.coulomb_friction_nm,
            q_min_rad: p.q_min_rad,
            q_max_rad: p.q_max_rad,
            stop_stiffness_nm_per_rad: p.stop_stiffness_nm_per_rad,
            stop_damping_nms_per_rad: p.stop_damping_nms_per_rad,
        }
    }

    /// Actuator friction `b q_dot + F_c tanh(q_dot / v_s)`, N m.
    fn friction_nm(&self, qd: f64) -> f64 {
        self.viscous_nms_per_rad * qd + self.coulomb_nm * (qd / COULOMB_SMOOTHING_RADPS).tanh()
    }

    /// The stops' torque on one joint, N m: a spring-damper beyond a stop that only pushes.
    fn stop_nm(&self, q: f64, qd: f64) -> f64 {
        let (k, c) = (
            self.stop_stiffness_nm_per_rad,
            self.stop_damping_nms_per_rad,
        );
        if k <= 0.0 {
            0.0
        } else if q < self.q_min_rad {
            (k * (self.q_min_rad - q) - c * qd).max(0.0)
        } else if q > self.q_max_rad {
            (-k * (q - self.q_max_rad) - c * qd).min(0.0)
        } else {
            0.0
        }
    }

    /// The joint acceleration under the (already saturated) motor torque `tau`, rad/s^2.
    fn accel(
        &self,
        q: &Vector3<f64>,
        qd: &Vector3<f64>,
        tau: &Vector3<f64>,
    ) -> Result<Vector3<f64>, KinematicsError> {
        if q.iter().chain(qd.iter()).any(|v| !v.is_finite()) {
            return Err(KinematicsError::NonFinite);
        }
        let (l_rear, rho) = (self.rear_arm_length_m, self.rho_m);
        let mut c = [Vector3::zeros(); 3];
        let mut dc = [Vector3::zeros(); 3];
        let mut ddc = [Vector3::zeros(); 3];
        let mut cos_q = Vector3::zeros();
        for i in 0..3 {
            let (sn, cs) = q[i].sin_cos();
            let radial = self.u[i] * (l_rear * cs);
            let vertical = Vector3::new(0.0, 0.0, l_rear * sn);
            c[i] = self.u[i] * rho + radial + vertical;
            dc[i] = self.u[i] * (-l_rear * sn) + Vector3::new(0.0, 0.0, l_rear * cs);
            ddc[i] = -(radial + vertical);
            cos_q[i] = cs;
        }
        // FK (as DeltaKinematics::forward).
        let a = c[1] - c[0];
        let b = c[2] - c[0];
        let n = a.cross(&b);
        let (n2, a2, b2) = (n.norm_squared(), a.norm_squared(), b.norm_squared());
        if !gt(n2, COLLINEAR_SIN2_TOL * a2 * b2) {
            return Err(KinematicsError::Singular);
        }
        let offset = (b.cross(&n) * a2 + n.cross(&a) * b2) / (2.0 * n2);
        let h2 = self.forearm_length_m * self.forearm_length_m - offset.norm_squared();
        if !ge(h2, 0.0) {
            return Err(KinematicsError::Singular);
        }
        let n_len = n2.sqrt();
        let n_up = if n.z < 0.0 { -n } else { n };
        let x = c[0] + offset - n_up * (h2.sqrt() / n_len);
        // Constraint: d_i, b_i, A^-1.
        let d = [x - c[0], x - c[1], x - c[2]];
        let mut bdiag = Vector3::zeros();
        for i in 0..3 {
            bdiag[i] = -d[i].dot(&dc[i]);
            // |b_i| > tol |d_i| L, compared squared (no square root).
            let lim2 = SINGULAR_TOL * SINGULAR_TOL * d[i].norm_squared() * l_rear * l_rear;
            if !gt(bdiag[i] * bdiag[i], lim2) {
                return Err(KinematicsError::Singular);
            }
        }
        let cof = [d[1].cross(&d[2]), d[2].cross(&d[0]), d[0].cross(&d[1])];
        let det = d[0].dot(&cof[0]);
        let scale2 = d[0].norm_squared() * d[1].norm_squared() * d[2].norm_squared();
        if !gt(det * det, SINGULAR_TOL * SINGULAR_TOL * scale2) {
            return Err(KinematicsError::Singular);
        }
        let inv_det = 1.0 / det;
        // A^-1 has the columns cof_i / det; J = -A^-1 diag(b).
        let j = Matrix3::from_columns(&[
            cof[0] * (-bdiag[0] * inv_det),
            cof[1] * (-bdiag[1] * inv_det),
            cof[2] * (-bdiag[2] * inv_det),
        ]);
        let xd = j * qd;
        let mut v = Vector3::zeros();
        for i in 0..3 {
            let w = xd - dc[i] * qd[i];
            v[i] = w.norm_squared() - d[i].dot(&ddc[i]) * qd[i] * qd[i];
        }
        // Jdot qdot = -A^-1 v.
        let jdot_qd = -(cof[0] * v[0] + cof[1] * v[1] + cof[2] * v[2]) * inv_det;
        let (i_arm, m_tp, m_req) = (
            self.theta[THETA_I_ARM],
            self.theta[THETA_M_TP],
            self.theta[THETA_M_REQ],
        );
        let plate = jdot_qd + Vector3::new(0.0, 0.0, GRAVITY_MPS2);
        let mut rhs = tau - j.tr_mul(&plate) * m_tp - cos_q * (GRAVITY_MPS2 * m_req);
        for i in 0..3 {
            rhs[i] += self.stop_nm(q[i], qd[i]) - self.friction_nm(qd[i]);
        }
        let m = j.tr_mul(&j) * m_tp + Matrix3::identity() * i_arm;
        let qdd = solve_spd3(&m, &rhs).ok_or(KinematicsError::Singular)?;
        if qdd.iter().all(|v| v.is_finite()) {
            Ok(qdd)
        } else {
            Err(KinematicsError::NonFinite)
        }
    }
}

/// `x > y`; false if either is NaN (so `!gt` also catches NaN).
fn gt(x: f64, y: f64) -> bool {
    x.partial_cmp(&y) == Some(std::cmp::Ordering::Greater)
}

/// `x >= y`; false if either is NaN.
fn ge(x: f64, y: f64) -> bool {
    matches!(
        x.partial_cmp(&y),
        Some(std::cmp::Ordering::Greater | std::cmp::Ordering::Equal)
    )
}

/// Solves `m x = r` for a symmetric positive definite 3x3 `m` by Cholesky (`m = L L^T`);
/// `None` if `m` is not positive definite.
fn solve_spd3(m: &Matrix3<f64>, r: &Vector3<f64>) -> Option<Vector3<f64>> {
    let l00 = m[(0, 0)];
    if !gt(l00, 0.0) {
        return None;
    }
    let l00 = l00.sqrt();
    let l10 = m[(1, 0)] / l00;
    let l20 = m[(2, 0)] / l00;
    let d1 = m[(1, 1)] - l10 * l10;
    if !gt(d1, 0.0) {
        return None;
    }
    let l11 = d1.sqrt();
    let l21 = (m[(2, 1)] - l20 * l10) / l11;
    let d2 = m[(2, 2)] - l20 * l20 - l21 * l21;
    if !gt(d2, 0.0) {
        return None;
    }
    let l22 = d2.sqrt();
    // L y = r, then L^T x = y.
    let y0 = r[0] / l00;
    let y1 = (r[1] - l10 * y0) / l11;
    let y2 = (r[2] - l20 * y0 - l21 * y1) / l22;
    let x2 = y2 / l22;
    let x1 = (y1 - l21 * x2) / l11;
    let x0 = (y0 - l10 * x1 - l20 * x2) / l00;
    Some(Vector3::new(x0, x1, x2))
}

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct Plant {
    robot: RobotParams,
    kin: DeltaKinematics,
    model: DeltaModel,
    dynamics: TrueDynamics,
    /// True parameters without any payload step.
    theta_base: Vector3<f64>,
    q_rad: Vector3<f64>,
    qd_radps: Vector3<f64>,
    tau_applied_nm: Vector3<f64>,
    saturated: bool,
    cycle: u64,
    period_s: f64,
    substeps: u32,
    actuator_limit_nm: f64,
    quantum_rad: Option<f64>,
    noise_std_rad: f64,
    rng: ChaCha8Rng,
    noise_rad: Vector3<f64>,
    payload_kg: f64,
    /// The payload's changes, `(cycles after the task's start, payload on the plate from then
    /// on, kg)`, in order: the motion's (pick-and-place picks and places its part) and the
    /// `payload-step` scenario's step. The controller is not told.
    payload_events: Vec<(u64, f64)>,
    /// The next of them to come.
    next_payload_event: usize,
    /// The task's first cycle, once known (the paper's protocol: 0).
    k_task: Option<u64>,
}

impl Plant {
    /// The plant of `cfg`, at rest at `plant.initial_q_rad`, or else at the trajectory's start
    /// point plus `plant.initial_offset_m`.
    pub fn new(cfg: &StackConfig) -> Result<Self, PlantError> {
        let p = &cfg.plant;
        let period_s = cfg.period_s();
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(PlantError::InvalidConfig("run.period_ns"));
        }
        if p.substeps == 0 {
            return Err(PlantError::InvalidConfig("plant.substeps"));
        }
        if !(p.actuator_limit_nm.is_finite() && p.actuator_limit_nm > 0.0) {
            return Err(PlantError::InvalidConfig("plant.actuator_limit_nm"));
        }
        if !(p.noise_std_rad.is_finite() && p.noise_std_rad >= 0.0) {
            return Err(PlantError::InvalidConfig("plant.noise_std_rad"));
        }
        if p.encoder_bits > 52 {
            return Err(PlantError::InvalidConfig("plant.encoder_bits"));
        }
        if !(p.q_min_rad.is_finite() && p.q_max_rad.is_finite() && p.q_min_rad < p.q_max_rad) {
            return Err(PlantError::InvalidConfig(
                "plant.q_min_rad / plant.q_max_rad",
            ));
        }
        if !(p.stop_stiffness_nm_per_rad.is_finite()
            && p.stop_stiffness_nm_per_rad >= 0.0
            && p.stop_damping_nms_per_rad.is_finite()
            && p.stop_damping_nms_per_rad >= 0.0)
        {
            return Err(PlantError::InvalidConfig(
                "plant.stop_stiffness_nm_per_rad / plant.stop_damping_nms_per_rad",
            ));
        }
        let robot = cfg.robot;
        let nominal = robot.theta();
        let theta_base = Vector3::new(
            nominal[0] * p.i_arm_scale,
            nominal[1],
            nominal[2] * p.m_req_scale,
        );
        let payload_kg = p.payload_kg;
        let theta = Self::theta_with(&theta_base, payload_kg);
        let model = DeltaModel::with_theta(&robot, theta);
        let dynamics = TrueDynamics::new(&robot, p, theta);
        let kin = DeltaKinematics::new(&robot);
        let motion = crate::motion::of_run(cfg)?;
        let q_rad = match p.initial_q_rad {
            Some(q) => {
                let q = Vector3::from(q);
                kin.forward(&q)?;
                q
            }
            None => {
                let x0 = motion.cartesian(0.0).x_m + Vector3::from(p.initial_offset_m);
                kin.inverse(&x0)?
            }
        };
        if q_rad.iter().any(|q| *q < p.q_min_rad || *q > p.q_max_rad) {
            return Err(PlantError::InvalidConfig(
                "the start point is outside the joint stops plant.q_min_rad / plant.q_max_rad",
            ));
        }
        let payload_events = Self::payload_events(cfg, &motion, payload_kg);
        let quantum_rad =
            (p.encoder_bits > 0).then(|| std::f64::consts::TAU / 2f64.powi(p.encoder_bits as i32));
        let mut sut = Self {
            robot,
            kin,
            model,
            dynamics,
            theta_base,
            q_rad,
            qd_radps: Vector3::zeros(),
            tau_applied_nm: Vector3::zeros(),
            saturated: false,
            cycle: 0,
            period_s,
            substeps: p.substeps,
            actuator_limit_nm: p.actuator_limit_nm,
            quantum_rad,
            noise_std_rad: p.noise_std_rad,
            rng: ChaCha8Rng::seed_from_u64(p.noise_seed),
            noise_rad: Vector3::zeros(),
            payload_kg,
            payload_events,
            next_payload_event: 0,
            k_task: None,
        };
        sut.draw_noise();
        // With the run's phases the task starts when the robot has settled
        // ([`Plant::set_task_start`]); the paper's protocol starts it at cycle 0.
        if !cfg.run.phases {
            sut.set_task_start(0);
        }
        Ok(sut)
    }

    /// The payload's changes of a run of `cfg` with `motion` (`base_kg` on the plate from the
    /// start), in cycles after the task's start: the motion's events (a part picked, a part
    /// placed: the payload on the plate is then `base_kg` plus the part), then the
    /// `payload-step` scenario's step (`trajectory.payload_step_kg` added
    /// `payload_step_at_fraction` of the task in).
    fn payload_events(
        cfg: &StackConfig,
        motion: &crate::motion::Motion,
        base_kg: f64,
    ) -> Vec<(u64, f64)> {
        let period_s = cfg.period_s();
        let mut events: Vec<(u64, f64)> = motion
            .payload_events()
            .iter()
            .map(|e| ((e.t_s / period_s).round() as u64, base_kg + e.payload_kg))
            .collect();
        if cfg.run.scenario == ScenarioKind::PayloadStep {
            let at = (cfg.trajectory.payload_step_at_fraction * cfg.cycles() as f64).round() as u64;
            events.push((at, base_kg + cfg.trajectory.payload_step_kg));
        }
        events.sort_by_key(|e| e.0);
        events
    }

    /// The task starts at cycle `k_task` (the run's phases): the payload's changes count from
    /// it (the `payload-step` scenario's step, a pick-and-place cycle's parts). Once.
    pub fn set_task_start(&mut self, k_task: u64) {
        if self.k_task.is_none() {
            self.k_task = Some(k_task);
            self.apply_payload_events();
        }
    }

    /// The payload's changes due by the current cycle take effect.
    fn apply_payload_events(&mut self) {
        let Some(k_task) = self.k_task else { return };
        while let Some(&(after, payload_kg)) = self.payload_events.get(self.next_payload_event) {
            if k_task + after > self.cycle {
                return;
            }
            self.next_payload_event += 1;
            self.set_payload(payload_kg);
        }
    }

    fn theta_with(theta_base: &Vector3<f64>, payload_kg: f64) -> Vector3<f64> {
        let mut t = *theta_base;
        t[THETA_M_TP] += payload_kg;
        t
    }

    fn set_payload(&mut self, payload_kg: f64) {
        self.payload_kg = payload_kg;
        let theta = Self::theta_with(&self.theta_base, payload_kg);
        self.model = DeltaModel::with_theta(&self.robot, theta);
        self.dynamics.theta = theta;
    }

    fn draw_noise(&mut self) {
        if self.noise_std_rad > 0.0 {
            for i in 0..3 {
                let n: f64 = StandardNormal.sample(&mut self.rng);
                self.noise_rad[i] = self.noise_std_rad * n;
            }
        }
    }

    /// The encoder reading of the current cycle: true angle plus this cycle's noise,
    /// quantised. Pure: calling it twice gives the same value.
    pub fn measure(&self) -> Vector3<f64> {
        let q = self.q_rad + self.noise_rad;
        match self.quantum_rad {
            Some(d) => q.map(|v| (v / d).round() * d),
            None => q,
        }
    }

    /// Joint acceleration of the true robot under the torque `tau` (already saturated).
    fn accel(
        &self,
        q: &Vector3<f64>,
        qd: &Vector3<f64>,
        tau: &Vector3<f64>,
    ) -> Result<Vector3<f64>, PlantError> {
        self.dynamics
            .accel(q, qd, tau)
            .map_err(PlantError::ForwardDynamics)
    }

    /// Integrates the true dynamics over `dt_s` with the torque `tau_nm` held constant
    /// (saturated per joint at the actuator limit), in `substeps` RK4 steps scaled to `dt_s`,
    /// friction and joint stops included. On error the state is unchanged; the error is
    /// [`PlantError::ForwardDynamics`] if a stage reached a state where the dynamics do not
    /// exist, never a NaN state.
    pub fn advance(&mut self, tau_nm: &Vector3<f64>, dt_s: f64) -> Result<(), PlantError> {
        if tau_nm.iter().any(|v| !v.is_finite()) {
            return Err(PlantError::NonFiniteTorque);
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(PlantError::InvalidStep);
        }
        let lim = self.actuator_limit_nm;
        let tau = tau_nm.map(|v| v.clamp(-lim, lim));
        self.saturated = tau_nm.iter().any(|v| v.abs() > lim);
        let h = dt_s / self.substeps as f64;
        let (mut q, mut qd) = (self.q_rad, self.qd_radps);
        for _ in 0..self.substeps {
            let a1 = self.accel(&q, &qd, &tau)?;
            let (q2, qd2) = (q + 0.5 * h * qd, qd + 0.5 * h * a1);
            let a2 = self.accel(&q2, &qd2, &tau)?;
            let (q3, qd3) = (q + 0.5 * h * qd2, qd + 0.5 * h * a2);
            let a3 = self.accel(&q3, &qd3, &tau)?;
            let (q4, qd4) = (q + h * qd3, qd + h * a3);
            let a4 = self.accel(&q4, &qd4, &tau)?;
            q += h / 6.0 * (qd + 2.0 * qd2 + 2.0 * qd3 + qd4);
            qd += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        }
        if q.iter().chain(qd.iter()).any(|v| !v.is_finite()) {
            return Err(PlantError::NonFiniteState);
        }
        // The new configuration must be assemblable (inside the workspace).
        self.kin.forward(&q)?;
        self.q_rad = q;
        self.qd_radps = qd;
        self.tau_applied_nm = tau;
        Ok(())
    }

    /// The holding brakes hold the joints where they are (actuators off, e.g. a drive not in
    /// Operation enabled): velocity and applied torque zero, angles unchanged.
    pub fn hold(&mut self) {
        self.qd_radps = Vector3::zeros();
        self.tau_applied_nm = Vector3::zeros();
        self.saturated = false;
    }

    /// Ends the current period: the cycle counter advances, scheduled events (the payload
    /// step) take effect, and the next cycle's measurement noise is drawn.
    pub fn end_period(&mut self) {
        self.cycle += 1;
        self.apply_payload_events();
        self.draw_noise();
    }

    /// One control period: [`Plant::advance`] over the period, then [`Plant::end_period`].
    pub fn step(&mut self, tau_nm: &Vector3<f64>) -> Result<(), PlantError> {
        self.advance(tau_nm, self.period_s)?;
        self.end_period();
        Ok(())
    }

    /// True joint angles, rad.
    pub fn q_rad(&self) -> Vector3<f64> {
        self.q_rad
    }

    /// True joint velocities, rad/s.
    pub fn qd_radps(&self) -> Vector3<f64> {
        self.qd_radps
    }

    /// The torque applied during the last advance (after saturation), N m.
    pub fn applied_torque_nm(&self) -> Vector3<f64> {
        self.tau_applied_nm
    }

    /// Whether the actuators saturated during the last advance.
    pub fn saturated(&self) -> bool {
        self.saturated
    }

    /// The current cycle index (number of completed periods).
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// The payload currently on the plate, kg.
    pub fn payload_kg(&self) -> f64 {
        self.payload_kg
    }

    /// The true parameters `[I_arm, m_tp (with payload), m_req]` now.
    pub fn theta_true(&self) -> Vector3<f64> {
        self.model.theta
    }

    /// Total mechanical energy (kinetic + potential) of the true robot, J.
    pub fn energy_j(&self) -> Result<f64, PlantError> {
        Ok(self.model.kinetic_energy(&self.q_rad, &self.qd_radps)?
            + self.model.potential_energy(&self.q_rad)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlantConfig;
    use crate::trajectory::Trajectory;

    fn cfg_without_losses() -> StackConfig {
        StackConfig {
            plant: PlantConfig {
                viscous_friction_nms_per_rad: 0.0,
                coulomb_friction_nm: 0.0,
                ..PlantConfig::default()
            },
            ..StackConfig::default()
        }
    }

    #[test]
    fn when_torque_is_zero_and_no_friction_expect_energy_conserved() {
        let mut sut = Plant::new(&cfg_without_losses()).unwrap();
        let e0 = sut.energy_j().unwrap();
        for _ in 0..100 {
            sut.step(&Vector3::zeros()).unwrap();
        }
        let e1 = sut.energy_j().unwrap();
        assert!(sut.qd_radps().norm() > 0.1, "the robot should be falling");
        assert!((e1 - e0).abs() < 1e-8 * (1.0 + e0.abs()), "{e0} -> {e1}");
    }

    #[test]
    fn when_friction_is_on_expect_energy_to_decrease() {
        let mut sut = Plant::new(&StackConfig::default()).unwrap();
        let e0 = sut.energy_j().unwrap();
        for _ in 0..100 {
            sut.step(&Vector3::zeros()).unwrap();
        }
        assert!(sut.energy_j().unwrap() < e0);
    }

    #[test]
    fn when_encoder_has_17_bits_expect_measurement_on_the_grid() {
        let sut = Plant::new(&StackConfig::default()).unwrap();
        let d = std::f64::consts::TAU / 131_072.0;
        let m = sut.measure();
        for i in 0..3 {
            assert!(((m[i] / d) - (m[i] / d).round()).abs() < 1e-6);
            assert!((m[i] - sut.q_rad()[i]).abs() <= 0.5 * d + 1e-15);
        }
    }

    #[test]
    fn when_seeded_noise_expect_the_same_sequence_twice() {
        let mut cfg = StackConfig::default();
        cfg.plant.noise_std_rad = 1e-4;
        let (mut a, mut b) = (Plant::new(&cfg).unwrap(), Plant::new(&cfg).unwrap());
        let tau = Vector3::new(0.5, 0.5, 0.5);
        for _ in 0..20 {
            assert_eq!(a.measure(), b.measure());
            assert_eq!(a.measure(), a.measure());
            a.step(&tau).unwrap();
            b.step(&tau).unwrap();
        }
        assert_ne!(a.measure(), a.q_rad());
    }

    #[test]
    fn when_torque_exceeds_the_actuator_limit_expect_it_saturated() {
        let mut sut = Plant::new(&StackConfig::default()).unwrap();
        sut.step(&Vector3::new(100.0, 0.0, -100.0)).unwrap();
        assert!(sut.saturated());
        assert_eq!(sut.applied_torque_nm(), Vector3::new(23.0, 0.0, -23.0));
    }

    #[test]
    fn when_torque_is_nan_expect_error_and_unchanged_state() {
        let mut sut = Plant::new(&StackConfig::default()).unwrap();
        let q = sut.q_rad();
        assert_eq!(
            sut.step(&Vector3::new(f64::NAN, 0.0, 0.0)),
            Err(PlantError::NonFiniteTorque)
        );
        assert_eq!(sut.q_rad(), q);
    }

    #[test]
    fn when_payload_step_scenario_expect_payload_added_at_the_fraction() {
        let mut cfg = StackConfig::default();
        cfg.run.scenario = ScenarioKind::PayloadStep;
        cfg.run.duration_s = 0.1;
        cfg.run.phases = false;
        let mut sut = Plant::new(&cfg).unwrap();
        let hold = crate::dynamics::DeltaModel::new(&cfg.robot);
        let before = sut.payload_kg();
        for k in 0..100u64 {
            let g = hold.gravity(&sut.q_rad()).unwrap();
            sut.step(&g).unwrap();
            if k + 1 < 50 {
                assert_eq!(sut.payload_kg(), before);
            }
        }
        assert!((sut.payload_kg() - before - cfg.trajectory.payload_step_kg).abs() < 1e-15);
    }

    #[test]
    fn when_the_task_starts_late_expect_the_payload_step_that_far_into_the_task() {
        let mut cfg = StackConfig::default();
        cfg.run.scenario = ScenarioKind::PayloadStep;
        cfg.run.duration_s = 0.1;
        let mut sut = Plant::new(&cfg).unwrap();
        let before = sut.payload_kg();
        for _ in 0..30 {
            sut.end_period(); // phases before the task: no step
        }
        assert_eq!(sut.payload_kg(), before);
        sut.set_task_start(30);
        for k in 30..90u64 {
            assert_eq!(sut.payload_kg() == before, k < 80, "cycle {k}");
            sut.end_period();
        }
        assert!((sut.payload_kg() - before - cfg.trajectory.payload_step_kg).abs() < 1e-15);
    }

    #[test]
    fn when_initial_q_is_set_expect_the_plant_at_rest_there() {
        let mut cfg = StackConfig::default();
        cfg.plant.initial_q_rad = Some([-0.3, -0.2, -0.1]);
        let sut = Plant::new(&cfg).unwrap();
        assert_eq!(sut.q_rad(), Vector3::new(-0.3, -0.2, -0.1));
        assert_eq!(sut.qd_radps(), Vector3::zeros());
    }

    #[test]
    fn when_nominal_scenario_expect_no_payload_step() {
        let mut sut = Plant::new(&StackConfig::default()).unwrap();
        let before = sut.payload_kg();
        for _ in 0..10 {
            sut.end_period();
        }
        assert_eq!(sut.payload_kg(), before);
    }

    #[test]
    fn when_fast_dynamics_compared_with_the_model_expect_equal_accelerations() {
        let cfg = StackConfig::default();
        let sut = Plant::new(&cfg).unwrap();
        let traj = Trajectory::new(&cfg.trajectory, ScenarioKind::HighSpeed, &cfg.robot).unwrap();
        for k in 0..50 {
            let r = traj.joint(0.037 * k as f64).unwrap();
            let qd = r.qd_radps + Vector3::new(0.3, -0.2, 0.1) * (k as f64 * 0.1).sin();
            let tau = Vector3::new(1.0, -2.0, 0.5) * (k as f64 * 0.3).cos();
            let fast = sut.dynamics.accel(&r.q_rad, &qd, &tau).unwrap();
            let friction = qd.map(|v| {
                cfg.plant.viscous_friction_nms_per_rad * v
                    + cfg.plant.coulomb_friction_nm * (v / COULOMB_SMOOTHING_RADPS).tanh()
            });
            let slow = sut
                .model
                .forward_dynamics(&r.q_rad, &qd, &(tau - friction))
                .unwrap();
            assert!(
                (fast - slow).norm() <= 1e-10 * (1.0 + slow.norm()),
                "{fast} vs {slow}"
            );
        }
    }

    fn torque_off_for(cfg: &StackConfig, seconds: f64) -> Result<Plant, PlantError> {
        let mut sut = Plant::new(cfg)?;
        let steps = (seconds / cfg.period_s()).round() as u64;
        for _ in 0..steps {
            sut.step(&Vector3::zeros())?;
        }
        Ok(sut)
    }

    fn assert_resting_on_the_stops(sut: &Plant, cfg: &StackConfig) {
        let (q, qd) = (sut.q_rad(), sut.qd_radps());
        assert!(q.iter().chain(qd.iter()).all(|v| v.is_finite()));
        // Gravity presses a joint about 1e-4 rad into its stop; allow 1e-2 rad.
        let slack = 1e-2;
        for i in 0..3 {
            assert!(
                q[i] >= cfg.plant.q_min_rad - slack && q[i] <= cfg.plant.q_max_rad + slack,
                "joint {i}: {} rad outside the stops",
                q[i]
            );
        }
        assert!(qd.norm() < 1e-3, "still moving: {qd}");
        assert!(sut.kin.forward(&q).is_ok());
    }

    #[test]
    fn when_torque_is_off_for_10_s_from_home_expect_rest_on_the_stops() {
        let mut cfg = StackConfig::default();
        cfg.plant.initial_offset_m = [0.0, 0.0, 0.0];
        // Start at home: the trajectory starts at A; shift the plate to the home point.
        let traj = Trajectory::new(&cfg.trajectory, cfg.run.scenario, &cfg.robot).unwrap();
        let home = Vector3::new(0.0, 0.0, cfg.robot.z_home_m);
        cfg.plant.initial_offset_m = (home - traj.cartesian(0.0).x_m).into();
        let sut = torque_off_for(&cfg, 10.0).unwrap();
        assert_resting_on_the_stops(&sut, &cfg);
        assert!(sut.q_rad().iter().all(|q| *q < cfg.plant.q_min_rad + 1e-2));
    }

    #[test]
    fn when_torque_is_off_for_10_s_from_a_trajectory_point_expect_rest_on_the_stops() {
        for scenario in [ScenarioKind::Nominal, ScenarioKind::HighSpeed] {
            let mut cfg = StackConfig::default();
            cfg.run.scenario = scenario;
            let sut = torque_off_for(&cfg, 10.0).unwrap();
            assert_resting_on_the_stops(&sut, &cfg);
        }
    }

    #[test]
    fn when_falling_with_full_torque_upward_expect_rest_on_the_upper_stops() {
        let cfg = StackConfig::default();
        let mut sut = Plant::new(&cfg).unwrap();
        for _ in 0..3000 {
            sut.step(&Vector3::repeat(2.0)).unwrap();
        }
        assert!(
            sut.q_rad()
                .iter()
                .all(|q| (q - cfg.plant.q_max_rad).abs() < 1e-2)
        );
        assert!(sut.qd_radps().norm() < 1e-3);
    }

    #[test]
    fn when_stops_are_disabled_and_torque_off_expect_a_clear_error_not_nan() {
        let mut cfg = StackConfig::default();
        cfg.plant.stop_stiffness_nm_per_rad = 0.0;
        let mut sut = Plant::new(&cfg).unwrap();
        let mut failed = None;
        for _ in 0..10_000 {
            let before = (sut.q_rad(), sut.qd_radps());
            if let Err(e) = sut.step(&Vector3::zeros()) {
                assert_eq!((sut.q_rad(), sut.qd_radps()), before, "state kept on error");
                failed = Some(e);
                break;
            }
            assert!(sut.q_rad().iter().all(|v| v.is_finite()));
        }
        let e = failed.expect("without stops the falling robot must reach a singularity");
        assert!(
            matches!(
                e,
                PlantError::ForwardDynamics(_) | PlantError::Kinematics(_)
            ),
            "{e}"
        );
    }
}
