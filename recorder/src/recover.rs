//! `recorder recover`: rebuilds a log cut short by a crash.
//!
//! One file (`recorder recover IN OUT`): reads IN in one pass as far as it goes (every
//! complete chunk, [`crate::reader::stream_file`] leniently), copies its metadata records and
//! messages (schemas and channels follow the messages) into a fresh, finished MCAP file at
//! OUT, and adds a `delta.recovered` metadata record saying what was saved. The writer uses the
//! same options as the recorder (zstd, no extra threads). Memory: a chunk of IN and one of
//! OUT, whatever their length.
//!
//! A split run (`recorder recover DIR`, or its manifest): every file of the run that does not
//! end properly (the last one of a killed recorder, or one cut by a full disk) is rebuilt the
//! same way in place: the rebuilt file takes its name, the cut one is kept beside it as
//! `NAME_<i>.mcap.cut`; then the manifest is rewritten from the files (status `recovered`).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Read, Seek, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use mcap::records::Metadata;
use mcap::{Compression, WriteOptions};
use serde::Serialize;
use thiserror::Error;

use crate::manifest::{FileEntry, LocateError, RunFiles, RunStatus};
use crate::reader::{self, Item, ReadError, ReadOptions};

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
    /// A single file needs an output; a split run is repaired in place and takes none.
    #[error("{0}")]
    Usage(String),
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

impl From<LocateError> for RecoverError {
    fn from(e: LocateError) -> Self {
        Self::Read(ReadError::Locate(e))
    }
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
    let src = reader::open_file(input)?;
    if let (Ok(a), Ok(b)) = (input.canonicalize(), output.canonicalize())
        && a == b
    {
        return Err(RecoverError::SamePath(output.display().to_string()));
    }
    let file = File::create(output).map_err(|source| RecoverError::Create {
        path: output.display().to_string(),
        source,
    })?;
    let result = recover_from(&input.display().to_string(), src, BufWriter::new(file));
    if result.is_err() {
        let _ = std::fs::remove_file(output);
    }
    result
}

/// Rebuilds the log `bytes` (named `input` in the messages and the `delta.recovered` record)
/// into `out`: [`recover_from`] on the bytes in memory (the `mcap_recover` fuzz target).
pub fn recover_bytes<W: Write + Seek>(
    input: &str,
    bytes: &[u8],
    out: W,
) -> Result<RecoverSummary, RecoverError> {
    recover_from(input, std::io::Cursor::new(bytes), out)
}

/// Rebuilds the log `src` (named `input` in the messages and the `delta.recovered` record)
/// into `out`, in one pass. The MCAP library reads only what [`reader::check_record`] lets
/// through, and its panics are caught ([`reader::guarded`]): a hostile input gives an error or
/// a smaller log, never a crash. What it writes passes `recorder report`'s index checks (the
/// `mcap_recover` fuzz target holds it to that).
pub fn recover_from<R: Read + Seek, W: Write + Seek>(
    input: &str,
    src: R,
    out: W,
) -> Result<RecoverSummary, RecoverError> {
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
    let mut open_chunk_bytes = 0usize;
    let mut summary = RecoverSummary {
        messages: 0,
        first_log_time_ns: u64::MAX,
        last_log_time_ns: 0,
        per_topic: BTreeMap::new(),
        input_was_complete: false,
        stopped_because: None,
    };
    let mut failed: Option<mcap::McapError> = None;
    let opts = ReadOptions {
        lenient: true,
        decode: false,
    };
    let read = reader::stream_file(input, src, opts, |item| {
        let written = match item {
            Item::Metadata(m) => out.write_metadata(m),
            Item::Message(m, _) => out.write(m).and_then(|()| {
                open_chunk_bytes += m.data.len();
                summary.messages += 1;
                summary.first_log_time_ns = summary.first_log_time_ns.min(m.log_time);
                summary.last_log_time_ns = summary.last_log_time_ns.max(m.log_time);
                *summary
                    .per_topic
                    .entry(m.channel.topic.clone())
                    .or_default() += 1;
                if open_chunk_bytes >= RECOVER_CHUNK_BYTES {
                    open_chunk_bytes = 0;
                    out.flush()?;
                }
                Ok(())
            }),
            Item::Problem { .. } => Ok(()),
        };
        match written {
            Ok(()) => ControlFlow::Continue(()),
            Err(e) => {
                failed = Some(e);
                ControlFlow::Break(())
            }
        }
    })?;
    if let Some(e) = failed {
        return Err(RecoverError::Write(e));
    }
    summary.input_was_complete = read.complete;
    summary.stopped_because = read.stopped_early;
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

/// What `recorder recover DIR` did to one file of a split run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RepairedFile {
    /// The file (its name in the folder).
    pub name: String,
    /// What was saved.
    pub summary: RecoverSummary,
    /// Where the cut original is kept.
    pub kept_as: PathBuf,
}

/// What `recorder recover DIR` did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunRepair {
    /// The run's folder.
    pub dir: PathBuf,
    /// The files rebuilt (none: every file was complete).
    pub repaired: Vec<RepairedFile>,
    /// Files that held no complete chunk (a file opened just before the kill), set aside as
    /// `NAME_<i>.mcap.cut` and left out of the manifest: the run ends with the file before.
    pub set_aside: Vec<(String, PathBuf)>,
    /// Files that could not be rebuilt, each with why (nothing saved from it).
    pub unrepairable: Vec<(String, String)>,
    /// Files the manifest lists that are not in the folder.
    pub missing: Vec<String>,
}

