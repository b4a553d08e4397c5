//! The plant process: the simulated Delta robot, behind the contract a hardware driver uses.
//!
//! - [`hardware`]: the [`Hardware`] trait (read the sample, write a torque, end a period,
//!   limits, faults, enable and disable) and [`SimHardware`], the simulated robot. A driver of
//!   real drives implements `Hardware` and nothing else.
//! - [`cycle`]: one period, read -> update -> write, shared by both loops.
//! - [`realtime`]: the realtime loop (samples at T0 + k period, applies gated torques as they
//!   arrive, zero-order hold with the real transport delay, watchdog, skip-ahead).
//! - [`lockstep`]: publishes sample k, waits for gated torque k, steps exactly one period.
//!
//! The drives: [`SimHardware`] (the simulated robot, `delta_core::hardware`) or the EtherCAT
//! driver (the `ethercat` crate); the emulated drives the tests run it against are test
//! equipment in the `virtual_drive` crate, not in this process.
//!
//! The plant trusts only the gate (issue 13; [`cycle::Cycle::receive`]):
//! - a torque that does not come from the gate's publisher (iceoryx2's origin of the sample,
//!   pinned before the loop by [`connect`], see `delta_ipc::origin`) is refused: not applied,
//!   not fed to the watchdog, counted in `SensorSample::refused_torques`, and every later
//!   sample carries `SENSOR_FLAG_FOREIGN_TORQUE`;
//! - a gated torque is clamped to `safety.torque_limit_nm` by the plant itself;
//! - a non-finite torque turns the torque off (latched) and every later sample carries
//!   `SENSOR_FLAG_TORQUE_NON_FINITE`;
//! - the watchdog ([`Watchdog`]), the last line of defence, runs on the plant's own clock: no
//!   fresh gated torque arrived for `plant.watchdog_periods` periods turns the torque off
//!   (latched), checked in every period including those a stall lost, and every later sample
//!   carries `SENSOR_FLAG_WATCHDOG`, whether or not the supervisor is alive.

pub mod cycle;
pub mod fault;
pub mod hardware;
pub mod lockstep;
pub mod realtime;

pub use hardware::{Hardware, Limits, Reading, SimHardware, Status};

use delta_core::plant::PlantError;
use delta_ipc::origin::wait_for_gate_publisher;
use delta_ipc::{GateIdentity, IpcError, Peers, PlantPorts, PublisherId};
use delta_rt::rt::RtError;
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
    /// The EtherCAT drives (`hardware.plant = "ethercat"`).
    #[error(transparent)]
    Ethercat(#[from] ethercat::EthercatError),
    /// Realtime mode needs T0.
    #[error("realtime mode needs --t0-ns (the monotonic start time, given by the supervisor)")]
    MissingT0,
    /// The hardware gave no reading in lockstep (a lockstep peer waits for every sample).
    #[error(
        "no reading of the hardware for cycle {cycle} in lockstep (every sample is waited for)"
    )]
    NoReading {
        /// The cycle.
        cycle: u64,
    },
    /// No gated torque in lockstep mode.
    #[error("no gated torque {cycle} within {timeout_ms} ms: the supervisor is gone")]
    PeerTimeout {
        /// Cycle waited for.
        cycle: u64,
        /// Timeout.
        timeout_ms: u64,
    },
}

delta_ipc::ipc_error_from!(PlantSimError);

/// Warns (before the loop) when the gate may forward more torque than the hardware applies:
/// `safety.torque_limit_nm` above an actuator's limit. Not an error: the simulation's
/// configuration is validated elsewhere, and a drive's own limit is the last word.
pub fn warn_if_limits_below_safety<H: Hardware>(hw: &H, cfg: &delta_core::config::StackConfig) {
    let limits = hw.limits();
    let safety = cfg.safety.torque_limit_nm;
    if let Some((joint, lim)) = limits
        .tau_max_nm
        .iter()
        .enumerate()
        .find(|(_, l)| **l < safety)
    {
        tracing::warn!(
            "hardware: joint {joint} applies at most {lim} N m, below safety.torque_limit_nm \
             ({safety} N m): larger gated torques are saturated by the actuator"
        );
    }
}

/// Start-up common to both loops: waits for the subscribers of `sensor` (`peers`), then for
/// the gate's publisher on `torque` (`gate`, see `delta_ipc::origin`), whose id the run trusts
/// from then on. Allocates (before the loop).
pub fn connect(
    ports: &PlantPorts,
    peers: Peers,
    gate: &GateIdentity,
) -> Result<PublisherId, PlantSimError> {
    let connect = core::time::Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    ports.sensor.wait_for_subscribers(peers, connect)?;
    let id = wait_for_gate_publisher(&ports.torque.service, gate, connect)?;
    tracing::info!(
        "applying torques from the gate's publisher {id} only (node {}{})",
        gate.node_name(),
        gate.pid()
            .map(|p| format!(", process {p}"))
            .unwrap_or_default()
    );
    Ok(id)
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct PlantReport {
    /// Periods simulated.
    pub cycles: u64,
    /// Sensor samples published (fewer than `cycles` when periods were skipped after a
    /// stall or a fault injection withheld them).
    pub sensor_published: u64,
    /// Periods the hardware had no reading for (a drive's frame lost or back late:
    /// [`Hardware::read`] gave none): missed cycles, no sample published.
    pub readings_missing: u64,
    /// Gated torques applied (fresh torques of the gate).
    pub torques_applied: u64,
    /// Torques refused because they did not come from the gate's publisher.
    pub torques_refused: u64,
    /// Gated torques the plant clamped to `safety.torque_limit_nm` itself.
    pub torques_clamped: u64,
    /// Cycle in which a non-finite gated torque arrived (torque off from then on), if one did.
    pub non_finite_at: Option<u64>,
    /// The period (of the plant's clock) in which the last fresh gated torque that fed the
    /// watchdog arrived (once it tripped, none feeds it).
    pub last_gate_torque_cycle: Option<u64>,
    /// Gated torques lost on the way (seq gaps).
    pub torque_gaps: u64,
    /// Cycle in which the watchdog tripped, if it did: `last_gate_torque_cycle +
    /// watchdog_periods` (without any torque: `watchdog_periods`, counted from period 0).
    pub watchdog_tripped_at: Option<u64>,
    /// `plant.watchdog_periods` of the run.
    pub watchdog_periods: u32,
    /// Periods the actuators saturated.
    pub saturated_cycles: u64,
    /// Stopped on a request.
    pub stopped: bool,
    /// Allocations on the loop thread in the steady state, from cycle
    /// `delta_rt::alloc_count::WARM_UP_CYCLES` on (`None`: not counted; see
    /// `delta_rt::alloc_count`).
    pub loop_allocations: Option<u64>,
    /// Arrival of gated torques (preallocated histograms, see `delta_rt::timing`).
    pub timing: delta_rt::timing::PlantTiming,
}

pub use delta_core::safety::watchdog::Watchdog;
