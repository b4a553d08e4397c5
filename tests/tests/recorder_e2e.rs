//! The recorder in a real stack: a lockstep run's log holds every cycle, `recorder report`
//! agrees with the run's own summary, and a recorder killed with -9 leaves a file that
//! `recorder recover` repairs. Asserts on logs and exit codes, never on timings.

use std::path::PathBuf;
use std::process::Command;

use delta_tests::{
    TempDir, bin, record_and_kill_recorder, record_run, recorder_recover, recorder_report,
    unique_instance,
};

#[test]
fn when_lockstep_run_is_recorded_expect_every_cycle_logged_and_rmse_equal_to_summary() {
    let dir = TempDir::new("lockstep");
    let log = dir.0.join("run.mcap");
    let instance = unique_instance("rec");
    let sut = record_run("lockstep", "2", &instance, &log, &[]);
    assert_eq!(sut.code, 0, "stderr: {}", sut.stderr);
    let summary = sut.json.expect("one JSON summary");
    let cycles = summary["cycles"].as_u64().expect("cycles");
    assert_eq!(delta_tests::task_cycles(&summary), 2000, "{summary}");

    let rep = recorder_report(&log);
    assert_eq!(rep["complete"], true);
    assert_eq!(rep["index_problems"], serde_json::json!([]), "{rep}");
    assert_eq!(rep["cycles"], cycles);
    // The controller's topics hold the run's cycles; the plant's and the gate's go on through
    // the category-1 stop that ends a phased run, until the final torque off was applied.
    for (topic, exact) in [
        ("/delta/sensor", false),
        ("/delta/torque_cmd", true),
        ("/delta/torque", false),
        ("/delta/controller_state", true),
    ] {
        let count = rep["topics"][topic]["count"].as_u64().expect("count");
        assert!(
            if exact {
                count == cycles
            } else {
                count > cycles
            },
            "{topic}: {count} of {cycles} cycles: {rep}"
        );
        assert_eq!(rep["topics"][topic]["gaps"], 0, "{topic}");
        // Lockstep publishers wait until delivered, and skip no cycle.
        assert_eq!(rep["topics"][topic]["lost"], 0, "{topic}");
        assert_eq!(rep["topics"][topic]["never_published"], 0, "{topic}");
    }
    assert_eq!(rep["topics"]["/delta/supervisor_state"]["gaps"], 0);
    for (topic, lost) in rep["recorder_lost"].as_object().expect("recorder_lost") {
        assert_eq!(lost, 0, "{topic}");
    }
    for key in ["rmse_t_mm", "rmse_j_deg"] {
        let a = summary[key].as_f64().expect(key);
        let b = rep[key].as_f64().expect(key);
        assert!(
            (a - b).abs() <= 1e-12 * a.abs().max(1.0),
            "{key}: {a} vs {b}"
        );
    }
    assert_eq!(rep["deadline_misses"], summary["deadline_misses"]);
    assert_eq!(rep["saturated_cycles"], summary["saturated_cycles"]);
    assert_eq!(rep["final_state"], summary["final_state"]);
}

#[test]
fn when_recorder_is_killed_mid_run_expect_recover_to_repair_the_log() {
    let dir = TempDir::new("kill9");
    let log = dir.0.join("run.mcap");
    let instance = unique_instance("reck");
    record_and_kill_recorder(&instance, &log);

    let fixed = dir.0.join("fixed.mcap");
    assert!(recorder_recover(&log, &fixed).contains("recovered"));
    let rep = recorder_report(&fixed);
    assert_eq!(rep["complete"], true);
    assert_eq!(rep["index_problems"], serde_json::json!([]), "{rep}");
    let n = rep["topics"]["/delta/controller_state"]["count"]
        .as_u64()
        .expect("count");
    assert!(n > 0);
    assert_eq!(rep["topics"]["/delta/controller_state"]["gaps"], 0);
}

#[test]
fn when_run_names_no_record_path_expect_a_log_under_runs_named_by_date_controller_scenario() {
    let dir = TempDir::new("default");
    let out = Command::new(bin("supervisor"))
        .current_dir(&dir.0)
        .args(["run", "--clock", "lockstep", "--duration-s", "0.2"])
        .args(["--controller", "st-smc", "--instance"])
        .arg(unique_instance("recdef"))
        .arg("--json")
        .output()
        .expect("run supervisor");
    assert_eq!(
        out.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let logs: Vec<PathBuf> = std::fs::read_dir(dir.0.join("runs"))
        .expect("runs/ created")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    assert_eq!(logs.len(), 1, "{logs:?}");
    let name = logs[0].file_name().and_then(|n| n.to_str()).unwrap_or("");
    assert!(name.ends_with("-st-smc-nominal.mcap"), "{name}");
    let rep = recorder_report(&logs[0]);
    // Every cycle of the run (its phases around the 0.2 s task) is in the log.
    assert_eq!(delta_tests::task_cycles(&rep), 200, "{rep}");
    assert_eq!(
        rep["topics"]["/delta/controller_state"]["count"], rep["cycles"],
        "{rep}"
    );
}

#[test]
fn when_run_says_no_record_expect_no_log_written() {
    let dir = TempDir::new("norecord");
    let out = Command::new(bin("supervisor"))
        .current_dir(&dir.0)
        .args([
            "run",
            "--clock",
            "lockstep",
            "--duration-s",
            "0.1",
            "--no-record",
        ])
        .arg("--instance")
        .arg(unique_instance("recno"))
        .output()
        .expect("run supervisor");
    assert_eq!(
        out.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!dir.0.join("runs").exists());
}

/// The sum of a `late_by_stage` object's counts.
fn stage_sum(v: &serde_json::Value) -> u64 {
    v.as_object()
        .unwrap_or_else(|| panic!("late_by_stage object: {v}"))
        .values()
        .map(|n| n.as_u64().expect("a count"))
        .sum()
}

#[test]
fn when_realtime_run_is_recorded_expect_late_and_missed_attributed_in_summary_and_report() {
    let dir = TempDir::new("attribution");
    let log = dir.0.join("run.mcap");
    let instance = unique_instance("attr");
    let sut = record_run("realtime", "3", &instance, &log, &[]);
    let summary = sut.json.expect("one JSON summary");
    let late = summary["cycles_late"].as_u64().expect("late");
    let missed = summary["cycles_missed"].as_u64().expect("missed");
    // Every late or missed cycle is attributed to one stage (on a shared VM there are some;
    // on an idle machine there may be none: the sums hold either way).
    assert_eq!(
        stage_sum(&summary["late_by_stage"]),
        late + missed,
        "{summary}"
    );
    let rep = recorder_report(&log);
    assert_eq!(rep["deadline_misses"], summary["deadline_misses"], "{rep}");
    let lost: u64 = rep["recorder_lost"]
        .as_object()
        .expect("recorder_lost")
        .values()
        .map(|v| v.as_u64().unwrap_or(0))
        .sum();
    if lost == 0 {
        assert_eq!(stage_sum(&rep["late_by_stage"]), late + missed, "{rep}");
    }
}
