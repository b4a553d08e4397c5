//! One stack per instance name, enforced by the kernel: an exclusive `flock(2)` on
//! [`lock_path`]`(instance)` = `/tmp/delta-rt/<instance>.lock`, held by every process of the
//! stack for its whole life.
//!
//! # Who holds it
//!
//! - `supervisor run` takes it ([`InstanceLock::acquire`], `LOCK_EX | LOCK_NB`) before it
//!   creates any iceoryx2 node, and refuses to start (exit 2) when it is held.
//! - The processes it starts (controller, plant_sim, recorder) get the supervisor's open lock
//!   file as an inherited descriptor, named by `--instance-lock-fd N` ([`LOCK_FD_FLAG`]): the
//!   supervisor clears close-on-exec on that one descriptor in the child only. A `flock` lock
//!   belongs to the open file description, which the inherited descriptor shares: so the
//!   child holds the very lock the supervisor took, for as long as it lives
//!   ([`InstanceLock::inherit`] checks that the descriptor is the instance's lock file and
//!   that it holds the lock). The lock is released when the last process of the stack exits:
//!   a new supervisor cannot start beside an orphaned child that still runs.
//! - A child started by hand (without `--instance-lock-fd`) takes the lock itself, like the
//!   supervisor: it refuses to run beside a running stack, and a supervisor refuses to start
//!   beside it ([`InstanceLock::for_process`]).
//!
//! Processes that speak only the IPC contract (an external plant such as
//! `plant_sim --example external_plant`, a driver's own process) do not take it; the
//! supervisor's node check (`supervisor/src/launch/preflight.rs`) still refuses an instance
//! whose iceoryx2 nodes are alive.
//!
//! # The lock file
//!
//! `/tmp/delta-rt/` ([`LOCK_DIR`], created mode 1777 like `/tmp`, so every user's stacks share
//! it: the iceoryx2 files under `/tmp/iceoryx2/` are shared the same way) holds one file per
//! instance; it contains the pid and role of the process that took the lock (for the refusal
//! message). The lock is the `flock`, not the file: a file left by a stack killed with -9 is
//! locked by nobody and blocks nothing. The process that took the lock removes the file when
//! it releases it (the supervisor after every child is reaped); since a process may lock a
//! file just removed, [`InstanceLock::acquire`] checks after locking that the path still names
//! the file it locked, and starts again otherwise.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::{AsRawFd, FromRawFd, RawFd};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use thiserror::Error;

/// The directory of the lock files.
pub const LOCK_DIR: &str = "/tmp/delta-rt";

/// The flag by which `supervisor run` hands its open lock file to the processes it starts.
pub const LOCK_FD_FLAG: &str = "--instance-lock-fd";

/// Times [`InstanceLock::acquire`] starts again when the file it locked was removed meanwhile
/// (each time means another stack ended in between: a handful is plenty).
const ACQUIRE_ATTEMPTS: u32 = 8;

/// Why the lock could not be had.
#[derive(Debug, Error)]
pub enum InstanceLockError {
    /// Another process of a stack of this instance holds the lock.
    #[error(
        "instance {instance:?} is in use: another process holds its lock {path}{holder} \
         (another stack runs under this name, or one of its processes still runs; stop it or \
         pick another --instance)"
    )]
    InUse {
        /// The instance.
        instance: String,
        /// The lock file.
        path: String,
        /// `" (taken by pid N, role)"` as the file says, or empty.
        holder: String,
    },
    /// The instance name cannot name a file (the configuration validates it first).
    #[error("instance name {0:?} cannot name a lock file: 1 to 48 characters of [A-Za-z0-9_-]")]
    InvalidInstance(String),
    /// The lock file or its directory could not be opened.
    #[error("cannot open the instance lock {path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// `--instance-lock-fd` does not name the instance's locked lock file.
    #[error(
        "{flag} {fd}: {why} (the flag is set by `supervisor run` for the processes it starts; \
         start the process by hand without it)",
        flag = LOCK_FD_FLAG
    )]
    BadInheritedFd {
        /// The descriptor given.
        fd: RawFd,
        /// What is wrong with it.
        why: String,
    },
}

