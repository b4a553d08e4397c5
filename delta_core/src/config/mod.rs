//! The stack's configuration: one serde tree, embedded defaults, TOML on disk, strict checks.
//!
//! Every process of the stack reads the same resolved [`StackConfig`] (the supervisor writes
//! it to a file and hands the path to its children), so a run is described by one document,
//! which also goes into the log's metadata. Unknown keys are errors (`deny_unknown_fields`);
//! every value is checked by [`StackConfig::validate`] before anything moves.
//!
//! One file per section, each with its types, defaults and its own `validate`; this module
//! holds the whole tree, loading and saving, and the checks that span sections.

mod approach;
mod control;
mod fault_injection;
mod hardware;
mod live;
mod model;
mod motion;
mod motion_limits;
mod plant;
mod realtime;
mod recorder;
mod run;
mod safety;
mod trajectory;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::params::RobotParams;

pub use approach::{ApproachConfig, MAX_SETTLE_TIMEOUT_S};
pub use control::{
    AdaptMode, AffStSmcConfig, ControlConfig, FfStSmcGains, MAX_DELAY_COMPENSATION_PERIODS,
    StSmcGains, VelocityEstimatorConfig,
};
pub use fault_injection::FaultInjectionConfig;

/// Least time between the drives' output (SYNC0) of a period and their input latch (SYNC1)
/// of the next, ns (`hardware.ethercat.output_shift_us`, `input_latch_lead_us`).
pub const MIN_ETHERCAT_SYNC_GAP_NS: u64 = 100_000;
pub use hardware::{
    ETHERCRAB_EPOCH_OFFSET_NS, EthercatAxisConfig, EthercatConfig, HardwareConfig,
    MAX_INTERFACE_NAME, PlantKind, SyncMode, TorqueLimitObject, check_interface_name,
    ethercat_aligned_t0,
};
pub use live::LiveConfig;
pub use model::{COULOMB_FEEDFORWARD_SMOOTHING_RAD_S, ModelConfig};
pub use motion::{
    MAX_DWELL_S, MAX_PAYLOAD_KG, MAX_PICK_PLACE_CYCLES, MAX_WAYPOINTS, MIN_SEGMENT_M, MotionConfig,
    PickPlaceConfig, Waypoint, WaypointIssue, check_waypoint, check_waypoints, repeats,
};
pub use motion_limits::MotionLimitsConfig;
pub use plant::PlantConfig;
pub use realtime::RealtimeConfig;
pub use recorder::{BudgetAction, RecorderConfig};
pub use run::{ClockMode, ControllerKind, MAX_PHASE_HOLD_S, RunConfig, ScenarioKind};
pub use safety::{EStopCategory, SafeStopConfig, SafetyConfig};
pub use trajectory::TrajectoryConfig;

/// Errors of loading or checking a configuration.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read configuration file {path}: {source}")]
    Io {
        /// Path of the file.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The TOML text is malformed, has an unknown key or a value of the wrong type.
    #[error("invalid configuration{}: {message}", origin.as_deref().map(|p| format!(" in {p}")).unwrap_or_default())]
    Parse {
        /// File the text came from, if any.
        origin: Option<String>,
        /// The parser's message (names the key and the line).
        message: String,
    },
    /// A value is out of its allowed range.
    #[error("invalid configuration value: {0}")]
    Invalid(String),
}

/// The whole configuration of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct StackConfig {
    /// What to run.
    pub run: RunConfig,
    /// The robot as the controller knows it (and the base of the plant).
    pub robot: RobotParams,
    /// The reference motion.
    pub trajectory: TrajectoryConfig,
    /// Control laws.
    pub control: ControlConfig,
    /// The simulated robot.
    pub plant: PlantConfig,
    /// Gate and monitors.
    pub safety: SafetyConfig,
    /// Real-time set-up.
    pub realtime: RealtimeConfig,
    /// Logging.
    pub recorder: RecorderConfig,
    /// The live view (`supervisor run --live`).
    pub live: LiveConfig,
    /// Test-only fault injection (all off by default; `supervisor run` refuses a config that
    /// enables any fault unless given `--allow-fault-injection`).
    pub fault_injection: FaultInjectionConfig,
    /// Which plant the plant process drives (`[hardware]`: the simulation, or EtherCAT drives
    /// in `[hardware.ethercat]`).
    pub hardware: HardwareConfig,
    /// The approach to the task's start pose and the settle test (the run's phases,
    /// `run.phases`).
    pub approach: ApproachConfig,
    /// The lab's own motions (`[motion]`: a waypoint path, the pick-and-place cycle), the
    /// planner's limits and the limits of the feasibility check of every motion.
    pub motion: MotionConfig,
    /// The controllers' model when it is not `robot`'s (`[model]`: an identified robot's
    /// lumped parameters and friction; empty by default, which changes nothing).
    pub model: ModelConfig,
}

