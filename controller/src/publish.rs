//! `ControllerStep` -> wire payloads (no allocation).

use delta_core::Vector3;
use delta_core::control::ControllerStep;
use delta_ipc::{ControllerPorts, ControllerState, IpcError, TorqueCmd, services::publish};

/// `Vector3` -> `[f64; 3]`.
pub fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

/// Timing and flags of one cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleStamps {
    /// `t_sample_ns` of the sensor sample used.
    pub t_sample_ns: u64,
    /// When the sample was received, monotonic ns.
    pub t_sensor_recv_ns: u64,
    /// When the loop woke, monotonic ns.
    pub t_wake_ns: u64,
    /// Wake-up lateness, ns.
    pub wake_latency_ns: u64,
    /// Time in the control law, ns.
    pub compute_ns: u64,
    /// `CMD_FLAG_*`.
    pub flags: u32,
    /// Sensor gaps so far.
    pub sensor_gaps: u32,
}

/// Publishes `torque_cmd` k (and notifies), then `controller_state` k.
pub fn publish_cycle(
    ports: &ControllerPorts,
    k: u64,
    q_meas_rad: &[f64; 3],
    step: Option<&ControllerStep>,
    stamps: &CycleStamps,
) -> Result<(), IpcError> {
    let tau = step.map(|s| arr(&s.tau_cmd_nm)).unwrap_or([0.0; 3]);
    let cmd = TorqueCmd {
        seq: k,
        t_sample_ns: stamps.t_sample_ns,
        t_sensor_recv_ns: stamps.t_sensor_recv_ns,
        t_wake_ns: stamps.t_wake_ns,
        t_publish_ns: delta_ipc::clock::monotonic_ns(),
        tau_nm: tau,
        flags: stamps.flags,
        reserved: 0,
    };
    publish(
        &ports.torque_cmd.publisher,
        Some(&ports.torque_cmd_ready.port),
        cmd,
    )?;
    let mut st = ControllerState {
        seq: k,
        t_sample_ns: stamps.t_sample_ns,
        q_meas_rad: *q_meas_rad,
        tau_cmd_nm: tau,
        wake_latency_ns: stamps.wake_latency_ns,
        compute_ns: stamps.compute_ns,
        flags: stamps.flags,
        sensor_gaps: stamps.sensor_gaps,
        ..ControllerState::default()
    };
    if let Some(s) = step {
        st.qd_rad = arr(&s.qd_rad);
        st.qd_dot_radps = arr(&s.qd_dot_radps);
        st.qdot_est_radps = arr(&s.qdot_est_radps);
        st.xd_m = arr(&s.xd_m);
        st.x_meas_m = arr(&s.x_meas_m);
        st.e_x_m = arr(&s.e_x_m);
        st.e_q_rad = arr(&s.e_q_rad);
        st.s = arr(&s.s);
        st.w = arr(&s.w);
        st.theta_hat = arr(&s.theta_hat);
    }
    publish(&ports.state.publisher, None, st)?;
    Ok(())
}
