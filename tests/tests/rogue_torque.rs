//! Issue 13, the plant's side: only the supervisor's gate publishes gated torques, and the
//! plant applies nothing else. A rogue process (`rogue_torque`: the SAME layout, the same
//! instance) tries it through the real (release) processes:
//!
//! - joining a running stack (lockstep and realtime): its publisher is refused, the gate
//!   holds the only one; the run is unaffected;
//! - creating `torque` first with room for two publishers: `supervisor run` refuses the
//!   instance (exit 2), nothing starts;
//! - let through on purpose (`fault_injection.torque_spare_publisher`, so that the plant's own
//!   check is tested apart from the service limit): the MCAP log shows that the plant applied
//!   none of its torques, counted every one in `refused_torques`, and that its `u64::MAX`
//!   counters took nothing from the gate (lockstep); and its `u64::MAX` time stamps do not
//!   hold off the plant's watchdog when the gate then hangs (realtime).
//!
//! Asserts on exit codes, messages and logged values, never on timings.

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

use delta_tests::{
    Attempt, RunResult, Supervisor, TempDir, alive, child_named, children_of, conclusive,
    eventually, fault_reasons, number_after, number_before, send_signal, spawn_with_config,
    stack_processes, unique_instance,
};
use serde_json::Value;

/// The exit code of `rogue_torque` when its publisher is refused.
const ROGUE_REFUSED: i32 = 3;

/// `rogue_torque::ROGUE_TAU_NM`: the rogue's torque on every joint, N m.
const ROGUE_TAU_NM: f64 = 7.654_321;

/// The wire's "none" of `tau_applied_gate_seq` (`delta_ipc::NO_SEQ`), also the rogue's seqs.
const NO_SEQ: u64 = u64::MAX;

/// A configuration whose `torque` service lets the rogue's publisher through (test only).
const SPARE_PUBLISHER: &str = "[fault_injection]\ntorque_spare_publisher = true\n";

/// The gate's monitors relaxed for the realtime runs whose subject is the plant (deadline
/// 5 ms, 200 ms controller silence; the plant's watchdog keeps its default, 30 periods).
const RELAXED_GATE: &str = "[safety]\ndeadline_us = 5000\ncontroller_timeout_ms = 200\n";

/// `rogue_torque --instance I ARGS`, run to its end.
fn rogue(instance: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rogue_torque"))
        .args(["--instance", instance])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run rogue_torque")
}

/// Waits until the loops of the stack of `instance` run: lockstep, its plant's samples come
/// (read live by a tap, which drains them all along and must live until the stack has exited:
/// returned); realtime, 0.3 s after T0 (the plant's `--t0-ns`).
fn wait_for_loops(instance: &str, clock: &str, sup_pid: u32) -> Option<delta_tests::tap::Tap> {
    if clock == "lockstep" {
        let mut cfg = delta_core::config::StackConfig::default();
        cfg.run.instance = instance.to_owned();
        cfg.run.clock = delta_core::config::ClockMode::Lockstep;
        let tap = delta_tests::tap::Tap::start(&cfg, Duration::from_secs(20));
        assert!(
            tap.wait_for_samples(Duration::from_secs(20)),
            "the loops never ran"
        );
        return Some(tap);
    }
    let t0 = delta_tests::plant_t0_ns(sup_pid, Duration::from_secs(20)).expect("the plant's T0");
    while delta_tests::monotonic_ns() < t0 + 300_000_000 {
        std::thread::sleep(Duration::from_millis(2));
    }
    None
}

/// Waits until the stack of `sup` runs its controller and plant.
fn wait_for_children(sup: &mut Supervisor) {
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
    assert!(started && !ended, "the stack did not start");
}

