//! The supervisor's gate loop: forwards each `torque_cmd` k as `torque` k through
//! `delta_core::gate::Gate`, checks deadlines, detects a dead or silent controller, latches
//! faults, performs the safe stop, publishes `supervisor_state` and `events`, and gathers the
//! run's metrics from `controller_state`.
//!
//! realtime: event-driven, allocation-free: `ppoll` on the `torque_cmd/ready` listener (and,
//! in a safe stop, on `sensor/ready`, which drives it) until the instant the next cycle's
//! deadline passes: `delta_ipc::services::poll_events_until_ns`. The gate
//! runs at `realtime.supervisor_priority`, above the plant on their shared core, so the
//! controller's notification preempts the plant's torque polling at once. Process deaths come
//! from the watcher thread (`crate::watcher`) through a channel. Cycle k is *completed* if its
//! command reaches the gate within
//! `deadline_us` after `t_sample_ns(k)`, *late* if it arrives after (it is still gated and
//! forwarded: the plant's zero-order hold makes a late torque better than none), *missed* if
//! it never arrives. `safety.max_consecutive_misses` late-or-missed cycles in a row latch
//! `DeadlineMisses`.
//!
//! lockstep: waits for command k (bounded spin, then the event), gates it, forwards it; no
//! deadlines (virtual time).
//!
//! Safe stop (`safety.safe_stop`): `gravity-damping` answers every sensor sample with
//! `safe_stop_torque(model, q, qdot, damping)` for `duration_ms` (lockstep: that many periods),
//! then torque off; `torque-off` goes to torque off at once. Then the run ends.

use core::time::Duration;

use delta_core::Vector3;
use delta_core::config::{ClockMode, SafeStopConfig, StackConfig};
use delta_core::dynamics::DeltaModel;
use delta_core::gate::{FaultReason, Gate, GateVerdict, safe_stop_torque};
use delta_core::metrics::TrackingMetrics;
use delta_ipc::clock::monotonic_ns;
use delta_ipc::services::{publish, receive_seq};
use delta_ipc::{
    CMD_FLAG_LAW_ERROR, CMD_FLAG_SENSOR_STALE, ControllerState, Event, EventKind, GateVerdictCode,
    GatedTorque, NO_JOINT, NO_SEQ, SENSOR_FLAG_WATCHDOG, SensorSample, SeqTracker, SupervisorMode,
    SupervisorPorts, SupervisorState, TorqueCmd, TorqueMode,
};
use thiserror::Error;

use crate::summary::{Drops, FaultRecord, LatencyHist};

/// Errors that end the gate loop (faults are not errors: they are latched and reported).
#[derive(Debug, Error)]
pub enum GateLoopError {
    /// IPC failed.
    #[error(transparent)]
    Ipc(#[from] delta_ipc::IpcError),
}

/// A process of the stack that ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcessDeath {
    /// Which process.
    pub reason: FaultReason,
    /// How (exit status).
    pub detail: String,
    /// It exited with status 0: its loop ran to its end (or it was asked to stop).
    pub finished: bool,
}

/// Something the gate loop asks about the other processes, every few ms (the launcher's
/// `waitpid`, iceoryx2's dead-node detection).
pub trait Watch {
    /// A process that died since the last call, if any.
    fn poll(&mut self) -> Option<ProcessDeath>;
}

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
    /// `delta_ipc::alloc_count::WARM_UP_CYCLES` on (`None`: not counted).
    pub loop_allocations: Option<u64>,
    /// The cycle at which the recorder was found dead, if it died (`recorder.required` off).
    pub recorder_lost_at: Option<u64>,
}

