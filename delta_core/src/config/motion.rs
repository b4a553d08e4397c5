//! `[motion]`: the lab's own motions (issue 28): a waypoint path and the pick-and-place
//! cycle, the Cartesian limits they are planned under, and the limits every motion (the
//! paper's ellipse too) is checked against before any torque.
//!
//! The types here are plain data; the planner, the path file's parser and the feasibility
//! check live in `crate::motion` (which imports this module, never the other way: the
//! configuration stays a leaf).
//!
//! Frames and units: points are in the world frame of MODEL.md (origin at the centre of the
//! base, z up, the plate below the base: z < 0), m; times s; masses kg.
//!
//! ## Defaults, and why
//!
//! The figures of the paper's ellipse quoted here are its nominal reference's, sampled
//! densely (`crate::motion::feasibility` tests them): at 2.5 G it peaks at 1.79 m/s,
//! 24.5 m/s^2 and 830 m/s^3, and on its busiest joints 6.6 rad/s, 132 rad/s^2 and 2.0 N m;
//! at 10 G at 3.57 m/s, 98 m/s^2, 6 650 m/s^3, 13.1 rad/s, 526 rad/s^2 and 6.8 N m.
//!
//! - `max_speed_m_s = 1.5`, `max_accel_m_s2 = 24.5` (2.5 g), `max_jerk_m_s3 = 800`: at or
//!   below the paper's nominal scenario, the level the three laws are tuned and tested at.
//!   A path straight out of a file runs no faster than the motion the stack is known to
//!   track; faster is a deliberate change (and `torque_budget` still bounds it).
//! - `max_joint_speed_rad_s = 30`, `max_joint_accel_rad_s2 = 1000`: the task's joint bounds,
//!   keys of their own. The approach's (`approach.max_joint_speed_rad_s` = 0.5 rad/s,
//!   `max_joint_accel_rad_s2` = 2 rad/s^2) are for a slow move from wherever the robot
//!   stands, and the paper's ellipse needs 13x and 66x them already at 2.5 G. These keep the
//!   10 G ellipse feasible with about 2x to spare (2.3x, 1.9x), and the speed stays below the
//!   gate's rate limit `safety.motion.qdot_max_radps` (40 rad/s; checked).
//! - `torque_budget = 0.6`: the nominal inverse dynamics may use 60 % of
//!   `safety.torque_limit_nm` (13.8 of 23 N m); the 10 G ellipse needs 6.8 N m (30 %). The
//!   other 40 % (9.2 N m) is for what the nominal model does not know: the laws' feedback
//!   terms (super-twisting terms, the sliding surface's feedback) and the plant's mismatch
//!   (the default plant: +0.05 kg, +10 % `I_arm` and `m_req`, friction). Measured on the
//!   ellipse, the laws apply at most 4.3 N m at 2.5 G and 9.4 N m at 10 G
//!   (docs/CONTROL_STUDY.md) against 2.0 and 6.8 N m of nominal feedforward: feedback and
//!   mismatch add 2.3-2.6 N m; the 40 % is 3.5x that, for a real robot's larger mismatch
//!   (a gripper's mass, joint friction) and the transient after a pick, which the
//!   controller is not told of.
//! - `[motion.pick_place]`: the standard ("Adept") cycle, 25 mm up, 305 mm across, 25 mm
//!   down and back, along +x, centred on the base's axis with its upper corners at the work
//!   area's height `z_home = -0.42 m` (pick and place at `z = -0.445 m`; this robot reaches
//!   0.30 m from the axis there within the soft joint limits, the cycle needs 0.1525 m);
//!   0.1 kg payload (the issue's, and datasheets', figure); 0.1 s dwell at each end (a vacuum
//!   gripper's usual switching time); 10 cycles. At the default limits a cycle takes 1.19 s
//!   (0.99 s moving) and peaks at 2.7 N m; within the torque budget it could run in 0.61 s
//!   (`Motion::fastest`: the limits 2.4x faster, dwells kept).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::{ConfigError, finite_nonneg, finite_pos};

