//! Starting and watching the stack's processes.
//!
//! - [`children`]: spawning the children (PR_SET_PDEATHSIG, their own arguments), their exit
//!   statuses, SIGTERM then SIGKILL at the end.
//! - [`preflight`]: refusals before anything starts (fault injection, instance in use).
//! - [`watcher`]: the non-real-time thread that watches the processes for the gate.
//! - [`record_path`]: the default log path `runs/<date>-<controller>-<scenario>.mcap`.
pub mod children;
pub mod preflight;
pub mod record_path;
pub mod watcher;
