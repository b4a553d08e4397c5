//! `recorder report`: what a run did, from its log alone, read in one pass.
//!
//! RMSE_T (mm) and RMSE_J (deg) are the paper's eq. 24-25 over every `/delta/controller_state`
//! record's `e_x_m` / `e_q_rad`; per-topic counts and `seq` gaps; deadline misses, faults,
//! the largest applied torque and the saturated cycles; timing percentiles: wake-up latency,
//! compute time, each IPC hop from the per-stage time stamps, and sensor sample to applied
//! torque.
//!
//! [`ReportBuilder`] takes the log's items as [`crate::reader::stream_run`] hands them over
//! (a file, or every file of a split run in order) and keeps what the report needs, not the
//! records: counters, histograms ([`Hist`]: percentiles within 0.1 %, the maximum exact), and
//! a window of the newest cycles for the figures that join a cycle's records across topics
//! ([`cycles`]). Its memory does not grow with the log. The tracking figures stop at the first
//! latched fault; a fault is logged shortly after its cycle, so they are settled that far
//! behind the newest cycle; in the rare log where a fault is logged later than that (or a
//! log's phases are only seen late), the log is read a second time, knowing the end
//! ([`build`]).

mod cycles;

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;

use delta_core::phases::RunPhase;
use delta_ipc::EventKind;
use delta_rt::attribution::{Stage, StageCounts};
use serde::Serialize;

pub use crate::hist::{Hist, Percentiles};
pub use cycles::{RECOVERY_CYCLES, WINDOW_CYCLES};

use crate::messages::{
    COUNTED_TOPICS, CYCLIC_TOPICS, ControllerStateRecord, EventRecord, GatedTorqueRecord,
    RECORD_TOPICS, RecorderStatsRecord, SensorRecord, SupervisorStateRecord, TOPIC_LOG,
    TOPIC_SCENE, TOPIC_TF, TorqueCmdRecord,
};
use crate::plots::PlotData;
use crate::reader::{Decoded, Item, LogContents, ReadError, ReadOptions, RunRead};
use crate::writer::{METADATA_CONTROLLER_RT, METADATA_MACHINE, METADATA_RUN};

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
    /// The log: the file, or the split run's folder.
    pub file: String,
    /// The log ended properly: every file closed (footer and end magic), none missing, cut or
    /// foreign.
    pub complete: bool,
    /// Only part of the run could be read (a split run with a missing, cut, damaged or foreign
    /// file: `problems` says which and what): the figures are those of the rest.
    pub partial: bool,
    /// What is wrong with the run's files, one line each (`file: problem`).
    pub problems: Vec<String>,
    /// The split run's files, in order (empty for a single file).
    pub files: Vec<FileSummary>,
    /// Files of the split run the disk budget deleted (`recorder.on_budget =
    /// "delete-oldest"`): the log holds the newest cycles of the run, not its start.
    pub dropped_files: u64,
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
    /// The figures of each cycle of a motion with cycles (pick-and-place; the run's
    /// configuration in the metadata gives the cycle marks), over the states the RMSE counts:
    /// the supervisor's `motion.cycles` (`delta_core::metrics::CycleMetrics`). Empty without
    /// cycles.
    pub motion_cycles: Vec<delta_core::metrics::CycleFigures>,
    /// Their medians and worst (`null` without cycles).
    pub motion_cycle_stats: Option<delta_core::metrics::CycleStats>,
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
    /// (`reader::FileRead::index_problems`; each prefixed with its file in a split run); empty
    /// when it opens the file.
    pub index_problems: Vec<String>,
}

/// One file of a split run in the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileSummary {
    /// Its name.
    pub file: String,
    /// It ended properly.
    pub complete: bool,
    /// Messages read from it.
    pub messages: u64,
    /// Earliest and latest log time, ns since the Unix epoch.
    pub log_time_span_ns: Option<(u64, u64)>,
    /// What is wrong with it, if anything.
    pub problem: Option<String>,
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

/// Missing `seq` values in a sequence meant to increase by one per message.
pub fn seq_gaps(seqs: impl IntoIterator<Item = u64>) -> u64 {
    let mut g = SeqGaps::default();
    seqs.into_iter().for_each(|s| g.observe(s));
    g.gaps
}

