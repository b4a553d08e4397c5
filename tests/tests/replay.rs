//! `supervisor replay`: a recorded run's samples through the controller again. Lockstep and
//! realtime logs replay bit-identically, in this process and through the real `controller`
//! process (`--through-processes`, stale and skipped cycles included); a changed gain changes
//! the commands by exactly what the law says, with the right sign, and both paths find the
//! same first difference; bad or partial logs get a clear answer.

use std::path::Path;
use std::process::Command;

use delta_core::config::StackConfig;
use delta_tests::{TempDir, bin, config_file, record_run, recorder_report, unique_instance};
use serde_json::Value;

/// Records a run of `duration_s` with `extra` arguments into `log`.
fn record(log: &Path, clock: &str, duration_s: &str, extra: &[&str]) -> delta_tests::RunResult {
    let instance = unique_instance("rpl");
    let res = record_run(clock, duration_s, &instance, log, extra);
    // A realtime run on this VM may latch a fault on a host stall; the log is still a log.
    assert!(res.code == 0 || clock == "realtime", "{}", res.stderr);
    assert!(log.exists(), "no log written: {}", res.stderr);
    res
}

/// The cycles of a log (`recorder report`): the run's phases around its task included.
fn log_cycles(log: &Path) -> u64 {
    recorder_report(log)["cycles"]
        .as_u64()
        .expect("the log's cycles")
}

