//! `supervisor replay LOG`: runs a recorded run's sensor samples through the controller again.
//!
//! The controller is rebuilt from the log's own configuration (the `delta.run` metadata's
//! `config_toml`: law, gains, velocity estimate, initial estimate, period) and fed the samples
//! it answered, cycle by cycle as it answered them (the `/delta/controller_state` records:
//! their sample, and whether the cycle was stale, so the stale and missed cycles of a realtime
//! run are replayed as they happened). Each command is compared with the recorded
//! `/delta/torque_cmd` bit for bit: with the same build and configuration every command is
//! identical, which proves the controller deterministic on real runs.
//!
//! With `--controller` or `--config` (a TOML overlay on the log's configuration) it is an
//! open-loop what-if: the same measured angles, another controller. It shows what the other
//! controller would have *commanded*, not how the robot would have moved (the robot would have
//! moved differently, and so would the measurements). `--record OUT` writes the recorded and
//! the replayed commands and estimates side by side (`/replay/torque_cmd`,
//! `/replay/theta_hat`), for `foxglove/delta-rt-replay-layout.json`.
//!
//! Two paths answer the samples, with one comparison ([`compare`], over the [`Plan`] of the
//! log's cycles): in this process ([`replay_log`], pure: a log's contents in, a report out;
//! `ControllerCore::step`, which the controller's cycle calls), or, with
//! `--through-processes`, the real `controller` process in lockstep over iceoryx2
//! (`replay_processes`). In both, a stale cycle of the log is compared as the hold of
//! the controller's last answer, and the decisions of the recorded run's timing (which cycles
//! stepped, were stale, were skipped) come from the log.
//!
//! The log is read in one pass ([`recorder::reader::stream_run`]: one file, or every file of a
//! split run in order, so a replay is bit-exact across the files' boundaries), with memory
//! that does not grow with it: a cycle's command, state and sample are gathered in a window of
//! the newest cycles and compared once the log has moved [`WINDOW_CYCLES`] past it
//! ([`Replayer`]); `--record` writes each compared cycle as it goes. A split run with a
//! missing, cut or foreign file is replayed up to it, `partial` (the controller's state after a
//! gap would not be the recorded one's).

use std::collections::{BTreeMap, VecDeque};
use std::ops::ControlFlow;
use std::path::Path;

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::control::ControllerCore;
use recorder::messages::{
    ControllerStateRecord, SensorRecord, TOPIC_CONTROLLER_STATE, TOPIC_SENSOR, TorqueCmdRecord,
};
use recorder::reader::{Decoded, Item, ReadOptions, RunRead};
use serde::Serialize;

/// What was wrong with the log or the request (bad input: exit 2).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplayError {
    /// The log cannot be read.
    #[error("{0}")]
    Read(String),
    /// The log has no `delta.run` metadata with the configuration.
    #[error(
        "{0}: no configuration in the log (metadata delta.run.config_toml): it cannot be replayed"
    )]
    NoConfig(String),
    /// The log's configuration, or the overlay, does not parse or validate.
    #[error("configuration: {0}")]
    Config(String),
    /// The log was written by a build with other IPC payload types.
    #[error(
        "{path} was written with the payload types {logged}; this build has {ours}: replay it \
         with the build that wrote it"
    )]
    OtherPayloads {
        /// The log.
        path: String,
        /// Its payload types.
        logged: String,
        /// This build's.
        ours: String,
    },
    /// A topic the replay needs is missing or empty.
    #[error("{path}: no {topic} messages: nothing to replay")]
    MissingTopic {
        /// The log.
        path: String,
        /// The topic.
        topic: &'static str,
    },
    /// The controller cannot be built from the configuration.
    #[error("the controller cannot be built: {0}")]
    Controller(String),
    /// The output could not be written.
    #[error("cannot write {path}: {reason}")]
    Output {
        /// The output path.
        path: String,
        /// Why.
        reason: String,
    },
}

/// The first command that differs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Mismatch {
    /// Control cycle.
    pub cycle: u64,
    /// Recorded command, N m.
    pub recorded_nm: [f64; 3],
    /// Replayed command, N m.
    pub replayed_nm: [f64; 3],
}

/// One replayed cycle, recorded beside replayed (the `/replay/torque_cmd` record).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReplayedCycle {
    /// Control cycle.
    pub seq: u64,
    /// Sampling time of the answered sample, ns (the log's clock).
    pub t_sample_ns: u64,
    /// The cycle had no new sample (the command was held).
    pub sensor_stale: bool,
    /// Recorded command, N m.
    pub recorded_nm: [f64; 3],
    /// Replayed command, N m.
    pub replayed_nm: [f64; 3],
    /// Replayed minus recorded, N m.
    pub diff_nm: [f64; 3],
    /// Sliding variable of the replayed step, rad/s.
    pub s_radps: [f64; 3],
    /// Recorded estimate `[I_arm, m_tp, m_req]`.
    pub recorded_theta_hat: [f64; 3],
    /// Replayed estimate.
    pub replayed_theta_hat: [f64; 3],
}

/// Who answered the replayed samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReplayPath {
    /// The controller's step (`ControllerCore::step`) in this process.
    InProcess,
    /// The `controller` process, in lockstep, over iceoryx2 (`replay_processes`).
    ThroughProcesses,
}

impl ReplayPath {
    /// The name in the report (`in-process`, `through-processes`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::InProcess => "in-process",
            Self::ThroughProcesses => "through-processes",
        }
    }
}

