//! The command line: every subcommand and its arguments (clap), and the configuration
//! resolution (defaults < TOML file < flags). It imports nothing from the rest of the crate:
//! the commands import their arguments from here.

use std::path::PathBuf;

use clap::{ArgGroup, Args, Parser, Subcommand, ValueEnum};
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
    Model(ModelArgs),
    /// Is this PC ready for real time?
    Doctor(ArgsDoctor),
    /// Control-quality study (gains, velocity estimates, orderings) in process.
    Study(ArgsStudy),
    /// Run the realtime stack and print the jitter / latency of every stage (optionally
    /// beside a bare-loop baseline of the machine).
    BenchJitter(ArgsBenchJitter),
    /// One IPC hop of the stack against a raw iceoryx2 ping-pong (busy and event wake-up).
    BenchIpc(ArgsBenchIpc),
    /// Lockstep throughput of the multi-process stack (robot s per wall s) vs in-process.
    BenchLockstep(ArgsBenchLockstep),
    /// Replay a recorded run's samples through the controller: bit-exact check of its
    /// commands, or (with --controller / --config) an open-loop what-if.
    Replay(ArgsReplay),
    /// Identify the robot's model (Theta = [I_arm, m_tp, m_req], viscous and Coulomb
    /// friction) from a recorded run (--from LOG.mcap) or from an excitation run (--excite:
    /// IN PROCESS ONLY, on the simulated plant of [plant], not through the stack's processes);
    /// writes the [model] snippet (LOG.model.toml) and a plot (LOG.torque_fit.svg) beside the
    /// log. Exit 0: fitted; 1: the fit does not describe a Delta robot (no snippet); 2: bad
    /// input.
    Identify(ArgsIdentify),
    /// Ask the running stack of an instance to stop (stop category 1: the safe stop, then
    /// torque off; not a fault), as Ctrl-C does.
    Stop(ArgsControl),
    /// The e-stop input of the running stack of an instance: `emergency-stop` latched for the
    /// run, stop category `safety.estop_category`.
    Estop(ArgsControl),
    /// EtherCAT drives: read the bus (`scan`), check the drives at first power-up (`check`).
    #[command(subcommand)]
    Ethercat(EthercatCommand),
}

/// `supervisor ethercat ...`.
#[derive(Debug, Subcommand)]
pub enum EthercatCommand {
    /// Read the bus, as IgH's `ethercat slaves -v` or SOEM's slaveinfo: per device its
    /// position, state, SII identity and name, mailbox protocols, DC support, PDO assignment
    /// and mapping, 0x1000 and the torque objects (0x6072, 0x60E0/0x60E1, 0x6076), and what
    /// the driver would do with it. Read-only: no drive is enabled, nothing is written to a
    /// drive's objects. Exit 0: a start would get past the drives' set-up; 1: it would be
    /// refused (the reason is printed); 2: bad input.
    Scan(ArgsEthercatScan),
    /// The first power-up check, one axis at a time: the drive alone enabled, a small torque
    /// pulse each way (5 % of the limit, at most 200 ms, stopped after 0.05 rad), the motion
    /// measured: the torque's sign against the encoder and `direction`, the counts per radian
    /// against `counts_per_rev` and `gear_ratio`, torque actual against the command. THE ROBOT
    /// MOVES: refused without --workspace-clear. Exit 0: all agree; 1: something disagrees
    /// (the configuration key to change is named); 2: bad input (nothing enabled).
    Check(ArgsEthercatCheck),
}

