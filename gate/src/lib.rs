//! The supervisor's gate: thin I/O around [`delta_core::safety::Monitor`], which makes every
//! safety decision (limits, deadlines, liveness, the latch, the safe stop).
//!
//! - [`realtime`]: the realtime loop (event-driven, allocation-free, highest priority on the
//!   controller's core; docs/ARCHITECTURE.md, "The realtime cycle").
//! - [`lockstep`]: the lockstep loop (virtual time `k * period`, no deadlines).
//! - [`stats`]: RMSE, histograms, timing and seq gaps, off the decision path.
//! - here: what both loops share: feeding a sample, publishing what a [`Step`] says (its
//!   events, the torque, `supervisor_state`), the end of the run.
//!
//! Both loops feed the monitor what they observe and send what it answers: a gated command,
//! the safe-stop torque (gravity compensation plus damping, answering each sensor sample for
//! `safety.safe_stop.duration_ms`) or torque off. Process deaths come from the watcher thread
//! ([`watcher`]) through a channel.

pub mod lockstep;
pub mod origin;
pub mod ports;
pub mod process;
pub mod realtime;
pub mod report;
pub mod stats;
pub mod timing;
pub mod watcher;

pub use ports::GatePorts;
pub use process::{ProcessDeath, Watch};

pub use lockstep::run_lockstep;
pub use realtime::run_realtime;

use delta_core::config::{ClockMode, StackConfig};
use delta_core::dynamics::DeltaModel;
use delta_core::metrics::TrackingMetrics;
use delta_core::phases::{PhasePlan, RunPhase};
use delta_core::safety::limiter::FaultReason;
use delta_core::safety::monitor::{
    Action, CommandIn, DeathIn, Fault, Input, Monitor, MonitorConfig, Notes, Phase, PhaseIn,
    SensorIn, Step,
};
use delta_ipc::{
    CMD_FLAG_LAW_ERROR, CMD_FLAG_SENSOR_STALE, Event, EventKind, GATED_FLAG_FINAL, GateVerdictCode,
    GatedTorque, NO_JOINT, NO_SEQ, PublisherId, SENSOR_FLAG_HARDWARE_FAULT, SENSOR_FLAG_WATCHDOG,
    SUPERVISOR_FLAG_PARK_REQUESTED, SUPERVISOR_FLAG_RUN_COMPLETE, SensorSample, SupervisorMode,
    SupervisorState, TorqueCmd, TorqueMode,
};
use delta_rt::clock::monotonic_ns;
use thiserror::Error;

use crate::report::{Drops, FaultRecord, LatencyHist};
use stats::GateStats;

