//! `supervisor run --plant ethercat`: the refusals before anything starts (exit 2, a message
//! naming what is wrong, nothing left running). Needs no bus.

use delta_tests::{run, stack_processes, unique_instance};

fn refused(tag: &str, extra: &[&str], must_mention: &str) {
    let inst = unique_instance(tag);
    let mut args = vec![
        "run",
        "--plant",
        "ethercat",
        "--instance",
        &inst,
        "--json",
        "--no-record",
    ];
    args.extend_from_slice(extra);
    let sut = run(&args);
    assert_eq!(sut.code, 2, "{tag}: {}", sut.stderr);
    assert!(
        sut.stderr.contains(must_mention),
        "{tag}: stderr does not name {must_mention:?}: {}",
        sut.stderr
    );
    assert!(stack_processes(&inst).is_empty(), "{tag}: processes left");
}

#[test]
fn when_no_interface_is_given_expect_exit_2_naming_the_key() {
    refused("ecat-noif", &[], "hardware.ethercat.interface");
}

#[test]
fn when_the_interface_does_not_exist_expect_exit_2_naming_it() {
    refused(
        "ecat-missing",
        &["--ethercat-interface", "nosuchecat0"],
        "no such network interface",
    );
}

#[test]
fn when_the_interface_name_is_invalid_expect_exit_2_naming_it() {
    refused(
        "ecat-invalid",
        &["--ethercat-interface", "bad/name"],
        "hardware.ethercat.interface",
    );
}

#[test]
fn when_ethercat_is_asked_in_lockstep_expect_exit_2_naming_the_clock() {
    refused(
        "ecat-lockstep",
        &["--clock", "lockstep", "--ethercat-interface", "lo"],
        "run.clock",
    );
}
