//! A long realtime run loses nothing and grows nothing (issue 23): the stack recorded, one
//! live-view client reading every topic at full rate and one that stops reading, for minutes.
//!
//! Asserted (never a timing):
//! - published = recorded on every topic: the recorder's own counts (lost 0 on every topic,
//!   its received = each publisher's end-of-run count of what it published), and the log's
//!   records (their `published` counts have no gap, `recorder report`);
//! - every process (supervisor, controller, plant_sim, recorder) has, near the end, the open
//!   file descriptors and iceoryx2 shared-memory segments it had 10 s into the run, and an RSS
//!   no more than [`RSS_GROWTH_KIB`] above it;
//! - the log is complete, its indexes as Foxglove needs them, and it opens in Foxglove Studio
//!   (the kit) with every panel drawn;
//! - the stalled client's drops are counted, the reading client's messages all decode.
//!
//! Printed (the figures of docs/BENCHMARKS.md): published and recorded per topic, the
//! resources at start and end, the log's size per minute, deadline misses per minute.
//!
//! The first test runs [`CI_SOAK_S`] (`.ci/run`); the 10-minute run of the documentation is
//! `cargo test --release -p delta_tests --test soak -- --ignored --nocapture 10_minutes`
//! (`DELTA_SOAK_S` overrides either duration). The hour of issue 30, its log split every 10
//! minutes (the recorder's RSS is then bounded by one file, not the run):
//! `cargo test --release -p delta_tests --test soak -- --ignored --nocapture an_hour`
//! (`DELTA_SOAK_SPLIT_S` sets the file length of any of them, s; 0: one file).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use delta_tests::foxglove_kit::assert_plays_in_foxglove;
use delta_tests::live_client::{counting_client, free_address, stalled_client};
use delta_tests::{
    TempDir, child_named, eventually, recorder_report, spawn_with_config, unique_instance,
};
use serde_json::Value;

/// Length of the CI soak, s.
const CI_SOAK_S: f64 = 120.0;

/// Most an RSS may grow between the two samples, KiB: the allocator's and the kernel's page
/// accounting move by a few pages; a leak of a few bytes per cycle over minutes does not fit.
const RSS_GROWTH_KIB: u64 = 4096;

/// The monitors relaxed so that the machine's stalls (this 2-core VM, other builds beside it)
/// do not end the run: the subject is what the run keeps and holds, not the monitors (the same
/// settings as the 10-minute recorder measurement of docs/RECORDER.md). Every live topic at
/// full rate, small client queues (the stalled client fills its own within seconds).
const SOAK_CONFIG: &str = "[safety]\ndeadline_us = 5000\nmax_consecutive_misses = 1000\n\
    controller_timeout_ms = 2000\nsensor_timeout_ms = 2000\nlimit_tolerance_nm = 1000.0\n[safety.motion]\n\
    following_error_rad = 0.5\ntorque_rate_max_nm_per_s = 1000000.0\n[plant]\nwatchdog_periods = 1001\n\
    [live]\nsensor_hz = 1000.0\ntorque_cmd_hz = 1000.0\ntorque_hz = 1000.0\n\
    controller_state_hz = 1000.0\nsupervisor_state_hz = 1000.0\nclient_queue_messages = 64\n";

/// What one process holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Held {
    rss_kib: u64,
    fds: u64,
    shm_segments: u64,
}

/// RSS (VmRSS), open descriptors and distinct `/dev/shm/iox2_*` mappings of `pid`.
fn held(pid: u32) -> Option<Held> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kib = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).ok()?;
    let shm: std::collections::BTreeSet<&str> = maps
        .lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| p.starts_with("/dev/shm/iox2"))
        .collect();
    Some(Held {
        rss_kib,
        fds,
        shm_segments: shm.len() as u64,
    })
}

/// The stack's processes now: name -> pid.
fn processes(sup_pid: u32) -> BTreeMap<&'static str, u32> {
    let mut m = BTreeMap::from([("supervisor", sup_pid)]);
    for name in ["controller", "plant_sim", "recorder"] {
        if let Some(pid) = child_named(sup_pid, name) {
            m.insert(name, pid);
        }
    }
    m
}

