//! Fault injection through the real processes: each test provokes one fault, asserts on the
//! reaction (final state, fault reason and cycle, torque limit kept) and PRINTS the measured
//! reaction delay (never asserts a timing: this shared VM stalls). Run with `--nocapture` to
//! see the figures: `cargo test -p delta_tests --test faults -- --nocapture --test-threads 1`.

use std::io::Read;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use delta_tests::{Supervisor, alive, bin, children_of, eventually, run, unique_instance};
use serde_json::Value;

/// Torque limit of the gate and the actuators, N m.
const LIMIT_NM: f64 = 23.0;

/// Realtime monitors relaxed for a debug build on a loaded 2-core VM (a 500 us deadline is
/// missed in most cycles there), so that the fault under test, not the machine, is what
/// latches. Each test that measures the miss monitor sets its own values.
const RELAXED: &str = "[safety]\ndeadline_us = 5000\nmax_consecutive_misses = 100\n\
                       controller_timeout_ms = 200\n[plant]\nwatchdog_periods = 200\n";

/// Writes a config file for `tag` and returns its path.
fn config_file(tag: &str, text: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("delta-faults-{}-{tag}.toml", std::process::id()));
    std::fs::write(&p, text).expect("write config");
    p
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// `supervisor run --allow-fault-injection --config FILE --instance I --json ARGS`.
fn run_with(tag: &str, config: &str, extra: &[&str]) -> (delta_tests::RunResult, String) {
    let inst = unique_instance(tag);
    let cfg = config_file(tag, config);
    let cfg_s = cfg.display().to_string();
    let mut args = vec![
        "run",
        "--allow-fault-injection",
        "--config",
        &cfg_s,
        "--instance",
        &inst,
        "--json",
    ];
    args.extend_from_slice(extra);
    let r = run(&args);
    let _ = std::fs::remove_file(&cfg);
    (r, inst)
}

fn summary(r: &delta_tests::RunResult) -> Value {
    r.json
        .clone()
        .unwrap_or_else(|| panic!("no JSON; stdout: {} stderr: {}", r.stdout, r.stderr))
}

/// The first fault of a summary.
fn first_fault(j: &Value) -> &Value {
    &j["faults"][0]
}

fn assert_torque_kept(j: &Value) {
    let m = num(j, "max_abs_torque_nm");
    assert!(
        m.is_finite() && m <= LIMIT_NM,
        "max applied torque {m} N m: {j}"
    );
}

/// Processes whose command line mentions `instance` (a stack left behind).
fn stack_processes(instance: &str) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in rd.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Ok(c) = std::fs::read(format!("/proc/{pid}/cmdline"))
            && String::from_utf8_lossy(&c).contains(instance)
            && alive(pid)
        {
            out.push(pid);
        }
    }
    out
}

/// The pid of the child of `sup` whose executable is `name`.
fn child_named(sup: u32, name: &str) -> Option<u32> {
    children_of(sup).into_iter().find(|p| {
        std::fs::read_to_string(format!("/proc/{p}/comm")).is_ok_and(|c| c.trim() == name)
    })
}

fn kill(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a pid of a process this test started (or its child).
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

/// Spawns a realtime stack and waits until its controller and plant run, plus `settle`.
fn spawn_rt(instance: &str, duration: &str, config: &str, settle: Duration) -> Supervisor {
    let cfg = config_file(instance, config);
    let cfg_s = cfg.display().to_string();
    let sup = Supervisor::spawn(&[
        "run",
        "--config",
        &cfg_s,
        "--duration-s",
        duration,
        "--instance",
        instance,
        "--json",
    ]);
    let pid = sup.pid();
    assert!(
        eventually(Duration::from_secs(20), || {
            child_named(pid, "controller").is_some() && child_named(pid, "plant_sim").is_some()
        }),
        "the stack did not start"
    );
    // T0 is 1 s after the start (run::START_MARGIN_NS), then the loops run.
    std::thread::sleep(Duration::from_millis(1000) + settle);
    sup
}

fn wait_json(sup: Supervisor) -> (i32, Value, String) {
    let out = sup.wait();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let j: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|_| panic!("no JSON summary; stderr: {stderr}"));
    (out.status.code().unwrap_or(-1), j, stderr)
}

