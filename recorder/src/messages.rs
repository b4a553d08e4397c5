//! The JSON records of the project's own topics, as they are written to the log.
//!
//! These structs are the log contract: the recorder converts each IPC payload into one of
//! them ([`crate::convert`]), serialises it with `serde_json`, and `report` reads them back
//! with the same structs. Every field carries its unit in its name; every record carries `seq`
//! (the control cycle it belongs to). Times (`t_*_ns`) are nanoseconds of the monotonic clock
//! (`CLOCK_MONOTONIC`, or virtual time in lockstep mode), as the payloads carry them.
//!
//! Each channel's `jsonschema` is derived from its struct ([`schemars::JsonSchema`],
//! [`crate::schema::record_schema`]): the field's doc comment is its description, so a field
//! is written once. A unit test checks that the serialised keys and the schema's properties
//! are the same. Doc comments of the fields are therefore written for the user of the log
//! (they are shown in the schema), not for the code.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize, de::DeserializeOwned};

/// `serde_json` writes a non-finite number as `null`; read it back as NaN, so that a log of a
/// run whose controller produced NaN (a fault) still reads.
fn nullable_f64<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// As [`nullable_f64`], for `[f64; 3]`.
fn nullable_vec3<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    let v = <[Option<f64>; 3]>::deserialize(d)?;
    Ok(v.map(|x| x.unwrap_or(f64::NAN)))
}

/// A record written to one of the project's own topics.
pub trait LogRecord: Serialize + DeserializeOwned + JsonSchema {
    /// MCAP topic (channel) name.
    const TOPIC: &'static str;
    /// Position of the topic in [`RECORD_TOPICS`].
    const INDEX: usize;
    /// Name (and title) of the channel's schema (`delta.<Name>`); its description is the
    /// struct's doc comment.
    const SCHEMA_NAME: &'static str;
    /// The record's `seq` (the MCAP sequence).
    fn seq(&self) -> u64;
    /// The control cycle the record belongs to (lockstep log times derive from it); its
    /// `seq` unless said otherwise.
    fn cycle(&self) -> u64 {
        self.seq()
    }
    /// The time at which its data was valid (its sample's time), ns: the MCAP log time
    /// derives from it (see `crate::writer::LogClock`).
    fn valid_time_ns(&self) -> u64;
    /// When the process published it, ns of the monotonic clock: the MCAP publish time
    /// derives from it. Records without a publication stamp of their own use their time of
    /// validity.
    fn published_ns(&self) -> u64 {
        self.valid_time_ns()
    }
}

/// Topic of the sensor samples (plant -> controller).
pub const TOPIC_SENSOR: &str = "/delta/sensor";
/// Topic of the controller's torque commands (controller -> gate).
pub const TOPIC_TORQUE_CMD: &str = "/delta/torque_cmd";
/// Topic of the gated torques (gate -> plant): what is applied.
pub const TOPIC_TORQUE: &str = "/delta/torque";
/// Topic of the controller's internal state and timing.
pub const TOPIC_CONTROLLER_STATE: &str = "/delta/controller_state";
/// Topic of the supervisor's state and counters.
pub const TOPIC_SUPERVISOR_STATE: &str = "/delta/supervisor_state";
/// Topic of the stack's events (faults, phase changes).
pub const TOPIC_EVENTS: &str = "/delta/events";
/// Topic of the recorder's own counters (received and lost samples per topic).
pub const TOPIC_RECORDER: &str = "/delta/recorder";
/// `foxglove.FrameTransforms`: base, rear arms, plate.
pub const TOPIC_TF: &str = "/tf";
/// `foxglove.SceneUpdate`: the links, drawn as lines.
pub const TOPIC_SCENE: &str = "/delta/scene";
/// `foxglove.Log`: the events as log lines.
pub const TOPIC_LOG: &str = "/delta/log";

/// The topics of the project's own records, in [`LogRecord::INDEX`] order.
pub const RECORD_TOPICS: [&str; 7] = [
    TOPIC_SENSOR,
    TOPIC_TORQUE_CMD,
    TOPIC_TORQUE,
    TOPIC_CONTROLLER_STATE,
    TOPIC_SUPERVISOR_STATE,
    TOPIC_EVENTS,
    TOPIC_RECORDER,
];

/// The stack's topics whose samples carry a `seq` that increases by one per cycle, so that
/// gaps mean lost samples.
pub const CYCLIC_TOPICS: [&str; 5] = [
    TOPIC_SENSOR,
    TOPIC_TORQUE_CMD,
    TOPIC_TORQUE,
    TOPIC_CONTROLLER_STATE,
    TOPIC_SUPERVISOR_STATE,
];