#[test]
fn when_a_rogue_joins_a_running_stack_expect_its_torque_publisher_refused_and_the_run_unaffected() {
    for clock in ["lockstep", "realtime"] {
        let inst = unique_instance("rogue-join");
        // Lockstep: a long run (an hour of robot time), surely running when the rogue tries,
        // stopped once it was refused. Realtime: 3 s, the rogue 0.3 s after T0.
        let duration = if clock == "lockstep" {
            delta_tests::LONG_RUN_S
        } else {
            "3"
        };
        let (mut sup, _cfg) = spawn_with_config(
            &inst,
            RELAXED_GATE,
            &["--clock", clock, "--duration-s", duration],
        );
        wait_for_children(&mut sup);
        let tap = wait_for_loops(&inst, clock, sup.pid());
        let out = rogue(&inst, &["--clock", clock]);
        let still_running = alive(sup.pid());
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        let r = if clock == "lockstep" {
            delta_tests::stop_run(sup, &inst)
        } else {
            sup.wait_result()
        };
        drop(tap);

        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            !stdout.contains("PUBLISHING"),
            "{clock}: the rogue got a publisher on the gate's topic: {stdout} {err}"
        );
        assert!(
            still_running,
            "{clock}: the run ended before the rogue tried: the check proves nothing"
        );
        assert_eq!(out.status.code(), Some(ROGUE_REFUSED), "{clock}: {err}");
        assert!(
            err.contains(&format!(
                "refused: service '{inst}/torque' already has the 1 publisher(s) it allows"
            )),
            "{clock}: {err}"
        );
        let j = r.summary();
        if clock == "lockstep" {
            // Deterministic: the run is unaffected (stopped, no fault, every cycle completed).
            delta_tests::assert_stopped_clean(&r);
            assert_eq!(fault_reasons(j), Vec::<String>::new(), "{j}");
        }
        assert!(eventually(Duration::from_secs(5), || stack_processes(
            &inst
        )
        .is_empty()));
        println!(
            "ROGUE joining a running stack ({clock}): exit {ROGUE_REFUSED}, {}; the run: exit {}, \
             final state {}",
            err.trim(),
            r.code,
            j["final_state"]
        );
    }
}

/// A `rogue_torque --create-first` holding `torque` of an instance; stopped on drop.
struct Holding(Child);

impl Holding {
    fn start(instance: &str) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_rogue_torque"))
            .args(["--instance", instance, "--create-first"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn rogue_torque");
        let mut line = String::new();
        let _ = BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line);
        assert!(
            line.starts_with("HOLDING"),
            "the rogue did not hold: {line:?}"
        );
        Self(child)
    }
}

impl Drop for Holding {
    fn drop(&mut self) {
        send_signal(self.0.id(), libc::SIGTERM);
        if !eventually(Duration::from_secs(5), || {
            matches!(self.0.try_wait(), Ok(Some(_)))
        }) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

#[test]
fn when_a_rogue_created_the_torque_service_with_room_for_two_expect_run_refused_exit_2() {
    let inst = unique_instance("rogue-first");
    let held = Holding::start(&inst);
    let args = [
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "1",
        "--instance",
        &inst,
        "--json",
    ];
    let sup = Supervisor::spawn(&args);
    let pid = sup.pid();
    let mut seen = Vec::new();
    let mut sup = sup;
    let mut child = sup.child.take().expect("child");
    assert!(eventually(Duration::from_secs(30), || {
        seen.extend(children_of(pid));
        matches!(child.try_wait(), Ok(Some(_)))
    }));
    let r = RunResult::from_output(&child.wait_with_output().expect("wait"));
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains(&format!(
            "service '{inst}/torque' exists allowing 2 publisher(s)"
        )),
        "{}",
        r.stderr
    );
    assert!(seen.is_empty(), "children started: {seen:?}");
    println!(
        "ROGUE created '{inst}/torque' with room for 2 publishers: supervisor run exit 2, no \
         child started: {}",
        r.stderr.lines().last().unwrap_or("")
    );
    // The rogue gone, the instance runs again with no cleanup.
    drop(held);
    let again = delta_tests::run(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "0.2",
        "--instance",
        &inst,
        "--json",
    ]);
    assert_eq!(again.code, 0, "restart: {}", again.stderr);
}

/// A 60 s lockstep run of `inst` with `config`, recorded into a temporary directory: the
/// supervisor, its config file, the directory (removed on drop) and the log's path.
fn recorded_lockstep_60s(
    inst: &str,
    config: &str,
) -> (
    Supervisor,
    delta_tests::TempFile,
    TempDir,
    std::path::PathBuf,
) {
    let dir = TempDir::new(inst);
    let log = dir.path("run.mcap");
    let log_s = log.display().to_string();
    let (sup, cfg) = spawn_with_config(
        inst,
        config,
        &[
            "--clock",
            "lockstep",
            "--duration-s",
            "60",
            "--record",
            &log_s,
        ],
    );
    (sup, cfg, dir, log)
}

/// The JSON messages of `topic` in the MCAP file at `path`, in log order.
fn records(path: &std::path::Path, topic: &str) -> Vec<Value> {
    let bytes = std::fs::read(path).expect("read the log");
    mcap::MessageStream::new(&bytes)
        .expect("an MCAP file")
        .map(|m| m.expect("a message"))
        .filter(|m| m.channel.topic == topic)
        .map(|m| serde_json::from_slice(&m.data).expect("JSON"))
        .collect()
}

