//! The stack's configuration: one serde tree, embedded defaults, TOML on disk, strict checks.
//!
//! Every process of the stack reads the same resolved [`StackConfig`] (the supervisor writes
//! it to a file and hands the path to its children), so a run is described by one document,
//! which also goes into the log's metadata. Unknown keys are errors (`deny_unknown_fields`);
//! every value is checked by [`StackConfig::validate`] before anything moves.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::params::RobotParams;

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

/// How time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockMode {
    /// Wall clock: the plant samples at T0 + k periods, deadlines are real.
    Realtime,
    /// Virtual time: each process waits for its peer; deterministic, as fast as IPC allows.
    Lockstep,
}

/// The reference motion and what happens to the plant during the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScenarioKind {
    /// Pick-and-place at 2.5 G peak acceleration (paper, scenario 1).
    Nominal,
    /// Pick-and-place at 10 G peak acceleration (paper, scenario 2).
    HighSpeed,
    /// The nominal motion; a payload is added to the plate halfway through the run.
    PayloadStep,
}

/// The control law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// Standard super-twisting SMC, paper eq. 10.
    StSmc,
    /// Feedforward super-twisting SMC, paper eq. 12-13.
    FfStSmc,
    /// Adaptive feedforward super-twisting SMC, paper eq. 15-16.
    AffStSmc,
}

impl ControllerKind {
    /// All three, in the paper's table order.
    pub const ALL: [ControllerKind; 3] = [Self::StSmc, Self::FfStSmc, Self::AffStSmc];

    /// The name used on the command line and in logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::StSmc => "st-smc",
            Self::FfStSmc => "ff-st-smc",
            Self::AffStSmc => "aff-st-smc",
        }
    }
}

impl ScenarioKind {
    /// The name used on the command line and in logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Nominal => "nominal",
            Self::HighSpeed => "high-speed",
            Self::PayloadStep => "payload-step",
        }
    }
}

impl ClockMode {
    /// The name used on the command line and in logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

/// What to run, for how long, under which name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Realtime or lockstep.
    pub clock: ClockMode,
    /// Reference motion and plant events.
    pub scenario: ScenarioKind,
    /// Control law.
    pub controller: ControllerKind,
    /// Length of the run in robot time, s.
    pub duration_s: f64,
    /// Control period, ns (1 kHz by default).
    pub period_ns: u64,
    /// Prefix of every iceoryx2 service name, so stacks and tests do not collide.
    pub instance: String,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            clock: ClockMode::Realtime,
            scenario: ScenarioKind::Nominal,
            controller: ControllerKind::AffStSmc,
            duration_s: 10.0,
            period_ns: 1_000_000,
            instance: "delta".into(),
        }
    }
}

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

/// How joint velocity is estimated from the measured (quantised) angle. The same estimate
/// feeds all three control laws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum VelocityEstimatorConfig {
    /// `(q_k - q_{k-1}) / dt`: lags by half a period.
    BackwardDifference,
    /// Backward difference of the tracking error, `e_dot = (e_k - e_{k-1}) / dt`, so the
    /// reference's own half-period lag cancels.
    ErrorDifference,
    /// The error difference (as `ErrorDifference`) through a first-order low-pass filter.
    Filtered {
        /// Cut-off frequency, Hz.
        cutoff_hz: f64,
    },
    /// Levant's robust exact differentiator (super-twisting family), first order, applied to
    /// the tracking error `e = qd - q` (`crate::control::VelocityEstimator`).
    Levant {
        /// Bound on the second derivative of the differentiated signal `e`, rad/s^2.
        lipschitz_radps2: f64,
    },
}

/// Gains of the standard ST-SMC (paper eq. 10). `k1`, `k2` multiply `M(q)`, so they are
/// accelerations (MODEL.md's pitfalls).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StSmcGains {
    /// `k1` of eq. 10, on `|s|^(1/2) sign(s)`, rad^(1/2) s^(-3/2).
    pub k1: f64,
    /// `k2` of eq. 10, on the integral of `sign(s)`, rad/s^3.
    pub k2: f64,
}

