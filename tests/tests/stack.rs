//! Multi-process tests: the real binaries, unique instance names, results and exit codes
//! (never timings).

use std::time::Duration;

use delta_tests::{alive, children_of, eventually, run, spawn_long_lockstep, unique_instance};
use serde_json::Value;

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

fn lockstep(instance: &str, controller: &str, duration: &str) -> delta_tests::RunResult {
    run(&[
        "run",
        "--clock",
        "lockstep",
        "--controller",
        controller,
        "--duration-s",
        duration,
        "--instance",
        instance,
        "--json",
    ])
}

#[test]
fn when_lockstep_run_ends_expect_every_cycle_completed_and_bounded_tracking() {
    let sut = lockstep(&unique_instance("ls"), "aff-st-smc", "1");
    assert_eq!(sut.code, 0, "stderr: {}", sut.stderr);
    let j = sut.json.expect("one JSON object");
    delta_tests::assert_every_cycle_completed(&j, 1000);
    assert_eq!(j["deadline_misses"], 0);
    assert_eq!(j["final_state"], "finished");
    assert!(num(&j, "rmse_t_mm") < 1.0, "{j}");
    assert!(num(&j, "max_abs_torque_nm") <= 23.0);
    for key in [
        "controller",
        "scenario",
        "clock",
        "rmse_j_deg",
        "saturated_cycles",
        "faults",
        "theta_hat_final",
        "wall_s",
        "wake_latency_us",
        "loop_latency_us",
    ] {
        assert!(j.get(key).is_some(), "{key} missing");
    }
}

#[test]
fn when_lockstep_runs_twice_expect_identical_results_bit_for_bit() {
    let a = lockstep(&unique_instance("det-a"), "aff-st-smc", "1");
    let b = lockstep(&unique_instance("det-b"), "aff-st-smc", "1");
    assert_eq!(a.code, 0, "{}", a.stderr);
    assert_eq!(b.code, 0, "{}", b.stderr);
    let (a, b) = (a.json.unwrap(), b.json.unwrap());
    for key in [
        "cycles",
        "cycles_completed",
        "rmse_t_mm",
        "rmse_j_deg",
        "max_abs_torque_nm",
        "saturated_cycles",
        "theta_hat_final",
        "final_state",
    ] {
        assert_eq!(a[key], b[key], "{key} differs");
    }
}

#[test]
fn when_lockstep_run_is_compared_with_simulate_expect_the_same_figures() {
    let sut = lockstep(&unique_instance("sim"), "ff-st-smc", "1");
    assert_eq!(sut.code, 0, "{}", sut.stderr);
    let j = sut.json.unwrap();
    let mut cfg = delta_core::config::StackConfig::default();
    cfg.run.controller = delta_core::config::ControllerKind::FfStSmc;
    cfg.run.duration_s = 1.0;
    let sim = delta_core::sim::simulate(&cfg).expect("simulate");
    assert_eq!(num(&j, "rmse_t_mm").to_bits(), sim.rmse_t_mm.to_bits());
    assert_eq!(num(&j, "rmse_j_deg").to_bits(), sim.rmse_j_deg.to_bits());
    assert_eq!(
        num(&j, "max_abs_torque_nm").to_bits(),
        sim.max_abs_torque_nm.to_bits()
    );
}

#[test]
fn when_two_instances_run_side_by_side_expect_no_cross_talk() {
    let i1 = unique_instance("side-a");
    let i2 = unique_instance("side-b");
    let t1 = std::thread::spawn(move || lockstep(&i1, "st-smc", "1"));
    let t2 = std::thread::spawn(move || lockstep(&i2, "aff-st-smc", "1"));
    let (a, b) = (t1.join().unwrap(), t2.join().unwrap());
    assert_eq!(a.code, 0, "{}", a.stderr);
    assert_eq!(b.code, 0, "{}", b.stderr);
    let (a, b) = (a.json.unwrap(), b.json.unwrap());
    delta_tests::assert_every_cycle_completed(&a, 1000);
    delta_tests::assert_every_cycle_completed(&b, 1000);
    assert_eq!(a["drops"]["torque_cmd"], 0);
    assert_eq!(b["drops"]["torque_cmd"], 0);
    // Each equals a run of its own controller alone.
    let alone = lockstep(&unique_instance("alone"), "st-smc", "1")
        .json
        .unwrap();
    assert_eq!(a["rmse_t_mm"], alone["rmse_t_mm"]);
    assert_ne!(a["rmse_t_mm"], b["rmse_t_mm"]);
}