/// The lock file of `instance`: `/tmp/delta-rt/<instance>.lock`.
pub fn lock_path(instance: &str) -> PathBuf {
    Path::new(LOCK_DIR).join(format!("{instance}.lock"))
}

/// The instance's lock, held while this value lives (and while any process that inherited
/// its descriptor lives).
#[derive(Debug)]
pub struct InstanceLock {
    file: File,
    path: PathBuf,
    /// This process took the lock (not inherited): it removes the file on drop.
    owner: bool,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> InstanceLockError + '_ {
    move |source| InstanceLockError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn check_name(instance: &str) -> Result<(), InstanceLockError> {
    delta_core::config::validate_instance_name(instance)
        .map_err(|_| InstanceLockError::InvalidInstance(instance.to_string()))
}

/// Creates [`LOCK_DIR`] (mode 1777) unless it exists; refuses a symbolic link there.
fn ensure_dir() -> Result<(), InstanceLockError> {
    let dir = Path::new(LOCK_DIR);
    match std::fs::DirBuilder::new().mode(0o1777).create(dir) {
        Ok(()) => {
            // The mode given to mkdir is masked by the umask: set it as meant.
            std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o1777))
                .map_err(io_err(dir))?;
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io_err(dir)(e)),
    }
    let meta = std::fs::symlink_metadata(dir).map_err(io_err(dir))?;
    if !meta.is_dir() {
        return Err(io_err(dir)(std::io::Error::other(
            "exists and is not a directory",
        )));
    }
    Ok(())
}

/// Opens (creating) the lock file: read-write to note the holder, read-only when the file
/// belongs to another user (`flock` needs no write access). Never follows a symbolic link.
fn open_lock_file(path: &Path) -> Result<(File, bool), InstanceLockError> {
    let rw = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o666)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path);
    let (file, writable) = match rw {
        Ok(f) => (f, true),
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => (
            OpenOptions::new()
                .read(true)
                .custom_flags(libc::O_NOFOLLOW)
                .open(path)
                .map_err(io_err(path))?,
            false,
        ),
        Err(e) => return Err(io_err(path)(e)),
    };
    let meta = file.metadata().map_err(io_err(path))?;
    if !meta.is_file() {
        return Err(io_err(path)(std::io::Error::other("not a regular file")));
    }
    Ok((file, writable))
}

/// `" (taken by <what the file says>)"`, or empty.
fn holder_of(file: &mut File) -> String {
    let mut buf = [0u8; 96];
    let n = file
        .seek(std::io::SeekFrom::Start(0))
        .and_then(|_| file.read(&mut buf))
        .unwrap_or(0);
    let text = String::from_utf8_lossy(&buf[..n]);
    let text = text.trim();
    if text.is_empty() {
        String::new()
    } else {
        format!(" (taken by {text})")
    }
}

/// True when `path` names the same file as `file` (device and inode).
fn names(path: &Path, file: &File) -> std::io::Result<bool> {
    let f = file.metadata()?;
    Ok(std::fs::symlink_metadata(path).is_ok_and(|p| p.dev() == f.dev() && p.ino() == f.ino()))
}

