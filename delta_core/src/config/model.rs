//! `[model]`: the controllers' model of the robot when it is not the one computed from
//! `[robot]`: the lumped parameters `Theta = [I_arm, m_tp, m_req]` and the actuators' friction
//! of an identified robot (issue 29; written by `crate::identification`'s fit as a TOML
//! snippet that `--config` takes as it is).
//!
//! Every key is optional; without the section (or with an empty one) nothing changes: the
//! model is [`RobotParams::theta`] and there is no friction feedforward. This file imports
//! nothing from the identification (the configuration stays a leaf).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::ConfigError;
use crate::dynamics::DeltaModel;
use crate::params::{RobotParams, THETA_I_ARM, THETA_M_REQ, THETA_M_TP};

/// Speed scale of the `tanh` smoothing of the Coulomb feedforward, rad/s:
/// [`ModelConfig::friction_nm`] gives `c_i tanh(qd_i / v_s)`, continuous through a speed
/// reversal (a feedforward evaluated on the reference must not step), within 0.5 % of
/// `c_i sign(qd_i)` beyond `3 v_s`. Chosen as the simulated plant's own smoothing
/// ([`crate::plant::COULOMB_SMOOTHING_RADPS`], 0.01 rad/s), so that the feedforward of an
/// exactly identified plant is exact; a real drive's stiction is no sharper than that at
/// the reference's speeds.
pub const COULOMB_FEEDFORWARD_SMOOTHING_RAD_S: f64 = crate::plant::COULOMB_SMOOTHING_RADPS;

/// The controllers' model: lumped parameters and friction per joint (each optional).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// `Theta = [I_arm (kg m^2), m_tp (kg), m_req (kg m)]` (MODEL.md): replaces the values
    /// computed from `[robot]` in the controllers' model. `None`: `robot`'s.
    pub theta: Option<[f64; 3]>,
    /// Viscous friction `b_i` per joint, N m s/rad. `None`: no viscous feedforward.
    pub viscous_nms_per_rad: Option<[f64; 3]>,
    /// Coulomb friction `c_i` per joint, N m. `None`: no Coulomb feedforward.
    pub coulomb_nm: Option<[f64; 3]>,
}