/// Errors that end the gate loop (faults are not errors: they are latched and reported).
#[derive(Debug, Error)]
pub enum GateLoopError {
    /// IPC failed.
    #[error(transparent)]
    Ipc(#[from] delta_ipc::IpcError),
}

delta_ipc::ipc_error_from!(GateLoopError);

/// What the gate loop observed.
#[derive(Debug, Clone)]
pub struct GateOutcome {
    /// Cycles of the run.
    pub cycles: u64,
    /// Within the deadline.
    pub completed: u64,
    /// After the deadline.
    pub late: u64,
    /// Never arrived.
    pub missed: u64,
    /// Clamped cycles.
    pub clamped: u64,
    /// Largest |tau| forwarded, N m.
    pub max_abs_tau_nm: f64,
    /// The latched fault.
    pub fault: Option<FaultRecord>,
    /// Final mode.
    pub final_mode: SupervisorMode,
    /// Last estimate.
    pub theta_hat_final: [f64; 3],
    /// Tracking metrics over `controller_state`.
    pub metrics: TrackingMetrics,
    /// The per-cycle figures of a cyclic motion (pick-and-place; empty otherwise), over the
    /// same states as `metrics`.
    pub motion_cycles: Vec<delta_core::metrics::CycleFigures>,
    /// Wake-up latency of the controller.
    pub wake_hist: LatencyHist,
    /// Loop latency.
    pub loop_hist: LatencyHist,
    /// Seq gaps.
    pub drops: Drops,
    /// Stale sensor cycles flagged by the controller.
    pub stale_cycles: u64,
    /// Wall time from the start of cycle 0 to the end, ns.
    pub wall_ns: u64,
    /// Stopped by SIGINT/SIGTERM.
    pub stopped: bool,
    /// Per-stage timing (`crate::timing`).
    pub timing: crate::timing::StackTiming,
    /// Allocations on the gate loop's thread in the steady state, from cycle
    /// `delta_rt::alloc_count::WARM_UP_CYCLES` on (`None`: not counted).
    pub loop_allocations: Option<u64>,
    /// The cycle at which the recorder was found dead, if it died (`recorder.required` off).
    pub recorder_lost_at: Option<u64>,
    /// What the plant last reported applying (its last sensor sample).
    pub plant_applied: Option<crate::report::PlantApplied>,
    /// After torque off: the plant acknowledged it (`None`: no torque off was sent).
    pub torque_off_acknowledged: Option<bool>,
    /// A second SIGINT cut the stop short (torque off at once).
    pub stop_escalated: bool,
    /// Late and missed cycles per stage that blew the budget (sums to `late + missed`).
    pub late_by_stage: delta_rt::attribution::StageCounts,
    /// The first cycle of each run phase the gate accepted (by `RunPhase::index`).
    pub phase_starts: [Option<u64>; 6],
    /// The controller finished its phases (parked) and the final stop ended the run.
    pub run_complete: bool,
    /// The task's cycles (`run.duration_s`).
    pub task_cycles: u64,
    /// Commands ignored because they did not come from the controller's publisher
    /// ([`origin::CommandOrigin`]).
    pub foreign_commands: u64,
}

/// The monitor of `cfg` for either clock (`t0_ns`: realtime start), with the run's joint
/// reference for the following-error limit.
fn monitor(cfg: &StackConfig, t0_ns: Option<u64>) -> Monitor {
    let mc = match t0_ns {
        Some(t0) => MonitorConfig::realtime(cfg, t0),
        None => MonitorConfig::lockstep(cfg, delta_ipc::LOCKSTEP_PEER_TIMEOUT_NS),
    };
    let mon = Monitor::new(mc, DeltaModel::new(&cfg.robot));
    // The configuration was validated with this plan: it cannot fail here. Without it the
    // phases and the following error are not checked.
    match PhasePlan::new(cfg) {
        Ok(plan) => mon.with_phases(plan),
        Err(_) => mon,
    }
}

/// Takes the pending stop requests (signals, the control input) and the e-stop, and feeds
/// them to the monitor (once per wake-up; allocation-free).
fn take_requests<P: GatePorts>(
    io: &mut GateIo<'_, P>,
    mon: &mut Monitor,
    now_ns: u64,
) -> Result<(), GateLoopError> {
    let (stop, estop) = io.ports.take_control();
    if estop {
        io.feed(mon, now_ns, Input::EStop)?;
    }
    if delta_rt::signal::take_stop_request() {
        io.feed(mon, now_ns, stop_input())?;
    } else if stop {
        io.feed(mon, now_ns, Input::StopRequest)?;
    }
    Ok(())
}

/// What the gate feeds the monitor on a stop signal: a second SIGINT is "torque off now".
pub fn stop_input() -> Input {
    if delta_rt::signal::sigint_count() >= 2 {
        Input::StopNow
    } else {
        Input::StopRequest
    }
}

/// The record of the latched fault `f` (`death`: the death that latched it, whose message it
/// takes). At the end of the run: it allocates.
fn fault_record(f: &Fault, death: Option<&ProcessDeath>) -> FaultRecord {
    let exit = death.map(|d| d.exit).unwrap_or_default();
    FaultRecord {
        code: f.reason.code(),
        reason: f.reason.as_str().to_string(),
        cycle: f.cycle,
        detected_cycle: f.detected_cycle,
        message: death.map_or_else(|| f.to_string(), |d| d.detail.clone()),
        exit_code: exit.exit_code,
        signal: exit.signal,
    }
}

/// The wire mode of the monitor's phase.
fn mode(phase: Phase) -> SupervisorMode {
    match phase {
        Phase::Running => SupervisorMode::Running,
        Phase::SafeStop => SupervisorMode::SafeStop,
        Phase::TorqueOff => SupervisorMode::TorqueOff,
    }
}

/// A command as the monitor sees it; `t_sample_ns`: when its sample was taken (lockstep:
/// virtual time).
fn command_in(cmd: &TorqueCmd, t_sample_ns: u64) -> Input {
    Input::Command(CommandIn {
        seq: cmd.seq,
        t_sample_ns,
        tau_nm: cmd.tau_nm,
        law_error: cmd.flags & CMD_FLAG_LAW_ERROR != 0,
        stale: cmd.flags & CMD_FLAG_SENSOR_STALE != 0,
    })
}

/// A sensor sample as the monitor sees it.
fn sensor_in(s: &SensorSample) -> Input {
    Input::Sensor(SensorIn {
        seq: s.seq,
        t_sample_ns: s.t_sample_ns,
        q_rad: s.q_rad,
        watchdog_tripped: s.flags & SENSOR_FLAG_WATCHDOG != 0,
        tau_applied_nm: s.tau_applied_nm,
        applied_gate_seq: (s.tau_applied_gate_seq != NO_SEQ).then_some(s.tau_applied_gate_seq),
        applied_off: TorqueMode::from_code(s.tau_applied_mode) == TorqueMode::Off,
        refused_torques: s.refused_torques,
        hardware_fault: s.flags & SENSOR_FLAG_HARDWARE_FAULT != 0,
    })
}

/// A death as the monitor sees it.
fn death_in(d: &ProcessDeath) -> Input {
    Input::Death(DeathIn {
        reason: d.reason,
        finished: d.finished,
    })
}

/// The gate's ports and what it reports: events, `supervisor_state`, torques, statistics.
struct GateIo<'a, P: GatePorts> {
    cfg: &'a StackConfig,
    /// `delta_core::phases::max_cycles`, computed once (it plans the phases: a trajectory is built).
    max_cycles: u64,
    ports: &'a P,
    stats: GateStats,
    /// The death that latched the fault, if a death did (its message is the fault's; the
    /// record is made at the end of the run, off the loop).
    latched_death: Option<ProcessDeath>,
    event_seq: u64,
    /// The next `GatedTorque::gate_seq` (one counter for every message the gate publishes).
    gate_seq: u64,
    /// The last sensor sample (what the plant last applied).
    last_sensor: Option<SensorSample>,
    /// The torque-off wait ended: acknowledged or not.
    off_acknowledged: Option<bool>,
    /// A second SIGINT turned the stop into torque off at once.
    stop_escalated: bool,
    /// The last (phase code, first cycle) a command announced.
    last_phase: Option<(u32, u64)>,
    /// Who may command: the controller's publisher only.
    origin: origin::CommandOrigin,
}

