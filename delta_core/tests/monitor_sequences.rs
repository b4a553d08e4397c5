//! Deterministic sequence tests of the safety monitor (`delta_core::safety::Monitor`): every
//! fault path, fed event by event, with no process, no clock and no retry. The multi-process
//! tests (`tests/tests/faults.rs`) prove the same reactions end to end.

use delta_core::config::{SafeStopConfig, StackConfig};
use delta_core::dynamics::DeltaModel;
use delta_core::plant::Plant;
use delta_core::safety::limiter::FaultReason;
use delta_core::safety::monitor::{
    Action, CommandIn, DeathIn, Evidence, Input, Monitor, MonitorConfig, Phase, SensorIn, Step,
};

/// Realtime T0, ns.
const T0: u64 = 5_000_000_000;
/// The default period, ns.
const P: u64 = 1_000_000;
/// Arrival of a command after its sample: within the default 500 us deadline, ns.
const ON_TIME: u64 = 100_000;
/// Arrival of a command after its sample: beyond the default deadline, ns.
const LATE: u64 = 700_000;

fn t(k: u64) -> u64 {
    T0 + k * P
}

/// A physically valid joint configuration (the plant's first measurement).
fn q_home() -> [f64; 3] {
    let y = Plant::new(&StackConfig::paper_protocol())
        .unwrap()
        .measure();
    [y[0], y[1], y[2]]
}

fn realtime(cfg: &StackConfig) -> Monitor {
    Monitor::new(
        MonitorConfig {
            motion: None,
            applied: None,
            ..MonitorConfig::realtime(cfg, T0)
        },
        DeltaModel::new(&cfg.robot),
    )
}

fn lockstep(cfg: &StackConfig) -> Monitor {
    Monitor::new(
        MonitorConfig {
            motion: None,
            applied: None,
            ..MonitorConfig::lockstep(cfg, 10_000_000_000)
        },
        DeltaModel::new(&cfg.robot),
    )
}

fn sample(k: u64, t_sample_ns: u64) -> Input {
    Input::Sensor(SensorIn {
        seq: k,
        t_sample_ns,
        q_rad: q_home(),
        watchdog_tripped: false,
        ..SensorIn::default()
    })
}

fn cmd(k: u64, t_sample_ns: u64, tau_nm: [f64; 3]) -> Input {
    Input::Command(CommandIn {
        seq: k,
        t_sample_ns,
        tau_nm,
        law_error: false,
        stale: false,
    })
}

const TAU_OK: [f64; 3] = [1.0, -2.0, 3.0];

/// One realtime wake-up for cycle k: sample k, command k arriving `delay_ns` after it, then
/// the tick and the answer. Returns the command's step and the answer's action.
fn rt_cycle(sut: &mut Monitor, k: u64, delay_ns: u64, tau_nm: [f64; 3]) -> (Step, Action) {
    let now = t(k) + delay_ns;
    sut.step(now, sample(k, t(k)));
    let c = sut.step(now, cmd(k, t(k), tau_nm));
    sut.step(now, Input::Tick);
    let a = sut.step(now, Input::Answer).action;
    (c, a)
}

/// Runs cycles `from..to` clean (on time, `TAU_OK`); asserts each is forwarded unchanged.
fn rt_clean(sut: &mut Monitor, from: u64, to: u64) {
    for k in from..to {
        let (c, a) = rt_cycle(sut, k, ON_TIME, TAU_OK);
        assert_eq!(
            c.action,
            Action::Forward {
                seq: k,
                tau_nm: TAU_OK,
                clamped: false
            },
            "cycle {k}"
        );
        assert_eq!(a, Action::Hold);
        assert_eq!(c.fault, None);
    }
}

/// Realtime safe stop: answers sample k at `t(k) + delay_ns` for k in `from..`, until torque
/// off; returns (safe-stop answers, the cycle answered with torque off).
fn rt_answer_until_off(sut: &mut Monitor, from: u64, delay_ns: u64) -> (u64, u64) {
    let mut safe = 0;
    for k in from..from + 100_000 {
        let now = t(k) + delay_ns;
        sut.step(now, sample(k, t(k)));
        sut.step(now, Input::Tick);
        match sut.step(now, Input::Answer).action {
            Action::SafeStop { seq, tau_nm, .. } => {
                assert_eq!(seq, k);
                assert!(tau_nm.iter().all(|v| v.is_finite() && v.abs() <= 23.0));
                safe += 1;
            }
            Action::TorqueOff { seq, .. } => return (safe, seq),
            a => panic!("cycle {k}: {a:?} in a safe stop"),
        }
    }
    panic!("no torque off");
}

#[test]
fn when_commands_are_on_time_and_within_the_limit_expect_each_forwarded_unchanged() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 200);
    let c = sut.counts();
    assert_eq!(
        (c.completed, c.late, c.missed, c.consecutive),
        (200, 0, 0, 0)
    );
    assert_eq!(sut.phase(), Phase::Running);
    assert!(!sut.run_over(t(199)));
}

#[test]
fn when_a_command_is_within_the_tolerance_over_the_limit_expect_clamped_and_one_note_per_run() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    let (c, _) = rt_cycle(&mut sut, 0, ON_TIME, [23.5, 0.0, -23.9]);
    assert_eq!(
        c.action,
        Action::Forward {
            seq: 0,
            tau_nm: [23.0, 0.0, -23.0],
            clamped: true
        }
    );
    let note = c.notes.clamp.expect("the first clamp of a run is noted");
    assert_eq!((note.cycle, note.joint, note.tau_cmd_nm), (0, 0, 23.5));
    let (c, _) = rt_cycle(&mut sut, 1, ON_TIME, [23.5, 0.0, 0.0]);
    assert_eq!(c.notes.clamp, None, "the same run of clamps");
    rt_clean(&mut sut, 2, 3);
    let (c, _) = rt_cycle(&mut sut, 3, ON_TIME, [0.0, 24.0, 0.0]);
    assert_eq!(c.notes.clamp.map(|n| n.joint), Some(1), "a new run");
    assert_eq!(sut.counts().clamped, 3);
    assert_eq!(sut.fault(), None);
}

