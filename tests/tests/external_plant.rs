//! `supervisor run --plant external` with the example external plant
//! (`plant_sim/examples/external_plant.rs`): the supervisor starts no plant, waits for one,
//! and the run through the external process is the run through `plant_sim`, bit for bit.

use std::process::{Command, Stdio};
use std::time::Duration;

use delta_tests::{Supervisor, eventually, example_bin, node_alive, run, unique_instance};

#[test]
fn when_plant_is_external_expect_the_same_lockstep_run_as_with_plant_sim() {
    let instance = unique_instance("ext");
    let sup = Supervisor::spawn(&[
        "run",
        "--plant",
        "external",
        "--clock",
        "lockstep",
        "--duration-s",
        "1",
        "--instance",
        &instance,
        "--json",
    ]);
    // Start the plant once the supervisor is up (before, the instance would not be free).
    assert!(
        eventually(Duration::from_secs(20), || node_alive(&format!(
            "{instance}.supervisor"
        ))),
        "the supervisor's node never appeared"
    );
    let plant = Command::new(example_bin("external_plant"))
        .args(["--instance", &instance, "--duration-s", "1"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn external_plant");
    let sut = sup.wait_result();
    let plant = plant.wait_with_output().expect("wait external_plant");
    let plant_out = String::from_utf8_lossy(&plant.stdout);
    assert_eq!(sut.code, 0, "supervisor stderr: {}", sut.stderr);
    assert!(
        sut.stderr.contains("waiting up to"),
        "the supervisor says it waits: {}",
        sut.stderr
    );
    assert_eq!(
        plant.status.code(),
        Some(0),
        "external_plant stderr: {}",
        String::from_utf8_lossy(&plant.stderr)
    );
    let j = sut.json.expect("one JSON object");
    // The plant applied a torque in every period it ran, without a gap: the run's cycles
    // (hold, approach, settle, the 1 s task, park) and the category-1 stop after them, until
    // it acknowledged the final torque off.
    let cycles = j["cycles"].as_u64().expect("cycles");
    let periods = delta_tests::number_before(&plant_out, "periods").expect("periods");
    let applied = delta_tests::number_before(&plant_out, "torques applied").expect("applied");
    assert!(
        periods == applied && periods > cycles && plant_out.contains(", 0 torque gaps"),
        "{cycles} cycles: {plant_out}"
    );
    delta_tests::assert_every_cycle_completed(&j, 1000);
    assert_eq!(j["final_state"], "finished");

    let reference = run(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "1",
        "--instance",
        &unique_instance("ext-ref"),
        "--json",
    ]);
    assert_eq!(reference.code, 0, "stderr: {}", reference.stderr);
    let r = reference.json.expect("one JSON object");
    for key in [
        "rmse_t_mm",
        "rmse_j_deg",
        "max_abs_torque_nm",
        "theta_hat_final",
    ] {
        assert_eq!(
            j[key], r[key],
            "{key}: external {} vs plant_sim {}",
            j[key], r[key]
        );
    }
}

#[test]
fn when_plant_is_external_in_realtime_expect_refusal_with_exit_2() {
    let sut = run(&[
        "run",
        "--plant",
        "external",
        "--clock",
        "realtime",
        "--duration-s",
        "1",
        "--instance",
        &unique_instance("ext-rt"),
    ]);
    assert_eq!(sut.code, 2, "stderr: {}", sut.stderr);
    assert!(sut.stderr.contains("lockstep only"), "{}", sut.stderr);
}
