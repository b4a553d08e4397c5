//! What the recorder makes of what it receives: each IPC payload as its log record, the
//! measured angles as the robot's geometry (for `/tf` and `/delta/scene`), the run's
//! configuration as the `delta.run` metadata. Used by the log's writer ([`crate::record`]) and
//! the live view ([`crate::live`]) alike, so that both publish the same records.

use std::collections::BTreeMap;
use std::path::Path;

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::kinematics::DeltaKinematics;
use delta_ipc::{
    ControllerState, Event, EventKind, GatedTorque, SensorSample, SupervisorMode, SupervisorState,
    TorqueCmd, TorqueMode,
};

use crate::foxglove::RobotGeometry;
use crate::messages::{
    ControllerStateRecord, EventRecord, GatedTorqueRecord, SensorRecord, SupervisorStateRecord,
    TorqueCmdRecord,
};

fn mode_name(code: u32) -> &'static str {
    match TorqueMode::from_code(code) {
        TorqueMode::Normal => "normal",
        TorqueMode::SafeStop => "safe-stop",
        TorqueMode::Off => "off",
    }
}

fn verdict_name(code: u32) -> &'static str {
    match code {
        0 => "pass",
        1 => "clamped",
        2 => "fault",
        _ => "n/a",
    }
}

/// The supervisor's mode of a wire code (`None`: unknown).
pub fn supervisor_mode(code: u32) -> Option<SupervisorMode> {
    Some(match code {
        0 => SupervisorMode::Starting,
        1 => SupervisorMode::Running,
        2 => SupervisorMode::SafeStop,
        3 => SupervisorMode::TorqueOff,
        4 => SupervisorMode::Finished,
        _ => return None,
    })
}

/// Name of a fault reason code (`delta_core::gate::FaultReason`), empty for 0.
pub fn reason_name(code: u32) -> String {
    if code == 0 {
        return String::new();
    }
    delta_core::gate::FaultReason::from_code(code)
        .map_or_else(|| format!("code {code}"), |r| r.as_str().to_owned())
}

/// `/delta/sensor` record of a payload.
pub fn sensor_record(s: &SensorSample) -> SensorRecord {
    SensorRecord {
        seq: s.seq,
        t_sample_ns: s.t_sample_ns,
        t_publish_ns: s.t_publish_ns,
        q_rad: s.q_rad,
        tau_applied_nm: s.tau_applied_nm,
        tau_applied_seq: s.tau_applied_seq,
        tau_applied_gate_seq: s.tau_applied_gate_seq,
        tau_applied_mode: crate::messages::ModeRecord::from_code(s.tau_applied_mode),
        watchdog_tripped: s.flags & delta_ipc::SENSOR_FLAG_WATCHDOG != 0,
        torque_non_finite: s.flags & delta_ipc::SENSOR_FLAG_TORQUE_NON_FINITE != 0,
        torque_gaps: u64::from(s.torque_gaps),
        refused_torques: u64::from(s.refused_torques),
        published: s.published,
    }
}

/// `/delta/torque_cmd` record of a payload.
pub fn torque_cmd_record(t: &TorqueCmd) -> TorqueCmdRecord {
    TorqueCmdRecord {
        seq: t.seq,
        t_sample_ns: t.t_sample_ns,
        t_sensor_recv_ns: t.t_sensor_recv_ns,
        t_wake_ns: t.t_wake_ns,
        t_publish_ns: t.t_publish_ns,
        tau_nm: t.tau_nm,
        sensor_stale: t.flags & delta_ipc::CMD_FLAG_SENSOR_STALE != 0,
        law_error: t.flags & delta_ipc::CMD_FLAG_LAW_ERROR != 0,
        phase: t.phase,
        phase_start_seq: t.phase_start_seq,
        park_requested: t.flags & delta_ipc::CMD_FLAG_PARK_REQUESTED != 0,
        published: t.published,
    }
}

/// The name of a run phase code (`""`: none or unknown).
pub fn phase_name(code: u32) -> &'static str {
    delta_core::phases::RunPhase::from_code(code).map_or("", |p| p.as_str())
}

