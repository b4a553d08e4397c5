//! The run's phases: a run that starts where the robot stands (issue 21).
//!
//! ```text
//!  cycle 0                k_approach         k_settle          k_task              k_park       k_done
//!  | Hold                 | Approach         | Settle          | Task              | Park        | Done
//!  | the measured pose    | quintic, joint   | the task's      | the paper's path  | to rest,    | the gate's
//!  | held (hold_s)        | space, to the    | start pose,     | from its start,   | (move to    | category-1
//!  |                      | task's start     | until settled   | duration_s        | park_pose), | stop
//!  |                      |                  |                 |                   | park_hold_s |
//! ```
//!
//! - **Hold.** Once the drives are enabled, the configured law holds the pose of the first
//!   measurement ([`Timeline::q_hold_rad`]) for `run.hold_s`.
//! - **Approach.** A joint-space quintic (zero velocity and acceleration at both ends) from
//!   the held pose to the task's start pose. Its duration follows from the largest joint
//!   distance and `approach.max_joint_speed_rad_s` / `approach.max_joint_accel_rad_s2`
//!   (`15 d / 8 v` and `sqrt(10 d / (sqrt(3) a))`, the quintic's peaks), rounded up to whole
//!   periods. Empty when the robot already stands at the start pose.
//! - **Settle.** The start pose, held, until every joint is within `approach.settle_tol_rad`
//!   and slower than `approach.settle_speed_rad_s` for `approach.settle_s`; the task starts
//!   the cycle after. The gate latches `not-settled` if that does not happen within
//!   `approach.settle_timeout_s` of the approach's end.
//! - **Task.** The paper's trajectory from its start, `t = (k - k_task) period`, for
//!   `run.duration_s` (the `hold` scenario: the start pose, held). The tracking figures are
//!   computed over this phase only.
//! - **Park.** At the end of the task, or on a stop request, the reference comes to rest:
//!   during the task it finishes the current stroke of the path (at most one half period,
//!   along the path the gate already checked), during the approach it decelerates with
//!   `approach.max_joint_accel_rad_s2` ([`StopProfile`]), at rest it stays. Then, with
//!   `approach.park_pose`, a quintic to that pose. Then the pose is held for
//!   `run.park_hold_s`.
//! - **Done.** The controller has nothing more to command; the gate makes the category-1 stop
//!   (its safe stop, then torque off).
//!
//! The reference is continuous in position, velocity and acceleration across every boundary:
//! every piece starts where the previous one is, at its velocity and acceleration (the path
//! and the quintics start and end at rest).
//!
//! The law: the configured one (ST-SMC, FF-ST-SMC or AFF-ST-SMC), in every phase, against the
//! phase's reference; AFF-ST-SMC's adaptation runs in the task only, so its estimate starts
//! the task at its prior, as in the paper's protocol. (Why not gravity compensation plus
//! damping: its steady-state error under the model mismatch is `dG / Kp`, about 2 mrad here,
//! above the settle tolerance; the laws' super-twisting integrators remove it, and the torque
//! is continuous into the task because the law is the same.)
//!
//! Who decides: the controller ([`Sequencer`], inside `ControllerCore`) runs the timeline
//! and announces its phase and the phase's first cycle in every command. The gate's
//! [`crate::safety::monitor::Monitor`] builds its own [`Timeline`] from its own first sample,
//! takes the announced transitions as events, checks them against its own plan
//! ([`Timeline::check_transition`]) and measures the following error against its own
//! reference.
//!
//! `run.phases = false` is the paper's protocol: [`Timeline::task_only`], the task from
//! cycle 0, no park; every figure is as before.
//!
//! Everything here is pure and allocation-free after construction.

use core::fmt;

use nalgebra::Vector3;
use thiserror::Error;

use crate::config::{ApproachConfig, ConfigError, MotionLimitsConfig, StackConfig};
use crate::kinematics::{DeltaKinematics, KinematicsError};
use crate::motion::{Motion, MotionError};
use crate::trajectory::{JointRef, quintic};

pub use crate::safety::transitions::TransitionError;

/// The settle test's speed is the mean speed over this window, s (a mean over many encoder
/// counts: one count of a 17-bit encoder in one period is 0.048 rad/s).
pub const SETTLE_SPEED_WINDOW_S: f64 = 0.02;
/// Most cycles of the settle speed window (its ring of measurements).
const SETTLE_RING: usize = 64;
/// Points at which a planned move is checked for kinematic feasibility.
const FEASIBILITY_SAMPLES: usize = 64;
/// A transition the gate can compute (the approach's start and end, park's end) may come this
/// many cycles from the gate's own plan: the controller and the gate plan from their own first
/// sample, which may differ by a few encoder counts (a period's rounding). The end of a
/// planned move may come one [`MOVE_GRID_S`] more ([`PhasePlan::tolerance_cycles`]).
pub const TRANSITION_TOLERANCE_CYCLES: u64 = 2;
/// The shortest move, s: a tiny distance is not covered in a few periods. Every move lasts
/// at least this, even one of zero distance (a constant reference): a move that is empty on
/// one side only (the controller's first sample a few counts from the gate's, the robot
/// sagging while the controller's first cycle was late) would put the two plans a whole
/// phase apart (seen in CI on 2026-12-21 as `phase-sequence` at the approach's start).
pub const MIN_MOVE_S: f64 = 0.1;
/// Moves last whole multiples of this, s: the controller and the gate plan the approach from
/// their own first sample, and their durations agree but where the raw duration lies within
/// a few counts' worth of a grid line; there they differ by one step, which the gate accepts
/// ([`PhasePlan::tolerance_cycles`]).
pub const MOVE_GRID_S: f64 = 0.05;
/// The quintic's peak `ds/dtau` (at `tau = 1/2`).
const QUINTIC_PEAK_SPEED: f64 = 15.0 / 8.0;
/// The quintic's peak `|d2s/dtau2|` (`10 / sqrt(3)`, at `tau = 1/2 -+ sqrt(3)/6`).
const QUINTIC_PEAK_ACCEL: f64 = 5.773_502_691_896_258;

/// Whole periods of `period_s` in one [`MOVE_GRID_S`] (at least one).
fn grid_cycles(period_s: f64) -> u64 {
    (MOVE_GRID_S / period_s).round().max(1.0) as u64
}

/// A phase of the run. The wire code is [`RunPhase::code`] (0: none yet).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RunPhase {
    /// The measured pose held, once the drives are enabled.
    Hold,
    /// The move to the task's start pose.
    Approach,
    /// At the start pose, until settled.
    Settle,
    /// The paper's trajectory (the figures are computed here).
    Task,
    /// To rest, to the park pose, held.
    Park,
    /// Nothing more to command: the gate's category-1 stop.
    Done,
}

impl RunPhase {
    /// Every phase, in order.
    pub const ALL: [RunPhase; 6] = [
        Self::Hold,
        Self::Approach,
        Self::Settle,
        Self::Task,
        Self::Park,
        Self::Done,
    ];

