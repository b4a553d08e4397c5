//! `recorder report`: what a run did, from its log alone.
//!
//! RMSE_T (mm) and RMSE_J (deg) are the paper's eq. 24-25 over every `/delta/controller_state`
//! record's `e_x_m` / `e_q_rad`; per-topic counts and `seq` gaps; deadline misses, faults,
//! the largest applied torque and the saturated cycles; timing percentiles: wake-up latency,
//! compute time, each IPC hop from the per-stage time stamps, and sensor sample to applied
//! torque.

use std::collections::{BTreeMap, HashMap};

use delta_core::metrics::TrackingMetrics;
use delta_core::phases::RunPhase;
use delta_ipc::EventKind;
use delta_rt::attribution::{CycleStamps, Shares, Stage, StageCounts, attribute};
use serde::Serialize;

use crate::messages::{CYCLIC_TOPICS, RECORD_TOPICS};
use crate::reader::LogContents;
use crate::writer::{METADATA_CONTROLLER_RT, METADATA_MACHINE, METADATA_RUN};

/// Percentiles of one timing quantity, us.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Number of samples.
    pub samples: u64,
    /// Median, us.
    pub p50: f64,
    /// 99th percentile, us.
    pub p99: f64,
    /// 99.9th percentile, us.
    pub p999: f64,
    /// Largest, us.
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of durations in ns, reported in us; `None` without samples.
    pub fn from_ns(values_ns: &mut [i64]) -> Option<Self> {
        if values_ns.is_empty() {
            return None;
        }
        values_ns.sort_unstable();
        let n = values_ns.len();
        let rank = |p: f64| {
            let idx = ((p * n as f64).ceil() as usize).clamp(1, n) - 1;
            values_ns[idx] as f64 / 1000.0
        };
        Some(Self {
            samples: n as u64,
            p50: rank(0.50),
            p99: rank(0.99),
            p999: rank(0.999),
            max: values_ns[n - 1] as f64 / 1000.0,
        })
    }
}

/// Count and lost samples of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TopicStats {
    /// Messages in the log.
    pub count: u64,
    /// Missing `seq` values between the first and the last message (cyclic topics only;
    /// `null` for topics whose `seq` is not one per cycle): `lost` + `never_published`.
    pub gaps: Option<u64>,
    /// Of those, samples that were published but are not in the log (jumps in the
    /// publisher's count, `crate::losses`; `null`: the log carries no count).
    pub lost: Option<u64>,
    /// Of those, cycles that were never published (missed or skipped by the stack).
    pub never_published: Option<u64>,
}

/// A latched fault of the run (the shape of `supervisor run --json`'s `faults`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FaultEntry {
    /// Wire code (`delta_core::gate::FaultReason::code`).
    pub code: u32,
    /// Name of the reason.
    pub reason: String,
    /// Cycle it was latched in.
    pub cycle: u64,
    /// Details.
    pub message: String,
}

