//! `recorder record`: the process the supervisor starts for every run.
//!
//! One iceoryx2 node (`<instance>.recorder`) with a subscriber on every topic
//! (`delta_ipc::open_recorder_ports`, buffers of `recorder.buffer_samples`). A paced loop:
//! drain every subscriber, convert each payload into its log record, write it; when nothing
//! was pending, sleep until the next tick of an absolute 2 ms grid (`clock_nanosleep`, no
//! drift; see [`TICK_NS`]). The recorder never publishes, so it never holds the real-time loop:
//!
//! - realtime mode: the publishers discard a sample for a full subscriber (`DiscardData`);
//!   every sample lost that way is a jump in its publisher's count of published samples,
//!   counted per topic apart from the cycles that were never published
//!   ([`crate::losses`]), written to `/delta/recorder` every second and to the
//!   `delta.recorder` metadata at the end, and printed on exit.
//! - lockstep mode: the publishers retry until delivered (`RetryUntilDelivered`), so a full
//!   recorder buffer holds the stack back and nothing is lost.
//!
//! The run ends for the recorder when the supervisor reports `finished`, `torque-off` or an
//! event `run-finished` (then it drains for a short grace period, or until every publisher
//! is gone), or on SIGINT/SIGTERM; the file is always finished properly.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

use delta_core::Vector3;
use delta_core::config::{ClockMode, StackConfig};
use delta_core::kinematics::DeltaKinematics;
use delta_ipc::services::publisher_count;
use delta_ipc::{
    ControllerState, Event, EventKind, GatedTorque, IpcError, PublisherId, PublisherIdentity, Role,
    SensorSample, StackNode, SupervisorMode, SupervisorState, TorqueCmd, TorqueMode,
};
use thiserror::Error;

use crate::foxglove::RobotGeometry;
use crate::live::{LiveError, LiveView};
use crate::losses::TopicLosses;
use crate::machine;
use crate::messages::{
    CYCLIC_TOPICS, ControllerStateRecord, EventRecord, GatedTorqueRecord, RecorderStatsRecord,
    SensorRecord, SupervisorStateRecord, TOPIC_EVENTS, TorqueCmdRecord,
};
use crate::run_log::RunLog;
use crate::writer::{
    LogClock, LogWriter, METADATA_CONTROLLER_RT, METADATA_MACHINE, METADATA_RECORDER, METADATA_RUN,
    WriterError,
};

/// After the supervisor says the run ended, keep draining until nothing came for this long
/// (samples in flight).
const END_GRACE: Duration = Duration::from_millis(300);
/// Lockstep: after the supervisor says the run ended, wait at most this long for the plant to
/// end (it publishes until it has applied the final torque off; a loaded machine can take
/// longer than [`END_GRACE`] between two of its samples).
const LOCKSTEP_END_CAP: Duration = Duration::from_secs(10);
/// Period of the recorder's paced loop when nothing is pending, ns. The subscriber buffers
/// hold `recorder.buffer_samples` (2 s at 1 kHz by default), so 2 ms is far from coarse; it
/// halves the idle wake-ups of a 1 ms grid (measured: about 1.2 % instead of 2.4 % of a core).
const TICK_NS: u64 = 2_000_000;
/// `/delta/recorder` counters are written this often.
const STATS_INTERVAL: Duration = Duration::from_secs(1);