    /// The name in logs, summaries and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Hold => "hold",
            Self::Approach => "approach",
            Self::Settle => "settle",
            Self::Task => "task",
            Self::Park => "park",
            Self::Done => "done",
        }
    }

    /// The wire code (1 to 6; 0 means no phase).
    pub fn code(self) -> u32 {
        match self {
            Self::Hold => 1,
            Self::Approach => 2,
            Self::Settle => 3,
            Self::Task => 4,
            Self::Park => 5,
            Self::Done => 6,
        }
    }

    /// The phase of a wire code (`None`: 0 or unknown).
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.code() == code)
    }

    /// Its index in [`RunPhase::ALL`].
    pub fn index(self) -> usize {
        self.code() as usize - 1
    }
}

impl fmt::Display for RunPhase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why a run cannot start from the measured pose (before any torque), or a phase reference
/// cannot be computed.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum PhaseError {
    /// A measured joint angle is outside the soft joint limits (`safety.motion`).
    #[error(
        "joint {joint} stands at {q_rad:.4} rad, outside the soft joint limits [{min_rad:.4}, \
         {max_rad:.4}] rad (safety.motion.q_min_rad / q_max_rad): the run is refused before any \
         torque"
    )]
    OutsideSoftLimits {
        /// 0-based joint.
        joint: u8,
        /// Its angle, rad.
        q_rad: f64,
        /// The lower soft limit, rad.
        min_rad: f64,
        /// The upper soft limit, rad.
        max_rad: f64,
    },
    /// The measured angles are not finite.
    #[error("the measured joint angles are not finite: the run is refused before any torque")]
    NonFinite,
    /// The measured pose has no forward kinematics (the robot cannot stand so).
    #[error(
        "the measured pose has no forward kinematics ({0}): the run is refused before any torque"
    )]
    Pose(KinematicsError),
    /// The move from the measured pose would leave the soft joint limits or pass a
    /// configuration without kinematics.
    #[error(
        "the approach from the measured pose would pass a configuration without kinematics \
         ({source}) at {fraction:.2} of the move: the run is refused before any torque"
    )]
    Approach {
        /// Where along the move (0 to 1).
        fraction: f64,
        /// The kinematic failure.
        source: KinematicsError,
    },
    /// The task's reference could not be evaluated (cannot happen for a checked motion).
    #[error("task reference: {0}")]
    Motion(#[from] MotionError),
    /// A reference's forward kinematics failed.
    #[error("reference kinematics: {0}")]
    Kinematics(#[from] KinematicsError),
}

/// A joint-space rest-to-rest quintic: `q(t) = q0 + (q1 - q0) s(t / T)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointQuintic {
    /// Start pose, rad.
    pub q0_rad: Vector3<f64>,
    /// End pose, rad.
    pub q1_rad: Vector3<f64>,
    /// Duration, s (0: no move).
    pub duration_s: f64,
}

impl JointQuintic {
    /// The move from `q0` to `q1` within `max_speed` (rad/s) and `max_accel` (rad/s^2) on every
    /// joint: the shortest duration the two bounds allow, at least [`MIN_MOVE_S`], rounded up
    /// to whole multiples of [`MOVE_GRID_S`] and of `period_s` (a zero distance too: its
    /// reference is constant).
    pub fn plan(
        q0_rad: Vector3<f64>,
        q1_rad: Vector3<f64>,
        max_speed: f64,
        max_accel: f64,
        period_s: f64,
    ) -> Self {
        let d = (q1_rad - q0_rad).amax();
        let t = (QUINTIC_PEAK_SPEED * d / max_speed)
            .max((QUINTIC_PEAK_ACCEL * d / max_accel).sqrt())
            .max(MIN_MOVE_S);
        let grid = grid_cycles(period_s) as f64 * period_s;
        let duration_s = (t / grid).ceil() * grid;
        Self {
            q0_rad,
            q1_rad,
            duration_s,
        }
    }

    /// Whole periods of `period_s` it lasts.
    pub fn cycles(&self, period_s: f64) -> u64 {
        (self.duration_s / period_s).round() as u64
    }

    /// Position, velocity and acceleration at `t_s` from its start (held at the ends).
    pub fn eval(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let d = self.q1_rad - self.q0_rad;
        if self.duration_s <= 0.0 || t_s >= self.duration_s {
            return (self.q1_rad, Vector3::zeros(), Vector3::zeros());
        }
        let t = self.duration_s;
        let (s, ds, dds) = quintic((t_s / t).clamp(0.0, 1.0));
        (self.q0_rad + d * s, d * (ds / t), d * (dds / (t * t)))
    }
}

/// A stop from a moving state `(q0, v0, a0)` to rest: per joint the quintic with those
/// initial conditions, zero velocity and acceleration at `T`, ending at
/// `q0 + v0 T / 2 + a0 T^2 / 12` (with `a0 = 0` its velocity is `v0 (1 - 3 tau^2 + 2 tau^3)`,
/// which falls monotonically, with a peak deceleration `1.5 v0 / T`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopProfile {
    q0_rad: Vector3<f64>,
    v0_radps: Vector3<f64>,
    a0_radps2: Vector3<f64>,
    c3: Vector3<f64>,
    c4: Vector3<f64>,
    c5: Vector3<f64>,
    /// Duration, s.
    pub duration_s: f64,
}

impl StopProfile {
    /// The stop from `(q0, v0, a0)` whose deceleration stays within `max_accel` (or within
    /// `|a0|`, where the state already accelerates harder), rounded up to whole periods.
    pub fn plan(
        q0_rad: Vector3<f64>,
        v0_radps: Vector3<f64>,
        a0_radps2: Vector3<f64>,
        max_accel: f64,
        period_s: f64,
    ) -> Self {
        let bound = max_accel.max(a0_radps2.amax()) * (1.0 + 1e-9);
        let mut t = (1.5 * v0_radps.amax() / max_accel).max(2.0 * period_s);
        let mut sut = Self::with_duration(q0_rad, v0_radps, a0_radps2, t);
        for _ in 0..60 {
            if sut.peak_accel() <= bound {
                break;
            }
            t *= 1.1;
            sut = Self::with_duration(q0_rad, v0_radps, a0_radps2, t);
        }
        let t = (sut.duration_s / period_s).ceil() * period_s;
        Self::with_duration(q0_rad, v0_radps, a0_radps2, t)
    }

    fn with_duration(q0: Vector3<f64>, v0: Vector3<f64>, a0: Vector3<f64>, t: f64) -> Self {
        // h: the end's offset beyond the known part of the polynomial; g, m: the velocity and
        // acceleration the rest must cancel at T.
        let h = -v0 * (t / 2.0) - a0 * (5.0 * t * t / 12.0);
        let g = -v0 - a0 * t;
        let m = -a0;
        let (t2, t3) = (t * t, t * t * t);
        Self {
            q0_rad: q0,
            v0_radps: v0,
            a0_radps2: a0,
            c3: (h * 10.0 - g * (4.0 * t) + m * (t2 / 2.0)) / t3,
            c4: (h * -15.0 + g * (7.0 * t) - m * t2) / (t3 * t),
            c5: (h * 6.0 - g * (3.0 * t) + m * (t2 / 2.0)) / (t3 * t2),
            duration_s: t,
        }
    }

