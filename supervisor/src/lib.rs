//! The supervisor: the user's command, the safety gate, the process supervisor. One room per
//! concern:
//!
//! - [`cli`]: every subcommand's arguments (clap) and the configuration resolution
//!   (defaults < TOML file < flags); imports nothing from the rest of the crate.
//! - [`run`]: `supervisor run` (start, gate, watch, summarise, shut down); [`summary`] and
//!   [`timing`]: the end-of-run summary (text / JSON) and the latency histograms;
//!   [`compare`]: `supervisor compare` (the paper's Tables III/IV through the processes).
//! - [`gate`]: the gate: thin I/O (realtime, lockstep) around `delta_core::safety::Monitor`,
//!   and its statistics (off the decision path).
//! - [`launch`]: starting and watching the children, the refusals before anything starts, the
//!   watcher thread, the default log path.
//! - [`outcome`]: what every command ends with, and the one place it becomes an exit code.
//! - [`tools`]: the user's tools beside the stack: `doctor`, `model`, `replay`, `study`.
//! - [`bench`]: the measurement commands: `bench-jitter` (and its bare-loop baseline),
//!   `bench-ipc`, `bench-lockstep`.
pub mod bench;
pub mod cli;
pub mod compare;
pub mod gate;
pub mod launch;
pub mod outcome;
pub mod run;
pub mod summary;
pub mod timing;
pub mod tools;
