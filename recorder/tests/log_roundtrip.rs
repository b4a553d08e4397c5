//! A log written from synthetic samples reads back with the mcap crate; every message decodes
//! and matches its channel's schema; `report` on it; cut files are repaired by `recover`.

mod common;

use std::collections::BTreeMap;

use common::*;
use mcap::MessageStream;
use recorder::messages::*;
use serde_json::Value;

#[test]
fn when_log_is_read_back_expect_every_message_to_match_its_schema() {
    let dir = Scratch::new("schema");
    let path = dir.path("run.mcap");
    let s = Synthetic::default();
    write_synthetic(&path, &s);
    let bytes = std::fs::read(&path).unwrap();

    let mut schemas: BTreeMap<String, Value> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for msg in MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let ch = &msg.channel;
        assert_eq!(ch.message_encoding, "json");
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let schema_value = schemas.entry(ch.topic.clone()).or_insert_with(|| {
            let v: Value = serde_json::from_slice(&schema.data).unwrap();
            every_object_has_properties(&v, &ch.topic).unwrap();
            v
        });
        let value: Value = serde_json::from_slice(&msg.data).unwrap();
        validate(schema_value, &value, &ch.topic).unwrap();
        // log time is ns since the Unix epoch (after 2020), publish time the sample's own.
        assert!(msg.log_time > 1_577_836_800_000_000_000, "{}", ch.topic);
        *counts.entry(ch.topic.clone()).or_default() += 1;
    }
    for topic in CYCLIC_TOPICS {
        assert_eq!(counts[topic], s.cycles, "{topic}");
    }
    assert_eq!(counts[TOPIC_TF], s.cycles / 10);
    assert_eq!(counts[TOPIC_SCENE], s.cycles / 10);
    assert_eq!(counts[TOPIC_LOG], 2);
    assert_eq!(counts[TOPIC_EVENTS], 2);
    assert_eq!(schemas[TOPIC_TF]["title"], "foxglove.FrameTransforms");
    assert_eq!(schemas[TOPIC_SCENE]["title"], "foxglove.SceneUpdate");
    assert_eq!(schemas[TOPIC_LOG]["title"], "foxglove.Log");
}

#[test]
fn when_log_is_complete_expect_summary_and_metadata_records() {
    let dir = Scratch::new("summary");
    let path = dir.path("run.mcap");
    write_synthetic(&path, &Synthetic::default());
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert!(!summary.chunk_indexes.is_empty());
    for idx in &summary.chunk_indexes {
        assert_eq!(idx.compression, "zstd");
    }
    let names: Vec<_> = summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.clone())
        .collect();
    assert!(names.contains(&"delta.run".to_owned()), "{names:?}");
    assert!(names.contains(&"delta.machine".to_owned()), "{names:?}");
}

#[test]
fn when_report_is_built_expect_rmse_counts_and_faults_of_the_run() {
    let dir = Scratch::new("report");
    let path = dir.path("run.mcap");
    let s = Synthetic {
        skip_sensor: vec![100, 101, 700],
        ..Synthetic::default()
    };
    let (rmse_t_mm, rmse_j_deg) = write_synthetic(&path, &s);
    let contents = recorder::reader::read_log(&path).unwrap();
    let sut = recorder::report::build_report("run.mcap", &contents);
    assert!((sut.rmse_t_mm.unwrap() - rmse_t_mm).abs() < 1e-9 * rmse_t_mm.max(1.0));
    assert!((sut.rmse_j_deg.unwrap() - rmse_j_deg).abs() < 1e-9 * rmse_j_deg.max(1.0));
    assert_eq!(sut.cycles, s.cycles);
    assert_eq!(sut.topics[TOPIC_SENSOR].count, s.cycles - 3);
    assert_eq!(sut.topics[TOPIC_SENSOR].gaps, Some(3));
    assert_eq!(sut.topics[TOPIC_TORQUE].gaps, Some(0));
    assert_eq!(sut.topics[TOPIC_EVENTS].gaps, None);
    assert_eq!(sut.faults.len(), 1);
    assert_eq!(sut.faults[0].cycle, 1500);
    // The RMSE counts the cycles before the fault, as the supervisor's summary does.
    assert_eq!(sut.metric_samples, 1500);
    assert_eq!(sut.saturated_cycles, 1);
    assert_eq!(sut.deadline_misses, 2);
    assert_eq!(sut.max_abs_torque_nm, Some(23.0));
    assert_eq!(sut.controller.as_deref(), Some("aff-st-smc"));
    // Percentiles from a histogram of 3 significant digits: never below the value, at most
    // 0.1 % above; the maximum exact.
    let within = |got: f64, want: f64| got >= want && got <= want * 1.001;
    let wake = sut.wake_latency_us.unwrap();
    assert!(within(wake.p50, 13.0), "{wake:?}");
    assert_eq!(wake.max, 16.0);
    assert!(within(sut.ipc_sensor_to_controller_us.unwrap().p50, 10.0));
    assert!(within(sut.ipc_controller_to_gate_us.unwrap().p50, 7.0));
    assert!(within(sut.loop_latency_us.unwrap().p50, 40.0));
    assert_eq!(sut.recorder_lost[TOPIC_SENSOR], 0);
    let json = serde_json::to_value(&sut).unwrap();
    for key in [
        "rmse_t_mm",
        "rmse_j_deg",
        "max_abs_torque_nm",
        "saturated_cycles",
        "deadline_misses",
        "faults",
        "wake_latency_us",
        "loop_latency_us",
        "cycles_late",
        "cycles_missed",
        "topics",
    ] {
        assert!(json.get(key).is_some(), "{key}");
    }
    assert_eq!(json["topics"][TOPIC_SENSOR]["gaps"], 3);
}