/// [`seq_gaps`] as the records come.
#[derive(Debug, Clone, Copy, Default)]
struct SeqGaps {
    last: Option<u64>,
    gaps: u64,
}

impl SeqGaps {
    fn observe(&mut self, s: u64) {
        if let Some(l) = self.last
            && s > l
        {
            self.gaps += s - l - 1;
        }
        self.last = Some(self.last.map_or(s, |l| l.max(s)));
    }
}

/// The largest magnitude seen (a non-finite value is the largest of all).
#[derive(Debug, Clone, Copy, Default)]
struct MaxAbs(Option<f64>);

impl MaxAbs {
    fn add(&mut self, v: &[f64; 3]) {
        for x in v.iter().map(|x| x.abs()) {
            self.0 = Some(match self.0 {
                None => x,
                Some(m) if x.is_nan() || m.is_nan() => f64::NAN,
                Some(m) => m.max(x),
            });
        }
    }
}

/// The run as its metadata describes it.
#[derive(Debug, Clone)]
struct RunFacts {
    timing: cycles::Timing,
    /// `cycles` of `delta.run` (the task's).
    cycles: Option<u64>,
    /// `phases` of `delta.run` (`None`: a log of an older build).
    phased: Option<bool>,
    period_s: f64,
    /// The cycle marks of the run's motion (pick-and-place; empty otherwise or without a
    /// configuration in the metadata).
    marks: Vec<delta_core::motion::CycleMark>,
}

impl RunFacts {
    fn of(meta: &BTreeMap<String, BTreeMap<String, String>>) -> Self {
        let run = meta.get(METADATA_RUN);
        let cfg = run_config_of(meta);
        let marks = cfg
            .as_ref()
            .and_then(|c| delta_core::motion::of_run(c).ok())
            .map(|m| m.cycles().to_vec())
            .unwrap_or_default();
        let cfg = cfg.unwrap_or_default();
        Self {
            marks,
            timing: cycles::Timing {
                lockstep: run
                    .and_then(|m| m.get("clock"))
                    .is_some_and(|v| v == "lockstep"),
                deadline_ns: cfg.safety.deadline_us * 1000,
                phase_ns: cfg.realtime.phase_offset_us * 1000,
                period_ns: cfg.run.period_ns,
            },
            cycles: run
                .and_then(|m| m.get("cycles"))
                .and_then(|v| v.parse().ok()),
            phased: run
                .and_then(|m| m.get("phases"))
                .and_then(|v| v.parse().ok()),
            period_s: cfg.period_s(),
        }
    }
}

/// The run's configuration, from the log's metadata.
fn run_config_of(
    meta: &BTreeMap<String, BTreeMap<String, String>>,
) -> Option<delta_core::config::StackConfig> {
    meta.get(METADATA_RUN)
        .and_then(|m| m.get("config_toml"))
        .and_then(|t| delta_core::config::StackConfig::from_toml_str(t, None).ok())
}

/// Takes a log's items one by one and keeps what the report needs (see the module's
/// documentation).
#[derive(Debug)]
pub struct ReportBuilder {
    /// The end of the tracking figures, when a first read found it.
    known_end: Option<u64>,
    with_plots: bool,
    meta: BTreeMap<String, BTreeMap<String, String>>,
    facts: Option<RunFacts>,
    cycles: Option<cycles::Cycles>,
    counts: BTreeMap<String, u64>,
    seq: [SeqGaps; CYCLIC_TOPICS.len()],
    losses: [crate::losses::RecordLosses; COUNTED_TOPICS.len()],
    last_sup: Option<SupervisorStateRecord>,
    clamped: u64,
    max_tau: MaxAbs,
    max_cmd: MaxAbs,
    faults: Vec<FaultEntry>,
    first_fault: Option<u64>,
    phase_starts: [Option<u64>; 6],
    /// `(seq, sensor_gaps)` of the highest controller state, `(seq, torque_gaps)` of the
    /// highest sample.
    state_gaps: Option<(u64, u64)>,
    sensor_gaps: Option<(u64, u64)>,
    last_stats: Option<RecorderStatsRecord>,
    states: u64,
    any_non_task: bool,
    max_state_seq: Option<u64>,
    t_sample_span: Option<(u64, u64)>,
    wake: Hist,
    compute: Hist,
    hop_cmd: Hist,
    gate: Hist,
    realtime_loop: Hist,
}