#[test]
fn when_a_command_is_nan_expect_non_finite_latched_at_its_cycle_and_nothing_forwarded() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 300);
    let (c, a) = rt_cycle(&mut sut, 300, ON_TIME, [f64::NAN, 0.0, 0.0]);
    assert_eq!(c.action, Action::Hold);
    assert!(c.latched);
    let f = c.fault.unwrap();
    assert_eq!(
        (f.reason, f.cycle, f.joint()),
        (FaultReason::NonFiniteTorque, 300, Some(0))
    );
    assert!(c.notes.safe_stop_started);
    // Sample 300 is answered at once with the safe-stop torque.
    assert!(matches!(a, Action::SafeStop { seq: 300, .. }), "{a:?}");
    assert_eq!(sut.phase(), Phase::SafeStop);
    // Later commands are counted, never forwarded.
    let (c, _) = rt_cycle(&mut sut, 301, ON_TIME, TAU_OK);
    assert_eq!(c.action, Action::Hold);
    assert!(!c.latched);
    // The latch holds the first fault (compared by reason and cycle: its value is NaN).
    assert_eq!(
        c.fault.map(|g| (g.reason, g.cycle)),
        Some((f.reason, f.cycle))
    );
}

#[test]
fn when_a_command_is_infinite_expect_non_finite_latched_on_that_joint() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    let (c, _) = rt_cycle(&mut sut, 0, ON_TIME, [0.0, f64::INFINITY, 0.0]);
    let f = c.fault.unwrap();
    assert_eq!(
        (f.reason, f.cycle, f.joint()),
        (FaultReason::NonFiniteTorque, 0, Some(1))
    );
}

#[test]
fn when_a_command_is_far_over_the_limit_expect_torque_limit_exceeded_with_its_value() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 10);
    let (c, _) = rt_cycle(&mut sut, 10, ON_TIME, [0.0, 0.0, 1e6]);
    assert_eq!(c.action, Action::Hold);
    let f = c.fault.unwrap();
    assert_eq!(
        (f.reason, f.cycle, f.joint(), f.value()),
        (FaultReason::TorqueLimitExceeded, 10, Some(2), 1e6)
    );
    assert_eq!(f.to_string(), "joint 2: commanded 1000000 N m");
}

#[test]
fn when_the_law_reports_an_error_expect_controller_error_latched() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    sut.step(t(0), sample(0, t(0)));
    let c = sut.step(
        t(0) + ON_TIME,
        Input::Command(CommandIn {
            seq: 0,
            t_sample_ns: t(0),
            tau_nm: TAU_OK,
            law_error: true,
            stale: false,
        }),
    );
    assert_eq!(c.action, Action::Hold);
    assert_eq!(
        c.fault.map(|f| f.reason),
        Some(FaultReason::ControllerError)
    );
}

#[test]
fn when_max_commands_in_a_row_are_late_expect_deadline_misses_latched_at_the_last_one() {
    let cfg = StackConfig::paper_protocol();
    let max = u64::from(cfg.safety.max_consecutive_misses);
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 100);
    for k in 100..100 + max - 1 {
        let (c, _) = rt_cycle(&mut sut, k, LATE, TAU_OK);
        // A late command is still gated and forwarded: a late torque beats none.
        assert!(matches!(c.action, Action::Forward { .. }), "cycle {k}");
        assert_eq!(c.notes.late.is_some(), k == 100, "one note per streak");
    }
    let last = 100 + max - 1;
    let (c, _) = rt_cycle(&mut sut, last, LATE, TAU_OK);
    assert_eq!(c.action, Action::Hold);
    let f = c.fault.unwrap();
    assert_eq!((f.reason, f.cycle), (FaultReason::DeadlineMisses, last));
    assert_eq!(f.evidence, Evidence::MissStreak { cycles: max });
    assert_eq!(sut.counts().late, max);
}

#[test]
fn when_a_late_streak_is_broken_by_an_on_time_command_expect_no_fault() {
    let cfg = StackConfig::paper_protocol();
    let max = u64::from(cfg.safety.max_consecutive_misses);
    let mut sut = realtime(&cfg);
    for round in 0..5 {
        let from = round * max;
        for k in from..from + max - 1 {
            rt_cycle(&mut sut, k, LATE, TAU_OK);
        }
        rt_cycle(&mut sut, from + max - 1, ON_TIME, TAU_OK);
        assert_eq!(sut.counts().consecutive, 0);
    }
    assert_eq!(sut.fault(), None);
    assert_eq!(sut.counts().late, 5 * (max - 1));
}