/// The report of one log; `--json` prints it as one object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The log file.
    pub file: String,
    /// The file ended properly.
    pub complete: bool,
    /// Controller (from the metadata).
    pub controller: Option<String>,
    /// Scenario (from the metadata).
    pub scenario: Option<String>,
    /// Clock mode (from the metadata).
    pub clock: Option<String>,
    /// Git revision of the stack that wrote the log.
    pub git_revision: Option<String>,
    /// Control cycles (controller_state records).
    pub cycles: u64,
    /// Span of the samples' own times, s.
    pub duration_s: f64,
    /// RMSE_T of eq. 24, mm (`null` without controller_state records).
    pub rmse_t_mm: Option<f64>,
    /// RMSE_J of eq. 25, deg.
    pub rmse_j_deg: Option<f64>,
    /// Controller states the RMSE counts (the task's, before the latched fault, if any).
    pub metric_samples: u64,
    /// The run's phases and the time spent in each (from the `phase-changed` events; empty
    /// for a log of the paper's protocol, which is the task alone). The tracking figures are
    /// the task's.
    pub phases: Vec<PhaseEntry>,
    /// RMSE_T of eq. 24 over the undisturbed cycles only, mm: those of `metric_samples` not
    /// within [`RECOVERY_CYCLES`] after the start or a late or missed cycle (or a stale
    /// sample, or a lost controller state), [`undisturbed_tracking`]. The steady tracking of
    /// the loop, apart from its start and from what the machine's stalls cost.
    pub rmse_t_undisturbed_mm: Option<f64>,
    /// Controller states `rmse_t_undisturbed_mm` counts.
    pub undisturbed_samples: u64,
    /// Largest |applied torque| (`/delta/torque`) over all joints, N m.
    pub max_abs_torque_nm: Option<f64>,
    /// Largest |commanded torque| (`/delta/torque_cmd`) over all joints, N m.
    pub max_abs_torque_cmd_nm: Option<f64>,
    /// Cycles whose command was clamped by the gate.
    pub saturated_cycles: u64,
    /// Deadline misses: commands late or never arrived (the supervisor's final counters).
    pub deadline_misses: u64,
    /// Cycles whose command arrived after the deadline.
    pub cycles_late: u64,
    /// Cycles whose command never arrived.
    pub cycles_missed: u64,
    /// The late and missed cycles per stage that blew the budget (`delta_rt::attribution`,
    /// from the logged stamps, [`late_by_stage`]): sums to `deadline_misses` unless the
    /// recorder lost records.
    pub late_by_stage: StageCounts,
    /// Samples lost between the stack's processes (their own seq-gap counters): `sensor`
    /// as seen by the controller, `torque_cmd` by the supervisor, `torque` by the plant.
    pub stack_lost: BTreeMap<String, u64>,
    /// The latched faults (`fault-latched` events).
    pub faults: Vec<FaultEntry>,
    /// Final supervisor state (`finished`, `torque-off`, ...), if logged.
    pub final_state: Option<String>,
    /// Last estimate `[I_arm, m_tp, m_req]`, if logged.
    pub theta_hat_final: Option<[f64; 3]>,
    /// Wake-up latency of the controller.
    pub wake_latency_us: Option<Percentiles>,
    /// Compute time of the control law.
    pub compute_us: Option<Percentiles>,
    /// IPC hop sensor publication -> controller reception.
    pub ipc_sensor_to_controller_us: Option<Percentiles>,
    /// IPC hop torque_cmd publication -> gate reception.
    pub ipc_controller_to_gate_us: Option<Percentiles>,
    /// Gate: reception of torque_cmd -> publication of the gated torque.
    pub gate_us: Option<Percentiles>,
    /// Sensor sample time -> gated (applied) torque published (lockstep: sensor published ->
    /// gated torque published), as `supervisor run --json`'s `loop_latency_us`.
    pub loop_latency_us: Option<Percentiles>,
    /// Messages and gaps per topic.
    pub topics: BTreeMap<String, TopicStats>,
    /// Samples published but not recorded, per topic (the recorder's final counters).
    pub recorder_lost: BTreeMap<String, u64>,
    /// Cycles never published, per topic (the recorder's final counters; empty for a log of a
    /// build before issue 23).
    pub recorder_never_published: BTreeMap<String, u64>,
    /// Real-time settings the controller obtained (from the metadata), if logged.
    pub controller_realtime: BTreeMap<String, String>,
    /// Kernel and PREEMPT_RT (from the metadata).
    pub machine: BTreeMap<String, String>,
    /// What Foxglove Studio would refuse in the file's chunk indexes and statistics
    /// (`reader::index_problems`); empty when it opens the file.
    pub index_problems: Vec<String>,
}

/// One phase of the run (`delta_core::phases`), as the gate accepted it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseEntry {
    /// `hold`, `approach`, `settle`, `task` or `park`.
    pub phase: &'static str,
    /// Its first cycle.
    pub start_cycle: u64,
    /// Its cycles.
    pub cycles: u64,
    /// Its robot time, s.
    pub s: f64,
}

/// The run's phases from the log: the gate's `phase-changed` events, up to the first cycle of
/// `done` (or the last controller state).
pub fn phases(c: &LogContents, period_s: f64) -> Vec<PhaseEntry> {
    let mut starts: [Option<u64>; 6] = [None; 6];
    for e in c
        .events
        .iter()
        .filter(|e| e.kind == EventKind::PhaseChanged.as_str())
    {
        if let Some(p) = u32::try_from(e.reason).ok().and_then(RunPhase::from_code) {
            starts[p.index()].get_or_insert(e.cycle);
        }
    }
    let end = starts[RunPhase::Done.index()].unwrap_or_else(|| {
        c.controller_state
            .iter()
            .map(|r| r.seq + 1)
            .max()
            .unwrap_or(0)
    });
    delta_core::phases::phase_spans(&starts, end)
        .map(|p| PhaseEntry {
            phase: p.phase.as_str(),
            start_cycle: p.start,
            cycles: p.cycles,
            s: p.cycles as f64 * period_s,
        })
        .collect()
}

/// The log is of a run with phases (some controller state outside the task).
fn phased(c: &LogContents) -> bool {
    c.controller_state
        .iter()
        .any(|r| r.phase != RunPhase::Task.code())
}

/// A controller state the tracking figures count: the task's, before `end`.
fn counts_for_tracking(r: &crate::messages::ControllerStateRecord, end: u64) -> bool {
    r.seq < end && r.phase == RunPhase::Task.code()
}

