//! Starting and watching the other processes.
//!
//! The binaries are found next to the supervisor's own executable (`current_exe()`'s
//! directory). Children get `PR_SET_PDEATHSIG = SIGTERM`, so they die with the supervisor
//! even if it is killed with -9; on drop, [`Stack`] sends SIGTERM to every child still alive,
//! waits up to 2 s, then SIGKILLs and reaps, so no process is left behind.

use std::io;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use delta_core::config::StackConfig;
use delta_core::gate::FaultReason;
use delta_ipc::Role;
use thiserror::Error;

use crate::gate_loop::{ProcessDeath, Watch};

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

/// A started child.
#[derive(Debug)]
pub struct Proc {
    /// Its role.
    pub role: Role,
    /// The process.
    pub child: Child,
    /// Set once it exited (and was reaped).
    pub exited: Option<String>,
}

/// The child processes of a run and the resolved config file they read.
#[derive(Debug)]
pub struct Stack {
    /// The children.
    pub procs: Vec<Proc>,
    config_path: PathBuf,
    instance: String,
    /// Check iceoryx2's node list for dead nodes at most this often.
    last_node_check: Option<Instant>,
}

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
}

fn spawn(name: &'static str, args: &[String]) -> Result<Child, LaunchError> {
    let path = bin_dir().join(name);
    if !path.is_file() {
        return Err(LaunchError::MissingBinary {
            name,
            path: path.display().to_string(),
        });
    }
    let mut cmd = Command::new(&path);
    cmd.args(args).stdin(Stdio::null()).stdout(Stdio::null());
    // SAFETY: only async-signal-safe calls (prctl, getppid, _exit) between fork and exec.
    unsafe {
        let parent = libc::getpid();
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if libc::getppid() != parent {
                libc::_exit(1); // the parent died before prctl took effect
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
        child: spawn("controller", &common(a))?,
        exited: None,
    })
}

/// Starts the plant simulator.
pub fn spawn_plant(a: &ChildArgs) -> Result<Proc, LaunchError> {
    Ok(Proc {
        role: Role::Plant,
        child: spawn("plant_sim", &common(a))?,
        exited: None,
    })
}

/// Starts the recorder: `recorder record --config F --instance I --out PATH`.
pub fn spawn_recorder(a: &ChildArgs, out: &Path) -> Result<Proc, LaunchError> {
    let args = vec![
        "record".to_string(),
        "--config".to_string(),
        a.config_path.display().to_string(),
        "--instance".to_string(),
        a.instance.clone(),
        "--out".to_string(),
        out.display().to_string(),
    ];
    Ok(Proc {
        role: Role::Recorder,
        child: spawn("recorder", &args)?,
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
    /// An empty stack that owns `config_path` (removed on drop).
    pub fn new(config_path: PathBuf, instance: &str) -> Self {
        Self {
            procs: Vec::new(),
            config_path,
            instance: instance.to_string(),
            last_node_check: None,
        }
    }

    /// Adds a started child.
    pub fn push(&mut self, p: Proc) {
        self.procs.push(p);
    }

    /// Pids of the children.
    pub fn pids(&self) -> Vec<u32> {
        self.procs.iter().map(|p| p.child.id()).collect()
    }

    /// Asks every live child to stop (SIGTERM), waits up to `grace`, then kills and reaps.
    pub fn shutdown(&mut self, grace: Duration) {
        for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
            // SAFETY: plain kill(2) on our own child's pid (not yet reaped, so not reused).
            unsafe {
                libc::kill(p.child.id() as libc::pid_t, libc::SIGTERM);
            }
        }
        let start = Instant::now();
        loop {
            let mut alive = false;
            for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
                match p.child.try_wait() {
                    Ok(Some(st)) => p.exited = Some(st.to_string()),
                    Ok(None) => alive = true,
                    Err(_) => p.exited = Some("unknown".into()),
                }
            }
            if !alive {
                break;
            }
            if start.elapsed() >= grace {
                for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
                    let _ = p.child.kill();
                    let st = p.child.wait();
                    p.exited = Some(st.map_or("killed".into(), |s| s.to_string()));
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits up to `timeout` for every child to exit by itself; true if they all did.
    pub fn wait_all(&mut self, timeout: Duration) -> bool {
        let start = Instant::now();
        loop {
            let mut alive = false;
            for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
                match p.child.try_wait() {
                    Ok(Some(st)) => p.exited = Some(st.to_string()),
                    Ok(None) => alive = true,
                    Err(_) => p.exited = Some("unknown".into()),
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

    /// True if every child exited with status 0.
    pub fn all_succeeded(&self) -> bool {
        self.procs
            .iter()
            .all(|p| p.exited.as_deref() == Some("exit status: 0"))
    }
}

impl Watch for Stack {
    fn poll(&mut self) -> Option<ProcessDeath> {
        for p in self.procs.iter_mut().filter(|p| p.exited.is_none()) {
            if let Ok(Some(st)) = p.child.try_wait() {
                p.exited = Some(st.to_string());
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
                });
            }
        }
        // iceoryx2's view: a node of this instance that is dead (e.g. a process not started
        // by us, killed with -9). Checked at most every `NODE_CHECK_INTERVAL_MS` (it allocates
        // and lists files: `crate::watcher` calls this off the real-time thread).
        let due = self
            .last_node_check
            .is_none_or(|t| t.elapsed() >= Duration::from_millis(NODE_CHECK_INTERVAL_MS));
        if due {
            self.last_node_check = Some(Instant::now());
            if let Some(role) = dead_node_of(&self.instance) {
                let reason = match role {
                    Role::Controller => FaultReason::ControllerDead,
                    Role::Plant => FaultReason::PlantDead,
                    _ => return None,
                };
                return Some(ProcessDeath {
                    reason,
                    detail: format!("the {} node of this instance is dead", role.as_str()),
                    finished: false,
                });
            }
        }
        None
    }
}

/// How often [`Stack`]'s [`Watch::poll`] lists iceoryx2's nodes for dead ones, ms.
pub const NODE_CHECK_INTERVAL_MS: u64 = 10;

/// The role of a dead iceoryx2 node of `instance`, if any.
fn dead_node_of(instance: &str) -> Option<Role> {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    let mut found = None;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = &state
            && let Some(details) = view.details()
        {
            let name = details.name().as_str();
            for role in [Role::Controller, Role::Plant] {
                if name == format!("{instance}.{}", role.as_str()) {
                    found = Some(role);
                }
            }
        }
        CallbackProgression::Continue
    });
    found
}

impl Drop for Stack {
    fn drop(&mut self) {
        self.shutdown(Duration::from_secs(2));
        let _ = std::fs::remove_file(&self.config_path);
    }
}
