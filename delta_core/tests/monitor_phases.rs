//! Sequence tests of the safety monitor with the run's phases (`delta_core::phases`): the
//! phase transitions the controller announces are events; the monitor checks each one against
//! its own timeline, measures the following error against the phase's reference, refuses a
//! start from outside the soft limits before any torque, times the settle, and turns a stop
//! request into a park before its category-1 stop. Event by event, no process, no clock.

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::dynamics::DeltaModel;
use delta_core::phases::{PhasePlan, RunPhase, Timeline};
use delta_core::safety::limiter::FaultReason;
use delta_core::safety::monitor::{
    Action, CommandIn, DeathIn, Evidence, Input, Monitor, MonitorConfig, PARK_ACCEPT_CYCLES, Phase,
    PhaseIn, SensorIn, Step,
};

/// The default period, ns.
const P: u64 = 1_000_000;
const TAU_OK: [f64; 3] = [0.5, -0.4, 0.3];

/// A lockstep monitor with every check on and the run's phases.
fn monitor(cfg: &StackConfig) -> Monitor {
    Monitor::new(
        MonitorConfig::lockstep(cfg, 10_000_000_000),
        DeltaModel::new(&cfg.robot),
    )
    .with_phases(PhasePlan::new(cfg).unwrap())
}

fn cfg() -> StackConfig {
    let mut cfg = StackConfig::default();
    cfg.run.duration_s = 0.5;
    cfg
}

/// A run whose robot stands 0.2 rad from the task's start on every joint.
fn offset_pose(cfg: &StackConfig) -> [f64; 3] {
    let s = PhasePlan::new(cfg).unwrap().start_q_rad();
    [s[0] + 0.2, s[1] + 0.2, s[2] + 0.2]
}

/// The test's own copy of the plan's timeline for a first measurement `q` (what the
/// controller's sequencer plans).
fn timeline(cfg: &StackConfig, q: [f64; 3]) -> (PhasePlan, Timeline) {
    let plan = PhasePlan::new(cfg).unwrap();
    let t = plan.begin(&Vector3::from(q)).unwrap();
    (plan, t)
}

/// Sample `k` of an honest plant at `q`: it applies the gate's last message (`k - 1`).
fn sample(k: u64, q: [f64; 3], applied: Option<[f64; 3]>) -> Input {
    Input::Sensor(SensorIn {
        seq: k,
        t_sample_ns: k * P,
        q_rad: q,
        tau_applied_nm: applied.unwrap_or([0.0; 3]),
        applied_gate_seq: applied.map(|_| k - 1),
        applied_off: applied.is_none(),
        ..SensorIn::default()
    })
}

fn cmd(k: u64) -> Input {
    Input::Command(CommandIn {
        seq: k,
        t_sample_ns: k * P,
        tau_nm: TAU_OK,
        law_error: false,
        stale: false,
    })
}

fn phase(k: u64, phase: RunPhase, start: u64) -> Input {
    Input::Phase(PhaseIn {
        seq: k,
        phase,
        start,
    })
}

/// Drives `sut` through one honest lockstep cycle `k` with the robot at `q`, announcing
/// `announce` first when given. Returns the steps of the sample, the phase and the command.
fn cycle(
    sut: &mut Monitor,
    k: u64,
    q: [f64; 3],
    announce: Option<(RunPhase, u64)>,
) -> (Step, Option<Step>, Step) {
    let applied = (k > 0).then_some(TAU_OK);
    let s = sut.step(k * P, sample(k, q, applied));
    let p = announce.map(|(ph, start)| sut.step(k * P, phase(k, ph, start)));
    let c = sut.step(k * P, cmd(k));
    (s, p, c)
}

/// The reference angles of `t` at `k`.
fn r(plan: &PhasePlan, t: &Timeline, k: u64) -> [f64; 3] {
    let q = t.reference(plan, k).unwrap().q_rad;
    [q[0], q[1], q[2]]
}

/// Runs honest cycles `from..to` on the timeline's reference (announcing each phase at its
/// first cycle); panics on any fault.
fn follow(sut: &mut Monitor, plan: &PhasePlan, t: &Timeline, from: u64, to: u64) {
    for k in from..to {
        let ph = t.phase_at(k);
        let announce = (k == 0 || t.phase_at(k - 1) != ph).then(|| (ph, t.phase_start_at(k)));
        let (s, p, c) = cycle(sut, k, r(plan, t, k), announce);
        for step in [Some(s), p, Some(c)].into_iter().flatten() {
            assert!(step.fault.is_none(), "cycle {k}: {:?}", step.fault);
        }
        assert!(
            matches!(c.action, Action::Forward { seq, .. } if seq == k),
            "cycle {k}"
        );
    }
}