/// Gains of the feedforward laws (paper eq. 12-13, Table II).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FfStSmcGains {
    /// `K1` on `s`, N m s/rad.
    pub k1: f64,
    /// `K2` on `|s|^(1/2) sign(s)`, N m (s/rad)^(1/2).
    pub k2: f64,
    /// `K3`: `w_dot = K3 sign(s)`, N m/s.
    pub k3: f64,
}

/// Which parameters the adaptive law estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AdaptMode {
    /// Only `m_tp` (the paper's choice); the others stay at their nominal values.
    MTp,
    /// All of `[I_arm, m_tp, m_req]`, each with its own gain.
    All,
}

/// The adaptive law (paper eq. 15-16).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AffStSmcConfig {
    /// Feedback gains, as for FF-ST-SMC.
    pub gains: FfStSmcGains,
    /// Which parameters adapt.
    pub adapt: AdaptMode,
    /// Adaptation gains `Xi` for `[I_arm, m_tp, m_req]` (only `m_tp`'s is used in `m-tp` mode).
    pub xi: [f64; 3],
    /// Initial estimate of `m_tp`, kg; `None` (the default) starts from the nominal model's
    /// `m_tp`, the prior FF-ST-SMC uses too. The paper starts from 0 (`Some(0.0)`), a study
    /// variant: it costs a transient of several seconds at 2.5 G (docs/CONTROL_STUDY.md).
    pub m_tp_initial_kg: Option<f64>,
    /// Lower bounds of the estimates `[I_arm, m_tp, m_req]` (projection).
    pub theta_min: [f64; 3],
    /// Upper bounds of the estimates `[I_arm, m_tp, m_req]` (projection).
    pub theta_max: [f64; 3],
    /// Leakage (sigma-modification) rate towards the nominal values, 1/s; 0 disables it.
    pub leakage_per_s: f64,
}

/// Gains and options of the three control laws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// `lambda` of the sliding surface `s = e_dot + lambda e`, 1/s; shared by all three laws.
    pub lambda_per_s: f64,
    /// The velocity estimate shared by all three laws.
    pub velocity: VelocityEstimatorConfig,
    /// Standard ST-SMC.
    pub st_smc: StSmcGains,
    /// FF-ST-SMC.
    pub ff_st_smc: FfStSmcGains,
    /// AFF-ST-SMC.
    pub aff_st_smc: AffStSmcConfig,
    /// Largest integration step of the laws' integral states (the super-twisting `w`, ST-SMC's
    /// `k2 int sign(s)`, the AFF-ST-SMC estimate), in control periods (at least 1). After a
    /// gap of `n` periods (the controller stalled, samples were lost) the states advance by
    /// `min(n, this) * period`; the velocity estimate always divides by the real elapsed time.
    /// The default, 1, keeps the discrete law's forward-Euler step at one period whatever the
    /// gap: a gap's error comes from the torque held while the controller was away, not from a
    /// perturbation or a parameter error, and integrating the post-gap `s` over the whole gap
    /// winds the states up (docs/CONTROL_STUDY.md, "After a controller stall"). Without gaps
    /// the value changes nothing.
    pub max_integration_step_periods: u32,
}