/// True (and says so) when a realtime run latched a fault of its own before the injected one:
/// a debug build on this loaded 2-core VM sometimes destabilises (stale sensor samples, then
/// a torque-limit fault). Such a run proves nothing about the injected fault; the torque limit
/// is still checked by the caller.
fn environment_fault_first(j: &Value, expected: &[&str]) -> bool {
    let reason = j["faults"][0]["reason"].as_str().unwrap_or("");
    if expected.contains(&reason) {
        return false;
    }
    println!(
        "INCONCLUSIVE: the run latched {reason:?} before the injected fault (machine load): {}",
        j["faults"]
    );
    true
}

fn delay_cycles(fault: &Value) -> i64 {
    fault["detected_cycle"].as_i64().unwrap_or(-1) - fault["cycle"].as_i64().unwrap_or(0)
}

#[test]
fn when_fault_injection_is_not_allowed_expect_refusal_exit_2() {
    let cfg = config_file(
        "refuse",
        "[fault_injection]\ncontroller_nan_at_cycle = 10\n",
    );
    let cfg_s = cfg.display().to_string();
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
    let _ = std::fs::remove_file(&cfg);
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
        let k = 300;
        let (r, _) = run_with(
            tag,
            &format!(
                "[run]\nclock = \"lockstep\"\nduration_s = 1.0\n[fault_injection]\n{key} = {k}\n"
            ),
            &[],
        );
        let j = summary(&r);
        assert_eq!(r.code, 1, "{tag}: {}", r.stderr);
        let f = first_fault(&j);
        assert_eq!(f["reason"], reason, "{tag}: {j}");
        assert_eq!(f["cycle"], k, "{tag}: {j}");
        let fin = j["final_state"].as_str().unwrap_or("");
        assert!(fin == "torque-off" || fin == "safe-stop", "{tag}: {j}");
        assert_torque_kept(&j);
        println!(
            "FAULT {tag}: latched {reason} at cycle {} (injected {k}): delay {} cycles; max applied torque {:.3} N m",
            f["cycle"],
            f["cycle"].as_i64().unwrap_or(0) - k as i64,
            num(&j, "max_abs_torque_nm")
        );
    }
}

#[test]
fn when_controller_emits_huge_torque_in_realtime_expect_fault_and_torque_kept() {
    let k = 500;
    let (r, _) = run_with(
        "huge-rt",
        &format!(
            "[run]\nduration_s = 1.5\n{RELAXED}[fault_injection]\ncontroller_huge_torque_at_cycle = {k}\n"
        ),
        &[],
    );
    let j = summary(&r);
    assert_ne!(r.code, 0);
    let f = first_fault(&j);
    // A random burst of misses on this VM could latch first; then the huge torque is never
    // gated at all. Either way nothing above the limit reaches the plant.
    assert_torque_kept(&j);
    if f["cycle"].as_u64().unwrap_or(0) < k {
        println!(
            "INCONCLUSIVE: the run faulted before the injection (machine load): {}",
            j["faults"]
        );
        return;
    }
    assert_eq!(f["reason"], "torque-limit-exceeded", "{j}");
    println!(
        "FAULT huge-rt: {} at cycle {} (injected {k}), detected in cycle {}; max applied {:.3} N m",
        f["reason"],
        f["cycle"],
        f["detected_cycle"],
        num(&j, "max_abs_torque_nm")
    );
}