#[test]
fn when_the_robot_stands_outside_the_soft_limits_expect_the_start_refused_before_any_torque() {
    let cfg = cfg();
    let mut sut = monitor(&cfg);
    let q = [0.0, -1.45, 0.0];
    let s = sut.step(0, sample(0, q, None));
    let f = s.fault.expect("refused at the first sample");
    assert_eq!(
        (f.reason, f.cycle, f.joint()),
        (FaultReason::StartRefused, 0, Some(1))
    );
    assert!(f.to_string().contains("-1.4500"), "{f}");
    assert!(matches!(f.evidence, Evidence::Start(_)));
    // Category 0: torque off at once, never a torque.
    assert_eq!(sut.phase(), Phase::TorqueOff);
    sut.step(0, phase(0, RunPhase::Hold, 0));
    let c = sut.step(0, cmd(0));
    assert_eq!(c.action, Action::Hold);
    let a = sut.step(0, Input::Answer);
    assert!(
        matches!(a.action, Action::TorqueOff { .. }),
        "{:?}",
        a.action
    );
}

#[test]
fn when_every_transition_comes_on_time_expect_a_complete_run_ending_in_the_final_stop() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, mut t) = timeline(&cfg, q0);
    let mut sut = monitor(&cfg);
    // Hold, approach, settle, and the task from the first cycle the settle test allows.
    let k_task = t.k_settle() + plan.settle_cycles();
    follow(&mut sut, &plan, &t, 0, k_task);
    t.start_task(k_task);
    let k_park = t.k_task_end().unwrap();
    follow(&mut sut, &plan, &t, k_task, k_park);
    t.start_park(&plan, k_park).unwrap();
    let k_done = t.park().unwrap().k_done;
    follow(&mut sut, &plan, &t, k_park, k_done);
    assert_eq!(sut.run_phase(), Some(RunPhase::Park));
    // Done: the category-1 stop of a complete run.
    let (s, p, c) = cycle(
        &mut sut,
        k_done,
        r(&plan, &t, k_done),
        Some((RunPhase::Done, k_done)),
    );
    assert!(s.fault.is_none());
    let p = p.unwrap();
    assert!(
        p.notes.run_complete && p.notes.safe_stop_started,
        "{:?}",
        p.notes
    );
    assert!(p.fault.is_none());
    assert_eq!(c.action, Action::Hold); // the Done command is not forwarded
    assert!(sut.run_complete());
    assert_eq!(sut.phase(), Phase::SafeStop);
    assert_eq!(sut.run_cycles(), k_done + 1);
    let starts = sut.phase_starts();
    assert_eq!(starts[RunPhase::Hold.index()], Some(0));
    assert_eq!(starts[RunPhase::Approach.index()], Some(t.k_approach()));
    assert_eq!(starts[RunPhase::Task.index()], Some(k_task));
    assert_eq!(starts[RunPhase::Done.index()], Some(k_done));
    // The controller's exit after Done is its end, not a death.
    let d = sut.step(
        k_done * P,
        Input::Death(DeathIn {
            reason: FaultReason::ControllerDead,
            finished: true,
        }),
    );
    assert!(d.fault.is_none());
}

#[test]
fn when_the_approach_is_announced_early_or_not_at_all_expect_phase_sequence() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, t) = timeline(&cfg, q0);
    // Early.
    let mut sut = monitor(&cfg);
    follow(&mut sut, &plan, &t, 0, t.k_approach() - 10);
    let k = t.k_approach() - 10;
    let (_, p, _) = cycle(&mut sut, k, q0, Some((RunPhase::Approach, k)));
    let f = p.unwrap().fault.expect("latched");
    assert_eq!((f.reason, f.cycle), (FaultReason::PhaseSequence, k));
    assert!(f.to_string().contains("expected it at cycle"), "{f}");
    assert_eq!(sut.phase(), Phase::SafeStop);
    // Never: the commands go on announcing nothing new past the plan's cycle.
    let mut sut = monitor(&cfg);
    follow(&mut sut, &plan, &t, 0, t.k_approach());
    let mut latched = None;
    for k in t.k_approach()..t.k_approach() + 10 {
        let (_, _, c) = cycle(&mut sut, k, q0, None);
        if let Some(f) = c.fault {
            latched = Some(f);
            break;
        }
    }
    let f = latched.expect("latched");
    assert_eq!(f.reason, FaultReason::PhaseSequence);
    assert!(f.cycle > t.k_approach(), "{f:?}");
    assert!(f.to_string().contains("had not announced approach"), "{f}");
}

