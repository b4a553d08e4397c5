//! The payloads that cross process boundaries.
//!
//! Rules (checked by the tests at the bottom of this file):
//! - `#[repr(C)]`, `Copy`, fixed size, no pointers, no heap: they live in shared memory.
//! - Each carries an explicit iceoryx2 type name `delta_rt.<Type>.v<N>`; `N` is bumped whenever
//!   a field changes, so a process built against another layout is refused at connect time
//!   (iceoryx2 compares the type name, the size and the alignment).
//! - Every payload carries `seq` (the cycle index it belongs to) and `t_sample_ns`, the
//!   monotonic time at which its data was valid, plus the time it passed each stage, so the
//!   latency of each hop can be computed from a log alone.
//! - Times are `u64` nanoseconds of `CLOCK_MONOTONIC` in realtime mode; in lockstep mode they
//!   are virtual (`k * period_ns`) for `t_sample_ns` and monotonic for the stage stamps.
//! - Flags are `u32` bit sets (not `bool`) so that the layout has no padding surprises.
//!
//! See the crate docs for the table of topics, fields and units.

use iceoryx2::prelude::ZeroCopySend;

/// Marker value of "no sequence number yet" (e.g. no torque applied so far).
pub const NO_SEQ: u64 = u64::MAX;

/// `SensorSample::flags`: the plant's watchdog has turned the torque off.
pub const SENSOR_FLAG_WATCHDOG: u32 = 1 << 0;
/// `SensorSample::flags`: the torque applied during the last period was zero because no gated
/// torque has been received yet (start-up).
pub const SENSOR_FLAG_NO_TORQUE_YET: u32 = 1 << 1;
/// `SensorSample::flags`: the hardware reports a fault of its own (a drive's error; the
/// simulation never sets it). `plant_sim::hardware::Status::fault_code` is non-zero.
pub const SENSOR_FLAG_HARDWARE_FAULT: u32 = 1 << 2;
/// `SensorSample::flags`: a gated torque with a non-finite value arrived; the plant turned
/// the torque off (latched for the rest of the run).
pub const SENSOR_FLAG_TORQUE_NON_FINITE: u32 = 1 << 3;
/// `SensorSample::flags`: the plant refused torques that did not come from the gate's
/// publisher (`SensorSample::refused_torques` counts them; none of them was applied).
pub const SENSOR_FLAG_FOREIGN_TORQUE: u32 = 1 << 4;

/// Topic `sensor`: what the plant (or a hardware driver) measured at the start of cycle `seq`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("delta_rt.SensorSample.v3")]
pub struct SensorSample {
    /// Cycle index k.
    pub seq: u64,
    /// Time the angles were sampled (T0 + k period), ns.
    pub t_sample_ns: u64,
    /// Time the sample was published, monotonic ns.
    pub t_publish_ns: u64,
    /// Measured joint angles (quantised, noisy), rad.
    pub q_rad: [f64; 3],
    /// Torque applied at the end of the previous period (after the watchdog), N m.
    pub tau_applied_nm: [f64; 3],
    /// `seq` of the gated torque that was in effect at the sampling instant ([`NO_SEQ`]: none).
    pub tau_applied_seq: u64,
    /// `gate_seq` of the gated torque in effect at the sampling instant ([`NO_SEQ`]: none):
    /// the plant's acknowledgement of the gate's messages, torque-off and safe stop included.
    pub tau_applied_gate_seq: u64,
    /// Bit set of `SENSOR_FLAG_*`.
    pub flags: u32,
    /// Gated torques that arrived with a seq gap (dropped on the way), total.
    pub torque_gaps: u32,
    /// [`TorqueMode`] (as `u32`) of the torque in effect: `Off` before the first torque,
    /// after the watchdog tripped and after a non-finite torque.
    pub tau_applied_mode: u32,
    /// Torques refused because they did not come from the gate's publisher, total.
    pub refused_torques: u32,
    /// Samples the publisher has published on this topic, this one included (1 for its first):
    /// a gap here is a sample lost on the way, a gap in `seq` alone a cycle never published
    /// ([`PublishedCount`]). Set by `delta_ipc::ports::Outgoing::send`.
    pub published: u64,
}

