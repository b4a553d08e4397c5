//! Foxglove well-known messages: `foxglove.FrameTransforms` (`/tf`), `foxglove.SceneUpdate`
//! (`/delta/scene`) and `foxglove.Log` (`/delta/log`), in the JSON shapes of the official
//! schemas (`schemas/foxglove.*.json`): timestamps `{sec, nsec}`, quaternions `{x, y, z, w}`.
//!
//! Frames: `world` (the base frame of MODEL.md: centre of the fixed base, z up) -> `base`
//! (identity) -> `rear_arm_<i>` (origin at actuator axis i, x along the rear arm, y along the
//! actuator axis) and `base` -> `plate` (origin at the plate centre, no rotation: the plate
//! only translates).

use delta_core::Vector3;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use serde::Serialize;

/// Name of the root frame.
pub const FRAME_WORLD: &str = "world";
/// Name of the fixed base's frame (the frame the scene is drawn in).
pub const FRAME_BASE: &str = "base";
/// Names of the rear arms' frames.
pub const FRAME_REAR_ARMS: [&str; 3] = ["rear_arm_1", "rear_arm_2", "rear_arm_3"];
/// Name of the travelling plate's frame.
pub const FRAME_PLATE: &str = "plate";

/// Where the robot's points are, in the base frame, m. Filled from
/// `delta_core::kinematics::DeltaKinematics` (base joints, elbows) and the plate position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotGeometry {
    /// Actuator axis (rear-arm joint) of each arm, m.
    pub base_joints_m: [Vector3<f64>; 3],
    /// Elbow (rear arm to forearm) of each arm, m.
    pub elbows_m: [Vector3<f64>; 3],
    /// Forearm joint on the plate of each arm, m.
    pub plate_joints_m: [Vector3<f64>; 3],
    /// Centre of the plate, m.
    pub plate_m: Vector3<f64>,
}

/// `foxglove.Time`: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Timestamp {
    /// Whole seconds.
    pub sec: u64,
    /// Nanoseconds, 0 to 999 999 999.
    pub nsec: u32,
}

impl Timestamp {
    /// From nanoseconds since the Unix epoch.
    pub fn from_ns(t_ns: u64) -> Self {
        Self {
            sec: t_ns / 1_000_000_000,
            nsec: (t_ns % 1_000_000_000) as u32,
        }
    }
}

/// `foxglove.Duration`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Duration {
    /// Whole seconds.
    pub sec: i64,
    /// Nanoseconds, 0 to 999 999 999.
    pub nsec: u32,
}

/// `foxglove.Vector3` / `foxglove.Point3`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Xyz {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

impl From<Vector3<f64>> for Xyz {
    fn from(v: Vector3<f64>) -> Self {
        Self {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

/// `foxglove.Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// No rotation.
    pub const IDENTITY: Self = Self {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };
}

impl From<UnitQuaternion<f64>> for Quaternion {
    fn from(q: UnitQuaternion<f64>) -> Self {
        Self {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }
    }
}

/// `foxglove.Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    /// Position, m.
    pub position: Xyz,
    /// Orientation.
    pub orientation: Quaternion,
}

impl Pose {
    /// The frame's own origin and axes.
    pub const IDENTITY: Self = Self {
        position: Xyz {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        },
        orientation: Quaternion::IDENTITY,
    };
}

/// `foxglove.Color`, components 0 to 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Color {
    /// Red.
    pub r: f64,
    /// Green.
    pub g: f64,
    /// Blue.
    pub b: f64,
    /// Alpha.
    pub a: f64,
}

/// `foxglove.FrameTransform`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameTransform {
    /// Time of the transform.
    pub timestamp: Timestamp,
    /// Parent frame.
    pub parent_frame_id: &'static str,
    /// Child frame.
    pub child_frame_id: &'static str,
    /// Origin of the child in the parent, m.
    pub translation: Xyz,
    /// Orientation of the child in the parent.
    pub rotation: Quaternion,
}

/// `foxglove.FrameTransforms` of the robot: world->base, base->3 rear arms, base->plate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameTransforms {
    /// The five transforms.
    pub transforms: [FrameTransform; 5],
}

/// An always-empty array (serialises as `[]`).
type Empty = [u8; 0];

/// `foxglove.LinePrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinePrimitive {
    /// 0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST.
    #[serde(rename = "type")]
    pub kind: u8,
    /// Origin of the points.
    pub pose: Pose,
    /// Width, m.
    pub thickness: f64,
    /// Thickness in pixels instead of m.
    pub scale_invariant: bool,
    /// Points, m.
    pub points: Vec<Xyz>,
    /// Colour of every point.
    pub color: Color,
    /// Per-point colours (unused).
    pub colors: Empty,
    /// Indices (unused).
    pub indices: Empty,
}

