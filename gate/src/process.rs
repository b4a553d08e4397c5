//! The processes the gate watches: a started child ([`Proc`]), how it ended ([`ChildExit`],
//! [`ExitNumbers`]), and a death as the gate takes it ([`ProcessDeath`], from a [`Watch`]: the
//! watcher thread, [`crate::watcher`]).

use std::process::Child;

use delta_core::safety::limiter::FaultReason;
use delta_ipc::Role;

/// A started child.
#[derive(Debug)]
pub struct Proc {
    /// Its role.
    pub role: Role,
    /// The process.
    pub child: Child,
    /// Set once it exited (and was reaped).
    pub exited: Option<ChildExit>,
}

/// How a child ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChildExit {
    /// Its exit status, as `waitpid` reported it.
    Status(std::process::ExitStatus),
    /// It could not be reaped (`waitpid` failed).
    Unknown,
}

/// A process exit as numbers, as every JSON output gives it: `exit_code` (it exited) or
/// `signal` (a signal ended it); both `null` when it could not be reaped or has not ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ExitNumbers {
    /// Its exit status, if it exited.
    pub exit_code: Option<i32>,
    /// The signal that ended it, if one did.
    pub signal: Option<i32>,
}

impl ChildExit {
    /// The exit as numbers (JSON).
    pub fn numbers(&self) -> ExitNumbers {
        use std::os::unix::process::ExitStatusExt as _;
        match self {
            Self::Status(s) => ExitNumbers {
                exit_code: s.code(),
                signal: s.signal(),
            },
            Self::Unknown => ExitNumbers::default(),
        }
    }

    /// From the result of `wait` / `try_wait`.
    pub fn from_wait(res: std::io::Result<std::process::ExitStatus>) -> Self {
        res.map_or(Self::Unknown, Self::Status)
    }

    /// It exited with status 0.
    pub fn success(&self) -> bool {
        matches!(self, Self::Status(s) if s.success())
    }
}

impl std::fmt::Display for ChildExit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Status(s) => s.fmt(f),
            Self::Unknown => f.write_str("unknown (could not be reaped)"),
        }
    }
}

/// A process of the stack that ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcessDeath {
    /// Which process.
    pub reason: FaultReason,
    /// How (exit status).
    pub detail: String,
    /// It exited with status 0: its loop ran to its end (or it was asked to stop).
    pub finished: bool,
    /// How it ended, as numbers (both `None` for an external peer seen dead by iceoryx2).
    pub exit: ExitNumbers,
}

/// Something the gate loop asks about the other processes, every few ms (the launcher's
/// `waitpid`, iceoryx2's dead-node detection).
pub trait Watch {
    /// A process that died since the last call, if any.
    fn poll(&mut self) -> Option<ProcessDeath>;
}
