//! Fault injection through the real (release) processes: each test provokes one fault,
//! asserts on the reaction (final state, fault reason and cycle, torque limit kept) and PRINTS
//! the measured reaction delay (never asserts a timing: this shared VM stalls). Run with
//! `--nocapture` to see the figures:
//! `cargo test -p delta_tests --test faults -- --nocapture --test-threads 1 | grep -E 'FAULT|ATTEMPT'`.
//!
//! Realtime tests inject early (cycle 300, or a few hundred ms after T0), relax only the
//! monitors that are not under test, and run through [`conclusive`]: a run that the machine
//! faulted on its own before the injected fault is retried (at most
//! [`delta_tests::MAX_ATTEMPTS`], each attempt printed), and the test FAILS when no attempt got
//! to the injected fault. A fault latched at or after the injection that is not the expected
//! reaction fails the test.

use std::io::Read;
use std::time::{Duration, Instant};

use delta_tests::tap::Tap;
use delta_tests::{
    Attempt, RunResult, Supervisor, TempFile, alive, assert_torque_kept, child_named, children_of,
    conclusive, eventually, fault_reasons, first_fault, monotonic_ns, number_after, number_before,
    plant_t0_ns, preempted_before, preempted_by_other, recorder_recover, recorder_report,
    report_fault, run, run_with_config, send_signal, spawn_long_lockstep, spawn_with_config,
    stack_processes, unique_instance,
};
use serde_json::Value;

/// The cycle at which realtime faults are injected: early, so the machine has little time to
/// fault the run on its own first (T0 is 1 s after the start; cycle 300 is 0.3 s later).
const K: u64 = 300;

/// The supervisor's timing monitors relaxed as far as the plant's default watchdog (30
/// periods) allows (deadline 5 ms, 200 ms controller and sensor silence; the run of misses
/// stays 20, as `plant.watchdog_periods` must exceed it), for the test whose subject is the
/// watchdog.
const RELAXED_GATE: &str =
    "[safety]\ndeadline_us = 5000\ncontroller_timeout_ms = 200\nsensor_timeout_ms = 200\n";

/// The supervisor's timing monitors relaxed (deadline 5 ms, 100 consecutive misses, 200 ms
/// controller and sensor silence) and the plant's torque watchdog too (200 periods), for the
/// tests whose subject is none of them: on a loaded 2-core VM the 500 us default deadline is
/// missed in bursts, and the host stalls a process for tens of ms now and then
/// (docs/PLATFORM.md).
const RELAXED: &str = "[safety]\ndeadline_us = 5000\nmax_consecutive_misses = 100\n\
                       controller_timeout_ms = 200\nsensor_timeout_ms = 200\n\
                       [plant]\nwatchdog_periods = 200\n";

/// [`RELAXED`] but the plant's silence (`safety.sensor_timeout_ms`, default 50 ms): for the
/// test whose subject it is.
const RELAXED_BUT_PLANT_SILENCE: &str = "[safety]\ndeadline_us = 5000\n\
                                         max_consecutive_misses = 100\n\
                                         controller_timeout_ms = 200\n\
                                         [plant]\nwatchdog_periods = 200\n";

/// The miss monitor under test in the two stall tests: the default deadline (500 us), a run
/// of 50 consecutive misses latches; the controller's and the plant's silence timeouts and the
/// plant's watchdog (not under test) relaxed beyond the 100 ms stall.
const STALL_MONITORS: &str = "[safety]\nmax_consecutive_misses = 50\ncontroller_timeout_ms = 500\n\
                              sensor_timeout_ms = 500\n[plant]\nwatchdog_periods = 200\n";

