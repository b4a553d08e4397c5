//! recorder: writes every topic of a run to MCAP for Foxglove, reports on and recovers logs.
//!
//! - [`messages`]: the JSON records of the project's topics (the log contract) and topic names.
//! - [`schema`]: their `jsonschema` schemas, and the official Foxglove schemas.
//! - [`foxglove`]: `/tf`, `/delta/scene` and `/delta/log` in Foxglove's well-known shapes.
//! - [`writer`]: the MCAP writer (channels, log time, flushing, metadata).
//! - [`machine`]: kernel, PREEMPT_RT, CPU, git revision for the metadata.
//! - [`reader`]: reading a log back, complete or cut short.
//! - [`report`]: `recorder report` (RMSE, counts and gaps, faults, timing percentiles).
//! - [`plots`]: `recorder report --plots` (SVG figures like the paper's Fig. 5-12).
//! - [`recover`]: `recorder recover` (rebuilds a log cut short by a crash).
//! - [`losses`]: what the recorder lost, apart from the cycles never published.
//! - [`fault`]: test-only fault injection (a stall).
//! - [`live`], [`live_relay`]: the live view (`--live`), the run over the Foxglove WebSocket
//!   protocol; [`run_log`]: the log or none (live view only).

pub mod fault;
pub mod foxglove;
pub mod live;
pub mod live_relay;
pub mod losses;
pub mod machine;
pub mod messages;
pub mod plots;
pub mod reader;
pub mod record;
pub mod recover;
pub mod report;
pub mod run_log;
pub mod schema;
pub mod writer;