/// Most waypoints a path may have (the file's data lines; the pick-and-place cycle plans
/// seven). Bounds the memory (about 400 bytes a point planned), the planning time (1 000
/// points plan in 0.6 to 1.4 ms here: `cargo bench -p delta_core --bench motion`) and the size of
/// the resolved configuration that every process and the log carry (about 80 bytes of TOML
/// a point).
pub const MAX_WAYPOINTS: usize = 10_000;

/// Longest dwell at one waypoint, s (a longer stop is a hold, not a path).
pub const MAX_DWELL_S: f64 = 600.0;

/// Two consecutive waypoints closer than this are "the same point", m: a straight segment
/// needs a direction. One micrometre is ten times finer than one count of the default
/// 17-bit encoders at the plate (about 12 um).
pub const MIN_SEGMENT_M: f64 = 1e-6;

/// Most pick-and-place cycles of one run.
pub const MAX_PICK_PLACE_CYCLES: u32 = 10_000;

/// Largest payload of the pick-and-place cycle, kg (a sanity bound; the torque budget is
/// what limits a real payload).
pub const MAX_PAYLOAD_KG: f64 = 10.0;

/// One point of a waypoint path: where the plate's centre goes, in the world frame of
/// MODEL.md, and how long it stays there at rest once it arrives (at the first point: before
/// it leaves; at the last: before the motion ends).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// x of the plate's centre, m.
    pub x_m: f64,
    /// y of the plate's centre, m.
    pub y_m: f64,
    /// z of the plate's centre, m (below the base: negative).
    pub z_m: f64,
    /// Time at rest at this point, s (0: the path stops and leaves at once).
    #[serde(default)]
    pub dwell_s: f64,
}

impl Waypoint {
    /// The point, m (world frame).
    pub fn position_m(&self) -> [f64; 3] {
        [self.x_m, self.y_m, self.z_m]
    }
}

/// What is wrong with a sequence of waypoints ([`check_waypoints`]); `index` is 0-based.
/// The path file's parser names the line instead, the configuration the key.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum WaypointIssue {
    /// Fewer than two points: no segment to run.
    #[error("a path needs at least two points, got {count}")]
    TooFew {
        /// How many there are.
        count: usize,
    },
    /// More than [`MAX_WAYPOINTS`].
    #[error("a path has at most {MAX_WAYPOINTS} points, got {count}")]
    TooMany {
        /// How many there are.
        count: usize,
    },
    /// A coordinate or the dwell is NaN or infinite.
    #[error("point {index}: {field} is not a finite number ({value})")]
    NonFinite {
        /// Which point.
        index: usize,
        /// Which field (`x_m`, `y_m`, `z_m`, `dwell_s`).
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// A dwell below zero or above [`MAX_DWELL_S`].
    #[error("point {index}: dwell_s must be 0 to {MAX_DWELL_S} s, got {value}")]
    BadDwell {
        /// Which point.
        index: usize,
        /// Its dwell, s.
        value: f64,
    },
    /// A point within [`MIN_SEGMENT_M`] of the one before it.
    #[error(
        "point {index} repeats point {} (closer than {MIN_SEGMENT_M} m): a segment needs a \
         direction",
        index.saturating_sub(1)
    )]
    Repeated {
        /// Which point (the second of the two).
        index: usize,
    },
}

/// Checks one waypoint on its own (finite coordinates, a dwell within `[0, MAX_DWELL_S]`).
pub fn check_waypoint(index: usize, w: &Waypoint) -> Result<(), WaypointIssue> {
    for (field, value) in [
        ("x_m", w.x_m),
        ("y_m", w.y_m),
        ("z_m", w.z_m),
        ("dwell_s", w.dwell_s),
    ] {
        if !value.is_finite() {
            return Err(WaypointIssue::NonFinite {
                index,
                field,
                value,
            });
        }
    }
    if !(0.0..=MAX_DWELL_S).contains(&w.dwell_s) {
        return Err(WaypointIssue::BadDwell {
            index,
            value: w.dwell_s,
        });
    }
    Ok(())
}

/// `b` repeats `a`: closer than [`MIN_SEGMENT_M`] (both finite).
pub fn repeats(a: &Waypoint, b: &Waypoint) -> bool {
    let (d0, d1, d2) = (b.x_m - a.x_m, b.y_m - a.y_m, b.z_m - a.z_m);
    (d0 * d0 + d1 * d1 + d2 * d2).sqrt() < MIN_SEGMENT_M
}

