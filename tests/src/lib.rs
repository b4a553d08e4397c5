//! Helpers for the multi-process tests: find the built binaries, give every test a unique
//! instance name, run the supervisor and parse its JSON, kill what is left on drop.
//!
//! Cargo does not build another package's binaries for a test, so the first call to
//! [`bin_dir`] in a test process runs `cargo build --bins` for the four process crates (into
//! the same target directory and profile as the test; a no-op when they are up to date).
//! `cargo test --workspace` therefore never runs against stale binaries. Set
//! `$DELTA_BIN_DIR` to use binaries from elsewhere (nothing is built then).

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// The process binaries the tests spawn.
pub const STACK_BINARIES: [&str; 4] = ["supervisor", "controller", "plant_sim", "recorder"];

static BUILT: OnceLock<PathBuf> = OnceLock::new();

/// The directory holding the stack's binaries, built (once per test process) if needed.
pub fn bin_dir() -> PathBuf {
    if let Ok(d) = std::env::var("DELTA_BIN_DIR") {
        return PathBuf::from(d);
    }
    BUILT.get_or_init(build_binaries).clone()
}

/// Builds the process binaries in the test's own target directory and profile.
fn build_binaries() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>
    let profile_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .map(PathBuf::from)
        .expect("target/<profile> directory");
    let target_dir = profile_dir.parent().expect("target directory").to_owned();
    let profile = profile_dir
        .file_name()
        .and_then(|n| n.to_str())
        .expect("profile name")
        .to_owned();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.arg("build")
        .arg("--bins")
        .arg("--manifest-path")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml"))
        .arg("--target-dir")
        .arg(&target_dir);
    for b in STACK_BINARIES {
        cmd.arg("-p").arg(b);
    }
    if profile == "release" {
        cmd.arg("--release");
    }
    let status = cmd
        .status()
        .expect("run cargo build for the stack binaries");
    assert!(status.success(), "building the stack binaries failed");
    profile_dir
}

/// Path of a binary; panics with the fix when it has not been built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} not found after building the stack binaries",
        p.display()
    );
    p
}

/// A unique instance name for this test process and call.
pub fn unique_instance(tag: &str) -> String {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    format!("t{}-{}-{}", std::process::id(), n, tag)
}

/// A running supervisor, killed (with its process group's children via PDEATHSIG) on drop.
#[derive(Debug)]
pub struct Supervisor {
    /// The process.
    pub child: Option<Child>,
}

impl Supervisor {
    /// Starts `supervisor ARGS` with stdout captured. A `run` that names neither
    /// `--record PATH` nor `--no-record` gets `--no-record`, so tests never leave a log under
    /// `runs/` (the default of `supervisor run`).
    pub fn spawn(args: &[&str]) -> Self {
        let unrecorded = args.first() == Some(&"run")
            && !args.iter().any(|a| *a == "--record" || *a == "--no-record");
        let child = Command::new(bin("supervisor"))
            .args(args)
            .args(unrecorded.then_some("--no-record"))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn supervisor");
        Self { child: Some(child) }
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
    pub json: Option<serde_json::Value>,
    /// stderr text.
    pub stderr: String,
    /// stdout text.
    pub stdout: String,
}

/// Runs `supervisor ARGS` to the end.
pub fn run(args: &[&str]) -> RunResult {
    let out = Supervisor::spawn(args).wait();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    RunResult {
        code: out.status.code().unwrap_or(-1),
        json: serde_json::from_str(stdout.trim()).ok(),
        stderr: String::from_utf8_lossy(&out.stderr).to_string(),
        stdout,
    }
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
