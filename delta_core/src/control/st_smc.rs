//! Standard super-twisting SMC (paper eq. 10):
//! `tau = M(q) (r_ddot + k1 |s|^(1/2) sign(s) + k2 int_0^t sign(s))`,
//! `r_ddot = qd_ddot + lambda e_dot` (the derivative of eq. 8's `r_dot`).
//!
//! `M(q)` is the nominal model's mass matrix at the *measured* angles; there is no
//! Coriolis or gravity compensation (that is what eq. 11 and the feedforward laws add), so the
//! super-twisting terms must reject `M^-1 (C q_dot + G)` on their own. `k1`, `k2` are
//! accelerations (MODEL.md's pitfall: Table II's printed "K2, K3" for this law are far too
//! small in SI units); see [`crate::config::StSmcGains`] for the rule that sets the defaults.

use nalgebra::Vector3;

use super::velocity::{sign_v, sqrt_sign};
use super::{ControlError, LawInput, LawOutput, all_finite};
use crate::config::StSmcGains;
use crate::dynamics::DeltaModel;

/// State and gains of the standard ST-SMC.
#[derive(Debug, Clone, PartialEq)]
pub struct StSmc {
    gains: StSmcGains,
    /// `k2 int sign(s)`, rad/s^2.
    integral_radps2: Vector3<f64>,
}

impl StSmc {
    /// A fresh law (integral at zero).
    pub fn new(gains: &StSmcGains) -> Self {
        Self {
            gains: *gains,
            integral_radps2: Vector3::zeros(),
        }
    }

    /// One cycle (see the module's equation).
    pub fn step(&mut self, model: &DeltaModel, inp: &LawInput) -> Result<LawOutput, ControlError> {
        let m = model.mass_matrix(&inp.q_meas_rad)?;
        let r_ddot = inp.reference.qdd_radps2 + inp.lambda_per_s * inp.e_dot_radps;
        let st = self.gains.k1 * sqrt_sign(&inp.s_radps) + self.integral_radps2;
        let tau_nm = m * (r_ddot + st);
        if !all_finite(&tau_nm) {
            return Err(ControlError::NonFiniteOutput);
        }
        let w = self.integral_radps2;
        self.integral_radps2 += self.gains.k2 * inp.dt_s * sign_v(&inp.s_radps);
        Ok(LawOutput {
            tau_nm,
            w,
            theta_hat: model.theta,
        })
    }
}

/// The fair-baseline rule for the ST-SMC gains (docs/CONTROL_STUDY.md).
///
/// Eq. 10 leaves `s_dot = -k1 |s|^(1/2) sign(s) - k2 int sign(s) + F`, with the uncompensated
/// perturbation `F = M^-1(q) (C(q, q_dot) q_dot + G(q))` (plus the model error). The
/// super-twisting algorithm needs `k2 > L`, `L` a bound of `|dF/dt|`, and the classic choice
/// (Levant 1998; Moreno and Osorio 2012) is `k1 = 1.5 sqrt(L)`, `k2 = 1.1 L`. `L` is
/// computed here from the *nominal* model along the *reference* of the scenario (one full
/// pick-and-place cycle, sampled at the control period), so the rule needs no knowledge of the
/// plant and no tuning on it; `margin` multiplies `L` (1 for the plain rule).
pub fn rule_gains(lipschitz_radps3: f64, margin: f64) -> StSmcGains {
    let l = lipschitz_radps3 * margin;
    StSmcGains {
        k1: 1.5 * l.sqrt(),
        k2: 1.1 * l,
    }
}

/// `max_t |dF/dt|` over one cycle of `trajectory`, `F = M^-1(qd) (C(qd, qd_dot) qd_dot +
/// G(qd))` of `model`, by finite differences at `dt_s`, rad/s^3 (see [`rule_gains`]).
pub fn perturbation_lipschitz(
    model: &DeltaModel,
    trajectory: &crate::trajectory::Trajectory,
    dt_s: f64,
) -> Result<f64, ControlError> {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return Err(ControlError::InvalidConfig("dt_s"));
    }
    let n = (2.0 * trajectory.half_period_s() / dt_s).ceil() as u64;
    let f = |k: u64| -> Result<Vector3<f64>, ControlError> {
        let r = trajectory.joint(k as f64 * dt_s)?;
        let m = model.mass_matrix(&r.q_rad)?;
        let rhs = model.coriolis_qd(&r.q_rad, &r.qd_radps)? + model.gravity(&r.q_rad)?;
        let chol = m.cholesky().ok_or(ControlError::Kinematics(
            crate::kinematics::KinematicsError::Singular,
        ))?;
        Ok(chol.solve(&rhs))
    };
    let mut prev = f(0)?;
    let mut peak: f64 = 0.0;
    for k in 1..=n {
        let next = f(k)?;
        peak = peak.max(((next - prev) / dt_s).amax());
        prev = next;
    }
    Ok(peak)
}
