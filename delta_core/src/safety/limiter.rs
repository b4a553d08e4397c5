//! The torque limiter of the supervisor's gate, as pure functions (safety chain, step 2).
//! [`super::monitor::Monitor`] runs it on every command.
//!
//! The control laws saturate nothing; this gate is the one place where commanded torques
//! meet the limits. For every command it returns a torque that is finite and within
//! `[-limit, +limit]` on every joint, whatever the input (NaN, infinities, huge values), and
//! a verdict the supervisor acts on:
//! - `Pass`: every |tau_i| <= limit, passed through unchanged;
//! - `Clamped`: some |tau_i| in (limit, limit + tolerance]: clamped to the limit;
//! - `Fault`: a non-finite value (the output is zero torque) or |tau_i| > limit + tolerance
//!   (the output is clamped): the supervisor latches the fault and starts the safe stop.

use nalgebra::Vector3;

use crate::config::{MotionLimitsConfig, SafetyConfig};
use crate::dynamics::DeltaModel;

/// Why the supervisor latched a fault. The `u32` codes are part of the IPC contract (events,
/// supervisor state) and of the logs: never renumber them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultReason {
    /// A commanded torque was NaN or infinite.
    NonFiniteTorque,
    /// A commanded torque exceeded the limit by more than the tolerance.
    TorqueLimitExceeded,
    /// Too many consecutive deadline misses.
    DeadlineMisses,
    /// The controller process died (exit, signal, or a dead iceoryx2 node).
    ControllerDead,
    /// The controller stopped sending commands for longer than the timeout.
    ControllerSilent,
    /// The plant or driver process died or stopped publishing.
    PlantDead,
    /// A sensor sample was non-finite or out of sequence.
    SensorInvalid,
    /// A stop was requested (Ctrl-C, SIGTERM).
    StopRequested,
    /// The controller reported an error it could not recover from (e.g. a singularity).
    ControllerError,
    /// The recorder died (only a fault when the run requires a complete log).
    RecorderDead,
    /// The plant's (or drive's) own watchdog turned the torque off: gated torques stopped
    /// arriving for `plant.watchdog_periods` periods.
    PlantWatchdog,
    /// An emergency stop input (`supervisor estop`, or the stack's `control` event): stop
    /// category per `safety.estop_category`.
    EmergencyStop,
    /// A measured joint angle left the soft limits (`safety.motion.q_min_rad`/`q_max_rad`).
    JointPositionLimit,
    /// A joint rate (finite difference of two samples) exceeded `safety.motion.qdot_max_radps`.
    JointVelocityLimit,
    /// |qd - q| above `safety.motion.following_error_rad` for
    /// `safety.motion.following_error_cycles` samples in a row.
    FollowingError,
    /// The forwarded torque changed faster than `safety.motion.torque_rate_max_nm_per_s`.
    TorqueRateLimit,
    /// The plant did not apply what the gate sent, for
    /// `safety.applied_mismatch_cycles` samples in a row (or acknowledged a message the gate
    /// never sent).
    AppliedMismatch,
    /// The hardware reports a fault of its own (`SENSOR_FLAG_HARDWARE_FAULT`: a drive's fault
    /// bit, a drive out of Operation enabled, a wrong working counter, a lost frame).
    HardwareFault,
    /// The run's phases: the robot stands where the run may not start (outside the soft joint
    /// limits, or an approach without kinematics); refused before any torque (category 0).
    StartRefused,
    /// The run's phases: the robot did not settle at the task's start pose within
    /// `approach.settle_timeout_s` of the approach's end.
    NotSettled,
    /// The run's phases: the controller announced a transition the gate's own plan does not
    /// allow (or did not announce one the plan fixes).
    PhaseSequence,
}

