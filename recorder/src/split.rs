//! The recorder's output: one MCAP file, or a split run (a folder of files and a manifest,
//! [`crate::manifest`]), within a disk budget, closed valid whatever the disk does.
//!
//! - **Splitting** (`recorder.max_file_duration_s`, `max_file_size_mb`): checked after every
//!   drain of the recorder's loop ([`RunWriter::after_drain`]). A split picks the cut cycle C,
//!   one past the newest cycle written: every record of a cycle below C goes to the old file,
//!   every other to the new one, so a cycle's records are all in one file. The old file stays
//!   open until every cyclic topic has delivered a cycle at or past C (the slower topics' last
//!   records of the old cycles are still in their buffers), or [`CLOSE_GRACE`] has passed, or
//!   the run ends; then it is closed (summary, index, footer). Each file registers every schema
//!   and channel with its first message and carries the run's metadata (`delta.run`,
//!   `delta.machine`, `delta.split`, `delta.controller_realtime`): each opens on its own. The
//!   recorder is a process of its own: nothing of the stack waits for a split, and its
//!   subscriber buffers (`recorder.buffer_samples`, 2 s at 1 kHz) hold what arrives while a
//!   file closes (docs/BENCHMARKS.md has the close times measured).
//! - **Memory**: the writer's chunk index, the only thing that grows with a file, is released
//!   with each file.
//! - **The budget** (`recorder.max_total_size_mb`): checked at every chunk written. What the
//!   run's files take, plus what the reserve holds, stays within it: past it the oldest closed
//!   files are deleted (`on_budget = "delete-oldest"`), or the recording stops
//!   (`on_budget = "stop"`, the default).
//! - **A full disk, any write error**: the recorder keeps a [`Reserve`] of disk space as large
//!   as closing its open files needs (their last chunk and their summaries). When a write fails
//!   the reserve is released and each open file closed with everything written so far; if even
//!   that fails, the file is cut back to its last complete chunk ([`crate::sink::SpoolFile`]).
//!   The recording stops, saying from which cycle and log time on the log is missing, and why
//!   ([`Stop`]); the manifest says so too.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use delta_core::config::{BudgetAction, RecorderConfig};

use crate::foxglove::RobotGeometry;
use crate::manifest::{
    FORMAT, FileEntry, MANIFEST_FILE, Manifest, RunStatus, SplitSettings, StopEntry, file_name,
};
use crate::messages::{CYCLIC_TOPICS, EventRecord, LogRecord};
use crate::sink::{Reserve, SpoolMeter};
use crate::writer::{FileLogWriter, LogClock, METADATA_SPLIT, WriterError};

/// After a split the old file waits at most this long for the slower topics' last records
/// of its cycles.
pub const CLOSE_GRACE: Duration = Duration::from_secs(1);

/// Bytes the reserve holds beyond the estimate of a file's summary, and for the manifest.
const RESERVE_MARGIN: u64 = 128 * 1024;

/// Bytes of a chunk index in a summary, at most (8 channels in a chunk; generous).
const CHUNK_INDEX_BYTES: u64 = 256;

/// Why the recording stopped before the run's end.
#[derive(Debug, Clone, PartialEq)]
pub struct Stop {
    /// `budget` or `write-error`.
    pub kind: &'static str,
    /// The first control cycle not (or not wholly) in the log.
    pub from_cycle: u64,
    /// The last log time in the log: nothing after it was written, ns since the Unix epoch.
    pub from_log_time_ns: Option<u64>,
    /// What happened.
    pub reason: String,
    /// The file being written.
    pub file: PathBuf,
    /// That file was closed with its summary (else it ends at its last complete chunk).
    pub file_complete: bool,
}

