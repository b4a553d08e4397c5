//! The path planner: straight lines in Cartesian space between waypoints, stopping at each
//! (with its dwell), time-parameterised jerk-limited.
//!
//! ## The method
//!
//! Each segment `P_i -> P_{i+1}` (length `L_i`, unit direction `u_i`) is planned as a 1-DOF
//! rest-to-rest motion of the arc length `s(t)` from 0 to `L_i` under `|s_dot| <= v_max`,
//! `|s_ddot| <= a_max`, `|s_dddot| <= j_max`: the time-optimal 7-phase constant-jerk profile
//! (Ruckig: Berscheid and Kroeger, "Jerk-limited Real-time Trajectory Generation with
//! Arbitrary Target States", RSS 2021). The plate then moves as `X(t) = P_i + u_i s(t)`,
//! `Xdot = u_i s_dot`, `Xddot = u_i s_ddot`: the segment is straight by construction, and since
//! `|u_i| = 1` the limits bound the **norms** of the Cartesian velocity, acceleration and
//! jerk exactly (`motion.max_speed_m_s`, `max_accel_m_s2`, `max_jerk_m_s3` are isotropic: the
//! same in every direction, as a user reading "speed" expects). The alternative, 3-DOF with
//! Ruckig's phase synchronisation, also gives straight lines but per-axis limits, so a
//! diagonal segment may move up to `sqrt(3)` times faster than `max_speed_m_s`.
//!
//! Velocity and acceleration are continuous everywhere (each segment starts and ends at rest,
//! zero acceleration); the jerk is piecewise constant. No blending: the plate stops at every
//! waypoint (the dwell may be 0). The joint reference follows from the Cartesian one as the
//! paper's trajectory does (IK, `J^-1`, `Jdot`: [`super::joint_of_cartesian`]).
//!
//! ## The planner crate: rsruckig
//!
//! Two Rust crates carry Ruckig, compared here (crate sources read, versions on crates.io at
//! the time of writing):
//!
//! - `ruckig` 0.19 (by Ruckig's author): a `cxx` binding of the C++ library. It needs a C++20
//!   compiler in the build, compiles Ruckig's cloud client (`httplib`, a request to
//!   `api.ruckig.com` for waypoint problems) into the binary, and its `Trajectory::at_time`
//!   returns three fresh `Vec`s per call (the C++ side allocates three `std::vector`s more):
//!   not fit to be sampled in a 1 kHz loop, and a network client has no place in a
//!   hard-real-time controller.
//! - `rsruckig` 3.0 (a port to Rust by P. Koskinen, with Ruckig's author credited): pure Rust,
//!   `no_std`-capable, the degrees of freedom a const generic (stack arrays for a fixed DoF),
//!   the C++ library's algorithm step for step (the same 7-phase profiles, root finders and
//!   checks), `calculate` for offline planning, released regularly (1.0 in 2023, 2.x in
//!   2025 with performance work, 3.0 with position limits and waypoints), its test suite ported
//!   from the C++ one (known trajectories with durations to 1e-4 s, phase synchronisation,
//!   per-DoF settings, zero limits). Deterministic: plain `f64` arithmetic, no threads, no
//!   randomness, no clock in the result (its `update` times itself, `calculate` does not).
//!
//! Chosen: **rsruckig**. It is used only before the loop: each segment's profile (its
//! phase end times, and jerk, acceleration, speed and position at each phase start) is
//! copied into a plain `Copy` array ([`ArcProfile`]) and evaluated by the same integration
//! Ruckig's `at_time` does (`p + t (v + t (a / 2 + t j / 6))`), so sampling does a binary
//! search over the segments and a few multiplications: no allocation, no dependency on the
//! crate's containers in the loop. The 1-DOF rest-to-rest problem is the simplest case
//! Ruckig solves (no brake pre-trajectory, no synchronisation); a test compares our
//! evaluation with the crate's own `at_time`.
//!
//! Determinism: the same waypoints and limits give the same profiles bit for bit (tested):
//! the processes of a run each plan the same motion from the same configuration.

use nalgebra::Vector3;
use rsruckig::prelude::{InputParameter, Ruckig, ThrowErrorHandler, Trajectory};

use super::{
    CartesianRef, CycleMark, JointRef, MotionError, PayloadEvent, arr, joint_of_cartesian,
};
use crate::config::{MotionConfig, Waypoint, check_waypoints};
use crate::kinematics::DeltaKinematics;
use crate::params::RobotParams;