/// The rules every waypoint path obeys, wherever it comes from (a file or the
/// configuration): 2 to [`MAX_WAYPOINTS`] points, each finite with a dwell within
/// `[0, MAX_DWELL_S]`, no point repeating the one before it. Whether the points are inside
/// the workspace is the planner's check (it needs the robot).
pub fn check_waypoints(points: &[Waypoint]) -> Result<(), WaypointIssue> {
    if points.len() > MAX_WAYPOINTS {
        return Err(WaypointIssue::TooMany {
            count: points.len(),
        });
    }
    for (i, w) in points.iter().enumerate() {
        check_waypoint(i, w)?;
        if i > 0 && repeats(&points[i - 1], w) {
            return Err(WaypointIssue::Repeated { index: i });
        }
    }
    if points.len() < 2 {
        return Err(WaypointIssue::TooFew {
            count: points.len(),
        });
    }
    Ok(())
}

/// `[motion.pick_place]`: the standard test cycle of Delta robots ("Adept cycle"): from the
/// pick point up `height_m`, across `width_m`, down `height_m` to the place point, and back
/// the same way. The place point is `pick_m + width_m (cos direction_rad, sin direction_rad,
/// 0)`: the cycle is horizontal, as the standard one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PickPlaceConfig {
    /// The pick point, m (world frame).
    pub pick_m: [f64; 3],
    /// Direction from the pick to the place point in the horizontal plane, rad from +x
    /// towards +y.
    pub direction_rad: f64,
    /// Distance across, pick to place, m (standard: 0.305).
    pub width_m: f64,
    /// Height of the up and down moves, m (standard: 0.025).
    pub height_m: f64,
    /// Time at rest at the pick point (the payload is taken at its end) and at the place
    /// point (released at its end), s.
    pub dwell_s: f64,
    /// Number of cycles (pick to place and back).
    pub cycles: u32,
    /// Mass picked at the pick point and released at the place point, kg. The simulated
    /// plant gains and loses it; the controller is not told.
    pub payload_kg: f64,
}

impl Default for PickPlaceConfig {
    fn default() -> Self {
        Self {
            pick_m: [-0.1525, 0.0, -0.445],
            direction_rad: 0.0,
            width_m: 0.305,
            height_m: 0.025,
            dwell_s: 0.1,
            cycles: 10,
            payload_kg: 0.1,
        }
    }
}

impl PickPlaceConfig {
    /// The place point, m (world frame).
    pub fn place_m(&self) -> [f64; 3] {
        let (s, c) = self.direction_rad.sin_cos();
        [
            self.pick_m[0] + self.width_m * c,
            self.pick_m[1] + self.width_m * s,
            self.pick_m[2],
        ]
    }

    /// Checks `[motion.pick_place]`; the message names the key.
    fn validate(&self) -> Result<(), ConfigError> {
        for (j, v) in self.pick_m.iter().enumerate() {
            if !v.is_finite() {
                return Err(ConfigError::Invalid(format!(
                    "motion.pick_place.pick_m[{j}] must be a finite number (m), got {v}"
                )));
            }
        }
        if !self.direction_rad.is_finite() {
            return Err(ConfigError::Invalid(format!(
                "motion.pick_place.direction_rad must be a finite number, got {}",
                self.direction_rad
            )));
        }
        finite_pos("motion.pick_place.width_m", self.width_m)?;
        finite_pos("motion.pick_place.height_m", self.height_m)?;
        // A longer move than a metre is out of any Delta robot's reach: the planner would
        // refuse it anyway, with a less direct message.
        for (key, v) in [
            ("motion.pick_place.width_m", self.width_m),
            ("motion.pick_place.height_m", self.height_m),
        ] {
            if !(MIN_SEGMENT_M..=1.0).contains(&v) {
                return Err(ConfigError::Invalid(format!(
                    "{key} must be {MIN_SEGMENT_M} to 1 m, got {v}"
                )));
            }
        }
        finite_nonneg("motion.pick_place.dwell_s", self.dwell_s)?;
        if self.dwell_s > MAX_DWELL_S {
            return Err(ConfigError::Invalid(format!(
                "motion.pick_place.dwell_s must be at most {MAX_DWELL_S} s, got {}",
                self.dwell_s
            )));
        }
        if !(1..=MAX_PICK_PLACE_CYCLES).contains(&self.cycles) {
            return Err(ConfigError::Invalid(format!(
                "motion.pick_place.cycles must be 1 to {MAX_PICK_PLACE_CYCLES}, got {}",
                self.cycles
            )));
        }
        finite_nonneg("motion.pick_place.payload_kg", self.payload_kg)?;
        if self.payload_kg > MAX_PAYLOAD_KG {
            return Err(ConfigError::Invalid(format!(
                "motion.pick_place.payload_kg must be at most {MAX_PAYLOAD_KG} kg, got {}",
                self.payload_kg
            )));
        }
        Ok(())
    }
}

