//! Helpers for the multi-process tests: find the built binaries, give every test a unique
//! instance name, run the supervisor and parse its JSON, kill what is left on drop, and the
//! scaffolding the fault and bad-input tests share (temporary config files, fault summaries,
//! measured delays, bounded retries of realtime runs).
//!
//! # The binaries are release builds
//!
//! Cargo does not build another package's binaries for a test, so the first call to
//! [`bin_dir`] in a test process runs
//! `cargo build --release --bins -p supervisor -p controller -p plant_sim -p recorder -p virtual_drive` into the
//! test's own target directory (`<target>/release/`; a no-op when they are up to date). It
//! builds **release** binaries whatever the test's profile: the realtime tests measure a 1 ms
//! loop, and debug code on a loaded machine misses its deadlines for its own reasons, which
//! made the realtime fault tests inconclusive. The build runs once per test process
//! (a [`OnceLock`]); `cargo test --workspace` therefore never runs against stale binaries.
//! Set `$DELTA_BIN_DIR` to use binaries from elsewhere (nothing is built then).
//!
//! The example `plant_sim --example external_plant` (the external plant of
//! `supervisor run --plant external`) is built with them, into `<target>/release/examples/`
//! ([`example_bin`]).
//!
//! The test-only binaries of this package (`foreign_peer`) are built by cargo itself for the
//! integration tests (`env!("CARGO_BIN_EXE_foreign_peer")`), in the test's profile.

pub mod foxglove_kit;
pub mod fuzz;
pub mod kits;
pub mod live_client;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use serde_json::Value;

pub mod kickcat;
pub mod soem;
pub mod tap;

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// The process binaries the tests spawn.
pub const STACK_BINARIES: [&str; 5] = [
    "supervisor",
    "controller",
    "plant_sim",
    "recorder",
    "virtual_drive",
];

/// The examples the tests spawn (of the packages in [`STACK_BINARIES`]).
pub const STACK_EXAMPLES: [&str; 1] = ["external_plant"];

/// Torque limit of the gate and the actuators (`safety.torque_limit_nm` default), N m.
pub const LIMIT_NM: f64 = 23.0;

/// `--duration-s` of a run that a test stops itself (a signal, `supervisor stop`, a kill):
/// longer than any test waits on any machine, and under the recorder's automatic split
/// (`delta_core::config::recorder::AUTO_SPLIT_FROM_S`, an hour), so a recorded run is one file.
pub const LONG_RUN_S: &str = "1800";

/// Most runs a realtime fault test makes before it fails ([`conclusive`]). CI's machine on
/// 2026-12-21 made three runs of 3.6 s in a row inconclusive (16-30 % of the cycles late, the
/// controller's wake-up p99 at 813 us where this VM has 0.2 us when quiet): an attempt costs
/// seconds only when the machine is that noisy.
pub const MAX_ATTEMPTS: u32 = 5;

static BUILT: OnceLock<PathBuf> = OnceLock::new();

/// The directory holding the stack's (release) binaries, built once per test process.
pub fn bin_dir() -> PathBuf {
    if let Ok(d) = std::env::var("DELTA_BIN_DIR") {
        return PathBuf::from(d);
    }
    BUILT.get_or_init(build_binaries).clone()
}

/// Builds the process binaries, release profile, in the test's own target directory.
fn build_binaries() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // <target>/<profile>/deps/<test>-<hash>
    let target_dir = exe
        .parent()
        .and_then(Path::parent)
        .and_then(Path::parent)
        .map(PathBuf::from)
        .expect("target directory");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.arg("build")
        .arg("--release")
        .arg("--bins")
        .arg("--manifest-path")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml"))
        .arg("--target-dir")
        .arg(&target_dir);
    for b in STACK_BINARIES {
        cmd.arg("-p").arg(b);
    }
    for e in STACK_EXAMPLES {
        cmd.arg("--example").arg(e);
    }
    eprintln!(
        "delta_tests: building the release binaries of {STACK_BINARIES:?} into {}",
        target_dir.join("release").display()
    );
    let status = cmd
        .status()
        .expect("run cargo build for the stack binaries");
    assert!(status.success(), "building the stack binaries failed");
    target_dir.join("release")
}

/// Path of a stack binary; panics when it has not been built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} not found after building the stack binaries",
        p.display()
    );
    p
}

/// Path of an example binary of [`STACK_EXAMPLES`]; panics when it has not been built.
pub fn example_bin(name: &str) -> PathBuf {
    let p = bin_dir().join("examples").join(name);
    assert!(
        p.is_file(),
        "{} not found after building the stack binaries",
        p.display()
    );
    p
}

/// True while an iceoryx2 node named `name` (`<instance>.<role>`) is alive.
pub fn node_alive(name: &str) -> bool {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    set_log_level_from_env_or(LogLevel::Error);
    let mut found = false;
    let _ = Node::<ipc::Service>::list(delta_ipc::services::iceoryx_config(), |state| {
        if let NodeState::Alive(view) = &state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == name)
        {
            found = true;
        }
        CallbackProgression::Continue
    });
    found
}

/// A unique instance name for this test process and call.
pub fn unique_instance(tag: &str) -> String {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    format!("t{}-{}-{}", std::process::id(), n, tag)
}

/// A file under the temporary directory, unique to this test process, removed on drop.
#[derive(Debug)]
pub struct TempFile(PathBuf);

