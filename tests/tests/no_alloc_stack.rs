//! Allocation-free proof of the real processes: each binary installs
//! `delta_rt::alloc_count::CountingAlloc`; each loop thread (controller, plant, supervisor's
//! gate) arms it before its first cycle and reports what it allocated in the steady state,
//! from cycle `delta_rt::alloc_count::WARM_UP_CYCLES` on (`loop_allocations` in the `--json`
//! summary). The steady state must be exactly 0 in every process, in both clocks.
//!
//! A latched fault is an exceptional path that may allocate once (its message): the realtime
//! run relaxes the monitors not under test, a run that the loaded VM still faults on its own
//! (a timing fault, the disturbance counted by the stack) is repeated (at most 3 attempts,
//! each printed), any other fault fails the test, and so does no attempt run clean.
//!
//! The runs have `DELTA_ALLOC_TRACE=1`: an allocation counted in the steady state prints its
//! backtrace to stderr, and a failing test shows it (where, not only how many).

use delta_tests::{RunResult, Supervisor, unique_instance};
use serde_json::Value;

const ROLES: [&str; 3] = ["controller", "plant", "supervisor"];

/// The monitors not under test relaxed for the realtime run (deadline 5 ms, 100 misses in a
/// row, 200 ms of either peer's silence, the plant's watchdog 200 periods): the subject is
/// the loops' allocations, and a fault (which may allocate its message) on a stall of this
/// shared VM's host would leave nothing to check.
const RELAXED: &str = "[safety]\ndeadline_us = 5000\nmax_consecutive_misses = 100\n\
                       controller_timeout_ms = 200\nsensor_timeout_ms = 200\n\
                       [plant]\nwatchdog_periods = 200\n";

/// One run's `--json` summary (with the configuration file `config`, if given).
fn summary(clock: &str, duration: &str, tag: &str, config: Option<&str>) -> (Value, RunResult) {
    let mut args = vec![
        "run",
        "--clock",
        clock,
        "--duration-s",
        duration,
        "--no-record",
        "--json",
    ];
    let inst = unique_instance(tag);
    args.extend(["--instance", &inst]);
    if let Some(c) = config {
        args.extend(["--config", c]);
    }
    let sut = Supervisor::spawn_with_env(&args, TRACE).wait_result();
    assert!(sut.code <= 1, "exit {}: stderr: {}", sut.code, sut.stderr);
    let j = sut.json.clone().expect("one JSON object");
    println!(
        "{clock} {duration} s: exit {}, final state {}, loop_allocations {}",
        sut.code, j["final_state"], j["loop_allocations"]
    );
    (j, sut)
}

/// Each steady-state allocation's backtrace on the processes' stderr.
const TRACE: &[(&str, &str)] = &[("DELTA_ALLOC_TRACE", "1")];

fn steady_allocations(j: &Value, role: &str) -> u64 {
    j["loop_allocations"][role]
        .as_u64()
        .unwrap_or_else(|| panic!("{role}: allocations not counted in {j}"))
}

/// Every process of the run allocated nothing in its steady state; else the failure shows
/// the summary and the first backtraces the processes printed.
fn assert_no_steady_allocations(j: &Value, sut: &RunResult) {
    for role in ROLES {
        let n = steady_allocations(j, role);
        if n != 0 {
            let traces = sut
                .stderr
                .find("counted allocation")
                .map_or("(no backtrace printed)", |i| &sut.stderr[i..]);
            let end = traces
                .char_indices()
                .nth(12_000)
                .map_or(traces.len(), |(i, _)| i);
            panic!(
                "{role}: {n} allocations in the steady state\n{j}\n{}",
                &traces[..end]
            );
        }
    }
}

#[test]
fn when_lockstep_runs_expect_zero_steady_state_allocations_in_every_process() {
    let (j, sut) = summary("lockstep", "4", "na-ls4", None);
    assert_eq!(j["final_state"], "finished", "{j}");
    assert_no_steady_allocations(&j, &sut);
}

#[test]
fn when_realtime_runs_clean_expect_zero_steady_state_allocations_in_every_process() {
    let cfg = delta_tests::config_file("na-rt", RELAXED);
    let cfg_s = cfg.path_str();
    for attempt in 1..=3 {
        let (j, sut) = summary("realtime", "2", &format!("na-rt{attempt}"), Some(&cfg_s));
        if j["final_state"] != "finished" {
            // Only the machine's fault (a timing fault the stack counted) is run again.
            let why = delta_tests::machine_disturbed(&j, "the run faulted");
            println!("attempt {attempt}: {why}; again");
            continue;
        }
        assert_no_steady_allocations(&j, &sut);
        return;
    }
    panic!("no realtime run of 3 finished without a fault: nothing was checked");
}

#[test]
fn when_a_realtime_run_is_stopped_by_sigint_expect_zero_allocations_on_the_stop_path() {
    // Ctrl-C in the task: the gate sends the park request, the controller parks, the safe
    // stop, torque off. Each on its first use after start-up (issue 31: the park notifier
    // connected lazily, and allocated 9-10 times in the gate; on CI a loaded machine let the
    // gate connect it before the controller's park listener existed: 15).
    for attempt in 1..=3 {
        let inst = unique_instance(&format!("na-int{attempt}"));
        let cfg = delta_tests::config_file(&inst, &format!("[run]\nduration_s = 60.0\n{RELAXED}"));
        let cfg_s = cfg.path_str();
        let args = [
            "run",
            "--config",
            &cfg_s,
            "--instance",
            &inst,
            "--json",
            "--clock",
            "realtime",
            "--no-record",
        ];
        let sut = Supervisor::spawn_with_env(&args, TRACE);
        let pid = sut.pid();
        let t0 = delta_tests::plant_t0_ns(pid, std::time::Duration::from_secs(20))
            .expect("the plant's T0");
        // Past the warm-up (100 cycles) and the hold: 1.5 s of the run.
        while delta_tests::monotonic_ns() < t0 + 1_500_000_000 {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        delta_tests::send_signal(pid, libc::SIGINT);
        let out = sut.wait_result();
        let j = out.summary().clone();
        if j["faults"].as_array().is_some_and(|f| !f.is_empty()) {
            let why = delta_tests::machine_disturbed(&j, "the run faulted before the stop");
            println!("attempt {attempt}: {why}; again");
            continue;
        }
        assert_eq!(out.code, 130, "{j}");
        assert_no_steady_allocations(&j, &out);
        return;
    }
    panic!("no realtime run of 3 reached the stop without a fault: nothing was checked");
}