/// Topic `torque_cmd`: what the controller wants for cycle `seq` (not limited: limits live in
/// the supervisor's gate).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("delta_rt.TorqueCmd.v3")]
pub struct TorqueCmd {
    /// Cycle index k (same as the sensor sample it answers).
    pub seq: u64,
    /// `t_sample_ns` of sensor sample k (copied), ns.
    pub t_sample_ns: u64,
    /// Time the controller received sensor sample k, monotonic ns.
    pub t_sensor_recv_ns: u64,
    /// Time the controller woke up for cycle k, monotonic ns.
    pub t_wake_ns: u64,
    /// Time this command was published, monotonic ns.
    pub t_publish_ns: u64,
    /// Commanded joint torques, N m.
    pub tau_nm: [f64; 3],
    /// Bit set of `CMD_FLAG_*`.
    pub flags: u32,
    /// The run's phase of this cycle (`delta_core::phases::RunPhase::code`: 1 hold,
    /// 2 approach, 3 settle, 4 task, 5 park, 6 done; the paper's protocol: always 4).
    pub phase: u32,
    /// The first cycle of that phase (the gate checks each transition against its own plan).
    pub phase_start_seq: u64,
    /// Samples the publisher has published on this topic, this one included (1 for its first):
    /// a gap here is a sample lost on the way, a gap in `seq` alone a cycle never published
    /// ([`PublishedCount`]). Set by `delta_ipc::ports::Outgoing::send`.
    pub published: u64,
}

/// `TorqueCmd::flags` / `ControllerState::flags`: sensor sample k did not arrive in time; the
/// last sample was reused.
pub const CMD_FLAG_SENSOR_STALE: u32 = 1 << 0;
/// `TorqueCmd::flags` / `ControllerState::flags`: the control law failed (e.g. a kinematic
/// error); the torque is zero and the supervisor treats it as a fault.
pub const CMD_FLAG_LAW_ERROR: u32 = 1 << 1;
/// `TorqueCmd::flags` / `ControllerState::flags`: the supervisor asks for the park (a stop
/// request during the run's phases), as the controller saw it when it stepped this cycle
/// (`supervisor replay` steps the law with it again).
pub const CMD_FLAG_PARK_REQUESTED: u32 = 1 << 2;

/// Mode of a gated torque.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TorqueMode {
    /// The controller's command, after the gate.
    Normal = 0,
    /// The supervisor's safe stop (gravity compensation plus damping).
    SafeStop = 1,
    /// Torque off.
    Off = 2,
}

impl TorqueMode {
    /// Decodes the wire value; unknown values read as `Off` (the safe side).
    pub fn from_code(code: u32) -> Self {
        match code {
            0 => Self::Normal,
            1 => Self::SafeStop,
            _ => Self::Off,
        }
    }
}

/// Verdict of the gate on a command, as carried on the wire.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateVerdictCode {
    /// Within limits, forwarded unchanged.
    Pass = 0,
    /// Beyond the limit but within the tolerance: clamped.
    Clamped = 1,
    /// Fault: the command was not forwarded.
    Fault = 2,
    /// No controller command involved (safe stop or torque off).
    NotApplicable = 3,
}

/// Topic `torque`: the torque the plant must apply from now on (zero-order hold).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("delta_rt.GatedTorque.v3")]
pub struct GatedTorque {
    /// Cycle index k of the sensor sample this torque answers (safe stop and torque off: the
    /// last sample the gate had).
    pub seq: u64,
    /// The gate's own message counter: 0 for its first message of the run, then +1 for every
    /// message it publishes, normal, safe stop or torque off. The plant applies a message only
    /// if its `gate_seq` is after the one in effect, and acknowledges it in
    /// `SensorSample::tau_applied_gate_seq`.
    pub gate_seq: u64,
    /// `t_sample_ns` of sensor sample k, ns.
    pub t_sample_ns: u64,
    /// `t_publish_ns` of the controller's command k (0 in safe stop), monotonic ns.
    pub t_cmd_publish_ns: u64,
    /// Time the gate received command k, monotonic ns.
    pub t_gate_recv_ns: u64,
    /// Time this torque was published, monotonic ns.
    pub t_gate_publish_ns: u64,
    /// Torque to apply, N m (|tau| <= the gate's limit).
    pub tau_nm: [f64; 3],
    /// [`TorqueMode`] as `u32`.
    pub mode: u32,
    /// [`GateVerdictCode`] as `u32`.
    pub verdict: u32,
    /// The run's phase as the gate accepted it (`delta_core::phases::RunPhase::code`; 0: none
    /// yet).
    pub run_phase: u32,
    /// Bit set of `GATED_FLAG_*`.
    pub flags: u32,
    /// The task's first cycle ([`NO_SEQ`] until it started; the paper's protocol: 0): the
    /// simulated plant times the `payload-step` scenario's step from it.
    pub task_start_seq: u64,
}

