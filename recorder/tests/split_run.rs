//! A split run (issue 30): each cycle in one file, each file whole, the run read as one by the
//! streaming readers (report, recover), its damaged files named, the disk budget kept.
//! Written through `recorder::split::RunWriter` as the recorder's loop writes (a drain at a
//! time, the gate's topic a drain behind), no stack needed.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::ops::ControlFlow;
use std::path::Path;

use common::*;
use delta_core::config::{BudgetAction, RecorderConfig};
use recorder::manifest::{MANIFEST_FILE, Manifest, RunStatus};
use recorder::reader::{Decoded, Item, ReadOptions};

fn split_every(seconds: f64) -> RecorderConfig {
    RecorderConfig {
        max_file_duration_s: Some(seconds),
        chunk_size_bytes: 64 * 1024,
        ..RecorderConfig::default()
    }
}

/// The cycle of a record of the cyclic topics, and its topic index.
fn cycle_of(d: &Decoded) -> Option<(usize, u64)> {
    Some(match d {
        Decoded::Sensor(r) => (0, r.seq),
        Decoded::TorqueCmd(r) => (1, r.seq),
        Decoded::Torque(r) => (2, r.seq),
        Decoded::ControllerState(r) => (3, r.seq),
        Decoded::SupervisorState(r) => (4, r.seq),
        _ => return None,
    })
}

fn manifest(dir: &Path) -> Manifest {
    Manifest::read(&dir.join(MANIFEST_FILE)).expect("a manifest")
}

fn bytes_in(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum()
}

#[test]
fn when_a_run_is_split_expect_each_cycle_in_exactly_one_file_and_each_file_whole() {
    let dir = Scratch::new("split-cycles");
    let (outcome, _) = write_run(&dir.path("night.mcap"), split_every(1.0), 5500, 50);
    let run = dir.path("night");
    assert_eq!(outcome.path, run);
    let m = manifest(&run);
    assert_eq!((m.status, m.clean), (RunStatus::Complete, true));
    assert!(m.files.len() >= 5, "{m:?}");
    // cycle -> the files holding any of its records
    let mut files_of: BTreeMap<u64, BTreeSet<u32>> = BTreeMap::new();
    let mut per_topic = [0u64; 5];
    for f in &m.files {
        assert_eq!(f.name, format!("night_{}.mcap", f.index));
        assert!(f.complete, "{f:?}");
        let path = run.join(&f.name);
        let mut meta = BTreeSet::new();
        let mut cycles = BTreeSet::new();
        let read = recorder::reader::stream_file(
            &f.name,
            recorder::reader::open_file(&path).unwrap(),
            ReadOptions::STRICT,
            |item| {
                match item {
                    Item::Metadata(md) => {
                        meta.insert(md.name.clone());
                    }
                    Item::Message(_, d) => {
                        if let Some((t, k)) = cycle_of(d) {
                            per_topic[t] += 1;
                            cycles.insert(k);
                            files_of.entry(k).or_default().insert(f.index);
                        }
                    }
                    Item::Problem { .. } => {}
                }
                ControlFlow::Continue(())
            },
        )
        .unwrap();
        assert!(read.complete, "{}", f.name);
        assert_eq!(read.index_problems, Vec::<String>::new(), "{}", f.name);
        // Opens on its own: the run's metadata and every channel are in it.
        for name in ["delta.run", "delta.split"] {
            assert!(meta.contains(name), "{}: {meta:?}", f.name);
        }
        let topics = recorder::reader::summary_counts(&path).expect("a summary");
        assert_eq!(topics.len(), 10, "{}: {topics:?}", f.name);
        assert_eq!(cycles.first().copied(), Some(f.first_cycle), "{}", f.name);
        assert_eq!(cycles.last().copied(), f.last_cycle, "{}", f.name);
    }
    // No sample lost at a split, none twice, and no cycle in two files.
    assert_eq!(per_topic, [5500; 5]);
    assert_eq!(files_of.len(), 5500);
    for (k, files) in &files_of {
        assert_eq!(files.len(), 1, "cycle {k} is in the files {files:?}");
    }
}