#[test]
fn when_realtime_run_ends_expect_every_cycle_accounted_for_and_limit_kept() {
    let sut = run(&[
        "run",
        "--duration-s",
        "2",
        "--instance",
        &unique_instance("rt"),
        "--json",
    ]);
    let j = sut
        .json
        .unwrap_or_else(|| panic!("no JSON; stderr: {}", sut.stderr));
    let cycles = j["cycles"].as_u64().unwrap();
    let done = j["cycles_completed"].as_u64().unwrap();
    let late = j["cycles_late"].as_u64().unwrap();
    let missed = j["cycles_missed"].as_u64().unwrap();
    assert_eq!(delta_tests::task_cycles(&j), 2000, "{j}");
    assert_eq!(done + late + missed, cycles, "{j}");
    assert_eq!(j["deadline_misses"].as_u64().unwrap(), late + missed);
    assert!(num(&j, "max_abs_torque_nm") <= 23.0);
    // A clean run exits 0; a run that hit the consecutive-miss fault exits non-zero and
    // says so: both are honest outcomes on a shared VM.
    if j["faults"].as_array().unwrap().is_empty() {
        assert_eq!(sut.code, 0, "{}", sut.stderr);
    } else {
        assert_ne!(sut.code, 0);
    }
}

#[test]
fn when_sigint_arrives_expect_stack_stopped_and_no_process_left() {
    // Lockstep with a long duration: still running when the signal comes, whatever the
    // machine's speed (a realtime run could end on a fault first).
    let inst = unique_instance("int");
    let sut = spawn_long_lockstep(&inst);
    let pid = sut.pid();
    let kids = children_of(pid);
    // The loops run: the plant's samples come (read live, drained all along so the lockstep
    // plant never waits for the tap, which stays until the stack has exited).
    let mut cfg = delta_core::config::StackConfig::default();
    cfg.run.instance = inst.clone();
    cfg.run.clock = delta_core::config::ClockMode::Lockstep;
    let tap = delta_tests::tap::Tap::start(&cfg, Duration::from_secs(20));
    assert!(
        tap.wait_for_samples(Duration::from_secs(20)),
        "the loops never ran"
    );
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGINT);
    }
    let out = sut.wait();
    drop(tap);
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    // Category 1 and not a fault: the safe stop, then torque off that the plant acknowledged.
    assert_eq!(j["faults"].as_array().map(Vec::len), Some(0), "{j}");
    assert_eq!(j["torque_off_acknowledged"], true, "{j}");
    assert_eq!(j["plant_applied"]["mode"], "off", "{j}");
    assert_eq!(
        j["plant_applied"]["tau_nm"],
        serde_json::json!([0.0, 0.0, 0.0]),
        "{j}"
    );
    for k in kids {
        assert!(
            eventually(Duration::from_secs(5), || !alive(k)),
            "child {k} left"
        );
    }
}

#[test]
fn when_cli_value_is_bad_expect_exit_2_and_nothing_started() {
    let sut = run(&[
        "run",
        "--duration-s",
        "-3",
        "--instance",
        &unique_instance("bad"),
    ]);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    let sut = run(&["run", "--controller", "pid"]);
    assert_eq!(sut.code, 2);
    let sut = run(&["run", "--instance", "a/b"]);
    assert_eq!(sut.code, 2);
}

#[test]
fn when_compare_runs_expect_figures_equal_to_simulate() {
    let inst = unique_instance("cmp");
    let sut = run(&[
        "compare",
        "--scenario",
        "nominal",
        "--duration-s",
        "0.5",
        "--instance",
        &inst,
        "--json",
    ]);
    assert_eq!(sut.code, 0, "{} {}", sut.stdout, sut.stderr);
    let j = sut.json.unwrap();
    assert_eq!(j["scenario"], "nominal");
    assert_eq!(j["rows"].as_array().unwrap().len(), 3);
    assert_eq!(j["all_match_sim"], true);
    for r in j["rows"].as_array().unwrap() {
        assert!(r["rmse_t_mm"].as_f64().is_some());
        assert!(r["max_abs_torque_nm"].as_f64().is_some());
    }
}

