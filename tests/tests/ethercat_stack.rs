//! The whole stack on EtherCAT without hardware: `supervisor run --plant ethercat` (the
//! supervisor, the controller, the gate, and plant_sim's EtherCAT driver) against the
//! `virtual_drive` (three emulated CiA 402 drives moving the simulated robot)
//! on a veth pair this test creates (as root, uniquely named; the drives' end in a network
//! namespace it creates too) and removes. Without root the
//! test says so and passes vacuously.

use delta_tests::{
    ETHERCAT_STALL_TOLERANT, MAX_ATTEMPTS, VethPair, VirtualDrives, config_file, run,
    stack_processes, unique_instance,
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
    // Frames that survive a stall of this VM's host (`ETHERCAT_STALL_TOLERANT`): the subject
    // is the tracked run, not the frame deadline (tests/tests/ethercat_faults.rs has that).
    let cfg = config_file("ecat-stack", ETHERCAT_STALL_TOLERANT);
    let cfg_path = cfg.path_str();
    // A realtime run on a shared VM can miss 20 deadlines in a row whatever the code does
    // (docs/PLATFORM.md): such a run is inconclusive and retried, at most MAX_ATTEMPTS.
    let mut last = None;
    let mut seen = String::new();
    for attempt in 1..=MAX_ATTEMPTS {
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
            "--config",
            &cfg_path,
        ]);
        seen = drives.finish();
        assert!(stack_processes(&inst).is_empty(), "processes left");
        // Inconclusive: the machine, not the code, missed deadlines (more than 5 % of the
        // cycles late or missed, or the deadline-miss fault).
        let late = sut.json.as_ref().map_or(0, |j| {
            j["cycles_late"].as_u64().unwrap_or(0) + j["cycles_missed"].as_u64().unwrap_or(0)
        });
        // Or a frame lost to a stall longer than the 20 ms deadline: its reply came, late.
        let stalled = sut.stdout.contains("\"hardware-fault\"")
            && delta_tests::number_after(&sut.stderr, "late replies dropped").unwrap_or(0) > 0;
        let cycles = sut
            .json
            .as_ref()
            .map_or(0, |j| j["cycles"].as_u64().unwrap_or(0));
        let missed = sut.stdout.contains("\"deadline-misses\"") || late * 20 > cycles || stalled;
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
    println!("ETHERCAT STACK: drives' largest torques {maxima:?} N m; {json}");
}

/// A sampling frame that comes back 10 ms late mid-run (the emulator holds it 10 ms, 1.15 s
/// into the task, as a stall of the host does; the joints move at up to 6.5 rad/s then). The
/// drives latch their inputs every period meanwhile, and the frame carries the last ones: the
/// plant dates them by the latch pulses and publishes them as the sample of their own period,
/// the periods between lost. The robot behind the drives moves all along under the torque they
/// hold.
///
/// Before 2026-12-17 such a reading was stamped with the time asked for, 9 periods early: the
/// joint velocity across it tripped the supervisor's joint-velocity limit ("joint 2 moved at
/// 64.43 rad/s"), and the emulator's robot lost every gap beyond 5 ms (a 10 ms stall put it
/// 10 mm behind the trajectory). Also checked here: the drives' input latch comes just before
/// the sampling frame (the DC clocks aligned on the host's; before, ethercrab's offsets put
/// SYNC0 300-335 us early, so the inputs were that much older than their time stamps).
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_sampling_frame_comes_back_10_ms_late_expect_later_inputs_dated_and_a_clean_run() {
    delta_tests::require_root();
    let veth = VethPair::new("sl");
    let cfg = config_file("ecat-late", ETHERCAT_STALL_TOLERANT);
    let cfg_path = cfg.path_str();
    let mut last = None;
    for attempt in 1..=MAX_ATTEMPTS {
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
            &cfg_path,
        );
        // Inconclusive: the host's own stalls on top of ours (the deadline-miss fault, or
        // more than 5 % of the cycles late or missed).
        let late = sut.json.as_ref().map_or(0, |j| {
            j["cycles_late"].as_u64().unwrap_or(0) + j["cycles_missed"].as_u64().unwrap_or(0)
        });
        let cycles = sut
            .json
            .as_ref()
            .map_or(0, |j| j["cycles"].as_u64().unwrap_or(0));
        let inconclusive = sut.stdout.contains("\"deadline-misses\"") || late * 20 > cycles;
        last = Some((sut, seen));
        if !inconclusive {
            break;
        }
        eprintln!("attempt {attempt}: inconclusive ({late} cycles late or missed), retrying");
    }
    drop(veth);
    let (sut, seen) = last.expect("one attempt");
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
    let dated_later = delta_tests::number_after(exit_line, "than asked").expect("count");
    assert!(
        dated_later >= 1,
        "the late frame was not dated later: {exit_line}"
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
    let p50_us = delta_tests::number_after(robot, "by p50").expect("p50");
    assert!(
        p50_us <= 250,
        "the sampling frames come {p50_us} us after the drives' input latch (median), not just \
         after it: {robot}"
    );
    println!("ETHERCAT LATE FRAME: {exit_line}\n{robot}");
}

