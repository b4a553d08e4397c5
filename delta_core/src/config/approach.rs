//! `[approach]`: how a run gets from where the robot stands to where the task begins, and
//! when it is settled there (the run's phases, `crate::phases`).

use serde::{Deserialize, Serialize};

use super::{ConfigError, finite_pos};

/// Longest settle timeout, s.
pub const MAX_SETTLE_TIMEOUT_S: f64 = 600.0;

/// The approach move and the settle test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApproachConfig {
    /// Peak joint speed of the approach (and of the move to `park_pose`), any joint, rad/s.
    /// The move's duration follows from the distance and the two bounds.
    pub max_joint_speed_rad_s: f64,
    /// Peak joint acceleration of the approach (and of a stop during it), any joint, rad/s^2.
    pub max_joint_accel_rad_s2: f64,
    /// The task starts once every joint is within this of the task's start pose, rad...
    pub settle_tol_rad: f64,
    /// ... and moves slower than this (mean speed over
    /// [`crate::phases::SETTLE_SPEED_WINDOW_S`]), rad/s ...
    pub settle_speed_rad_s: f64,
    /// ... for this long without interruption, s.
    pub settle_s: f64,
    /// If the robot has not settled this long after the approach ended, the gate latches
    /// `not-settled` (a category-1 stop), s.
    pub settle_timeout_s: f64,
    /// Where to park at the end of the task (joint angles, rad): `None` (the default) parks
    /// where the task ends, at rest.
    pub park_pose: Option<[f64; 3]>,
}

impl Default for ApproachConfig {
    fn default() -> Self {
        Self {
            max_joint_speed_rad_s: 0.5,
            max_joint_accel_rad_s2: 2.0,
            settle_tol_rad: 1e-3,
            settle_speed_rad_s: 0.01,
            settle_s: 0.1,
            settle_timeout_s: 2.0,
            park_pose: None,
        }
    }
}

impl ApproachConfig {
    /// Checks `[approach]` on its own; the message names the key. (The poses are checked
    /// against the soft joint limits by [`super::StackConfig::validate`].)
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        finite_pos("approach.max_joint_speed_rad_s", self.max_joint_speed_rad_s)?;
        finite_pos(
            "approach.max_joint_accel_rad_s2",
            self.max_joint_accel_rad_s2,
        )?;
        finite_pos("approach.settle_tol_rad", self.settle_tol_rad)?;
        finite_pos("approach.settle_speed_rad_s", self.settle_speed_rad_s)?;
        finite_pos("approach.settle_s", self.settle_s)?;
        finite_pos("approach.settle_timeout_s", self.settle_timeout_s)?;
        if self.settle_timeout_s > MAX_SETTLE_TIMEOUT_S {
            return Err(ConfigError::Invalid(format!(
                "approach.settle_timeout_s must be at most {MAX_SETTLE_TIMEOUT_S} s, got {}",
                self.settle_timeout_s
            )));
        }
        if self.settle_timeout_s <= self.settle_s {
            return Err(ConfigError::Invalid(format!(
                "approach.settle_timeout_s ({}) must exceed approach.settle_s ({}): the robot \
                 needs settle_s of being settled before the timeout",
                self.settle_timeout_s, self.settle_s
            )));
        }
        if let Some(p) = self.park_pose
            && p.iter().any(|v| !v.is_finite())
        {
            return Err(ConfigError::Invalid(format!(
                "approach.park_pose must be three finite joint angles (rad), got {p:?}"
            )));
        }
        Ok(())
    }
}