impl FaultReason {
    /// Every reason, in code order.
    pub const ALL: [FaultReason; 21] = [
        Self::NonFiniteTorque,
        Self::TorqueLimitExceeded,
        Self::DeadlineMisses,
        Self::ControllerDead,
        Self::ControllerSilent,
        Self::PlantDead,
        Self::SensorInvalid,
        Self::StopRequested,
        Self::ControllerError,
        Self::RecorderDead,
        Self::PlantWatchdog,
        Self::EmergencyStop,
        Self::JointPositionLimit,
        Self::JointVelocityLimit,
        Self::FollowingError,
        Self::TorqueRateLimit,
        Self::AppliedMismatch,
        Self::HardwareFault,
        Self::StartRefused,
        Self::NotSettled,
        Self::PhaseSequence,
    ];

    /// The stable code used in IPC payloads and logs (0 means "no fault").
    pub fn code(self) -> u32 {
        match self {
            Self::NonFiniteTorque => 1,
            Self::TorqueLimitExceeded => 2,
            Self::DeadlineMisses => 3,
            Self::ControllerDead => 4,
            Self::ControllerSilent => 5,
            Self::PlantDead => 6,
            Self::SensorInvalid => 7,
            Self::StopRequested => 8,
            Self::ControllerError => 9,
            Self::RecorderDead => 10,
            Self::PlantWatchdog => 11,
            Self::EmergencyStop => 12,
            Self::JointPositionLimit => 13,
            Self::JointVelocityLimit => 14,
            Self::FollowingError => 15,
            Self::TorqueRateLimit => 16,
            Self::AppliedMismatch => 17,
            Self::HardwareFault => 18,
            Self::StartRefused => 19,
            Self::NotSettled => 20,
            Self::PhaseSequence => 21,
        }
    }

    /// The reason of a code; `None` for 0 and unknown codes.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.code() == code)
    }

    /// A short machine-readable name (used in JSON summaries and logs).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::NonFiniteTorque => "non-finite-torque",
            Self::TorqueLimitExceeded => "torque-limit-exceeded",
            Self::DeadlineMisses => "deadline-misses",
            Self::ControllerDead => "controller-dead",
            Self::ControllerSilent => "controller-silent",
            Self::PlantDead => "plant-dead",
            Self::SensorInvalid => "sensor-invalid",
            Self::StopRequested => "stop-requested",
            Self::ControllerError => "controller-error",
            Self::RecorderDead => "recorder-dead",
            Self::PlantWatchdog => "plant-watchdog",
            Self::EmergencyStop => "emergency-stop",
            Self::JointPositionLimit => "joint-position-limit",
            Self::JointVelocityLimit => "joint-velocity-limit",
            Self::FollowingError => "following-error",
            Self::TorqueRateLimit => "torque-rate-limit",
            Self::AppliedMismatch => "applied-mismatch",
            Self::HardwareFault => "hardware-fault",
            Self::StartRefused => "start-refused",
            Self::NotSettled => "not-settled",
            Self::PhaseSequence => "phase-sequence",
        }
    }
}

impl std::fmt::Display for FaultReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What the gate decided about one command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateVerdict {
    /// Every joint within the limit; passed unchanged.
    Pass,
    /// At least one joint clamped to the limit, within the tolerance.
    Clamped {
        /// Bit i set: joint i was clamped.
        joints_mask: u8,
    },
    /// A fault: the supervisor must latch it and start the safe stop.
    Fault {
        /// The reason.
        reason: FaultReason,
        /// 0-based index of the first offending joint.
        joint: u8,
    },
}

/// The gated torque and the verdict.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateOutput {
    /// Torque to forward: always finite and within the limit, N m.
    pub tau_nm: Vector3<f64>,
    /// The decision.
    pub verdict: GateVerdict,
}

/// Per-joint torque limit with a fault tolerance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    limit_nm: f64,
    tolerance_nm: f64,
}

impl Gate {
    /// A gate with the configured limit and tolerance.
    pub fn new(cfg: &SafetyConfig) -> Self {
        Self {
            limit_nm: cfg.torque_limit_nm.abs(),
            tolerance_nm: cfg.limit_tolerance_nm.abs(),
        }
    }