/// A reply that comes 30 ms late at start-up (five times the cycle's budget for a frame, 2 ms
/// and two resends; within the start-up's, 100 ms): the start goes on, and the run ends
/// clean. The emulator delays its answer to one frame once: frame 100 (discovery, the EEPROM
/// reads) and frame 3000 (the PDO mapping SDOs). With the cycle's deadline at start-up, as
/// before 2026-12-17, both starts failed ("timeout: EEPROM", "timeout: PDU"): the stalls of
/// this VM's host failed CI's starts so.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_start_up_reply_comes_30_ms_late_expect_the_start_to_go_on() {
    delta_tests::require_root();
    let veth = VethPair::new("su");
    let cfg = config_file("ecat-stall", ETHERCAT_STALL_TOLERANT);
    let cfg_path = cfg.path_str();
    for frame in ["100", "3000"] {
        let (sut, seen) = run_against_drives(
            &veth,
            &["--stall-at-frame", frame, "--stall-ms", "30"],
            "ecat-stall",
            "1",
            &cfg_path,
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
        // The run itself can fault on a longer stall of the host (the deadline monitor's 20
        // misses in a row): only the start is this test's subject.
        let deadline = sut.stdout.contains("\"deadline-misses\"");
        assert!(
            sut.code == 0 || deadline,
            "frame {frame}: exit {}: {} {}",
            sut.code,
            sut.stdout,
            sut.stderr
        );
        let exit_line = sut
            .stderr
            .lines()
            .find(|l| l.contains("round trips"))
            .unwrap_or_else(|| panic!("no frame counters: {}", sut.stderr));
        let longest_us = delta_tests::number_after(exit_line, "longest").expect("longest");
        assert!(
            longest_us >= 30_000,
            "frame {frame}: the longest round trip {longest_us} us, not the 30 ms stall: \
             {exit_line}"
        );
        println!("ETHERCAT START-UP STALL at frame {frame}: {exit_line}");
    }
    drop(veth);
}

/// `supervisor run --plant ethercat` for `duration_s` with the configuration `cfg_path`,
/// without a log, against virtual drives started with `drive_args`; returns the run and what
/// the emulator printed (its stderr, after SIGTERM). No stack process may be left.
fn run_against_drives(
    veth: &VethPair,
    drive_args: &[&str],
    label: &str,
    duration_s: &str,
    cfg_path: &str,
) -> (delta_tests::RunResult, String) {
    let drives = veth
        .drives()
        .args(drive_args)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("virtual_drive");
    std::thread::sleep(std::time::Duration::from_millis(200));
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
        "--config",
        cfg_path,
    ]);
    delta_tests::send_signal(drives.id(), libc::SIGTERM);
    let seen = drives.wait_with_output().expect("wait virtual_drive");
    assert!(stack_processes(&inst).is_empty(), "processes left");
    (sut, String::from_utf8_lossy(&seen.stderr).into_owned())
}

/// Realtime `supervisor run ARGS` (10 s), retried while the machine made it inconclusive (the
/// deadline-miss fault, or more than 5 % of the cycles late or missed), at most
/// `MAX_ATTEMPTS`; `before` runs before each attempt and its value lives through it (the
/// emulator process). Panics when no attempt was conclusive.
fn conclusive_10s<T>(
    label: &str,
    mut before: impl FnMut() -> T,
    args: &[&str],
) -> serde_json::Value {
    let mut why = Vec::new();
    for attempt in 1..=MAX_ATTEMPTS {
        let guard = before();
        let inst = unique_instance(label);
        let mut a = args.to_vec();
        a.extend(["--instance", &inst]);
        let sut = run(&a);
        drop(guard);
        assert!(stack_processes(&inst).is_empty(), "{label}: processes left");
        let j = sut.summary().clone();
        let late =
            j["cycles_late"].as_u64().unwrap_or(0) + j["cycles_missed"].as_u64().unwrap_or(0);
        let deadline = j["faults"]
            .as_array()
            .is_some_and(|f| f.iter().any(|f| f["reason"] == "deadline-misses"));
        if !deadline && late <= 500 {
            assert_eq!(
                sut.code, 0,
                "{label}: stdout {} stderr {}",
                sut.stdout, sut.stderr
            );
            return j;
        }
        println!(
            "ATTEMPT {label} {attempt}/{MAX_ATTEMPTS}: inconclusive ({late} cycles late or missed, faults {})",
            j["faults"]
        );
        why.push(format!("{late} late or missed, faults {}", j["faults"]));
    }
    panic!("{label}: none of {MAX_ATTEMPTS} attempts was conclusive: {why:#?}")
}