/// `(lost, never published)` of one of the stack's topics in the log, from its records'
/// `seq` and publisher's count ([`crate::losses::from_records`]); `None` for the other topics
/// and for logs without counts. Only the records of the stack's own writer count: on
/// `torque`, the gate's messages (a rogue's are told by their `gate_seq`, which does not
/// follow the gate's; not separable from the log alone, so a log with foreign torques may
/// show them as losses).
fn topic_losses(c: &LogContents, topic: &str) -> Option<(u64, u64)> {
    use crate::losses::from_records;
    let counted = |n: u64| (n > 0).then_some(n);
    match topic {
        crate::messages::TOPIC_SENSOR => {
            from_records(c.sensor.iter().map(|r| (r.seq, counted(r.published))))
        }
        crate::messages::TOPIC_TORQUE_CMD => {
            from_records(c.torque_cmd.iter().map(|r| (r.seq, counted(r.published))))
        }
        crate::messages::TOPIC_CONTROLLER_STATE => from_records(
            c.controller_state
                .iter()
                .map(|r| (r.seq, counted(r.published))),
        ),
        crate::messages::TOPIC_SUPERVISOR_STATE => from_records(
            c.supervisor_state
                .iter()
                .map(|r| (r.seq, counted(r.published))),
        ),
        crate::messages::TOPIC_TORQUE => from_records(
            c.torque
                .iter()
                .map(|r| (r.seq, Some(r.gate_seq.saturating_add(1)))),
        ),
        crate::messages::TOPIC_EVENTS => from_records(
            c.events
                .iter()
                .map(|r| (r.seq, Some(r.seq.saturating_add(1)))),
        ),
        _ => None,
    }
}

/// Missing `seq` values in a sequence meant to increase by one per message.
pub fn seq_gaps(seqs: impl IntoIterator<Item = u64>) -> u64 {
    let mut gaps = 0u64;
    let mut last: Option<u64> = None;
    for s in seqs {
        if let Some(l) = last
            && s > l
        {
            gaps += s - l - 1;
        }
        last = Some(last.map_or(s, |l| l.max(s)));
    }
    gaps
}

/// The last control cycle the run's metrics count, exclusive: the cycle of the first
/// latched fault (what follows is the robot stopping, not tracking), else (the paper's
/// protocol) the run's `cycles` (from the `delta.run` metadata), else no limit. With the
/// run's phases the task phase bounds them ([`counts_for_tracking`]). The supervisor's summary
/// uses the same rule, so the report's RMSE equals the summary's whenever both saw the same
/// controller states.
pub fn metric_end_cycle(c: &LogContents) -> u64 {
    let fault = c
        .events
        .iter()
        .filter(|e| e.is_fault)
        .map(|e| e.cycle)
        .min();
    let cycles = c
        .metadata
        .get(METADATA_RUN)
        .and_then(|m| m.get("cycles"))
        .and_then(|v| v.parse::<u64>().ok())
        .filter(|_| !phased(c));
    match (fault, cycles) {
        (Some(f), Some(n)) => f.min(n),
        (Some(f), None) => f,
        (None, Some(n)) => n,
        (None, None) => u64::MAX,
    }
}

/// RMSE_T (mm) and RMSE_J (deg) of eq. 24-25 over the controller's errors of the cycles
/// before [`metric_end_cycle`], with `delta_core::metrics::TrackingMetrics` (the same code
/// as the run's own summary).
pub fn tracking_rmse(c: &LogContents) -> Option<(f64, f64)> {
    let end = metric_end_cycle(c);
    let mut m = TrackingMetrics::new();
    for r in c
        .controller_state
        .iter()
        .filter(|r| counts_for_tracking(r, end))
    {
        m.add_arrays(&r.e_x_m, &r.e_q_rad);
    }
    Some((m.rmse_t_mm()?, m.rmse_j_deg()?))
}

/// Cycles after a disturbed one that [`undisturbed_tracking`] leaves out too: the loop's
/// recovery (after a 10 ms stall the error is back to its level in 20-30 cycles on the virtual
/// EtherCAT drives and the simulated plant; docs/BENCHMARKS.md).
pub const RECOVERY_CYCLES: u64 = 100;

