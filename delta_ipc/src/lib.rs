//! delta_ipc: the IPC contract of delta-rt, the only coupling between its processes.
//!
//! Transport: iceoryx2 0.10 publish-subscribe (zero-copy shared memory) plus one event service
//! per wake-up topic. Service names are `<instance>/<topic>` (instance: `--instance`, default
//! `delta`, checked by `delta_core::config::validate_instance_name`), events
//! `<instance>/<topic>/ready`.
//!
//! # Topics
//!
//! | topic | type name | from -> to | per cycle k |
//! | --- | --- | --- | --- |
//! | `sensor` | `delta_rt.SensorSample.v3` | plant -> controller, supervisor, recorder | q at T0 + k period |
//! | `torque_cmd` | `delta_rt.TorqueCmd.v2` | controller -> supervisor, recorder | the law's torque |
//! | `torque` | `delta_rt.GatedTorque.v2` | supervisor -> plant, recorder | the gated torque |
//! | `controller_state` | `delta_rt.ControllerState.v2` | controller -> supervisor, recorder | references, errors, s, w, theta_hat, timing |
//! | `supervisor_state` | `delta_rt.SupervisorState.v2` | supervisor -> recorder | mode, fault, misses, counters |
//! | `events` | `delta_rt.Event.v1` | supervisor -> recorder | on change only |
//!
//! # Fields and units
//!
//! | type | field | unit / meaning |
//! | --- | --- | --- |
//! | all | `seq` | cycle index k (events: running number; `cycle` is k) |
//! | all but torque and events | `published` | samples its publisher published on the topic, this one included: a gap is a sample lost on the way, a `seq` gap without one a cycle never published ([`PublishedCount`]; torque: `gate_seq` + 1, events: `seq` + 1) |
//! | all but events | `t_sample_ns` | monotonic ns at which the data was valid (lockstep: k period_ns) |
//! | SensorSample | `t_publish_ns` | monotonic ns, publication |
//! | SensorSample | `q_rad[3]` | measured angles, rad |
//! | SensorSample | `tau_applied_nm[3]`, `tau_applied_seq` | torque in effect, N m, and its seq |
//! | SensorSample | `tau_applied_gate_seq`, `tau_applied_mode` | the gate's `gate_seq` and the [`TorqueMode`] of the torque in effect (the acknowledgement) |
//! | SensorSample | `flags` | bit 0 watchdog tripped (torque off), bit 1 no torque yet, bit 2 hardware fault, bit 3 non-finite torque received (torque off), bit 4 foreign torques refused |
//! | SensorSample | `torque_gaps`, `refused_torques` | gated torques lost (seq gaps), torques refused (not from the gate), totals |
//! | TorqueCmd | `t_sensor_recv_ns`, `t_wake_ns`, `t_publish_ns` | monotonic ns of each stage |
//! | TorqueCmd | `tau_nm[3]` | commanded torque, N m (unlimited) |
//! | TorqueCmd | `flags` | bit 0 sensor stale (last sample reused), bit 1 law error |
//! | GatedTorque | `gate_seq` | the gate's message counter, +1 per message (safe stop and off included) |
//! | GatedTorque | `t_cmd_publish_ns`, `t_gate_recv_ns`, `t_gate_publish_ns` | monotonic ns |
//! | GatedTorque | `tau_nm[3]` | torque to apply, N m, within the limit |
//! | GatedTorque | `mode`, `verdict` | 0 normal / 1 safe stop / 2 off; 0 pass / 1 clamped / 2 fault / 3 n.a. |
//! | ControllerState | `qd_rad`, `qd_dot_radps`, `q_meas_rad`, `qdot_est_radps` | rad, rad/s |
//! | ControllerState | `xd_m`, `x_meas_m`, `e_x_m`; `e_q_rad` | m; rad |
//! | ControllerState | `s`, `w`, `theta_hat`, `tau_cmd_nm` | rad/s, N m, [kg m^2, kg, kg m], N m |
//! | ControllerState | `wake_latency_ns`, `compute_ns`, `flags`, `sensor_gaps` | ns, ns, as TorqueCmd, total |
//! | SupervisorState | `t_ns`, `state`, `fault_reason`, `fault_cycle` | ns, [`SupervisorMode`], [`reason`], k |
//! | SupervisorState | `deadline_late_total`, `deadline_missed_total`, `consecutive_misses` | cycles |
//! | SupervisorState | `max_abs_tau_nm`, `cycles_gated`, `cycles_clamped`, `cmd_gaps` | N m, cycles |
//! | Event | `cycle`, `t_ns`, `kind`, `reason`, `joint`, `value`, `message[64]` | k, ns, [`EventKind`], [`reason`], 0-2 or none, f64, UTF-8 |
//!
//! # Protocol
//!
//! - realtime: the plant samples at T0 + k period and publishes sensor k; the controller wakes
//!   at T0 + k period + phase offset, polls for sensor k for at most `sensor_wait_us` (reuses
//!   the last sample and flags `sensor stale` if it did not come), publishes torque_cmd k and
//!   controller_state k; the supervisor gates torque_cmd k on its event (same core as the
//!   controller, higher priority), checks the deadline (arrival - t_sample_ns >
//!   `deadline_us`: late), publishes torque k; the plant, polling for it, applies it when it
//!   arrives (zero-order hold, real transport delay). The schedule of each process within
//!   the cycle: docs/ARCHITECTURE.md, "The realtime cycle".
//! - lockstep: the same messages; each process waits for its peer (bounded spin, then the
//!   event), nobody sleeps, nothing is dropped (blocking delivery).
//!
//! See [`services`] for the buffer, overflow and backpressure choices and the waits, [`time`]
//! for the time base, [`stop`] for the stop request the waits honour.
//!
//! This crate is the contract only: payloads, topics, services, ports, seq and wait, set up
//! from [`IpcSettings`] (not the whole configuration). The process runtime (child entry,
//! real-time set-up, sleeping, signals, the allocation counter, histograms) is `delta_rt`, so
//! a driver that speaks the contract pulls neither clap, anyhow nor tracing-subscriber.

