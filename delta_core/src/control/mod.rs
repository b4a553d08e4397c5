//! The three control laws of the paper and the adapter both the controller process and the
//! in-process simulation call ([`ControllerCore`]).
//!
//! Conventions shared by every law (paper eq. 6-8, MODEL.md "Known pitfalls"):
//! - `e = qd - q`, `e_dot = qd_dot - q_dot_hat`, `s = e_dot + lambda e` (eq. 7), with one
//!   velocity estimate `q_dot_hat` ([`VelocityEstimator`]) and one `lambda` for all laws.
//! - Because the error is `qd - q`, the super-twisting terms are *added*
//!   (`w_dot = +K3 sign(s)`); eq. 5's minus signs are written for the state, not the error.
//! - `sign(0) = 0`.
//! - Integral states (`w`, `Theta_hat`) use explicit (forward) Euler with the period `dt`:
//!   the torque of cycle k uses the state before the update of cycle k, then the state is
//!   advanced with `s_k`.
//! - No law saturates anything: limits live in the gate (`crate::gate`).
//!
//! Laws: [`StSmc`] (eq. 10), [`FfStSmc`] (eq. 12-13), [`AffStSmc`] (eq. 15-16), selected by the
//! enum [`ControlLaw`] (no trait objects, no allocation).

mod aff_st_smc;
mod core;
mod ff_st_smc;
mod st_smc;
mod velocity;

pub use self::aff_st_smc::AffStSmc;
pub use self::core::{ControllerCore, ControllerStep};
pub use self::ff_st_smc::FfStSmc;
pub use self::st_smc::{StSmc, perturbation_lipschitz, rule_gains};
pub use self::velocity::VelocityEstimator;

use nalgebra::Vector3;
use thiserror::Error;

use crate::config::{ControlConfig, ControllerKind};
use crate::dynamics::DeltaModel;
use crate::kinematics::KinematicsError;
use crate::phases::PhaseError;
use crate::trajectory::{JointRef, TrajectoryError};

/// Why a control step (or the construction of a controller) failed. No step ever returns NaN.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ControlError {
    /// The measured angles contain NaN or an infinity.
    #[error("non-finite joint measurement")]
    NonFiniteMeasurement,
    /// The measured configuration has no forward kinematics, or the model cannot be
    /// evaluated there.
    #[error("model evaluation failed: {0}")]
    Kinematics(#[from] KinematicsError),
    /// The reference cannot be built or evaluated.
    #[error("reference trajectory: {0}")]
    Trajectory(#[from] TrajectoryError),
    /// The run's motion cannot be built.
    #[error("the run's motion: {0}")]
    Motion(#[from] crate::motion::MotionError),
    /// Cycle indices must increase from one step to the next.
    #[error("cycle {k} does not follow cycle {last}")]
    OutOfOrder {
        /// The cycle index given.
        k: u64,
        /// The previous cycle index.
        last: u64,
    },
    /// The law produced a non-finite torque (a state blew up); the state is left as it was.
    #[error("the control law produced a non-finite torque")]
    NonFiniteOutput,
    /// A configuration value the controller needs is invalid.
    #[error("invalid control configuration: {0}")]
    InvalidConfig(&'static str),
    /// The run's phases: the start is refused, or a phase's reference failed.
    #[error("run phases: {0}")]
    Phase(#[from] PhaseError),
}

/// What a law needs at one cycle: the measurement, the reference and the shared error terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawInput {
    /// Measured angles, rad.
    pub q_meas_rad: Vector3<f64>,
    /// The reference at the sample time.
    pub reference: JointRef,
    /// `e = qd - q`, rad.
    pub e_rad: Vector3<f64>,
    /// `e_dot = qd_dot - q_dot_hat`, rad/s.
    pub e_dot_radps: Vector3<f64>,
    /// `s = e_dot + lambda e`, rad/s.
    pub s_radps: Vector3<f64>,
    /// `lambda`, 1/s.
    pub lambda_per_s: f64,
    /// Integration step of the law's integral states, s: the period, or after a gap of `n`
    /// periods `min(n, control.max_integration_step_periods)` periods ([`ControllerCore::step`]).
    pub dt_s: f64,
    /// The adaptive law updates its estimate in this cycle (the run's task phase; always in
    /// the paper's protocol). The other laws ignore it.
    pub adapt: bool,
}

/// What a law returns at one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    /// The commanded torque, N m (unsaturated).
    pub tau_nm: Vector3<f64>,
    /// The integral term `w` *before* this cycle's update (N m for the feedforward laws;
    /// for ST-SMC the acceleration `k2 int sign(s)`, rad/s^2).
    pub w: Vector3<f64>,
    /// The parameter vector `[I_arm, m_tp, m_req]` the law used this cycle.
    pub theta_hat: Vector3<f64>,
}

/// The selected control law and its state.
#[derive(Debug, Clone, PartialEq)]
#[expect(
    clippy::large_enum_variant,
    reason = "one law lives in the controller for the whole run; 300 bytes inline beat a pointer chase per cycle"
)]
pub enum ControlLaw {
    /// Standard ST-SMC, eq. 10.
    StSmc(StSmc),
    /// Feedforward ST-SMC, eq. 12-13.
    FfStSmc(FfStSmc),
    /// Adaptive feedforward ST-SMC, eq. 15-16.
    AffStSmc(AffStSmc),
}

impl ControlLaw {
    /// The law of `kind` with the gains of `cfg`; `theta_nominal` is the controller's model.
    pub fn new(kind: ControllerKind, cfg: &ControlConfig, theta_nominal: &Vector3<f64>) -> Self {
        match kind {
            ControllerKind::StSmc => Self::StSmc(StSmc::new(&cfg.st_smc)),
            ControllerKind::FfStSmc => Self::FfStSmc(FfStSmc::new(&cfg.ff_st_smc)),
            ControllerKind::AffStSmc => {
                Self::AffStSmc(AffStSmc::new(&cfg.aff_st_smc, theta_nominal))
            }
        }
    }

    /// Which law this is.
    pub fn kind(&self) -> ControllerKind {
        match self {
            Self::StSmc(_) => ControllerKind::StSmc,
            Self::FfStSmc(_) => ControllerKind::FfStSmc,
            Self::AffStSmc(_) => ControllerKind::AffStSmc,
        }
    }

    /// One cycle of the law; `model` is the controller's nominal model.
    pub fn step(
        &mut self,
        model: &DeltaModel,
        input: &LawInput,
    ) -> Result<LawOutput, ControlError> {
        match self {
            Self::StSmc(l) => l.step(model, input),
            Self::FfStSmc(l) => l.step(model, input),
            Self::AffStSmc(l) => l.step(model, input),
        }
    }
}

/// Checks that every component is finite.
pub(crate) fn all_finite(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}
