//! The report's figures that join a cycle's records across topics (its sample, command,
//! gated torque and controller state arrive in different orders, on different topics) or that
//! follow the cycles in order: the sensor-to-controller hop, lockstep's loop latency, the late
//! and missed cycles by stage, the tracking figures and the undisturbed tracking.
//!
//! The records of a cycle are gathered in a window, and a cycle is settled once the newest
//! cycle seen is [`WINDOW_CYCLES`] past it (a topic lags the others by at most its
//! subscriber buffer, 2 s), or at the end of the log: memory holds the window, not the log.
//! Cycles are settled in order, so sums come out in the order the old whole-log report added
//! them (the RMSE equals the run's own summary to the last bit).

use std::collections::BTreeMap;

use delta_core::metrics::{CycleMetrics, TrackingMetrics};
use delta_core::phases::RunPhase;
use delta_rt::attribution::{CycleStamps, Shares, Stage, StageCounts, attribute};

use crate::hist::Hist;
use crate::messages::{ControllerStateRecord, GatedTorqueRecord, SensorRecord, TorqueCmdRecord};
use crate::plots::PlotData;

/// Cycles a record may lag the newest cycle of the log and still be joined with its cycle's.
pub const WINDOW_CYCLES: u64 = 8192;

/// Cycles after a disturbed one that the undisturbed tracking leaves out too: the loop's
/// recovery (after a 10 ms stall the error is back to its level in 20-30 cycles on the virtual
/// EtherCAT drives and the simulated plant; docs/BENCHMARKS.md).
pub const RECOVERY_CYCLES: u64 = 100;

/// What a controller state contributes.
#[derive(Debug, Clone, Copy)]
struct State {
    seq: u64,
    t_sample_ns: u64,
    e_x_m: [f64; 3],
    e_q_rad: [f64; 3],
    e_x_mm: [f64; 3],
    theta_hat: [f64; 3],
    m_tp_hat_kg: f64,
    phase: u32,
    phase_start_seq: u64,
    wake_latency_ns: u64,
}

/// What a command contributes.
#[derive(Debug, Clone, Copy)]
struct Cmd {
    t_wake_ns: u64,
    t_sensor_recv_ns: u64,
    t_publish_ns: u64,
    stale: bool,
}

/// The records of one cycle (the last one wins where a cycle has several, as the old
/// whole-log report's maps by `seq`).
#[derive(Debug, Clone, Default)]
struct Slot {
    /// `(t_sample_ns, t_publish_ns)` of the sample.
    sensor: Option<(u64, u64)>,
    cmds: Vec<Cmd>,
    /// `(t_gate_recv_ns, t_sample_ns)` of the gated torque of normal operation.
    normal: Option<(u64, u64)>,
    /// `t_gate_publish_ns` of every gated torque (lockstep's loop latency).
    torque_published: Vec<u64>,
    states: Vec<State>,
}

/// How the run was timed (from its configuration).
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    /// Lockstep: no deadline, virtual sample times.
    pub lockstep: bool,
    /// `safety.deadline_us`, ns.
    pub deadline_ns: u64,
    /// `realtime.phase_offset_us`, ns.
    pub phase_ns: u64,
    /// Control period, ns.
    pub period_ns: u64,
}

/// Missed cycles waiting for a later gated torque (without one they are the run's end).
#[derive(Debug, Clone, Copy)]
struct Pending {
    from: u64,
    cycles: u64,
    stage: Stage,
}

