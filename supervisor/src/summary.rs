//! The end-of-run summary: what `supervisor run` prints (text or one JSON object).
//!
//! RMSE figures come from `delta_core::metrics::TrackingMetrics` over the controller's
//! `e_x_m` / `e_q_rad` (the same accumulator the in-process simulation uses, in the same cycle
//! order, so a lockstep run gives the simulation's figures). Latency percentiles come from
//! preallocated hdrhistograms (no allocation while recording).

use serde::Serialize;

pub use gate::report::{Drops, FaultRecord, LatencyHist, Percentiles, PlantApplied};

/// Samples each publisher says it published (its end-of-run report; `None` when the process
/// left no report). A subscriber that lost nothing received exactly these.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Published {
    /// `sensor` samples the plant published.
    pub sensor: Option<u64>,
    /// `torque_cmd` samples the controller published (as many `controller_state`).
    pub torque_cmd: Option<u64>,
}

/// One phase of the run (`delta_core::phases`), as the gate accepted it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseTime {
    /// `hold`, `approach`, `settle`, `task` or `park`.
    pub phase: &'static str,
    /// Its first cycle.
    pub start_cycle: u64,
    /// Its cycles.
    pub cycles: u64,
    /// Its robot time, s.
    pub s: f64,
}

impl PhaseTime {
    /// The phases of a run (`starts` by `RunPhase::index`, ended at cycle `end`).
    pub fn of_run(starts: &[Option<u64>; 6], end: u64, period_s: f64) -> Vec<Self> {
        delta_core::phases::phase_spans(starts, end)
            .map(|p| Self {
                phase: p.phase.as_str(),
                start_cycle: p.start,
                cycles: p.cycles,
                s: p.cycles as f64 * period_s,
            })
            .collect()
    }
}

/// The motion the run executed (`delta_core::motion`) and, for a motion with cycles
/// (pick-and-place), the figures of each cycle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotionSummary {
    /// The motion's name: `ellipse`, `hold`, `waypoints` or `pick-place`.
    pub name: String,
    /// What the summary calls it: the scenario for the paper's ellipse, `path FILE` for a
    /// waypoint file, `pick-place` (the `scenario` key says the same).
    pub label: String,
    /// `run.scenario` as configured (`nominal` for a `--path` run).
    pub scenario: String,
    /// The waypoint file (`--path`, `motion.path`), if any.
    pub path: Option<String>,
    /// The motion's duration, s (`null`: repeats or holds for `run.duration_s`).
    pub duration_s: Option<f64>,
    /// The planned cycle time of a motion with cycles, s.
    pub planned_cycle_s: Option<f64>,
    /// The cycles' figures (`delta_core::metrics::CycleMetrics`, over the task's controller
    /// states the RMSE counts): one entry per cycle completed; empty without cycles.
    pub cycles: Vec<delta_core::metrics::CycleFigures>,
    /// Their medians and worst (`null` without cycles).
    pub cycle_stats: Option<delta_core::metrics::CycleStats>,
}

impl MotionSummary {
    /// The motion of `cfg` (`None` if it cannot be built: the run was refused before) with
    /// the cycle figures `cycles`.
    pub fn of_run(
        cfg: &delta_core::config::StackConfig,
        cycles: Vec<delta_core::metrics::CycleFigures>,
    ) -> Self {
        let motion = delta_core::motion::of_run(cfg).ok();
        let name = motion.as_ref().map_or("unknown", |m| m.name());
        Self {
            name: name.into(),
            label: motion_label(cfg, name),
            scenario: cfg.run.scenario.as_str().into(),
            path: cfg.motion.path.clone(),
            duration_s: motion.as_ref().and_then(|m| m.duration_s()),
            planned_cycle_s: motion
                .as_ref()
                .filter(|m| !m.cycles().is_empty())
                .and_then(|m| m.cycles().first().map(|c| c.cycle_time_s())),
            cycle_stats: delta_core::metrics::CycleStats::of(&cycles),
            cycles,
        }
    }
}

