//! The EtherCAT faults through the whole stack: `supervisor run --plant ethercat` against the
//! `virtual_drive` (three emulated CiA 402 drives) on a veth pair of each test's
//! own, the drives' end in a network namespace of its own (as root; removed on drop). Mid-run: a drive's fault bit, the link going down. At
//! start: a device of another profile, another PDO layout (fixed, or the mapping refused),
//! an ESC that refuses OP. Without root every test says so and passes vacuously.
//!
//! The emulator prints, when it ends (SIGTERM, after the run), what each drive saw: its last
//! controlword, whether enable operation or any non-zero target torque ever came, and the
//! instant (CLOCK_MONOTONIC, the stack's time base) of the frame that first carried an
//! injected drive fault. The cycle of an instant `t` is `(t - T0) / period`, T0 the
//! `--t0-ns` the supervisor gave the plant (read from its command line): the plant's read of
//! cycle k exchanges its frame at `T0 + k period` (plus its wake-up), so a frame processed at
//! `t` is that of cycle `floor((t - T0) / period)` unless the plant was more than a period
//! late (then the run is late and the comparison is looser by that lateness, which the
//! retry rule catches when it is systematic).

use std::time::Duration;

use delta_tests::{
    Attempt, ETHERCAT_ATTEMPTS, ETHERCAT_STALL_TOLERANT, RunResult, Supervisor, VethPair,
    VirtualDrives, conclusive_within, config_file, delay_cycles, ethercat_run_args, first_fault,
    monotonic_ns, plant_t0_ns, preempted_before, report_fault, run, stack_processes,
    unique_instance,
};
use serde_json::Value;

/// `run.period_ns` of the default configuration the runs use.
const PERIOD_NS: u64 = 1_000_000;
/// Fault code of `hardware-fault` (`delta_core::safety::FaultReason::HardwareFault`).
const HARDWARE_FAULT_CODE: u64 = 18;

/// What the emulator's drives saw (its exit lines).
#[derive(Debug)]
struct Seen {
    text: String,
    /// Per drive: last controlword, enable operation seen, max |target torque| per mille,
    /// every controlword in order.
    drives: Vec<(u16, bool, i64, Vec<u16>)>,
    /// CLOCK_MONOTONIC of the frame that first carried drive 1's injected fault.
    fault_at_ns: Option<u64>,
}

impl Seen {
    fn parse(text: &str) -> Self {
        let mut drives = Vec::new();
        let mut fault_at_ns = None;
        for line in text.lines() {
            if let Some(i) = line.find("monotonic_ns=") {
                fault_at_ns = line[i + 13..]
                    .split_whitespace()
                    .next()
                    .and_then(|v| v.parse().ok());
            }
            let Some(rest) = line.split("last controlword 0x").nth(1) else {
                continue;
            };
            let last = u16::from_str_radix(&rest[..4], 16).expect("controlword");
            let enable = line.contains("enable operation seen true");
            let max = delta_tests::number_after(line, "max |target torque|").expect("max") as i64;
            let cws = line
                .split("controlwords [")
                .nth(1)
                .and_then(|r| r.split(']').next())
                .unwrap_or("")
                .split(", ")
                .filter_map(|v| u16::from_str_radix(v.trim(), 16).ok())
                .collect();
            drives.push((last, enable, max, cws));
        }
        Self {
            text: text.to_string(),
            drives,
            fault_at_ns,
        }
    }

    /// Asserts the emulator reported its three drives.
    fn assert_three(&self) {
        assert_eq!(self.drives.len(), 3, "the emulator's report: {}", self.text);
    }

    /// Asserts no drive was ever enabled nor sent a torque.
    fn assert_nothing_moved(&self) {
        self.assert_three();
        for (p, (_, enable, max, _)) in self.drives.iter().enumerate() {
            assert!(!enable, "drive {p} got enable operation: {}", self.text);
            assert_eq!(*max, 0, "drive {p} got a target torque: {}", self.text);
        }
    }
}

/// The cycle of instant `t_ns` for a run started at `t0_ns`.
fn cycle_of(t_ns: u64, t0_ns: u64) -> u64 {
    t_ns.saturating_sub(t0_ns) / PERIOD_NS
}

