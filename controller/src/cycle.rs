//! One controller cycle, read -> update -> write (ros2_control's order), as both loops
//! ([`crate::realtime`], [`crate::lockstep`]) run it:
//!
//! - **read**: the loop gets sensor sample k (realtime: a bounded poll; lockstep: a wait).
//! - **update**: [`Cycle::update`] steps the law once per new measurement, at the sample's own
//!   instant; without one it holds the last command, flagged stale.
//! - **write**: [`Cycle::write`] publishes `torque_cmd` k (+ notify) and `controller_state` k
//!   ([`publish_cycle`], after the fault-injection hooks).
//!
//! No allocation, no logging, no blocking call.

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::control::{ControlError, ControllerCore, ControllerStep};
use delta_core::phases::RunPhase;
use delta_ipc::{
    CMD_FLAG_LAW_ERROR, CMD_FLAG_PARK_REQUESTED, CMD_FLAG_SENSOR_STALE, ControllerPorts,
    ControllerState, IpcError, SensorSample, TorqueCmd,
};

use crate::LoopReport;
use crate::fault::ControllerFaults;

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

/// What an update did: the flags and the time in the law.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Update {
    /// `CMD_FLAG_SENSOR_STALE` and / or `CMD_FLAG_LAW_ERROR`.
    pub flags: u32,
    /// Time in the control law, ns (0 when it did not step).
    pub compute_ns: u64,
}

/// The law and what a cycle keeps from the previous one.
#[derive(Debug)]
pub struct Cycle {
    core: ControllerCore,
    faults: ControllerFaults,
    last_step: Option<ControllerStep>,
    /// The gate asked for the park (sticky: a stop request during the run's phases).
    park_requested: bool,
}

impl Cycle {
    /// The law of `cfg` (`run.controller`) and its armed test faults.
    pub fn new(cfg: &StackConfig) -> Result<Self, ControlError> {
        Ok(Self {
            core: ControllerCore::new(cfg)?,
            faults: ControllerFaults::new(&cfg.fault_injection),
            last_step: None,
            park_requested: false,
        })
    }

    /// read: takes the gate's park request (`<instance>/park`), without blocking.
    pub fn read_park_request(&mut self, ports: &ControllerPorts) {
        self.park_requested |= delta_ipc::control::take_park_request(&ports.park.port);
    }

    /// The phase of the last step: the loop ends once it published [`RunPhase::Done`].
    pub fn done(&self) -> bool {
        self.last_step.is_some_and(|s| s.phase == RunPhase::Done)
    }

    /// update: one law step on `sample` when it is `fresh` and newer than the last step (so
    /// the reference and the measurement always belong to the same instant); otherwise the
    /// law does not step (its integrators, the estimate and the velocity estimator would see a
    /// measurement from another instant than the reference) and the last command is held.
    pub fn update(
        &mut self,
        sample: &SensorSample,
        fresh: bool,
        report: &mut LoopReport,
    ) -> Update {
        let mut u = Update::default();
        if fresh && self.last_step.as_ref().is_none_or(|s| s.k < sample.seq) {
            let q = Vector3::from(sample.q_rad);
            let t_c = delta_rt::clock::monotonic_ns();
            if self.park_requested {
                u.flags |= CMD_FLAG_PARK_REQUESTED;
            }
            match self.core.step_with(sample.seq, &q, self.park_requested) {
                Ok(st) => self.last_step = Some(st),
                Err(_) => {
                    u.flags |= CMD_FLAG_LAW_ERROR;
                    report.law_errors += 1;
                }
            }
            u.compute_ns = delta_rt::clock::monotonic_ns().saturating_sub(t_c);
        } else {
            u.flags |= CMD_FLAG_SENSOR_STALE;
            report.stale_cycles += 1;
        }
        u
    }

    /// write: command `k` answering `sample` (zero torque, flagged, after a law error),
    /// through the fault-injection hooks.
    pub fn write(
        &mut self,
        ports: &ControllerPorts,
        k: u64,
        sample: &SensorSample,
        stamps: &CycleStamps,
    ) -> Result<(), IpcError> {
        let step = if stamps.flags & CMD_FLAG_LAW_ERROR != 0 {
            None
        } else {
            self.last_step.as_ref()
        };
        self.faults.before_publish(k);
        publish_cycle(ports, k, &sample.q_rad, self.faults.poison(k, step), stamps)
    }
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
    // No step (a law error): no phase (0), the gate does not take it as a transition.
    let (phase, phase_start_seq) = step.map_or((0, 0), |s| (s.phase.code(), s.phase_start));
    let cmd = TorqueCmd {
        seq: k,
        t_sample_ns: stamps.t_sample_ns,
        t_sensor_recv_ns: stamps.t_sensor_recv_ns,
        t_wake_ns: stamps.t_wake_ns,
        t_publish_ns: delta_rt::clock::monotonic_ns(),
        tau_nm: tau,
        flags: stamps.flags,
        phase,
        phase_start_seq,
        published: 0, // set by the port (`Outgoing::send`)
    };
    ports
        .torque_cmd
        .send(Some(&ports.torque_cmd_ready.port), cmd)?;
    let mut st = ControllerState {
        seq: k,
        t_sample_ns: stamps.t_sample_ns,
        q_meas_rad: *q_meas_rad,
        tau_cmd_nm: tau,
        wake_latency_ns: stamps.wake_latency_ns,
        compute_ns: stamps.compute_ns,
        flags: stamps.flags,
        sensor_gaps: stamps.sensor_gaps,
        phase,
        phase_start_seq,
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
    ports.state.send(None, st)?;
    Ok(())
}
