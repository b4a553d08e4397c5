//! The controller process: takes sensor sample k, runs the selected law
//! (`delta_core::control::ControllerCore`), publishes `torque_cmd` k and `controller_state` k.
//!
//! - [`cycle`]: one cycle, read -> update -> write: the law step on a new measurement and the
//!   wire payloads of a `ControllerStep`, shared by both loops.
//! - [`realtime`]: the realtime loop (owns the 1 ms clock: absolute sleep, optional
//!   sleep-then-spin, bounded poll for the sensor sample, sleeps every cycle).
//! - [`lockstep`]: the lockstep loop (waits for sensor k, answers, no sleeping).
//!
//! Neither loop allocates, logs or waits on a non-real-time peer once it runs; what happened
//! is returned as a [`LoopReport`] and logged by `main` after the loop.

pub mod cycle;
pub mod fault;
pub mod lockstep;
pub mod realtime;

use delta_core::control::ControlError;
use delta_ipc::IpcError;
use delta_rt::rt::RtError;
use thiserror::Error;

/// Why the controller stopped with an error.
#[derive(Debug, Error)]
pub enum ControllerError {
    /// The control law could not be built from the configuration.
    #[error("cannot build the control law: {0}")]
    Setup(#[from] ControlError),
    /// IPC set-up or transport failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A required real-time setting could not be obtained.
    #[error(transparent)]
    Rt(#[from] RtError),
    /// Realtime mode needs the start time.
    #[error("realtime mode needs --t0-ns (the monotonic start time, given by the supervisor)")]
    MissingT0,
    /// The sensor stream stopped in lockstep mode.
    #[error("no sensor sample {cycle} within {timeout_ms} ms: the plant is gone")]
    PeerTimeout {
        /// Cycle waited for.
        cycle: u64,
        /// Timeout.
        timeout_ms: u64,
    },
}

delta_ipc::ipc_error_from!(ControllerError);

/// After the last phase ([`delta_core::phases::RunPhase::Done`]) the gate makes the final
/// stop with the plant. The controller keeps its ports meanwhile (a peer that leaves mid-run
/// makes the others' iceoryx2 ports update their connections, which allocates on their loop
/// threads) and drains its sensor subscriber (in lockstep the plant's publisher waits for
/// every subscriber), until the plant's publisher is gone (the plant ends once it has
/// acknowledged the final torque off), a stop request, or the final stop's longest time.
pub fn linger_until_plant_ends(
    cfg: &delta_core::config::StackConfig,
    ports: &delta_ipc::ControllerPorts,
) {
    use delta_rt::clock::monotonic_ns;
    let stop_ns = cfg.safety.safe_stop.duration_ns().unwrap_or(0);
    let end = monotonic_ns() + stop_ns + cfg.safety.ack_timeout_ns() + LINGER_MARGIN_NS;
    loop {
        while let Ok(Some(_)) = ports.sensor.subscriber.receive() {}
        delta_ipc::services::drain_events(&ports.sensor_ready.port);
        let gone = delta_ipc::services::publisher_count(&ports.sensor.service) == 0;
        if gone || delta_rt::signal::stop_requested() || monotonic_ns() >= end {
            return;
        }
        std::thread::sleep(core::time::Duration::from_micros(200));
    }
}

/// Wall time [`linger_until_plant_ends`] allows beyond the final stop's own, ns.
const LINGER_MARGIN_NS: u64 = 5_000_000_000;

/// What a loop did, for the log after the run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopReport {
    /// Cycles answered with a command.
    pub cycles_done: u64,
    /// Cycles answered with the last (stale) sensor sample.
    pub stale_cycles: u64,
    /// Cycles skipped because the loop woke more than a period late.
    pub skipped_cycles: u64,
    /// Cycles in which the control law failed (zero torque sent, flagged).
    pub law_errors: u64,
    /// Sensor samples lost on the way (seq gaps).
    pub sensor_gaps: u64,
    /// The loop ended on a stop request.
    pub stopped: bool,
    /// Allocations on the loop thread in the steady state, from cycle
    /// `delta_rt::alloc_count::WARM_UP_CYCLES` on (`None`: not counted; see
    /// `delta_rt::alloc_count`).
    pub loop_allocations: Option<u64>,
}
