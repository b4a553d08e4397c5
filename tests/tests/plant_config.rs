//! The configuration the plant's side of issue 13 depends on, through `supervisor run
//! --config`: a gate limit the actuators cannot apply, and durations beyond their bound or
//! whose ns do not fit a `u64` (they wrapped to small values in release builds), are refused
//! with exit 2, naming the key, before anything starts.

use delta_tests::{config_file, run, stack_processes, unique_instance};

/// Runs `supervisor run --config <text>` (lockstep) and checks the refusal names every key of
/// `must_mention`.
fn refused(tag: &str, text: &str, must_mention: &[&str]) {
    let inst = unique_instance(tag);
    let cfg = config_file(tag, text);
    let cfg_s = cfg.path_str();
    let sut = run(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "0.2",
        "--config",
        &cfg_s,
        "--instance",
        &inst,
        "--json",
    ]);
    assert_eq!(sut.code, 2, "{tag}: {}", sut.stderr);
    for key in must_mention {
        assert!(
            sut.stderr.contains(key),
            "{tag}: stderr does not name {key:?}: {}",
            sut.stderr
        );
    }
    assert!(sut.stdout.trim().is_empty(), "{tag}: {}", sut.stdout);
    assert!(stack_processes(&inst).is_empty(), "{tag}: processes left");
    println!("BAD INPUT {tag}: exit 2, {}", sut.stderr.trim());
}

#[test]
fn when_the_gate_limit_is_above_the_plants_actuator_limit_expect_exit_2_naming_both_keys() {
    refused(
        "limit-vs-actuator",
        "[plant]\nactuator_limit_nm = 20.0\n",
        &["safety.torque_limit_nm", "plant.actuator_limit_nm"],
    );
}

#[test]
fn when_a_duration_is_beyond_its_bound_or_wraps_in_ns_expect_exit_2_naming_the_key() {
    for (tag, text, key) in [
        (
            "watchdog-u32-max",
            "[plant]\nwatchdog_periods = 4294967295\n",
            "plant.watchdog_periods",
        ),
        (
            "controller-timeout-huge",
            "[safety]\ncontroller_timeout_ms = 9223372036854775807\n",
            "safety.controller_timeout_ms",
        ),
        (
            "sensor-timeout-wraps",
            // 18446744073710 ms * 1e6 = 2^64 + 448384 ns: it wrapped to 0.45 ms.
            "[safety]\nsensor_timeout_ms = 18446744073710\n",
            "safety.sensor_timeout_ms",
        ),
        (
            "deadline-wraps",
            // 18446744073709552 us * 1000 = 2^64 + 384 ns: passed the old "10 periods" check.
            "[safety]\ndeadline_us = 18446744073709552\n",
            "safety.deadline_us",
        ),
        (
            "phase-wraps",
            "[realtime]\nphase_offset_us = 18446744073709552\n",
            "realtime.phase_offset_us",
        ),
    ] {
        refused(tag, text, &[key]);
    }
}

#[test]
fn when_durations_are_at_their_bounds_expect_the_run_starts() {
    let inst = unique_instance("bounds-ok");
    let cfg = config_file(
        "bounds-ok",
        "[safety]\ncontroller_timeout_ms = 10000\nsensor_timeout_ms = 10000\n\
         [plant]\nwatchdog_periods = 10000\n",
    );
    let cfg_s = cfg.path_str();
    let sut = run(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "0.2",
        "--config",
        &cfg_s,
        "--instance",
        &inst,
        "--json",
    ]);
    assert_eq!(sut.code, 0, "{}", sut.stderr);
}
