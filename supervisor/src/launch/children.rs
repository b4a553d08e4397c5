//! Starting and watching the other processes.
//!
//! The binaries are found next to the supervisor's own executable (`current_exe()`'s
//! directory). Children get `PR_SET_PDEATHSIG = SIGTERM`, so they die with the supervisor
//! even if it is killed with -9; on drop, [`Stack`] sends SIGTERM to every child still alive,
//! waits up to 2 s, then SIGKILLs and reaps, so no process is left behind.
//!
//! Each child runs in a process group of its own (`process_group(0)`): a terminal's Ctrl-C
//! (SIGINT to the foreground process group) reaches the supervisor only, which decides how the
//! run ends (the gate's stop) and then stops the children itself with SIGTERM
//! ([`Stack::shutdown`], called on every path: the run's end, a stop request, an error, a
//! panic; `PR_SET_PDEATHSIG` when the supervisor itself is killed). Outside the terminal's
//! foreground group a child that writes to the terminal could be stopped by SIGTTOU (with
//! `stty tostop`): children ignore it.
//!
//! The [`Stack`] holds the instance's lock (`delta_rt::instance_lock`) and every child inherits
//! it: the open lock file's descriptor is the one descriptor whose close-on-exec flag is
//! cleared in the child (between fork and exec), and its number is passed as
//! `--instance-lock-fd N`. The lock is released (and its file removed) only after every child
//! was reaped.

use std::io;
use std::os::fd::RawFd;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use delta_core::config::StackConfig;
use delta_core::safety::limiter::FaultReason;
use delta_ipc::Role;
use delta_rt::instance_lock::{InstanceLock, LOCK_FD_FLAG};
use thiserror::Error;

use gate::process::{ChildExit, ExitNumbers, Proc, ProcessDeath};

/// Errors of starting the stack.
#[derive(Debug, Error)]
pub enum LaunchError {
    /// A binary is not where it should be.
    #[error("cannot find the {name} binary at {path} (build it: cargo build --bins)")]
    MissingBinary {
        /// Binary name.
        name: &'static str,
        /// Where it was looked for.
        path: String,
    },
    /// Spawning failed.
    #[error("cannot start {name}: {source}")]
    Spawn {
        /// Binary name.
        name: &'static str,
        /// OS error.
        source: io::Error,
    },
    /// The resolved configuration could not be written.
    #[error("cannot write the resolved configuration to {path}: {source}")]
    Config {
        /// Path.
        path: String,
        /// OS error.
        source: io::Error,
    },
}

/// The directory of the running executable (where the sibling binaries are).
pub fn bin_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

/// How one child of a run ended (`supervisor run --json`: `processes`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct ProcessExit {
    /// `controller`, `plant` or `recorder`.
    pub role: &'static str,
    /// Its pid.
    pub pid: u32,
    /// Its exit, as numbers.
    #[serde(flatten)]
    pub exit: ExitNumbers,
}

/// The child processes of a run, the resolved config file they read and the instance's lock
/// they share (released after the last child was reaped: the field drops after `Drop::drop`).
#[derive(Debug)]
pub struct Stack {
    /// The children.
    pub procs: Vec<Proc>,
    config_path: PathBuf,
    lock: InstanceLock,
    stop_grace: Duration,
}

/// How long a child stopped with SIGTERM has to end before it is killed: [`CHILD_STOP_GRACE`],
/// plus the drives' shutdown when the plant runs EtherCAT drives (killed in the middle of it,
/// it would leave them to their watchdogs, and the reason for the stop unsaid).
pub fn stop_grace(cfg: &StackConfig) -> Duration {
    let drives_ms = match cfg.hardware.plant {
        delta_core::config::PlantKind::Ethercat => cfg.hardware.ethercat.shutdown_bound_ms(),
        delta_core::config::PlantKind::Sim => 0,
    };
    CHILD_STOP_GRACE + Duration::from_millis(drives_ms)
}

/// A child's time to end after SIGTERM (its loop checks for the stop every period), beyond
/// the hardware's own shutdown ([`stop_grace`]).
pub const CHILD_STOP_GRACE: Duration = Duration::from_secs(2);

