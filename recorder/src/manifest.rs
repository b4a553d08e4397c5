//! A split run on disk: the folder `NAME/` with `NAME_0.mcap`, `NAME_1.mcap`, ... and
//! `manifest.json`, which says what the run is (its configuration), which files hold it and
//! the time and cycles each spans, which ones the disk budget deleted, and whether the run
//! ended clean (like rosbag2's `metadata.yaml`).
//!
//! The recorder rewrites the manifest whenever a file is opened, closed or deleted (written
//! to a temporary file and renamed, so it is never half written), so a killed recorder leaves
//! one that lists every file it made; `recorder recover` repairs the last file and rewrites
//! the manifest from the files themselves.
//!
//! [`RunFiles::locate`] turns what a tool is given (an MCAP file, a run's folder, or its
//! manifest) into the files to read, in order, with what is wrong with any of them: listed but
//! missing, on disk but not listed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The manifest's file name in a run's folder.
pub const MANIFEST_FILE: &str = "manifest.json";

/// The manifest's format (its `format` field).
pub const FORMAT: &str = "delta-rt split run, version 1";

/// Where a split run stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunStatus {
    /// The recorder is writing it (or was killed while it did: then the last file is cut).
    Recording,
    /// The run ended and every file was closed properly.
    Complete,
    /// The recording stopped before the run's end (`stopped` says why and from when).
    Stopped,
    /// `recorder recover` repaired the files of a run whose recorder was killed.
    Recovered,
}

/// One file of a split run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Its number in the run (0, 1, ...).
    pub index: u32,
    /// Its name in the run's folder (`NAME_<index>.mcap`).
    pub name: String,
    /// The first control cycle it holds (every record of a cycle is in one file).
    pub first_cycle: u64,
    /// The last control cycle it holds (`null` while it is written).
    pub last_cycle: Option<u64>,
    /// Earliest log time of its messages, ns since the Unix epoch.
    pub start_log_time_ns: Option<u64>,
    /// Latest log time of its messages, ns since the Unix epoch.
    pub end_log_time_ns: Option<u64>,
    /// Messages it holds.
    pub messages: u64,
    /// Its size, bytes.
    pub bytes: u64,
    /// It was closed properly (summary, index and footer written).
    pub complete: bool,
    /// How long its close took (summary written and flushed), ms.
    pub close_ms: Option<f64>,
}

/// Why and from when a recording stopped before the run's end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StopEntry {
    /// `budget` (`recorder.max_total_size_mb` with `on_budget = "stop"`) or `write-error`.
    pub kind: String,
    /// The first control cycle not in the log.
    pub from_cycle: u64,
    /// The last log time in the log: nothing after it was written, ns since the Unix epoch.
    pub from_log_time_ns: Option<u64>,
    /// What happened (the system's error text for a write error).
    pub reason: String,
    /// The file being written then.
    pub file: String,
    /// That file was closed valid with its summary (else: cut at its last complete chunk,
    /// `recorder recover` finishes it).
    pub file_complete: bool,
}

/// The recorder's settings of the run (`[recorder]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitSettings {
    /// The file length used, s of robot time (0: no split by time).
    pub max_file_duration_s: f64,
    /// The file size used, bytes (0: no split by size).
    pub max_file_size_bytes: u64,
    /// The budget, bytes (0: none).
    pub max_total_size_bytes: u64,
    /// `stop` or `delete-oldest`.
    pub on_budget: String,
    /// `recorder.chunk_size_bytes`.
    pub chunk_size_bytes: u64,
}

/// The manifest of a split run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: String,
    /// The run's name (its folder's).
    pub run: String,
    /// An id no other run has; every file carries it (`delta.split` metadata).
    pub run_id: String,
    /// Where the run stands.
    pub status: RunStatus,
    /// The run ended clean: the recorder saw it to its end and closed every file properly.
    pub clean: bool,
    /// The files that hold the run, in order.
    pub files: Vec<FileEntry>,
    /// Files the disk budget deleted (`on_budget = "delete-oldest"`), oldest first.
    pub dropped: Vec<FileEntry>,
    /// Why and from when the recording stopped before the run's end.
    pub stopped: Option<StopEntry>,
    /// The recorder's settings.
    pub recorder: SplitSettings,
    /// The run: the `delta.run` metadata (controller, scenario, clock, ..., `config_toml`: the
    /// whole resolved configuration).
    pub run_metadata: BTreeMap<String, String>,
    /// What `recorder recover` did, if it ran.
    pub recovered: Option<String>,
}

/// Errors of finding a run's files.
#[derive(Debug, Error)]
pub enum LocateError {
    /// Nothing at the path.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A folder without a manifest.
    #[error("{0} is a folder without {MANIFEST_FILE}: not a split run of the recorder")]
    NoManifest(String),
    /// The manifest does not parse.
    #[error("{path}: not a manifest of a split run: {reason}")]
    BadManifest {
        /// The manifest.
        path: String,
        /// Why.
        reason: String,
    },
}