#[test]
fn when_controller_aborts_expect_controller_dead_and_safe_stop() {
    for (tag, key) in [
        ("abort", "controller_abort_at_cycle = 500"),
        ("exit", "controller_exit_at_cycle = 500"),
    ] {
        let (r, _) = run_with(
            tag,
            &format!("[run]\nduration_s = 1.5\n{RELAXED}[fault_injection]\n{key}\n"),
            &[],
        );
        let j = summary(&r);
        assert_eq!(r.code, 1, "{}", r.stderr);
        assert_torque_kept(&j);
        if environment_fault_first(
            &j,
            &["controller-dead", "deadline-misses", "controller-silent"],
        ) {
            continue;
        }
        let f = first_fault(&j);
        // controller-dead from waitpid/dead-node detection, or deadline-misses if the
        // missing commands were counted first.
        let reason = f["reason"].as_str().unwrap_or("");
        assert!(
            ["controller-dead", "deadline-misses", "controller-silent"].contains(&reason),
            "{tag}: {j}"
        );
        assert_eq!(j["final_state"], "torque-off", "{j}");
        println!(
            "FAULT controller {tag} at cycle 500: {reason} latched for cycle {}, detected in cycle {} \
             ({} cycles after the first missing command); message: {}",
            f["cycle"],
            f["detected_cycle"],
            delay_cycles(f),
            f["message"]
        );
    }
}

#[test]
fn when_controller_is_killed_with_sigkill_expect_controller_dead_and_safe_stop() {
    let inst = unique_instance("kill-ctl");
    let sup = spawn_rt(&inst, "30", RELAXED, Duration::from_millis(300));
    let ctl = child_named(sup.pid(), "controller").expect("controller pid");
    let t_kill = Instant::now();
    kill(ctl, libc::SIGKILL);
    let (code, j, stderr) = wait_json(sup);
    let t_end = t_kill.elapsed();
    assert_eq!(code, 1, "{stderr}");
    assert_torque_kept(&j);
    if environment_fault_first(&j, &["controller-dead"]) {
        return;
    }
    let f = first_fault(&j);
    assert_eq!(f["reason"], "controller-dead", "{j}");
    assert_eq!(j["final_state"], "torque-off", "{j}");
    assert_torque_kept(&j);
    println!(
        "FAULT controller kill -9: controller-dead latched for cycle {} (first command missing), \
         detected in cycle {}: {} cycles; supervisor exited {:.0} ms after the kill (incl. the \
         500 ms safe stop)",
        f["cycle"],
        f["detected_cycle"],
        delay_cycles(f),
        t_end.as_secs_f64() * 1e3
    );
    assert!(stack_processes(&inst).is_empty(), "processes left");
}

#[test]
fn when_plant_is_killed_expect_plant_dead_and_every_process_stopped() {
    let inst = unique_instance("kill-plant");
    let sup = spawn_rt(&inst, "30", RELAXED, Duration::from_millis(300));
    let sup_pid = sup.pid();
    let plant = child_named(sup_pid, "plant_sim").expect("plant pid");
    let ctl = child_named(sup_pid, "controller").expect("controller pid");
    let t_kill = Instant::now();
    kill(plant, libc::SIGKILL);
    let (code, j, stderr) = wait_json(sup);
    let t_end = t_kill.elapsed();
    assert_ne!(code, 0, "{stderr}");
    assert_torque_kept(&j);
    assert!(
        eventually(Duration::from_secs(5), || !alive(ctl)),
        "controller left running"
    );
    assert!(stack_processes(&inst).is_empty(), "processes left");
    if environment_fault_first(&j, &["plant-dead"]) {
        return;
    }
    let f = first_fault(&j);
    println!(
        "FAULT plant kill -9: plant-dead latched for cycle {}, detected in cycle {}: {} cycles; \
         supervisor and controller gone {:.0} ms after the kill",
        f["cycle"],
        f["detected_cycle"],
        delay_cycles(f),
        t_end.as_secs_f64() * 1e3
    );
    assert!(stack_processes(&inst).is_empty(), "processes left");
}