/// How the simulated robot differs from the controller's nominal model (MODEL.md, "The plant
/// is not the nominal model"), and how it is integrated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Payload on the plate unknown to the nominal model, kg.
    pub payload_kg: f64,
    /// Factor on the nominal `I_arm`.
    pub i_arm_scale: f64,
    /// Factor on the nominal `m_req`.
    pub m_req_scale: f64,
    /// Viscous friction at each actuator, N m s/rad.
    pub viscous_friction_nms_per_rad: f64,
    /// Coulomb friction at each actuator, N m.
    pub coulomb_friction_nm: f64,
    /// Encoder resolution, bits per turn; 0 means no quantisation.
    pub encoder_bits: u32,
    /// Standard deviation of white measurement noise on the angles, rad; 0 disables it.
    pub noise_std_rad: f64,
    /// Seed of the noise generator (runs are deterministic for a given seed).
    pub noise_seed: u64,
    /// RK4 substeps per control period.
    pub substeps: u32,
    /// Actuator torque saturation, N m.
    pub actuator_limit_nm: f64,
    /// Initial Cartesian offset of the plate from the trajectory's start point, m.
    pub initial_offset_m: [f64; 3],
    /// No fresh gated torque for this many periods: the plant's watchdog turns torque off.
    /// Must exceed `safety.max_consecutive_misses`, so that the supervisor (which can stop
    /// gracefully) reacts first; the watchdog is the last line when the supervisor is gone.
    pub watchdog_periods: u32,
    /// Lower mechanical stop of every rear arm, rad (q positive upward). The default, -0.96
    /// rad (-55 deg), is 20 deg below the lowest angle of the nominal and 10 G references
    /// (-34.6 deg); with every joint in `[q_min_rad, q_max_rad]` the plate is far from both
    /// singularities (cond(M) <= 2.7 over the whole box), so a robot that falls with torque
    /// off comes to rest on the stops instead of reaching a singular configuration.
    pub q_min_rad: f64,
    /// Upper mechanical stop of every rear arm, rad. The default, 0.61 rad (35 deg), is 34 deg
    /// above the highest reference angle (1.1 deg).
    pub q_max_rad: f64,
    /// Stiffness of the stops, N m/rad: beyond a stop by `p` rad the joint feels
    /// `-stop_stiffness p - stop_damping q_dot`, and never a pull (the stop only pushes). The
    /// default, 1e4 N m/rad, lets gravity press a joint about 1e-4 rad into its stop and keeps
    /// the contact frequency (about 1 kHz with the arm inertia) well inside the RK4 substep's
    /// accuracy; 0 disables the stops.
    pub stop_stiffness_nm_per_rad: f64,
    /// Damping of the stops while in contact, N m s/rad (default 10: about 0.25 to 0.5 of
    /// critical damping with the arm inertia, so an impact does not bounce forever).
    pub stop_damping_nms_per_rad: f64,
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
}

/// Real-time set-up of the processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Core the controller's loop is pinned to; `None` leaves it free.
    pub controller_core: Option<usize>,
    /// SCHED_FIFO priority of the controller (1-99).
    pub controller_priority: u8,
    /// Core of the supervisor's gate; `None` leaves it free. By default the controller's
    /// core: the controller's notification then wakes the gate without a cross-core wake-up
    /// (on a kernel without full preemption those wait for the other core's kernel code).
    pub supervisor_core: Option<usize>,
    /// SCHED_FIFO priority of the supervisor's gate (1-99). Above the controller's and the
    /// plant's: the monitor preempts what it monitors (a runaway controller cannot starve the
    /// gate on their shared core), and the event-driven gate works a few us per cycle.
    pub supervisor_priority: u8,
    /// Core of the plant simulator / hardware driver (and housekeeping); `None`: free.
    pub plant_core: Option<usize>,
    /// SCHED_FIFO priority of the plant simulator / driver (1-99), below the supervisor's.
    pub plant_priority: u8,
    /// Lock all memory (`mlockall`) in the real-time processes.
    pub lock_memory: bool,
    /// Hold `/dev/cpu_dma_latency` at 0 while running.
    pub hold_dma_latency: bool,
    /// The controller wakes this long after the plant's sampling instant, us.
    pub phase_offset_us: u64,
    /// After waking, the controller polls for sensor sample k for at most this long, us.
    pub sensor_wait_us: u64,
    /// The controller's wake-up and the plant's sampling instant: sleep until this long
    /// before the time, then spin on the clock, us (0: plain sleep). PLATFORM.md: 50 us of
    /// spin takes the median wake-up error from ~24 us to ~0.1 us for ~5 % of a core.
    pub spin_before_wake_us: u64,
    /// After publishing sample k the plant busy-polls for gated torque k for at most this long,
    /// then waits on the `torque/ready` event for the rest of the period, us (0: event only).
    pub plant_torque_spin_us: u64,
    /// Fail instead of warning when a real-time setting cannot be obtained.
    pub require: bool,
}

