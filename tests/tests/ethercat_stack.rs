//! The whole stack on EtherCAT without hardware: `supervisor run --plant ethercat` (the
//! supervisor, the controller, the gate, and plant_sim's EtherCAT driver) against the
//! `virtual_ecat_drive` example (three emulated CiA 402 drives moving the simulated robot)
//! on a veth pair this test creates (as root, uniquely named) and removes. Without root the
//! test says so and passes vacuously.

use std::process::Command;

use delta_tests::{
    MAX_ATTEMPTS, VethPair, example_bin, is_root, run, stack_processes, unique_instance,
};

#[test]
fn when_the_stack_runs_on_virtual_ethercat_drives_expect_a_clean_tracked_run() {
    if !is_root() {
        eprintln!("SKIPPED: creating a veth pair needs root");
        return;
    }
    let veth = VethPair::new("s");
    let (master, slave) = (veth.master.clone(), veth.slave.clone());
    // A realtime run on a shared VM can miss 20 deadlines in a row whatever the code does
    // (docs/PLATFORM.md): such a run is inconclusive and retried, at most MAX_ATTEMPTS.
    let mut last = None;
    for attempt in 1..=MAX_ATTEMPTS {
        let mut drives = Command::new(example_bin("virtual_ecat_drive"))
            .args(["--interface", &slave])
            .spawn()
            .expect("virtual_ecat_drive");
        std::thread::sleep(std::time::Duration::from_millis(200));
        let inst = unique_instance("ecat-stack");
        let sut = run(&[
            "run",
            "--plant",
            "ethercat",
            "--ethercat-interface",
            &master,
            "--duration-s",
            "2",
            "--no-record",
            "--instance",
            &inst,
            "--json",
        ]);
        let _ = drives.kill();
        let _ = drives.wait();
        assert!(stack_processes(&inst).is_empty(), "processes left");
        // Inconclusive: the machine, not the code, missed deadlines (more than 5 % of the
        // cycles late or missed, or the deadline-miss fault).
        let late = sut.json.as_ref().map_or(0, |j| {
            j["cycles_late"].as_u64().unwrap_or(0) + j["cycles_missed"].as_u64().unwrap_or(0)
        });
        let missed = sut.stdout.contains("\"deadline-misses\"") || late > 100;
        if sut.code == 0 || !missed {
            last = Some(sut);
            break;
        }
        eprintln!("attempt {attempt}: inconclusive ({late} cycles late or missed), retrying");
        last = Some(sut);
    }
    drop(veth);
    let sut = last.expect("one attempt");
    assert_eq!(
        sut.code, 0,
        "stdout: {}\nstderr: {}",
        sut.stdout, sut.stderr
    );
    let json = sut.json.expect("the JSON summary");
    assert_eq!(json["faults"].as_array().map(Vec::len), Some(0), "{json}");
    assert_eq!(json["final_state"], "finished", "{json}");
    // The robot behind the virtual drives followed the trajectory (the simulation's own
    // realtime runs track to well under a millimetre).
    let rmse = json["rmse_t_mm"].as_f64().expect("rmse_t_mm");
    assert!(rmse < 1.0, "tracking RMSE {rmse} mm: {json}");
    println!("ETHERCAT STACK: {json}");
}
