//! The safety monitor: every decision of the supervisor's gate, as a pure state machine.
//!
//! The gate loop feeds it what it observes ([`Input`]) with the time `now_ns` and sends what
//! it answers ([`Step::action`]); it also publishes the events the [`Notes`] name. The monitor
//! reads no clock, does no I/O and allocates nothing (`delta_core/tests/no_alloc_control.rs`).
//!
//! Phases: [`Phase::Running`] forwards every command that passes the [`Gate`]. The first
//! fault is latched with its reason and cycle ([`Fault`], never replaced) and ends the
//! running phase for good: by its [`StopCategory`] the monitor goes to [`Phase::SafeStop`]
//! (category 1: gravity compensation plus damping, answering each sensor sample, for
//! `safety.safe_stop.duration_ms`) or at once to [`Phase::TorqueOff`] (category 0), which
//! is final.
//!
//! What latches (reason, and the cycle it belongs to):
//! - a command: a law error ([`FaultReason::ControllerError`]), a non-finite value or one
//!   beyond the limit plus tolerance (the [`Gate`]'s verdict), at the command's cycle;
//! - the deadline streak (realtime): `safety.max_consecutive_misses` cycles in a row late
//!   (the command came more than `safety.deadline_us` after its sample) or missed (never
//!   came; a cycle is missed once its deadline has passed), at the streak's cycle;
//! - silence (realtime, [`Input::Tick`]): no sensor sample for `safety.sensor_timeout_ms`
//!   ([`FaultReason::PlantDead`]), no command for `safety.controller_timeout_ms`
//!   ([`FaultReason::ControllerSilent`]); lockstep ([`Input::Waited`]): no command for the
//!   lockstep peer timeout of wall time;
//! - a sensor sample with the plant's watchdog flag, or a non-finite joint angle;
//! - a process death (a recorder's only when `recorder.required`; a process that exits 0 once
//!   the last cycle is due has finished, it did not die), a stop request, an e-stop.

use nalgebra::Vector3;

use super::limiter::{
    FaultReason, Gate, GateVerdict, joint_outside_soft_limits, joint_too_fast, safe_stop_torque,
    torque_too_fast, worst,
};
use super::timing::{LOCKSTEP_PLANT_TIMEOUT_NS, RUN_END_GRACE_NS};
use crate::config::{EStopCategory, MotionLimitsConfig, SafeStopConfig, StackConfig};
use crate::dynamics::DeltaModel;
use crate::phases::{PhaseError, PhasePlan, RunPhase, Timeline, TransitionError};

/// How many of the gate's last messages the applied-torque check remembers (the plant
/// acknowledges one of the last few; an older one counts as a mismatch).
pub const SENT_RING: usize = 64;

/// How a fault stops the robot (IEC 60204-1 stop categories).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCategory {
    /// Category 0: torque off at once.
    Immediate,
    /// Category 1: the configured safe stop (`safety.safe_stop`), then torque off.
    Controlled,
}

/// The stop category of each fault: a dead plant (nobody to hold the robot) and a plant that
/// does not apply what it is sent turn the torque off at once; the e-stop's category is
/// configured (`safety.estop_category`, given here); every other fault runs the safe stop.
/// (A stop request is not a fault: it runs the safe stop, see [`Input::StopRequest`].)
pub fn stop_category(reason: FaultReason, estop: StopCategory) -> StopCategory {
    match reason {
        FaultReason::PlantDead
        | FaultReason::AppliedMismatch
        | FaultReason::HardwareFault
        | FaultReason::StartRefused => StopCategory::Immediate,
        FaultReason::EmergencyStop => estop,
        _ => StopCategory::Controlled,
    }
}

/// The deadline monitor (realtime only).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeadlineConfig {
    /// Command k must reach the gate this long after sample k was taken, ns.
    pub deadline_ns: u64,
    /// This many late-or-missed cycles in a row latch [`FaultReason::DeadlineMisses`] (>= 1).
    pub max_consecutive_misses: u64,
}

/// The reaction to a latched fault of [`StopCategory::Controlled`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafeStopPlan {
    /// Torque off at once.
    TorqueOff,
    /// `G(q) - D qdot` for `duration_ns` from the latch, then torque off.
    GravityDamping {
        /// Length of the compensated, damped phase, ns.
        duration_ns: u64,
        /// Joint damping `D`, N m s/rad.
        damping_nms_per_rad: f64,
    },
}

/// Everything the monitor decides by, in ns. Build it with [`MonitorConfig::realtime`] or
/// [`MonitorConfig::lockstep`]; a monitor `None` is off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorConfig {
    /// Control period, ns (> 0).
    pub period_ns: u64,
    /// Cycles of the run.
    pub cycles: u64,
    /// Time of cycle 0 (realtime: T0 on the monotonic clock; lockstep: 0), ns.
    pub t0_ns: u64,
    /// The torque limiter.
    pub limiter: Gate,
    /// Deadline streak (realtime).
    pub deadline: Option<DeadlineConfig>,
    /// No sensor sample for longer than this at a [`Input::Tick`]: plant dead (realtime), ns.
    pub plant_silence_ns: Option<u64>,
    /// No command for longer than this at a [`Input::Tick`]: controller silent (realtime), ns.
    pub controller_silence_ns: Option<u64>,
    /// [`Input::Waited`] this long for a command: controller silent (lockstep), ns.
    pub controller_wait_ns: Option<u64>,
    /// [`Input::Waited`] this long for a sensor sample in a safe stop: the plant is gone, the
    /// monitor gives up (lockstep), ns.
    pub plant_wait_ns: Option<u64>,
    /// The reaction of category 1.
    pub safe_stop: SafeStopPlan,
    /// A recorder death is a fault (`recorder.required`).
    pub recorder_required: bool,
    /// A run that has not completed every cycle ends at this time (realtime), ns.
    pub end_ns: Option<u64>,
    /// The e-stop's category.
    pub estop: StopCategory,
    /// The motion limits (`None`: off).
    pub motion: Option<MotionLimitsConfig>,
    /// The applied-torque check (`None`: off).
    pub applied: Option<AppliedCheck>,
    /// After torque off, re-send it until the plant acknowledges, at most this long, ns.
    pub ack_timeout_ns: u64,
}

/// The check that the plant applies what the gate sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AppliedCheck {
    /// Per-joint tolerance, N m.
    pub tolerance_nm: f64,
    /// Mismatching samples in a row that latch [`FaultReason::AppliedMismatch`] (>= 1).
    pub mismatch_cycles: u64,
}

impl AppliedCheck {
    fn of(cfg: &StackConfig) -> Self {
        Self {
            tolerance_nm: cfg.safety.applied_tolerance_nm,
            mismatch_cycles: u64::from(cfg.safety.applied_mismatch_cycles).max(1),
        }
    }
}

fn estop_of(cfg: &StackConfig) -> StopCategory {
    match cfg.safety.estop_category {
        EStopCategory::Immediate => StopCategory::Immediate,
        EStopCategory::Controlled => StopCategory::Controlled,
    }
}

impl MonitorConfig {
    /// The realtime monitor of `cfg` for a run whose cycle 0 starts at `t0_ns` (monotonic).
    pub fn realtime(cfg: &StackConfig, t0_ns: u64) -> Self {
        let s = &cfg.safety;
        let cycles = crate::phases::max_cycles(cfg);
        let deadline_ns = s.deadline_ns();
        Self {
            period_ns: cfg.run.period_ns.max(1),
            cycles,
            t0_ns,
            limiter: Gate::new(s),
            deadline: Some(DeadlineConfig {
                deadline_ns,
                max_consecutive_misses: u64::from(s.max_consecutive_misses),
            }),
            plant_silence_ns: Some(s.sensor_timeout_ns()),
            controller_silence_ns: Some(s.controller_timeout_ns()),
            controller_wait_ns: None,
            plant_wait_ns: None,
            safe_stop: plan(s.safe_stop, None),
            recorder_required: cfg.recorder.required,
            end_ns: Some(
                t0_ns
                    .saturating_add(cycles.saturating_mul(cfg.run.period_ns))
                    .saturating_add(deadline_ns)
                    .saturating_add(RUN_END_GRACE_NS),
            ),
            estop: estop_of(cfg),
            motion: Some(s.motion),
            applied: Some(AppliedCheck::of(cfg)),
            ack_timeout_ns: s.ack_timeout_ns(),
        }
    }

