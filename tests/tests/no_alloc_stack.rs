//! Allocation-free proof of the real processes: each binary installs
//! `delta_ipc::alloc_count::CountingAlloc`, arms it after start-up and reports what its loop
//! thread allocated (`loop_allocations` in the `--json` summary). A count that does not grow
//! with the number of cycles means zero allocations per cycle after start-up (the first cycle
//! may fill the allocator's small reuse pool). The supervisor's count is printed, not asserted:
//! its watch (iceoryx2 node list) and realtime WaitSet still allocate (see docs/BENCHMARKS.md).

use delta_tests::{run, unique_instance};
use serde_json::Value;

/// Largest start-up allowance: far below one allocation per cycle for runs of 1000+ cycles.
const WARM_UP_ALLOWANCE: u64 = 64;

fn allocations(clock: &str, duration: &str, tag: &str) -> Value {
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
    // Realtime on a loaded VM may latch a deadline fault (exit 1): the counts still hold.
    let ok = if clock == "lockstep" {
        sut.code == 0
    } else {
        sut.code <= 1
    };
    assert!(ok, "exit {}: stderr: {}", sut.code, sut.stderr);
    let j = sut.json.expect("one JSON object");
    println!("{clock} {duration} s final state {}", j["final_state"]);
    println!(
        "{clock} {duration} s loop_allocations: {}",
        j["loop_allocations"]
    );
    j["loop_allocations"].clone()
}

fn count(v: &Value, role: &str) -> u64 {
    v[role]
        .as_u64()
        .unwrap_or_else(|| panic!("{role}: allocations not counted in {v}"))
}

#[test]
fn when_lockstep_runs_longer_expect_only_start_up_allocations_in_controller_and_plant() {
    // A handful of allocations (1-50, seen in either process) happen once, around the first
    // cycles; one per cycle would be thousands in the 4 000-cycle run. Comparing the two
    // runs' counts with each other was noise; each stays under the start-up allowance.
    let short = allocations("lockstep", "1", "na-ls1");
    let long = allocations("lockstep", "4", "na-ls4");
    for role in ["controller", "plant"] {
        assert!(
            count(&short, role) <= WARM_UP_ALLOWANCE,
            "{role}: 1 s {short}"
        );
        assert!(
            count(&long, role) <= WARM_UP_ALLOWANCE,
            "{role} allocates per cycle: 1 s {short}, 4 s {long}"
        );
    }
    let _ = count(&long, "supervisor");
}

#[test]
fn when_realtime_runs_expect_only_start_up_allocations_in_controller_and_plant() {
    let v = allocations("realtime", "1", "na-rt");
    for role in ["controller", "plant"] {
        assert!(count(&v, role) <= WARM_UP_ALLOWANCE, "{role}: {v}");
    }
    let _ = count(&v, "supervisor");
}