impl StackConfig {
    /// The embedded defaults with the paper's protocol (`run.phases = false`): the robot at
    /// rest at the task's start point, the task only. What `supervisor compare`, `supervisor
    /// study` and the control-quality tests run.
    pub fn paper_protocol() -> Self {
        let mut cfg = Self::default();
        cfg.run.phases = false;
        cfg
    }

    /// Parses TOML text on top of the embedded defaults (missing keys keep their defaults),
    /// then validates.
    pub fn from_toml_str(text: &str, origin: Option<&str>) -> Result<Self, ConfigError> {
        let cfg: StackConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.map(str::to_owned),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and parses a TOML file, then validates.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, Some(&path.display().to_string()))
    }

    /// The resolved configuration as TOML (what child processes and the log receive).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a StackConfig always serialises to TOML")
    }

    /// Number of control cycles of the task (`run.duration_s`): the whole run in the paper's
    /// protocol (`run.phases = false`).
    pub fn cycles(&self) -> u64 {
        (self.run.duration_s * 1e9 / self.run.period_ns as f64).round() as u64
    }

    /// Control period, s.
    pub fn period_s(&self) -> f64 {
        self.run.period_ns as f64 * 1e-9
    }

    /// Checks every value: each section checks its own keys (in this order), then the checks
    /// that span sections; the message names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));

        self.run.validate()?;
        self.robot.validate().map_err(ConfigError::Invalid)?;
        self.trajectory.validate()?;
        self.control.validate()?;

        self.plant.validate(self.run.period_ns)?;
        if self.plant.watchdog_periods <= self.safety.max_consecutive_misses {
            return bad(format!(
                "plant.watchdog_periods ({}) must exceed safety.max_consecutive_misses ({}): \
                 the supervisor's graceful safe stop must react before the plant's last-resort \
                 torque-off",
                self.plant.watchdog_periods, self.safety.max_consecutive_misses
            ));
        }

        self.safety.validate(self.run.period_ns)?;
        // The gate's limit must be one the actuators can apply: the plant clamps every gated
        // torque to `safety.torque_limit_nm` itself, and the simulated actuators saturate at
        // `plant.actuator_limit_nm` (the robot's rated `robot.tau_max_nm` bounds both).
        for (key, limit_nm) in [
            ("plant.actuator_limit_nm", self.plant.actuator_limit_nm),
            ("robot.tau_max_nm", self.robot.tau_max_nm),
        ] {
            if self.safety.torque_limit_nm > limit_nm {
                return bad(format!(
                    "safety.torque_limit_nm ({}) must not exceed the actuator's limit {key} ({})",
                    self.safety.torque_limit_nm, limit_nm
                ));
            }
        }

        self.realtime.validate(self.run.period_ns)?;
        self.recorder.validate()?;
        self.live.validate(self.run.period_ns)?;
        self.fault_injection.validate()?;
        self.hardware.validate()?;
        self.approach.validate()?;
        self.motion.validate()?;
        // A task the gate would trip at its first fast stroke is refused here.
        if self.motion.max_joint_speed_rad_s > self.safety.motion.qdot_max_radps {
            return bad(format!(
                "motion.max_joint_speed_rad_s ({}) must not exceed the gate's joint rate limit \
                 safety.motion.qdot_max_radps ({})",
                self.motion.max_joint_speed_rad_s, self.safety.motion.qdot_max_radps
            ));
        }
        self.model.validate()?;
        if self.hardware.plant == PlantKind::Ethercat {
            if self.run.clock != ClockMode::Realtime {
                return bad(
                    "hardware.plant = \"ethercat\" needs run.clock = \"realtime\" (real drives \
                     run on the wall clock)"
                        .into(),
                );
            }
            let e = &self.hardware.ethercat;
            // The loop waits for a cyclic frame at most this long: within the period.
            if e.frame_timeout_us * 1000 >= self.run.period_ns {
                return bad(format!(
                    "hardware.ethercat.frame_timeout_us ({}) must be less than run.period_ns \
                     ({} ns): a frame waited for longer would take the next period's sample",
                    e.frame_timeout_us, self.run.period_ns
                ));
            }
            // The latch, the sampling frame and the torque's path all fit between the output
            // of one period and the latch of the next (ethercat::driver's SYNC1 and SYNC0).
            let (lead_ns, shift_ns) = (e.input_latch_lead_us * 1000, e.output_shift_us * 1000);
            if lead_ns + shift_ns + MIN_ETHERCAT_SYNC_GAP_NS > self.run.period_ns {
                return bad(format!(
                    "hardware.ethercat.input_latch_lead_us ({}) + \
                     hardware.ethercat.output_shift_us ({}) must leave at least {} us of \
                     run.period_ns ({})",
                    e.input_latch_lead_us,
                    e.output_shift_us,
                    MIN_ETHERCAT_SYNC_GAP_NS / 1000,
                    self.run.period_ns
                ));
            }
            for (i, a) in self.hardware.ethercat.axes.iter().enumerate() {
                // The drive rounds to one per mille of rated: half a step must pass the
                // gate's check of the applied torque.
                let half_step_nm = 0.5e-6 * f64::from(a.rated_torque_mnm) * a.gear_ratio;
                if half_step_nm >= self.safety.applied_tolerance_nm {
                    return bad(format!(
                        "safety.applied_tolerance_nm ({}) must exceed half a torque step of \
                         hardware.ethercat.axes[{i}] ({half_step_nm} N m: rated_torque_mnm / \
                         2000 x gear_ratio)",
                        self.safety.applied_tolerance_nm
                    ));
                }
                if self.safety.torque_limit_nm > a.max_joint_torque_nm() {
                    return bad(format!(
                        "safety.torque_limit_nm ({}) must not exceed the drive's maximum joint \
                         torque ({} N m from hardware.ethercat.axes[{i}].max_torque_permille, \
                         rated_torque_mnm and gear_ratio)",
                        self.safety.torque_limit_nm,
                        a.max_joint_torque_nm()
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Nanoseconds in a microsecond (the unit of the `*_us` keys).
pub const NS_PER_US: u64 = 1_000;
/// Nanoseconds in a millisecond (the unit of the `*_ms` keys).
pub const NS_PER_MS: u64 = 1_000_000;
/// Nanoseconds in a second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// The unit of a duration key, for [`duration_ns`] and its messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Unit {
    /// Microseconds (`*_us`).
    Us,
    /// Milliseconds (`*_ms`).
    Ms,
    /// Control periods of `period_ns` (`*_periods`).
    Periods {
        /// The control period, ns (`run.period_ns`).
        period_ns: u64,
    },
}

impl Unit {
    /// One unit, ns.
    fn ns(self) -> u64 {
        match self {
            Self::Us => NS_PER_US,
            Self::Ms => NS_PER_MS,
            Self::Periods { period_ns } => period_ns,
        }
    }

    /// The unit's name in messages.
    fn name(self) -> &'static str {
        match self {
            Self::Us => "us",
            Self::Ms => "ms",
            Self::Periods { .. } => "periods",
        }
    }
}

/// Checks the duration key `name` = `value` (in `unit`): from `min` to `max` (in `unit`),
/// and converted to ns without wrapping (`checked_mul`: a value whose ns do not fit a `u64`
/// is an error, never a small number). Returns it in ns; the message names the key.
fn duration_ns(name: &str, value: u64, unit: Unit, min: u64, max: u64) -> Result<u64, ConfigError> {
    let u = unit.name();
    if !(min..=max).contains(&value) {
        return Err(ConfigError::Invalid(format!(
            "{name} must be {min} to {max} {u}, got {value}"
        )));
    }
    value.checked_mul(unit.ns()).ok_or_else(|| {
        ConfigError::Invalid(format!(
            "{name} = {value} {u} does not fit in u64 nanoseconds"
        ))
    })
}

/// A validated duration key in ns: `value * unit_ns`, saturating (exact for every value
/// [`StackConfig::validate`] accepts, whose bounds keep it far below `u64::MAX`).
fn validated_ns(value: u64, unit_ns: u64) -> u64 {
    value.saturating_mul(unit_ns)
}

/// `name` must be a finite number > 0.
fn finite_pos(name: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid(format!(
            "{name} must be a finite number > 0, got {v}"
        )))
    }
}

/// `name` must be a finite number >= 0.
fn finite_nonneg(name: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid(format!(
            "{name} must be a finite number >= 0, got {v}"
        )))
    }
}