    /// The lockstep monitor of `cfg` (virtual time `k * period`, no deadlines): a controller
    /// that leaves the gate waiting `peer_timeout_ns` of wall time is silent. The safe stop
    /// lasts whole periods (`duration_ms` rounded up).
    pub fn lockstep(cfg: &StackConfig, peer_timeout_ns: u64) -> Self {
        let s = &cfg.safety;
        let period_ns = cfg.run.period_ns.max(1);
        Self {
            period_ns,
            cycles: crate::phases::max_cycles(cfg),
            t0_ns: 0,
            limiter: Gate::new(s),
            deadline: None,
            plant_silence_ns: None,
            controller_silence_ns: None,
            controller_wait_ns: Some(peer_timeout_ns),
            plant_wait_ns: Some(LOCKSTEP_PLANT_TIMEOUT_NS),
            safe_stop: plan(s.safe_stop, Some(period_ns)),
            recorder_required: cfg.recorder.required,
            end_ns: None,
            estop: estop_of(cfg),
            motion: Some(s.motion),
            applied: Some(AppliedCheck::of(cfg)),
            ack_timeout_ns: s.ack_timeout_ns(),
        }
    }
}

/// The safe-stop plan of the configuration; `whole_periods_of`: round the duration up to whole
/// periods of this length (lockstep counts periods).
fn plan(c: SafeStopConfig, whole_periods_of: Option<u64>) -> SafeStopPlan {
    match c {
        SafeStopConfig::TorqueOff => SafeStopPlan::TorqueOff,
        SafeStopConfig::GravityDamping {
            duration_ms,
            damping_nms_per_rad,
        } => {
            let d_ns = duration_ms.saturating_mul(1_000_000);
            SafeStopPlan::GravityDamping {
                duration_ns: match whole_periods_of {
                    Some(p) => d_ns.div_ceil(p).saturating_mul(p),
                    None => d_ns,
                },
                damping_nms_per_rad,
            }
        }
    }
}

/// A command as the monitor sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandIn {
    /// Its cycle.
    pub seq: u64,
    /// When the sample it answers was taken (the deadline counts from here), ns.
    pub t_sample_ns: u64,
    /// The commanded torque, N m (anything: NaN, infinities, huge values).
    pub tau_nm: [f64; 3],
    /// The controller flagged a failed law step.
    pub law_error: bool,
    /// The controller had no new sample for it: it repeats the controller's last step, whose
    /// phase is that of an earlier cycle (a transition it carries late is not overdue).
    pub stale: bool,
}

/// A sensor sample as the monitor sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorIn {
    /// Its cycle.
    pub seq: u64,
    /// When it was taken, ns (carried into the stop torque that answers it; not decided on).
    pub t_sample_ns: u64,
    /// Measured joint angles, rad.
    pub q_rad: [f64; 3],
    /// The plant's watchdog has turned its torque off.
    pub watchdog_tripped: bool,
    /// The torque the plant applied (in effect at the sampling instant), N m.
    pub tau_applied_nm: [f64; 3],
    /// The `gate_seq` of the gate's message in effect (`None`: none yet).
    pub applied_gate_seq: Option<u64>,
    /// The torque in effect is torque off (none yet, watchdog, or a torque-off message).
    pub applied_off: bool,
    /// Torques the plant refused (not from the gate), total.
    pub refused_torques: u32,
    /// The hardware reports a fault of its own (a drive, the bus).
    pub hardware_fault: bool,
}

/// A process of the stack that ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeathIn {
    /// Which process, as the fault it is.
    pub reason: FaultReason,
    /// It exited with status 0 (its loop ran to its end, or it was asked to stop).
    pub finished: bool,
}

/// What the gate observed, at `now_ns` ([`Monitor::step`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// A command arrived (realtime: `now_ns` is its arrival).
    Command(CommandIn),
    /// A sensor sample arrived.
    Sensor(SensorIn),
    /// Time passed (realtime, once per wake-up): deadlines and silence are checked.
    Tick,
    /// The gate has waited `waited_ns` of wall time for its peer without progress (lockstep:
    /// virtual time stands still while it waits).
    Waited {
        /// Wall time waited, ns.
        waited_ns: u64,
    },
    /// A process of the stack ended.
    Death(DeathIn),
    /// A stop request (SIGINT, SIGTERM, `supervisor stop`): stop category 1, the safe stop
    /// then torque off; not a fault. Repeated, it changes nothing (a running safe stop is not
    /// cut short).
    StopRequest,
    /// A second SIGINT during the stop: torque off at once (category 0).
    StopNow,
    /// The emergency-stop input.
    EStop,
    /// The gate is ready to answer (realtime: once per wake-up, after everything else;
    /// lockstep: once it holds sample k): in a safe stop the latest sample is answered.
    Answer,
    /// The controller announced a new run phase (a command's `phase` and `phase_start_seq`
    /// changed; fed before that command).
    Phase(PhaseIn),
}

/// A run-phase transition the controller announced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PhaseIn {
    /// The command that announced it.
    pub seq: u64,
    /// The new phase.
    pub phase: RunPhase,
    /// Its first cycle.
    pub start: u64,
}

/// A stop request during the run's phases: the controller parks; it must announce the park
/// within this many cycles, or the gate makes the category-1 stop itself.
pub const PARK_ACCEPT_CYCLES: u64 = 50;

/// What the gate sends now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Nothing.
    Hold,
    /// The gated command: finite and within the limit.
    Forward {
        /// The command's cycle.
        seq: u64,
        /// Gated torque, N m.
        tau_nm: [f64; 3],
        /// At least one joint was clamped to the limit (within the tolerance).
        clamped: bool,
    },
    /// The safe-stop torque answering sensor sample `seq`: finite and within the limit.
    SafeStop {
        /// The answered sample's cycle.
        seq: u64,
        /// The answered sample's time, ns.
        t_sample_ns: u64,
        /// `G(q) - D qdot`, clamped, N m.
        tau_nm: [f64; 3],
    },
    /// Torque off (answering sample `seq`: the last one, or 0 before any), re-sent until
    /// the plant acknowledges it. Final.
    TorqueOff {
        /// The answered sample's cycle.
        seq: u64,
        /// The answered sample's time, ns.
        t_sample_ns: u64,
    },
}

/// The monitor's phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Forwarding gated commands.
    Running,
    /// A fault is latched; the safe-stop torque answers each sample.
    SafeStop,
    /// A fault is latched; torque off. Final.
    TorqueOff,
}

