//! The live view (`supervisor run --live`): a WebSocket client speaking the Foxglove WebSocket
//! protocol connects during a realtime run, subscribes to every advertised channel and checks
//! what is deterministic: every channel is received, the decimated topics carry exactly the
//! samples whose `seq` is a multiple of their configured decimation, the JSON decodes. A
//! client that stops reading loses messages (counted) and the recorder loses nothing. No
//! assertion on wall-clock rates or timing.

use std::collections::BTreeSet;

use delta_tests::live_client::{
    Received, TOPICS, connect, free_address, reading_client, subscribe_all,
};
use delta_tests::{Supervisor, TempFile, recorder_report, spawn_with_config, unique_instance};
use serde_json::Value;

/// The supervisor's timing monitors relaxed (deadline 5 ms, 100 consecutive misses, 200 ms of
/// the controller's or the plant's silence) and the plant's watchdog too: the subject is the
/// live view, not the monitors, and the 500 us default deadline is missed in bursts on a
/// loaded 2-core VM, whose host stalls a process for tens of ms now and then.
const RELAXED: &str = "[safety]\ndeadline_us = 5000\nmax_consecutive_misses = 100\n\
                       controller_timeout_ms = 200\nsensor_timeout_ms = 200\n\
                       [plant]\nwatchdog_periods = 200\n";

/// Asserts that `topic` carries only samples whose `seq` is a multiple of `decimation`, that
/// consecutive samples are `decimation` apart, and that the multiples missing between the
/// first and the last are at most `missing_allowed` (samples the recorder never received:
/// cycles the stack itself skipped, which its realtime peers miss too; the live view's drops).
fn assert_decimated(r: &Received, topic: &str, decimation: u64, missing_allowed: u64) {
    let mut seqs: Vec<u64> = r.messages[topic]
        .iter()
        .map(|m| {
            m["seq"]
                .as_u64()
                .unwrap_or_else(|| panic!("{topic}: no seq in {m}"))
        })
        .collect();
    // The gate may answer one sample twice (`/delta/torque`: the final torque off repeated
    // until the plant acknowledges it, at the end of every phased run): one seq, one step.
    seqs.dedup();
    assert!(seqs.len() >= 10, "{topic}: only {} messages", seqs.len());
    for s in &seqs {
        assert_eq!(
            s % decimation,
            0,
            "{topic}: seq {s} is not a multiple of {decimation}"
        );
    }
    let spacing: BTreeSet<u64> = seqs.windows(2).map(|w| w[1] - w[0]).collect();
    assert_eq!(
        spacing.first(),
        Some(&decimation),
        "{topic}: seq spacing {spacing:?}, configured decimation {decimation}"
    );
    let missing: u64 = seqs
        .windows(2)
        .map(|w| (w[1] - w[0]) / decimation - 1)
        .sum();
    assert!(
        missing <= missing_allowed,
        "{topic}: {missing} multiples of {decimation} missing, at most {missing_allowed} \
         explained by the stack's own gaps and the live view's drops"
    );
}

/// Samples of topic `i` (recorder order) the recorder never received (lost on the way, or
/// never published: cycles the stack skipped) plus those the live view dropped: the most a
/// client that reads can miss.
fn missing_allowed(j: &Value, i: usize) -> u64 {
    let rec = &j["recorder"];
    let live = &rec["live"];
    rec["lost"][i].as_u64().unwrap()
        + rec["never_published"][i].as_u64().unwrap()
        + live["queue_dropped"][i].as_u64().unwrap()
        + live["client_dropped"].as_u64().unwrap()
}

