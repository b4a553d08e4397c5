//! `supervisor bench-ipc`, `bench-lockstep` and `bench-jitter` at tiny sizes: the structure of
//! their JSON output, the consistency of their counts and their exit codes, never their
//! timings (measured figures are printed).

use delta_tests::{run, unique_instance};
use serde_json::Value;

fn finite(v: &Value, path: &str) -> f64 {
    let mut cur = v;
    for key in path.split('.') {
        cur = &cur[key];
    }
    let x = cur
        .as_f64()
        .unwrap_or_else(|| panic!("{path} missing or not a number in {v}"));
    assert!(x.is_finite(), "{path} = {x} is not finite");
    x
}

#[test]
fn when_bench_ipc_runs_small_expect_four_modes_with_every_sample_and_ratios() {
    let sut = run(&["bench-ipc", "--samples", "2000", "--blocks", "4", "--json"]);
    assert_eq!(sut.code, 0, "stderr: {}", sut.stderr);
    let j = sut.json.expect("one JSON object on stdout");
    assert_eq!(j["samples_per_mode"], 2000);
    assert_eq!(j["blocks"], 4);
    assert_eq!(j["mismatched_replies"], 0);
    assert_eq!(j["payload_bytes"]["raw"], 64);
    for mode in ["raw_busy", "raw_event", "stack_busy", "stack_event"] {
        let m = &j["one_way_us"][mode];
        assert_eq!(m["samples"], 2000, "{mode}: {m}");
        let mut last = 0.0;
        for q in ["min_us", "p50_us", "p99_us", "p999_us", "max_us"] {
            let x = finite(m, q);
            assert!(
                x >= last,
                "{mode}.{q} = {x} below the previous percentile {last}"
            );
            last = x;
        }
        println!("{mode}: {m}");
    }
    for wake in ["busy", "event"] {
        for q in ["p50", "p99", "p999"] {
            let r = finite(&j["ratio_stack_over_raw"][wake], q);
            assert!(r > 0.0, "{wake}.{q} = {r}");
        }
    }
    assert!(j["target_met"].is_boolean());
    assert!(j["rt_ping"].is_string() && j["rt_pong"].is_string());
    assert!(j["rt_warnings"].is_array());
}

#[test]
fn when_bench_ipc_gets_bad_arguments_expect_exit_2_and_a_message() {
    for args in [
        &["bench-ipc", "--samples", "0"][..],
        &["bench-ipc", "--samples", "ten"][..],
        &["bench-ipc", "--samples", "3", "--blocks", "4"][..],
        &["bench-ipc", "--priority", "0"][..],
    ] {
        let sut = run(args);
        assert_eq!(sut.code, 2, "{args:?}: {}", sut.stderr);
        assert!(!sut.stderr.trim().is_empty(), "{args:?}: no message");
        assert!(sut.stdout.trim().is_empty(), "{args:?}: {}", sut.stdout);
    }
}