/// `[motion]`: the waypoint path, the planner's Cartesian limits, the task's joint limits
/// and the torque budget of the feasibility check, and `[motion.pick_place]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionConfig {
    /// The waypoint file (`supervisor run --path FILE`), as given: a CSV with the header
    /// `x_m,y_m,z_m[,dwell_s]` (`crate::motion::path_file`). The supervisor reads it into
    /// [`MotionConfig::waypoints`] before the run, so every process and the log carry the
    /// points themselves; this field only records where they came from.
    pub path: Option<String>,
    /// Peak speed of the plate along a planned path, m/s (the norm of the velocity: each
    /// segment is planned along its arc length).
    pub max_speed_m_s: f64,
    /// Peak acceleration of the plate along a planned path, m/s^2 (norm).
    pub max_accel_m_s2: f64,
    /// Peak jerk of the plate along a planned path, m/s^3 (norm).
    pub max_jerk_m_s3: f64,
    /// The task's joint speed bound of the feasibility check, any joint, rad/s (every
    /// motion; at most `safety.motion.qdot_max_radps`, the gate's rate limit).
    pub max_joint_speed_rad_s: f64,
    /// The task's joint acceleration bound of the feasibility check, any joint, rad/s^2.
    pub max_joint_accel_rad_s2: f64,
    /// Fraction of `safety.torque_limit_nm` the nominal inverse dynamics of a motion (with
    /// its payload) may use, in (0, 1]; the rest is left for feedback and model mismatch.
    pub torque_budget: f64,
    /// The waypoints of the path, resolved from [`MotionConfig::path`] (empty: no waypoint
    /// path). Checked by [`check_waypoints`].
    pub waypoints: Vec<Waypoint>,
    /// The pick-and-place cycle.
    pub pick_place: PickPlaceConfig,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            path: None,
            max_speed_m_s: 1.5,
            max_accel_m_s2: 24.5,
            max_jerk_m_s3: 800.0,
            max_joint_speed_rad_s: 30.0,
            max_joint_accel_rad_s2: 1000.0,
            torque_budget: 0.6,
            waypoints: Vec::new(),
            pick_place: PickPlaceConfig::default(),
        }
    }
}

impl MotionConfig {
    /// Checks `[motion]` on its own; the message names the key. (The bound of
    /// `max_joint_speed_rad_s` by the gate's rate limit is a cross-section check of
    /// [`super::StackConfig::validate`]; whether the points are in the workspace is the
    /// planner's.)
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        if let Some(p) = &self.path
            && p.trim().is_empty()
        {
            return Err(ConfigError::Invalid(
                "motion.path must name a file (or be left out)".into(),
            ));
        }
        finite_pos("motion.max_speed_m_s", self.max_speed_m_s)?;
        finite_pos("motion.max_accel_m_s2", self.max_accel_m_s2)?;
        finite_pos("motion.max_jerk_m_s3", self.max_jerk_m_s3)?;
        finite_pos("motion.max_joint_speed_rad_s", self.max_joint_speed_rad_s)?;
        finite_pos("motion.max_joint_accel_rad_s2", self.max_joint_accel_rad_s2)?;
        let b = self.torque_budget;
        if !(b.is_finite() && b > 0.0 && b <= 1.0) {
            return Err(ConfigError::Invalid(format!(
                "motion.torque_budget must be in (0, 1] (a fraction of \
                 safety.torque_limit_nm), got {b}"
            )));
        }
        if !self.waypoints.is_empty() {
            check_waypoints(&self.waypoints).map_err(|e| {
                ConfigError::Invalid(match e {
                    WaypointIssue::TooFew { .. } | WaypointIssue::TooMany { .. } => {
                        format!("motion.waypoints: {e}")
                    }
                    WaypointIssue::NonFinite { index, .. }
                    | WaypointIssue::BadDwell { index, .. }
                    | WaypointIssue::Repeated { index } => {
                        format!("motion.waypoints[{index}]: {e}")
                    }
                })
            })?;
        }
        self.pick_place.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wp(x: f64, y: f64, z: f64, dwell_s: f64) -> Waypoint {
        Waypoint {
            x_m: x,
            y_m: y,
            z_m: z,
            dwell_s,
        }
    }