/// `supervisor ethercat scan --interface IF [--config FILE] [--json]`.
#[derive(Debug, Clone, Args)]
pub struct ArgsEthercatScan {
    /// The bus's network interface.
    #[arg(long, value_name = "IF")]
    pub interface: String,
    /// The configuration whose `[hardware.ethercat]` axes and keys the driver would use
    /// (default: the embedded defaults).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor ethercat check --interface IF --workspace-clear [--axis N] [--torque-nm T]
/// [--config FILE] [--json]`.
#[derive(Debug, Clone, Args)]
pub struct ArgsEthercatCheck {
    /// The bus's network interface.
    #[arg(long, value_name = "IF")]
    pub interface: String,
    /// Check this axis only (0, 1 or 2; default: the three, one after the other).
    #[arg(long, value_name = "N")]
    pub axis: Option<usize>,
    /// The pulse's joint torque, N m (default: 5 % of the smaller of safety.torque_limit_nm
    /// and the drives' maximum).
    #[arg(long, value_name = "T")]
    pub torque_nm: Option<f64>,
    /// Says that the robot's workspace is clear: each axis moves (up to 0.05 rad each way).
    /// Without it the check refuses to start.
    #[arg(long)]
    pub workspace_clear: bool,
    /// The configuration of the axes (`[hardware.ethercat]`, `[robot]` for the inertia).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The configuration of `supervisor ethercat scan|check`: defaults < file, the bus on
/// `interface`, the EtherCAT plant in realtime (as `supervisor run --plant ethercat`).
pub fn ethercat_config(
    config: Option<&std::path::Path>,
    interface: &str,
) -> Result<StackConfig, delta_core::config::ConfigError> {
    let mut cfg = match config {
        Some(p) => StackConfig::from_file(p)?,
        None => StackConfig::default(),
    };
    cfg.hardware.plant = delta_core::config::PlantKind::Ethercat;
    cfg.run.clock = ClockMode::Realtime;
    cfg.hardware.ethercat.interface = interface.to_string();
    cfg.validate()?;
    Ok(cfg)
}

/// `supervisor identify (--from LOG | --excite [--duration-s S] [--record FILE])
/// [--validate LOG] [--config FILE] [--json]`.
#[derive(Debug, Clone, Args)]
pub struct ArgsIdentify {
    /// Fit this recorded run (MCAP written by `supervisor run --record`): the measured angles
    /// and the torque the plant applied (`/delta/sensor`), the robot's geometry from the log's
    /// configuration.
    #[arg(long, value_name = "LOG")]
    pub from: Option<PathBuf>,
    /// Run the designed excitation (a joint-space Fourier series, FF-ST-SMC) and fit it. In
    /// process only: on the simulated plant of the configuration's [plant], not through the
    /// stack's processes nor on a robot; recorded to --record (default
    /// identify-excite.mcap), then fitted as --from that log.
    #[arg(long)]
    pub excite: bool,
    /// With --excite: its length, s (rounded up to whole periods of 5 s; default 60).
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
    /// With --excite: the log to write.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Validate on this recorded run (torque predicted against measured, RMS per joint);
    /// default: the paper's ellipse, FF-ST-SMC on the simulated plant, in process.
    #[arg(long, value_name = "LOG")]
    pub validate: Option<PathBuf>,
    /// With --from: a TOML overlay on the log's configuration; with --excite: the
    /// configuration (the plant, the limits).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor stop|estop --instance X`.
#[derive(Debug, Clone, Args)]
pub struct ArgsControl {
    /// The instance of the running stack.
    #[arg(long, value_name = "NAME")]
    pub instance: String,
}

/// `--clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockArg {
    /// Wall clock, real deadlines.
    Realtime,
    /// Virtual time, deterministic, as fast as IPC allows.
    Lockstep,
}

/// `--plant`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ValueEnum)]
pub enum PlantArg {
    /// The supervisor starts the simulated robot (`plant_sim`).
    #[default]
    Sim,
    /// Start no plant; wait for an external one on the instance (lockstep only; see the
    /// README, "An external plant").
    External,
    /// The supervisor starts the plant process on CiA 402 drives over EtherCAT
    /// (`[hardware.ethercat]`, `--ethercat-interface`; realtime only; docs/ETHERCAT.md).
    Ethercat,
}

/// `--scenario`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ScenarioArg {
    /// 2.5 G pick-and-place.
    Nominal,
    /// 10 G pick-and-place.
    HighSpeed,
    /// Nominal with a payload added halfway through the task.
    PayloadStep,
    /// No task motion: enable, approach the task's start pose and hold it until stopped
    /// (without `--duration-s`), then park. The first power-up of a commissioning.
    Hold,
    /// The standard pick-and-place cycle (`[motion.pick_place]`: up 25 mm, across 305 mm,
    /// down 25 mm and back, a payload picked and placed), `cycles` times.
    PickPlace,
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
            ScenarioArg::Hold => ScenarioKind::Hold,
            ScenarioArg::PickPlace => ScenarioKind::PickPlace,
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
    /// A waypoint path to run (CSV `x_m,y_m,z_m[,dwell_s]`, world frame; `motion.path`):
    /// straight lines, stopping at each point, jerk-limited under `[motion]`'s limits.
    #[arg(long, value_name = "FILE")]
    pub path: Option<PathBuf>,
    /// Control law [default: aff-st-smc].
    #[arg(long, value_enum)]
    pub controller: Option<ControllerArg>,
    /// Robot time to run, s [default: 10; a path or pick-and-place cycles: their plan].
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
    /// Do not record (no log file; with `--live` the recorder process serves the live view
    /// only, otherwise there is no recorder process).
    #[arg(long)]
    pub no_record: bool,
    /// Serve the run's topics live over the Foxglove WebSocket protocol on HOST:PORT (an IP
    /// address or `localhost`) while it runs [default when given without a value:
    /// 127.0.0.1:8765]. Open it in Foxglove: "Open connection", Foxglove WebSocket,
    /// ws://HOST:PORT. Rates per topic: `[live]` in the configuration.
    #[arg(
        long,
        value_name = "HOST:PORT",
        num_args = 0..=1,
        default_missing_value = DEFAULT_LIVE_ADDRESS,
        require_equals = false
    )]
    pub live: Option<String>,
    /// Allow a configuration whose `[fault_injection]` arms faults (a test feature; without
    /// this flag such a configuration is refused with exit code 2).
    #[arg(long)]
    pub allow_fault_injection: bool,
    /// The plant: the simulated robot started by the supervisor, or an external process
    /// already speaking the contract (lockstep only).
    #[arg(long, value_enum, default_value_t = PlantArg::Sim)]
    pub plant: PlantArg,
    /// The EtherCAT bus's network interface (sets `hardware.ethercat.interface`; with
    /// `--plant ethercat`).
    #[arg(long, value_name = "IF")]
    pub ethercat_interface: Option<String>,
    /// Reset, once at this start, every drive found in Fault (sets
    /// `hardware.ethercat.fault_reset_at_start`; with `--plant ethercat`). Clear the fault's
    /// cause first: a drive in Fault is never reset without this request.
    #[arg(long)]
    pub fault_reset: bool,
}

