//! The EtherCAT faults through the whole stack: `supervisor run --plant ethercat` against the
//! `virtual_drive` (three emulated CiA 402 drives) on a veth pair of each test's
//! own, the drives' end in a network namespace of its own (as root; removed on drop). Mid-run: a
//! drive's fault bit, the link going down, frames lost on the wire (a few: survived; a run of
//! them: a fault). At start: a device of another profile, another PDO layout (fixed, or the
//! mapping refused), an ESC that refuses OP. Every run has the default configuration (the
//! cycle's frame deadline, 500 us). Root-only tests are ignored by the runner without root.
//!
//! The emulator prints, when it ends (SIGTERM, after the run), what each drive saw: its last
//! controlword, whether enable operation or any non-zero target torque ever came, and the
//! instant (CLOCK_MONOTONIC, the stack's time base) of the frame that first carried an
//! injected drive fault, or of the first frame it left unanswered.
//!
//! The reactions are judged in the samples the plant published, not in wall-clock cycles: a
//! live tap on the run (`delta_tests::tap`) keeps every sample with its flags and every gated
//! torque with its mode. "The flagged sample is at most N samples after the injection" counts
//! the samples the plant published after the injection's instant (their `published` counts),
//! which a stall of the host does not change: while the host stalls the plant, it publishes
//! nothing, and its next frame carries the fault.

use std::time::Duration;

use delta_core::config::StackConfig;
use delta_ipc::TorqueMode;
use delta_tests::tap::{Tap, TapLog};
use delta_tests::{
    Attempt, FrameLosses, MAX_ATTEMPTS, RunResult, Supervisor, VethPair, VirtualDrives,
    conclusive_within, ethercat_disturbed, ethercat_run_args, first_fault, monotonic_ns,
    plant_t0_ns, report_fault, run, stack_processes, unique_instance,
};
use serde_json::Value;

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
    /// Frames left unanswered (`--drop-frames`), and the CLOCK_MONOTONIC of the first.
    dropped: Option<(u64, u64)>,
}