/// Instance names become part of iceoryx2 service names and file names: keep them simple.
pub fn validate_instance_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 48
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "instance name must be 1 to 48 characters of [A-Za-z0-9_-], got {name:?}"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_defaults_are_valid() {
        StackConfig::default().validate().unwrap();
    }

    #[test]
    fn defaults_round_trip_through_toml() {
        let sut = StackConfig::default();
        let back = StackConfig::from_toml_str(&sut.to_toml_string(), None).unwrap();
        assert_eq!(sut, back);
    }

    #[test]
    fn when_key_is_unknown_expect_error_naming_it() {
        let err = StackConfig::from_toml_str("[run]\nspeed = 3\n", None).unwrap_err();
        assert!(err.to_string().contains("speed"), "{err}");
    }

    #[test]
    fn when_value_has_wrong_type_expect_error() {
        let err = StackConfig::from_toml_str("[run]\nduration_s = \"long\"\n", None).unwrap_err();
        assert!(matches!(err, ConfigError::Parse { .. }), "{err}");
    }

    #[test]
    fn when_limit_exceeds_actuator_expect_error() {
        let err =
            StackConfig::from_toml_str("[safety]\ntorque_limit_nm = 30.0\n", None).unwrap_err();
        assert!(err.to_string().contains("torque_limit_nm"), "{err}");
    }

    #[test]
    fn when_safety_limit_exceeds_the_plants_actuator_limit_expect_error_naming_both_keys() {
        // The plant clamps to safety.torque_limit_nm and saturates at plant.actuator_limit_nm:
        // a gate limit the actuators cannot apply is refused (was compared with
        // robot.tau_max_nm only).
        let err = StackConfig::from_toml_str("[plant]\nactuator_limit_nm = 20.0\n", None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("safety.torque_limit_nm") && err.contains("plant.actuator_limit_nm"),
            "{err}"
        );
        let ok = "[plant]\nactuator_limit_nm = 20.0\n[safety]\ntorque_limit_nm = 20.0\n";
        assert!(StackConfig::from_toml_str(ok, None).is_ok());
    }

    #[test]
    fn when_a_duration_is_beyond_its_bound_or_wraps_in_ns_expect_error_naming_the_key() {
        // 18446744073709552 us * 1000 = 2^64 + 384: it wrapped to 384 ns in release builds.
        for (text, key) in [
            (
                "[safety]\ndeadline_us = 18446744073709552\n",
                "safety.deadline_us",
            ),
            ("[safety]\ndeadline_us = 10001\n", "safety.deadline_us"),
            (
                "[safety]\ncontroller_timeout_ms = 9223372036854775807\n",
                "safety.controller_timeout_ms",
            ),
            (
                "[safety]\ncontroller_timeout_ms = 10001\n",
                "safety.controller_timeout_ms",
            ),
            (
                "[safety]\nsensor_timeout_ms = 18446744073710\n",
                "safety.sensor_timeout_ms",
            ),
            (
                "[safety]\nsensor_timeout_ms = 0\n",
                "safety.sensor_timeout_ms",
            ),
            (
                "[safety.safe_stop]\nkind = \"gravity-damping\"\nduration_ms = 60001\n\
                 damping_nms_per_rad = 0.5\n",
                "safety.safe_stop.duration_ms",
            ),
            (
                "[plant]\nwatchdog_periods = 4294967295\n",
                "plant.watchdog_periods",
            ),
            (
                "[plant]\nwatchdog_periods = 10001\n",
                "plant.watchdog_periods",
            ),
            (
                // 200 periods of 100 ms: 20 s, beyond the 10 s bound.
                "[run]\nperiod_ns = 100000000\n[plant]\nwatchdog_periods = 200\n",
                "plant.watchdog_periods",
            ),
            (
                "[realtime]\nphase_offset_us = 18446744073709552\n",
                "realtime.phase_offset_us",
            ),
            (
                "[realtime]\nsensor_wait_us = 18446744073709552\n",
                "realtime.sensor_wait_us",
            ),
            (
                "[realtime]\nspin_before_wake_us = 18446744073709552\n",
                "realtime.spin_before_wake_us",
            ),
            (
                "[realtime]\nplant_torque_spin_us = 18446744073709552\n",
                "realtime.plant_torque_spin_us",
            ),
            (
                "[control]\nmax_integration_step_periods = 4294967295\n",
                "control.max_integration_step_periods",
            ),
        ] {
            let err = StackConfig::from_toml_str(text, None).unwrap_err();
            assert!(
                matches!(err, ConfigError::Invalid(_)) && err.to_string().contains(key),
                "{text}: {err}"
            );
        }
    }

    #[test]
    fn when_a_duration_is_at_its_bound_expect_accepted_and_converted_exactly() {
        let text = "[safety]\ndeadline_us = 10000\ncontroller_timeout_ms = 10000\n\
                    sensor_timeout_ms = 10000\n[plant]\nwatchdog_periods = 10000\n\
                    [realtime]\nphase_offset_us = 0\nsensor_wait_us = 999\n";
        let sut = StackConfig::from_toml_str(text, None).unwrap();
        assert_eq!(sut.safety.deadline_ns(), 10_000_000);
        assert_eq!(sut.safety.controller_timeout_ns(), 10_000_000_000);
        assert_eq!(sut.safety.sensor_timeout_ns(), 10_000_000_000);
        assert_eq!(sut.plant.watchdog_ns(sut.run.period_ns), 10_000_000_000);
        assert_eq!(sut.realtime.sensor_wait_ns(), 999_000);
        let d = StackConfig::default();
        assert_eq!(d.plant.watchdog_ns(d.run.period_ns), 30_000_000);
        assert_eq!(d.safety.safe_stop.duration_ns(), Some(500_000_000));
        assert_eq!(d.realtime.spin_before_wake_ns(), 50_000);
        assert_eq!(d.realtime.plant_torque_spin_ns(), 150_000);
        assert_eq!(d.realtime.phase_offset_ns(), 0);
    }

    #[test]
    fn when_the_torque_service_gets_a_spare_publisher_expect_it_listed_as_fault_injection() {
        let sut =
            StackConfig::from_toml_str("[fault_injection]\ntorque_spare_publisher = true\n", None)
                .unwrap();
        assert_eq!(
            sut.fault_injection.enabled_names(),
            vec!["torque_spare_publisher"]
        );
    }

    #[test]
    fn when_period_is_negative_expect_error() {
        assert!(StackConfig::from_toml_str("[run]\nperiod_ns = -1\n", None).is_err());
    }

    #[test]
    fn when_duration_is_nan_expect_error() {
        assert!(StackConfig::from_toml_str("[run]\nduration_s = nan\n", None).is_err());
    }

    #[test]
    fn partial_file_keeps_other_defaults() {
        let sut = StackConfig::from_toml_str("[run]\nduration_s = 2.0\n", None).unwrap();
        assert_eq!(sut.run.duration_s, 2.0);
        assert_eq!(sut.plant, PlantConfig::default());
        assert_eq!(sut.cycles(), 2000);
    }

    #[test]
    fn when_no_fault_is_set_expect_fault_injection_disabled() {
        assert!(!StackConfig::default().fault_injection.any_enabled());
        let sut =
            StackConfig::from_toml_str("[fault_injection]\ncontroller_nan_at_cycle = 5\n", None)
                .unwrap();
        assert_eq!(
            sut.fault_injection.enabled_names(),
            vec!["controller_nan_at_cycle"]
        );
    }

    #[test]
    fn when_fault_injection_value_is_bad_expect_error_naming_it() {
        for text in [
            "[fault_injection]\ncontroller_stall_ms = 0\n",
            "[fault_injection]\ncontroller_huge_torque_nm = inf\n",
            "[fault_injection]\ncontroller_exit_code = 0\n",
            "[fault_injection]\nrecorder_stall_ms = 100000\n",
        ] {
            let err = StackConfig::from_toml_str(text, None).unwrap_err();
            assert!(err.to_string().contains("fault_injection."), "{err}");
        }
        assert!(StackConfig::from_toml_str("[fault_injection]\nbogus = 1\n", None).is_err());
    }

    #[test]
    fn when_live_rate_is_zero_or_above_the_loop_expect_error_naming_it() {
        for text in [
            "[live]\nsensor_hz = 0.0\n",
            "[live]\nscene_hz = 2000.0\n",
            "[live]\ntorque_hz = nan\n",
            "[live]\nqueue_samples = 0\n",
            "[live]\nclient_queue_messages = 0\n",
        ] {
            let err = StackConfig::from_toml_str(text, None).unwrap_err();
            assert!(err.to_string().contains("live."), "{text}: {err}");
        }
        assert!(StackConfig::from_toml_str("[live]\nsensor_hz = 1000.0\n", None).is_ok());
    }

    #[test]
    fn when_rate_is_given_expect_decimation_by_seq() {
        // 1 kHz loop: 30 Hz -> every 33rd cycle, 100 Hz -> 10th, full rate -> every cycle.
        assert_eq!(LiveConfig::decimation(30.0, 1_000_000), 33);
        assert_eq!(LiveConfig::decimation(100.0, 1_000_000), 10);
        assert_eq!(LiveConfig::decimation(1000.0, 1_000_000), 1);
        assert_eq!(LiveConfig::decimation(0.5, 1_000_000), 2000);
    }

    #[test]
    fn when_instance_name_has_a_slash_expect_error() {
        assert!(validate_instance_name("a/b").is_err());
        assert!(validate_instance_name("test-01_x").is_ok());
    }
}
