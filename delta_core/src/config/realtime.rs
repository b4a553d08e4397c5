//! `[realtime]`: cores, priorities and timing of the real-time processes.

use serde::{Deserialize, Serialize};

use super::{ConfigError, NS_PER_US, Unit, duration_ns, validated_ns};

/// Real-time set-up of the processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Core the controller's loop is pinned to; `None` leaves it free.
    pub controller_core: Option<usize>,
    /// SCHED_FIFO priority of the controller (1-99).
    pub controller_priority: u8,
    /// Core of the supervisor's gate; `None` leaves it free. By default the controller's
    /// core: the controller's notification then wakes the gate without a cross-core wake-up
    /// (on a kernel without full preemption those wait for the other core's kernel code).
    pub supervisor_core: Option<usize>,
    /// SCHED_FIFO priority of the supervisor's gate (1-99). Above the controller's and the
    /// plant's: the monitor preempts what it monitors (a runaway controller cannot starve the
    /// gate on their shared core), and the event-driven gate works a few us per cycle.
    pub supervisor_priority: u8,
    /// Core of the plant simulator / hardware driver (and housekeeping); `None`: free.
    pub plant_core: Option<usize>,
    /// SCHED_FIFO priority of the plant simulator / driver (1-99), below the supervisor's.
    pub plant_priority: u8,
    /// Lock all memory (`mlockall`) in the real-time processes.
    pub lock_memory: bool,
    /// Hold `/dev/cpu_dma_latency` at 0 while running.
    pub hold_dma_latency: bool,
    /// The controller wakes this long after the plant's sampling instant, us.
    pub phase_offset_us: u64,
    /// After waking, the controller polls for sensor sample k for at most this long, us.
    pub sensor_wait_us: u64,
    /// The controller's wake-up and the plant's sampling instant: sleep until this long
    /// before the time, then spin on the clock, us (0: plain sleep). docs/PLATFORM.md: 50 us of
    /// spin takes the median wake-up error from ~24 us to ~0.1 us for ~5 % of a core.
    pub spin_before_wake_us: u64,
    /// After publishing sample k the plant busy-polls for gated torque k for at most this long,
    /// then waits on the `torque/ready` event for the rest of the period, us (0: event only).
    pub plant_torque_spin_us: u64,
    /// Fail instead of warning when a real-time setting cannot be obtained.
    pub require: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            controller_core: Some(1),
            controller_priority: 80,
            supervisor_core: Some(1),
            supervisor_priority: 85,
            plant_core: Some(0),
            plant_priority: 70,
            lock_memory: true,
            hold_dma_latency: true,
            phase_offset_us: 0,
            sensor_wait_us: 300,
            spin_before_wake_us: 50,
            plant_torque_spin_us: 150,
            require: false,
        }
    }
}

impl RealtimeConfig {
    /// Checks `[realtime]` with the control period `period_ns` (`run.period_ns`, which bounds
    /// the phase, the sensor wait and the spins); the message names the key.
    pub(super) fn validate(&self, period_ns: u64) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        for (name, prio) in [
            ("realtime.controller_priority", self.controller_priority),
            ("realtime.supervisor_priority", self.supervisor_priority),
            ("realtime.plant_priority", self.plant_priority),
        ] {
            if !(1..=99).contains(&prio) {
                return bad(format!("{name} must be 1 to 99, got {prio}"));
            }
        }
        if self.supervisor_priority <= self.controller_priority.max(self.plant_priority) {
            return bad(format!(
                "realtime.supervisor_priority ({}) must be above realtime.controller_priority \
                 ({}) and realtime.plant_priority ({}): the gate must preempt the processes it \
                 monitors",
                self.supervisor_priority, self.controller_priority, self.plant_priority
            ));
        }
        // Each of them is shorter than the period (in us, rounded down: at most period - 1 ns
        // when the period is not a whole number of us); converted without wrapping.
        let below_period_us = (period_ns - 1) / NS_PER_US;
        let phase_ns = duration_ns(
            "realtime.phase_offset_us",
            self.phase_offset_us,
            Unit::Us,
            0,
            below_period_us,
        )?;
        let wait_ns = duration_ns(
            "realtime.sensor_wait_us",
            self.sensor_wait_us,
            Unit::Us,
            0,
            below_period_us,
        )?;
        if phase_ns + wait_ns >= period_ns {
            return bad(
                "realtime.phase_offset_us + realtime.sensor_wait_us must be shorter than the period"
                    .into(),
            );
        }
        for (key, us) in [
            ("realtime.spin_before_wake_us", self.spin_before_wake_us),
            ("realtime.plant_torque_spin_us", self.plant_torque_spin_us),
        ] {
            duration_ns(key, us, Unit::Us, 0, below_period_us)?;
        }
        Ok(())
    }

    /// `phase_offset_us` in ns (exact for a validated configuration).
    pub fn phase_offset_ns(&self) -> u64 {
        validated_ns(self.phase_offset_us, NS_PER_US)
    }

    /// `sensor_wait_us` in ns (exact for a validated configuration).
    pub fn sensor_wait_ns(&self) -> u64 {
        validated_ns(self.sensor_wait_us, NS_PER_US)
    }

    /// `spin_before_wake_us` in ns (exact for a validated configuration).
    pub fn spin_before_wake_ns(&self) -> u64 {
        validated_ns(self.spin_before_wake_us, NS_PER_US)
    }

    /// `plant_torque_spin_us` in ns (exact for a validated configuration).
    pub fn plant_torque_spin_ns(&self) -> u64 {
        validated_ns(self.plant_torque_spin_us, NS_PER_US)
    }
}
