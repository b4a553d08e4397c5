//! Adaptive feedforward super-twisting SMC (paper eq. 15-16):
//! `tau = Y(qd, qd_dot, qd_ddot) Theta_hat + K1 s + K2 |s|^(1/2) sign(s) + w`,
//! `w_dot = K3 sign(s)`, `Theta_hat_dot = Xi Y^T(qd, qd_dot, qd_ddot) s`.
//!
//! Additions to the paper, both configurable and documented in
//! [`crate::config::AffStSmcConfig`]:
//! - which parameters adapt: only `m_tp` (the paper) or all of `[I_arm, m_tp, m_req]` with
//!   per-parameter gains (`Xi = diag(xi)`); the others stay at their nominal values;
//! - projection: after each explicit-Euler step the estimate is clamped to
//!   `[theta_min, theta_max]` (the discrete form of the projection operator);
//! - optional leakage (sigma-modification):
//!   `Theta_hat_dot = Xi Y^T s - sigma (Theta_hat - Theta_nominal)`.

use nalgebra::Vector3;

use super::ff_st_smc::SuperTwistingFeedback;
use super::{ControlError, LawInput, LawOutput, all_finite};
use crate::config::{AdaptMode, AffStSmcConfig};
use crate::dynamics::DeltaModel;
use crate::params::THETA_M_TP;

/// State and gains of the AFF-ST-SMC.
#[derive(Debug, Clone, PartialEq)]
pub struct AffStSmc {
    cfg: AffStSmcConfig,
    fb: SuperTwistingFeedback,
    theta_nominal: Vector3<f64>,
    theta_hat: Vector3<f64>,
    /// `Xi` on the diagonal, zero for the parameters that do not adapt.
    xi: Vector3<f64>,
    theta_min: Vector3<f64>,
    theta_max: Vector3<f64>,
}

impl AffStSmc {
    /// A fresh law: `w = 0`, `Theta_hat` = nominal, with `m_tp` replaced by
    /// `m_tp_initial_kg` if it is set (then projected into the bounds).
    pub fn new(cfg: &AffStSmcConfig, theta_nominal: &Vector3<f64>) -> Self {
        let xi = match cfg.adapt {
            AdaptMode::MTp => {
                let mut xi = Vector3::zeros();
                xi[THETA_M_TP] = cfg.xi[THETA_M_TP];
                xi
            }
            AdaptMode::All => Vector3::from(cfg.xi),
        };
        let theta_min = Vector3::from(cfg.theta_min);
        let theta_max = Vector3::from(cfg.theta_max);
        let mut theta_hat = *theta_nominal;
        theta_hat[THETA_M_TP] = cfg.m_tp_initial_kg.unwrap_or(theta_nominal[THETA_M_TP]);
        let theta_hat = project(&theta_hat, &theta_min, &theta_max);
        Self {
            cfg: *cfg,
            fb: SuperTwistingFeedback::new(&cfg.gains),
            theta_nominal: *theta_nominal,
            theta_hat,
            xi,
            theta_min,
            theta_max,
        }
    }

    /// The current estimate `[I_arm, m_tp, m_req]`.
    pub fn theta_hat(&self) -> Vector3<f64> {
        self.theta_hat
    }

    /// One cycle (see the module's equations).
    pub fn step(&mut self, model: &DeltaModel, inp: &LawInput) -> Result<LawOutput, ControlError> {
        let r = &inp.reference;
        let y = model.regressor(&r.q_rad, &r.qd_radps, &r.qdd_radps2)?;
        let tau_nm = y * self.theta_hat + self.fb.torque(&inp.s_radps);
        if !all_finite(&tau_nm) {
            return Err(ControlError::NonFiniteOutput);
        }
        let out = LawOutput {
            tau_nm,
            w: self.fb.w_nm,
            theta_hat: self.theta_hat,
        };
        if !inp.adapt {
            // Outside the task (the run's phases): the estimate keeps its value.
            self.fb.advance(&inp.s_radps, inp.dt_s);
            return Ok(out);
        }
        let rate = self.xi.component_mul(&(y.transpose() * inp.s_radps))
            - self.cfg.leakage_per_s * (self.theta_hat - self.theta_nominal);
        // Leakage acts only on the adapting parameters.
        let rate = rate.zip_map(&self.xi, |r, x| if x > 0.0 { r } else { 0.0 });
        let next = project(
            &(self.theta_hat + inp.dt_s * rate),
            &self.theta_min,
            &self.theta_max,
        );
        if all_finite(&next) {
            self.theta_hat = next;
        } else {
            return Err(ControlError::NonFiniteOutput);
        }
        self.fb.advance(&inp.s_radps, inp.dt_s);
        Ok(out)
    }
}

/// Clamps each estimate into its bounds.
fn project(theta: &Vector3<f64>, min: &Vector3<f64>, max: &Vector3<f64>) -> Vector3<f64> {
    Vector3::from_fn(|i, _| theta[i].clamp(min[i], max[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_estimate_would_leave_the_bounds_expect_it_clamped() {
        let (min, max) = (Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.1, 2.0, 0.2));
        let p = project(&Vector3::new(-1.0, 5.0, 0.1), &min, &max);
        assert_eq!(p, Vector3::new(0.0, 2.0, 0.1));
    }
}