/// The window and what its settled cycles added up to.
#[derive(Debug)]
pub struct Cycles {
    timing: Timing,
    window: BTreeMap<u64, Slot>,
    /// The newest cycle seen.
    front: Option<u64>,
    /// The next cycle to settle.
    next: u64,
    /// Records of the cyclic topics seen (the bound of the cycles walked one by one).
    records: u64,
    /// The earliest `t_sample - seq x period` of the samples (a missing sample's planned
    /// time).
    t0_ns: Option<u64>,
    /// Sensor published -> controller has it.
    pub hop_sensor: Hist,
    /// Lockstep only: sensor published -> gated torque published.
    pub lockstep_loop: Hist,
    /// Late and missed cycles by stage.
    pub late: StageCounts,
    pending: Vec<Pending>,
    last_normal: Option<u64>,
    /// RMSE of the task's cycles before the end.
    pub tracking: TrackingMetrics,
    /// Controller states it counts.
    pub metric_samples: u64,
    /// The last estimate before the end.
    pub theta_final: Option<[f64; 3]>,
    /// The undisturbed tracking.
    pub undisturbed: TrackingMetrics,
    /// The per-cycle figures of a cyclic motion, over the states `tracking` counts.
    pub cycle_metrics: CycleMetrics,
    last_disturbed: Option<u64>,
    task_start: Option<u64>,
    /// The highest seq of a state counted, the lowest of one left out for the end: whether
    /// the figures hold for an end learnt later.
    counted_max: Option<u64>,
    excluded_min: Option<u64>,
    /// The figures of `--plots`, if asked for.
    pub plots: Option<PlotData>,
    /// The first latched fault's cycle, once known (the plots' fault time).
    pub fault: Option<u64>,
}

fn widen_min(v: &mut Option<u64>, x: u64) {
    *v = Some(v.map_or(x, |m| m.min(x)));
}

fn widen_max(v: &mut Option<u64>, x: u64) {
    *v = Some(v.map_or(x, |m| m.max(x)));
}

fn diff(a: u64, b: u64) -> i64 {
    (a as i128 - b as i128).clamp(i64::MIN as i128, i64::MAX as i128) as i64
}

impl Cycles {
    /// An empty window for a run timed as `timing`.
    pub fn new(timing: Timing, plots: Option<PlotData>) -> Self {
        Self {
            timing,
            window: BTreeMap::new(),
            front: None,
            next: 0,
            records: 0,
            t0_ns: None,
            hop_sensor: Hist::default(),
            lockstep_loop: Hist::default(),
            late: StageCounts::default(),
            pending: Vec::new(),
            last_normal: None,
            tracking: TrackingMetrics::new(),
            metric_samples: 0,
            theta_final: None,
            undisturbed: TrackingMetrics::new(),
            cycle_metrics: CycleMetrics::default(),
            last_disturbed: None,
            task_start: None,
            counted_max: None,
            excluded_min: None,
            plots,
            fault: None,
        }
    }

    /// The per-cycle figures of the motion with the cycle marks `marks` (the run's, from its
    /// configuration; empty: none).
    pub fn with_cycles(mut self, marks: &[delta_core::motion::CycleMark]) -> Self {
        self.cycle_metrics = CycleMetrics::new(marks, self.timing.period_ns as f64 * 1e-9);
        self
    }

    /// The run is in lockstep (no deadline, virtual sample times).
    pub fn lockstep(&self) -> bool {
        self.timing.lockstep
    }

    /// The most cycles walked one by one, whatever the largest `seq`: a real log has about one
    /// record per cycle and topic, so four times its records plus a margin cover it; a
    /// hostile log's `seq` of 10^18 must not make the report run for ages.
    fn dense_limit(&self) -> u64 {
        self.records.saturating_mul(4).saturating_add(100_000)
    }

    fn slot(&mut self, seq: u64) -> Option<&mut Slot> {
        self.records += 1;
        widen_max(&mut self.front, seq);
        // A record of a cycle already settled (it lagged more than the window) joins nothing.
        (seq >= self.next).then(|| self.window.entry(seq).or_default())
    }

    /// A sample.
    pub fn sensor(&mut self, r: &SensorRecord) {
        let t0 = r
            .t_sample_ns
            .saturating_sub(r.seq.saturating_mul(self.timing.period_ns));
        widen_min(&mut self.t0_ns, t0);
        if let Some(s) = self.slot(r.seq) {
            s.sensor = Some((r.t_sample_ns, r.t_publish_ns));
        }
    }

    /// A command.
    pub fn torque_cmd(&mut self, r: &TorqueCmdRecord) {
        if let Some(s) = self.slot(r.seq) {
            s.cmds.push(Cmd {
                t_wake_ns: r.t_wake_ns,
                t_sensor_recv_ns: r.t_sensor_recv_ns,
                t_publish_ns: r.t_publish_ns,
                stale: r.sensor_stale,
            });
        }
    }