/// The result of a replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    /// The log.
    pub log: String,
    /// The controller replayed.
    pub controller: String,
    /// Who answered the samples: `in-process` or `through-processes`.
    pub path: ReplayPath,
    /// Open-loop what-if (another controller or configuration than the log's).
    pub what_if: bool,
    /// Cycles whose recorded command was compared.
    pub cycles_compared: u64,
    /// Of those, bit-identical.
    pub identical: u64,
    /// The first cycle that differs.
    pub first_mismatch: Option<Mismatch>,
    /// RMS of replayed minus recorded, per joint, N m.
    pub rms_diff_nm: [f64; 3],
    /// Compared cycles in which the recorded controller stepped its law on a new sample: each
    /// of these samples was given to the replayed controller and answered by it.
    pub cycles_stepped: u64,
    /// Compared cycles that were stale in the log (no new sample: the recorded controller held
    /// its last command): the replay holds the replayed controller's last answer (zero before
    /// the first) and compares that. In both paths the hold is the replay's, not asked of the
    /// controller again.
    pub cycles_held: u64,
    /// Cycles between the first and the last with neither a command nor a state in the log:
    /// cycles the controller skipped (a late wake-up), or whose records the recorder lost from
    /// both topics (then the replay after them may differ for that reason alone).
    pub cycles_without_record: u64,
    /// Only part of the run could be replayed (a cut log, or a cycle whose sample is missing).
    pub partial: bool,
    /// Why, when `partial`.
    pub partial_reason: Option<String>,
    /// The controller process of a through-processes replay (`null` in-process).
    pub controller_process: Option<ProcessRun>,
}

/// Metadata records by name, as the log's start has them.
pub type Metadata = BTreeMap<String, BTreeMap<String, String>>;

/// What the controller answered at one cycle, as the log has it.
#[derive(Debug, Clone, Copy)]
pub struct CycleIn {
    t_sample_ns: u64,
    stale: bool,
    /// From the controller state (else the sample's own angles).
    q_meas_rad: Option<[f64; 3]>,
    recorded_nm: [f64; 3],
    recorded_theta_hat: Option<[f64; 3]>,
    /// The supervisor had asked for the park when the controller stepped this cycle (the
    /// run's phases).
    park_requested: bool,
    /// The log time of its record, ns since the Unix epoch (the `--record` output's time).
    log_time_ns: u64,
}