#[test]
fn when_commands_stop_coming_expect_deadline_misses_once_max_deadlines_passed() {
    let cfg = StackConfig::paper_protocol();
    let max = u64::from(cfg.safety.max_consecutive_misses);
    let deadline = cfg.safety.deadline_us * 1000;
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 100);
    // Samples keep coming; commands 100.. never do. Just after the deadline of cycle k,
    // cycles 100..=k are missed: the streak is complete when k = 100 + max - 1.
    for k in 100..100 + max - 1 {
        sut.step(t(k), sample(k, t(k)));
        assert_eq!(
            sut.step(t(k) + deadline + 1, Input::Tick).fault,
            None,
            "cycle {k}"
        );
    }
    let c = sut.step(t(100 + max - 1) + deadline + 1, Input::Tick);
    let f = c.fault.unwrap();
    assert_eq!((f.reason, f.cycle), (FaultReason::DeadlineMisses, 100));
    assert_eq!(f.evidence, Evidence::MissStreak { cycles: max });
    assert_eq!(f.detected_cycle, 100 + max - 1);
}

#[test]
fn when_the_next_deadline_is_asked_expect_the_first_open_cycles_deadline() {
    let cfg = StackConfig::paper_protocol();
    let deadline = cfg.safety.deadline_us * 1000;
    let mut sut = realtime(&cfg);
    assert_eq!(sut.next_deadline_ns(T0), Some(t(0) + deadline + 1));
    rt_clean(&mut sut, 0, 3);
    assert_eq!(sut.next_deadline_ns(t(3)), Some(t(3) + deadline + 1));
    // Cycles 3 and 4 overdue: the next one to pass is cycle 5's.
    assert_eq!(
        sut.next_deadline_ns(t(4) + deadline + 1),
        Some(t(5) + deadline + 1)
    );
    assert_eq!(lockstep(&cfg).next_deadline_ns(0), None);
}

#[test]
fn when_the_plant_stops_publishing_expect_plant_dead_after_the_sensor_timeout_and_torque_off() {
    let cfg = StackConfig::paper_protocol();
    let timeout = cfg.safety.sensor_timeout_ms * 1_000_000;
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 300);
    let last_sample_at = t(299) + ON_TIME;
    // The controller goes on commanding (stale): only the plant is silent.
    let mut k = 300;
    loop {
        let now = t(k) + ON_TIME;
        sut.step(now, cmd(k, t(k), TAU_OK));
        let s = sut.step(now, Input::Tick);
        if now - last_sample_at <= timeout {
            assert_eq!(s.fault, None, "cycle {k}");
        } else {
            let f = s.fault.unwrap();
            assert_eq!((f.reason, f.cycle), (FaultReason::PlantDead, k + 1));
            assert_eq!(
                f.evidence,
                Evidence::PlantSilent {
                    silent_ns: now - last_sample_at
                }
            );
            assert_eq!(k, 300 + cfg.safety.sensor_timeout_ms);
            break;
        }
        k += 1;
    }
    // Category 0: torque off at once, answering the last sample it had.
    assert_eq!(sut.phase(), Phase::TorqueOff);
    let a = sut.step(t(k) + ON_TIME, Input::Answer).action;
    assert_eq!(
        a,
        Action::TorqueOff {
            seq: 299,
            t_sample_ns: t(299)
        }
    );
    // Nobody acknowledges it: the wait ends after the acknowledgement timeout.
    assert!(!sut.is_done());
    let ack_ns = cfg.safety.ack_timeout_ms * 1_000_000;
    let s = sut.step(t(k) + ON_TIME + ack_ns, Input::Answer);
    assert_eq!(s.notes.off_acknowledged, Some(false));
    assert!(sut.is_done());
}

/// A sample that acknowledges the torque off (mode off, zero applied, under message
/// `gate_seq`).
fn ack_sample(k: u64, gate_seq: u64) -> Input {
    Input::Sensor(SensorIn {
        seq: k,
        t_sample_ns: t(k),
        q_rad: q_home(),
        applied_gate_seq: Some(gate_seq),
        applied_off: true,
        ..SensorIn::default()
    })
}

#[test]
fn when_the_controller_is_silent_expect_controller_silent_after_its_timeout_and_safe_stop() {
    let mut cfg = StackConfig::paper_protocol();
    cfg.safety.max_consecutive_misses = 10_000; // only the silence is under test
    let timeout = cfg.safety.controller_timeout_ms * 1_000_000;
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 100);
    let last_cmd_at = t(99) + ON_TIME;
    let mut k = 100;
    let fault = loop {
        let now = t(k) + ON_TIME;
        sut.step(now, sample(k, t(k)));
        let s = sut.step(now, Input::Tick);
        if let Some(f) = s.fault {
            assert!(now - last_cmd_at > timeout);
            assert!(now - P - last_cmd_at <= timeout, "not one period late");
            break f;
        }
        k += 1;
    };
    assert_eq!(
        (fault.reason, fault.cycle),
        (FaultReason::ControllerSilent, 100)
    );
    assert_eq!(fault.to_string(), "no torque_cmd for 51 ms");
    assert_eq!(sut.phase(), Phase::SafeStop);
}

#[test]
fn when_the_run_has_just_started_expect_no_silence_before_the_timeouts() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = realtime(&cfg);
    // No command, no sample yet; only the deadline streak may speak first (20 cycles).
    for k in 0..19 {
        assert_eq!(sut.step(t(k) + ON_TIME, Input::Tick).fault, None);
    }
}

#[test]
fn when_lockstep_waits_for_the_peer_timeout_expect_controller_silent_at_that_cycle() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = lockstep(&cfg);
    for k in 0..7 {
        sut.step(k * P, sample(k, 0));
        assert!(matches!(
            sut.step(k * P, cmd(k, k * P, TAU_OK)).action,
            Action::Forward { .. }
        ));
    }
    let slice = 50_000_000;
    let mut waited = 0;
    let f = loop {
        waited += slice;
        let s = sut.step(7 * P, Input::Waited { waited_ns: waited });
        if let Some(f) = s.fault {
            break f;
        }
    };
    assert_eq!(waited, 10_000_000_000);
    assert_eq!(
        (f.reason, f.cycle, f.detected_cycle),
        (FaultReason::ControllerSilent, 7, 7)
    );
    assert_eq!(f.to_string(), "no torque_cmd 7 for 10 s");
}

