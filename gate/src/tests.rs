//! The gate against a fake of its ports ([`Fake`]): the I/O the loops run, cycle by cycle,
//! with the time given (synthetic, as the monitor takes it), judged on what the gate
//! published. The fake plays the plant (each sample reports the last torque the gate sent, as
//! applied) and the controller (commands the test chooses); the sample's joint angles follow
//! the run's reference, so that nothing but the case under test trips.
//!
//! The allocation tests count, with the stack's counting allocator (this test binary installs
//! it), what the gate's thread allocates from the stop's or the fault's first cycle to the end
//! of the run: zero on every path.

use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::sync::Mutex;

use delta_core::config::{ClockMode, StackConfig};
use delta_core::safety::monitor::Input;
use delta_core::trajectory::Trajectory;
use delta_ipc::{
    CMD_FLAG_LAW_ERROR, ControllerState, Event, EventKind, GatedTorque, IpcError, NO_SEQ,
    PublisherId, SENSOR_FLAG_HARDWARE_FAULT, SENSOR_FLAG_WATCHDOG, SensorSample, SupervisorState,
    TorqueCmd, TorqueMode,
};

use super::*;

#[global_allocator]
static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;

/// One test at a time where it matters: the allocation counter and the stop flag are the
/// process's.
static SERIAL: Mutex<()> = Mutex::new(());

const CONTROLLER: PublisherId = PublisherId::from_raw(0xc0);
const ROGUE: PublisherId = PublisherId::from_raw(0xbad);
const T0_NS: u64 = 1_000_000_000;
/// Room reserved in every queue of the fake: it never allocates while a test counts.
const ROOM: usize = 8192;

/// The gate's ports, faked: inputs the test queues, outputs recorded.
struct Fake {
    commands: RefCell<VecDeque<(PublisherId, TorqueCmd)>>,
    sensors: RefCell<VecDeque<SensorSample>>,
    states_in: RefCell<VecDeque<ControllerState>>,
    control: Cell<(bool, bool)>,
    torques: RefCell<Vec<GatedTorque>>,
    states: RefCell<Vec<SupervisorState>>,
    events: RefCell<Vec<Event>>,
    parks: Cell<u64>,
}

impl Fake {
    fn new() -> Self {
        Self {
            commands: RefCell::new(VecDeque::with_capacity(ROOM)),
            sensors: RefCell::new(VecDeque::with_capacity(ROOM)),
            states_in: RefCell::new(VecDeque::with_capacity(ROOM)),
            control: Cell::new((false, false)),
            torques: RefCell::new(Vec::with_capacity(ROOM)),
            states: RefCell::new(Vec::with_capacity(ROOM)),
            events: RefCell::new(Vec::with_capacity(ROOM)),
            parks: Cell::new(0),
        }
    }

    fn last_torque(&self) -> Option<GatedTorque> {
        self.torques.borrow().last().copied()
    }

    fn events_of(&self, kind: EventKind) -> Vec<Event> {
        let k = kind as u32;
        self.events
            .borrow()
            .iter()
            .filter(|e| e.kind == k)
            .copied()
            .collect()
    }
}

impl GatePorts for Fake {
    fn receive_command(&self) -> Option<(PublisherId, TorqueCmd)> {
        self.commands.borrow_mut().pop_front()
    }
    fn receive_sensor(&self) -> Option<SensorSample> {
        self.sensors.borrow_mut().pop_front()
    }
    fn receive_controller_state(&self) -> Option<ControllerState> {
        self.states_in.borrow_mut().pop_front()
    }
    fn take_control(&self) -> (bool, bool) {
        self.control.replace((false, false))
    }
    fn publish_torque(&self, g: GatedTorque) -> Result<(), IpcError> {
        self.torques.borrow_mut().push(g);
        Ok(())
    }
    fn publish_state(&self, s: SupervisorState) {
        self.states.borrow_mut().push(s);
    }
    fn publish_event(&self, e: Event) {
        self.events.borrow_mut().push(e);
    }
    fn request_park(&self) {
        self.parks.set(self.parks.get() + 1);
    }
}

/// A realtime run of the paper's protocol (no phases), `duration_s` long.
fn config(duration_s: f64) -> StackConfig {
    let mut cfg = StackConfig::default();
    cfg.run.clock = ClockMode::Realtime;
    cfg.run.phases = false;
    cfg.run.duration_s = duration_s;
    cfg.validate().expect("a valid configuration");
    cfg
}