/// What a latched fault is known by (the numbers behind its message).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Evidence {
    /// The command's value on `joint` (non-finite, or beyond the limit plus tolerance).
    Torque {
        /// 0-based joint.
        joint: u8,
        /// Commanded value, N m.
        tau_nm: f64,
    },
    /// The controller flagged a failed law step.
    LawError,
    /// Late or missed cycles in a row.
    MissStreak {
        /// Length of the streak, cycles.
        cycles: u64,
    },
    /// No sensor sample for this long (realtime).
    PlantSilent {
        /// ns.
        silent_ns: u64,
    },
    /// No command for this long (realtime).
    ControllerSilent {
        /// ns.
        silent_ns: u64,
    },
    /// The lockstep gate waited this long for the command of the fault's cycle.
    ControllerTimeout {
        /// Wall time, ns.
        waited_ns: u64,
    },
    /// The plant's watchdog flag.
    PlantWatchdog,
    /// The hardware's fault flag.
    HardwareFault,
    /// A non-finite joint angle in a sample.
    SensorNonFinite {
        /// 0-based joint.
        joint: u8,
    },
    /// A process death (the gate holds its exit status).
    ProcessDeath,
    /// A stop request.
    StopRequest,
    /// The e-stop input.
    EStop,
    /// A joint left the soft limits.
    JointPosition {
        /// 0-based joint.
        joint: u8,
        /// Measured angle, rad.
        q_rad: f64,
    },
    /// A joint moved too fast.
    JointVelocity {
        /// 0-based joint.
        joint: u8,
        /// Rate, rad/s.
        qdot_radps: f64,
    },
    /// The following error stayed above its bound.
    Following {
        /// 0-based joint.
        joint: u8,
        /// qd - q, rad.
        error_rad: f64,
    },
    /// The forwarded torque changed too fast.
    TorqueRate {
        /// 0-based joint.
        joint: u8,
        /// Rate, N m/s.
        rate_nm_per_s: f64,
    },
    /// The plant applied something else than what the gate sent.
    Applied {
        /// 0-based joint (3: the acknowledged message is unknown).
        joint: u8,
        /// Applied minus sent, N m (0 for an unknown message).
        diff_nm: f64,
    },
    /// The run may not start from the measured pose.
    Start(PhaseError),
    /// Not settled at the task's start pose in time.
    NotSettled {
        /// 0-based joint farthest from the start pose.
        joint: u8,
        /// Its distance from the start pose, rad.
        error_rad: f64,
        /// The bound, rad (`approach.settle_tol_rad`).
        tol_rad: f64,
    },
    /// A transition the gate's plan does not allow.
    Transition(TransitionError),
}

/// The latched fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fault {
    /// Why.
    pub reason: FaultReason,
    /// The cycle it belongs to (the offending command, the first cycle of a streak, the first
    /// cycle not commanded when a timeout or a death was seen).
    pub cycle: u64,
    /// The cycle of `now_ns` when it was latched (`(now - t0) / period`; lockstep: `cycle`).
    pub detected_cycle: u64,
    /// The numbers behind it.
    pub evidence: Evidence,
}

impl Fault {
    /// The joint it concerns, if one.
    pub fn joint(&self) -> Option<u8> {
        match self.evidence {
            Evidence::Torque { joint, .. }
            | Evidence::SensorNonFinite { joint }
            | Evidence::JointPosition { joint, .. }
            | Evidence::JointVelocity { joint, .. }
            | Evidence::Following { joint, .. }
            | Evidence::TorqueRate { joint, .. }
            | Evidence::NotSettled { joint, .. } => Some(joint),
            Evidence::Start(PhaseError::OutsideSoftLimits { joint, .. }) => Some(joint),
            Evidence::Applied { joint, .. } if joint < 3 => Some(joint),
            _ => None,
        }
    }

    /// The value its event carries: the torque, the streak's length, the silence in ms.
    pub fn value(&self) -> f64 {
        match self.evidence {
            Evidence::Torque { tau_nm, .. } => tau_nm,
            Evidence::MissStreak { cycles } => cycles as f64,
            Evidence::PlantSilent { silent_ns } => (silent_ns / 1_000_000) as f64,
            Evidence::ControllerSilent { silent_ns } => silent_ns as f64 / 1e6,
            Evidence::JointPosition { q_rad, .. } => q_rad,
            Evidence::JointVelocity { qdot_radps, .. } => qdot_radps,
            Evidence::Following { error_rad, .. } => error_rad,
            Evidence::TorqueRate { rate_nm_per_s, .. } => rate_nm_per_s,
            Evidence::Applied { diff_nm, .. } => diff_nm,
            Evidence::Start(PhaseError::OutsideSoftLimits { q_rad, .. }) => q_rad,
            Evidence::NotSettled { error_rad, .. } => error_rad,
            _ => 0.0,
        }
    }
}

/// The message of a fault (a process death's message is its exit status, which the gate
/// holds; this one names the process).
impl core::fmt::Display for Fault {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.evidence {
            Evidence::Torque { joint, tau_nm } => {
                write!(f, "joint {joint}: commanded {tau_nm} N m")
            }
            Evidence::LawError => f.write_str("the control law failed"),
            Evidence::MissStreak { cycles } => {
                write!(f, "{cycles} consecutive late or missed cycles")
            }
            Evidence::PlantSilent { silent_ns } => write!(
                f,
                "no sensor sample for {} ms: the plant stopped publishing",
                silent_ns / 1_000_000
            ),
            Evidence::ControllerSilent { silent_ns } => {
                write!(f, "no torque_cmd for {} ms", silent_ns / 1_000_000)
            }
            Evidence::ControllerTimeout { waited_ns } => write!(
                f,
                "no torque_cmd {} for {} s",
                self.cycle,
                waited_ns / 1_000_000_000
            ),
            Evidence::PlantWatchdog => f.write_str("the plant's watchdog turned the torque off"),
            Evidence::HardwareFault => {
                f.write_str("the hardware reports a fault (a drive, or the bus)")
            }
            Evidence::SensorNonFinite { .. } => {
                f.write_str("non-finite joint angle in a sensor sample")
            }
            Evidence::ProcessDeath => write!(f, "{} (process ended)", self.reason),
            Evidence::StopRequest => f.write_str("stop requested"),
            Evidence::EStop => f.write_str("emergency stop"),
            Evidence::JointPosition { joint, q_rad } => write!(
                f,
                "joint {joint} at {q_rad:.4} rad, outside the soft limits"
            ),
            Evidence::JointVelocity { joint, qdot_radps } => write!(
                f,
                "joint {joint} moved at {qdot_radps:.2} rad/s, above the limit"
            ),
            Evidence::Following { joint, error_rad } => write!(
                f,
                "joint {joint} following error {error_rad:.4} rad, above the bound"
            ),
            Evidence::TorqueRate {
                joint,
                rate_nm_per_s,
            } => write!(
                f,
                "joint {joint} torque changed at {rate_nm_per_s:.0} N m/s, above the limit"
            ),
            Evidence::Applied { joint: 3, .. } => {
                f.write_str("the plant acknowledged a torque the gate did not send")
            }
            Evidence::Applied { joint, diff_nm } => write!(
                f,
                "the plant applied {diff_nm:+.3} N m off what the gate sent on joint {joint}"
            ),
            Evidence::Start(e) => write!(f, "{e}"),
            Evidence::NotSettled {
                joint,
                error_rad,
                tol_rad,
            } => write!(
                f,
                "not settled at the task's start pose within approach.settle_timeout_s: joint \
                 {joint} is {error_rad:.4} rad from it (approach.settle_tol_rad {tol_rad})"
            ),
            Evidence::Transition(t) => write!(f, "{t}"),
        }
    }
}

/// A late command that starts a streak (the gate reports it as an event).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LateNote {
    /// The command's cycle.
    pub cycle: u64,
    /// Sample to arrival, ns.
    pub late_ns: u64,
}

/// The first clamped command of a run of clamped commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClampNote {
    /// The command's cycle.
    pub cycle: u64,
    /// The first clamped joint.
    pub joint: u8,
    /// Its commanded value, N m.
    pub tau_cmd_nm: f64,
}

