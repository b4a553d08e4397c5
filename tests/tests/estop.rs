//! The stack's control input (issue 13): `supervisor stop|estop --instance X` on a running
//! stack, judged on what the plant reported applying.

use std::time::Duration;

use delta_tests::{Supervisor, TempDir, children_of, eventually, run, unique_instance};
use serde_json::Value;

/// A long lockstep run of `inst`, recorded to `log`; returns once its children run.
fn start(inst: &str, log: &std::path::Path) -> Supervisor {
    let log_s = log.display().to_string();
    let sut = Supervisor::spawn(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        delta_tests::LONG_RUN_S,
        "--instance",
        inst,
        "--json",
        "--record",
        &log_s,
    ]);
    let pid = sut.pid();
    assert!(
        eventually(Duration::from_secs(20), || children_of(pid).len() >= 3),
        "the stack's children did not start"
    );
    // The loops run: the recorder has written their messages (more than its first chunks).
    assert!(
        eventually(Duration::from_secs(20), || std::fs::metadata(log)
            .is_ok_and(|m| m.len() > 200_000)),
        "nothing recorded"
    );
    sut
}

#[test]
fn when_estop_is_sent_expect_emergency_stop_latched_and_the_plant_at_safe_stop_then_zero() {
    let inst = unique_instance("estop");
    let dir = TempDir::new("estop");
    let log = dir.path("estop.mcap");
    let sut = start(&inst, &log);
    let sent = run(&["estop", "--instance", &inst]);
    assert_eq!(sent.code, 0, "{}", sent.stderr);
    let out = sut.wait();
    let j: Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    // The stop path allocates nothing after start-up, in any process.
    for role in ["controller", "plant", "supervisor"] {
        assert_eq!(
            j["loop_allocations"][role], 0,
            "{role}: {}",
            j["loop_allocations"]
        );
    }
    assert_eq!(
        out.status.code(),
        Some(1),
        "a latched e-stop is a fault: {j}"
    );
    assert_eq!(j["faults"][0]["reason"], "emergency-stop", "{j}");
    assert_eq!(j["torque_off_acknowledged"], true, "{j}");
    // Category 1 (the default): the plant applied the safe stop, then zero.
    delta_tests::assert_plant_stopped(&log, 23.0, true, "estop");
}

#[test]
fn when_stop_is_sent_expect_a_stop_without_fault_and_the_plant_at_zero() {
    let inst = unique_instance("ctl-stop");
    let dir = TempDir::new("ctl-stop");
    let log = dir.path("stop.mcap");
    let sut = start(&inst, &log);
    let sent = run(&["stop", "--instance", &inst]);
    assert_eq!(sent.code, 0, "{}", sent.stderr);
    let out = sut.wait();
    let j: Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    // The stop path allocates nothing after start-up, in any process.
    for role in ["controller", "plant", "supervisor"] {
        assert_eq!(
            j["loop_allocations"][role], 0,
            "{role}: {}",
            j["loop_allocations"]
        );
    }
    assert_eq!(out.status.code(), Some(130), "{j}");
    assert_eq!(j["faults"].as_array().map(Vec::len), Some(0), "{j}");
    delta_tests::assert_plant_stopped(&log, 23.0, true, "stop");
}

#[test]
fn when_no_stack_runs_on_the_instance_expect_exit_1_and_a_message() {
    let inst = unique_instance("nobody");
    let out = run(&["estop", "--instance", &inst]);
    assert_eq!(out.code, 1, "{}", out.stderr);
    assert!(
        out.stderr.contains("no supervisor is running"),
        "{}",
        out.stderr
    );
}

#[test]
fn when_the_instance_name_is_bad_expect_exit_2() {
    let out = run(&["stop", "--instance", "no/slash"]);
    assert_eq!(out.code, 2, "{}", out.stderr);
}
