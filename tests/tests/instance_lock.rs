//! One stack per instance, by the instance's lock (`delta_rt::instance_lock`): two supervisors
//! started together, processes started by hand beside a stack (and a stack beside them), an
//! orphaned child of a killed supervisor, and a lock file left behind by an earlier run.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use delta_rt::instance_lock::{InstanceLock, lock_path};
use delta_tests::{
    TempFile, alive, bin, child_named, config_file, eventually, send_signal, spawn_long_lockstep,
    stack_processes, unique_instance,
};

/// Longest a 0.5 s lockstep run (or its refusal) may take here before the test calls it hung.
const RUN_TIMEOUT: Duration = Duration::from_secs(60);

/// A process whose stdout and stderr go to files (no pipe a lingering grandchild could hold
/// open), killed on drop.
struct Spawned {
    child: Child,
    stdout: TempFile,
    stderr: TempFile,
}

impl Spawned {
    fn new(program: PathBuf, args: &[&str], tag: &str) -> Self {
        let stdout = TempFile::new(&format!("{tag}-out"), "txt");
        let stderr = TempFile::new(&format!("{tag}-err"), "txt");
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(stdout.path()).expect("stdout file"))
            .stderr(std::fs::File::create(stderr.path()).expect("stderr file"))
            .spawn()
            .expect("spawn");
        Self {
            child,
            stdout,
            stderr,
        }
    }

    /// Waits at most `timeout`; `None` (after killing it) when it did not end by then.
    fn wait_code(&mut self, timeout: Duration) -> Option<i32> {
        let start = Instant::now();
        loop {
            if let Ok(Some(st)) = self.child.try_wait() {
                return Some(st.code().unwrap_or(-1));
            }
            if start.elapsed() > timeout {
                let _ = self.child.kill();
                let _ = self.child.wait();
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(self.stderr.path()).unwrap_or_default()
    }

    fn stdout(&self) -> String {
        std::fs::read_to_string(self.stdout.path()).unwrap_or_default()
    }
}

impl Drop for Spawned {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn short_lockstep_run(instance: &str, tag: &str) -> Spawned {
    Spawned::new(
        bin("supervisor"),
        &[
            "run",
            "--instance",
            instance,
            "--clock",
            "lockstep",
            "--duration-s",
            "0.5",
            "--no-record",
            "--json",
        ],
        tag,
    )
}

/// The refusal names the instance and the lock file.
fn assert_refusal_names_lock(stderr: &str, instance: &str) {
    let path = lock_path(instance).display().to_string();
    assert!(
        stderr.contains("in use") && stderr.contains(instance) && stderr.contains(&path),
        "the refusal names the instance and {path}: {stderr}"
    );
}

#[test]
fn when_two_supervisors_start_together_expect_exactly_one_runs_and_the_other_exits_2() {
    // The lock is one flock(2) (atomic in the kernel): the iterations vary which of the two
    // gets there first, they do not hunt a race window: 8 of them (20 before issue 27).
    for i in 0..8 {
        let instance = unique_instance("twin");
        let mut a = short_lockstep_run(&instance, &format!("twin{i}a"));
        let mut b = short_lockstep_run(&instance, &format!("twin{i}b"));
        let ca = a.wait_code(RUN_TIMEOUT);
        let cb = b.wait_code(RUN_TIMEOUT);
        let (Some(ca), Some(cb)) = (ca, cb) else {
            panic!(
                "iteration {i}: a supervisor hung (killed after {RUN_TIMEOUT:?}): exits \
                 {ca:?} {cb:?}; stderr a: {} stderr b: {}",
                a.stderr(),
                b.stderr()
            );
        };
        let (winner, loser) = match (ca, cb) {
            (0, 2) => (&a, &b),
            (2, 0) => (&b, &a),
            _ => panic!(
                "iteration {i}: exits {ca} and {cb}, not one 0 and one 2; stderr a: {} \
                 stderr b: {}",
                a.stderr(),
                b.stderr()
            ),
        };
        assert_refusal_names_lock(&loser.stderr(), &instance);
        assert!(
            winner.stdout().contains("\"final_state\":\"finished\""),
            "iteration {i}: {}",
            winner.stdout()
        );
        if i == 0 {
            println!(
                "REFUSED: {}",
                loser
                    .stderr()
                    .lines()
                    .find(|l| l.contains("in use"))
                    .unwrap_or("")
            );
        }
        assert!(
            eventually(Duration::from_secs(5), || stack_processes(&instance)
                .is_empty()),
            "iteration {i}: processes left: {:?}",
            stack_processes(&instance)
        );
        assert!(
            !lock_path(&instance).exists(),
            "iteration {i}: the winner removes its lock file at its end"
        );
    }
}

/// Runs `program ARGS` to its end (bounded), returns exit code and stderr.
fn run_by_hand(program: &str, args: &[&str], tag: &str) -> (i32, String) {
    let mut p = Spawned::new(bin(program), args, tag);
    let code = p.wait_code(Duration::from_secs(30));
    let stderr = p.stderr();
    (
        code.unwrap_or_else(|| panic!("{program} started by hand hung: {stderr}")),
        stderr,
    )
}

#[test]
fn when_a_stack_runs_expect_hand_started_controller_plant_and_recorder_refused() {
    let instance = unique_instance("byhand");
    let sup = spawn_long_lockstep(&instance);
    let cfg = config_file("byhand", "[run]\nclock = \"lockstep\"\n");
    let cfg_s = cfg.path_str();
    let log = TempFile::new("byhand", "mcap");
    let log_s = log.path_str();
    let base = ["--config", cfg_s.as_str(), "--instance", instance.as_str()];
    for (program, extra) in [
        ("plant_sim", &[][..]),
        ("controller", &[][..]),
        ("recorder", &["--out", log_s.as_str()][..]),
    ] {
        let mut args: Vec<&str> = Vec::new();
        if program == "recorder" {
            args.push("record");
        }
        args.extend_from_slice(&base);
        args.extend_from_slice(extra);
        let (code, stderr) = run_by_hand(program, &args, &format!("byhand-{program}"));
        assert_eq!(code, 2, "{program} beside a running stack: {stderr}");
        assert_refusal_names_lock(&stderr, &instance);
        println!(
            "REFUSED {program}: {}",
            stderr.lines().find(|l| l.contains("in use")).unwrap_or("")
        );
    }
    assert!(
        alive(sup.pid()) && child_named(sup.pid(), "plant_sim").is_some(),
        "the running stack is unharmed"
    );
}

#[test]
fn when_a_child_was_started_by_hand_expect_a_supervisor_refused_beside_it() {
    let instance = unique_instance("handplant");
    let cfg = config_file("handplant", "[run]\nclock = \"lockstep\"\n");
    let cfg_s = cfg.path_str();
    // A lockstep plant waits for its peers (up to 10 s) holding the lock.
    let plant = Spawned::new(
        bin("plant_sim"),
        &["--config", &cfg_s, "--instance", &instance],
        "handplant",
    );
    assert!(
        eventually(Duration::from_secs(10), || lock_path(&instance).exists()),
        "the hand-started plant took the lock"
    );
    let mut sup = short_lockstep_run(&instance, "handplant-sup");
    let code = sup.wait_code(RUN_TIMEOUT);
    assert_eq!(
        code,
        Some(2),
        "supervisor beside a hand-started plant: {}",
        sup.stderr()
    );
    assert_refusal_names_lock(&sup.stderr(), &instance);
    assert!(
        sup.stderr().contains("plant"),
        "the message says who holds it: {}",
        sup.stderr()
    );
    // The plant still held the lock when the supervisor was refused: it is alive (a lockstep
    // plant alone gives up after 10 s of waiting for its peers).
    let mut plant = plant;
    assert!(
        matches!(plant.child.try_wait(), Ok(None)),
        "the hand-started plant had ended: {}",
        plant.stderr()
    );
    drop(plant);
}

#[test]
fn when_an_orphaned_child_outlives_its_killed_supervisor_expect_no_new_stack_until_it_exits() {
    let instance = unique_instance("orphan");
    let sup = spawn_long_lockstep(&instance);
    let plant = child_named(sup.pid(), "plant_sim").expect("plant pid");
    // A stopped plant does not act on the SIGTERM its parent's death sends (PDEATHSIG) until
    // it is continued: it outlives the supervisor, holding the inherited lock.
    send_signal(plant, libc::SIGSTOP);
    // SIGKILL and reap (not `wait()`: the stopped plant holds the stderr pipe open).
    drop(sup);
    let mut second = short_lockstep_run(&instance, "orphan-second");
    let code = second.wait_code(RUN_TIMEOUT);
    let stderr = second.stderr();
    send_signal(plant, libc::SIGCONT);
    assert_eq!(
        code,
        Some(2),
        "a new stack beside the orphaned plant: {stderr}"
    );
    assert_refusal_names_lock(&stderr, &instance);
    assert!(
        eventually(Duration::from_secs(10), || !alive(plant)),
        "the orphan exits once continued (its pending SIGTERM)"
    );
    // The controller ended on its parent's death (SIGTERM) meanwhile, or ends now.
    assert!(
        eventually(Duration::from_secs(10), || stack_processes(&instance)
            .is_empty()),
        "processes left: {:?}",
        stack_processes(&instance)
    );
    let mut third = short_lockstep_run(&instance, "orphan-third");
    assert_eq!(
        third.wait_code(RUN_TIMEOUT),
        Some(0),
        "once the orphan is gone the instance runs again: {}",
        third.stderr()
    );
}

#[test]
fn when_a_lock_file_is_left_behind_expect_it_does_not_block_a_new_run() {
    let instance = unique_instance("stale");
    let path = lock_path(&instance);
    // What a stack killed with -9 leaves: the file, locked by nobody.
    let mut lock = InstanceLock::acquire(&instance, "supervisor").expect("take the lock");
    lock.keep_file();
    drop(lock);
    assert!(path.exists());
    let mut sup = short_lockstep_run(&instance, "stale");
    assert_eq!(
        sup.wait_code(RUN_TIMEOUT),
        Some(0),
        "a file nobody holds blocks nothing: {}",
        sup.stderr()
    );
    assert!(!path.exists(), "the run removed the file at its end");
}