impl ReportBuilder {
    /// A builder (`with_plots`: gather the figures of `--plots` too).
    pub fn new(with_plots: bool) -> Self {
        Self {
            known_end: None,
            with_plots,
            meta: BTreeMap::new(),
            facts: None,
            cycles: None,
            counts: BTreeMap::new(),
            seq: Default::default(),
            losses: Default::default(),
            last_sup: None,
            clamped: 0,
            max_tau: MaxAbs::default(),
            max_cmd: MaxAbs::default(),
            faults: Vec::new(),
            first_fault: None,
            phase_starts: [None; 6],
            state_gaps: None,
            sensor_gaps: None,
            last_stats: None,
            states: 0,
            any_non_task: false,
            max_state_seq: None,
            t_sample_span: None,
            wake: Hist::default(),
            compute: Hist::default(),
            hop_cmd: Hist::default(),
            gate: Hist::default(),
            realtime_loop: Hist::default(),
        }
    }

    /// The last control cycle the tracking figures count, exclusive: the cycle of the first
    /// latched fault (what follows is the robot stopping, not tracking), else (the paper's
    /// protocol) the run's `cycles`, else no limit. With the run's phases the task phase bounds
    /// them. The supervisor's summary uses the same rule, so the report's RMSE equals the
    /// summary's whenever both saw the same controller states.
    fn end(&self) -> u64 {
        if let Some(e) = self.known_end {
            return e;
        }
        let phased = self
            .facts
            .as_ref()
            .and_then(|f| f.phased)
            .unwrap_or(self.any_non_task);
        let cycles = self
            .facts
            .as_ref()
            .and_then(|f| f.cycles)
            .filter(|_| !phased);
        match (self.first_fault, cycles) {
            (Some(f), Some(n)) => f.min(n),
            (Some(f), None) => f,
            (None, Some(n)) => n,
            (None, None) => u64::MAX,
        }
    }

    /// The cycle window, made at the first message (every metadata record of the run's
    /// start is in by then).
    fn cycles(&mut self) -> &mut cycles::Cycles {
        if self.facts.is_none() {
            self.facts = Some(RunFacts::of(&self.meta));
        }
        let timing = self.facts.as_ref().map(|f| f.timing);
        let marks = self.facts.as_ref().map_or(&[][..], |f| &f.marks[..]);
        let plots = self.with_plots.then(PlotData::default);
        self.cycles.get_or_insert_with(|| {
            cycles::Cycles::new(
                timing.unwrap_or(cycles::Timing {
                    lockstep: false,
                    deadline_ns: 0,
                    phase_ns: 0,
                    period_ns: 1_000_000,
                }),
                plots,
            )
            .with_cycles(marks)
        })
    }

    /// Takes one item of the log.
    pub fn take(&mut self, item: Item<'_>) {
        match item {
            Item::Metadata(m) => {
                self.meta
                    .entry(m.name.clone())
                    .or_default()
                    .extend(m.metadata.clone());
            }
            Item::Message(msg, decoded) => {
                *self.counts.entry(msg.channel.topic.clone()).or_default() += 1;
                self.record(decoded);
            }
            Item::Problem { .. } => {}
        }
    }

    /// Takes one record.
    pub fn record(&mut self, d: &Decoded) {
        match d {
            Decoded::Sensor(r) => self.sensor(r),
            Decoded::TorqueCmd(r) => self.torque_cmd(r),
            Decoded::Torque(r) => self.torque(r),
            Decoded::ControllerState(r) => self.controller_state(r),
            Decoded::SupervisorState(r) => self.supervisor_state(r),
            Decoded::Event(r) => self.event(r),
            Decoded::RecorderStats(r) => {
                let newer = self
                    .last_stats
                    .as_ref()
                    .is_none_or(|s| (r.final_stats, r.seq) >= (s.final_stats, s.seq));
                if newer {
                    self.last_stats = Some(r.clone());
                }
            }
            Decoded::Other => return,
        }
        let end = self.end();
        self.cycles().settle_behind(end);
    }

