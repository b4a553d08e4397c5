//! Starting the stack's processes (the thread that watches them for the gate is the gate
//! crate's, `gate::watcher`).
//!
//! - [`children`]: spawning the children (PR_SET_PDEATHSIG, their own arguments), their exit
//!   statuses, SIGTERM then SIGKILL at the end.
//! - [`preflight`]: refusals before anything starts (fault injection, instance in use).
//! - [`record_path`]: the default log path `runs/<date>-<controller>-<scenario>.mcap`.
pub mod children;
pub mod preflight;
pub mod record_path;