struct Gatekeeper<'a> {
    cfg: &'a StackConfig,
    ports: &'a SupervisorPorts,
    gate: Gate,
    model: DeltaModel,
    mode: SupervisorMode,
    out: GateOutcome,
    cmd_tracker: SeqTracker,
    state_tracker: SeqTracker,
    sensor_tracker: SeqTracker,
    next_cycle: u64,
    consecutive: u64,
    event_seq: u64,
    last_sensor: Option<SensorSample>,
    prev_sensor: Option<SensorSample>,
    safe_stop_end: u64,
    clamp_run: bool,
    /// Realtime start time (detection cycles of faults); `None` in lockstep.
    t0_ns: Option<u64>,
    /// Last time a new sensor sample arrived (realtime plant-silence check), ns.
    last_sensor_ns: u64,
}

impl<'a> Gatekeeper<'a> {
    fn new(cfg: &'a StackConfig, ports: &'a SupervisorPorts) -> Self {
        Self {
            cfg,
            ports,
            gate: Gate::new(&cfg.safety),
            model: DeltaModel::new(&cfg.robot),
            mode: SupervisorMode::Starting,
            out: GateOutcome {
                cycles: cfg.cycles(),
                completed: 0,
                late: 0,
                missed: 0,
                clamped: 0,
                max_abs_tau_nm: 0.0,
                fault: None,
                final_mode: SupervisorMode::Starting,
                theta_hat_final: [0.0; 3],
                metrics: TrackingMetrics::new(),
                wake_hist: LatencyHist::new(),
                loop_hist: LatencyHist::new(),
                drops: Drops::default(),
                stale_cycles: 0,
                wall_ns: 0,
                stopped: false,
                timing: crate::timing::StackTiming::new(cfg.run.period_ns),
                loop_allocations: None,
                recorder_lost_at: None,
            },
            cmd_tracker: SeqTracker::expecting(0),
            state_tracker: SeqTracker::expecting(0),
            sensor_tracker: SeqTracker::expecting(0),
            next_cycle: 0,
            consecutive: 0,
            event_seq: 0,
            last_sensor: None,
            prev_sensor: None,
            safe_stop_end: 0,
            clamp_run: false,
            t0_ns: None,
            last_sensor_ns: 0,
        }
    }

    fn event(
        &mut self,
        cycle: u64,
        kind: EventKind,
        reason: u32,
        joint: u32,
        value: f64,
        msg: &str,
    ) {
        let e = Event::new(
            self.event_seq,
            cycle,
            monotonic_ns(),
            kind,
            reason,
            joint,
            value,
            msg,
        );
        self.event_seq += 1;
        let _ = publish(&self.ports.events.publisher, None, e);
    }

    fn publish_state(&self, seq: u64) {
        let st = SupervisorState {
            seq,
            t_ns: monotonic_ns(),
            state: self.mode as u32,
            fault_reason: self.out.fault.as_ref().map_or(0, |f| f.code),
            fault_cycle: self.out.fault.as_ref().map_or(NO_SEQ, |f| f.cycle),
            deadline_late_total: self.out.late,
            deadline_missed_total: self.out.missed,
            consecutive_misses: self.consecutive,
            max_abs_tau_nm: self.out.max_abs_tau_nm,
            cycles_gated: self.out.completed + self.out.late,
            cycles_clamped: self.out.clamped,
            cmd_gaps: self.cmd_tracker.dropped,
        };
        let _ = publish(&self.ports.state.publisher, None, st);
    }

    fn send_torque(&mut self, g: GatedTorque) -> Result<(), GateLoopError> {
        let m = g.tau_nm.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        self.out.max_abs_tau_nm = self.out.max_abs_tau_nm.max(m);
        publish(
            &self.ports.torque.publisher,
            Some(&self.ports.torque_ready.port),
            g,
        )?;
        Ok(())
    }

