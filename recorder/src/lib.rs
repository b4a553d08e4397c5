//! recorder: writes every topic of a run to MCAP for Foxglove, reports on and recovers logs.
//!
//! Writing a run:
//! - [`record`]: the recorder process's loop; [`convert`]: each payload as its log record.
//! - [`split`]: the run's log, one file or a split run within a disk budget, closed valid on
//!   any write failure; [`manifest`]: a split run's folder and manifest.
//! - [`writer`]: one MCAP file (channels, log time, chunks, metadata); [`sink`]: its bytes
//!   on disk, a chunk at a time, and the reserve that closes a file on a full disk.
//! - [`messages`]: the JSON records of the project's topics (the log contract) and topic
//!   names; [`schema`]: their `jsonschema` schemas, derived from the records, and the official
//!   Foxglove ones; [`foxglove`]: `/tf`, `/delta/scene` and `/delta/log`.
//! - [`machine`]: kernel, PREEMPT_RT, CPU, git revision for the metadata.
//! - [`losses`]: what the recorder lost, apart from the cycles never published.
//! - [`fault`]: test-only fault injection (a stall).
//! - [`live`], [`live_relay`]: the live view (`--live`), the run over the Foxglove WebSocket
//!   protocol.
//!
//! Reading a log (a file or a split run, in one pass, with memory that does not grow with it):
//! - [`reader`]: the streaming reader (guarded against hostile files) and its convenience for
//!   tests; [`report`]: `recorder report`; [`plots`]: `recorder report --plots`;
//!   [`recover`]: `recorder recover`.

pub mod convert;
pub mod fault;
pub mod foxglove;
pub mod hist;
pub mod live;
pub mod live_relay;
pub mod losses;
pub mod machine;
pub mod manifest;
pub mod messages;
pub mod plots;
pub mod reader;
pub mod record;
pub mod recover;
pub mod report;
pub mod schema;
pub mod sink;
pub mod split;
pub mod writer;