/// What the run's log came to.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunOutcome {
    /// The log: the file, or the split run's folder.
    pub path: PathBuf,
    /// The split run's manifest (`None`: one file).
    pub manifest: Option<PathBuf>,
    /// The files the run left, with their sizes.
    pub files: Vec<(String, u64)>,
    /// Files the budget deleted, and their bytes in all.
    pub dropped_files: u64,
    /// Bytes of those.
    pub dropped_bytes: u64,
    /// The first cycle still on disk after the deletions.
    pub first_cycle_kept: u64,
    /// Why the recording stopped early, if it did.
    pub stop: Option<Stop>,
    /// Messages written (all files).
    pub messages: u64,
    /// The longest file close, ms.
    pub max_close_ms: f64,
}

/// One file being written.
struct OpenFile {
    log: FileLogWriter,
    meter: SpoolMeter,
    entry: FileEntry,
    path: PathBuf,
}

/// The old file after a split, until its cycles are all in.
struct Closing {
    file: OpenFile,
    /// Its records are those of the cycles below this one.
    cut: u64,
    since: Instant,
    /// The cyclic topics that have delivered a cycle at or past `cut`.
    past: [bool; CYCLIC_TOPICS.len()],
}

/// What the writer is made with.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// The recorder's settings.
    pub cfg: RecorderConfig,
    /// The run's planned length (`run.duration_s`), for the default split.
    pub run_duration_s: f64,
    /// Control period, ns.
    pub period_ns: u64,
    /// The time rule of the log.
    pub clock: LogClock,
    /// The reference path drawn in every scene, m.
    pub scene_path_m: Vec<nalgebra::Vector3<f64>>,
    /// Metadata every file starts with (`delta.run`, `delta.machine`).
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// An id no other run has (`delta.split`'s `run_id`).
    pub run_id: String,
}

/// The run's log: one file, or a split run (see the module's documentation).
pub struct RunWriter {
    spec: RunSpec,
    /// The log: the file, or the split run's folder.
    out: PathBuf,
    /// The run's folder and name (`None`: one file).
    split: Option<(PathBuf, String)>,
    /// The index of the next file.
    next_index: u32,
    current: Option<OpenFile>,
    closing: Option<Closing>,
    reserve: Reserve,
    /// Closed files, oldest first (deleted ones moved to `dropped`).
    closed: Vec<FileEntry>,
    dropped: Vec<FileEntry>,
    /// Metadata written into every new file (the run's, and what came later such as
    /// `delta.controller_realtime`).
    file_metadata: Vec<(String, BTreeMap<String, String>)>,
    /// The newest cycle written, and the last of each cyclic topic.
    newest_cycle: Option<u64>,
    topic_last: [Option<u64>; CYCLIC_TOPICS.len()],
    /// What the disk holds for sure (at the last flush): the first cycle not wholly in it and
    /// the newest log time.
    durable: (u64, Option<u64>),
    /// Bytes on disk at the last check (all open files), to notice a flush.
    seen_committed: u64,
    stop: Option<Stop>,
    max_close_ms: f64,
    messages_closed: u64,
    schema_bytes: u64,
}

impl std::fmt::Debug for RunWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunWriter")
            .field("split", &self.split)
            .field("closed", &self.closed.len())
            .field("stop", &self.stop)
            .finish_non_exhaustive()
    }
}