    /// Latches `reason` (first fault wins) and starts the safe stop.
    fn latch(&mut self, cycle: u64, reason: FaultReason, joint: u32, value: f64, msg: String) {
        if self.out.fault.is_some() {
            return;
        }
        self.event(
            cycle,
            EventKind::FaultLatched,
            reason.code(),
            joint,
            value,
            &msg,
        );
        let detected_cycle = self.t0_ns.map_or(cycle, |t0| {
            monotonic_ns().saturating_sub(t0) / self.cfg.run.period_ns
        });
        self.out.fault = Some(FaultRecord {
            code: reason.code(),
            reason: reason.as_str().to_string(),
            cycle,
            detected_cycle,
            message: msg,
        });
        let period_ns = self.cfg.run.period_ns;
        match self.cfg.safety.safe_stop {
            SafeStopConfig::GravityDamping { duration_ms, .. }
                if reason != FaultReason::StopRequested && reason != FaultReason::PlantDead =>
            {
                self.mode = SupervisorMode::SafeStop;
                self.safe_stop_end = match self.cfg.run.clock {
                    ClockMode::Realtime => monotonic_ns() + duration_ms * 1_000_000,
                    // lockstep: counted in periods from the fault's cycle
                    ClockMode::Lockstep => cycle + (duration_ms * 1_000_000).div_ceil(period_ns),
                };
                self.event(
                    cycle,
                    EventKind::SafeStopStarted,
                    reason.code(),
                    NO_JOINT,
                    0.0,
                    "",
                );
            }
            _ => {
                self.mode = SupervisorMode::TorqueOff;
                self.event(
                    cycle,
                    EventKind::TorqueOff,
                    reason.code(),
                    NO_JOINT,
                    0.0,
                    "",
                );
            }
        }
        self.publish_state(cycle);
    }

    /// SIGINT/SIGTERM: the run is marked stopped, an event says why, and the stop is latched
    /// like a fault (first fault wins; a stop request goes to torque off at once).
    fn on_stop_request(&mut self, cycle: u64) {
        self.out.stopped = true;
        self.event(
            cycle,
            EventKind::StopRequested,
            0,
            NO_JOINT,
            0.0,
            "SIGINT/SIGTERM",
        );
        self.latch(
            cycle,
            FaultReason::StopRequested,
            NO_JOINT,
            0.0,
            "stop requested".into(),
        );
    }

    /// A process of the stack died. The recorder's death does not touch the control loop
    /// unless `recorder.required` (the run then ends with `recorder-failed`, see `run`).
    fn on_death(&mut self, cycle: u64, death: ProcessDeath) {
        if death.reason == FaultReason::RecorderDead && !self.cfg.recorder.required {
            self.out.recorder_lost_at = self.out.recorder_lost_at.or(Some(cycle));
            return;
        }
        // A child that finished its last cycle exits 0 while the gate may still be waiting
        // for a late command of the last cycles: that is the end of the run, not a death.
        // (A clean exit before that is a death; the sensor and command timeouts would
        // catch it too.)
        let last_cycle = self.out.cycles.saturating_sub(1);
        let at_end = match self.t0_ns {
            Some(t0) => monotonic_ns() >= t0 + last_cycle * self.cfg.run.period_ns,
            None => cycle >= last_cycle,
        };
        if death.finished && at_end {
            return;
        }
        self.latch(cycle, death.reason, NO_JOINT, 0.0, death.detail);
    }

    fn drain_states(&mut self) {
        let cycles = self.out.cycles;
        let realtime = self.cfg.run.clock == ClockMode::Realtime;
        while let Ok(Some(s)) = self.ports.controller_state.subscriber.receive() {
            let s: ControllerState = *s;
            self.state_tracker.observe(s.seq);
            let before_fault = self.out.fault.as_ref().is_none_or(|f| s.seq < f.cycle);
            if s.seq < cycles && before_fault {
                self.out.metrics.add_arrays(&s.e_x_m, &s.e_q_rad);
                self.out.theta_hat_final = s.theta_hat;
                if realtime {
                    self.out.wake_hist.record_ns(s.wake_latency_ns);
                }
                self.out.timing.on_state(&s, realtime);
                if s.flags & CMD_FLAG_SENSOR_STALE != 0 {
                    self.out.stale_cycles += 1;
                }
            }
        }
    }

