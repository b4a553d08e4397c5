//! The motion a run executes (issue 28): one interface for the paper's ellipse, a held pose
//! and a planned Cartesian path (a waypoint file, the pick-and-place cycle).
//!
//! [`Motion`] is an enum (static dispatch, no `dyn`): the controller, the gate and the
//! recorder sample it without knowing which motion it is. Everything is built before the
//! loop (planning, feasibility); in the loop the motion is only sampled
//! ([`Motion::joint`], [`Motion::cartesian`], [`Motion::next_rest_s`],
//! [`Motion::payload_kg_at`]), and sampling never allocates, locks, logs or panics
//! (`delta_core/tests/no_alloc_motion.rs` counts).
//!
//! Frames and units: Cartesian points in the world frame of MODEL.md (origin at the centre
//! of the base, z up, the plate below the base), m, m/s, m/s^2; joint angles as MODEL.md's
//! `q_i` (from the horizontal, positive upward), rad; time `t_s` is the motion's own time,
//! 0 at its start, s.
//!
//! - [`path_file`]: the waypoint CSV parser (no robot needed; the fuzz target drives it).
//! - [`planner`]: straight segments, jerk-limited, stopping at each waypoint (rsruckig).
//! - [`pick_place`]: the standard ("Adept") cycle as a planned path, with its cycle marks and
//!   payload events.
//! - [`feasibility`]: the check before any torque, and the fastest time scaling.

pub mod feasibility;
pub mod path_file;
pub mod pick_place;
pub mod planner;

use nalgebra::Vector3;
use thiserror::Error;

use crate::config::{MotionConfig, ScenarioKind, TrajectoryConfig, WaypointIssue};
use crate::dynamics::DeltaModel;
use crate::kinematics::{DeltaKinematics, KinematicsError};
use crate::params::RobotParams;
pub use crate::trajectory::{CartesianRef, JointRef};
use crate::trajectory::{Trajectory, TrajectoryError};

pub use feasibility::{
    Fastest, FeasibilityLimits, FeasibilityReport, Peak, Quantity, Violation, ViolationKind,
};
pub use planner::{PathKind, PathLimits, PlannedPath};

/// Why a motion cannot be built or sampled. `Copy`: the loop's error path allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum MotionError {
    /// The sampling time is negative or not finite.
    #[error("motion time must be finite and >= 0")]
    InvalidTime,
    /// The reference at `t_s` has no inverse kinematics (or `J` is singular there).
    #[error("at t = {t_s} s the reference point {x_m:?} m is outside the workspace: {reason}")]
    OutOfWorkspace {
        /// Motion time, s.
        t_s: f64,
        /// The Cartesian reference point, m (world frame).
        x_m: [f64; 3],
        /// What the kinematics said.
        reason: KinematicsError,
    },
    /// A joint pose to hold has no forward kinematics.
    #[error("the pose {q_rad:?} rad cannot be assembled: {reason}")]
    InvalidPose {
        /// The joint angles, rad.
        q_rad: [f64; 3],
        /// What the forward kinematics said.
        reason: KinematicsError,
    },
    /// A waypoint breaks a rule of [`crate::config::check_waypoints`].
    #[error("waypoints: {0}")]
    Waypoint(WaypointIssue),
    /// A waypoint is outside the workspace.
    #[error("waypoint {index} at {x_m:?} m is outside the workspace: {reason}")]
    WaypointUnreachable {
        /// 0-based index of the waypoint.
        index: usize,
        /// The point, m.
        x_m: [f64; 3],
        /// What the inverse kinematics said.
        reason: KinematicsError,
    },
    /// A planning parameter is not finite or out of range.
    #[error("invalid motion parameter {key}: {reason}")]
    InvalidParameter {
        /// The key (or argument) at fault.
        key: &'static str,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// No waypoints to plan (`motion.path` given but not read into `motion.waypoints`).
    #[error(
        "no waypoints: motion.waypoints is empty (a motion.path must be read into it before \
         the motion is built)"
    )]
    NoWaypoints,
    /// The jerk-limited planner refused a segment (it should not for a finite, positive
    /// length and limits: a planner defect, reported rather than hidden).
    #[error("the planner failed on segment {segment} (waypoint {segment} to {}): {reason}", segment.saturating_add(1))]
    Planner {
        /// 0-based index of the segment (from waypoint `segment` to `segment + 1`).
        segment: usize,
        /// What failed.
        reason: &'static str,
    },
    /// The paper's ellipse could not be built.
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
}

