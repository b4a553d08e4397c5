//! The end-of-run report a child process (controller, plant) leaves for the supervisor.
//!
//! After its loop a child writes one JSON file next to the resolved configuration it was
//! given (`<config>.<role>.report.json`, see [`report_path`]); the supervisor reads it once the
//! child has exited and folds it into the run summary (`loop_allocations`, the plant's
//! timing stages). Written outside the loop, so it may allocate.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::timing::StageStats;
use delta_ipc::Role;

/// The recorder's counters at its end (in the report of role `recorder`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecorderCounts {
    /// The stack's topics, in the order of the counters.
    pub topics: Vec<String>,
    /// Samples received per topic.
    pub received: Vec<u64>,
    /// Samples published but not recorded, per topic (the recorder's buffer was full).
    pub lost: Vec<u64>,
    /// Cycles never published, per topic (missed or skipped by the stack).
    #[serde(default)]
    pub never_published: Vec<u64>,
    /// Samples from publishers other than the stack's own, per topic.
    #[serde(default)]
    pub foreign: Vec<u64>,
    /// The log file, if one was written (`None`: live view only): the file, or a split
    /// run's folder.
    pub log: Option<String>,
    /// The live view's counters, if it was on.
    pub live: Option<LiveCounts>,
    /// What the log came to: its files, what the disk budget deleted, and whether and why it
    /// stopped before the run's end (`None`: live view only, or a recorder of an older build).
    #[serde(default)]
    pub recording: Option<RecordingOutcome>,
}

/// What a run's log came to (the recorder's account, for the run's summary).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordingOutcome {
    /// Every sample the recorder received from the run's start to its end is on disk: no
    /// file deleted by the budget, no stop, no failed write.
    pub complete: bool,
    /// The split run's manifest (`None`: one file).
    pub manifest: Option<String>,
    /// The files the run left, each with its size in bytes.
    pub files: Vec<(String, u64)>,
    /// Files the disk budget deleted (`recorder.on_budget = "delete-oldest"`).
    pub dropped_files: u64,
    /// Their bytes.
    pub dropped_bytes: u64,
    /// The first control cycle still on disk (after the deletions).
    pub first_cycle_kept: u64,
    /// Why and from when the recording stopped before the run's end (`None`: it did not).
    pub stopped: Option<RecordingStop>,
    /// The longest close of a file, ms.
    pub max_close_ms: f64,
}

/// Why and from when a recording stopped before the run's end.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordingStop {
    /// `budget` (`recorder.max_total_size_mb`, `on_budget = "stop"`) or `write-error` (a
    /// full disk, any I/O error).
    pub kind: String,
    /// The first control cycle not (wholly) in the log.
    pub from_cycle: u64,
    /// The last log time in the log: nothing after it is in the log, ns since the Unix epoch.
    pub from_log_time_ns: Option<u64>,
    /// What happened.
    pub reason: String,
    /// The file being written.
    pub file: String,
    /// That file was closed valid with its summary (else it ends at its last complete chunk,
    /// and `recorder recover` finishes it).
    pub file_complete: bool,
}

/// What the live view (`--live`) served and dropped.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LiveCounts {
    /// The address it listened on (`HOST:PORT`).
    pub address: String,
    /// Per topic (the order of [`RecorderCounts::topics`]), samples handed to the live view
    /// after its decimation by seq.
    pub queued: Vec<u64>,
    /// Per topic, samples lost because the live view's queue was full (the log kept them).
    pub queue_dropped: Vec<u64>,
    /// Messages dropped for clients that read too slowly (all clients, all topics).
    pub client_dropped: u64,
    /// Client connections accepted during the run.
    pub connections: u64,
}

/// What a child reports after its loop.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChildReport {
    /// `controller` or `plant`.
    pub role: String,
    /// Cycles the loop ran.
    pub cycles: u64,
    /// Allocations counted on the loop thread after start-up (`None`: not counted, the
    /// counting allocator is not installed).
    pub loop_allocations: Option<u64>,
    /// Samples published on each of its output topics (`None`: not reported, e.g. the
    /// recorder). What the run's subscribers can be held to: a subscriber that lost nothing
    /// of its own received exactly these.
    #[serde(default)]
    pub published: Option<u64>,
    /// Timing stages only this process sees, by stage name (see [`crate::timing`]).
    pub stages: BTreeMap<String, StageStats>,
    /// The recorder's counters (role `recorder` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recorder: Option<RecorderCounts>,
}

/// Where the child of `role` started with `config` writes its report.
pub fn report_path(config: &Path, role: Role) -> PathBuf {
    let mut s = config.as_os_str().to_owned();
    s.push(format!(".{}.report.json", role.as_str()));
    PathBuf::from(s)
}

impl ChildReport {
    /// Writes the report for the child of `role` started with `config`.
    pub fn write(&self, config: &Path, role: Role) -> std::io::Result<()> {
        let text = serde_json::to_string(self).map_err(std::io::Error::other)?;
        std::fs::write(report_path(config, role), text)
    }

    /// Reads and removes the report of `role` (`None` when absent or unreadable).
    pub fn take(config: &Path, role: Role) -> Option<Self> {
        let path = report_path(config, role);
        let text = std::fs::read_to_string(&path).ok();
        let _ = std::fs::remove_file(&path);
        serde_json::from_str(&text?).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_report_is_written_expect_it_read_back_once() {
        let cfg =
            std::env::temp_dir().join(format!("delta-rt-report-test-{}.toml", std::process::id()));
        let r = ChildReport {
            role: "plant".into(),
            cycles: 7,
            loop_allocations: Some(0),
            published: Some(5),
            stages: BTreeMap::new(),
            recorder: None,
        };
        r.write(&cfg, Role::Plant).unwrap();
        assert_eq!(ChildReport::take(&cfg, Role::Plant), Some(r));
        assert_eq!(ChildReport::take(&cfg, Role::Plant), None);
    }
}