/// What the summary calls the motion of `cfg` (named `name`): `path FILE` (or `path` for
/// waypoints given in the configuration) for a waypoint path, else the scenario's name
/// (`nominal`, `high-speed`, `payload-step`, `hold`, `pick-place`).
pub fn motion_label(cfg: &delta_core::config::StackConfig, name: &str) -> String {
    use delta_core::config::ScenarioKind;
    match (cfg.run.scenario, name) {
        (ScenarioKind::Hold | ScenarioKind::PickPlace, _) => cfg.run.scenario.as_str().into(),
        (_, "waypoints") => match &cfg.motion.path {
            Some(p) => format!("path {p}"),
            None => "path".into(),
        },
        _ => cfg.run.scenario.as_str().into(),
    }
}

/// The summary of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// Control law.
    pub controller: String,
    /// Scenario: what the run executed (`nominal`, `high-speed`, `payload-step`, `hold`,
    /// `pick-place`, or `path FILE` for a waypoint run; `motion.scenario` is the configured
    /// `run.scenario`).
    pub scenario: String,
    /// The motion and its per-cycle figures.
    pub motion: MotionSummary,
    /// Clock mode.
    pub clock: String,
    /// Instance name.
    pub instance: String,
    /// Cycles of the run: with the run's phases every phase's (the task's are
    /// `run.duration_s / period`); the paper's protocol: duration / period.
    pub cycles: u64,
    /// The run's phases and the time spent in each (empty in the paper's protocol, which is
    /// the task alone). The tracking figures are the task's.
    pub phases: Vec<PhaseTime>,
    /// Cycles whose command reached the gate within the deadline.
    pub cycles_completed: u64,
    /// Cycles whose command arrived after the deadline (still gated and forwarded).
    pub cycles_late: u64,
    /// Cycles whose command never arrived (or not before the run ended).
    pub cycles_missed: u64,
    /// RMSE of the Cartesian error, mm (paper eq. 24); `null` without samples.
    pub rmse_t_mm: Option<f64>,
    /// RMSE of the joint error, deg (paper eq. 25).
    pub rmse_j_deg: Option<f64>,
    /// Controller states that entered the RMSE.
    pub metric_samples: u64,
    /// Largest |tau| forwarded to the plant, N m.
    pub max_abs_torque_nm: f64,
    /// Cycles clamped by the gate.
    pub saturated_cycles: u64,
    /// late + missed.
    pub deadline_misses: u64,
    /// The late and missed cycles per stage that blew the budget (`delta_rt::attribution`;
    /// sums to `deadline_misses`): `plant_wake`, `controller_wake`, `sensor_hop`, `compute`,
    /// `command_hop`, `gate_to_plant`, `apply`, `run_ended` (never reached: fault or stop).
    pub late_by_stage: delta_rt::attribution::StageCounts,
    /// Final supervisor state.
    pub final_state: String,
    /// Latched faults (at most one per run: the first latches).
    pub faults: Vec<FaultRecord>,
    /// Last estimate `[I_arm, m_tp, m_req]`.
    pub theta_hat_final: [f64; 3],
    /// Wall time of the run (from the start of cycle 0 to the end), s.
    pub wall_s: f64,
    /// Robot time simulated per wall second.
    pub speed_x_realtime: f64,
    /// Controller wake-up latency (realtime), us.
    pub wake_latency_us: Option<Percentiles>,
    /// Sensor sampling -> gated torque published, us (lockstep: sensor published -> gated
    /// torque published, the IPC round trip).
    pub loop_latency_us: Option<Percentiles>,
    /// Seq gaps per receiver.
    pub drops: Drops,
    /// Samples published per publisher.
    pub published: Published,
    /// What the plant last reported applying (`None`: no sample came).
    pub plant_applied: Option<PlantApplied>,
    /// After a torque off: whether the plant acknowledged it (`None`: none was sent).
    pub torque_off_acknowledged: Option<bool>,
    /// Cycles the controller flagged a stale sensor sample.
    pub stale_sensor_cycles: u64,
    /// Commands the gate ignored because they did not come from the controller's publisher
    /// (a rogue on `torque_cmd`; 0 in a real run, where the service refuses a second
    /// publisher). Each is also a `foreign-command` event in the log.
    pub foreign_commands: u64,
    /// Real-time settings the supervisor's gate thread obtained.
    pub rt_supervisor: String,
    /// Exit code the supervisor returns.
    pub exit_code: i32,
    /// Per-stage timing, us (`crate::timing`).
    pub timing: gate::timing::TimingReport,
    /// Allocations counted in each process's loop after start-up.
    pub loop_allocations: gate::timing::LoopAllocations,
    /// The recorder's counters (received and lost per topic, the live view's queued and
    /// dropped), `null` without a recorder or when it left no report.
    pub recorder: Option<delta_rt::child_report::RecorderCounts>,
    /// How each child process ended: `role`, `pid`, `exit_code`, `signal`.
    pub processes: Vec<crate::launch::children::ProcessExit>,
}