    /// Position, velocity and acceleration `t_s` after its start (at rest after its end).
    pub fn eval(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let t = t_s.clamp(0.0, self.duration_s);
        let (q0, v0, a0) = (self.q0_rad, self.v0_radps, self.a0_radps2);
        let (t2, t3) = (t * t, t * t * t);
        let q =
            q0 + v0 * t + a0 * (t2 / 2.0) + self.c3 * t3 + self.c4 * (t3 * t) + self.c5 * (t3 * t2);
        if t_s >= self.duration_s {
            return (q, Vector3::zeros(), Vector3::zeros());
        }
        let v =
            v0 + a0 * t + self.c3 * (3.0 * t2) + self.c4 * (4.0 * t3) + self.c5 * (5.0 * t3 * t);
        let a = a0 + self.c3 * (6.0 * t) + self.c4 * (12.0 * t2) + self.c5 * (20.0 * t3);
        (q, v, a)
    }

    /// Where it ends, rad.
    pub fn end_rad(&self) -> Vector3<f64> {
        self.eval(self.duration_s).0
    }

    fn peak_accel(&self) -> f64 {
        (0..=64)
            .map(|i| self.eval(self.duration_s * f64::from(i) / 64.0).2.amax())
            .fold(0.0, f64::max)
    }
}

/// How the reference comes to rest when the park begins.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParkStart {
    /// It was at rest (hold, settle, a held task).
    Rest,
    /// The task's path, to the end of its current stroke at task time `t_rest_s`.
    Stroke {
        /// Task time of the stroke's end (a whole number of half periods), s.
        t_rest_s: f64,
    },
    /// A stop from the approach's state.
    Stop(StopProfile),
}

/// The park: to rest, optionally to the park pose, held; decided at `k_park`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParkPlan {
    /// Its first cycle.
    pub k_park: u64,
    /// How it comes to rest.
    pub start: ParkStart,
    /// The first cycle at rest.
    pub k_rest: u64,
    /// The pose at rest, rad.
    pub q_rest_rad: Vector3<f64>,
    /// The move to `approach.park_pose`, from `k_rest`.
    pub park_move: Option<JointQuintic>,
    /// The first cycle of the final hold.
    pub k_hold: u64,
    /// The pose held, rad.
    pub q_hold_rad: Vector3<f64>,
    /// The first cycle of [`RunPhase::Done`].
    pub k_done: u64,
}

/// Everything the phases are planned from (the configuration), and the task's reference.
#[derive(Debug, Clone)]
pub struct PhasePlan {
    enabled: bool,
    period_s: f64,
    hold_cycles: u64,
    approach: ApproachConfig,
    pub(crate) settle_cycles: u64,
    settle_timeout_cycles: u64,
    speed_window_cycles: u64,
    task_cycles: u64,
    park_hold_cycles: u64,
    soft: MotionLimitsConfig,
    kin: DeltaKinematics,
    /// The task's motion (`crate::motion::of_run`: the paper's ellipse, a held pose, a
    /// planned path).
    motion: Motion,
}

/// Seconds to whole periods, rounded.
fn cycles_of(s: f64, period_s: f64) -> u64 {
    (s / period_s).round().max(0.0) as u64
}

impl PhasePlan {
    /// The plan of `cfg` (its `run`, `approach`, `safety.motion` and the task's trajectory).
    pub fn new(cfg: &StackConfig) -> Result<Self, MotionError> {
        let motion = crate::motion::of_run(cfg)?;
        let period_s = cfg.period_s();
        let a = cfg.approach;
        Ok(Self {
            enabled: cfg.run.phases,
            period_s,
            hold_cycles: cycles_of(cfg.run.hold_s, period_s),
            approach: a,
            settle_cycles: cycles_of(a.settle_s, period_s).max(1),
            settle_timeout_cycles: cycles_of(a.settle_timeout_s, period_s).max(1),
            speed_window_cycles: cycles_of(SETTLE_SPEED_WINDOW_S, period_s)
                .clamp(1, SETTLE_RING as u64 - 1),
            task_cycles: cfg.cycles(),
            park_hold_cycles: cycles_of(cfg.run.park_hold_s, period_s),
            soft: cfg.safety.motion,
            kin: DeltaKinematics::new(&cfg.robot),
            motion,
        })
    }

    /// The run has phases (`run.phases`); otherwise the paper's protocol.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// The task's motion.
    pub fn motion(&self) -> &Motion {
        &self.motion
    }

    /// Cycles of the task (`run.duration_s`).
    pub fn task_cycles(&self) -> u64 {
        self.task_cycles
    }

    /// Cycles of the settle test (`approach.settle_s`).
    pub fn settle_cycles(&self) -> u64 {
        self.settle_cycles
    }

    /// Cycles after the approach's end within which the task must start.
    pub fn settle_timeout_cycles(&self) -> u64 {
        self.settle_timeout_cycles
    }

    /// The settle tolerance, rad.
    pub fn settle_tol_rad(&self) -> f64 {
        self.approach.settle_tol_rad
    }

    /// The task's start pose, rad.
    pub fn start_q_rad(&self) -> Vector3<f64> {
        self.motion.start_q_rad()
    }

    /// The control period, s.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// How many cycles from the gate's own plan the controller may announce `to`: the end of
    /// a planned move (the settle test's start, park's end) one [`MOVE_GRID_S`] more than
    /// [`TRANSITION_TOLERANCE_CYCLES`] (the two plans' durations may differ by one grid step).
    /// A following error from such a difference stays within one grid step's worth of the
    /// move (a 2.4 s approach of 1 rad: about 0.02 rad, against the 0.1 rad limit).
    pub fn tolerance_cycles(&self, to: RunPhase) -> u64 {
        match to {
            RunPhase::Settle | RunPhase::Done => {
                grid_cycles(self.period_s) + TRANSITION_TOLERANCE_CYCLES
            }
            _ => TRANSITION_TOLERANCE_CYCLES,
        }
    }

    /// Checks that a robot measured at `q_rad` may start: within the soft joint limits, with
    /// kinematics, and so is every point of the approach from there.
    pub fn check_start(&self, q_rad: &Vector3<f64>) -> Result<JointQuintic, PhaseError> {
        if q_rad.iter().any(|v| !v.is_finite()) {
            return Err(PhaseError::NonFinite);
        }
        for j in 0..3 {
            let (min_rad, max_rad) = (self.soft.q_min_rad[j], self.soft.q_max_rad[j]);
            if q_rad[j] < min_rad || q_rad[j] > max_rad {
                return Err(PhaseError::OutsideSoftLimits {
                    joint: j as u8,
                    q_rad: q_rad[j],
                    min_rad,
                    max_rad,
                });
            }
        }
        self.kin.forward(q_rad).map_err(PhaseError::Pose)?;
        let approach = self.plan_move(*q_rad, self.start_q_rad());
        self.check_move(&approach)?;
        Ok(approach)
    }

    /// The rest-to-rest move between two poses within the approach's bounds.
    fn plan_move(&self, q0: Vector3<f64>, q1: Vector3<f64>) -> JointQuintic {
        JointQuintic::plan(
            q0,
            q1,
            self.approach.max_joint_speed_rad_s,
            self.approach.max_joint_accel_rad_s2,
            self.period_s,
        )
    }