/// The tracking metrics over the cycles before [`metric_end_cycle`] that neither were
/// disturbed nor follow a disturbed one by less than [`RECOVERY_CYCLES`]. Disturbed: the first
/// cycle (the start), late or missed ones (the rule of [`late_by_stage`]: no gated torque
/// within `safety.deadline_us`), those run on a stale sample, and those without a logged
/// controller state. Lockstep logs have no deadline: only the others count.
pub fn undisturbed_tracking(c: &LogContents) -> TrackingMetrics {
    let end = metric_end_cycle(c)
        .min(
            c.controller_state
                .iter()
                .map(|r| r.seq.saturating_add(1))
                .max()
                .unwrap_or(0),
        )
        .min(dense_limit(c));
    let cfg = run_config(c).unwrap_or_default();
    let states: HashMap<u64, &crate::messages::ControllerStateRecord> =
        c.controller_state.iter().map(|s| (s.seq, s)).collect();
    let mut disturbed: std::collections::BTreeSet<u64> = late_or_missed(c, &cfg).collect();
    disturbed.extend(
        c.torque_cmd
            .iter()
            .filter(|m| m.sensor_stale)
            .map(|m| m.seq),
    );
    disturbed.extend((0..end).filter(|k| !states.contains_key(k)));
    // The start is one too: the first cycles' transient depends on the plant (the EtherCAT
    // drives release their brakes two periods before the first sample, and its torque acts a
    // period after it; the simulated robot is held until the first torque). With the run's
    // phases, the start of the task.
    let task_start = c
        .controller_state
        .iter()
        .filter(|r| r.phase == RunPhase::Task.code())
        .map(|r| r.seq)
        .min()
        .unwrap_or(0);
    disturbed.insert(task_start);
    let mut m = TrackingMetrics::new();
    for k in task_start..end {
        let recent = disturbed
            .range(k.saturating_sub(RECOVERY_CYCLES)..=k)
            .next_back()
            .is_some();
        if let (false, Some(r)) = (recent, states.get(&k))
            && counts_for_tracking(r, end)
        {
            m.add_arrays(&r.e_x_m, &r.e_q_rad);
        }
    }
    m
}

/// The most cycles the report walks one by one, whatever the largest `seq` of a log: a real
/// log has about one record per cycle and topic (the cycles without one are the few it lost),
/// so four times its records plus a margin cover it; a hostile log's `seq` of 10^18 must not
/// make the report run for ages (the cycles beyond are not examined one by one).
fn dense_limit(c: &LogContents) -> u64 {
    let records = c.sensor.len() + c.torque_cmd.len() + c.torque.len() + c.controller_state.len();
    (records as u64).saturating_mul(4).saturating_add(100_000)
}

/// The gated torques of normal operation, by seq.
fn normal_torques(c: &LogContents) -> HashMap<u64, &crate::messages::GatedTorqueRecord> {
    c.torque
        .iter()
        .filter(|t| t.mode == "normal")
        .map(|t| (t.seq, t))
        .collect()
}

/// The cycles of a realtime log, up to the last one the gate forwarded, whose gated torque
/// came after `safety.deadline_us` or never (none in a lockstep log: no deadline).
fn late_or_missed<'a>(
    c: &'a LogContents,
    cfg: &delta_core::config::StackConfig,
) -> impl Iterator<Item = u64> + 'a {
    let lockstep = c
        .metadata
        .get(METADATA_RUN)
        .and_then(|m| m.get("clock"))
        .is_some_and(|v| v == "lockstep");
    let deadline_ns = cfg.safety.deadline_us * 1000;
    let normal = normal_torques(c);
    let end = match normal.keys().max() {
        Some(&m) if !lockstep => m.saturating_add(1).min(dense_limit(c)),
        _ => 0,
    };
    (0..end).filter(move |k| {
        normal
            .get(k)
            .is_none_or(|g| g.t_gate_recv_ns.saturating_sub(g.t_sample_ns) > deadline_ns)
    })
}

fn max_abs(v: impl Iterator<Item = [f64; 3]>) -> Option<f64> {
    v.flat_map(|t| t.into_iter())
        .map(f64::abs)
        .fold(None, |m: Option<f64>, x| {
            // A non-finite torque is the largest of all.
            Some(match m {
                None => x,
                Some(m) if x.is_nan() || m.is_nan() => f64::NAN,
                Some(m) => m.max(x),
            })
        })
}

fn diff(a: u64, b: u64) -> i64 {
    (a as i128 - b as i128).clamp(i64::MIN as i128, i64::MAX as i128) as i64
}

/// The run's configuration, from the log's metadata.
fn run_config(c: &LogContents) -> Option<delta_core::config::StackConfig> {
    c.metadata
        .get(METADATA_RUN)
        .and_then(|m| m.get("config_toml"))
        .and_then(|t| delta_core::config::StackConfig::from_toml_str(t, None).ok())
}

/// The gate's last word: the `supervisor_state` published last (its `t_ns`). Not the highest
/// seq: the final state of a phased run is published with the run's cycles as its seq, after
/// the states of the category-1 stop, whose seqs follow the plant's samples beyond them.
fn last_supervisor_state(c: &LogContents) -> Option<&crate::messages::SupervisorStateRecord> {
    c.supervisor_state.iter().max_by_key(|s| (s.t_ns, s.seq))
}