impl<'a, P: GatePorts> GateIo<'a, P> {
    fn new(cfg: &'a StackConfig, ports: &'a P, origin: origin::CommandOrigin) -> Self {
        Self {
            cfg,
            max_cycles: delta_core::phases::max_cycles(cfg),
            ports,
            stats: GateStats::new(cfg.run.period_ns, cfg.run.clock == ClockMode::Realtime)
                .with_deadline(
                    cfg.safety.deadline_us * 1000,
                    cfg.realtime.phase_offset_us * 1000,
                )
                .with_cycles(
                    delta_core::motion::of_run(cfg)
                        .as_ref()
                        .map_or(&[][..], |m| m.cycles()),
                    cfg.period_s(),
                ),
            latched_death: None,
            event_seq: 0,
            gate_seq: 0,
            last_sensor: None,
            off_acknowledged: None,
            stop_escalated: false,
            last_phase: None,
            origin,
        }
    }

    /// True when `sample` came from the controller's publisher. Anything else is ignored:
    /// counted, and reported as a `foreign-command` event (the first, then whenever the total
    /// doubles) in `cycle`. Allocation-free.
    fn is_from_controller(&mut self, from: PublisherId, cycle: u64) -> bool {
        match self.origin.admit_from(from) {
            origin::Admission::Controller => true,
            origin::Admission::Refused { report } => {
                if let Some(total) = report {
                    self.event(
                        cycle,
                        EventKind::ForeignCommand,
                        0,
                        NO_JOINT,
                        total as f64,
                        "the gate ignored commands not sent by the controller",
                    );
                }
                false
            }
        }
    }