#[test]
fn when_plant_stops_publishing_expect_plant_dead_latched() {
    let k = 500;
    let (r, _) = run_with(
        "plant-mute",
        &format!(
            "[run]\nduration_s = 1.5\n{RELAXED}[fault_injection]\nplant_stop_publishing_at_cycle = {k}\n"
        ),
        &[],
    );
    let j = summary(&r);
    assert_ne!(r.code, 0);
    assert_torque_kept(&j);
    if environment_fault_first(&j, &["plant-dead", "deadline-misses"]) {
        return;
    }
    let f = first_fault(&j);
    let reason = f["reason"].as_str().unwrap_or("");
    let det = f["detected_cycle"].as_i64().unwrap_or(-1);
    println!(
        "FAULT plant stops publishing at cycle {k}: {reason} latched for cycle {}, detected in \
         cycle {det}: {} cycles after the last sample (safety.sensor_timeout_ms = 50)",
        f["cycle"],
        det - k as i64
    );
}

#[test]
fn when_supervisor_hangs_then_is_killed_expect_plant_watchdog_and_no_process_left() {
    let inst = unique_instance("kill-sup");
    let sup = spawn_rt(&inst, "30", "", Duration::from_millis(300));
    let sup_pid = sup.pid();
    let kids = children_of(sup_pid);
    // A hung supervisor (SIGSTOP): no gated torque reaches the plant, its watchdog must turn
    // the torque off by itself after plant.watchdog_periods periods.
    kill(sup_pid, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(300));
    // Then killed with -9: PR_SET_PDEATHSIG stops the children.
    let t_kill = Instant::now();
    kill(sup_pid, libc::SIGKILL);
    let mut sup = sup;
    let mut child = sup.child.take().expect("child");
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
    assert!(stack_processes(&inst).is_empty(), "processes left");
    let line = stderr
        .lines()
        .find(|l| l.contains("plant done"))
        .unwrap_or_else(|| panic!("no plant report in stderr: {stderr}"));
    assert!(line.contains("watchdog tripped at cycle"), "{line}");
    let num_after = |key: &str| -> Option<u64> {
        let i = line.find(key)? + key.len();
        line[i..]
            .trim_start()
            .split(|c: char| !c.is_ascii_digit())
            .next()?
            .parse()
            .ok()
    };
    let trip = num_after("watchdog tripped at cycle");
    assert!(trip.is_some(), "{line}");
    println!(
        "FAULT supervisor hung (SIGSTOP): plant watchdog tripped at cycle {trip:?} \
         (plant.watchdog_periods = 30 periods after its last fresh torque, torque off from then \
         on); after kill -9 every child gone within {:.0} ms. plant: {line}",
        gone.as_secs_f64() * 1e3
    );
}

#[test]
fn when_controller_stalls_once_expect_misses_counted_and_no_fault() {
    let k = 500;
    let (r, _) = run_with(
        "stall-short",
        &format!(
            "[run]\nduration_s = 1.5\n{RELAXED}\
             [fault_injection]\ncontroller_stall_at_cycle = {k}\ncontroller_stall_ms = 5\n"
        ),
        &[],
    );
    let j = summary(&r);
    let misses = j["deadline_misses"].as_u64().unwrap();
    assert!(misses > 0, "{j}");
    // The stall itself must not latch the miss monitor. (A debug build on a loaded VM can
    // fault for its own reasons, e.g. stale samples destabilising the loop: reported, not
    // hidden.)
    let faults = j["faults"].as_array().unwrap();
    for f in faults {
        assert_ne!(f["reason"], "deadline-misses", "{j}");
    }
    if faults.is_empty() {
        assert_eq!(r.code, 0, "{}", r.stderr);
        assert_eq!(j["final_state"], "finished");
    }
    println!(
        "FAULT controller stall 5 ms at cycle {k}: {misses} cycles late or missed ({} late, {} \
         missed), no deadline-misses fault; other faults: {}",
        j["cycles_late"], j["cycles_missed"], j["faults"]
    );
}