/// `supervisor run --scenario hold` without `--duration-s` holds this long: until stopped,
/// in practice (the longest `run.duration_s`), s.
pub const HOLD_UNTIL_STOPPED_S: f64 = 86_400.0;

/// The live view's address when `--live` is given without one.
pub const DEFAULT_LIVE_ADDRESS: &str = "127.0.0.1:8765";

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
    delta_core::phases::check_poses(&cfg)?;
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
        if s == ScenarioArg::Hold && args.duration_s.is_none() {
            // "Until stopped": the longest run the configuration allows.
            cfg.run.duration_s = HOLD_UNTIL_STOPPED_S;
        }
    }
    if let Some(c) = args.controller {
        cfg.run.controller = c.into();
    }
    if let Some(d) = args.duration_s {
        cfg.run.duration_s = d;
    }
    if args.plant == PlantArg::Ethercat {
        cfg.hardware.plant = delta_core::config::PlantKind::Ethercat;
        // Real drives run on the wall clock: realtime unless --clock says otherwise (which
        // validation then refuses, naming the key).
        if args.clock.is_none() {
            cfg.run.clock = ClockMode::Realtime;
        }
    }
    if let Some(i) = &args.ethercat_interface {
        cfg.hardware.ethercat.interface = i.clone();
    }
    if args.fault_reset {
        cfg.hardware.ethercat.fault_reset_at_start = true;
    }
    resolve_motion(&mut cfg, args.path.as_deref(), args.duration_s.is_some())?;
    cfg.validate()?;
    delta_core::phases::check_poses(&cfg)?;
    check_motion(&cfg)?;
    Ok(cfg)
}