    #[test]
    fn when_defaults_expect_valid() {
        MotionConfig::default().validate().unwrap();
    }

    #[test]
    fn when_a_value_is_bad_expect_error_naming_the_key() {
        type Change = Box<dyn Fn(&mut MotionConfig)>;
        let cases: Vec<(Change, &str)> = vec![
            (Box::new(|c| c.max_speed_m_s = 0.0), "motion.max_speed_m_s"),
            (
                Box::new(|c| c.max_accel_m_s2 = f64::NAN),
                "motion.max_accel_m_s2",
            ),
            (Box::new(|c| c.max_jerk_m_s3 = -1.0), "motion.max_jerk_m_s3"),
            (
                Box::new(|c| c.max_joint_speed_rad_s = f64::INFINITY),
                "motion.max_joint_speed_rad_s",
            ),
            (
                Box::new(|c| c.max_joint_accel_rad_s2 = 0.0),
                "motion.max_joint_accel_rad_s2",
            ),
            (Box::new(|c| c.torque_budget = 1.5), "motion.torque_budget"),
            (Box::new(|c| c.torque_budget = 0.0), "motion.torque_budget"),
            (Box::new(|c| c.path = Some(" ".into())), "motion.path"),
            (
                Box::new(|c| c.pick_place.pick_m[2] = f64::NAN),
                "motion.pick_place.pick_m[2]",
            ),
            (
                Box::new(|c| c.pick_place.direction_rad = f64::INFINITY),
                "motion.pick_place.direction_rad",
            ),
            (
                Box::new(|c| c.pick_place.width_m = 0.0),
                "motion.pick_place.width_m",
            ),
            (
                Box::new(|c| c.pick_place.width_m = 2.0),
                "motion.pick_place.width_m",
            ),
            (
                Box::new(|c| c.pick_place.height_m = -0.1),
                "motion.pick_place.height_m",
            ),
            (
                Box::new(|c| c.pick_place.dwell_s = -0.1),
                "motion.pick_place.dwell_s",
            ),
            (
                Box::new(|c| c.pick_place.dwell_s = 1e9),
                "motion.pick_place.dwell_s",
            ),
            (
                Box::new(|c| c.pick_place.cycles = 0),
                "motion.pick_place.cycles",
            ),
            (
                Box::new(|c| c.pick_place.cycles = MAX_PICK_PLACE_CYCLES + 1),
                "motion.pick_place.cycles",
            ),
            (
                Box::new(|c| c.pick_place.payload_kg = -0.1),
                "motion.pick_place.payload_kg",
            ),
            (
                Box::new(|c| c.pick_place.payload_kg = 11.0),
                "motion.pick_place.payload_kg",
            ),
            (
                Box::new(|c| c.waypoints = vec![wp(0.0, 0.0, -0.4, 0.0)]),
                "motion.waypoints",
            ),
            (
                Box::new(|c| c.waypoints = vec![wp(0.0, 0.0, -0.4, 0.0), wp(0.0, 0.0, -0.4, 0.0)]),
                "motion.waypoints[1]",
            ),
            (
                Box::new(|c| c.waypoints = vec![wp(0.0, 0.0, -0.4, -1.0), wp(0.1, 0.0, -0.4, 0.0)]),
                "motion.waypoints[0]",
            ),
            (
                Box::new(|c| {
                    c.waypoints = vec![wp(0.0, 0.0, -0.4, 0.0), wp(0.1, f64::NAN, -0.4, 0.0)]
                }),
                "motion.waypoints[1]",
            ),
        ];
        for (change, key) in cases {
            let mut sut = MotionConfig::default();
            change(&mut sut);
            let err = sut.validate().unwrap_err().to_string();
            assert!(err.contains(key), "{key}: {err}");
        }
    }