impl InstanceLock {
    /// Takes the lock of `instance` exclusively, without waiting (`flock(LOCK_EX | LOCK_NB)`),
    /// and notes `pid N, <role>` in the file.
    ///
    /// # Errors
    /// [`InstanceLockError::InUse`] when another process holds it; `Io` when the file cannot be
    /// opened; `InvalidInstance` for a name that cannot name a file.
    pub fn acquire(instance: &str, role: &str) -> Result<Self, InstanceLockError> {
        check_name(instance)?;
        ensure_dir()?;
        let path = lock_path(instance);
        for _ in 0..ACQUIRE_ATTEMPTS {
            let (mut file, writable) = open_lock_file(&path)?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    return Err(InstanceLockError::InUse {
                        instance: instance.to_string(),
                        path: path.display().to_string(),
                        holder: holder_of(&mut file),
                    });
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(io_err(&path)(e)),
            }
            // The holder before us may have removed the file between our open and our lock:
            // then we hold a lock on a file nobody else can find. Start again.
            if !names(&path, &file).map_err(io_err(&path))? {
                continue;
            }
            if writable {
                // Best effort: the note only improves the refusal message of the next one.
                let _ = file.set_len(0).and_then(|()| {
                    file.write_all(format!("pid {}, {role}\n", std::process::id()).as_bytes())
                });
            }
            return Ok(Self {
                file,
                path,
                owner: true,
            });
        }
        Err(io_err(&path)(std::io::Error::other(
            "the lock file was removed and created again too often while taking it",
        )))
    }

    /// Takes over the lock the supervisor handed down as the open descriptor `fd`: checks
    /// that `fd` is the lock file of `instance` (same device and inode as [`lock_path`]) and
    /// that this descriptor holds the lock (`flock(LOCK_EX | LOCK_NB)` on it: a no-op on the
    /// supervisor's open file description, which holds it already; refused when another holds
    /// it), and sets close-on-exec on it again, so nothing this process starts inherits it.
    ///
    /// # Errors
    /// [`InstanceLockError::BadInheritedFd`] when `fd` is not open, is another file, or does not
    /// hold the lock.
    pub fn inherit(instance: &str, fd: RawFd) -> Result<Self, InstanceLockError> {
        check_name(instance)?;
        let path = lock_path(instance);
        let bad = |why: String| InstanceLockError::BadInheritedFd { fd, why };
        if fd <= libc::STDERR_FILENO {
            return Err(bad("a standard stream, not a lock file".into()));
        }
        // SAFETY: fcntl(F_GETFD) only reads the descriptor's flags.
        if unsafe { libc::fcntl(fd, libc::F_GETFD) } == -1 {
            return Err(bad(format!(
                "not an open descriptor: {}",
                std::io::Error::last_os_error()
            )));
        }
        // SAFETY: `fd` is open (checked above) and nothing else in this process owns it: it was
        // inherited from the parent for this process to hold (`--instance-lock-fd`), and is
        // taken over exactly once, here.
        let file = unsafe { File::from_raw_fd(fd) };
        // SAFETY: fcntl(F_SETFD) on the descriptor `file` owns.
        unsafe { libc::fcntl(file.as_raw_fd(), libc::F_SETFD, libc::FD_CLOEXEC) };
        match names(&path, &file) {
            Ok(true) => {}
            Ok(false) => {
                return Err(bad(format!(
                    "not the lock file {} of instance {instance:?}",
                    path.display()
                )));
            }
            Err(e) => return Err(bad(format!("cannot stat it: {e}"))),
        }
        match file.try_lock() {
            Ok(()) => Ok(Self {
                file,
                path,
                owner: false,
            }),
            Err(std::fs::TryLockError::WouldBlock) => Err(bad(format!(
                "another process holds the lock {} (not the one this descriptor came from)",
                path.display()
            ))),
            Err(std::fs::TryLockError::Error(e)) => Err(bad(format!("cannot lock it: {e}"))),
        }
    }

    /// The lock of a process of the stack: inherited from the supervisor when it passed
    /// `--instance-lock-fd` (`inherited`), else taken by this process ([`Self::acquire`]).
    ///
    /// # Errors
    /// As [`Self::inherit`] and [`Self::acquire`].
    pub fn for_process(
        instance: &str,
        inherited: Option<RawFd>,
        role: &str,
    ) -> Result<Self, InstanceLockError> {
        match inherited {
            Some(fd) => Self::inherit(instance, fd),
            None => Self::acquire(instance, role),
        }
    }

    /// The open lock file's descriptor (close-on-exec: a child gets it only where its start
    /// clears that flag, as `supervisor run` does for `--instance-lock-fd`).
    pub fn fd(&self) -> RawFd {
        self.file.as_raw_fd()
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// True when this process took the lock (not inherited).
    pub fn is_owner(&self) -> bool {
        self.owner
    }

    /// Leaves the file in place on drop (for an owner whose children might outlive it: a
    /// removed file would let a new stack start beside them).
    pub fn keep_file(&mut self) {
        self.owner = false;
    }
}