/// Ruckig's control cycle, s: unused by `calculate` with continuous durations (the default),
/// which is how the segments are planned; it must only be positive.
const RUCKIG_DELTA_TIME_S: f64 = 1e-3;

/// The planner's Cartesian limits: bounds on the norms of the plate's velocity,
/// acceleration and jerk along a path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathLimits {
    /// m/s.
    pub max_speed_m_s: f64,
    /// m/s^2.
    pub max_accel_m_s2: f64,
    /// m/s^3.
    pub max_jerk_m_s3: f64,
}

impl PathLimits {
    /// `motion.max_speed_m_s`, `max_accel_m_s2`, `max_jerk_m_s3`.
    pub fn from_config(cfg: &MotionConfig) -> Self {
        Self {
            max_speed_m_s: cfg.max_speed_m_s,
            max_accel_m_s2: cfg.max_accel_m_s2,
            max_jerk_m_s3: cfg.max_jerk_m_s3,
        }
    }

    /// The limits of the same path run `k` times faster: `v k`, `a k^2`, `j k^3` (a
    /// time-optimal profile under these is the original one with time divided by `k`).
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            max_speed_m_s: self.max_speed_m_s * k,
            max_accel_m_s2: self.max_accel_m_s2 * k * k,
            max_jerk_m_s3: self.max_jerk_m_s3 * k * k * k,
        }
    }

    fn validate(&self) -> Result<(), MotionError> {
        for (key, v) in [
            ("motion.max_speed_m_s", self.max_speed_m_s),
            ("motion.max_accel_m_s2", self.max_accel_m_s2),
            ("motion.max_jerk_m_s3", self.max_jerk_m_s3),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(MotionError::InvalidParameter {
                    key,
                    reason: "must be a finite number > 0",
                });
            }
        }
        Ok(())
    }
}

/// One segment's arc-length profile: 7 phases of constant jerk (Ruckig's `Profile`), from
/// rest at `s = 0` to rest at `s = L`. Phase `i` runs from `t_end_s[i - 1]` (0 for the
/// first) to `t_end_s[i]`, with jerk `jerk[i]` from the state `(s_m[i], speed[i], accel[i])`
/// at its start. Times from the segment's departure, s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcProfile {
    /// End of each phase, s (cumulative; `t_end_s[6]` is the segment's duration).
    pub t_end_s: [f64; 7],
    /// Jerk of each phase, m/s^3.
    pub jerk_m_s3: [f64; 7],
    /// Acceleration at each phase's start, m/s^2.
    pub accel_m_s2: [f64; 7],
    /// Speed at each phase's start, m/s.
    pub speed_m_s: [f64; 7],
    /// Arc length at each phase's start, m.
    pub s_m: [f64; 7],
}

impl ArcProfile {
    /// The segment's duration, s.
    pub fn duration_s(&self) -> f64 {
        self.t_end_s[6]
    }

    /// `(s, s_dot, s_ddot)` at `tau_s` after the departure, `0 <= tau_s < duration`: the
    /// constant-jerk integration of Ruckig's `at_time`.
    pub fn at(&self, tau_s: f64) -> (f64, f64, f64) {
        let mut i = 0;
        while i < 6 && self.t_end_s[i] <= tau_s {
            i += 1;
        }
        let t = if i == 0 {
            tau_s
        } else {
            tau_s - self.t_end_s[i - 1]
        };
        let (p, v, a, j) = (
            self.s_m[i],
            self.speed_m_s[i],
            self.accel_m_s2[i],
            self.jerk_m_s3[i],
        );
        (
            p + t * (v + t * (a / 2.0 + t * j / 6.0)),
            v + t * (a + t * j / 2.0),
            a + t * j,
        )
    }
}

/// One straight segment of a planned path, in the motion's time of one repetition.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    /// Leaves `from_m` at rest, s.
    t_depart_s: f64,
    /// Arrives at `to_m` at rest, s.
    t_arrive_s: f64,
    /// Start point, m.
    from_m: Vector3<f64>,
    /// End point, m.
    to_m: Vector3<f64>,
    /// Unit direction, `(to - from) / |to - from|`.
    dir: Vector3<f64>,
    /// The arc-length profile.
    profile: ArcProfile,
}

/// What a planned path is, and so which marks it names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PathKind {
    /// A waypoint path (a file): no cycles, no payload.
    Waypoints,
    /// The pick-and-place cycle (`super::pick_place`): its cycle marks and the payload
    /// picked and released each cycle.
    PickPlace {
        /// The payload, kg.
        payload_kg: f64,
    },
}