    /// The per-joint limit, N m.
    pub fn limit_nm(&self) -> f64 {
        self.limit_nm
    }

    /// The tolerance above the limit within which a torque is clamped, not a fault, N m.
    pub fn tolerance_nm(&self) -> f64 {
        self.tolerance_nm
    }

    /// Gates one command. Allocation-free; the output is finite and within the limit.
    pub fn check(&self, tau_cmd_nm: &Vector3<f64>) -> GateOutput {
        if let Some(joint) = tau_cmd_nm.iter().position(|v| !v.is_finite()) {
            return GateOutput {
                tau_nm: Vector3::zeros(),
                verdict: GateVerdict::Fault {
                    reason: FaultReason::NonFiniteTorque,
                    joint: joint as u8,
                },
            };
        }
        let mut tau_nm = *tau_cmd_nm;
        let mut clamped: u8 = 0;
        let mut violation: Option<u8> = None;
        for i in 0..3 {
            let v = tau_cmd_nm[i];
            if v.abs() > self.limit_nm {
                clamped |= 1 << i;
                tau_nm[i] = v.clamp(-self.limit_nm, self.limit_nm);
                if v.abs() > self.limit_nm + self.tolerance_nm && violation.is_none() {
                    violation = Some(i as u8);
                }
            }
        }
        let verdict = match (violation, clamped) {
            (Some(joint), _) => GateVerdict::Fault {
                reason: FaultReason::TorqueLimitExceeded,
                joint,
            },
            (None, 0) => GateVerdict::Pass,
            (None, joints_mask) => GateVerdict::Clamped { joints_mask },
        };
        GateOutput { tau_nm, verdict }
    }

    /// Clamps any torque into the limit (non-finite components become 0).
    pub fn clamp(&self, tau_nm: &Vector3<f64>) -> Vector3<f64> {
        tau_nm.map(|v| {
            if v.is_finite() {
                v.clamp(-self.limit_nm, self.limit_nm)
            } else {
                0.0
            }
        })
    }
}

/// The joint and value of the largest of `f(0..3)` (the first on a tie); a NaN is the worst of
/// all (infinite): a value that cannot be judged fails the check.
pub(crate) fn worst(f: impl Fn(usize) -> f64) -> Option<(u8, f64)> {
    let mut best: Option<(u8, f64)> = None;
    for j in 0..3 {
        let v = f(j);
        if v.is_nan() {
            return Some((j as u8, f64::INFINITY));
        }
        if best.is_none_or(|(_, b)| v > b) {
            best = Some((j as u8, v));
        }
    }
    best
}

/// The gate's joint-position rule (`joint-position-limit`): the first joint outside the soft
/// limits `m.q_min_rad` / `m.q_max_rad`, with its angle, rad.
pub fn joint_outside_soft_limits(q_rad: &[f64; 3], m: &MotionLimitsConfig) -> Option<(u8, f64)> {
    (0..3)
        .find(|&j| q_rad[j] < m.q_min_rad[j] || q_rad[j] > m.q_max_rad[j])
        .map(|j| (j as u8, q_rad[j]))
}

/// The gate's joint-rate rule (`joint-velocity-limit`): the fastest joint between two
/// samples `dt_s` apart when it is above `m.qdot_max_radps`, with its rate, rad/s.
pub fn joint_too_fast(
    q_prev_rad: &[f64; 3],
    q_rad: &[f64; 3],
    dt_s: f64,
    m: &MotionLimitsConfig,
) -> Option<(u8, f64)> {
    worst(|j| (q_rad[j] - q_prev_rad[j]).abs() / dt_s).filter(|&(_, v)| v > m.qdot_max_radps)
}