/// A controller without a new sample around the transition (KickCAT's slow frames, a stall)
/// repeats its last step, the hold's, in stale commands past the plan's cycle: not overdue.
/// Its first fresh command announces the approach from the plan's cycle, accepted.
#[test]
fn when_stale_commands_carry_the_hold_past_the_approach_cycle_expect_no_fault() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, t) = timeline(&cfg, q0);
    let mut sut = monitor(&cfg);
    let ka = t.k_approach();
    follow(&mut sut, &plan, &t, 0, ka);
    let stale = |k: u64| {
        Input::Command(CommandIn {
            seq: k,
            t_sample_ns: k * P,
            tau_nm: TAU_OK,
            law_error: false,
            stale: true,
        })
    };
    for k in ka..ka + 6 {
        let s = sut.step(k * P, sample(k, q0, Some(TAU_OK)));
        let c = sut.step(k * P, stale(k));
        assert!(
            s.fault.is_none() && c.fault.is_none(),
            "cycle {k}: {:?}",
            c.fault
        );
    }
    let k = ka + 6;
    let (s, p, c) = cycle(&mut sut, k, r(&plan, &t, k), Some((RunPhase::Approach, ka)));
    for step in [Some(s), p, Some(c)].into_iter().flatten() {
        assert!(step.fault.is_none(), "cycle {k}: {:?}", step.fault);
    }
    assert_eq!(sut.run_phase(), Some(RunPhase::Approach));
    follow(&mut sut, &plan, &t, k + 1, k + 20);
    // The same six cycles fresh, still announcing the hold: overdue.
    let mut sut = monitor(&cfg);
    follow(&mut sut, &plan, &t, 0, ka);
    let latched = (ka..ka + 6).find_map(|k| cycle(&mut sut, k, q0, None).2.fault);
    assert_eq!(latched.map(|f| f.reason), Some(FaultReason::PhaseSequence));
}

#[test]
fn when_the_task_starts_before_the_settle_time_or_away_from_the_start_pose_expect_phase_sequence() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, t) = timeline(&cfg, q0);
    // Too soon after the approach's end.
    let mut sut = monitor(&cfg);
    follow(&mut sut, &plan, &t, 0, t.k_settle() + 5);
    let k = t.k_settle() + 5;
    let (_, p, _) = cycle(&mut sut, k, r(&plan, &t, k), Some((RunPhase::Task, k)));
    assert_eq!(
        p.unwrap().fault.map(|f| f.reason),
        Some(FaultReason::PhaseSequence)
    );
    // On time, but the robot is not at the start pose.
    let mut sut = monitor(&cfg);
    let k = t.k_settle() + plan.settle_cycles();
    follow(&mut sut, &plan, &t, 0, k);
    let mut q = r(&plan, &t, k);
    q[2] += 5.0 * plan.settle_tol_rad();
    let (_, p, _) = cycle(&mut sut, k, q, Some((RunPhase::Task, k)));
    assert_eq!(
        p.unwrap().fault.map(|f| f.reason),
        Some(FaultReason::PhaseSequence)
    );
}

#[test]
fn when_the_robot_does_not_settle_in_time_expect_not_settled_and_the_safe_stop() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, t) = timeline(&cfg, q0);
    let mut sut = monitor(&cfg);
    follow(&mut sut, &plan, &t, 0, t.k_settle());
    // Off the start pose by 3 tolerances (far inside the following-error bound), for ever.
    let mut q = r(&plan, &t, t.k_settle());
    q[0] -= 3.0 * plan.settle_tol_rad();
    let limit = t.k_settle() + plan.settle_timeout_cycles();
    for k in t.k_settle()..limit {
        let announce = (k == t.k_settle()).then_some((RunPhase::Settle, k));
        let (s, _, c) = cycle(&mut sut, k, q, announce);
        assert!(s.fault.is_none() && c.fault.is_none(), "cycle {k}");
    }
    let (s, _, _) = cycle(&mut sut, limit, q, None);
    let f = s.fault.expect("latched at the bound");
    assert_eq!(
        (f.reason, f.cycle, f.joint()),
        (FaultReason::NotSettled, limit, Some(0))
    );
    assert!(
        (f.value() - 3.0 * plan.settle_tol_rad()).abs() < 1e-9,
        "{f}"
    );
    assert_eq!(sut.phase(), Phase::SafeStop); // category 1
}

#[test]
fn when_the_robot_leaves_the_approach_reference_expect_following_error_against_it() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, t) = timeline(&cfg, q0);
    let mut sut = monitor(&cfg);
    let k1 = t.k_approach() + 1;
    follow(&mut sut, &plan, &t, 0, k1);
    // The robot stays where the approach began (a brake that did not release): fine in the
    // hold, not once the approach's reference is 0.1 rad (the bound) away, half way.
    let bound = cfg.safety.motion.following_error_rad;
    let k_half = t.k_approach() + (t.k_settle() - t.k_approach()) / 2;
    let mut latched = None;
    for k in k1..t.k_settle() {
        let (s, _, _) = cycle(&mut sut, k, q0, None);
        if k < k_half {
            assert!(s.fault.is_none(), "cycle {k}: {:?}", s.fault);
        }
        if let Some(f) = s.fault {
            latched = Some(f);
            break;
        }
    }
    let f = latched.expect("following error");
    assert_eq!(f.reason, FaultReason::FollowingError);
    assert!(f.value().abs() > bound, "{f}");
}

