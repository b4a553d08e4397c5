//! The supervisor: the user's command, the safety gate, the process supervisor. One room per
//! concern:
//!
//! - [`cli`]: every subcommand's arguments (clap) and the configuration resolution
//!   (defaults < TOML file < flags); imports nothing from the rest of the crate.
//! - [`run`]: `supervisor run` (start, gate, watch, summarise, shut down); [`summary`]: the
//!   end-of-run summary (text / JSON); [`compare`]: `supervisor compare` (the paper's Tables
//!   III/IV through the processes).
//! - the gate is the `gate` crate (thin I/O around `delta_core::safety::Monitor`, its
//!   statistics, the watcher thread, the types it reports): the safety-critical code of a
//!   run, in a crate of its own.
//! - [`launch`]: starting the children, the refusals before anything starts, the default log
//!   path.
//! - [`outcome`]: what every command ends with, and the one place it becomes an exit code.
//! - [`tools`]: the user's tools beside the stack: `doctor`, `model`, `replay`, `study`.
//! - [`bench`]: the measurement commands: `bench-jitter` (and its bare-loop baseline),
//!   `bench-ipc`, `bench-lockstep`.
pub mod bench;
pub mod cli;
pub mod compare;
pub mod launch;
pub mod outcome;
pub mod run;
pub mod summary;
pub mod tools;
