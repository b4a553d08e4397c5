//! The motions of issue 28: planning a waypoint path, and sampling a motion in the loop.
//!
//! Run: `cargo bench -p delta_core --bench motion` (add `-- --quick` for a short run).
//! Groups:
//! - `motion_plan/`: parsing a path file of 1 000 points, planning it (999 jerk-limited
//!   segments with rsruckig), and the feasibility check of the planned path at 1 kHz.
//! - `motion_sample/`: one loop sample (`Motion::joint`: the Cartesian reference, IK, `J^-1`,
//!   `Jdot`) of the paper's ellipse, the 1 000-point path and the pick-and-place cycle. Each
//!   iteration samples the next millisecond, so the whole motion is walked, not one instant.

use std::cell::Cell;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use delta_core::config::{ScenarioKind, StackConfig, Waypoint};
use delta_core::dynamics::DeltaModel;
use delta_core::motion::{FeasibilityLimits, Motion, PathKind, PathLimits, PlannedPath, path_file};

/// 1 000 points inside the workspace: a spiral of radius 0.02 to 0.14 m over three heights,
/// 0.1 ms of dwell at every tenth point. Deterministic.
fn points_1000() -> Vec<Waypoint> {
    (0..1000)
        .map(|i| {
            let f = i as f64 / 1000.0;
            let a = i as f64 * 0.61;
            let r = 0.02 + 0.12 * f;
            Waypoint {
                x_m: r * a.cos(),
                y_m: r * a.sin(),
                z_m: -0.46 + 0.03 * (i % 3) as f64,
                dwell_s: if i % 10 == 0 { 1e-4 } else { 0.0 },
            }
        })
        .collect()
}

fn csv(points: &[Waypoint]) -> String {
    let mut s = String::from("x_m,y_m,z_m,dwell_s\n");
    for w in points {
        s.push_str(&format!("{},{},{},{}\n", w.x_m, w.y_m, w.z_m, w.dwell_s));
    }
    s
}

fn plan_benches(c: &mut Criterion) {
    let cfg = StackConfig::default();
    let points = points_1000();
    let text = csv(&points);
    let limits = PathLimits::from_config(&cfg.motion);
    let mut g = c.benchmark_group("motion_plan");
    g.sample_size(20);
    g.bench_function("parse_1000_points", |b| {
        b.iter(|| path_file::parse(black_box(&text)))
    });
    g.bench_function("plan_1000_points", |b| {
        b.iter(|| {
            PlannedPath::plan(
                PathKind::Waypoints,
                black_box(&points),
                &limits,
                &cfg.robot,
                1,
            )
        })
    });
    let path = Motion::Path(
        PlannedPath::plan(PathKind::Waypoints, &points, &limits, &cfg.robot, 1)
            .expect("the benchmark's path plans"),
    );
    let model = DeltaModel::new(&cfg.robot);
    let fl = FeasibilityLimits::from_config(&cfg);
    g.bench_function("check_1000_points_at_1khz", |b| {
        b.iter(|| path.check_feasibility(10.0, 1e-3, &model, &fl))
    });
    g.finish();
}

fn sample_benches(c: &mut Criterion) {
    let mut cfg = StackConfig::default();
    let robot = cfg.robot;
    cfg.motion.waypoints = points_1000();
    let motions = [
        (
            "ellipse_2g5",
            Motion::paper(&cfg.trajectory, ScenarioKind::Nominal, &robot),
        ),
        ("path_1000_points", Motion::waypoints(&cfg.motion, &robot)),
        ("pick_place", Motion::pick_place(&cfg.motion, &robot)),
    ];
    let mut g = c.benchmark_group("motion_sample");
    for (name, m) in motions {
        let m = m.expect("the benchmark's motions build");
        let span_s = m.duration_s().unwrap_or(10.0);
        let t = Cell::new(0.0f64);
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut ts = t.get() + 1e-3;
                if ts > span_s {
                    ts = 0.0;
                }
                t.set(ts);
                black_box(m.joint(black_box(ts)))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, plan_benches, sample_benches);
criterion_main!(benches);