/// The recorder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// MCAP chunk size, bytes.
    pub chunk_size_bytes: u64,
    /// The file is flushed (the open chunk closed) at least this often, ms.
    pub flush_interval_ms: u64,
    /// Subscriber buffer per topic, samples.
    pub buffer_samples: u64,
    /// Publish `/tf` and `/delta/scene` every this many cycles (1 = every cycle).
    pub scene_decimation: u32,
    /// A recorder death latches `recorder-dead` and stops the robot (safe stop). When false
    /// (the default) the run goes on without a log: the control loop never depends on the
    /// recorder; the run still ends with exit code 1 and `recorder-failed` in its summary, and
    /// `recorder recover` restores the log up to the death.
    pub required: bool,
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
    /// Test-only fault injection (all off by default; `supervisor run` refuses a config that
    /// enables any fault unless given `--allow-fault-injection`).
    pub fault_injection: FaultInjectionConfig,
}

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
        .collect()
    }

    fn validate(&self) -> Result<(), ConfigError> {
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

impl StackConfig {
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

    /// Number of control cycles of the run.
    pub fn cycles(&self) -> u64 {
        (self.run.duration_s * 1e9 / self.run.period_ns as f64).round() as u64
    }

    /// Control period, s.
    pub fn period_s(&self) -> f64 {
        self.run.period_ns as f64 * 1e-9
    }

    /// Checks every value; the message names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let finite_pos = |name: &str, v: f64| -> Result<(), ConfigError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::Invalid(format!(
                    "{name} must be a finite number > 0, got {v}"
                )))
            }
        };
        let finite_nonneg = |name: &str, v: f64| -> Result<(), ConfigError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(ConfigError::Invalid(format!(
                    "{name} must be a finite number >= 0, got {v}"
                )))
            }
        };

        // run
        finite_pos("run.duration_s", self.run.duration_s)?;
        if self.run.duration_s > 86_400.0 {
            return bad(format!(
                "run.duration_s must be at most 86400 s, got {}",
                self.run.duration_s
            ));
        }
        if !(100_000..=100_000_000).contains(&self.run.period_ns) {
            return bad(format!(
                "run.period_ns must be between 100000 (10 kHz) and 100000000 (10 Hz), got {}",
                self.run.period_ns
            ));
        }
        validate_instance_name(&self.run.instance).map_err(ConfigError::Invalid)?;

        // robot
        self.robot.validate().map_err(ConfigError::Invalid)?;

        // trajectory
        finite_pos("trajectory.semi_axis_x_m", self.trajectory.semi_axis_x_m)?;
        finite_pos("trajectory.semi_axis_z_m", self.trajectory.semi_axis_z_m)?;
        finite_pos(
            "trajectory.nominal_peak_accel_g",
            self.trajectory.nominal_peak_accel_g,
        )?;
        finite_pos(
            "trajectory.high_speed_peak_accel_g",
            self.trajectory.high_speed_peak_accel_g,
        )?;
        finite_nonneg(
            "trajectory.payload_step_kg",
            self.trajectory.payload_step_kg,
        )?;
        let f = self.trajectory.payload_step_at_fraction;
        if !(f.is_finite() && (0.0..=1.0).contains(&f)) {
            return bad(format!(
                "trajectory.payload_step_at_fraction must be within [0, 1], got {f}"
            ));
        }

        // control
        finite_pos("control.lambda_per_s", self.control.lambda_per_s)?;
        match self.control.velocity {
            VelocityEstimatorConfig::Filtered { cutoff_hz } => {
                finite_pos("control.velocity.cutoff_hz", cutoff_hz)?
            }
            VelocityEstimatorConfig::Levant { lipschitz_radps2 } => {
                finite_pos("control.velocity.lipschitz_radps2", lipschitz_radps2)?
            }
            _ => {}
        }
        if self.control.max_integration_step_periods == 0 {
            return bad("control.max_integration_step_periods must be at least 1".into());
        }
        finite_nonneg("control.st_smc.k1", self.control.st_smc.k1)?;
        finite_nonneg("control.st_smc.k2", self.control.st_smc.k2)?;
        for (name, g) in [
            ("control.ff_st_smc", self.control.ff_st_smc),
            ("control.aff_st_smc.gains", self.control.aff_st_smc.gains),
        ] {
            finite_nonneg(&format!("{name}.k1"), g.k1)?;
            finite_nonneg(&format!("{name}.k2"), g.k2)?;
            finite_nonneg(&format!("{name}.k3"), g.k3)?;
        }
        let aff = &self.control.aff_st_smc;
        for i in 0..3 {
            finite_nonneg(&format!("control.aff_st_smc.xi[{i}]"), aff.xi[i])?;
            if !(aff.theta_min[i].is_finite()
                && aff.theta_max[i].is_finite()
                && aff.theta_min[i] <= aff.theta_max[i])
            {
                return bad(format!(
                    "control.aff_st_smc.theta_min[{i}] must be finite and <= theta_max[{i}]"
                ));
            }
        }
        if aff.m_tp_initial_kg.is_some_and(|m| !m.is_finite()) {
            return bad("control.aff_st_smc.m_tp_initial_kg must be finite".into());
        }
        finite_nonneg("control.aff_st_smc.leakage_per_s", aff.leakage_per_s)?;

        // plant
        let p = &self.plant;
        finite_nonneg("plant.payload_kg", p.payload_kg)?;
        finite_pos("plant.i_arm_scale", p.i_arm_scale)?;
        finite_pos("plant.m_req_scale", p.m_req_scale)?;
        finite_nonneg(
            "plant.viscous_friction_nms_per_rad",
            p.viscous_friction_nms_per_rad,
        )?;
        finite_nonneg("plant.coulomb_friction_nm", p.coulomb_friction_nm)?;
        if p.encoder_bits > 32 {
            return bad(format!(
                "plant.encoder_bits must be 0 (off) to 32, got {}",
                p.encoder_bits
            ));
        }
        finite_nonneg("plant.noise_std_rad", p.noise_std_rad)?;
        if !(1..=1000).contains(&p.substeps) {
            return bad(format!(
                "plant.substeps must be 1 to 1000, got {}",
                p.substeps
            ));
        }
        finite_pos("plant.actuator_limit_nm", p.actuator_limit_nm)?;
        if p.initial_offset_m.iter().any(|v| !v.is_finite()) {
            return bad("plant.initial_offset_m must be finite".into());
        }
        if p.watchdog_periods == 0 {
            return bad("plant.watchdog_periods must be at least 1".into());
        }
        if p.watchdog_periods <= self.safety.max_consecutive_misses {
            return bad(format!(
                "plant.watchdog_periods ({}) must exceed safety.max_consecutive_misses ({}): \
                 the supervisor's graceful safe stop must react before the plant's last-resort \
                 torque-off",
                p.watchdog_periods, self.safety.max_consecutive_misses
            ));
        }
        if !(p.q_min_rad.is_finite() && p.q_max_rad.is_finite() && p.q_min_rad < p.q_max_rad) {
            return bad(format!(
                "plant.q_min_rad ({}) must be finite and below plant.q_max_rad ({})",
                p.q_min_rad, p.q_max_rad
            ));
        }
        finite_nonneg(
            "plant.stop_stiffness_nm_per_rad",
            p.stop_stiffness_nm_per_rad,
        )?;
        finite_nonneg("plant.stop_damping_nms_per_rad", p.stop_damping_nms_per_rad)?;

        // safety
        let s = &self.safety;
        finite_pos("safety.torque_limit_nm", s.torque_limit_nm)?;
        if s.torque_limit_nm > self.robot.tau_max_nm {
            return bad(format!(
                "safety.torque_limit_nm ({}) must not exceed the actuator's limit robot.tau_max_nm ({})",
                s.torque_limit_nm, self.robot.tau_max_nm
            ));
        }
        finite_nonneg("safety.limit_tolerance_nm", s.limit_tolerance_nm)?;
        if s.deadline_us == 0 || s.deadline_us * 1000 > self.run.period_ns * 10 {
            return bad(format!(
                "safety.deadline_us must be > 0 and at most 10 periods, got {}",
                s.deadline_us
            ));
        }
        if s.max_consecutive_misses == 0 {
            return bad("safety.max_consecutive_misses must be at least 1".into());
        }
        if s.controller_timeout_ms == 0 {
            return bad("safety.controller_timeout_ms must be at least 1".into());
        }
        if s.sensor_timeout_ms == 0 {
            return bad("safety.sensor_timeout_ms must be at least 1".into());
        }
        if let SafeStopConfig::GravityDamping {
            duration_ms,
            damping_nms_per_rad,
        } = s.safe_stop
        {
            finite_nonneg("safety.safe_stop.damping_nms_per_rad", damping_nms_per_rad)?;
            if duration_ms > 60_000 {
                return bad("safety.safe_stop.duration_ms must be at most 60000".into());
            }
        }

        // realtime
        let r = &self.realtime;
        for (name, prio) in [
            ("realtime.controller_priority", r.controller_priority),
            ("realtime.supervisor_priority", r.supervisor_priority),
            ("realtime.plant_priority", r.plant_priority),
        ] {
            if !(1..=99).contains(&prio) {
                return bad(format!("{name} must be 1 to 99, got {prio}"));
            }
        }
        if r.supervisor_priority <= r.controller_priority.max(r.plant_priority) {
            return bad(format!(
                "realtime.supervisor_priority ({}) must be above realtime.controller_priority \
                 ({}) and realtime.plant_priority ({}): the gate must preempt the processes it \
                 monitors",
                r.supervisor_priority, r.controller_priority, r.plant_priority
            ));
        }
        if r.phase_offset_us * 1000 >= self.run.period_ns {
            return bad("realtime.phase_offset_us must be shorter than the period".into());
        }
        if (r.phase_offset_us + r.sensor_wait_us) * 1000 >= self.run.period_ns {
            return bad(
                "realtime.phase_offset_us + realtime.sensor_wait_us must be shorter than the period"
                    .into(),
            );
        }
        if r.spin_before_wake_us * 1000 >= self.run.period_ns {
            return bad("realtime.spin_before_wake_us must be shorter than the period".into());
        }
        if r.plant_torque_spin_us * 1000 >= self.run.period_ns {
            return bad("realtime.plant_torque_spin_us must be shorter than the period".into());
        }

        // recorder
        let rec = &self.recorder;
        if rec.chunk_size_bytes < 1024 {
            return bad("recorder.chunk_size_bytes must be at least 1024".into());
        }
        if rec.flush_interval_ms == 0 || rec.flush_interval_ms > 1000 {
            return bad("recorder.flush_interval_ms must be 1 to 1000".into());
        }
        if rec.buffer_samples == 0 {
            return bad("recorder.buffer_samples must be at least 1".into());
        }
        if rec.scene_decimation == 0 {
            return bad("recorder.scene_decimation must be at least 1".into());
        }
        self.fault_injection.validate()?;
        Ok(())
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

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            lambda_per_s: 360.0,
            // The study's choice (docs/CONTROL_STUDY.md): differentiate the error, so the
            // backward difference's half-period lag of the reference cancels.
            velocity: VelocityEstimatorConfig::ErrorDifference,
            st_smc: StSmcGains::default(),
            ff_st_smc: FfStSmcGains::default(),
            aff_st_smc: AffStSmcConfig::default(),
            max_integration_step_periods: 1,
        }
    }
}

