//! The gate's statistics, off the decision path: nothing here decides anything the
//! [`delta_core::safety::Monitor`] decides. RMSE over `controller_state`, the latency
//! histograms, the per-stage timing, `seq` gaps, the largest torque sent, stale cycles, and
//! which stage made each late or missed cycle late (`delta_rt::attribution`). Every
//! histogram and ring is preallocated; recording never allocates.

use core::time::Duration;

use delta_core::metrics::{CycleMetrics, TrackingMetrics};
use delta_core::phases::RunPhase;
use delta_core::safety::monitor::Counts;
use delta_ipc::{CMD_FLAG_SENSOR_STALE, ControllerState, SensorSample, SeqTracker, TorqueCmd};
use delta_rt::attribution::{CycleStamps, Shares, Stage, StageCounts, attribute};
use delta_rt::clock::monotonic_ns;

use crate::report::{Drops, LatencyHist};
use crate::timing::StackTiming;

/// What the gate measured about the run.
#[derive(Debug)]
pub struct GateStats {
    /// `torque_cmd` seq gaps.
    pub cmd_tracker: SeqTracker,
    /// `controller_state` seq gaps.
    pub state_tracker: SeqTracker,
    /// `sensor` seq gaps.
    pub sensor_tracker: SeqTracker,
    /// Tracking metrics over `controller_state`, up to the fault's cycle.
    pub metrics: TrackingMetrics,
    /// The per-cycle figures of a cyclic motion over the same states (its slots made before
    /// the loop; adding a state is O(1) and allocation-free).
    pub cycle_metrics: CycleMetrics,
    /// The controller's last estimate.
    pub theta_hat_final: [f64; 3],
    /// Wake-up latency of the controller (realtime).
    pub wake_hist: LatencyHist,
    /// Loop latency (realtime: sample to torque sent; lockstep: sample published to torque
    /// sent).
    pub loop_hist: LatencyHist,
    /// Per-stage timing (`crate::timing`).
    pub timing: StackTiming,
    /// Cycles the controller flagged stale.
    pub stale_cycles: u64,
    /// Largest |tau| sent to the plant, N m.
    pub max_abs_tau_nm: f64,
    /// The cycle at which the recorder was found dead (`recorder.required` off).
    pub recorder_lost_at: Option<u64>,
    /// Late and missed cycles per stage (`delta_rt::attribution`).
    pub late_by_stage: StageCounts,
    /// `t_publish_ns` of the last sample drained.
    last_sensor_publish_ns: Option<u64>,
    /// `(seq, t_sample_ns, t_publish_ns)` of the samples drained, by `seq % SAMPLE_RING`.
    samples: Box<[(u64, u64, u64); SAMPLE_RING]>,
    /// The deadline (the attribution's budget) and the controller's phase offset, ns.
    deadline_ns: u64,
    phase_ns: u64,
    /// `T0` of the run, from the first sample (`t_k = T0 + k period`), and the period.
    t0_ns: Option<u64>,
    period_ns: u64,
    realtime: bool,
}

/// Samples remembered for the attribution of missed cycles (a stall of this many cycles).
const SAMPLE_RING: usize = 1024;

impl GateStats {
    /// Empty statistics for a run of `period_ns` (histograms allocated here).
    pub fn new(period_ns: u64, realtime: bool) -> Self {
        Self {
            cmd_tracker: SeqTracker::expecting(0),
            state_tracker: SeqTracker::expecting(0),
            sensor_tracker: SeqTracker::expecting(0),
            metrics: TrackingMetrics::new(),
            cycle_metrics: CycleMetrics::default(),
            theta_hat_final: [0.0; 3],
            wake_hist: LatencyHist::new(),
            loop_hist: LatencyHist::new(),
            timing: StackTiming::new(period_ns),
            stale_cycles: 0,
            max_abs_tau_nm: 0.0,
            recorder_lost_at: None,
            late_by_stage: StageCounts::default(),
            last_sensor_publish_ns: None,
            samples: Box::new([(u64::MAX, 0, 0); SAMPLE_RING]),
            deadline_ns: 0,
            phase_ns: 0,
            t0_ns: None,
            period_ns,
            realtime,
        }
    }