/// Errors of the recording process.
#[derive(Debug, Error)]
pub enum RecordError {
    /// The log could not be written.
    #[error(transparent)]
    Write(#[from] WriterError),
    /// The IPC services could not be opened.
    #[error("IPC: {0}")]
    Ipc(#[from] IpcError),
    /// The live view could not start.
    #[error(transparent)]
    Live(#[from] LiveError),
}

delta_ipc::ipc_error_from!(RecordError);

/// What the recorder kept and lost, per topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordSummary {
    /// Topic names (the stack's topics, in [`TOPICS`] order).
    pub topics: Vec<String>,
    /// Samples received per topic (from the stack's writer of the topic).
    pub received: Vec<u64>,
    /// Samples published but not recorded, per topic ([`crate::losses`]).
    pub lost: Vec<u64>,
    /// Cycles never published per topic (missed or skipped by the stack, [`crate::losses`]).
    pub never_published: Vec<u64>,
    /// Samples from publishers other than the stack's writer, per topic (recorded, not
    /// counted in the above).
    pub foreign: Vec<u64>,
    /// Messages written to the file (all channels).
    pub messages_written: u64,
    /// Why the recorder stopped.
    pub stopped_because: &'static str,
    /// The live view's counters, if it was on.
    pub live: Option<delta_rt::child_report::LiveCounts>,
}

/// The process of the stack that writes each of [`TOPICS`].
pub const WRITERS: [Role; 6] = [
    Role::Plant,
    Role::Controller,
    Role::Supervisor,
    Role::Controller,
    Role::Supervisor,
    Role::Supervisor,
];

/// The stack's topics the recorder tracks, in counter order: the cyclic ones, then events.
pub const TOPICS: [&str; 6] = [
    CYCLIC_TOPICS[0],
    CYCLIC_TOPICS[1],
    CYCLIC_TOPICS[2],
    CYCLIC_TOPICS[3],
    CYCLIC_TOPICS[4],
    TOPIC_EVENTS,
];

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

fn supervisor_mode(code: u32) -> Option<SupervisorMode> {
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

/// Keeps the recorder off the controller's core (best effort; returns whether it did).
fn avoid_controller_core(cfg: &StackConfig) -> bool {
    let Some(ctrl) = cfg.realtime.controller_core else {
        return false;
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cores < 2 || ctrl >= cores {
        return false;
    }
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes within it; sched_setaffinity reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for c in (0..cores).filter(|&c| c != ctrl) {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// Pid of the live node `<instance>.controller`, from iceoryx2's node list.
fn controller_pid(instance: &str) -> Option<u32> {
    use iceoryx2::node::NodeView as _;
    use iceoryx2::prelude::*;
    let want = format!("{instance}.controller");
    let mut pid = None;
    let _ = Node::<ipc::Service>::list(delta_ipc::services::iceoryx_config(), |state| {
        if let NodeState::Alive(view) = &state
            && let Some(d) = view.details()
            && d.name().as_str() == want
        {
            pid = u32::try_from(d.process_id().value()).ok();
        }
        CallbackProgression::Continue
    });
    pid
}

struct Counters {
    trackers: [TopicLosses; 6],
    writers: [PublisherIdentity; 6],
    last_cycle: u64,
    stats_seq: u64,
}

impl Counters {
    fn stats(&self, final_stats: bool) -> RecorderStatsRecord {
        RecorderStatsRecord {
            seq: self.stats_seq,
            t_ns: delta_rt::clock::monotonic_ns(),
            cycle: self.last_cycle,
            topics: TOPICS.iter().map(|t| (*t).to_owned()).collect(),
            received: self.trackers.iter().map(|t| t.received).collect(),
            lost: self.trackers.iter().map(|t| t.lost).collect(),
            never_published: self.trackers.iter().map(|t| t.never_published()).collect(),
            foreign: self.trackers.iter().map(|t| t.foreign).collect(),
            final_stats,
            // Filled by the live view when it is on (`LiveFeed::fill_stats`).
            live_on: false,
            live_queued: vec![0; TOPICS.len()],
            live_queue_dropped: vec![0; TOPICS.len()],
            live_client_dropped: 0,
            live_clients: 0,
        }
    }
}

/// Records the stack `cfg.run.instance` into `out` (if given) and serves it live on `live`
/// (if given, [`crate::live`]) until the run ends.
pub fn run(
    cfg: &StackConfig,
    config_path: &Path,
    out: Option<&Path>,
    live: Option<SocketAddr>,
) -> Result<RecordSummary, RecordError> {
    delta_rt::signal::install_stop_handler();
    let pinned = avoid_controller_core(cfg);
    // After the move off the controller's core: the live view's threads inherit it.
    let mut live = live.map(|addr| LiveView::start(addr, cfg)).transpose()?;
    let clock = match cfg.run.clock {
        ClockMode::Realtime => LogClock::monotonic_now(),
        ClockMode::Lockstep => LogClock::virtual_from_now(cfg.run.period_ns),
    };
    let mut w = RunLog(
        out.map(|p| LogWriter::create(p, &cfg.recorder, clock))
            .transpose()?,
    );
    let path_m = reference_path_m(cfg);
    if let Some(log) = w.0.as_mut() {
        log.set_scene_path(&path_m);
    }
    w.write_metadata(METADATA_RUN, run_metadata(cfg, config_path))?;
    w.write_metadata(METADATA_MACHINE, machine::machine_facts())?;
    w.flush()?;

    let node = StackNode::new(&delta_rt::ipc_settings(cfg), Role::Recorder)?;
    let ports = delta_ipc::open_recorder_ports(&node)?;
    tracing::info!(
        instance = %cfg.run.instance,
        out = %out.map_or("(none)".into(), |p| p.display().to_string()),
        off_controller_core = pinned,
        "recording"
    );

    let kin = DeltaKinematics::new(&cfg.robot);
    let limit_nm = cfg.safety.torque_limit_nm;
    let decimation = u64::from(cfg.recorder.scene_decimation.max(1));
    let tick_ns = TICK_NS;
    let mut counters = Counters {
        trackers: Default::default(),
        writers: WRITERS.map(|r| PublisherIdentity::of_role(&cfg.run.instance, r)),
        last_cycle: 0,
        stats_seq: 0,
    };
    let mut next_tick = delta_rt::clock::monotonic_ns();
    let mut last_stats = Instant::now();
    let mut ended_at: Option<Instant> = None;
    // The last drain that found something, once the run has ended (the grace counts from it).
    let mut last_after_end: Option<Instant> = None;
    let lockstep = cfg.run.clock == ClockMode::Lockstep;
    let mut error: Option<WriterError> = None;
    let mut rt_written = false;
    let mut faults = crate::fault::RecorderFaults::new(&cfg.fault_injection);
    let stopped_because;

    loop {
        let mut n = 0usize;
        macro_rules! record {
            ($sub:expr, $i:expr, |$v:ident| $body:expr) => {
                while let Ok(Some(sample)) = $sub.subscriber.receive() {
                    n += 1;
                    let origin = PublisherId::of_sample(&sample);
                    let $v = *sample;
                    drop(sample);
                    let writer = &counters.writers[$i];
                    counters.trackers[$i]
                        .observe(origin, $v.seq, &$v, || writer.owns(&$sub.service, origin));
                    if let Some((feed, _)) = live.as_mut() {
                        feed.offer(&$v);
                    }
                    if error.is_none()
                        && let Err(e) = $body
                    {
                        error = Some(e);
                    }
                }
            };
        }
        record!(ports.sensor, 0, |s| {
            let r = w.write_record(&sensor_record(&s));
            if r.is_ok()
                && s.seq % decimation == 0
                && let Some(g) = geometry_of(&kin, &s.q_rad)
            {
                w.write_pose(s.seq, s.t_sample_ns, &g)
            } else {
                r
            }
        });
        record!(ports.torque_cmd, 1, |t| w
            .write_record(&torque_cmd_record(&t)));
        record!(ports.torque, 2, |t| w
            .write_record(&torque_record(&t, limit_nm)));
        record!(ports.controller_state, 3, |c| {
            counters.last_cycle = counters.last_cycle.max(c.seq);
            w.write_record(&controller_state_record(&c))
        });
        // The controller has set up its real-time settings before its first state: read what
        // it actually obtained from /proc, once.
        if !rt_written && counters.trackers[3].received > 0 {
            rt_written = true;
            match controller_pid(&cfg.run.instance) {
                Some(pid) => {
                    w.write_metadata(METADATA_CONTROLLER_RT, machine::sched_metadata(pid))?
                }
                None => tracing::warn!("controller node not found: its scheduling is not logged"),
            }
        }
        record!(ports.supervisor_state, 4, |s| {
            if ended_at.is_none()
                && matches!(
                    supervisor_mode(s.state),
                    Some(SupervisorMode::Finished | SupervisorMode::TorqueOff)
                )
            {
                ended_at = Some(Instant::now());
            }
            w.write_record(&supervisor_state_record(&s))
        });
        record!(ports.events, 5, |e| {
            if ended_at.is_none() && EventKind::from_code(e.kind) == Some(EventKind::RunFinished) {
                ended_at = Some(Instant::now());
            }
            w.write_event(&event_record(&e))
        });
        if let Some(e) = error.take() {
            return Err(e.into());
        }
        faults.after_drain(counters.last_cycle);

        let now = Instant::now();
        if now.duration_since(last_stats) >= STATS_INTERVAL {
            let mut stats = counters.stats(false);
            if let Some((feed, _)) = live.as_mut() {
                feed.fill_stats(&mut stats);
                feed.offer_stats(&stats);
            }
            w.write_record(&stats)?;
            counters.stats_seq += 1;
            last_stats = now;
        }
        w.maybe_flush(now)?;

        if n > 0 && ended_at.is_some() {
            last_after_end = Some(now);
        }
        if n == 0 {
            if let Some(t) = ended_at {
                let plant_gone = publisher_count(&ports.sensor.service) == 0;
                let publishers_gone = plant_gone
                    && publisher_count(&ports.torque.service) == 0
                    && publisher_count(&ports.controller_state.service) == 0;
                // Quiet for the grace (in lockstep: and the plant gone, which publishes until
                // its final sample, or the cap).
                let quiet = now.duration_since(last_after_end.unwrap_or(t)) >= END_GRACE;
                let plant_done =
                    !lockstep || plant_gone || now.duration_since(t) >= LOCKSTEP_END_CAP;
                if publishers_gone || (quiet && plant_done) {
                    stopped_because = "the run ended";
                    break;
                }
            }
            if delta_rt::signal::stop_requested() {
                stopped_because = "stop requested (SIGINT/SIGTERM)";
                break;
            }
            let mono = delta_rt::clock::monotonic_ns();
            next_tick = next_tick.saturating_add(tick_ns).max(mono);
            delta_rt::clock::sleep_until_ns(next_tick);
        }
    }

    let mut stats = counters.stats(true);
    if let Some((feed, _)) = live.as_mut() {
        feed.fill_stats(&mut stats);
        feed.offer_stats(&stats);
    }
    w.write_record(&stats)?;
    let mut meta = BTreeMap::new();
    for (i, topic) in TOPICS.iter().enumerate() {
        meta.insert(format!("{topic}.received"), stats.received[i].to_string());
        meta.insert(format!("{topic}.lost"), stats.lost[i].to_string());
        meta.insert(
            format!("{topic}.never_published"),
            stats.never_published[i].to_string(),
        );
        meta.insert(format!("{topic}.foreign"), stats.foreign[i].to_string());
    }
    meta.insert("stopped_because".into(), stopped_because.into());
    w.write_metadata(METADATA_RECORDER, meta)?;
    let messages_written = w.messages_written();
    w.finish()?;
    let live = live.take().map(|(feed, view)| view.finish(feed));
    Ok(RecordSummary {
        topics: stats.topics,
        received: stats.received,
        lost: stats.lost,
        never_published: stats.never_published,
        foreign: stats.foreign,
        messages_written,
        stopped_because,
        live,
    })
}