fn death(reason: FaultReason, finished: bool) -> Input {
    Input::Death(DeathIn { reason, finished })
}

#[test]
fn when_the_controller_dies_expect_controller_dead_at_the_first_uncommanded_cycle_and_safe_stop() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 300);
    let s = sut.step(t(300) + 2 * P, death(FaultReason::ControllerDead, false));
    let f = s.fault.unwrap();
    assert_eq!(
        (f.reason, f.cycle, f.detected_cycle),
        (FaultReason::ControllerDead, 300, 302)
    );
    assert!(s.notes.safe_stop_started);
    assert_eq!(sut.phase(), Phase::SafeStop);
}

#[test]
fn when_the_plant_dies_expect_plant_dead_and_torque_off_at_once() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 300);
    let s = sut.step(t(300), death(FaultReason::PlantDead, false));
    assert_eq!(s.fault.map(|f| f.reason), Some(FaultReason::PlantDead));
    let off = s.notes.torque_off.unwrap();
    assert_eq!((off.cycle, off.reason), (300, Some(FaultReason::PlantDead)));
    assert!(!s.notes.safe_stop_started);
    assert!(matches!(
        sut.step(t(300), Input::Answer).action,
        Action::TorqueOff { seq: 299, .. }
    ));
}

#[test]
fn when_a_child_exits_zero_once_the_last_cycle_is_due_expect_the_end_of_the_run_not_a_death() {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.duration_s = 0.1; // 100 cycles
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 99);
    // Early, exit 0 is a death.
    let mut early = realtime(&cfg);
    rt_clean(&mut early, 0, 50);
    let s = early.step(t(50), death(FaultReason::PlantDead, true));
    assert_eq!(s.fault.map(|f| f.reason), Some(FaultReason::PlantDead));
    // Once the last cycle is due, exit 0 is the end of the run.
    let s = sut.step(t(99), death(FaultReason::PlantDead, true));
    assert_eq!(s.fault, None);
    // After every command, any death is.
    rt_clean(&mut sut, 99, 100);
    assert!(sut.run_over(t(100)));
    assert_eq!(
        sut.step(t(100), death(FaultReason::ControllerDead, false))
            .fault,
        None
    );
}

#[test]
fn when_the_recorder_dies_expect_no_fault_unless_it_is_required() {
    let mut cfg = StackConfig::paper_protocol();
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 10);
    let s = sut.step(t(10), death(FaultReason::RecorderDead, false));
    assert!(s.notes.recorder_lost);
    assert_eq!(s.fault, None);
    rt_clean(&mut sut, 10, 20);

    cfg.recorder.required = true;
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 10);
    let s = sut.step(t(10), death(FaultReason::RecorderDead, false));
    assert!(!s.notes.recorder_lost);
    assert_eq!(
        s.fault.map(|f| (f.reason, f.cycle)),
        Some((FaultReason::RecorderDead, 10))
    );
    assert_eq!(sut.phase(), Phase::SafeStop);
}

#[test]
fn when_a_sample_carries_the_plants_watchdog_flag_expect_plant_watchdog_at_that_sample() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 40);
    let s = sut.step(
        t(40),
        Input::Sensor(SensorIn {
            seq: 40,
            t_sample_ns: t(40),
            q_rad: q_home(),
            watchdog_tripped: true,
            ..SensorIn::default()
        }),
    );
    let f = s.fault.unwrap();
    assert_eq!((f.reason, f.cycle), (FaultReason::PlantWatchdog, 40));
    // The command of that cycle is not forwarded.
    assert_eq!(
        sut.step(t(40) + ON_TIME, cmd(40, t(40), TAU_OK)).action,
        Action::Hold
    );
}

#[test]
fn when_a_sample_carries_the_hardware_fault_flag_expect_torque_off_acknowledged_under_the_flag() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 40);
    let faulted = |k: u64, ack: Option<u64>| {
        Input::Sensor(SensorIn {
            seq: k,
            t_sample_ns: t(k),
            q_rad: q_home(),
            hardware_fault: true,
            applied_gate_seq: ack.or(Some(39)),
            applied_off: ack.is_some(),
            ..SensorIn::default()
        })
    };
    let s = sut.step(t(40), faulted(40, None));
    let f = s.fault.unwrap();
    assert_eq!((f.reason, f.cycle), (FaultReason::HardwareFault, 40));
    assert!(!s.notes.safe_stop_started, "category 0: no safe stop");
    let off_seq = match sut.step(t(40), Input::Answer).action {
        Action::TorqueOff { seq, .. } => seq,
        a => panic!("{a:?} after a hardware fault"),
    };
    // The driver latches the flag: every later sample carries it, the acknowledgement too.
    sut.step(t(41), faulted(41, Some(off_seq)));
    let s = sut.step(t(41), Input::Answer);
    assert_eq!(s.notes.off_acknowledged, Some(true));
    assert!(sut.is_done() && sut.off_acknowledged());
}