    fn sensor(&mut self, r: &SensorRecord) {
        self.seq[0].observe(r.seq);
        self.losses[0].observe(r.seq, (r.published > 0).then_some(r.published));
        if self.sensor_gaps.is_none_or(|(s, _)| r.seq >= s) {
            self.sensor_gaps = Some((r.seq, r.torque_gaps));
        }
        self.cycles().sensor(r);
    }

    fn torque_cmd(&mut self, r: &TorqueCmdRecord) {
        self.seq[1].observe(r.seq);
        self.losses[1].observe(r.seq, (r.published > 0).then_some(r.published));
        self.max_cmd.add(&r.tau_nm);
        self.cycles().torque_cmd(r);
    }

    fn torque(&mut self, r: &GatedTorqueRecord) {
        self.seq[2].observe(r.seq);
        self.losses[2].observe(r.seq, Some(r.gate_seq.saturating_add(1)));
        self.max_tau.add(&r.tau_nm);
        self.clamped += u64::from(r.clamped);
        if r.t_cmd_publish_ns != 0 {
            self.hop_cmd
                .record_ns(diff(r.t_gate_recv_ns, r.t_cmd_publish_ns));
        }
        if r.t_gate_recv_ns != 0 {
            self.gate
                .record_ns(diff(r.t_gate_publish_ns, r.t_gate_recv_ns));
        }
        // Lockstep sample times are virtual: the loop latency is measured from the sensor's
        // publication instead (in the cycle window).
        let lockstep = self.cycles().lockstep();
        if !lockstep {
            self.realtime_loop
                .record_ns(diff(r.t_gate_publish_ns, r.t_sample_ns));
        }
        self.cycles().torque(r);
    }

    fn controller_state(&mut self, r: &ControllerStateRecord) {
        self.seq[3].observe(r.seq);
        self.losses[3].observe(r.seq, (r.published > 0).then_some(r.published));
        self.states += 1;
        self.any_non_task |= r.phase != RunPhase::Task.code();
        self.max_state_seq = Some(self.max_state_seq.map_or(r.seq, |m| m.max(r.seq)));
        self.t_sample_span = Some(
            self.t_sample_span
                .map_or((r.t_sample_ns, r.t_sample_ns), |(a, b)| {
                    (a.min(r.t_sample_ns), b.max(r.t_sample_ns))
                }),
        );
        if self.state_gaps.is_none_or(|(s, _)| r.seq >= s) {
            self.state_gaps = Some((r.seq, r.sensor_gaps));
        }
        self.wake.record_ns(r.wake_latency_ns as i64);
        self.compute.record_ns(r.compute_ns as i64);
        self.cycles().controller_state(r);
    }

    fn supervisor_state(&mut self, r: &SupervisorStateRecord) {
        self.seq[4].observe(r.seq);
        self.losses[4].observe(r.seq, (r.published > 0).then_some(r.published));
        // The gate's last word: the state published last (its `t_ns`). Not the highest seq:
        // the final state of a phased run is published with the run's cycles as its seq,
        // after the states of the category-1 stop, whose seqs follow the plant's samples.
        if self
            .last_sup
            .as_ref()
            .is_none_or(|s| (r.t_ns, r.seq) >= (s.t_ns, s.seq))
        {
            self.last_sup = Some(r.clone());
        }
    }

    fn event(&mut self, r: &EventRecord) {
        self.losses[5].observe(r.seq, Some(r.seq.saturating_add(1)));
        if r.kind == EventKind::PhaseChanged.as_str()
            && let Some(p) = u32::try_from(r.reason).ok().and_then(RunPhase::from_code)
        {
            self.phase_starts[p.index()].get_or_insert(r.cycle);
        }
        if r.is_fault {
            self.faults.push(FaultEntry {
                code: u32::try_from(r.reason).unwrap_or(u32::MAX),
                reason: r.reason_name.clone(),
                cycle: r.cycle,
                message: r.message.clone(),
            });
            let first = self.first_fault.map_or(r.cycle, |f| f.min(r.cycle));
            self.first_fault = Some(first);
            self.cycles().fault = Some(first);
        }
    }

    /// Settles every cycle; returns the end the tracking figures need when this read could
    /// not hold them for it (read the log again with [`ReportBuilder::knowing_end`]).
    fn settle(&mut self) -> Option<u64> {
        let end = self.end();
        let c = self.cycles();
        c.settle_all(end);
        (!c.hold_for(end)).then_some(end)
    }

