//! The per-cycle step functions must not allocate: a counting global allocator wraps the
//! system one, and counts allocations made by this thread while the flag is set.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::Ordering;

use delta_core::config::{ControllerKind, ScenarioKind, StackConfig, VelocityEstimatorConfig};
use delta_core::control::ControllerCore;
use delta_core::dynamics::DeltaModel;
use delta_core::plant::Plant;
use delta_core::safety::limiter::{FaultReason, Gate};
use delta_core::safety::monitor::{
    Action, CommandIn, DeathIn, Input, Monitor, MonitorConfig, SensorIn,
};

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// This thread's count: tests run in parallel threads, each counts its own.
    static THREAD_ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// The allocations counted on this thread (the tests read it before and after their loop).
struct ThreadCount;

impl ThreadCount {
    fn load(&self, _: Ordering) -> u64 {
        THREAD_ALLOCATIONS.try_with(Cell::get).unwrap_or(0)
    }
    fn fetch_add(&self, n: u64, _: Ordering) {
        let _ = THREAD_ALLOCATIONS.try_with(|c| c.set(c.get() + n));
    }
}

static ALLOCATIONS: ThreadCount = ThreadCount;

fn counting() -> bool {
    COUNTING.try_with(|c| c.get()).unwrap_or(false)
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `cycles` closed-loop cycles of `cfg` with counting on; returns the allocations.
fn allocations_in_loop(cfg: &StackConfig, cycles: u64) -> u64 {
    let mut core = ControllerCore::new(cfg).unwrap();
    let mut plant = Plant::new(cfg).unwrap();
    let gate = Gate::new(&cfg.safety);
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let mut ok = true;
    for k in 0..cycles {
        let y = plant.measure();
        let st = core.step(k, &y);
        let Ok(st) = st else {
            ok = false;
            break;
        };
        let g = gate.check(&st.tau_cmd_nm);
        if plant.step(&g.tau_nm).is_err() {
            ok = false;
            break;
        }
    }
    COUNTING.with(|c| c.set(false));
    assert!(ok, "the loop failed");
    ALLOCATIONS.load(Ordering::Relaxed) - before
}

#[test]
fn when_every_law_runs_many_cycles_expect_no_allocation() {
    for kind in ControllerKind::ALL {
        for velocity in [
            VelocityEstimatorConfig::BackwardDifference,
            VelocityEstimatorConfig::ErrorDifference,
            VelocityEstimatorConfig::Filtered { cutoff_hz: 200.0 },
            VelocityEstimatorConfig::Levant {
                lipschitz_radps2: 2000.0,
            },
        ] {
            let mut cfg = StackConfig::paper_protocol();
            cfg.run.controller = kind;
            cfg.run.scenario = ScenarioKind::PayloadStep;
            cfg.run.duration_s = 0.4;
            cfg.plant.noise_std_rad = 1e-5;
            cfg.control.velocity = velocity;
            for compensation in [0.0, 1.0] {
                cfg.control.delay_compensation_periods = compensation;
                assert_eq!(
                    allocations_in_loop(&cfg, 400),
                    0,
                    "{kind:?} {velocity:?} delay compensation {compensation}"
                );
                // With an identified model (`[model]`: theta and the friction feedforward).
                let mut identified = cfg.clone();
                identified.model.theta = Some([0.0093, 0.241, 0.0401]);
                identified.model.viscous_nms_per_rad = Some([0.02; 3]);
                identified.model.coulomb_nm = Some([0.05; 3]);
                assert_eq!(
                    allocations_in_loop(&identified, 400),
                    0,
                    "{kind:?} {velocity:?} delay compensation {compensation}, [model]"
                );
            }
        }
    }
}

#[test]
fn when_the_monitor_gates_faults_and_safe_stops_expect_no_allocation() {
    let cfg = StackConfig::paper_protocol();
    let period_ns = cfg.run.period_ns;
    let t0_ns = 1_000_000_000;
    let q_rad = {
        let y = Plant::new(&cfg).unwrap().measure();
        [y[0], y[1], y[2]]
    };
    let mut sut = Monitor::new(
        MonitorConfig {
            motion: None,
            applied: None,
            ..MonitorConfig::realtime(&cfg, t0_ns)
        },
        DeltaModel::new(&cfg.robot),
    );
    let mut forwarded = 0u64;
    let mut safe_stop = 0u64;
    let mut off = 0u64;
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    for k in 0..1200u64 {
        let t_ns = t0_ns + k * period_ns;
        let sample = SensorIn {
            seq: k,
            t_sample_ns: t_ns,
            q_rad,
            watchdog_tripped: false,
            ..SensorIn::default()
        };
        sut.step(t_ns, Input::Sensor(sample));
        // Clamped commands, then NaN at cycle 300 (a fault, then the safe stop).
        let tau = if k == 300 { f64::NAN } else { 23.5 };
        let cmd = CommandIn {
            seq: k,
            t_sample_ns: t_ns,
            tau_nm: [tau, -1.0, 0.5],
            law_error: false,
            stale: false,
        };
        let now = t_ns + 100_000;
        let mut actions = [Action::Hold; 4];
        actions[0] = sut.step(now, Input::Command(cmd)).action;
        actions[1] = sut.step(now, Input::Tick).action;
        actions[2] = sut
            .step(
                now,
                Input::Death(DeathIn {
                    reason: FaultReason::RecorderDead,
                    finished: false,
                }),
            )
            .action;
        actions[3] = sut.step(now, Input::Answer).action;
        for a in actions {
            match a {
                Action::Forward { .. } => forwarded += 1,
                Action::SafeStop { .. } => safe_stop += 1,
                Action::TorqueOff { .. } => off += 1,
                Action::Hold => {}
            }
        }
    }
    COUNTING.with(|c| c.set(false));
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    // Torque off is re-sent for each sample until the plant acknowledges it, here never: for
    // `safety.ack_timeout_ms` (100 samples).
    assert_eq!((forwarded, safe_stop, off), (300, 500, 100));
    assert_eq!(allocations, 0);
}

#[test]
fn when_the_monitor_checks_motion_reference_and_applied_torque_expect_no_allocation() {
    let cfg = StackConfig::paper_protocol();
    let period_ns = cfg.run.period_ns;
    let reference =
        delta_core::trajectory::Trajectory::new(&cfg.trajectory, cfg.run.scenario, &cfg.robot)
            .unwrap();
    let mut sut = Monitor::new(
        MonitorConfig::lockstep(&cfg, u64::MAX),
        DeltaModel::new(&cfg.robot),
    )
    .with_phases(delta_core::phases::PhasePlan::new(&cfg).unwrap());
    let mut applied: Option<(u64, [f64; 3])> = None;
    let mut forwarded = 0u64;
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    for k in 0..1200u64 {
        let t_ns = k * period_ns;
        // The robot on its reference; the plant applies what the gate sent last.
        let q = reference.joint(t_ns as f64 * 1e-9).unwrap().q_rad;
        let sample = SensorIn {
            seq: k,
            t_sample_ns: t_ns,
            q_rad: [q[0], q[1], q[2]],
            tau_applied_nm: applied.map_or([0.0; 3], |a| a.1),
            applied_gate_seq: applied.map(|a| a.0),
            applied_off: applied.is_none(),
            ..SensorIn::default()
        };
        sut.step(t_ns, Input::Sensor(sample));
        let tau = [1.0 + 1e-3 * k as f64, -1.0, 0.5];
        let cmd = CommandIn {
            seq: k,
            t_sample_ns: t_ns,
            tau_nm: tau,
            law_error: false,
            stale: false,
        };
        if let Action::Forward { tau_nm, .. } = sut.step(t_ns, Input::Command(cmd)).action {
            applied = Some((forwarded, tau_nm));
            forwarded += 1;
        }
    }
    COUNTING.with(|c| c.set(false));
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert_eq!(sut.fault(), None, "every limit holds on the reference");
    assert_eq!(forwarded, 1200);
    assert_eq!(allocations, 0);
}

#[test]
fn when_counting_a_vec_expect_the_counter_to_work() {
    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let v: Vec<u8> = Vec::with_capacity(16);
    std::hint::black_box(&v);
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(false));
    assert!(after > before);
}