/// What a cycle of the rig feeds.
#[derive(Clone, Copy)]
struct Cycle {
    /// The command's torque (`None`: no command this cycle).
    tau_nm: Option<[f64; 3]>,
    /// `TorqueCmd::flags`.
    cmd_flags: u32,
    /// `SensorSample::flags`.
    sensor_flags: u32,
    /// Added to the reference's joint angles in the sample, rad.
    q_offset_rad: f64,
    /// The command arrives this long after its sample, ns.
    cmd_after_ns: u64,
    /// The sample is published (false: the plant is silent).
    sample: bool,
}

impl Default for Cycle {
    fn default() -> Self {
        Self {
            tau_nm: Some([0.5, -0.2, 0.1]),
            cmd_flags: 0,
            sensor_flags: 0,
            q_offset_rad: 0.0,
            cmd_after_ns: 100_000,
            sample: true,
        }
    }
}

/// The gate's monitor and I/O on the fake, and the run's reference.
struct Rig<'a> {
    mon: Monitor,
    io: GateIo<'a, Fake>,
    fake: &'a Fake,
    reference: Trajectory,
    period_ns: u64,
    k: u64,
}

impl<'a> Rig<'a> {
    fn new(cfg: &'a StackConfig, fake: &'a Fake) -> Self {
        Self {
            mon: monitor(cfg, Some(T0_NS)),
            io: GateIo::new(cfg, fake, origin::CommandOrigin::new(CONTROLLER)),
            fake,
            reference: Trajectory::new(&cfg.trajectory, cfg.run.scenario, &cfg.robot)
                .expect("the paper's trajectory"),
            period_ns: cfg.run.period_ns,
            k: 0,
        }
    }

    /// The plant's sample `k`: the reference's angles (plus `offset`), the last torque the
    /// gate sent as the torque in effect.
    fn sample(&self, k: u64, t_k: u64, c: &Cycle) -> SensorSample {
        let q = self
            .reference
            .joint(k as f64 * self.period_ns as f64 * 1e-9)
            .map(|r| r.q_rad)
            .unwrap_or_default();
        let last = self.fake.last_torque();
        SensorSample {
            seq: k,
            t_sample_ns: t_k,
            t_publish_ns: t_k + 20_000,
            q_rad: [
                q[0] + c.q_offset_rad,
                q[1] + c.q_offset_rad,
                q[2] + c.q_offset_rad,
            ],
            tau_applied_nm: last.map_or([0.0; 3], |g| g.tau_nm),
            tau_applied_seq: last.map_or(NO_SEQ, |g| g.seq),
            tau_applied_gate_seq: last.map_or(NO_SEQ, |g| g.gate_seq),
            flags: c.sensor_flags,
            tau_applied_mode: last.map_or(TorqueMode::Off as u32, |g| g.mode),
            ..SensorSample::default()
        }
    }

    /// One cycle as the realtime loop runs it: the command (and the sample it answers), the
    /// samples, a tick, the requests, the safe stop's answer.
    fn cycle(&mut self, c: Cycle) {
        let k = self.k;
        let t_k = T0_NS + k * self.period_ns;
        if c.sample {
            let s = self.sample(k, t_k, &c);
            self.fake.sensors.borrow_mut().push_back(s);
        }
        let now = t_k + c.cmd_after_ns;
        if let Some(tau_nm) = c.tau_nm {
            let cmd = TorqueCmd {
                seq: k,
                t_sample_ns: t_k,
                t_publish_ns: now,
                tau_nm,
                flags: c.cmd_flags,
                phase: RunPhase::Task.code(),
                phase_start_seq: 0,
                ..TorqueCmd::default()
            };
            self.fake.commands.borrow_mut().push_back((CONTROLLER, cmd));
        }
        while let Some((from, cmd)) = self.fake.receive_command() {
            if !self.io.is_from_controller(from, self.mon.next_cycle()) {
                continue;
            }
            self.io.drain_sensor(&mut self.mon, |_| now).unwrap();
            self.io
                .command(&mut self.mon, now, &cmd, cmd.t_sample_ns, now)
                .unwrap();
        }
        self.io.drain_sensor(&mut self.mon, |_| now).unwrap();
        self.io.drain_states(&self.mon);
        self.io.feed(&mut self.mon, now, Input::Tick).unwrap();
        take_requests(&mut self.io, &mut self.mon, now).unwrap();
        self.io.feed(&mut self.mon, now, Input::Answer).unwrap();
        self.k += 1;
    }