    /// Publishes an event with the text `msg`.
    fn event(
        &mut self,
        cycle: u64,
        kind: EventKind,
        reason: u32,
        joint: u32,
        value: f64,
        msg: &str,
    ) {
        let e = self.next_event(cycle, kind, reason, joint, value);
        self.ports
            .publish_event(e.with_message_args(format_args!("{msg}")));
    }

    /// The next event (numbered, stamped now), without its text yet.
    fn next_event(
        &mut self,
        cycle: u64,
        kind: EventKind,
        reason: u32,
        joint: u32,
        value: f64,
    ) -> Event {
        let e = Event::new(
            self.event_seq,
            cycle,
            monotonic_ns(),
            kind,
            reason,
            joint,
            value,
            "",
        );
        self.event_seq += 1;
        e
    }

    fn publish_state(&self, mon: &Monitor, seq: u64, mode: SupervisorMode, missed: u64) {
        let c = mon.counts();
        let st = SupervisorState {
            seq,
            t_ns: monotonic_ns(),
            state: mode as u32,
            fault_reason: mon.fault().map_or(0, |f| f.reason.code()),
            fault_cycle: mon.fault().map_or(NO_SEQ, |f| f.cycle),
            deadline_late_total: c.late,
            deadline_missed_total: missed,
            consecutive_misses: c.consecutive,
            max_abs_tau_nm: self.stats.max_abs_tau_nm,
            cycles_gated: c.completed + c.late,
            cycles_clamped: c.clamped,
            cmd_gaps: self.stats.cmd_tracker.dropped,
            run_phase: mon.run_phase().map_or(0, RunPhase::code),
            flags: (if mon.park_requested() {
                SUPERVISOR_FLAG_PARK_REQUESTED
            } else {
                0
            }) | (if mon.run_complete() {
                SUPERVISOR_FLAG_RUN_COMPLETE
            } else {
                0
            }),
            published: 0, // set by the port (`Outgoing::send`)
        };
        self.ports.publish_state(st);
    }

    /// `supervisor_state` for cycle `seq`, as the monitor is now.
    fn state_now(&self, mon: &Monitor, seq: u64) {
        self.publish_state(mon, seq, mode(mon.phase()), mon.counts().missed);
    }

    /// Publishes `g` under the next `gate_seq`, with the run's phase as the gate accepted it
    /// (and, after a complete run, the final flag on the torque off).
    fn send(&mut self, mon: &Monitor, mut g: GatedTorque) -> Result<(), GateLoopError> {
        g.gate_seq = self.gate_seq;
        g.run_phase = mon.run_phase().map_or(0, RunPhase::code);
        g.task_start_seq = mon.phase_starts()[RunPhase::Task.index()].unwrap_or(NO_SEQ);
        if mon.run_complete() && TorqueMode::from_code(g.mode) == TorqueMode::Off {
            g.flags |= GATED_FLAG_FINAL;
        }
        self.gate_seq += 1;
        self.stats.on_torque(&g.tau_nm);
        self.ports.publish_torque(g)?;
        Ok(())
    }

    /// Publishes what `step` says: its events, the fault, the torque, `supervisor_state`, in
    /// that order. `cmd`: the command fed (and its arrival time); `death`: the death fed.
    /// Allocation-free on every path (the fault's record is made at the end of the run).
    fn apply(
        &mut self,
        mon: &Monitor,
        step: &Step,
        cmd: Option<(&TorqueCmd, u64)>,
        death: Option<&ProcessDeath>,
    ) -> Result<(), GateLoopError> {
        self.publish_notes(mon, step);
        let latched = step.fault.filter(|_| step.latched);
        if let Some(f) = latched {
            self.publish_latch(&f, step.notes.safe_stop_started, death);
        }
        self.publish_stop_notes(mon, &step.notes);
        if let Some(f) = latched {
            self.state_now(mon, f.cycle);
        }
        self.publish_action(mon, step, cmd)
    }