impl Seen {
    fn parse(text: &str) -> Self {
        let mut drives = Vec::new();
        let mut fault_at_ns = None;
        let mut dropped = None;
        for line in text.lines() {
            if line.contains("fault injected at") {
                fault_at_ns = delta_tests::number_after(line, "monotonic_ns=");
            }
            if let (Some(n), Some(t)) = (
                delta_tests::number_after(line, "dropped"),
                delta_tests::number_after(line, "frames from monotonic_ns="),
            ) {
                dropped = Some((n, t));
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
            dropped,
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

    /// Asserts every drive was enabled, then quick-stopped (those in `quick_stopped`) and
    /// disabled (last controlword disable voltage), and none ever got a fault reset.
    fn assert_disabled_after_the_run(&self, quick_stopped: &[usize]) {
        self.assert_three();
        for (p, (last, enable, _, cws)) in self.drives.iter().enumerate() {
            assert_eq!(*last, 0x0000, "drive {p} not disabled: {}", self.text);
            assert!(enable, "drive {p} was never enabled: {}", self.text);
            assert!(
                cws.iter().all(|c| c & 0x0080 == 0),
                "drive {p} got a fault reset: {}",
                self.text
            );
            if quick_stopped.contains(&p) {
                let enabled = cws.iter().rposition(|c| *c == 0x000F).expect("enabled");
                assert!(
                    cws[enabled..].contains(&0x0002),
                    "drive {p} was not quick-stopped before the disable: {}",
                    self.text
                );
            }
        }
    }
}

/// The stack configuration of a run on `inst` (the defaults: what the tap needs to connect).
fn stack_config(inst: &str) -> StackConfig {
    let mut cfg = StackConfig::default();
    cfg.run.instance = inst.to_owned();
    cfg
}

/// A run of the stack on the drives with a tap on it.
struct TappedRun {
    sut: RunResult,
    tap: TapLog,
    seen: Seen,
    /// `(t_before, t_after)`, CLOCK_MONOTONIC, of what `during` did (set by it).
    window: Option<(u64, u64)>,
}

impl TappedRun {
    /// The machine's disturbance (`ethercat_disturbed`), if the run latched its fault for a
    /// sample published before `t_ns` (what the test provoked): then it is not the reaction.
    fn faulted_before(&self, t_ns: u64, what: &str) -> Option<String> {
        let before = self.tap.last_before(t_ns).map_or(0, |s| s.seq);
        let early = self.sut.json.as_ref().is_some_and(|j| {
            first_fault(j)["cycle"]
                .as_u64()
                .is_some_and(|c| c <= before)
        });
        if early {
            ethercat_disturbed(&self.sut, what)
        } else {
            None
        }
    }
}

/// `supervisor run --plant ethercat` for `duration_s` on the defaults against virtual drives
/// started with `emulator`, tapped; `during(t0)` runs while it does (given the plant's T0) and
/// may return the instants around what it provoked. No stack process may be left.
fn tapped_run(
    veth: &VethPair,
    tag: &str,
    duration_s: &str,
    emulator: &[&str],
    during: impl FnOnce(u64, &Tap) -> Option<(u64, u64)>,
) -> TappedRun {
    let drives = VirtualDrives::spawn(veth, emulator);
    let inst = unique_instance(tag);
    let sup = Supervisor::spawn(&ethercat_run_args(&veth.master, &inst, duration_s));
    let tap = Tap::start(&stack_config(&inst), Duration::from_secs(20));
    let t0 = plant_t0_ns(sup.pid(), Duration::from_secs(20)).expect("the plant's --t0-ns");
    let window = during(t0, &tap);
    let sut = sup.wait_result();
    let tap = tap.finish();
    let seen = Seen::parse(&drives.finish());
    assert!(stack_processes(&inst).is_empty(), "{tag}: processes left");
    assert!(tap.error.is_none(), "{tag}: the tap: {:?}", tap.error);
    TappedRun {
        sut,
        tap,
        seen,
        window,
    }
}

/// Asserts the run ended with a latched `hardware-fault`, torque off, and returns its summary.
fn assert_hardware_fault(sut: &RunResult) -> Value {
    assert_ne!(sut.code, 0, "a faulted run exits non-zero: {}", sut.stderr);
    let j = sut.summary().clone();
    let f = first_fault(&j);
    assert_eq!(f["reason"], "hardware-fault", "{j}");
    assert_eq!(f["code"].as_u64(), Some(HARDWARE_FAULT_CODE), "{j}");
    // hardware-fault is a category 0 stop (docs/SAFETY.md): a faulted drive cannot hold the
    // robot, so the gate turns the torque off at once instead of the safe stop.
    assert_eq!(j["final_state"], "torque-off", "{j}");
    j
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_a_drive_faults_mid_run_expect_hardware_fault_within_2_samples_and_drives_disabled() {
    delta_tests::require_root();
    let veth = VethPair::new("fd");
    let label = "ethercat drive fault";
    let r = conclusive_within(label, MAX_ATTEMPTS, |_| {
        let r = tapped_run(
            &veth,
            "ecat-drive-fault",
            "3",
            &["--drive-fault-after-ms", "1000"],
            |_, _| None,
        );
        let Some(at) = r.seen.fault_at_ns else {
            let why = ethercat_disturbed(&r.sut, "the run ended before the injection")
                .unwrap_or_else(|| {
                    panic!(
                        "no fault and no injection: {}\n{}",
                        r.sut.stdout, r.seen.text
                    )
                });
            return Attempt::Preempted(why);
        };
        // A fault latched for a sample published before the injection: not its reaction.
        if let Some(why) = r.faulted_before(at, "a fault before the injection") {
            return Attempt::Preempted(why);
        }
        Attempt::Conclusive(r)
    });
    let j = assert_hardware_fault(&r.sut);
    delta_tests::assert_torque_kept(&j);
    assert!(
        r.sut.stderr.contains("(axis 1) reports a fault"),
        "the plant names the drive's fault: {}",
        r.sut.stderr
    );
    let at = r.seen.fault_at_ns.expect("injected");
    let f = first_fault(&j);
    // The emulator's drive, like a real one, returns the inputs it latched before the frame:
    // the fault is in a frame after the one that carried the injection (the torque frame of
    // the same period, or the next sampling frame): the first or second sample after it.
    let (before, flagged, n) = r.tap.assert_flagged_within(
        at,
        2,
        f["cycle"].as_u64().expect("cycle"),
        "ethercat drive fault",
    );
    // The drive's link is up: the torque off reached the drives, the plant applied zero.
    assert!(
        r.tap
            .sensor
            .iter()
            .any(|s| s.seq > flagged.seq && s.tau_nm == [0.0; 3]),
        "the plant never applied zero torque after the fault: {}",
        r.tap.around(flagged.seq, 5)
    );
    report_fault(label, &j);
    println!(
        "ETHERCAT DRIVE FAULT: injected after sample {} (#{}), first flagged sample {} (#{}), \
         sample {n} of those published after; fault latched for cycle {}, detected in cycle {}",
        before.seq,
        before.published,
        flagged.seq,
        flagged.published,
        f["cycle"],
        f["detected_cycle"]
    );
    // The drives were quick-stopped then disabled: every drive's last controlword is disable
    // voltage, the healthy ones got the quick stop after enable operation, and no fault reset
    // was ever sent to the faulted one.
    r.seen.assert_disabled_after_the_run(&[0, 2]);
    drop(veth);
}

/// The drives' end of the veth set down mid-run (SIOCSIFFLAGS in the drives' namespace,
/// between two time stamps): the first frame lost after it finds the carrier gone (the dead
/// link: `LINK_DOWN`), and that period's sample carries the fault. Judged in samples the
/// plant published after the link went down (at most 3: by the rule, the first sample read
/// after it; a frame in flight at the cut can make it the second), not in wall-clock cycles.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_link_goes_down_mid_run_expect_hardware_fault_within_3_samples_and_the_stack_stopped() {
    delta_tests::require_root();
    let veth = VethPair::new("ld");
    let label = "ethercat link down";
    let r = conclusive_within(label, MAX_ATTEMPTS, |_| {
        let _ = veth.set_slave_up(true);
        let r = tapped_run(&veth, "ecat-link-down", "4", &[], |t0, tap| {
            // 0.5 s into the loop (the enable is over before its first cycle).
            let at = t0 + 500_000_000;
            while monotonic_ns() < at {
                std::thread::sleep(Duration::from_millis(5));
            }
            assert!(
                tap.wait_for_samples(Duration::from_secs(5)),
                "the tap saw no sample"
            );
            Some(veth.in_netns(|| {
                let before = monotonic_ns();
                delta_tests::set_interface_down(&veth.slave);
                (before, monotonic_ns())
            }))
        });
        let (t_down, _) = r.window.expect("the link's cut");
        if let Some(why) = r.faulted_before(t_down, "a fault before the link went down") {
            return Attempt::Preempted(why);
        }
        Attempt::Conclusive(r)
    });
    let j = assert_hardware_fault(&r.sut);
    assert!(
        r.sut.stderr.contains("the link is down"),
        "the plant's fault text names the dead link: {}",
        r.sut.stderr
    );
    let (t_down, t_up) = r.window.expect("the link's cut");
    let f = first_fault(&j);
    let (before, flagged, n) =
        r.tap
            .assert_flagged_within(t_down, 3, f["cycle"].as_u64().expect("cycle"), label);
    report_fault(label, &j);
    println!(
        "ETHERCAT LINK DOWN: cut between monotonic {t_down} and {t_up} ns, after sample {} \
         (#{}); first flagged sample {} (#{}), sample {n} of those published after; fault latched for \
         cycle {}, detected in cycle {}; {:?}; the plant's last sample {} (torque off \
         acknowledged: {}; a dead link: the drives could not be sent the zero)",
        before.seq,
        before.published,
        flagged.seq,
        flagged.published,
        f["cycle"],
        f["detected_cycle"],
        FrameLosses::of(&r.sut.stderr),
        j["plant_applied"],
        j["torque_off_acknowledged"]
    );
    drop(veth);
}

/// Frames lost on the wire mid-run, the link up (the emulator leaves `N` frames in a row
/// unanswered, `--drop-frames`, from the first sampling frame 1 s after the drives were
/// enabled): each is a missed cycle, not a fault, below `safety.max_consecutive_misses` (20)
/// periods in a row.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_3_frames_in_a_row_are_lost_mid_run_expect_missed_cycles_counted_and_a_clean_run() {
    delta_tests::require_root();
    let veth = VethPair::new("fl");
    let label = "ethercat 3 frames lost";
    let r = conclusive_within(label, MAX_ATTEMPTS, |_| {
        let r = tapped_run(
            &veth,
            "ecat-lost-3",
            "1",
            &[
                "--start-pose",
                "start",
                "--drop-frames-after-ms",
                "1000",
                "--drop-frames",
                "3",
            ],
            |_, _| None,
        );
        if r.sut.code != 0
            && let Some(why) = ethercat_disturbed(&r.sut, label)
        {
            return Attempt::Preempted(why);
        }
        Attempt::Conclusive(r)
    });
    assert_eq!(
        r.sut.code, 0,
        "stdout {}\nstderr {}\nemulator {}",
        r.sut.stdout, r.sut.stderr, r.seen.text
    );
    let j = r.sut.summary();
    assert_eq!(j["faults"].as_array().map(Vec::len), Some(0), "{j}");
    assert_eq!(j["final_state"], "finished", "{j}");
    let (n, at) = r
        .seen
        .dropped
        .unwrap_or_else(|| panic!("the emulator dropped nothing: {}", r.seen.text));
    assert_eq!(n, 3, "{}", r.seen.text);
    // In the samples: periods without a reading right after the last sample before the drop
    // (the 3 frames are the sampling frame of a period, the torque frame of the controller's
    // stale command for it, the next sampling frame: 2 periods; up to 3), no sample lost on
    // the way (the next sample is the plant's next publication).
    let before = *r.tap.last_before(at).expect("a sample before the drop");
    let next = *r
        .tap
        .sensor
        .iter()
        .find(|s| s.published == before.published + 1)
        .expect("the sample after the drop");
    let without = next.seq - before.seq - 1;
    assert!(
        (1..=3).contains(&without),
        "{without} periods without a reading after sample {}: {}",
        before.seq,
        r.tap.around(before.seq, 6)
    );
    // The plant counted them (its exit line): every dropped frame lost, the periods in a row.
    let losses = FrameLosses::of(&r.sut.stderr)
        .unwrap_or_else(|| panic!("no frame loss line: {}", r.sut.stderr));
    assert!(
        losses.sampling >= without && losses.sampling + losses.torque >= 3,
        "the plant did not count the 3 lost frames: {losses:?}"
    );
    assert!((without..20).contains(&losses.longest_run), "{losses:?}");
    println!(
        "ETHERCAT 3 FRAMES LOST: after sample {} the next was {} ({without} periods without a \
         reading); plant: {losses:?}; cycles late {} missed {}",
        before.seq, next.seq, j["cycles_late"], j["cycles_missed"]
    );
    drop(veth);
}

/// 60 frames in a row lost on the wire, the link up: the periods without a reading (both of
/// a period's frames are lost: the sampling frame, and the torque frame of the controller's
/// stale command, which answers the last sample it had) run past
/// `safety.max_consecutive_misses` (20). Two monitors count the same periods: the gate's
/// deadline streak (each stale command is late by its sample's time, `safety.deadline_us`) and
/// the driver's lost-frame rule (the 20th period with a lost frame, `FRAME_LOST`, once that
/// period's sampling frame has waited its 500 us, `hardware.ethercat.frame_timeout_us`). The
/// stale command of the 20th period comes before its sampling frame's deadline (the controller
/// waits `realtime.sensor_wait_us` for a sample), so the gate's `deadline-misses` normally
/// latches first, for the streak's cycle; `hardware-fault` for the 20th period's sample
/// would be as right (a stall of the controller can make it first). Both are asserted
/// exactly, both stop the run; the plant's own rule latches `FRAME_LOST` either way (its
/// fault text names it), and the drives end disabled once the frames come back.
#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_60_frames_in_a_row_are_lost_mid_run_expect_the_stop_at_the_20th_period_and_drives_disabled()
{
    delta_tests::require_root();
    let veth = VethPair::new("fm");
    let label = "ethercat 60 frames lost";
    let limit = u64::from(StackConfig::default().safety.max_consecutive_misses);
    let r = conclusive_within(label, MAX_ATTEMPTS, |_| {
        let r = tapped_run(
            &veth,
            "ecat-lost-60",
            "2",
            &[
                "--start-pose",
                "start",
                "--drop-frames-after-ms",
                "1000",
                "--drop-frames",
                "60",
            ],
            |_, _| None,
        );
        let Some((_, at)) = r.seen.dropped else {
            let why = ethercat_disturbed(&r.sut, "the run ended before the drop")
                .unwrap_or_else(|| panic!("no fault and no drop: {}", r.seen.text));
            return Attempt::Preempted(why);
        };
        if let Some(why) = r.faulted_before(at, "a fault before the drop") {
            return Attempt::Preempted(why);
        }
        Attempt::Conclusive(r)
    });
    let (n, at) = r.seen.dropped.expect("dropped");
    assert_eq!(n, 60, "{}", r.seen.text);
    assert_ne!(r.sut.code, 0, "{}", r.sut.stdout);
    let j = r.sut.summary();
    delta_tests::assert_torque_kept(j);
    let f = first_fault(j);
    let before = *r.tap.last_before(at).expect("a sample before the drop");
    // The first period without a reading is the one after the last sample.
    let first_lost = before.seq + 1;
    let last_of_streak = first_lost + limit - 1;
    match f["reason"].as_str() {
        Some("deadline-misses") => {
            // Latched for the streak's cycle: the command that made it `limit` long (the
            // controller answers each period without a sample with a stale command, late by
            // the gate's clock: the 20th, `last_of_streak`), or the first cycle without a
            // command if it came to that by time alone. Never before the 20th period.
            let cycle = f["cycle"].as_u64().expect("cycle");
            assert!(
                (first_lost..=last_of_streak).contains(&cycle),
                "latched for cycle {cycle}, not in the streak {first_lost}..={last_of_streak}: {j}"
            );
            assert!(
                f["detected_cycle"].as_u64().expect("detected_cycle") >= last_of_streak,
                "detected before the streak's 20th period: {j}"
            );
            assert_eq!(
                f["message"],
                format!("{limit} consecutive late or missed cycles"),
                "{j}"
            );
        }
        Some("hardware-fault") => {
            // The 20th period's sample, the first the plant flagged.
            assert_eq!(f["cycle"].as_u64(), Some(last_of_streak), "{j}");
            let flagged = r.tap.first_hardware_fault().expect("a flagged sample");
            assert_eq!(
                flagged.seq,
                last_of_streak,
                "{}",
                r.tap.around(flagged.seq, 3)
            );
        }
        _ => panic!("neither of the two monitors of the lost periods latched first: {j}"),
    }
    assert_ne!(j["final_state"], "finished", "{j}");
    // The periods before the 20th are missed cycles within the tolerance: the controller's
    // stale commands (the last command held) go through. None from the 20th on.
    let normal: Vec<_> = r
        .tap
        .torque
        .iter()
        .filter(|g| g.mode == TorqueMode::Normal as u32 && g.seq >= last_of_streak)
        .collect();
    assert!(
        normal.is_empty(),
        "normal torques from the streak's 20th period ({last_of_streak}) on: {normal:?}"
    );
    // The plant's own rule latched too, naming the run of lost periods (its longest).
    let run = r
        .sut
        .stderr
        .lines()
        .find_map(|l| delta_tests::number_after(l, "frames were lost (not back within 500 us) in"))
        .unwrap_or_else(|| panic!("the plant's FRAME_LOST text: {}", r.sut.stderr));
    assert!(run >= limit, "{run} periods: {}", r.sut.stderr);
    let losses = FrameLosses::of(&r.sut.stderr).expect("the plant's frame losses");
    assert!(losses.longest_run >= limit, "{losses:?}");
    report_fault(label, j);
    println!(
        "ETHERCAT 60 FRAMES LOST: last sample {} before the drop; first fault {} for cycle {}, \
         detected in cycle {}; plant: {losses:?}",
        before.seq, f["reason"], f["cycle"], f["detected_cycle"]
    );
    r.seen.assert_disabled_after_the_run(&[0, 1, 2]);
    drop(veth);
}

/// A start-up refusal: non-zero exit, stderr naming `must_mention`, nothing moved, no process
/// left. A start the machine made fail before the refusal (the bus timed out: replies later
/// than `startup_frame_timeout_ms` x 3 during discovery or the SDOs, 300 ms by default, a
/// stall of this shared VM, with none of the expected message) is inconclusive and retried,
/// at most `MAX_ATTEMPTS`. (Before start-up frames had a deadline of their own, the
/// cycle's 6 ms, CI's machine failed every discovery so, 9 of 9.)
fn refused_at_start(tag: &str, emulator: &[&str], must_mention: &[&str]) -> Option<Seen> {
    delta_tests::require_root();
    let veth = VethPair::new(tag);
    let label = format!("ethercat refused {tag}");
    let (sut, seen) = conclusive_within(&label, MAX_ATTEMPTS, |_| {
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
    let (sut, seen) = conclusive_within("ethercat fault reset", MAX_ATTEMPTS, |_| {
        let drives = VirtualDrives::spawn(&veth, &["--start-in-fault"]);
        let inst = unique_instance("ecat-fault-reset");
        let mut args = ethercat_run_args(&veth.master, &inst, "2");
        args.push("--fault-reset");
        let sut = run(&args);
        let seen = Seen::parse(&drives.finish());
        assert!(stack_processes(&inst).is_empty(), "processes left");
        // A fault of the machine's (a timing fault the stack counted, or a run of lost
        // frames) is retried; any other fails the test.
        if let Some(why) = ethercat_disturbed(&sut, "the run faulted") {
            return Attempt::Preempted(why);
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
    for (mode, why) in [
        ("fixed", "it accepted the mapping SDOs and kept its own"),
        ("refuse", "it refused the PDO mapping (SDO 0x1c12:0 write"),
    ] {
        let label = format!("ethercat {mode} pdo");
        let (sut, seen) = conclusive_within(&label, MAX_ATTEMPTS, |_| {
            let drives = VirtualDrives::spawn(&veth, &["--pdo", mode]);
            let inst = unique_instance("ecat-fixed-pdo");
            let sut = run(&ethercat_run_args(&veth.master, &inst, "1"));
            let seen = Seen::parse(&drives.finish());
            assert!(stack_processes(&inst).is_empty(), "processes left");
            if let Some(why) = ethercat_disturbed(&sut, "the run faulted") {
                return Attempt::Preempted(why);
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