/// Spawns a realtime stack with `config` and waits until its controller and plant run, then
/// until `settle` after T0 (the plant's `--t0-ns`, the supervisor's start time of the loops).
fn spawn_rt(
    instance: &str,
    duration: &str,
    config: &str,
    settle: Duration,
    extra: &[&str],
) -> (Supervisor, TempFile) {
    let mut args = vec!["--duration-s", duration];
    args.extend_from_slice(extra);
    let (mut sup, cfg) = spawn_with_config(instance, config, &args);
    let pid = sup.pid();
    let mut ended = false;
    let started = eventually(Duration::from_secs(20), || {
        ended = sup
            .child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(Some(_))));
        ended
            || (child_named(pid, "controller").is_some() && child_named(pid, "plant_sim").is_some())
    });
    let t0 = (!ended && started)
        .then(|| plant_t0_ns(pid, Duration::from_secs(10)))
        .flatten();
    let Some(t0) = t0 else {
        let r = sup.wait_result();
        panic!("the stack did not start: exit {}: {}", r.code, r.stderr);
    };
    let until = t0 + settle.as_nanos() as u64;
    while monotonic_ns() < until {
        std::thread::sleep(Duration::from_millis(2));
    }
    (sup, cfg)
}

#[test]
fn when_fault_injection_is_not_allowed_expect_refusal_exit_2() {
    let cfg = delta_tests::config_file(
        "refuse",
        "[fault_injection]\ncontroller_nan_at_cycle = 10\n",
    );
    let cfg_s = cfg.path_str();
    let inst = unique_instance("refuse");
    let sut = run(&[
        "run",
        "--clock",
        "lockstep",
        "--config",
        &cfg_s,
        "--instance",
        &inst,
        "--json",
    ]);
    assert_eq!(sut.code, 2, "{}", sut.stderr);
    assert!(
        sut.stderr.contains("--allow-fault-injection")
            && sut.stderr.contains("controller_nan_at_cycle"),
        "{}",
        sut.stderr
    );
    assert!(sut.json.is_none());
    assert!(stack_processes(&inst).is_empty());
}

#[test]
fn when_controller_emits_nan_expect_fault_at_that_cycle_and_torque_kept() {
    for (tag, key, reason) in [
        ("nan", "controller_nan_at_cycle", "non-finite-torque"),
        ("inf", "controller_inf_at_cycle", "non-finite-torque"),
        (
            "huge",
            "controller_huge_torque_at_cycle",
            "torque-limit-exceeded",
        ),
    ] {
        let (r, _) = run_with_config(
            tag,
            &format!(
                "[run]\nclock = \"lockstep\"\nduration_s = 1.0\n[fault_injection]\n{key} = {K}\n"
            ),
            &[],
        );
        let j = r.summary();
        assert_eq!(r.code, 1, "{tag}: {}", r.stderr);
        let f = first_fault(j);
        assert_eq!(f["reason"], reason, "{tag}: {j}");
        assert_eq!(f["cycle"], K, "{tag}: {j}");
        // The safe stop runs its course (the refused command's sample is answered with the
        // first safe-stop torque; the lockstep plant waits for it) and ends in torque off.
        assert_eq!(j["final_state"], "torque-off", "{tag}: {j}");
        assert_torque_kept(j);
        report_fault(&format!("{tag} in command {K} (lockstep)"), j);
    }
}

#[test]
fn when_controller_emits_huge_torque_in_realtime_expect_fault_and_torque_kept() {
    let config = format!(
        "[run]\nduration_s = 1.0\n{RELAXED}[fault_injection]\ncontroller_huge_torque_at_cycle = {K}\n"
    );
    let j = conclusive("huge-rt", |_| {
        let (r, _) = run_with_config("huge-rt", &config, &[]);
        let j = r.summary().clone();
        assert_ne!(r.code, 0, "{j}");
        // Whatever latched, nothing above the limit reached the plant.
        assert_torque_kept(&j);
        match preempted_before(&j, K, &["torque-limit-exceeded"]) {
            Some(why) => Attempt::Preempted(why),
            None => Attempt::Conclusive(j),
        }
    });
    let f = first_fault(&j);
    assert_eq!(f["reason"], "torque-limit-exceeded", "{j}");
    assert!(f["cycle"].as_u64().unwrap_or(0) >= K, "{j}");
    report_fault(&format!("huge torque in command {K} (realtime)"), &j);
}

