//! `[run]`: what to run, for how long, under which name.

use serde::{Deserialize, Serialize};

use super::{ConfigError, finite_pos, validate_instance_name};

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
        Ok(())
    }
}