/// `GatedTorque::flags`: the last message of a complete run (the torque off after the
/// controller's park): once the plant has applied it and acknowledged it in one more sample,
/// its loop ends.
pub const GATED_FLAG_FINAL: u32 = 1 << 0;

/// Topic `controller_state`: everything the controller computed in cycle `seq`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("delta_rt.ControllerState.v3")]
pub struct ControllerState {
    /// Cycle index k.
    pub seq: u64,
    /// `t_sample_ns` of the sensor sample used, ns.
    pub t_sample_ns: u64,
    /// Desired joint angles qd, rad.
    pub qd_rad: [f64; 3],
    /// Desired joint rates qd_dot, rad/s.
    pub qd_dot_radps: [f64; 3],
    /// Measured joint angles, rad.
    pub q_meas_rad: [f64; 3],
    /// Estimated joint rates, rad/s.
    pub qdot_est_radps: [f64; 3],
    /// Desired plate position Xd, m.
    pub xd_m: [f64; 3],
    /// FK of the measured angles, m.
    pub x_meas_m: [f64; 3],
    /// Cartesian error Xd - FK(q_meas), m.
    pub e_x_m: [f64; 3],
    /// Joint error qd - q_meas, rad.
    pub e_q_rad: [f64; 3],
    /// Sliding variable s = e_dot + lambda e, rad/s.
    pub s: [f64; 3],
    /// Super-twisting integral term w, N m.
    pub w: [f64; 3],
    /// Estimated parameters [I_arm kg m^2, m_tp kg, m_req kg m].
    pub theta_hat: [f64; 3],
    /// Commanded torque, N m.
    pub tau_cmd_nm: [f64; 3],
    /// Wake-up time minus the planned wake-up time, ns (0 in lockstep).
    pub wake_latency_ns: u64,
    /// Time spent in the control law, ns.
    pub compute_ns: u64,
    /// Bit set of `CMD_FLAG_*`.
    pub flags: u32,
    /// Sensor samples that arrived with a seq gap, total.
    pub sensor_gaps: u32,
    /// The run's phase of this cycle (as [`TorqueCmd::phase`]).
    pub phase: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// The first cycle of that phase.
    pub phase_start_seq: u64,
    /// Samples the publisher has published on this topic, this one included (1 for its first):
    /// a gap here is a sample lost on the way, a gap in `seq` alone a cycle never published
    /// ([`PublishedCount`]). Set by `delta_ipc::ports::Outgoing::send`.
    pub published: u64,
}

/// State of the supervisor's state machine.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SupervisorMode {
    /// Waiting for the processes to connect.
    Starting = 0,
    /// Forwarding gated torques.
    Running = 1,
    /// A fault is latched; safe stop in progress.
    SafeStop = 2,
    /// A fault is latched; torque off.
    TorqueOff = 3,
    /// The run ended normally.
    Finished = 4,
}

impl SupervisorMode {
    /// The name used in summaries.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Running => "running",
            Self::SafeStop => "safe-stop",
            Self::TorqueOff => "torque-off",
            Self::Finished => "finished",
        }
    }
}

