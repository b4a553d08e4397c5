//! Test-only fault injection in the recorder (`[fault_injection]`, docs/SAFETY.md): the
//! recorder stalls once for `recorder_stall_ms` after it has seen controller state k, as a
//! recorder blocked on a slow disk would. `supervisor run` refuses a configuration that arms
//! it unless given `--allow-fault-injection`. No allocation.

use delta_core::config::FaultInjectionConfig;

/// The recorder's armed faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderFaults {
    stall_at: Option<u64>,
    stall: core::time::Duration,
}

impl RecorderFaults {
    /// The faults `cfg` arms.
    pub fn new(cfg: &FaultInjectionConfig) -> Self {
        Self {
            stall_at: cfg.recorder_stall_at_cycle,
            stall: core::time::Duration::from_millis(cfg.recorder_stall_ms),
        }
    }

    /// Hook after each drain: stalls (once) when the newest controller state seen is at or
    /// past the armed cycle. Returns true if it stalled.
    pub fn after_drain(&mut self, last_cycle: u64) -> bool {
        if self.stall_at.is_some_and(|c| last_cycle >= c) {
            self.stall_at = None;
            std::thread::sleep(self.stall);
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_stall_is_armed_expect_one_stall_at_that_cycle() {
        let cfg = FaultInjectionConfig {
            recorder_stall_at_cycle: Some(10),
            recorder_stall_ms: 1,
            ..FaultInjectionConfig::default()
        };
        let mut sut = RecorderFaults::new(&cfg);
        assert!(!sut.after_drain(9));
        assert!(sut.after_drain(12));
        assert!(!sut.after_drain(13), "once");
    }
}