    /// Drains sensor samples; returns true if a new one arrived.
    fn drain_sensor(&mut self) -> bool {
        let mut got = false;
        while let Ok(Some(s)) = self.ports.sensor.subscriber.receive() {
            self.sensor_tracker.observe(s.seq);
            self.out.timing.on_sensor(&s);
            self.prev_sensor = self.last_sensor;
            self.last_sensor = Some(*s);
            got = true;
        }
        if let Some(s) = self.last_sensor {
            if s.flags & SENSOR_FLAG_WATCHDOG != 0 {
                // The plant's last line of defence fired: it no longer applies our torques.
                self.latch(
                    s.seq,
                    FaultReason::PlantWatchdog,
                    NO_JOINT,
                    0.0,
                    "the plant's watchdog turned the torque off".into(),
                );
            } else if let Some(joint) = s.q_rad.iter().position(|v| !v.is_finite()) {
                self.latch(
                    s.seq,
                    FaultReason::SensorInvalid,
                    joint as u32,
                    0.0,
                    "non-finite joint angle in a sensor sample".into(),
                );
            }
        }
        got
    }

    /// The gated torque for a command (Normal mode), or a latched fault.
    fn gate_cmd(&mut self, cmd: &TorqueCmd, t_recv: u64) -> Result<(), GateLoopError> {
        if cmd.flags & CMD_FLAG_LAW_ERROR != 0 {
            self.latch(
                cmd.seq,
                FaultReason::ControllerError,
                NO_JOINT,
                0.0,
                "the control law failed".into(),
            );
            return Ok(());
        }
        let out = self.gate.check(&Vector3::from(cmd.tau_nm));
        let verdict = match out.verdict {
            GateVerdict::Pass => {
                self.clamp_run = false;
                GateVerdictCode::Pass
            }
            GateVerdict::Clamped { joints_mask } => {
                self.out.clamped += 1;
                if !self.clamp_run {
                    self.clamp_run = true;
                    let j = joints_mask.trailing_zeros();
                    self.event(
                        cmd.seq,
                        EventKind::Clamped,
                        0,
                        j,
                        cmd.tau_nm[j.min(2) as usize],
                        "torque clamped to the limit",
                    );
                }
                GateVerdictCode::Clamped
            }
            GateVerdict::Fault { reason, joint } => {
                let v = cmd.tau_nm[usize::from(joint.min(2))];
                self.latch(
                    cmd.seq,
                    reason,
                    u32::from(joint),
                    v,
                    format!("joint {joint}: commanded {v} N m"),
                );
                return Ok(());
            }
        };
        let g = GatedTorque {
            seq: cmd.seq,
            t_sample_ns: cmd.t_sample_ns,
            t_cmd_publish_ns: cmd.t_publish_ns,
            t_gate_recv_ns: t_recv,
            t_gate_publish_ns: monotonic_ns(),
            tau_nm: [out.tau_nm[0], out.tau_nm[1], out.tau_nm[2]],
            mode: TorqueMode::Normal as u32,
            verdict: verdict as u32,
        };
        self.send_torque(g)?;
        Ok(())
    }

