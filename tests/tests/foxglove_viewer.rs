//! The logs open and play in the real viewer: open-source Foxglove Studio 1.48, headless, driven
//! by the kit in `shared/tools/foxglove_view` with the shipped layout
//! `foxglove/delta-rt-layout.json`.
//!
//! For a lockstep run of the stack, a lockstep run split into files (each file on its own:
//! issue 30), and a log cut by `kill -9` of the recorder and repaired by `recorder recover`, it
//! asserts: the file loaded; every topic of the log is listed, with the
//! log's message count; no problems, no error notifications, no page errors; every plot panel,
//! the 3D panel and the run-phase panel (state transitions) are drawn (not blank) after a seek
//! to 50 %.
//!
//! The checks are `delta_tests::foxglove_kit` (shared with the soak test), which sets the kit up
//! if `.ci/run` has not done it; if it cannot be set up the test fails and says why: it never
//! skips.

use delta_tests::foxglove_kit::assert_plays_in_foxglove;
use delta_tests::{
    TempDir, record_and_kill_recorder, record_run, recorder_recover, unique_instance,
};

#[test]
fn when_lockstep_run_is_recorded_expect_it_to_play_in_foxglove_with_the_shipped_layout() {
    let dir = TempDir::new("lockstep");
    let log = dir.0.join("run.mcap");
    let instance = unique_instance("fox");
    let res = record_run("lockstep", "2", &instance, &log, &[]);
    assert_eq!(res.code, 0, "stderr: {}", res.stderr);
    assert_plays_in_foxglove(&log, &dir.0.join("view"));
}

#[test]
fn when_lockstep_run_is_split_expect_each_file_to_play_in_foxglove_on_its_own() {
    let dir = TempDir::new("split");
    let cfg = dir.path("split.toml");
    std::fs::write(&cfg, "[recorder]\nmax_file_duration_s = 1.5\n").expect("config");
    let log = dir.path("run.mcap");
    let instance = unique_instance("foxs");
    let res = record_run(
        "lockstep",
        "3",
        &instance,
        &log,
        &["--config", cfg.to_str().expect("utf-8")],
    );
    assert_eq!(res.code, 0, "stderr: {}", res.stderr);
    // The run is the folder `run/`, with `run_0.mcap` ... and its manifest.
    let run = dir.path("run");
    let files = std::fs::read_dir(&run)
        .expect("the run's folder")
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        })
        .count();
    assert!(files >= 3, "{files} files");
    assert_plays_in_foxglove(&run, &dir.0.join("view"));
}

#[test]
fn when_recorder_is_killed_and_log_recovered_expect_it_to_play_in_foxglove() {
    let dir = TempDir::new("recovered");
    let log = dir.0.join("cut.mcap");
    let instance = unique_instance("foxk");
    record_and_kill_recorder(&instance, &log);
    let fixed = dir.0.join("fixed.mcap");
    recorder_recover(&log, &fixed);
    // The kill happened mid-run: the recovered file is checked against itself (its own
    // counts), not against the run.
    assert_plays_in_foxglove(&fixed, &dir.0.join("view"));
}