    /// A builder for a second read that knows the end.
    fn knowing_end(with_plots: bool, end: u64) -> Self {
        Self {
            known_end: Some(end),
            ..Self::new(with_plots)
        }
    }

    /// The report of what was taken (`file`: how the log is named in it).
    fn report(mut self, file: &str, read: Option<&RunRead>) -> (Report, Option<PlotsOut>) {
        let end = self.end();
        self.cycles().settle_all(end);
        let facts = self
            .facts
            .clone()
            .unwrap_or_else(|| RunFacts::of(&self.meta));
        let c = self
            .cycles
            .take()
            .unwrap_or_else(|| cycles::Cycles::new(facts.timing, None));
        let get = |k: &str| self.meta.get(METADATA_RUN).and_then(|m| m.get(k)).cloned();
        let machine = self.meta.get(METADATA_MACHINE).cloned().unwrap_or_default();
        let last_sup = self.last_sup.as_ref();
        let (late, missed) =
            last_sup.map_or((0, 0), |s| (s.deadline_late_total, s.deadline_missed_total));
        let mut late_by_stage: StageCounts = c.late;
        late_by_stage.add_n(
            Stage::RunEnded,
            (late + missed).saturating_sub(late_by_stage.total()),
        );
        let loop_latency = if facts.timing.lockstep {
            &c.lockstep_loop
        } else {
            &self.realtime_loop
        };
        let per_topic = |v: fn(&RecorderStatsRecord) -> &Vec<u64>| {
            self.last_stats
                .as_ref()
                .map(|s| s.topics.iter().cloned().zip(v(s).iter().copied()).collect())
                .unwrap_or_default()
        };
        let report = Report {
            file: file.to_owned(),
            complete: read.is_none_or(|r| r.complete() && !r.partial),
            partial: read.is_some_and(|r| r.partial),
            problems: read.map(RunRead::problems).unwrap_or_default(),
            dropped_files: read.map_or(0, |r| r.dropped.len() as u64),
            files: read
                .filter(|r| r.files.len() > 1 || r.partial)
                .map_or_else(Vec::new, |r| {
                    r.files
                        .iter()
                        .map(|f| FileSummary {
                            file: f.name.clone(),
                            complete: f.read.as_ref().is_some_and(|r| r.complete),
                            messages: f.read.as_ref().map_or(0, |r| r.messages),
                            log_time_span_ns: f.read.as_ref().and_then(|r| r.log_time_span_ns),
                            problem: f.problem.clone(),
                        })
                        .collect()
                }),
            controller: get("controller"),
            scenario: get("scenario"),
            clock: get("clock"),
            git_revision: machine.get("git_revision").cloned(),
            cycles: self.states,
            duration_s: self
                .t_sample_span
                .map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9),
            rmse_t_mm: c
                .tracking
                .rmse_t_mm()
                .filter(|_| c.tracking.rmse_j_deg().is_some()),
            rmse_j_deg: c
                .tracking
                .rmse_j_deg()
                .filter(|_| c.tracking.rmse_t_mm().is_some()),
            metric_samples: c.metric_samples,
            phases: self.phases(facts.period_s),
            rmse_t_undisturbed_mm: c.undisturbed.rmse_t_mm(),
            undisturbed_samples: c.undisturbed.samples(),
            motion_cycles: c.cycle_metrics.figures(),
            motion_cycle_stats: delta_core::metrics::CycleStats::of(&c.cycle_metrics.figures()),
            max_abs_torque_nm: self.max_tau.0,
            max_abs_torque_cmd_nm: self.max_cmd.0,
            saturated_cycles: last_sup.map_or(self.clamped, |s| s.cycles_clamped.max(self.clamped)),
            deadline_misses: late + missed,
            cycles_late: late,
            cycles_missed: missed,
            late_by_stage,
            stack_lost: self.stack_lost(),
            faults: self.faults.clone(),
            final_state: last_sup.map(|s| s.state.clone()),
            theta_hat_final: c.theta_final,
            wake_latency_us: self.wake.percentiles(),
            compute_us: self.compute.percentiles(),
            ipc_sensor_to_controller_us: c.hop_sensor.percentiles(),
            ipc_controller_to_gate_us: self.hop_cmd.percentiles(),
            gate_us: self.gate.percentiles(),
            loop_latency_us: loop_latency.percentiles(),
            topics: self.topics(),
            recorder_lost: per_topic(|s| &s.lost),
            recorder_never_published: per_topic(|s| &s.never_published),
            controller_realtime: self
                .meta
                .get(METADATA_CONTROLLER_RT)
                .cloned()
                .unwrap_or_default(),
            machine: machine
                .into_iter()
                .filter(|(k, _)| k == "kernel_release" || k == "preempt_rt" || k == "cpu_model")
                .collect(),
            index_problems: read.map(RunRead::index_problems).unwrap_or_default(),
        };
        let plots = c.plots.map(|data| PlotsOut {
            data,
            wake: self.wake.clone(),
            loop_latency: loop_latency.clone(),
            torque_limit_nm: torque_limit_of(&self.meta),
        });
        (report, plots)
    }

    /// The run's phases: the gate's `phase-changed` events, up to the first cycle of `done`
    /// (or the last controller state).
    fn phases(&self, period_s: f64) -> Vec<PhaseEntry> {
        let end = self.phase_starts[RunPhase::Done.index()]
            .unwrap_or_else(|| self.max_state_seq.map_or(0, |m| m + 1));
        delta_core::phases::phase_spans(&self.phase_starts, end)
            .map(|p| PhaseEntry {
                phase: p.phase.as_str(),
                start_cycle: p.start,
                cycles: p.cycles,
                s: p.cycles as f64 * period_s,
            })
            .collect()
    }

    /// Samples lost between the stack's processes (their own counters, from the highest cycle
    /// of each).
    fn stack_lost(&self) -> BTreeMap<String, u64> {
        let mut m = BTreeMap::new();
        if let Some((_, g)) = self.state_gaps {
            m.insert("sensor (at the controller)".to_owned(), g);
        }
        if let Some(s) = &self.last_sup {
            m.insert("torque_cmd (at the supervisor)".to_owned(), s.cmd_gaps);
        }
        if let Some((_, g)) = self.sensor_gaps {
            m.insert("torque (at the plant)".to_owned(), g);
        }
        m
    }

    /// Messages, gaps and losses per topic.
    fn topics(&self) -> BTreeMap<String, TopicStats> {
        RECORD_TOPICS
            .iter()
            .chain([TOPIC_TF, TOPIC_SCENE, TOPIC_LOG].iter())
            .map(|topic| {
                let gaps = CYCLIC_TOPICS
                    .iter()
                    .position(|t| t == topic)
                    .map(|i| self.seq[i].gaps);
                let split = COUNTED_TOPICS
                    .iter()
                    .position(|t| t == topic)
                    .and_then(|i| self.losses[i].split());
                let stats = TopicStats {
                    count: self.counts.get(*topic).copied().unwrap_or(0),
                    gaps,
                    lost: split.map(|s| s.0),
                    never_published: split.map(|s| s.1),
                };
                ((*topic).to_owned(), stats)
            })
            .collect()
    }
}