fn vec3(v: &Value) -> [f64; 3] {
    let a = v.as_array().expect("an array of 3");
    [0, 1, 2].map(|i| a[i].as_f64().expect("a number"))
}

#[test]
fn when_a_spare_publisher_lets_a_rogue_through_expect_the_plant_applies_none_of_its_torques() {
    // Lockstep, recorded: every sensor sample says which gate message was in effect
    // (tau_applied_gate_seq) and what the plant applied (tau_applied_nm).
    let inst = unique_instance("rogue-through");
    let (mut sup, cfg, _dir, log) = recorded_lockstep_60s(&inst, SPARE_PUBLISHER);
    wait_for_children(&mut sup);
    std::thread::sleep(Duration::from_millis(200));
    let cfg_s = cfg.path_str();
    let out = rogue(
        &inst,
        &["--config", &cfg_s, "--clock", "lockstep", "--rounds", "40"],
    );
    let still_running = alive(sup.pid());
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let r = sup.wait_result();
    assert!(
        out.status.success() && stdout.contains("PUBLISHING"),
        "the rogue did not get through: {} {}",
        stdout,
        String::from_utf8_lossy(&out.stderr)
    );
    let sent = number_after(&stdout, "SENT").expect("SENT n");
    assert!(sent >= 40, "{stdout}");

    let sensor = records(&log, "/delta/sensor");
    let torque = records(&log, "/delta/torque");
    assert!(!sensor.is_empty() && !torque.is_empty(), "empty log");
    // The gate's messages by gate_seq (the recorder logged the rogue's too: its torque tells).
    let rogue_tau = [ROGUE_TAU_NM; 3];
    let mut gate = std::collections::HashMap::new();
    let mut rogue_logged = 0;
    for t in &torque {
        if vec3(&t["tau_nm"]) == rogue_tau {
            rogue_logged += 1;
        } else {
            gate.insert(t["gate_seq"].as_u64().expect("gate_seq"), t);
        }
    }
    assert!(rogue_logged > 0, "the recorder saw no rogue torque");
    let mut first_applied = false;
    for s in &sensor {
        let applied = vec3(&s["tau_applied_nm"]);
        let gate_seq = s["tau_applied_gate_seq"]
            .as_u64()
            .expect("tau_applied_gate_seq");
        assert_ne!(applied, rogue_tau, "the rogue's torque was applied: {s}");
        if gate_seq == NO_SEQ {
            // "None yet" is only possible before the gate's first torque.
            assert!(
                !first_applied,
                "a u64::MAX gate_seq was taken after the gate's: {s}"
            );
            continue;
        }
        first_applied = true;
        let g = gate
            .get(&gate_seq)
            .unwrap_or_else(|| panic!("in effect: no gate message with gate_seq {gate_seq}: {s}"));
        let expected = match g["mode"].as_str() {
            Some("off") => [0.0; 3],
            _ => vec3(&g["tau_nm"]),
        };
        assert_eq!(applied, expected, "not the gate's torque {g}: {s}");
    }
    // Checked after the log: a plant that takes the rogue's u64::MAX seq as the answer to
    // every sample races through its periods and ends the run early.
    assert!(
        still_running,
        "the run ended before the rogue finished: the check proves nothing"
    );
    let last = sensor.last().expect("a sample");
    assert_eq!(
        last["refused_torques"].as_u64(),
        Some(sent),
        "every rogue torque refused and counted: {last}"
    );
    println!(
        "ROGUE let through (spare publisher, lockstep): {sent} torques sent, {rogue_logged} in the \
         log, {} refused by the plant, none applied over {} samples; the run: exit {}, final state \
         {}",
        last["refused_torques"],
        sensor.len(),
        r.code,
        r.json
            .as_ref()
            .map_or(Value::Null, |j| j["final_state"].clone())
    );
}

