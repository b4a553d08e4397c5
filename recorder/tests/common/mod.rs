//! Helpers shared by the recorder's tests: synthetic logs and a small JSON Schema validator.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use delta_core::Vector3;
use delta_core::config::RecorderConfig;
use delta_rt::attribution::Stage;
use recorder::foxglove::RobotGeometry;
use recorder::messages::*;
use recorder::writer::{LogClock, LogWriter, METADATA_MACHINE, METADATA_RUN};
use serde_json::Value;

/// A fresh scratch directory for one test, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("delta-recorder-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    pub fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub const PERIOD_NS: u64 = 1_000_000;

/// Errors of the synthetic run at cycle k: e_x (m) and e_q (rad).
pub fn errors(k: u64) -> ([f64; 3], [f64; 3]) {
    let t = k as f64 * 1e-3;
    (
        [1e-4 * (7.0 * t).sin(), 2e-4 * (3.0 * t).cos(), -5e-5],
        [1e-3 * (5.0 * t).sin(), -2e-3, 5e-4 * (2.0 * t).cos()],
    )
}

pub fn geometry(k: u64) -> RobotGeometry {
    let q = 0.3 + 0.1 * (k as f64 * 1e-3).sin();
    let us = [-90.0f64, 30.0, 150.0].map(|d| {
        let a = d.to_radians();
        Vector3::new(a.cos(), a.sin(), 0.0)
    });
    let plate = Vector3::new(0.01, 0.0, -0.42);
    RobotGeometry {
        base_joints_m: us.map(|u| 0.125 * u),
        elbows_m: us.map(|u| (0.125 + 0.24 * q.cos()) * u + 0.24 * q.sin() * Vector3::z()),
        plate_joints_m: us.map(|u| plate + 0.025 * u),
        plate_m: plate,
    }
}

/// What a synthetic log holds.
#[derive(Debug, Clone)]
pub struct Synthetic {
    pub cycles: u64,
    /// Cycles missing from `/delta/sensor` (simulated losses).
    pub skip_sensor: Vec<u64>,
    /// Cycle with a fault event and a clamped torque.
    pub fault_at: Option<u64>,
    /// Flush after every this many cycles (0: only the writer's own chunking).
    pub flush_every: u64,
    pub chunk_size_bytes: u64,
    /// Late cycles: `(cycle, stage, delay ns)`, every stamp from the stage on delayed.
    pub late: Vec<(u64, Stage, u64)>,
    /// Missed cycles: no command, gated torque or controller state (the controller never
    /// answered; with `skip_sensor` too, the sample never came).
    pub missed: Vec<u64>,
    /// Late cycles the supervisor counts beyond those in the stamps (after the fault).
    pub unseen_late: u64,
}

/// The offsets of `(sensor published, controller awake, sample received, command published,
/// gate received)` of a cycle delayed by `d` ns from `stage` on.
pub fn delays(stage: Stage, d: u64) -> [u64; 5] {
    match stage {
        Stage::PlantWake => [d, 0, d, d, d],
        Stage::ControllerWake => [0, d, d, d, d],
        Stage::SensorHop => [0, 0, d, d, d],
        Stage::Compute => [0, 0, 0, d, d],
        Stage::CommandHop => [0, 0, 0, 0, d],
        _ => [0; 5],
    }
}

impl Default for Synthetic {
    fn default() -> Self {
        Self {
            cycles: 2000,
            skip_sensor: vec![],
            fault_at: Some(1500),
            flush_every: 0,
            chunk_size_bytes: 64 * 1024,
            late: vec![],
            missed: vec![],
            unseen_late: 2,
        }
    }
}