fn diff(a: u64, b: u64) -> i64 {
    (a as i128 - b as i128).clamp(i64::MIN as i128, i64::MAX as i128) as i64
}

/// The gate's torque limit of the run (from the configuration in the metadata), N m; the
/// robot's actuator limit of the defaults if the log has no configuration.
fn torque_limit_of(meta: &BTreeMap<String, BTreeMap<String, String>>) -> f64 {
    run_config_of(meta).map_or_else(
        || delta_core::config::SafetyConfig::default().torque_limit_nm,
        |c| c.safety.torque_limit_nm,
    )
}

/// The gate's torque limit of the run in `c`'s metadata, N m (the defaults' without one).
pub fn torque_limit_nm(c: &LogContents) -> f64 {
    torque_limit_of(&c.metadata)
}

/// What `--plots` draws, from the report's read.
#[derive(Debug)]
pub struct PlotsOut {
    /// The series.
    pub data: PlotData,
    /// The wake-up latency.
    pub wake: Hist,
    /// The loop latency.
    pub loop_latency: Hist,
    /// The gate's limit, N m.
    pub torque_limit_nm: f64,
}

/// The report of the log at `path` (a file, a split run's folder or its manifest), read in one
/// pass ([`crate::reader::stream_run`]; a second only in the rare case the module's
/// documentation describes), with the figures of `--plots` when `with_plots`. A single file
/// that is cut or damaged is an error (run `recorder recover`); a split run's problem files
/// make a `partial` report of the rest.
pub fn build(path: &Path, with_plots: bool) -> Result<(Report, Option<PlotsOut>), ReadError> {
    let file = path.display().to_string();
    let mut b = ReportBuilder::new(with_plots);
    let read = crate::reader::stream_run(path, ReadOptions::STRICT, |item| {
        b.take(item);
        ControlFlow::Continue(())
    })?;
    if let Some(end) = b.settle() {
        b = ReportBuilder::knowing_end(with_plots, end);
        crate::reader::stream_run(path, ReadOptions::STRICT, |item| {
            b.take(item);
            ControlFlow::Continue(())
        })?;
    }
    Ok(b.report(&file, Some(&read)))
}

