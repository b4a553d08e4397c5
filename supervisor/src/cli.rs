//! The command line: `supervisor run | compare | model | doctor`.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};
use delta_core::config::{ClockMode, ControllerKind, ScenarioKind, StackConfig};

/// delta-rt: the hard-real-time control stack of a 3-DOF Delta robot (AFF-ST-SMC).
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the whole stack (plant, controller, gate) and print a summary.
    Run(RunArgs),
    /// Run the three controllers in lockstep through the real processes and print the
    /// paper's table beside the paper's figures.
    Compare(CompareArgs),
    /// Evaluate the robot model at a point (IK/FK, Jacobian, M, G).
    Model(crate::model_cmd::ModelArgs),
    /// Is this PC ready for real time?
    Doctor(crate::doctor::ArgsDoctor),
    /// Control-quality study (gains, velocity estimates, orderings) in process.
    Study(crate::study::ArgsStudy),
    /// Run the realtime stack and print the jitter / latency of every stage (optionally
    /// beside a bare-loop baseline of the machine).
    BenchJitter(crate::bench_jitter::ArgsBenchJitter),
    /// One IPC hop of the stack against a raw iceoryx2 ping-pong (busy and event wake-up).
    BenchIpc(crate::bench_ipc::ArgsBenchIpc),
    /// Lockstep throughput of the multi-process stack (robot s per wall s) vs in-process.
    BenchLockstep(crate::bench_lockstep::ArgsBenchLockstep),
}

/// `--clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockArg {
    /// Wall clock, real deadlines.
    Realtime,
    /// Virtual time, deterministic, as fast as IPC allows.
    Lockstep,
}

/// `--scenario`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ScenarioArg {
    /// 2.5 G pick-and-place.
    Nominal,
    /// 10 G pick-and-place.
    HighSpeed,
    /// Nominal with a payload added halfway.
    PayloadStep,
}

/// `--controller`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerArg {
    /// Standard super-twisting SMC (eq. 10).
    StSmc,
    /// Feedforward ST-SMC (eq. 12-13).
    FfStSmc,
    /// Adaptive feedforward ST-SMC (eq. 15-16).
    AffStSmc,
}

impl From<ClockArg> for ClockMode {
    fn from(v: ClockArg) -> Self {
        match v {
            ClockArg::Realtime => ClockMode::Realtime,
            ClockArg::Lockstep => ClockMode::Lockstep,
        }
    }
}

impl From<ScenarioArg> for ScenarioKind {
    fn from(v: ScenarioArg) -> Self {
        match v {
            ScenarioArg::Nominal => ScenarioKind::Nominal,
            ScenarioArg::HighSpeed => ScenarioKind::HighSpeed,
            ScenarioArg::PayloadStep => ScenarioKind::PayloadStep,
        }
    }
}

impl From<ControllerArg> for ControllerKind {
    fn from(v: ControllerArg) -> Self {
        match v {
            ControllerArg::StSmc => ControllerKind::StSmc,
            ControllerArg::FfStSmc => ControllerKind::FfStSmc,
            ControllerArg::AffStSmc => ControllerKind::AffStSmc,
        }
    }
}

/// Options shared by the commands that load a configuration.
#[derive(Debug, Clone, clap::Args)]
pub struct ConfigArgs {
    /// TOML configuration on top of the embedded defaults (flags override it).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Instance name: prefix of every iceoryx2 service (default from the config: delta).
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
}

/// `supervisor run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Clock mode [default: realtime, or the config's run.clock].
    #[arg(long, value_enum)]
    pub clock: Option<ClockArg>,
    /// Scenario [default: nominal].
    #[arg(long, value_enum)]
    pub scenario: Option<ScenarioArg>,
    /// Control law [default: aff-st-smc].
    #[arg(long, value_enum)]
    pub controller: Option<ControllerArg>,
    /// Robot time to run, s [default: 10].
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
    /// Configuration and instance.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print exactly one JSON object instead of the text summary.
    #[arg(long)]
    pub json: bool,
    /// Record every topic to this MCAP file [default:
    /// runs/<YYYYmmdd-HHMMSS>-<controller>-<scenario>.mcap].
    #[arg(long, value_name = "PATH", conflicts_with = "no_record")]
    pub record: Option<PathBuf>,
    /// Do not record (no recorder process).
    #[arg(long)]
    pub no_record: bool,
    /// Allow a configuration whose `[fault_injection]` arms faults (a test feature; without
    /// this flag such a configuration is refused with exit code 2).
    #[arg(long)]
    pub allow_fault_injection: bool,
}

/// `supervisor compare`.
#[derive(Debug, Clone, clap::Args)]
pub struct CompareArgs {
    /// Scenario [default: nominal].
    #[arg(long, value_enum)]
    pub scenario: Option<ScenarioArg>,
    /// Robot time per controller, s [default: 10].
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
    /// Configuration and instance.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print exactly one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Loads the embedded defaults, then the file, then validates.
pub fn load_config(args: &ConfigArgs) -> Result<StackConfig, delta_core::config::ConfigError> {
    let mut cfg = match &args.config {
        Some(p) => StackConfig::from_file(p)?,
        None => StackConfig::default(),
    };
    if let Some(i) = &args.instance {
        cfg.run.instance = i.clone();
    }
    cfg.validate()?;
    Ok(cfg)
}

/// The configuration of `supervisor run`: defaults < file < flags.
pub fn run_config(args: &RunArgs) -> Result<StackConfig, delta_core::config::ConfigError> {
    let mut cfg = load_config(&args.config)?;
    if let Some(c) = args.clock {
        cfg.run.clock = c.into();
    }
    if let Some(s) = args.scenario {
        cfg.run.scenario = s.into();
    }
    if let Some(c) = args.controller {
        cfg.run.controller = c.into();
    }
    if let Some(d) = args.duration_s {
        cfg.run.duration_s = d;
    }
    cfg.validate()?;
    Ok(cfg)
}
