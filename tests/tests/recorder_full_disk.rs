//! A full disk (issue 30): the run's log is written to a 4 MB tmpfs mounted by the test, which
//! fills within seconds. Asserted, in lockstep and in realtime: the recorder closes the file it
//! writes valid (its summary and indexes, everything written until the failure), the run goes
//! on to its end (`recorder.required` off, the default) and exits 1, and its summary (text and
//! JSON) says the log is incomplete, from which cycle, and why; with `recorder.required` the
//! robot is stopped safely instead. Needs root (`mount`); it never skips. Asserts on logs,
//! summaries and exit codes, never on timings.

use std::path::{Path, PathBuf};
use std::process::Command;

use delta_tests::{config_file, is_root, record_run, recorder_report, unique_instance};
use serde_json::Value;

/// A tmpfs of 4 MB mounted at a fresh directory, unmounted (and removed) on drop.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn new(tag: &str) -> Self {
        assert!(
            is_root(),
            "the full-disk tests mount a tmpfs: run them as root (they never skip)"
        );
        let dir =
            std::env::temp_dir().join(format!("delta-full-disk-{}-{tag}", std::process::id()));
        let _ = Command::new("umount").arg(&dir).status();
        std::fs::create_dir_all(&dir).expect("mount point");
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=4m", "tmpfs"])
            .arg(&dir)
            .status()
            .expect("run mount");
        assert!(
            ok.success(),
            "mount -t tmpfs -o size=4m tmpfs {}",
            dir.display()
        );
        Self(dir)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// The monitors relaxed so that a loaded 2-core VM's stalls do not end a realtime run: the
/// subject is the disk (as the recorder tests of `faults.rs`).
const RELAXED: &str = "[safety]\ndeadline_us = 5000\nmax_consecutive_misses = 100\n\
                       controller_timeout_ms = 200\n[plant]\nwatchdog_periods = 200\n";

/// A run of `duration_s` recording to `log` with the configuration `toml`.
fn run(clock: &str, duration_s: &str, log: &Path, toml: &str) -> delta_tests::RunResult {
    let cfg = config_file("full-disk", toml);
    record_run(
        clock,
        duration_s,
        &unique_instance("disk"),
        log,
        &["--config", &cfg.path_str()],
    )
}

/// What every full disk must give: exit 1, a `recorder-failed` entry, the recording's stop
/// (a write error, no space, from a cycle), the file closed valid; returns the stop.
fn assert_said_incomplete(res: &delta_tests::RunResult) -> Value {
    assert_eq!(
        res.code, 1,
        "an incomplete log is no clean run: {}",
        res.stderr
    );
    let s = res.summary();
    let faults: Vec<&str> = s["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .filter_map(|f| f["reason"].as_str())
        .collect();
    assert!(faults.contains(&"recorder-failed"), "{s}");
    let rec = &s["recorder"]["recording"];
    assert_eq!(rec["complete"], false, "{rec}");
    let stop = rec["stopped"].clone();
    assert_eq!(stop["kind"], "write-error", "{rec}");
    let reason = stop["reason"].as_str().expect("reason");
    assert!(reason.contains("No space left on device"), "{reason}");
    assert!(stop["from_cycle"].as_u64().is_some_and(|c| c > 0), "{stop}");
    assert!(stop["from_log_time_ns"].as_u64().is_some(), "{stop}");
    assert_eq!(
        stop["file_complete"], true,
        "the file is closed valid: {stop}"
    );
    // And in the text a person reads.
    assert!(
        res.stderr.contains("INCOMPLETE from cycle"),
        "{}",
        res.stderr
    );
    stop
}

#[test]
fn when_the_disk_fills_in_lockstep_expect_the_run_to_go_on_and_the_log_closed_valid_and_said_incomplete()
 {
    let disk = SmallDisk::new("lockstep");
    let log = disk.path("run.mcap");
    let res = run("lockstep", "20", &log, "");
    let stop = assert_said_incomplete(&res);
    let s = res.summary();
    assert_eq!(s["final_state"], "finished", "the run went on: {s}");
    // The file: complete, Foxglove's indexes in order, every cycle up to the stop.
    let rep = recorder_report(&log);
    assert_eq!(rep["complete"], true, "{rep}");
    assert_eq!(rep["index_problems"], serde_json::json!([]), "{rep}");
    assert_eq!(rep["topics"]["/delta/controller_state"]["gaps"], 0, "{rep}");
    let from = stop["from_cycle"].as_u64().expect("from_cycle");
    assert!(
        rep["cycles"].as_u64().expect("cycles") >= from,
        "{rep} {stop}"
    );
    // The reserve is given back.
    assert!(!disk.path("run.mcap.reserve").exists());
}

#[test]
fn when_the_disk_fills_in_realtime_during_a_split_run_expect_every_file_closed_valid_and_said_incomplete()
 {
    for attempt in 1..=3 {
        let disk = SmallDisk::new("realtime");
        let log = disk.path("run.mcap");
        let res = run(
            "realtime",
            "20",
            &log,
            &format!("{RELAXED}[recorder]\nmax_file_duration_s = 2.0\n"),
        );
        if delta_tests::is_timing_fault(delta_tests::first_fault(res.summary())) {
            // The host stopped the run before the disk filled (the stack counted it): again.
            let why = delta_tests::machine_disturbed(res.summary(), "the run faulted first");
            println!("attempt {attempt}: {why}; again");
            continue;
        }
        let stop = assert_said_incomplete(&res);
        let run_dir = disk.path("run");
        let m: Value = serde_json::from_slice(
            &std::fs::read(run_dir.join("manifest.json")).expect("manifest"),
        )
        .expect("JSON");
        assert_eq!(
            (&m["status"], &m["clean"]),
            (&Value::from("stopped"), &Value::Bool(false)),
            "{m}"
        );
        assert_eq!(m["stopped"]["from_cycle"], stop["from_cycle"], "{m}");
        assert!(
            m["files"]
                .as_array()
                .expect("files")
                .iter()
                .all(|f| f["complete"] == true),
            "{m}"
        );
        // The folder reads as one run, whole up to the stop.
        let rep = recorder_report(&run_dir);
        assert_eq!(
            (&rep["complete"], &rep["partial"]),
            (&Value::Bool(true), &Value::Bool(false)),
            "{rep}"
        );
        assert_eq!(rep["index_problems"], serde_json::json!([]), "{rep}");
        return;
    }
    panic!("no realtime run of 3 reached the full disk before a timing fault: nothing checked");
}

#[test]
fn when_a_required_recorder_meets_a_full_disk_expect_recorder_dead_and_the_safe_stop() {
    let disk = SmallDisk::new("required");
    let log = disk.path("run.mcap");
    let res = run("lockstep", "20", &log, "[recorder]\nrequired = true\n");
    assert_eq!(res.code, 1, "{}", res.stderr);
    let s = res.summary();
    assert_eq!(s["faults"][0]["reason"], "recorder-dead", "{s}");
    assert_ne!(s["final_state"], "finished", "{s}");
    let rep = recorder_report(&log);
    assert_eq!(rep["complete"], true, "{rep}");
    assert_eq!(rep["index_problems"], serde_json::json!([]), "{rep}");
}