    /// Every point of `m` has kinematics. (Its joint range is the box between its ends: inside
    /// the soft limits when both ends are.)
    fn check_move(&self, m: &JointQuintic) -> Result<(), PhaseError> {
        for i in 0..=FEASIBILITY_SAMPLES {
            let fraction = i as f64 / FEASIBILITY_SAMPLES as f64;
            let q = m.q0_rad + (m.q1_rad - m.q0_rad) * fraction;
            self.kin
                .forward(&q)
                .map_err(|source| PhaseError::Approach { fraction, source })?;
        }
        Ok(())
    }

    /// The timeline of a run whose first measurement is `q_rad` (the paper's protocol: the
    /// task from cycle 0, whatever the measurement).
    pub fn begin(&self, q_rad: &Vector3<f64>) -> Result<Timeline, PhaseError> {
        if !self.enabled {
            return Ok(Timeline::task_only(self.task_cycles));
        }
        let approach = self.check_start(q_rad)?;
        let k_approach = self.hold_cycles;
        let k_settle = k_approach + approach.cycles(self.period_s);
        Ok(Timeline {
            phases: true,
            q_hold_rad: *q_rad,
            approach,
            k_approach,
            k_settle,
            settle_announced: false,
            k_task: None,
            task_cycles: self.task_cycles,
            park: None,
        })
    }

    /// The reference of the task at task time `t_s`.
    fn task_ref(&self, t_s: f64) -> Result<JointRef, PhaseError> {
        Ok(self.motion.joint(t_s)?)
    }

    /// A reference at rest at `q`.
    fn rest_ref(&self, q: &Vector3<f64>) -> Result<JointRef, PhaseError> {
        Ok(JointRef {
            q_rad: *q,
            qd_radps: Vector3::zeros(),
            qdd_radps2: Vector3::zeros(),
            x_m: self.kin.forward(q)?,
        })
    }

    /// A reference from a joint state.
    fn state_ref(
        &self,
        (q, qd, qdd): (Vector3<f64>, Vector3<f64>, Vector3<f64>),
    ) -> Result<JointRef, PhaseError> {
        Ok(JointRef {
            q_rad: q,
            qd_radps: qd,
            qdd_radps2: qdd,
            x_m: self.kin.forward(&q)?,
        })
    }

    /// Worst-case cycles of a phased run (its loops' bound): the hold, the longest approach
    /// within the soft limits, the settle timeout, the task, the longest park. Without phases,
    /// the task's cycles.
    pub fn max_cycles(&self) -> u64 {
        if !self.enabled {
            return self.task_cycles;
        }
        let span = Vector3::from_fn(|j, _| self.soft.q_max_rad[j] - self.soft.q_min_rad[j]);
        let longest_move = self.plan_move(Vector3::zeros(), span).cycles(self.period_s);
        let v = self.approach.max_joint_speed_rad_s;
        let stop = 1.5 * v / self.approach.max_joint_accel_rad_s2;
        let stroke = self.motion.longest_stroke_s();
        let to_rest = cycles_of(stop.max(stroke) * 2.0, self.period_s) + 2;
        let park_move = if self.approach.park_pose.is_some() {
            longest_move
        } else {
            0
        };
        self.hold_cycles
            + longest_move
            + self.settle_timeout_cycles
            + 1
            + self.task_cycles
            + to_rest
            + park_move
            + self.park_hold_cycles
            + 1
    }

    /// The park decided at `k_park` with the reference `at` there (`prev`: the phase it
    /// leaves; `k_task`: the task's first cycle when it leaves the task).
    fn plan_park(
        &self,
        k_park: u64,
        prev: RunPhase,
        at: &JointRef,
        k_task: Option<u64>,
    ) -> ParkPlan {
        let p = self.period_s;
        let held = matches!(self.motion, Motion::Hold(_));
        let (start, k_rest, q_rest) = match (prev, k_task) {
            (RunPhase::Task, Some(k_task)) if !held => {
                // To the end of the current stroke of the motion (the ellipse's half period,
                // a path's next waypoint), along the path the gate already checked.
                let t_park = (k_park - k_task) as f64 * p;
                let t_rest = self.motion.next_rest_s(t_park);
                let q_rest = self.motion.joint(t_rest).map_or(at.q_rad, |r| r.q_rad);
                let k_rest = k_task + (t_rest / p).ceil() as u64;
                (
                    ParkStart::Stroke { t_rest_s: t_rest },
                    k_rest.max(k_park),
                    q_rest,
                )
            }
            (RunPhase::Approach, _) => {
                let s = StopProfile::plan(
                    at.q_rad,
                    at.qd_radps,
                    at.qdd_radps2,
                    self.approach.max_joint_accel_rad_s2,
                    p,
                );
                let k_rest = k_park + (s.duration_s / p).round() as u64;
                (ParkStart::Stop(s), k_rest, s.end_rad())
            }
            _ => (ParkStart::Rest, k_park, at.q_rad),
        };
        let park_move = self
            .approach
            .park_pose
            .map(|pose| self.plan_move(q_rest, Vector3::from(pose)));
        let k_hold = k_rest + park_move.map_or(0, |m| m.cycles(p));
        let q_hold = park_move.map_or(q_rest, |m| m.q1_rad);
        ParkPlan {
            k_park,
            start,
            k_rest,
            q_rest_rad: q_rest,
            park_move,
            k_hold,
            q_hold_rad: q_hold,
            k_done: k_hold + self.park_hold_cycles,
        }
    }
}

/// The most cycles the run of `cfg` can last: with `run.phases`, the hold, the longest
/// approach, the settle timeout, the task and the longest park ([`PhasePlan::max_cycles`]);
/// otherwise [`StackConfig::cycles`]. The processes' loops run at most this long; a phased run
/// ends when the controller is done. It plans the phases (builds the trajectory): call it
/// once, before a loop, never in one. (Here, not in `config`: the configuration does not
/// plan.)
pub fn max_cycles(cfg: &StackConfig) -> u64 {
    PhasePlan::new(cfg).map_or(cfg.cycles(), |p| p.max_cycles())
}

