//! Bad input: each case gives a clear error on stderr and a non-zero exit before anything
//! moves, and leaves nothing running.

use std::time::Duration;

use delta_tests::{
    alive, config_file, eventually, run, spawn_long_lockstep, stack_processes, unique_instance,
};

/// Runs `supervisor run --config <text> --instance I` and checks the refusal.
fn refused_config(tag: &str, text: &str, must_mention: &str) {
    let inst = unique_instance(tag);
    let cfg = config_file(tag, text);
    let cfg_s = cfg.path_str();
    let sut = run(&[
        "run",
        "--clock",
        "lockstep",
        "--config",
        &cfg_s,
        "--instance",
        &inst,
        "--json",
    ]);
    drop(cfg);
    assert_eq!(sut.code, 2, "{tag}: {}", sut.stderr);
    assert!(
        sut.stderr.contains(must_mention),
        "{tag}: stderr does not name {must_mention:?}: {}",
        sut.stderr
    );
    assert!(sut.stdout.trim().is_empty(), "{tag}: {}", sut.stdout);
    assert!(stack_processes(&inst).is_empty(), "{tag}: processes left");
    println!("BAD INPUT {tag}: exit 2, {}", sut.stderr.trim());
}

#[test]
fn when_config_has_an_unknown_key_expect_exit_2_naming_it() {
    refused_config("unknown", "[run]\nspeed_factor = 3\n", "speed_factor");
    refused_config("unknown-section", "[turbo]\non = true\n", "turbo");
}

#[test]
fn when_config_value_has_the_wrong_type_expect_exit_2_naming_it() {
    refused_config("type", "[run]\nduration_s = \"long\"\n", "duration_s");
}

#[test]
fn when_torque_limit_is_above_the_actuator_expect_exit_2_naming_it() {
    refused_config(
        "limit",
        "[safety]\ntorque_limit_nm = 50.0\n",
        "torque_limit_nm",
    );
}

#[test]
fn when_period_is_negative_or_zero_expect_exit_2_naming_it() {
    refused_config("period-neg", "[run]\nperiod_ns = -1000000\n", "period_ns");
    refused_config("period-zero", "[run]\nperiod_ns = 0\n", "period_ns");
}

#[test]
fn when_config_file_is_missing_expect_exit_2() {
    let sut = run(&["run", "--config", "/nonexistent/delta.toml"]);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    assert!(
        sut.stderr.contains("/nonexistent/delta.toml"),
        "{}",
        sut.stderr
    );
}

#[test]
fn when_cli_values_are_bad_expect_exit_2_and_a_message() {
    for (tag, args, mention) in [
        ("dur-neg", vec!["--duration-s=-3"], "duration_s"),
        ("dur-neg-sep", vec!["--duration-s", "-3"], "-3"),
        ("dur-nan", vec!["--duration-s", "nan"], "duration_s"),
        ("dur-text", vec!["--duration-s", "ten"], "--duration-s"),
        ("clock", vec!["--clock", "sundial"], "--clock"),
        ("ctl", vec!["--controller", "pid"], "--controller"),
        ("flag", vec!["--turbo"], "--turbo"),
        ("inst", vec!["--instance", "a/b"], "instance"),
    ] {
        let mut a = vec!["run"];
        a.extend(args.iter().copied());
        let sut = run(&a);
        assert_eq!(sut.code, 2, "{tag}: {}", sut.stderr);
        assert!(sut.stderr.contains(mention), "{tag}: {}", sut.stderr);
        println!(
            "BAD CLI {tag}: exit 2, {}",
            sut.stderr.lines().next().unwrap_or("")
        );
    }
}

#[test]
fn when_a_second_stack_uses_a_running_instance_expect_exit_2_and_first_unharmed() {
    let inst = unique_instance("dup");
    let first = spawn_long_lockstep(&inst);
    let pid = first.pid();
    // The loops run: the plant's samples come (a tap drains them, so the lockstep plant never
    // waits for it; it stays until the stack has exited).
    let mut cfg = delta_core::config::StackConfig::default();
    cfg.run.instance = inst.clone();
    cfg.run.clock = delta_core::config::ClockMode::Lockstep;
    let tap = delta_tests::tap::Tap::start(&cfg, Duration::from_secs(20));
    assert!(
        tap.wait_for_samples(Duration::from_secs(20)),
        "the loops never ran"
    );
    let before: Vec<u32> = stack_processes(&inst);

    let second = run(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "1",
        "--instance",
        &inst,
        "--json",
    ]);
    assert_eq!(second.code, 2, "{}", second.stderr);
    assert!(second.stderr.contains("in use"), "{}", second.stderr);
    println!(
        "BAD INPUT second stack: exit 2, {}",
        second
            .stderr
            .lines()
            .find(|l| l.contains("in use"))
            .unwrap_or("")
    );
    // Nothing new started, the first still runs.
    assert!(alive(pid));
    let after = stack_processes(&inst);
    assert_eq!(before.len(), after.len(), "{before:?} vs {after:?}");

    delta_tests::send_signal(pid, libc::SIGINT);
    let out = first.wait();
    drop(tap);
    assert_eq!(out.status.code(), Some(130));
    assert!(eventually(Duration::from_secs(5), || stack_processes(
        &inst
    )
    .is_empty()));
}

/// `supervisor run --live ADDR ...` refused: exit 2 before any process starts, the message
/// names the address.
fn refused_live(tag: &str, address: &str, extra: &[&str], must_mention: &str) {
    let inst = unique_instance(tag);
    let mut args = vec![
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "1",
        "--instance",
        &inst,
        "--json",
        "--live",
        address,
    ];
    args.extend_from_slice(extra);
    let sut = run(&args);
    assert_eq!(sut.code, 2, "{tag}: {}", sut.stderr);
    assert!(
        sut.stderr.contains(address) && sut.stderr.contains(must_mention),
        "{tag}: stderr does not name {address:?} ({must_mention:?}): {}",
        sut.stderr
    );
    assert!(sut.stdout.trim().is_empty(), "{tag}: {}", sut.stdout);
    assert!(stack_processes(&inst).is_empty(), "{tag}: processes left");
    println!(
        "BAD INPUT {tag}: exit 2, {}",
        sut.stderr.lines().last().unwrap_or("")
    );
}

#[test]
fn when_live_address_cannot_be_parsed_expect_exit_2_naming_it() {
    refused_live("live-text", "not-an-address", &["--no-record"], "HOST:PORT");
    refused_live(
        "live-port",
        "127.0.0.1:70000",
        &["--no-record"],
        "HOST:PORT",
    );
    refused_live("live-noport", "127.0.0.1", &[], "HOST:PORT");
}

#[test]
fn when_live_address_is_in_use_expect_exit_2_naming_it() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let address = taken.local_addr().expect("address").to_string();
    refused_live("live-in-use", &address, &["--no-record"], "cannot listen");
    refused_live("live-in-use-rec", &address, &[], "cannot listen");
    drop(taken);
}