    /// The attribution's budget (`safety.deadline_us`) and the controller's planned wake-up
    /// after the sampling instant (`realtime.phase_offset_us`), ns.
    pub fn with_deadline(mut self, deadline_ns: u64, phase_ns: u64) -> Self {
        self.deadline_ns = deadline_ns;
        self.phase_ns = phase_ns;
        self
    }

    /// The per-cycle figures of the motion with the cycle marks `marks` (pick-and-place;
    /// empty: none), the task's states sampled every `period_s`.
    pub fn with_cycles(mut self, marks: &[delta_core::motion::CycleMark], period_s: f64) -> Self {
        self.cycle_metrics = CycleMetrics::new(marks, period_s);
        self
    }

    /// What the gate knows of sample `seq`: `(t_sample_ns, t_publish_ns)` if it saw it;
    /// `Err(true)` when its slot was overwritten by a later sample (seen or not: unknown),
    /// `Err(false)` when it was not seen.
    fn sample(&self, seq: u64) -> Result<(u64, u64), bool> {
        let (s, t_sample, t_pub) = self.samples[(seq % SAMPLE_RING as u64) as usize];
        if s == seq {
            Ok((t_sample, t_pub))
        } else {
            Err(s != u64::MAX && s > seq)
        }
    }

    /// Attributes the cycles the monitor counted late or missed while it took `cmd` (arrived
    /// at `t_recv_ns`): `before` and `after` its counts around the step, `next_before` its
    /// next cycle before it. Allocation-free.
    pub fn attribute_command(
        &mut self,
        before: &Counts,
        after: &Counts,
        next_before: u64,
        cmd: &TorqueCmd,
        t_recv_ns: u64,
    ) {
        let skipped = after.missed.saturating_sub(before.missed);
        for seq in next_before..next_before.saturating_add(skipped) {
            let stamps = match self.sample(seq) {
                Ok((t_sample, t_pub)) => CycleStamps {
                    t_sample_ns: if self.realtime { t_sample } else { t_pub },
                    controller_phase_ns: self.phase_ns,
                    t_sensor_publish_ns: Some(t_pub),
                    ..CycleStamps::default()
                },
                // Seen, times lost: taken as published on time.
                Err(true) => CycleStamps {
                    t_sensor_publish_ns: Some(0),
                    ..CycleStamps::default()
                },
                Err(false) => CycleStamps::default(),
            };
            let a = attribute(&stamps, &Shares::DEFAULT, self.deadline_ns);
            self.late_by_stage.add(a.stage);
        }
        if after.late > before.late {
            let t_pub = self.sample(cmd.seq).ok().map(|(_, p)| p);
            // The planned t_k (a stale command carries an older sample's time).
            let t_k = self.t0_ns.map_or(cmd.t_sample_ns, |t0| {
                t0.saturating_add(cmd.seq.saturating_mul(self.period_ns))
            });
            let stale = cmd.flags & CMD_FLAG_SENSOR_STALE != 0;
            let stamps = CycleStamps {
                t_sample_ns: t_k,
                controller_phase_ns: self.phase_ns,
                t_sensor_publish_ns: t_pub,
                t_wake_ns: Some(cmd.t_wake_ns),
                t_sensor_recv_ns: (!stale).then_some(cmd.t_sensor_recv_ns),
                t_cmd_publish_ns: Some(cmd.t_publish_ns),
                t_gate_recv_ns: Some(t_recv_ns),
                t_plant_recv_ns: None,
                t_applied_ns: None,
            };
            let a = attribute(&stamps, &Shares::DEFAULT, self.deadline_ns);
            self.late_by_stage.add(a.stage);
        }
    }