#[test]
fn when_plots_are_written_expect_five_labelled_svg_files() {
    let dir = Scratch::new("plots");
    let path = dir.path("run.mcap");
    write_synthetic(
        &path,
        &Synthetic {
            cycles: 7000,
            ..Synthetic::default()
        },
    );
    let (_, figures) = recorder::report::build(&path, true).unwrap();
    let f = figures.expect("the figures' data");
    let files = recorder::plots::write_plots(
        &dir.path("plots"),
        &f.data,
        &f.wake,
        &f.loop_latency,
        f.torque_limit_nm,
    )
    .unwrap();
    assert_eq!(files.len(), 5);
    for f in files {
        let svg = std::fs::read_to_string(&f).unwrap();
        assert!(svg.starts_with("<svg"), "{}", f.display());
        assert!(
            svg.contains("(s)") || svg.contains("(us)"),
            "{}",
            f.display()
        );
    }
    let torques = std::fs::read_to_string(dir.path("plots/torques.svg")).unwrap();
    assert!(torques.contains("23 N m limit"));
}

#[test]
fn when_file_is_cut_in_the_middle_expect_recover_to_keep_complete_chunks() {
    let dir = Scratch::new("recover");
    let path = dir.path("run.mcap");
    let s = Synthetic {
        cycles: 4000,
        flush_every: 500,
        ..Synthetic::default()
    };
    write_synthetic(&path, &s);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();

    let err = recorder::reader::read_log(&cut).unwrap_err();
    assert!(
        matches!(err, recorder::reader::ReadError::Truncated { .. }),
        "{err}"
    );

    let out = dir.path("fixed.mcap");
    let summary = recorder::recover::recover(&cut, &out).unwrap();
    assert!(!summary.input_was_complete);
    assert!(summary.messages > 0);
    let fixed = recorder::reader::read_log(&out).unwrap();
    assert!(fixed.complete);
    assert_eq!(fixed.messages, summary.messages);
    // Every complete chunk is kept: at 500-cycle flushes, at least the first half of the
    // cycles survive a cut at 60 % of the bytes, with no gap.
    let n = fixed.controller_state.len() as u64;
    assert!(n >= 1500, "{n}");
    assert_eq!(
        recorder::report::seq_gaps(fixed.controller_state.iter().map(|r| r.seq)),
        0
    );
    assert!(fixed.metadata.contains_key("delta.run"));
    assert!(
        fixed
            .metadata
            .contains_key(recorder::recover::METADATA_RECOVERED)
    );
    assert!(summary.span_s() > 1.0);
    assert_eq!(fixed.index_problems, Vec::<String>::new());
}

#[test]
fn when_metadata_and_flushes_come_before_and_between_messages_expect_every_chunk_indexed_and_bounded()
 {
    let dir = Scratch::new("indexes");
    let path = dir.path("run.mcap");
    write_synthetic(
        &path,
        &Synthetic {
            cycles: 3000,
            flush_every: 250,
            ..Synthetic::default()
        },
    );
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(
        recorder::reader::index_problems(&bytes),
        Vec::<String>::new()
    );
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert!(
        summary.chunk_indexes.len() >= 12,
        "{}",
        summary.chunk_indexes.len()
    );
    let stats = summary.stats.expect("statistics");
    // The lockstep clock of the synthetic log starts at this epoch time.
    assert_eq!(stats.message_start_time, 1_700_000_000_000_000_000);
    let report =
        recorder::report::build_report("run.mcap", &recorder::reader::read_log(&path).unwrap());
    assert!(report.index_problems.is_empty());
}

#[test]
fn when_a_chunk_holds_only_channels_expect_index_problems_to_name_it() {
    // What the recorder wrote before: schemas and channels in a chunk of their own, closed by
    // a metadata record. Foxglove Studio refuses such a file.
    let dir = Scratch::new("badchunk");
    let path = dir.path("bad.mcap");
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .create(std::io::BufWriter::new(
            std::fs::File::create(&path).unwrap(),
        ))
        .unwrap();
    let schema = w.add_schema("s", "jsonschema", b"{}").unwrap();
    let ch = w
        .add_channel(schema, "/t", "json", &BTreeMap::new())
        .unwrap();
    w.write_metadata(&mcap::records::Metadata {
        name: "m".into(),
        metadata: BTreeMap::new(),
    })
    .unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 1_700_000_000_000_000_000,
            publish_time: 1_700_000_000_000_000_000,
        },
        b"{}",
    )
    .unwrap();
    w.finish().unwrap();
    drop(w);
    let problems = recorder::reader::index_problems(&std::fs::read(&path).unwrap());
    assert!(
        problems.iter().any(|p| p == "chunk 0 has no message index"),
        "{problems:?}"
    );
    assert!(
        problems
            .iter()
            .any(|p| p.starts_with("chunk 0 holds no message")),
        "{problems:?}"
    );
}

