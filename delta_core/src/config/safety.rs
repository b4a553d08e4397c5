//! `[safety]`: the supervisor's gate and monitors.

use serde::{Deserialize, Serialize};

use super::{
    ConfigError, MotionLimitsConfig, NS_PER_MS, NS_PER_US, Unit, duration_ns, finite_nonneg,
    finite_pos, validated_ns,
};

/// Longest `safety.deadline_us`, control periods.
pub const MAX_DEADLINE_PERIODS: u64 = 10;
/// Longest silence timeout (`safety.controller_timeout_ms`, `safety.sensor_timeout_ms`), ms:
/// the lockstep peer timeout (10 s); a robot unwatched for longer is not monitored.
pub const MAX_SILENCE_TIMEOUT_MS: u64 = 10_000;
/// Longest gravity-and-damping phase of the safe stop (`safety.safe_stop.duration_ms`), ms.
pub const MAX_SAFE_STOP_MS: u64 = 60_000;

/// The stop category of the e-stop input (IEC 60204-1 section 9.2.2; an e-stop must be
/// category 0 or 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EStopCategory {
    /// Category 0: torque off at once.
    #[serde(rename = "0")]
    Immediate,
    /// Category 1: the safe stop (`safety.safe_stop`), then torque off.
    #[serde(rename = "1")]
    Controlled,
}

/// What happens after a fault is latched.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum SafeStopConfig {
    /// Torque off at once.
    TorqueOff,
    /// Gravity compensation plus joint damping for a bounded time, then torque off.
    GravityDamping {
        /// How long the compensated, damped phase lasts, ms.
        duration_ms: u64,
        /// Joint damping, N m s/rad.
        damping_nms_per_rad: f64,
    },
}

/// The supervisor's gate and monitors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Per-joint torque limit of the gate, N m (never above the actuator's).
    pub torque_limit_nm: f64,
    /// A command beyond the limit by more than this is a fault; within it, it is clamped, N m.
    pub limit_tolerance_nm: f64,
    /// `torque_cmd` k must reach the gate this long after the start of cycle k, us.
    pub deadline_us: u64,
    /// This many consecutive deadline misses latch a fault (a single stall does not).
    pub max_consecutive_misses: u32,
    /// No `torque_cmd` for this long: the controller is declared silent, ms.
    pub controller_timeout_ms: u64,
    /// No sensor sample for this long (realtime): the plant is declared dead, ms.
    pub sensor_timeout_ms: u64,
    /// Reaction to a latched fault.
    pub safe_stop: SafeStopConfig,
    /// Stop category of the e-stop input: `"0"` (torque off at once) or `"1"` (the safe stop,
    /// then torque off: on a Delta robot without brakes the arms are held while they slow).
    pub estop_category: EStopCategory,
    /// The plant applies what the gate sent when its acknowledged torque is within this of
    /// it, per joint, N m (a drive quantises: per-mille of its rated torque).
    pub applied_tolerance_nm: f64,
    /// This many sensor samples in a row whose applied torque is not what the gate sent latch
    /// `applied-mismatch` (torque off at once: the plant does not follow).
    pub applied_mismatch_cycles: u32,
    /// After torque off the gate re-sends it until the plant acknowledges it (a sample with
    /// mode off and zero torque applied), at most this long, ms.
    pub ack_timeout_ms: u64,
    /// `[safety.motion]`: joint position, rate, following-error and torque-rate limits.
    pub motion: MotionLimitsConfig,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            torque_limit_nm: 23.0,
            limit_tolerance_nm: 1.0,
            deadline_us: 500,
            max_consecutive_misses: 20,
            controller_timeout_ms: 50,
            sensor_timeout_ms: 50,
            safe_stop: SafeStopConfig::GravityDamping {
                duration_ms: 500,
                damping_nms_per_rad: 0.5,
            },
            estop_category: EStopCategory::Controlled,
            applied_tolerance_nm: 0.05,
            applied_mismatch_cycles: 5,
            ack_timeout_ms: 100,
            motion: MotionLimitsConfig::default(),
        }
    }
}

impl SafetyConfig {
    /// Checks `[safety]` with the control period `period_ns` (`run.period_ns`, which bounds
    /// the deadline); the message names the key. The bound of `torque_limit_nm` by
    /// `robot.tau_max_nm` is a cross-section check ([`super::StackConfig::validate`]).
    pub(super) fn validate(&self, period_ns: u64) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        finite_pos("safety.torque_limit_nm", self.torque_limit_nm)?;
        finite_nonneg("safety.limit_tolerance_nm", self.limit_tolerance_nm)?;
        // At most 10 periods (period_ns <= 1e8, so the bound itself cannot overflow).
        let max_deadline_us = MAX_DEADLINE_PERIODS * period_ns / NS_PER_US;
        duration_ns(
            "safety.deadline_us",
            self.deadline_us,
            Unit::Us,
            1,
            max_deadline_us,
        )?;
        if self.max_consecutive_misses == 0 {
            return bad("safety.max_consecutive_misses must be at least 1".into());
        }
        for (key, ms) in [
            ("safety.controller_timeout_ms", self.controller_timeout_ms),
            ("safety.sensor_timeout_ms", self.sensor_timeout_ms),
        ] {
            duration_ns(key, ms, Unit::Ms, 1, MAX_SILENCE_TIMEOUT_MS)?;
        }
        if let SafeStopConfig::GravityDamping {
            duration_ms,
            damping_nms_per_rad,
        } = self.safe_stop
        {
            finite_nonneg("safety.safe_stop.damping_nms_per_rad", damping_nms_per_rad)?;
            duration_ns(
                "safety.safe_stop.duration_ms",
                duration_ms,
                Unit::Ms,
                0,
                MAX_SAFE_STOP_MS,
            )?;
        }
        finite_nonneg("safety.applied_tolerance_nm", self.applied_tolerance_nm)?;
        if self.applied_mismatch_cycles == 0 || self.applied_mismatch_cycles > 100_000 {
            return bad(format!(
                "safety.applied_mismatch_cycles must be 1..=100000, got {}",
                self.applied_mismatch_cycles
            ));
        }
        duration_ns(
            "safety.ack_timeout_ms",
            self.ack_timeout_ms,
            Unit::Ms,
            1,
            MAX_SAFE_STOP_MS,
        )?;
        self.motion.validate()
    }

    /// `deadline_us` in ns (exact for a validated configuration).
    pub fn deadline_ns(&self) -> u64 {
        validated_ns(self.deadline_us, NS_PER_US)
    }

    /// `controller_timeout_ms` in ns (exact for a validated configuration).
    pub fn controller_timeout_ns(&self) -> u64 {
        validated_ns(self.controller_timeout_ms, NS_PER_MS)
    }

    /// `ack_timeout_ms` in ns (exact for a validated configuration).
    pub fn ack_timeout_ns(&self) -> u64 {
        validated_ns(self.ack_timeout_ms, NS_PER_MS)
    }

    /// `sensor_timeout_ms` in ns (exact for a validated configuration).
    pub fn sensor_timeout_ns(&self) -> u64 {
        validated_ns(self.sensor_timeout_ms, NS_PER_MS)
    }
}

impl SafeStopConfig {
    /// The gravity-and-damping phase in ns (`None`: torque off at once; exact for a validated
    /// configuration).
    pub fn duration_ns(&self) -> Option<u64> {
        match *self {
            Self::TorqueOff => None,
            Self::GravityDamping { duration_ms, .. } => Some(validated_ns(duration_ms, NS_PER_MS)),
        }
    }
}