/// `foxglove.SceneEntity` with line primitives only.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneEntity {
    /// Time of the entity.
    pub timestamp: Timestamp,
    /// Frame of the primitives.
    pub frame_id: &'static str,
    /// Identifier, replaced by the next update with the same id.
    pub id: &'static str,
    /// Zero: stays until replaced.
    pub lifetime: Duration,
    /// Moves with its frame.
    pub frame_locked: bool,
    /// Key-value pairs (unused).
    pub metadata: Empty,
    /// Unused.
    pub arrows: Empty,
    /// Unused.
    pub cubes: Empty,
    /// Unused.
    pub spheres: Empty,
    /// Unused.
    pub cylinders: Empty,
    /// The links.
    pub lines: Vec<LinePrimitive>,
    /// Unused.
    pub triangles: Empty,
    /// Unused.
    pub texts: Empty,
    /// Unused.
    pub models: Empty,
}

/// `foxglove.SceneUpdate`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneUpdate {
    /// Deletions (none).
    pub deletions: Empty,
    /// The robot (`delta`) and, when known, the reference path (`path`).
    pub entities: Vec<SceneEntity>,
}

/// `foxglove.LogLevel` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum LogLevel {
    /// Informational.
    Info = 2,
    /// Warning.
    Warning = 3,
    /// Error.
    Error = 4,
}

/// `foxglove.Log`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Log {
    /// Time of the event.
    pub timestamp: Timestamp,
    /// `foxglove.LogLevel` (2 info, 3 warning, 4 error).
    pub level: u8,
    /// The message.
    pub message: String,
    /// The process that reported it.
    pub name: String,
    /// Source file (empty).
    pub file: String,
    /// Source line (0).
    pub line: u32,
}

/// The `/delta/log` line of an event, stamped `t_epoch_ns`: errors for faults, warnings for
/// misses, clamps, stops and torque-off, information otherwise (the log's writer and the live
/// view both use it).
pub fn event_log_line(t_epoch_ns: u64, ev: &crate::messages::EventRecord) -> Log {
    let level = if ev.is_fault {
        LogLevel::Error
    } else if ev.kind.contains("miss")
        || ev.kind.contains("clamp")
        || ev.kind.contains("stop")
        || ev.kind.contains("off")
    {
        LogLevel::Warning
    } else {
        LogLevel::Info
    };
    let mut message = format!("cycle {}: {}", ev.cycle, ev.kind);
    if !ev.reason_name.is_empty() {
        message += &format!(" ({})", ev.reason_name);
    }
    if !ev.message.is_empty() {
        message += &format!(": {}", ev.message);
    }
    Log {
        timestamp: Timestamp::from_ns(t_epoch_ns),
        level: level as u8,
        message,
        name: "supervisor".into(),
        file: String::new(),
        line: 0,
    }
}

/// Orientation of a rear arm's frame: x from the actuator axis to the elbow, y horizontal
/// along the actuator axis (`e_z x u_i`), z completing a right-handed frame.
fn rear_arm_rotation(base_joint_m: &Vector3<f64>, elbow_m: &Vector3<f64>) -> Quaternion {
    let x = elbow_m - base_joint_m;
    let horizontal = Vector3::new(base_joint_m.x, base_joint_m.y, 0.0);
    let (Some(x), Some(u)) = (x.try_normalize(1e-12), horizontal.try_normalize(1e-12)) else {
        return Quaternion::IDENTITY;
    };
    let y = Vector3::z().cross(&u);
    let z = x.cross(&y);
    let Some(z) = z.try_normalize(1e-12) else {
        return Quaternion::IDENTITY;
    };
    let y = z.cross(&x);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let q: Quaternion = UnitQuaternion::from_rotation_matrix(&rot).into();
    if [q.x, q.y, q.z, q.w].iter().all(|v| v.is_finite()) {
        q
    } else {
        Quaternion::IDENTITY
    }
}

/// The `/tf` message for one pose of the robot, stamped `t_epoch_ns`.
pub fn frame_transforms(t_epoch_ns: u64, g: &RobotGeometry) -> FrameTransforms {
    let timestamp = Timestamp::from_ns(t_epoch_ns);
    let arm = |i: usize| FrameTransform {
        timestamp,
        parent_frame_id: FRAME_BASE,
        child_frame_id: FRAME_REAR_ARMS[i],
        translation: g.base_joints_m[i].into(),
        rotation: rear_arm_rotation(&g.base_joints_m[i], &g.elbows_m[i]),
    };
    FrameTransforms {
        transforms: [
            FrameTransform {
                timestamp,
                parent_frame_id: FRAME_WORLD,
                child_frame_id: FRAME_BASE,
                translation: Vector3::zeros().into(),
                rotation: Quaternion::IDENTITY,
            },
            arm(0),
            arm(1),
            arm(2),
            FrameTransform {
                timestamp,
                parent_frame_id: FRAME_BASE,
                child_frame_id: FRAME_PLATE,
                translation: g.plate_m.into(),
                rotation: Quaternion::IDENTITY,
            },
        ],
    }
}