#[test]
fn when_controller_aborts_expect_controller_dead_and_safe_stop() {
    for (tag, key, how) in [
        ("abort", "controller_abort_at_cycle", "SIGABRT"),
        ("exit", "controller_exit_at_cycle", "exit status: 3"),
    ] {
        let config = format!("[run]\nduration_s = 1.0\n{RELAXED}[fault_injection]\n{key} = {K}\n");
        let (r, j) = conclusive(tag, |_| {
            let (r, _) = run_with_config(tag, &config, &[]);
            let j = r.summary().clone();
            assert_torque_kept(&j);
            match preempted_before(&j, K, &["controller-dead"]) {
                Some(why) => Attempt::Preempted(why),
                None => Attempt::Conclusive((r, j)),
            }
        });
        assert_eq!(r.code, 1, "{}", r.stderr);
        let f = first_fault(&j);
        // Dead-node detection (waitpid / iceoryx2), not a missing sample.
        assert_eq!(f["reason"], "controller-dead", "{tag}: {j}");
        assert!(f["cycle"].as_u64().unwrap_or(0) >= K, "{tag}: {j}");
        // Seen by waitpid ("controller exited: <status>") or, first now and then, by
        // iceoryx2's dead-node check ("the controller node of this instance is dead").
        let msg = f["message"].as_str().unwrap_or("");
        assert!(
            msg.contains(how) || msg.contains("controller node of this instance is dead"),
            "{tag}: {j}"
        );
        assert_eq!(j["final_state"], "torque-off", "{tag}: {j}");
        report_fault(&format!("controller {tag} at cycle {K}"), &j);
    }
}

#[test]
fn when_controller_is_killed_with_sigkill_expect_controller_dead_and_safe_stop() {
    let (inst, code, j, t_end) = conclusive("kill-ctl", |_| {
        let inst = unique_instance("kill-ctl");
        let (sup, _cfg) = spawn_rt(&inst, "30", RELAXED, Duration::from_millis(300), &[]);
        let Some(ctl) = child_named(sup.pid(), "controller") else {
            return Attempt::Preempted("the controller was gone before the kill".into());
        };
        let t_kill = Instant::now();
        send_signal(ctl, libc::SIGKILL);
        let r = sup.wait_result();
        let t_end = t_kill.elapsed();
        let j = r.summary().clone();
        assert_torque_kept(&j);
        match preempted_by_other(&j, &["controller-dead"]) {
            Some(why) => Attempt::Preempted(why),
            None => Attempt::Conclusive((inst, r.code, j, t_end)),
        }
    });
    assert_eq!(code, 1, "{j}");
    let f = first_fault(&j);
    assert_eq!(f["reason"], "controller-dead", "{j}");
    let msg = f["message"].as_str().unwrap_or("");
    assert!(
        msg.contains("SIGKILL") || msg.contains("controller node of this instance is dead"),
        "{j}"
    );
    assert_eq!(j["final_state"], "torque-off", "{j}");
    report_fault("controller kill -9", &j);
    println!(
        "FAULT controller kill -9: supervisor exited {:.0} ms after the kill (incl. the 500 ms \
         safe stop)",
        t_end.as_secs_f64() * 1e3
    );
    assert!(stack_processes(&inst).is_empty(), "processes left");
}