#[test]
fn when_clients_connect_during_a_realtime_run_expect_every_channel_at_its_decimation() {
    let inst = unique_instance("live");
    let addr = free_address();
    let addr_s = addr.to_string();
    // 1 kHz loop: decimations 20, 10, 5, 1 (full rate), 25; the scene every 33rd cycle.
    let config = format!(
        "[run]\nduration_s = 4.0\n{RELAXED}[live]\nsensor_hz = 50.0\ntorque_cmd_hz = 100.0\n\
         torque_hz = 200.0\ncontroller_state_hz = 1000.0\nsupervisor_state_hz = 40.0\n\
         scene_hz = 30.0\n"
    );
    let (sup, _cfg) = spawn_with_config(&inst, &config, &["--no-record", "--live", &addr_s]);
    let current = reading_client(addr, "foxglove.sdk.v1");
    let legacy = reading_client(addr, "foxglove.websocket.v1");
    let res = sup.wait_result();
    let current = current.join().expect("client foxglove.sdk.v1");
    let legacy = legacy.join().expect("client foxglove.websocket.v1");
    let j = res.summary();
    assert!(j["faults"].as_array().is_some_and(Vec::is_empty), "{j}");

    // Both names of the protocol are served, each answered under its own name.
    assert_eq!(current.subprotocol, "foxglove.sdk.v1");
    assert_eq!(legacy.subprotocol, "foxglove.websocket.v1");
    for (name, r) in [("sdk.v1", &current), ("websocket.v1", &legacy)] {
        let advertised: BTreeSet<&str> = r.topics.values().map(String::as_str).collect();
        assert_eq!(advertised, BTreeSet::from(TOPICS), "{name}");
        for t in TOPICS {
            assert!(
                r.messages.get(t).is_some_and(|m| !m.is_empty()),
                "{name}: nothing received on {t}; got {:?}",
                r.messages
                    .iter()
                    .map(|(k, v)| (k, v.len()))
                    .collect::<Vec<_>>()
            );
        }
        assert_eq!(r.undecodable, 0, "{name}: messages that are not JSON");
        assert_decimated(r, "/delta/sensor", 20, missing_allowed(j, 0));
        assert_decimated(r, "/delta/torque_cmd", 10, missing_allowed(j, 1));
        assert_decimated(r, "/delta/torque", 5, missing_allowed(j, 2));
        assert_decimated(r, "/delta/controller_state", 1, missing_allowed(j, 3));
        assert_decimated(r, "/delta/supervisor_state", 25, missing_allowed(j, 4));
        let tf = &r.messages["/tf"];
        assert!(
            tf.iter()
                .all(|m| m["transforms"].as_array().is_some_and(|a| a.len() == 5))
        );
        let scene = &r.messages["/delta/scene"];
        assert!(
            scene
                .iter()
                .all(|m| m["entities"].as_array().is_some_and(|a| !a.is_empty()))
        );
        println!(
            "LIVE {name}: {} channels, messages {:?}",
            r.topics.len(),
            r.messages
                .iter()
                .map(|(k, v)| (k, v.len()))
                .collect::<Vec<_>>()
        );
    }
    let live = &j["recorder"]["live"];
    assert_eq!(live["connections"], 2, "{live}");
    assert_eq!(
        j["recorder"]["log"],
        Value::Null,
        "--no-record writes no log"
    );
    assert_eq!(
        live["client_dropped"], 0,
        "clients that read lose nothing: {live}"
    );
    println!(
        "LIVE summary: {live}; deadline misses {}",
        j["deadline_misses"]
    );
}

#[test]
fn when_a_client_stops_reading_expect_its_drops_counted_and_the_recorder_unaffected() {
    let inst = unique_instance("live-stall");
    let addr = free_address();
    let addr_s = addr.to_string();
    let log = TempFile::new("live-stall", "mcap");
    let log_s = log.path_str();
    // Every topic at full rate, a small queue per client: a client that does not read fills
    // its socket buffers within seconds, then its queue.
    let config = format!(
        "[run]\nduration_s = 6.0\n{RELAXED}[live]\nsensor_hz = 1000.0\ntorque_cmd_hz = 1000.0\n\
         torque_hz = 1000.0\ncontroller_state_hz = 1000.0\nsupervisor_state_hz = 1000.0\n\
         client_queue_messages = 64\n"
    );
    let (sup, _cfg): (Supervisor, _) =
        spawn_with_config(&inst, &config, &["--record", &log_s, "--live", &addr_s]);
    let stalled = std::thread::spawn(move || {
        let (mut ws, _) = connect(addr, "foxglove.sdk.v1");
        subscribe_all(&mut ws);
        // Hold the connection open without reading until the server closes it.
        ws
    });
    let res = sup.wait_result();
    let ws = stalled.join().expect("stalled client");
    drop(ws);
    let j = res.summary();
    assert!(j["faults"].as_array().is_some_and(Vec::is_empty), "{j}");
    assert_eq!(res.code, 0, "{}", res.stderr);

    let rec = &j["recorder"];
    let live = &rec["live"];
    assert!(
        live["client_dropped"].as_u64().is_some_and(|n| n > 0),
        "a client that does not read must lose messages, counted: {live}"
    );
    // The recorder lost nothing of its own: it received exactly what each publisher says it
    // published (its seq gaps are samples the stack itself skipped, cycles a stalled loop
    // passed over). The gate's own gaps are not the measure: the gate is another subscriber
    // and can lose a sample the recorder got.
    let received = |i: usize| rec["received"][i].as_u64().unwrap();
    let published = &j["published"];
    assert_eq!(rec["topics"][0], "/delta/sensor");
    assert_eq!(rec["topics"][1], "/delta/torque_cmd");
    assert_eq!(rec["topics"][3], "/delta/controller_state");
    let sensor_published = published["sensor"].as_u64().expect("the plant's count");
    let cmd_published = published["torque_cmd"]
        .as_u64()
        .expect("the controller's count");
    assert_eq!(received(0), sensor_published, "{rec} {published}");
    assert_eq!(received(1), cmd_published, "{rec} {published}");
    assert_eq!(received(3), cmd_published, "{rec} {published}");
    // Counted by the recorder itself from the publishers' counts: nothing lost on any topic.
    let lost: Vec<u64> = (0..6).map(|i| rec["lost"][i].as_u64().unwrap()).collect();
    assert_eq!(lost, vec![0; 6], "{rec}");
    // The log has every sample the recorder received.
    let rep = recorder_report(log.path());
    assert_eq!(rep["complete"], true, "{rep}");
    assert_eq!(
        rep["topics"]["/delta/controller_state"]["count"], rec["received"][3],
        "{rep}"
    );
    println!(
        "LIVE stalled client: {} messages dropped for it; recorder lost {:?} (supervisor drops \
         {}); deadline misses {} (late {}, missed {})",
        live["client_dropped"],
        rec["lost"],
        j["drops"],
        j["deadline_misses"],
        j["cycles_late"],
        j["cycles_missed"]
    );
}