    /// The events of a step's notes before its fault: the phase, a stop or park request, the
    /// park's end, foreign torques, a late command, a clamp.
    fn publish_notes(&mut self, mon: &Monitor, step: &Step) {
        let n = &step.notes;
        if let Some(p) = n.phase {
            let start = p.start;
            self.event(
                start,
                EventKind::PhaseChanged,
                p.phase.code(),
                NO_JOINT,
                start as f64,
                p.phase.as_str(),
            );
        }
        if let Some(cycle) = n.stop_requested {
            let text = if n.park_requested.is_some() {
                "stop requested: park, then safe stop (category 1)"
            } else {
                "stop requested: safe stop (category 1), then torque off"
            };
            self.event(cycle, EventKind::StopRequested, 0, NO_JOINT, 0.0, text);
            if n.safe_stop_started && !step.latched {
                self.event(cycle, EventKind::SafeStopStarted, 0, NO_JOINT, 0.0, "");
            }
        }
        if n.park_requested.is_some() {
            self.ports.request_park();
        }
        let next = mon.next_cycle();
        if n.park_refused {
            let text = "the controller did not park: the gate's safe stop";
            self.event(next, EventKind::SafeStopStarted, 0, NO_JOINT, 0.0, text);
        }
        if n.run_complete {
            let text = "parked: safe stop (category 1), then torque off";
            self.event(next, EventKind::SafeStopStarted, 0, NO_JOINT, 0.0, text);
        }
        if let Some(total) = n.foreign_torques {
            let text = "the plant refused torques not sent by the gate";
            self.event(
                next,
                EventKind::ForeignTorque,
                0,
                NO_JOINT,
                f64::from(total),
                text,
            );
        }
        if let Some(l) = n.late {
            let us = l.late_ns as f64 / 1000.0;
            self.event(
                l.cycle,
                EventKind::DeadlineMiss,
                0,
                NO_JOINT,
                us,
                "late command",
            );
        }
        if let Some(c) = n.clamp {
            let (joint, text) = (u32::from(c.joint), "torque clamped to the limit");
            self.event(c.cycle, EventKind::Clamped, 0, joint, c.tau_cmd_nm, text);
        }
    }

    /// The fault just latched: its event (the death's message, or the fault's own, formatted
    /// into the event without allocating) and, category 1, the safe stop's start.
    fn publish_latch(&mut self, f: &Fault, safe_stop_started: bool, death: Option<&ProcessDeath>) {
        let joint = f.joint().map_or(NO_JOINT, u32::from);
        let code = f.reason.code();
        let e = self.next_event(f.cycle, EventKind::FaultLatched, code, joint, f.value());
        let e = match death {
            Some(d) => e.with_message_args(format_args!("{}", d.detail)),
            None => e.with_message_args(format_args!("{f}")),
        };
        self.ports.publish_event(e);
        if safe_stop_started {
            self.event(f.cycle, EventKind::SafeStopStarted, code, NO_JOINT, 0.0, "");
        }
    }

    /// The events of the stop's end: a second Ctrl-C, the plant's acknowledgement, torque off.
    fn publish_stop_notes(&mut self, mon: &Monitor, n: &Notes) {
        self.stop_escalated |= n.stop_escalated;
        if let Some(ack) = n.off_acknowledged {
            self.off_acknowledged = Some(ack);
            let text = if ack {
                "the plant holds zero torque"
            } else {
                "the plant did not acknowledge the torque off"
            };
            let value = f64::from(u8::from(ack));
            let cycle = mon.next_cycle();
            self.event(
                cycle,
                EventKind::TorqueOffAcknowledged,
                0,
                NO_JOINT,
                value,
                text,
            );
        }
        if let Some(t) = n.torque_off {
            let code = t.reason.map_or(0, FaultReason::code);
            self.event(
                t.cycle,
                EventKind::TorqueOff,
                code,
                NO_JOINT,
                0.0,
                t.message,
            );
        }
    }

