//! Allocation-free proof of the real processes: each binary installs
//! `delta_rt::alloc_count::CountingAlloc`; each loop thread (controller, plant, supervisor's
//! gate) arms it before its first cycle and reports what it allocated in the steady state,
//! from cycle `delta_rt::alloc_count::WARM_UP_CYCLES` on (`loop_allocations` in the `--json`
//! summary). The steady state must be exactly 0 in every process, in both clocks.
//!
//! A latched fault is an exceptional path that may allocate once (its message): a realtime
//! run that the loaded VM faults on its own is repeated (at most 3 attempts, each printed);
//! the test fails if no attempt ran clean.

use delta_tests::{run, unique_instance};
use serde_json::Value;

const ROLES: [&str; 3] = ["controller", "plant", "supervisor"];

/// One run's `--json` summary.
fn summary(clock: &str, duration: &str, tag: &str) -> Value {
    let sut = run(&[
        "run",
        "--clock",
        clock,
        "--duration-s",
        duration,
        "--instance",
        &unique_instance(tag),
        "--no-record",
        "--json",
    ]);
    assert!(sut.code <= 1, "exit {}: stderr: {}", sut.code, sut.stderr);
    let j = sut.json.expect("one JSON object");
    println!(
        "{clock} {duration} s: exit {}, final state {}, loop_allocations {}",
        sut.code, j["final_state"], j["loop_allocations"]
    );
    j
}

fn steady_allocations(j: &Value, role: &str) -> u64 {
    j["loop_allocations"][role]
        .as_u64()
        .unwrap_or_else(|| panic!("{role}: allocations not counted in {j}"))
}

#[test]
fn when_lockstep_runs_expect_zero_steady_state_allocations_in_every_process() {
    let j = summary("lockstep", "4", "na-ls4");
    assert_eq!(j["final_state"], "finished", "{j}");
    for role in ROLES {
        assert_eq!(steady_allocations(&j, role), 0, "{role}: {j}");
    }
}

#[test]
fn when_realtime_runs_clean_expect_zero_steady_state_allocations_in_every_process() {
    for attempt in 1..=3 {
        let j = summary("realtime", "2", &format!("na-rt{attempt}"));
        if j["final_state"] != "finished" {
            println!(
                "attempt {attempt}: the machine faulted the run ({}); again",
                j["faults"]
            );
            continue;
        }
        for role in ROLES {
            assert_eq!(steady_allocations(&j, role), 0, "{role}: {j}");
        }
        return;
    }
    panic!("no realtime run of 3 finished without a fault: nothing was checked");
}