/// The stack's topics the recorder counts (received, lost, never published, foreign), in the
/// order of its counters (`/delta/recorder`'s `topics`): the cyclic ones, then the events.
pub const COUNTED_TOPICS: [&str; 6] = [
    CYCLIC_TOPICS[0],
    CYCLIC_TOPICS[1],
    CYCLIC_TOPICS[2],
    CYCLIC_TOPICS[3],
    CYCLIC_TOPICS[4],
    TOPIC_EVENTS,
];

/// Joint measurement published by the plant or driver.
// `/delta/sensor`, from `delta_ipc::SensorSample`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct SensorRecord {
    /// Control cycle.
    pub seq: u64,
    /// When the angles were sampled, ns.
    pub t_sample_ns: u64,
    /// When the sample was published, ns (monotonic).
    pub t_publish_ns: u64,
    /// Measured joint angles (quantised, noisy), rad.
    #[serde(deserialize_with = "nullable_vec3")]
    pub q_rad: [f64; 3],
    /// Torque applied at the end of the previous period, N m.
    #[serde(deserialize_with = "nullable_vec3")]
    pub tau_applied_nm: [f64; 3],
    /// `seq` of the gated torque in effect at the sampling instant (2^64 - 1: none).
    pub tau_applied_seq: u64,
    /// `gate_seq` of the gated torque in effect (2^64 - 1: none): the plant's acknowledgement.
    #[serde(default = "no_seq")]
    pub tau_applied_gate_seq: u64,
    /// Mode of the torque in effect: `normal`, `safe-stop` or `off`.
    #[serde(default)]
    #[schemars(with = "String")]
    pub tau_applied_mode: ModeRecord,
    /// The plant's watchdog has turned the torque off.
    pub watchdog_tripped: bool,
    /// A non-finite gated torque arrived; the plant turned the torque off.
    #[serde(default)]
    pub torque_non_finite: bool,
    /// Gated torques the plant saw lost on the way (seq gaps), total.
    pub torque_gaps: u64,
    /// Torques the plant refused (not from the gate's publisher), total.
    #[serde(default)]
    pub refused_torques: u64,
    /// Samples its publisher had published on the topic, this one included (0: a log of a
    /// build before issue 23): a jump is a sample lost on the way.
    #[serde(default)]
    pub published: u64,
}

fn no_seq() -> u64 {
    u64::MAX
}

/// A `delta_ipc::TorqueMode` in a record (a JSON string: `normal`, `safe-stop`, `off`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModeRecord {
    /// The controller's command, after the gate.
    Normal,
    /// The supervisor's safe stop.
    SafeStop,
    /// Torque off (also: before the first torque, and unknown codes).
    #[default]
    Off,
}

impl ModeRecord {
    /// The record of a wire `TorqueMode` code.
    pub fn from_code(code: u32) -> Self {
        match delta_ipc::TorqueMode::from_code(code) {
            delta_ipc::TorqueMode::Normal => Self::Normal,
            delta_ipc::TorqueMode::SafeStop => Self::SafeStop,
            delta_ipc::TorqueMode::Off => Self::Off,
        }
    }
}

impl LogRecord for SensorRecord {
    const TOPIC: &'static str = TOPIC_SENSOR;
    const INDEX: usize = 0;
    const SCHEMA_NAME: &'static str = "delta.SensorSample";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn valid_time_ns(&self) -> u64 {
        self.t_sample_ns
    }
    fn published_ns(&self) -> u64 {
        self.t_publish_ns
    }
}

/// Torque commanded by the controller, before the gate.
// `/delta/torque_cmd`, from `delta_ipc::TorqueCmd`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct TorqueCmdRecord {
    /// Control cycle.
    pub seq: u64,
    /// Sampling time of the sensor sample it answers, ns.
    pub t_sample_ns: u64,
    /// When the controller had the sensor sample, ns (monotonic).
    pub t_sensor_recv_ns: u64,
    /// When the controller woke up for this cycle, ns (monotonic).
    pub t_wake_ns: u64,
    /// When the command was published, ns (monotonic).
    pub t_publish_ns: u64,
    /// Commanded torque (not limited), N m.
    #[serde(deserialize_with = "nullable_vec3")]
    pub tau_nm: [f64; 3],
    /// Sensor sample k did not arrive in time; the last one was reused.
    pub sensor_stale: bool,
    /// The control law failed; the torque is zero.
    pub law_error: bool,
    /// The run's phase of this cycle: 1 hold, 2 approach, 3 settle, 4 task, 5 park, 6 done;
    /// 0: none.
    #[serde(default)]
    pub phase: u32,
    /// The first cycle of that phase.
    #[serde(default)]
    pub phase_start_seq: u64,
    /// The supervisor had asked for the park when the controller stepped this cycle.
    #[serde(default)]
    pub park_requested: bool,
    /// Samples its publisher had published on the topic, this one included (0: a log of a
    /// build before issue 23): a jump is a sample lost on the way.
    #[serde(default)]
    pub published: u64,
}

