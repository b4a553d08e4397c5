//! Criterion benchmark of the identification's fit (issue 29): a 60 s excitation log at 1 kHz
//! (60 000 samples) of the simulated plant, tracked by FF-ST-SMC, fitted with the default
//! options (filtering, parallel filtering of the 27 row series, WLS by SVD, statistics).
//!
//! Run: `cargo bench -p delta_core --bench identification` (add `-- --quick` for a short run).
//! The log is simulated once, outside the timed part; the excitation design is timed apart
//! (`identification/design`).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use delta_core::config::{ControllerKind, StackConfig};
use delta_core::identification::{
    ExcitationDesignOptions, ExcitationLimits, FitOptions, default_centre_q_rad, design_excitation,
    fit, run_excitation_in_process,
};

fn identification_benches(c: &mut Criterion) {
    let cfg = StackConfig::default();
    let centre = default_centre_q_rad(&cfg.robot).expect("the centre is in the workspace");
    let limits = ExcitationLimits::from_config(&cfg);
    let opts = ExcitationDesignOptions::default();
    let design = design_excitation(&cfg.robot, centre, &limits, &opts).expect("a design");
    let run = run_excitation_in_process(&cfg, &design.excitation, ControllerKind::FfStSmc)
        .expect("the excitation runs");
    assert_eq!(run.samples.len(), 60_000);
    let mut group = c.benchmark_group("identification");
    group.sample_size(20);
    group.bench_function("fit_60s_1khz", |b| {
        b.iter(|| fit(&cfg.robot, black_box(&run.samples), &FitOptions::default()))
    });
    group.sample_size(10);
    group.bench_function("design", |b| {
        b.iter(|| design_excitation(&cfg.robot, centre, &limits, black_box(&opts)))
    });
    group.finish();
}

criterion_group!(benches, identification_benches);
criterion_main!(benches);