/// Bit-identical, NaN equal to NaN (a NaN is logged as `null`, read back as NaN).
fn same_bits(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// Merges the TOML `overlay` into `base` (tables recursively, other values replaced).
fn merge_toml(base: &mut toml::Value, overlay: toml::Value) {
    match (base, overlay) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge_toml(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// The run's configuration from the log's metadata, with `overlay_toml` on top.
pub fn config_of(
    path: &str,
    meta: &Metadata,
    overlay_toml: Option<&str>,
) -> Result<StackConfig, ReplayError> {
    let text = meta
        .get(recorder::writer::METADATA_RUN)
        .and_then(|m| m.get("config_toml"))
        .ok_or_else(|| ReplayError::NoConfig(path.into()))?;
    let Some(overlay) = overlay_toml else {
        return StackConfig::from_toml_str(text, Some("the log's configuration"))
            .map_err(|e| ReplayError::Config(e.to_string()));
    };
    let mut base: toml::Value =
        toml::from_str(text).map_err(|e| ReplayError::Config(format!("the log's: {e}")))?;
    let over: toml::Value =
        toml::from_str(overlay).map_err(|e| ReplayError::Config(format!("--config: {e}")))?;
    merge_toml(&mut base, over);
    let merged = toml::to_string(&base).map_err(|e| ReplayError::Config(e.to_string()))?;
    StackConfig::from_toml_str(&merged, Some("the log's configuration with --config"))
        .map_err(|e| ReplayError::Config(e.to_string()))
}

/// Refuses a log of other payload types; a log that does not name them (older builds) is
/// accepted.
fn check_payloads(path: &str, meta: &Metadata) -> Result<(), ReplayError> {
    let ours = recorder::convert::payload_types();
    match meta
        .get(recorder::writer::METADATA_RUN)
        .and_then(|m| m.get("payload_types"))
    {
        Some(logged) if *logged != ours => Err(ReplayError::OtherPayloads {
            path: path.into(),
            logged: logged.clone(),
            ours,
        }),
        _ => Ok(()),
    }
}

/// What a controller answered to one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answer {
    /// Commanded torque, N m (zero after a law error).
    pub tau_nm: [f64; 3],
    /// The law failed (the torque is zero, and the law's state is unchanged).
    pub law_error: bool,
    /// Sliding variable s of the step, rad/s (unused after a law error).
    pub s_radps: [f64; 3],
    /// Estimate `[I_arm, m_tp, m_req]` after the step (unused after a law error).
    pub theta_hat: [f64; 3],
}

/// The controller under replay: answers, in order, the samples the recorded controller stepped
/// its law on.
pub trait Answerer {
    /// Why it could not answer (a failure at run time, not bad input).
    type Error;
    /// Answers `sample`. `q_meas_rad` is what the recorded controller's state says it measured
    /// (the sample's own angles when the state was not recorded); `park_requested`: the
    /// supervisor had asked the recorded controller to park when it stepped this cycle.
    fn answer(
        &mut self,
        sample: &SensorRecord,
        q_meas_rad: [f64; 3],
        park_requested: bool,
    ) -> Result<Answer, Self::Error>;
}

/// The controller's step in this process: `ControllerCore::step_with(seq, q, park)`, as the
/// controller's cycle calls it.
#[derive(Debug)]
pub struct InProcess(ControllerCore);

impl InProcess {
    /// The controller of `cfg` (`run.controller`).
    pub fn new(cfg: &StackConfig) -> Result<Self, ReplayError> {
        ControllerCore::new(cfg)
            .map(Self)
            .map_err(|e| ReplayError::Controller(e.to_string()))
    }
}

impl Answerer for InProcess {
    type Error = std::convert::Infallible;

    fn answer(
        &mut self,
        sample: &SensorRecord,
        q_meas_rad: [f64; 3],
        park_requested: bool,
    ) -> Result<Answer, Self::Error> {
        let q = Vector3::from(q_meas_rad);
        Ok(match self.0.step_with(sample.seq, &q, park_requested) {
            Ok(step) => Answer {
                tau_nm: step.tau_cmd_nm.into(),
                law_error: false,
                s_radps: step.s.into(),
                theta_hat: step.theta_hat.into(),
            },
            // A law error publishes zero torque (and the law's state is unchanged).
            Err(_) => Answer {
                tau_nm: [0.0; 3],
                law_error: true,
                s_radps: [0.0; 3],
                theta_hat: [0.0; 3],
            },
        })
    }
}

/// An empty report of replaying `path` with the controller of `cfg` (filled by a
/// [`Replayer`]).
pub fn empty_report(path: &str, cfg: &StackConfig, what_if: bool, by: ReplayPath) -> ReplayReport {
    ReplayReport {
        log: path.into(),
        controller: cfg.run.controller.as_str().into(),
        path: by,
        what_if,
        cycles_compared: 0,
        identical: 0,
        first_mismatch: None,
        rms_diff_nm: [0.0; 3],
        cycles_stepped: 0,
        cycles_held: 0,
        cycles_without_record: 0,
        partial: false,
        partial_reason: None,
        controller_process: None,
    }
}

/// Cycles a record may lag the newest cycle of the log and still be joined with its cycle's
/// (a topic lags the others by at most its subscriber buffer, 2 s at 1 kHz).
pub const WINDOW_CYCLES: u64 = 8192;

/// A cycle's records, as they come.
#[derive(Debug, Clone, Copy, Default)]
struct Gathered {
    /// The last command of the cycle.
    cmd: Option<CycleIn>,
    /// The first state of the cycle (its own command, for a cycle whose command is lost).
    state_first: Option<CycleIn>,
    /// The last state's measured angles and estimate.
    state_last: Option<([f64; 3], [f64; 3])>,
    /// Some state of the cycle had the park requested.
    state_park: bool,
}

impl Gathered {
    /// What the controller answered, the command's account completed by the state's (as the
    /// whole-log replay merged them).
    fn cycle_in(&self) -> Option<CycleIn> {
        let mut c = self.cmd.or(self.state_first)?;
        if let Some((q, theta)) = self.state_last {
            c.q_meas_rad = Some(q);
            c.recorded_theta_hat = Some(theta);
            c.park_requested |= self.state_park;
        }
        Some(c)
    }
}

/// Why a replay did not give a report.
#[derive(Debug)]
pub enum ReplayFailure<E> {
    /// The log or the request.
    Input(ReplayError),
    /// The controller could not answer.
    Answer(E),
}

impl<E> From<ReplayError> for ReplayFailure<E> {
    fn from(e: ReplayError) -> Self {
        Self::Input(e)
    }
}

/// Replays a log as it is read: gathers each cycle's records, and once the log has moved
/// [`WINDOW_CYCLES`] past a cycle, gives its sample to the controller (a cycle that stepped)
/// or holds the controller's last answer (a stale one, as the recorded controller held its
/// last step: zero before the first), and compares the result with the log's command, bit for
/// bit.
pub struct Replayer<'a, A: Answerer> {
    report: ReplayReport,
    controller: &'a mut A,
    out: Option<&'a mut ReplayOut>,
    window: BTreeMap<u64, Gathered>,
    /// The samples of the window's cycles by their time of validity, and their order.
    samples: BTreeMap<u64, SensorRecord>,
    sample_order: VecDeque<(u64, u64)>,
    front: Option<u64>,
    held_nm: [f64; 3],
    held_theta: [f64; 3],
    sum_sq: [f64; 3],
    prev_seq: Option<u64>,
    states: u64,
    sensors: u64,
    /// The replay ended early (a sample missing, a gap in a split run): later cycles are not
    /// compared.
    stopped: bool,
    failure: Option<ReplayFailure<A::Error>>,
}

impl<A: Answerer> std::fmt::Debug for Replayer<'_, A> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Replayer")
            .field("report", &self.report)
            .finish_non_exhaustive()
    }
}

impl<'a, A: Answerer> Replayer<'a, A> {
    /// A replay into `report` (from [`empty_report`]) with `controller`, writing each
    /// compared cycle to `out` if given.
    pub fn new(
        report: ReplayReport,
        controller: &'a mut A,
        out: Option<&'a mut ReplayOut>,
    ) -> Self {
        Self {
            report,
            controller,
            out,
            window: BTreeMap::new(),
            samples: BTreeMap::new(),
            sample_order: VecDeque::new(),
            front: None,
            held_nm: [0.0; 3],
            held_theta: [0.0; 3],
            sum_sq: [0.0; 3],
            prev_seq: None,
            states: 0,
            sensors: 0,
            stopped: false,
            failure: None,
        }
    }