    #[test]
    fn when_waypoints_break_a_rule_expect_the_issue_with_its_index() {
        let a = wp(0.0, 0.0, -0.4, 0.0);
        let b = wp(0.1, 0.0, -0.4, 0.5);
        assert_eq!(check_waypoints(&[a, b]), Ok(()));
        assert_eq!(
            check_waypoints(&[a]),
            Err(WaypointIssue::TooFew { count: 1 })
        );
        assert_eq!(
            check_waypoints(&vec![a; MAX_WAYPOINTS + 1]),
            Err(WaypointIssue::TooMany {
                count: MAX_WAYPOINTS + 1
            })
        );
        let near = wp(0.1 + 0.5 * MIN_SEGMENT_M, 0.0, -0.4, 0.0);
        assert_eq!(
            check_waypoints(&[a, b, near]),
            Err(WaypointIssue::Repeated { index: 2 })
        );
        let long = wp(0.2, 0.0, -0.4, MAX_DWELL_S + 1.0);
        assert!(matches!(
            check_waypoints(&[a, b, long]),
            Err(WaypointIssue::BadDwell { index: 2, .. })
        ));
        let inf = wp(0.2, f64::INFINITY, -0.4, 0.0);
        assert!(matches!(
            check_waypoints(&[a, inf]),
            Err(WaypointIssue::NonFinite {
                index: 1,
                field: "y_m",
                ..
            })
        ));
    }

    #[test]
    fn when_waypoints_are_in_the_configuration_expect_them_written_and_read_back_the_same() {
        let mut sut = super::super::StackConfig::default();
        sut.motion.path = Some("paths/square.csv".into());
        sut.motion.waypoints = vec![wp(0.0, 0.0, -0.4, 0.25), wp(0.1, -0.05, -0.45, 0.0)];
        let text = sut.to_toml_string();
        let again = super::super::StackConfig::from_toml_str(&text, None).unwrap();
        assert_eq!(again, sut);
        assert_eq!(again.to_toml_string(), text);
        // The dwell may be left out; unknown keys are refused.
        let text = "[motion]\nwaypoints = [{ x_m = 0.0, y_m = 0.0, z_m = -0.4 }, \
                    { x_m = 0.1, y_m = 0.0, z_m = -0.4, dwell_s = 1.0 }]\n";
        let read = super::super::StackConfig::from_toml_str(text, None).unwrap();
        assert_eq!(read.motion.waypoints[0].dwell_s, 0.0);
        let bad = "[motion]\nwaypoints = [{ x_m = 0.0, y_m = 0.0, z_m = -0.4, speed = 1 }]\n";
        assert!(super::super::StackConfig::from_toml_str(bad, None).is_err());
        assert!(super::super::StackConfig::from_toml_str("[motion]\nbogus = 1\n", None).is_err());
    }

    #[test]
    fn when_the_task_speed_bound_exceeds_the_gates_rate_limit_expect_error_naming_both() {
        let err = super::super::StackConfig::from_toml_str(
            "[motion]\nmax_joint_speed_rad_s = 41.0\n",
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("motion.max_joint_speed_rad_s")
                && err.contains("safety.motion.qdot_max_radps"),
            "{err}"
        );
    }

    #[test]
    fn when_default_pick_place_expect_the_standard_cycle_centred() {
        let sut = PickPlaceConfig::default();
        let place = sut.place_m();
        assert!((place[0] - 0.1525).abs() < 1e-12);
        assert!(place[1].abs() < 1e-12 && (place[2] - sut.pick_m[2]).abs() < 1e-12);
        assert_eq!(
            (sut.width_m, sut.height_m, sut.payload_kg),
            (0.305, 0.025, 0.1)
        );
    }
}
