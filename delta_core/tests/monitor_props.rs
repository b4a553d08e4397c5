//! Property test of the safety monitor as a state machine: random configurations (either
//! clock, either safe stop) and random event sequences (commands with any value, stale or
//! skipped cycles, samples with NaN angles or the watchdog flag, ticks, waits, deaths, stop
//! requests, e-stops, answers, at times that jump forwards and a little backwards). After
//! every step:
//! - once latched, the fault never changes, and `latched` is reported exactly once;
//! - every torque sent is finite and within the limit;
//! - after a fault no command is forwarded; the monitor forwards only while running;
//! - a safe-stop torque is sent only before the latch time plus the safe-stop duration;
//! - torque off is final: after it, only torque off or nothing.

use delta_core::config::{SafeStopConfig, StackConfig};
use delta_core::dynamics::DeltaModel;
use delta_core::plant::Plant;
use delta_core::safety::limiter::FaultReason;
use delta_core::safety::monitor::{
    Action, CommandIn, DeathIn, Input, Monitor, MonitorConfig, Phase, SafeStopPlan, SensorIn,
};
use proptest::prelude::*;

/// Any f64 at all, with the nasty ones well represented.
fn any_torque() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -30.0f64..30.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(f64::MAX),
        1 => proptest::num::f64::ANY,
    ]
}

/// An event, with its seq as an offset from the monitor's next cycle (`None`: any u64).
#[derive(Debug, Clone)]
enum Ev {
    Command {
        offset: i8,
        any_seq: Option<u64>,
        tau: [f64; 3],
        law_error: bool,
        age_us: u64,
    },
    Sensor {
        offset: i8,
        nan_joint: Option<usize>,
        watchdog: bool,
        dq: f64,
    },
    Tick,
    Waited(u64),
    Death(usize, bool),
    Stop,
    EStop,
    Answer,
}

fn event() -> impl Strategy<Value = Ev> {
    prop_oneof![
        8 => (-2i8..3, prop::option::weighted(0.05, any::<u64>()), [any_torque(), any_torque(), any_torque()], prop::bool::weighted(0.02), 0u64..2000)
            .prop_map(|(offset, any_seq, tau, law_error, age_us)| Ev::Command { offset, any_seq, tau, law_error, age_us }),
        8 => (-2i8..3, prop::option::weighted(0.03, 0usize..3), prop::bool::weighted(0.02), -0.05f64..0.05)
            .prop_map(|(offset, nan_joint, watchdog, dq)| Ev::Sensor { offset, nan_joint, watchdog, dq }),
        4 => Just(Ev::Tick),
        1 => (0u64..12_000_000_000).prop_map(Ev::Waited),
        1 => (0usize..4, any::<bool>()).prop_map(|(r, f)| Ev::Death(r, f)),
        1 => Just(Ev::Stop),
        1 => Just(Ev::EStop),
        6 => Just(Ev::Answer),
    ]
}

/// Time steps, ns: mostly under a period, sometimes long stalls, sometimes backwards.
fn dt() -> impl Strategy<Value = i64> {
    prop_oneof![
        10 => 0i64..1_500_000,
        1 => 0i64..200_000_000,
        1 => -1_000_000i64..0,
    ]
}

const DEATHS: [FaultReason; 4] = [
    FaultReason::ControllerDead,
    FaultReason::PlantDead,
    FaultReason::RecorderDead,
    FaultReason::ControllerDead,
];

#[derive(Debug, Clone)]
struct Setup {
    realtime: bool,
    safe_stop: SafeStopConfig,
    max_misses: u32,
    limit_nm: f64,
    recorder_required: bool,
}