fn io_error(path: &Path, source: std::io::Error) -> WriterError {
    WriterError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The folder `stem`, or `stem-2`, `stem-3`, ... : the first that does not exist.
fn fresh_dir(stem: &Path) -> PathBuf {
    let mut dir = stem.to_path_buf();
    let mut n = 2;
    while dir.exists() {
        let mut s = stem.as_os_str().to_owned();
        s.push(format!("-{n}"));
        dir = PathBuf::from(s);
        n += 1;
    }
    dir
}

impl RunWriter {
    /// Starts the log at `out`: that file, or, when the run is split, the folder `out`
    /// without its `.mcap` (with `-2`, `-3`, ... if that exists) holding `NAME_0.mcap` and the
    /// manifest.
    pub fn open(out: &Path, spec: RunSpec) -> Result<Self, WriterError> {
        let split = spec.cfg.splits(spec.run_duration_s).then(|| {
            let stem = if out.extension().is_some_and(|e| e == "mcap") {
                out.with_extension("")
            } else {
                out.to_path_buf()
            };
            let dir = fresh_dir(&stem);
            let name = dir
                .file_name()
                .map_or_else(|| "run".to_owned(), |n| n.to_string_lossy().into_owned());
            (dir, name)
        });
        let reserve_path = match &split {
            Some((dir, _)) => {
                std::fs::create_dir_all(dir).map_err(|e| io_error(dir, e))?;
                dir.join(".reserve")
            }
            None => {
                let mut s = out.as_os_str().to_owned();
                s.push(".reserve");
                PathBuf::from(s)
            }
        };
        let schema_bytes = crate::writer::schema_bytes();
        let mut w = Self {
            file_metadata: spec.metadata.clone(),
            spec,
            out: split
                .as_ref()
                .map_or_else(|| out.to_path_buf(), |(d, _)| d.clone()),
            split,
            next_index: 0,
            current: None,
            closing: None,
            reserve: Reserve::new(reserve_path),
            closed: Vec::new(),
            dropped: Vec::new(),
            newest_cycle: None,
            topic_last: [None; CYCLIC_TOPICS.len()],
            durable: (0, None),
            seen_committed: 0,
            stop: None,
            max_close_ms: 0.0,
            messages_closed: 0,
            schema_bytes,
        };
        let first = w.new_file(0, out)?;
        w.current = Some(first);
        w.hold_reserve()?;
        w.write_manifest();
        Ok(w)
    }

    /// The log: the file or the folder.
    pub fn path(&self) -> PathBuf {
        self.out.clone()
    }

    /// Why the recording stopped, once it has.
    pub fn stopped(&self) -> Option<&Stop> {
        self.stop.as_ref()
    }

    fn new_file(&mut self, first_cycle: u64, single: &Path) -> Result<OpenFile, WriterError> {
        let index = self.next_index;
        let (path, name) = match &self.split {
            Some((dir, run)) => {
                let name = file_name(run, index);
                (dir.join(&name), name)
            }
            None => (
                single.to_path_buf(),
                single
                    .file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            ),
        };
        let (mut log, meter) =
            FileLogWriter::create_metered(&path, &self.spec.cfg, self.spec.clock)?;
        log.set_scene_path(&self.spec.scene_path_m);
        for (name, entries) in &self.file_metadata {
            log.write_metadata(name, entries.clone())?;
        }
        if let Some((_, run)) = &self.split {
            let mut m = BTreeMap::new();
            m.insert("run".into(), run.clone());
            m.insert("run_id".into(), self.spec.run_id.clone());
            m.insert("index".into(), index.to_string());
            m.insert("first_cycle".into(), first_cycle.to_string());
            log.write_metadata(METADATA_SPLIT, m)?;
        }
        // As before the split: metadata, and a flush that writes no chunk.
        log.flush()?;
        self.next_index += 1;
        Ok(OpenFile {
            log,
            meter,
            path,
            entry: FileEntry {
                index,
                name,
                first_cycle,
                last_cycle: None,
                start_log_time_ns: None,
                end_log_time_ns: None,
                messages: 0,
                bytes: 0,
                complete: false,
                close_ms: None,
            },
        })
    }

    /// The file a record of `cycle` goes to; `topic`: its cyclic topic, if any.
    fn route(&mut self, cycle: u64, topic: Option<usize>) -> Option<&mut OpenFile> {
        if let Some(c) = self.closing.as_mut() {
            if cycle < c.cut {
                return Some(&mut c.file);
            }
            if let Some(t) = topic.filter(|&t| t < CYCLIC_TOPICS.len()) {
                c.past[t] = true;
            }
        }
        self.current.as_mut()
    }

    /// Writes with `op` into the file of `cycle`, then checks the disk. Nothing is written
    /// once the recording has stopped.
    fn write_to(
        &mut self,
        cycle: u64,
        topic: Option<usize>,
        op: impl FnOnce(&mut FileLogWriter) -> Result<(), WriterError>,
    ) {
        if self.stop.is_some() {
            return;
        }
        let Some(file) = self.route(cycle, topic) else {
            return;
        };
        let path = file.path.clone();
        if let Err(e) = op(&mut file.log) {
            self.fail(e, &path);
            return;
        }
        if let Some(t) = topic.filter(|&t| t < CYCLIC_TOPICS.len()) {
            self.topic_last[t] = Some(self.topic_last[t].map_or(cycle, |l| l.max(cycle)));
        }
        self.newest_cycle = Some(self.newest_cycle.map_or(cycle, |n| n.max(cycle)));
        self.check_disk();
    }

    /// Writes a record of the project's topics.
    pub fn write_record<R: LogRecord>(&mut self, rec: &R) {
        self.write_to(rec.cycle(), Some(R::INDEX), |l| l.write_record(rec));
    }

    /// Writes `/tf` and `/delta/scene` of cycle `seq`.
    pub fn write_pose(&mut self, seq: u64, t_ns: u64, g: &RobotGeometry) {
        self.write_to(seq, None, |l| l.write_pose(seq, t_ns, g));
    }

    /// Writes an event (and its `/delta/log` line).
    pub fn write_event(&mut self, ev: &EventRecord) {
        self.write_to(ev.cycle, None, |l| l.write_event(ev));
    }

    /// Writes a metadata record into the current file, and into every later one.
    pub fn write_metadata(&mut self, name: &str, entries: BTreeMap<String, String>) {
        self.file_metadata.push((name.to_owned(), entries.clone()));
        let cycle = self.newest_cycle.unwrap_or(0).saturating_add(1);
        self.write_to(cycle, None, |l| l.write_metadata(name, entries));
    }

    /// Flushes the open files if `recorder.flush_interval_ms` has passed.
    pub fn maybe_flush(&mut self, now: Instant) {
        if self.stop.is_some() {
            return;
        }
        let mut failed = None;
        for f in self
            .closing
            .as_mut()
            .map(|c| &mut c.file)
            .into_iter()
            .chain(self.current.as_mut())
        {
            if let Err(e) = f.log.maybe_flush(now) {
                failed = Some((e, f.path.clone()));
                break;
            }
        }
        match failed {
            Some((e, path)) => self.fail(e, &path),
            None => self.check_disk(),
        }
    }

    /// After a drain of the recorder's loop: closes the old file of a split once its cycles
    /// are in, and splits when the current file is long or large enough.
    pub fn after_drain(&mut self, now: Instant) {
        if self.stop.is_some() {
            return;
        }
        let done = self.closing.as_ref().is_some_and(|c| {
            c.past.iter().all(|p| *p) || now.duration_since(c.since) >= CLOSE_GRACE
        });
        if done {
            self.close_old();
        }
        if self.closing.is_none() && self.split.is_some() && self.file_is_full() {
            self.split_now(now);
        }
    }

    fn file_is_full(&self) -> bool {
        let Some(f) = &self.current else { return false };
        let size = self.spec.cfg.file_size_bytes();
        if size > 0 && f.meter.committed() + f.meter.pending() >= size {
            return true;
        }
        let secs = self.spec.cfg.file_duration_s(self.spec.run_duration_s);
        let cycles = f.log.counts().cycles;
        secs > 0.0
            && cycles.is_some_and(|(_, hi)| {
                (hi.saturating_sub(f.entry.first_cycle) + 1) as f64
                    * self.spec.period_ns as f64
                    * 1e-9
                    >= secs
            })
    }

    fn split_now(&mut self, now: Instant) {
        let cut = self.newest_cycle.map_or(0, |c| c + 1);
        let next = match self.new_file(cut, Path::new("")) {
            Ok(f) => f,
            Err(e) => {
                let path = self.out.clone();
                self.fail(e, &path);
                return;
            }
        };
        if let Some(old) = self.current.replace(next) {
            self.closing = Some(Closing {
                file: old,
                cut,
                since: now,
                past: [false; CYCLIC_TOPICS.len()],
            });
        }
        tracing::info!(cut, "recorder: split, a new file from cycle {cut} on");
        self.check_disk();
        self.write_manifest();
    }

    /// Closes the old file of a split (its summary written).
    fn close_old(&mut self) {
        let Some(c) = self.closing.take() else { return };
        if self.close_into_list(c.file) {
            self.write_manifest();
        }
    }

    /// Closes `f` (see [`close_file`]) and lists it as closed; a failure stops the recording.
    /// Returns whether it closed without one.
    fn close_into_list(&mut self, f: OpenFile) -> bool {
        let path = f.path.clone();
        let (entry, failed) = close_file(f, &mut self.reserve, &mut self.max_close_ms);
        self.messages_closed += entry.messages;
        self.closed.push(entry);
        match failed {
            None => true,
            Some(e) => {
                self.fail(e, &path);
                false
            }
        }
    }

    /// Bytes the open files need to be closed (their pending bytes, a chunk to come and
    /// their summaries), and the manifest.
    fn reserve_needed(&self) -> u64 {
        let need = |f: &OpenFile| {
            self.spec.cfg.chunk_size_bytes
                + f.meter.pending()
                + 2 * self.schema_bytes
                + (f.log.counts().chunks + 1) * CHUNK_INDEX_BYTES
        };
        let open: u64 = self.current.iter().map(need).sum::<u64>()
            + self.closing.iter().map(|c| need(&c.file)).sum::<u64>();
        open + RESERVE_MARGIN
    }

    fn hold_reserve(&mut self) -> Result<(), WriterError> {
        let need = self.reserve_needed();
        let path = self.reserve_path();
        self.reserve.hold(need).map_err(|e| io_error(&path, e))
    }

    fn reserve_path(&self) -> PathBuf {
        match &self.split {
            Some((dir, _)) => dir.join(".reserve"),
            None => self.path(),
        }
    }

    fn committed(&self) -> u64 {
        self.current
            .iter()
            .map(|f| f.meter.committed())
            .sum::<u64>()
            + self
                .closing
                .iter()
                .map(|c| c.file.meter.committed())
                .sum::<u64>()
    }

    /// After a write: when a chunk reached the disk, the reserve is topped up and the budget
    /// kept.
    fn check_disk(&mut self) {
        let committed = self.committed();
        if committed == self.seen_committed || self.stop.is_some() {
            return;
        }
        self.seen_committed = committed;
        self.durable = (self.first_incomplete_cycle(), self.newest_log_time());
        if let Err(e) = self.hold_reserve() {
            let path = self.reserve_path();
            self.fail(e, &path);
            return;
        }
        let budget = self.spec.cfg.total_size_bytes();
        if budget == 0 {
            return;
        }
        let used = |w: &Self| {
            w.closed.iter().map(|f| f.bytes).sum::<u64>() + w.committed() + w.reserve_needed()
        };
        match self.spec.cfg.on_budget {
            BudgetAction::DeleteOldest => {
                let mut deleted = false;
                while used(self) > budget && !self.closed.is_empty() {
                    let oldest = self.closed.remove(0);
                    if let Some((dir, _)) = &self.split {
                        let _ = std::fs::remove_file(dir.join(&oldest.name));
                    }
                    tracing::info!(file = %oldest.name, "recorder: budget reached, oldest file deleted");
                    self.dropped.push(oldest);
                    deleted = true;
                }
                if used(self) > budget {
                    // Only the files being written are left: start a new one.
                    self.split_now(Instant::now());
                }
                if deleted {
                    self.write_manifest();
                }
            }
            BudgetAction::Stop => {
                if used(self) > budget {
                    let reason = format!(
                        "the disk budget recorder.max_total_size_mb = {} is reached",
                        self.spec.cfg.max_total_size_mb
                    );
                    self.stop_recording("budget", reason, None);
                }
            }
        }
    }

    /// The first cycle from which on some cyclic topic's record may be missing.
    fn first_incomplete_cycle(&self) -> u64 {
        self.topic_last
            .iter()
            .filter_map(|l| l.map(|c| c + 1))
            .min()
            .unwrap_or(0)
    }

    fn newest_log_time(&self) -> Option<u64> {
        let t = |f: &OpenFile| f.log.counts().log_time_ns.map(|(_, b)| b);
        self.current
            .iter()
            .filter_map(t)
            .chain(self.closing.iter().filter_map(|c| t(&c.file)))
            .max()
    }

    /// The newest log time of the closed files.
    fn newest_log_time_closed(&self) -> Option<u64> {
        self.closed.iter().filter_map(|f| f.end_log_time_ns).max()
    }

    /// A write failed: the recording stops (see the module's documentation).
    fn fail(&mut self, e: WriterError, path: &Path) {
        let reason = match &e {
            WriterError::Mcap(mcap::McapError::Io(io)) => {
                format!("writing {} failed: {io}", path.display())
            }
            other => other.to_string(),
        };
        self.stop_recording("write-error", reason, Some(path.to_path_buf()));
    }

    /// Stops the recording: the reserve released, every open file closed (valid; with its
    /// summary when the disk takes it), the manifest written.
    fn stop_recording(&mut self, kind: &'static str, reason: String, at: Option<PathBuf>) {
        if self.stop.is_some() {
            return;
        }
        // What the disk holds for sure; once the files are closed, what they hold.
        let (from_cycle, from_log_time_ns) = self.durable;
        let file = at.unwrap_or_else(|| {
            self.current
                .as_ref()
                .map_or_else(|| self.out.clone(), |f| f.path.clone())
        });
        // A file that failed is closed with the reserve's space; a budget stop closes normally.
        if kind != "budget" {
            self.reserve.release();
        }
        // Set first: a failure while closing does not stop the recording twice.
        self.stop = Some(Stop {
            kind,
            from_cycle,
            from_log_time_ns,
            reason,
            file: file.clone(),
            file_complete: false,
        });
        for f in [self.closing.take().map(|c| c.file), self.current.take()]
            .into_iter()
            .flatten()
        {
            let (entry, _) = close_file(f, &mut self.reserve, &mut self.max_close_ms);
            self.messages_closed += entry.messages;
            self.closed.push(entry);
        }
        self.reserve.release();
        let name = file.file_name().map(|n| n.to_string_lossy().into_owned());
        let file_complete = self
            .closed
            .iter()
            .rev()
            .find(|e| Some(&e.name) == name.as_ref())
            .is_none_or(|e| e.complete);
        let newest = (self.first_incomplete_cycle(), self.newest_log_time_closed());
        if let Some(s) = self.stop.as_mut() {
            s.file_complete = file_complete;
            // Closed with everything written: the log holds every cycle written so far.
            if file_complete {
                (s.from_cycle, s.from_log_time_ns) = newest;
            }
        }
        if let Some(s) = &self.stop {
            tracing::error!(
                from_cycle,
                "recorder: the recording stops: {}; {} closed {}",
                s.reason,
                file.display(),
                if file_complete {
                    "valid, with everything written so far"
                } else {
                    "at its last complete chunk (recorder recover finishes it)"
                }
            );
        }
        self.write_manifest();
    }

    /// Ends the log after the run: `final_metadata` into the last file, every file closed, the
    /// reserve released, the manifest written.
    pub fn finish(
        mut self,
        final_metadata: Option<(&str, BTreeMap<String, String>)>,
    ) -> RunOutcome {
        if self.stop.is_none() {
            if let Some((name, entries)) = final_metadata {
                let cycle = self.newest_cycle.unwrap_or(0).saturating_add(1);
                self.write_to(cycle, None, |l| l.write_metadata(name, entries));
            }
            self.close_old();
            if self.stop.is_none()
                && let Some(f) = self.current.take()
            {
                self.close_into_list(f);
            }
        }
        self.reserve.release();
        self.write_manifest();
        RunOutcome {
            path: self.path(),
            manifest: self.split.as_ref().map(|(d, _)| d.join(MANIFEST_FILE)),
            files: self
                .closed
                .iter()
                .map(|f| (f.name.clone(), f.bytes))
                .collect(),
            dropped_files: self.dropped.len() as u64,
            dropped_bytes: self.dropped.iter().map(|f| f.bytes).sum(),
            first_cycle_kept: self.closed.first().map_or(0, |f| f.first_cycle),
            stop: self.stop.clone(),
            messages: self.messages_closed,
            max_close_ms: self.max_close_ms,
        }
    }

    /// Rewrites the manifest (a split run only); a failure is said, not fatal (the files are
    /// what counts; `recorder recover` rebuilds the manifest from them).
    fn write_manifest(&self) {
        let Some((dir, run)) = &self.split else {
            return;
        };
        let mut files = self.closed.clone();
        for f in self
            .closing
            .iter()
            .map(|c| &c.file)
            .chain(self.current.iter())
        {
            files.push(open_entry(f));
        }
        files.sort_by_key(|f| f.index);
        let done = self.current.is_none() && self.closing.is_none();
        let status = match (&self.stop, done) {
            (Some(_), _) => RunStatus::Stopped,
            (None, true) => RunStatus::Complete,
            (None, false) => RunStatus::Recording,
        };
        let cfg = &self.spec.cfg;
        let m = Manifest {
            format: FORMAT.into(),
            run: run.clone(),
            run_id: self.spec.run_id.clone(),
            status,
            clean: status == RunStatus::Complete,
            files,
            dropped: self.dropped.clone(),
            stopped: self.stop.as_ref().map(|s| StopEntry {
                kind: s.kind.into(),
                from_cycle: s.from_cycle,
                from_log_time_ns: s.from_log_time_ns,
                reason: s.reason.clone(),
                file: s
                    .file
                    .file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
                file_complete: s.file_complete,
            }),
            recorder: SplitSettings {
                max_file_duration_s: cfg.file_duration_s(self.spec.run_duration_s),
                max_file_size_bytes: cfg.file_size_bytes(),
                max_total_size_bytes: cfg.total_size_bytes(),
                on_budget: cfg.on_budget.as_str().into(),
                chunk_size_bytes: cfg.chunk_size_bytes,
            },
            run_metadata: self
                .spec
                .metadata
                .iter()
                .find(|(n, _)| n == crate::writer::METADATA_RUN)
                .map(|(_, m)| m.clone())
                .unwrap_or_default(),
            recovered: None,
        };
        if let Err(e) = m.write(dir) {
            tracing::error!(
                "recorder: cannot write {}/{MANIFEST_FILE}: {e}",
                dir.display()
            );
        }
    }
}

/// The manifest entry of a file being written.
fn open_entry(f: &OpenFile) -> FileEntry {
    let c = f.log.counts();
    FileEntry {
        last_cycle: c.cycles.map(|(_, hi)| hi),
        start_log_time_ns: c.log_time_ns.map(|(a, _)| a),
        end_log_time_ns: c.log_time_ns.map(|(_, b)| b),
        messages: c.total,
        bytes: f.meter.committed() + f.meter.pending(),
        ..f.entry.clone()
    }
}

/// Closes a file with its summary, and returns its entry and the error, if any. When the
/// disk refuses the summary, the reserve is released and the close tried again; if that fails
/// too, the file is cut back to its last complete chunk.
fn close_file(
    f: OpenFile,
    reserve: &mut Reserve,
    max_close_ms: &mut f64,
) -> (FileEntry, Option<WriterError>) {
    let mut entry = open_entry(&f);
    let t = Instant::now();
    let (closed, mut file) = f.log.close();
    let failed = closed.err();
    let complete = match &failed {
        None => true,
        Some(_) => {
            reserve.release();
            let again = file.flush().is_ok();
            if !again {
                file.abandon();
            }
            again
        }
    };
    let ms = t.elapsed().as_secs_f64() * 1e3;
    *max_close_ms = max_close_ms.max(ms);
    entry.close_ms = Some(ms);
    entry.bytes = file.committed();
    entry.complete = complete;
    (entry, failed)
}