impl Default for StSmcGains {
    /// The fair-baseline rule of docs/CONTROL_STUDY.md, "equal feedback": the standard
    /// ST-SMC gets the same super-twisting gains *in torque units* as FF-/AFF-ST-SMC (Table
    /// II's `K2 = 1.5`, `K3 = 2`) at the start point of the path, where the nominal mass
    /// matrix has the mean diagonal `m = 0.0191 kg m^2`: `k1 = K2 / m = 78.6`,
    /// `k2 = K3 / m = 104.7` (eq. 10 multiplies them by `M(q)`). Table II's printed "K2 =
    /// 0.05, K3 = 1.5" are not usable in SI units (RMSE_T > 100 mm in simulation). The
    /// alternative rule from super-twisting theory (`k1 = 1.5 sqrt(L)`, `k2 = 1.1 L`, `L` the
    /// bound of the perturbation's rate, [`crate::control::rule_gains`]) gives about
    /// `k1 = 99`, `k2 = 4834` at 10 G and makes ST-SMC the best of the three in this
    /// rigid, delay-free simulation; the study reports both.
    fn default() -> Self {
        Self {
            k1: 78.6,
            k2: 104.7,
        }
    }
}

impl Default for FfStSmcGains {
    /// The paper's Table II in SI units.
    fn default() -> Self {
        Self {
            k1: 0.25,
            k2: 1.5,
            k3: 2.0,
        }
    }
}