#[test]
fn when_a_rogue_sends_u64_max_stamps_and_the_gate_hangs_expect_the_watchdog_trips_on_the_plants_clock()
 {
    // Realtime. The rogue (let through) sends torques with every stamp at u64::MAX, which fed
    // the old watchdog (max of the sender's stamps) for ever; then the supervisor hangs
    // (SIGSTOP): the plant's watchdog must trip plant.watchdog_periods (30) periods after the
    // last gate torque it received, by its own clock.
    let config = format!("{SPARE_PUBLISHER}{RELAXED_GATE}");
    let w = u64::from(
        delta_core::config::StackConfig::from_toml_str(&config, None)
            .expect("the test's config")
            .plant
            .watchdog_periods,
    );
    let (line, sent) = conclusive("rogue-watchdog", |_| {
        let inst = unique_instance("rogue-watchdog");
        let (mut sup, cfg) = spawn_with_config(
            &inst,
            &config,
            &["--clock", "realtime", "--duration-s", "30"],
        );
        wait_for_children(&mut sup);
        wait_for_loops(&inst, "realtime", sup.pid()); // T0 + 0.3 s
        // The plant's samples, read live: its watchdog's flag says when it tripped. (The
        // test's configuration: the services' settings must be the stack's.)
        let mut tap_cfg =
            delta_core::config::StackConfig::from_toml_str(&config, None).expect("the config");
        tap_cfg.run.instance = inst.clone();
        let tap = delta_tests::tap::Tap::start(&tap_cfg, Duration::from_secs(10));
        assert!(
            tap.wait_for_samples(Duration::from_secs(10)),
            "the tap saw no sample"
        );
        let out = rogue(
            &inst,
            &[
                "--config",
                &cfg.path_str(),
                "--clock",
                "realtime",
                "--rounds",
                "20",
            ],
        );
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let sup_pid = sup.pid();
        let mut child = sup.child.take().expect("child");
        if !matches!(child.try_wait(), Ok(None)) {
            // The stack ended (a fault of its own) before the hang: nothing to provoke. Only
            // the machine's fault (a timing fault the stack counted) is retried.
            let r = RunResult::from_output(&child.wait_with_output().expect("wait"));
            drop(tap);
            let why = delta_tests::machine_disturbed(r.summary(), "the run ended first");
            return Attempt::Preempted(why);
        }
        // Hung: the plant's watchdog trips by itself (its samples' flag), then the kill.
        send_signal(sup_pid, libc::SIGSTOP);
        let tripped = tap.wait_for_flag(delta_ipc::SENSOR_FLAG_WATCHDOG, Duration::from_secs(10));
        send_signal(sup_pid, libc::SIGKILL);
        let mut stderr = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut stderr); // EOF once every child closed it
        }
        let _ = child.wait();
        drop(tap);
        assert!(tripped, "no sample flagged the plant's watchdog: {stderr}");
        assert!(
            eventually(Duration::from_secs(5), || stack_processes(&inst).is_empty()),
            "processes left"
        );
        assert!(
            out.status.success(),
            "the rogue did not get through: {stdout} {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let line = stderr
            .lines()
            .find(|l| l.contains("plant done"))
            .unwrap_or_else(|| panic!("no plant report in stderr: {stderr}"))
            .to_owned();
        let sent = number_after(&stdout, "SENT").expect("SENT n");
        Attempt::Conclusive((line, sent))
    });
    let refused = number_before(&line, "torques refused").expect("refused count");
    let last = number_after(&line, "last gate torque in cycle").expect("last gate torque");
    let trip = number_after(&line, "watchdog tripped at cycle")
        .unwrap_or_else(|| panic!("the watchdog did not trip: {line}"));
    assert!(
        refused >= 1 && refused <= sent,
        "{refused} of {sent}: {line}"
    );
    assert_eq!(
        trip,
        last + w,
        "trip cycle vs last gate torque + watchdog_periods: {line}"
    );
    println!(
        "ROGUE u64::MAX stamps, then the gate hung (realtime): {refused} of {sent} rogue torques \
         refused; the last gate torque arrived in cycle {last}, the watchdog tripped in cycle \
         {trip} = {last} + {w}"
    );
}

// ---- Issue 23, the gate's side: only the controller commands the gate. ----

/// A configuration whose `torque_cmd` service lets a rogue's publisher through (test only).
const SPARE_CMD_PUBLISHER: &str = "[fault_injection]\ntorque_cmd_spare_publisher = true\n";

#[test]
fn when_a_rogue_joins_torque_cmd_of_a_running_stack_expect_its_publisher_refused() {
    let inst = unique_instance("rogue-cmd-join");
    // A long run (an hour of robot time), stopped once the rogue was refused.
    let (mut sup, _cfg) = spawn_with_config(
        &inst,
        "",
        &[
            "--clock",
            "lockstep",
            "--duration-s",
            delta_tests::LONG_RUN_S,
        ],
    );
    wait_for_children(&mut sup);
    let tap = wait_for_loops(&inst, "lockstep", sup.pid());
    let out = rogue(&inst, &["--clock", "lockstep", "--topic", "torque_cmd"]);
    let still_running = alive(sup.pid());
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let r = delta_tests::stop_run(sup, &inst);
    drop(tap);
    assert!(still_running, "the run ended before the rogue tried");
    assert_eq!(out.status.code(), Some(ROGUE_REFUSED), "{err}");
    assert!(
        err.contains(&format!(
            "refused: service '{inst}/torque_cmd' already has the 1 publisher(s) it allows"
        )),
        "{err}"
    );
    let j = r.summary();
    delta_tests::assert_stopped_clean(&r);
    assert_eq!(j["foreign_commands"], 0, "{j}");
    println!(
        "ROGUE joining torque_cmd of a running stack: exit {ROGUE_REFUSED}, {}",
        err.trim()
    );
}