/// Writes a synthetic log at `path` (lockstep clock, 1 kHz); returns the (mm, deg) RMSE of
/// eq. 24-25 computed directly from the generated errors.
pub fn write_synthetic(path: &Path, s: &Synthetic) -> (f64, f64) {
    let cfg = RecorderConfig {
        chunk_size_bytes: s.chunk_size_bytes,
        ..RecorderConfig::default()
    };
    let mut w = LogWriter::create(
        path,
        &cfg,
        LogClock::Virtual {
            start_epoch_ns: 1_700_000_000_000_000_000,
            period_ns: PERIOD_NS,
        },
    )
    .unwrap();
    let mut run = BTreeMap::new();
    run.insert("controller".to_owned(), "aff-st-smc".to_owned());
    run.insert("scenario".to_owned(), "nominal".to_owned());
    run.insert("clock".to_owned(), "realtime".to_owned());
    run.insert(
        "config_toml".to_owned(),
        delta_core::config::StackConfig::default().to_toml_string(),
    );
    w.write_metadata(METADATA_RUN, run).unwrap();
    w.write_metadata(METADATA_MACHINE, recorder::machine::machine_facts())
        .unwrap();
    // As the recorder does: metadata and a flush before the first message.
    w.flush().unwrap();
    let mut event_seq = 0;
    w.write_event(&EventRecord {
        seq: event_seq,
        kind: "run-started".into(),
        ..Default::default()
    })
    .unwrap();
    let (mut sx, mut sq) = (0.0, 0.0);
    let mut metric_n = 0u64;
    for k in 0..s.cycles {
        let t = 5_000_000_000 + k * PERIOD_NS;
        let (ex, eq) = errors(k);
        let faulted = s.fault_at.is_some_and(|f| k >= f);
        // The RMSE counts the cycles before the latched fault (as the supervisor's summary).
        if !faulted {
            sx += ex.iter().map(|e| e * e).sum::<f64>();
            sq += eq.iter().map(|e| e * e).sum::<f64>();
            metric_n += 1;
        }
        let tau = [
            5.0 * (k as f64 * 1e-3).sin(),
            -3.0,
            if Some(k) == s.fault_at { 23.0 } else { 1.0 },
        ];
        let dl = s
            .late
            .iter()
            .find(|l| l.0 == k)
            .map_or([0; 5], |&(_, stage, d)| delays(stage, d));
        let missed = s.missed.contains(&k);
        // The gate's count: received more than the default deadline (500 us) after the sample.
        let late_so_far = s
            .late
            .iter()
            .filter(|l| l.0 <= k && 37_000 + l.2 > 500_000)
            .count() as u64;
        let missed_so_far = s.missed.iter().filter(|&&m| m < k).count() as u64;
        if !s.skip_sensor.contains(&k) {
            w.write_record(&SensorRecord {
                seq: k,
                t_sample_ns: t,
                t_publish_ns: t + 2_000 + dl[0],
                q_rad: [0.3, 0.31, 0.32],
                tau_applied_nm: tau,
                tau_applied_seq: k.wrapping_sub(1),
                ..Default::default()
            })
            .unwrap();
        }
        if !missed {
            w.write_record(&TorqueCmdRecord {
                seq: k,
                t_sample_ns: t,
                t_wake_ns: t + 10_000 + dl[1],
                t_sensor_recv_ns: t + 12_000 + dl[2],
                t_publish_ns: t + 30_000 + dl[3],
                tau_nm: tau,
                ..Default::default()
            })
            .unwrap();
            w.write_record(&GatedTorqueRecord {
                seq: k,
                gate_seq: k,
                t_sample_ns: t,
                t_cmd_publish_ns: t + 30_000 + dl[3],
                t_gate_recv_ns: t + 37_000 + dl[4],
                t_gate_publish_ns: t + 40_000 + dl[4],
                tau_nm: tau,
                mode: "normal".into(),
                verdict: if Some(k) == s.fault_at {
                    "clamped"
                } else {
                    "pass"
                }
                .into(),
                clamped: Some(k) == s.fault_at,
                limit_nm: 23.0,
                neg_limit_nm: -23.0,
                ..Default::default()
            })
            .unwrap();
            w.write_record(&ControllerStateRecord {
                seq: k,
                t_sample_ns: t,
                e_x_m: ex,
                e_q_rad: eq,
                e_x_mm: ex.map(|e| e * 1000.0),
                e_q_deg: eq.map(f64::to_degrees),
                m_tp_hat_kg: 0.19 * (1.0 - (-(k as f64) * 1e-3).exp()),
                wake_latency_ns: 10_000 + (k % 7) * 1000 + dl[1],
                compute_ns: 3_000,
                // The paper's protocol: every cycle is the task's.
                phase: delta_core::phases::RunPhase::Task.code(),
                ..Default::default()
            })
            .unwrap();
        }
        w.write_record(&SupervisorStateRecord {
            seq: k,
            t_ns: t + 41_000,
            state: if faulted { "safe-stop" } else { "running" }.into(),
            cycles_gated: k + 1,
            cycles_clamped: u64::from(faulted),
            deadline_late_total: late_so_far + if k + 1 == s.cycles { s.unseen_late } else { 0 },
            deadline_missed_total: missed_so_far,
            max_abs_tau_nm: 23.0,
            fault_cycle: u64::MAX,
            ..Default::default()
        })
        .unwrap();
        if k % 10 == 0 {
            w.write_pose(k, t, &geometry(k)).unwrap();
        }
        if Some(k) == s.fault_at {
            event_seq += 1;
            w.write_event(&EventRecord {
                seq: event_seq,
                cycle: k,
                t_ns: t + 38_000,
                kind: "fault-latched".into(),
                reason: 3,
                reason_name: "limit".into(),
                joint: 3,
                value: 23.0,
                message: "limit exceeded".into(),
                is_fault: true,
            })
            .unwrap();
        }
        if s.flush_every > 0 && (k + 1) % s.flush_every == 0 {
            w.flush().unwrap();
        }
    }
    w.write_record(&RecorderStatsRecord {
        seq: 0,
        t_ns: s.cycles * PERIOD_NS,
        cycle: s.cycles - 1,
        topics: CYCLIC_TOPICS.iter().map(|t| (*t).to_owned()).collect(),
        received: vec![s.cycles; CYCLIC_TOPICS.len()],
        lost: vec![0; CYCLIC_TOPICS.len()],
        final_stats: true,
        ..RecorderStatsRecord::default()
    })
    .unwrap();
    w.finish().unwrap();
    let n = metric_n.max(1) as f64;
    ((sx / n).sqrt() * 1000.0, (sq / n).sqrt().to_degrees())
}

