//! The pick-and-place cycle: the industry's standard test cycle of Delta robots (the "Adept
//! cycle": from the pick point up 25 mm, across 305 mm, down 25 mm to the place point, and
//! back the same way; datasheets give its cycle time, usually with a 0.1 kg payload).
//!
//! One cycle, as planned here (`[motion.pick_place]`, points in the world frame):
//!
//! ```text
//!   P+h ------------------ Q+h        P: pick_m, Q: place_m = P + width (cos d, sin d, 0)
//!    |                      |         h: (0, 0, height_m)
//!    P (dwell, pick)        Q (dwell, place)
//! ```
//!
//! `P [dwell] -> P+h -> Q+h -> Q [dwell] -> Q+h -> P+h -> P`, six straight jerk-limited
//! segments (`super::planner`), each from rest to rest; the cycle is repeated
//! `cycles` times. The part (`payload_kg`) is picked at the end of the pick dwell and
//! released at the end of the place dwell: [`super::PayloadEvent`]s, a plant disturbance the
//! controller is not told of.
//!
//! **Slower than a datasheet's cycle.** Robot makers run this cycle with rounded corners
//! (the plate blends the vertical and horizontal moves without stopping, within a corner
//! tolerance). The planner here stops at each of the four corners, so a cycle has six
//! rest-to-rest moves: at the default limits they take 0.99 s, where one straight
//! rest-to-rest move from pick to place and back takes 0.59 s (and a blended path would lie
//! between the two). Compare cycle times with datasheets with that in mind.

use nalgebra::Vector3;

use super::planner::{PathKind, PathLimits, PlannedPath};
use super::{CycleMark, MotionError, PayloadEvent};
use crate::config::{PickPlaceConfig, Waypoint};
use crate::params::RobotParams;

/// The segment, within a cycle, whose end is the place point (P, P+h, Q+h, **Q**).
const ARRIVE_PLACE_SEGMENT: usize = 2;
/// The segment that leaves the place point (its departure ends the place dwell).
const LEAVE_PLACE_SEGMENT: usize = 3;

/// The waypoints of one cycle: `P, P+h, Q+h, Q, Q+h, P+h, P` with the dwells at `P` (first)
/// and `Q`.
pub fn cycle_waypoints(cfg: &PickPlaceConfig) -> [Waypoint; 7] {
    let p = Vector3::from(cfg.pick_m);
    let q = Vector3::from(cfg.place_m());
    let h = Vector3::new(0.0, 0.0, cfg.height_m);
    let at = |x: Vector3<f64>, dwell_s: f64| Waypoint {
        x_m: x.x,
        y_m: x.y,
        z_m: x.z,
        dwell_s,
    };
    [
        at(p, cfg.dwell_s),
        at(p + h, 0.0),
        at(q + h, 0.0),
        at(q, cfg.dwell_s),
        at(q + h, 0.0),
        at(p + h, 0.0),
        at(p, 0.0),
    ]
}

/// Plans `cfg.cycles` cycles of the pick-and-place motion under `limits`, with its cycle
/// marks and payload events. An error names the waypoint outside the workspace
/// (0 = P, 1 = P+h, 2 = Q+h, 3 = Q).
pub fn plan(
    cfg: &PickPlaceConfig,
    limits: &PathLimits,
    robot: &RobotParams,
) -> Result<PlannedPath, MotionError> {
    if cfg.cycles == 0 {
        return Err(MotionError::InvalidParameter {
            key: "motion.pick_place.cycles",
            reason: "must be at least 1",
        });
    }
    if !(cfg.payload_kg.is_finite() && cfg.payload_kg >= 0.0) {
        return Err(MotionError::InvalidParameter {
            key: "motion.pick_place.payload_kg",
            reason: "must be a finite number >= 0",
        });
    }
    let points = cycle_waypoints(cfg);
    let path = PlannedPath::plan(
        PathKind::PickPlace {
            payload_kg: cfg.payload_kg,
        },
        &points,
        limits,
        robot,
        cfg.cycles,
    )?;
    Ok(marked(path, cfg.payload_kg))
}