/// The monitor entered torque off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TorqueOffNote {
    /// The cycle (the fault's, or the sample answered when the safe stop ended).
    pub cycle: u64,
    /// The fault that turned it off (`None`: the safe stop ran its time).
    pub reason: Option<FaultReason>,
    /// Why, for the event ("" with the latch).
    pub message: &'static str,
}

/// What changed in one step, for the gate's events and bookkeeping, in the order the gate
/// reports them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Notes {
    /// A stop request, at this cycle.
    pub stop_requested: Option<u64>,
    /// A late command started a streak.
    pub late: Option<LateNote>,
    /// A run of clamped commands started.
    pub clamp: Option<ClampNote>,
    /// The latched fault (this step's) started the safe stop.
    pub safe_stop_started: bool,
    /// Torque off began.
    pub torque_off: Option<TorqueOffNote>,
    /// A command outside `[next cycle, cycles)`: ignored (stale, or after the run).
    pub ignored: bool,
    /// The command went through the limiter (forwarded or refused by it).
    pub gated: bool,
    /// The recorder died and is not required: the run goes on without a log.
    pub recorder_lost: bool,
    /// A second SIGINT turned a running stop into torque off at once.
    pub stop_escalated: bool,
    /// The plant refused torques not from the gate: its new total.
    pub foreign_torques: Option<u32>,
    /// The torque-off wait ended: `true` the plant acknowledged it, `false` it did not within
    /// `ack_timeout_ns` (or the run ended).
    pub off_acknowledged: Option<bool>,
    /// A run-phase transition was accepted.
    pub phase: Option<PhaseIn>,
    /// A stop request during the phases: the controller is asked to park (from this cycle).
    pub park_requested: Option<u64>,
    /// The controller did not park within [`PARK_ACCEPT_CYCLES`]: the gate's own stop.
    pub park_refused: bool,
    /// The controller is done (parked): the category-1 stop that ends the run began.
    pub run_complete: bool,
}

/// The monitor's answer to one input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// What to send now.
    pub action: Action,
    /// The latched fault (set once, never changed).
    pub fault: Option<Fault>,
    /// It was latched in this step.
    pub latched: bool,
    /// What else changed.
    pub notes: Notes,
}

/// The deadline bookkeeping (counted in every phase).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    /// Commands within the deadline (lockstep: every command).
    pub completed: u64,
    /// Commands after the deadline (still gated while running).
    pub late: u64,
    /// Cycles whose command never came (skipped by a later one).
    pub missed: u64,
    /// Forwarded commands with a clamped joint.
    pub clamped: u64,
    /// The current streak of late or missed cycles.
    pub consecutive: u64,
}

/// The gate's view of the run's phases: its own plan and timeline, what the controller
/// announced.
#[derive(Debug, Clone)]
struct PhaseGate {
    plan: PhasePlan,
    /// Planned at the gate's first sample.
    timeline: Option<Timeline>,
    /// The phase last announced and accepted.
    phase: Option<RunPhase>,
    /// A stop request asked the controller to park at this cycle.
    park_asked_at: Option<u64>,
    /// The controller announced [`RunPhase::Done`] from this cycle.
    done_at: Option<u64>,
    /// The accepted first cycle of each phase, by [`RunPhase::index`].
    starts: [Option<u64>; 6],
}

impl PhaseGate {
    /// The transition the plan fixes next, and its cycle (`None`: none due by the clock).
    fn next_due(&self) -> Option<(RunPhase, u64)> {
        let t = self.timeline.as_ref()?;
        if !t.has_phases() {
            return None;
        }
        match self.phase? {
            RunPhase::Hold => Some((RunPhase::Approach, t.k_approach())),
            RunPhase::Approach => Some((RunPhase::Settle, t.k_settle())),
            RunPhase::Settle => None,
            RunPhase::Task => t.k_task_end().map(|e| (RunPhase::Park, e)),
            RunPhase::Park => t.park().map(|p| (RunPhase::Done, p.k_done)),
            RunPhase::Done => None,
        }
    }
}

/// The safety monitor. See the module documentation.
#[derive(Debug, Clone)]
pub struct Monitor {
    cfg: MonitorConfig,
    model: DeltaModel,
    phase: Phase,
    fault: Option<Fault>,
    counts: Counts,
    next_cycle: u64,
    last_cmd_ns: u64,
    last_sensor_ns: u64,
    last: Option<SensorIn>,
    prev: Option<SensorIn>,
    /// A sample arrived since the last [`Input::Answer`].
    fresh: bool,
    safe_stop_end_ns: u64,
    clamp_run: bool,
    stop_requested: bool,
    done: bool,
    phases: Option<PhaseGate>,
    /// Messages the gate has sent (its next `gate_seq`).
    sent: u64,
    /// The torque of each of the last [`SENT_RING`] messages, by `gate_seq % SENT_RING`.
    sent_tau: [[f64; 3]; SENT_RING],
    /// Whether each of those messages was a torque off.
    sent_off: [bool; SENT_RING],
    /// The `gate_seq` of the first torque-off message.
    off_gate_seq: Option<u64>,
    /// When the first torque-off was sent, ns.
    off_at_ns: Option<u64>,
    acknowledged: bool,
    mismatch_run: u64,
    follow_run: u64,
    last_forward: Option<(u64, [f64; 3])>,
    refused_torques: u32,
}

impl Monitor {
    /// A running monitor; `model` computes the safe stop's gravity torque.
    pub fn new(cfg: MonitorConfig, model: DeltaModel) -> Self {
        Self {
            cfg,
            model,
            phase: Phase::Running,
            fault: None,
            counts: Counts::default(),
            next_cycle: 0,
            last_cmd_ns: cfg.t0_ns,
            last_sensor_ns: cfg.t0_ns,
            last: None,
            prev: None,
            fresh: false,
            safe_stop_end_ns: 0,
            clamp_run: false,
            stop_requested: false,
            done: false,
            phases: None,
            sent: 0,
            sent_tau: [[0.0; 3]; SENT_RING],
            sent_off: [false; SENT_RING],
            off_gate_seq: None,
            off_at_ns: None,
            acknowledged: false,
            mismatch_run: 0,
            follow_run: 0,
            last_forward: None,
            refused_torques: 0,
        }
    }

    /// With the run's phases and the reference the following error is measured against (the
    /// gate's own, not the controller's: its own [`Timeline`], from its own first sample; the
    /// paper's protocol: the task's path at `t = seq * period`).
    pub fn with_phases(mut self, plan: PhasePlan) -> Self {
        self.phases = Some(PhaseGate {
            plan,
            timeline: None,
            phase: None,
            park_asked_at: None,
            done_at: None,
            starts: [None; 6],
        });
        self
    }

    /// The run's phase as the controller announced it and the gate accepted it.
    pub fn run_phase(&self) -> Option<RunPhase> {
        self.phases.as_ref().and_then(|p| p.phase)
    }

    /// The first cycle of each run phase (indexed by [`RunPhase::index`]) the gate accepted.
    pub fn phase_starts(&self) -> [Option<u64>; 6] {
        self.phases.as_ref().map_or([None; 6], |p| p.starts)
    }

    /// The gate's timeline (planned at its first sample).
    pub fn timeline(&self) -> Option<&Timeline> {
        self.phases.as_ref().and_then(|p| p.timeline.as_ref())
    }

    /// The controller has been asked to park (a stop request during the phases).
    pub fn park_requested(&self) -> bool {
        self.phases
            .as_ref()
            .is_some_and(|p| p.park_asked_at.is_some())
    }

    /// The controller announced it is done: the stop that follows ends a complete run (the
    /// plant may end once it has acknowledged the torque off).
    pub fn run_complete(&self) -> bool {
        self.phases.as_ref().is_some_and(|p| p.done_at.is_some())
    }