/// One cycle of a cyclic motion, in motion time (s). For pick-and-place: the cycle starts at
/// rest at the pick point (the pick dwell), the part is taken at `pick_s` (the end of the
/// pick dwell), the plate arrives at the place point at `place_s`, releases the part at
/// `place_dwell_end_s` and is back at the pick point at `end_s` (the next cycle's start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleMark {
    /// 0-based cycle number.
    pub index: u32,
    /// Start of the cycle, s.
    pub start_s: f64,
    /// End of the cycle, s (`end_s - start_s` is the cycle time).
    pub end_s: f64,
    /// When the part is picked (end of the pick dwell), s.
    pub pick_s: Option<f64>,
    /// Arrival at the place point (start of the place dwell), s.
    pub place_s: Option<f64>,
    /// End of the place dwell (the part released), s.
    pub place_dwell_end_s: Option<f64>,
}

impl CycleMark {
    /// The cycle time, s.
    pub fn cycle_time_s(&self) -> f64 {
        self.end_s - self.start_s
    }
}

/// A change of the payload carried by the plate, named by the motion: from `t_s` on the
/// plate carries `payload_kg` (a plant disturbance; the controller is not told).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PayloadEvent {
    /// Motion time, s.
    pub t_s: f64,
    /// The payload from then on, kg (0: released).
    pub payload_kg: f64,
}

/// The payload at `t_s` given the events sorted by time: the last event at or before `t_s`,
/// else 0. A binary search; allocation-free.
pub fn payload_kg_at(events: &[PayloadEvent], t_s: f64) -> f64 {
    let n = events.partition_point(|e| e.t_s <= t_s);
    if n == 0 {
        0.0
    } else {
        events[n - 1].payload_kg
    }
}

/// A pose held at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldPose {
    /// The joint angles, rad.
    q_rad: Vector3<f64>,
    /// The plate's position there (FK), m.
    x_m: Vector3<f64>,
}

impl HeldPose {
    /// The reference at rest.
    fn joint(&self) -> JointRef {
        JointRef {
            q_rad: self.q_rad,
            qd_radps: Vector3::zeros(),
            qdd_radps2: Vector3::zeros(),
            x_m: self.x_m,
        }
    }

    fn cartesian(&self) -> CartesianRef {
        CartesianRef {
            x_m: self.x_m,
            xd_mps: Vector3::zeros(),
            xdd_mps2: Vector3::zeros(),
        }
    }
}

/// The motion a run executes.
#[derive(Debug, Clone)]
#[allow(
    clippy::large_enum_variant,
    reason = "built once before the loop and never moved in it; a Box would add an \
              indirection to every sample"
)]
pub enum Motion {
    /// The paper's semi-ellipse (`crate::trajectory`, unchanged: its figures stay bit
    /// for bit), repeated for `run.duration_s`.
    Ellipse(Trajectory),
    /// A pose held at rest (for `run.duration_s`, or until stopped).
    Hold(HeldPose),
    /// A planned Cartesian path: a waypoint file or the pick-and-place cycle.
    Path(PlannedPath),
}

/// The joint reference of a Cartesian one: `q = IK(X)`, `qdot = J^-1 Xdot`,
/// `qddot = J^-1 (Xddot - Jdot qdot)` (MODEL.md, "The reference trajectory"; the same
/// operations, in the same order, as [`Trajectory::joint`]).
pub fn joint_of_cartesian(
    kin: &DeltaKinematics,
    c: &CartesianRef,
) -> Result<JointRef, KinematicsError> {
    let q = kin.inverse(&c.x_m)?;
    let j = kin.jacobian(&q, &c.x_m)?;
    let lu = j.lu();
    let qd = lu.solve(&c.xd_mps).ok_or(KinematicsError::Singular)?;
    let jdot = kin.jacobian_dot(&q, &qd, &c.x_m, &c.xd_mps)?;
    let qdd = lu
        .solve(&(c.xdd_mps2 - jdot * qd))
        .ok_or(KinematicsError::Singular)?;
    if !(qd.iter().all(|v| v.is_finite()) && qdd.iter().all(|v| v.is_finite())) {
        return Err(KinematicsError::NonFinite);
    }
    Ok(JointRef {
        q_rad: q,
        qd_radps: qd,
        qdd_radps2: qdd,
        x_m: c.x_m,
    })
}