/// Repairs a split run in place (see the module's documentation): `path` is its folder or its
/// manifest.
pub fn recover_run(path: &Path) -> Result<RunRepair, RecoverError> {
    let run = RunFiles::locate(path)?;
    let (Some(dir), Some(mut manifest)) = (run.dir.clone(), run.manifest.clone()) else {
        return Err(RecoverError::Usage(format!(
            "{} is one file: give the rebuilt file's path too (recorder recover IN OUT)",
            path.display()
        )));
    };
    let mut repair = RunRepair {
        dir: dir.clone(),
        repaired: Vec::new(),
        set_aside: Vec::new(),
        unrepairable: Vec::new(),
        missing: Vec::new(),
    };
    let mut entries: Vec<FileEntry> = Vec::new();
    for f in &run.files {
        let name = f
            .path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let listed = manifest.files.iter().find(|e| e.name == name).cloned();
        if f.missing.is_some() {
            repair.missing.push(name);
            continue;
        }
        let mut entry = listed.unwrap_or_else(|| FileEntry {
            index: f.index.unwrap_or(0),
            name: name.clone(),
            first_cycle: 0,
            last_cycle: None,
            start_log_time_ns: None,
            end_log_time_ns: None,
            messages: 0,
            bytes: 0,
            complete: false,
            close_ms: None,
        });
        let complete = reader::file_ends_properly(&f.path);
        if !complete {
            match repair_file(&f.path) {
                Ok((summary, kept_as)) => {
                    entry.messages = summary.messages;
                    entry.start_log_time_ns = Some(summary.first_log_time_ns);
                    entry.end_log_time_ns = Some(summary.last_log_time_ns);
                    repair.repaired.push(RepairedFile {
                        name: name.clone(),
                        summary,
                        kept_as,
                    });
                }
                Err(RecoverError::Nothing { .. }) => {
                    let kept = cut_name(&f.path);
                    match std::fs::rename(&f.path, &kept) {
                        Ok(()) => repair.set_aside.push((name.clone(), kept)),
                        Err(e) => repair.unrepairable.push((name.clone(), e.to_string())),
                    }
                    continue;
                }
                Err(e) => {
                    repair.unrepairable.push((name.clone(), e.to_string()));
                    continue;
                }
            }
        }
        entry.complete = true;
        entry.bytes = std::fs::metadata(&f.path).map_or(entry.bytes, |m| m.len());
        entries.push(entry);
    }
    // The last cycle of each file: the one before the next file's first.
    for i in 1..entries.len() {
        let next_first = entries[i].first_cycle;
        if entries[i - 1].last_cycle.is_none() {
            entries[i - 1].last_cycle = next_first.checked_sub(1);
        }
    }
    // A killed recorder leaves its reserve of disk space behind.
    let _ = std::fs::remove_file(dir.join(".reserve"));
    manifest.files = entries;
    manifest.status = if repair.repaired.is_empty()
        && repair.set_aside.is_empty()
        && manifest.status != RunStatus::Recording
    {
        manifest.status
    } else {
        RunStatus::Recovered
    };
    manifest.clean = false;
    let set_aside = repair
        .set_aside
        .iter()
        .map(|(n, _)| format!("{n} held no complete chunk: set aside as {n}.cut"));
    manifest.recovered = Some(
        if repair.repaired.is_empty() && repair.set_aside.is_empty() {
            "recorder recover: every file ended properly, nothing rebuilt".into()
        } else {
            repair
            .repaired
            .iter()
            .map(|r| {
                format!(
                    "{} rebuilt by recorder recover: {} messages, {:.3} s ({}); the cut file is \
                     kept as {}",
                    r.name,
                    r.summary.messages,
                    r.summary.span_s(),
                    r.summary
                        .stopped_because
                        .as_deref()
                        .unwrap_or("the input was complete"),
                    r.kept_as
                        .file_name()
                        .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
                )
            })
            .chain(set_aside)
            .collect::<Vec<_>>()
            .join("; ")
        },
    );
    manifest
        .write(&dir)
        .map_err(|source| RecoverError::Create {
            path: dir
                .join(crate::manifest::MANIFEST_FILE)
                .display()
                .to_string(),
            source,
        })?;
    Ok(repair)
}

/// `path` with `ext` added.
fn with_ext(path: &Path, ext: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(ext);
    PathBuf::from(s)
}

/// Where a cut file is kept: `NAME.mcap.cut`.
fn cut_name(path: &Path) -> PathBuf {
    with_ext(path, ".cut")
}

/// Rebuilds the cut file `path` in place; returns what was saved and where the cut original
/// is kept.
fn repair_file(path: &Path) -> Result<(RecoverSummary, PathBuf), RecoverError> {
    let (tmp, kept) = (with_ext(path, ".recovering"), cut_name(path));
    let summary = recover(path, &tmp)?;
    let create = |source| RecoverError::Create {
        path: path.display().to_string(),
        source,
    };
    std::fs::rename(path, &kept).map_err(create)?;
    std::fs::rename(&tmp, path).map_err(create)?;
    Ok((summary, kept))
}
