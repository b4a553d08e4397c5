//! Test-only fault injection in the plant (`[fault_injection]`, docs/SAFETY.md): the plant
//! stops publishing sensor samples from a given cycle on, while it keeps running and applying
//! the torques it receives (a drive whose feedback died). `supervisor run` refuses a
//! configuration that arms it unless given `--allow-fault-injection`. No allocation.

use delta_core::config::FaultInjectionConfig;

/// The plant's armed faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlantFaults {
    stop_publishing_at: Option<u64>,
}

impl PlantFaults {
    /// The faults `cfg` arms.
    pub fn new(cfg: &FaultInjectionConfig) -> Self {
        Self {
            stop_publishing_at: cfg.plant_stop_publishing_at_cycle,
        }
    }

    /// Hook before sensor sample `k` is published: false once the publishing stopped.
    pub fn publishes(&self, k: u64) -> bool {
        self.stop_publishing_at.is_none_or(|c| k < c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_stop_is_armed_expect_samples_from_that_cycle_suppressed() {
        let cfg = FaultInjectionConfig {
            plant_stop_publishing_at_cycle: Some(5),
            ..FaultInjectionConfig::default()
        };
        let sut = PlantFaults::new(&cfg);
        assert!(sut.publishes(4));
        assert!(!sut.publishes(5));
        assert!(!sut.publishes(6));
        assert!(PlantFaults::new(&FaultInjectionConfig::default()).publishes(u64::MAX));
    }
}
