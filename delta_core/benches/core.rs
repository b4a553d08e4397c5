//! Criterion benchmarks of delta_core's per-cycle functions.
//!
//! Run: `cargo bench -p delta_core --bench core` (add `-- --quick` for a short run, or a
//! filter such as `-- model/`). Groups:
//! - `model/`: kinematics and dynamics (FK, IK, `state` = FK + J + Jdot, regressor, forward
//!   dynamics) — [`model_benches`].
//! - `control/`: the control laws' `step` — [`control_law_benches`] (owned by the control
//!   engineer; add cases there).
//! - `plant/`: the plant's RK4 `step` — [`plant_benches`] (owned by the plant engineer; add
//!   cases there).
//!
//! Inputs are taken on the nominal trajectory's neighbourhood (the home position) and fed
//! through `black_box`, so the compiler cannot fold the computation away.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use delta_core::Vector3;
use delta_core::dynamics::DeltaModel;
use delta_core::params::RobotParams;

/// A representative joint state near the home position (off-centre, moving).
fn sample_state(model: &DeltaModel) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let x = Vector3::new(0.05, -0.02, -0.40);
    let q = model
        .kin
        .inverse(&x)
        .expect("the sample point is inside the workspace");
    let qd = Vector3::new(2.0, -1.5, 0.8);
    let qdd = Vector3::new(150.0, -80.0, 40.0);
    (x, q, qd, qdd)
}

/// FK, IK, FK+J+Jdot, regressor, forward dynamics.
fn model_benches(c: &mut Criterion) {
    let model = DeltaModel::new(&RobotParams::paper());
    let kin = model.kin;
    let (x, q, qd, qdd) = sample_state(&model);
    let tau = model
        .inverse_dynamics(&q, &qd, &qdd)
        .expect("the sample point is regular");
    let mut g = c.benchmark_group("model");
    g.bench_function("fk", |b| b.iter(|| kin.forward(black_box(&q))));
    g.bench_function("ik", |b| b.iter(|| kin.inverse(black_box(&x))));
    g.bench_function("jacobian", |b| {
        b.iter(|| kin.jacobian(black_box(&q), black_box(&x)))
    });
    g.bench_function("state_fk_j_jdot", |b| {
        b.iter(|| kin.state(black_box(&q), black_box(&qd)))
    });
    g.bench_function("regressor", |b| {
        b.iter(|| model.regressor(black_box(&q), black_box(&qd), black_box(&qdd)))
    });
    g.bench_function("forward_dynamics", |b| {
        b.iter(|| model.forward_dynamics(black_box(&q), black_box(&qd), black_box(&tau)))
    });
    g.finish();
}

/// Control-law benches (`control/...`): owned by the control engineer. No cases yet; this
/// function registers nothing until they are added.
fn control_law_benches(_c: &mut Criterion) {}

/// Plant benches (`plant/...`): owned by the plant engineer. No cases yet; this function
/// registers nothing until they are added.
fn plant_benches(_c: &mut Criterion) {}

criterion_group!(benches, model_benches, control_law_benches, plant_benches);
criterion_main!(benches);
