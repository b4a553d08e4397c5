//! The whole stack on EtherCAT without hardware: `supervisor run --plant ethercat` (the
//! supervisor, the controller, the gate, and plant_sim's EtherCAT driver) against the
//! `virtual_drive` (three emulated CiA 402 drives moving the simulated robot)
//! on a veth pair this test creates (as root, uniquely named; the drives' end in a network
//! namespace it creates too) and removes. Every run has the default configuration: the
//! cycle's frame deadline (500 us), a lost frame a missed cycle. Root-only tests are ignored
//! by the runner without root.

use delta_tests::{
    Attempt, FrameLosses, MAX_ATTEMPTS, VethPair, VirtualDrives, conclusive_within,
    ethercat_disturbed, machine_disturbed, run, stack_processes, unique_instance,
};

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_stack_runs_on_virtual_ethercat_drives_expect_a_clean_tracked_run() {
    delta_tests::require_root();
    let veth = VethPair::new("s");
    let master = veth.master.clone();
    // A run the machine faulted (a timing fault the stack counted, or a run of lost frames
    // the plant counted: docs/PLATFORM.md, this VM stalls) is retried, at most MAX_ATTEMPTS;
    // any other fault fails the test.
    let (sut, seen) = conclusive_within("ethercat stack", MAX_ATTEMPTS, |_| {
        let drives = VirtualDrives::spawn(&veth, &[]);
        let inst = unique_instance("ecat-stack");
        let sut = run(&[
            "run",
            "--plant",
            "ethercat",
            "--ethercat-interface",
            &master,
            "--duration-s",
            "1",
            "--no-record",
            "--instance",
            &inst,
            "--json",
        ]);
        let seen = drives.finish();
        assert!(stack_processes(&inst).is_empty(), "processes left");
        if let Some(why) = ethercat_disturbed(&sut, "the run faulted") {
            return Attempt::Preempted(why);
        }
        Attempt::Conclusive((sut, seen))
    });
    drop(veth);
    assert_eq!(
        sut.code, 0,
        "stdout: {}\nstderr: {}",
        sut.stdout, sut.stderr
    );
    let json = sut.json.clone().expect("the JSON summary");
    assert_eq!(json["faults"].as_array().map(Vec::len), Some(0), "{json}");
    assert_eq!(json["final_state"], "finished", "{json}");
    // No allocation in the steady state of any loop; the plant's figure includes the EtherCAT
    // frame pump's thread (`delta_rt::alloc_count::arm_helper_thread`).
    for role in ["controller", "plant", "supervisor"] {
        assert_eq!(
            json["loop_allocations"][role].as_u64(),
            Some(0),
            "{role}: {json}"
        );
    }
    // The robot behind the virtual drives followed the trajectory. Measured on this VM
    // (2026-12-17, 7 runs): 0.09-0.24 mm, and up to 1.1 mm in a run the host stalled for
    // 10 ms (the drives hold the last torque meanwhile, as real ones would, and 23 N m held
    // 10 ms moves the effector millimetres). A robot that does not follow (a torque of the
    // wrong sign or scale, or none) is tens of millimetres off. The accuracy against the
    // simulated plant is the 10 s comparison's subject, below.
    let rmse = json["rmse_t_mm"].as_f64().expect("rmse_t_mm");
    assert!(rmse < 5.0, "tracking RMSE {rmse} mm: {json}");
    // The drives start parked (`virtual_drive`'s default, -0.7 rad on every joint),
    // far from the path's start: the run held that pose, approached the start, settled, ran
    // the 1 s task and parked (docs/SAFETY.md, "The run's phases").
    let phases: Vec<(String, u64)> = json["phases"]
        .as_array()
        .expect("phases")
        .iter()
        .map(|p| {
            (
                p["phase"].as_str().unwrap_or("?").to_owned(),
                p["cycles"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    let names: Vec<&str> = phases.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        ["hold", "approach", "settle", "task", "park"],
        "{json}"
    );
    assert_eq!(phases[0].1, 500, "run.hold_s: {json}");
    assert!(phases[1].1 >= 1000, "an approach from parked: {json}");
    assert_eq!(phases[3].1, 1000, "the task: {json}");
    // What the drives were sent, on their side (the emulator's exit lines): never beyond the
    // gate's limit, in any phase. One step of the drives' per mille is 0.0239 N m at the joint.
    let axis = delta_core::config::EthercatAxisConfig::default();
    let nm_per_permille = f64::from(axis.rated_torque_mnm) * 1e-6 * axis.gear_ratio;
    let maxima: Vec<f64> = seen
        .lines()
        .filter_map(|l| delta_tests::number_after(l, "max |target torque|"))
        .map(|permille| permille as f64 * nm_per_permille)
        .collect();
    assert_eq!(maxima.len(), 3, "the emulator's report: {seen}");
    for (i, tau_nm) in maxima.iter().enumerate() {
        assert!(
            *tau_nm <= delta_tests::LIMIT_NM + nm_per_permille,
            "drive {i} was sent {tau_nm} N m: {seen}"
        );
    }
    println!(
        "ETHERCAT STACK: drives' largest torques {maxima:?} N m; {:?}; {json}",
        FrameLosses::of(&sut.stderr)
    );
}

/// A sampling frame that comes back 10 ms late mid-run (the emulator holds it 10 ms, 1.15 s
/// into the task, as a stall of the host does; the joints move at up to 6.5 rad/s then). It
/// and the frames sent while the emulator holds it miss their deadline (500 us): those
/// periods have no reading (missed cycles, fewer than `safety.max_consecutive_misses` in a
/// row), their replies, when they come, are counted by the frame pump ("late replies
/// dropped"), not logged; the run goes on clean. The robot behind the drives moves all along
/// under the torque they hold.
///
/// Before 2026-12-17 (with a frame deadline of 20 ms, so the late frame was taken) such a
/// reading was stamped with the time asked for, 9 periods early: the joint velocity across it
/// tripped the supervisor's joint-velocity limit ("joint 2 moved at 64.43 rad/s"), and the
/// emulator's robot lost every gap beyond 5 ms. Before the lost-frame rule (issue 27) a
/// frame this late was a hardware fault. Also checked here: the drives' input latch comes
/// just before the sampling frame (the DC clocks aligned on the host's; before, ethercrab's
/// offsets put SYNC0 300-335 us early).
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_sampling_frame_comes_back_10_ms_late_expect_missed_cycles_counted_and_a_clean_run() {
    delta_tests::require_root();
    let veth = VethPair::new("sl");
    let (sut, seen) = conclusive_within("ethercat late frame", MAX_ATTEMPTS, |_| {
        let (sut, seen) = run_against_drives(
            &veth,
            // At the path's start: the task runs from 0.7 s after the enable (0.5 s hold,
            // the 0.1 s approach and settle test), so the stall comes 1.15 s into the task.
            &[
                "--start-pose",
                "start",
                "--stall-after-ms",
                "1850",
                "--stall-ms",
                "10",
            ],
            "ecat-late",
            "2",
        );
        // The host's own stalls on top of ours can make 20 in a row: that fault (counted) is
        // retried; any other fault fails the test.
        if let Some(why) = ethercat_disturbed(&sut, "the run faulted") {
            return Attempt::Preempted(why);
        }
        Attempt::Conclusive((sut, seen))
    });
    drop(veth);
    assert!(seen.contains("stall at monotonic_ns="), "no stall: {seen}");
    assert_eq!(
        sut.code, 0,
        "stdout: {}\nstderr: {}\nemulator: {seen}",
        sut.stdout, sut.stderr
    );
    let json = sut.json.expect("the JSON summary");
    assert_eq!(json["faults"].as_array().map(Vec::len), Some(0), "{json}");
    assert_eq!(json["final_state"], "finished", "{json}");
    let exit_line = sut
        .stderr
        .lines()
        .find(|l| l.contains("readings from a later latch"))
        .unwrap_or_else(|| panic!("no plant exit line: {}", sut.stderr));
    // The held frame and those behind it were lost (periods without a reading), and their
    // replies, back after the deadline, were counted.
    let losses = FrameLosses::of(&sut.stderr)
        .unwrap_or_else(|| panic!("no frame loss line: {}", sut.stderr));
    assert!(
        losses.sampling >= 1 && (1..20).contains(&losses.longest_run),
        "{losses:?}: {exit_line}"
    );
    assert!(losses.late_replies >= 1, "{losses:?}: {}", sut.stderr);
    assert!(
        !sut.stderr.contains("Failed to claim receiving frame"),
        "a late reply was logged, not counted: {}",
        sut.stderr
    );
    let robot = seen
        .lines()
        .find(|l| l.contains("process data frames"))
        .unwrap_or_else(|| panic!("no robot line: {seen}"));
    // The robot moved through the 2 s run, the stall included (seconds and ms, printed %.3).
    let moving_ms = {
        let s = delta_tests::number_after(robot, "moving").expect("moving");
        let ms = delta_tests::number_after(robot, &format!("moving {s}.")).expect("ms");
        s * 1000 + ms
    };
    assert!(
        moving_ms >= 2000,
        "the robot moved {moving_ms} ms of a 2 s run: {robot}"
    );
    // The median over the run's thousands of frames, by the emulator's clock (the host's):
    // a stall of the host moves a few frames, not the median.
    let p50_us = delta_tests::number_after(robot, "by p50").expect("p50");
    assert!(
        p50_us <= 250,
        "the sampling frames come {p50_us} us after the drives' input latch (median), not just \
         after it: {robot}"
    );
    println!("ETHERCAT LATE FRAME: {losses:?}; {exit_line}\n{robot}");
}

/// A reply that comes 30 ms late at start-up (sixty times the cycle's frame deadline, 500 us;
/// within the start-up's, 100 ms): the start goes on, and the run ends clean. The emulator
/// delays its answer to one frame once: frame 100 (discovery, the EEPROM reads) and frame
/// 3000 (the PDO mapping SDOs). With the cycle's deadline at start-up, as before 2026-12-17,
/// both starts failed ("timeout: EEPROM", "timeout: PDU"): the stalls of this VM's host failed
/// CI's starts so.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_start_up_reply_comes_30_ms_late_expect_the_start_to_go_on() {
    delta_tests::require_root();
    let veth = VethPair::new("su");
    for frame in ["100", "3000"] {
        let (sut, seen) = run_against_drives(
            &veth,
            &["--stall-at-frame", frame, "--stall-ms", "30"],
            "ecat-stall",
            "1",
        );
        assert!(
            seen.contains(&format!("frame {frame} answered 30 ms late")),
            "the emulator did not stall frame {frame}: {seen}"
        );
        // A failed start is an ERROR line of the discovery or of a drive's set-up (a drive's
        // set-up is logged at INFO when it succeeds).
        let started = !sut.stderr.lines().any(|l| {
            l.contains("ERROR")
                && (l.contains("EtherCAT: discovery") || l.contains("EtherCAT: drive at position"))
        });
        assert!(started, "frame {frame}: the start failed: {}", sut.stderr);
        // The run itself can fault on a longer stall of the host (a timing fault the stack
        // counted, or a run of lost frames the plant counted): only the start is this test's
        // subject. Any other fault fails it.
        if sut.code != 0 {
            let why = ethercat_disturbed(&sut, "the run after the start faulted")
                .unwrap_or_else(|| panic!("frame {frame}: exit {}: {}", sut.code, sut.stderr));
            println!("ETHERCAT START-UP STALL at frame {frame}: started; {why}");
        }
        let exit_line = sut
            .stderr
            .lines()
            .find(|l| l.contains("round trips"))
            .unwrap_or_else(|| panic!("no frame counters: {}", sut.stderr));
        // The pump's counters end the line ("round trips ..., longest N us"; the frame loss
        // counts before them say "longest run").
        let pump = &exit_line[exit_line.find("round trips").expect("round trips")..];
        let longest_us = delta_tests::number_after(pump, "longest")
            .unwrap_or_else(|| panic!("no longest round trip: {exit_line}"));
        assert!(
            longest_us >= 30_000,
            "frame {frame}: the longest round trip {longest_us} us, not the 30 ms stall: \
             {exit_line}"
        );
        println!("ETHERCAT START-UP STALL at frame {frame}: {exit_line}");
    }
    drop(veth);
}

/// `supervisor run --plant ethercat` for `duration_s` on the defaults, without a log, against
/// virtual drives started with `drive_args`; returns the run and what the emulator printed
/// (its stderr, after SIGTERM). No stack process may be left.
fn run_against_drives(
    veth: &VethPair,
    drive_args: &[&str],
    label: &str,
    duration_s: &str,
) -> (delta_tests::RunResult, String) {
    let drives = VirtualDrives::spawn(veth, drive_args);
    let inst = unique_instance(label);
    let sut = run(&[
        "run",
        "--plant",
        "ethercat",
        "--ethercat-interface",
        &veth.master,
        "--duration-s",
        duration_s,
        "--no-record",
        "--instance",
        &inst,
        "--json",
    ]);
    let seen = drives.finish();
    assert!(stack_processes(&inst).is_empty(), "processes left");
    (sut, seen)
}

/// `sample_to_applied_us` p50 / p99 / p99.9 of a summary's timing.
fn sample_to_applied(j: &serde_json::Value) -> [f64; 3] {
    let t = &j["timing"]["sample_to_applied_us"];
    ["p50_us", "p99_us", "p999_us"].map(|k| t[k].as_f64().unwrap_or(f64::NAN))
}

/// The full stack, AFF-ST-SMC, nominal scenario, 10 s, over EtherCAT to the virtual drives:
/// no fault, and RMSE_T within 1.5 x that of the same run on the simulated plant, both
/// measured here, each on the default configuration but the timing monitors (below).
///
/// Judged on the undisturbed cycles (`recorder report`'s `rmse_t_undisturbed_mm`: none within
/// 100 cycles after the start or a late or missed one). This VM's host stalls a vCPU for about
/// 10 ms every second or two: a 10 s run has 100-150 late or missed cycles, and their recovery
/// makes most of the whole-run RMSE_T, more or less by chance (measured 2026-12-17, the
/// torque applied 400 us after its sample: simulated plant 0.021-0.027 mm, EtherCAT
/// 0.031-0.040 mm; undisturbed 0.0141-0.0143 mm and 0.0139-0.0147 mm, ratio 0.98-1.04). On a
/// machine without stalls the two figures are the same; the whole-run ratio is printed beside
/// it. An attempt (one run of each) is retried when a run faulted on the machine's account
/// (a timing fault the stack counted, or a run of lost frames the plant counted; any other
/// fault fails the test), or when either has fewer than 2000 undisturbed cycles.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_stack_runs_10_s_on_virtual_ethercat_drives_expect_no_fault_and_the_simulations_tracking()
 {
    delta_tests::require_root();
    let veth = VethPair::new("c");
    let logs = delta_tests::TempDir::new("ecat-cmp");
    // The timing monitors, not this test's subject, relaxed alike in both runs (a streak of
    // 100 late or missed cycles, 200 ms of silence, the plant's watchdog 200 periods): on this
    // VM a stall of 20 ms faults a run of the defaults now and then (3 of 8 runs in one
    // attempt sequence, 2026-12-25), and the comparison is of the tracking on the undisturbed
    // cycles, which the monitors do not touch. That the defaults run 10 s without a fault is
    // measured apart (docs/BENCHMARKS.md, issue 27).
    let cfg = delta_tests::config_file(
        "ecat-cmp",
        "[safety]\nmax_consecutive_misses = 100\ncontroller_timeout_ms = 200\n\
         sensor_timeout_ms = 200\n[plant]\nwatchdog_periods = 200\n",
    );
    let cfg_s = cfg.path_str();
    let common = [
        "run",
        "--controller",
        "aff-st-smc",
        "--scenario",
        "nominal",
        "--duration-s",
        "10",
        "--json",
        "--config",
        &cfg_s,
    ];
    let label = "ethercat 10 s comparison";
    let (sim, ecat, rs, re) = conclusive_within(label, MAX_ATTEMPTS, |attempt| {
        let sim_log = logs.path(&format!("sim{attempt}.mcap"));
        let ecat_log = logs.path(&format!("ecat{attempt}.mcap"));
        let sim_log_s = sim_log.to_string_lossy().into_owned();
        let ecat_log_s = ecat_log.to_string_lossy().into_owned();
        let inst = unique_instance("ecat-cmp-sim");
        let mut sim_args = common.to_vec();
        sim_args.extend(["--record", &sim_log_s, "--instance", &inst]);
        let sim = run(&sim_args);
        assert!(stack_processes(&inst).is_empty(), "sim: processes left");
        if sim.code != 0 {
            let j = sim.summary();
            return Attempt::Preempted(machine_disturbed(j, "the simulated plant's run faulted"));
        }
        // At the path's start, as the simulated plant starts: the two runs' phases are the
        // same (the approach from parked is the test above's subject).
        let drives = VirtualDrives::spawn(&veth, &["--start-pose", "start"]);
        let inst = unique_instance("ecat-cmp-ecat");
        let mut ecat_args = common.to_vec();
        ecat_args.extend([
            "--record",
            &ecat_log_s,
            "--plant",
            "ethercat",
            "--ethercat-interface",
            &veth.master,
            "--instance",
            &inst,
        ]);
        let ecat = run(&ecat_args);
        let _ = drives.finish();
        assert!(
            stack_processes(&inst).is_empty(),
            "ethercat: processes left"
        );
        if let Some(why) = ethercat_disturbed(&ecat, "the EtherCAT run faulted") {
            return Attempt::Preempted(why);
        }
        let (sim, ecat) = (sim.summary().clone(), ecat.summary().clone());
        let (rs, re) = (
            delta_tests::recorder_report(&sim_log),
            delta_tests::recorder_report(&ecat_log),
        );
        let n = |r: &serde_json::Value| r["undisturbed_samples"].as_u64().unwrap_or(0);
        if n(&rs) < 2000 || n(&re) < 2000 {
            return Attempt::Preempted(format!(
                "undisturbed cycles: sim {} (late+missed {}), ethercat {} (late+missed {})",
                n(&rs),
                sim["cycles_late"].as_u64().unwrap_or(0)
                    + sim["cycles_missed"].as_u64().unwrap_or(0),
                n(&re),
                ecat["cycles_late"].as_u64().unwrap_or(0)
                    + ecat["cycles_missed"].as_u64().unwrap_or(0),
            ));
        }
        Attempt::Conclusive((sim, ecat, rs, re))
    });
    drop(veth);
    for (name, j) in [("sim", &sim), ("ethercat", &ecat)] {
        assert_eq!(j["faults"].as_array().map(Vec::len), Some(0), "{name}: {j}");
        assert_eq!(j["final_state"], "finished", "{name}: {j}");
    }
    let undisturbed = |r: &serde_json::Value| {
        (
            r["rmse_t_undisturbed_mm"]
                .as_f64()
                .expect("rmse_t_undisturbed_mm"),
            r["undisturbed_samples"]
                .as_u64()
                .expect("undisturbed_samples"),
        )
    };
    let ((u_sim, n_sim), (u_ecat, n_ecat)) = (undisturbed(&rs), undisturbed(&re));
    let (r_sim, r_ecat) = (
        sim["rmse_t_mm"].as_f64().expect("rmse_t_mm"),
        ecat["rmse_t_mm"].as_f64().expect("rmse_t_mm"),
    );
    let (s, e) = (sample_to_applied(&sim), sample_to_applied(&ecat));
    println!(
        "ETHERCAT 10 S: RMSE_T undisturbed sim {u_sim:.4} mm ({n_sim} cycles), ethercat \
         {u_ecat:.4} mm ({n_ecat} cycles), ratio {:.2}; whole run sim {r_sim:.4} mm, \
         ethercat {r_ecat:.4} mm, ratio {:.2}; sample->applied p50/p99/p99.9 us: sim \
         {:.1}/{:.1}/{:.1}, ethercat {:.1}/{:.1}/{:.1}; cycles late+missed: sim {}, \
         ethercat {}",
        u_ecat / u_sim,
        r_ecat / r_sim,
        s[0],
        s[1],
        s[2],
        e[0],
        e[1],
        e[2],
        sim["cycles_late"].as_u64().unwrap_or(0) + sim["cycles_missed"].as_u64().unwrap_or(0),
        ecat["cycles_late"].as_u64().unwrap_or(0) + ecat["cycles_missed"].as_u64().unwrap_or(0),
    );
    assert!(
        u_ecat <= 1.5 * u_sim,
        "RMSE_T over EtherCAT {u_ecat} mm, more than 1.5 x the simulation's {u_sim} mm \
         (undisturbed cycles; whole runs: {r_ecat} and {r_sim} mm)"
    );
}
