//! Test-only fault injection in the controller (`[fault_injection]`, docs/SAFETY.md).
//!
//! `supervisor run` refuses a configuration that arms any fault unless it is given
//! `--allow-fault-injection`. With nothing armed, the hooks are a few integer compares per
//! cycle. The hooks never allocate: a stall is a plain `std::thread::sleep`, an exit is
//! `std::process::exit`, an abort is `std::process::abort`, and a poisoned command is a copy
//! of the cycle's `ControllerStep` (a `Copy` type) kept in the injector.

use delta_core::config::FaultInjectionConfig;
use delta_core::control::ControllerStep;

/// The controller's armed faults.
#[derive(Debug, Clone, Copy)]
pub struct ControllerFaults {
    stall_at: Option<u64>,
    stall: core::time::Duration,
    nan_at: Option<u64>,
    inf_at: Option<u64>,
    huge_at: Option<u64>,
    huge_nm: f64,
    exit_at: Option<u64>,
    exit_code: i32,
    abort_at: Option<u64>,
    /// The poisoned copy of the cycle's step.
    scratch: Option<ControllerStep>,
}

impl ControllerFaults {
    /// The faults `cfg` arms.
    pub fn new(cfg: &FaultInjectionConfig) -> Self {
        Self {
            stall_at: cfg.controller_stall_at_cycle,
            stall: core::time::Duration::from_millis(cfg.controller_stall_ms),
            nan_at: cfg.controller_nan_at_cycle,
            inf_at: cfg.controller_inf_at_cycle,
            huge_at: cfg.controller_huge_torque_at_cycle,
            huge_nm: cfg.controller_huge_torque_nm,
            exit_at: cfg.controller_exit_at_cycle,
            exit_code: i32::from(cfg.controller_exit_code),
            abort_at: cfg.controller_abort_at_cycle,
            scratch: None,
        }
    }

    /// Hook before command `k` is published: exit, abort, or stall (once) if armed for a
    /// cycle <= `k` (a realtime loop that woke late may skip the armed cycle itself).
    pub fn before_publish(&mut self, k: u64) {
        let due = |at: Option<u64>| at.is_some_and(|c| k >= c);
        if due(self.exit_at) {
            std::process::exit(self.exit_code);
        }
        if due(self.abort_at) {
            std::process::abort();
        }
        if due(self.stall_at) {
            self.stall_at = None;
            std::thread::sleep(self.stall);
        }
    }

    /// Hook on the step whose torque becomes command `k`: NaN, infinity or a huge torque
    /// (once each) if armed for a cycle <= `k`. The step itself is unchanged; a poisoned copy
    /// is returned.
    pub fn poison<'a>(
        &'a mut self,
        k: u64,
        step: Option<&'a ControllerStep>,
    ) -> Option<&'a ControllerStep> {
        let due = |at: Option<u64>| at.is_some_and(|c| k >= c);
        let (joint, value) = if due(self.nan_at) {
            self.nan_at = None;
            (0, f64::NAN)
        } else if due(self.inf_at) {
            self.inf_at = None;
            (1, f64::INFINITY)
        } else if due(self.huge_at) {
            self.huge_at = None;
            (2, self.huge_nm)
        } else {
            return step;
        };
        let mut s = *step?;
        s.tau_cmd_nm[joint] = value;
        self.scratch = Some(s);
        self.scratch.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use delta_core::config::StackConfig;
    use delta_core::control::ControllerCore;

    fn a_step() -> ControllerStep {
        let cfg = StackConfig::default();
        let mut core = ControllerCore::new(&cfg).unwrap();
        let q = core.motion().start_q_rad();
        core.step(0, &q).unwrap()
    }

    #[test]
    fn when_nothing_is_armed_expect_step_unchanged() {
        let step = a_step();
        let mut sut = ControllerFaults::new(&FaultInjectionConfig::default());
        sut.before_publish(3);
        let out = sut.poison(3, Some(&step)).copied();
        assert_eq!(out, Some(step));
    }

    #[test]
    fn when_nan_is_armed_expect_nan_only_in_that_cycle() {
        let step = a_step();
        let cfg = FaultInjectionConfig {
            controller_nan_at_cycle: Some(7),
            controller_huge_torque_at_cycle: Some(8),
            ..FaultInjectionConfig::default()
        };
        let mut sut = ControllerFaults::new(&cfg);
        assert_eq!(sut.poison(6, Some(&step)).copied(), Some(step));
        assert!(sut.poison(7, Some(&step)).unwrap().tau_cmd_nm[0].is_nan());
        assert_eq!(sut.poison(8, Some(&step)).unwrap().tau_cmd_nm[2], 1e6);
        assert_eq!(sut.poison(9, Some(&step)).copied(), Some(step));
    }
}
