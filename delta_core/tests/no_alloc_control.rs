//! The per-cycle step functions must not allocate: a counting global allocator wraps the
//! system one, and counts allocations made by this thread while the flag is set.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use delta_core::config::{ControllerKind, ScenarioKind, StackConfig, VelocityEstimatorConfig};
use delta_core::control::ControllerCore;
use delta_core::gate::Gate;
use delta_core::plant::Plant;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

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
            let mut cfg = StackConfig::default();
            cfg.run.controller = kind;
            cfg.run.scenario = ScenarioKind::PayloadStep;
            cfg.run.duration_s = 0.4;
            cfg.plant.noise_std_rad = 1e-5;
            cfg.control.velocity = velocity;
            assert_eq!(allocations_in_loop(&cfg, 400), 0, "{kind:?} {velocity:?}");
        }
    }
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
