//! `supervisor run --plant ethercat`: the refusals before anything starts (exit 2, a message
//! naming what is wrong, nothing left running), and those of `virtual_drive`. Needs
//! no bus.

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
fn when_a_fault_reset_is_asked_of_the_simulated_plant_expect_exit_2_naming_the_key() {
    let inst = unique_instance("ecat-reset-sim");
    let sut = run(&[
        "run",
        "--fault-reset",
        "--instance",
        &inst,
        "--json",
        "--no-record",
    ]);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    assert!(
        sut.stderr
            .contains("hardware.ethercat.fault_reset_at_start (--fault-reset)"),
        "{}",
        sut.stderr
    );
    assert!(stack_processes(&inst).is_empty(), "processes left");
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

/// `supervisor doctor --ethercat IF --json`: exit code and the EtherCAT findings by id.
fn doctor_ethercat(interface: &str) -> (i32, Vec<serde_json::Value>) {
    let sut = run(&["doctor", "--ethercat", interface, "--json"]);
    let j = sut.summary();
    let checks = j["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .filter(|c| c["id"].as_str().is_some_and(|i| i.starts_with("ethercat-")))
        .cloned()
        .collect();
    (sut.code, checks)
}

fn finding<'a>(checks: &'a [serde_json::Value], id: &str) -> &'a serde_json::Value {
    checks
        .iter()
        .find(|c| c["id"] == id)
        .unwrap_or_else(|| panic!("no {id} finding: {checks:?}"))
}

#[test]
fn when_doctor_checks_a_nonexistent_ethercat_interface_expect_exit_2_naming_it() {
    let sut = run(&["doctor", "--ethercat", "nosuchecat0"]);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    assert!(
        sut.stderr.contains("\"nosuchecat0\"") && sut.stderr.contains("no such network interface"),
        "{}",
        sut.stderr
    );
    let sut = run(&["doctor", "--ethercat", "bad/name"]);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    assert!(sut.stderr.contains("bad/name"), "{}", sut.stderr);
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_doctor_checks_a_veth_down_then_up_expect_the_link_to_fail_then_pass() {
    delta_tests::require_root();
    let veth = delta_tests::VethPair::new("dr");
    // The drives' end down: the master's end has no carrier.
    assert!(veth.set_slave_up(false));
    let (code, checks) = doctor_ethercat(&veth.master);
    let link = finding(&checks, "ethercat-link");
    assert_eq!(link["status"], "fail", "{link}");
    assert!(
        link["found"]
            .as_str()
            .is_some_and(|f| f.contains("carrier no")),
        "{link}"
    );
    assert!(
        link["fix"]
            .as_str()
            .is_some_and(|f| f.contains(&format!("ip link set {} up", veth.master))),
        "{link}"
    );
    assert_eq!(code, 1, "a failed check exits 1");
    // Up again: the link passes; the raw socket opens (root); veth has no interrupt
    // coalescing, a finding, not a failure.
    assert!(veth.set_slave_up(true));
    assert!(delta_tests::eventually(
        std::time::Duration::from_secs(5),
        || {
            std::fs::read_to_string(format!("/sys/class/net/{}/operstate", veth.master))
                .is_ok_and(|s| s.trim() == "up")
        }
    ));
    let (_, checks) = doctor_ethercat(&veth.master);
    assert_eq!(
        finding(&checks, "ethercat-link")["status"],
        "pass",
        "{checks:?}"
    );
    assert_eq!(
        finding(&checks, "ethercat-raw-socket")["status"],
        "pass",
        "{checks:?}"
    );
    let co = finding(&checks, "ethercat-coalescing");
    assert_ne!(co["status"], "fail", "{co}");
    println!("DOCTOR ETHERCAT on {}: {checks:?}", veth.master);
    drop(veth);
}

#[test]
fn when_the_virtual_drive_gets_bad_arguments_expect_exit_2_naming_them() {
    // clap's words (the emulator's arguments are clap's, as every binary's), each naming the
    // argument.
    for (args, must_mention) in [
        (&[][..], "--interface <INTERFACE>"),
        (&["--interface", "x", "--axes", "2"][..], "'--axes <AXES>'"),
        (
            &["--interface", "x", "--pdo", "nope"][..],
            "possible values: configurable, fixed, refuse, refuse-no-torque",
        ),
        (
            &["--interface", "x", "--device-type", "zz"][..],
            "not a hex u32",
        ),
        (&["--interface", "x", "--bogus"][..], "'--bogus'"),
        (
            &["--interface", "x", "--stall-ms", "5"][..],
            "--stall-at-frame",
        ),
        (
            &["--interface", "x", "--stall-after-ms", "100"][..],
            "--stall-ms",
        ),
        (
            &[
                "--interface",
                "x",
                "--stall-after-ms",
                "x",
                "--stall-ms",
                "5",
            ][..],
            "'--stall-after-ms <MS>'",
        ),
        (
            &["--interface", "x", "--stall-at-frame", "-1"][..],
            "--stall-at-frame",
        ),
        (
            &["--interface", "x", "--drop-frames", "3"][..],
            "--drop-frames-after-ms",
        ),
    ] {
        let out = std::process::Command::new(delta_tests::bin("virtual_drive"))
            .args(args)
            .output()
            .expect("virtual_drive");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(must_mention), "{args:?}: {stderr}");
    }
}

#[test]
fn when_the_virtual_drive_gets_a_missing_interface_expect_exit_1_naming_it() {
    let out = std::process::Command::new(delta_tests::bin("virtual_drive"))
        .args(["--interface", "nosuchecat0"])
        .output()
        .expect("virtual_drive");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("nosuchecat0"), "{stderr}");
}
