//! What the tests need on the machine, set up in one place: `tests/setup.sh` (iproute2, the
//! Foxglove viewer kit, pysoem, KickCAT's simulator; its header says what and why). `.ci/run`
//! runs it first; a test that needs a kit calls [`ensure`], which runs the script once per test
//! process, under a lock shared by every test process of the machine (two test binaries never
//! install at once), and panics with the script's own words when it fails. When everything is
//! there the script only looks, in well under a second.

use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

/// The workspace's root directory.
pub fn repo_root() -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// The set-up script.
pub fn script() -> PathBuf {
    repo_root().join("tests/setup.sh")
}

/// Runs `tests/setup.sh` once per test process (under `target/test-setup.lock`); panics with
/// what it printed when it fails (not root: it says so, exit 2).
pub fn ensure() {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    if let Err(e) = DONE.get_or_init(run_locked) {
        panic!("the test kits are not set up: {e}");
    }
}

fn run_locked() -> Result<(), String> {
    let target = repo_root().join("target");
    std::fs::create_dir_all(&target).map_err(|e| format!("{}: {e}", target.display()))?;
    let lock_path = target.join("test-setup.lock");
    let lock = File::create(&lock_path).map_err(|e| format!("{}: {e}", lock_path.display()))?;
    // SAFETY: flock on a descriptor we own; released when `lock` is closed.
    if unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX) } != 0 {
        return Err(format!(
            "flock {}: {}",
            lock_path.display(),
            std::io::Error::last_os_error()
        ));
    }
    let out = Command::new("bash")
        .arg(script())
        .output()
        .map_err(|e| format!("bash {}: {e}", script().display()))?;
    drop(lock);
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{} exited {:?}:\n{}{}",
            script().display(),
            out.status.code(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}