/// The poses the run's phases move between, against the soft joint limits (`safety.motion`):
/// where the simulated robot starts (`plant.initial_q_rad`), the task's start pose and
/// `approach.park_pose`; and the task's reference itself. Known before anything starts, so a
/// start that would be refused at the first sample is refused before the processes start
/// (exit 2): the supervisor calls it on the configuration it resolves, after
/// [`StackConfig::validate`] (which checks each key, and plans nothing).
pub fn check_poses(cfg: &StackConfig) -> Result<(), ConfigError> {
    let m = &cfg.safety.motion;
    let outside = |q: &[f64; 3]| (0..3).find(|&j| q[j] < m.q_min_rad[j] || q[j] > m.q_max_rad[j]);
    let limits = |j: usize| {
        format!(
            "the soft joint limits [{}, {}] rad (safety.motion.q_min_rad[{j}] / \
             q_max_rad[{j}])",
            m.q_min_rad[j], m.q_max_rad[j]
        )
    };
    let plan = PhasePlan::new(cfg)
        .map_err(|e| ConfigError::Invalid(format!("the task's reference: {e}")))?;
    if !cfg.run.phases {
        return Ok(());
    }
    let start = plan.start_q_rad();
    let start = [start[0], start[1], start[2]];
    if let Some(j) = outside(&start) {
        return Err(ConfigError::Invalid(format!(
            "the task's start pose {start:?} rad has joint {j} outside {}",
            limits(j)
        )));
    }
    if let Some(p) = cfg.approach.park_pose {
        if let Some(j) = outside(&p) {
            return Err(ConfigError::Invalid(format!(
                "approach.park_pose {p:?} rad has joint {j} outside {}",
                limits(j)
            )));
        }
        crate::kinematics::DeltaKinematics::new(&cfg.robot)
            .forward(&p.into())
            .map_err(|e| {
                ConfigError::Invalid(format!(
                    "approach.park_pose {p:?} rad has no forward kinematics: {e}"
                ))
            })?;
    }
    if let Some(q) = cfg.plant.initial_q_rad {
        plan.check_start(&q.into())
            .map_err(|e| ConfigError::Invalid(format!("plant.initial_q_rad {q:?}: {e}")))?;
    }
    Ok(())
}

/// The instants of one run, decided as it goes: planned at its first measurement
/// ([`PhasePlan::begin`]), the task's start once settled, the park at the task's end or on a
/// stop request. `Copy`: the controller and the gate each keep their own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timeline {
    pub(crate) phases: bool,
    q_hold_rad: Vector3<f64>,
    approach: JointQuintic,
    pub(crate) k_approach: u64,
    pub(crate) k_settle: u64,
    /// The gate accepted the controller's start of the settle test (`k_settle` is its cycle
    /// from then on, and a second announcement is refused).
    pub(crate) settle_announced: bool,
    pub(crate) k_task: Option<u64>,
    task_cycles: u64,
    pub(crate) park: Option<ParkPlan>,
}

impl Timeline {
    /// The paper's protocol: the task from cycle 0, for `task_cycles`, no other phase.
    pub fn task_only(task_cycles: u64) -> Self {
        Self {
            phases: false,
            q_hold_rad: Vector3::zeros(),
            approach: JointQuintic {
                q0_rad: Vector3::zeros(),
                q1_rad: Vector3::zeros(),
                duration_s: 0.0,
            },
            k_approach: 0,
            k_settle: 0,
            settle_announced: false,
            k_task: Some(0),
            task_cycles,
            park: None,
        }
    }

    /// The run has phases.
    pub fn has_phases(&self) -> bool {
        self.phases
    }

    /// The pose held in the hold phase (the first measurement), rad.
    pub fn q_hold_rad(&self) -> Vector3<f64> {
        self.q_hold_rad
    }

    /// The approach.
    pub fn approach(&self) -> &JointQuintic {
        &self.approach
    }

    /// The approach's first cycle (the hold's end).
    pub fn k_approach(&self) -> u64 {
        self.k_approach
    }

    /// The settle phase's first cycle (the approach's end).
    pub fn k_settle(&self) -> u64 {
        self.k_settle
    }

    /// The task's first cycle, once decided.
    pub fn k_task(&self) -> Option<u64> {
        self.k_task
    }

    /// The cycle at which the task ends by itself (`k_task + task_cycles`), once decided.
    pub fn k_task_end(&self) -> Option<u64> {
        self.k_task.map(|k| k + self.task_cycles)
    }

    /// The park, once decided.
    pub fn park(&self) -> Option<&ParkPlan> {
        self.park.as_ref()
    }

    /// The first cycle of `phase` (`None`: not reached, not decided, or skipped).
    pub fn start_of(&self, phase: RunPhase) -> Option<u64> {
        match phase {
            RunPhase::Hold => self.phases.then_some(0),
            RunPhase::Approach => self.phases.then_some(self.k_approach),
            RunPhase::Settle => self.phases.then_some(self.k_settle),
            RunPhase::Task => self.k_task,
            RunPhase::Park => self.park.map(|p| p.k_park),
            RunPhase::Done => self.park.map(|p| p.k_done),
        }
    }

    /// The phase of cycle `k`.
    pub fn phase_at(&self, k: u64) -> RunPhase {
        if let Some(p) = &self.park
            && k >= p.k_park
        {
            return if k >= p.k_done {
                RunPhase::Done
            } else {
                RunPhase::Park
            };
        }
        if let Some(kt) = self.k_task
            && k >= kt
        {
            return RunPhase::Task;
        }
        if k >= self.k_settle {
            RunPhase::Settle
        } else if k >= self.k_approach {
            RunPhase::Approach
        } else {
            RunPhase::Hold
        }
    }

    /// The first cycle of the phase cycle `k` is in.
    pub fn phase_start_at(&self, k: u64) -> u64 {
        self.start_of(self.phase_at(k)).unwrap_or(0)
    }

    /// The reference of cycle `k` (its phase's).
    pub fn reference(&self, plan: &PhasePlan, k: u64) -> Result<JointRef, PhaseError> {
        let p = plan.period_s;
        match self.phase_at(k) {
            RunPhase::Hold => plan.rest_ref(&self.q_hold_rad),
            RunPhase::Approach => {
                plan.state_ref(self.approach.eval((k - self.k_approach) as f64 * p))
            }
            RunPhase::Settle => plan.rest_ref(&self.approach.q1_rad),
            RunPhase::Task => {
                let kt = self.k_task.unwrap_or(0);
                plan.task_ref((k - kt) as f64 * p)
            }
            RunPhase::Park | RunPhase::Done => {
                let Some(pk) = self.park else {
                    return plan.rest_ref(&self.q_hold_rad);
                };
                if k >= pk.k_hold {
                    return plan.rest_ref(&pk.q_hold_rad);
                }
                if k >= pk.k_rest {
                    return match pk.park_move {
                        Some(m) => plan.state_ref(m.eval((k - pk.k_rest) as f64 * p)),
                        None => plan.rest_ref(&pk.q_rest_rad),
                    };
                }
                match pk.start {
                    ParkStart::Rest => plan.rest_ref(&pk.q_rest_rad),
                    ParkStart::Stop(s) => plan.state_ref(s.eval((k - pk.k_park) as f64 * p)),
                    ParkStart::Stroke { t_rest_s } => {
                        let kt = self.k_task.unwrap_or(0);
                        plan.task_ref(((k - kt) as f64 * p).min(t_rest_s))
                    }
                }
            }
        }
    }

    /// Starts the task at cycle `k` (the settle test passed the cycle before).
    pub fn start_task(&mut self, k: u64) {
        if self.k_task.is_none() {
            self.k_task = Some(k);
        }
    }

    /// Starts the park at cycle `k` (the task's end, or a stop request), from the reference
    /// there; once.
    pub fn start_park(&mut self, plan: &PhasePlan, k: u64) -> Result<(), PhaseError> {
        if self.park.is_some() || !self.phases {
            return Ok(());
        }
        let prev = self.phase_at(k);
        let at = self.reference(plan, k)?;
        self.park = Some(plan.plan_park(k, prev, &at, self.k_task));
        Ok(())
    }
}