    /// The cycles never commanded at the end of the run (fault, stop): counted missed.
    pub fn attribute_run_end(&mut self, cycles: u64) {
        self.late_by_stage.add_n(Stage::RunEnded, cycles);
    }

    /// A sensor sample drained by the gate.
    pub fn on_sensor(&mut self, s: &SensorSample) {
        self.sensor_tracker.observe(s.seq);
        self.timing.on_sensor(s);
        self.last_sensor_publish_ns = Some(s.t_publish_ns);
        self.samples[(s.seq % SAMPLE_RING as u64) as usize] =
            (s.seq, s.t_sample_ns, s.t_publish_ns);
    }

    /// A torque sent to the plant.
    pub fn on_torque(&mut self, tau_nm: &[f64; 3]) {
        let m = tau_nm.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        self.max_abs_tau_nm = self.max_abs_tau_nm.max(m);
    }

    /// lockstep: the last drained sample's publication to now.
    pub fn record_lockstep_loop_latency(&mut self) {
        if let Some(t) = self.last_sensor_publish_ns {
            self.loop_hist.record_ns(monotonic_ns().saturating_sub(t));
        }
    }

    /// The recorder was found dead at `cycle` (the first report counts).
    pub fn on_recorder_lost(&mut self, cycle: u64) {
        self.recorder_lost_at = self.recorder_lost_at.or(Some(cycle));
    }

    /// Drains `controller_state`; the states of cycles before `fault_cycle` (all, without a
    /// fault) and within the run are measured.
    pub fn drain_states(
        &mut self,
        mut next: impl FnMut() -> Option<ControllerState>,
        cycles: u64,
        fault_cycle: Option<u64>,
    ) {
        while let Some(s) = next() {
            self.state_tracker.observe(s.seq);
            let before_fault = fault_cycle.is_none_or(|c| s.seq < c);
            if s.seq < cycles && before_fault {
                // The tracking figures are the task's (the run's phases, crate::phases).
                if s.phase == RunPhase::Task.code() {
                    self.metrics.add_arrays(&s.e_x_m, &s.e_q_rad);
                    if self.cycle_metrics.is_cyclic() {
                        // The task's own time, as the controller's reference
                        // (`delta_core::phases::Timeline::reference`).
                        let t_s = s.seq.saturating_sub(s.phase_start_seq) as f64
                            * self.period_ns as f64
                            * 1e-9;
                        self.cycle_metrics.add(t_s, &s.e_x_m);
                    }
                    self.theta_hat_final = s.theta_hat;
                }
                if self.realtime {
                    self.wake_hist.record_ns(s.wake_latency_ns);
                }
                self.timing.on_state(&s, self.realtime);
                if s.flags & CMD_FLAG_SENSOR_STALE != 0 {
                    self.stale_cycles += 1;
                }
            }
        }
    }

    /// After the loop: waits up to `max_wait` for the controller states still in flight, up
    /// to `want` of them (the metrics are then complete).
    pub fn collect_remaining_states(
        &mut self,
        mut next: impl FnMut() -> Option<ControllerState>,
        cycles: u64,
        fault_cycle: Option<u64>,
        want: u64,
        max_wait: Duration,
    ) {
        let end = monotonic_ns() + max_wait.as_nanos() as u64;
        loop {
            self.drain_states(&mut next, cycles, fault_cycle);
            if self.state_tracker.received >= want || monotonic_ns() >= end {
                break;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// The seq gaps at the end of a run whose first uncommanded cycle is `next_cycle`.
    pub fn drops(&mut self, cycles: u64, next_cycle: u64) -> Drops {
        self.cmd_tracker
            .finish(cycles.min(next_cycle.max(self.cmd_tracker.received)));
        Drops {
            torque_cmd: self.cmd_tracker.dropped,
            controller_state: self.state_tracker.dropped,
            sensor: self.sensor_tracker.dropped,
        }
    }
}