#[test]
fn when_bench_lockstep_runs_small_expect_one_run_and_finite_speeds() {
    let instance = unique_instance("bls");
    let sut = run(&[
        "bench-lockstep",
        "--duration-s",
        "0.5",
        "--repeats",
        "1",
        "--instance",
        &instance,
        "--json",
    ]);
    assert_eq!(sut.code, 0, "stderr: {}", sut.stderr);
    let j = sut.json.expect("one JSON object on stdout");
    assert_eq!(j["repeats"], 1);
    let runs = j["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0]["cycles"], 500);
    assert!(
        runs[0]["instance"]
            .as_str()
            .is_some_and(|s| s.starts_with(&instance)),
        "{}",
        runs[0]
    );
    for key in [
        "loop_wall_s",
        "end_to_end_wall_s",
        "loop_speed_x",
        "end_to_end_speed_x",
    ] {
        assert!(finite(&runs[0], key) > 0.0, "{key}");
    }
    for fig in ["loop_speed_x", "end_to_end_speed_x", "sim_speed_x"] {
        let (min, med, max) = (
            finite(&j, &format!("{fig}.min")),
            finite(&j, &format!("{fig}.median")),
            finite(&j, &format!("{fig}.max")),
        );
        assert!(0.0 < min && min <= med && med <= max, "{fig}: {}", j[fig]);
    }
    finite(&j, "fraction_of_ceiling");
    assert!(j["target_met"].is_boolean());
    println!(
        "lockstep loop {}x, end to end {}x, in-process {}x",
        j["loop_speed_x"]["median"], j["end_to_end_speed_x"]["median"], j["sim_speed_x"]["median"]
    );
}

#[test]
fn when_bench_lockstep_gets_bad_arguments_expect_exit_2() {
    for args in [
        &["bench-lockstep", "--repeats", "0"][..],
        &["bench-lockstep", "--duration-s", "nan"][..],
        &["bench-lockstep", "--instance", "bad name"][..],
    ] {
        let sut = run(args);
        assert_eq!(sut.code, 2, "{args:?}: {}", sut.stderr);
        assert!(sut.stdout.trim().is_empty(), "{args:?}: {}", sut.stdout);
    }
}

#[test]
fn when_bench_jitter_runs_blocks_with_baseline_expect_interleaved_pairs_and_consistent_miss_rates()
{
    let inst = unique_instance("bench-jitter");
    let sut = run(&[
        "bench-jitter",
        "--baseline",
        "--blocks",
        "2",
        "--duration-s",
        "1",
        "--instance",
        &inst,
        "--json",
    ]);
    let j = sut.json.expect("one JSON object on stdout");
    let blocks = j["blocks"].as_array().expect("blocks");
    assert_eq!(blocks.len(), 2, "{j}");
    // A run the machine made fault (20 deadline misses in a row) exits 1 and says why.
    let faulted = blocks
        .iter()
        .filter(|b| !b["run"]["faults"].as_array().expect("faults").is_empty())
        .count() as u64;
    assert_eq!(sut.code, i32::from(faulted > 0), "stderr: {}", sut.stderr);
    let (mut late_missed, mut reached) = (0, 0);
    for b in blocks {
        // Each block: the pair of bare loops (controller's and plant's cores) for 0.5 s.
        let bare = &b["bare"];
        assert_eq!(bare["periods"], 500, "{bare}");
        assert_eq!(bare["deadline_us"], 500.0);
        let over = bare["over_deadline"].as_u64().expect("over_deadline");
        assert!(over <= 500);
        for side in ["controller", "plant"] {
            let l = &bare[side];
            let woken = l["latency"]["samples"].as_u64().expect("samples");
            assert_eq!(
                woken + l["missed_periods"].as_u64().expect("missed"),
                500,
                "{l}"
            );
        }
        assert_eq!(bare["controller"]["config"]["core"], 1);
        assert_eq!(bare["plant"]["config"]["core"], 0);
        let run = &b["run"];
        assert_eq!(run["cycles"], 500);
        let ended = run["late_by_stage"]["run_ended"]
            .as_u64()
            .expect("run_ended");
        late_missed +=
            run["cycles_late"].as_u64().unwrap() + run["cycles_missed"].as_u64().unwrap() - ended;
        reached += 500 - ended;
    }
    let m = &j["misses"];
    assert_eq!(m["bare_periods"], 1000);
    assert_eq!(m["stack_cycles"], reached);
    assert_eq!(m["stack_late_missed"], late_missed);
    assert_eq!(m["stack_runs_faulted"], faulted);
    // Every late or missed cycle reached is attributed to one stage.
    let by_stage: u64 = m["late_by_stage"]
        .as_object()
        .expect("late_by_stage")
        .iter()
        .filter(|(k, _)| k.as_str() != "run_ended")
        .map(|(_, v)| v.as_u64().unwrap())
        .sum();
    assert_eq!(by_stage, late_missed, "{m}");
    assert_eq!(m["clean_blocks"], 2 - faulted);
    for (stack, bare, ratio) in [
        ("stack_per_min", "bare_per_min", "ratio_all"),
        ("stack_per_min_clean", "bare_per_min_clean", "ratio"),
    ] {
        let (stack, bare) = (finite(m, stack), finite(m, bare));
        match m[ratio].as_f64() {
            None => assert_eq!(
                bare, 0.0,
                "{ratio}: none only when the bare loops had none: {m}"
            ),
            Some(r) => assert!((r - stack / bare).abs() <= 1e-9 * r.abs().max(1.0), "{m}"),
        }
    }
    assert!(j["baseline_plain"]["latency"]["samples"].as_u64().is_some());
    println!("MISS RATE: {m}");
}