#[test]
fn when_sigint_arrives_in_a_recorded_run_expect_the_plant_at_safe_stop_then_zero() {
    let inst = unique_instance("int-rec");
    let dir = delta_tests::TempDir::new("int-rec");
    let log = dir.path("stop.mcap");
    let log_s = log.display().to_string();
    let sut = delta_tests::Supervisor::spawn(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        delta_tests::LONG_RUN_S,
        "--instance",
        &inst,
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
        eventually(Duration::from_secs(20), || std::fs::metadata(&log)
            .is_ok_and(|m| m.len() > 200_000)),
        "nothing recorded"
    );
    delta_tests::send_signal(pid, libc::SIGINT);
    let out = sut.wait();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    assert_eq!(j["faults"].as_array().map(Vec::len), Some(0), "{j}");
    // The stop path (the park request, the safe stop, torque off) allocates nothing after
    // start-up, in any process (issue 31: the park notifier connected lazily, and allocated).
    for role in ["controller", "plant", "supervisor"] {
        assert_eq!(
            j["loop_allocations"][role], 0,
            "{role}: {}",
            j["loop_allocations"]
        );
    }
    // What the plant applied: the safe stop (gravity plus damping), then zero, never above
    // the limit; and the gate's messages in that order.
    let first_off = delta_tests::assert_plant_stopped(&log, 23.0, true, "sigint");
    let off_seq = j["plant_applied"]["seq"].as_u64().unwrap();
    assert!(first_off <= off_seq, "{first_off} {j}");
}

#[test]
fn when_a_second_sigint_comes_during_the_safe_stop_expect_torque_off_at_once_and_said() {
    // Realtime (the safe stop lasts 500 ms of wall time), the timing monitors relaxed so
    // that the loaded machine does not fault first; a 2 s safe stop leaves room for the
    // second signal.
    let config = "[run]\nduration_s = 60.0\n[safety]\ndeadline_us = 5000\n\
                  max_consecutive_misses = 100\ncontroller_timeout_ms = 200\n\
                  sensor_timeout_ms = 200\n\
                  [safety.safe_stop]\nkind = \"gravity-damping\"\nduration_ms = 2000\n\
                  damping_nms_per_rad = 0.5\n[plant]\nwatchdog_periods = 200\n";
    let inst = unique_instance("int2");
    let (sut, _cfg) = delta_tests::spawn_with_config(&inst, config, &["--clock", "realtime"]);
    let pid = sut.pid();
    // The loops run (0.2 s after T0, the plant's --t0-ns), then the first Ctrl-C; the second
    // once the gate has begun the stop it asked for (its state: the park accepted, or the
    // safe stop), read on supervisor_state.
    let t0 = delta_tests::plant_t0_ns(pid, Duration::from_secs(20)).expect("the plant's T0");
    while delta_tests::monotonic_ns() < t0 + 200_000_000 {
        std::thread::sleep(Duration::from_millis(2));
    }
    delta_tests::send_signal(pid, libc::SIGINT);
    let mut cfg = delta_core::config::StackConfig::default();
    cfg.run.instance = inst.clone();
    let stopping = delta_tests::wait_for_supervisor_state(&cfg, Duration::from_secs(20), |s| {
        s.run_phase == delta_core::phases::RunPhase::Park.code()
            || s.state == delta_ipc::SupervisorMode::SafeStop as u32
    });
    assert!(stopping, "the first Ctrl-C began no stop");
    delta_tests::send_signal(pid, libc::SIGINT);
    let r = sut.wait_result();
    let j = r.summary();
    assert_eq!(r.code, 130, "{}", r.stderr);
    assert_eq!(j["faults"].as_array().map(Vec::len), Some(0), "{j}");
    assert!(
        r.stderr
            .contains("a second Ctrl-C turned the torque off at once"),
        "{}",
        r.stderr
    );
    assert_eq!(j["plant_applied"]["mode"], "off", "{j}");
    assert_eq!(j["torque_off_acknowledged"], true, "{j}");
}