    /// Answers sensor sample `s` during a safe stop / torque off.
    fn safe_stop_answer(
        &mut self,
        s: &SensorSample,
        now_cycle_or_ns: u64,
    ) -> Result<(), GateLoopError> {
        if self.mode == SupervisorMode::SafeStop && now_cycle_or_ns >= self.safe_stop_end {
            self.mode = SupervisorMode::TorqueOff;
            self.event(
                s.seq,
                EventKind::TorqueOff,
                0,
                NO_JOINT,
                0.0,
                "safe stop done",
            );
        }
        let (tau, mode) = match (self.mode, self.cfg.safety.safe_stop) {
            (
                SupervisorMode::SafeStop,
                SafeStopConfig::GravityDamping {
                    damping_nms_per_rad,
                    ..
                },
            ) => {
                let q = Vector3::from(s.q_rad);
                let qdot = match self.prev_sensor {
                    Some(p) if p.seq < s.seq => {
                        (q - Vector3::from(p.q_rad))
                            / ((s.seq - p.seq) as f64 * self.cfg.period_s())
                    }
                    _ => Vector3::zeros(),
                };
                let t = safe_stop_torque(&self.model, &self.gate, &q, &qdot, damping_nms_per_rad);
                ([t[0], t[1], t[2]], TorqueMode::SafeStop)
            }
            _ => ([0.0; 3], TorqueMode::Off),
        };
        let now = monotonic_ns();
        self.send_torque(GatedTorque {
            seq: s.seq,
            t_sample_ns: s.t_sample_ns,
            t_cmd_publish_ns: 0,
            t_gate_recv_ns: now,
            t_gate_publish_ns: now,
            tau_nm: tau,
            mode: mode as u32,
            verdict: GateVerdictCode::NotApplicable as u32,
        })?;
        self.publish_state(s.seq);
        Ok(())
    }

    fn finish(mut self, t_start: u64) -> GateOutcome {
        // Every cycle is accounted for: what never came is missed.
        if self.next_cycle < self.out.cycles {
            self.out.missed += self.out.cycles - self.next_cycle;
        }
        self.cmd_tracker.finish(
            self.out
                .cycles
                .min(self.next_cycle.max(self.cmd_tracker.received)),
        );
        self.out.drops = Drops {
            torque_cmd: self.cmd_tracker.dropped,
            controller_state: self.state_tracker.dropped,
            sensor: self.sensor_tracker.dropped,
        };
        if self.mode == SupervisorMode::Running {
            self.mode = SupervisorMode::Finished;
        }
        self.out.final_mode = self.mode;
        self.out.wall_ns = monotonic_ns().saturating_sub(t_start);
        let kind = if self.out.fault.is_some() {
            EventKind::TorqueOff
        } else {
            EventKind::RunFinished
        };
        self.event(self.next_cycle, kind, 0, NO_JOINT, 0.0, "run ended");
        self.publish_state(self.next_cycle);
        self.out
    }