/// A drive process killed on drop.
struct Killed(std::process::Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `sample_to_applied_us` p50 / p99 / p99.9 of a summary's timing.
fn sample_to_applied(j: &serde_json::Value) -> [f64; 3] {
    let t = &j["timing"]["sample_to_applied_us"];
    ["p50_us", "p99_us", "p999_us"].map(|k| t[k].as_f64().unwrap_or(f64::NAN))
}

/// The full stack, AFF-ST-SMC, nominal scenario, 10 s, over EtherCAT to the virtual drives:
/// no fault, and RMSE_T within 1.5 x that of the same run on the simulated plant, both
/// measured here, each on its default configuration (over EtherCAT, the stall-tolerant frame
/// deadline).
///
/// Judged on the undisturbed cycles (`recorder report`'s `rmse_t_undisturbed_mm`: none within
/// 100 cycles after the start or a late or missed one). This VM's host stalls a vCPU for about
/// 10 ms every second or two: a 10 s run has 100-150 late or missed cycles, and their recovery
/// makes most of the whole-run RMSE_T, more or less by chance (measured 2026-12-17, the
/// torque applied 400 us after its sample: simulated plant 0.021-0.027 mm, EtherCAT
/// 0.031-0.040 mm; undisturbed 0.0141-0.0143 mm and 0.0139-0.0147 mm, ratio 0.98-1.04). On a
/// machine without stalls the two figures are the same; the whole-run ratio is printed beside
/// it. An attempt with fewer than 2000
/// undisturbed cycles in either run is inconclusive, and retried.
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
    let cfg = config_file("ecat-cmp", ETHERCAT_STALL_TOLERANT);
    let cfg_path = cfg.path_str();
    let common = [
        "run",
        "--controller",
        "aff-st-smc",
        "--scenario",
        "nominal",
        "--duration-s",
        "10",
        "--json",
    ];
    let mut why = Vec::new();
    for attempt in 1..=MAX_ATTEMPTS {
        let sim_log = logs.path(&format!("sim{attempt}.mcap"));
        let ecat_log = logs.path(&format!("ecat{attempt}.mcap"));
        let sim_log_s = sim_log.to_string_lossy().into_owned();
        let ecat_log_s = ecat_log.to_string_lossy().into_owned();
        let mut sim_args = common.to_vec();
        sim_args.extend(["--record", &sim_log_s]);
        let sim = conclusive_10s("ecat-cmp-sim", || (), &sim_args);
        let mut ecat_args = common.to_vec();
        ecat_args.extend([
            "--record",
            &ecat_log_s,
            "--plant",
            "ethercat",
            "--ethercat-interface",
            &veth.master,
            "--config",
            &cfg_path,
        ]);
        let ecat = conclusive_10s(
            "ecat-cmp-ecat",
            || {
                // At the path's start, as the simulated plant starts: the two runs' phases
                // are the same (the approach from parked is the test above's subject).
                let c = veth
                    .drives()
                    .args(["--start-pose", "start"])
                    .spawn()
                    .expect("virtual_drive");
                std::thread::sleep(std::time::Duration::from_millis(200));
                Killed(c)
            },
            &ecat_args,
        );
        for (name, j) in [("sim", &sim), ("ethercat", &ecat)] {
            assert_eq!(j["faults"].as_array().map(Vec::len), Some(0), "{name}: {j}");
            assert_eq!(j["final_state"], "finished", "{name}: {j}");
        }
        let (rs, re) = (
            delta_tests::recorder_report(&sim_log),
            delta_tests::recorder_report(&ecat_log),
        );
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
        if n_sim < 2000 || n_ecat < 2000 {
            why.push(format!(
                "undisturbed cycles: sim {n_sim}, ethercat {n_ecat}"
            ));
            println!(
                "ATTEMPT {attempt}/{MAX_ATTEMPTS}: inconclusive ({})",
                why[why.len() - 1]
            );
            continue;
        }
        assert!(
            u_ecat <= 1.5 * u_sim,
            "RMSE_T over EtherCAT {u_ecat} mm, more than 1.5 x the simulation's {u_sim} mm \
             (undisturbed cycles; whole runs: {r_ecat} and {r_sim} mm)"
        );
        drop(veth);
        return;
    }
    panic!("none of {MAX_ATTEMPTS} attempts was conclusive: {why:#?}");
}
