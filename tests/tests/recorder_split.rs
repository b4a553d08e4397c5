//! A run's log split into files (issue 30), in a real stack: a lockstep run split every second
//! holds every cycle once, its report equals the run's summary, its replay is bit-exact across
//! the files; a recorder killed mid-run leaves a run that `recorder recover DIR` repairs; the
//! disk budget deletes the oldest files (a ring, exit 0) or stops the recording (exit 1), and
//! the summary says which. Asserts on logs, summaries and exit codes, never on timings.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use delta_tests::{
    Supervisor, TempDir, bin, children_of, config_file, eventually, is_recorder, record_run,
    recorder_report, send_signal, unique_instance,
};
use serde_json::Value;

/// `supervisor run --clock lockstep --duration-s D --record DIR/run.mcap --config <toml>`;
/// returns the result and the run's folder (`DIR/run`).
fn split_run(
    dir: &TempDir,
    duration_s: &str,
    recorder_toml: &str,
) -> (delta_tests::RunResult, PathBuf) {
    let cfg = config_file("split", &format!("[recorder]\n{recorder_toml}"));
    let log = dir.path("run.mcap");
    let res = record_run(
        "lockstep",
        duration_s,
        &unique_instance("split"),
        &log,
        &["--config", &cfg.path_str()],
    );
    (res, dir.path("run"))
}

fn manifest(run: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(run.join("manifest.json")).expect("a manifest"))
        .expect("JSON")
}

/// `recorder ARGS`: (exit code, stdout, stderr).
fn recorder(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(bin("recorder"))
        .args(args)
        .output()
        .expect("run recorder");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `supervisor replay LOG --json ARGS`: (exit code, JSON).
fn replay(log: &Path, args: &[&str]) -> (i32, Value) {
    let out = Command::new(bin("supervisor"))
        .arg("replay")
        .arg(log)
        .arg("--json")
        .args(args)
        .output()
        .expect("run supervisor replay");
    (
        out.status.code().unwrap_or(-1),
        serde_json::from_slice(&out.stdout).unwrap_or(Value::Null),
    )
}

fn bytes_in(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .expect("the run's folder")
        .map(|e| e.expect("entry").metadata().expect("metadata").len())
        .sum()
}

#[test]
fn when_a_lockstep_run_is_split_expect_every_cycle_once_the_summary_s_figures_and_a_bit_exact_replay()
 {
    let dir = TempDir::new("split-lockstep");
    let (res, run) = split_run(&dir, "4", "max_file_duration_s = 1.0\n");
    assert_eq!(res.code, 0, "stderr: {}", res.stderr);
    let summary = res.summary();
    let rec = &summary["recorder"]["recording"];
    assert_eq!(rec["complete"], true, "{rec}");
    let files = rec["files"].as_array().expect("files").len();
    assert!(files >= 5, "{rec}");
    let m = manifest(&run);
    assert_eq!(
        (&m["status"], &m["clean"]),
        (&Value::from("complete"), &Value::Bool(true))
    );
    assert_eq!(m["files"].as_array().map(Vec::len), Some(files));
    assert!(m["run_metadata"]["config_toml"].is_string());

    // The folder is one run: every cycle once, nothing lost at the splits.
    let rep = recorder_report(&run);
    assert_eq!(
        (&rep["complete"], &rep["partial"]),
        (&Value::Bool(true), &Value::Bool(false))
    );
    assert_eq!(rep["index_problems"], serde_json::json!([]), "{rep}");
    assert_eq!(rep["cycles"], summary["cycles"]);
    for topic in [
        "/delta/sensor",
        "/delta/torque_cmd",
        "/delta/torque",
        "/delta/controller_state",
        "/delta/supervisor_state",
    ] {
        let t = &rep["topics"][topic];
        assert_eq!(
            (&t["gaps"], &t["lost"]),
            (&Value::from(0), &Value::from(0)),
            "{topic}: {t}"
        );
    }
    // The same figures as the run's own summary, to the last bit (lockstep).
    for key in ["rmse_t_mm", "rmse_j_deg"] {
        assert_eq!(rep[key], summary[key], "{key}");
    }
    // Each file alone: complete, its indexes as Foxglove needs them.
    for f in m["files"].as_array().expect("files") {
        let name = f["name"].as_str().expect("name");
        let one = recorder_report(&run.join(name));
        assert_eq!(one["complete"], true, "{name}");
        assert_eq!(one["index_problems"], serde_json::json!([]), "{name}");
    }

    // Replay across the files' boundaries: every command bit-identical, folder or manifest.
    for log in [run.clone(), run.join("manifest.json")] {
        let (code, j) = replay(&log, &[]);
        assert_eq!(code, 0, "{j}");
        assert_eq!(j["identical"], j["cycles_compared"], "{j}");
        assert_eq!(j["cycles_compared"], summary["cycles"], "{j}");
        assert_eq!(j["partial"], false, "{j}");
    }
}

#[test]
fn when_the_recorder_of_a_split_run_is_killed_expect_recover_dir_to_repair_the_last_file() {
    let dir = TempDir::new("split-kill");
    let cfg = config_file("split-kill", "[recorder]\nmax_file_duration_s = 2.0\n");
    let cfg_s = cfg.path_str();
    let log = dir.path("run.mcap");
    let sup = Supervisor::spawn(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "120",
        "--config",
        &cfg_s,
        "--instance",
        &unique_instance("splitk"),
        "--record",
        log.to_str().expect("utf-8"),
        "--json",
    ]);
    let run = dir.path("run");
    let mut recorder_pid = None;
    assert!(eventually(Duration::from_secs(20), || {
        recorder_pid = children_of(sup.pid()).into_iter().find(|&p| is_recorder(p));
        recorder_pid.is_some()
    }));
    // A few files, the last one with some complete chunks, then a kill without warning.
    assert!(eventually(Duration::from_secs(60), || {
        std::fs::metadata(run.join("run_3.mcap")).is_ok_and(|m| m.len() > 200_000)
    }));
    send_signal(recorder_pid.expect("recorder"), libc::SIGKILL);
    let res = sup.wait_result();
    assert_eq!(
        res.code, 1,
        "a recorder death is no clean run: {}",
        res.stderr
    );

    // Read as it is: the cut last file is named, the rest read.
    let (code, out, err) = recorder(&["report", "--json", run.to_str().expect("utf-8")]);
    assert_eq!(code, 2, "{err}");
    let partial: Value = serde_json::from_str(&out).expect("the report of the rest");
    assert_eq!(partial["partial"], true);
    assert!(
        err.contains("cut short") && err.contains("recorder recover"),
        "{err}"
    );

    let (code, out, err) = recorder(&["recover", run.to_str().expect("utf-8")]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.contains("recovered") && out.contains("manifest rewritten"),
        "{out}"
    );
    let m = manifest(&run);
    assert_eq!(m["status"], "recovered", "{m}");
    assert!(
        m["files"]
            .as_array()
            .expect("files")
            .iter()
            .all(|f| f["complete"] == true),
        "{m}"
    );
    let rep = recorder_report(&run);
    assert_eq!(
        (&rep["complete"], &rep["partial"]),
        (&Value::Bool(true), &Value::Bool(false))
    );
    assert_eq!(rep["topics"]["/delta/controller_state"]["gaps"], 0, "{rep}");
    assert_eq!(rep["index_problems"], serde_json::json!([]), "{rep}");
}