/// One phase of a run and the cycles it lasted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PhaseSpan {
    /// The phase.
    pub phase: RunPhase,
    /// Its first cycle.
    pub start: u64,
    /// Its cycles (to the next phase's start, or to `end` for the last).
    pub cycles: u64,
}

/// The phases of a run whose phases began at `starts` (by [`RunPhase::index`]; `None`: not
/// reached) and which ended at cycle `end`, in order. [`RunPhase::Done`] (the gate's final
/// stop) is not a span. The one rule the supervisor's summary and `recorder report` share.
pub fn phase_spans(starts: &[Option<u64>; 6], end: u64) -> impl Iterator<Item = PhaseSpan> + '_ {
    let present = move |i: usize| starts[i].map(|s| (i, s));
    (0..RunPhase::Done.index()).filter_map(move |i| {
        let (_, start) = present(i)?;
        let next = (i + 1..RunPhase::ALL.len())
            .find_map(present)
            .map_or(end, |(_, s)| s);
        Some(PhaseSpan {
            phase: RunPhase::ALL[i],
            start,
            cycles: next.max(start) - start,
        })
    })
}

/// The controller's side: the timeline it runs, the settle test, the park request.
#[derive(Debug, Clone)]
pub struct Sequencer {
    plan: PhasePlan,
    timeline: Option<Timeline>,
    settled_since: Option<u64>,
    ring_rad: [Vector3<f64>; SETTLE_RING],
    ring_k: [u64; SETTLE_RING],
    ring_len: usize,
    park_requested: bool,
}

/// One cycle of the sequencer: its phase and reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseStep {
    /// The phase of this cycle.
    pub phase: RunPhase,
    /// Its first cycle.
    pub phase_start: u64,
    /// The reference of this cycle.
    pub reference: JointRef,
    /// AFF-ST-SMC adapts in this cycle (the task only).
    pub adapt: bool,
}

impl Sequencer {
    /// The sequencer of `plan`; the timeline is planned at the first measurement.
    pub fn new(plan: PhasePlan) -> Self {
        Self {
            plan,
            timeline: None,
            settled_since: None,
            ring_rad: [Vector3::zeros(); SETTLE_RING],
            ring_k: [0; SETTLE_RING],
            ring_len: 0,
            park_requested: false,
        }
    }

    /// Its plan.
    pub fn plan(&self) -> &PhasePlan {
        &self.plan
    }

    /// The timeline (once the first measurement came).
    pub fn timeline(&self) -> Option<&Timeline> {
        self.timeline.as_ref()
    }

    /// A stop was requested: park from the next cycle on (once).
    pub fn request_park(&mut self) {
        self.park_requested = true;
    }

    /// The reference of cycle `k` with the measurement `q_rad` (the first call plans the
    /// timeline from it). Transitions the previous [`Sequencer::observe`] decided take effect
    /// here.
    pub fn begin_cycle(&mut self, k: u64, q_rad: &Vector3<f64>) -> Result<PhaseStep, PhaseError> {
        let timeline = match &mut self.timeline {
            Some(t) => t,
            None => self.timeline.insert(self.plan.begin(q_rad)?),
        };
        if timeline.has_phases() && timeline.park().is_none() {
            // The task's end parks at that very cycle (the cycles in between were skipped);
            // a stop request parks now.
            match timeline.k_task_end() {
                Some(end) if k >= end => timeline.start_park(&self.plan, end)?,
                _ if self.park_requested => timeline.start_park(&self.plan, k)?,
                _ => {}
            }
        }
        let phase = timeline.phase_at(k);
        Ok(PhaseStep {
            phase,
            phase_start: timeline.phase_start_at(k),
            reference: timeline.reference(&self.plan, k)?,
            adapt: phase == RunPhase::Task,
        })
    }

    /// The reference `h_s` after cycle `k` (the delay compensation's): the task's path a
    /// horizon ahead in the task, `current` (the reference of cycle `k`) in any other phase.
    pub fn reference_ahead(
        &self,
        k: u64,
        h_s: f64,
        current: &JointRef,
    ) -> Result<JointRef, PhaseError> {
        match self.timeline {
            Some(t) if t.phase_at(k) == RunPhase::Task => {
                let kt = t.k_task().unwrap_or(0);
                self.plan
                    .task_ref((k - kt) as f64 * self.plan.period_s + h_s)
            }
            _ => Ok(*current),
        }
    }

    /// After the law's step of cycle `k`: the settle test on the measurement `q_rad` (the
    /// error against the start pose and the mean speed over [`SETTLE_SPEED_WINDOW_S`]); the
    /// task starts at `k + 1` once it has held for `approach.settle_s`.
    pub fn observe(&mut self, k: u64, q_rad: &Vector3<f64>) {
        let i = (k % SETTLE_RING as u64) as usize;
        self.ring_rad[i] = *q_rad;
        self.ring_k[i] = k;
        self.ring_len = (self.ring_len + 1).min(SETTLE_RING);
        if self
            .timeline
            .is_none_or(|t| t.phase_at(k) != RunPhase::Settle)
        {
            self.settled_since = None;
            return;
        }
        let a = &self.plan.approach;
        let within = (q_rad - self.plan.start_q_rad()).amax() <= a.settle_tol_rad;
        // A window the stalls left without its first sample says nothing either way.
        let slow = self.mean_speed(k).is_none_or(|v| v <= a.settle_speed_rad_s);
        if !(within && slow) {
            self.settled_since = None;
            return;
        }
        let since = *self.settled_since.get_or_insert(k);
        if k + 1 - since >= self.plan.settle_cycles
            && let Some(t) = &mut self.timeline
        {
            t.start_task(k + 1);
        }
    }