impl LogRecord for TorqueCmdRecord {
    const TOPIC: &'static str = TOPIC_TORQUE_CMD;
    const INDEX: usize = 1;
    const SCHEMA_NAME: &'static str = "delta.TorqueCmd";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn valid_time_ns(&self) -> u64 {
        self.t_sample_ns
    }
    fn published_ns(&self) -> u64 {
        self.t_publish_ns
    }
}

/// Torque the gate sends to the plant (applied torque).
// `/delta/torque`, from `delta_ipc::GatedTorque`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct GatedTorqueRecord {
    /// Control cycle.
    pub seq: u64,
    /// The gate's message counter (+1 per message, safe stop and off included).
    #[serde(default)]
    pub gate_seq: u64,
    /// Sampling time of the sensor sample it answers, ns.
    pub t_sample_ns: u64,
    /// When the controller published command k, ns (monotonic; 0 in safe stop).
    pub t_cmd_publish_ns: u64,
    /// When the gate received command k, ns (monotonic).
    pub t_gate_recv_ns: u64,
    /// When the gated torque was published, ns (monotonic).
    pub t_gate_publish_ns: u64,
    /// Torque sent to the plant, N m.
    #[serde(deserialize_with = "nullable_vec3")]
    pub tau_nm: [f64; 3],
    /// `normal`, `safe-stop` or `off`.
    pub mode: String,
    /// `pass`, `clamped`, `fault` or `n/a`.
    pub verdict: String,
    /// The command was beyond the limit and was clamped.
    pub clamped: bool,
    /// The gate's per-joint limit, N m (constant over a run; logged so that Foxglove can
    /// plot the limit next to the torques).
    #[serde(deserialize_with = "nullable_f64")]
    pub limit_nm: f64,
    /// Minus the gate's limit, N m (the lower limit line).
    #[serde(deserialize_with = "nullable_f64")]
    pub neg_limit_nm: f64,
    /// The run's phase as the gate accepted it (`hold`, `approach`, `settle`, `task`, `park`,
    /// `done`; empty: none yet).
    #[serde(default)]
    pub run_phase: String,
    /// The last message of a complete run (the torque off after the park).
    #[serde(default)]
    pub final_stop: bool,
}

impl LogRecord for GatedTorqueRecord {
    const TOPIC: &'static str = TOPIC_TORQUE;
    const INDEX: usize = 2;
    const SCHEMA_NAME: &'static str = "delta.GatedTorque";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn valid_time_ns(&self) -> u64 {
        self.t_sample_ns
    }
    fn published_ns(&self) -> u64 {
        self.t_gate_publish_ns
    }
}

