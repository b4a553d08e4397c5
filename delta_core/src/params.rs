//! Every physical constant of the robot, in one place.
//!
//! Values and conventions are those of `MODEL.md` (the project's model page, mirrored in
//! `docs/MODEL.md`): Table I of the paper where it gives them, chosen values otherwise.
//!
//! Frames: world frame at the centre of the fixed base, z up, the travelling plate below the
//! base (z < 0). Arm i lies in the vertical plane at azimuth `gamma_i` = -90, +30, +150 deg.
//! `q_i` is the rear-arm angle from the horizontal, positive upward. Units: m, kg, s, rad, N m.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Standard gravity used everywhere in the stack, m/s^2 (paper, eq. 17).
pub const GRAVITY_MPS2: f64 = 9.81;

/// The pose a parked robot rests in, rad: every rear arm 40 deg below the horizontal, the
/// plate lowered at the centre of the work area (0, 0, -0.542 m), inside the soft joint limits
/// and the joint stops, 0.64 rad (joint 3) from the task's start pose. Where
/// `virtual_drive --start-pose parked` (its default) starts the robot: after a
/// power-up a real robot stands where its brakes held it, not at the start of the path.
pub const PARKED_Q_RAD: [f64; 3] = [-0.7, -0.7, -0.7];

/// Index of `I_arm` in the parameter vector `Theta = [I_arm, m_tp, m_req]`.
pub const THETA_I_ARM: usize = 0;
/// Index of `m_tp` in the parameter vector `Theta = [I_arm, m_tp, m_req]`.
pub const THETA_M_TP: usize = 1;
/// Index of `m_req` in the parameter vector `Theta = [I_arm, m_tp, m_req]`.
pub const THETA_M_REQ: usize = 2;

/// Geometry and masses of the Delta robot (the nominal model the controller knows).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotParams {
    /// `L`, rear-arm length, m (Table I).
    pub rear_arm_length_m: f64,
    /// `l`, forearm length, m (Table I).
    pub forearm_length_m: f64,
    /// `R`, base radius: centre of the base to an actuator axis, m (chosen).
    pub base_radius_m: f64,
    /// `r`, plate radius: centre of the plate to a forearm joint, m (chosen).
    pub plate_radius_m: f64,
    /// `m_r`, rear-arm mass, kg (Table I).
    pub rear_arm_mass_kg: f64,
    /// `m_f`, forearm mass, kg (Table I).
    pub forearm_mass_kg: f64,
    /// `m_p`, travelling-plate mass, kg (Table I).
    pub plate_mass_kg: f64,
    /// `I_act`, actuator rotor inertia, kg m^2 (Table I).
    pub actuator_inertia_kgm2: f64,
    /// `l_rG`, distance of the rear arm's centre of gravity from its axis, m (chosen: L/2).
    pub rear_arm_cog_m: f64,
    /// `I_r`, rear-arm inertia about its axis, kg m^2 (chosen: slender rod, m_r L^2 / 3).
    pub rear_arm_inertia_kgm2: f64,
    /// Plate height at the centre of the work area, m (chosen).
    pub z_home_m: f64,
    /// Actuator torque limit per joint, N m (paper, section V.A).
    pub tau_max_nm: f64,
    /// Azimuth `gamma_i` of each arm's vertical plane, rad.
    pub arm_azimuth_rad: [f64; 3],
}

impl Default for RobotParams {
    fn default() -> Self {
        Self::paper()
    }
}

impl RobotParams {
    /// The values of `MODEL.md`: Table I of the paper plus the documented choices.
    pub fn paper() -> Self {
        let rear_arm_length_m = 0.240;
        let rear_arm_mass_kg = 0.22;
        Self {
            rear_arm_length_m,
            forearm_length_m: 0.480,
            base_radius_m: 0.125,
            plate_radius_m: 0.025,
            rear_arm_mass_kg,
            forearm_mass_kg: 0.084,
            plate_mass_kg: 0.065,
            actuator_inertia_kgm2: 1.82e-3,
            rear_arm_cog_m: rear_arm_length_m / 2.0,
            rear_arm_inertia_kgm2: rear_arm_mass_kg * rear_arm_length_m * rear_arm_length_m / 3.0,
            z_home_m: -0.42,
            tau_max_nm: 23.0,
            arm_azimuth_rad: [
                (-90.0f64).to_radians(),
                30.0f64.to_radians(),
                150.0f64.to_radians(),
            ],
        }
    }

