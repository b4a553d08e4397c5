//! `recorder recover IN OUT`: rebuilds a log cut short by a crash.
//!
//! Reads IN as far as it goes (`MessageStream` with `IgnoreEndMagic`: every complete chunk),
//! copies its metadata records and messages (schemas and channels follow the messages) into a
//! fresh, finished MCAP file at OUT, and adds a `delta.recovered` metadata record saying what
//! was saved. The writer uses the same options as the recorder (zstd, no extra threads).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::Metadata;
use mcap::{Compression, MessageStream, WriteOptions};
use serde::Serialize;
use thiserror::Error;

use crate::reader::{self, ReadError};

/// Name of the metadata record that `recover` adds.
pub const METADATA_RECOVERED: &str = "delta.recovered";

/// Target size of the recovered file's chunks (uncompressed message bytes).
const RECOVER_CHUNK_BYTES: usize = 1024 * 1024;

/// Errors of recovering a log.
#[derive(Debug, Error)]
pub enum RecoverError {
    /// The input cannot be read at all (missing, empty, not MCAP).
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The input and output are the same file.
    #[error("the output {0} is the input: choose another path")]
    SamePath(String),
    /// The output could not be created.
    #[error("cannot create {path}: {source}")]
    Create {
        /// Path.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// Writing the output failed.
    #[error("writing the recovered log failed: {0}")]
    Write(#[from] mcap::McapError),
    /// Not a single message could be saved.
    #[error("nothing to recover from {path}: no complete chunk ({reason})")]
    Nothing {
        /// Path.
        path: String,
        /// Why the reader stopped.
        reason: String,
    },
}

/// What `recover` saved.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RecoverSummary {
    /// Messages copied.
    pub messages: u64,
    /// Earliest log time saved, ns since the Unix epoch.
    pub first_log_time_ns: u64,
    /// Latest log time saved, ns since the Unix epoch.
    pub last_log_time_ns: u64,
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// The input was already complete.
    pub input_was_complete: bool,
    /// Why reading the input stopped (none if it ended properly).
    pub stopped_because: Option<String>,
}

impl RecoverSummary {
    /// Span of the saved log times, s.
    pub fn span_s(&self) -> f64 {
        self.last_log_time_ns.saturating_sub(self.first_log_time_ns) as f64 * 1e-9
    }
}

/// Rebuilds `input` into `output`. Nothing is left at `output` when nothing could be saved.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverSummary, RecoverError> {
    let bytes = reader::load_bytes(input)?;
    if let (Ok(a), Ok(b)) = (input.canonicalize(), output.canonicalize())
        && a == b
    {
        return Err(RecoverError::SamePath(output.display().to_string()));
    }
    let file = File::create(output).map_err(|source| RecoverError::Create {
        path: output.display().to_string(),
        source,
    })?;
    let result = recover_bytes(&input.display().to_string(), &bytes, BufWriter::new(file));
    if result.is_err() {
        let _ = std::fs::remove_file(output);
    }
    result
}

/// Rebuilds the log `bytes` (named `input` in the messages and the `delta.recovered` record)
/// into `out`. The MCAP library reads only what [`reader::check_records`] lets through, and
/// its panics are caught ([`reader::guarded`]): a hostile input gives an error or a smaller
/// log, never a crash. What it writes passes `recorder report`'s index checks (the
/// `mcap_recover` fuzz target holds it to that).
pub fn recover_bytes<W: std::io::Write + std::io::Seek>(
    input: &str,
    bytes: &[u8],
    out: W,
) -> Result<RecoverSummary, RecoverError> {
    reader::check_magic(input, bytes)?;
    let input_was_complete = reader::ends_properly(bytes);
    let mut refused = None;
    let part = reader::readable_part(bytes, &mut refused);
    let metadata = reader::guarded(|| reader::read_metadata(part)).unwrap_or_default();

    // Chunks are closed here, after the message that fills one (see `crate::writer`: the
    // library's own chunking can leave a chunk without messages, which Foxglove refuses).
    let mut out = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .chunk_size(None)
        .compression_threads(0)
        .library(concat!(
            "delta-rt recorder recover ",
            env!("CARGO_PKG_VERSION")
        ))
        .create(out)?;
    for (name, entries) in &metadata {
        out.write_metadata(&Metadata {
            name: name.clone(),
            metadata: entries.clone(),
        })?;
    }

    let mut open_chunk_bytes = 0usize;
    let mut summary = RecoverSummary {
        messages: 0,
        first_log_time_ns: u64::MAX,
        last_log_time_ns: 0,
        per_topic: BTreeMap::new(),
        input_was_complete,
        stopped_because: None,
    };
    let read = reader::guarded(|| -> Result<(), RecoverError> {
        let stream =
            MessageStream::new_with_options(part, mcap::read::Options::IgnoreEndMagic.into())
                .map_err(|e| RecoverError::Nothing {
                    path: input.into(),
                    reason: e.to_string(),
                })?;
        for msg in stream {
            match msg {
                Ok(m) => {
                    out.write(&m)?;
                    open_chunk_bytes += m.data.len();
                    if open_chunk_bytes >= RECOVER_CHUNK_BYTES {
                        out.flush()?;
                        open_chunk_bytes = 0;
                    }
                    summary.messages += 1;
                    summary.first_log_time_ns = summary.first_log_time_ns.min(m.log_time);
                    summary.last_log_time_ns = summary.last_log_time_ns.max(m.log_time);
                    *summary
                        .per_topic
                        .entry(m.channel.topic.clone())
                        .or_default() += 1;
                }
                Err(e) => {
                    summary.stopped_because = Some(e.to_string());
                    break;
                }
            }
        }
        Ok(())
    });
    match read {
        Ok(r) => r?,
        Err(panic) => summary.stopped_because = Some(format!("the MCAP reader failed: {panic}")),
    }
    if summary.stopped_because.is_none() {
        summary.stopped_because = refused;
    }
    if let Some(why) = summary.stopped_because.take() {
        summary.stopped_because = Some(format!(
            "at byte offset {}: {why}",
            reader::damage_offset(bytes)
        ));
    }
    if summary.messages == 0 {
        return Err(RecoverError::Nothing {
            path: input.into(),
            reason: summary
                .stopped_because
                .unwrap_or_else(|| "the file holds no message".into()),
        });
    }
    let mut note = BTreeMap::new();
    note.insert("source".into(), input.into());
    note.insert("messages".into(), summary.messages.to_string());
    note.insert(
        "first_log_time_ns".into(),
        summary.first_log_time_ns.to_string(),
    );
    note.insert(
        "last_log_time_ns".into(),
        summary.last_log_time_ns.to_string(),
    );
    note.insert(
        "stopped_because".into(),
        summary
            .stopped_because
            .clone()
            .unwrap_or_else(|| "input was complete".into()),
    );
    out.write_metadata(&Metadata {
        name: METADATA_RECOVERED.into(),
        metadata: note,
    })?;
    out.finish()?;
    Ok(summary)
}