/// `[x, y, z]` of a vector.
pub(crate) fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// The motion of a run of `cfg`: the one place that decides it, so that every process (the
/// controller's reference, the gate's, the plant's payload, the recorder's path) builds the
/// same from the same configuration, bit for bit.
///
/// - `--scenario pick-place`: the pick-and-place cycle of `[motion.pick_place]`;
/// - waypoints in `motion.waypoints` (`--path FILE` or `motion.path`, read into them by the
///   supervisor): that path;
/// - otherwise the paper's ellipse of the scenario (`nominal`, `high-speed`, `payload-step`:
///   the payload step is the plant's disturbance, not the motion's);
/// - `--scenario hold`: the start pose of the motion above, held.
pub fn of_run(cfg: &crate::config::StackConfig) -> Result<Motion, MotionError> {
    let base = match cfg.run.scenario {
        ScenarioKind::PickPlace => Motion::pick_place(&cfg.motion, &cfg.robot)?,
        _ if !cfg.motion.waypoints.is_empty() => Motion::waypoints(&cfg.motion, &cfg.robot)?,
        scenario => Motion::paper(&cfg.trajectory, scenario, &cfg.robot)?,
    };
    match cfg.run.scenario {
        ScenarioKind::Hold => Motion::hold(base.start_q_rad(), &cfg.robot),
        _ => Ok(base),
    }
}

impl Motion {
    /// The paper's ellipse of `scenario` (`Trajectory::new`, unchanged).
    pub fn paper(
        cfg: &TrajectoryConfig,
        scenario: ScenarioKind,
        robot: &RobotParams,
    ) -> Result<Self, MotionError> {
        Ok(Self::Ellipse(Trajectory::new(cfg, scenario, robot)?))
    }

    /// Holds the joint pose `q_rad` at rest; the plate's position by FK (an error if the
    /// angles cannot be assembled).
    pub fn hold(q_rad: Vector3<f64>, robot: &RobotParams) -> Result<Self, MotionError> {
        let kin = DeltaKinematics::new(robot);
        let x_m = kin
            .forward(&q_rad)
            .map_err(|reason| MotionError::InvalidPose {
                q_rad: arr(&q_rad),
                reason,
            })?;
        Ok(Self::Hold(HeldPose { q_rad, x_m }))
    }

    /// The waypoint path of `cfg.waypoints`, planned under `cfg`'s limits.
    pub fn waypoints(cfg: &MotionConfig, robot: &RobotParams) -> Result<Self, MotionError> {
        if cfg.waypoints.is_empty() {
            return Err(MotionError::NoWaypoints);
        }
        Ok(Self::Path(PlannedPath::plan(
            PathKind::Waypoints,
            &cfg.waypoints,
            &PathLimits::from_config(cfg),
            robot,
            1,
        )?))
    }

    /// The pick-and-place cycle of `cfg.pick_place`, planned under `cfg`'s limits.
    pub fn pick_place(cfg: &MotionConfig, robot: &RobotParams) -> Result<Self, MotionError> {
        Ok(Self::Path(pick_place::plan(
            &cfg.pick_place,
            &PathLimits::from_config(cfg),
            robot,
        )?))
    }

