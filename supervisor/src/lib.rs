//! The supervisor: the user's command, the safety gate, the process supervisor.
//!
//! - [`cli`]: clap definitions and config resolution (defaults < TOML file < flags).
//! - [`run`]: `supervisor run` (start, gate, watch, summarise, shut down).
//! - [`gate_loop`]: the gate (limits, deadlines, faults, safe stop), realtime and lockstep.
//! - [`launcher`]: spawning and watching the children (PR_SET_PDEATHSIG, SIGTERM then SIGKILL).
//! - [`summary`]: the end-of-run summary (text / JSON) and latency histograms.
//! - [`compare`]: `supervisor compare` (the paper's Tables III/IV through the processes).
//! - [`preflight`]: refusals before anything starts (fault injection, instance in use).
//! - [`watcher`]: the non-real-time thread that watches the processes for the gate.
pub mod bench_ipc;
pub mod bench_jitter;
pub mod bench_lockstep;
pub mod cli;
pub mod compare;
pub mod doctor;
pub mod gate_loop;
pub mod jitter_baseline;
pub mod launcher;
pub mod model_cmd;
pub mod preflight;
pub mod record_path;
pub mod run;
pub mod study;
pub mod summary;
pub mod timing;
pub mod watcher;