    /// Cycles until the monitor is done (or `max` cycles).
    fn until_done(&mut self, max: u64, c: Cycle) {
        for _ in 0..max {
            if self.mon.is_done() {
                return;
            }
            self.cycle(c);
        }
    }

    fn run_over(&self) -> bool {
        let now = T0_NS + self.k * self.period_ns;
        self.mon.is_done() || self.mon.run_over(now)
    }
}

/// Runs `clean` cycles, then `path` with the allocation counter armed on this thread, then
/// cycles to the end of the run; returns the allocations counted and the fake's records.
fn allocations_on(path: impl FnOnce(&mut Rig<'_>), fake: &Fake) -> u64 {
    let cfg = config(0.4);
    let mut rig = Rig::new(&cfg, fake);
    for _ in 0..120 {
        rig.cycle(Cycle::default());
    }
    delta_rt::alloc_count::arm();
    path(&mut rig);
    let mut quiet = Cycle::default();
    while !rig.run_over() && rig.k < 2000 {
        if rig.mon.phase() != Phase::Running {
            // The controller keeps commanding; the plant keeps sampling.
            quiet.tau_nm = Some([0.0; 3]);
        }
        rig.cycle(quiet);
    }
    let n = delta_rt::alloc_count::disarm().expect("the counting allocator is installed");
    assert!(rig.run_over(), "the run did not end: {:?}", rig.mon.phase());
    n
}

/// What a path does to the rig, from its first cycle on.
type Path = Box<dyn FnOnce(&mut Rig<'_>)>;

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn when_commands_are_within_the_limit_expect_each_forwarded_as_commanded() {
    let _one = serial();
    let (cfg, fake) = (config(0.2), Fake::new());
    let mut rig = Rig::new(&cfg, &fake);
    for _ in 0..50 {
        rig.cycle(Cycle::default());
    }
    let torques = fake.torques.borrow();
    assert_eq!(torques.len(), 50);
    for (k, g) in torques.iter().enumerate() {
        assert_eq!((g.seq, g.gate_seq), (k as u64, k as u64));
        assert_eq!(g.tau_nm, [0.5, -0.2, 0.1]);
        assert_eq!(TorqueMode::from_code(g.mode), TorqueMode::Normal);
    }
    assert!(rig.mon.fault().is_none());
}

#[test]
fn when_a_command_exceeds_the_limit_expect_the_fault_event_the_safe_stop_then_torque_off() {
    let _one = serial();
    let (cfg, fake) = (config(1.0), Fake::new());
    let mut rig = Rig::new(&cfg, &fake);
    for _ in 0..10 {
        rig.cycle(Cycle::default());
    }
    let over = cfg.safety.torque_limit_nm * 2.0;
    rig.cycle(Cycle {
        tau_nm: Some([over, 0.0, 0.0]),
        ..Cycle::default()
    });
    rig.until_done(1000, Cycle::default());
    let fault = rig.mon.fault().expect("latched");
    assert_eq!(fault.cycle, 10);
    let latched = fake.events_of(EventKind::FaultLatched);
    assert_eq!(latched.len(), 1);
    assert!(
        latched[0].message_str().contains("joint 0: commanded"),
        "{}",
        latched[0].message_str()
    );
    let torques = fake.torques.borrow();
    assert!(
        torques
            .iter()
            .all(|g| g.tau_nm.iter().all(|t| t.abs() <= 23.0)),
        "nothing beyond the limit was sent"
    );
    let modes: Vec<TorqueMode> = torques
        .iter()
        .skip(10)
        .map(|g| TorqueMode::from_code(g.mode))
        .collect();
    assert_eq!(modes.first(), Some(&TorqueMode::SafeStop), "category 1");
    assert_eq!(modes.last(), Some(&TorqueMode::Off));
    assert!(
        !modes.contains(&TorqueMode::Normal),
        "no command after the latch"
    );
    assert!(rig.mon.off_acknowledged(), "the fake plant acknowledged");
}

#[test]
fn when_a_foreign_publisher_commands_expect_it_ignored_counted_and_reported_once() {
    let _one = serial();
    let (cfg, fake) = (config(0.2), Fake::new());
    let mut rig = Rig::new(&cfg, &fake);
    for _ in 0..5 {
        let rogue = TorqueCmd {
            seq: rig.k,
            tau_nm: [20.0; 3],
            ..TorqueCmd::default()
        };
        fake.commands.borrow_mut().push_back((ROGUE, rogue));
        rig.cycle(Cycle::default());
    }
    assert!(
        fake.torques
            .borrow()
            .iter()
            .all(|g| g.tau_nm == [0.5, -0.2, 0.1]),
        "only the controller's torques were sent"
    );
    assert_eq!(rig.io.origin.refused(), 5);
    // Reported at 1, 2 and 4 refused.
    assert_eq!(fake.events_of(EventKind::ForeignCommand).len(), 3);
}

#[test]
fn when_a_stop_is_requested_expect_the_safe_stop_then_torque_off_and_no_fault() {
    let _one = serial();
    let (cfg, fake) = (config(1.0), Fake::new());
    let mut rig = Rig::new(&cfg, &fake);
    for _ in 0..10 {
        rig.cycle(Cycle::default());
    }
    fake.control.set((true, false));
    rig.until_done(1000, Cycle::default());
    assert!(rig.mon.fault().is_none(), "a stop is not a fault");
    assert_eq!(fake.events_of(EventKind::StopRequested).len(), 1);
    let last = fake.last_torque().expect("torques");
    assert_eq!(TorqueMode::from_code(last.mode), TorqueMode::Off);
}

#[test]
fn when_the_e_stop_comes_expect_the_fault_latched_and_the_configured_stop() {
    let _one = serial();
    let (cfg, fake) = (config(1.0), Fake::new());
    let mut rig = Rig::new(&cfg, &fake);
    for _ in 0..10 {
        rig.cycle(Cycle::default());
    }
    fake.control.set((false, true));
    rig.cycle(Cycle::default());
    let f = rig.mon.fault().expect("latched");
    assert_eq!(f.reason, FaultReason::EmergencyStop);
    rig.until_done(1000, Cycle::default());
    let last = fake.last_torque().expect("torques");
    assert_eq!(TorqueMode::from_code(last.mode), TorqueMode::Off);
}

#[test]
fn when_the_plant_flags_a_hardware_fault_expect_torque_off_at_once() {
    let _one = serial();
    let (cfg, fake) = (config(1.0), Fake::new());
    let mut rig = Rig::new(&cfg, &fake);
    for _ in 0..10 {
        rig.cycle(Cycle::default());
    }
    rig.cycle(Cycle {
        sensor_flags: SENSOR_FLAG_HARDWARE_FAULT,
        ..Cycle::default()
    });
    let f = rig.mon.fault().expect("latched");
    assert_eq!((f.reason, f.cycle), (FaultReason::HardwareFault, 10));
    let last = fake.last_torque().expect("torques");
    assert_eq!(
        TorqueMode::from_code(last.mode),
        TorqueMode::Off,
        "category 0: no safe stop"
    );
}

#[test]
fn when_a_death_latches_the_fault_expect_its_message_in_the_event_and_the_record() {
    let _one = serial();
    let (cfg, fake) = (config(1.0), Fake::new());
    let mut rig = Rig::new(&cfg, &fake);
    for _ in 0..10 {
        rig.cycle(Cycle::default());
    }
    let death = ProcessDeath {
        reason: FaultReason::ControllerDead,
        detail: "controller exited: signal: 9 (SIGKILL)".into(),
        finished: false,
        exit: process::ExitNumbers {
            exit_code: None,
            signal: Some(9),
        },
    };
    let now = T0_NS + rig.k * rig.period_ns;
    rig.io.death(&mut rig.mon, now, death, rig.k).unwrap();
    let latched = fake.events_of(EventKind::FaultLatched);
    assert_eq!(
        latched[0].message_str(),
        "controller exited: signal: 9 (SIGKILL)"
    );
    let record = fault_record(
        &rig.mon.fault().expect("latched"),
        rig.io.latched_death.as_ref(),
    );
    assert_eq!(record.message, "controller exited: signal: 9 (SIGKILL)");
    assert_eq!((record.exit_code, record.signal), (None, Some(9)));
    assert_eq!(record.reason, "controller-dead");
}

#[test]
fn when_the_run_stops_or_faults_expect_no_allocation_on_the_gate_on_any_path() {
    let _one = serial();
    let cycle = |c: Cycle| move |r: &mut Rig<'_>| r.cycle(c);
    let over = [40.0, 0.0, 0.0];
    // Made by the watcher thread in a run: not the gate's allocation.
    let death = ProcessDeath {
        reason: FaultReason::ControllerDead,
        detail: String::from("controller exited: signal: 9 (SIGKILL)"),
        finished: false,
        exit: process::ExitNumbers::default(),
    };
    let paths: Vec<(&str, Path)> = vec![
        (
            "ctrl-c",
            Box::new(|r: &mut Rig<'_>| {
                delta_ipc::stop::request_stop();
                r.cycle(Cycle::default());
            }),
        ),
        (
            "supervisor stop",
            Box::new(|r: &mut Rig<'_>| {
                r.fake.control.set((true, false));
                r.cycle(Cycle::default());
            }),
        ),
        (
            "e-stop",
            Box::new(|r: &mut Rig<'_>| {
                r.fake.control.set((false, true));
                r.cycle(Cycle::default());
            }),
        ),
        ("end of the run", Box::new(cycle(Cycle::default()))),
        (
            "torque limit",
            Box::new(cycle(Cycle {
                tau_nm: Some(over),
                ..Cycle::default()
            })),
        ),
        (
            "non-finite torque",
            Box::new(cycle(Cycle {
                tau_nm: Some([f64::NAN, 0.0, 0.0]),
                ..Cycle::default()
            })),
        ),
        (
            "law error",
            Box::new(cycle(Cycle {
                cmd_flags: CMD_FLAG_LAW_ERROR,
                ..Cycle::default()
            })),
        ),
        (
            "hardware fault",
            Box::new(cycle(Cycle {
                sensor_flags: SENSOR_FLAG_HARDWARE_FAULT,
                ..Cycle::default()
            })),
        ),
        (
            "plant watchdog",
            Box::new(cycle(Cycle {
                sensor_flags: SENSOR_FLAG_WATCHDOG,
                ..Cycle::default()
            })),
        ),
        (
            "following error",
            Box::new(|r: &mut Rig<'_>| {
                for _ in 0..30 {
                    r.cycle(Cycle {
                        q_offset_rad: 0.5,
                        ..Cycle::default()
                    });
                }
            }),
        ),
        (
            "deadline misses",
            Box::new(|r: &mut Rig<'_>| {
                for _ in 0..30 {
                    r.cycle(Cycle {
                        cmd_after_ns: 900_000,
                        ..Cycle::default()
                    });
                }
            }),
        ),
        (
            "plant silent",
            Box::new(|r: &mut Rig<'_>| {
                for _ in 0..100 {
                    r.cycle(Cycle {
                        sample: false,
                        ..Cycle::default()
                    });
                }
            }),
        ),
        (
            "controller dead",
            Box::new(move |r: &mut Rig<'_>| {
                let now = T0_NS + r.k * r.period_ns;
                let k = r.k;
                r.io.death(&mut r.mon, now, death, k).unwrap();
            }),
        ),
    ];
    let mut counts = Vec::new();
    for (name, path) in paths {
        let fake = Fake::new();
        let n = allocations_on(path, &fake);
        // Each path did what it is named after: a stop without a fault, or its fault.
        let latched = fake.events_of(EventKind::FaultLatched);
        let stopped = !fake.events_of(EventKind::StopRequested).is_empty();
        let ended = fake
            .last_torque()
            .is_some_and(|g| TorqueMode::from_code(g.mode) == TorqueMode::Off);
        assert!(
            ended || name == "end of the run",
            "{name}: the run ended in torque off"
        );
        match name {
            "ctrl-c" | "supervisor stop" => assert!(stopped && latched.is_empty(), "{name}"),
            "end of the run" => assert!(latched.is_empty(), "{name}"),
            _ => assert_eq!(latched.len(), 1, "{name}: its fault"),
        }
        counts.push((name, n));
    }
    assert!(
        counts.iter().all(|(_, n)| *n == 0),
        "allocations on the gate's thread per path: {counts:?}"
    );
}