impl RunSummary {
    /// The run's [`crate::outcome::Outcome`]: its `exit_code` (0 clean, 130 stopped by a
    /// signal, 1 fault or error) as the one typed result of `supervisor run`.
    pub fn outcome(&self) -> crate::outcome::Outcome {
        use crate::outcome::Outcome;
        match self.exit_code {
            0 => Outcome::Success,
            130 => Outcome::Stopped,
            _ => Outcome::Failure,
        }
    }

    /// The human-readable summary.
    pub fn to_text(&self) -> String {
        let f = |v: Option<f64>, d: usize| v.map_or("n/a".to_string(), |x| format!("{x:.d$}"));
        let p = |v: &Option<Percentiles>| {
            v.map_or("n/a".to_string(), |p| {
                format!(
                    "p50 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1} us ({} samples)",
                    p.p50, p.p99, p.p999, p.max, p.samples
                )
            })
        };
        let mut s = String::new();
        s += &format!(
            "delta-rt run: {} / {} / {} clock, instance {}\n",
            self.controller, self.scenario, self.clock, self.instance
        );
        s += &format!(
            "  cycles           {} (completed {}, late {}, missed {})\n",
            self.cycles, self.cycles_completed, self.cycles_late, self.cycles_missed
        );
        s += &format!("  late/missed by   {}\n", self.late_by_stage.line());
        if !self.phases.is_empty() {
            let spans: Vec<String> = self
                .phases
                .iter()
                .map(|p| format!("{} {:.3} s", p.phase, p.s))
                .collect();
            s += &format!("  phases           {} (figures: task)\n", spans.join(", "));
        }
        s += &format!(
            "  RMSE_T           {} mm   RMSE_J {} deg   ({} samples)\n",
            f(self.rmse_t_mm, 4),
            f(self.rmse_j_deg, 4),
            self.metric_samples
        );
        if let Some(c) = &self.motion.cycle_stats {
            s += &c.to_text();
        }
        s += &format!(
            "  max |tau|        {:.3} N m   clamped cycles {}\n",
            self.max_abs_torque_nm, self.saturated_cycles
        );
        s += &format!(
            "  theta_hat final  [{:.5}, {:.5}, {:.5}]\n",
            self.theta_hat_final[0], self.theta_hat_final[1], self.theta_hat_final[2]
        );
        s += &format!("  wake latency     {}\n", p(&self.wake_latency_us));
        s += &format!("  loop latency     {}\n", p(&self.loop_latency_us));
        s += &format!(
            "  drops            torque_cmd {}, controller_state {}, sensor {}; stale sensor cycles {}\n",
            self.drops.torque_cmd,
            self.drops.controller_state,
            self.drops.sensor,
            self.stale_sensor_cycles
        );
        if self.foreign_commands > 0 {
            s += &format!(
                "  foreign commands {} ignored (not from the controller's publisher)\n",
                self.foreign_commands
            );
        }
        if let Some(p) = &self.plant_applied {
            s += &format!(
                "  plant applied    [{:.3}, {:.3}, {:.3}] N m, {} (sample {}{})\n",
                p.tau_nm[0],
                p.tau_nm[1],
                p.tau_nm[2],
                p.mode,
                p.seq,
                match self.torque_off_acknowledged {
                    Some(true) => ", torque off acknowledged",
                    Some(false) => ", torque off NOT acknowledged",
                    None => "",
                }
            );
        }
        s += &format!(
            "  wall             {:.3} s ({:.1}x real time)   gate rt: {}\n",
            self.wall_s, self.speed_x_realtime, self.rt_supervisor
        );
        s += "  timing\n";
        s += &self.timing.to_text();
        let a = |v: Option<u64>| v.map_or("not counted".to_string(), |n| n.to_string());
        s += &format!(
            "  loop allocations controller {}, plant {}, supervisor {} (from cycle {} on)\n",
            a(self.loop_allocations.controller),
            a(self.loop_allocations.plant),
            a(self.loop_allocations.supervisor),
            delta_rt::alloc_count::WARM_UP_CYCLES
        );
        if let Some(r) = &self.recorder {
            let received: u64 = r.received.iter().sum();
            s += &format!(
                "  recorder         {} samples received, {}{}\n",
                received,
                recorder::losses::summary_line(&r.lost, &r.never_published, &r.foreign),
                r.log
                    .as_deref()
                    .map_or(" (no log)".into(), |p| format!(", log {p}"))
            );
            if let Some(rec) = &r.recording {
                s += &recording_text(rec);
            }
            if let Some(l) = &r.live {
                s += &format!(
                    "  live view        ws://{}: {} connection(s); {} samples queued, {} dropped \
                     (queue full), {} messages dropped for slow clients\n",
                    l.address,
                    l.connections,
                    l.queued.iter().sum::<u64>(),
                    l.queue_dropped.iter().sum::<u64>(),
                    l.client_dropped
                );
            }
        }
        s += &format!("  final state      {}\n", self.final_state);
        for fault in &self.faults {
            s += &format!(
                "  FAULT            {} (code {:#x}) at cycle {}: {}\n",
                fault.reason, fault.code, fault.cycle, fault.message
            );
        }
        s
    }
}

