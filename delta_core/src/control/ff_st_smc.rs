//! Feedforward super-twisting SMC (paper eq. 12-13):
//! `tau = M(qd) qd_ddot + C(qd, qd_dot) qd_dot + G(qd) + K1 s + K2 |s|^(1/2) sign(s) + w`,
//! `w_dot = K3 sign(s)`. The feedforward is evaluated on the *reference* with the nominal
//! parameters, as `Y(qd, qd_dot, qd_ddot) Theta_nominal` (eq. 14; identical to the sum).

use nalgebra::Vector3;

use super::velocity::{sign_v, sqrt_sign};
use super::{ControlError, LawInput, LawOutput, all_finite};
use crate::config::FfStSmcGains;
use crate::dynamics::DeltaModel;

/// The feedback part shared by FF-ST-SMC and AFF-ST-SMC: `K1 s + K2 |s|^(1/2) sign(s) + w`,
/// with `w_dot = K3 sign(s)` (explicit Euler).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SuperTwistingFeedback {
    pub(crate) gains: FfStSmcGains,
    /// `w`, N m.
    pub(crate) w_nm: Vector3<f64>,
}

impl SuperTwistingFeedback {
    pub(crate) fn new(gains: &FfStSmcGains) -> Self {
        Self {
            gains: *gains,
            w_nm: Vector3::zeros(),
        }
    }

    /// The feedback torque with the current `w`, N m.
    pub(crate) fn torque(&self, s: &Vector3<f64>) -> Vector3<f64> {
        self.gains.k1 * s + self.gains.k2 * sqrt_sign(s) + self.w_nm
    }

    /// Advances `w` by one step.
    pub(crate) fn advance(&mut self, s: &Vector3<f64>, dt_s: f64) {
        self.w_nm += self.gains.k3 * dt_s * sign_v(s);
    }
}

/// State and gains of the FF-ST-SMC.
#[derive(Debug, Clone, PartialEq)]
pub struct FfStSmc {
    fb: SuperTwistingFeedback,
}

impl FfStSmc {
    /// A fresh law (`w = 0`).
    pub fn new(gains: &FfStSmcGains) -> Self {
        Self {
            fb: SuperTwistingFeedback::new(gains),
        }
    }

    /// One cycle (see the module's equation).
    pub fn step(&mut self, model: &DeltaModel, inp: &LawInput) -> Result<LawOutput, ControlError> {
        let r = &inp.reference;
        let y = model.regressor(&r.q_rad, &r.qd_radps, &r.qdd_radps2)?;
        let tau_nm = y * model.theta + self.fb.torque(&inp.s_radps);
        if !all_finite(&tau_nm) {
            return Err(ControlError::NonFiniteOutput);
        }
        let w = self.fb.w_nm;
        self.fb.advance(&inp.s_radps, inp.dt_s);
        Ok(LawOutput {
            tau_nm,
            w,
            theta_hat: model.theta,
        })
    }
}