#[test]
fn when_plant_is_killed_expect_plant_dead_and_every_process_stopped() {
    let (inst, code, j, t_end) = conclusive("kill-plant", |_| {
        let inst = unique_instance("kill-plant");
        let (sup, _cfg) = spawn_rt(&inst, "30", RELAXED, Duration::from_millis(300), &[]);
        let sup_pid = sup.pid();
        let (Some(plant), Some(ctl)) = (
            child_named(sup_pid, "plant_sim"),
            child_named(sup_pid, "controller"),
        ) else {
            return Attempt::Preempted("a process was gone before the kill".into());
        };
        let t_kill = Instant::now();
        send_signal(plant, libc::SIGKILL);
        let r = sup.wait_result();
        let t_end = t_kill.elapsed();
        let j = r.summary().clone();
        assert_torque_kept(&j);
        assert!(
            eventually(Duration::from_secs(5), || !alive(ctl)),
            "controller left running"
        );
        match preempted_by_other(&j, &["plant-dead"]) {
            Some(why) => Attempt::Preempted(why),
            None => Attempt::Conclusive((inst, r.code, j, t_end)),
        }
    });
    assert_eq!(code, 1, "{j}");
    assert_eq!(first_fault(&j)["reason"], "plant-dead", "{j}");
    assert_eq!(j["final_state"], "torque-off", "{j}");
    assert!(stack_processes(&inst).is_empty(), "processes left");
    report_fault("plant kill -9", &j);
    println!(
        "FAULT plant kill -9: supervisor and controller gone {:.0} ms after the kill",
        t_end.as_secs_f64() * 1e3
    );
}

#[test]
fn when_plant_stops_publishing_expect_plant_dead_latched() {
    // The subject is the plant's silence: its monitor keeps its default (50 ms).
    let config = format!(
        "[run]\nduration_s = 1.0\n{RELAXED_BUT_PLANT_SILENCE}[fault_injection]\n\
         plant_stop_publishing_at_cycle = {K}\n"
    );
    let j = conclusive("plant-mute", |_| {
        let (r, _) = run_with_config("plant-mute", &config, &[]);
        let j = r.summary().clone();
        assert_ne!(r.code, 0, "{j}");
        assert_torque_kept(&j);
        match preempted_before(&j, K, &["plant-dead"]) {
            Some(why) => Attempt::Preempted(why),
            None => Attempt::Conclusive(j),
        }
    });
    let f = first_fault(&j);
    assert_eq!(f["reason"], "plant-dead", "{j}");
    assert_eq!(j["final_state"], "torque-off", "{j}");
    let det = f["detected_cycle"].as_i64().unwrap_or(-1);
    report_fault(&format!("plant stops publishing at cycle {K}"), &j);
    println!(
        "FAULT plant stops publishing at cycle {K}: detected in cycle {det}, {} cycles after the \
         last sample (safety.sensor_timeout_ms = 50)",
        det - K as i64
    );
}