pub mod control;
pub mod error;
pub mod origin;
pub mod payload;
pub mod ports;
pub mod seq;
pub mod services;
pub mod stop;
pub mod time;
pub mod topics;

pub use error::{IpcError, OpenError, SendError, WaitError};
pub use origin::{GateIdentity, PublisherId, PublisherIdentity, Received};
pub use payload::*;
pub use ports::{
    ControllerPorts, Incoming, Outgoing, PlantPorts, RecorderPorts, SupervisorPorts, Wake,
    open_controller_ports, open_plant_ports, open_recorder_ports, open_supervisor_ports,
};
pub use seq::SeqTracker;
pub use services::{IpcSettings, Peers, Role, StackNode, Topic};

/// How long a lockstep process waits for its peer before giving up, ns. Generous: a lockstep
/// peer answers in microseconds; this only bounds the wait when a peer hangs.
pub const LOCKSTEP_PEER_TIMEOUT_NS: u64 = 10_000_000_000;

/// How long a lockstep wait spins (yielding) on the subscriber before it blocks on the event,
/// ns: the one value of every lockstep loop (plant, controller, gate).
pub const LOCKSTEP_SPIN_NS: u64 = 200_000;

/// How long processes wait for their peers to connect at start-up, ms.
pub const CONNECT_TIMEOUT_MS: u64 = 10_000;

/// Fault reason codes on the wire (`SupervisorState::fault_reason`, `Event::reason`): the
/// stable codes of `delta_core::safety::FaultReason::code()` (`FaultReason::ALL` lists every
/// reason; docs/SAFETY.md has the table), 0 for none.
pub mod reason {
    pub use delta_core::gate::FaultReason;

    /// No fault.
    pub const NONE: u32 = 0;

    /// The wire code of a reason.
    pub fn code(reason: Option<FaultReason>) -> u32 {
        reason.map_or(NONE, FaultReason::code)
    }
}