#[test]
fn when_a_split_run_is_reported_expect_the_figures_of_the_same_run_in_one_file() {
    let dir = Scratch::new("split-report");
    let (_, rmse) = write_run(&dir.path("one.mcap"), RecorderConfig::default(), 4000, 40);
    write_run(&dir.path("many.mcap"), split_every(0.7), 4000, 40);
    let (one, _) = recorder::report::build(&dir.path("one.mcap"), false).unwrap();
    let (many, _) = recorder::report::build(&dir.path("many"), false).unwrap();
    assert!((one.rmse_t_mm.unwrap() - rmse).abs() < 1e-12 * rmse);
    // The same figures to the last bit: the cycles are summed in the same order.
    assert_eq!(
        many.rmse_t_mm.map(f64::to_bits),
        one.rmse_t_mm.map(f64::to_bits)
    );
    assert_eq!(
        many.rmse_j_deg.map(f64::to_bits),
        one.rmse_j_deg.map(f64::to_bits)
    );
    assert_eq!(
        (many.cycles, many.metric_samples),
        (one.cycles, one.metric_samples)
    );
    assert_eq!(many.topics, one.topics);
    assert!(many.complete && !many.partial, "{:?}", many.problems);
    assert!(many.files.len() >= 5);
    assert_eq!(many.index_problems, Vec::<String>::new());
    // Through the manifest, the same.
    let (via, _) = recorder::report::build(&dir.path("many").join(MANIFEST_FILE), false).unwrap();
    assert_eq!(via.rmse_t_mm, many.rmse_t_mm);
}

#[test]
fn when_a_file_is_missing_cut_or_foreign_expect_it_named_and_the_rest_read() {
    let dir = Scratch::new("split-damage");
    write_run(&dir.path("a.mcap"), split_every(0.5), 4000, 40);
    write_run_as(
        &dir.path("b.mcap"),
        split_every(0.5),
        4000,
        40,
        "another-run",
    );
    let a = dir.path("a");
    let whole = recorder::report::build(&a, false).unwrap().0;
    std::fs::remove_file(a.join("a_1.mcap")).unwrap();
    let f2 = a.join("a_2.mcap");
    let bytes = std::fs::read(&f2).unwrap();
    std::fs::write(&f2, &bytes[..bytes.len() * 6 / 10]).unwrap();
    std::fs::copy(dir.path("b").join("b_3.mcap"), a.join("a_3.mcap")).unwrap();
    let (sut, _) = recorder::report::build(&a, false).unwrap();
    assert!(sut.partial && !sut.complete);
    let problems = sut.problems.join("\n");
    for (file, what) in [
        ("a_1.mcap", "missing"),
        ("a_2.mcap", "cut short"),
        ("a_3.mcap", "foreign: it belongs to run b"),
    ] {
        assert!(
            sut.problems
                .iter()
                .any(|p| p.starts_with(file) && p.contains(what)),
            "{file} {what}: {problems}"
        );
    }
    // The rest is read: the other files, and the cut file's complete chunks.
    assert!(
        sut.cycles > 0 && sut.cycles < whole.cycles,
        "{} of {}",
        sut.cycles,
        whole.cycles
    );
    let cut = sut.files.iter().find(|f| f.file == "a_2.mcap").unwrap();
    assert!(cut.messages > 0 && !cut.complete, "{cut:?}");
}

#[test]
fn when_the_last_file_is_cut_expect_recover_to_rebuild_it_and_rewrite_the_manifest() {
    let dir = Scratch::new("split-recover");
    write_run(&dir.path("k.mcap"), split_every(1.0), 3500, 50);
    let run = dir.path("k");
    let mut m = manifest(&run);
    let last = m.files.last().unwrap().clone();
    // As a killed recorder leaves it: the last file cut, its manifest entry still open.
    let path = run.join(&last.name);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() * 7 / 10]).unwrap();
    m.status = RunStatus::Recording;
    m.clean = false;
    m.files.last_mut().unwrap().complete = false;
    m.write(&run).unwrap();
    assert!(recorder::report::build(&run, false).unwrap().0.partial);

    let sut = recorder::recover::recover_run(&run).unwrap();
    assert_eq!(sut.repaired.len(), 1, "{sut:?}");
    assert_eq!(sut.repaired[0].name, last.name);
    assert!(sut.repaired[0].kept_as.is_file());
    let m = manifest(&run);
    assert_eq!((m.status, m.clean), (RunStatus::Recovered, false));
    assert!(m.files.iter().all(|f| f.complete), "{m:?}");
    assert!(
        m.recovered
            .as_deref()
            .is_some_and(|r| r.contains(&last.name))
    );
    let (rep, _) = recorder::report::build(&run, false).unwrap();
    assert!(rep.complete && !rep.partial, "{:?}", rep.problems);
    assert_eq!(rep.index_problems, Vec::<String>::new());
    assert_eq!(rep.topics["/delta/controller_state"].gaps, Some(0));
}

