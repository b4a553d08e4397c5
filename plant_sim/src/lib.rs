//! The simulated Delta robot behind the contract a hardware driver would use.
//!
//! - [`driver`]: the realtime loop (samples at T0 + k period, applies gated torques as they
//!   arrive, zero-order hold with the real transport delay, watchdog).
//! - [`lockstep`]: publishes sample k, waits for gated torque k, steps exactly one period.
//!
//! The watchdog ([`Watchdog`]) is the last line of defence: no fresh gated torque for
//! `plant.watchdog_periods` periods turns the torque off (latched for the rest of the run), and
//! every later sensor sample carries `SENSOR_FLAG_WATCHDOG`, whether or not the supervisor is
//! alive.

pub mod driver;
pub mod fault;
pub mod lockstep;

use delta_core::plant::PlantError;
use delta_ipc::IpcError;
use delta_ipc::rt::RtError;
use thiserror::Error;

/// Why the plant stopped with an error.
#[derive(Debug, Error)]
pub enum PlantSimError {
    /// The plant could not be built or integrated.
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    /// IPC failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A required real-time setting could not be obtained.
    #[error(transparent)]
    Rt(#[from] RtError),
    /// Realtime mode needs T0.
    #[error("realtime mode needs --t0-ns (the monotonic start time, given by the supervisor)")]
    MissingT0,
    /// No gated torque in lockstep mode.
    #[error("no gated torque {cycle} within {timeout_ms} ms: the supervisor is gone")]
    PeerTimeout {
        /// Cycle waited for.
        cycle: u64,
        /// Timeout.
        timeout_ms: u64,
    },
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct PlantReport {
    /// Periods simulated.
    pub cycles: u64,
    /// Gated torques applied.
    pub torques_applied: u64,
    /// Gated torques lost on the way (seq gaps).
    pub torque_gaps: u64,
    /// Cycle in which the watchdog tripped, if it did.
    pub watchdog_tripped_at: Option<u64>,
    /// Periods the actuators saturated.
    pub saturated_cycles: u64,
    /// Stopped on a request.
    pub stopped: bool,
    /// Allocations on the loop thread in the steady state, from cycle
    /// `delta_ipc::alloc_count::WARM_UP_CYCLES` on (`None`: not counted; see
    /// `delta_ipc::alloc_count`).
    pub loop_allocations: Option<u64>,
    /// Arrival of gated torques (preallocated histograms, see `delta_ipc::timing`).
    pub timing: delta_ipc::timing::PlantTiming,
}

/// The plant's watchdog: no fresh gated torque *sent* within `watchdog_periods` periods turns
/// the torque off (latched for the rest of the run).
///
/// It is time-based on the supervisor's publication time of each torque, not a count of the
/// plant's own periods: torques published while the plant itself stalled wait in its buffer
/// and feed it when it wakes (a stalled simulator does not blame the supervisor), and a plant
/// that is late in every period still trips when the torques really stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdog {
    limit_ns: u64,
    last_fed_ns: u64,
    tripped: bool,
}

impl Watchdog {
    /// Trips when no torque was published for `limit_periods` periods of `period_ns`, counted
    /// from `start_ns` until the first torque.
    pub fn new(limit_periods: u32, period_ns: u64, start_ns: u64) -> Self {
        Self {
            limit_ns: u64::from(limit_periods.max(1)) * period_ns,
            last_fed_ns: start_ns,
            tripped: false,
        }
    }

    /// A fresh gated torque arrived; `t_published_ns` is when the supervisor published it.
    pub fn fed(&mut self, t_published_ns: u64) {
        self.last_fed_ns = self.last_fed_ns.max(t_published_ns);
    }

    /// Evaluates the watchdog at `now_ns`; returns true if it is (now or already) tripped.
    pub fn check(&mut self, now_ns: u64) -> bool {
        if now_ns.saturating_sub(self.last_fed_ns) > self.limit_ns {
            self.tripped = true;
        }
        self.tripped
    }

    /// True once tripped.
    pub fn tripped(&self) -> bool {
        self.tripped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_torques_stop_for_the_limit_expect_trip_latched() {
        const P: u64 = 1_000_000;
        let mut sut = Watchdog::new(3, P, 0);
        sut.fed(P);
        assert!(!sut.check(2 * P));
        assert!(!sut.check(4 * P), "exactly the limit is not beyond it");
        assert!(sut.check(4 * P + 1));
        sut.fed(5 * P);
        assert!(sut.check(5 * P), "latched");
    }

    #[test]
    fn when_torques_published_during_a_plant_stall_arrive_late_expect_no_trip() {
        const P: u64 = 1_000_000;
        let mut sut = Watchdog::new(3, P, 0);
        // The plant slept 10 periods; on waking it drains torques sent meanwhile.
        sut.fed(9 * P);
        assert!(!sut.check(10 * P));
    }

    #[test]
    fn when_no_torque_ever_arrives_expect_trip_after_the_limit_from_start() {
        const P: u64 = 1_000_000;
        let mut sut = Watchdog::new(3, P, 100 * P);
        assert!(!sut.check(102 * P));
        assert!(sut.check(104 * P));
    }
}
