//! The EtherCAT driver against drives nobody on this project wrote: KickCAT's emulated CiA 402
//! drives (`delta_tests::kickcat`: three drives of Ingenia's EVS-NET-01 ESI, unmodified, each
//! with KickCAT's motor set to behave like one Delta joint at its drive), on a veth pair of each
//! test's own (names prefixed `e22`, the drives' end in a network namespace). What a run leaves
//! is judged on the far side: after the run a second master (SOEM through pysoem,
//! `delta_tests::soem`) reads each drive's AL state as found (raw frames, before SOEM resets
//! the bus) and its objects (statusword 0x6041, mode 0x6060, rated torque 0x6076, the PDO
//! assignment and mapping). Root is needed (veth, raw sockets); without it every test says
//! so and passes vacuously, as the other EtherCAT tests do.
//!
//! Our own virtual drive (`virtual_drive`, tests/tests/ethercat_*.rs) stays for what
//! KickCAT does not model: SYNC0/SYNC1 timing (KickCAT runs its drive at each frame, and its
//! SYNC0 registers stay as written: the driver refuses its SYNC0, below), the drive's Fault
//! state and fault reset, stalls injected at a frame.

use std::time::Duration;

use delta_tests::kickcat::{self, Drives, RATED_TORQUE_MNM};
use delta_tests::tap::Tap;
use delta_tests::{
    Attempt, FrameLosses, MAX_ATTEMPTS, RunResult, Supervisor, VethPair, conclusive_within,
    config_file, ethercat_disturbed, first_fault, monotonic_ns, plant_t0_ns, report_fault, run,
    send_signal, soem, stack_processes, unique_instance,
};
use serde_json::Value;

/// The three drives, as the driver names them.
const DRIVE: &str = "(EVS-NET-01, vendor 0x0000029c, product 0x03b11002)";

fn motors() -> [kickcat::Motor; 3] {
    let cfg = delta_core::config::StackConfig::from_toml_str(&kickcat::stack_toml(""), None)
        .expect("the KickCAT stack configuration");
    kickcat::delta_joint_motors(&cfg)
}

/// `supervisor run --plant ethercat` on `master` with the configuration `cfg`.
fn args<'a>(master: &'a str, inst: &'a str, duration_s: &'a str, cfg: &'a str) -> Vec<&'a str> {
    let mut a = delta_tests::ethercat_run_args(master, inst, duration_s);
    a.extend(["--config", cfg]);
    a
}

/// The far side after a run: every drive's AL state as found, then SOEM's reads.
fn far_side(master: &str) -> Value {
    soem::probe(
        master,
        &[
            "--al-before",
            "--sdo",
            "0x6041:0:2",
            "--sdo",
            "0x6060:0:1",
            "--sdo",
            "0x6076:0:4",
            "--sdo",
            "0x1C12:1:2",
            "--sdo",
            "0x1C13:1:2",
            "--sdo",
            "0x1600:2:4",
            "--sdo",
            "0x1A00:4:4",
        ],
    )
}

/// The value of SDO `index:sub` a probe read of `slave` (little endian), if it answered.
fn sdo(slave: &Value, index: u64, sub: u64) -> Option<u64> {
    let r = slave["sdo"]
        .as_array()?
        .iter()
        .find(|r| r["index"] == index && r["subindex"] == sub)?;
    if r["ok"] != true {
        return None;
    }
    let bytes = (0..r["hex"].as_str()?.len() / 2)
        .map(|i| u8::from_str_radix(&r["hex"].as_str()?[2 * i..2 * i + 2], 16).ok())
        .collect::<Option<Vec<u8>>>()?;
    Some(
        bytes
            .iter()
            .rev()
            .fold(0u64, |acc, b| (acc << 8) | u64::from(*b)),
    )
}