/// The run's motion into `cfg`, so that every process and the log carry it whole: a path file
/// (`path`, else `motion.path`) read into `motion.waypoints` (the file's errors name its line;
/// exit 2); the length of a motion that has its own (a path, pick-and-place cycles) as
/// `run.duration_s`, rounded up to whole periods (`duration_given`: `--duration-s` was given:
/// it must not contradict the plan).
pub fn resolve_motion(
    cfg: &mut StackConfig,
    path: Option<&std::path::Path>,
    duration_given: bool,
) -> Result<(), delta_core::config::ConfigError> {
    use delta_core::config::{ConfigError, ScenarioKind};
    let bad = |m: String| Err(ConfigError::Invalid(m));
    let file = path
        .map(std::path::Path::to_path_buf)
        .or_else(|| cfg.motion.path.as_ref().map(PathBuf::from));
    if let Some(file) = file {
        if cfg.run.scenario == ScenarioKind::PickPlace {
            return bad(format!(
                "--path {} and --scenario pick-place: one motion at a time",
                file.display()
            ));
        }
        let text = std::fs::read_to_string(&file).map_err(|source| ConfigError::Io {
            path: file.display().to_string(),
            source,
        })?;
        let parsed = delta_core::motion::path_file::parse_and_check(&text, &cfg.robot)
            .map_err(|e| ConfigError::Invalid(format!("path file {}: {e}", file.display())))?;
        cfg.motion.waypoints = parsed.waypoints;
        cfg.motion.path = Some(file.display().to_string());
    }
    let motion = delta_core::motion::of_run(cfg)
        .map_err(|e| ConfigError::Invalid(format!("the run's motion: {e}")))?;
    if let Some(d) = motion.duration_s() {
        let period_s = cfg.period_s();
        let planned_s = (d / period_s).ceil() * period_s;
        if duration_given && (cfg.run.duration_s - planned_s).abs() > period_s {
            return bad(format!(
                "--duration-s {} s: the {} motion lasts its plan, {planned_s:.3} s (leave \
                 --duration-s out, or change the motion)",
                cfg.run.duration_s,
                motion.name()
            ));
        }
        cfg.run.duration_s = planned_s;
    }
    Ok(())
}

/// The run's motion checked before any torque (`delta_core::motion::feasibility`): every
/// sample inside the workspace and the soft joint limits, the joint speed and acceleration
/// within `motion.max_joint_*`, the nominal inverse dynamics (with the motion's payload)
/// within `motion.torque_budget` of `safety.torque_limit_nm`. An infeasible motion is refused
/// (exit 2) naming every violation: time, point, joint, quantity, value, limit.
pub fn check_motion(cfg: &StackConfig) -> Result<(), delta_core::config::ConfigError> {
    let report = delta_core::motion::feasibility::check_run(cfg)
        .map_err(|e| delta_core::config::ConfigError::Invalid(format!("the run's motion: {e}")))?;
    match report.refusal() {
        Some(why) => Err(delta_core::config::ConfigError::Invalid(why)),
        None => Ok(()),
    }
}

/// Arguments of `supervisor model`.
#[derive(Debug, Clone, Default, PartialEq, Args)]
#[command(group(ArgGroup::new("point").required(true).args(["q", "x"])))]
pub struct ModelArgs {
    /// Joint angles q1,q2,q3, rad (from the horizontal, positive upward).
    #[arg(long, value_name = "Q1,Q2,Q3", allow_hyphen_values = true)]
    pub q: Option<String>,
    /// Joint velocities, rad/s (default 0,0,0); with --q only.
    #[arg(
        long,
        value_name = "A,B,C",
        allow_hyphen_values = true,
        conflicts_with = "x"
    )]
    pub qd: Option<String>,
    /// Joint accelerations, rad/s^2 (default 0,0,0); with --q only.
    #[arg(
        long,
        value_name = "A,B,C",
        allow_hyphen_values = true,
        conflicts_with = "x"
    )]
    pub qdd: Option<String>,
    /// Plate centre X,Y,Z, m (world frame, z up, the plate below the base): prints its IK.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub x: Option<String>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor doctor [--json] [--ethercat IF]`.
#[derive(Debug, Clone, Default, Args)]
pub struct ArgsDoctor {
    /// Print the findings as JSON (`{"ready", "summary", "controller_core", "checks"}`).
    #[arg(long)]
    pub json: bool,
    /// Core to check as the controller's (default: `realtime.controller_core` of the config).
    #[arg(long, value_name = "CPU")]
    pub controller_core: Option<usize>,
    /// Exit non-zero on warnings too, not only on failures.
    #[arg(long)]
    pub strict: bool,
    /// TOML configuration whose `[realtime]` section gives the targets (core, priority,
    /// memory locking); replaces the configuration passed to [`run`].
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Check the EtherCAT bus's network interface too: a raw socket for EtherType 0x88A4,
    /// the link (operstate, carrier), the NIC's interrupt coalescing. An interface that does
    /// not exist exits 2.
    #[arg(long, value_name = "IF")]
    pub ethercat: Option<String>,
}

