//! A peer built against another message layout (`foreign_peer`: the stack's service names, a
//! payload with our type name `delta_rt.SensorSample.v3` and another size): it can neither
//! make a stack start on its instance nor disturb a running one. Asserts on exit codes,
//! messages and processes, never on timings.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use delta_tests::{
    RunResult, Supervisor, alive, children_of, eventually, send_signal, stack_processes,
    unique_instance,
};

/// The exit code of `foreign_peer` when the service exists with another layout.
const PEER_REFUSED: i32 = 3;

/// A `foreign_peer` holding the sensor service of an instance; stopped (SIGTERM) on drop.
struct HeldBy(Child);

impl HeldBy {
    /// Starts `foreign_peer --instance I ARGS` and waits for its `HOLDING` line.
    fn start(instance: &str, args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_foreign_peer"))
            .args(["--instance", instance])
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn foreign_peer");
        let mut line = String::new();
        let out = child.stdout.take().expect("stdout");
        let _ = BufReader::new(out).read_line(&mut line);
        assert!(
            line.starts_with("HOLDING"),
            "foreign_peer did not hold: {line:?}"
        );
        println!("foreign peer: {}", line.trim());
        Self(child)
    }

    fn pid(&self) -> u32 {
        self.0.id()
    }
}

impl Drop for HeldBy {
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

/// Runs `supervisor run ARGS` to its end while recording every child it had.
fn run_watching_children(args: &[&str]) -> (RunResult, Vec<u32>) {
    let mut sup = Supervisor::spawn(args);
    let pid = sup.pid();
    let mut seen = Vec::new();
    let mut child = sup.child.take().expect("child");
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(30) {
        for c in children_of(pid) {
            if !seen.contains(&c) {
                seen.push(c);
            }
        }
        if matches!(child.try_wait(), Ok(Some(_))) {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let out = child.wait_with_output().expect("wait supervisor");
    (RunResult::from_output(&out), seen)
}

/// The supervisor's own error line of a stderr (iceoryx2 may print warnings before it).
fn supervisor_line(stderr: &str) -> &str {
    stderr
        .lines()
        .find(|l| l.starts_with("supervisor run:"))
        .unwrap_or(stderr)
}

fn lockstep_args<'a>(instance: &'a str, duration: &'a str) -> Vec<&'a str> {
    vec![
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        duration,
        "--instance",
        instance,
        "--json",
    ]
}

#[test]
fn when_a_foreign_layout_holds_the_sensor_service_expect_exit_2_naming_it_and_nothing_started() {
    for clock in ["lockstep", "realtime"] {
        let inst = unique_instance("foreign-held");
        let peer = HeldBy::start(&inst, &[]);
        let (r, children) = run_watching_children(&[
            "run",
            "--clock",
            clock,
            "--duration-s",
            "1",
            "--instance",
            &inst,
            "--json",
        ]);
        let service = format!("{inst}/sensor");
        assert_eq!(r.code, 2, "{clock}: {}", r.stderr);
        assert!(
            r.stderr.contains(&format!("'{service}'"))
                && r.stderr.contains("another payload layout"),
            "{clock}: the message does not name the incompatible service: {}",
            r.stderr
        );
        assert!(r.stdout.trim().is_empty(), "{clock}: {}", r.stdout);
        assert!(
            children.is_empty(),
            "{clock}: children started: {children:?}"
        );
        let left: Vec<u32> = stack_processes(&inst)
            .into_iter()
            .filter(|p| *p != peer.pid())
            .collect();
        assert!(left.is_empty(), "{clock}: processes left: {left:?}");
        println!(
            "BAD INPUT foreign layout ({clock}): exit 2, no child started, {}",
            supervisor_line(&r.stderr)
        );
        // The peer gone, the instance works again with no cleanup.
        drop(peer);
        let again = delta_tests::run(&lockstep_args(&inst, "0.2"));
        assert_eq!(again.code, 0, "{clock}: restart: {}", again.stderr);
    }
}

#[test]
fn when_a_foreign_layout_peer_looks_like_a_stack_process_expect_exit_2_instance_in_use() {
    // A process of another version names its node `<instance>.<role>`: the instance check
    // refuses before any port is opened.
    let inst = unique_instance("foreign-node");
    let node = format!("{inst}.plant");
    let peer = HeldBy::start(&inst, &["--node-name", &node]);
    let (r, children) = run_watching_children(&lockstep_args(&inst, "1"));
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("in use") && r.stderr.contains(&node),
        "{}",
        r.stderr
    );
    assert!(children.is_empty(), "children started: {children:?}");
    assert!(alive(peer.pid()));
    println!(
        "BAD INPUT foreign layout as {node}: exit 2, no child started, {}",
        supervisor_line(&r.stderr)
    );
}

#[test]
fn when_a_foreign_layout_peer_joins_a_running_stack_expect_peer_refused_and_run_unaffected() {
    // Lockstep, deterministic: the run must complete every cycle with no fault. A long run
    // (an hour of robot time) that is surely still running when the peer tries, stopped once
    // the peer was refused (`supervisor stop`, exit 130).
    let inst = unique_instance("foreign-join");
    let sup = Supervisor::spawn(&lockstep_args(&inst, delta_tests::LONG_RUN_S));
    let pid = sup.pid();
    assert!(
        eventually(Duration::from_secs(20), || children_of(pid).len() >= 2),
        "the stack did not start"
    );
    // The loops run (the plant's samples come; the tap drains them, so the lockstep plant
    // never waits for it, and stays until the stack has exited).
    let mut cfg = delta_core::config::StackConfig::default();
    cfg.run.instance = inst.clone();
    cfg.run.clock = delta_core::config::ClockMode::Lockstep;
    let tap = delta_tests::tap::Tap::start(&cfg, Duration::from_secs(20));
    assert!(
        tap.wait_for_samples(Duration::from_secs(20)),
        "the loops never ran"
    );
    let peer = Command::new(env!("CARGO_BIN_EXE_foreign_peer"))
        .args(["--instance", &inst, "--hold-s", "0"])
        .output()
        .expect("run foreign_peer");
    let still_running = alive(pid);
    let peer_err = String::from_utf8_lossy(&peer.stderr);
    let r = delta_tests::stop_run(sup, &inst);
    drop(tap);

    assert!(
        still_running,
        "the run ended before the peer tried: the check proves nothing"
    );
    assert_eq!(peer.status.code(), Some(PEER_REFUSED), "{peer_err}");
    assert!(
        peer_err.contains(&format!("'{inst}/sensor'"))
            && peer_err.contains("another payload layout"),
        "{peer_err}"
    );
    // Undisturbed: stopped (130), no fault, every cycle it ran completed.
    delta_tests::assert_stopped_clean(&r);
    let j = r.summary();
    assert!(eventually(Duration::from_secs(5), || stack_processes(
        &inst
    )
    .is_empty()));
    println!(
        "BAD INPUT foreign layout joining a running stack: peer exit {PEER_REFUSED}, {}; the run: \
         {} cycles, no fault, exit 0",
        peer_err.trim(),
        j["cycles_completed"]
    );
}
