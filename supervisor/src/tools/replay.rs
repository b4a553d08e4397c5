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
//! ([`super::replay_processes`]). In both, a stale cycle of the log is compared as the hold of
//! the controller's last answer, and the decisions of the recorded run's timing (which cycles
//! stepped, were stale, were skipped) come from the log.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::control::ControllerCore;
use recorder::messages::{SensorRecord, TOPIC_CONTROLLER_STATE, TOPIC_SENSOR};
use recorder::reader::{LogContents, ReadError};
use serde::Serialize;

use crate::cli::ArgsReplay;
use crate::outcome::{CommandError, CommandResult, Outcome, print_report};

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
    /// The `controller` process, in lockstep, over iceoryx2 ([`super::replay_processes`]).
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
    pub controller_process: Option<super::replay_processes::ProcessRun>,
    /// Per cycle (not printed; for `--record`).
    #[serde(skip)]
    pub cycles: Vec<ReplayedCycle>,
}

/// What the controller answered at one cycle, as the log has it.
#[derive(Debug, Clone, Copy)]
struct CycleIn {
    t_sample_ns: u64,
    stale: bool,
    /// From the controller state (else the sample's own angles).
    q_meas_rad: Option<[f64; 3]>,
    recorded_nm: [f64; 3],
    recorded_theta_hat: Option<[f64; 3]>,
    /// The supervisor had asked for the park when the controller stepped this cycle (the
    /// run's phases).
    park_requested: bool,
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

/// The run's configuration from the log, with `overlay_toml` on top.
pub fn config_of(
    path: &str,
    c: &LogContents,
    overlay_toml: Option<&str>,
) -> Result<StackConfig, ReplayError> {
    let text = c
        .metadata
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
fn check_payloads(path: &str, c: &LogContents) -> Result<(), ReplayError> {
    let ours = recorder::record::payload_types();
    match c
        .metadata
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

/// What the recorded controller did, cycle by cycle, as the log has it: the input of every
/// replay, whoever answers the samples.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The cycles the controller answered: seq -> what it answered.
    cycles: BTreeMap<u64, CycleIn>,
    /// The sensor records by their time of validity (`t_sample_ns`).
    samples: HashMap<u64, SensorRecord>,
}

impl Plan {
    /// The cycles the log's controller answered, from its commands and its states (the recorder
    /// may have lost a record of either topic, seldom of both), and the samples they answered.
    pub fn of(path: &str, c: &LogContents) -> Result<Self, ReplayError> {
        if c.controller_state.is_empty() {
            return Err(ReplayError::MissingTopic {
                path: path.into(),
                topic: TOPIC_CONTROLLER_STATE,
            });
        }
        if c.sensor.is_empty() {
            return Err(ReplayError::MissingTopic {
                path: path.into(),
                topic: TOPIC_SENSOR,
            });
        }
        let mut cycles: BTreeMap<u64, CycleIn> = BTreeMap::new();
        for t in &c.torque_cmd {
            cycles.insert(
                t.seq,
                CycleIn {
                    t_sample_ns: t.t_sample_ns,
                    stale: t.sensor_stale,
                    q_meas_rad: None,
                    recorded_nm: t.tau_nm,
                    recorded_theta_hat: None,
                    park_requested: t.park_requested,
                },
            );
        }
        for st in &c.controller_state {
            let e = cycles.entry(st.seq).or_insert(CycleIn {
                t_sample_ns: st.t_sample_ns,
                stale: st.sensor_stale,
                q_meas_rad: None,
                recorded_nm: st.tau_cmd_nm,
                recorded_theta_hat: None,
                park_requested: st.park_requested,
            });
            e.park_requested |= st.park_requested;
            e.q_meas_rad = Some(st.q_meas_rad);
            e.recorded_theta_hat = Some(st.theta_hat);
        }
        // The sample each cycle answered: the sensor record with its time of validity.
        let samples = c.sensor.iter().map(|s| (s.t_sample_ns, *s)).collect();
        Ok(Self { cycles, samples })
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

/// An empty report of replaying `path` with the controller of `cfg` (filled by [`compare`]).
pub fn empty_report(
    path: &str,
    c: &LogContents,
    cfg: &StackConfig,
    what_if: bool,
    by: ReplayPath,
) -> ReplayReport {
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
        partial: !c.complete,
        partial_reason: (!c.complete).then(|| match &c.stopped_early {
            Some(why) => format!("the log was cut short ({why}): its complete chunks are replayed"),
            None => "the log was cut short: its complete chunks are replayed".to_owned(),
        }),
        controller_process: None,
        cycles: Vec::new(),
    }
}

/// Replays `plan` with `controller` and compares every command with the log's, bit for bit,
/// into `report` (from [`empty_report`]). A cycle that stepped gives its sample to the
/// controller; a stale cycle holds the controller's last answer that was not a law error, as
/// the recorded controller held its last step (zero before the first).
pub fn compare<A: Answerer>(
    mut report: ReplayReport,
    plan: &Plan,
    controller: &mut A,
) -> Result<ReplayReport, A::Error> {
    report.cycles = Vec::with_capacity(plan.cycles.len());
    let mut held_nm = [0.0; 3];
    let mut held_theta = [0.0; 3];
    let mut sum_sq = [0.0; 3];
    let mut prev_seq: Option<u64> = None;
    for (&seq, cyc) in &plan.cycles {
        if let Some(p) = prev_seq {
            report.cycles_without_record += seq - p - 1;
        }
        prev_seq = Some(seq);
        let mut s_radps = [0.0; 3];
        let replayed_nm = if cyc.stale {
            // No new measurement: the controller held its last command.
            report.cycles_held += 1;
            held_nm
        } else {
            let Some(sample) = plan.samples.get(&cyc.t_sample_ns) else {
                report.partial = true;
                let why = format!(
                    "cycle {seq}: its sample (t_sample_ns {}) is not in the log; replayed up to \
                     there",
                    cyc.t_sample_ns
                );
                report.partial_reason = Some(match report.partial_reason.take() {
                    Some(first) => format!("{first}; {why}"),
                    None => why,
                });
                break;
            };
            let answer = controller.answer(
                sample,
                cyc.q_meas_rad.unwrap_or(sample.q_rad),
                cyc.park_requested,
            )?;
            report.cycles_stepped += 1;
            if !answer.law_error {
                held_nm = answer.tau_nm;
                held_theta = answer.theta_hat;
                s_radps = answer.s_radps;
            }
            answer.tau_nm
        };
        let recorded_nm = cyc.recorded_nm;
        let diff_nm: [f64; 3] = std::array::from_fn(|j| replayed_nm[j] - recorded_nm[j]);
        report.cycles_compared += 1;
        if (0..3).all(|j| same_bits(recorded_nm[j], replayed_nm[j])) {
            report.identical += 1;
        } else if report.first_mismatch.is_none() {
            report.first_mismatch = Some(Mismatch {
                cycle: seq,
                recorded_nm,
                replayed_nm,
            });
        }
        for j in 0..3 {
            if diff_nm[j].is_finite() {
                sum_sq[j] += diff_nm[j] * diff_nm[j];
            }
        }
        report.cycles.push(ReplayedCycle {
            seq,
            t_sample_ns: cyc.t_sample_ns,
            sensor_stale: cyc.stale,
            recorded_nm,
            replayed_nm,
            diff_nm,
            s_radps,
            recorded_theta_hat: cyc.recorded_theta_hat.unwrap_or([f64::NAN; 3]),
            replayed_theta_hat: held_theta,
        });
    }
    let n = report.cycles_compared.max(1) as f64;
    report.rms_diff_nm = sum_sq.map(|s| (s / n).sqrt());
    Ok(report)
}

/// Replays the controller of `cfg` on the log's samples, in this process, and compares with
/// its commands.
pub fn replay_log(
    path: &str,
    c: &LogContents,
    cfg: &StackConfig,
    what_if: bool,
) -> Result<ReplayReport, ReplayError> {
    let plan = Plan::of(path, c)?;
    let mut controller = InProcess::new(cfg)?;
    let report = empty_report(path, c, cfg, what_if, ReplayPath::InProcess);
    let Ok(report) = compare(report, &plan, &mut controller);
    Ok(report)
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

/// Writes the side-by-side MCAP: one chunk per 1 MiB of messages, every chunk with messages
/// (see `recorder::writer`), log time on the source log's time base.
pub fn write_replay_mcap(
    out: &Path,
    r: &ReplayReport,
    c: &LogContents,
    cfg: &StackConfig,
) -> Result<(), ReplayError> {
    let err = |e: &dyn std::fmt::Display| ReplayError::Output {
        path: out.display().to_string(),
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
    meta.insert("source".to_owned(), r.log.clone());
    meta.insert("controller".to_owned(), r.controller.clone());
    meta.insert("what_if".to_owned(), r.what_if.to_string());
    meta.insert("path".to_owned(), r.path.as_str().to_owned());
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
    let ch = w
        .add_channel(sid, TOPIC_REPLAY, "json", &BTreeMap::new())
        .map_err(|e| err(&e))?;
    // Log time: the source log's first log time + the cycle's time since the first sample.
    let base_ns = c.log_time_span_ns.map_or(0, |(a, _)| a);
    let t0 = c.sensor.iter().map(|s| s.t_sample_ns).min().unwrap_or(0);
    let mut bytes = 0usize;
    for cyc in &r.cycles {
        let data = serde_json::to_vec(cyc).map_err(|e| err(&e))?;
        let t = base_ns.saturating_add(cyc.t_sample_ns.saturating_sub(t0));
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: cyc.seq as u32,
                log_time: t,
                publish_time: t,
            },
            &data,
        )
        .map_err(|e| err(&e))?;
        bytes += data.len();
        if bytes >= 1 << 20 {
            w.flush().map_err(|e| err(&e))?;
            bytes = 0;
        }
    }
    w.finish().map_err(|e| err(&e))?;
    Ok(())
}

fn read(path: &Path) -> Result<LogContents, ReplayError> {
    let bytes = recorder::reader::load_bytes(path).map_err(|e| ReplayError::Read(e.to_string()))?;
    read_bytes(&path.display().to_string(), &bytes)
}

/// The log `bytes` (named `path` in errors) as `supervisor replay` reads it: complete, or a
/// cut log as far as its complete chunks go; a damaged one is an error naming the byte offset.
pub fn read_bytes(path: &str, bytes: &[u8]) -> Result<LogContents, ReplayError> {
    match recorder::reader::read_log_bytes(path, bytes) {
        Ok(c) => Ok(c),
        // A cut log: replay the part that can be read, and say so.
        Err(ReadError::Truncated { .. }) => recorder::reader::read_log_lenient_bytes(path, bytes)
            .map_err(|e| ReplayError::Read(e.to_string())),
        Err(e) => Err(ReplayError::Read(e.to_string())),
    }
}

/// `supervisor replay` of the log `bytes` in this process, from its reading to its report
/// (no `--controller`, no `--config`): what the `mcap_replay` fuzz target runs.
pub fn replay_bytes(path: &str, bytes: &[u8]) -> Result<ReplayReport, ReplayError> {
    let c = read_bytes(path, bytes)?;
    check_payloads(path, &c)?;
    let cfg = config_of(path, &c, None)?;
    replay_log(path, &c, &cfg, false)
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

/// `supervisor replay`.
pub fn run(args: &ArgsReplay) -> CommandResult {
    let path = args.log.display().to_string();
    let c = read(&args.log).map_err(CommandError::bad_input)?;
    check_payloads(&path, &c).map_err(CommandError::bad_input)?;
    let overlay =
        match &args.config {
            Some(p) => Some(std::fs::read_to_string(p).map_err(|e| {
                CommandError::bad_input(format!("cannot read {}: {e}", p.display()))
            })?),
            None => None,
        };
    let mut cfg = config_of(&path, &c, overlay.as_deref()).map_err(CommandError::bad_input)?;
    let logged_controller = cfg.run.controller;
    if let Some(k) = args.controller {
        cfg.run.controller = k.into();
    }
    let what_if = overlay.is_some() || cfg.run.controller != logged_controller;
    let r = if args.through_processes {
        use super::replay_processes::{ProcessError, ReplayProcessesError as E};
        match super::replay_processes::replay_through_processes(&path, &c, &cfg, what_if) {
            Ok(r) => r,
            Err(E::Input(e)) => return Err(CommandError::bad_input(e)),
            Err(E::Process(ProcessError::Stopped)) => return Ok(Outcome::Stopped),
            Err(E::Process(e)) => return Err(CommandError::failed(e)),
        }
    } else {
        replay_log(&path, &c, &cfg, what_if).map_err(CommandError::bad_input)?
    };
    if let Some(out) = &args.record {
        write_replay_mcap(out, &r, &c, &cfg).map_err(CommandError::failed)?;
    }
    print_report(args.json, &r, render_text)?;
    // A what-if is expected to differ; a regression check is not.
    Ok(Outcome::success_if(what_if || r.first_mismatch.is_none()))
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

    /// A realtime-like log: cycles 0, 1 step; 2 is stale (answers sample 1 again); 3 steps;
    /// 4 was skipped (no record); 5 steps. `tau` gives each cycle's recorded command.
    fn log(tau: impl Fn(u64) -> [f64; 3]) -> LogContents {
        let t = |k: u64| k * 1_000_000;
        let mut c = LogContents {
            complete: true,
            ..LogContents::default()
        };
        for (seq, sample, stale) in [
            (0, 0, false),
            (1, 1, false),
            (2, 1, true),
            (3, 3, false),
            (5, 5, false),
        ] {
            c.sensor.push(SensorRecord {
                seq,
                t_sample_ns: t(seq),
                ..SensorRecord::default()
            });
            c.torque_cmd.push(recorder::messages::TorqueCmdRecord {
                seq,
                t_sample_ns: t(sample),
                tau_nm: tau(seq),
                sensor_stale: stale,
                ..Default::default()
            });
            c.controller_state
                .push(recorder::messages::ControllerStateRecord {
                    seq,
                    t_sample_ns: t(sample),
                    sensor_stale: stale,
                    ..Default::default()
                });
        }
        c
    }

    fn replay_with(c: &LogContents, fake: &mut Fake) -> ReplayReport {
        let plan = Plan::of("log", c).expect("plan");
        let cfg = StackConfig::default();
        let report = empty_report("log", c, &cfg, false, ReplayPath::InProcess);
        let Ok(r) = compare(report, &plan, fake);
        r
    }

    #[test]
    fn when_cycles_are_stale_or_skipped_expect_only_stepped_samples_answered_and_holds_compared() {
        let c = log(|k| [if k == 2 { 1.0 } else { k as f64 }, 0.0, 0.0]);
        let mut fake = Fake::default();
        let r = replay_with(&c, &mut fake);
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
        let r = replay_with(&c, &mut fake);
        assert_eq!((r.cycles_compared, r.identical), (5, 5), "{r:?}");
    }

    #[test]
    fn when_a_stale_command_is_not_the_hold_expect_a_mismatch_there() {
        let c = log(|k| [k as f64, 0.0, 0.0]);
        let r = replay_with(&c, &mut Fake::default());
        assert_eq!(r.first_mismatch.map(|m| m.cycle), Some(2));
        assert_eq!(r.identical, 4);
    }

    #[test]
    fn when_values_are_nan_or_equal_bits_expect_same() {
        assert!(same_bits(f64::NAN, f64::NAN));
        assert!(same_bits(1.5, 1.5));
        assert!(!same_bits(0.0, -0.0));
        assert!(!same_bits(1.0, 1.0 + f64::EPSILON));
    }
}
