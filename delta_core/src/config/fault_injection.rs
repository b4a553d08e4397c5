//! `[fault_injection]`: test-only faults (docs/SAFETY.md).

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// Faults injected on purpose, to prove the stack's reactions (docs/SAFETY.md). Every fault is
/// off by default (`None`); a cycle number `k` arms it at control cycle k. These are test
/// features: `supervisor run` refuses a configuration with any of them set unless it is given
/// `--allow-fault-injection`, so a production configuration cannot enable one by mistake.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultInjectionConfig {
    /// The controller sleeps `controller_stall_ms` before publishing command k (realtime: the
    /// command is late and the cycles slept through are missed).
    pub controller_stall_at_cycle: Option<u64>,
    /// Length of the controller's stall, ms (1 to 60000).
    pub controller_stall_ms: u64,
    /// The controller sends NaN on joint 0 in command k.
    pub controller_nan_at_cycle: Option<u64>,
    /// The controller sends +infinity on joint 1 in command k.
    pub controller_inf_at_cycle: Option<u64>,
    /// The controller sends `controller_huge_torque_nm` on joint 2 in command k.
    pub controller_huge_torque_at_cycle: Option<u64>,
    /// The huge torque, N m (finite, above the gate's limit plus tolerance to be a fault).
    pub controller_huge_torque_nm: f64,
    /// The controller exits with `controller_exit_code` instead of publishing command k.
    pub controller_exit_at_cycle: Option<u64>,
    /// Exit code of the injected exit (1 to 255).
    pub controller_exit_code: u8,
    /// The controller calls `std::process::abort()` (SIGABRT) instead of publishing command k.
    pub controller_abort_at_cycle: Option<u64>,
    /// The plant stops publishing sensor samples from cycle k on (it keeps running and
    /// applying torques: a driver whose feedback died).
    pub plant_stop_publishing_at_cycle: Option<u64>,
    /// The recorder stalls for `recorder_stall_ms` once it has seen controller state k.
    pub recorder_stall_at_cycle: Option<u64>,
    /// Length of the recorder's stall, ms (1 to 60000).
    pub recorder_stall_ms: u64,
    /// The `torque` service allows a second publisher besides the supervisor's gate (by
    /// default it allows exactly one, so a second is refused when it connects). A test of the
    /// plant's own check: every torque that does not come from the gate's publisher is
    /// refused, counted and flagged (`tests/tests/rogue_torque.rs`).
    pub torque_spare_publisher: bool,
    /// The `torque_cmd` service allows a second publisher besides the controller's (by
    /// default it allows exactly one). A test of the gate's own check: every command that does
    /// not come from the controller's publisher is ignored, counted and reported
    /// (`tests/tests/rogue_torque.rs`).
    pub torque_cmd_spare_publisher: bool,
}

impl Default for FaultInjectionConfig {
    fn default() -> Self {
        Self {
            controller_stall_at_cycle: None,
            controller_stall_ms: 10,
            controller_nan_at_cycle: None,
            controller_inf_at_cycle: None,
            controller_huge_torque_at_cycle: None,
            controller_huge_torque_nm: 1e6,
            controller_exit_at_cycle: None,
            controller_exit_code: 3,
            controller_abort_at_cycle: None,
            plant_stop_publishing_at_cycle: None,
            recorder_stall_at_cycle: None,
            recorder_stall_ms: 500,
            torque_spare_publisher: false,
            torque_cmd_spare_publisher: false,
        }
    }
}

impl FaultInjectionConfig {
    /// True if any fault is armed.
    pub fn any_enabled(&self) -> bool {
        !self.enabled_names().is_empty()
    }

    /// The names of the armed faults (for messages).
    pub fn enabled_names(&self) -> Vec<&'static str> {
        [
            ("controller_stall_at_cycle", self.controller_stall_at_cycle),
            ("controller_nan_at_cycle", self.controller_nan_at_cycle),
            ("controller_inf_at_cycle", self.controller_inf_at_cycle),
            (
                "controller_huge_torque_at_cycle",
                self.controller_huge_torque_at_cycle,
            ),
            ("controller_exit_at_cycle", self.controller_exit_at_cycle),
            ("controller_abort_at_cycle", self.controller_abort_at_cycle),
            (
                "plant_stop_publishing_at_cycle",
                self.plant_stop_publishing_at_cycle,
            ),
            ("recorder_stall_at_cycle", self.recorder_stall_at_cycle),
        ]
        .into_iter()
        .filter_map(|(n, v)| v.map(|_| n))
        .chain(
            self.torque_spare_publisher
                .then_some("torque_spare_publisher"),
        )
        .chain(
            self.torque_cmd_spare_publisher
                .then_some("torque_cmd_spare_publisher"),
        )
        .collect()
    }

    /// Checks `[fault_injection]`; the message names the key.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        for (name, ms) in [
            (
                "fault_injection.controller_stall_ms",
                self.controller_stall_ms,
            ),
            ("fault_injection.recorder_stall_ms", self.recorder_stall_ms),
        ] {
            if !(1..=60_000).contains(&ms) {
                return bad(format!("{name} must be 1 to 60000, got {ms}"));
            }
        }
        let h = self.controller_huge_torque_nm;
        if !(h.is_finite() && h > 0.0) {
            return bad(format!(
                "fault_injection.controller_huge_torque_nm must be a finite number > 0, got {h}"
            ));
        }
        if self.controller_exit_code == 0 {
            return bad("fault_injection.controller_exit_code must be 1 to 255".into());
        }
        Ok(())
    }
}