impl Drop for InstanceLock {
    fn drop(&mut self) {
        // Removed while still locked, and only when the path still names our file; the lock
        // itself goes with the last descriptor of the open file description.
        if self.owner && names(&self.path, &self.file).unwrap_or(false) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unique(tag: &str) -> String {
        format!("lk{}-{tag}", std::process::id())
    }

    #[test]
    fn when_the_lock_is_held_expect_a_second_acquire_refused_naming_instance_and_file() {
        let inst = unique("held");
        let first = InstanceLock::acquire(&inst, "supervisor").expect("first");
        let err = InstanceLock::acquire(&inst, "supervisor").unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, InstanceLockError::InUse { .. }), "{msg}");
        assert!(msg.contains(&inst) && msg.contains(&lock_path(&inst).display().to_string()));
        assert!(
            msg.contains(&format!("pid {}, supervisor", std::process::id())),
            "{msg}"
        );
        drop(first);
        assert!(!lock_path(&inst).exists(), "the owner removes the file");
        let again = InstanceLock::acquire(&inst, "supervisor");
        assert!(again.is_ok(), "{again:?}");
    }

    #[test]
    fn when_a_lock_file_is_left_behind_expect_it_blocks_nothing() {
        let inst = unique("stale");
        ensure_dir().unwrap();
        std::fs::write(lock_path(&inst), "pid 1, supervisor\n").unwrap();
        let lock = InstanceLock::acquire(&inst, "plant");
        assert!(lock.is_ok(), "{lock:?}");
    }

    #[test]
    fn when_an_inherited_fd_is_not_the_lock_file_expect_refusal() {
        let inst = unique("inh");
        for fd in [-1, 0, 2, 999_999] {
            let err = InstanceLock::inherit(&inst, fd).unwrap_err();
            assert!(
                matches!(err, InstanceLockError::BadInheritedFd { .. }),
                "{err}"
            );
        }
        let other = std::fs::File::open("/proc/self/stat").unwrap();
        let fd = std::os::fd::IntoRawFd::into_raw_fd(other);
        let err = InstanceLock::inherit(&inst, fd).unwrap_err();
        assert!(err.to_string().contains("not the lock file"), "{err}");
    }

    #[test]
    fn when_an_open_file_description_holds_the_lock_expect_a_duplicate_to_hold_it_too() {
        let inst = unique("dup");
        let lock = InstanceLock::acquire(&inst, "supervisor").unwrap();
        // What a child gets: another descriptor of the same open file description.
        // SAFETY: dup(2) of a descriptor we own.
        let dup = unsafe { libc::dup(lock.fd()) };
        assert!(dup > 2);
        let inherited = InstanceLock::inherit(&inst, dup).expect("the duplicate holds it");
        assert!(!inherited.is_owner());
        // A separate open (another process's) is refused while either lives: the owner gone
        // without removing the file (killed with -9), its child still holds the lock.
        let mut lock = lock;
        lock.keep_file();
        drop(lock);
        assert!(matches!(
            InstanceLock::acquire(&inst, "supervisor"),
            Err(InstanceLockError::InUse { .. })
        ));
        drop(inherited);
        assert!(InstanceLock::acquire(&inst, "supervisor").is_ok());
        assert!(!lock_path(&inst).exists());
    }

    #[test]
    fn when_an_fd_of_another_open_holds_no_lock_expect_refusal_while_the_owner_holds_it() {
        let inst = unique("sep");
        let lock = InstanceLock::acquire(&inst, "supervisor").unwrap();
        let separate = std::fs::File::open(lock.path()).unwrap();
        let fd = std::os::fd::IntoRawFd::into_raw_fd(separate);
        let err = InstanceLock::inherit(&inst, fd).unwrap_err();
        assert!(err.to_string().contains("another process holds"), "{err}");
        drop(lock);
    }

    #[test]
    fn when_the_instance_cannot_name_a_file_expect_refusal() {
        for bad in ["", "a/b", "../x", "x".repeat(49).as_str()] {
            assert!(matches!(
                InstanceLock::acquire(bad, "supervisor"),
                Err(InstanceLockError::InvalidInstance(_))
            ));
        }
    }
}