fn snapshot(pids: &BTreeMap<&'static str, u32>) -> BTreeMap<&'static str, Held> {
    pids.iter()
        .filter_map(|(n, p)| held(*p).map(|h| (*n, h)))
        .collect()
}

/// `split_s`: the log's file length (`recorder.max_file_duration_s`; 0: one file).
fn soak(duration_s: f64, split_s: f64) {
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let duration_s = env("DELTA_SOAK_S").unwrap_or(duration_s);
    let split_s = env("DELTA_SOAK_SPLIT_S").unwrap_or(split_s);
    let inst = unique_instance("soak");
    let dir = TempDir::new(&inst);
    // A split run is the folder `soak/` (`soak_0.mcap`, ..., `manifest.json`).
    let log = dir.path(if split_s > 0.0 { "soak" } else { "soak.mcap" });
    let log_s = dir.path("soak.mcap").display().to_string();
    let addr = free_address();
    let addr_s = addr.to_string();
    let config = format!(
        "[run]\nduration_s = {duration_s:.1}\n{SOAK_CONFIG}[recorder]\nmax_file_duration_s = \
         {split_s:.1}\n"
    );
    let started = Instant::now();
    let (sup, _cfg) = spawn_with_config(&inst, &config, &["--record", &log_s, "--live", &addr_s]);
    let reading = counting_client(addr);
    let stalled = stalled_client(addr);
    let sup_pid = sup.pid();
    assert!(
        eventually(Duration::from_secs(30), || processes(sup_pid).len() == 4),
        "the stack did not start: {:?}",
        processes(sup_pid)
    );
    let pids = processes(sup_pid);
    // T0 is 1 s after the start; 10 s into the run the buffers, the live view's queues and
    // both clients are in their steady state.
    std::thread::sleep(Duration::from_secs(11));
    let start = snapshot(&pids);
    let end_at = Duration::from_secs_f64(1.0 + duration_s - 10.0);
    while started.elapsed() < end_at {
        std::thread::sleep(Duration::from_millis(500));
    }
    let end = snapshot(&pids);
    let res = sup.wait_result();
    let reading = reading.join().expect("the reading client");
    drop(stalled.join().expect("the stalled client"));
    let j = res.summary();
    assert!(
        j["faults"].as_array().is_some_and(Vec::is_empty),
        "the soak faulted: {} (deadline misses {})",
        j["faults"],
        j["deadline_misses"]
    );
    assert_eq!(res.code, 0, "{}", res.stderr);

    // Published = recorded.
    let rec = &j["recorder"];
    let topics: Vec<String> = rec["topics"]
        .as_array()
        .expect("topics")
        .iter()
        .map(|t| t.as_str().expect("a topic").to_owned())
        .collect();
    let at = |k: &str, i: usize| rec[k][i].as_u64().expect("a count");
    println!("SOAK {duration_s} s realtime, recorded, two live clients (one reading, one stalled)");
    println!("SOAK topic                      received      lost  never published");
    for (i, t) in topics.iter().enumerate() {
        println!(
            "SOAK   {t:<26}{:>10}{:>10}{:>17}",
            at("received", i),
            at("lost", i),
            at("never_published", i)
        );
    }
    for (i, t) in topics.iter().enumerate() {
        assert_eq!(
            at("lost", i),
            0,
            "{t}: samples published but not recorded: {rec}"
        );
    }
    let published = &j["published"];
    assert_eq!(
        Some(at("received", 0)),
        published["sensor"].as_u64(),
        "sensor: recorded vs the plant's published count: {rec} {published}"
    );
    for i in [1, 3] {
        assert_eq!(
            Some(at("received", i)),
            published["torque_cmd"].as_u64(),
            "{}: recorded vs the controller's published count: {rec} {published}",
            topics[i]
        );
    }
    let rep = recorder_report(&log);
    assert_eq!(rep["complete"], true, "{rep}");
    assert_eq!(rep["index_problems"], Value::Array(vec![]), "{rep}");
    for (i, t) in topics.iter().enumerate() {
        let logged = &rep["topics"][t];
        assert_eq!(logged["lost"], 0, "{t} in the log: {logged}");
        assert_eq!(
            logged["count"].as_u64(),
            Some(at("received", i)),
            "{t}: {logged}"
        );
    }

    // Nothing grows.
    for (name, s) in &start {
        let e = end
            .get(name)
            .unwrap_or_else(|| panic!("{name} gone before the end"));
        println!(
            "SOAK {name:<11} start: RSS {} KiB, {} fds, {} shm segments; end: RSS {} KiB, {} fds, \
             {} shm segments",
            s.rss_kib, s.fds, s.shm_segments, e.rss_kib, e.fds, e.shm_segments
        );
        assert!(
            e.rss_kib <= s.rss_kib + RSS_GROWTH_KIB,
            "{name}: RSS grew from {} to {} KiB",
            s.rss_kib,
            e.rss_kib
        );
        assert!(
            e.fds <= s.fds,
            "{name}: open descriptors {} -> {}",
            s.fds,
            e.fds
        );
        assert!(
            e.shm_segments <= s.shm_segments,
            "{name}: shared-memory segments {} -> {}",
            s.shm_segments,
            e.shm_segments
        );
    }
    assert_eq!(start.len(), 4, "every process measured: {start:?}");

    // The live view.
    let live = &rec["live"];
    assert!(
        live["client_dropped"].as_u64().is_some_and(|n| n > 0),
        "the stalled client's drops are counted: {live}"
    );
    assert_eq!(
        reading.undecodable, 0,
        "the reading client got messages that are not JSON"
    );
    for t in &topics[..5] {
        assert!(
            reading.per_topic.get(t).is_some_and(|n| *n > 0),
            "the reading client got nothing on {t}: {:?}",
            reading.per_topic
        );
    }

    // The log's size and the misses, as measured.
    let recording = &rec["recording"];
    let files = recording["files"].as_array().cloned().unwrap_or_default();
    let bytes: u64 = files.iter().filter_map(|f| f[1].as_u64()).sum();
    for f in &files {
        println!(
            "SOAK file {} {:.1} MB",
            f[0],
            f[1].as_u64().unwrap_or(0) as f64 / 1e6
        );
    }
    println!(
        "SOAK {} file(s), the longest close {} ms",
        files.len(),
        recording["max_close_ms"]
    );
    assert_eq!(recording["complete"], true, "{recording}");
    let minutes = duration_s / 60.0;
    let misses = j["deadline_misses"].as_u64().unwrap_or(0);
    println!(
        "SOAK log {:.1} MB for {duration_s} s: {:.1} MB per minute",
        bytes as f64 / 1e6,
        bytes as f64 / 1e6 / minutes
    );
    println!(
        "SOAK deadline misses {misses} (late {}, missed {}): {:.1} per minute",
        j["cycles_late"],
        j["cycles_missed"],
        misses as f64 / minutes
    );
    println!(
        "SOAK live view: reading client {:?}; {live}",
        reading.per_topic
    );

    if std::env::var("DELTA_SOAK_VIEWER").as_deref() == Ok("0") {
        // A way to skip the viewer: a 10-minute log (about 400 MB) opened in a minute or two on
        // the idle VM (docs/BENCHMARKS.md, 2026-12-24), but a loaded one took 20 minutes for
        // a 100 MB log.
        println!("SOAK the log was NOT opened in Foxglove Studio (DELTA_SOAK_VIEWER=0)");
    } else {
        assert_plays_in_foxglove(&log, &dir.path("view"));
        println!("SOAK the log opens in Foxglove Studio, every panel drawn");
    }
}

#[test]
fn when_a_recorded_realtime_run_with_live_clients_lasts_minutes_expect_nothing_lost_or_grown() {
    soak(CI_SOAK_S, 0.0);
}

#[test]
#[ignore = "10 minutes: the documented measurement (docs/BENCHMARKS.md)"]
fn when_the_soak_lasts_10_minutes_expect_nothing_lost_or_grown() {
    soak(600.0, 0.0);
}

#[test]
#[ignore = "an hour: the benchmark of issue 30 (docs/BENCHMARKS.md), for the lead to run"]
fn when_the_soak_lasts_an_hour_split_every_10_minutes_expect_nothing_lost_or_grown() {
    soak(3600.0, 600.0);
}