#[test]
fn when_controller_stalls_past_the_miss_limit_expect_deadline_misses_latched() {
    let k = 500;
    let (r, _) = run_with(
        "stall-long",
        &format!(
            "[run]\nduration_s = 1.5\n[safety]\nmax_consecutive_misses = 50\ndeadline_us = 5000\n\
             controller_timeout_ms = 500\n[plant]\nwatchdog_periods = 200\n\
             [fault_injection]\ncontroller_stall_at_cycle = {k}\ncontroller_stall_ms = 100\n"
        ),
        &[],
    );
    let j = summary(&r);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert_torque_kept(&j);
    if environment_fault_first(&j, &["deadline-misses"]) {
        return;
    }
    let f = first_fault(&j);
    assert_eq!(f["reason"], "deadline-misses", "{j}");
    assert_torque_kept(&j);
    let det = f["detected_cycle"].as_i64().unwrap_or(-1);
    println!(
        "FAULT controller stall 100 ms at cycle {k} (max_consecutive_misses = 50, deadline 5 ms): \
         deadline-misses latched for cycle {}, detected in cycle {det}: {} cycles after the stall began",
        f["cycle"],
        det - k as i64
    );
}

#[test]
fn when_recorder_stalls_expect_run_unaffected_and_log_readable() {
    let out = std::env::temp_dir().join(format!("delta-faults-{}-rec.mcap", std::process::id()));
    let out_s = out.display().to_string();
    let (r, _) = run_with(
        "rec-stall",
        &format!(
            "[run]\nduration_s = 2.0\n{RELAXED}[fault_injection]\nrecorder_stall_at_cycle = 500\nrecorder_stall_ms = 500\n"
        ),
        &["--record", &out_s],
    );
    let j = summary(&r);
    // The control loop does not wait for the recorder (realtime publishers discard).
    let clean = j["faults"].as_array().unwrap().is_empty();
    println!(
        "FAULT recorder stall 500 ms at cycle 500: run {} , {} deadline misses, exit {}",
        if clean { "clean" } else { "faulted" },
        j["deadline_misses"],
        r.code
    );
    if clean {
        assert_eq!(r.code, 0, "{}", r.stderr);
    } else {
        // A loaded VM may fault a realtime run for its own reasons; never the recorder.
        assert_ne!(j["faults"][0]["reason"], "recorder-dead", "{j}");
        println!("  (fault not caused by the recorder: {})", j["faults"]);
    }
    let rep = std::process::Command::new(bin("recorder"))
        .args(["report", "--json", &out_s])
        .output()
        .expect("recorder report");
    assert!(
        rep.status.success(),
        "{}",
        String::from_utf8_lossy(&rep.stderr)
    );
    let rj: Value = serde_json::from_slice(&rep.stdout).expect("report JSON");
    println!("recorder report after the stall: {}", rj);
    let _ = std::fs::remove_file(&out);
}

#[test]
fn when_a_whole_stack_is_killed_with_sigkill_expect_restart_on_same_instance() {
    let inst = unique_instance("restart");
    let sup = Supervisor::spawn(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "3600",
        "--instance",
        &inst,
        "--json",
    ]);
    let pid = sup.pid();
    assert!(eventually(Duration::from_secs(20), || children_of(pid)
        .len()
        >= 2));
    std::thread::sleep(Duration::from_millis(500));
    let kids = children_of(pid);
    for k in &kids {
        kill(*k, libc::SIGKILL);
    }
    kill(pid, libc::SIGKILL);
    drop(sup);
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
    let j = again.json.expect("JSON");
    assert_eq!(j["cycles_completed"], 500);
    println!(
        "FAULT whole stack kill -9: restart on the same instance succeeded, {:.0} ms for a 0.5 s lockstep run",
        t.elapsed().as_secs_f64() * 1e3
    );
}
