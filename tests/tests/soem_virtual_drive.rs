//! A second master against the virtual drives: SOEM (pysoem, `delta_tests::soem`) reads the
//! three drives of `virtual_drive` on a veth pair (the drives' end in a network
//! namespace, as root; without root every test says so and passes vacuously) the way a user
//! with another master would, and after our own stack ran on them:
//!
//! - identity (SII and 0x1018 agree), and every object of the dictionary SDO information lists
//!   read with a buffer of exactly its own size (SOEM refuses an answer bigger than the buffer:
//!   "packet error 3", what it said of the emulator before issue 24), complete access, a
//!   segmented upload;
//! - refused writes, each with its CiA 301 abort code;
//! - OP with process data both ways (`config_map` reads the mapping, with complete access);
//! - a refused AL transition: the error flag and the AL status code, then its acknowledgement;
//! - after `supervisor run --plant ethercat`: every drive quick-stopped, then disabled (Switch
//!   on disabled, no fault), the mapping and the mode the driver wrote.

use delta_tests::soem::{probe, slaves};
use delta_tests::{
    Attempt, MAX_ATTEMPTS, VethPair, VirtualDrives, conclusive_within, ethercat_disturbed,
    ethercat_run_args, run, stack_processes, unique_instance,
};
use serde_json::Value;

/// The drives' vendor id, product code, revision (`virtual_drive`).
const VENDOR_ID: u64 = 0x0ECA;
const PRODUCT_CODE: u64 = 0x0402;
const REVISION: u64 = 1;

fn hex_bytes(v: &Value) -> Vec<u8> {
    let s = v["hex"].as_str().unwrap_or_else(|| panic!("no data: {v}"));
    (0..s.len() / 2)
        .map(|i| u8::from_str_radix(&s[2 * i..2 * i + 2], 16).expect("hex"))
        .collect()
}

fn le(v: &Value) -> u64 {
    hex_bytes(v)
        .iter()
        .rev()
        .fold(0, |acc, b| (acc << 8) | u64::from(*b))
}

/// The result of `--sdo IDX:SUB...` for `index:sub` in a slave's report.
fn sdo<'a>(slave: &'a Value, key: &str, index: u64, sub: u64) -> &'a Value {
    slave[key]
        .as_array()
        .and_then(|a| {
            a.iter()
                .find(|r| r["index"] == index && r["subindex"] == sub)
        })
        .unwrap_or_else(|| panic!("{key} {index:#06x}:{sub} not in {slave}"))
}