impl TempFile {
    /// `<tmp>/delta-tests-<pid>-<n>-<tag>.<ext>` (not created).
    pub fn new(tag: &str, ext: &str) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let name = format!("delta-tests-{}-{n}-{tag}.{ext}", std::process::id());
        let p = std::env::temp_dir().join(name);
        let _ = std::fs::remove_file(&p);
        Self(p)
    }

    /// The path.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// The path as a string (temporary paths are UTF-8 here).
    pub fn path_str(&self) -> String {
        self.0.display().to_string()
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Writes a TOML configuration `text` to a temporary file.
pub fn config_file(tag: &str, text: &str) -> TempFile {
    let f = TempFile::new(tag, "toml");
    std::fs::write(f.path(), text).expect("write config");
    f
}

/// One realtime stack at a time per test process: the tests of one binary run on parallel
/// threads, and two realtime stacks pinned to the same cores at the same SCHED_FIFO
/// priorities would take each other's cycles (their polling windows exclude each other), so
/// a test would measure the other test, not its fault. Lockstep runs do not take it.
static REALTIME_TURN: Mutex<()> = Mutex::new(());

/// True when `supervisor ARGS` runs the realtime stack (the default clock).
fn runs_realtime(args: &[&str]) -> bool {
    let stack = matches!(args.first(), Some(&"run") | Some(&"bench-jitter"));
    let lockstep = args
        .windows(2)
        .any(|w| w[0] == "--clock" && w[1] == "lockstep");
    stack && !lockstep
}

/// A running supervisor, killed (with its children via PDEATHSIG) on drop.
#[derive(Debug)]
pub struct Supervisor {
    /// The process.
    pub child: Option<Child>,
    /// Held while a realtime stack runs ([`REALTIME_TURN`]).
    _turn: Option<MutexGuard<'static, ()>>,
}

impl Supervisor {
    /// Starts `supervisor ARGS` with stdout captured. A `run` that names neither
    /// `--record PATH` nor `--no-record` gets `--no-record`, so tests never leave a log under
    /// `runs/` (the default of `supervisor run`).
    pub fn spawn(args: &[&str]) -> Self {
        Self::spawn_with_env(args, &[])
    }

    /// [`Self::spawn`] with environment variables `env` set for the supervisor (and so for
    /// its children).
    pub fn spawn_with_env(args: &[&str], env: &[(&str, &str)]) -> Self {
        let unrecorded = args.first() == Some(&"run")
            && !args.iter().any(|a| *a == "--record" || *a == "--no-record");
        // A panicking test poisons the lock; the next one may still run.
        let turn =
            runs_realtime(args).then(|| REALTIME_TURN.lock().unwrap_or_else(|e| e.into_inner()));
        let child = Command::new(bin("supervisor"))
            .args(args)
            .args(unrecorded.then_some("--no-record"))
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn supervisor");
        Self {
            child: Some(child),
            _turn: turn,
        }
    }

    /// Pid of the supervisor.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, |c| c.id())
    }

    /// Waits for the end and returns its output.
    pub fn wait(mut self) -> Output {
        let c = self.child.take().expect("child");
        c.wait_with_output().expect("wait supervisor")
    }

    /// Waits for the end and parses the output.
    pub fn wait_result(self) -> RunResult {
        RunResult::from_output(&self.wait())
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The result of a run: exit code and the parsed JSON object (if stdout was one).
#[derive(Debug)]
pub struct RunResult {
    /// Exit code (-1 if killed by a signal).
    pub code: i32,
    /// The JSON summary.
    pub json: Option<Value>,
    /// stderr text.
    pub stderr: String,
    /// stdout text.
    pub stdout: String,
}

impl RunResult {
    /// Parses a finished process's output.
    pub fn from_output(out: &Output) -> Self {
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        Self {
            code: out.status.code().unwrap_or(-1),
            json: serde_json::from_str(stdout.trim()).ok(),
            stderr: String::from_utf8_lossy(&out.stderr).to_string(),
            stdout,
        }
    }

    /// The JSON summary; panics with stdout and stderr when there is none.
    pub fn summary(&self) -> &Value {
        self.json.as_ref().unwrap_or_else(|| {
            panic!(
                "no JSON summary (exit {}); stdout: {} stderr: {}",
                self.code, self.stdout, self.stderr
            )
        })
    }
}

/// Runs `supervisor ARGS` to the end.
pub fn run(args: &[&str]) -> RunResult {
    Supervisor::spawn(args).wait_result()
}

/// `supervisor run --allow-fault-injection --config <config> --instance <unique> --json
/// EXTRA`: returns the result and the instance name.
pub fn run_with_config(tag: &str, config: &str, extra: &[&str]) -> (RunResult, String) {
    let inst = unique_instance(tag);
    let (sup, _cfg) = spawn_with_config(&inst, config, extra);
    (sup.wait_result(), inst)
}

/// `supervisor run --config <config> --instance <instance> --json EXTRA`, not waited for.
/// The config file lives as long as the returned guard (the supervisor reads it at start).
pub fn spawn_with_config(instance: &str, config: &str, extra: &[&str]) -> (Supervisor, TempFile) {
    let cfg = config_file(instance, config);
    let cfg_s = cfg.path_str();
    let mut args = vec![
        "run",
        "--allow-fault-injection",
        "--config",
        &cfg_s,
        "--instance",
        instance,
        "--json",
    ];
    args.extend_from_slice(extra);
    (Supervisor::spawn(&args), cfg)
}

/// A number of a JSON object; panics naming the key when missing.
pub fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// The first fault of a summary (`Value::Null` when none).
pub fn first_fault(j: &Value) -> &Value {
    &j["faults"][0]
}

/// The reasons of every fault of a summary, in order.
pub fn fault_reasons(j: &Value) -> Vec<String> {
    j["faults"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|f| f["reason"].as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default()
}

/// Asserts the largest torque the gate sent is finite and within [`LIMIT_NM`], and, on the
/// plant's side (`plant_applied`: the plant's own last sample), that the plant's last torque
/// is within the limit too and, after a fault with the plant alive, exactly zero and
/// acknowledged.
pub fn assert_torque_kept(j: &Value) {
    let m = num(j, "max_abs_torque_nm");
    assert!(
        m.is_finite() && m <= LIMIT_NM,
        "max applied torque {m} N m: {j}"
    );
    let p = &j["plant_applied"];
    let tau: Vec<f64> = p["tau_nm"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    assert_eq!(
        tau.len(),
        3,
        "the plant's last sample is in the summary: {j}"
    );
    assert!(
        tau.iter().all(|t| t.is_finite() && t.abs() <= LIMIT_NM),
        "the plant applied {tau:?}: {j}"
    );
    let faulted = j["faults"].as_array().is_some_and(|f| !f.is_empty());
    let plant_gone = j["faults"]
        .as_array()
        .into_iter()
        .flatten()
        .any(|f| f["reason"] == "plant-dead" || f["reason"] == "plant-watchdog");
    if faulted && !plant_gone && j["final_state"] == "torque-off" {
        assert_eq!(
            p["mode"], "off",
            "the plant holds a torque after the stop: {j}"
        );
        assert_eq!(tau, [0.0; 3], "the plant's torque after the stop: {j}");
        assert_eq!(j["torque_off_acknowledged"], true, "{j}");
    }
}

/// `detected_cycle - cycle` of a fault: the measured reaction delay, cycles.
pub fn delay_cycles(fault: &Value) -> i64 {
    fault["detected_cycle"].as_i64().unwrap_or(-1) - fault["cycle"].as_i64().unwrap_or(0)
}

/// Prints the measured reaction to a fault, one line starting with `FAULT <label>:`.
pub fn report_fault(label: &str, j: &Value) {
    let f = first_fault(j);
    println!(
        "FAULT {label}: {} latched for cycle {}, detected in cycle {}: delay {} cycles; final \
         state {}; max applied torque {:.3} N m; message: {}",
        f["reason"],
        f["cycle"],
        f["detected_cycle"],
        delay_cycles(f),
        j["final_state"],
        j["max_abs_torque_nm"].as_f64().unwrap_or(f64::NAN),
        f["message"]
    );
}

/// What one attempt of a realtime fault test found.
#[derive(Debug)]
pub enum Attempt<T> {
    /// The run got to the injected fault: its reaction was checked.
    Conclusive(T),
    /// The machine pre-empted the check (the run faulted on its own before the injection),
    /// with what happened.
    Preempted(String),
}

/// Runs `attempt` (given the attempt number, from 1) until one is [`Attempt::Conclusive`],
/// at most [`MAX_ATTEMPTS`] times, printing each; **panics** when no attempt got to the
/// injected fault, so a test never passes without checking its reaction.
pub fn conclusive<T>(label: &str, attempt: impl FnMut(u32) -> Attempt<T>) -> T {
    conclusive_within(label, MAX_ATTEMPTS, attempt)
}

/// [`conclusive`] with at most `max_attempts` attempts.
pub fn conclusive_within<T>(
    label: &str,
    max_attempts: u32,
    mut attempt: impl FnMut(u32) -> Attempt<T>,
) -> T {
    let mut why = Vec::new();
    for n in 1..=max_attempts {
        match attempt(n) {
            Attempt::Conclusive(t) => {
                println!("ATTEMPT {label} {n}/{max_attempts}: got to the injected fault");
                return t;
            }
            Attempt::Preempted(w) => {
                println!("ATTEMPT {label} {n}/{max_attempts}: pre-empted by the machine: {w}");
                why.push(w);
            }
        }
    }
    panic!("{label}: none of {max_attempts} attempts got to the injected fault: {why:#?}")
}

/// True for the faults a disturbance of the machine (a stall of this shared VM's host) can
/// latch by itself: the timing monitors (`deadline-misses`, `controller-silent`, the plant's
/// watchdog), and `plant-dead` when it is the plant's silence (`no sensor sample for N ms`),
/// not its death.
pub fn is_timing_fault(fault: &Value) -> bool {
    match fault["reason"].as_str() {
        Some("deadline-misses" | "controller-silent" | "plant-watchdog") => true,
        Some("plant-dead") => fault["message"]
            .as_str()
            .is_some_and(|m| m.contains("no sensor sample for")),
        _ => false,
    }
}

/// What the stack itself recorded of a disturbance of its timing (cycles late, missed,
/// stale; the loop's worst latency, the stage each late cycle is charged to), or `None` when
/// it recorded none.
pub fn timing_evidence(j: &Value) -> Option<String> {
    let n = |k: &str| j[k].as_u64().unwrap_or(0);
    let (late, missed, stale) = (
        n("cycles_late"),
        n("cycles_missed"),
        n("stale_sensor_cycles"),
    );
    (late + missed + stale > 0).then(|| {
        format!(
            "the stack counted {late} cycles late, {missed} missed, {stale} stale; loop latency \
             max {} us; late by stage {}",
            j["loop_latency_us"]["max"], j["late_by_stage"]
        )
    })
}

/// `what` with the evidence, when the run's first fault is a timing fault
/// ([`is_timing_fault`]) and the stack recorded the disturbance ([`timing_evidence`]).
/// **Panics** otherwise: any other fault (or a timing fault without a late or missed cycle
/// behind it) is not the machine's doing, and a test never retries it away.
pub fn machine_disturbed(j: &Value, what: &str) -> String {
    let f = first_fault(j);
    match (is_timing_fault(f), timing_evidence(j)) {
        (true, Some(evidence)) => format!("{what}: {} ({evidence})", f["message"]),
        (true, None) => panic!(
            "{what}: a timing fault without a late, missed or stale cycle counted, not a \
             disturbance of the machine: {}",
            j["faults"]
        ),
        (false, _) => panic!(
            "{what}: not a timing fault, so not a disturbance of the machine: {}",
            j["faults"]
        ),
    }
}

/// `Some(why)` when the run latched a fault before cycle `k` (the injection) and that fault
/// is the machine's: a timing fault with the stack's own record of the disturbance
/// ([`machine_disturbed`], printed by [`conclusive`]). A fault at or after `k` is the
/// reaction under test and is left to the caller's assertions. Any other fault before `k`
/// fails the test (it panics): it did not come from the injection, nor from the machine.
///
/// A fault of the expected reason latched for a cycle before `k` did not come from the
/// injection either (e.g. `plant-dead` after a stall of the machine): it is pre-emption
/// too, never accepted as the reaction (`_expected` is kept for the callers' reading).
pub fn preempted_before(j: &Value, k: u64, _expected: &[&str]) -> Option<String> {
    let f = first_fault(j);
    let reason = f["reason"].as_str()?;
    let cycle = f["cycle"].as_u64().unwrap_or(0);
    (cycle < k).then(|| {
        machine_disturbed(
            j,
            &format!("{reason} latched for cycle {cycle}, before the injection in cycle {k}"),
        )
    })
}

/// `Some(why)` when the run's first fault is not one of `expected` (for faults provoked from
/// outside at a wall-clock time, e.g. a kill: any other first fault came before it) and it
/// is the machine's ([`machine_disturbed`]); any other first fault fails the test.
pub fn preempted_by_other(j: &Value, expected: &[&str]) -> Option<String> {
    let reason = first_fault(j)["reason"].as_str()?;
    (!expected.contains(&reason))
        .then(|| machine_disturbed(j, &format!("{reason} latched before the provoked fault")))
}

/// What the EtherCAT plant's exit line (or fault text) counts of lost frames: `N sampling
/// frames lost (periods without a reading), M torque frames lost (torques a period late),
/// longest run R periods`. The last such line of `stderr`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameLosses {
    /// Sampling frames lost: periods without a reading (no sample published).
    pub sampling: u64,
    /// Torque frames lost: torques that reached the drives a period late.
    pub torque: u64,
    /// The longest run of periods with a lost frame.
    pub longest_run: u64,
    /// The frame pump's late replies dropped (replies after their frame's deadline).
    pub late_replies: u64,
}

impl FrameLosses {
    /// From the plant's stderr; `None` when it printed no such line (a start that failed).
    pub fn of(stderr: &str) -> Option<Self> {
        let line = stderr
            .lines()
            .rfind(|l| l.contains("sampling frames lost"))?;
        Some(Self {
            sampling: number_before(line, "sampling frames lost")?,
            torque: number_before(line, "torque frames lost")?,
            longest_run: number_after(line, "longest run")?,
            late_replies: stderr
                .lines()
                .rev()
                .find_map(|l| number_after(l, "late replies dropped"))
                .unwrap_or(0),
        })
    }
}

/// For a run on EtherCAT drives: `Some(why)` when its first fault is the machine's
/// ([`machine_disturbed`]), or a `hardware-fault` that is only the run of lost frames
/// (`FRAME_LOST`: frames lost in `safety.max_consecutive_misses` periods in a row, the link
/// up) the plant counted (the emulator, a process of this host, was not scheduled for that
/// long). `None` without a fault; panics for any other first fault. Call it only for a
/// fault that came before what the test provokes.
pub fn ethercat_disturbed(sut: &RunResult, what: &str) -> Option<String> {
    let j = sut.json.as_ref()?;
    let f = first_fault(j);
    f["reason"].as_str()?;
    if f["reason"] == "hardware-fault" {
        let losses = FrameLosses::of(&sut.stderr);
        let frame_lost = sut.stderr.contains("frames were lost (not back within")
            && !sut.stderr.contains("the link is down")
            && !sut.stderr.contains("reports a fault (statusword")
            && !sut.stderr.contains("working counter was not")
            && !sut.stderr.contains("left Operation enabled")
            && !sut.stderr.contains("the bus left OP");
        return match (frame_lost, losses) {
            (true, Some(l)) if l.longest_run > 0 => Some(format!(
                "{what}: hardware-fault of lost frames only (FRAME_LOST): {l:?}; {}",
                timing_evidence(j).unwrap_or_default()
            )),
            _ => panic!(
                "{what}: a hardware-fault that is not a run of lost frames: {}\n{}",
                j["faults"], sut.stderr
            ),
        };
    }
    Some(machine_disturbed(j, what))
}

/// Pids of the direct children of `pid` (from /proc).
pub fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in rd.flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) {
            // pid (comm) state ppid ...
            if let Some(rest) = stat.rsplit(')').next() {
                let f: Vec<&str> = rest.split_whitespace().collect();
                if f.get(1).and_then(|s| s.parse::<u32>().ok()) == Some(pid) {
                    out.push(p);
                }
            }
        }
    }
    out
}