/// The gate's torque-rate rule (`torque-rate-limit`): the joint whose torque changed fastest
/// between two forwarded torques `dt_s` apart when that is above
/// `m.torque_rate_max_nm_per_s`, with its rate, N m/s.
pub fn torque_too_fast(
    tau_prev_nm: &[f64; 3],
    tau_nm: &[f64; 3],
    dt_s: f64,
    m: &MotionLimitsConfig,
) -> Option<(u8, f64)> {
    worst(|j| (tau_nm[j] - tau_prev_nm[j]).abs() / dt_s)
        .filter(|&(_, v)| v > m.torque_rate_max_nm_per_s)
}

/// The plant's own clamp, independent of the gate's verdict: every joint of a gated torque
/// to `[-limit_nm, limit_nm]` (`safety.torque_limit_nm`). A non-finite value is not clamped
/// here: the plant turns the torque off for it (`plant_sim::cycle`).
pub fn plant_clamp_nm(tau_nm: Vector3<f64>, limit_nm: f64) -> Vector3<f64> {
    tau_nm.map(|v| v.clamp(-limit_nm, limit_nm))
}

/// The safe-stop torque: gravity compensation plus joint damping, `G(q) - D qdot`, clamped
/// to the gate's limit. Where the model cannot be evaluated (singular or non-finite state)
/// it is zero torque: the safe stop never produces NaN.
pub fn safe_stop_torque(
    model: &DeltaModel,
    gate: &Gate,
    q_rad: &Vector3<f64>,
    qdot_radps: &Vector3<f64>,
    damping_nms_per_rad: f64,
) -> Vector3<f64> {
    if q_rad
        .iter()
        .chain(qdot_radps.iter())
        .any(|v| !v.is_finite())
    {
        return Vector3::zeros();
    }
    match model.gravity(q_rad) {
        Ok(g) => gate.clamp(&(g - qdot_radps * damping_nms_per_rad)),
        Err(_) => Vector3::zeros(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sut() -> Gate {
        Gate::new(&SafetyConfig::default())
    }

    #[test]
    fn when_command_is_within_limit_expect_pass_unchanged() {
        let cmd = Vector3::new(1.0, -22.9, 23.0);
        let out = sut().check(&cmd);
        assert_eq!(out.verdict, GateVerdict::Pass);
        assert_eq!(out.tau_nm, cmd);
    }

    #[test]
    fn when_command_is_slightly_over_expect_clamped() {
        let out = sut().check(&Vector3::new(23.5, 0.0, -23.2));
        assert_eq!(out.verdict, GateVerdict::Clamped { joints_mask: 0b101 });
        assert_eq!(out.tau_nm, Vector3::new(23.0, 0.0, -23.0));
    }

    #[test]
    fn when_command_is_far_over_expect_fault_and_clamped_output() {
        let out = sut().check(&Vector3::new(0.0, 1e9, 0.0));
        assert_eq!(
            out.verdict,
            GateVerdict::Fault {
                reason: FaultReason::TorqueLimitExceeded,
                joint: 1
            }
        );
        assert_eq!(out.tau_nm, Vector3::new(0.0, 23.0, 0.0));
    }

    #[test]
    fn when_command_is_nan_expect_fault_and_zero_torque() {
        let out = sut().check(&Vector3::new(0.0, 0.0, f64::NAN));
        assert_eq!(
            out.verdict,
            GateVerdict::Fault {
                reason: FaultReason::NonFiniteTorque,
                joint: 2
            }
        );
        assert_eq!(out.tau_nm, Vector3::zeros());
    }

    #[test]
    fn fault_codes_round_trip_and_are_unique() {
        for r in FaultReason::ALL {
            assert_eq!(FaultReason::from_code(r.code()), Some(r));
        }
        assert_eq!(FaultReason::from_code(0), None);
        let mut codes: Vec<u32> = FaultReason::ALL.iter().map(|r| r.code()).collect();
        codes.dedup();
        assert_eq!(codes.len(), FaultReason::ALL.len());
    }
}