/// `/delta/torque` record of a payload; `limit_nm` is the gate's limit of the run.
pub fn torque_record(t: &GatedTorque, limit_nm: f64) -> GatedTorqueRecord {
    GatedTorqueRecord {
        seq: t.seq,
        gate_seq: t.gate_seq,
        t_sample_ns: t.t_sample_ns,
        t_cmd_publish_ns: t.t_cmd_publish_ns,
        t_gate_recv_ns: t.t_gate_recv_ns,
        t_gate_publish_ns: t.t_gate_publish_ns,
        tau_nm: t.tau_nm,
        mode: mode_name(t.mode).into(),
        verdict: verdict_name(t.verdict).into(),
        clamped: t.verdict == 1,
        limit_nm,
        neg_limit_nm: -limit_nm,
        run_phase: phase_name(t.run_phase).into(),
        final_stop: t.flags & delta_ipc::GATED_FLAG_FINAL != 0,
    }
}

/// `/delta/controller_state` record of a payload.
pub fn controller_state_record(c: &ControllerState) -> ControllerStateRecord {
    ControllerStateRecord {
        seq: c.seq,
        t_sample_ns: c.t_sample_ns,
        qd_rad: c.qd_rad,
        qd_dot_radps: c.qd_dot_radps,
        q_meas_rad: c.q_meas_rad,
        qdot_est_radps: c.qdot_est_radps,
        xd_m: c.xd_m,
        x_meas_m: c.x_meas_m,
        e_x_m: c.e_x_m,
        e_q_rad: c.e_q_rad,
        e_x_mm: c.e_x_m.map(|e| e * 1000.0),
        e_q_deg: c.e_q_rad.map(f64::to_degrees),
        s_radps: c.s,
        w_nm: c.w,
        theta_hat: c.theta_hat,
        m_tp_hat_kg: c.theta_hat[delta_core::params::THETA_M_TP],
        tau_cmd_nm: c.tau_cmd_nm,
        wake_latency_ns: c.wake_latency_ns,
        compute_ns: c.compute_ns,
        sensor_stale: c.flags & delta_ipc::CMD_FLAG_SENSOR_STALE != 0,
        law_error: c.flags & delta_ipc::CMD_FLAG_LAW_ERROR != 0,
        sensor_gaps: u64::from(c.sensor_gaps),
        phase: c.phase,
        phase_start_seq: c.phase_start_seq,
        park_requested: c.flags & delta_ipc::CMD_FLAG_PARK_REQUESTED != 0,
        published: c.published,
    }
}

/// `/delta/supervisor_state` record of a payload.
pub fn supervisor_state_record(s: &SupervisorState) -> SupervisorStateRecord {
    SupervisorStateRecord {
        seq: s.seq,
        t_ns: s.t_ns,
        state: supervisor_mode(s.state).map_or_else(
            || format!("unknown ({})", s.state),
            |m| m.as_str().to_owned(),
        ),
        fault_reason: u64::from(s.fault_reason),
        fault_reason_name: reason_name(s.fault_reason),
        fault_cycle: s.fault_cycle,
        deadline_late_total: s.deadline_late_total,
        deadline_missed_total: s.deadline_missed_total,
        consecutive_misses: s.consecutive_misses,
        max_abs_tau_nm: s.max_abs_tau_nm,
        cycles_gated: s.cycles_gated,
        cycles_clamped: s.cycles_clamped,
        cmd_gaps: s.cmd_gaps,
        run_phase: phase_name(s.run_phase).into(),
        park_requested: s.flags & delta_ipc::SUPERVISOR_FLAG_PARK_REQUESTED != 0,
        run_complete: s.flags & delta_ipc::SUPERVISOR_FLAG_RUN_COMPLETE != 0,
        published: s.published,
    }
}

/// `/delta/events` record of a payload.
pub fn event_record(e: &Event) -> EventRecord {
    let kind = EventKind::from_code(e.kind);
    EventRecord {
        seq: e.seq,
        cycle: e.cycle,
        t_ns: e.t_ns,
        kind: kind.map_or_else(
            || format!("unknown ({})", e.kind),
            |k| k.as_str().to_owned(),
        ),
        reason: u64::from(e.reason),
        // A phase change's reason is the phase's code.
        reason_name: if kind == Some(EventKind::PhaseChanged) {
            phase_name(e.reason).to_owned()
        } else {
            reason_name(e.reason)
        },
        joint: if e.joint < 3 {
            u64::from(e.joint) + 1
        } else {
            0
        },
        value: e.value,
        message: e.message_str().to_owned(),
        is_fault: kind == Some(EventKind::FaultLatched),
    }
}