/// The pid of the child of `parent` whose executable is `name`.
pub fn child_named(parent: u32, name: &str) -> Option<u32> {
    children_of(parent).into_iter().find(|p| {
        std::fs::read_to_string(format!("/proc/{p}/comm")).is_ok_and(|c| c.trim() == name)
    })
}

/// Live processes whose command line mentions `instance` (a stack left behind).
pub fn stack_processes(instance: &str) -> Vec<u32> {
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

/// Sends signal `sig` to `pid` (a process the test started, or one of its children).
pub fn send_signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) has no memory-safety preconditions.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

/// True while `/proc/<pid>` exists and is not a zombie.
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat
            .rsplit(')')
            .next()
            .is_some_and(|r| r.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// Polls `f` every 10 ms up to `timeout`.
pub fn eventually(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    f()
}

/// `recorder report --json PATH`, parsed; panics with stderr when it fails.
pub fn recorder_report(path: &Path) -> Value {
    let out = Command::new(bin("recorder"))
        .arg("report")
        .arg("--json")
        .arg(path)
        .output()
        .expect("run recorder report");
    assert!(
        out.status.success(),
        "recorder report {} failed: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object from recorder report")
}

/// `recorder recover IN OUT`; panics with stderr when it fails; returns its stdout.
pub fn recorder_recover(log: &Path, fixed: &Path) -> String {
    let out = Command::new(bin("recorder"))
        .arg("recover")
        .arg(log)
        .arg(fixed)
        .output()
        .expect("run recorder recover");
    assert!(
        out.status.success(),
        "recover failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A long lockstep `supervisor run --json` ([`LONG_RUN_S`]) on `instance`, returned once its children
/// (plant and controller at least) are up: a stack that is surely still running whatever the
/// machine's speed, for the tests that signal, kill or duplicate it.
pub fn spawn_long_lockstep(instance: &str) -> Supervisor {
    let sup = Supervisor::spawn(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        LONG_RUN_S,
        "--instance",
        instance,
        "--json",
    ]);
    let pid = sup.pid();
    assert!(
        eventually(Duration::from_secs(20), || children_of(pid).len() >= 2),
        "the stack's children did not start"
    );
    sup
}

/// Whether `pid` is a recorder process (`recorder record`).
pub fn is_recorder(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/comm")).is_ok_and(|c| c.trim() == "recorder")
}

/// Records a long lockstep run of `instance` into `log`, kills its recorder with SIGKILL once
/// the file holds some complete chunks (more than 1 MB), and waits for the run to end: a log
/// cut short by a crash, for the tests of `recorder recover`.
pub fn record_and_kill_recorder(instance: &str, log: &Path) {
    let sup = Supervisor::spawn(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "120",
        "--instance",
        instance,
        "--record",
        log.to_str().expect("utf-8 path"),
        "--json",
    ]);
    let mut recorder_pid = None;
    assert!(eventually(Duration::from_secs(20), || {
        recorder_pid = children_of(sup.pid()).into_iter().find(|&p| is_recorder(p));
        recorder_pid.is_some()
    }));
    // Wait for some complete chunks on disk, then kill the recorder without warning.
    assert!(eventually(Duration::from_secs(30), || {
        std::fs::metadata(log).is_ok_and(|m| m.len() > 1_000_000)
    }));
    let pid = recorder_pid.expect("recorder pid");
    send_signal(pid, libc::SIGKILL);
    let _ = sup.wait();
}

/// A fresh temporary directory, removed on drop: `<tmp>/delta-test-<pid>-<tag>` (the pid keeps
/// parallel test processes apart, the tag the tests of one process).
#[derive(Debug)]
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// Creates it (replacing a leftover of the same name).
    pub fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("delta-test-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("temp dir");
        Self(p)
    }

    /// A path inside it.
    pub fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `supervisor run --clock CLOCK --duration-s D --instance I --record LOG --json EXTRA...`.
pub fn record_run(
    clock: &str,
    duration_s: &str,
    instance: &str,
    log: &Path,
    extra: &[&str],
) -> RunResult {
    let mut args = vec![
        "run",
        "--clock",
        clock,
        "--duration-s",
        duration_s,
        "--instance",
        instance,
        "--record",
        log.to_str().expect("utf-8 path"),
        "--json",
    ];
    args.extend_from_slice(extra);
    run(&args)
}

/// What the plant reported applying, sample by sample, from a log's `/delta/sensor` (the
/// plant's own report, not the gate's bookkeeping).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    /// The sample's cycle.
    pub seq: u64,
    /// The mode of the torque in effect.
    pub mode: recorder::messages::ModeRecord,
    /// The torque in effect, N m.
    pub tau_nm: [f64; 3],
}