    /// The motion's name (for the summary and the log).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Ellipse(_) => "ellipse",
            Self::Hold(_) => "hold",
            Self::Path(p) => p.name(),
        }
    }

    /// Its duration, s; `None` for a motion that repeats (the ellipse) or holds (a pose):
    /// it runs for `run.duration_s`.
    pub fn duration_s(&self) -> Option<f64> {
        match self {
            Self::Ellipse(_) | Self::Hold(_) => None,
            Self::Path(p) => Some(p.duration_s()),
        }
    }

    /// The period of a motion that repeats (the ellipse: a full cycle A to B and back), s.
    pub fn repeat_period_s(&self) -> Option<f64> {
        match self {
            Self::Ellipse(t) => Some(2.0 * t.half_period_s()),
            Self::Hold(_) => None,
            Self::Path(p) => (p.repeats() > 1).then(|| p.cycle_duration_s()),
        }
    }

    /// The joint angles at `t = 0` (where the approach goes), rad.
    pub fn start_q_rad(&self) -> Vector3<f64> {
        match self {
            Self::Ellipse(t) => t.start_q_rad(),
            Self::Hold(h) => h.q_rad,
            Self::Path(p) => p.start_q_rad(),
        }
    }

    /// The joint angles at the end (where the park follows from): `None` for a motion
    /// without an end (the ellipse ends where the park brings it to rest).
    pub fn end_q_rad(&self) -> Option<Vector3<f64>> {
        match self {
            Self::Ellipse(_) => None,
            Self::Hold(h) => Some(h.q_rad),
            Self::Path(p) => Some(p.end_q_rad()),
        }
    }

    /// The joint reference at `t_s` (IK, `J^-1`, `Jdot` of the Cartesian one). After the
    /// end of a path: its last point at rest. Allocation-free; errors, never NaN.
    pub fn joint(&self, t_s: f64) -> Result<JointRef, MotionError> {
        match self {
            Self::Ellipse(t) => t.joint(t_s).map_err(|e| match e {
                TrajectoryError::Kinematics(reason) => MotionError::OutOfWorkspace {
                    t_s,
                    x_m: arr(&t.cartesian(t_s).x_m),
                    reason,
                },
                TrajectoryError::InvalidTime | TrajectoryError::InvalidParameter(_) => {
                    MotionError::InvalidTime
                }
            }),
            Self::Hold(h) => {
                if t_s.is_finite() && t_s >= 0.0 {
                    Ok(h.joint())
                } else {
                    Err(MotionError::InvalidTime)
                }
            }
            Self::Path(p) => p.joint(t_s),
        }
    }

    /// The Cartesian reference at `t_s` (a negative or non-finite time gives the start at
    /// rest, as [`Trajectory::cartesian`]). Allocation-free.
    pub fn cartesian(&self, t_s: f64) -> CartesianRef {
        match self {
            Self::Ellipse(t) => t.cartesian(t_s),
            Self::Hold(h) => h.cartesian(),
            Self::Path(p) => p.cartesian(t_s),
        }
    }

    /// The first instant `>= t_s` at which the reference is at rest, s: the ellipse's next
    /// multiple of its half period (`ceil(t / T) T`, the formula of `crate::phases`' park), a
    /// path's next waypoint arrival (or `t_s` itself during a dwell and after the end), a
    /// hold's `t_s`. A negative time gives itself (before the start the reference is at rest
    /// at the start); NaN gives 0. Allocation-free.
    pub fn next_rest_s(&self, t_s: f64) -> f64 {
        if t_s.is_nan() {
            return 0.0;
        }
        if t_s <= 0.0 {
            return t_s;
        }
        match self {
            Self::Ellipse(t) => {
                let half = t.half_period_s();
                (t_s / half).ceil() * half
            }
            Self::Hold(_) => t_s,
            Self::Path(p) => p.next_rest_s(t_s),
        }
    }

    /// The longest time from any instant to the next rest, s (the ellipse's half period, a
    /// path's longest segment, 0 for a hold): bounds how long the park takes to come to
    /// rest along the motion.
    pub fn longest_stroke_s(&self) -> f64 {
        match self {
            Self::Ellipse(t) => t.half_period_s(),
            Self::Hold(_) => 0.0,
            Self::Path(p) => p.longest_stroke_s(),
        }
    }

    /// The cycle marks of a cyclic motion (pick-and-place); empty otherwise (a waypoint
    /// path; the ellipse, which repeats without end: [`Motion::repeat_period_s`]).
    pub fn cycles(&self) -> &[CycleMark] {
        match self {
            Self::Ellipse(_) | Self::Hold(_) => &[],
            Self::Path(p) => p.cycles(),
        }
    }

    /// The payload changes the motion names, sorted by time (pick-and-place: the part picked
    /// and released each cycle); empty otherwise.
    pub fn payload_events(&self) -> &[PayloadEvent] {
        match self {
            Self::Ellipse(_) | Self::Hold(_) => &[],
            Self::Path(p) => p.payload_events(),
        }
    }

    /// The payload at `t_s` by [`Motion::payload_events`], kg. Allocation-free.
    pub fn payload_kg_at(&self, t_s: f64) -> f64 {
        payload_kg_at(self.payload_events(), t_s)
    }

    /// The planned path's corner points (the waypoints, in order, m), for the log's path
    /// topic; empty for the ellipse and a hold.
    pub fn waypoints_m(&self) -> &[Vector3<f64>] {
        match self {
            Self::Ellipse(_) | Self::Hold(_) => &[],
            Self::Path(p) => p.points_m(),
        }
    }

    /// The time span the feasibility check samples, s: a waypoint path's duration; for a
    /// motion that repeats or holds, `run_duration_s`; for a repeated path (pick-and-place)
    /// its whole duration. Either at most [`feasibility::MAX_REPEATING_CHECK_S`] (but at
    /// least one whole cycle): every cycle after that repeats one already checked, at another
    /// phase of the sampling (10 000 pick-and-place cycles would otherwise be 3 hours of
    /// samples).
    pub fn check_span_s(&self, run_duration_s: f64) -> f64 {
        let cap = feasibility::MAX_REPEATING_CHECK_S;
        match self {
            Self::Ellipse(_) | Self::Hold(_) => run_duration_s.min(cap),
            Self::Path(p) if p.repeats() > 1 => p.duration_s().min(cap.max(p.cycle_duration_s())),
            Self::Path(p) => p.duration_s(),
        }
    }

    /// The feasibility check of this motion ([`feasibility::check`]) over
    /// [`Motion::check_span_s`], sampled every `period_s`, with its payload.
    pub fn check_feasibility(
        &self,
        run_duration_s: f64,
        period_s: f64,
        model: &DeltaModel,
        limits: &FeasibilityLimits,
    ) -> Result<FeasibilityReport, MotionError> {
        feasibility::check(
            |t| self.joint(t),
            |t| self.payload_kg_at(t),
            self.check_span_s(run_duration_s),
            period_s,
            model,
            limits,
        )
    }

    /// The shortest cycle that stays within the torque budget: of one period of the ellipse
    /// (time-scaled, [`feasibility::fastest`]), of a planned path planned again under
    /// `v k`, `a k^2`, `j k^3` (its dwells kept: a gripper's time does not scale; one
    /// pick-and-place cycle, or the whole waypoint path), by [`feasibility::fastest_by`].
    /// `None` for a hold (nothing to speed up).
    pub fn fastest(
        &self,
        period_s: f64,
        model: &DeltaModel,
        limits: &FeasibilityLimits,
    ) -> Option<Result<Fastest, MotionError>> {
        match self {
            Self::Hold(_) => None,
            Self::Ellipse(t) => Some(feasibility::fastest(
                |ts| self.joint(ts),
                |_| 0.0,
                2.0 * t.half_period_s(),
                period_s,
                model,
                limits,
            )),
            Self::Path(p) => {
                let cycle_at = |k: f64| {
                    let q = p.replanned(&p.limits().scaled(k), 1)?;
                    Ok::<_, MotionError>(match p.kind() {
                        PathKind::Waypoints => q,
                        PathKind::PickPlace { payload_kg } => pick_place::marked(q, payload_kg),
                    })
                };
                let search = feasibility::fastest_by(|k| {
                    let q = cycle_at(k)?;
                    feasibility::check(
                        |ts| q.joint(ts),
                        |ts| payload_kg_at(q.payload_events(), ts),
                        q.duration_s(),
                        period_s,
                        model,
                        limits,
                    )
                });
                Some(search.and_then(|(scale, report)| {
                    Ok(Fastest {
                        scale,
                        cycle_s: p.cycle_duration_s(),
                        fastest_cycle_s: cycle_at(scale)?.cycle_duration_s(),
                        report,
                    })
                }))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::StackConfig;

    fn ellipse(scenario: ScenarioKind) -> (Motion, Trajectory) {
        let robot = RobotParams::paper();
        let cfg = TrajectoryConfig::default();
        (
            Motion::paper(&cfg, scenario, &robot).unwrap(),
            Trajectory::new(&cfg, scenario, &robot).unwrap(),
        )
    }

    #[test]
    fn when_the_ellipse_is_sampled_expect_the_trajectory_bit_for_bit() {
        for scenario in [ScenarioKind::Nominal, ScenarioKind::HighSpeed] {
            let (sut, t) = ellipse(scenario);
            let kin = DeltaKinematics::new(&RobotParams::paper());
            assert_eq!(sut.start_q_rad(), t.start_q_rad());
            assert_eq!(sut.duration_s(), None);
            for i in 0..2000 {
                let ts = i as f64 * 1e-3;
                assert_eq!(sut.joint(ts).unwrap(), t.joint(ts).unwrap());
                assert_eq!(sut.cartesian(ts), t.cartesian(ts));
                // The shared Cartesian-to-joint helper is the trajectory's formula.
                assert_eq!(
                    joint_of_cartesian(&kin, &t.cartesian(ts)).unwrap(),
                    t.joint(ts).unwrap()
                );
            }
        }
    }

    #[test]
    fn when_the_ellipse_moves_expect_next_rest_at_the_next_half_period() {
        let (sut, t) = ellipse(ScenarioKind::Nominal);
        let half = t.half_period_s();
        assert_eq!(sut.next_rest_s(0.0), 0.0);
        assert_eq!(sut.next_rest_s(0.3 * half), half);
        assert_eq!(sut.next_rest_s(2.5 * half), (2.5f64).ceil() * half);
        assert_eq!(sut.next_rest_s(half), half);
        assert_eq!(sut.next_rest_s(f64::NAN), 0.0);
        assert_eq!(sut.longest_stroke_s(), half);
        assert_eq!(sut.repeat_period_s(), Some(2.0 * half));
        let at_rest = sut.cartesian(sut.next_rest_s(0.3 * half));
        assert!(at_rest.xd_mps.norm() < 1e-9);
    }

    #[test]
    fn when_the_ellipse_time_is_bad_expect_invalid_time() {
        let (sut, _) = ellipse(ScenarioKind::Nominal);
        assert_eq!(sut.joint(-1.0), Err(MotionError::InvalidTime));
        assert_eq!(sut.joint(f64::NAN), Err(MotionError::InvalidTime));
    }

    #[test]
    fn when_a_pose_is_held_expect_it_at_rest_at_every_time() {
        let robot = RobotParams::paper();
        let q = Vector3::new(-0.3, 0.2, 0.1);
        let sut = Motion::hold(q, &robot).unwrap();
        let r = sut.joint(12.5).unwrap();
        assert_eq!(r.q_rad, q);
        assert_eq!(r.qd_radps, Vector3::zeros());
        assert_eq!(sut.start_q_rad(), q);
        assert_eq!(sut.end_q_rad(), Some(q));
        assert_eq!(sut.next_rest_s(3.0), 3.0);
        assert_eq!(sut.joint(-1.0), Err(MotionError::InvalidTime));
        let x = DeltaKinematics::new(&robot).forward(&q).unwrap();
        assert_eq!(sut.cartesian(1.0).x_m, x);
        assert!(
            sut.fastest(1e-3, &DeltaModel::new(&robot), &limits())
                .is_none()
        );
    }

    #[test]
    fn when_a_held_pose_cannot_be_assembled_expect_error() {
        let sut = Motion::hold(Vector3::new(f64::NAN, 0.0, 0.0), &RobotParams::paper());
        assert!(matches!(sut, Err(MotionError::InvalidPose { .. })));
    }

    #[test]
    fn when_no_waypoints_expect_error_naming_the_key() {
        let err = Motion::waypoints(&MotionConfig::default(), &RobotParams::paper())
            .unwrap_err()
            .to_string();
        assert!(err.contains("motion.waypoints"), "{err}");
    }

    #[test]
    fn when_payload_events_are_looked_up_expect_the_last_at_or_before() {
        let ev = [
            PayloadEvent {
                t_s: 1.0,
                payload_kg: 0.1,
            },
            PayloadEvent {
                t_s: 2.0,
                payload_kg: 0.0,
            },
        ];
        assert_eq!(payload_kg_at(&ev, 0.5), 0.0);
        assert_eq!(payload_kg_at(&ev, 1.0), 0.1);
        assert_eq!(payload_kg_at(&ev, 1.5), 0.1);
        assert_eq!(payload_kg_at(&ev, 2.0), 0.0);
        assert_eq!(payload_kg_at(&ev, f64::NAN), 0.0);
        assert_eq!(payload_kg_at(&[], 1.0), 0.0);
    }

    fn limits() -> FeasibilityLimits {
        FeasibilityLimits::from_config(&StackConfig::default())
    }
}