/// Annotation keywords the validator ignores; any other unknown keyword fails the test, so
/// that the validator is never silently lax.
const ANNOTATIONS: [&str; 6] = [
    "title",
    "description",
    "$comment",
    "$schema",
    "contentEncoding",
    // Derived schemas say the width of a number (`uint64`, `double`): an annotation in
    // draft 2020-12.
    "format",
];

fn type_matches(t: &str, v: &Value) -> bool {
    match t {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "boolean" => v.is_boolean(),
        "number" => v.is_number(),
        "integer" => v.is_u64() || v.is_i64(),
        "null" => v.is_null(),
        other => panic!("unsupported type {other}"),
    }
}

/// Validates `v` against `schema` (the JSON Schema keywords the official Foxglove schemas and
/// ours use); returns the first violation with its JSON path.
pub fn validate(schema: &Value, v: &Value, path: &str) -> Result<(), String> {
    let obj = schema.as_object().expect("schema is an object");
    for (k, s) in obj {
        match k.as_str() {
            "type" => {
                let ok = match s {
                    Value::String(t) => type_matches(t, v),
                    Value::Array(ts) => ts.iter().any(|t| type_matches(t.as_str().unwrap(), v)),
                    _ => panic!("bad type keyword"),
                };
                if !ok {
                    return Err(format!("{path}: {v} is not of type {s}"));
                }
            }
            "properties" => {
                if let Some(o) = v.as_object() {
                    for (name, sub) in s.as_object().unwrap() {
                        if let Some(x) = o.get(name) {
                            validate(sub, x, &format!("{path}.{name}"))?;
                        }
                    }
                }
            }
            "required" => {
                if let Some(o) = v.as_object() {
                    for name in s.as_array().unwrap() {
                        if !o.contains_key(name.as_str().unwrap()) {
                            return Err(format!("{path}: missing required {name}"));
                        }
                    }
                }
            }
            "items" => {
                if let Some(a) = v.as_array() {
                    for (i, x) in a.iter().enumerate() {
                        validate(s, x, &format!("{path}[{i}]"))?;
                    }
                }
            }
            "minItems" | "maxItems" => {
                if let Some(a) = v.as_array() {
                    let n = s.as_u64().unwrap() as usize;
                    if (k == "minItems" && a.len() < n) || (k == "maxItems" && a.len() > n) {
                        return Err(format!("{path}: {} items violates {k} {n}", a.len()));
                    }
                }
            }
            "minimum" | "maximum" => {
                if let Some(x) = v.as_f64() {
                    let b = s.as_f64().unwrap();
                    if (k == "minimum" && x < b) || (k == "maximum" && x > b) {
                        return Err(format!("{path}: {x} violates {k} {b}"));
                    }
                }
            }
            "const" => {
                if v != s {
                    return Err(format!("{path}: {v} is not {s}"));
                }
            }
            "oneOf" => {
                let n = s
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter(|sub| validate(sub, v, path).is_ok())
                    .count();
                if n != 1 {
                    return Err(format!("{path}: {v} matches {n} of oneOf"));
                }
            }
            a if ANNOTATIONS.contains(&a) => {}
            other => panic!("unsupported schema keyword {other} at {path}"),
        }
    }
    Ok(())
}