/// The plant's applied torques of the log at `path`, in seq order.
pub fn plant_view(path: &Path) -> Vec<Applied> {
    let log = recorder::reader::read_log(path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let mut v: Vec<Applied> = log
        .sensor
        .iter()
        .map(|s| Applied {
            seq: s.seq,
            mode: s.tau_applied_mode,
            tau_nm: s.tau_applied_nm,
        })
        .collect();
    v.sort_by_key(|a| a.seq);
    v
}

/// Asserts, on the plant's own reports in the log at `path`, that no applied torque ever
/// exceeded `limit_nm`, that the plant applied the safe-stop torque (if `safe_stop`) and
/// then exactly zero from some sample on to the end of the log, and returns the first
/// sample at zero (mode off). `tag` names the case in the messages.
pub fn assert_plant_stopped(path: &Path, limit_nm: f64, safe_stop: bool, tag: &str) -> u64 {
    use recorder::messages::ModeRecord;
    let v = plant_view(path);
    assert!(!v.is_empty(), "{tag}: no sensor samples in the log");
    for a in &v {
        assert!(
            a.tau_nm
                .iter()
                .all(|t| t.is_finite() && t.abs() <= limit_nm + 1e-9),
            "{tag}: the plant applied {:?} at sample {}",
            a.tau_nm,
            a.seq
        );
    }
    let last = v.last().unwrap();
    assert_eq!(
        (last.mode, last.tau_nm),
        (ModeRecord::Off, [0.0; 3]),
        "{tag}: the plant's last sample is not at zero torque"
    );
    // The tail at zero.
    let off_from = v
        .iter()
        .rposition(|a| a.mode != ModeRecord::Off || a.tau_nm != [0.0; 3])
        .map_or(0, |i| i + 1);
    let first_off = v[off_from].seq;
    if safe_stop {
        assert!(
            v.iter().any(|a| a.mode == ModeRecord::SafeStop),
            "{tag}: the plant never applied the safe-stop torque"
        );
        assert!(
            off_from > 0 && v[off_from - 1].mode == ModeRecord::SafeStop,
            "{tag}: zero torque did not follow the safe stop"
        );
    }
    first_off
}

/// The number after `key` in `line` ("watchdog tripped at cycle 361": 361).
pub fn number_after(line: &str, key: &str) -> Option<u64> {
    let i = line.find(key)? + key.len();
    line[i..]
        .trim_start()
        .split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// The number just before `key` in `line` ("313 torques applied": 313).
pub fn number_before(line: &str, key: &str) -> Option<u64> {
    let i = line.find(key)?;
    line[..i].split_whitespace().last()?.parse().ok()
}

/// Waits (at most `timeout`) until the stack running on `instance` (configuration `cfg`)
/// publishes a `supervisor_state` whose accepted run phase is `phase`, read on the topic as any
/// subscriber does (it drains the topic all along, so a lockstep gate never waits for it).
/// Call it once the stack runs: a node of the instance alive before `supervisor run` starts
/// makes it refuse the instance. True if the phase came.
pub fn wait_for_phase(
    cfg: &delta_core::config::StackConfig,
    phase: delta_core::phases::RunPhase,
    timeout: Duration,
) -> bool {
    wait_for_supervisor_state(cfg, timeout, |s| s.run_phase == phase.code())
}

/// Waits (at most `timeout`) until the stack of `cfg` publishes a `supervisor_state` for which
/// `wanted` is true (e.g. its mode `SupervisorMode::SafeStop`), read on the topic as
/// [`wait_for_phase`] does; true if one came.
pub fn wait_for_supervisor_state(
    cfg: &delta_core::config::StackConfig,
    timeout: Duration,
    mut wanted: impl FnMut(&delta_ipc::SupervisorState) -> bool,
) -> bool {
    use delta_ipc::{Role, StackNode, SupervisorState, Topic};
    let end = std::time::Instant::now() + timeout;
    let settings = delta_rt::ipc_settings(cfg);
    // The supervisor's services appear once it runs.
    let node = loop {
        if std::time::Instant::now() >= end {
            return false;
        }
        if node_alive(&format!("{}.supervisor", cfg.run.instance))
            && let Ok(n) = StackNode::new(&settings, Role::Recorder)
        {
            break n;
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let Ok(states) = delta_ipc::ports::incoming::<SupervisorState>(&node, Topic::SupervisorState)
    else {
        return false;
    };
    while std::time::Instant::now() < end {
        while let Ok(Some(s)) = states.subscriber.receive() {
            if wanted(&s) {
                return true;
            }
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    false
}

/// `ip` (iproute2) for the veth pairs of the EtherCAT tests ([`kits`] installs it when the
/// machine lacks it).
pub fn ensure_ip_tool() {
    let has_ip = || {
        Command::new("ip")
            .arg("-V")
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if !has_ip() {
        kits::ensure();
    }
    assert!(has_ip(), "ip (iproute2) does not run after tests/setup.sh");
}

/// The guard of the tests that need root (veth pairs, network namespaces, raw sockets): they
/// are `#[ignore]`d, with that reason, when the tests were built by another user
/// (`tests/build.rs`, `cfg(delta_root)`), so the runner reports them ignored, never passed. Run
/// anyway (`--include-ignored`, or built by root and run by another user), they fail here,
/// saying why.
pub fn require_root() {
    assert!(
        is_root(),
        "this test needs root (veth pairs, network namespaces, raw sockets): run the tests as root"
    );
}

/// True when the tests run as root (veth pairs, raw sockets).
pub fn is_root() -> bool {
    // SAFETY: no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// `ip ARGS`, true on success (stderr discarded).
pub fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A veth pair of its own for one test: `e<tag><pid>a`, the master's end, in this
/// namespace; `e<tag><pid>b`, the drives' end, in a network namespace of its own
/// (`delta-rt-<tag><pid>`), as a drive is on the far side of a cable. Both up, without IPv6
/// chatter; removed on drop (deleting one end deletes both, then the namespace).
#[derive(Debug)]
pub struct VethPair {
    /// The master's end (the stack's `--ethercat-interface`).
    pub master: String,
    /// The drives' end (the emulator's `--interface`), in [`VethPair::netns`].
    pub slave: String,
    /// The drives' network namespace.
    pub netns: String,
}

impl VethPair {
    /// Creates the namespace and the pair; `tag` (1-3 characters) keeps the tests of one
    /// process apart.
    pub fn new(tag: &str) -> Self {
        ensure_ip_tool();
        let id = std::process::id() % 100_000;
        let (master, slave) = (format!("e{tag}{id}a"), format!("e{tag}{id}b"));
        let netns = format!("delta-rt-{tag}{id}");
        assert!(master.len() <= 15, "interface name {master} too long");
        // Leftovers of an earlier process of the same pid.
        let _ = ip(&["link", "del", &master]);
        let _ = ip(&["netns", "del", &netns]);
        assert!(ip(&["netns", "add", &netns]), "ip netns add {netns}");
        let pair = Self {
            master,
            slave,
            netns,
        };
        assert!(
            ip(&[
                "link",
                "add",
                &pair.master,
                "type",
                "veth",
                "peer",
                "name",
                &pair.slave,
                "netns",
                &pair.netns,
            ]),
            "ip link add {} type veth peer name {} netns {}",
            pair.master,
            pair.slave,
            pair.netns
        );
        let _ = std::fs::write(
            format!("/proc/sys/net/ipv6/conf/{}/disable_ipv6", pair.master),
            "1",
        );
        let slave_sysctl = format!("/proc/sys/net/ipv6/conf/{}/disable_ipv6", pair.slave);
        pair.in_netns(|| {
            let _ = std::fs::write(&slave_sysctl, "1");
        });
        assert!(ip(&["link", "set", &pair.master, "up"]), "ip link set up");
        assert!(pair.set_slave_up(true), "ip -n {} link set up", pair.netns);
        pair
    }

    /// `virtual_drive --interface <the drives' end>`, to run in the drives'
    /// namespace (`ip netns exec`, which execs it: the child's pid is the emulator's).
    pub fn drives(&self) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.netns])
            .arg(bin("virtual_drive"))
            .args(["--interface", &self.slave]);
        c
    }

    /// True once a packet socket (`AF_PACKET`, what an EtherCAT slave emulator answers frames
    /// on) is bound to the drives' end in its namespace: `/proc/thread-self/net/packet` read
    /// from a thread in that namespace lists it with the interface's index.
    pub fn slave_socket_bound(&self) -> bool {
        self.in_netns(|| {
            let name = std::ffi::CString::new(self.slave.as_str()).expect("interface name");
            // SAFETY: a NUL-terminated name; if_nametoindex only reads it.
            let index = unsafe { libc::if_nametoindex(name.as_ptr()) };
            if index == 0 {
                return false;
            }
            let Ok(table) = std::fs::read_to_string("/proc/thread-self/net/packet") else {
                return false;
            };
            // sk RefCnt Type Proto Iface R Rmem User Inode
            table.lines().skip(1).any(|l| {
                let f: Vec<&str> = l.split_whitespace().collect();
                f.get(4).and_then(|i| i.parse::<u32>().ok()) == Some(index)
            })
        })
    }

    /// Waits (at most `timeout`) until [`VethPair::slave_socket_bound`], or `child` ended;
    /// panics with what the child printed when it did not come up.
    pub fn wait_for_slave_socket(&self, child: &mut Child, what: &str, timeout: Duration) {
        let start = Instant::now();
        loop {
            if self.slave_socket_bound() {
                return;
            }
            if let Ok(Some(status)) = child.try_wait() {
                let mut err = String::new();
                if let Some(mut e) = child.stderr.take() {
                    let _ = std::io::Read::read_to_string(&mut e, &mut err);
                }
                panic!("{what} ended before it opened its socket ({status}): {err}");
            }
            assert!(
                start.elapsed() < timeout,
                "{what} did not open its socket on {} within {timeout:?}",
                self.slave
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// `ip -n NS link set <the drives' end> up|down`; true on success.
    pub fn set_slave_up(&self, up: bool) -> bool {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.netns, "link", "set", &self.slave, state])
    }

    /// Runs `f` on a thread of its own that entered the drives' namespace (`setns`: the
    /// sockets it opens are in it), and returns its value.
    pub fn in_netns<T: Send>(&self, f: impl FnOnce() -> T + Send) -> T {
        let path = format!("/var/run/netns/{}", self.netns);
        std::thread::scope(|scope| {
            scope
                .spawn(|| {
                    let ns = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
                    // SAFETY: a namespace descriptor we opened; setns changes this thread only.
                    let rc = unsafe {
                        libc::setns(std::os::fd::AsRawFd::as_raw_fd(&ns), libc::CLONE_NEWNET)
                    };
                    assert_eq!(rc, 0, "setns {path}: {}", std::io::Error::last_os_error());
                    f()
                })
                .join()
                .expect("the namespace's thread")
        })
    }
}

impl Drop for VethPair {
    fn drop(&mut self) {
        let _ = ip(&["link", "del", &self.master]);
        let _ = ip(&["netns", "del", &self.netns]);
    }
}

/// `virtual_drive ARGS` on the drives' end of a [`VethPair`] (stdout discarded,
/// stderr kept), returned once its socket is bound ([`VethPair::wait_for_slave_socket`]), so
/// that discovery finds it: killed on drop, or stopped with SIGTERM by
/// [`VirtualDrives::finish`] so that it prints what each drive saw.
#[derive(Debug)]
pub struct VirtualDrives(Option<Child>);

impl VirtualDrives {
    /// Starts it with `args`.
    pub fn spawn(veth: &VethPair, args: &[&str]) -> Self {
        let mut child = veth
            .drives()
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("virtual_drive");
        veth.wait_for_slave_socket(&mut child, "virtual_drive", Duration::from_secs(10));
        Self(Some(child))
    }

    /// Stops it with SIGTERM and returns what it printed (its exit lines).
    pub fn finish(mut self) -> String {
        let c = self.0.take().expect("the emulator process");
        send_signal(c.id(), libc::SIGTERM);
        let out = c.wait_with_output().expect("wait virtual_drive");
        String::from_utf8_lossy(&out.stderr).into_owned()
    }
}

impl Drop for VirtualDrives {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// `supervisor run --plant ethercat --ethercat-interface MASTER --duration-s D --no-record
/// --instance INST --json`: the arguments of a run on EtherCAT drives.
pub fn ethercat_run_args<'a>(master: &'a str, inst: &'a str, duration_s: &'a str) -> Vec<&'a str> {
    vec![
        "run",
        "--plant",
        "ethercat",
        "--ethercat-interface",
        master,
        "--duration-s",
        duration_s,
        "--no-record",
        "--instance",
        inst,
        "--json",
    ]
}

/// The `--t0-ns` a supervisor gave its plant process (the realtime start time T0, on
/// CLOCK_MONOTONIC): read from the plant's command line once it runs, within `timeout`.
pub fn plant_t0_ns(supervisor_pid: u32, timeout: Duration) -> Option<u64> {
    let mut t0 = None;
    eventually(timeout, || {
        t0 = child_named(supervisor_pid, "plant_sim").and_then(|p| {
            let c = std::fs::read(format!("/proc/{p}/cmdline")).ok()?;
            let args: Vec<String> = c
                .split(|b| *b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            let i = args.iter().position(|a| a == "--t0-ns")?;
            args.get(i + 1)?.parse().ok()
        });
        t0.is_some()
    });
    t0
}

/// CLOCK_MONOTONIC now, ns (the stack's time base).
pub fn monotonic_ns() -> u64 {
    delta_rt::clock::monotonic_ns()
}

/// Sets `interface` down (SIOCSIFFLAGS, what `ip link set IF down` does, without a process
/// start between the two time stamps), in the calling thread's network namespace
/// ([`VethPair::in_netns`]): the link cut mid-run of the EtherCAT tests.
pub fn set_interface_down(interface: &str) {
    // SAFETY: a socket of our own and an ifreq we fill; both ioctls only read/write it.
    unsafe {
        let fd = libc::socket(libc::AF_INET, libc::SOCK_DGRAM, 0);
        assert!(fd >= 0, "socket for SIOCSIFFLAGS");
        let mut req: libc::ifreq = std::mem::zeroed();
        for (d, s) in req.ifr_name.iter_mut().zip(interface.bytes()) {
            *d = s as libc::c_char;
        }
        assert!(
            libc::ioctl(fd, libc::SIOCGIFFLAGS, &mut req) == 0,
            "SIOCGIFFLAGS"
        );
        req.ifr_ifru.ifru_flags &= !(libc::IFF_UP as libc::c_short);
        assert!(
            libc::ioctl(fd, libc::SIOCSIFFLAGS, &req) == 0,
            "SIOCSIFFLAGS"
        );
        libc::close(fd);
    }
}

/// `supervisor stop --instance INST` (the category-1 stop a user asks for), then the run's
/// end: for the tests that need a stack running until they have done what they check, and no
/// longer (a long run stopped, instead of a fixed length that must outlast the check).
pub fn stop_run(sup: Supervisor, instance: &str) -> RunResult {
    let stop = run(&["stop", "--instance", instance]);
    assert_eq!(
        stop.code, 0,
        "supervisor stop --instance {instance}: {}",
        stop.stderr
    );
    sup.wait_result()
}

/// Asserts a run ended by [`stop_run`] undisturbed: exit 130 (stopped), no fault, every cycle
/// it ran completed (its phases, the park after the stop included).
pub fn assert_stopped_clean(r: &RunResult) {
    assert_eq!(r.code, 130, "a stopped run: {} {}", r.stdout, r.stderr);
    let j = r.summary();
    assert_eq!(fault_reasons(j), Vec::<String>::new(), "{j}\n{}", r.stderr);
    assert_eq!(
        j["cycles_completed"], j["cycles"],
        "not every cycle completed: {j}"
    );
}

/// The cycles of the task phase in a run's summary (or `recorder report`): its `phases` entry;
/// a run of the paper's protocol (no `phases`) is all task.
pub fn task_cycles(j: &Value) -> u64 {
    j["phases"]
        .as_array()
        .and_then(|p| p.iter().find(|p| p["phase"] == "task"))
        .map_or(j["cycles"].as_u64(), |p| p["cycles"].as_u64())
        .unwrap_or_else(|| panic!("no task cycles in {j}"))
}

/// Asserts that a summary's run completed every one of its cycles (the phases around the task
/// included) and that its task lasted `task` cycles (`run.duration_s`).
pub fn assert_every_cycle_completed(j: &Value, task: u64) {
    assert_eq!(
        j["cycles_completed"], j["cycles"],
        "not every cycle completed: {j}"
    );
    assert_eq!(task_cycles(j), task, "the task's cycles: {j}");
}