/// Controller reference, errors, law internals and timing.
// `/delta/controller_state`, from `delta_ipc::ControllerState`, plus the errors in mm and
// deg for plots.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct ControllerStateRecord {
    /// Control cycle.
    pub seq: u64,
    /// Sampling time of the sensor sample used, ns.
    pub t_sample_ns: u64,
    /// Reference joint angles `qd`, rad.
    #[serde(deserialize_with = "nullable_vec3")]
    pub qd_rad: [f64; 3],
    /// Reference joint rates `qd_dot`, rad/s.
    #[serde(deserialize_with = "nullable_vec3")]
    pub qd_dot_radps: [f64; 3],
    /// Measured joint angles, rad.
    #[serde(deserialize_with = "nullable_vec3")]
    pub q_meas_rad: [f64; 3],
    /// Estimated joint velocities, rad/s.
    #[serde(deserialize_with = "nullable_vec3")]
    pub qdot_est_radps: [f64; 3],
    /// Reference plate position `Xd`, m.
    #[serde(deserialize_with = "nullable_vec3")]
    pub xd_m: [f64; 3],
    /// Plate position from FK of the measured angles, m.
    #[serde(deserialize_with = "nullable_vec3")]
    pub x_meas_m: [f64; 3],
    /// Cartesian tracking error `Xd - FK(q)`, m (the RMSE_T input, eq. 24).
    #[serde(deserialize_with = "nullable_vec3")]
    pub e_x_m: [f64; 3],
    /// Joint tracking error `qd - q`, rad (the RMSE_J input, eq. 25).
    #[serde(deserialize_with = "nullable_vec3")]
    pub e_q_rad: [f64; 3],
    /// Cartesian tracking error, mm (for plots).
    #[serde(deserialize_with = "nullable_vec3")]
    pub e_x_mm: [f64; 3],
    /// Joint tracking error, deg (for plots).
    #[serde(deserialize_with = "nullable_vec3")]
    pub e_q_deg: [f64; 3],
    /// Sliding variable `s = e_dot + lambda e`, rad/s.
    #[serde(deserialize_with = "nullable_vec3")]
    pub s_radps: [f64; 3],
    /// Super-twisting integral term `w`, N m.
    #[serde(deserialize_with = "nullable_vec3")]
    pub w_nm: [f64; 3],
    /// Estimated parameters `[I_arm (kg m^2), m_tp (kg), m_req (kg m)]`.
    #[serde(deserialize_with = "nullable_vec3")]
    pub theta_hat: [f64; 3],
    /// Estimated plate mass `m_tp`, kg (eq. 16; Fig. 7 and 11).
    #[serde(deserialize_with = "nullable_f64")]
    pub m_tp_hat_kg: f64,
    /// Commanded torque, N m.
    #[serde(deserialize_with = "nullable_vec3")]
    pub tau_cmd_nm: [f64; 3],
    /// Wake-up latency: actual minus planned wake-up, ns (0 in lockstep).
    pub wake_latency_ns: u64,
    /// Time spent computing the law, ns.
    pub compute_ns: u64,
    /// The sensor sample was late; the last one was reused.
    pub sensor_stale: bool,
    /// The control law failed.
    pub law_error: bool,
    /// Sensor samples the controller saw lost (seq gaps), total.
    pub sensor_gaps: u64,
    /// The run's phase of this cycle (as `/delta/torque_cmd`'s; the paper's protocol: 4, the
    /// task). The tracking figures of `recorder report` are the task's.
    #[serde(default = "task_phase")]
    pub phase: u32,
    /// The first cycle of that phase.
    #[serde(default)]
    pub phase_start_seq: u64,
    /// The supervisor had asked for the park when the controller stepped this cycle.
    #[serde(default)]
    pub park_requested: bool,
    /// Samples its publisher had published on the topic, this one included (0: a log of a
    /// build before issue 23): a jump is a sample lost on the way.
    #[serde(default)]
    pub published: u64,
}

/// A log written before the run's phases is the task alone.
fn task_phase() -> u32 {
    delta_core::phases::RunPhase::Task.code()
}

impl LogRecord for ControllerStateRecord {
    const TOPIC: &'static str = TOPIC_CONTROLLER_STATE;
    const INDEX: usize = 3;
    const SCHEMA_NAME: &'static str = "delta.ControllerState";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn valid_time_ns(&self) -> u64 {
        self.t_sample_ns
    }
}

/// Supervisor state and counters, once per cycle.
// `/delta/supervisor_state`, from `delta_ipc::SupervisorState`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct SupervisorStateRecord {
    /// Control cycle.
    pub seq: u64,
    /// When the state was published, ns (monotonic).
    pub t_ns: u64,
    /// `starting`, `running`, `safe-stop`, `torque-off` or `finished`.
    pub state: String,
    /// Latched fault reason code (0: none).
    pub fault_reason: u64,
    /// Name of the latched fault reason, empty if none.
    pub fault_reason_name: String,
    /// Cycle the fault was latched in (2^64 - 1: none).
    pub fault_cycle: u64,
    /// Cycles whose command arrived after the deadline, total.
    pub deadline_late_total: u64,
    /// Cycles whose command never arrived, total.
    pub deadline_missed_total: u64,
    /// Current streak of late or missed cycles.
    pub consecutive_misses: u64,
    /// Largest |tau| forwarded so far, N m.
    #[serde(deserialize_with = "nullable_f64")]
    pub max_abs_tau_nm: f64,
    /// Cycles gated so far.
    pub cycles_gated: u64,
    /// Cycles clamped by the gate so far.
    pub cycles_clamped: u64,
    /// Commands the supervisor saw lost on the way (seq gaps), total.
    pub cmd_gaps: u64,
    /// The run's phase as the gate accepted it (`hold`, `approach`, `settle`, `task`, `park`,
    /// `done`; empty: none yet). Foxglove's state-transition panel shows it.
    #[serde(default)]
    pub run_phase: String,
    /// A stop request asked the controller to park.
    #[serde(default)]
    pub park_requested: bool,
    /// The controller is done (parked); the final stop runs.
    #[serde(default)]
    pub run_complete: bool,
    /// Samples its publisher had published on the topic, this one included (0: a log of a
    /// build before issue 23): a jump is a sample lost on the way.
    #[serde(default)]
    pub published: u64,
}

