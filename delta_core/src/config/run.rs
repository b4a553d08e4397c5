//! `[run]`: what to run, for how long, under which name.

use serde::{Deserialize, Serialize};

use super::{ConfigError, finite_pos, validate_instance_name};

/// Longest `run.hold_s` and `run.park_hold_s`, s.
pub const MAX_PHASE_HOLD_S: f64 = 600.0;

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
    /// The nominal motion; a payload is added to the plate halfway through the task.
    PayloadStep,
    /// No task motion: enable, approach the task's start pose and hold it until stopped (or
    /// for `run.duration_s`). The first power-up of a commissioning; needs `run.phases`.
    Hold,
    /// The standard pick-and-place test cycle of Delta robots (`[motion.pick_place]`: up
    /// 25 mm, across 305 mm, down 25 mm and back, a payload picked at one end and released at
    /// the other), `cycles` times.
    PickPlace,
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
            Self::Hold => "hold",
            Self::PickPlace => "pick-place",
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
    /// Length of the task in robot time, s (with `phases`, the hold, approach, settle and
    /// park phases come on top).
    pub duration_s: f64,
    /// Control period, ns (1 kHz by default).
    pub period_ns: u64,
    /// Prefix of every iceoryx2 service name, so stacks and tests do not collide.
    pub instance: String,
    /// The run's phases (`crate::phases`): enable and hold the measured pose, approach the
    /// task's start pose, settle, the task, park, then the category-1 stop. `false` is the
    /// paper's protocol: the robot at rest at the start point, the task only (what
    /// `supervisor compare` and `supervisor study` run).
    pub phases: bool,
    /// How long the measured pose is held once the drives are enabled, s (with `phases`).
    pub hold_s: f64,
    /// How long the end pose is held after the task (or after a stop request) before the
    /// category-1 stop, s (with `phases`).
    pub park_hold_s: f64,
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
            phases: true,
            hold_s: 0.5,
            park_hold_s: 0.5,
        }
    }
}

impl RunConfig {
    /// Checks `[run]`; the message names the key.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        finite_pos("run.duration_s", self.duration_s)?;
        if self.duration_s > 86_400.0 {
            return Err(ConfigError::Invalid(format!(
                "run.duration_s must be at most 86400 s, got {}",
                self.duration_s
            )));
        }
        if !(100_000..=100_000_000).contains(&self.period_ns) {
            return Err(ConfigError::Invalid(format!(
                "run.period_ns must be between 100000 (10 kHz) and 100000000 (10 Hz), got {}",
                self.period_ns
            )));
        }
        validate_instance_name(&self.instance).map_err(ConfigError::Invalid)?;
        for (key, v) in [
            ("run.hold_s", self.hold_s),
            ("run.park_hold_s", self.park_hold_s),
        ] {
            if !(v.is_finite() && (0.0..=MAX_PHASE_HOLD_S).contains(&v)) {
                return Err(ConfigError::Invalid(format!(
                    "{key} must be a finite number from 0 to {MAX_PHASE_HOLD_S} s, got {v}"
                )));
            }
        }
        if self.scenario == ScenarioKind::Hold && !self.phases {
            return Err(ConfigError::Invalid(
                "run.scenario = \"hold\" needs run.phases = true (it is the phases without a \
                 task motion)"
                    .into(),
            ));
        }
        Ok(())
    }
}