/// A planned Cartesian path: straight jerk-limited segments, stopping at each waypoint with
/// its dwell, optionally repeated (the pick-and-place cycles). Built before the loop;
/// sampled allocation-free.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedPath {
    kind: PathKind,
    /// What it was planned from (to plan it again under other limits: `Motion::fastest`).
    waypoints: Vec<Waypoint>,
    limits: PathLimits,
    robot: RobotParams,
    kin: DeltaKinematics,
    /// The waypoints, m.
    points_m: Vec<Vector3<f64>>,
    segments: Vec<Segment>,
    /// Duration of one repetition (first dwell, segments, dwells, last dwell), s.
    cycle_s: f64,
    /// Number of repetitions (>= 1).
    repeats: u32,
    start_q_rad: Vector3<f64>,
    end_q_rad: Vector3<f64>,
    longest_stroke_s: f64,
    cycles: Vec<CycleMark>,
    payload_events: Vec<PayloadEvent>,
}

/// Plans the arc-length profile of one segment of `length_m` with rsruckig (1 DoF,
/// rest to rest), reusing the planner's buffers.
fn plan_segment(
    otg: &mut Ruckig<1, ThrowErrorHandler>,
    input: &mut InputParameter<1>,
    traj: &mut Trajectory<1>,
    length_m: f64,
    limits: &PathLimits,
) -> Result<ArcProfile, &'static str> {
    input.current_position[0] = 0.0;
    input.current_velocity[0] = 0.0;
    input.current_acceleration[0] = 0.0;
    input.target_position[0] = length_m;
    input.target_velocity[0] = 0.0;
    input.target_acceleration[0] = 0.0;
    input.max_velocity[0] = limits.max_speed_m_s;
    input.max_acceleration[0] = limits.max_accel_m_s2;
    input.max_jerk[0] = limits.max_jerk_m_s3;
    otg.calculate(input, traj)
        .map_err(|_| "rsruckig refused the rest-to-rest problem")?;
    let p = traj
        .profiles
        .first()
        .and_then(|dofs| dofs.get(0).copied())
        .ok_or("rsruckig returned no profile")?;
    if p.brake.duration != 0.0 {
        return Err("rsruckig planned a brake pre-trajectory from rest");
    }
    let mut out = ArcProfile {
        t_end_s: p.t_sum,
        jerk_m_s3: p.j,
        accel_m_s2: [0.0; 7],
        speed_m_s: [0.0; 7],
        s_m: [0.0; 7],
    };
    out.accel_m_s2.copy_from_slice(&p.a[..7]);
    out.speed_m_s.copy_from_slice(&p.v[..7]);
    out.s_m.copy_from_slice(&p.p[..7]);
    let finite = |a: &[f64]| a.iter().all(|v| v.is_finite());
    let ok = finite(&out.t_end_s)
        && finite(&out.jerk_m_s3)
        && finite(&out.accel_m_s2)
        && finite(&out.speed_m_s)
        && finite(&out.s_m)
        && out.duration_s() > 0.0
        && out.t_end_s.windows(2).all(|w| w[0] <= w[1]);
    if !ok {
        return Err("rsruckig returned a profile that is not finite or not ordered");
    }
    Ok(out)
}