/// The late and missed cycles of a realtime log, each attributed to the stage that blew the
/// budget (`delta_rt::attribution`, the rule the gate applies online), from the logged
/// stamps: every cycle up to the last one the gate forwarded is late (its gated torque was
/// received after `safety.deadline_us`) or missed (no gated torque: attributed from the
/// cycle's sample, command and controller state, whichever were logged); the supervisor's
/// late + missed beyond those (cycles after its last forwarded command: a fault, a stop, the
/// end of the run) are [`Stage::RunEnded`]. Lockstep logs: every late or missed cycle is
/// `RunEnded` (no deadline).
pub fn late_by_stage(c: &LogContents) -> StageCounts {
    let mut counts = StageCounts::default();
    let last_sup = last_supervisor_state(c);
    let total = last_sup.map_or(0, |s| s.deadline_late_total + s.deadline_missed_total);
    let cfg = run_config(c).unwrap_or_default();
    let deadline_ns = cfg.safety.deadline_us * 1000;
    let phase_ns = cfg.realtime.phase_offset_us * 1000;
    let normal = normal_torques(c);
    let sensor: HashMap<u64, &crate::messages::SensorRecord> =
        c.sensor.iter().map(|s| (s.seq, s)).collect();
    let cmd: HashMap<u64, &crate::messages::TorqueCmdRecord> =
        c.torque_cmd.iter().map(|t| (t.seq, t)).collect();
    let state: HashMap<u64, &crate::messages::ControllerStateRecord> =
        c.controller_state.iter().map(|s| (s.seq, s)).collect();
    let t0 = c
        .sensor
        .iter()
        .map(|s| {
            s.t_sample_ns
                .saturating_sub(s.seq.saturating_mul(cfg.run.period_ns))
        })
        .min();
    for k in late_or_missed(c, &cfg) {
        let gated = normal.get(&k);
        let s = sensor.get(&k);
        let m = cmd.get(&k);
        // The planned t_k (a stale command carries an older sample's time).
        let t_sample_ns = s
            .map(|s| s.t_sample_ns)
            .or(t0.map(|t0| t0.saturating_add(k.saturating_mul(cfg.run.period_ns))))
            .or(gated.map(|g| g.t_sample_ns))
            .unwrap_or(0);
        let t_wake_ns = m.map(|m| m.t_wake_ns).or(state.get(&k).map(|st| {
            t_sample_ns
                .saturating_add(phase_ns)
                .saturating_add(st.wake_latency_ns)
        }));
        let stamps = CycleStamps {
            t_sample_ns,
            controller_phase_ns: phase_ns,
            t_sensor_publish_ns: s.map(|s| s.t_publish_ns),
            t_wake_ns,
            t_sensor_recv_ns: m.filter(|m| !m.sensor_stale).map(|m| m.t_sensor_recv_ns),
            t_cmd_publish_ns: m.map(|m| m.t_publish_ns),
            t_gate_recv_ns: gated.map(|g| g.t_gate_recv_ns),
            t_plant_recv_ns: None,
            t_applied_ns: None,
        };
        counts.add(attribute(&stamps, &Shares::DEFAULT, deadline_ns).stage);
    }
    counts.add_n(Stage::RunEnded, total.saturating_sub(counts.total()));
    counts
}