    /// The cycles the run had: with the run's phases, the first cycle of [`RunPhase::Done`]
    /// when the controller finished them, else the first cycle not commanded (a phased run
    /// has no fixed length); the paper's protocol: the configured cycles.
    pub fn run_cycles(&self) -> u64 {
        match &self.phases {
            // The controller's last command is the one that announced Done.
            Some(p) if p.plan.enabled() => p.done_at.map_or(self.next_cycle, |k| k + 1),
            _ => self.cfg.cycles,
        }
    }

    /// The plant acknowledged the torque off.
    pub fn off_acknowledged(&self) -> bool {
        self.acknowledged
    }

    /// Its configuration.
    pub fn config(&self) -> &MonitorConfig {
        &self.cfg
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The latched fault.
    pub fn fault(&self) -> Option<Fault> {
        self.fault
    }

    /// The deadline bookkeeping.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// The first cycle whose command has not come.
    pub fn next_cycle(&self) -> u64 {
        self.next_cycle
    }

    /// The cycle of the last sensor sample received.
    pub fn last_sample_seq(&self) -> Option<u64> {
        self.last.map(|s| s.seq)
    }

    /// A stop was requested.
    pub fn stop_requested(&self) -> bool {
        self.stop_requested
    }

    /// Torque off was answered, or the plant is gone: the gate's loop ends.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Running and every cycle commanded, or (realtime) past the run's end: the loop ends.
    pub fn run_over(&self, now_ns: u64) -> bool {
        self.phase == Phase::Running
            && (self.next_cycle >= self.cfg.cycles || self.cfg.end_ns.is_some_and(|e| now_ns >= e))
    }

    /// The next instant a deadline passes (a [`Input::Tick`] then may see a missed cycle): the
    /// deadline of the first cycle that is neither commanded nor overdue at `now_ns`, plus
    /// 1 ns. `None` without a deadline monitor.
    pub fn next_deadline_ns(&self, now_ns: u64) -> Option<u64> {
        let d = self.cfg.deadline?;
        let t0 = self.cfg.t0_ns;
        let p = self.cfg.period_ns;
        let first_open = match now_ns.checked_sub(t0.saturating_add(d.deadline_ns)) {
            Some(past) if past > 0 => (past / p + 1).max(self.next_cycle),
            _ => self.next_cycle,
        };
        Some(
            t0.saturating_add(first_open.saturating_mul(p))
                .saturating_add(d.deadline_ns)
                .saturating_add(1),
        )
    }

    /// Feeds one observation at `now_ns`; returns what to send and what changed.
    pub fn step(&mut self, now_ns: u64, input: Input) -> Step {
        let latched_before = self.fault.is_some();
        let mut notes = Notes::default();
        let action = match input {
            Input::Command(c) => self.on_command(now_ns, &c, &mut notes),
            Input::Sensor(s) => {
                self.on_sensor(now_ns, s, &mut notes);
                Action::Hold
            }
            Input::Tick => {
                self.on_tick(now_ns, &mut notes);
                Action::Hold
            }
            Input::Waited { waited_ns } => self.on_waited(now_ns, waited_ns, &mut notes),
            Input::Death(d) => {
                self.on_death(now_ns, d, &mut notes);
                Action::Hold
            }
            Input::StopRequest => {
                self.on_stop_request(now_ns, &mut notes);
                Action::Hold
            }
            Input::StopNow => {
                self.on_stop_request(now_ns, &mut notes);
                if self.phase == Phase::Running && self.park_requested() {
                    // A second request while the controller parks: torque off now.
                    let c = self.next_cycle;
                    self.begin_stop(now_ns, StopCategory::Immediate, None, c, &mut notes);
                    notes.stop_escalated = true;
                } else if self.phase == Phase::SafeStop {
                    self.phase = Phase::TorqueOff;
                    notes.stop_escalated = true;
                    notes.torque_off = Some(TorqueOffNote {
                        cycle: self.next_cycle,
                        reason: self.fault.map(|f| f.reason),
                        message: "second stop request: torque off now",
                    });
                }
                Action::Hold
            }
            Input::EStop => {
                let c = self.next_cycle;
                self.latch(
                    now_ns,
                    c,
                    FaultReason::EmergencyStop,
                    Evidence::EStop,
                    &mut notes,
                );
                if self.phase == Phase::SafeStop && self.cfg.estop == StopCategory::Immediate {
                    // Category 0 overrides a running safe stop (an earlier fault's too).
                    self.phase = Phase::TorqueOff;
                    notes.torque_off = Some(TorqueOffNote {
                        cycle: c,
                        reason: Some(FaultReason::EmergencyStop),
                        message: "emergency stop",
                    });
                }
                Action::Hold
            }
            Input::Answer => self.on_answer(now_ns, &mut notes),
            Input::Phase(p) => {
                self.on_phase(now_ns, p, &mut notes);
                Action::Hold
            }
        };
        self.on_sent(now_ns, &action);
        Step {
            action,
            fault: self.fault,
            latched: !latched_before && self.fault.is_some(),
            notes,
        }
    }

    fn on_command(&mut self, now_ns: u64, c: &CommandIn, notes: &mut Notes) -> Action {
        if c.seq < self.next_cycle || c.seq >= self.cfg.cycles {
            notes.ignored = true;
            return Action::Hold;
        }
        self.last_cmd_ns = now_ns;
        let skipped = c.seq - self.next_cycle;
        self.counts.missed += skipped;
        match self.cfg.deadline {
            Some(d) => {
                self.counts.consecutive += skipped;
                let age_ns = now_ns.saturating_sub(c.t_sample_ns);
                if age_ns > d.deadline_ns {
                    self.counts.late += 1;
                    if self.counts.consecutive == 0 {
                        notes.late = Some(LateNote {
                            cycle: c.seq,
                            late_ns: age_ns,
                        });
                    }
                    self.counts.consecutive += 1;
                } else {
                    self.counts.completed += 1;
                    self.counts.consecutive = 0;
                }
            }
            None => self.counts.completed += 1,
        }
        self.next_cycle = c.seq + 1;
        if self.phase != Phase::Running {
            return Action::Hold;
        }
        if !c.stale && self.phase_overdue(now_ns, c.seq, notes) {
            return Action::Hold;
        }
        if let Some(d) = self.cfg.deadline
            && self.counts.consecutive >= d.max_consecutive_misses
        {
            let cycles = self.counts.consecutive;
            self.latch(
                now_ns,
                c.seq,
                FaultReason::DeadlineMisses,
                Evidence::MissStreak { cycles },
                notes,
            );
            return Action::Hold;
        }
        notes.gated = true;
        if c.law_error {
            self.latch(
                now_ns,
                c.seq,
                FaultReason::ControllerError,
                Evidence::LawError,
                notes,
            );
            return Action::Hold;
        }
        let out = self.cfg.limiter.check(&Vector3::from(c.tau_nm));
        let clamped = match out.verdict {
            GateVerdict::Pass => {
                self.clamp_run = false;
                false
            }
            GateVerdict::Clamped { joints_mask } => {
                self.counts.clamped += 1;
                if !self.clamp_run {
                    self.clamp_run = true;
                    let j = joints_mask.trailing_zeros().min(2) as u8;
                    notes.clamp = Some(ClampNote {
                        cycle: c.seq,
                        joint: j,
                        tau_cmd_nm: c.tau_nm[usize::from(j)],
                    });
                }
                true
            }
            GateVerdict::Fault { reason, joint } => {
                let tau_nm = c.tau_nm[usize::from(joint.min(2))];
                self.latch(
                    now_ns,
                    c.seq,
                    reason,
                    Evidence::Torque { joint, tau_nm },
                    notes,
                );
                return Action::Hold;
            }
        };
        let tau_nm = [out.tau_nm[0], out.tau_nm[1], out.tau_nm[2]];
        if let (Some(m), Some((seq0, tau0))) = (self.cfg.motion, self.last_forward) {
            let dt_s = (c.seq - seq0) as f64 * self.cfg.period_ns as f64 * 1e-9;
            if let Some((joint, rate)) = torque_too_fast(&tau0, &tau_nm, dt_s, &m) {
                self.latch(
                    now_ns,
                    c.seq,
                    FaultReason::TorqueRateLimit,
                    Evidence::TorqueRate {
                        joint,
                        rate_nm_per_s: rate,
                    },
                    notes,
                );
                return Action::Hold;
            }
        }
        self.last_forward = Some((c.seq, tau_nm));
        Action::Forward {
            seq: c.seq,
            tau_nm,
            clamped,
        }
    }

    /// A stop request: the safe stop (category 1), once; not a fault.
    fn on_stop_request(&mut self, now_ns: u64, notes: &mut Notes) {
        if self.stop_requested {
            return;
        }
        self.stop_requested = true;
        let c = self.next_cycle;
        notes.stop_requested = Some(c);
        if self.phase != Phase::Running {
            return;
        }
        if let Some(pg) = &mut self.phases
            && pg.plan.enabled()
            && pg.timeline.is_some()
        {
            match pg.phase {
                // Parking (the task ended) or done: the stop that follows is the one asked.
                Some(RunPhase::Park | RunPhase::Done) => return,
                _ => {
                    pg.park_asked_at = Some(c);
                    notes.park_requested = Some(c);
                    return;
                }
            }
        }
        self.begin_stop(now_ns, StopCategory::Controlled, None, c, notes);
    }

    /// A transition the controller announced: checked against the gate's own timeline and
    /// adopted, or latched as [`FaultReason::PhaseSequence`]. [`RunPhase::Done`] starts the
    /// category-1 stop that ends the run.
    fn on_phase(&mut self, now_ns: u64, p: PhaseIn, notes: &mut Notes) {
        if self.phase != Phase::Running {
            return;
        }
        let stop_requested = self.stop_requested;
        let q_last = self.last.map(|s| Vector3::from(s.q_rad));
        let Some(pg) = &mut self.phases else { return };
        let result = match (&mut pg.timeline, pg.phase) {
            // Not planned (no sample yet) or the paper's protocol: only the task from 0.
            (Some(t), _) if !t.has_phases() => {
                if p.phase == RunPhase::Task && p.start == 0 {
                    Ok(())
                } else {
                    Err(TransitionError {
                        from: RunPhase::Task,
                        to: p.phase,
                        start: p.start,
                        expected: None,
                        overdue: false,
                    })
                }
            }
            (_, None) if p.phase == RunPhase::Hold && p.start == 0 => Ok(()),
            (Some(t), Some(_)) => {
                let tol = pg.plan.settle_tol_rad();
                let start = pg.plan.start_q_rad();
                // The gate's own settle test on its latest sample: within twice the tolerance
                // (the robot moves a little between the controller's sample and this one).
                let settled = q_last.is_some_and(|q| (q - start).amax() <= 2.0 * tol);
                t.check_transition(&pg.plan, p.phase, p.start, stop_requested, settled)
            }
            (timeline, phase) => Err(TransitionError {
                from: phase.unwrap_or(RunPhase::Hold),
                to: p.phase,
                start: p.start,
                expected: timeline.is_some().then_some(0),
                overdue: false,
            }),
        };
        match result {
            Ok(()) => {
                pg.phase = Some(p.phase);
                pg.starts[p.phase.index()] = Some(p.start);
                notes.phase = Some(p);
                if p.phase == RunPhase::Done {
                    pg.done_at = Some(p.start);
                    notes.run_complete = true;
                    self.begin_stop(now_ns, StopCategory::Controlled, None, p.seq, notes);
                }
            }
            Err(e) => self.latch(
                now_ns,
                p.seq,
                FaultReason::PhaseSequence,
                Evidence::Transition(e),
                notes,
            ),
        }
    }

    /// Command `seq` while a transition the plan fixes is overdue (latched as
    /// [`FaultReason::PhaseSequence`]), or while the controller has not parked since it was
    /// asked (the gate's own category-1 stop). True if the command is refused.
    fn phase_overdue(&mut self, now_ns: u64, seq: u64, notes: &mut Notes) -> bool {
        let Some(pg) = &self.phases else { return false };
        if let Some((to, due)) = pg.next_due()
            && seq > due + pg.plan.tolerance_cycles(to)
        {
            let e = TransitionError {
                from: pg.phase.unwrap_or(RunPhase::Hold),
                to,
                start: seq,
                expected: Some(due),
                overdue: true,
            };
            self.latch(
                now_ns,
                seq,
                FaultReason::PhaseSequence,
                Evidence::Transition(e),
                notes,
            );
            return true;
        }
        if let Some(asked) = pg.park_asked_at
            && !matches!(pg.phase, Some(RunPhase::Park | RunPhase::Done))
            && seq > asked + PARK_ACCEPT_CYCLES
        {
            notes.park_refused = true;
            self.begin_stop(now_ns, StopCategory::Controlled, None, seq, notes);
            return true;
        }
        false
    }

    /// Bookkeeping of what the gate sends for `action` (one message per torque action, in
    /// order: the gate's `gate_seq` is this count).
    fn on_sent(&mut self, now_ns: u64, action: &Action) {
        let tau_nm = match *action {
            Action::Hold => return,
            Action::Forward { tau_nm, .. } | Action::SafeStop { tau_nm, .. } => tau_nm,
            Action::TorqueOff { .. } => {
                self.off_gate_seq.get_or_insert(self.sent);
                self.off_at_ns.get_or_insert(now_ns);
                [0.0; 3]
            }
        };
        let i = (self.sent % SENT_RING as u64) as usize;
        self.sent_tau[i] = tau_nm;
        self.sent_off[i] = matches!(action, Action::TorqueOff { .. });
        self.sent += 1;
    }

    /// The torque the gate sent as message `gate_seq`, if it is one of the last
    /// [`SENT_RING`].
    fn sent_torque(&self, gate_seq: u64) -> Option<([f64; 3], bool)> {
        (gate_seq < self.sent && self.sent - gate_seq <= SENT_RING as u64).then(|| {
            let i = (gate_seq % SENT_RING as u64) as usize;
            (self.sent_tau[i], self.sent_off[i])
        })
    }

    /// The applied-torque check of sample `s`: `Some(evidence)` when it is a mismatch.
    fn applied_mismatch(&self, s: &SensorIn, tolerance_nm: f64) -> Option<Evidence> {
        let Some(g) = s.applied_gate_seq else {
            // Nothing applied yet: the plant must hold zero.
            return worst(|j| s.tau_applied_nm[j].abs())
                .filter(|&(_, d)| d > tolerance_nm)
                .map(|(joint, diff_nm)| Evidence::Applied { joint, diff_nm });
        };
        let Some((sent, sent_off)) = self.sent_torque(g) else {
            return Some(Evidence::Applied {
                joint: 3,
                diff_nm: 0.0,
            });
        };
        // The plant holds zero under a torque off, or after its own watchdog (latched as
        // `plant-watchdog`). Off under a torque the gate sent (e.g. it judged it non-finite)
        // is the plant not following: every joint compares with zero applied.
        let want = if s.applied_off && (sent_off || s.watchdog_tripped) {
            [0.0; 3]
        } else {
            sent
        };
        worst(|j| (s.tau_applied_nm[j] - want[j]).abs())
            .filter(|&(_, d)| d > tolerance_nm) // worst() maps NaN to infinity
            .map(|(joint, _)| Evidence::Applied {
                joint,
                diff_nm: s.tau_applied_nm[usize::from(joint)] - want[usize::from(joint)],
            })
    }

    /// The acknowledgement of the torque off: a sample that holds zero under the gate's
    /// torque-off message (or later), or under the plant's own watchdog.
    fn observe_off_ack(&mut self, s: &SensorIn) {
        if self.phase == Phase::TorqueOff
            && let Some(off) = self.off_gate_seq
            && s.applied_off
            && s.tau_applied_nm.iter().all(|v| *v == 0.0)
            && (s.watchdog_tripped || s.applied_gate_seq.is_some_and(|g| g >= off))
        {
            self.acknowledged = true;
        }
    }

    fn on_sensor(&mut self, now_ns: u64, s: SensorIn, notes: &mut Notes) {
        self.prev = self.last;
        self.last = Some(s);
        self.fresh = true;
        self.last_sensor_ns = now_ns;
        if s.watchdog_tripped {
            // The plant's last line of defence fired: it no longer applies our torques.
            self.latch(
                now_ns,
                s.seq,
                FaultReason::PlantWatchdog,
                Evidence::PlantWatchdog,
                notes,
            );
        } else if s.hardware_fault {
            // Category 0: a drive in fault, or a bus that lost frames, cannot hold the robot.
            self.latch(
                now_ns,
                s.seq,
                FaultReason::HardwareFault,
                Evidence::HardwareFault,
                notes,
            );
            // The flag stays set in every later sample (latched by the driver): the other
            // checks are moot, but the torque off must still be acknowledged by them.
            self.observe_off_ack(&s);
            return;
        } else if let Some(joint) = s.q_rad.iter().position(|v| !v.is_finite()) {
            self.latch(
                now_ns,
                s.seq,
                FaultReason::SensorInvalid,
                Evidence::SensorNonFinite { joint: joint as u8 },
                notes,
            );
            return;
        }
        if s.refused_torques > self.refused_torques {
            self.refused_torques = s.refused_torques;
            notes.foreign_torques = Some(s.refused_torques);
        }
        self.observe_off_ack(&s);
        if let Some(a) = self.cfg.applied {
            match self.applied_mismatch(&s, a.tolerance_nm) {
                None => self.mismatch_run = 0,
                Some(e) => {
                    self.mismatch_run += 1;
                    if self.mismatch_run >= a.mismatch_cycles {
                        self.latch(now_ns, s.seq, FaultReason::AppliedMismatch, e, notes);
                        return;
                    }
                }
            }
        }
        if self.phase == Phase::Running && self.check_phases(now_ns, &s, notes) {
            return;
        }
        if self.phase == Phase::Running
            && let Some(m) = self.cfg.motion
        {
            self.check_motion(now_ns, &s, &m, notes);
        }
    }

    /// The run's phases on sample `s` (running only): the first sample plans the gate's
    /// timeline, or refuses the start ([`FaultReason::StartRefused`], before any torque); a
    /// robot not settled `approach.settle_timeout_s` after the approach's end latches
    /// [`FaultReason::NotSettled`]. True if it latched.
    fn check_phases(&mut self, now_ns: u64, s: &SensorIn, notes: &mut Notes) -> bool {
        let Some(pg) = &mut self.phases else {
            return false;
        };
        let q = Vector3::from(s.q_rad);
        let t = match pg.timeline {
            Some(t) => t,
            None => match pg.plan.begin(&q) {
                Ok(t) => *pg.timeline.insert(t),
                Err(e) => {
                    self.latch(
                        now_ns,
                        s.seq,
                        FaultReason::StartRefused,
                        Evidence::Start(e),
                        notes,
                    );
                    return true;
                }
            },
        };
        let settling = matches!(
            pg.phase,
            None | Some(RunPhase::Hold | RunPhase::Approach | RunPhase::Settle)
        );
        if t.has_phases()
            && settling
            && pg.park_asked_at.is_none()
            && s.seq >= t.k_settle() + pg.plan.settle_timeout_cycles()
        {
            let e = q - pg.plan.start_q_rad();
            let joint = e.iamax();
            let evidence = Evidence::NotSettled {
                joint: joint as u8,
                error_rad: e[joint].abs(),
                tol_rad: pg.plan.settle_tol_rad(),
            };
            self.latch(now_ns, s.seq, FaultReason::NotSettled, evidence, notes);
            return true;
        }
        false
    }

    /// The motion limits on sample `s` (running only).
    fn check_motion(
        &mut self,
        now_ns: u64,
        s: &SensorIn,
        m: &MotionLimitsConfig,
        notes: &mut Notes,
    ) {
        let q = s.q_rad;
        if let Some((joint, q_rad)) = joint_outside_soft_limits(&q, m) {
            self.latch(
                now_ns,
                s.seq,
                FaultReason::JointPositionLimit,
                Evidence::JointPosition { joint, q_rad },
                notes,
            );
            return;
        }
        if let Some(p) = self.prev
            && p.seq < s.seq
        {
            let dt_s = (s.seq - p.seq) as f64 * self.cfg.period_ns as f64 * 1e-9;
            if let Some((joint, qdot_radps)) = joint_too_fast(&p.q_rad, &q, dt_s, m) {
                self.latch(
                    now_ns,
                    s.seq,
                    FaultReason::JointVelocityLimit,
                    Evidence::JointVelocity { joint, qdot_radps },
                    notes,
                );
                return;
            }
        }
        let Some(pg) = &self.phases else { return };
        let Some(t) = &pg.timeline else { return };
        // A reference the gate cannot compute is not evidence against the robot.
        let Ok(qd) = t.reference(&pg.plan, s.seq) else {
            return;
        };
        match worst(|j| (qd.q_rad[j] - q[j]).abs()).filter(|&(_, e)| e > m.following_error_rad) {
            None => self.follow_run = 0,
            Some((joint, _)) => {
                self.follow_run += 1;
                if self.follow_run >= u64::from(m.following_error_cycles) {
                    let error_rad = qd.q_rad[usize::from(joint)] - q[usize::from(joint)];
                    self.latch(
                        now_ns,
                        s.seq,
                        FaultReason::FollowingError,
                        Evidence::Following { joint, error_rad },
                        notes,
                    );
                }
            }
        }
    }

    fn on_tick(&mut self, now_ns: u64, notes: &mut Notes) {
        if self.phase != Phase::Running {
            return;
        }
        let c = self.next_cycle;
        let t0 = self.cfg.t0_ns;
        if let Some(d) = self.cfg.deadline {
            // Cycles whose deadline passed without a command count towards the streak.
            let overdue = match now_ns.checked_sub(t0.saturating_add(d.deadline_ns)) {
                Some(past) if past > 0 => (past / self.cfg.period_ns + 1)
                    .min(self.cfg.cycles)
                    .saturating_sub(c),
                _ => 0,
            };
            let streak = self.counts.consecutive + overdue;
            if streak >= d.max_consecutive_misses {
                self.latch(
                    now_ns,
                    c,
                    FaultReason::DeadlineMisses,
                    Evidence::MissStreak { cycles: streak },
                    notes,
                );
                return;
            }
        }
        if c >= self.cfg.cycles {
            return;
        }
        let sensor_silent_ns = now_ns.saturating_sub(self.last_sensor_ns);
        if let Some(t) = self.cfg.plant_silence_ns
            && sensor_silent_ns > t
        {
            self.latch(
                now_ns,
                c,
                FaultReason::PlantDead,
                Evidence::PlantSilent {
                    silent_ns: sensor_silent_ns,
                },
                notes,
            );
            return;
        }
        let cmd_silent_ns = now_ns.saturating_sub(self.last_cmd_ns);
        if let Some(t) = self.cfg.controller_silence_ns
            && cmd_silent_ns > t
            && now_ns > t0.saturating_add(t)
        {
            self.latch(
                now_ns,
                c,
                FaultReason::ControllerSilent,
                Evidence::ControllerSilent {
                    silent_ns: cmd_silent_ns,
                },
                notes,
            );
        }
    }

    fn on_waited(&mut self, now_ns: u64, waited_ns: u64, notes: &mut Notes) -> Action {
        if self.done {
            return Action::Hold;
        }
        match self.phase {
            Phase::Running => {
                if let Some(t) = self.cfg.controller_wait_ns
                    && waited_ns >= t
                {
                    let c = self.next_cycle;
                    self.latch(
                        now_ns,
                        c,
                        FaultReason::ControllerSilent,
                        Evidence::ControllerTimeout { waited_ns },
                        notes,
                    );
                }
            }
            Phase::SafeStop => {
                if self.cfg.plant_wait_ns.is_some_and(|t| waited_ns >= t) {
                    // The plant is gone: no sample to answer. Torque off, once, then the
                    // acknowledgement wait ends it.
                    self.phase = Phase::TorqueOff;
                    notes.torque_off = Some(TorqueOffNote {
                        cycle: self.next_cycle,
                        reason: self.fault.map(|f| f.reason),
                        message: "no sample to answer: the plant is gone",
                    });
                    let s = self.last.unwrap_or_default();
                    return Action::TorqueOff {
                        seq: s.seq,
                        t_sample_ns: s.t_sample_ns,
                    };
                }
            }
            Phase::TorqueOff => {
                if self.off_at_ns.is_none() {
                    // Torque off was decided but never sent (no sample came to answer): send
                    // it now, answering the last sample.
                    let s = self.last.unwrap_or_default();
                    return Action::TorqueOff {
                        seq: s.seq,
                        t_sample_ns: s.t_sample_ns,
                    };
                }
                if waited_ns >= self.cfg.ack_timeout_ns {
                    self.done = true; // nobody acknowledges: the plant is gone
                    notes.off_acknowledged = Some(self.acknowledged);
                }
            }
        }
        Action::Hold
    }

    fn on_death(&mut self, now_ns: u64, d: DeathIn, notes: &mut Notes) {
        if d.finished && self.run_complete() {
            return; // the controller after its last phase, the plant after the torque off
        }
        if d.reason == FaultReason::RecorderDead && !self.cfg.recorder_required {
            notes.recorder_lost = true;
            return;
        }
        let cycles = self.cfg.cycles;
        if self.next_cycle >= cycles {
            return; // every command is in: the run is over
        }
        // A child that finished its last cycle exits 0 while the gate may still be waiting
        // for a late command of the last cycles: that is the end of the run, not a death.
        // (A clean exit before that is a death; the silence checks would catch it too.)
        let last_cycle_ns = self
            .cfg
            .t0_ns
            .saturating_add(cycles.saturating_sub(1).saturating_mul(self.cfg.period_ns));
        if d.finished && now_ns >= last_cycle_ns {
            return;
        }
        let c = self.next_cycle;
        self.latch(now_ns, c, d.reason, Evidence::ProcessDeath, notes);
    }

    fn on_answer(&mut self, now_ns: u64, notes: &mut Notes) -> Action {
        let fresh = core::mem::take(&mut self.fresh);
        if self.phase == Phase::Running || self.done {
            return Action::Hold;
        }
        if self.phase == Phase::TorqueOff && self.off_at_ns.is_some() {
            let waited_ns = now_ns.saturating_sub(self.off_at_ns.unwrap_or(now_ns));
            if self.acknowledged || waited_ns >= self.cfg.ack_timeout_ns {
                self.done = true;
                notes.off_acknowledged = Some(self.acknowledged);
                return Action::Hold;
            }
            if !fresh {
                return Action::Hold; // re-sent once per new sample
            }
        }
        let sample = match self.last {
            Some(s) if fresh => s,
            // No sample needed to turn the torque off (the plant may be gone).
            _ if self.phase == Phase::TorqueOff || now_ns >= self.safe_stop_end_ns => {
                self.last.unwrap_or_default()
            }
            _ => return Action::Hold,
        };
        if self.phase == Phase::SafeStop && now_ns >= self.safe_stop_end_ns {
            self.phase = Phase::TorqueOff;
            notes.torque_off = Some(TorqueOffNote {
                cycle: sample.seq,
                reason: None,
                message: "safe stop done",
            });
        }
        match (self.phase, self.cfg.safe_stop) {
            (
                Phase::SafeStop,
                SafeStopPlan::GravityDamping {
                    damping_nms_per_rad,
                    ..
                },
            ) => {
                let q = Vector3::from(sample.q_rad);
                let qdot = match self.prev {
                    Some(p) if p.seq < sample.seq => {
                        let period_s = self.cfg.period_ns as f64 * 1e-9;
                        (q - Vector3::from(p.q_rad)) / ((sample.seq - p.seq) as f64 * period_s)
                    }
                    _ => Vector3::zeros(),
                };
                let t = safe_stop_torque(
                    &self.model,
                    &self.cfg.limiter,
                    &q,
                    &qdot,
                    damping_nms_per_rad,
                );
                Action::SafeStop {
                    seq: sample.seq,
                    t_sample_ns: sample.t_sample_ns,
                    tau_nm: [t[0], t[1], t[2]],
                }
            }
            _ => {
                self.phase = Phase::TorqueOff;
                Action::TorqueOff {
                    seq: sample.seq,
                    t_sample_ns: sample.t_sample_ns,
                }
            }
        }
    }

    /// Latches `reason` for `cycle` (the first fault wins) and starts its stop.
    fn latch(
        &mut self,
        now_ns: u64,
        cycle: u64,
        reason: FaultReason,
        evidence: Evidence,
        notes: &mut Notes,
    ) {
        if self.fault.is_some() {
            return;
        }
        let category = stop_category(reason, self.cfg.estop);
        if self.phase != Phase::Running
            && category == StopCategory::Controlled
            && reason != FaultReason::EmergencyStop
        {
            // Already stopping on a request: only what needs torque off at once still counts.
            return;
        }
        self.fault = Some(Fault {
            reason,
            cycle,
            detected_cycle: now_ns.saturating_sub(self.cfg.t0_ns) / self.cfg.period_ns,
            evidence,
        });
        match self.phase {
            Phase::Running => self.begin_stop(now_ns, category, Some(reason), cycle, notes),
            Phase::SafeStop if category == StopCategory::Immediate => {
                // Category 0 overrides a running safe stop.
                self.phase = Phase::TorqueOff;
                notes.torque_off = Some(TorqueOffNote {
                    cycle,
                    reason: Some(reason),
                    message: "",
                });
            }
            Phase::SafeStop | Phase::TorqueOff => {}
        }
    }

    /// Ends the running phase: the safe stop (category 1 with a gravity-damping plan) or
    /// torque off.
    fn begin_stop(
        &mut self,
        now_ns: u64,
        category: StopCategory,
        reason: Option<FaultReason>,
        cycle: u64,
        notes: &mut Notes,
    ) {
        match (category, self.cfg.safe_stop) {
            (StopCategory::Controlled, SafeStopPlan::GravityDamping { duration_ns, .. }) => {
                self.phase = Phase::SafeStop;
                self.safe_stop_end_ns = now_ns.saturating_add(duration_ns);
                notes.safe_stop_started = true;
            }
            _ => {
                self.phase = Phase::TorqueOff;
                notes.torque_off = Some(TorqueOffNote {
                    cycle,
                    reason,
                    message: if reason.is_none() {
                        "stop requested"
                    } else {
                        ""
                    },
                });
            }
        }
    }
}