/// Topic `supervisor_state`: the supervisor's state after gating cycle `seq`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("delta_rt.SupervisorState.v3")]
pub struct SupervisorState {
    /// Cycle index k.
    pub seq: u64,
    /// Time of publication, monotonic ns.
    pub t_ns: u64,
    /// [`SupervisorMode`] as `u32`.
    pub state: u32,
    /// Latched fault reason code (0: none; see [`crate::reason`]).
    pub fault_reason: u32,
    /// Cycle the fault was latched in ([`NO_SEQ`]: none).
    pub fault_cycle: u64,
    /// Cycles whose command arrived after the deadline, total.
    pub deadline_late_total: u64,
    /// Cycles whose command never arrived, total.
    pub deadline_missed_total: u64,
    /// Current streak of late or missed cycles.
    pub consecutive_misses: u64,
    /// Largest |tau| forwarded to the plant so far, N m.
    pub max_abs_tau_nm: f64,
    /// Cycles gated so far (pass + clamped).
    pub cycles_gated: u64,
    /// Cycles clamped by the gate so far.
    pub cycles_clamped: u64,
    /// `torque_cmd` samples that arrived with a seq gap, total.
    pub cmd_gaps: u64,
    /// The run's phase as the gate accepted it (`delta_core::phases::RunPhase::code`; 0: none
    /// yet).
    pub run_phase: u32,
    /// Bit set of `SUPERVISOR_FLAG_*`.
    pub flags: u32,
    /// Samples the publisher has published on this topic, this one included (1 for its first):
    /// a gap here is a sample lost on the way, a gap in `seq` alone a cycle never published
    /// ([`PublishedCount`]). Set by `delta_ipc::ports::Outgoing::send`.
    pub published: u64,
}

/// `SupervisorState::flags`: a stop was requested during the run's phases; the controller
/// is asked to park (it reads this topic every cycle).
pub const SUPERVISOR_FLAG_PARK_REQUESTED: u32 = 1 << 0;
/// `SupervisorState::flags`: the controller is done (parked); the category-1 stop that ends a
/// complete run is running.
pub const SUPERVISOR_FLAG_RUN_COMPLETE: u32 = 1 << 1;

/// Length of the fixed text field of an [`Event`], bytes.
pub const EVENT_MESSAGE_LEN: usize = 64;

/// Kind of an [`Event`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// The run started (all processes connected).
    RunStarted = 1,
    /// The run ended normally.
    RunFinished = 2,
    /// A fault was latched (reason in `reason`).
    FaultLatched = 3,
    /// Safe stop started.
    SafeStopStarted = 4,
    /// Torque off.
    TorqueOff = 5,
    /// A command was clamped by the gate (first of a run of clamps).
    Clamped = 6,
    /// A cycle missed its deadline (first of a streak).
    DeadlineMiss = 7,
    /// Stop requested (SIGINT/SIGTERM, `supervisor stop`).
    StopRequested = 8,
    /// The plant refused torques that did not come from the gate (`value`: their total).
    ForeignTorque = 9,
    /// The plant acknowledged the torque off (`value` 1), or did not within the time
    /// (`value` 0).
    TorqueOffAcknowledged = 10,
    /// The run entered a phase (`reason`: its `RunPhase::code`, `cycle`: its first cycle).
    PhaseChanged = 11,
    /// The gate ignored commands that did not come from the controller's publisher
    /// (`value`: their total so far; sent for the first, then whenever the total doubles).
    ForeignCommand = 12,
}

impl EventKind {
    /// Decodes the wire value.
    pub fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            1 => Self::RunStarted,
            2 => Self::RunFinished,
            3 => Self::FaultLatched,
            4 => Self::SafeStopStarted,
            5 => Self::TorqueOff,
            6 => Self::Clamped,
            7 => Self::DeadlineMiss,
            8 => Self::StopRequested,
            9 => Self::ForeignTorque,
            10 => Self::TorqueOffAcknowledged,
            11 => Self::PhaseChanged,
            12 => Self::ForeignCommand,
            _ => return None,
        })
    }

    /// The name used in logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::RunStarted => "run-started",
            Self::RunFinished => "run-finished",
            Self::FaultLatched => "fault-latched",
            Self::SafeStopStarted => "safe-stop-started",
            Self::TorqueOff => "torque-off",
            Self::Clamped => "clamped",
            Self::DeadlineMiss => "deadline-miss",
            Self::StopRequested => "stop-requested",
            Self::ForeignTorque => "foreign-torque",
            Self::TorqueOffAcknowledged => "torque-off-acknowledged",
            Self::PhaseChanged => "phase-changed",
            Self::ForeignCommand => "foreign-command",
        }
    }
}