/// Every object in the schema has `properties` (Foxglove drops the topic otherwise).
pub fn every_object_has_properties(schema: &Value, path: &str) -> Result<(), String> {
    if let Some(o) = schema.as_object() {
        if o.get("type") == Some(&Value::from("object")) && !o.contains_key("properties") {
            return Err(format!("{path}: object without properties"));
        }
        for (k, v) in o {
            every_object_has_properties(v, &format!("{path}/{k}"))?;
        }
    } else if let Some(a) = schema.as_array() {
        for (i, v) in a.iter().enumerate() {
            every_object_has_properties(v, &format!("{path}/{i}"))?;
        }
    }
    Ok(())
}

/// The writer's settings of a synthetic run through `recorder::split::RunWriter`.
pub fn run_spec(cfg: RecorderConfig, run_id: &str) -> recorder::split::RunSpec {
    let mut cfg_full = delta_core::config::StackConfig::default();
    cfg_full.run.clock = delta_core::config::ClockMode::Lockstep;
    cfg_full.run.phases = false;
    let mut run = BTreeMap::new();
    run.insert("controller".to_owned(), "aff-st-smc".to_owned());
    run.insert("clock".to_owned(), "lockstep".to_owned());
    run.insert("phases".to_owned(), "false".to_owned());
    run.insert("config_toml".to_owned(), cfg_full.to_toml_string());
    recorder::split::RunSpec {
        cfg,
        run_duration_s: 10.0,
        period_ns: PERIOD_NS,
        clock: LogClock::Virtual {
            start_epoch_ns: 1_700_000_000_000_000_000,
            period_ns: PERIOD_NS,
        },
        scene_path_m: Vec::new(),
        metadata: vec![(METADATA_RUN.to_owned(), run)],
        run_id: run_id.to_owned(),
    }
}

/// Writes `cycles` synthetic cycles through a `RunWriter` at `out`, as the recorder's loop
/// does: a drain every `drain` cycles, each topic's records of the drain in turn (sensor,
/// command, gated torque, controller state, supervisor state), then `after_drain`. Returns
/// the log's outcome and the RMSE_T (mm) of eq. 24 over every cycle.
pub fn write_run(
    out: &Path,
    cfg: RecorderConfig,
    cycles: u64,
    drain: u64,
) -> (recorder::split::RunOutcome, f64) {
    write_run_as(out, cfg, cycles, drain, "synthetic-run")
}

