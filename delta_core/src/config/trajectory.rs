//! `[trajectory]`: the reference motion.

use serde::{Deserialize, Serialize};

use super::{ConfigError, finite_nonneg, finite_pos};

/// The reference trajectory (MODEL.md, "The reference trajectory").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectoryConfig {
    /// Horizontal semi-axis `a` of the ellipse (x direction), m.
    pub semi_axis_x_m: f64,
    /// Vertical semi-axis `b` of the ellipse, m.
    pub semi_axis_z_m: f64,
    /// Peak Cartesian acceleration of the `nominal` and `payload-step` scenarios, in g.
    pub nominal_peak_accel_g: f64,
    /// Peak Cartesian acceleration of the `high-speed` scenario, in g.
    pub high_speed_peak_accel_g: f64,
    /// Payload added to the plate in the `payload-step` scenario, kg.
    pub payload_step_kg: f64,
    /// Time of the payload step, as a fraction of the run's duration.
    pub payload_step_at_fraction: f64,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self {
            semi_axis_x_m: 0.10,
            semi_axis_z_m: 0.05,
            nominal_peak_accel_g: 2.5,
            high_speed_peak_accel_g: 10.0,
            payload_step_kg: 0.2,
            payload_step_at_fraction: 0.5,
        }
    }
}

impl TrajectoryConfig {
    /// Checks `[trajectory]`; the message names the key.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        finite_pos("trajectory.semi_axis_x_m", self.semi_axis_x_m)?;
        finite_pos("trajectory.semi_axis_z_m", self.semi_axis_z_m)?;
        finite_pos("trajectory.nominal_peak_accel_g", self.nominal_peak_accel_g)?;
        finite_pos(
            "trajectory.high_speed_peak_accel_g",
            self.high_speed_peak_accel_g,
        )?;
        finite_nonneg("trajectory.payload_step_kg", self.payload_step_kg)?;
        let f = self.payload_step_at_fraction;
        if !(f.is_finite() && (0.0..=1.0).contains(&f)) {
            return Err(ConfigError::Invalid(format!(
                "trajectory.payload_step_at_fraction must be within [0, 1], got {f}"
            )));
        }
        Ok(())
    }
}