/// The report of a log already in memory (tests, the fuzz targets).
pub fn build_report(file: &str, c: &LogContents) -> Report {
    let feed = |b: &mut ReportBuilder| {
        for (name, m) in &c.metadata {
            b.meta.insert(name.clone(), m.clone());
        }
        c.replay(|d, _| b.record(d));
        b.counts = c.counts.clone();
    };
    let mut b = ReportBuilder::new(false);
    feed(&mut b);
    if let Some(end) = b.settle() {
        b = ReportBuilder::knowing_end(false, end);
        feed(&mut b);
    }
    let (mut r, _) = b.report(file, None);
    r.complete = c.complete;
    r.index_problems = c.index_problems.clone();
    r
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
        match (r.complete, r.partial) {
            (_, true) => " (PARTIAL: some files could not be read wholly, below)",
            (false, false) => " (cut short)",
            (true, false) => "",
        }
    );
    for p in &r.problems {
        let _ = writeln!(s, "  problem      {p}");
    }
    if !r.files.is_empty() {
        let _ = writeln!(
            s,
            "files          {} (split run){}",
            r.files.len(),
            if r.dropped_files > 0 {
                format!(
                    "; the {} oldest deleted by the disk budget: the run's start is not in the log",
                    r.dropped_files
                )
            } else {
                String::new()
            }
        );
        for f in &r.files {
            let span = f
                .log_time_span_ns
                .map_or(0.0, |(a, b)| b.saturating_sub(a) as f64 * 1e-9);
            let _ = writeln!(
                s,
                "  {:<28} {:>9} messages {:>9.3} s{}",
                f.file,
                f.messages,
                span,
                if f.complete { "" } else { "  (not complete)" }
            );
        }
    }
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
    if let Some(c) = &r.motion_cycle_stats {
        s += &c.to_text();
    }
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
            c.controller_state.push(ControllerStateRecord {
                seq,
                phase: RunPhase::Task.code(),
                ..Default::default()
            });
            c.order.push((3, c.controller_state.len() as u32 - 1, 0));
            c.torque.push(GatedTorqueRecord {
                seq,
                mode: "normal".into(),
                ..Default::default()
            });
            c.order.push((2, c.torque.len() as u32 - 1, 0));
        }
        let r = build_report("hostile", &c);
        assert_eq!(r.undisturbed_samples, 0);
        assert!(
            r.late_by_stage.total() <= 4 * 4 + 100_000,
            "{:?}",
            r.late_by_stage
        );
    }

    #[test]
    fn when_seq_skips_values_expect_gaps_counted() {
        assert_eq!(seq_gaps([0, 1, 2, 3]), 0);
        assert_eq!(seq_gaps([0, 1, 4, 5, 9]), 2 + 3);
        assert_eq!(seq_gaps([5, 3, 6]), 0);
        assert_eq!(seq_gaps(std::iter::empty()), 0);
    }

    #[test]
    fn when_a_torque_is_nan_expect_max_abs_nan() {
        let mut sut = MaxAbs::default();
        sut.add(&[1.0, f64::NAN, 2.0]);
        assert!(sut.0.unwrap().is_nan());
        let mut sut = MaxAbs::default();
        sut.add(&[1.0, -5.0, 2.0]);
        assert_eq!(sut.0, Some(5.0));
    }
}