/// `(seq, tau_applied_nm)` of every `/delta/sensor` record of the log, in log order.
fn applied(path: &std::path::Path) -> Vec<(u64, [f64; 3])> {
    records(path, "/delta/sensor")
        .iter()
        .map(|s| (s["seq"].as_u64().expect("seq"), vec3(&s["tau_applied_nm"])))
        .collect()
}

#[test]
fn when_a_spare_publisher_lets_a_rogue_command_through_expect_the_plant_applies_the_same_torques() {
    // Lockstep, recorded, twice with the same configuration: once with a rogue on
    // torque_cmd (its commands pose as the controller's next, and carry u64::MAX counters),
    // once without. Judged by what the plant applied: bit for bit the same in both runs.
    let run = |tag: &str, with_rogue: bool| {
        let inst = unique_instance(tag);
        let (mut sup, cfg, dir, log) = recorded_lockstep_60s(&inst, SPARE_CMD_PUBLISHER);
        let mut sent = 0;
        if with_rogue {
            wait_for_children(&mut sup);
            std::thread::sleep(Duration::from_millis(200));
            let cfg_s = cfg.path_str();
            let out = rogue(
                &inst,
                &[
                    "--config",
                    &cfg_s,
                    "--clock",
                    "lockstep",
                    "--topic",
                    "torque_cmd",
                    "--rounds",
                    "40",
                ],
            );
            let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
            assert!(
                out.status.success() && stdout.contains("PUBLISHING"),
                "the rogue did not get through: {stdout} {}",
                String::from_utf8_lossy(&out.stderr)
            );
            assert!(alive(sup.pid()), "the run ended before the rogue finished");
            sent = number_after(&stdout, "SENT").expect("SENT n");
        }
        let r = sup.wait_result();
        (r, applied(&log), records(&log, "/delta/events"), sent, dir)
    };
    let (with, applied_with, events, sent, _d1) = run("rogue-cmd", true);
    let (without, applied_without, _, _, _d2) = run("rogue-cmd-ref", false);
    for (name, r) in [("with the rogue", &with), ("without", &without)] {
        assert_eq!(r.code, 0, "{name}: {}", r.stderr);
        let j = r.summary();
        assert_eq!(fault_reasons(j), Vec::<String>::new(), "{name}: {j}");
        delta_tests::assert_every_cycle_completed(j, 60_000);
    }
    assert!(sent >= 40, "{sent}");
    let j = with.summary();
    assert_eq!(
        j["foreign_commands"].as_u64(),
        Some(sent),
        "every rogue command ignored and counted: {j}"
    );
    let reported: Vec<f64> = events
        .iter()
        .filter(|e| e["kind"] == "foreign-command")
        .map(|e| e["value"].as_f64().expect("value"))
        .collect();
    assert_eq!(
        reported.first(),
        Some(&1.0),
        "the first refused command is an event: {reported:?}"
    );
    assert!(
        reported.iter().all(|v| v.log2().fract() == 0.0),
        "{reported:?}"
    );
    assert_eq!(applied_with.len(), applied_without.len());
    assert!(
        applied_with
            .iter()
            .all(|(_, tau)| *tau != [ROGUE_TAU_NM; 3]),
        "the rogue's torque was applied"
    );
    let first_diff = applied_with
        .iter()
        .zip(&applied_without)
        .position(|(a, b)| a.0 != b.0 || a.1.map(f64::to_bits) != b.1.map(f64::to_bits));
    assert_eq!(
        first_diff, None,
        "the plant applied other torques with the rogue (first at record {first_diff:?})"
    );
    println!(
        "ROGUE on torque_cmd let through (spare publisher, lockstep): {sent} commands sent, \
         {} ignored by the gate, {} foreign-command events ({reported:?}); the plant applied \
         the same torques bit for bit over {} samples as the run without the rogue",
        j["foreign_commands"],
        reported.len(),
        applied_with.len()
    );
}