/// `supervisor replay LOG ARGS --json`: (exit code, JSON or null, stderr).
fn replay(log: &Path, args: &[&str]) -> (i32, Value, String) {
    let out = Command::new(bin("supervisor"))
        .arg("replay")
        .arg(log)
        .args(args)
        .arg("--json")
        .output()
        .expect("run supervisor replay");
    let json = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
    (
        out.status.code().unwrap_or(-1),
        json,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn assert_bit_identical(log: &Path) {
    assert_bit_identical_with(log, &[]);
}

/// `replay LOG ARGS` is exit 0 with every command bit-identical; returns its JSON.
fn assert_bit_identical_with(log: &Path, args: &[&str]) -> Value {
    let (code, j, err) = replay(log, args);
    assert_eq!(code, 0, "{j} {err}");
    let n = j["cycles_compared"].as_u64().expect("cycles_compared");
    assert!(n > 0, "{j}");
    assert_eq!(j["identical"], n, "{j}");
    assert_eq!(j["first_mismatch"], Value::Null);
    assert_eq!(j["rms_diff_nm"], serde_json::json!([0.0, 0.0, 0.0]));
    j
}

const THROUGH: &[&str] = &["--through-processes"];

/// The replay through the controller process: bit-identical, and the same report as the
/// in-process replay but for the path.
fn assert_through_processes_as_in_process(log: &Path) -> Value {
    let through = assert_bit_identical_with(log, THROUGH);
    let inproc = assert_bit_identical_with(log, &[]);
    assert_eq!(through["path"], "through-processes");
    assert_eq!(inproc["path"], "in-process");
    assert_eq!(inproc["controller_process"], Value::Null);
    let p = &through["controller_process"];
    assert_eq!(
        (&p["exit_code"], &p["signal"]),
        (&Value::from(0), &Value::Null),
        "{through}"
    );
    assert_eq!(
        p["samples_answered"], through["cycles_stepped"],
        "{through}"
    );
    assert_eq!(p["loop_cycles"], through["cycles_stepped"], "{through}");
    let mut a = through.clone();
    let mut b = inproc;
    for k in ["path", "controller_process"] {
        a[k] = Value::Null;
        b[k] = Value::Null;
    }
    assert_eq!(a, b);
    println!("REPLAY through processes: {through}");
    through
}

#[test]
fn when_lockstep_log_is_replayed_expect_every_command_bit_identical() {
    let dir = TempDir::new("lockstep");
    let log = dir.path("run.mcap");
    record(&log, "lockstep", "2", &[]);
    assert_bit_identical(&log);
    let (_, j, _) = replay(&log, &[]);
    assert_eq!(j["cycles_compared"], log_cycles(&log), "{j}");
}

#[test]
fn when_realtime_log_is_replayed_expect_every_command_bit_identical() {
    let dir = TempDir::new("realtime");
    let log = dir.path("run.mcap");
    record(&log, "realtime", "2", &[]);
    assert_bit_identical(&log);
}

#[test]
fn when_lockstep_log_is_replayed_through_processes_expect_every_command_bit_identical() {
    let dir = TempDir::new("lockstep-ipc");
    let log = dir.path("run.mcap");
    record(&log, "lockstep", "2", &[]);
    let j = assert_through_processes_as_in_process(&log);
    let cycles = log_cycles(&log);
    assert_eq!(j["cycles_compared"], cycles, "{j}");
    assert_eq!(j["cycles_stepped"], cycles, "{j}");
    // The lockstep loop ran its whole length and ended by itself.
    assert_eq!(j["controller_process"]["ended"], "finished");
    assert_eq!(j["controller_process"]["not_replayed"], Value::Null);
}

#[test]
fn when_realtime_log_is_replayed_through_processes_expect_every_command_bit_identical() {
    let dir = TempDir::new("realtime-ipc");
    let log = dir.path("run.mcap");
    record(&log, "realtime", "2", &[]);
    let j = assert_through_processes_as_in_process(&log);
    // What the process did not run again is said.
    let note = j["controller_process"]["not_replayed"]
        .as_str()
        .unwrap_or("");
    assert!(note.contains("realtime loop"), "{j}");
}

#[test]
fn when_realtime_log_has_stale_and_skipped_cycles_expect_them_replayed_through_processes() {
    // The controller sleeps 5 ms once (the cycles it sleeps through are skipped), and the
    // plant stops publishing at cycle 1500 (every later cycle is stale: the last command held).
    // The monitors not under test relaxed (the deadline, the run of misses, the controller's
    // silence, the plant's watchdog), so that a stall of this VM's host does not end the run
    // before the injections; the plant's silence keeps its default: it ends the run after
    // the plant stopped publishing.
    let faults = config_file(
        "rpl-faults",
        "[safety]\ndeadline_us = 5000\nmax_consecutive_misses = 100\ncontroller_timeout_ms = 200\n\
         [plant]\nwatchdog_periods = 200\n\
         [fault_injection]\ncontroller_stall_at_cycle = 500\ncontroller_stall_ms = 5\n\
         plant_stop_publishing_at_cycle = 1500\n",
    );
    let dir = TempDir::new("realtime-stale");
    let log = dir.path("run.mcap");
    let cfg = faults.path_str();
    // A run the machine faulted before the plant stopped publishing (a timing fault the stack
    // counted) is recorded again; any other fault fails the test.
    delta_tests::conclusive("replay stale and skipped", |_| {
        let r = record(
            &log,
            "realtime",
            "2",
            &["--config", &cfg, "--allow-fault-injection"],
        );
        match r
            .json
            .as_ref()
            .and_then(|j| delta_tests::preempted_before(j, 1500, &[]))
        {
            Some(why) => delta_tests::Attempt::Preempted(why),
            None => delta_tests::Attempt::Conclusive(()),
        }
    });
    let j = assert_through_processes_as_in_process(&log);
    let n = |k: &str| j[k].as_u64().unwrap_or_else(|| panic!("{k} in {j}"));
    assert!(n("cycles_held") > 0, "no stale cycle: {j}");
    assert!(n("cycles_without_record") > 0, "no skipped cycle: {j}");
    assert_eq!(n("cycles_stepped") + n("cycles_held"), n("cycles_compared"));
    // Fewer samples than the run's cycles: the process was stopped after the last one.
    assert_eq!(j["controller_process"]["ended"], "stopped", "{j}");
}

/// Reads the side-by-side records of a replay's `--record` output.
fn replayed_cycles(out: &Path) -> Vec<Value> {
    let bytes = std::fs::read(out).expect("replay output");
    mcap::MessageStream::new(&bytes)
        .expect("an MCAP file")
        .map(|m| {
            let m = m.expect("a message");
            assert_eq!(m.channel.topic, "/replay/torque_cmd");
            serde_json::from_slice(&m.data).expect("JSON")
        })
        .collect()
}

#[test]
fn when_ff_k1_is_raised_expect_commands_to_differ_by_dk1_times_s_with_its_sign() {
    let dir = TempDir::new("gain");
    let log = dir.path("ff.mcap");
    record(&log, "lockstep", "1", &["--controller", "ff-st-smc"]);
    let dk1 = 0.5;
    let overlay = dir.path("k1.toml");
    let base_k1 = 0.25; // control.ff_st_smc.k1 of the embedded defaults, which the run used
    std::fs::write(
        &overlay,
        format!("[control.ff_st_smc]\nk1 = {}\n", base_k1 + dk1),
    )
    .expect("overlay");
    let out = dir.path("whatif.mcap");
    let (code, j, err) = replay(
        &log,
        &[
            "--config",
            overlay.to_str().expect("utf-8"),
            "--record",
            out.to_str().expect("utf-8"),
        ],
    );
    assert_eq!(code, 0, "a what-if differs by design: {err}");
    assert_eq!(j["what_if"], true);
    let cycles = replayed_cycles(&out);
    assert_eq!(cycles.len() as u64, log_cycles(&log));
    // Identical exactly where s is 0 on every joint (the hold's first cycles, the robot at rest
    // on its reference): K1 s is the only difference.
    let at_rest = cycles
        .iter()
        .filter(|c| (0..3).all(|i| c["s_radps"][i].as_f64() == Some(0.0)))
        .count();
    assert_eq!(j["identical"], at_rest as u64, "{j}");
    assert!(at_rest < cycles.len() / 10, "{at_rest} of {}", cycles.len());
    let mut signed = 0;
    for c in &cycles {
        for i in 0..3 {
            let s = c["s_radps"][i].as_f64().expect("s");
            let d = c["diff_nm"][i].as_f64().expect("diff");
            // tau = ... + K1 s + K2 |s|^1/2 sign(s) + w: only K1 changed, and s, w and the
            // feedforward are the same on the same measurements.
            assert!(
                (d - dk1 * s).abs() <= 1e-9 * (1.0 + (dk1 * s).abs()),
                "cycle {}: diff {d} vs dK1 s {}",
                c["seq"],
                dk1 * s
            );
            if s.abs() > 1e-6 {
                assert_eq!(d.signum(), s.signum(), "cycle {}", c["seq"]);
                signed += 1;
            }
        }
    }
    assert!(signed > 1000, "too few cycles with s away from 0: {signed}");
}

/// Copies `src` to `dst` without the topics `drop_topics` and with `edit` applied to the
/// metadata records (return false to drop one).
fn rewrite(
    src: &Path,
    dst: &Path,
    drop_topics: &[&str],
    edit: impl Fn(&mut mcap::records::Metadata) -> bool,
) {
    let bytes = std::fs::read(src).expect("source log");
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .create(std::io::BufWriter::new(
            std::fs::File::create(dst).expect("create"),
        ))
        .expect("writer");
    for rec in mcap::read::LinearReader::new(&bytes).expect("reader") {
        if let mcap::records::Record::Metadata(mut m) = rec.expect("record")
            && edit(&mut m)
        {
            w.write_metadata(&m).expect("metadata");
        }
    }
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        if !drop_topics.contains(&m.channel.topic.as_str()) {
            w.write(&m).expect("write");
        }
    }
    w.finish().expect("finish");
}

#[test]
fn when_the_logged_gain_is_not_the_one_that_ran_expect_exit_1_and_one_first_mismatch_on_both_paths()
{
    let dir = TempDir::new("tampered");
    let log = dir.path("run.mcap");
    record(&log, "lockstep", "1", &[]);
    // The log says k1 + 0.5 for the gain that made its commands: a regression check (not a
    // what-if) that must fail, at the same cycle with the same numbers on both paths.
    let tampered = dir.path("tampered.mcap");
    rewrite(&log, &tampered, &[], |m| {
        if m.name == "delta.run" {
            let text = &m.metadata["config_toml"];
            let mut cfg = StackConfig::from_toml_str(text, None).expect("the log's config");
            cfg.control.aff_st_smc.gains.k1 += 0.5;
            m.metadata
                .insert("config_toml".into(), cfg.to_toml_string());
        }
        true
    });
    let (code_in, inproc, err) = replay(&tampered, &[]);
    assert_eq!(code_in, 1, "{inproc} {err}");
    let (code, through, err) = replay(&tampered, THROUGH);
    assert_eq!(code, 1, "{through} {err}");
    assert_eq!(through["what_if"], false);
    assert_ne!(through["first_mismatch"], Value::Null, "{through}");
    assert_eq!(through["first_mismatch"], inproc["first_mismatch"]);
    assert_eq!(through["identical"], inproc["identical"]);
    assert_eq!(through["rms_diff_nm"], inproc["rms_diff_nm"]);
    println!("MISMATCH through processes: {}", through["first_mismatch"]);
}

#[test]
fn when_log_is_bad_or_partial_expect_a_clear_answer() {
    let dir = TempDir::new("bad");
    let log = dir.path("run.mcap");
    record(&log, "lockstep", "1", &[]);

    let not_mcap = dir.path("not.mcap");
    std::fs::write(&not_mcap, b"this is not a log").expect("write");
    for args in [&[][..], THROUGH] {
        let (code, _, err) = replay(&not_mcap, args);
        assert_eq!(code, 2);
        assert!(err.contains("not an MCAP file"), "{err}");
    }

    let no_config = dir.path("noconfig.mcap");
    rewrite(&log, &no_config, &[], |m| m.name != "delta.run");
    for args in [&[][..], THROUGH] {
        let (code, _, err) = replay(&no_config, args);
        assert_eq!(code, 2);
        assert!(err.contains("no configuration in the log"), "{err}");
    }

    let no_states = dir.path("nostates.mcap");
    rewrite(
        &log,
        &no_states,
        &["/delta/controller_state", "/delta/torque_cmd"],
        |_| true,
    );
    for args in [&[][..], THROUGH] {
        let (code, _, err) = replay(&no_states, args);
        assert_eq!(code, 2);
        assert!(err.contains("no /delta/controller_state messages"), "{err}");
    }

    let other_layout = dir.path("other.mcap");
    rewrite(&log, &other_layout, &[], |m| {
        if m.name == "delta.run" {
            m.metadata.insert(
                "payload_types".into(),
                "delta_rt.SensorSample.v0,delta_rt.TorqueCmd.v0".into(),
            );
        }
        true
    });
    for args in [&[][..], THROUGH] {
        let (code, _, err) = replay(&other_layout, args);
        assert_eq!(code, 2);
        assert!(err.contains("payload types"), "{err}");
    }

    // An overlay that does not validate: refused before any process is started.
    let bad_overlay = dir.path("bad.toml");
    std::fs::write(&bad_overlay, "[control]\nlambda_per_s = -1.0\n").expect("write");
    let overlay = bad_overlay.to_str().expect("utf-8");
    let (code, _, err) = replay(&log, &["--through-processes", "--config", overlay]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("lambda_per_s"), "{err}");
    assert!(
        !err.contains("controller done"),
        "a controller was started: {err}"
    );

    // Cut at 40 % of its bytes and not recovered: the complete chunks are replayed, said so.
    let bytes = std::fs::read(&log).expect("log");
    let cut = dir.path("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 4 / 10]).expect("write");
    let (code, j, err) = replay(&cut, &[]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(j["partial"], true, "{j}");
    assert!(
        j["partial_reason"]
            .as_str()
            .is_some_and(|r| r.contains("cut short")),
        "{j}"
    );
    let n = j["cycles_compared"].as_u64().expect("n");
    assert!(n > 0 && n < log_cycles(&log), "{j}");
    assert_eq!(j["identical"], n);
    // Through the process: the same part, and the process stopped after its last sample.
    let (code, t, err) = replay(&cut, THROUGH);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        (&t["partial"], &t["identical"]),
        (&Value::Bool(true), &j["identical"])
    );
    assert_eq!(t["controller_process"]["ended"], "stopped", "{t}");
}