/// `supervisor study [--duration-s S] [--sweeps] [--out FILE]`.
#[derive(Debug, Clone, Args)]
pub struct ArgsStudy {
    /// Simulated duration of every run, s.
    #[arg(long, default_value_t = 10.0)]
    pub duration_s: f64,
    /// Length of the initial transient excluded from the "after" columns, s.
    #[arg(long, default_value_t = delta_core::sim::DEFAULT_TRANSIENT_S)]
    pub transient_s: f64,
    /// Also run the lever sweeps (about 80 more runs).
    #[arg(long)]
    pub sweeps: bool,
    /// Also write the Markdown report to this file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// `supervisor bench-jitter`.
#[derive(Debug, Clone, Args)]
pub struct ArgsBenchJitter {
    /// Seconds of realtime stack in all (and of bare loops, with --baseline).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub duration_s: f64,
    /// Measure the bare machine too: a cyclictest-like loop first, then blocks of the bare
    /// controller and plant loops at once, each followed by the stack; prints the miss rates
    /// (late + missed per minute, stack and bare loops) and the ratios.
    #[arg(long)]
    pub baseline: bool,
    /// Blocks the measurement is split into [default: 4 with --baseline, else 1].
    #[arg(long, value_name = "B")]
    pub blocks: Option<u64>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Configuration and instance.
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// `supervisor bench-ipc`.
#[derive(Debug, Clone, Args)]
pub struct ArgsBenchIpc {
    /// Round trips measured per mode (raw busy, raw event, stack busy, stack event).
    #[arg(long, value_name = "N", default_value_t = 20_000)]
    pub samples: u64,
    /// Blocks the measurement is split into; every block runs the four modes in turn.
    #[arg(long, value_name = "B", default_value_t = 20)]
    pub blocks: u64,
    /// SCHED_FIFO priority of both threads (1-99) [default: the config's controller_priority].
    #[arg(long, value_name = "P")]
    pub priority: Option<u8>,
    /// TOML configuration on top of the embedded defaults (realtime and service settings).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print exactly one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor bench-lockstep`.
#[derive(Debug, Clone, Args)]
pub struct ArgsBenchLockstep {
    /// Robot time of each run, s.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub duration_s: f64,
    /// Runs of the stack (and of the in-process simulation).
    #[arg(long, value_name = "R", default_value_t = 5)]
    pub repeats: u32,
    /// Scenario [default: the config's, nominal].
    #[arg(long, value_enum)]
    pub scenario: Option<ScenarioArg>,
    /// Control law [default: the config's, aff-st-smc].
    #[arg(long, value_enum)]
    pub controller: Option<ControllerArg>,
    /// Configuration; the instance is the prefix of each run's unique instance name.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Print exactly one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor replay LOG [--controller C] [--config F] [--record OUT] [--through-processes]
/// [--json]`.
#[derive(Debug, Clone, Args)]
pub struct ArgsReplay {
    /// The recorded run (MCAP written by `supervisor run`).
    #[arg(value_name = "LOG")]
    pub log: PathBuf,
    /// Replay another control law than the log's (an open-loop what-if).
    #[arg(long, value_enum)]
    pub controller: Option<ControllerArg>,
    /// TOML overlay on the log's own configuration, e.g. other gains (an open-loop what-if).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Write the recorded and replayed commands and estimates side by side to this MCAP
    /// (`foxglove/delta-rt-replay-layout.json` plots them).
    #[arg(long, value_name = "OUT")]
    pub record: Option<PathBuf>,
    /// Feed the samples to the real `controller` process (release binary next to this one, on
    /// an instance of its own, in lockstep, over iceoryx2) instead of its step in this
    /// process; the same comparison and report (`path`: `through-processes`).
    #[arg(long)]
    pub through_processes: bool,
    /// Print one JSON object (`path`, `cycles_compared`, `identical`, `first_mismatch`,
    /// `rms_diff_nm`, ...).
    #[arg(long)]
    pub json: bool,
}