/// The recording's lines of the summary: its files, what the disk budget deleted, and, loud,
/// whether and why the log stopped before the run's end.
fn recording_text(r: &delta_rt::child_report::RecordingOutcome) -> String {
    let mut s = String::new();
    let bytes: u64 = r.files.iter().map(|f| f.1).sum();
    if r.manifest.is_some() || r.files.len() > 1 {
        s += &format!(
            "  recording        {} files, {:.1} MB (split run, manifest {}), longest file close \
             {:.1} ms\n",
            r.files.len(),
            bytes as f64 * 1e-6,
            r.manifest.as_deref().unwrap_or("none"),
            r.max_close_ms
        );
    }
    if r.dropped_files > 0 {
        s += &format!(
            "  recording        the disk budget deleted the {} oldest files ({:.1} MB): the log \
             holds cycle {} on\n",
            r.dropped_files,
            r.dropped_bytes as f64 * 1e-6,
            r.first_cycle_kept
        );
    }
    if let Some(stop) = &r.stopped {
        s += &format!(
            "  recording        INCOMPLETE from cycle {} on{} ({}): {}; {} {}\n",
            stop.from_cycle,
            stop.from_log_time_ns
                .map_or(String::new(), |t| format!(" (log time {t} ns)")),
            stop.kind,
            stop.reason,
            stop.file,
            if stop.file_complete {
                "closed valid"
            } else {
                "ends at its last complete chunk (run recorder recover)"
            }
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_a_recording_stopped_expect_incomplete_said_with_cycle_and_reason() {
        let r = delta_rt::child_report::RecordingOutcome {
            complete: false,
            files: vec![("run_0.mcap".into(), 3_000_000)],
            manifest: Some("run/manifest.json".into()),
            stopped: Some(delta_rt::child_report::RecordingStop {
                kind: "write-error".into(),
                from_cycle: 4321,
                from_log_time_ns: Some(7),
                reason: "No space left on device (os error 28)".into(),
                file: "run/run_0.mcap".into(),
                file_complete: true,
            }),
            ..Default::default()
        };
        let text = recording_text(&r);
        assert!(text.contains("INCOMPLETE from cycle 4321"), "{text}");
        assert!(text.contains("No space left on device"), "{text}");
        assert!(text.contains("closed valid"), "{text}");
    }

    #[test]
    fn when_histogram_is_empty_expect_no_percentiles() {
        assert!(LatencyHist::new().percentiles_us().is_none());
    }

    #[test]
    fn when_values_are_recorded_expect_percentiles_in_us() {
        let mut sut = LatencyHist::new();
        for v in 1..=1000u64 {
            sut.record_ns(v * 1000);
        }
        let p = sut.percentiles_us().unwrap();
        assert!((p.p50 - 500.0).abs() < 1.0, "{p:?}");
        assert!((p.max - 1000.0).abs() < 1.0, "{p:?}");
    }

    #[test]
    fn when_value_is_huge_expect_it_saturated_not_lost() {
        let mut sut = LatencyHist::new();
        sut.record_ns(u64::MAX);
        assert_eq!(sut.len(), 1);
    }
}