    /// The mean speed of the fastest joint over the window ending at `k` (`None`: not enough
    /// measurements yet).
    fn mean_speed(&self, k: u64) -> Option<f64> {
        let w = self.plan.speed_window_cycles;
        let k0 = k.checked_sub(w)?;
        let i0 = (k0 % SETTLE_RING as u64) as usize;
        let i1 = (k % SETTLE_RING as u64) as usize;
        (self.ring_k[i0] == k0 && self.ring_len > w as usize).then(|| {
            (self.ring_rad[i1] - self.ring_rad[i0]).amax() / (w as f64 * self.plan.period_s)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::StackConfig;

    const P: f64 = 1e-3;

    fn plan(cfg: &StackConfig) -> PhasePlan {
        PhasePlan::new(cfg).unwrap()
    }

    /// The largest |velocity| and |acceleration| of `f` sampled every `dt` over `[0, t]`.
    fn peaks(f: impl Fn(f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>), t: f64) -> (f64, f64) {
        let n = 2000;
        (0..=n).fold((0.0, 0.0), |(v, a), i| {
            let (_, qd, qdd) = f(t * f64::from(i) / f64::from(n));
            (v.max(qd.amax()), a.max(qdd.amax()))
        })
    }

    #[test]
    fn when_a_move_is_planned_expect_its_peaks_within_the_bounds_and_rest_at_both_ends() {
        let (q0, q1) = (
            Vector3::new(-0.7, -0.7, -0.7),
            Vector3::new(-0.35, -0.6, -0.06),
        );
        for (v, a) in [(0.5, 2.0), (2.0, 0.5), (10.0, 100.0)] {
            let sut = JointQuintic::plan(q0, q1, v, a, P);
            let (vmax, amax) = peaks(|t| sut.eval(t), sut.duration_s);
            assert!(
                vmax <= v * (1.0 + 1e-9) && amax <= a * (1.0 + 1e-6),
                "{vmax} {amax}"
            );
            // The shortest duration the bounds allow, up to the grid: one grid step less would
            // break a bound (v and a scale as 1/T and 1/T^2).
            let shorter = sut.duration_s - MOVE_GRID_S;
            let (t, t_min) = (sut.duration_s, shorter.max(MIN_MOVE_S));
            let breaks = vmax * t / t_min > v || amax * (t / t_min).powi(2) > a;
            assert!(
                breaks || shorter < MIN_MOVE_S,
                "{t} s: {vmax} of {v}, {amax} of {a}"
            );
            assert_eq!(sut.eval(0.0).0, q0);
            let (q, qd, qdd) = sut.eval(sut.duration_s);
            assert_eq!((q, qd, qdd), (q1, Vector3::zeros(), Vector3::zeros()));
            let cycles = sut.duration_s / P;
            assert!((cycles - cycles.round()).abs() < 1e-6, "{cycles}");
        }
    }

    #[test]
    fn when_the_poses_are_the_same_expect_a_shortest_move_with_a_constant_reference() {
        let q = Vector3::new(0.1, 0.2, 0.3);
        let sut = JointQuintic::plan(q, q, 0.5, 2.0, P);
        assert_eq!(sut.duration_s, MIN_MOVE_S);
        for i in 0..=10 {
            let t = MIN_MOVE_S * f64::from(i) / 10.0;
            assert_eq!(sut.eval(t), (q, Vector3::zeros(), Vector3::zeros()), "{t}");
        }
        let near = q + Vector3::new(0.0, 1e-4, 0.0);
        assert_eq!(
            JointQuintic::plan(q, near, 0.5, 2.0, P).duration_s,
            MIN_MOVE_S
        );
    }

    /// The gate plans from its first sample, the controller from its own: at the start pose
    /// exactly on one side and a few counts off on the other (the robot sagged while the
    /// controller's first cycle was late), or a few counts apart across a grid line. The gate
    /// accepts the controller's transitions either way (CI, 2026-12-21: an approach empty on
    /// the gate's side only latched `phase-sequence` at cycle 500).
    #[test]
    fn when_the_controller_planned_from_another_first_sample_expect_the_gate_to_accept_its_transitions()
     {
        let cfg = StackConfig::default();
        let p = plan(&cfg);
        let start = p.start_q_rad();
        let count = std::f64::consts::TAU / 131_072.0;
        // Two first samples whose approach durations differ by one grid step.
        let across = (0..4000)
            .map(|i| start + Vector3::new(0.0005 * f64::from(i), 0.0, 0.0))
            .find(|q| {
                let a = p.begin(q).unwrap().k_settle();
                a != p
                    .begin(&(q + Vector3::new(3.0 * count, 0.0, 0.0)))
                    .unwrap()
                    .k_settle()
            })
            .expect("a distance across a grid line");
        let pairs = [
            (start, start + Vector3::new(-2e-4, 1e-4, 0.0)),
            (across, across + Vector3::new(3.0 * count, 0.0, 0.0)),
            (across + Vector3::new(3.0 * count, 0.0, 0.0), across),
        ];
        for (q_gate, q_ctrl) in pairs {
            let mut gate = p.begin(&q_gate).unwrap();
            let ctrl = p.begin(&q_ctrl).unwrap();
            assert_eq!(ctrl.k_approach(), gate.k_approach());
            assert!(
                ctrl.k_settle().abs_diff(gate.k_settle()) <= grid_cycles(P),
                "{q_gate}"
            );
            gate.check_transition(&p, RunPhase::Approach, ctrl.k_approach(), false, false)
                .unwrap();
            gate.check_transition(&p, RunPhase::Settle, ctrl.k_settle(), false, false)
                .unwrap();
            assert_eq!(gate.k_settle(), ctrl.k_settle());
            // Two grid steps off is refused.
            let mut gate = p.begin(&q_gate).unwrap();
            gate.check_transition(&p, RunPhase::Approach, ctrl.k_approach(), false, false)
                .unwrap();
            let far = gate.k_settle() + 2 * grid_cycles(P) + 1;
            assert!(
                gate.check_transition(&p, RunPhase::Settle, far, false, false)
                    .is_err()
            );
        }
    }

    #[test]
    fn when_two_first_samples_differ_by_a_count_expect_the_same_approach_duration() {
        // The controller and the gate plan from their own first sample.
        let count = std::f64::consts::TAU / 131_072.0;
        let q1 = Vector3::new(-0.35, -0.6, -0.06);
        let mut same = 0;
        let n = 400;
        for i in 0..n {
            let d = 0.001 + 0.002 * f64::from(i);
            let q0 = q1 + Vector3::new(d, 0.0, 0.0);
            let a = JointQuintic::plan(q0, q1, 0.5, 2.0, P);
            let b = JointQuintic::plan(q0 + Vector3::new(count, 0.0, 0.0), q1, 0.5, 2.0, P);
            same += u32::from(a.cycles(P) == b.cycles(P));
        }
        // Only a distance whose duration lies within a count's worth of a grid line differs.
        assert!(same >= n - 4, "{same} of {n}");
    }

    #[test]
    fn when_a_stop_is_planned_expect_it_continuous_at_its_start_and_at_rest_at_its_end() {
        let (q0, v0, a0) = (
            Vector3::new(0.1, -0.2, 0.3),
            Vector3::new(0.5, -0.3, 0.0),
            Vector3::new(1.5, 0.0, -2.0),
        );
        let sut = StopProfile::plan(q0, v0, a0, 2.0, P);
        let (q, v, a) = sut.eval(0.0);
        assert!((q - q0).amax() < 1e-15 && (v - v0).amax() < 1e-15 && (a - a0).amax() < 1e-12);
        let (_, v_end, a_end) = sut.eval(sut.duration_s - 1e-9);
        assert!(
            v_end.amax() < 1e-6 && a_end.amax() < 1e-3,
            "{v_end} {a_end}"
        );
        let (_, amax) = peaks(|t| sut.eval(t), sut.duration_s);
        assert!(amax <= 2.0 * (1.0 + 1e-6), "{amax}");
    }

    #[test]
    fn when_stopping_from_a_constant_speed_expect_the_speed_to_fall_monotonically() {
        let v0 = Vector3::new(0.5, 0.0, -0.25);
        let sut = StopProfile::plan(Vector3::zeros(), v0, Vector3::zeros(), 2.0, P);
        let mut last = f64::INFINITY;
        for i in 0..=100 {
            let v = sut.eval(sut.duration_s * f64::from(i) / 100.0).1[0];
            assert!(v <= last + 1e-12 && v >= -1e-12, "{v} after {last}");
            last = v;
        }
        assert!((sut.end_rad()[0] - 0.5 * sut.duration_s / 2.0).abs() < 1e-12);
    }

    #[test]
    fn when_the_measured_pose_is_outside_the_soft_limits_expect_the_start_refused_naming_the_joint()
    {
        let cfg = StackConfig::default();
        let sut = plan(&cfg);
        let q = Vector3::new(0.0, -1.5, 0.0);
        match sut.begin(&q) {
            Err(e @ PhaseError::OutsideSoftLimits { joint: 1, .. }) => {
                let m = e.to_string();
                assert!(m.contains("joint 1") && m.contains("-1.5000"), "{m}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            sut.begin(&Vector3::new(f64::NAN, 0.0, 0.0)),
            Err(PhaseError::NonFinite)
        );
    }

    #[test]
    fn when_the_paper_protocol_runs_expect_the_task_from_cycle_0_whatever_the_measurement() {
        let cfg = StackConfig::paper_protocol();
        let sut = plan(&cfg);
        let t = sut.begin(&Vector3::new(5.0, 5.0, 5.0)).unwrap();
        assert!(!t.has_phases());
        assert_eq!((t.phase_at(0), t.k_task()), (RunPhase::Task, Some(0)));
        let r = t.reference(&sut, 1234).unwrap();
        assert_eq!(r, sut.motion().joint(1234.0 * P).unwrap());
        assert_eq!(t.phase_at(u64::MAX / 2), RunPhase::Task);
    }

    /// A whole timeline run by the sequencer with the robot exactly on its reference: every
    /// phase in order, and the reference continuous across each boundary.
    #[test]
    fn when_the_robot_follows_the_reference_expect_every_phase_in_order_and_a_continuous_reference()
    {
        let mut cfg = StackConfig::default();
        cfg.run.duration_s = 1.0;
        let start = plan(&cfg).start_q_rad();
        let q0 = start + Vector3::new(0.2, -0.2, 0.2);
        let mut sut = Sequencer::new(plan(&cfg));
        let mut q = q0;
        let mut seen: Vec<(RunPhase, u64)> = Vec::new();
        let mut last: Option<JointRef> = None;
        for k in 0..20_000u64 {
            let st = sut.begin_cycle(k, &q).unwrap();
            if seen.last().is_none_or(|(p, _)| *p != st.phase) {
                seen.push((st.phase, st.phase_start));
            }
            assert_eq!(st.adapt, st.phase == RunPhase::Task);
            let r = st.reference;
            if let Some(l) = last {
                // One period at most: position from velocity, velocity from acceleration
                // (the path's jerk bounds the second).
                assert!((r.q_rad - l.q_rad).amax() <= 0.01 * 1.0 + 1e-9, "k {k}");
                assert!(
                    (r.qd_radps - l.qd_radps).amax() <= 0.2,
                    "k {k}: {l:?} -> {r:?}"
                );
            }
            last = Some(r);
            if st.phase == RunPhase::Done {
                break;
            }
            q = r.q_rad;
            sut.observe(k, &q);
        }
        let phases: Vec<RunPhase> = seen.iter().map(|(p, _)| *p).collect();
        assert_eq!(
            phases,
            [
                RunPhase::Hold,
                RunPhase::Approach,
                RunPhase::Settle,
                RunPhase::Task,
                RunPhase::Park,
                RunPhase::Done
            ]
        );
        let t = sut.timeline().unwrap();
        assert_eq!(t.q_hold_rad(), q0);
        assert_eq!(t.k_approach(), 500); // run.hold_s
        let settle = seen[2].1;
        let task = seen[3].1;
        assert_eq!(task - settle, plan(&cfg).settle_cycles()); // settled at once
        assert_eq!(seen[4].1, task + 1000); // run.duration_s
        let park = t.park().unwrap();
        assert_eq!(seen[5].1, park.k_done);
        assert_eq!(park.k_done - park.k_hold, 500); // run.park_hold_s
        assert!(matches!(park.start, ParkStart::Stroke { .. }));
    }

    #[test]
    fn when_a_park_is_requested_during_the_approach_expect_a_stop_then_the_hold() {
        let cfg = StackConfig::default();
        let start = plan(&cfg).start_q_rad();
        let mut sut = Sequencer::new(plan(&cfg));
        let q0 = start + Vector3::new(0.4, 0.0, 0.0);
        let mut q = q0;
        for k in 0..5000u64 {
            if k == 900 {
                sut.request_park();
            }
            let st = sut.begin_cycle(k, &q).unwrap();
            if k == 899 {
                assert_eq!(st.phase, RunPhase::Approach);
            }
            if k == 900 {
                assert_eq!((st.phase, st.phase_start), (RunPhase::Park, 900));
            }
            if st.phase == RunPhase::Done {
                let p = *sut.timeline().unwrap().park().unwrap();
                assert!(matches!(p.start, ParkStart::Stop(_)), "{p:?}");
                assert_eq!(p.k_done, k);
                // It stopped between where it was and the start pose.
                assert!(
                    p.q_hold_rad[0] < q0[0] && p.q_hold_rad[0] > start[0],
                    "{p:?}"
                );
                return;
            }
            q = st.reference.q_rad;
            sut.observe(k, &q);
        }
        panic!("never done");
    }

    #[test]
    fn when_the_robot_does_not_settle_expect_no_task() {
        let cfg = StackConfig::default();
        let start = plan(&cfg).start_q_rad();
        let mut sut = Sequencer::new(plan(&cfg));
        // Stands 2 settle tolerances off the start pose, for ever.
        let q = start + Vector3::new(2.0 * cfg.approach.settle_tol_rad, 0.0, 0.0);
        for k in 0..3000u64 {
            let st = sut.begin_cycle(k, &q).unwrap();
            assert_ne!(st.phase, RunPhase::Task, "cycle {k}");
            sut.observe(k, &q);
        }
    }

    #[test]
    fn when_phases_are_spanned_expect_each_to_last_until_the_next_present_one() {
        let starts = [Some(0), None, Some(500), Some(600), Some(1600), Some(2100)];
        let spans: Vec<_> = phase_spans(&starts, 2100).collect();
        assert_eq!(
            spans,
            [
                PhaseSpan {
                    phase: RunPhase::Hold,
                    start: 0,
                    cycles: 500
                },
                PhaseSpan {
                    phase: RunPhase::Settle,
                    start: 500,
                    cycles: 100
                },
                PhaseSpan {
                    phase: RunPhase::Task,
                    start: 600,
                    cycles: 1000
                },
                PhaseSpan {
                    phase: RunPhase::Park,
                    start: 1600,
                    cycles: 500
                },
            ]
        );
        let cut: Vec<_> = phase_spans(&[Some(0), Some(500), None, None, None, None], 800).collect();
        assert_eq!(cut.last().map(|s| s.cycles), Some(300));
    }

    #[test]
    fn when_phase_codes_round_trip_expect_the_same_phase() {
        for p in RunPhase::ALL {
            assert_eq!(RunPhase::from_code(p.code()), Some(p));
            assert_eq!(RunPhase::ALL[p.index()], p);
        }
        assert_eq!(RunPhase::from_code(0), None);
    }
}
