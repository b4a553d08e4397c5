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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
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
}

/// The plant's watchdog: counts periods without a fresh gated torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdog {
    limit_periods: u32,
    quiet_periods: u32,
    tripped: bool,
}

impl Watchdog {
    /// Trips after `limit_periods` periods without a fresh torque.
    pub fn new(limit_periods: u32) -> Self {
        Self {
            limit_periods: limit_periods.max(1),
            quiet_periods: 0,
            tripped: false,
        }
    }

    /// A fresh gated torque arrived.
    pub fn fed(&mut self) {
        self.quiet_periods = 0;
    }

    /// A period ended; returns true if the watchdog is (now or already) tripped. Latched.
    pub fn end_period(&mut self, fresh_this_period: bool) -> bool {
        if fresh_this_period {
            self.quiet_periods = 0;
        } else {
            self.quiet_periods = self.quiet_periods.saturating_add(1);
        }
        if self.quiet_periods >= self.limit_periods {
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
        let mut sut = Watchdog::new(3);
        assert!(!sut.end_period(true));
        assert!(!sut.end_period(false));
        assert!(!sut.end_period(false));
        assert!(sut.end_period(false));
        assert!(sut.end_period(true), "latched");
    }
}