#[test]
fn when_a_sample_has_a_non_finite_angle_expect_sensor_invalid_on_that_joint() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    let mut q = q_home();
    q[2] = f64::NAN;
    let s = sut.step(
        t(0),
        Input::Sensor(SensorIn {
            seq: 0,
            t_sample_ns: t(0),
            q_rad: q,
            watchdog_tripped: false,
            ..SensorIn::default()
        }),
    );
    let f = s.fault.unwrap();
    assert_eq!((f.reason, f.joint()), (FaultReason::SensorInvalid, Some(2)));
    // The safe stop's torque from a NaN state is zero, never NaN.
    match sut.step(t(0), Input::Answer).action {
        Action::SafeStop { tau_nm, .. } => assert_eq!(tau_nm, [0.0; 3]),
        a => panic!("{a:?}"),
    }
}

#[test]
fn when_a_stop_is_requested_expect_the_safe_stop_then_torque_off_and_no_fault() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 100);
    let s = sut.step(t(100), Input::StopRequest);
    assert_eq!(s.notes.stop_requested, Some(100));
    // Category 1, and a requested stop is not a fault.
    assert_eq!(s.fault, None);
    assert!(s.notes.safe_stop_started);
    assert_eq!(sut.phase(), Phase::SafeStop);
    assert!(sut.stop_requested());
    // A repeated request (SIGTERM again) changes nothing.
    let again = sut.step(t(100), Input::StopRequest);
    assert_eq!(again.notes, Default::default());
    let (safe, off_at) = rt_answer_until_off(&mut sut, 100, ON_TIME);
    assert!(safe > 0);
    assert!(!sut.is_done(), "done only once the plant acknowledges");
    sut.step(t(off_at + 1), ack_sample(off_at + 1, u64::MAX / 2));
    let s = sut.step(t(off_at + 1), Input::Answer);
    assert_eq!(s.action, Action::Hold);
    assert_eq!(s.notes.off_acknowledged, Some(true));
    assert!(sut.is_done() && sut.off_acknowledged());
    assert_eq!(sut.fault(), None);
}

#[test]
fn when_a_second_sigint_comes_during_the_stop_expect_torque_off_at_once() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 100);
    sut.step(t(100), Input::StopRequest);
    rt_answer_until_off_for(&mut sut, 100, 5);
    let s = sut.step(t(105), Input::StopNow);
    assert!(s.notes.stop_escalated);
    assert_eq!(sut.phase(), Phase::TorqueOff);
    sut.step(t(105), sample(105, t(105)));
    let a = sut.step(t(105), Input::Answer).action;
    assert!(matches!(a, Action::TorqueOff { seq: 105, .. }), "{a:?}");
    assert_eq!(sut.fault(), None);
}

#[test]
fn when_a_stop_is_requested_during_a_safe_stop_expect_the_first_fault_kept_and_the_stop_not_cut_short()
 {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 100);
    rt_cycle(&mut sut, 100, ON_TIME, [f64::NAN; 3]);
    rt_answer_until_off_for(&mut sut, 101, 10);
    let s = sut.step(t(111), Input::StopRequest);
    assert!(!s.latched);
    assert_eq!(
        s.fault.map(|f| f.reason),
        Some(FaultReason::NonFiniteTorque)
    );
    // The safe stop goes on.
    rt_answer_until_off_for(&mut sut, 111, 5);
}

/// Answers `n` safe-stop samples from cycle `from`.
fn rt_answer_until_off_for(sut: &mut Monitor, from: u64, n: u64) {
    for k in from..from + n {
        sut.step(t(k), sample(k, t(k)));
        assert!(matches!(
            sut.step(t(k), Input::Answer).action,
            Action::SafeStop { .. }
        ));
    }
}

fn estop_category_0() -> StackConfig {
    let mut cfg = StackConfig::paper_protocol();
    cfg.safety.estop_category = delta_core::config::EStopCategory::Immediate;
    cfg
}

#[test]
fn when_the_estop_fires_with_category_1_expect_emergency_stop_and_the_safe_stop() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 50);
    let s = sut.step(t(50), Input::EStop);
    assert_eq!(
        s.fault.map(|f| (f.reason, f.cycle)),
        Some((FaultReason::EmergencyStop, 50))
    );
    assert_eq!(sut.phase(), Phase::SafeStop);
}

#[test]
fn when_the_estop_fires_during_a_requested_stop_expect_it_latched() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 50);
    sut.step(t(50), Input::StopRequest);
    let s = sut.step(t(51), Input::EStop);
    assert!(s.latched);
    assert_eq!(s.fault.map(|f| f.reason), Some(FaultReason::EmergencyStop));
    assert_eq!(sut.phase(), Phase::SafeStop);
}

#[test]
fn when_the_estop_fires_with_category_0_expect_emergency_stop_and_torque_off_at_once() {
    let mut sut = realtime(&estop_category_0());
    rt_clean(&mut sut, 0, 50);
    let s = sut.step(t(50), Input::EStop);
    assert_eq!(
        s.fault.map(|f| (f.reason, f.cycle)),
        Some((FaultReason::EmergencyStop, 50))
    );
    assert_eq!(sut.phase(), Phase::TorqueOff);
    assert!(matches!(
        sut.step(t(50), Input::Answer).action,
        Action::TorqueOff { .. }
    ));
}

#[test]
fn when_the_estop_fires_during_a_safe_stop_with_category_0_expect_torque_off_and_the_first_fault_kept()
 {
    let mut sut = realtime(&estop_category_0());
    rt_cycle(&mut sut, 0, ON_TIME, [0.0, 0.0, 1e9]);
    rt_answer_until_off_for(&mut sut, 1, 5);
    let s = sut.step(t(6), Input::EStop);
    assert_eq!(
        s.fault.map(|f| f.reason),
        Some(FaultReason::TorqueLimitExceeded)
    );
    assert_eq!(
        s.notes.torque_off.map(|n| n.reason),
        Some(Some(FaultReason::EmergencyStop))
    );
    sut.step(t(6), sample(6, t(6)));
    assert!(matches!(
        sut.step(t(6), Input::Answer).action,
        Action::TorqueOff { seq: 6, .. }
    ));
}