    /// Waits briefly for the controller states still in flight (metrics complete).
    fn collect_remaining_states(&mut self, max_wait: Duration) {
        let want = self.next_cycle.min(self.out.cycles);
        let end = monotonic_ns() + max_wait.as_nanos() as u64;
        loop {
            self.drain_states();
            if self.state_tracker.received >= want || monotonic_ns() >= end {
                break;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

/// Runs the gate for a whole realtime run that starts at `t0_ns`.
pub fn run_realtime(
    cfg: &StackConfig,
    ports: &SupervisorPorts,
    watch: &mut dyn Watch,
    t0_ns: u64,
) -> Result<GateOutcome, GateLoopError> {
    let mut gk = Gatekeeper::new(cfg, ports);
    gk.t0_ns = Some(t0_ns);
    gk.last_sensor_ns = t0_ns;
    let period_ns = cfg.run.period_ns;
    let deadline_ns = cfg.safety.deadline_us * 1000;
    let timeout_ns = cfg.safety.controller_timeout_ms * 1_000_000;
    let cycles = cfg.cycles();
    let end_ns = t0_ns + cycles * period_ns + deadline_ns + 20_000_000;

    gk.mode = SupervisorMode::Running;
    gk.event(0, EventKind::RunStarted, 0, NO_JOINT, 0.0, "realtime");
    let mut last_cmd_ns = t0_ns;
    let mut wake_by_ns = t0_ns;
    delta_ipc::alloc_count::arm();
    loop {
        delta_ipc::alloc_count::warm_up(gk.next_cycle);
        let running = gk.mode == SupervisorMode::Running;
        if running {
            // Commands wake us; the notifications are drained after the command is gated
            // (below), and the sensor's are only drained (its samples are read when a
            // command comes, or when the deadline passes).
            delta_ipc::services::poll_events_until_ns(&[&ports.torque_cmd_ready.port], wake_by_ns);
        } else {
            // Safe stop: every sensor sample is answered.
            delta_ipc::services::wait_any_event_until_ns(
                &[&ports.sensor_ready.port, &ports.torque_cmd_ready.port],
                wake_by_ns,
            );
        }
        let now = monotonic_ns();
        // Commands first (the latency path), then everything else.
        let mut new_sensor = false;
        while let Ok(Some(c)) = ports.torque_cmd.subscriber.receive() {
            let cmd: TorqueCmd = *c;
            let t_recv = monotonic_ns();
            if !new_sensor {
                // The sample the command answers (the plant's flags are checked before it
                // is gated).
                new_sensor = gk.drain_sensor();
            }
            gk.cmd_tracker.observe(cmd.seq);
            if cmd.seq < gk.next_cycle || cmd.seq >= cycles {
                continue;
            }
            last_cmd_ns = t_recv;
            let skipped = cmd.seq - gk.next_cycle;
            gk.out.missed += skipped;
            gk.consecutive += skipped;
            gk.out.timing.on_cmd(&cmd, t_recv, Some(deadline_ns));
            let late = t_recv.saturating_sub(cmd.t_sample_ns) > deadline_ns;
            if late {
                gk.out.late += 1;
                if gk.consecutive == 0 {
                    let us = t_recv.saturating_sub(cmd.t_sample_ns) as f64 / 1000.0;
                    gk.event(
                        cmd.seq,
                        EventKind::DeadlineMiss,
                        0,
                        NO_JOINT,
                        us,
                        "late command",
                    );
                }
                gk.consecutive += 1;
            } else {
                gk.out.completed += 1;
                gk.consecutive = 0;
            }
            gk.next_cycle = cmd.seq + 1;
            if gk.mode == SupervisorMode::Running {
                if gk.consecutive >= u64::from(cfg.safety.max_consecutive_misses) {
                    gk.latch(
                        cmd.seq,
                        FaultReason::DeadlineMisses,
                        NO_JOINT,
                        gk.consecutive as f64,
                        format!("{} consecutive late or missed cycles", gk.consecutive),
                    );
                } else {
                    gk.gate_cmd(&cmd, t_recv)?;
                    gk.out
                        .loop_hist
                        .record_ns(monotonic_ns().saturating_sub(cmd.t_sample_ns));
                }
            }
            if gk.mode == SupervisorMode::Running {
                gk.publish_state(cmd.seq);
            }
        }
        if running {
            delta_ipc::services::drain_events(&ports.torque_cmd_ready.port);
            delta_ipc::services::drain_events(&ports.sensor_ready.port);
        }
        new_sensor |= gk.drain_sensor();
        if new_sensor {
            gk.last_sensor_ns = now;
        }
        gk.drain_states();

        if gk.mode == SupervisorMode::Running {
            // Cycles whose deadline passed without a command count towards the streak.
            let overdue = if now > t0_ns + deadline_ns {
                ((now - t0_ns - deadline_ns) / period_ns + 1)
                    .min(cycles)
                    .saturating_sub(gk.next_cycle)
            } else {
                0
            };
            if gk.consecutive + overdue >= u64::from(cfg.safety.max_consecutive_misses) {
                gk.latch(
                    gk.next_cycle,
                    FaultReason::DeadlineMisses,
                    NO_JOINT,
                    (gk.consecutive + overdue) as f64,
                    format!(
                        "{} consecutive late or missed cycles",
                        gk.consecutive + overdue
                    ),
                );
            } else if now.saturating_sub(gk.last_sensor_ns)
                > cfg.safety.sensor_timeout_ms * 1_000_000
                && gk.next_cycle < cycles
            {
                let ms = now.saturating_sub(gk.last_sensor_ns) / 1_000_000;
                let c = gk.next_cycle;
                gk.latch(
                    c,
                    FaultReason::PlantDead,
                    NO_JOINT,
                    ms as f64,
                    format!("no sensor sample for {ms} ms: the plant stopped publishing"),
                );
            } else if now.saturating_sub(last_cmd_ns) > timeout_ns
                && now > t0_ns + timeout_ns
                && gk.next_cycle < cycles
            {
                gk.latch(
                    gk.next_cycle,
                    FaultReason::ControllerSilent,
                    NO_JOINT,
                    now.saturating_sub(last_cmd_ns) as f64 / 1e6,
                    format!(
                        "no torque_cmd for {} ms",
                        now.saturating_sub(last_cmd_ns) / 1_000_000
                    ),
                );
            }
        }

        if let Some(death) = watch.poll()
            && gk.next_cycle < cycles
        {
            let c = gk.next_cycle;
            gk.on_death(c, death);
        }
        if delta_ipc::signal::stop_requested() {
            gk.on_stop_request(gk.next_cycle);
        }

        match gk.mode {
            SupervisorMode::SafeStop | SupervisorMode::TorqueOff => {
                if delta_ipc::signal::stop_requested() {
                    gk.safe_stop_end = 0; // a stop request cuts the safe stop short
                }
                if let (true, Some(s)) = (new_sensor, gk.last_sensor) {
                    gk.safe_stop_answer(&s, now)?;
                } else if gk.mode == SupervisorMode::TorqueOff || now >= gk.safe_stop_end {
                    // No sensor needed to turn the torque off (the plant may be gone).
                    let s = gk.last_sensor.unwrap_or_default();
                    gk.safe_stop_answer(&s, now)?;
                }
                if gk.mode == SupervisorMode::TorqueOff {
                    break;
                }
            }
            _ => {
                if gk.next_cycle >= cycles || now >= end_ns {
                    break;
                }
            }
        }
        // Next wake-up: when the first cycle not yet overdue passes its deadline (a command
        // usually comes first), and at least every `WAKE_AT_LEAST_EVERY_NS`.
        let now = monotonic_ns();
        let first_open = if now > t0_ns + deadline_ns {
            ((now - t0_ns - deadline_ns) / period_ns + 1).max(gk.next_cycle)
        } else {
            gk.next_cycle
        };
        let next_deadline = t0_ns + first_open * period_ns + deadline_ns + 1;
        wake_by_ns = next_deadline.min(now + WAKE_AT_LEAST_EVERY_NS);
    }
    gk.out.loop_allocations = delta_ipc::alloc_count::disarm_steady();
    gk.collect_remaining_states(Duration::from_millis(20));
    Ok(gk.finish(t0_ns))
}

/// The realtime gate wakes at least this often, ns (watcher reports, stop requests). Longer
/// than a period plus the deadline: in a running loop the next deadline comes first, so no
/// timer of the gate fires while the controller works on the same core.
pub const WAKE_AT_LEAST_EVERY_NS: u64 = 2_000_000;

/// Spin before blocking on the event in lockstep, ns.
pub const LOCKSTEP_SPIN_NS: u64 = 200_000;

/// Runs the gate for a whole lockstep run.
pub fn run_lockstep(
    cfg: &StackConfig,
    ports: &SupervisorPorts,
    watch: &mut dyn Watch,
) -> Result<GateOutcome, GateLoopError> {
    let mut gk = Gatekeeper::new(cfg, ports);
    let cycles = cfg.cycles();
    let t_start = monotonic_ns();
    gk.mode = SupervisorMode::Running;
    gk.event(0, EventKind::RunStarted, 0, NO_JOINT, 0.0, "lockstep");
    let mut k = 0u64;
    let slice_ns = 50_000_000;
    let mut waited_ns = 0u64;
    delta_ipc::alloc_count::arm();
    while k < cycles {
        delta_ipc::alloc_count::warm_up(k);
        gk.drain_sensor();
        match gk.mode {
            SupervisorMode::Running => {
                let mut tracker = gk.cmd_tracker;
                let got = receive_seq(
                    &ports.torque_cmd.subscriber,
                    &ports.torque_cmd_ready.port,
                    k,
                    |c| c.seq,
                    &mut tracker,
                    LOCKSTEP_SPIN_NS,
                    slice_ns,
                );
                gk.cmd_tracker = tracker;
                match got {
                    Ok(Some(cmd)) => {
                        waited_ns = 0;
                        let t_recv = monotonic_ns();
                        gk.drain_sensor();
                        gk.out.timing.on_cmd(&cmd, t_recv, None);
                        gk.out.missed += cmd.seq.saturating_sub(k);
                        gk.out.completed += 1;
                        gk.next_cycle = cmd.seq + 1;
                        gk.gate_cmd(&cmd, t_recv)?;
                        if let Some(s) = gk.last_sensor {
                            gk.out
                                .loop_hist
                                .record_ns(monotonic_ns().saturating_sub(s.t_publish_ns));
                        }
                        gk.drain_states();
                        if gk.mode == SupervisorMode::Running {
                            gk.publish_state(cmd.seq);
                        }
                        // A refused command (fault latched) leaves sample k unanswered, and
                        // the lockstep plant waits for torque k: the safe stop answers it.
                        k = if gk.mode == SupervisorMode::Running {
                            cmd.seq + 1
                        } else {
                            cmd.seq
                        };
                    }
                    Ok(None) => {}
                    Err(()) => {
                        waited_ns += slice_ns;
                        if waited_ns >= delta_ipc::LOCKSTEP_PEER_TIMEOUT_NS {
                            gk.latch(
                                k,
                                FaultReason::ControllerSilent,
                                NO_JOINT,
                                0.0,
                                format!("no torque_cmd {k} for 10 s"),
                            );
                        }
                    }
                }
            }
            SupervisorMode::SafeStop | SupervisorMode::TorqueOff => {
                // Answer sensor sample k; keep draining the controller's output.
                while let Ok(Some(_)) = ports.torque_cmd.subscriber.receive() {}
                gk.drain_states();
                let got = match gk.last_sensor {
                    // Sample k already drained (e.g. with the command that latched the fault).
                    Some(s) if s.seq >= k => Ok(None),
                    _ => {
                        let mut tracker = gk.sensor_tracker;
                        let got = receive_seq(
                            &ports.sensor.subscriber,
                            &ports.sensor_ready.port,
                            k,
                            |s| s.seq,
                            &mut tracker,
                            LOCKSTEP_SPIN_NS,
                            slice_ns,
                        );
                        gk.sensor_tracker = tracker;
                        got
                    }
                };
                let s = match (got, gk.last_sensor) {
                    (Ok(Some(s)), _) => {
                        gk.prev_sensor = gk.last_sensor;
                        gk.last_sensor = Some(s);
                        s
                    }
                    (_, Some(s)) if s.seq >= k => s,
                    _ => {
                        waited_ns += slice_ns;
                        if gk.mode == SupervisorMode::TorqueOff
                            || delta_ipc::signal::stop_requested()
                            || waited_ns >= 2_000_000_000
                        {
                            break; // the plant is gone or we are asked to stop
                        }
                        continue;
                    }
                };
                waited_ns = 0;
                gk.safe_stop_answer(&s, k)?;
                k += 1;
                if gk.mode == SupervisorMode::TorqueOff {
                    break;
                }
            }
            _ => break,
        }
        if let Some(death) = watch.poll()
            && k < cycles
        {
            gk.on_death(k, death);
        }
        if delta_ipc::signal::stop_requested() && gk.out.fault.is_none() {
            gk.on_stop_request(k);
        }
    }
    gk.out.loop_allocations = delta_ipc::alloc_count::disarm_steady();
    gk.collect_remaining_states(Duration::from_millis(2000));
    Ok(gk.finish(t_start))
}