impl Manifest {
    /// Reads a manifest.
    pub fn read(path: &Path) -> Result<Self, LocateError> {
        let text = std::fs::read_to_string(path).map_err(|source| LocateError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let m: Self = serde_json::from_str(&text).map_err(|e| LocateError::BadManifest {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        if m.format != FORMAT {
            return Err(LocateError::BadManifest {
                path: path.display().to_string(),
                reason: format!("format {:?}, this build reads {FORMAT:?}", m.format),
            });
        }
        Ok(m)
    }

    /// Writes it into `dir` (a temporary file renamed over the old one: never half written).
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let text = serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?;
        let tmp = dir.join(format!(".{MANIFEST_FILE}.tmp"));
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, dir.join(MANIFEST_FILE))
    }
}

/// The name of file `index` of run `run`.
pub fn file_name(run: &str, index: u32) -> String {
    format!("{run}_{index}.mcap")
}

/// The index of `name` if it is a file of run `run` (`run_<index>.mcap`).
pub fn index_of(run: &str, name: &str) -> Option<u32> {
    name.strip_prefix(run)?
        .strip_prefix('_')?
        .strip_suffix(".mcap")?
        .parse()
        .ok()
}

/// One file to read.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFile {
    /// Its path.
    pub path: PathBuf,
    /// Its index in the run (`None`: a single log, not a split run).
    pub index: Option<u32>,
    /// The manifest does not list it (a file made after the manifest's last write: the last
    /// file of a killed recorder).
    pub unlisted: bool,
    /// Listed but not on disk: why (`None`: it is there).
    pub missing: Option<String>,
}

/// What a tool reads: one log, or the files of a split run.
#[derive(Debug, Clone)]
pub struct RunFiles {
    /// What was given.
    pub given: PathBuf,
    /// The run's folder (`None`: a single log).
    pub dir: Option<PathBuf>,
    /// The manifest (`None`: a single log).
    pub manifest: Option<Manifest>,
    /// The run's files, in order (a missing one says so).
    pub files: Vec<RunFile>,
    /// Files of the folder that are left out: `(file, why)`.
    pub problems: Vec<(String, String)>,
}

impl RunFiles {
    /// The log at `path`: an MCAP file, a split run's folder, or its manifest.
    pub fn locate(path: &Path) -> Result<Self, LocateError> {
        let meta = std::fs::metadata(path).map_err(|source| LocateError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let manifest_path = if meta.is_dir() {
            let m = path.join(MANIFEST_FILE);
            if !m.is_file() {
                return Err(LocateError::NoManifest(path.display().to_string()));
            }
            m
        } else if path.file_name().is_some_and(|n| n == MANIFEST_FILE) {
            path.to_path_buf()
        } else {
            return Ok(Self::single(path));
        };
        let manifest = Manifest::read(&manifest_path)?;
        let dir = manifest_path
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        Ok(Self::of_manifest(path, dir, manifest))
    }

    /// One MCAP file.
    pub fn single(path: &Path) -> Self {
        Self {
            given: path.to_path_buf(),
            dir: None,
            manifest: None,
            files: vec![RunFile {
                path: path.to_path_buf(),
                index: None,
                unlisted: false,
                missing: None,
            }],
            problems: Vec::new(),
        }
    }

    fn of_manifest(given: &Path, dir: PathBuf, manifest: Manifest) -> Self {
        let mut files = Vec::new();
        let mut problems = Vec::new();
        for f in &manifest.files {
            let path = dir.join(&f.name);
            let missing = (!path.is_file())
                .then(|| "missing: the manifest lists it, the folder does not hold it".to_owned());
            files.push(RunFile {
                path,
                index: Some(f.index),
                unlisted: false,
                missing,
            });
        }
        // Files of the run made after the manifest's last write (a killed recorder).
        let last = manifest.files.iter().map(|f| f.index).max();
        let dropped: Vec<u32> = manifest.dropped.iter().map(|f| f.index).collect();
        let mut extra: Vec<(u32, PathBuf)> = std::fs::read_dir(&dir)
            .into_iter()
            .flatten()
            .filter_map(|e| {
                let e = e.ok()?;
                let name = e.file_name().into_string().ok()?;
                let i = index_of(&manifest.run, &name)?;
                let listed = manifest.files.iter().any(|f| f.index == i) || dropped.contains(&i);
                (!listed).then(|| (i, e.path()))
            })
            .collect();
        extra.sort();
        for (i, path) in extra {
            if last.is_none_or(|l| i > l) {
                files.push(RunFile {
                    path,
                    index: Some(i),
                    unlisted: true,
                    missing: None,
                });
            } else {
                problems.push((
                    file_name(&manifest.run, i),
                    "not in the manifest, and older than its last file: left out".to_owned(),
                ));
            }
        }
        Self {
            given: given.to_path_buf(),
            dir: Some(dir),
            manifest: Some(manifest),
            files,
            problems,
        }
    }

    /// The run is split (a folder with a manifest).
    pub fn is_split(&self) -> bool {
        self.manifest.is_some()
    }

    /// The run's id, if split.
    pub fn run_id(&self) -> Option<&str> {
        self.manifest.as_ref().map(|m| m.run_id.as_str())
    }

    /// How the run is named in messages: the folder, or the file.
    pub fn display(&self) -> String {
        self.dir
            .as_ref()
            .unwrap_or(&self.given)
            .display()
            .to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_a_name_is_a_file_of_the_run_expect_its_index() {
        assert_eq!(index_of("night", "night_12.mcap"), Some(12));
        assert_eq!(index_of("night", &file_name("night", 3)), Some(3));
        assert_eq!(index_of("night", "night_x.mcap"), None);
        assert_eq!(index_of("night", "day_1.mcap"), None);
        assert_eq!(index_of("night", "night_1.mcap.cut"), None);
    }
}
