//! The tests' second EtherCAT master: SOEM, the most used open-source master, through pysoem
//! (`tests/tools/soem_probe.py`), to read a bus the way a user with another master would:
//! identity, AL state and AL status code, SDOs, the object dictionary, OP with process data.
//!
//! [`probe`] runs the script on an interface (the master's end of a veth pair, while no other
//! master uses it) and returns its JSON. pysoem [`PYSOEM_VERSION`] is installed by
//! `tests/setup.sh` ([`ensure_pysoem`], [`crate::kits`]), and a test fails loudly when it cannot
//! be.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::Value;

/// The pysoem release the tests use (SOEM 1.4 inside).
pub const PYSOEM_VERSION: &str = "1.1.13";

/// How long one probe may take before it is killed.
pub const PROBE_TIMEOUT: Duration = Duration::from_secs(120);

/// The Python interpreter: `$DELTA_PYTHON`, else `python3`.
pub fn python() -> String {
    std::env::var("DELTA_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// The probe script.
pub fn probe_script() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tools/soem_probe.py"))
}

fn pysoem_version() -> Option<String> {
    let out = Command::new(python())
        .args(["-c", "import pysoem; print(pysoem.__version__)"])
        .stderr(Stdio::null())
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Makes sure pysoem imports ([`crate::kits`] installs [`PYSOEM_VERSION`]); returns its
/// version. Panics, saying why, when it cannot.
pub fn ensure_pysoem() -> String {
    static VERSION: OnceLock<String> = OnceLock::new();
    VERSION
        .get_or_init(|| {
            if let Some(v) = pysoem_version() {
                return v;
            }
            crate::kits::ensure();
            pysoem_version().unwrap_or_else(|| {
                panic!(
                    "pysoem does not import with {} after tests/setup.sh",
                    python()
                )
            })
        })
        .clone()
}

/// `soem_probe.py INTERFACE ARGS` (module docs of the script for ARGS): its JSON object.
/// Panics with its output when it does not print one or takes longer than [`PROBE_TIMEOUT`].
/// Its stdout and stderr are read on threads of their own while it runs (a report longer
/// than a pipe's 64 KiB would block it otherwise).
pub fn probe(interface: &str, args: &[&str]) -> Value {
    ensure_pysoem();
    let mut child = Command::new(python())
        .arg(probe_script())
        .arg(interface)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run the SOEM probe");
    let drain = |pipe: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut buf);
            }
            buf
        })
    };
    let out = drain(
        child
            .stdout
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let err = drain(
        child
            .stderr
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait the SOEM probe") {
            break Some(status);
        }
        if start.elapsed() > PROBE_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stdout = String::from_utf8_lossy(&out.join().expect("the probe's stdout")).into_owned();
    let stderr = String::from_utf8_lossy(&err.join().expect("the probe's stderr")).into_owned();
    serde_json::from_str(stdout.trim()).unwrap_or_else(|_| {
        panic!(
            "soem_probe.py {interface} {args:?}: no JSON (exit {:?}, {:?}); stdout: {stdout}\n\
             stderr: {stderr}",
            status.and_then(|s| s.code()),
            start.elapsed(),
        )
    })
}

/// The slaves of a probe's report.
pub fn slaves(report: &Value) -> &[Value] {
    report["slaves"].as_array().map_or(&[], Vec::as_slice)
}