#[test]
fn when_a_fault_latches_in_realtime_expect_safe_stop_torque_for_the_duration_then_torque_off() {
    let cfg = StackConfig::paper_protocol();
    let SafeStopConfig::GravityDamping { duration_ms, .. } = cfg.safety.safe_stop else {
        panic!("the default is gravity-damping");
    };
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 100);
    // Latched at t(100) + ON_TIME; sample 100 is answered at once.
    let (_, a) = rt_cycle(&mut sut, 100, ON_TIME, [f64::NAN; 3]);
    assert!(matches!(a, Action::SafeStop { seq: 100, .. }));
    let (safe, off_at) = rt_answer_until_off(&mut sut, 101, ON_TIME);
    // Every sample answered at t < t_latch + duration gets the safe-stop torque (one per
    // period: the latch's own sample and the next duration - 1), the next one torque off.
    assert_eq!(1 + safe, duration_ms);
    assert_eq!(off_at, 100 + duration_ms);
    // Torque off is final, and re-sent for every sample until the plant acknowledges it.
    sut.step(t(off_at + 1), sample(off_at + 1, 0));
    let a = sut.step(t(off_at + 1), Input::Answer).action;
    assert!(matches!(a, Action::TorqueOff { .. }));
    assert!(!sut.is_done());
    assert_eq!(
        sut.step(t(off_at + 1), cmd(off_at + 1, t(off_at + 1), TAU_OK))
            .action,
        Action::Hold
    );
}

#[test]
fn when_a_fault_latches_in_lockstep_expect_safe_stop_for_whole_periods_then_torque_off() {
    let mut cfg = StackConfig::paper_protocol();
    cfg.safety.safe_stop = SafeStopConfig::GravityDamping {
        duration_ms: 500,
        damping_nms_per_rad: 0.5,
    };
    let mut sut = lockstep(&cfg);
    for k in 0..300 {
        sut.step(k * P, sample(k, 0));
        sut.step(k * P, cmd(k, k * P, TAU_OK));
    }
    sut.step(300 * P, sample(300, 0));
    let s = sut.step(300 * P, cmd(300, 300 * P, [0.0, f64::NAN, 0.0]));
    assert_eq!(
        s.fault.map(|f| (f.cycle, f.detected_cycle)),
        Some((300, 300))
    );
    // The lockstep gate answers sample k at k * period, once it holds it.
    let mut last_safe = None;
    let mut off = None;
    for k in 300..2000 {
        if k > 300 {
            sut.step(k * P, sample(k, 0));
        }
        match sut.step(k * P, Input::Answer).action {
            Action::SafeStop { seq, .. } => last_safe = Some(seq),
            Action::TorqueOff { seq, .. } => {
                off = Some(seq);
                break;
            }
            a => panic!("{a:?}"),
        }
    }
    // SAFETY.md: a fault at 300 is answered with the safe-stop torque through cycle 799.
    assert_eq!((last_safe, off), (Some(799), Some(800)));
}

#[test]
fn when_the_safe_stop_is_torque_off_expect_torque_off_at_the_first_answer() {
    let mut cfg = StackConfig::paper_protocol();
    cfg.safety.safe_stop = SafeStopConfig::TorqueOff;
    let mut sut = realtime(&cfg);
    let (c, a) = rt_cycle(&mut sut, 0, ON_TIME, [f64::NAN; 3]);
    assert!(!c.notes.safe_stop_started);
    assert!(c.notes.torque_off.is_some());
    assert!(matches!(a, Action::TorqueOff { seq: 0, .. }));
}

#[test]
fn when_no_sample_comes_in_a_safe_stop_expect_no_answer_until_its_end_then_torque_off() {
    let mut sut = realtime(&StackConfig::paper_protocol());
    rt_clean(&mut sut, 0, 10);
    let latch_at = t(10) + ON_TIME;
    sut.step(latch_at, cmd(10, t(10), [f64::NAN; 3]));
    // The plant is silent: nothing to answer, and no torque off before the end.
    assert_eq!(sut.step(latch_at, Input::Answer).action, Action::Hold);
    assert_eq!(
        sut.step(latch_at + 499 * P, Input::Answer).action,
        Action::Hold
    );
    let a = sut.step(latch_at + 500 * P, Input::Answer).action;
    assert_eq!(
        a,
        Action::TorqueOff {
            seq: 9,
            t_sample_ns: t(9)
        }
    );
}

#[test]
fn when_the_plant_is_gone_in_a_lockstep_safe_stop_expect_done_after_the_plant_timeout() {
    let mut sut = lockstep(&StackConfig::paper_protocol());
    sut.step(0, sample(0, 0));
    sut.step(0, cmd(0, 0, [f64::NAN; 3]));
    assert!(matches!(
        sut.step(0, Input::Answer).action,
        Action::SafeStop { .. }
    ));
    let slice = 50_000_000;
    let mut waited = 0;
    let mut offs = 0;
    while !sut.is_done() {
        waited += slice;
        let a = sut.step(P, Input::Waited { waited_ns: waited }).action;
        offs += u32::from(matches!(a, Action::TorqueOff { .. }));
        assert!(waited <= 2_100_000_000);
    }
    // Given up at the plant timeout: torque off sent once, then (nobody acknowledges) done.
    assert_eq!(offs, 1);
    assert_eq!(waited, 2_050_000_000);
    assert_eq!(sut.phase(), Phase::TorqueOff);
}