/// Arguments common to every child.
#[derive(Debug, Clone)]
pub struct ChildArgs {
    /// The resolved config file.
    pub config_path: PathBuf,
    /// Instance name.
    pub instance: String,
    /// Realtime start time.
    pub t0_ns: Option<u64>,
    /// A recorder takes part.
    pub with_recorder: bool,
    /// The instance lock's open descriptor, inherited by the child ([`Stack::lock_fd`]).
    pub lock_fd: RawFd,
}

fn spawn(name: &'static str, args: &[String], lock_fd: RawFd) -> Result<Child, LaunchError> {
    let path = bin_dir().join(name);
    if !path.is_file() {
        return Err(LaunchError::MissingBinary {
            name,
            path: path.display().to_string(),
        });
    }
    let mut cmd = Command::new(&path);
    cmd.args(args)
        .arg(LOCK_FD_FLAG)
        .arg(lock_fd.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        // A process group of its own: the terminal's SIGINT goes to the supervisor only.
        .process_group(0);
    // A child starts on every core under normal scheduling, whatever the thread that starts
    // it holds (a gate that ran a realtime run before, at SCHED_FIFO on one core): it sets
    // up its own real time.
    let all_cores = delta_rt::rt::all_cores_set();
    // SAFETY: only async-signal-safe calls (prctl, getppid, signal, fcntl, sched_*, _exit)
    // between fork and exec.
    unsafe {
        let parent = libc::getpid();
        cmd.pre_exec(move || {
            let normal = libc::sched_param { sched_priority: 0 };
            libc::sched_setscheduler(0, libc::SCHED_OTHER, &normal);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &all_cores);
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if libc::getppid() != parent {
                libc::_exit(1); // the parent died before prctl took effect
            }
            // Writing to the terminal from a background process group must not stop the
            // child (`stty tostop`); an ignored signal stays ignored across exec.
            libc::signal(libc::SIGTTOU, libc::SIG_IGN);
            // The instance's lock: this one descriptor survives the exec (the child's copy of
            // the table; the parent's keeps close-on-exec, so no other child gets it).
            if libc::fcntl(lock_fd, libc::F_SETFD, 0) == -1 {
                return Err(io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.spawn()
        .map_err(|source| LaunchError::Spawn { name, source })
}

fn common(a: &ChildArgs) -> Vec<String> {
    let mut v = vec![
        "--config".to_string(),
        a.config_path.display().to_string(),
        "--instance".to_string(),
        a.instance.clone(),
    ];
    if let Some(t0) = a.t0_ns {
        v.push("--t0-ns".into());
        v.push(t0.to_string());
    }
    if a.with_recorder {
        v.push("--with-recorder".into());
    }
    v
}

/// Starts the controller.
pub fn spawn_controller(a: &ChildArgs) -> Result<Proc, LaunchError> {
    Ok(Proc {
        role: Role::Controller,
        child: spawn("controller", &common(a), a.lock_fd)?,
        exited: None,
    })
}

/// Starts the plant simulator.
pub fn spawn_plant(a: &ChildArgs) -> Result<Proc, LaunchError> {
    Ok(Proc {
        role: Role::Plant,
        child: spawn("plant_sim", &common(a), a.lock_fd)?,
        exited: None,
    })
}

/// Starts the recorder: `recorder record --config F --instance I [--out PATH] [--live ADDR]`
/// (at least one of the two).
pub fn spawn_recorder(
    a: &ChildArgs,
    out: Option<&Path>,
    live: Option<std::net::SocketAddr>,
) -> Result<Proc, LaunchError> {
    let mut args = vec![
        "record".to_string(),
        "--config".to_string(),
        a.config_path.display().to_string(),
        "--instance".to_string(),
        a.instance.clone(),
    ];
    if let Some(out) = out {
        args.push("--out".into());
        args.push(out.display().to_string());
    }
    if let Some(live) = live {
        args.push("--live".into());
        args.push(live.to_string());
    }
    Ok(Proc {
        role: Role::Recorder,
        child: spawn("recorder", &args, a.lock_fd)?,
        exited: None,
    })
}

/// Writes the resolved configuration where the children can read it.
pub fn write_config(cfg: &StackConfig) -> Result<PathBuf, LaunchError> {
    let path = std::env::temp_dir().join(format!(
        "delta-rt-{}-{}.toml",
        cfg.run.instance,
        std::process::id()
    ));
    std::fs::write(&path, cfg.to_toml_string()).map_err(|source| LaunchError::Config {
        path: path.display().to_string(),
        source,
    })?;
    Ok(path)
}

impl Stack {
    /// An empty stack that owns `config_path` (removed on drop) and the instance's `lock`
    /// (released on drop, after every child was reaped).
    pub fn new(config_path: PathBuf, lock: InstanceLock) -> Self {
        Self {
            procs: Vec::new(),
            config_path,
            lock,
            stop_grace: CHILD_STOP_GRACE,
        }
    }

    /// The same, whose children get `grace` to end after SIGTERM ([`stop_grace`]).
    pub fn with_stop_grace(mut self, grace: Duration) -> Self {
        self.stop_grace = grace;
        self
    }

    /// The instance lock's open descriptor, for [`ChildArgs::lock_fd`].
    pub fn lock_fd(&self) -> RawFd {
        self.lock.fd()
    }

    /// Adds a started child.
    pub fn push(&mut self, p: Proc) {
        self.procs.push(p);
    }

    /// Pids of the children.
    pub fn pids(&self) -> Vec<u32> {
        self.procs.iter().map(|p| p.child.id()).collect()
    }

    /// Asks every live child to stop (SIGTERM), waits up to the stack's stop grace, then kills
    /// and reaps.
    pub fn shutdown(&mut self) {
        let grace = self.stop_grace;
        for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
            // SAFETY: plain kill(2) on our own child's pid (not yet reaped, so not reused).
            unsafe {
                libc::kill(p.child.id() as libc::pid_t, libc::SIGTERM);
            }
        }
        if !self.wait_all(grace) {
            for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
                let _ = p.child.kill();
                p.exited = Some(ChildExit::from_wait(p.child.wait()));
            }
        }
    }

    /// Waits up to `timeout` for every child to exit by itself; true if they all did.
    pub fn wait_all(&mut self, timeout: Duration) -> bool {
        let start = Instant::now();
        loop {
            let mut alive = false;
            for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
                match p.child.try_wait() {
                    Ok(Some(st)) => p.exited = Some(ChildExit::Status(st)),
                    Ok(None) => alive = true,
                    Err(_) => p.exited = Some(ChildExit::Unknown),
                }
            }
            if !alive {
                return true;
            }
            if start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Reaps a child that exited, if any (`waitpid` without waiting, once per child), and
    /// returns its death; for the start of a run, before the watcher thread
    /// (`crate::launch::watcher`) takes over.
    pub fn reap_exited(&mut self) -> Option<ProcessDeath> {
        for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
            let st = match p.child.try_wait() {
                Ok(Some(st)) => ChildExit::Status(st),
                Ok(None) => continue,
                Err(_) => ChildExit::Unknown,
            };
            p.exited = Some(st);
            let reason = match p.role {
                Role::Controller => FaultReason::ControllerDead,
                Role::Plant => FaultReason::PlantDead,
                Role::Recorder => FaultReason::RecorderDead,
                _ => continue,
            };
            return Some(ProcessDeath {
                reason,
                detail: format!("{} exited: {st}", p.role.as_str()),
                finished: st.success(),
                exit: st.numbers(),
            });
        }
        None
    }

    /// How each child ended, for the run summary (`processes`).
    pub fn exits(&self) -> Vec<ProcessExit> {
        self.procs
            .iter()
            .map(|p| ProcessExit {
                role: p.role.as_str(),
                pid: p.child.id(),
                exit: p.exited.map(|e| e.numbers()).unwrap_or_default(),
            })
            .collect()
    }

    /// True if every child exited with status 0.
    pub fn all_succeeded(&self) -> bool {
        self.procs
            .iter()
            .all(|p| p.exited.is_some_and(|e| e.success()))
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        self.shutdown();
        let _ = std::fs::remove_file(&self.config_path);
        if self
            .procs
            .iter()
            .any(|p| matches!(p.exited, None | Some(ChildExit::Unknown)))
        {
            // A child that may still run keeps the lock (it shares the open file description);
            // removing the file would let a new stack start beside it.
            self.lock.keep_file();
        }
    }
}