impl ModelConfig {
    /// Checks `[model]`; the message names the key. `I_arm` and `m_tp` must be > 0 (the mass
    /// matrix `I_arm 1 + m_tp J^T J` is then positive definite), `m_req` finite (a
    /// counterweighted rear arm may have a negative first moment), friction >= 0.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if let Some(t) = self.theta {
            for (i, name) in [
                (THETA_I_ARM, "I_arm"),
                (THETA_M_TP, "m_tp"),
                (THETA_M_REQ, "m_req"),
            ] {
                if !t[i].is_finite() {
                    return bad(format!(
                        "model.theta[{i}] ({name}) must be finite, got {}",
                        t[i]
                    ));
                }
            }
            for (i, name) in [(THETA_I_ARM, "I_arm"), (THETA_M_TP, "m_tp")] {
                if t[i] <= 0.0 {
                    return bad(format!(
                        "model.theta[{i}] ({name}) must be > 0 (a positive definite mass \
                         matrix), got {}",
                        t[i]
                    ));
                }
            }
        }
        for (key, v) in [
            ("model.viscous_nms_per_rad", self.viscous_nms_per_rad),
            ("model.coulomb_nm", self.coulomb_nm),
        ] {
            if let Some(v) = v
                && let Some(j) = (0..3).find(|&j| !(v[j].is_finite() && v[j] >= 0.0))
            {
                return bad(format!(
                    "{key}[{j}] must be a finite number >= 0, got {}",
                    v[j]
                ));
            }
        }
        Ok(())
    }

    /// Whether the section sets anything (an empty section changes nothing).
    pub fn is_empty(&self) -> bool {
        self.theta.is_none() && self.viscous_nms_per_rad.is_none() && self.coulomb_nm.is_none()
    }

    /// The lumped parameters the controllers use: `theta` if set, else `robot`'s.
    pub fn theta_or_nominal(&self, robot: &RobotParams) -> Vector3<f64> {
        self.theta.map_or_else(|| robot.theta(), Vector3::from)
    }

    /// The controllers' model: `robot`'s geometry with [`ModelConfig::theta_or_nominal`]
    /// (`DeltaModel::new(robot)` when `theta` is unset).
    pub fn delta_model(&self, robot: &RobotParams) -> DeltaModel {
        DeltaModel::with_theta(robot, self.theta_or_nominal(robot))
    }

    /// The friction feedforward at the joint speeds `qd_rad_s`, N m:
    /// `b_i qd_i + c_i tanh(qd_i / v_s)` with `v_s =`
    /// [`COULOMB_FEEDFORWARD_SMOOTHING_RAD_S`] (zero for an unset key). For a feedforward law,
    /// `qd_rad_s` is the reference's velocity. Allocation-free; a non-finite speed gives a
    /// non-finite torque, which the laws' own checks refuse.
    pub fn friction_nm(&self, qd_rad_s: &Vector3<f64>) -> Vector3<f64> {
        let b = self.viscous_nms_per_rad.unwrap_or([0.0; 3]);
        let c = self.coulomb_nm.unwrap_or([0.0; 3]);
        Vector3::from_fn(|j, _| {
            let v = qd_rad_s[j];
            b[j] * v + c[j] * (v / COULOMB_FEEDFORWARD_SMOOTHING_RAD_S).tanh()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::StackConfig;

    #[test]
    fn when_the_section_is_absent_expect_the_nominal_model_and_no_friction() {
        let cfg = StackConfig::default();
        assert!(cfg.model.is_empty());
        assert_eq!(
            cfg.model.delta_model(&cfg.robot),
            DeltaModel::new(&cfg.robot)
        );
        assert_eq!(
            cfg.model.friction_nm(&Vector3::new(1.0, -2.0, 0.5)),
            Vector3::zeros()
        );
    }

    #[test]
    fn when_theta_and_friction_are_given_expect_them_in_the_model_and_the_feedforward() {
        let text = "[model]\ntheta = [0.01, 0.25, 0.04]\nviscous_nms_per_rad = [0.02, 0.03, \
                    0.04]\ncoulomb_nm = [0.05, 0.06, 0.07]\n";
        let sut = StackConfig::from_toml_str(text, None).unwrap().model;
        let robot = RobotParams::paper();
        assert_eq!(
            sut.delta_model(&robot).theta,
            Vector3::new(0.01, 0.25, 0.04)
        );
        let tau = sut.friction_nm(&Vector3::new(1.0, -1.0, 0.0));
        assert!((tau[0] - (0.02 + 0.05)).abs() < 1e-12, "{tau}");
        assert!((tau[1] + (0.03 + 0.06)).abs() < 1e-12, "{tau}");
        assert_eq!(tau[2], 0.0);
    }

    #[test]
    fn when_a_value_is_not_physical_expect_an_error_naming_the_key() {
        for (text, key) in [
            ("[model]\ntheta = [0.0, 0.2, 0.03]\n", "model.theta[0]"),
            ("[model]\ntheta = [0.01, -0.2, 0.03]\n", "model.theta[1]"),
            ("[model]\ntheta = [0.01, 0.2, nan]\n", "model.theta[2]"),
            (
                "[model]\nviscous_nms_per_rad = [0.0, -0.1, 0.0]\n",
                "model.viscous_nms_per_rad[1]",
            ),
            (
                "[model]\ncoulomb_nm = [inf, 0.0, 0.0]\n",
                "model.coulomb_nm[0]",
            ),
        ] {
            let err = StackConfig::from_toml_str(text, None)
                .unwrap_err()
                .to_string();
            assert!(err.contains(key), "{text}: {err}");
        }
        assert!(StackConfig::from_toml_str("[model]\nmass = 1.0\n", None).is_err());
        assert!(StackConfig::from_toml_str("[model]\ntheta = [1.0, 2.0]\n", None).is_err());
    }

    #[test]
    fn when_the_section_is_set_expect_it_to_round_trip_through_the_resolved_toml() {
        let mut cfg = StackConfig::default();
        cfg.model.theta = Some([0.0093, 0.241, 0.0401]);
        cfg.model.coulomb_nm = Some([0.05; 3]);
        let back = StackConfig::from_toml_str(&cfg.to_toml_string(), None).unwrap();
        assert_eq!(back, cfg);
    }
}