/// Asserts the far side found every drive out of OP with no AL error, in `state` (the AL
/// state's code), its statusword 0x6041 `switch on disabled`, and its rated torque 0x6076
/// untouched.
fn assert_drives_left_disabled(far: &Value, state: u64) {
    let before = far["al_before"]["slaves"]
        .as_array()
        .unwrap_or_else(|| panic!("no AL states as found: {far}"));
    assert_eq!(before.len(), 3, "{far}");
    for s in before {
        assert_eq!(s["al_state"], state, "AL state as found: {far}");
        assert_eq!(s["al_error"], false, "AL error as found: {far}");
    }
    let slaves = soem::slaves(far);
    assert_eq!(slaves.len(), 3, "{far}");
    for (p, s) in slaves.iter().enumerate() {
        let sw = sdo(s, 0x6041, 0).unwrap_or_else(|| panic!("drive {p}: no 0x6041: {far}"));
        assert_eq!(
            sw & 0x4F,
            0x40,
            "drive {p}: statusword {sw:#06x}, not switch on disabled: {far}"
        );
        assert_eq!(
            sdo(s, 0x6076, 0),
            Some(u64::from(RATED_TORQUE_MNM)),
            "drive {p}: its rated torque was changed: {far}"
        );
    }
}

/// The clean run's tracking bound over KickCAT's drives, mm.
const CLEAN_RUN_RMSE_T_MM: f64 = 1.0;

/// A realtime run the machine made inconclusive: a fault of the machine's (a timing fault the
/// stack counted, or a run of lost frames the plant counted: `delta_tests::ethercat_disturbed`,
/// which fails the test on any other fault), a motion limit tripped in a run the stack counted
/// at least 20 cycles late or missed (KickCAT's motors stop while no frame comes, the path goes
/// on: the recovery's torques are the stall's, not the drives'), or more than 10 % of the
/// cycles late or missed (counted by the stack), or a clean run over the tracking bound after
/// at least 20 such cycles.
fn machine_spoiled(sut: &RunResult, cycles: u64) -> Option<String> {
    let j = sut.json.as_ref()?;
    let late = j["cycles_late"].as_u64().unwrap_or(0) + j["cycles_missed"].as_u64().unwrap_or(0);
    let first = first_fault(j)["reason"].as_str().unwrap_or("");
    let motion = matches!(
        first,
        "torque-rate-limit" | "following-error" | "joint-velocity-limit" | "joint-position-limit"
    );
    if motion && late >= 20 {
        return Some(format!(
            "{first} after {late} cycles late or missed: {}",
            j["faults"]
        ));
    }
    if !first.is_empty() && !motion {
        return ethercat_disturbed(sut, "the run faulted");
    }
    // A clean run's accuracy after a stall the stack counted (a held torque through tens of
    // ms): the host's, not the control's; every attempt so spoiled leaves nothing checked.
    let rmse_t = j["rmse_t_mm"].as_f64().unwrap_or(0.0);
    if first.is_empty() && rmse_t >= CLEAN_RUN_RMSE_T_MM && late >= 20 {
        return Some(format!(
            "RMSE_T {rmse_t} mm after {late} cycles late or missed"
        ));
    }
    (late > cycles / 10).then(|| format!("{late} cycles late or missed, faults {}", j["faults"]))
}

