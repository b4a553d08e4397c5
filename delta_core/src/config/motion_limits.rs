//! `[safety.motion]`: the gate's limits on the robot's motion, beside the torque limit (as
//! libfranka and ros2_control have them). Each one latches its own fault
//! (`delta_core::safety::limiter::FaultReason`) and runs the safe stop.
//!
//! The defaults never trip on the three scenarios with any of the three laws (measured in
//! lockstep and realtime; BENCHMARKS.md "Motion limits") and are wide on purpose: set the soft
//! joint limits from your robot's mechanical stops, the rest from its drives.

use serde::{Deserialize, Serialize};

use super::{ConfigError, finite_pos};

/// The gate's motion limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionLimitsConfig {
    /// Soft lower joint limit per joint (inside the mechanical stop), rad.
    pub q_min_rad: [f64; 3],
    /// Soft upper joint limit per joint (inside the mechanical stop), rad.
    pub q_max_rad: [f64; 3],
    /// Joint rate limit (finite difference of two sensor samples, any joint), rad/s.
    pub qdot_max_radps: f64,
    /// Following-error bound: |qd - q| on any joint, rad (qd: the gate's own reference).
    pub following_error_rad: f64,
    /// Samples in a row beyond `following_error_rad` that latch the fault (>= 1).
    pub following_error_cycles: u32,
    /// Rate limit of the forwarded torque, any joint, N m/s (libfranka: 1000 N m/s for its
    /// joints; the laws here start with steps of about 1.8 N m per ms).
    pub torque_rate_max_nm_per_s: f64,
}

impl Default for MotionLimitsConfig {
    fn default() -> Self {
        Self {
            q_min_rad: [-1.4; 3],
            q_max_rad: [1.4; 3],
            qdot_max_radps: 40.0,
            following_error_rad: 0.1,
            following_error_cycles: 20,
            torque_rate_max_nm_per_s: 20_000.0,
        }
    }
}

impl MotionLimitsConfig {
    /// Checks `[safety.motion]`; the message names the key.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        for j in 0..3 {
            let (lo, hi) = (self.q_min_rad[j], self.q_max_rad[j]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(ConfigError::Invalid(format!(
                    "safety.motion.q_min_rad[{j}] must be finite and below q_max_rad[{j}], \
                     got {lo} and {hi}"
                )));
            }
        }
        finite_pos("safety.motion.qdot_max_radps", self.qdot_max_radps)?;
        finite_pos(
            "safety.motion.following_error_rad",
            self.following_error_rad,
        )?;
        finite_pos(
            "safety.motion.torque_rate_max_nm_per_s",
            self.torque_rate_max_nm_per_s,
        )?;
        if self.following_error_cycles == 0 || self.following_error_cycles > 100_000 {
            return Err(ConfigError::Invalid(format!(
                "safety.motion.following_error_cycles must be 1..=100000, got {}",
                self.following_error_cycles
            )));
        }
        Ok(())
    }
}