#[test]
fn when_a_ring_budget_is_reached_expect_the_oldest_files_deleted_and_the_summary_to_say_so() {
    let dir = TempDir::new("split-ring");
    let (res, run) = split_run(
        &dir,
        "20",
        "max_total_size_mb = 4\non_budget = \"delete-oldest\"\nmax_file_duration_s = 1.0\n",
    );
    // The ring is what was asked for: a clean run.
    assert_eq!(res.code, 0, "stderr: {}", res.stderr);
    let rec = &res.summary()["recorder"]["recording"];
    let dropped = rec["dropped_files"].as_u64().expect("dropped_files");
    assert!(dropped > 0, "{rec}");
    assert_eq!(rec["complete"], false, "the run's start is gone: {rec}");
    assert_eq!(rec["stopped"], Value::Null, "{rec}");
    assert!(bytes_in(&run) <= 4_000_000, "{} bytes", bytes_in(&run));
    let m = manifest(&run);
    assert_eq!(
        m["dropped"].as_array().map(Vec::len),
        Some(dropped as usize)
    );
    let rep = recorder_report(&run);
    assert_eq!(rep["dropped_files"], dropped);
    assert_eq!(rep["partial"], false);
    assert_eq!(rep["topics"]["/delta/controller_state"]["gaps"], 0, "{rep}");
}

#[test]
fn when_a_stop_budget_is_reached_expect_exit_1_the_run_finished_and_the_log_said_incomplete() {
    let dir = TempDir::new("split-stop");
    let (res, run) = split_run(
        &dir,
        "20",
        "max_total_size_mb = 4\nmax_file_duration_s = 1.0\n",
    );
    // The log is incomplete: never a clean run to a script.
    assert_eq!(res.code, 1, "stderr: {}", res.stderr);
    let summary = res.summary();
    let faults: Vec<&str> = summary["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .filter_map(|f| f["reason"].as_str())
        .collect();
    assert_eq!(faults, ["recorder-failed"], "{summary}");
    // The robot's run went on (recorder.required is off by default).
    assert_eq!(summary["final_state"], "finished", "{summary}");
    let stop = &summary["recorder"]["recording"]["stopped"];
    assert_eq!(stop["kind"], "budget", "{summary}");
    assert_eq!(stop["file_complete"], true, "{stop}");
    let from = stop["from_cycle"].as_u64().expect("from_cycle");
    assert!(from > 0, "{stop}");
    assert!(bytes_in(&run) <= 4_000_000, "{} bytes", bytes_in(&run));
    let m = manifest(&run);
    assert_eq!(m["status"], "stopped", "{m}");
    let rep = recorder_report(&run);
    assert_eq!(
        (&rep["complete"], &rep["partial"]),
        (&Value::Bool(true), &Value::Bool(false))
    );
    assert!(rep["cycles"].as_u64().expect("cycles") >= from, "{rep}");
}