#[test]
fn when_the_budget_is_reached_with_delete_oldest_expect_the_oldest_files_deleted_within_it() {
    let dir = Scratch::new("split-ring");
    let cfg = RecorderConfig {
        max_total_size_mb: 2,
        on_budget: BudgetAction::DeleteOldest,
        chunk_size_bytes: 64 * 1024,
        ..RecorderConfig::default()
    };
    let (outcome, _) = write_run(&dir.path("ring.mcap"), cfg, 20_000, 50);
    let run = dir.path("ring");
    assert!(outcome.dropped_files > 0, "{outcome:?}");
    assert!(outcome.stop.is_none());
    assert!(
        bytes_in(&run) <= 2_000_000,
        "{} bytes on disk",
        bytes_in(&run)
    );
    let m = manifest(&run);
    assert_eq!(m.dropped.len() as u64, outcome.dropped_files);
    assert_eq!(m.files[0].index as usize, m.dropped.len());
    assert_eq!(m.files[0].first_cycle, outcome.first_cycle_kept);
    for f in &m.dropped {
        assert!(!run.join(&f.name).exists(), "{} still there", f.name);
    }
    // What is left is a whole run of its newest cycles.
    let (rep, _) = recorder::report::build(&run, false).unwrap();
    assert!(rep.complete && !rep.partial, "{:?}", rep.problems);
    assert_eq!(rep.topics["/delta/controller_state"].gaps, Some(0));
    assert_eq!(rep.dropped_files, outcome.dropped_files);
}

#[test]
fn when_the_budget_is_reached_with_stop_expect_the_recording_stopped_within_it_and_closed() {
    let dir = Scratch::new("split-stop");
    let cfg = RecorderConfig {
        max_total_size_mb: 2,
        max_file_size_mb: 1,
        chunk_size_bytes: 64 * 1024,
        ..RecorderConfig::default()
    };
    let (outcome, _) = write_run(&dir.path("stop.mcap"), cfg, 20_000, 50);
    let run = dir.path("stop");
    let stop = outcome.stop.clone().expect("the recording stopped");
    assert_eq!(stop.kind, "budget");
    assert!(stop.file_complete);
    assert!(stop.from_cycle > 0 && stop.from_cycle < 20_000, "{stop:?}");
    assert!(
        bytes_in(&run) <= 2_000_000,
        "{} bytes on disk",
        bytes_in(&run)
    );
    let m = manifest(&run);
    assert_eq!((m.status, m.clean), (RunStatus::Stopped, false));
    assert_eq!(
        m.stopped.as_ref().map(|s| s.from_cycle),
        Some(stop.from_cycle)
    );
    let (rep, _) = recorder::report::build(&run, false).unwrap();
    assert!(rep.complete, "{:?}", rep.problems);
    assert_eq!(rep.index_problems, Vec::<String>::new());
    // Every cycle before the stop is in the log.
    assert!(
        rep.cycles >= stop.from_cycle,
        "{} < {}",
        rep.cycles,
        stop.from_cycle
    );
}

#[test]
fn when_the_killed_recorder_had_just_opened_a_file_expect_recover_to_set_it_aside() {
    let dir = Scratch::new("split-empty");
    write_run(&dir.path("e.mcap"), split_every(1.0), 2500, 50);
    let run = dir.path("e");
    let m = manifest(&run);
    let next = format!("e_{}.mcap", m.files.len());
    // Opened, its first records written, no chunk yet; the manifest not rewritten.
    let first = std::fs::read(run.join(&m.files[0].name)).unwrap();
    std::fs::write(run.join(&next), &first[..100]).unwrap();
    let sut = recorder::recover::recover_run(&run).unwrap();
    assert_eq!(sut.repaired.len(), 0, "{sut:?}");
    assert_eq!(sut.set_aside.len(), 1, "{sut:?}");
    assert_eq!(sut.set_aside[0].0, next);
    assert!(!run.join(&next).exists() && sut.set_aside[0].1.is_file());
    let (rep, _) = recorder::report::build(&run, false).unwrap();
    assert!(rep.complete && !rep.partial, "{:?}", rep.problems);
}