impl PlannedPath {
    /// Plans `waypoints` (checked by [`check_waypoints`], each inside the workspace of
    /// `robot`) under `limits`, repeated `repeats` times (>= 1; each repetition starts where
    /// the last ended, so the first and the last waypoint must be the same point for
    /// `repeats > 1`). `kind` says which marks it names (set by [`super::pick_place`]).
    pub fn plan(
        kind: PathKind,
        waypoints: &[Waypoint],
        limits: &PathLimits,
        robot: &RobotParams,
        repeats: u32,
    ) -> Result<Self, MotionError> {
        check_waypoints(waypoints).map_err(MotionError::Waypoint)?;
        limits.validate()?;
        if repeats == 0 {
            return Err(MotionError::InvalidParameter {
                key: "repeats",
                reason: "must be at least 1",
            });
        }
        let kin = DeltaKinematics::new(robot);
        let points_m: Vec<Vector3<f64>> = waypoints
            .iter()
            .map(|w| Vector3::from(w.position_m()))
            .collect();
        let mut q_first = None;
        let mut q_last = Vector3::zeros();
        for (index, p) in points_m.iter().enumerate() {
            let q = kin
                .inverse(p)
                .map_err(|reason| MotionError::WaypointUnreachable {
                    index,
                    x_m: arr(p),
                    reason,
                })?;
            q_first.get_or_insert(q);
            q_last = q;
        }
        let start_q_rad = q_first.unwrap_or(q_last);
        if repeats > 1 && points_m.first() != points_m.last() {
            return Err(MotionError::InvalidParameter {
                key: "repeats",
                reason: "a repeated path must end where it starts",
            });
        }

        let mut otg = Ruckig::<1, ThrowErrorHandler>::new(None, RUCKIG_DELTA_TIME_S);
        let mut input = InputParameter::<1>::new(None);
        let mut traj = Trajectory::<1>::new(None);
        let mut segments = Vec::with_capacity(points_m.len() - 1);
        let mut t_s = waypoints[0].dwell_s;
        let mut longest_stroke_s: f64 = 0.0;
        for (i, pair) in points_m.windows(2).enumerate() {
            let (from_m, to_m) = (pair[0], pair[1]);
            let d = to_m - from_m;
            let length_m = d.norm();
            let profile = plan_segment(&mut otg, &mut input, &mut traj, length_m, limits)
                .map_err(|reason| MotionError::Planner { segment: i, reason })?;
            let t_arrive_s = t_s + profile.duration_s();
            segments.push(Segment {
                t_depart_s: t_s,
                t_arrive_s,
                from_m,
                to_m,
                dir: d / length_m,
                profile,
            });
            longest_stroke_s = longest_stroke_s.max(profile.duration_s());
            t_s = t_arrive_s + waypoints[i + 1].dwell_s;
        }
        if !(t_s.is_finite() && (t_s * f64::from(repeats)).is_finite()) {
            return Err(MotionError::InvalidParameter {
                key: "waypoints",
                reason: "the path's duration is not finite",
            });
        }
        Ok(Self {
            kind,
            waypoints: waypoints.to_vec(),
            limits: *limits,
            robot: *robot,
            kin,
            points_m,
            segments,
            cycle_s: t_s,
            repeats,
            start_q_rad,
            end_q_rad: q_last,
            longest_stroke_s,
            cycles: Vec::new(),
            payload_events: Vec::new(),
        })
    }

    /// Sets the cycle marks and payload events (sorted by time) the motion names.
    pub(crate) fn with_marks(
        mut self,
        cycles: Vec<CycleMark>,
        payload_events: Vec<PayloadEvent>,
    ) -> Self {
        self.cycles = cycles;
        self.payload_events = payload_events;
        self
    }