    /// `rho = R - r`: the only combination of the radii that enters the kinematics, m.
    pub fn rho_m(&self) -> f64 {
        self.base_radius_m - self.plate_radius_m
    }

    /// `m_tp = m_p + 3 m_f / 2`: plate plus half of each forearm, kg (paper, eq. 17).
    pub fn m_tp_kg(&self) -> f64 {
        self.plate_mass_kg + 1.5 * self.forearm_mass_kg
    }

    /// `m_req = m_r l_rG + L m_f / 2`: first moment of a rear arm with half a forearm, kg m
    /// (paper, eq. 19).
    pub fn m_req_kgm(&self) -> f64 {
        self.rear_arm_mass_kg * self.rear_arm_cog_m
            + self.rear_arm_length_m * self.forearm_mass_kg / 2.0
    }

    /// `I_arm = I_act + I_r + (m_f / 2) L^2`: inertia about an actuator axis, kg m^2 (eq. 20).
    pub fn i_arm_kgm2(&self) -> f64 {
        self.actuator_inertia_kgm2
            + self.rear_arm_inertia_kgm2
            + 0.5 * self.forearm_mass_kg * self.rear_arm_length_m * self.rear_arm_length_m
    }

    /// The lumped parameter vector `Theta = [I_arm (kg m^2), m_tp (kg), m_req (kg m)]`.
    pub fn theta(&self) -> Vector3<f64> {
        Vector3::new(self.i_arm_kgm2(), self.m_tp_kg(), self.m_req_kgm())
    }

    /// Unit vector `u_i = (cos gamma_i, sin gamma_i, 0)` of arm `i` (0-based).
    pub fn arm_axis(&self, i: usize) -> Vector3<f64> {
        let g = self.arm_azimuth_rad[i];
        Vector3::new(g.cos(), g.sin(), 0.0)
    }

    /// Checks that every value is finite and physically meaningful.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("rear_arm_length_m", self.rear_arm_length_m),
            ("forearm_length_m", self.forearm_length_m),
            ("base_radius_m", self.base_radius_m),
            ("rear_arm_mass_kg", self.rear_arm_mass_kg),
            ("forearm_mass_kg", self.forearm_mass_kg),
            ("plate_mass_kg", self.plate_mass_kg),
            ("actuator_inertia_kgm2", self.actuator_inertia_kgm2),
            ("rear_arm_cog_m", self.rear_arm_cog_m),
            ("rear_arm_inertia_kgm2", self.rear_arm_inertia_kgm2),
            ("tau_max_nm", self.tau_max_nm),
        ];
        for (name, v) in positive {
            if !v.is_finite() || v <= 0.0 {
                return Err(format!("robot.{name} must be a finite number > 0, got {v}"));
            }
        }
        if !self.plate_radius_m.is_finite() || self.plate_radius_m < 0.0 {
            return Err(format!(
                "robot.plate_radius_m must be a finite number >= 0, got {}",
                self.plate_radius_m
            ));
        }
        if self.rho_m() <= 0.0 {
            return Err("robot.base_radius_m must exceed robot.plate_radius_m".into());
        }
        if !self.z_home_m.is_finite() || self.z_home_m >= 0.0 {
            return Err(format!(
                "robot.z_home_m must be a finite number < 0 (the plate hangs below the base), got {}",
                self.z_home_m
            ));
        }
        if self.arm_azimuth_rad.iter().any(|a| !a.is_finite()) {
            return Err("robot.arm_azimuth_rad must be finite".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lumped_parameters_follow_the_paper_formulas() {
        let sut = RobotParams::paper();
        assert!((sut.m_tp_kg() - (0.065 + 1.5 * 0.084)).abs() < 1e-15);
        assert!((sut.m_req_kgm() - (0.22 * 0.12 + 0.24 * 0.042)).abs() < 1e-15);
        let i_r = 0.22 * 0.24 * 0.24 / 3.0;
        assert!((sut.i_arm_kgm2() - (1.82e-3 + i_r + 0.042 * 0.24 * 0.24)).abs() < 1e-15);
    }

    #[test]
    fn arm_one_points_along_minus_y() {
        let u = RobotParams::paper().arm_axis(0);
        assert!(u.x.abs() < 1e-15 && (u.y + 1.0).abs() < 1e-15);
    }

    #[test]
    fn when_plate_radius_exceeds_base_radius_expect_error() {
        let mut sut = RobotParams::paper();
        sut.plate_radius_m = 0.2;
        assert!(sut.validate().is_err());
    }
}