/// Builds the report of a decoded log.
pub fn build_report(file: &str, c: &LogContents) -> Report {
    let run = c.metadata.get(METADATA_RUN);
    let get = |k: &str| run.and_then(|m| m.get(k)).cloned();
    let machine = c
        .metadata
        .get(METADATA_MACHINE)
        .cloned()
        .unwrap_or_default();

    let mut topics = BTreeMap::new();
    for topic in RECORD_TOPICS.iter().chain(
        [
            crate::messages::TOPIC_TF,
            crate::messages::TOPIC_SCENE,
            crate::messages::TOPIC_LOG,
        ]
        .iter(),
    ) {
        let count = c.counts.get(*topic).copied().unwrap_or(0);
        let gaps = if CYCLIC_TOPICS.contains(topic) {
            Some(match *topic {
                crate::messages::TOPIC_SENSOR => seq_gaps(c.sensor.iter().map(|r| r.seq)),
                crate::messages::TOPIC_TORQUE_CMD => seq_gaps(c.torque_cmd.iter().map(|r| r.seq)),
                crate::messages::TOPIC_TORQUE => seq_gaps(c.torque.iter().map(|r| r.seq)),
                crate::messages::TOPIC_CONTROLLER_STATE => {
                    seq_gaps(c.controller_state.iter().map(|r| r.seq))
                }
                _ => seq_gaps(c.supervisor_state.iter().map(|r| r.seq)),
            })
        } else {
            None
        };
        let split = topic_losses(c, topic);
        topics.insert(
            (*topic).to_owned(),
            TopicStats {
                count,
                gaps,
                lost: split.map(|s| s.0),
                never_published: split.map(|s| s.1),
            },
        );
    }

    let metric_end = metric_end_cycle(c);
    let metric_samples = c
        .controller_state
        .iter()
        .filter(|r| counts_for_tracking(r, metric_end))
        .count() as u64;
    let (rmse_t_mm, rmse_j_deg) = match tracking_rmse(c) {
        Some((t, j)) => (Some(t), Some(j)),
        None => (None, None),
    };
    let undisturbed = undisturbed_tracking(c);

    let last_sup = last_supervisor_state(c);
    let deadline_late = last_sup.map_or(0, |s| s.deadline_late_total);
    let deadline_missed = last_sup.map_or(0, |s| s.deadline_missed_total);
    let clamped = c.torque.iter().filter(|t| t.clamped).count() as u64;
    let saturated_cycles = last_sup.map_or(clamped, |s| s.cycles_clamped.max(clamped));
    let fault_events: Vec<FaultEntry> = c
        .events
        .iter()
        .filter(|e| e.is_fault)
        .map(|e| FaultEntry {
            code: u32::try_from(e.reason).unwrap_or(u32::MAX),
            reason: e.reason_name.clone(),
            cycle: e.cycle,
            message: e.message.clone(),
        })
        .collect();
    let mut stack_lost = BTreeMap::new();
    if let Some(r) = c.controller_state.iter().max_by_key(|r| r.seq) {
        stack_lost.insert("sensor (at the controller)".to_owned(), r.sensor_gaps);
    }
    if let Some(s) = last_sup {
        stack_lost.insert("torque_cmd (at the supervisor)".to_owned(), s.cmd_gaps);
    }
    if let Some(s) = c.sensor.iter().max_by_key(|s| s.seq) {
        stack_lost.insert("torque (at the plant)".to_owned(), s.torque_gaps);
    }
    let lockstep = get("clock").as_deref() == Some("lockstep");

    // Timing.
    let mut wake: Vec<i64> = c
        .controller_state
        .iter()
        .map(|r| r.wake_latency_ns as i64)
        .collect();
    let mut compute: Vec<i64> = c
        .controller_state
        .iter()
        .map(|r| r.compute_ns as i64)
        .collect();
    let sensor_pub: HashMap<u64, u64> = c.sensor.iter().map(|s| (s.seq, s.t_publish_ns)).collect();
    let mut hop1: Vec<i64> = c
        .torque_cmd
        .iter()
        .filter_map(|t| sensor_pub.get(&t.seq).map(|&p| diff(t.t_sensor_recv_ns, p)))
        .collect();
    let mut hop2: Vec<i64> = c
        .torque
        .iter()
        .filter(|t| t.t_cmd_publish_ns != 0)
        .map(|t| diff(t.t_gate_recv_ns, t.t_cmd_publish_ns))
        .collect();
    let mut gate: Vec<i64> = c
        .torque
        .iter()
        .filter(|t| t.t_gate_recv_ns != 0)
        .map(|t| diff(t.t_gate_publish_ns, t.t_gate_recv_ns))
        .collect();
    // Lockstep sample times are virtual: measure from the sensor's publication instead.
    let mut e2e: Vec<i64> = c
        .torque
        .iter()
        .filter_map(|t| {
            if lockstep {
                sensor_pub
                    .get(&t.seq)
                    .map(|&p| diff(t.t_gate_publish_ns, p))
            } else {
                Some(diff(t.t_gate_publish_ns, t.t_sample_ns))
            }
        })
        .collect();

    let duration_s = match (
        c.controller_state.iter().map(|r| r.t_sample_ns).min(),
        c.controller_state.iter().map(|r| r.t_sample_ns).max(),
    ) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
        _ => 0.0,
    };

    let last_stats = c
        .recorder_stats
        .iter()
        .max_by_key(|s| (s.final_stats, s.seq));
    let per_topic = |v: fn(&crate::messages::RecorderStatsRecord) -> &Vec<u64>| {
        last_stats
            .map(|s| s.topics.iter().cloned().zip(v(s).iter().copied()).collect())
            .unwrap_or_default()
    };
    let recorder_lost = per_topic(|s| &s.lost);
    let recorder_never_published = per_topic(|s| &s.never_published);

    Report {
        file: file.to_owned(),
        complete: c.complete,
        controller: get("controller"),
        scenario: get("scenario"),
        clock: get("clock"),
        git_revision: machine.get("git_revision").cloned(),
        cycles: c.controller_state.len() as u64,
        duration_s,
        rmse_t_mm,
        rmse_j_deg,
        metric_samples,
        phases: phases(c, run_config(c).map_or(1e-3, |cfg| cfg.period_s())),
        rmse_t_undisturbed_mm: undisturbed.rmse_t_mm(),
        undisturbed_samples: undisturbed.samples(),
        max_abs_torque_nm: max_abs(c.torque.iter().map(|t| t.tau_nm)),
        max_abs_torque_cmd_nm: max_abs(c.torque_cmd.iter().map(|t| t.tau_nm)),
        saturated_cycles,
        deadline_misses: deadline_late + deadline_missed,
        cycles_late: deadline_late,
        cycles_missed: deadline_missed,
        late_by_stage: late_by_stage(c),
        stack_lost,
        faults: fault_events,
        final_state: last_sup.map(|s| s.state.clone()),
        theta_hat_final: c
            .controller_state
            .iter()
            .filter(|r| r.seq < metric_end)
            .max_by_key(|r| r.seq)
            .map(|r| r.theta_hat),
        wake_latency_us: Percentiles::from_ns(&mut wake),
        compute_us: Percentiles::from_ns(&mut compute),
        ipc_sensor_to_controller_us: Percentiles::from_ns(&mut hop1),
        ipc_controller_to_gate_us: Percentiles::from_ns(&mut hop2),
        gate_us: Percentiles::from_ns(&mut gate),
        loop_latency_us: Percentiles::from_ns(&mut e2e),
        topics,
        recorder_lost,
        recorder_never_published,
        controller_realtime: c
            .metadata
            .get(METADATA_CONTROLLER_RT)
            .cloned()
            .unwrap_or_default(),
        machine: machine
            .into_iter()
            .filter(|(k, _)| k == "kernel_release" || k == "preempt_rt" || k == "cpu_model")
            .collect(),
        index_problems: c.index_problems.clone(),
    }
}