#[test]
fn when_a_command_is_stale_or_after_the_run_expect_it_ignored() {
    let mut cfg = StackConfig::paper_protocol();
    cfg.run.duration_s = 0.01;
    let mut sut = realtime(&cfg);
    rt_clean(&mut sut, 0, 5);
    let s = sut.step(t(5), cmd(3, t(3), TAU_OK));
    assert!(s.notes.ignored);
    assert_eq!(s.action, Action::Hold);
    let s = sut.step(t(5), cmd(10, t(10), TAU_OK));
    assert!(s.notes.ignored, "cycle 10 of a 10-cycle run");
    // A skipped cycle is missed.
    let (c, _) = rt_cycle(&mut sut, 7, ON_TIME, TAU_OK);
    assert!(matches!(c.action, Action::Forward { seq: 7, .. }));
    assert_eq!(sut.counts().missed, 2);
}

/// A monitor with every check on (motion limits with the run's reference, applied torque).
fn full(cfg: &StackConfig) -> Monitor {
    Monitor::new(
        MonitorConfig::lockstep(cfg, 10_000_000_000),
        DeltaModel::new(&cfg.robot),
    )
    .with_phases(delta_core::phases::PhasePlan::new(cfg).unwrap())
}

/// The reference angles at cycle `k`.
fn q_ref(cfg: &StackConfig, k: u64) -> [f64; 3] {
    let r = delta_core::trajectory::Trajectory::new(&cfg.trajectory, cfg.run.scenario, &cfg.robot)
        .unwrap();
    let q = r.joint(k as f64 * P as f64 * 1e-9).unwrap().q_rad;
    [q[0], q[1], q[2]]
}

/// Lockstep cycle `k` of an honest plant: it applies the last message (`gate_seq`
/// `k - 1`, torque `applied`), the robot at `q`; then command `tau`. Returns the step of the
/// sample and of the command.
fn honest_cycle(
    sut: &mut Monitor,
    k: u64,
    q: [f64; 3],
    applied: Option<[f64; 3]>,
    tau: [f64; 3],
) -> (Step, Step) {
    let s = sut.step(
        k * P,
        Input::Sensor(SensorIn {
            seq: k,
            t_sample_ns: k * P,
            q_rad: q,
            tau_applied_nm: applied.unwrap_or([0.0; 3]),
            applied_gate_seq: applied.map(|_| k - 1),
            applied_off: applied.is_none(),
            ..SensorIn::default()
        }),
    );
    let c = sut.step(k * P, cmd(k, k * P, tau));
    (s, c)
}

#[test]
fn when_everything_is_honest_and_on_the_reference_expect_no_limit_trips() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = full(&cfg);
    let mut applied = None;
    for k in 0..500 {
        let (_, c) = honest_cycle(&mut sut, k, q_ref(&cfg, k), applied, TAU_OK);
        assert!(c.fault.is_none(), "{:?}", c.fault);
        applied = Some(TAU_OK);
    }
}

#[test]
fn when_a_joint_leaves_the_soft_limits_expect_joint_position_limit() {
    let mut cfg = StackConfig::paper_protocol();
    cfg.safety.motion.q_max_rad[1] = q_ref(&cfg, 0)[1] + 0.01;
    let mut sut = full(&cfg);
    honest_cycle(&mut sut, 0, q_ref(&cfg, 0), None, TAU_OK);
    let mut q = q_ref(&cfg, 1);
    q[1] = cfg.safety.motion.q_max_rad[1] + 0.001;
    let (s, _) = honest_cycle(&mut sut, 1, q, Some(TAU_OK), TAU_OK);
    let f = s.fault.expect("latched");
    assert_eq!(
        (f.reason, f.cycle, f.joint()),
        (FaultReason::JointPositionLimit, 1, Some(1))
    );
    assert_eq!(f.reason.code(), 13);
    assert_eq!(sut.phase(), Phase::SafeStop);
}

#[test]
fn when_a_joint_moves_too_fast_expect_joint_velocity_limit() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = full(&cfg);
    honest_cycle(&mut sut, 0, q_ref(&cfg, 0), None, TAU_OK);
    let mut q = q_ref(&cfg, 0);
    // 0.05 rad in one period: 50 rad/s, above the default 40 rad/s.
    q[2] += 0.05;
    let (s, _) = honest_cycle(&mut sut, 1, q, Some(TAU_OK), TAU_OK);
    let f = s.fault.expect("latched");
    assert_eq!(
        (f.reason, f.joint()),
        (FaultReason::JointVelocityLimit, Some(2))
    );
    assert!((f.value() - 50.0).abs() < 1.0, "{}", f.value());
}

#[test]
fn when_the_following_error_stays_above_the_bound_expect_following_error_at_the_nth_sample() {
    let cfg = StackConfig::paper_protocol();
    let n = u64::from(cfg.safety.motion.following_error_cycles);
    let bound = cfg.safety.motion.following_error_rad;
    let mut sut = full(&cfg);
    let mut applied = None;
    let mut tripped = None;
    for k in 0..3 * n {
        let mut q = q_ref(&cfg, k);
        // A slow drift (under the rate limit) that passes the bound at cycle 10.
        q[0] -= bound * (k as f64 / 10.0).min(1.5);
        let (s, _) = honest_cycle(&mut sut, k, q, applied, TAU_OK);
        applied = Some(TAU_OK);
        if let Some(f) = s.fault {
            tripped = Some(f);
            break;
        }
    }
    let f = tripped.expect("latched");
    assert_eq!(
        (f.reason, f.joint()),
        (FaultReason::FollowingError, Some(0))
    );
    // Above the bound from cycle 11 on: the n-th sample in a row latches.
    assert_eq!(f.cycle, 11 + n - 1);
}