fn setup() -> impl Strategy<Value = Setup> {
    (
        any::<bool>(),
        prop_oneof![
            1 => Just(SafeStopConfig::TorqueOff),
            3 => (0u64..40, 0.0f64..2.0).prop_map(|(duration_ms, damping_nms_per_rad)| {
                SafeStopConfig::GravityDamping { duration_ms, damping_nms_per_rad }
            }),
        ],
        1u32..30,
        1.0f64..23.0,
        any::<bool>(),
    )
        .prop_map(
            |(realtime, safe_stop, max_misses, limit_nm, recorder_required)| Setup {
                realtime,
                safe_stop,
                max_misses,
                limit_nm,
                recorder_required,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn when_any_event_sequence_is_fed_expect_the_safety_invariants_after_every_step(
        su in setup(),
        events in proptest::collection::vec((dt(), event()), 1..400),
    ) {
        let mut cfg = StackConfig::paper_protocol();
        cfg.run.duration_s = 0.3;
        cfg.safety.safe_stop = su.safe_stop;
        cfg.safety.max_consecutive_misses = su.max_misses;
        cfg.safety.torque_limit_nm = su.limit_nm;
        cfg.recorder.required = su.recorder_required;
        let period = cfg.run.period_ns;
        let t0 = 1_000_000_000u64;
        let mc = if su.realtime {
            MonitorConfig {
            motion: None,
            applied: None,
            ..MonitorConfig::realtime(&cfg, t0)
        }
        } else {
            MonitorConfig {
            motion: None,
            applied: None,
            ..MonitorConfig::lockstep(&cfg, 10_000_000_000)
        }
        };
        let duration_ns = match mc.safe_stop {
            SafeStopPlan::TorqueOff => 0,
            SafeStopPlan::GravityDamping { duration_ns, .. } => duration_ns,
        };
        let q0 = Plant::new(&cfg).unwrap().measure();
        let mut sut = Monitor::new(mc, DeltaModel::new(&cfg.robot));
        let mut now = if su.realtime { t0 } else { 0 };
        let mut first_fault = None;
        let mut latches = 0;
        let mut torque_off_sent = false;
        let mut stopped_at_ns: Option<u64> = None;
        for (dt, ev) in events {
            now = now.saturating_add_signed(dt);
            let next = sut.next_cycle();
            let seq_at = |o: i8| next.saturating_add_signed(i64::from(o));
            let input = match ev {
                Ev::Command { offset, any_seq, tau, law_error, age_us } => {
                    let seq = any_seq.unwrap_or_else(|| seq_at(offset));
                    Input::Command(CommandIn {
                        seq,
                        t_sample_ns: now.saturating_sub(age_us * 1000),
                        tau_nm: tau,
                        law_error,
                        stale: false,
                    })
                }
                Ev::Sensor { offset, nan_joint, watchdog, dq } => {
                    let mut q_rad = [q0[0] + dq, q0[1] - dq, q0[2] + dq];
                    if let Some(j) = nan_joint {
                        q_rad[j] = f64::NAN;
                    }
                    let seq = seq_at(offset);
                    Input::Sensor(SensorIn { seq, t_sample_ns: seq * period, q_rad, watchdog_tripped: watchdog, ..SensorIn::default() })
                }
                Ev::Tick => Input::Tick,
                Ev::Waited(w) => Input::Waited { waited_ns: w },
                Ev::Death(r, finished) => Input::Death(DeathIn { reason: DEATHS[r], finished }),
                Ev::Stop => Input::StopRequest,
                Ev::EStop => Input::EStop,
                Ev::Answer => Input::Answer,
            };
            let phase_before = sut.phase();
            let done_before = sut.is_done();
            let step = sut.step(now, input);
            if phase_before == Phase::Running && sut.phase() != Phase::Running {
                stopped_at_ns = Some(now);
            }

            // The latch: set once, never changed, reported once.
            prop_assert_eq!(step.fault.map(|f| (f.reason, f.cycle, f.detected_cycle)),
                            sut.fault().map(|f| (f.reason, f.cycle, f.detected_cycle)));
            if step.latched {
                latches += 1;
                first_fault = step.fault.map(|f| (f.reason, f.cycle, f.detected_cycle));

            }
            prop_assert!(latches <= 1);
            if first_fault.is_some() {
                prop_assert_eq!(step.fault.map(|f| (f.reason, f.cycle, f.detected_cycle)), first_fault);
            } else {
                prop_assert!(step.fault.is_none());
            }
            // Faulted or asked to stop means stopped for good.
            if step.fault.is_some() || sut.stop_requested() {
                prop_assert_ne!(sut.phase(), Phase::Running);
            }
            // Done is final, and a done monitor sends nothing.
            if done_before {
                prop_assert!(sut.is_done());
                prop_assert_eq!(step.action, Action::Hold);
            }
            if phase_before == Phase::TorqueOff {
                prop_assert_eq!(sut.phase(), Phase::TorqueOff);
            }

            match step.action {
                Action::Forward { tau_nm, .. } => {
                    prop_assert!(step.fault.is_none(), "forwarded after a fault");
                    prop_assert!(!sut.stop_requested(), "forwarded after a stop request");
                    prop_assert_eq!(phase_before, Phase::Running);
                    prop_assert!(!torque_off_sent);
                    for v in tau_nm {
                        prop_assert!(v.is_finite() && v.abs() <= su.limit_nm, "{}", v);
                    }
                }
                Action::SafeStop { tau_nm, .. } => {
                    prop_assert!(!torque_off_sent, "a safe-stop torque after torque off");
                    let t_latch = stopped_at_ns.expect("a safe stop while running");
                    prop_assert!(step.fault.is_some() || sut.stop_requested(),
                                 "a safe stop without a fault or a stop request");
                    prop_assert!(now < t_latch.saturating_add(duration_ns),
                                 "safe stop past its duration: now {} latch {} duration {}", now, t_latch, duration_ns);
                    for v in tau_nm {
                        prop_assert!(v.is_finite() && v.abs() <= su.limit_nm, "{}", v);
                    }
                }
                Action::TorqueOff { .. } => {
                    prop_assert!(step.fault.is_some() || sut.stop_requested(),
                                 "torque off without a fault or a stop request");
                    torque_off_sent = true;
                }
                Action::Hold => {}
            }
        }
    }
}