/// The gate's torque limit of the run (from the configuration in the metadata), N m; the
/// robot's actuator limit of the defaults if the log has no configuration.
pub fn torque_limit_nm(c: &LogContents) -> f64 {
    run_config(c).map_or_else(
        || delta_core::config::SafetyConfig::default().torque_limit_nm,
        |c| c.safety.torque_limit_nm,
    )
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "n/a".into(), |x| format!("{x:.digits$}"))
}

/// The report as text for people.
pub fn render_text(r: &Report) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let na = |o: &Option<String>| o.clone().unwrap_or_else(|| "?".into());
    let _ = writeln!(
        s,
        "log            {}{}",
        r.file,
        if r.complete { "" } else { " (cut short)" }
    );
    let _ = writeln!(
        s,
        "run            {} / {} / {} clock, {} cycles, {:.3} s, git {}",
        na(&r.controller),
        na(&r.scenario),
        na(&r.clock),
        r.cycles,
        r.duration_s,
        na(&r.git_revision)
    );
    if r.index_problems.is_empty() {
        let _ = writeln!(
            s,
            "indexes        ok (chunks and statistics as Foxglove needs them)"
        );
    } else {
        let _ = writeln!(
            s,
            "indexes        {} problem(s) Foxglove would refuse the file for:",
            r.index_problems.len()
        );
        for p in &r.index_problems {
            let _ = writeln!(s, "  {p}");
        }
    }
    if !r.phases.is_empty() {
        let spans: Vec<String> = r
            .phases
            .iter()
            .map(|p| format!("{} {:.3} s", p.phase, p.s))
            .collect();
        let _ = writeln!(s, "phases         {} (tracking: task)", spans.join(", "));
    }
    let _ = writeln!(
        s,
        "tracking       RMSE_T {} mm, RMSE_J {} deg",
        opt(r.rmse_t_mm, 4),
        opt(r.rmse_j_deg, 4)
    );
    let _ = writeln!(
        s,
        "  undisturbed  RMSE_T {} mm over {} of {} cycles (none within {RECOVERY_CYCLES} \
         after the start or a late or missed one)",
        opt(r.rmse_t_undisturbed_mm, 4),
        r.undisturbed_samples,
        r.metric_samples
    );
    let _ = writeln!(
        s,
        "torque         max |applied| {} N m, max |commanded| {} N m, saturated cycles {}",
        opt(r.max_abs_torque_nm, 3),
        opt(r.max_abs_torque_cmd_nm, 3),
        r.saturated_cycles
    );
    let _ = writeln!(
        s,
        "safety         deadline misses {} (late {}, never came {}), faults {}",
        r.deadline_misses,
        r.cycles_late,
        r.cycles_missed,
        r.faults.len()
    );
    if r.late_by_stage.total() > 0 {
        let _ = writeln!(
            s,
            "late/missed by stage (the stage that blew the budget; docs/BENCHMARKS.md)"
        );
        s += &r.late_by_stage.table("  ");
        if let Some((stage, n)) = r.late_by_stage.dominant() {
            let _ = writeln!(
                s,
                "  misses come mostly from: {} ({n} of {})",
                stage.label(),
                r.late_by_stage.total()
            );
        }
    }
    for f in &r.faults {
        let _ = writeln!(
            s,
            "  fault at cycle {}: {} (code {}) {}",
            f.cycle, f.reason, f.code, f.message
        );
    }
    if let Some(state) = &r.final_state {
        let _ = writeln!(s, "final state    {state}");
    }
    let _ = writeln!(
        s,
        "timing (us)         count       p50       p99     p99.9       max"
    );
    for (name, p) in [
        ("wake latency", &r.wake_latency_us),
        ("compute", &r.compute_us),
        ("sensor->ctrl", &r.ipc_sensor_to_controller_us),
        ("ctrl->gate", &r.ipc_controller_to_gate_us),
        ("gate", &r.gate_us),
        ("loop (->torque)", &r.loop_latency_us),
    ] {
        match p {
            Some(p) => {
                let _ = writeln!(
                    s,
                    "  {name:<16}{:>9} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
                    p.samples, p.p50, p.p99, p.p999, p.max
                );
            }
            None => {
                let _ = writeln!(s, "  {name:<16}      n/a");
            }
        }
    }
    let _ = writeln!(
        s,
        "topics                      count      gaps      lost  never published"
    );
    let dash = |v: Option<u64>| v.map_or_else(|| "-".into(), |g| g.to_string());
    for (name, t) in &r.topics {
        let _ = writeln!(
            s,
            "  {name:<24}{:>9} {:>9} {:>9} {:>16}",
            t.count,
            dash(t.gaps),
            dash(t.lost),
            dash(t.never_published)
        );
    }
    if !r.stack_lost.is_empty() {
        let lost: Vec<String> = r
            .stack_lost
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        let _ = writeln!(s, "stack lost     {}", lost.join(", "));
    }
    if !r.recorder_lost.is_empty() {
        let lost: Vec<u64> = r.recorder_lost.values().copied().collect();
        let never: Vec<u64> = r.recorder_never_published.values().copied().collect();
        let _ = writeln!(
            s,
            "recorder       {}",
            crate::losses::summary_line(&lost, &never, &[])
        );
    }
    if !r.controller_realtime.is_empty() {
        let rt: Vec<String> = r
            .controller_realtime
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        let _ = writeln!(s, "controller rt  {}", rt.join(" "));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_a_hostile_log_claims_a_huge_seq_expect_the_cycle_walks_bounded() {
        // Two controller states and gated torques, at cycles 0 and 10^18: walking every cycle
        // between them took for ever (found by the fuzz target mcap_report).
        let mut c = LogContents::default();
        for seq in [0, 1_000_000_000_000_000_000] {
            c.controller_state
                .push(crate::messages::ControllerStateRecord {
                    seq,
                    phase: RunPhase::Task.code(),
                    ..Default::default()
                });
            c.torque.push(crate::messages::GatedTorqueRecord {
                seq,
                mode: "normal".into(),
                ..Default::default()
            });
        }
        let m = undisturbed_tracking(&c);
        assert_eq!(m.samples(), 0);
        let counts = late_by_stage(&c);
        assert!(counts.total() <= dense_limit(&c), "{counts:?}");
    }

    #[test]
    fn when_seq_skips_values_expect_gaps_counted() {
        assert_eq!(seq_gaps([0, 1, 2, 3]), 0);
        assert_eq!(seq_gaps([0, 1, 4, 5, 9]), 2 + 3);
        assert_eq!(seq_gaps([5, 3, 6]), 0);
        assert_eq!(seq_gaps(std::iter::empty()), 0);
    }

    #[test]
    fn when_percentiles_of_1_to_1000_expect_nearest_rank() {
        let mut v: Vec<i64> = (1..=1000).map(|x| x * 1000).collect();
        let p = Percentiles::from_ns(&mut v).unwrap();
        assert_eq!((p.p50, p.p99, p.p999, p.max), (500.0, 990.0, 999.0, 1000.0));
        assert!(Percentiles::from_ns(&mut []).is_none());
    }

    #[test]
    fn when_a_torque_is_nan_expect_max_abs_nan() {
        assert!(
            max_abs([[1.0, f64::NAN, 2.0]].into_iter())
                .unwrap()
                .is_nan()
        );
        assert_eq!(max_abs([[1.0, -5.0, 2.0]].into_iter()), Some(5.0));
    }
}