/// Start-up on third-party drives and a clean run: discovery; the SII identity (vendor,
/// product, revision, name); the PDO mapping written and read back; CST; the enable up to
/// Operation enabled (the run's first sample needs all three); the rated torque read, not
/// written; no torque limit object on this drive (its ESI has no 0x6072, no 0x60E0): the
/// warning. The loops allocate nothing. Then the far side: PRE-OP without error, the mapping
/// and CST in the drives' dictionaries, switch on disabled, 0x6076 as it was.
///
/// The run starts where the motors stand, parked (`zero_offset_rad`: raw 0 reads
/// `PARKED_Q_RAD`): hold, the approach to the path's start, settle, 4 s of the nominal task,
/// park, the category-1 stop (issue 21's phases, all in the summary).
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_stack_runs_on_kickcat_drives_expect_identity_mapping_cst_enable_and_a_clean_run() {
    delta_tests::require_root();
    let veth = VethPair::new("22s");
    let cfg = config_file("kc-run", &kickcat::stack_toml(""));
    let cfg_path = cfg.path_str();
    let motors = motors();
    let (sut, far) = conclusive_within("kickcat run", MAX_ATTEMPTS, |_| {
        let drives = Drives::spawn(&veth, &motors);
        let inst = unique_instance("kc-run");
        let sut = run(&args(&veth.master, &inst, "4", &cfg_path));
        assert!(stack_processes(&inst).is_empty(), "processes left");
        let cycles = sut
            .json
            .as_ref()
            .map_or(0, |j| j["cycles"].as_u64().unwrap_or(0));
        if let Some(why) = machine_spoiled(&sut, cycles) {
            drop(drives);
            return Attempt::Preempted(why);
        }
        let far = far_side(&veth.master);
        drop(drives);
        Attempt::Conclusive((sut, far))
    });
    assert_eq!(sut.code, 0, "stdout {}\nstderr {}", sut.stdout, sut.stderr);
    let j = sut.summary();
    assert_eq!(j["faults"].as_array().map(Vec::len), Some(0), "{j}");
    assert_eq!(j["final_state"], "finished", "{j}");
    for role in ["controller", "plant", "supervisor"] {
        assert_eq!(
            j["loop_allocations"][role].as_u64(),
            Some(0),
            "{role} allocated in its loop: {j}"
        );
    }
    let phases: Vec<(&str, u64)> = j["phases"]
        .as_array()
        .expect("phases")
        .iter()
        .map(|p| {
            (
                p["phase"].as_str().unwrap_or("?"),
                p["cycles"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    let names: Vec<&str> = phases.iter().map(|(n, _)| *n).collect();
    assert_eq!(names, ["hold", "approach", "settle", "task", "park"], "{j}");
    assert!(phases[1].1 >= 1000, "an approach from parked: {j}");
    assert_eq!(phases[3].1, 4000, "the task: {j}");
    let rmse_t = j["rmse_t_mm"].as_f64().expect("rmse_t_mm");
    assert!(
        rmse_t < CLEAN_RUN_RMSE_T_MM,
        "RMSE_T {rmse_t} mm over KickCAT's drives: {j}"
    );
    for p in 0..3 {
        for part in [
            format!(
                "drive at position {p} {DRIVE} (revision 0x00050005, device type 0x00020192) is \
                 axis {p}: PDOs mapped"
            ),
            format!(
                "rated torque 0x6076 = {RATED_TORQUE_MNM} mN m (configured {RATED_TORQUE_MNM}, \
                 within 10 per mille; not written)"
            ),
            format!("drive at position {p} {DRIVE} has no torque limit object written"),
        ] {
            assert!(sut.stderr.contains(&part), "{part}: {}", sut.stderr);
        }
    }
    assert!(
        sut.stderr.contains("mode CST (0x6060 = 10)"),
        "{}",
        sut.stderr
    );
    assert!(
        sut.stderr.contains("timing sm (configured"),
        "{}",
        sut.stderr
    );
    // The far side: each drive as SOEM reads it.
    for s in soem::slaves(&far) {
        assert_eq!(s["name"], "EVS-NET-01", "{far}");
        assert_eq!(s["vendor_id"], 0x029C, "{far}");
        assert_eq!(s["product_code"], 0x03B1_1002, "{far}");
        assert_eq!(s["revision"], 0x0005_0005, "{far}");
        assert_eq!(sdo(s, 0x6060, 0), Some(10), "CST: {far}");
        assert_eq!(sdo(s, 0x1C12, 1), Some(0x1600), "{far}");
        assert_eq!(sdo(s, 0x1C13, 1), Some(0x1A00), "{far}");
        assert_eq!(
            sdo(s, 0x1600, 2),
            Some(0x6071_0010),
            "target torque mapped: {far}"
        );
        assert_eq!(
            sdo(s, 0x1A00, 4),
            Some(0x6077_0010),
            "torque actual mapped: {far}"
        );
    }
    assert_drives_left_disabled(&far, 2);
    println!(
        "KICKCAT RUN: RMSE_T {rmse_t:.4} mm, cycles late {} missed {}, max |tau| {} N m, \
         sample->applied p50 {} us; {:?}",
        j["cycles_late"],
        j["cycles_missed"],
        j["max_abs_torque_nm"],
        j["timing"]["sample_to_applied_us"]["p50_us"],
        FrameLosses::of(&sut.stderr)
    );
    drop(veth);
}

/// How a run is ended from outside.
#[derive(Debug, Clone, Copy)]
enum Ending {
    /// `supervisor stop --instance X`.
    Stop,
    /// `supervisor estop --instance X`.
    Estop,
    /// SIGINT to the supervisor (Ctrl-C).
    CtrlC,
}

/// Stop, e-stop, Ctrl-C 1.5 s into a run: the exit each asks for, and on the far side every
/// drive out of OP (PRE-OP, no AL error) and switch on disabled. (KickCAT's drive has no quick
/// stop state: a quick stop leaves it in Operation enabled until the disable voltage; the
/// plant's exit line says the sequence was quick stop then disable voltage.)
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_run_is_stopped_estopped_or_interrupted_expect_the_drives_disabled_on_the_far_side() {
    delta_tests::require_root();
    let veth = VethPair::new("22q");
    let cfg = config_file("kc-stop", &kickcat::stack_toml(""));
    let cfg_path = cfg.path_str();
    let motors = motors();
    for how in [Ending::Stop, Ending::Estop, Ending::CtrlC] {
        let label = format!("kickcat {how:?}");
        let (sut, far) = conclusive_within(&label, MAX_ATTEMPTS, |_| {
            let drives = Drives::spawn(&veth, &motors);
            let inst = unique_instance("kc-stop");
            let sup = Supervisor::spawn(&args(&veth.master, &inst, "30", &cfg_path));
            let t0 = plant_t0_ns(sup.pid(), Duration::from_secs(20)).expect("the plant's --t0-ns");
            while monotonic_ns() < t0 + 1_500_000_000 {
                std::thread::sleep(Duration::from_millis(10));
            }
            let sent = match how {
                Ending::Stop => Some(run(&["stop", "--instance", &inst])),
                Ending::Estop => Some(run(&["estop", "--instance", &inst])),
                Ending::CtrlC => {
                    send_signal(sup.pid(), libc::SIGINT);
                    None
                }
            };
            if let Some(r) = sent
                && r.code != 0
            {
                // Nobody to stop: the run ended first, on a fault of its own (this VM's stalls
                // beside the other tests), or the command failed.
                let sut = sup.wait_result();
                let j = sut.summary();
                assert!(
                    !first_fault(j).is_null(),
                    "{label}: the command failed on a running stack: {} {}",
                    r.stdout,
                    r.stderr
                );
                drop(drives);
                let why = ethercat_disturbed(
                    &sut,
                    &format!("the run ended before the {how:?} ({})", r.stderr.trim()),
                )
                .expect("a fault");
                return Attempt::Preempted(why);
            }
            let sut = sup.wait_result();
            assert!(stack_processes(&inst).is_empty(), "{label}: processes left");
            let j = sut.summary();
            let expected = match how {
                Ending::Estop => "emergency-stop",
                _ => "",
            };
            let first = first_fault(j)["reason"].as_str().unwrap_or("");
            if first != expected {
                drop(drives);
                // Only the machine's fault (counted) is retried; any other fails the test.
                let why = ethercat_disturbed(&sut, &format!("{first} latched first"))
                    .unwrap_or_else(|| panic!("{label}: no {expected} latched: {j}"));
                return Attempt::Preempted(why);
            }
            let far = far_side(&veth.master);
            drop(drives);
            Attempt::Conclusive((sut, far))
        });
        let expected_code = match how {
            Ending::Estop => 1,
            Ending::Stop | Ending::CtrlC => 130,
        };
        assert_eq!(
            sut.code, expected_code,
            "{label}: stdout {} stderr {}",
            sut.stdout, sut.stderr
        );
        let exit_line = sut
            .stderr
            .lines()
            .find(|l| l.contains("drives quick-stopped then voltage disabled"))
            .unwrap_or_else(|| panic!("{label}: no shutdown line: {}", sut.stderr));
        assert!(
            exit_line.contains("bus sent to PRE-OP")
                && exit_line.matches("SwitchOnDisabled").count() == 3,
            "{label}: {exit_line}"
        );
        assert_drives_left_disabled(&far, 2);
        println!(
            "KICKCAT {how:?}: exit {}; {}",
            sut.code,
            &exit_line[..exit_line.len().min(300)]
        );
    }
    drop(veth);
}

/// The bus cut mid-run (the drives' end of the link set down, between two time stamps): the
/// first frame lost after it finds the carrier gone (the dead link), and that period's sample
/// carries `hardware-fault`, as with the virtual drives (docs/ETHERCAT.md): judged in the
/// samples the plant published after the cut (at most 3), not in wall-clock cycles; no normal
/// torque forwarded for the flagged sample or later, the plant under the torque off.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_link_to_kickcat_drives_goes_down_mid_run_expect_hardware_fault_within_3_samples() {
    delta_tests::require_root();
    let veth = VethPair::new("22l");
    let cfg = config_file("kc-link", &kickcat::stack_toml(""));
    let cfg_path = cfg.path_str();
    let motors = motors();
    let label = "kickcat link down";
    let (sut, tap, t_down, t_up) = conclusive_within(label, MAX_ATTEMPTS, |_| {
        let _ = veth.set_slave_up(true);
        let drives = Drives::spawn(&veth, &motors);
        let inst = unique_instance("kc-link");
        let sup = Supervisor::spawn(&args(&veth.master, &inst, "4", &cfg_path));
        let mut tap_cfg = delta_core::config::StackConfig::default();
        tap_cfg.run.instance = inst.clone();
        let tap = Tap::start(&tap_cfg, Duration::from_secs(20));
        let t0 = plant_t0_ns(sup.pid(), Duration::from_secs(20)).expect("the plant's --t0-ns");
        let at = t0 + 500_000_000;
        while monotonic_ns() < at {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(
            tap.wait_for_samples(Duration::from_secs(5)),
            "the tap saw no sample"
        );
        let (t_down, t_up) = veth.in_netns(|| {
            let before = monotonic_ns();
            delta_tests::set_interface_down(&veth.slave);
            (before, monotonic_ns())
        });
        let sut = sup.wait_result();
        let tap = tap.finish();
        drop(drives);
        assert!(stack_processes(&inst).is_empty(), "processes left");
        assert!(tap.error.is_none(), "the tap: {:?}", tap.error);
        let before = tap.last_before(t_down).map_or(0, |s| s.seq);
        if let Some(j) = &sut.json
            && first_fault(j)["cycle"]
                .as_u64()
                .is_some_and(|c| c <= before)
            && let Some(why) = ethercat_disturbed(&sut, "a fault before the link went down")
        {
            return Attempt::Preempted(why);
        }
        Attempt::Conclusive((sut, tap, t_down, t_up))
    });
    assert_ne!(sut.code, 0, "{}", sut.stderr);
    let j = sut.summary();
    let f = first_fault(j);
    assert_eq!(f["reason"], "hardware-fault", "{j}");
    assert_eq!(j["final_state"], "torque-off", "{j}");
    assert!(
        sut.stderr.contains("EtherCAT fault") && sut.stderr.contains("the link is down"),
        "the plant's fault text: {}",
        sut.stderr
    );
    let (before, flagged, n) =
        tap.assert_flagged_within(t_down, 3, f["cycle"].as_u64().expect("cycle"), label);
    report_fault(label, j);
    println!(
        "KICKCAT LINK DOWN: cut between monotonic {t_down} and {t_up} ns, after sample {} \
         (#{}); first flagged sample {} (#{}), sample {n} of those published after; {:?}",
        before.seq,
        before.published,
        flagged.seq,
        flagged.published,
        FrameLosses::of(&sut.stderr)
    );
    drop(veth);
}

/// A start-up refusal against KickCAT's drives with `toml`: non-zero exit, stderr naming
/// `must_mention`, and on the far side no drive ever enabled (its statusword as at power-up:
/// KickCAT's drive runs only from SAFE-OP) and its rated torque untouched.
fn refused_on_kickcat(tag: &str, toml: &str, must_mention: &[&str]) {
    delta_tests::require_root();
    let veth = VethPair::new(&format!("22{tag}"));
    let cfg = config_file(&format!("kc-{tag}"), toml);
    let cfg_path = cfg.path_str();
    let drives = Drives::spawn(&veth, &motors());
    let inst = unique_instance(&format!("kc-{tag}"));
    let sut = run(&args(&veth.master, &inst, "2", &cfg_path));
    assert!(stack_processes(&inst).is_empty(), "{tag}: processes left");
    let far = far_side(&veth.master);
    drop(drives);
    assert_ne!(sut.code, 0, "{tag}: accepted: {}", sut.stdout);
    for m in must_mention {
        assert!(sut.stderr.contains(m), "{tag}: no {m:?} in {}", sut.stderr);
    }
    for (p, s) in soem::slaves(&far).iter().enumerate() {
        assert_eq!(
            sdo(s, 0x6041, 0),
            Some(0),
            "{tag}: drive {p} was switched on: {far}"
        );
        assert_eq!(
            sdo(s, 0x6076, 0),
            Some(u64::from(RATED_TORQUE_MNM)),
            "{tag}: drive {p}'s rated torque changed: {far}"
        );
    }
    println!(
        "KICKCAT REFUSED {tag}: {}",
        sut.stderr
            .lines()
            .find(|l| l.contains(must_mention[0]))
            .unwrap_or("")
    );
    drop(veth);
}

/// `sync_mode = "auto"` picks SYNC0 from the drives' SII (op mode "DCSync", AssignActivate
/// 0x0300); KickCAT's ESC keeps its next-pulse register 0x0990 as written, so SYNC0 is seen
/// not to run, and the start is refused with the diagnosis and the key to change.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_kickcat_drives_claim_sync0_that_does_not_run_expect_a_refusal_with_the_diagnosis() {
    refused_on_kickcat(
        "dc",
        &kickcat::stack_toml("").replace("sync_mode = \"sm\"", "sync_mode = \"auto\""),
        &[
            &format!("drive at position 0 {DRIVE} claims DC"),
            "its SII's DC op modes 0x0000, 0x0300",
            "its next SYNC0 pulse (0x0990)",
            "its SYNC0 does not run",
            "hardware.ethercat.sync_mode = \"sm\"",
        ],
    );
}

/// A configured rated torque the drives do not report (2390 mN m against their 1000): refused
/// naming both, and 0x6076 never written (the far side reads 1000).
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_configured_rated_torque_is_not_the_drives_expect_a_refusal_naming_both() {
    refused_on_kickcat(
        "rt",
        &kickcat::stack_toml("")
            .replace("rated_torque_mnm = 1000", "rated_torque_mnm = 2390")
            .replace("max_torque_permille = 3000", "max_torque_permille = 1000"),
        &[
            &format!("drive at position 0 {DRIVE} reports rated torque 0x6076 = 1000 mN m"),
            "hardware.ethercat.axes[0].rated_torque_mnm = 2390 mN m",
            "rated_torque_tolerance_permille",
        ],
    );
}

/// A torque limit object forced that the drives lack (0x6072): refused naming it.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_torque_limit_object_is_forced_that_the_drives_lack_expect_a_refusal_naming_it() {
    refused_on_kickcat(
        "tl",
        &kickcat::stack_toml("torque_limit_object = \"0x6072\"\n"),
        &[
            "hardware.ethercat.axes[0].torque_limit_object asks for 0x6072",
            &format!("drive at position 0 {DRIVE} has no such object"),
        ],
    );
}

/// `supervisor ethercat scan` on KickCAT's drives: what it prints (identity, mailbox, DC, the
/// PDOs, the torque objects, the verdict), and that it is read-only (nothing enabled, nothing
/// written: the far side after it). With the KickCAT configuration a start would run (exit 0);
/// with the defaults (rated torque 2390 mN m) it would be refused, naming why (exit 1).
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_kickcat_drives_are_scanned_expect_every_drive_described_and_nothing_changed() {
    delta_tests::require_root();
    let veth = VethPair::new("22c");
    let cfg = config_file("kc-scan", &kickcat::stack_toml(""));
    let cfg_path = cfg.path_str();
    let drives = Drives::spawn(&veth, &motors());
    let sut = run(&[
        "ethercat",
        "scan",
        "--interface",
        &veth.master,
        "--config",
        &cfg_path,
        "--json",
    ]);
    assert_eq!(sut.code, 0, "stdout {} stderr {}", sut.stdout, sut.stderr);
    let j = sut.summary();
    let devices = j["devices"].as_array().expect("devices");
    assert_eq!(devices.len(), 3, "{j}");
    for (p, d) in devices.iter().enumerate() {
        assert_eq!(d["position"], p, "{j}");
        assert_eq!(d["name"], "EVS-NET-01", "{j}");
        assert_eq!(d["vendor_id"], "0x0000029c", "{j}");
        assert_eq!(d["product_code"], "0x03b11002", "{j}");
        assert_eq!(d["revision"], "0x00050005", "{j}");
        assert_eq!(d["state"], "Pre-Operational", "{j}");
        assert!(
            d["mailbox"]
                .as_array()
                .is_some_and(|m| m.iter().any(|x| x == "CoE")),
            "{j}"
        );
        assert_eq!(d["dc"]["esc"], "64-bit", "{j}");
        assert_eq!(
            d["dc"]["sii_op_modes"][1]["assign_activate"], "0x0300",
            "{j}"
        );
        assert_eq!(d["assignment"]["rx"][0]["index"], "0x1600", "{j}");
        let object = |i: &str| {
            d["objects"]
                .as_array()
                .and_then(|o| o.iter().find(|o| o["index"] == i))
                .cloned()
                .unwrap_or(Value::Null)
        };
        assert_eq!(object("0x1000")["value"], 0x0002_0192, "{j}");
        assert_eq!(object("0x6072")["present"], false, "{j}");
        assert_eq!(object("0x60e0")["present"], false, "{j}");
        assert_eq!(object("0x6076")["value"], RATED_TORQUE_MNM, "{j}");
        assert_eq!(d["axis"], p, "{j}");
        assert!(d["refusal"].is_null(), "{j}");
        let driver = d["driver"].to_string();
        assert!(
            driver.contains("map its PDOs") && driver.contains("torque limit: none"),
            "{j}"
        );
    }
    assert!(
        j["timing"]["mode"]
            .as_str()
            .is_some_and(|t| t.starts_with("sm (configured")),
        "{j}"
    );
    assert_eq!(j["would_start"], true, "{j}");
    // The defaults: the rated torque check would refuse the start.
    let text = run(&["ethercat", "scan", "--interface", &veth.master]);
    assert_eq!(text.code, 1, "{}", text.stdout);
    assert!(
        text.stdout.contains("would be refused")
            && text
                .stdout
                .contains("hardware.ethercat.axes[0].rated_torque_mnm = 2390 mN m"),
        "{}",
        text.stdout
    );
    println!("KICKCAT SCAN (defaults):\n{}", text.stdout);
    let far = far_side(&veth.master);
    drop(drives);
    for (p, s) in soem::slaves(&far).iter().enumerate() {
        assert_eq!(
            sdo(s, 0x6041, 0),
            Some(0),
            "drive {p} was switched on: {far}"
        );
        assert_eq!(sdo(s, 0x1C12, 1), Some(0x1600), "drive {p}: {far}");
        assert_eq!(
            sdo(s, 0x1600, 2),
            Some(0x607A_0020),
            "drive {p}: the scan changed its mapping: {far}"
        );
    }
    drop(veth);
}

/// `supervisor ethercat check` on KickCAT's drives: without --workspace-clear refused (exit 2,
/// nothing enabled); with it, axis 0 checked: every finding agrees (exit 0); with twice the
/// encoder's counts configured, the counts per radian disagree, naming the keys (exit 1).
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_first_power_up_check_runs_on_kickcat_expect_agreement_then_the_wrong_key_named() {
    delta_tests::require_root();
    let veth = VethPair::new("22k");
    let motors = motors();
    let cfg = config_file("kc-check", &kickcat::stack_toml(""));
    let cfg_path = cfg.path_str();
    let check = |cfg_path: &str, extra: &[&str]| {
        let mut a = vec![
            "ethercat",
            "check",
            "--interface",
            &veth.master,
            "--config",
            cfg_path,
            "--axis",
            "0",
            "--json",
        ];
        a.extend_from_slice(extra);
        run(&a)
    };
    // Without the flag: refused before the bus is opened.
    let drives = Drives::spawn(&veth, &motors);
    let refused = check(&cfg_path, &[]);
    assert_eq!(refused.code, 2, "{}", refused.stderr);
    assert!(
        refused.stderr.contains("--workspace-clear"),
        "{}",
        refused.stderr
    );
    let far = far_side(&veth.master);
    drop(drives);
    for s in soem::slaves(&far) {
        assert_eq!(
            sdo(s, 0x6041, 0),
            Some(0),
            "switched on without the flag: {far}"
        );
    }
    // The configuration KickCAT's motors were set from: every finding agrees.
    let (ok, _) = conclusive_within("kickcat check", MAX_ATTEMPTS, |_| {
        let drives = Drives::spawn(&veth, &motors);
        let sut = check(&cfg_path, &["--workspace-clear"]);
        drop(drives);
        let j = sut.summary().clone();
        let stalled = j["axes"][0]["pulses"]
            .as_array()
            .is_some_and(|p| p.iter().any(|p| p["tries"].as_u64() >= Some(3)));
        if sut.code != 0 && stalled {
            return Attempt::Preempted(format!("the host stalled every try: {j}"));
        }
        Attempt::Conclusive((sut, ()))
    });
    assert_eq!(ok.code, 0, "stdout {} stderr {}", ok.stdout, ok.stderr);
    let j = ok.summary();
    assert_eq!(j["agrees"], true, "{j}");
    let findings = j["axes"][0]["findings"].as_array().expect("findings");
    for what in ["sign", "counts_per_rad", "torque_actual"] {
        assert!(
            findings
                .iter()
                .any(|f| f["what"] == what && f["agrees"] == true),
            "{what}: {j}"
        );
    }
    println!("KICKCAT CHECK: {j}");
    // Twice the counts per revolution configured: the motion shows half as many per radian.
    let wrong = config_file(
        "kc-check-wrong",
        &kickcat::stack_toml("").replacen(
            "slave_position = 0\n",
            "slave_position = 0\ncounts_per_rev = 2097152\n",
            1,
        ),
    );
    let wrong_path = wrong.path_str();
    let drives = Drives::spawn(&veth, &motors);
    let bad = check(&wrong_path, &["--workspace-clear"]);
    drop(drives);
    assert_eq!(bad.code, 1, "stdout {} stderr {}", bad.stdout, bad.stderr);
    let j = bad.summary();
    let counts = j["axes"][0]["findings"]
        .as_array()
        .and_then(|f| f.iter().find(|f| f["what"] == "counts_per_rad"))
        .cloned()
        .unwrap_or(Value::Null);
    assert_eq!(counts["agrees"], false, "{j}");
    assert!(
        counts["key"]
            .as_str()
            .is_some_and(|k| k.contains("hardware.ethercat.axes[0].counts_per_rev")),
        "{j}"
    );
    drop(veth);
}

/// Bad input, exit 2, nothing enabled: an interface that does not exist, named.
#[test]
fn when_the_interface_does_not_exist_expect_exit_2_naming_it() {
    let sut = run(&["ethercat", "scan", "--interface", "nosuch22if"]);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    assert!(sut.stderr.contains("\"nosuch22if\""), "{}", sut.stderr);
    let sut = run(&[
        "ethercat",
        "check",
        "--interface",
        "nosuch22if",
        "--workspace-clear",
    ]);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    assert!(sut.stderr.contains("\"nosuch22if\""), "{}", sut.stderr);
}

/// Bad input, exit 2, nothing enabled, the message naming position and identity: fewer drives
/// on the bus than axes (two KickCAT drives); a device that is not a CiA 402 drive at an axis's
/// position (KickCAT's simple I/O slave).
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_bus_has_too_few_drives_or_a_foreign_device_expect_exit_2_naming_position_and_identity()
{
    delta_tests::require_root();
    let veth = VethPair::new("22b");
    let cfg = config_file("kc-bad", &kickcat::stack_toml(""));
    let cfg_path = cfg.path_str();
    let m = motors();
    let check = || {
        run(&[
            "ethercat",
            "check",
            "--interface",
            &veth.master,
            "--config",
            &cfg_path,
            "--workspace-clear",
        ])
    };
    // Two drives for three axes.
    let drives = Drives::spawn_configs(&veth, &[m[0], m[1]], &[None, None]);
    let sut = check();
    let far = far_side(&veth.master);
    drop(drives);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    for part in [
        "no drive at position 2 (hardware.ethercat.axes[2].slave_position): the bus has 2 \
         device(s)",
        &format!("drive at position 0 {DRIVE}, drive at position 1 {DRIVE}"),
    ] {
        assert!(sut.stderr.contains(part), "{part}: {}", sut.stderr);
    }
    for s in soem::slaves(&far) {
        assert_eq!(sdo(s, 0x6041, 0), Some(0), "switched on: {far}");
    }
    // KickCAT's simple I/O device (no mailbox, not a drive) at position 1.
    let dir = delta_tests::TempDir::new("kc-bad-io");
    let io = Drives::simple_io_config(&dir);
    let drives = Drives::spawn_configs(&veth, &m, &[None, Some(io), None]);
    let sut = check();
    let far = far_side(&veth.master);
    drop(drives);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    assert!(
        sut.stderr.contains(
            "drive at position 1 (KickCAT 32+32 Sim 1, vendor 0x0000beef, product 0xcafedeca) \
             is not a CiA 402 drive: it has no CoE mailbox"
        ),
        "{}",
        sut.stderr
    );
    for (p, s) in soem::slaves(&far).iter().enumerate() {
        if p != 1 {
            assert_eq!(sdo(s, 0x6041, 0), Some(0), "drive {p} switched on: {far}");
        }
    }
    println!(
        "KICKCAT BAD INPUT: {}",
        sut.stderr.lines().last().unwrap_or("")
    );
    drop(veth);
}