#[test]
fn when_supervisor_hangs_then_is_killed_expect_plant_watchdog_and_no_process_left() {
    // The subject is the plant's watchdog (default 30 periods): only the gate is relaxed.
    // Whatever the gate did before the hang (even a fault and its safe stop), once it hangs no
    // fresh torque reaches the plant and the watchdog must trip: only a stack that ended
    // before the hang is retried, never a run without a trip.
    let watchdog_periods = u64::from(
        delta_core::config::StackConfig::from_toml_str(RELAXED_GATE, None)
            .expect("the test's config")
            .plant
            .watchdog_periods,
    );
    let (line, gone) = conclusive("kill-sup", |_| {
        let inst = unique_instance("kill-sup");
        let (sup, _cfg) = spawn_rt(&inst, "30", RELAXED_GATE, Duration::from_millis(300), &[]);
        let sup_pid = sup.pid();
        let kids = children_of(sup_pid);
        let mut sup = sup;
        let mut child = sup.child.take().expect("child");
        if !matches!(child.try_wait(), Ok(None)) {
            // The stack ended (a fault of its own) before the hang: nothing to provoke. Only
            // the machine's fault (a timing fault the stack counted) is retried.
            let r = RunResult::from_output(&child.wait_with_output().expect("wait"));
            let why = delta_tests::machine_disturbed(r.summary(), "the run ended before the hang");
            return Attempt::Preempted(why);
        }
        // The plant's samples, read live: its watchdog's flag says when it tripped.
        let mut tap_cfg = delta_core::config::StackConfig::default();
        tap_cfg.run.instance = inst.clone();
        let tap = Tap::start(&tap_cfg, Duration::from_secs(10));
        assert!(
            tap.wait_for_samples(Duration::from_secs(10)),
            "the tap saw no sample"
        );
        // A hung supervisor (SIGSTOP): no gated torque reaches the plant, its watchdog must
        // turn the torque off by itself after plant.watchdog_periods periods: its samples say
        // so (SENSOR_FLAG_WATCHDOG). Not seen within 10 s: the plant's report says why.
        send_signal(sup_pid, libc::SIGSTOP);
        let tripped = tap.wait_for_flag(delta_ipc::SENSOR_FLAG_WATCHDOG, Duration::from_secs(10));
        // Then killed with -9: PR_SET_PDEATHSIG stops the children.
        let t_kill = Instant::now();
        send_signal(sup_pid, libc::SIGKILL);
        let mut stderr = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut stderr); // EOF once every child closed it
        }
        let _ = child.wait();
        for k in &kids {
            assert!(
                eventually(Duration::from_secs(5), || !alive(*k)),
                "child {k} survived the supervisor"
            );
        }
        let gone = t_kill.elapsed();
        drop(tap);
        assert!(stack_processes(&inst).is_empty(), "processes left");
        assert!(tripped, "no sample flagged the plant's watchdog: {stderr}");
        let line = stderr
            .lines()
            .find(|l| l.contains("plant done"))
            .unwrap_or_else(|| panic!("no plant report in stderr: {stderr}"))
            .to_owned();
        Attempt::Conclusive((line, gone))
    });
    let trip = number_after(&line, "watchdog tripped at cycle")
        .unwrap_or_else(|| panic!("the plant's watchdog did not trip: {line}"));
    let last = number_after(&line, "last gate torque in cycle")
        .unwrap_or_else(|| panic!("no last gate torque in: {line}"));
    // Fed at the arrival of each gate torque on the plant's clock and checked in every period:
    // the last arrival in period M trips it in period M + plant.watchdog_periods, exactly.
    assert_eq!(
        trip,
        last + watchdog_periods,
        "trip cycle vs the last gate torque + plant.watchdog_periods: {line}"
    );
    let applied = number_before(&line, "torques applied").unwrap_or(0);
    println!(
        "FAULT supervisor hung (SIGSTOP about cycle 300): plant watchdog tripped at cycle {trip}, \
         {} periods after the last gate torque arrived (cycle {last}, {applied} applied; \
         plant.watchdog_periods = {watchdog_periods}), torque off from then on; after kill -9 \
         every child gone within {:.0} ms",
        trip - last,
        gone.as_secs_f64() * 1e3
    );
}

#[test]
fn when_controller_stalls_once_expect_misses_counted_and_no_fault() {
    // The subject is the miss monitor, with the same settings as the long stall below: the
    // default deadline (500 us) and a run of 50 misses. A 5 ms stall misses about 5 cycles.
    let config = format!(
        "[run]\nduration_s = 1.0\n{STALL_MONITORS}[fault_injection]\n\
         controller_stall_at_cycle = {K}\ncontroller_stall_ms = 5\n"
    );
    let (r, j) = conclusive("stall-short", |_| {
        let (r, _) = run_with_config("stall-short", &config, &[]);
        let j = r.summary().clone();
        assert_torque_kept(&j);
        // No fault is expected at all: a 5 ms stall misses about 5 cycles, far from 50. A
        // streak of 50 (or a silence) needs a stall of the machine on top, which the stack
        // counted: retried. Any other fault fails the test.
        match fault_reasons(&j).is_empty() {
            true => Attempt::Conclusive((r, j)),
            false => Attempt::Preempted(delta_tests::machine_disturbed(&j, "the run faulted")),
        }
    });
    let misses = j["deadline_misses"].as_u64().unwrap_or(0);
    assert!(misses > 0, "the stall was not counted: {j}");
    // A single stall latches nothing: the run ends normally.
    assert_eq!(fault_reasons(&j), Vec::<String>::new(), "{j}");
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(j["final_state"], "finished", "{j}");
    println!(
        "FAULT controller stall 5 ms at cycle {K} (deadline 500 us, 50 consecutive misses): \
         {misses} cycles late or missed ({} late, {} missed), no fault, exit 0",
        j["cycles_late"], j["cycles_missed"]
    );
}