/// The robot's geometry for measured angles `q_rad`, from the kinematics (`None` where FK
/// has no solution or the angles are not finite).
pub fn geometry_of(kin: &DeltaKinematics, q_rad: &[f64; 3]) -> Option<RobotGeometry> {
    let q = Vector3::from(*q_rad);
    if !q.iter().all(|v| v.is_finite()) {
        return None;
    }
    let x = kin.forward(&q).ok()?;
    Some(RobotGeometry {
        base_joints_m: kin.base_joint_positions(),
        elbows_m: kin.elbow_positions(&q),
        plate_joints_m: kin.plate_joint_positions(&x),
        plate_m: x,
    })
}

/// Points of the scene's reference path.
const PATH_POINTS: usize = 64;

/// The plate centre's reference path of the run (one half cycle, A to B over the top of the
/// ellipse; the way back is the same arc), base frame, m; empty if the trajectory cannot be
/// built (the run then fails elsewhere with the reason).
pub fn reference_path_m(cfg: &StackConfig) -> Vec<Vector3<f64>> {
    let Ok(traj) =
        delta_core::trajectory::Trajectory::new(&cfg.trajectory, cfg.run.scenario, &cfg.robot)
    else {
        return Vec::new();
    };
    let half_s = traj.half_period_s();
    (0..=PATH_POINTS)
        .map(|i| traj.cartesian(half_s * i as f64 / PATH_POINTS as f64).x_m)
        .collect()
}

/// The IPC payload type names of this build, comma-separated (`delta_rt.<Type>.v<N>`): the
/// `payload_types` of the `delta.run` metadata, by which a replay refuses a log of another
/// message layout.
pub fn payload_types() -> String {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: `type_name` only returns the type's `#[type_name]` string; it is `unsafe` to
    // implement (a wrong name breaks the layout check), not to call.
    let names = unsafe {
        [
            <SensorSample as ZeroCopySend>::type_name(),
            <TorqueCmd as ZeroCopySend>::type_name(),
            <GatedTorque as ZeroCopySend>::type_name(),
            <ControllerState as ZeroCopySend>::type_name(),
            <SupervisorState as ZeroCopySend>::type_name(),
            <Event as ZeroCopySend>::type_name(),
        ]
    };
    names.join(",")
}

/// The `delta.run` metadata: configuration and what the run is.
pub fn run_metadata(cfg: &StackConfig, config_path: &Path) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("instance".into(), cfg.run.instance.clone());
    m.insert("controller".into(), cfg.run.controller.as_str().into());
    m.insert("scenario".into(), cfg.run.scenario.as_str().into());
    m.insert("clock".into(), cfg.run.clock.as_str().into());
    m.insert("duration_s".into(), cfg.run.duration_s.to_string());
    m.insert("period_ns".into(), cfg.run.period_ns.to_string());
    m.insert("cycles".into(), cfg.cycles().to_string());
    m.insert("phases".into(), cfg.run.phases.to_string());
    m.insert(
        "max_cycles".into(),
        delta_core::phases::max_cycles(cfg).to_string(),
    );
    m.insert(
        "gains".into(),
        match cfg.run.controller {
            delta_core::config::ControllerKind::StSmc => format!("{:?}", cfg.control.st_smc),
            delta_core::config::ControllerKind::FfStSmc => {
                format!("{:?}", cfg.control.ff_st_smc)
            }
            delta_core::config::ControllerKind::AffStSmc => {
                format!("{:?}", cfg.control.aff_st_smc)
            }
        },
    );
    m.insert("lambda_per_s".into(), cfg.control.lambda_per_s.to_string());
    m.insert(
        "velocity_estimator".into(),
        format!("{:?}", cfg.control.velocity),
    );
    m.insert(
        "torque_limit_nm".into(),
        cfg.safety.torque_limit_nm.to_string(),
    );
    m.insert(
        "controller_rt_requested".into(),
        format!(
            "SCHED_FIFO priority {} core {:?} mlockall {}",
            cfg.realtime.controller_priority,
            cfg.realtime.controller_core,
            cfg.realtime.lock_memory
        ),
    );
    m.insert("config_path".into(), config_path.display().to_string());
    m.insert("payload_types".into(), payload_types());
    m.insert("config_toml".into(), cfg.to_toml_string());
    m
}