#[test]
fn when_a_stop_is_requested_during_the_approach_expect_the_park_then_the_final_stop() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, mut t) = timeline(&cfg, q0);
    let mut sut = monitor(&cfg);
    let k_stop = t.k_approach() + 100;
    follow(&mut sut, &plan, &t, 0, k_stop);
    let s = sut.step(k_stop * P, Input::StopRequest);
    assert_eq!(s.notes.stop_requested, Some(k_stop));
    assert_eq!(s.notes.park_requested, Some(k_stop));
    assert!(sut.park_requested());
    assert_eq!(
        sut.phase(),
        Phase::Running,
        "the gate still forwards while it parks"
    );
    // The controller parks a cycle later.
    follow(&mut sut, &plan, &t, k_stop, k_stop + 1);
    t.start_park(&plan, k_stop + 1).unwrap();
    let k_done = t.park().unwrap().k_done;
    follow(&mut sut, &plan, &t, k_stop + 1, k_done);
    let (_, p, _) = cycle(
        &mut sut,
        k_done,
        r(&plan, &t, k_done),
        Some((RunPhase::Done, k_done)),
    );
    assert!(p.unwrap().notes.run_complete);
    assert_eq!(sut.phase(), Phase::SafeStop);
    assert!(sut.stop_requested() && sut.fault().is_none());
}

#[test]
fn when_the_controller_does_not_park_after_a_stop_request_expect_the_gates_own_safe_stop() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, t) = timeline(&cfg, q0);
    let mut sut = monitor(&cfg);
    follow(&mut sut, &plan, &t, 0, 200);
    sut.step(200 * P, Input::StopRequest);
    follow(&mut sut, &plan, &t, 200, 201 + PARK_ACCEPT_CYCLES);
    let k = 201 + PARK_ACCEPT_CYCLES;
    let (_, _, c) = cycle(&mut sut, k, r(&plan, &t, k), None);
    assert!(
        c.notes.park_refused && c.notes.safe_stop_started,
        "{:?}",
        c.notes
    );
    assert_eq!(c.action, Action::Hold);
    assert_eq!(sut.phase(), Phase::SafeStop);
    assert!(sut.fault().is_none(), "a stop request, not a fault");
}

#[test]
fn when_a_second_stop_comes_during_the_park_expect_torque_off_at_once() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, t) = timeline(&cfg, q0);
    let mut sut = monitor(&cfg);
    follow(&mut sut, &plan, &t, 0, 100);
    sut.step(100 * P, Input::StopRequest);
    let s = sut.step(100 * P, Input::StopNow);
    assert!(s.notes.stop_escalated);
    assert_eq!(sut.phase(), Phase::TorqueOff);
}

#[test]
fn when_the_park_is_announced_early_without_a_stop_request_expect_phase_sequence() {
    let cfg = cfg();
    let q0 = offset_pose(&cfg);
    let (plan, mut t) = timeline(&cfg, q0);
    let mut sut = monitor(&cfg);
    let k_task = t.k_settle() + plan.settle_cycles();
    follow(&mut sut, &plan, &t, 0, k_task);
    t.start_task(k_task);
    follow(&mut sut, &plan, &t, k_task, k_task + 50);
    let k = k_task + 50;
    let (_, p, _) = cycle(&mut sut, k, r(&plan, &t, k), Some((RunPhase::Park, k)));
    let f = p.unwrap().fault.expect("latched");
    assert_eq!(f.reason, FaultReason::PhaseSequence);
    assert!(
        f.to_string().contains(&format!(
            "expected it at cycle {}",
            k_task + plan.task_cycles()
        )),
        "{f}"
    );
}

#[test]
fn when_the_paper_protocol_runs_expect_only_the_task_from_cycle_0() {
    let cfg = StackConfig::paper_protocol();
    let mut sut = monitor(&cfg);
    let q = {
        let s = PhasePlan::new(&cfg).unwrap().start_q_rad();
        [s[0], s[1], s[2]]
    };
    let (s, p, c) = cycle(&mut sut, 0, q, Some((RunPhase::Task, 0)));
    assert!(s.fault.is_none() && p.unwrap().fault.is_none() && c.fault.is_none());
    // A hold announced in the paper's protocol is not in its plan.
    let (_, p, _) = cycle(&mut sut, 1, q, Some((RunPhase::Hold, 1)));
    assert_eq!(
        p.unwrap().fault.map(|f| f.reason),
        Some(FaultReason::PhaseSequence)
    );
}