    /// A gated torque.
    pub fn torque(&mut self, r: &GatedTorqueRecord) {
        if let Some(p) = self.plots.as_mut() {
            p.torque(r);
        }
        if r.mode == "normal" {
            widen_max(&mut self.last_normal, r.seq);
            self.commit_pending(r.seq);
        }
        if let Some(s) = self.slot(r.seq) {
            if r.mode == "normal" {
                s.normal = Some((r.t_gate_recv_ns, r.t_sample_ns));
            }
            s.torque_published.push(r.t_gate_publish_ns);
        }
    }

    /// A controller state.
    pub fn controller_state(&mut self, r: &ControllerStateRecord) {
        if let Some(s) = self.slot(r.seq) {
            s.states.push(State {
                seq: r.seq,
                t_sample_ns: r.t_sample_ns,
                e_x_m: r.e_x_m,
                e_q_rad: r.e_q_rad,
                e_x_mm: r.e_x_mm,
                theta_hat: r.theta_hat,
                m_tp_hat_kg: r.m_tp_hat_kg,
                phase: r.phase,
                phase_start_seq: r.phase_start_seq,
                wake_latency_ns: r.wake_latency_ns,
            });
        }
    }

    /// Settles every cycle the window has moved [`WINDOW_CYCLES`] past (`end`: the cycle the
    /// tracking figures stop at, as known now).
    pub fn settle_behind(&mut self, end: u64) {
        let Some(front) = self.front else { return };
        while let Some((&k, _)) = self.window.first_key_value() {
            if front.saturating_sub(k) < WINDOW_CYCLES {
                break;
            }
            self.settle_next(end);
        }
    }

    /// Settles every cycle left (the end of the log).
    pub fn settle_all(&mut self, end: u64) {
        while !self.window.is_empty() {
            self.settle_next(end);
        }
        // Missed cycles no later gated torque came after: the run's end, not misses.
        self.pending.clear();
    }

    /// Settles the first cycle of the window, and the cycles without any record before it.
    fn settle_next(&mut self, end: u64) {
        let Some((k, slot)) = self.window.pop_first() else {
            return;
        };
        if k > self.next {
            self.settle_empty(self.next, k - self.next, end);
        }
        self.settle(k, &slot, end);
        self.next = k + 1;
    }

    /// `n` cycles from `from` on without a record.
    fn settle_empty(&mut self, from: u64, n: u64, end: u64) {
        let limit = self.dense_limit();
        let n = n.min(limit.saturating_sub(from));
        if n == 0 {
            return;
        }
        if !self.timing.lockstep {
            // Nothing of them was logged: the first stage, the plant's wake-up.
            self.missed(from, n, Stage::PlantWake);
        }
        // No controller state: disturbed, where the tracking counts.
        if from < end {
            self.last_disturbed = Some(from + n - 1);
        }
    }

    /// Cycles `from..from + n` had no gated torque of normal operation: missed, if a later
    /// one came (else they are the run's end).
    fn missed(&mut self, from: u64, n: u64, stage: Stage) {
        if self.last_normal.is_some_and(|l| l >= from + n) {
            self.late.add_n(stage, n);
        } else {
            self.pending.push(Pending {
                from,
                cycles: n,
                stage,
            });
        }
    }

    /// A gated torque of normal operation at `seq`: the missed cycles before it count.
    fn commit_pending(&mut self, seq: u64) {
        while let Some(p) = self.pending.first().copied() {
            if p.from >= seq {
                break;
            }
            let n = p.cycles.min(seq - p.from);
            self.late.add_n(p.stage, n);
            if n == p.cycles {
                self.pending.remove(0);
            } else {
                self.pending[0].from += n;
                self.pending[0].cycles -= n;
            }
        }
    }