const fn color(r: f64, g: f64, b: f64) -> Color {
    Color { r, g, b, a: 1.0 }
}

/// The `/delta/scene` message: the base and plate as triangles, rear arms and forearms as
/// line segments (entity `delta`), and the reference path of the plate's centre as a line
/// strip (entity `path`, left out when `path_m` is empty), all in the `base` frame. The path
/// is in every message: after a seek Foxglove shows only the latest scene.
pub fn scene_update(t_epoch_ns: u64, g: &RobotGeometry, path_m: &[Xyz]) -> SceneUpdate {
    let line = |kind: u8, thickness: f64, points: Vec<Xyz>, color: Color| LinePrimitive {
        kind,
        pose: Pose::IDENTITY,
        thickness,
        scale_invariant: false,
        points,
        color,
        colors: [],
        indices: [],
    };
    let entity = |id: &'static str, lines: Vec<LinePrimitive>| SceneEntity {
        timestamp: Timestamp::from_ns(t_epoch_ns),
        frame_id: FRAME_BASE,
        id,
        lifetime: Duration { sec: 0, nsec: 0 },
        frame_locked: true,
        metadata: [],
        arrows: [],
        cubes: [],
        spheres: [],
        cylinders: [],
        lines,
        triangles: [],
        texts: [],
        models: [],
    };
    let pts = |v: &[Vector3<f64>]| v.iter().map(|p| Xyz::from(*p)).collect::<Vec<_>>();
    let rear: Vec<Xyz> = (0..3)
        .flat_map(|i| [g.base_joints_m[i].into(), g.elbows_m[i].into()])
        .collect();
    let fore: Vec<Xyz> = (0..3)
        .flat_map(|i| [g.elbows_m[i].into(), g.plate_joints_m[i].into()])
        .collect();
    let mut entities = vec![entity(
        "delta",
        vec![
            line(1, 0.008, pts(&g.base_joints_m), color(0.5, 0.5, 0.5)),
            line(2, 0.012, rear, color(0.1, 0.4, 0.9)),
            line(2, 0.006, fore, color(0.9, 0.6, 0.1)),
            line(1, 0.008, pts(&g.plate_joints_m), color(0.2, 0.8, 0.3)),
        ],
    )];
    if !path_m.is_empty() {
        entities.push(entity(
            "path",
            vec![line(0, 0.005, path_m.to_vec(), color(0.85, 0.2, 0.6))],
        ));
    }
    SceneUpdate {
        deletions: [],
        entities,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> RobotGeometry {
        let u = |deg: f64| {
            let a = deg.to_radians();
            Vector3::new(a.cos(), a.sin(), 0.0)
        };
        let us = [u(-90.0), u(30.0), u(150.0)];
        let q = 0.3f64;
        let plate = Vector3::new(0.0, 0.0, -0.42);
        RobotGeometry {
            base_joints_m: us.map(|u| 0.125 * u),
            elbows_m: us.map(|u| (0.125 + 0.24 * q.cos()) * u + 0.24 * q.sin() * Vector3::z()),
            plate_joints_m: us.map(|u| plate + 0.025 * u),
            plate_m: plate,
        }
    }

    #[test]
    fn when_rear_arm_frame_is_rotated_expect_x_axis_along_the_arm() {
        let g = geometry();
        let tf = frame_transforms(0, &g);
        for i in 0..3 {
            let r = tf.transforms[1 + i].rotation;
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r.w, r.x, r.y, r.z));
            let x = q * Vector3::x();
            let want = (g.elbows_m[i] - g.base_joints_m[i]).normalize();
            assert!((x - want).norm() < 1e-9, "arm {i}: {x} vs {want}");
        }
    }

    #[test]
    fn when_timestamp_is_built_expect_sec_and_nsec_split() {
        let t = Timestamp::from_ns(1_700_000_000_123_456_789);
        assert_eq!((t.sec, t.nsec), (1_700_000_000, 123_456_789));
    }

    #[test]
    fn when_scene_is_serialised_expect_empty_arrays_for_unused_primitives() {
        let path = [
            Xyz::from(Vector3::new(-0.1, 0.0, -0.42)),
            Xyz::from(Vector3::new(0.1, 0.0, -0.42)),
        ];
        let v = serde_json::to_value(scene_update(5, &geometry(), &path)).unwrap();
        assert_eq!(v["entities"][0]["cubes"], serde_json::json!([]));
        assert_eq!(v["entities"][1]["id"], "path");
        assert_eq!(
            v["entities"][1]["lines"][0]["points"]
                .as_array()
                .unwrap()
                .len(),
            2
        );
        let without = serde_json::to_value(scene_update(5, &geometry(), &[])).unwrap();
        assert_eq!(without["entities"].as_array().unwrap().len(), 1);
        assert_eq!(
            v["entities"][0]["lines"][1]["points"]
                .as_array()
                .unwrap()
                .len(),
            6
        );
    }
}
