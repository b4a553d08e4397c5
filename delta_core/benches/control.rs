//! Cost of one control cycle: each law's step, `ControllerCore::step` (reference + estimate +
//! law), and one plant period (RK4 with the configured substeps).
//!
//! Run: `cargo bench -p delta_core --bench control`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use delta_core::config::{ControllerKind, StackConfig};
use delta_core::control::{ControlLaw, ControllerCore, LawInput};
use delta_core::dynamics::DeltaModel;
use delta_core::plant::Plant;
use delta_core::trajectory::Trajectory;
use nalgebra::Vector3;

fn bench_laws(c: &mut Criterion) {
    let cfg = StackConfig::default();
    let model = DeltaModel::new(&cfg.robot);
    let traj = Trajectory::new(&cfg.trajectory, cfg.run.scenario, &cfg.robot).unwrap();
    let reference = traj.joint(0.1).unwrap();
    let e_rad = Vector3::new(1e-4, -2e-4, 5e-5);
    let e_dot_radps = Vector3::new(1e-2, 3e-3, -2e-3);
    let input = LawInput {
        q_meas_rad: reference.q_rad - e_rad,
        reference,
        e_rad,
        e_dot_radps,
        s_radps: e_dot_radps + cfg.control.lambda_per_s * e_rad,
        lambda_per_s: cfg.control.lambda_per_s,
        dt_s: cfg.period_s(),
        adapt: true,
    };
    for kind in ControllerKind::ALL {
        let mut law = ControlLaw::new(kind, &cfg.control, &model.theta);
        c.bench_function(&format!("law_step/{}", kind.as_str()), |b| {
            b.iter(|| law.step(black_box(&model), black_box(&input)))
        });
    }
}

fn bench_core(c: &mut Criterion) {
    for kind in ControllerKind::ALL {
        let mut cfg = StackConfig::default();
        cfg.run.controller = kind;
        // The run's phases, in the task for the whole bench (a task of a day; the hold, the
        // empty approach and the settle are its first 600 steps).
        cfg.run.duration_s = 86_400.0;
        let mut core = ControllerCore::new(&cfg).unwrap();
        let q0 = core.motion().start_q_rad();
        let mut k = 0u64;
        c.bench_function(&format!("controller_core_step/{}", kind.as_str()), |b| {
            b.iter(|| {
                k += 1;
                core.step(black_box(k), black_box(&q0))
            })
        });
    }
}

fn bench_plant(c: &mut Criterion) {
    let cfg = StackConfig::default();
    let model = DeltaModel::new(&cfg.robot);
    let fresh = Plant::new(&cfg).unwrap();
    let tau = model.gravity(&fresh.q_rad()).unwrap();
    c.bench_function("plant_step/10_substeps", |b| {
        b.iter_batched_ref(
            || fresh.clone(),
            |plant| plant.step(black_box(&tau)),
            criterion::BatchSize::SmallInput,
        )
    });
    // The same period integrated the way the plant did before its fast right-hand side: RK4
    // over `DeltaModel::forward_dynamics` (FK, constraint, full Jdot and nalgebra's Cholesky
    // per stage) plus a final FK, for a before/after comparison in one run.
    let plant_model = DeltaModel::with_theta(&cfg.robot, fresh.theta_true());
    let p = &cfg.plant;
    let accel = |q: &Vector3<f64>, qd: &Vector3<f64>| {
        let f = qd.map(|v| {
            p.viscous_friction_nms_per_rad * v
                + p.coulomb_friction_nm * (v / delta_core::plant::COULOMB_SMOOTHING_RADPS).tanh()
        });
        plant_model.forward_dynamics(q, qd, &(tau - f))
    };
    c.bench_function("plant_step/generic_model_rk4_10_substeps", |b| {
        b.iter(|| {
            let h = cfg.period_s() / f64::from(p.substeps);
            let (mut q, mut qd) = (black_box(fresh.q_rad()), black_box(fresh.qd_radps()));
            for _ in 0..p.substeps {
                let a1 = accel(&q, &qd)?;
                let (q2, qd2) = (q + 0.5 * h * qd, qd + 0.5 * h * a1);
                let a2 = accel(&q2, &qd2)?;
                let (q3, qd3) = (q + 0.5 * h * qd2, qd + 0.5 * h * a2);
                let a3 = accel(&q3, &qd3)?;
                let (q4, qd4) = (q + h * qd3, qd + h * a3);
                let a4 = accel(&q4, &qd4)?;
                q += h / 6.0 * (qd + 2.0 * qd2 + 2.0 * qd3 + qd4);
                qd += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
            }
            plant_model.kin.forward(&q).map(|x| (x, qd))
        })
    });
}

criterion_group!(benches, bench_laws, bench_core, bench_plant);
criterion_main!(benches);