    /// What the monitor's action sends: the gated command, the safe-stop torque or torque off
    /// (with `supervisor_state` after the last two).
    fn publish_action(
        &mut self,
        mon: &Monitor,
        step: &Step,
        cmd: Option<(&TorqueCmd, u64)>,
    ) -> Result<(), GateLoopError> {
        match (step.action, cmd) {
            (
                Action::Forward {
                    seq,
                    tau_nm,
                    clamped,
                },
                Some((c, t_recv)),
            ) => {
                let verdict = if clamped {
                    GateVerdictCode::Clamped
                } else {
                    GateVerdictCode::Pass
                };
                let g = GatedTorque {
                    seq,
                    gate_seq: 0, // set by send
                    t_sample_ns: c.t_sample_ns,
                    t_cmd_publish_ns: c.t_publish_ns,
                    t_gate_recv_ns: t_recv,
                    t_gate_publish_ns: monotonic_ns(),
                    tau_nm,
                    mode: TorqueMode::Normal as u32,
                    verdict: verdict as u32,
                    ..GatedTorque::default()
                };
                self.send(mon, g)
            }
            (
                Action::SafeStop {
                    seq, t_sample_ns, ..
                }
                | Action::TorqueOff { seq, t_sample_ns },
                _,
            ) => {
                let (tau_nm, mode) = match step.action {
                    Action::SafeStop { tau_nm, .. } => (tau_nm, TorqueMode::SafeStop),
                    _ => ([0.0; 3], TorqueMode::Off),
                };
                let now = monotonic_ns();
                let g = GatedTorque {
                    seq,
                    gate_seq: 0, // set by send
                    t_sample_ns,
                    t_cmd_publish_ns: 0,
                    t_gate_recv_ns: now,
                    t_gate_publish_ns: now,
                    tau_nm,
                    mode: mode as u32,
                    verdict: GateVerdictCode::NotApplicable as u32,
                    ..GatedTorque::default()
                };
                self.send(mon, g)?;
                self.state_now(mon, seq);
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Feeds a command that arrived at `t_recv` (monotonic) and was sampled at `t_sample_ns`
    /// (the monitor's time, as `now_ns`); sends what the monitor answers, then measures the
    /// loop latency and publishes `supervisor_state`.
    fn command(
        &mut self,
        mon: &mut Monitor,
        now_ns: u64,
        cmd: &TorqueCmd,
        t_sample_ns: u64,
        t_recv: u64,
    ) -> Result<Step, GateLoopError> {
        let announced = (cmd.phase, cmd.phase_start_seq);
        if let Some(phase) = RunPhase::from_code(cmd.phase)
            && self.last_phase != Some(announced)
            && cmd.seq >= mon.next_cycle()
        {
            self.last_phase = Some(announced);
            let p = PhaseIn {
                seq: cmd.seq,
                phase,
                start: cmd.phase_start_seq,
            };
            self.feed(mon, now_ns, Input::Phase(p))?;
        }
        if mon.park_requested()
            && mon.phase() == Phase::Running
            && !matches!(mon.run_phase(), Some(RunPhase::Park | RunPhase::Done))
        {
            // Until the controller parks, every cycle (an event never blocks the gate).
            self.ports.request_park();
        }
        let (before, next_before) = (mon.counts(), mon.next_cycle());
        let step = mon.step(now_ns, command_in(cmd, t_sample_ns));
        self.stats
            .attribute_command(&before, &mon.counts(), next_before, cmd, t_recv);
        self.apply(mon, &step, Some((cmd, t_recv)), None)?;
        if self.cfg.run.clock == ClockMode::Realtime {
            if step.notes.gated {
                let t = monotonic_ns().saturating_sub(cmd.t_sample_ns);
                self.stats.loop_hist.record_ns(t);
            }
        } else {
            self.stats.record_lockstep_loop_latency();
        }
        if !step.notes.ignored && mon.phase() == Phase::Running {
            self.state_now(mon, cmd.seq);
        }
        Ok(step)
    }

    /// Feeds an input that carries no command and no death.
    fn feed(&mut self, mon: &mut Monitor, now_ns: u64, input: Input) -> Result<(), GateLoopError> {
        let step = mon.step(now_ns, input);
        self.apply(mon, &step, None, None)
    }

    /// A process death; `cycle`: where a lost recorder's log ends. The death that latches
    /// the fault is kept (moved, not copied) for the fault's record.
    fn death(
        &mut self,
        mon: &mut Monitor,
        now_ns: u64,
        death: ProcessDeath,
        cycle: u64,
    ) -> Result<(), GateLoopError> {
        let step = mon.step(now_ns, death_in(&death));
        if step.notes.recorder_lost {
            self.stats.on_recorder_lost(cycle);
        }
        self.apply(mon, &step, None, Some(&death))?;
        if step.latched {
            self.latched_death = Some(death);
        }
        Ok(())
    }

    /// Drains the sensor samples into the monitor (`now_of`: the time of each); true if one
    /// arrived.
    fn drain_sensor(
        &mut self,
        mon: &mut Monitor,
        now_of: impl Fn(&SensorSample) -> u64,
    ) -> Result<bool, GateLoopError> {
        let mut got = false;
        while let Some(s) = self.ports.receive_sensor() {
            self.stats.on_sensor(&s);
            self.sensor(mon, now_of(&s), &s)?;
            got = true;
        }
        Ok(got)
    }

    /// Feeds one sensor sample (received by the caller: its seq is already tracked).
    fn sensor(
        &mut self,
        mon: &mut Monitor,
        now_ns: u64,
        s: &SensorSample,
    ) -> Result<(), GateLoopError> {
        self.last_sensor = Some(*s);
        self.feed(mon, now_ns, sensor_in(s))
    }

    /// Drains `controller_state` into the statistics.
    fn drain_states(&mut self, mon: &Monitor) {
        let ports = self.ports;
        self.stats.drain_states(
            || ports.receive_controller_state(),
            self.max_cycles,
            mon.fault().map(|f| f.cycle),
        );
    }

    /// The end of the run: the last states, the final event and state, the outcome.
    fn finish(
        mut self,
        mon: &Monitor,
        t_start: u64,
        loop_allocations: Option<u64>,
        wait_states: core::time::Duration,
    ) -> GateOutcome {
        let cycles = mon.run_cycles();
        let next = mon.next_cycle();
        let fault_cycle = mon.fault().map(|f| f.cycle);
        let ports = self.ports;
        self.stats.collect_remaining_states(
            || ports.receive_controller_state(),
            cycles,
            fault_cycle,
            next.min(cycles),
            wait_states,
        );
        let counts = mon.counts();
        // Every cycle is accounted for: what never came is missed.
        let missed = counts.missed + cycles.saturating_sub(next);
        self.stats.attribute_run_end(cycles.saturating_sub(next));
        let drops = self.stats.drops(cycles, next);
        let final_mode = match mon.phase() {
            Phase::Running => SupervisorMode::Finished,
            // The final stop of a complete run (parked, then torque off) is its normal end.
            Phase::TorqueOff
                if mon.run_complete() && mon.fault().is_none() && !mon.stop_requested() =>
            {
                SupervisorMode::Finished
            }
            p => mode(p),
        };
        let wall_ns = monotonic_ns().saturating_sub(t_start);
        let kind = if mon.fault().is_some() {
            EventKind::TorqueOff
        } else {
            EventKind::RunFinished
        };
        self.event(next, kind, 0, NO_JOINT, 0.0, "run ended");
        self.publish_state(mon, next, final_mode, missed);
        let s = self.stats;
        GateOutcome {
            cycles,
            completed: counts.completed,
            late: counts.late,
            missed,
            clamped: counts.clamped,
            max_abs_tau_nm: s.max_abs_tau_nm,
            fault: mon
                .fault()
                .map(|f| fault_record(&f, self.latched_death.as_ref())),
            final_mode,
            theta_hat_final: s.theta_hat_final,
            metrics: s.metrics,
            motion_cycles: s.cycle_metrics.figures(),
            wake_hist: s.wake_hist,
            loop_hist: s.loop_hist,
            drops,
            stale_cycles: s.stale_cycles,
            wall_ns,
            stopped: mon.stop_requested(),
            timing: s.timing,
            late_by_stage: s.late_by_stage,
            loop_allocations,
            recorder_lost_at: s.recorder_lost_at,
            plant_applied: self
                .last_sensor
                .as_ref()
                .map(crate::report::PlantApplied::of),
            torque_off_acknowledged: self.off_acknowledged.or(mon
                .phase()
                .eq(&Phase::TorqueOff)
                .then_some(mon.off_acknowledged())),
            stop_escalated: self.stop_escalated,
            phase_starts: mon.phase_starts(),
            run_complete: mon.run_complete(),
            task_cycles: self.cfg.cycles(),
            foreign_commands: self.origin.refused(),
        }
    }
}

#[cfg(test)]
mod tests;