/// `Event::joint` when the event concerns no particular joint.
pub const NO_JOINT: u32 = u32::MAX;

/// Topic `events`: something noteworthy happened in cycle `cycle`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("delta_rt.Event.v1")]
pub struct Event {
    /// Running number of the event.
    pub seq: u64,
    /// Cycle the event belongs to.
    pub cycle: u64,
    /// Time of the event, monotonic ns.
    pub t_ns: u64,
    /// [`EventKind`] as `u32`.
    pub kind: u32,
    /// Reason code (0: none; see [`crate::reason`]).
    pub reason: u32,
    /// Joint concerned (0..3) or [`NO_JOINT`].
    pub joint: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// A value that goes with the event (the torque, the lateness in us, ...).
    pub value: f64,
    /// Human-readable text, UTF-8, zero-padded.
    pub message: [u8; EVENT_MESSAGE_LEN],
}

impl Event {
    /// Builds an event; `message` is cut at [`EVENT_MESSAGE_LEN`] bytes on a char boundary.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        seq: u64,
        cycle: u64,
        t_ns: u64,
        kind: EventKind,
        reason: u32,
        joint: u32,
        value: f64,
        message: &str,
    ) -> Self {
        let mut buf = [0u8; EVENT_MESSAGE_LEN];
        let mut end = message.len().min(EVENT_MESSAGE_LEN);
        while !message.is_char_boundary(end) {
            end -= 1;
        }
        buf[..end].copy_from_slice(&message.as_bytes()[..end]);
        Self {
            seq,
            cycle,
            t_ns,
            kind: kind as u32,
            reason,
            joint,
            reserved: 0,
            value,
            message: buf,
        }
    }

    /// The same event, its message written from `args` and cut as [`Event::new`] cuts it (at
    /// [`EVENT_MESSAGE_LEN`] bytes on a char boundary), without allocating: the gate's fault
    /// events are formatted on its loop.
    pub fn with_message_args(mut self, args: core::fmt::Arguments<'_>) -> Self {
        let mut w = MessageWriter {
            buf: [0u8; EVENT_MESSAGE_LEN],
            len: 0,
            full: false,
        };
        let _ = core::fmt::write(&mut w, args);
        self.message = w.buf;
        self
    }

    /// The message as text (up to the first zero byte; invalid UTF-8 is cut).
    pub fn message_str(&self) -> &str {
        let end = self
            .message
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(EVENT_MESSAGE_LEN);
        match core::str::from_utf8(&self.message[..end]) {
            Ok(s) => s,
            Err(e) => core::str::from_utf8(&self.message[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

/// Writes an event's message into its fixed buffer: the longest prefix of the whole text that
/// fits on a char boundary, as [`Event::new`] cuts a `&str` (once a piece is cut, nothing after
/// it is written).
struct MessageWriter {
    buf: [u8; EVENT_MESSAGE_LEN],
    len: usize,
    full: bool,
}

impl core::fmt::Write for MessageWriter {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        if self.full {
            return Ok(());
        }
        let room = EVENT_MESSAGE_LEN - self.len;
        let mut end = s.len().min(room);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        self.buf[self.len..self.len + end].copy_from_slice(&s.as_bytes()[..end]);
        self.len += end;
        self.full = end < s.len();
        Ok(())
    }
}

/// What a receiver needs to tell a sample lost on the way from a cycle never published: the
/// publisher's own count of the samples it published on the topic, this one included.
///
/// `sensor`, `torque_cmd`, `controller_state` and `supervisor_state` carry it in `published`
/// (set by `delta_ipc::ports::Outgoing::send`); `torque` has it already, the gate's
/// `gate_seq` (+1, one for every message), and `events` in its running number `seq` (+1).
/// A receiver that saw the counts `a < b` from one publisher and received `r` samples
/// between them (both included) lost `b - a + 1 - r`; the `seq` values missing beyond those
/// were never published (a missed or skipped cycle).
pub trait PublishedCount {
    /// Samples published on the topic by this sample's publisher, this one included.
    fn published(&self) -> u64;
}

/// Payloads whose count is a field of their own, set by the publisher's port.
pub trait SetPublished: PublishedCount {
    /// Sets the count carried by this sample.
    fn set_published(&mut self, n: u64);
}

macro_rules! published_field {
    ($($t:ty),*) => {$(
        impl PublishedCount for $t {
            fn published(&self) -> u64 {
                self.published
            }
        }
        impl SetPublished for $t {
            fn set_published(&mut self, n: u64) {
                self.published = n;
            }
        }
    )*};
}
published_field!(SensorSample, TorqueCmd, ControllerState, SupervisorState);

impl PublishedCount for GatedTorque {
    fn published(&self) -> u64 {
        self.gate_seq.saturating_add(1)
    }
}

impl PublishedCount for Event {
    fn published(&self) -> u64 {
        self.seq.saturating_add(1)
    }
}

macro_rules! zeroed_default {
    ($($t:ty),*) => {$(
        impl Default for $t {
            /// All fields zero (every `seq`-like field that means "none" is documented).
            fn default() -> Self {
                // SAFETY: the type is repr(C) and made only of integers, floats and arrays of
                // them, for which the all-zero bit pattern is a valid value.
                unsafe { core::mem::zeroed() }
            }
        }
    )*};
}
zeroed_default!(
    SensorSample,
    TorqueCmd,
    GatedTorque,
    ControllerState,
    SupervisorState
);

impl Default for Event {
    fn default() -> Self {
        Self::new(0, 0, 0, EventKind::RunStarted, 0, NO_JOINT, 0.0, "")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_carry_a_schema_version() {
        // SAFETY: `type_name` is only unsafe to implement, calling it is harmless.
        let names = unsafe {
            [
                SensorSample::type_name(),
                TorqueCmd::type_name(),
                GatedTorque::type_name(),
                ControllerState::type_name(),
                SupervisorState::type_name(),
                Event::type_name(),
            ]
        };
        for n in names {
            assert!(n.starts_with("delta_rt.") && n.contains(".v"), "{n}");
        }
    }

    #[test]
    fn payloads_have_no_padding_holes() {
        assert_eq!(
            core::mem::size_of::<SensorSample>(),
            8 * 3 + 8 * 6 + 8 + 8 + 8 + 8 + 8
        );
        assert_eq!(core::mem::size_of::<TorqueCmd>(), 8 * 5 + 8 * 3 + 8 + 8 + 8);
        assert_eq!(
            core::mem::size_of::<GatedTorque>(),
            8 * 6 + 8 * 3 + 8 + 8 + 8
        );
        assert_eq!(
            core::mem::size_of::<ControllerState>(),
            8 * 2 + 8 * 3 * 12 + 8 * 2 + 8 + 8 + 8 + 8
        );
        assert_eq!(core::mem::size_of::<SupervisorState>(), 8 * 11 + 8 + 8);
        assert_eq!(
            core::mem::size_of::<Event>(),
            8 * 3 + 16 + 8 + EVENT_MESSAGE_LEN
        );
    }

    #[test]
    fn when_message_is_too_long_expect_it_cut_on_a_char_boundary() {
        let long = "é".repeat(100);
        let sut = Event::new(0, 0, 0, EventKind::FaultLatched, 0, NO_JOINT, 0.0, &long);
        assert!(sut.message_str().len() <= EVENT_MESSAGE_LEN);
        assert!(sut.message_str().chars().all(|c| c == 'é'));
    }

    #[test]
    fn when_a_message_is_formatted_expect_the_same_bytes_as_the_text_cut() {
        let e = || Event::new(0, 0, 0, EventKind::FaultLatched, 0, NO_JOINT, 0.0, "");
        for (a, b) in [
            ("joint 1: commanded ", "23.000001 N m"),
            ("ab", &"é".repeat(40)[..]),
        ] {
            let whole = format!("{a}{b}");
            let sut = e().with_message_args(format_args!("{a}{b}"));
            let expected = Event::new(0, 0, 0, EventKind::FaultLatched, 0, NO_JOINT, 0.0, &whole);
            assert_eq!(sut.message, expected.message, "{whole}");
        }
    }

    #[test]
    fn when_mode_code_is_unknown_expect_torque_off() {
        assert_eq!(TorqueMode::from_code(99), TorqueMode::Off);
    }
}