    /// Takes one item of the log; `Break` once nothing more is needed (or on a failure).
    pub fn take(&mut self, item: Item<'_>) -> ControlFlow<()> {
        match item {
            Item::Metadata(_) => {}
            Item::Message(msg, decoded) => self.record(decoded, msg.log_time),
            Item::Problem { file, problem } => {
                // The controller's state after a gap would not be the recorded one's.
                self.settle_all();
                self.stop(format!(
                    "{file}: {problem}; replayed up to there (after a gap the controller's state \
                     would not be the recorded one's)"
                ));
            }
        }
        if self.stopped || self.failure.is_some() {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }

    /// Takes one record logged at `log_time_ns`.
    pub fn record(&mut self, d: &Decoded, log_time_ns: u64) {
        let seq = match d {
            Decoded::Sensor(s) => {
                self.sensors += 1;
                self.samples.insert(s.t_sample_ns, *s);
                self.sample_order.push_back((s.seq, s.t_sample_ns));
                s.seq
            }
            Decoded::TorqueCmd(t) => {
                self.gathered(t.seq).cmd = Some(cmd_in(t, log_time_ns));
                t.seq
            }
            Decoded::ControllerState(st) => {
                self.states += 1;
                let g = self.gathered(st.seq);
                g.state_first.get_or_insert(state_in(st, log_time_ns));
                g.state_last = Some((st.q_meas_rad, st.theta_hat));
                g.state_park |= st.park_requested;
                st.seq
            }
            _ => return,
        };
        self.front = Some(self.front.map_or(seq, |f| f.max(seq)));
        self.settle_behind();
    }

    fn gathered(&mut self, seq: u64) -> &mut Gathered {
        self.window.entry(seq).or_default()
    }

    /// Compares the cycles the log has moved [`WINDOW_CYCLES`] past.
    fn settle_behind(&mut self) {
        let Some(front) = self.front else { return };
        while let Some((&k, _)) = self.window.first_key_value() {
            if front.saturating_sub(k) < WINDOW_CYCLES || self.stopped {
                break;
            }
            self.settle_first();
        }
        // Samples older than the window are no cycle's any more.
        while let Some(&(seq, t)) = self.sample_order.front() {
            if front.saturating_sub(seq) < 2 * WINDOW_CYCLES {
                break;
            }
            self.sample_order.pop_front();
            self.samples.remove(&t);
        }
    }

    fn settle_all(&mut self) {
        while !self.window.is_empty() && !self.stopped && self.failure.is_none() {
            self.settle_first();
        }
    }

    fn stop(&mut self, why: String) {
        if self.stopped {
            return;
        }
        self.stopped = true;
        self.report.partial = true;
        self.report.partial_reason = Some(match self.report.partial_reason.take() {
            Some(first) => format!("{first}; {why}"),
            None => why,
        });
    }

    /// Compares the first cycle of the window.
    fn settle_first(&mut self) {
        let Some((seq, g)) = self.window.pop_first() else {
            return;
        };
        let Some(cyc) = g.cycle_in() else { return };
        if let Some(p) = self.prev_seq {
            self.report.cycles_without_record += seq - p - 1;
        }
        self.prev_seq = Some(seq);
        let mut s_radps = [0.0; 3];
        let replayed_nm = if cyc.stale {
            // No new measurement: the controller held its last command.
            self.report.cycles_held += 1;
            self.held_nm
        } else {
            let Some(sample) = self.samples.get(&cyc.t_sample_ns).copied() else {
                self.stop(format!(
                    "cycle {seq}: its sample (t_sample_ns {}) is not in the log; replayed up to \
                     there",
                    cyc.t_sample_ns
                ));
                return;
            };
            let answer = match self.controller.answer(
                &sample,
                cyc.q_meas_rad.unwrap_or(sample.q_rad),
                cyc.park_requested,
            ) {
                Ok(a) => a,
                Err(e) => {
                    self.failure = Some(ReplayFailure::Answer(e));
                    self.stopped = true;
                    return;
                }
            };
            self.report.cycles_stepped += 1;
            if !answer.law_error {
                self.held_nm = answer.tau_nm;
                self.held_theta = answer.theta_hat;
                s_radps = answer.s_radps;
            }
            answer.tau_nm
        };
        let recorded_nm = cyc.recorded_nm;
        let diff_nm: [f64; 3] = std::array::from_fn(|j| replayed_nm[j] - recorded_nm[j]);
        self.report.cycles_compared += 1;
        if (0..3).all(|j| same_bits(recorded_nm[j], replayed_nm[j])) {
            self.report.identical += 1;
        } else if self.report.first_mismatch.is_none() {
            self.report.first_mismatch = Some(Mismatch {
                cycle: seq,
                recorded_nm,
                replayed_nm,
            });
        }
        for (sum, d) in self.sum_sq.iter_mut().zip(diff_nm) {
            if d.is_finite() {
                *sum += d * d;
            }
        }
        if let Some(out) = self.out.as_deref_mut() {
            let c = ReplayedCycle {
                seq,
                t_sample_ns: cyc.t_sample_ns,
                sensor_stale: cyc.stale,
                recorded_nm,
                replayed_nm,
                diff_nm,
                s_radps,
                recorded_theta_hat: cyc.recorded_theta_hat.unwrap_or([f64::NAN; 3]),
                replayed_theta_hat: self.held_theta,
            };
            if let Err(e) = out.write(&c, cyc.log_time_ns) {
                self.failure = Some(ReplayFailure::Input(e));
                self.stopped = true;
            }
        }
    }

    /// The report, once the log is read (`read`: what the read found, for `partial`).
    pub fn finish(mut self, read: &RunRead) -> Result<ReplayReport, ReplayFailure<A::Error>> {
        self.settle_all();
        if let Some(f) = self.failure.take() {
            return Err(f);
        }
        let path = self.report.log.clone();
        if self.states == 0 && !self.report.partial {
            return Err(ReplayError::MissingTopic {
                path,
                topic: TOPIC_CONTROLLER_STATE,
            }
            .into());
        }
        if self.sensors == 0 && !self.report.partial {
            return Err(ReplayError::MissingTopic {
                path,
                topic: TOPIC_SENSOR,
            }
            .into());
        }
        if let Some(why) = read
            .files
            .iter()
            .find_map(|f| f.read.as_ref().and_then(|r| r.stopped_early.clone()))
            .filter(|_| read.files.len() == 1)
        {
            let first = format!("the log was cut short ({why}): its complete chunks are replayed");
            self.report.partial = true;
            self.report.partial_reason = Some(match self.report.partial_reason.take() {
                Some(later) => format!("{first}; {later}"),
                None => first,
            });
        }
        let n = self.report.cycles_compared.max(1) as f64;
        self.report.rms_diff_nm = self.sum_sq.map(|s| (s / n).sqrt());
        Ok(self.report)
    }
}

fn cmd_in(t: &TorqueCmdRecord, log_time_ns: u64) -> CycleIn {
    CycleIn {
        t_sample_ns: t.t_sample_ns,
        stale: t.sensor_stale,
        q_meas_rad: None,
        recorded_nm: t.tau_nm,
        recorded_theta_hat: None,
        park_requested: t.park_requested,
        log_time_ns,
    }
}

fn state_in(st: &ControllerStateRecord, log_time_ns: u64) -> CycleIn {
    CycleIn {
        t_sample_ns: st.t_sample_ns,
        stale: st.sensor_stale,
        q_meas_rad: None,
        recorded_nm: st.tau_cmd_nm,
        recorded_theta_hat: None,
        park_requested: st.park_requested,
        log_time_ns,
    }
}

/// The JSON schema of `/replay/torque_cmd` (every object has `properties`, as Foxglove needs).
fn cycle_schema() -> serde_json::Value {
    let vec3 = |d: &str| {
        serde_json::json!({"type": "array", "items": {"type": "number"}, "minItems": 3,
                           "maxItems": 3, "description": d})
    };
    serde_json::json!({
        "title": "delta.ReplayedCycle",
        "description": "A recorded command beside the replayed one",
        "type": "object",
        "properties": {
            "seq": {"type": "integer", "description": "Control cycle"},
            "t_sample_ns": {"type": "integer", "description": "Sampling time, ns"},
            "sensor_stale": {"type": "boolean", "description": "No new sample: command held"},
            "recorded_nm": vec3("Recorded command, N m"),
            "replayed_nm": vec3("Replayed command, N m"),
            "diff_nm": vec3("Replayed minus recorded, N m"),
            "s_radps": vec3("Sliding variable of the replayed step, rad/s"),
            "recorded_theta_hat": vec3("Recorded estimate [I_arm, m_tp, m_req]"),
            "replayed_theta_hat": vec3("Replayed estimate [I_arm, m_tp, m_req]"),
        }
    })
}

/// Topic of the side-by-side records.
pub const TOPIC_REPLAY: &str = "/replay/torque_cmd";

/// The side-by-side MCAP of `--record`, written as the cycles are compared: one chunk per
/// 1 MiB of messages, every chunk with messages (see `recorder::writer`), each cycle at the log
/// time of its recorded command.
pub struct ReplayOut {
    path: String,
    w: mcap::Writer<std::io::BufWriter<std::fs::File>>,
    channel: u16,
    bytes: usize,
}

impl std::fmt::Debug for ReplayOut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplayOut")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl ReplayOut {
    fn err(&self, e: &dyn std::fmt::Display) -> ReplayError {
        ReplayError::Output {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// Starts the output at `out`.
    pub fn create(
        out: &Path,
        source: &str,
        cfg: &StackConfig,
        what_if: bool,
        by: ReplayPath,
    ) -> Result<Self, ReplayError> {
        let path = out.display().to_string();
        let err = |e: &dyn std::fmt::Display| ReplayError::Output {
            path: path.clone(),
            reason: e.to_string(),
        };
        let file = std::fs::File::create(out).map_err(|e| err(&e))?;
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(None)
            .create(std::io::BufWriter::new(file))
            .map_err(|e| err(&e))?;
        let mut meta = BTreeMap::new();
        meta.insert("source".to_owned(), source.to_owned());
        meta.insert(
            "controller".to_owned(),
            cfg.run.controller.as_str().to_owned(),
        );
        meta.insert("what_if".to_owned(), what_if.to_string());
        meta.insert("path".to_owned(), by.as_str().to_owned());
        meta.insert("config_toml".to_owned(), cfg.to_toml_string());
        w.write_metadata(&mcap::records::Metadata {
            name: "delta.replay".into(),
            metadata: meta,
        })
        .map_err(|e| err(&e))?;
        let schema = serde_json::to_vec(&cycle_schema()).map_err(|e| err(&e))?;
        let sid = w
            .add_schema("delta.ReplayedCycle", "jsonschema", &schema)
            .map_err(|e| err(&e))?;
        let channel = w
            .add_channel(sid, TOPIC_REPLAY, "json", &BTreeMap::new())
            .map_err(|e| err(&e))?;
        Ok(Self {
            path,
            w,
            channel,
            bytes: 0,
        })
    }

    fn write(&mut self, c: &ReplayedCycle, log_time_ns: u64) -> Result<(), ReplayError> {
        let data = serde_json::to_vec(c).map_err(|e| self.err(&e))?;
        let header = mcap::records::MessageHeader {
            channel_id: self.channel,
            sequence: c.seq as u32,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        let written = self.w.write_to_known_channel(&header, &data);
        written.map_err(|e| self.err(&e))?;
        self.bytes += data.len();
        if self.bytes >= 1 << 20 {
            let flushed = self.w.flush();
            flushed.map_err(|e| self.err(&e))?;
            self.bytes = 0;
        }
        Ok(())
    }

    /// Finishes the file.
    pub fn finish(mut self) -> Result<(), ReplayError> {
        let done = self.w.finish();
        done.map(drop).map_err(|e| self.err(&e))
    }
}

/// Where a replay reads its log: a path (a file, a split run's folder or manifest), or bytes
/// in memory (the fuzz target).
#[derive(Debug, Clone, Copy)]
pub enum LogSource<'a> {
    /// On disk.
    Path(&'a Path),
    /// In memory, named.
    Bytes(&'a str, &'a [u8]),
}

impl LogSource<'_> {
    fn name(&self) -> String {
        match self {
            Self::Path(p) => p.display().to_string(),
            Self::Bytes(name, _) => (*name).to_owned(),
        }
    }

    /// Reads the log in one pass (a complete single file strictly: damage is an error; a cut
    /// one as far as it goes).
    fn stream(
        &self,
        visit: impl FnMut(Item<'_>) -> ControlFlow<()>,
    ) -> Result<RunRead, ReplayError> {
        let read_err = |e: recorder::reader::ReadError| ReplayError::Read(e.to_string());
        let one = |name: String, r: recorder::reader::FileRead| RunRead {
            partial: r.stopped_early.is_some(),
            visitor_stopped: r.visitor_stopped,
            files: vec![recorder::reader::RunFileRead {
                name,
                read: Some(r),
                problem: None,
            }],
            left_out: Vec::new(),
            dropped: Vec::new(),
        };
        match self {
            Self::Path(p) => {
                let opts = if p.is_file() && recorder::reader::file_ends_properly(p) {
                    ReadOptions::STRICT
                } else {
                    ReadOptions::LENIENT
                };
                recorder::reader::stream_run(p, opts, visit).map_err(read_err)
            }
            Self::Bytes(name, bytes) => {
                let opts = if recorder::reader::ends_properly(bytes) {
                    ReadOptions::STRICT
                } else {
                    ReadOptions::LENIENT
                };
                recorder::reader::stream_file(name, std::io::Cursor::new(*bytes), opts, visit)
                    .map(|r| one((*name).to_owned(), r))
                    .map_err(read_err)
            }
        }
    }

    /// The metadata at the log's start (read up to its first message).
    fn start_metadata(&self) -> Result<Metadata, ReplayError> {
        let mut meta = Metadata::new();
        self.stream(|item| match item {
            Item::Metadata(m) => {
                meta.entry(m.name.clone())
                    .or_default()
                    .extend(m.metadata.clone());
                ControlFlow::Continue(())
            }
            Item::Message(..) | Item::Problem { .. } => ControlFlow::Break(()),
        })?;
        Ok(meta)
    }

    /// Refuses a log without the topics a replay needs, when its files' summaries say so
    /// (before anything is started; a cut file is checked at its end).
    fn check_topics(&self) -> Result<(), ReplayError> {
        let Self::Path(p) = self else { return Ok(()) };
        let Ok(run) = recorder::manifest::RunFiles::locate(p) else {
            return Ok(());
        };
        let mut counts: BTreeMap<String, u64> = BTreeMap::new();
        for f in &run.files {
            let Some(c) = recorder::reader::summary_counts(&f.path) else {
                return Ok(());
            };
            for (t, n) in c {
                *counts.entry(t).or_default() += n;
            }
        }
        for topic in [TOPIC_CONTROLLER_STATE, TOPIC_SENSOR] {
            if counts.get(topic).copied().unwrap_or(0) == 0 {
                return Err(ReplayError::MissingTopic {
                    path: self.name(),
                    topic,
                });
            }
        }
        Ok(())
    }
}

/// Replays `src` with `controller` into `report`, writing `out` if given: one pass over the
/// log.
pub fn replay_with<A: Answerer>(
    src: LogSource<'_>,
    report: ReplayReport,
    controller: &mut A,
    out: Option<&mut ReplayOut>,
) -> Result<ReplayReport, ReplayFailure<A::Error>> {
    let mut r = Replayer::new(report, controller, out);
    let read = src.stream(|item| r.take(item))?;
    r.finish(&read)
}

/// The log's configuration (with `overlay`) and the checks that come before any replay: the
/// payload types, the topics it needs, the law it builds.
pub(crate) fn prepare(
    src: LogSource<'_>,
    overlay: Option<&str>,
) -> Result<(Metadata, StackConfig), ReplayError> {
    let path = src.name();
    let meta = src.start_metadata()?;
    check_payloads(&path, &meta)?;
    let cfg = config_of(&path, &meta, overlay)?;
    src.check_topics()?;
    Ok((meta, cfg))
}

/// `supervisor replay` of the log `bytes` in this process, from its reading to its report
/// (no `--controller`, no `--config`): what the `mcap_replay` fuzz target runs.
pub fn replay_bytes(path: &str, bytes: &[u8]) -> Result<ReplayReport, ReplayError> {
    let src = LogSource::Bytes(path, bytes);
    let (_, cfg) = prepare(src, None)?;
    let mut controller = InProcess::new(&cfg)?;
    let report = empty_report(path, &cfg, false, ReplayPath::InProcess);
    replay_with(src, report, &mut controller, None).map_err(|f| match f {
        ReplayFailure::Input(e) => e,
        ReplayFailure::Answer(never) => match never {},
    })
}

/// The text report.
pub fn render_text(r: &ReplayReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "replay of {} with {}{}",
        r.log,
        r.controller,
        if r.what_if {
            " (open-loop what-if: the commands it would have given on the recorded measurements, \
             not how the robot would have moved)"
        } else {
            ""
        }
    );
    match (&r.path, &r.controller_process) {
        (ReplayPath::ThroughProcesses, Some(p)) => {
            let _ = writeln!(
                s,
                "  through the controller process (lockstep, instance {}, pid {}): {} samples \
                 answered, {} ({})",
                p.instance,
                p.pid,
                p.samples_answered,
                p.ended,
                match (p.exit.exit_code, p.exit.signal) {
                    (Some(c), _) => format!("exit code {c}"),
                    (None, Some(sig)) => format!("signal {sig}"),
                    (None, None) => "exit unknown".into(),
                }
            );
            if let Some(n) = &p.not_replayed {
                let _ = writeln!(s, "  not run again through the process: {n}");
            }
        }
        (path, _) => {
            let _ = writeln!(s, "  path: {}", path.as_str());
        }
    }
    let _ = writeln!(
        s,
        "  cycles compared {}, identical {} ({} stepped on their sample, {} stale: held)",
        r.cycles_compared, r.identical, r.cycles_stepped, r.cycles_held
    );
    match &r.first_mismatch {
        None => {
            let _ = writeln!(s, "  every command bit-identical to the log");
        }
        Some(m) => {
            let _ = writeln!(
                s,
                "  first difference at cycle {}: recorded {:?} N m, replayed {:?} N m",
                m.cycle, m.recorded_nm, m.replayed_nm
            );
        }
    }
    let _ = writeln!(
        s,
        "  RMS difference per joint [{:.6e}, {:.6e}, {:.6e}] N m",
        r.rms_diff_nm[0], r.rms_diff_nm[1], r.rms_diff_nm[2]
    );
    if r.cycles_without_record > 0 {
        let _ = writeln!(
            s,
            "  {} cycles have no record (skipped by the controller, or lost by the recorder)",
            r.cycles_without_record
        );
    }
    if r.partial {
        let _ = writeln!(
            s,
            "  PARTIAL replay: {}",
            r.partial_reason.as_deref().unwrap_or("")
        );
    }
    s
}

/// What the controller process did (the `controller_process` of the report).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ProcessRun {
    /// Its iceoryx2 instance.
    pub instance: String,
    /// Its pid.
    pub pid: u32,
    /// Samples it answered (each with one `torque_cmd` and one `controller_state`).
    pub samples_answered: u64,
    /// Cycles its loop ran, from its end-of-run report (`null` if it wrote none).
    pub loop_cycles: Option<u64>,
    /// How it ended: `finished` (its loop ran the whole run: its phases done, or the paper's
    /// protocol's every cycle, and it exited by itself) or `stopped` (SIGTERM after the last
    /// sample: the log had fewer cycles to give it than the run's length).
    pub ended: &'static str,
    /// Its exit, as numbers (`exit_code`, `signal`).
    #[serde(flatten)]
    pub exit: gate::process::ExitNumbers,
    /// What of the recorded run the process did not run again (`null`: nothing; a lockstep
    /// log without stale cycles).
    pub not_replayed: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_overlay_names_one_key_expect_the_rest_of_the_base_kept() {
        let mut base: toml::Value = toml::from_str("[a]\nx = 1\ny = 2\n[b]\nz = 3\n").unwrap();
        merge_toml(&mut base, toml::from_str("[a]\ny = 5\n").unwrap());
        assert_eq!(base["a"]["x"].as_integer(), Some(1));
        assert_eq!(base["a"]["y"].as_integer(), Some(5));
        assert_eq!(base["b"]["z"].as_integer(), Some(3));
    }

    /// Answers sample k with `[k, 0, 0]` N m, and a law error (zero torque) on `law_error_at`.
    #[derive(Debug, Default)]
    struct Fake {
        seen: Vec<u64>,
        law_error_at: Option<u64>,
    }

    impl Answerer for Fake {
        type Error = std::convert::Infallible;
        fn answer(
            &mut self,
            s: &SensorRecord,
            _q: [f64; 3],
            _park: bool,
        ) -> Result<Answer, Self::Error> {
            self.seen.push(s.seq);
            let err = self.law_error_at == Some(s.seq);
            Ok(Answer {
                tau_nm: if err {
                    [0.0; 3]
                } else {
                    [s.seq as f64, 0.0, 0.0]
                },
                law_error: err,
                s_radps: [0.0; 3],
                theta_hat: [0.0; 3],
            })
        }
    }

    /// A realtime-like log, in the order a recorder writes it (each topic's drain in turn):
    /// cycles 0, 1 step; 2 is stale (answers sample 1 again); 3 steps; 4 was skipped (no
    /// record); 5 steps. `tau` gives each cycle's recorded command.
    fn log(tau: impl Fn(u64) -> [f64; 3]) -> Vec<Decoded> {
        let t = |k: u64| k * 1_000_000;
        let cycles = [
            (0, 0, false),
            (1, 1, false),
            (2, 1, true),
            (3, 3, false),
            (5, 5, false),
        ];
        let mut v = Vec::new();
        for &(seq, _, _) in &cycles {
            v.push(Decoded::Sensor(SensorRecord {
                seq,
                t_sample_ns: t(seq),
                ..SensorRecord::default()
            }));
        }
        for &(seq, sample, stale) in &cycles {
            v.push(Decoded::TorqueCmd(TorqueCmdRecord {
                seq,
                t_sample_ns: t(sample),
                tau_nm: tau(seq),
                sensor_stale: stale,
                ..Default::default()
            }));
        }
        for &(seq, sample, stale) in &cycles {
            v.push(Decoded::ControllerState(ControllerStateRecord {
                seq,
                t_sample_ns: t(sample),
                sensor_stale: stale,
                ..Default::default()
            }));
        }
        v
    }

    fn replay(records: &[Decoded], fake: &mut Fake) -> ReplayReport {
        let cfg = StackConfig::default();
        let report = empty_report("log", &cfg, false, ReplayPath::InProcess);
        let mut sut = Replayer::new(report, fake, None);
        for (i, d) in records.iter().enumerate() {
            sut.record(d, i as u64);
        }
        sut.finish(&RunRead::default()).expect("a report")
    }

    #[test]
    fn when_cycles_are_stale_or_skipped_expect_only_stepped_samples_answered_and_holds_compared() {
        let c = log(|k| [if k == 2 { 1.0 } else { k as f64 }, 0.0, 0.0]);
        let mut fake = Fake::default();
        let r = replay(&c, &mut fake);
        assert_eq!(fake.seen, [0, 1, 3, 5]);
        assert_eq!((r.cycles_compared, r.identical), (5, 5));
        assert_eq!((r.cycles_stepped, r.cycles_held), (4, 1));
        assert_eq!(r.cycles_without_record, 1);
        assert_eq!(r.first_mismatch, None);
    }

    #[test]
    fn when_a_law_error_precedes_a_stale_cycle_expect_the_last_good_answer_held() {
        // Cycle 1's law failed (zero torque): stale cycle 2 holds cycle 0's command.
        let c = log(|k| [if k <= 2 { 0.0 } else { k as f64 }, 0.0, 0.0]);
        let mut fake = Fake {
            law_error_at: Some(1),
            ..Fake::default()
        };
        let r = replay(&c, &mut fake);
        assert_eq!((r.cycles_compared, r.identical), (5, 5), "{r:?}");
    }

    #[test]
    fn when_a_stale_command_is_not_the_hold_expect_a_mismatch_there() {
        let c = log(|k| [k as f64, 0.0, 0.0]);
        let r = replay(&c, &mut Fake::default());
        assert_eq!(r.first_mismatch.map(|m| m.cycle), Some(2));
        assert_eq!(r.identical, 4);
    }

    #[test]
    fn when_a_split_run_has_a_gap_expect_the_replay_to_stop_there_partial() {
        let c = log(|k| [if k == 2 { 1.0 } else { k as f64 }, 0.0, 0.0]);
        let cfg = StackConfig::default();
        let mut fake = Fake::default();
        let mut sut = Replayer::new(
            empty_report("run", &cfg, false, ReplayPath::InProcess),
            &mut fake,
            None,
        );
        // Cycles 0 and 1, then the next file is missing.
        for d in c.iter().filter(|d| match d {
            Decoded::Sensor(r) => r.seq < 2,
            Decoded::TorqueCmd(r) => r.seq < 2,
            Decoded::ControllerState(r) => r.seq < 2,
            _ => false,
        }) {
            sut.record(d, 0);
        }
        let flow = sut.take(Item::Problem {
            file: "run_1.mcap",
            problem: "missing",
        });
        assert!(flow.is_break());
        let r = sut.finish(&RunRead::default()).expect("a report");
        assert_eq!((r.cycles_compared, r.identical), (2, 2));
        assert!(r.partial);
        assert!(
            r.partial_reason
                .as_deref()
                .is_some_and(|w| w.contains("run_1.mcap: missing")),
            "{r:?}"
        );
    }

    #[test]
    fn when_values_are_nan_or_equal_bits_expect_same() {
        assert!(same_bits(f64::NAN, f64::NAN));
        assert!(same_bits(1.5, 1.5));
        assert!(!same_bits(0.0, -0.0));
        assert!(!same_bits(1.0, 1.0 + f64::EPSILON));
    }
}