#[test]
fn when_controller_stalls_past_the_miss_limit_expect_deadline_misses_latched() {
    let config = format!(
        "[run]\nduration_s = 1.0\n{STALL_MONITORS}[fault_injection]\n\
         controller_stall_at_cycle = {K}\ncontroller_stall_ms = 100\n"
    );
    let (r, j) = conclusive("stall-long", |_| {
        let (r, _) = run_with_config("stall-long", &config, &[]);
        let j = r.summary().clone();
        assert_torque_kept(&j);
        match preempted_before(&j, K, &["deadline-misses"]) {
            Some(why) => Attempt::Preempted(why),
            None => Attempt::Conclusive((r, j)),
        }
    });
    assert_eq!(r.code, 1, "{}", r.stderr);
    let f = first_fault(&j);
    assert_eq!(f["reason"], "deadline-misses", "{j}");
    assert!(f["cycle"].as_u64().unwrap_or(0) >= K, "{j}");
    let det = f["detected_cycle"].as_i64().unwrap_or(-1);
    report_fault(
        &format!("controller stall 100 ms at cycle {K} (deadline 500 us, 50 consecutive misses)"),
        &j,
    );
    println!(
        "FAULT controller stall 100 ms: detected in cycle {det}, {} cycles after the stall began",
        det - K as i64
    );
}

#[test]
fn when_recorder_stalls_expect_run_unaffected_and_log_readable() {
    let log = TempFile::new("rec-stall", "mcap");
    let log_s = log.path_str();
    let config = format!(
        "[run]\nduration_s = 1.5\n{RELAXED}[fault_injection]\nrecorder_stall_at_cycle = {K}\n\
         recorder_stall_ms = 500\n"
    );
    let (r, j) = conclusive("rec-stall", |_| {
        let (r, _) = run_with_config("rec-stall", &config, &["--record", &log_s]);
        let j = r.summary().clone();
        assert_torque_kept(&j);
        // No fault is expected: a timing fault the stack counted (the machine's) is retried,
        // any other fails the test.
        match fault_reasons(&j).is_empty() {
            true => Attempt::Conclusive((r, j)),
            false => Attempt::Preempted(delta_tests::machine_disturbed(&j, "the run faulted")),
        }
    });
    // The control loop does not wait for the recorder (realtime publishers discard).
    assert_eq!(fault_reasons(&j), Vec::<String>::new(), "{j}");
    assert_eq!(r.code, 0, "{}", r.stderr);
    let rep = recorder_report(log.path());
    assert_eq!(rep["complete"], true, "{rep}");
    println!(
        "FAULT recorder stall 500 ms at cycle {K}: run clean, {} deadline misses, exit 0; log: \
         complete {}, {} controller states, recorder lost {}",
        j["deadline_misses"],
        rep["complete"],
        rep["topics"]["/delta/controller_state"]["count"],
        rep["recorder_lost"]
    );
}

/// What a realtime run whose recorder was killed with -9 left.
struct RecorderKill {
    run: RunResult,
    summary: Value,
    /// From the supervisor's start to the kill.
    kill_after: Duration,
    /// `recorder recover` stdout.
    recover_out: String,
    /// `recorder report` of the recovered log.
    recovered: Value,
}