impl LogRecord for SupervisorStateRecord {
    const TOPIC: &'static str = TOPIC_SUPERVISOR_STATE;
    const INDEX: usize = 4;
    const SCHEMA_NAME: &'static str = "delta.SupervisorState";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn valid_time_ns(&self) -> u64 {
        self.t_ns
    }
}

/// Events of the stack (faults, phase changes).
// `/delta/events`, from `delta_ipc::Event`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct EventRecord {
    /// Running number of the event.
    pub seq: u64,
    /// Control cycle the event belongs to.
    pub cycle: u64,
    /// When it happened, ns (monotonic).
    pub t_ns: u64,
    /// Kind: `run-started`, `run-finished`, `fault-latched`, `safe-stop-started`,
    /// `torque-off`, `clamped`, `deadline-miss`, `stop-requested`.
    pub kind: String,
    /// Reason code (0: none).
    pub reason: u64,
    /// Name of the reason, empty if none or unknown.
    pub reason_name: String,
    /// Joint concerned (1 to 3), 0 if none.
    pub joint: u64,
    /// A value that goes with the event (a torque in N m, a lateness in us, ...).
    #[serde(deserialize_with = "nullable_f64")]
    pub value: f64,
    /// Human-readable text.
    pub message: String,
    /// The event is a latched fault.
    pub is_fault: bool,
}

impl LogRecord for EventRecord {
    const TOPIC: &'static str = TOPIC_EVENTS;
    const INDEX: usize = 5;
    const SCHEMA_NAME: &'static str = "delta.Event";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn cycle(&self) -> u64 {
        self.cycle
    }
    fn valid_time_ns(&self) -> u64 {
        self.t_ns
    }
}

/// Recorder counters: samples received, lost and never published per topic, every second
/// and at the end (so that even a cut file says what was lost).
// `/delta/recorder`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct RecorderStatsRecord {
    /// Number of this stats record.
    pub seq: u64,
    /// When the counters were read, ns (monotonic).
    pub t_ns: u64,
    /// Last control cycle seen.
    pub cycle: u64,
    /// Topic names, in the order of the counters below.
    pub topics: Vec<String>,
    /// Samples received per topic (from the stack's writer of the topic).
    pub received: Vec<u64>,
    /// Samples published but not recorded, per topic (jumps in the publisher's count;
    /// before issue 23: every `seq` gap).
    pub lost: Vec<u64>,
    /// Cycles never published, per topic (missed or skipped by the stack: `seq` gaps that no
    /// lost sample explains).
    #[serde(default)]
    pub never_published: Vec<u64>,
    /// Samples from publishers other than the stack's writer, per topic (recorded, counted
    /// apart).
    #[serde(default)]
    pub foreign: Vec<u64>,
    /// This is the recorder's last record.
    pub final_stats: bool,
    /// The live view is on (`recorder record --live`); the `live_*` counters are 0 otherwise.
    #[serde(default)]
    pub live_on: bool,
    /// Per topic (the order of `topics`), samples handed to the live view after its
    /// decimation by seq.
    #[serde(default)]
    pub live_queued: Vec<u64>,
    /// Per topic, samples the live view lost because its queue was full (the log keeps them).
    #[serde(default)]
    pub live_queue_dropped: Vec<u64>,
    /// Messages dropped for clients that read too slowly (all clients, all topics).
    #[serde(default)]
    pub live_client_dropped: u64,
    /// Live-view clients connected when the counters were read.
    #[serde(default)]
    pub live_clients: u64,
}

impl LogRecord for RecorderStatsRecord {
    const TOPIC: &'static str = TOPIC_RECORDER;
    const INDEX: usize = 6;
    const SCHEMA_NAME: &'static str = "delta.RecorderStats";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn cycle(&self) -> u64 {
        self.cycle
    }
    fn valid_time_ns(&self) -> u64 {
        self.t_ns
    }
}