impl Default for AffStSmcConfig {
    /// Table II's feedback gains, adapting `m_tp` only (the paper's law), starting from the
    /// nominal `m_tp` (the prior FF-ST-SMC has; the paper's start from 0 is a study variant
    /// that costs a 4-6 s transient at 2.5 G and doubles the whole-run RMSE_T), with
    /// `Xi(m_tp) = 0.3` kg s/(N m rad) instead of Table II's 0.1 (docs/CONTROL_STUDY.md):
    /// 0.1 is too slow (payload step: 0.38 of the 0.44 kg reached after 5 s); above 0.3 the
    /// estimate no longer settles at 10 G (it keeps wandering by more than 5 %, while the
    /// tracking improves by at most 0.007 mm), and from 0 the 10 G run faults at Xi = 1, a
    /// factor 3 above. Bounds keep the estimates physical.
    fn default() -> Self {
        Self {
            gains: FfStSmcGains::default(),
            adapt: AdaptMode::MTp,
            xi: [0.0, 0.3, 0.0],
            m_tp_initial_kg: None,
            theta_min: [0.0, 0.0, 0.0],
            theta_max: [0.1, 2.0, 0.2],
            leakage_per_s: 0.0,
        }
    }
}

impl Default for PlantConfig {
    /// The default mismatch of the model issue.
    fn default() -> Self {
        Self {
            payload_kg: 0.05,
            i_arm_scale: 1.10,
            m_req_scale: 1.10,
            viscous_friction_nms_per_rad: 0.02,
            coulomb_friction_nm: 0.05,
            encoder_bits: 17,
            noise_std_rad: 0.0,
            noise_seed: 1,
            substeps: 10,
            actuator_limit_nm: 23.0,
            initial_offset_m: [0.0, 0.0, 0.0],
            watchdog_periods: 30,
            q_min_rad: -0.96,
            q_max_rad: 0.61,
            stop_stiffness_nm_per_rad: 1e4,
            stop_damping_nms_per_rad: 10.0,
        }
    }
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
        }
    }
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            controller_core: Some(1),
            controller_priority: 80,
            supervisor_core: Some(1),
            supervisor_priority: 85,
            plant_core: Some(0),
            plant_priority: 70,
            lock_memory: true,
            hold_dma_latency: true,
            phase_offset_us: 0,
            sensor_wait_us: 300,
            spin_before_wake_us: 50,
            plant_torque_spin_us: 150,
            require: false,
        }
    }
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            chunk_size_bytes: 256 * 1024,
            flush_interval_ms: 500,
            buffer_samples: 2048,
            scene_decimation: 10,
            required: false,
        }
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
    fn when_instance_name_has_a_slash_expect_error() {
        assert!(validate_instance_name("a/b").is_err());
        assert!(validate_instance_name("test-01_x").is_ok());
    }
}