/// Inconclusive when the machine made the run late on its own before the injection.
fn late_before(j: &Value, k: u64) -> Option<String> {
    preempted_before(j, k, &["hardware-fault"]).or_else(|| {
        (first_fault(j)["reason"] == "deadline-misses")
            .then(|| format!("deadline-misses first: {}", j["faults"]))
    })
}

/// Asserts the run ended with a latched `hardware-fault`, torque off, nothing left.
fn assert_hardware_fault(sut: &RunResult, inst: &str) -> Value {
    assert_ne!(sut.code, 0, "a faulted run exits non-zero: {}", sut.stderr);
    let j = sut.summary().clone();
    let f = first_fault(&j);
    assert_eq!(f["reason"], "hardware-fault", "{j}");
    assert_eq!(f["code"].as_u64(), Some(HARDWARE_FAULT_CODE), "{j}");
    // hardware-fault is a category 0 stop (docs/SAFETY.md): a faulted drive cannot hold the
    // robot, so the gate turns the torque off at once instead of the safe stop.
    assert_eq!(j["final_state"], "torque-off", "{j}");
    delta_tests::assert_torque_kept(&j);
    assert!(stack_processes(inst).is_empty(), "processes left");
    j
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_drive_faults_mid_run_expect_hardware_fault_within_2_cycles_and_drives_disabled() {
    delta_tests::require_root();
    let veth = VethPair::new("fd");
    // The subject is the drive's fault bit, not the frame deadline: frames that survive a
    // stall of the host.
    let cfg = config_file("ecat-drive-fault", ETHERCAT_STALL_TOLERANT);
    let cfg_path = cfg.path_str();
    let (j, seen, inj) = conclusive_within("ethercat drive fault", ETHERCAT_ATTEMPTS, |_| {
        let drives = VirtualDrives::spawn(&veth, &["--drive-fault-after-ms", "1000"]);
        let inst = unique_instance("ecat-drive-fault");
        let mut args = ethercat_run_args(&veth.master, &inst, "3");
        args.extend(["--config", &cfg_path]);
        let sup = Supervisor::spawn(&args);
        let t0 = plant_t0_ns(sup.pid(), Duration::from_secs(10)).expect("the plant's --t0-ns");
        let sut = sup.wait_result();
        let seen = Seen::parse(&drives.finish());
        assert!(stack_processes(&inst).is_empty(), "processes left");
        let Some(at) = seen.fault_at_ns else {
            return Attempt::Preempted(format!(
                "the run ended before the injection: {}\n{}",
                sut.stdout, seen.text
            ));
        };
        let k = cycle_of(at, t0);
        let Some(j) = sut.json.clone() else {
            panic!("no summary: {} {}", sut.stdout, sut.stderr);
        };
        if let Some(why) = late_before(&j, k) {
            return Attempt::Preempted(why);
        }
        let j = assert_hardware_fault(&sut, &inst);
        Attempt::Conclusive((j, seen, k))
    });
    let f = first_fault(&j);
    let (cycle, detected) = (
        f["cycle"].as_u64().expect("cycle"),
        f["detected_cycle"].as_u64().expect("detected_cycle"),
    );
    assert!(
        cycle >= inj,
        "latched for cycle {cycle}, before the injection in cycle {inj}: {j}"
    );
    assert!(
        detected <= inj + 2,
        "detected in cycle {detected}, more than 2 cycles after the injection in cycle {inj}: \
         {j}"
    );
    report_fault("ethercat drive fault", &j);
    println!(
        "ETHERCAT DRIVE FAULT: injected in cycle {inj}, latched for cycle {cycle}, detected in \
         cycle {detected} ({} after the injection; delay field {})",
        detected - inj,
        delay_cycles(f)
    );
    // The drives were quick-stopped then disabled: every drive's last controlword is disable
    // voltage, the healthy ones got the quick stop after enable operation, and no fault reset
    // was ever sent to the faulted one.
    seen.assert_three();
    for (p, (last, enable, _, cws)) in seen.drives.iter().enumerate() {
        assert_eq!(*last, 0x0000, "drive {p} not disabled: {}", seen.text);
        assert!(enable, "drive {p} was never enabled: {}", seen.text);
        assert!(
            cws.iter().all(|c| c & 0x0080 == 0),
            "drive {p} got a fault reset: {}",
            seen.text
        );
        if p != 1 {
            let enabled = cws.iter().rposition(|c| *c == 0x000F).expect("enabled");
            assert!(
                cws[enabled..].contains(&0x0002),
                "drive {p} was not quick-stopped before the disable: {}",
                seen.text
            );
        }
    }
    drop(veth);
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_link_goes_down_mid_run_expect_hardware_fault_within_3_cycles_and_the_stack_stopped() {
    delta_tests::require_root();
    let veth = VethPair::new("ld");
    // A lost frame is flagged after frame_timeout_us x (1 + frame_retries): 2 ms x 3 by
    // default, six cycles, during which the plant's read waits. The bound of 3 cycles holds
    // for a bus configured to give up on a frame within under two cycles: 500 us, two resends
    // (1.5 ms, plus the timer's wake-ups). 700 us (2.1 ms) measured 3 cycles in 5 runs of 7
    // and 4 in 2 (2026-12-17): the read returned just after the gate's check of the third
    // cycle. 300 us was too short for this machine: replies came later than that often
    // enough to fault runs before the injection.
    let cfg = config_file(
        "ecat-link-down",
        "[hardware.ethercat]\nframe_timeout_us = 500\nframe_retries = 2\n",
    );
    let cfg_path = cfg.path_str();
    // The tight deadline this needs does not survive a stall of the host: more attempts.
    let (j, before, after) = conclusive_within("ethercat link down", ETHERCAT_ATTEMPTS, |_| {
        let _ = veth.set_slave_up(true);
        let drives = VirtualDrives::spawn(&veth, &[]);
        let inst = unique_instance("ecat-link-down");
        let mut args = ethercat_run_args(&veth.master, &inst, "4");
        args.extend(["--config", &cfg_path]);
        let sup = Supervisor::spawn(&args);
        let t0 = plant_t0_ns(sup.pid(), Duration::from_secs(10)).expect("the plant's --t0-ns");
        // 0.5 s into the loop (the enable is over before its first cycle). Early: a stall
        // of the host longer than the 1.5 ms deadline before it makes the attempt
        // inconclusive, and this VM stalls every second or two.
        let at = t0 + 500_000_000;
        while monotonic_ns() < at {
            std::thread::sleep(Duration::from_millis(5));
        }
        let (before, after) = veth.in_netns(|| {
            let before = cycle_of(monotonic_ns(), t0);
            delta_tests::set_interface_down(&veth.slave);
            (before, cycle_of(monotonic_ns(), t0))
        });
        let sut = sup.wait_result();
        drop(drives);
        assert!(stack_processes(&inst).is_empty(), "processes left");
        let j = sut.summary().clone();
        if let Some(why) = late_before(&j, before) {
            let err = sut
                .stderr
                .lines()
                .filter(|l| l.contains("ERROR"))
                .collect::<Vec<_>>();
            return Attempt::Preempted(format!("{why}; {err:?}"));
        }
        let j = assert_hardware_fault(&sut, &inst);
        Attempt::Conclusive((j, before, after))
    });
    let f = first_fault(&j);
    let detected = f["detected_cycle"].as_u64().expect("detected_cycle");
    // The link went down between cycles `before` and `after` (the ioctl's two sides).
    assert!(
        detected <= after + 3,
        "detected in cycle {detected}, more than 3 cycles after the link went down (cycle \
         {before}..={after}): {j}"
    );
    report_fault("ethercat link down", &j);
    println!(
        "ETHERCAT LINK DOWN: link down in cycle {before}..={after}, latched for cycle {}, \
         detected in cycle {detected}",
        f["cycle"]
    );
    drop(veth);
}

/// A start-up refusal: non-zero exit, stderr naming `must_mention`, nothing moved, no process
/// left. A start the machine made fail before the refusal (the bus timed out: replies later
/// than `startup_frame_timeout_ms` x 3 during discovery or the SDOs, 300 ms by default, a
/// stall of this shared VM, with none of the expected message) is inconclusive and retried,
/// at most `ETHERCAT_ATTEMPTS`. (Before start-up frames had a deadline of their own, the
/// cycle's 6 ms, CI's machine failed every discovery so, 9 of 9.)
fn refused_at_start(tag: &str, emulator: &[&str], must_mention: &[&str]) -> Option<Seen> {
    delta_tests::require_root();
    let veth = VethPair::new(tag);
    let label = format!("ethercat refused {tag}");
    let (sut, seen) = conclusive_within(&label, ETHERCAT_ATTEMPTS, |_| {
        let drives = VirtualDrives::spawn(&veth, emulator);
        let inst = unique_instance(&format!("ecat-{tag}"));
        let sut = run(&ethercat_run_args(&veth.master, &inst, "2"));
        let seen = Seen::parse(&drives.finish());
        assert!(stack_processes(&inst).is_empty(), "{tag}: processes left");
        let named = must_mention.iter().all(|m| sut.stderr.contains(m));
        // A reply late beyond the frame deadline (ethercrab: "Failed to claim receiving
        // frame"): the host stalled during the start, and what failed first was that frame.
        let stalled = sut.stderr.contains("timeout: PDU")
            || sut.stderr.contains("Failed to claim receiving frame");
        if !named && stalled {
            let why = sut.stderr.lines().rfind(|l| l.contains("ERROR"));
            return Attempt::Preempted(format!("the bus timed out first: {why:?}"));
        }
        Attempt::Conclusive((sut, seen))
    });
    assert_ne!(sut.code, 0, "{tag}: accepted: {}", sut.stdout);
    for m in must_mention {
        assert!(
            sut.stderr.contains(m),
            "{tag}: stderr does not name {m:?}: {}",
            sut.stderr
        );
    }
    seen.assert_nothing_moved();
    println!(
        "ETHERCAT REFUSED {tag}: exit {}; {}",
        sut.code,
        sut.stderr
            .lines()
            .find(|l| l.contains(must_mention[0]))
            .unwrap_or("")
    );
    drop(veth);
    Some(seen)
}

/// How many fault resets (rising edges of controlword bit 7) `cws` holds.
fn fault_resets(cws: &[u16]) -> usize {
    let mut last = 0u16;
    let mut n = 0;
    for c in cws {
        if c & 0x80 != 0 && last & 0x80 == 0 {
            n += 1;
        }
        last = *c;
    }
    n
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_drive_is_in_fault_at_start_expect_a_refusal_naming_it_and_never_a_reset() {
    let Some(seen) = refused_at_start(
        "sf",
        &["--start-in-fault"],
        &[
            "drive at position 1 (",
            "vendor 0x00000eca, product 0x00000402) is in Fault",
            "--fault-reset",
        ],
    ) else {
        return;
    };
    for (p, (_, _, _, cws)) in seen.drives.iter().enumerate() {
        assert_eq!(
            fault_resets(cws),
            0,
            "drive {p} got a fault reset: {}",
            seen.text
        );
    }
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_drive_is_in_fault_and_a_reset_is_requested_expect_one_reset_then_a_clean_run() {
    delta_tests::require_root();
    let veth = VethPair::new("fr");
    // The subject is the reset, not the frame deadline.
    let cfg = config_file("ecat-fault-reset", ETHERCAT_STALL_TOLERANT);
    let cfg_path = cfg.path_str();
    let (sut, seen) = conclusive_within("ethercat fault reset", ETHERCAT_ATTEMPTS, |_| {
        let drives = VirtualDrives::spawn(&veth, &["--start-in-fault"]);
        let inst = unique_instance("ecat-fault-reset");
        let mut args = ethercat_run_args(&veth.master, &inst, "2");
        args.extend(["--config", &cfg_path, "--fault-reset"]);
        let sut = run(&args);
        let seen = Seen::parse(&drives.finish());
        assert!(stack_processes(&inst).is_empty(), "processes left");
        if let Some(j) = &sut.json
            && first_fault(j)["reason"] == "deadline-misses"
        {
            return Attempt::Preempted(format!("deadline-misses: {}", j["faults"]));
        }
        Attempt::Conclusive((sut, seen))
    });
    assert_eq!(sut.code, 0, "stdout {} stderr {}", sut.stdout, sut.stderr);
    assert!(
        sut.stderr.contains("drive at position 1 (")
            && sut
                .stderr
                .contains("vendor 0x00000eca, product 0x00000402) is in Fault")
            && sut.stderr.contains("one fault reset (requested)"),
        "{}",
        sut.stderr
    );
    seen.assert_three();
    for (p, (_, enable, _, cws)) in seen.drives.iter().enumerate() {
        let expected = usize::from(p == 1);
        assert_eq!(
            fault_resets(cws),
            expected,
            "drive {p}: fault resets: {}",
            seen.text
        );
        assert!(enable, "drive {p} was never enabled: {}", seen.text);
    }
    println!("ETHERCAT FAULT RESET: {}", sut.summary());
    drop(veth);
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_device_is_not_a_cia402_drive_expect_a_refusal_naming_its_device_type() {
    refused_at_start(
        "dt",
        &["--device-type", "0x00020191"],
        &["device type 0x00020191", "not profile 402"],
    );
}

/// A drive that keeps a fixed mapping of its own (the TxPDO without torque actual): one that
/// accepts the mapping SDOs and keeps it (`--pdo fixed`), and one that refuses them, its
/// mapping read only (`--pdo refuse`). Its objects are found where its PDOs put them, and it
/// runs. Until issue 22 the driver refused both ("maps 10 input and 5 output bytes, expected
/// 12 and 5"; "refused the PDO mapping").
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_drive_keeps_its_own_pdo_layout_expect_its_objects_found_and_a_clean_run() {
    delta_tests::require_root();
    let veth = VethPair::new("pf");
    let cfg = config_file("ecat-fixed-pdo", ETHERCAT_STALL_TOLERANT);
    let cfg_path = cfg.path_str();
    for (mode, why) in [
        ("fixed", "it accepted the mapping SDOs and kept its own"),
        ("refuse", "it refused the PDO mapping (SDO 0x1c12:0 write"),
    ] {
        let label = format!("ethercat {mode} pdo");
        let (sut, seen) = conclusive_within(&label, ETHERCAT_ATTEMPTS, |_| {
            let drives = VirtualDrives::spawn(&veth, &["--pdo", mode]);
            let inst = unique_instance("ecat-fixed-pdo");
            let mut args = ethercat_run_args(&veth.master, &inst, "1");
            args.extend(["--config", &cfg_path]);
            let sut = run(&args);
            let seen = Seen::parse(&drives.finish());
            assert!(stack_processes(&inst).is_empty(), "processes left");
            if let Some(j) = &sut.json
                && first_fault(j)["reason"] == "deadline-misses"
            {
                return Attempt::Preempted(format!("deadline-misses: {}", j["faults"]));
            }
            Attempt::Conclusive((sut, seen))
        });
        assert_eq!(
            sut.code, 0,
            "{mode}: stdout {} stderr {}",
            sut.stdout, sut.stderr
        );
        for part in [
            &format!("its own PDO mapping is used, {why}"),
            "0x1a00 [0x6041:0/16, 0x6064:0/32, 0x606c:0/32]",
            "not in its process data: 0x6077 torque actual value",
        ] {
            assert!(sut.stderr.contains(part), "{mode}: {part}: {}", sut.stderr);
        }
        seen.assert_three();
        for (p, (_, enable, _, _)) in seen.drives.iter().enumerate() {
            assert!(enable, "{mode}: drive {p} was never enabled: {}", seen.text);
        }
    }
    drop(veth);
}

/// A drive that refuses the mapping SDOs and whose own read-only mapping lacks the target
/// torque (a drive set up for another mode, `--pdo refuse-no-torque`): refused at start,
/// naming the object it lacks and the SDO it refused; nothing enabled.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_drive_refuses_the_pdo_mapping_and_lacks_an_object_expect_a_refusal_naming_it() {
    refused_at_start(
        "pr",
        &["--pdo", "refuse-no-torque"],
        &[
            "it refused the PDO mapping (SDO 0x1c12:0 write",
            "0x6071 target torque (RxPDO) is in no assigned PDO",
        ],
    );
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_drive_refuses_op_expect_a_refusal_naming_its_state() {
    refused_at_start(
        "op",
        &["--refuse-op"],
        &["did not reach OP", "Safe-Operational", "0x001d"],
    );
}