fn abort_code(r: &Value) -> u64 {
    assert_eq!(r["error"], "sdo-abort", "not an SDO abort: {r}");
    r["abort_code"].as_u64().expect("abort code")
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_soem_reads_the_drives_expect_their_identity_and_every_object_at_its_own_size() {
    delta_tests::require_root();
    let veth = VethPair::new("so");
    let drives = VirtualDrives::spawn(&veth, &[]);
    let report = probe(
        &veth.master,
        &[
            "--od-values",
            "--sdo",
            "0x1018:1",
            "--sdo",
            "0x1018:2",
            "--sdo",
            "0x1018:3",
            "--sdo",
            "0x1018:4",
            "--sdo",
            "0x6041:0:2",
            "--sdo",
            "0x1018:5",
            "--sdo",
            "0x7000:0",
            "--sdo-ca",
            "0x1018",
            "--sdo-ca",
            "0x1C12",
            "--sdo-ca",
            "0x1A00:1",
        ],
    );
    drop(drives);
    let s = slaves(&report);
    assert_eq!(s.len(), 3, "{report}");
    let mut serials = Vec::new();
    for (p, slave) in s.iter().enumerate() {
        // The SII's identity, and 0x1018's, agree.
        assert_eq!(slave["vendor_id"], VENDOR_ID, "{slave}");
        assert_eq!(slave["product_code"], PRODUCT_CODE, "{slave}");
        assert_eq!(slave["revision"], REVISION, "{slave}");
        assert_eq!(slave["name"], "ecat-virtual-drive", "{slave}");
        assert_eq!(slave["al_state_name"], "PRE-OP", "{slave}");
        for (sub, want) in [(1, VENDOR_ID), (2, PRODUCT_CODE), (3, REVISION)] {
            let r = sdo(slave, "sdo", 0x1018, sub);
            assert_eq!((r["len"].as_u64(), le(r)), (Some(4), want), "{r}");
        }
        serials.push(le(sdo(slave, "sdo", 0x1018, 4)));
        // The statusword in a 2-byte buffer (the read SOEM refused before).
        let sw = sdo(slave, "sdo", 0x6041, 0);
        assert_eq!(sw["len"], 2, "drive {p}: {sw}");
        assert_eq!(le(sw) & 0x4F, 0x40, "drive {p}: Switch on disabled: {sw}");
        // Missing: the sub-index, the object.
        assert_eq!(abort_code(sdo(slave, "sdo", 0x1018, 5)), 0x0609_0011);
        assert_eq!(abort_code(sdo(slave, "sdo", 0x7000, 0)), 0x0602_0000);
        // Complete access: sub-index 0 as 16 bits, then the entries.
        let ca = hex_bytes(sdo(slave, "sdo_ca", 0x1018, 0));
        assert_eq!(ca.len(), 18, "0x1018 complete: {ca:02x?}");
        assert_eq!(&ca[..6], &[4, 0, 0xCA, 0x0E, 0, 0], "{ca:02x?}");
        let assign = hex_bytes(sdo(slave, "sdo_ca", 0x1C12, 0));
        assert_eq!(assign, [1, 0, 0x00, 0x16], "0x1C12 complete");
        let from1 = hex_bytes(sdo(slave, "sdo_ca", 0x1A00, 1));
        assert_eq!(from1.len(), 5 * 4, "0x1A00 from sub-index 1: {from1:02x?}");
        assert_eq!(&from1[..4], &0x6041_0010u32.to_le_bytes());

        // The dictionary, through SDO information: every entry read with a buffer of its own
        // size gives exactly that many bytes.
        let od = slave["od"]
            .as_array()
            .unwrap_or_else(|| panic!("no dictionary: {slave}"));
        let index_of = |i: u64| od.iter().find(|o| o["index"] == i);
        for required in [
            0x1000u64, 0x1018, 0x1600, 0x1A00, 0x1C00, 0x1C12, 0x1C13, 0x603F, 0x6040, 0x6041,
            0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077,
        ] {
            assert!(index_of(required).is_some(), "{required:#06x} not listed");
        }
        let mut entries = 0;
        for o in od {
            let index = o["index"].as_u64().expect("index");
            for e in o["entries"].as_array().expect("entries") {
                let bits = e["bit_length"].as_u64().expect("bit length");
                assert!(bits > 0, "{index:#06x}: {e}");
                let r = &e["read"];
                assert_eq!(r["ok"], true, "{index:#06x}:{}: {r}", e["subindex"]);
                assert_eq!(
                    r["len"].as_u64(),
                    Some(bits.div_ceil(8)),
                    "{index:#06x}:{}: {r}",
                    e["subindex"]
                );
                entries += 1;
            }
        }
        // 0x2000 (the drive's configuration, text) is longer than a mailbox: segmented.
        let config = index_of(0x2000).expect("0x2000");
        let text = hex_bytes(&config["entries"][0]["read"]);
        assert!(text.len() > 122, "0x2000 is {} bytes", text.len());
        assert!(
            String::from_utf8_lossy(&text).contains("rated_torque_mnm 2390"),
            "{}",
            String::from_utf8_lossy(&text)
        );
        // The rated and max torque the drive is configured with.
        let read = |i: u64| le(&index_of(i).expect("object")["entries"][0]["read"]);
        assert_eq!((read(0x6076), read(0x6072)), (2390, 1000));
        println!(
            "SOEM drive {p}: {} objects, {entries} entries, each read at its own size",
            od.len()
        );
    }
    serials.dedup();
    assert_eq!(serials.len(), 3, "three serial numbers: {serials:?}");
    drop(veth);
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_soem_writes_what_the_drive_must_refuse_expect_each_its_abort_code() {
    delta_tests::require_root();
    let veth = VethPair::new("sw");
    let drives = VirtualDrives::spawn(&veth, &[]);
    let report = probe(
        &veth.master,
        &[
            // Read only; a wrong size; a mode the drive does not have; a mapping entry while
            // its count is not 0; an object that cannot be mapped; an assignment of a TxPDO
            // to the outputs; then a write that is allowed (the mode), read back.
            "--write",
            "0x1000:0:00000000",
            "--write",
            "0x6040:0:00000000",
            "--write",
            "0x6060:0:08",
            "--write",
            "0x1600:1:10004060",
            "--write",
            "0x1600:0:00",
            "--write",
            "0x1600:1:20000010",
            "--write",
            "0x1C12:0:00",
            "--write",
            "0x1C12:1:001a",
            "--write",
            "0x6060:0:0a",
            "--sdo",
            "0x6060:0:1",
            "--sdo",
            "0x1000:0:4",
        ],
    );
    drop(drives);
    let s = slaves(&report);
    assert_eq!(s.len(), 3, "{report}");
    for slave in s {
        let writes = slave["writes"].as_array().expect("writes");
        let codes: Vec<Option<u64>> = writes
            .iter()
            .map(|w| (w["ok"] != true).then(|| abort_code(w)))
            .collect();
        assert_eq!(
            codes,
            [
                Some(0x0601_0002),
                Some(0x0607_0010),
                Some(0x0609_0030),
                Some(0x0601_0003),
                None,
                Some(0x0604_0041),
                None,
                Some(0x0609_0030),
                None,
            ],
            "{writes:#?}"
        );
        assert_eq!(le(sdo(slave, "sdo", 0x6060, 0)), 10, "the mode written");
        assert_eq!(
            le(sdo(slave, "sdo", 0x1000, 0)),
            0x0002_0192,
            "0x1000 unchanged"
        );
    }
    drop(veth);
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_soem_takes_the_drives_to_op_expect_process_data_both_ways() {
    delta_tests::require_root();
    let veth = VethPair::new("sp");
    let drives = VirtualDrives::spawn(&veth, &[]);
    // Shutdown (0x0006) in the outputs: the drives go to Ready to switch on, which their
    // statusword in the inputs says.
    let report = probe(&veth.master, &["--op", "50", "--set", "0x6040:0=6"]);
    drop(drives);
    let op = &report["op"];
    assert_eq!(op["op_reached"], true, "{report}");
    assert!(op.get("config_map_error").is_none(), "{report}");
    // 3 drives of 5 output and 14 input bytes (the default mapping, error code included).
    assert_eq!(op["io_map_bytes"], 3 * (5 + 14), "{op}");
    assert_eq!(op["expected_wkc"], 9, "{op}");
    // Every reply had the expected working counter (a wrong one is a drive's error); an
    // exchange whose frame was not back within SOEM's 2 ms (this host stalled it or the
    // emulator) is a timeout, counted apart, and most of the 50 came back.
    assert_eq!(op["wkc_wrong"], serde_json::json!([]), "{op}");
    let good = op["wkc_good"].as_u64().expect("wkc_good");
    assert!(good >= 40, "{good} of 50 exchanges came back: {op}");
    println!(
        "SOEM OP: {good} of 50 exchanges with working counter 9, {} timeouts",
        op["wkc_timeouts"]
    );
    for (p, d) in op["slaves"].as_array().expect("slaves").iter().enumerate() {
        assert_eq!(report["slaves"][p]["al_state_name"], "OP", "{report}");
        let sw = d["inputs"]["0x6041:0"]["value"]
            .as_u64()
            .expect("statusword");
        assert_eq!(sw & 0x6F, 0x21, "drive {p}: not Ready to switch on: {d}");
        assert_eq!(d["outputs"]["0x6040:0"]["value"], 6, "{d}");
        assert_eq!(d["inputs"]["0x603f:0"]["value"], 0, "{d}");
    }
    drop(veth);
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_transition_is_refused_expect_the_error_flag_its_al_status_code_and_the_ack() {
    delta_tests::require_root();
    let veth = VethPair::new("sr");
    let drives = VirtualDrives::spawn(&veth, &[]);
    // PRE-OP -> OP skips SAFE-OP: refused (0x0011, invalid requested state change).
    let report = probe(&veth.master, &["--request", "op", "--ack"]);
    drop(drives);
    for (p, s) in report["request"]["slaves"]
        .as_array()
        .expect("request")
        .iter()
        .enumerate()
    {
        assert_eq!(
            (&s["al_state_name"], &s["al_error"], &s["al_status_code"]),
            (
                &Value::from("PRE-OP"),
                &Value::from(true),
                &Value::from(0x0011)
            ),
            "drive {p}: {s}"
        );
    }
    for s in report["ack"]["slaves"].as_array().expect("ack") {
        assert_eq!(
            (&s["al_state_name"], &s["al_error"]),
            (&Value::from("PRE-OP"), &Value::from(false)),
            "acknowledged: {s}"
        );
    }
    // An ESC that refuses OP: SAFE-OP with the error flag, 0x001D.
    let drives = VirtualDrives::spawn(&veth, &["--refuse-op"]);
    let report = probe(&veth.master, &["--op", "5"]);
    drop(drives);
    assert_eq!(report["op"]["op_reached"], false, "{report}");
    for s in slaves(&report) {
        assert_eq!(
            (&s["al_state_name"], &s["al_error"], &s["al_status_code"]),
            (
                &Value::from("SAFE-OP"),
                &Value::from(true),
                &Value::from(0x001D)
            ),
            "{s}"
        );
    }
    drop(veth);
}

/// Our stack runs on the drives (`supervisor run --plant ethercat`, 2 s, as
/// `tests/tests/ethercat_stack.rs` does); then SOEM reads them: what the run left.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_our_stack_ran_on_the_drives_expect_soem_to_find_them_quick_stopped_then_disabled() {
    delta_tests::require_root();
    let veth = VethPair::new("ss");
    // A run the machine faulted (a timing fault the stack counted, or a run of lost frames
    // the plant counted) is retried; any other fault fails the test.
    let (sut, report, seen) = conclusive_within("soem after our run", MAX_ATTEMPTS, |_| {
        let drives = VirtualDrives::spawn(&veth, &[]);
        let inst = unique_instance("soem-after-run");
        let sut = run(&ethercat_run_args(&veth.master, &inst, "2"));
        assert!(stack_processes(&inst).is_empty(), "processes left");
        if let Some(why) = ethercat_disturbed(&sut, "the run faulted") {
            return Attempt::Preempted(why);
        }
        let report = probe(
            &veth.master,
            &[
                "--al-before",
                "--sdo",
                "0x6041:0:2",
                "--sdo",
                "0x603F:0:2",
                "--sdo",
                "0x6060:0:1",
                "--sdo",
                "0x6061:0:1",
                "--sdo-ca",
                "0x1A00",
                "--sdo-ca",
                "0x1C13",
            ],
        );
        Attempt::Conclusive((sut, report, drives.finish()))
    });
    drop(veth);
    assert_eq!(sut.code, 0, "stdout {}\nstderr {}", sut.stdout, sut.stderr);
    // The driver sends the bus back to PRE-OP after the drives' shutdown (issue 22): every
    // ESC found there, without an AL error.
    for s in report["al_before"]["slaves"].as_array().expect("al_before") {
        assert_eq!(s["al_state_name"], "PRE-OP", "{report}");
        assert_eq!(s["al_error"], false, "{report}");
    }
    for (p, slave) in slaves(&report).iter().enumerate() {
        let sw = le(sdo(slave, "sdo", 0x6041, 0));
        assert_eq!(
            sw & 0x4F,
            0x40,
            "drive {p}: statusword {sw:#06x}: not Switch on disabled"
        );
        assert_eq!(sw & 0x08, 0, "drive {p}: a fault");
        assert_eq!(le(sdo(slave, "sdo", 0x603F, 0)), 0, "drive {p}: error code");
        assert_eq!(le(sdo(slave, "sdo", 0x6060, 0)), 10, "drive {p}: CST");
        assert_eq!(
            le(sdo(slave, "sdo", 0x6061, 0)),
            10,
            "drive {p}: CST displayed"
        );
        // The driver's mapping: statusword, position, velocity, torque actual.
        let tx = hex_bytes(sdo(slave, "sdo_ca", 0x1A00, 0));
        let entries: Vec<u32> = tx[2..]
            .chunks(4)
            .map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        assert_eq!(tx[0], 4, "{tx:02x?}");
        assert_eq!(
            entries,
            [0x6041_0010, 0x6064_0020, 0x606C_0020, 0x6077_0010],
            "drive {p}"
        );
    }
    // How they got there: each drive's last controlwords were quick stop, then disable
    // voltage, after enable operation (the emulator's exit lines).
    let lines: Vec<&str> = seen
        .lines()
        .filter(|l| l.contains("controlwords ["))
        .collect();
    assert_eq!(lines.len(), 3, "{seen}");
    for l in lines {
        let cws: Vec<u16> = l
            .split("controlwords [")
            .nth(1)
            .and_then(|r| r.split(']').next())
            .unwrap_or("")
            .split(", ")
            .filter_map(|v| u16::from_str_radix(v.trim(), 16).ok())
            .collect();
        let eo = cws
            .iter()
            .position(|c| *c == 0x000F)
            .expect("enable operation");
        let qs = cws.iter().rposition(|c| *c == 0x0002).expect("quick stop");
        assert!(eo < qs, "{cws:04x?}");
        assert_eq!(
            cws.last(),
            Some(&0x0000),
            "ends with disable voltage: {cws:04x?}"
        );
    }
    println!(
        "SOEM AFTER OUR RUN: {}",
        slaves(&report)
            .iter()
            .map(|s| format!("{}", sdo(s, "sdo", 0x6041, 0)["hex"]))
            .collect::<Vec<_>>()
            .join(" ")
    );
}