#[test]
fn when_file_is_not_mcap_expect_not_mcap_error() {
    let dir = Scratch::new("notmcap");
    let path = dir.path("x.mcap");
    std::fs::write(&path, b"hello, this is not an MCAP file at all").unwrap();
    let err = recorder::reader::read_log(&path).unwrap_err();
    assert!(
        matches!(err, recorder::reader::ReadError::NotMcap { .. }),
        "{err}"
    );
    let empty = dir.path("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let err = recorder::reader::read_log(&empty).unwrap_err();
    assert!(
        matches!(err, recorder::reader::ReadError::Empty { .. }),
        "{err}"
    );
    assert!(recorder::recover::recover(&empty, &dir.path("o.mcap")).is_err());
}

#[test]
fn when_cycles_are_late_or_missed_expect_each_attributed_to_its_stage_in_the_report() {
    use delta_rt::attribution::Stage;
    let dir = Scratch::new("attribution");
    let path = dir.path("run.mcap");
    let late = vec![
        (10, Stage::PlantWake, 700_000),
        (20, Stage::ControllerWake, 900_000),
        (21, Stage::ControllerWake, 600_000),
        (30, Stage::SensorHop, 650_000),
        (40, Stage::Compute, 800_000),
        (50, Stage::CommandHop, 2_000_000),
        // Within the deadline (500 us): not late, not counted.
        (60, Stage::Compute, 200_000),
    ];
    let s = Synthetic {
        late: late.clone(),
        // 70: the sample never came; 80: it came, the controller never answered.
        skip_sensor: vec![70],
        missed: vec![70, 80],
        unseen_late: 3,
        ..Synthetic::default()
    };
    write_synthetic(&path, &s);
    // The supervisor counts 6 + 3 late and 2 missed: the report attributes the 8 in the
    // stamps and puts the 3 it cannot see in run_ended.
    let contents = recorder::reader::read_log(&path).unwrap();
    let sut = recorder::report::build_report("run.mcap", &contents);
    let c = sut.late_by_stage;
    assert_eq!(c.get(Stage::PlantWake), 1 + 1, "{c:?}");
    assert_eq!(c.get(Stage::ControllerWake), 2 + 1, "{c:?}");
    assert_eq!(c.get(Stage::SensorHop), 1, "{c:?}");
    assert_eq!(c.get(Stage::Compute), 1, "{c:?}");
    assert_eq!(c.get(Stage::CommandHop), 1, "{c:?}");
    assert_eq!(c.get(Stage::RunEnded), 3, "{c:?}");
    assert_eq!(c.total(), sut.deadline_misses, "{c:?}");
    let json = serde_json::to_value(&sut).unwrap();
    assert_eq!(json["late_by_stage"]["controller_wake"], 3);
    let text = recorder::report::render_text(&sut);
    assert!(
        text.contains("misses come mostly from: controller wake (3 of"),
        "{text}"
    );
}

#[test]
fn when_cycles_are_late_or_missed_expect_the_undisturbed_rmse_to_leave_out_their_recovery() {
    use delta_rt::attribution::Stage;
    let dir = Scratch::new("undisturbed");
    let path = dir.path("run.mcap");
    let s = Synthetic {
        // 300: late (800 us); 700: missed (no controller state); 1200: within the deadline.
        late: vec![
            (300, Stage::Compute, 800_000),
            (1200, Stage::Compute, 100_000),
        ],
        missed: vec![700],
        fault_at: None,
        unseen_late: 0,
        ..Synthetic::default()
    };
    write_synthetic(&path, &s);
    let contents = recorder::reader::read_log(&path).unwrap();
    let sut = recorder::report::build_report("run.mcap", &contents);
    // Left out: the start and the 100 cycles after it, and each disturbed cycle with its 100.
    let r = recorder::report::RECOVERY_CYCLES;
    let kept: Vec<u64> = (0..s.cycles)
        .filter(|k| [0, 300, 700].iter().all(|d| !(*d..=d + r).contains(k)))
        .collect();
    let sum_sq: f64 = kept
        .iter()
        .map(|&k| errors(k).0.iter().map(|e| e * e).sum::<f64>())
        .sum();
    let want_mm = (sum_sq / kept.len() as f64).sqrt() * 1e3;
    assert_eq!(sut.undisturbed_samples, kept.len() as u64);
    let got = sut.rmse_t_undisturbed_mm.expect("undisturbed RMSE");
    assert!((got - want_mm).abs() < 1e-12, "{got} vs {want_mm}");
    assert_ne!(sut.rmse_t_mm, Some(got), "the whole run's differs");
    let text = recorder::report::render_text(&sut);
    assert!(text.contains("undisturbed  RMSE_T"), "{text}");
}