/// [`write_run`] with the run id `run_id`.
pub fn write_run_as(
    out: &Path,
    cfg: RecorderConfig,
    cycles: u64,
    drain: u64,
    run_id: &str,
) -> (recorder::split::RunOutcome, f64) {
    let mut w = recorder::split::RunWriter::open(out, run_spec(cfg, run_id)).unwrap();
    let mut sx = 0.0;
    let task = delta_core::phases::RunPhase::Task.code();
    let mut k0 = 0;
    let mut lagging = 0..0;
    while k0 < cycles {
        let ks = k0..(k0 + drain).min(cycles);
        let t = |k: u64| 5_000_000_000 + k * PERIOD_NS;
        for k in ks.clone() {
            w.write_record(&SensorRecord {
                seq: k,
                t_sample_ns: t(k),
                t_publish_ns: t(k) + 2_000,
                q_rad: [0.3, 0.31, 0.32],
                published: k + 1,
                ..Default::default()
            });
            if k % 10 == 0 {
                w.write_pose(k, t(k), &geometry(k));
            }
        }
        for k in ks.clone() {
            w.write_record(&TorqueCmdRecord {
                seq: k,
                t_sample_ns: t(k),
                t_sensor_recv_ns: t(k) + 12_000,
                t_publish_ns: t(k) + 30_000,
                tau_nm: [k as f64 * 1e-3, -1.0, 0.5],
                phase: task,
                published: k + 1,
                ..Default::default()
            });
        }
        for k in ks.clone() {
            w.write_record(&GatedTorqueRecord {
                seq: k,
                gate_seq: k,
                t_sample_ns: t(k),
                t_gate_recv_ns: t(k) + 37_000,
                t_gate_publish_ns: t(k) + 40_000,
                tau_nm: [k as f64 * 1e-3, -1.0, 0.5],
                mode: "normal".into(),
                verdict: "pass".into(),
                limit_nm: 23.0,
                neg_limit_nm: -23.0,
                ..Default::default()
            });
        }
        for k in ks.clone() {
            let (ex, eq) = errors(k);
            sx += ex.iter().map(|e| e * e).sum::<f64>();
            w.write_record(&ControllerStateRecord {
                seq: k,
                t_sample_ns: t(k),
                e_x_m: ex,
                e_q_rad: eq,
                e_x_mm: ex.map(|e| e * 1000.0),
                phase: task,
                published: k + 1,
                ..Default::default()
            });
        }
        // The gate's states lag a drain behind (its topic comes last and is slower): a split
        // meanwhile must still put them with their cycles.
        let sup = |w: &mut recorder::split::RunWriter, ks: std::ops::Range<u64>| {
            for k in ks {
                w.write_record(&SupervisorStateRecord {
                    seq: k,
                    t_ns: t(k) + 41_000,
                    state: "running".into(),
                    cycles_gated: k + 1,
                    fault_cycle: u64::MAX,
                    published: k + 1,
                    ..Default::default()
                });
            }
        };
        sup(&mut w, lagging.clone());
        lagging = ks.clone();
        w.maybe_flush(std::time::Instant::now());
        w.after_drain(std::time::Instant::now());
        k0 += drain;
    }
    let t = |k: u64| 5_000_000_000 + k * PERIOD_NS;
    for k in lagging {
        w.write_record(&SupervisorStateRecord {
            seq: k,
            t_ns: t(k) + 41_000,
            state: "finished".into(),
            cycles_gated: k + 1,
            fault_cycle: u64::MAX,
            published: k + 1,
            ..Default::default()
        });
    }
    let outcome = w.finish(None);
    (outcome, (sx / cycles as f64).sqrt() * 1000.0)
}