/// A 2.5 s realtime run recording to a temp file; the recorder is killed with -9 about 0.8 s
/// after T0, the run goes on; then `recorder recover` repairs the log.
fn recorder_kill_run(tag: &str, config: &str) -> Attempt<RecorderKill> {
    let dir = TempFile::new(tag, "d");
    std::fs::create_dir_all(dir.path()).expect("temp dir");
    let log = dir.path().join("run.mcap");
    let fixed = dir.path().join("fixed.mcap");
    let inst = unique_instance(tag);
    let t_start = Instant::now();
    let log_s = log.display().to_string();
    let (sup, _cfg) = spawn_rt(
        &inst,
        "2.5",
        config,
        Duration::from_millis(800),
        &["--record", &log_s],
    );
    let Some(rec) = child_named(sup.pid(), "recorder") else {
        let r = sup.wait_result();
        return Attempt::Preempted(format!(
            "the recorder was gone before the kill: exit {}, faults {}, stderr: {}",
            r.code,
            r.json.as_ref().map_or(Value::Null, |j| j["faults"].clone()),
            r.stderr
        ));
    };
    let kill_after = t_start.elapsed();
    send_signal(rec, libc::SIGKILL);
    let run = sup.wait_result();
    let summary = run.summary().clone();
    assert_torque_kept(&summary);
    let recover_out = recorder_recover(&log, &fixed)
        .lines()
        .next()
        .unwrap_or("")
        .to_owned();
    let recovered = recorder_report(&fixed);
    let _ = std::fs::remove_dir_all(dir.path());
    // `recorder-failed`: the recorder's death recorded, not latched (`recorder.required` off);
    // `recorder-dead`: latched (the supervisor before that change, or `recorder.required`).
    if let Some(why) = preempted_by_other(&summary, &["recorder-failed", "recorder-dead"]) {
        return Attempt::Preempted(why);
    }
    Attempt::Conclusive(RecorderKill {
        run,
        summary,
        kill_after,
        recover_out,
        recovered,
    })
}

#[test]
fn when_recorder_is_killed_in_realtime_expect_log_recoverable_up_to_the_kill() {
    let k = conclusive("rec-kill-log", |_| {
        recorder_kill_run("rec-kill-log", RELAXED)
    });
    let rep = &k.recovered;
    assert_eq!(rep["complete"], true, "{rep}");
    let states = rep["topics"]["/delta/controller_state"]["count"]
        .as_u64()
        .unwrap_or(0);
    assert!(states > 0, "nothing recovered: {rep}");
    assert!(k.recover_out.contains("recovered"), "{}", k.recover_out);
    // The log ends at the kill: it holds fewer cycles than the run completed.
    let completed = k.summary["cycles_completed"].as_u64().unwrap_or(0);
    let logged = rep["cycles"].as_u64().unwrap_or(0);
    assert!(
        logged <= completed,
        "log {logged} vs run {completed}: {rep}"
    );
    println!(
        "FAULT recorder kill -9 ({:.0} ms after the supervisor's start, about 800 ms after T0): \
         `recorder recover`: {}; recovered log: {logged} cycles ({:.3} s of run time), {states} \
         controller states, gaps {}, recorder lost {}; the run: {completed} cycles completed, \
         first fault {} for cycle {}, exit {}",
        k.kill_after.as_secs_f64() * 1e3,
        k.recover_out,
        rep["duration_s"].as_f64().unwrap_or(f64::NAN),
        rep["topics"]["/delta/controller_state"]["gaps"],
        rep["recorder_lost"],
        first_fault(&k.summary)["reason"],
        first_fault(&k.summary)["cycle"],
        k.run.code
    );
}