#[test]
fn when_the_torque_steps_faster_than_the_rate_limit_expect_torque_rate_limit() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = full(&cfg);
    honest_cycle(&mut sut, 0, q_ref(&cfg, 0), None, [0.0; 3]);
    // 21 N m in one period: 21 000 N m/s, above the default 20 000.
    let (_, c) = honest_cycle(
        &mut sut,
        1,
        q_ref(&cfg, 1),
        Some([0.0; 3]),
        [0.0, 21.0, 0.0],
    );
    let f = c.fault.expect("latched");
    assert_eq!(
        (f.reason, f.cycle, f.joint()),
        (FaultReason::TorqueRateLimit, 1, Some(1))
    );
    assert_eq!(c.action, Action::Hold, "the step is not forwarded");
}

#[test]
fn when_the_plant_applies_something_else_expect_applied_mismatch_and_torque_off() {
    let cfg = StackConfig::paper_protocol();
    let n = u64::from(cfg.safety.applied_mismatch_cycles);
    let mut sut = full(&cfg);
    honest_cycle(&mut sut, 0, q_ref(&cfg, 0), None, TAU_OK);
    let mut latched = None;
    for k in 1..=2 * n {
        // The plant says it applies gate message k-1, but with joint 0 off by 1 N m.
        let wrong = [TAU_OK[0] + 1.0, TAU_OK[1], TAU_OK[2]];
        let (s, _) = honest_cycle(&mut sut, k, q_ref(&cfg, k), Some(wrong), TAU_OK);
        if s.latched {
            latched = s.fault;
            break;
        }
    }
    let f = latched.expect("latched");
    assert_eq!(
        (f.reason, f.cycle, f.joint()),
        (FaultReason::AppliedMismatch, n, Some(0))
    );
    // Category 0: the plant does not follow, so no safe stop.
    assert_eq!(sut.phase(), Phase::TorqueOff);
}

#[test]
fn when_the_plant_acknowledges_a_message_never_sent_expect_applied_mismatch() {
    let cfg = StackConfig::paper_protocol();
    let n = u64::from(cfg.safety.applied_mismatch_cycles);
    let mut sut = full(&cfg);
    honest_cycle(&mut sut, 0, q_ref(&cfg, 0), None, TAU_OK);
    for k in 1..=n {
        let s = sut.step(
            k * P,
            Input::Sensor(SensorIn {
                seq: k,
                t_sample_ns: k * P,
                q_rad: q_ref(&cfg, k),
                tau_applied_nm: TAU_OK,
                applied_gate_seq: Some(u64::MAX - 1),
                ..SensorIn::default()
            }),
        );
        sut.step(k * P, cmd(k, k * P, TAU_OK));
        if k == n {
            assert_eq!(
                s.fault.map(|f| f.reason),
                Some(FaultReason::AppliedMismatch)
            );
        } else {
            assert!(s.fault.is_none());
        }
    }
}

#[test]
fn when_the_plant_reports_refused_torques_expect_a_note_with_the_total() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = full(&cfg);
    let s = sut.step(
        0,
        Input::Sensor(SensorIn {
            seq: 0,
            q_rad: q_ref(&cfg, 0),
            applied_off: true,
            refused_torques: 3,
            ..SensorIn::default()
        }),
    );
    assert_eq!(s.notes.foreign_torques, Some(3));
    assert!(s.fault.is_none());
}

#[test]
fn when_the_plant_holds_off_under_a_torque_the_gate_sent_expect_applied_mismatch() {
    let cfg = StackConfig::paper_protocol();
    let n = u64::from(cfg.safety.applied_mismatch_cycles);
    let mut sut = full(&cfg);
    honest_cycle(&mut sut, 0, q_ref(&cfg, 0), None, TAU_OK);
    let mut latched = None;
    for k in 1..=2 * n {
        // The plant acknowledges message k-1 (a normal torque) but reports torque off, zero.
        let s = sut.step(
            k * P,
            Input::Sensor(SensorIn {
                seq: k,
                t_sample_ns: k * P,
                q_rad: q_ref(&cfg, k),
                applied_gate_seq: Some(k - 1),
                applied_off: true,
                ..SensorIn::default()
            }),
        );
        sut.step(k * P, cmd(k, k * P, TAU_OK));
        if s.latched {
            latched = s.fault;
            break;
        }
    }
    let f = latched.expect("latched");
    assert_eq!((f.reason, f.cycle), (FaultReason::AppliedMismatch, n));
}

#[test]
fn when_the_hardware_reports_a_fault_expect_hardware_fault_and_torque_off_at_once() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = full(&cfg);
    honest_cycle(&mut sut, 0, q_ref(&cfg, 0), None, TAU_OK);
    let s = sut.step(
        P,
        Input::Sensor(SensorIn {
            seq: 1,
            t_sample_ns: P,
            q_rad: q_ref(&cfg, 1),
            tau_applied_nm: TAU_OK,
            applied_gate_seq: Some(0),
            hardware_fault: true,
            ..SensorIn::default()
        }),
    );
    let f = s.fault.expect("latched");
    assert_eq!((f.reason, f.cycle), (FaultReason::HardwareFault, 1));
    assert_eq!(f.reason.code(), 18);
    // Category 0: a drive in fault cannot run the safe stop.
    assert_eq!(sut.phase(), Phase::TorqueOff);
}