    /// Whether cycle `k` was late or missed, attributing it when it was (realtime logs).
    fn late_or_missed(&mut self, k: u64, slot: &Slot) -> bool {
        if self.timing.lockstep || k >= self.dense_limit() {
            return false;
        }
        let t = self.timing;
        let late = slot
            .normal
            .is_none_or(|(recv, sample)| recv.saturating_sub(sample) > t.deadline_ns);
        if !late {
            return false;
        }
        let cmd = slot.cmds.last();
        let state = slot.states.last();
        // The planned t_k (a stale command carries an older sample's time).
        let t_sample_ns = slot
            .sensor
            .map(|s| s.0)
            .or(self
                .t0_ns
                .map(|t0| t0.saturating_add(k.saturating_mul(t.period_ns))))
            .or(slot.normal.map(|g| g.1))
            .unwrap_or(0);
        let t_wake_ns = cmd.map(|m| m.t_wake_ns).or(state.map(|st| {
            t_sample_ns
                .saturating_add(t.phase_ns)
                .saturating_add(st.wake_latency_ns)
        }));
        let stamps = CycleStamps {
            t_sample_ns,
            controller_phase_ns: t.phase_ns,
            t_sensor_publish_ns: slot.sensor.map(|s| s.1),
            t_wake_ns,
            t_sensor_recv_ns: cmd.filter(|m| !m.stale).map(|m| m.t_sensor_recv_ns),
            t_cmd_publish_ns: cmd.map(|m| m.t_publish_ns),
            t_gate_recv_ns: slot.normal.map(|g| g.0),
            t_plant_recv_ns: None,
            t_applied_ns: None,
        };
        let stage = attribute(&stamps, &Shares::DEFAULT, t.deadline_ns).stage;
        match slot.normal {
            Some(_) => self.late.add(stage),
            None => self.missed(k, 1, stage),
        }
        true
    }

    /// Settles cycle `k`.
    fn settle(&mut self, k: u64, slot: &Slot, end: u64) {
        if let Some((_, published)) = slot.sensor {
            for c in &slot.cmds {
                self.hop_sensor
                    .record_ns(diff(c.t_sensor_recv_ns, published));
            }
            if self.timing.lockstep {
                for &t in &slot.torque_published {
                    self.lockstep_loop.record_ns(diff(t, published));
                }
            }
        }
        let late_or_missed = self.late_or_missed(k, slot);
        for st in &slot.states {
            self.state_settled(st, end);
        }
        // The undisturbed tracking: the start of the task, a late or missed cycle, a stale
        // sample, a cycle without a controller state disturb it and the cycles after them.
        let task = slot.states.iter().any(|s| s.phase == RunPhase::Task.code());
        let first_task = task && self.task_start.is_none();
        if first_task {
            self.task_start = Some(k);
        }
        let disturbed = first_task
            || late_or_missed
            || slot.cmds.iter().any(|c| c.stale)
            || (slot.states.is_empty() && k < end);
        if disturbed {
            self.last_disturbed = Some(k);
        }
        let recent = self
            .last_disturbed
            .is_some_and(|d| k.saturating_sub(d) <= RECOVERY_CYCLES);
        if let (false, Some(st)) = (recent, slot.states.last())
            && self.task_start.is_some()
            && k < self.dense_limit()
            && st.seq < end
            && st.phase == RunPhase::Task.code()
        {
            self.undisturbed.add_arrays(&st.e_x_m, &st.e_q_rad);
        }
    }

    /// A controller state's share of the figures that stop at `end`.
    fn state_settled(&mut self, st: &State, end: u64) {
        if let Some(p) = self.plots.as_mut() {
            p.state(st.seq, st.t_sample_ns, self.fault);
        }
        if st.seq >= end {
            widen_min(&mut self.excluded_min, st.seq);
            return;
        }
        widen_max(&mut self.counted_max, st.seq);
        self.theta_final = Some(st.theta_hat);
        if let Some(p) = self.plots.as_mut() {
            p.tracking(st.t_sample_ns, &st.e_x_mm, st.m_tp_hat_kg);
        }
        if st.phase == RunPhase::Task.code() {
            self.tracking.add_arrays(&st.e_x_m, &st.e_q_rad);
            self.metric_samples += 1;
            if self.cycle_metrics.is_cyclic() {
                // The task's own time, as the gate's statistics compute it.
                let t_s = st.seq.saturating_sub(st.phase_start_seq) as f64
                    * self.timing.period_ns as f64
                    * 1e-9;
                self.cycle_metrics.add(t_s, &st.e_x_m);
            }
        }
    }

    /// The figures hold for `end`: no state at or past it was counted, and none before it
    /// left out (else the log is read again, knowing the end).
    pub fn hold_for(&self, end: u64) -> bool {
        self.counted_max.is_none_or(|m| m < end) && self.excluded_min.is_none_or(|m| m >= end)
    }
}