/// A recorder death with `recorder.required` off (the default) latches no fault: the control
/// loop goes on to the end, and the run exits 1 with a `recorder-failed` entry (code 0, the
/// cycle from which the log is missing) in its summary.
#[test]
fn when_recorder_is_killed_in_realtime_expect_control_loop_to_go_on_and_exit_1() {
    let k = conclusive("rec-kill-run", |_| {
        recorder_kill_run("rec-kill-run", RELAXED)
    });
    let j = &k.summary;
    // Nothing latched: the only entry is the recorder's failure, which has no fault code.
    assert_eq!(fault_reasons(j), vec!["recorder-failed".to_string()], "{j}");
    assert_eq!(first_fault(j)["code"], 0, "{j}");
    // The loop ran to the end of the run, well past the kill (realtime cycles missed by the
    // machine are not completed, so `cycles_completed` may be a little below `cycles`).
    assert_eq!(j["final_state"], "finished", "{j}");
    let lost_at = first_fault(j)["cycle"].as_u64().unwrap_or(u64::MAX);
    let completed = j["cycles_completed"].as_u64().unwrap_or(0);
    assert!(completed > lost_at + 1000, "{j}");
    assert_eq!(k.run.code, 1, "{}", k.run.stderr);
    println!(
        "FAULT recorder kill -9: no fault latched, the run went on: {} of {} cycles completed, \
         {} deadline misses, exit 1 with recorder-failed (log missing from cycle {}: {})",
        j["cycles_completed"],
        j["cycles"],
        j["deadline_misses"],
        first_fault(j)["cycle"],
        first_fault(j)["message"]
    );
}

/// With `recorder.required = true` the log is part of the run's purpose: the recorder's death
/// latches `recorder-dead` and stops the robot (safe stop).
#[test]
fn when_a_required_recorder_is_killed_expect_recorder_dead_latched_and_safe_stop() {
    let config = format!("{RELAXED}[recorder]\nrequired = true\n");
    let k = conclusive("rec-kill-req", |_| {
        recorder_kill_run("rec-kill-req", &config)
    });
    let j = &k.summary;
    assert_eq!(first_fault(j)["reason"], "recorder-dead", "{j}");
    assert_ne!(j["final_state"], "finished", "{j}");
    assert_eq!(k.run.code, 1, "{}", k.run.stderr);
    let f = first_fault(j);
    println!(
        "FAULT required recorder kill -9: recorder-dead latched for cycle {}, detected in cycle \
         {}, final state {}, exit 1",
        f["cycle"], f["detected_cycle"], j["final_state"]
    );
}

#[test]
fn when_a_whole_stack_is_killed_with_sigkill_expect_restart_on_same_instance() {
    let inst = unique_instance("restart");
    let sup = spawn_long_lockstep(&inst);
    let pid = sup.pid();
    // Running: the plant publishes its samples (read live; the tap drains them, so the
    // lockstep plant never waits for it).
    let mut cfg = delta_core::config::StackConfig::default();
    cfg.run.instance = inst.clone();
    cfg.run.clock = delta_core::config::ClockMode::Lockstep;
    let tap = Tap::start(&cfg, Duration::from_secs(20));
    assert!(
        tap.wait_for_samples(Duration::from_secs(20)),
        "the stack never ran"
    );
    let kids = children_of(pid);
    for k in &kids {
        send_signal(*k, libc::SIGKILL);
    }
    send_signal(pid, libc::SIGKILL);
    drop(sup);
    drop(tap);
    for k in &kids {
        assert!(eventually(Duration::from_secs(5), || !alive(*k)));
    }
    let t = Instant::now();
    let again = run(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "0.5",
        "--instance",
        &inst,
        "--json",
    ]);
    assert_eq!(again.code, 0, "{}", again.stderr);
    let j = again.summary();
    // Every cycle of the run completed (its phases around the 0.5 s task), and it finished.
    delta_tests::assert_every_cycle_completed(j, 500);
    assert_eq!(j["final_state"], "finished", "{j}");
    println!(
        "FAULT whole stack kill -9: restart on the same instance succeeded, {:.0} ms for a 0.5 s lockstep run",
        t.elapsed().as_secs_f64() * 1e3
    );
}

#[test]
fn when_number_after_parses_a_log_line_expect_the_number() {
    assert_eq!(
        number_after("plant done: watchdog tripped at cycle 361, x", "at cycle"),
        Some(361)
    );
    assert_eq!(number_after("nothing", "at cycle"), None);
    assert_eq!(
        number_before("614 periods, 313 torques applied, 0", "torques applied"),
        Some(313)
    );
    assert_eq!(number_before("torques applied", "torques applied"), None);
}