    /// The motion's name.
    pub fn name(&self) -> &'static str {
        match self.kind {
            PathKind::Waypoints => "waypoints",
            PathKind::PickPlace { .. } => "pick-place",
        }
    }

    /// What it is.
    pub fn kind(&self) -> PathKind {
        self.kind
    }

    /// The limits it was planned under.
    pub fn limits(&self) -> PathLimits {
        self.limits
    }

    /// The same path planned again under `limits`, `repeats` times, without marks (what
    /// [`super::Motion::fastest`] searches over: the dwells stay, the moves speed up; the
    /// motion marks a pick-and-place cycle again).
    pub fn replanned(&self, limits: &PathLimits, repeats: u32) -> Result<Self, MotionError> {
        Self::plan(self.kind, &self.waypoints, limits, &self.robot, repeats)
    }

    /// The whole duration (every repetition), s.
    pub fn duration_s(&self) -> f64 {
        self.cycle_s * f64::from(self.repeats)
    }

    /// The duration of one repetition, s.
    pub fn cycle_duration_s(&self) -> f64 {
        self.cycle_s
    }

    /// Number of repetitions.
    pub fn repeats(&self) -> u32 {
        self.repeats
    }

    /// The waypoints, m (world frame).
    pub fn points_m(&self) -> &[Vector3<f64>] {
        &self.points_m
    }

    /// Joint angles at the first waypoint, rad.
    pub fn start_q_rad(&self) -> Vector3<f64> {
        self.start_q_rad
    }

    /// Joint angles at the last waypoint, rad.
    pub fn end_q_rad(&self) -> Vector3<f64> {
        self.end_q_rad
    }

    /// The longest segment's duration, s.
    pub fn longest_stroke_s(&self) -> f64 {
        self.longest_stroke_s
    }

    /// Arrival time at rest at each waypoint after the first, in one repetition, s.
    pub fn arrivals_s(&self) -> impl Iterator<Item = f64> + '_ {
        self.segments.iter().map(|s| s.t_arrive_s)
    }

    /// Departure time from each waypoint but the last, in one repetition, s.
    pub fn departures_s(&self) -> impl Iterator<Item = f64> + '_ {
        self.segments.iter().map(|s| s.t_depart_s)
    }

    /// The cycle marks.
    pub fn cycles(&self) -> &[CycleMark] {
        &self.cycles
    }

    /// The payload events, sorted by time.
    pub fn payload_events(&self) -> &[PayloadEvent] {
        &self.payload_events
    }

    /// `(repetition, time within it)` of motion time `t_s >= 0`; after the end, the last
    /// repetition's end.
    fn local(&self, t_s: f64) -> (f64, f64) {
        let c = self.cycle_s;
        if self.repeats <= 1 {
            return (0.0, t_s.min(c));
        }
        let last = f64::from(self.repeats - 1);
        if t_s >= c * f64::from(self.repeats) {
            return (last, c);
        }
        let k = (t_s / c).floor().clamp(0.0, last);
        (k, (t_s - k * c).clamp(0.0, c))
    }

    /// The Cartesian reference at `t_within_s` of one repetition.
    fn cartesian_local(&self, t: f64) -> CartesianRef {
        let n = self.segments.partition_point(|s| s.t_depart_s <= t);
        let rest = |x_m: Vector3<f64>| CartesianRef {
            x_m,
            xd_mps: Vector3::zeros(),
            xdd_mps2: Vector3::zeros(),
        };
        let Some(seg) = n.checked_sub(1).and_then(|i| self.segments.get(i)) else {
            return rest(self.segments.first().map_or(Vector3::zeros(), |s| s.from_m));
        };
        if t >= seg.t_arrive_s {
            return rest(seg.to_m);
        }
        let (s, v, a) = seg.profile.at(t - seg.t_depart_s);
        CartesianRef {
            x_m: seg.from_m + seg.dir * s,
            xd_mps: seg.dir * v,
            xdd_mps2: seg.dir * a,
        }
    }

    /// The Cartesian reference at `t_s` (before the start: the first point at rest; after
    /// the end: the last at rest). Allocation-free.
    pub fn cartesian(&self, t_s: f64) -> CartesianRef {
        let t = if t_s > 0.0 { t_s } else { 0.0 };
        self.cartesian_local(self.local(t).1)
    }

    /// The joint reference at `t_s` (`t_s` finite and >= 0). Allocation-free.
    pub fn joint(&self, t_s: f64) -> Result<JointRef, MotionError> {
        if !(t_s.is_finite() && t_s >= 0.0) {
            return Err(MotionError::InvalidTime);
        }
        let c = self.cartesian(t_s);
        joint_of_cartesian(&self.kin, &c).map_err(|reason| MotionError::OutOfWorkspace {
            t_s,
            x_m: arr(&c.x_m),
            reason,
        })
    }

    /// The first instant `>= t_s` (> 0) at rest: the arrival of the segment under way, or
    /// `t_s` during a dwell and after the end.
    pub fn next_rest_s(&self, t_s: f64) -> f64 {
        if t_s >= self.duration_s() {
            return t_s;
        }
        let (k, t) = self.local(t_s);
        let n = self.segments.partition_point(|s| s.t_depart_s <= t);
        match n.checked_sub(1).and_then(|i| self.segments.get(i)) {
            Some(seg) if t < seg.t_arrive_s => (k * self.cycle_s + seg.t_arrive_s).max(t_s),
            _ => t_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn wp(x: f64, y: f64, z: f64, dwell_s: f64) -> Waypoint {
        Waypoint {
            x_m: x,
            y_m: y,
            z_m: z,
            dwell_s,
        }
    }

    fn limits() -> PathLimits {
        PathLimits::from_config(&MotionConfig::default())
    }

    fn square() -> Vec<Waypoint> {
        vec![
            wp(-0.05, -0.05, -0.45, 0.2),
            wp(0.05, -0.05, -0.45, 0.0),
            wp(0.05, 0.05, -0.40, 0.3),
            wp(-0.05, 0.05, -0.45, 0.0),
            wp(-0.05, -0.05, -0.45, 0.1),
        ]
    }

    fn sut(points: &[Waypoint], limits: &PathLimits) -> PlannedPath {
        PlannedPath::plan(
            PathKind::Waypoints,
            points,
            limits,
            &RobotParams::paper(),
            1,
        )
        .unwrap()
    }

    /// Relative tolerance on the limits: Ruckig's profiles meet them to rounding.
    const LIMIT_TOL: f64 = 1e-9;

    /// Samples `path` every `dt_s` and checks the limits, continuity and straightness.
    fn check_sampled(path: &PlannedPath, limits: &PathLimits, dt_s: f64) {
        let n = (path.duration_s() / dt_s).ceil() as usize + 10;
        let mut prev = path.cartesian(0.0);
        for i in 1..=n {
            let t = i as f64 * dt_s;
            let c = path.cartesian(t);
            assert!(
                c.xd_mps.norm() <= limits.max_speed_m_s * (1.0 + LIMIT_TOL),
                "t {t}"
            );
            assert!(
                c.xdd_mps2.norm() <= limits.max_accel_m_s2 * (1.0 + LIMIT_TOL),
                "t {t}"
            );
            // Jerk, by the difference of accelerations: at most j_max (plus rounding).
            let jerk = (c.xdd_mps2 - prev.xdd_mps2).norm() / dt_s;
            assert!(
                jerk <= limits.max_jerk_m_s3 * (1.0 + 1e-6) + 1e-6,
                "t {t}: {jerk}"
            );
            // Continuity: a step of dt moves position, speed and acceleration by at most
            // the next derivative's bound times dt.
            assert!(
                (c.x_m - prev.x_m).norm() <= limits.max_speed_m_s * dt_s * (1.0 + 1e-6) + 1e-12,
                "position jumps at t {t}"
            );
            assert!(
                (c.xd_mps - prev.xd_mps).norm()
                    <= limits.max_accel_m_s2 * dt_s * (1.0 + 1e-6) + 1e-12,
                "velocity jumps at t {t}"
            );
            prev = c;
        }
    }

    #[test]
    fn when_sampled_densely_expect_limits_held_and_continuity() {
        let sut = sut(&square(), &limits());
        check_sampled(&sut, &limits(), 1e-4);
    }

    #[test]
    fn when_at_a_segment_boundary_expect_position_velocity_and_acceleration_continuous() {
        let sut = sut(&square(), &limits());
        let eps = 1e-9;
        for (depart, arrive) in sut.departures_s().zip(sut.arrivals_s()) {
            for t in [depart, arrive] {
                let (a, b) = (sut.cartesian(t - eps), sut.cartesian(t + eps));
                assert!((a.x_m - b.x_m).norm() < 1e-8, "t {t}");
                assert!((a.xd_mps - b.xd_mps).norm() < 1e-6, "t {t}");
                assert!((a.xdd_mps2 - b.xdd_mps2).norm() < 1e-5, "t {t}");
            }
        }
    }

    #[test]
    fn when_a_waypoint_is_reached_expect_rest_for_its_dwell() {
        let points = square();
        let sut = sut(&points, &limits());
        let arrivals: Vec<f64> = sut.arrivals_s().collect();
        let departures: Vec<f64> = sut.departures_s().collect();
        assert_eq!(departures[0], points[0].dwell_s);
        for i in 0..arrivals.len() {
            let next_departure = departures.get(i + 1).copied().unwrap_or(sut.duration_s());
            assert!((next_departure - arrivals[i] - points[i + 1].dwell_s).abs() < 1e-12);
            let p = Vector3::from(points[i + 1].position_m());
            for t in [
                arrivals[i],
                0.5 * (arrivals[i] + next_departure),
                next_departure,
            ] {
                let c = sut.cartesian(t);
                assert!((c.x_m - p).norm() < 1e-12, "waypoint {} at {t}", i + 1);
                assert_eq!(c.xd_mps, Vector3::zeros());
            }
            assert_eq!(sut.next_rest_s(arrivals[i] - 1e-3), arrivals[i]);
            if points[i + 1].dwell_s > 1e-6 {
                assert_eq!(sut.next_rest_s(arrivals[i] + 1e-6), arrivals[i] + 1e-6);
            }
        }
    }

    #[test]
    fn when_the_path_ends_expect_exactly_the_last_point_at_rest() {
        let points = square();
        let sut = sut(&points, &limits());
        let last = Vector3::from(points[points.len() - 1].position_m());
        for t in [sut.duration_s(), sut.duration_s() + 5.0, f64::MAX] {
            let c = sut.cartesian(t);
            assert_eq!(c.x_m, last);
            assert_eq!(c.xd_mps, Vector3::zeros());
            assert_eq!(c.xdd_mps2, Vector3::zeros());
            assert_eq!(sut.next_rest_s(t), t);
        }
        let j = sut.joint(sut.duration_s() + 1.0).unwrap();
        assert_eq!(j.q_rad, sut.end_q_rad());
        assert_eq!(j.qd_radps, Vector3::zeros());
        assert_eq!(sut.joint(0.0).unwrap().q_rad, sut.start_q_rad());
    }

    #[test]
    fn when_moving_expect_every_point_on_the_straight_segment() {
        let points = square();
        let sut = sut(&points, &limits());
        let segs: Vec<(f64, f64)> = sut.departures_s().zip(sut.arrivals_s()).collect();
        for (i, (d, a)) in segs.iter().enumerate() {
            let p0 = Vector3::from(points[i].position_m());
            let p1 = Vector3::from(points[i + 1].position_m());
            let u = (p1 - p0).normalize();
            for k in 0..=100 {
                let t = d + (a - d) * k as f64 / 100.0;
                let c = sut.cartesian(t);
                let off = c.x_m - p0;
                let along = off.dot(&u);
                assert!((off - u * along).norm() < 1e-12, "off the line at {t}");
                assert!((-1e-12..=(p1 - p0).norm() + 1e-12).contains(&along));
                assert!(c.xd_mps.cross(&u).norm() < 1e-12 && c.xd_mps.dot(&u) >= -1e-12);
                assert!(c.xdd_mps2.cross(&u).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn when_a_segment_is_long_expect_the_speed_and_acceleration_limits_reached() {
        // 0.3 m at 1.5 m/s, 25 m/s^2: cruises at the speed limit.
        let points = [wp(-0.15, 0.0, -0.5, 0.0), wp(0.15, 0.0, -0.5, 0.0)];
        let l = limits();
        let sut = sut(&points, &l);
        let (mut v, mut a): (f64, f64) = (0.0, 0.0);
        for i in 0..=10_000 {
            let c = sut.cartesian(sut.duration_s() * i as f64 / 10_000.0);
            v = v.max(c.xd_mps.norm());
            a = a.max(c.xdd_mps2.norm());
        }
        assert!((v - l.max_speed_m_s).abs() < 1e-9, "{v}");
        assert!((a - l.max_accel_m_s2).abs() < 1e-9, "{a}");
        // Time-optimal: a trapezoid of speed with jerk-limited corners takes
        // L / v + v / a + a / j.
        let want = 0.3 / l.max_speed_m_s
            + l.max_speed_m_s / l.max_accel_m_s2
            + l.max_accel_m_s2 / l.max_jerk_m_s3;
        assert!(
            (sut.duration_s() - want).abs() < 1e-9,
            "{}",
            sut.duration_s()
        );
    }

    #[test]
    fn when_planned_twice_expect_the_same_bits() {
        let (a, b) = (sut(&square(), &limits()), sut(&square(), &limits()));
        assert_eq!(a, b);
        for i in 0..1000 {
            let t = i as f64 * 1.3e-3;
            let (x, y) = (a.joint(t).unwrap(), b.joint(t).unwrap());
            assert_eq!(x.q_rad.map(f64::to_bits), y.q_rad.map(f64::to_bits));
            assert_eq!(
                x.qdd_radps2.map(f64::to_bits),
                y.qdd_radps2.map(f64::to_bits)
            );
        }
    }

    #[test]
    fn when_our_evaluation_is_compared_with_rsruckigs_expect_the_same_state() {
        let l = limits();
        let mut otg = Ruckig::<1, ThrowErrorHandler>::new(None, RUCKIG_DELTA_TIME_S);
        let mut input = InputParameter::<1>::new(None);
        let mut traj = Trajectory::<1>::new(None);
        for length_m in [1e-6, 1e-3, 0.025, 0.305, 1.0] {
            let sut = plan_segment(&mut otg, &mut input, &mut traj, length_m, &l).unwrap();
            assert!((traj.get_duration() - sut.duration_s()).abs() < 1e-15);
            for i in 0..200 {
                let t = sut.duration_s() * i as f64 / 200.0;
                let (mut p, mut v, mut a) = (
                    rsruckig::prelude::DataArrayOrVec::Stack([0.0]),
                    rsruckig::prelude::DataArrayOrVec::Stack([0.0]),
                    rsruckig::prelude::DataArrayOrVec::Stack([0.0]),
                );
                traj.at_time(
                    t,
                    &mut Some(&mut p),
                    &mut Some(&mut v),
                    &mut Some(&mut a),
                    &mut None,
                    &mut None,
                );
                let (s, sd, sdd) = sut.at(t);
                assert!(
                    (s - p[0]).abs() <= 1e-15 * length_m.max(1.0),
                    "{length_m} {t}"
                );
                assert!((sd - v[0]).abs() <= 1e-12 && (sdd - a[0]).abs() <= 1e-9);
            }
            let (end, ..) = sut.at(sut.duration_s() * (1.0 - 1e-12));
            assert!(
                (end - length_m).abs() < 1e-9 * length_m.max(1e-3),
                "{length_m}: {end}"
            );
        }
    }

    #[test]
    fn when_a_waypoint_is_out_of_reach_expect_error_naming_it() {
        let points = [wp(0.0, 0.0, -0.45, 0.0), wp(0.9, 0.0, -0.45, 0.0)];
        let err = PlannedPath::plan(
            PathKind::Waypoints,
            &points,
            &limits(),
            &RobotParams::paper(),
            1,
        );
        assert!(
            matches!(
                err,
                Err(MotionError::WaypointUnreachable {
                    index: 1,
                    x_m: [0.9, 0.0, -0.45],
                    ..
                })
            ),
            "{err:?}"
        );
    }

    #[test]
    fn when_limits_or_repeats_are_bad_expect_error() {
        let mut l = limits();
        l.max_jerk_m_s3 = f64::NAN;
        let robot = RobotParams::paper();
        assert!(matches!(
            PlannedPath::plan(PathKind::Waypoints, &square(), &l, &robot, 1),
            Err(MotionError::InvalidParameter {
                key: "motion.max_jerk_m_s3",
                ..
            })
        ));
        assert!(PlannedPath::plan(PathKind::Waypoints, &square(), &limits(), &robot, 0).is_err());
        let open = &square()[..3];
        assert!(PlannedPath::plan(PathKind::Waypoints, open, &limits(), &robot, 2).is_err());
        assert!(matches!(
            PlannedPath::plan(PathKind::Waypoints, &square()[..1], &limits(), &robot, 1),
            Err(MotionError::Waypoint(_))
        ));
    }

    #[test]
    fn when_repeated_expect_each_repetition_the_same_and_the_end_at_rest() {
        let robot = RobotParams::paper();
        let sut = PlannedPath::plan(PathKind::Waypoints, &square(), &limits(), &robot, 3).unwrap();
        let c = sut.cycle_duration_s();
        assert_eq!(sut.duration_s(), 3.0 * c);
        for i in 0..100 {
            let t = c * i as f64 / 100.0;
            let (a, b) = (sut.cartesian(t), sut.cartesian(t + 2.0 * c));
            assert!((a.x_m - b.x_m).norm() < 1e-9 && (a.xd_mps - b.xd_mps).norm() < 1e-7);
        }
        assert_eq!(
            sut.cartesian(3.0 * c + 1.0).x_m,
            Vector3::from(square()[4].position_m())
        );
        let first_arrival = sut.arrivals_s().next().unwrap();
        assert!((sut.next_rest_s(c + 0.25) - (c + first_arrival)).abs() < 1e-12);
    }

    #[test]
    fn when_time_is_bad_expect_invalid_time_and_the_start_cartesian() {
        let sut = sut(&square(), &limits());
        assert_eq!(sut.joint(f64::NAN), Err(MotionError::InvalidTime));
        assert_eq!(sut.joint(-0.1), Err(MotionError::InvalidTime));
        assert_eq!(
            sut.cartesian(f64::NAN).x_m,
            Vector3::from(square()[0].position_m())
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn when_any_path_and_limits_expect_limits_held_and_the_end_reached(
            pts in proptest::collection::vec(
                (-0.12f64..0.12, -0.12f64..0.12, -0.52f64..-0.36, 0.0f64..0.05), 2..6),
            v in 0.05f64..3.0,
            a in 0.5f64..60.0,
            j in 5.0f64..5000.0,
        ) {
            let points: Vec<Waypoint> = pts.iter().map(|&(x, y, z, d)| wp(x, y, z, d)).collect();
            prop_assume!(check_waypoints(&points).is_ok());
            let l = PathLimits { max_speed_m_s: v, max_accel_m_s2: a, max_jerk_m_s3: j };
            let sut = sut(&points, &l);
            let dt = (sut.duration_s() / 4000.0).min(1e-3);
            check_sampled(&sut, &l, dt);
            let last = Vector3::from(points[points.len() - 1].position_m());
            prop_assert_eq!(sut.cartesian(sut.duration_s()).x_m, last);
        }
    }
}