/// The cycle marks and payload events of a planned pick-and-place path (the waypoints of
/// [`cycle_waypoints`], repeated).
pub(crate) fn marked(path: PlannedPath, payload_kg: f64) -> PlannedPath {
    let c = path.cycle_duration_s();
    let departures: Vec<f64> = path.departures_s().collect();
    let arrivals: Vec<f64> = path.arrivals_s().collect();
    let at = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(0.0);
    let (pick, place, place_end) = (
        at(&departures, 0),
        at(&arrivals, ARRIVE_PLACE_SEGMENT),
        at(&departures, LEAVE_PLACE_SEGMENT),
    );
    let n = path.repeats();
    let mut marks = Vec::with_capacity(n as usize);
    let mut events = Vec::with_capacity(2 * n as usize);
    for k in 0..n {
        let t0 = f64::from(k) * c;
        marks.push(CycleMark {
            index: k,
            start_s: t0,
            end_s: f64::from(k + 1) * c,
            pick_s: Some(t0 + pick),
            place_s: Some(t0 + place),
            place_dwell_end_s: Some(t0 + place_end),
        });
        events.push(PayloadEvent {
            t_s: t0 + pick,
            payload_kg,
        });
        events.push(PayloadEvent {
            t_s: t0 + place_end,
            payload_kg: 0.0,
        });
    }
    path.with_marks(marks, events)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::MotionConfig;
    use crate::motion::Motion;

    fn sut() -> (Motion, PickPlaceConfig) {
        let cfg = MotionConfig::default();
        (
            Motion::pick_place(&cfg, &RobotParams::paper()).unwrap(),
            cfg.pick_place,
        )
    }

    #[test]
    fn when_default_expect_up_25_across_305_down_25_and_back() {
        let (sut, cfg) = sut();
        let p = sut.waypoints_m();
        assert_eq!(p.len(), 7);
        let d: Vec<Vector3<f64>> = p.windows(2).map(|w| w[1] - w[0]).collect();
        let close = |a: Vector3<f64>, b: [f64; 3]| (a - Vector3::from(b)).norm() < 1e-12;
        assert!(close(d[0], [0.0, 0.0, 0.025]), "up");
        assert!(close(d[1], [0.305, 0.0, 0.0]), "across");
        assert!(close(d[2], [0.0, 0.0, -0.025]), "down");
        assert!(close(d[3], [0.0, 0.0, 0.025]), "up again");
        assert!(close(d[4], [-0.305, 0.0, 0.0]), "back");
        assert!(close(d[5], [0.0, 0.0, -0.025]), "down again");
        assert_eq!(p[0], Vector3::from(cfg.pick_m));
        assert!(close(p[3], cfg.place_m()));
    }

    #[test]
    fn when_the_direction_turns_expect_the_place_point_turned() {
        let mut cfg = MotionConfig::default();
        cfg.pick_place.pick_m = [0.0, -0.15, -0.5];
        cfg.pick_place.direction_rad = std::f64::consts::FRAC_PI_2;
        let sut = Motion::pick_place(&cfg, &RobotParams::paper()).unwrap();
        let q = sut.waypoints_m()[3];
        assert!((q - Vector3::new(0.0, 0.155, -0.5)).norm() < 1e-12, "{q}");
    }

    #[test]
    fn when_cycles_run_expect_marks_in_order_and_the_payload_on_between_pick_and_release() {
        let (sut, cfg) = sut();
        let marks = sut.cycles();
        assert_eq!(marks.len(), cfg.cycles as usize);
        let events = sut.payload_events();
        assert_eq!(events.len(), 2 * marks.len());
        for (k, m) in marks.iter().enumerate() {
            assert_eq!(m.index as usize, k);
            let (pick, place, end_dwell) = (
                m.pick_s.unwrap(),
                m.place_s.unwrap(),
                m.place_dwell_end_s.unwrap(),
            );
            assert!(m.start_s < pick && pick < place && place < end_dwell && end_dwell < m.end_s);
            assert!((pick - m.start_s - cfg.dwell_s).abs() < 1e-12);
            assert!((end_dwell - place - cfg.dwell_s).abs() < 1e-12);
            if k > 0 {
                assert_eq!(m.start_s, marks[k - 1].end_s);
            }
            // At the pick point at the start, at the place point during its dwell, at rest.
            let at_p = sut.cartesian(m.start_s + 0.5 * cfg.dwell_s);
            assert!((at_p.x_m - Vector3::from(cfg.pick_m)).norm() < 1e-12);
            let at_q = sut.cartesian(0.5 * (place + end_dwell));
            assert!((at_q.x_m - Vector3::from(cfg.place_m())).norm() < 1e-12);
            assert_eq!(at_q.xd_mps, Vector3::zeros());
            // The payload: none before the pick, on until released.
            assert_eq!(sut.payload_kg_at(pick - 1e-6), 0.0);
            assert_eq!(sut.payload_kg_at(pick), cfg.payload_kg);
            assert_eq!(sut.payload_kg_at(end_dwell - 1e-6), cfg.payload_kg);
            assert_eq!(sut.payload_kg_at(end_dwell), 0.0);
            assert_eq!(sut.next_rest_s(place - 1e-3), place);
        }
        let last = marks[marks.len() - 1];
        assert_eq!(sut.duration_s(), Some(last.end_s));
        assert!(
            marks
                .iter()
                .all(|m| (m.cycle_time_s() - marks[0].cycle_time_s()).abs() < 1e-9)
        );
    }

    #[test]
    fn when_the_cycle_is_out_of_reach_expect_error_naming_the_corner() {
        let mut cfg = MotionConfig::default();
        cfg.pick_place.pick_m = [0.3, 0.0, -0.5];
        let err = Motion::pick_place(&cfg, &RobotParams::paper()).unwrap_err();
        assert!(
            matches!(err, MotionError::WaypointUnreachable { index: 2 | 3, .. }),
            "{err}"
        );
    }

    #[test]
    fn when_the_corners_stop_expect_a_cycle_longer_than_one_rest_to_rest_move_there_and_back() {
        let (sut, cfg) = sut();
        let limits = PathLimits::from_config(&MotionConfig::default());
        let corners = cycle_waypoints(&cfg);
        let straight = [
            Waypoint {
                dwell_s: 0.0,
                ..corners[0]
            },
            corners[3],
        ];
        let straight = PlannedPath::plan(
            PathKind::Waypoints,
            &straight,
            &limits,
            &RobotParams::paper(),
            1,
        )
        .unwrap()
        .duration_s()
            - cfg.dwell_s;
        let moving = sut.cycles()[0].cycle_time_s() - 2.0 * cfg.dwell_s;
        assert!(moving > 2.0 * straight, "{moving} vs {straight}");
    }
}
