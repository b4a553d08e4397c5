//! `[recorder]`: logging.

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// The recorder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// MCAP chunk size, bytes.
    pub chunk_size_bytes: u64,
    /// The file is flushed (the open chunk closed) at least this often, ms.
    pub flush_interval_ms: u64,
    /// Subscriber buffer per topic, samples.
    pub buffer_samples: u64,
    /// Publish `/tf` and `/delta/scene` every this many cycles (1 = every cycle).
    pub scene_decimation: u32,
    /// A recorder death latches `recorder-dead` and stops the robot (safe stop). When false
    /// (the default) the run goes on without a log: the control loop never depends on the
    /// recorder; the run still ends with exit code 1 and `recorder-failed` in its summary, and
    /// `recorder recover` restores the log up to the death. A recording that cannot go on (a
    /// full disk, any write error, the disk budget reached with `on_budget = "stop"`) ends the
    /// recorder the same way, its last file closed valid: so this key also chooses whether
    /// the run goes on or stops safely then.
    pub required: bool,
    /// Split the log into files of at most this much robot time, s (0: never by time). Not
    /// set: [`AUTO_SPLIT_S`] for a run of [`AUTO_SPLIT_FROM_S`] or longer (`run.duration_s`),
    /// no split for a shorter one ([`RecorderConfig::file_duration_s`]).
    pub max_file_duration_s: Option<f64>,
    /// Split the log into files of at most this size, MB of 10^6 bytes (0: never by size).
    pub max_file_size_mb: u64,
    /// The most a run's log may take on disk, MB (0: no budget): its files, its manifest and
    /// the space the recorder holds in reserve to close a file on a full disk.
    pub max_total_size_mb: u64,
    /// What happens at `max_total_size_mb`: the recording stops, or the oldest files are
    /// deleted (a ring, for soak and night runs).
    pub on_budget: BudgetAction,
}

/// What the recorder does when a run's log reaches `recorder.max_total_size_mb`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BudgetAction {
    /// The current file is closed and the recording stops (the run goes on or stops as
    /// `recorder.required` says). The default: nothing already recorded is ever deleted, and
    /// the stop is loud (the run's exit status and summary say the log is incomplete).
    #[default]
    Stop,
    /// The oldest files are deleted, so that the newest stay within the budget.
    DeleteOldest,
}

impl BudgetAction {
    /// The name in the configuration.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Stop => "stop",
            Self::DeleteOldest => "delete-oldest",
        }
    }
}

/// A run at least this long (`run.duration_s`, s) is split by default ([`AUTO_SPLIT_S`]).
pub const AUTO_SPLIT_FROM_S: f64 = 3600.0;

/// The default file length of a long run, s: 10 minutes, about 400 MB at 1 kHz, a file that
/// Foxglove opens in about a minute on a modest PC and a `recorder report` reads in seconds;
/// the writer's chunk index it keeps until the file closes stays near 2 MiB.
pub const AUTO_SPLIT_S: f64 = 600.0;

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            chunk_size_bytes: 256 * 1024,
            flush_interval_ms: 500,
            buffer_samples: 2048,
            scene_decimation: 10,
            required: false,
            max_file_duration_s: None,
            max_file_size_mb: 0,
            max_total_size_mb: 0,
            on_budget: BudgetAction::Stop,
        }
    }
}

impl RecorderConfig {
    /// Checks `[recorder]`; the message names the key.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: &str| Err(ConfigError::Invalid(m.into()));
        if self.chunk_size_bytes < 1024 {
            return bad("recorder.chunk_size_bytes must be at least 1024");
        }
        if self.flush_interval_ms == 0 || self.flush_interval_ms > 1000 {
            return bad("recorder.flush_interval_ms must be 1 to 1000");
        }
        if self.buffer_samples == 0 {
            return bad("recorder.buffer_samples must be at least 1");
        }
        if self.scene_decimation == 0 {
            return bad("recorder.scene_decimation must be at least 1");
        }
        if let Some(d) = self.max_file_duration_s
            && !(d.is_finite() && d >= 0.0)
        {
            return bad("recorder.max_file_duration_s must be 0 (no split) or more seconds");
        }
        if self.max_file_size_mb > 0
            && self.max_file_size_mb * 1_000_000 < 4 * self.chunk_size_bytes
        {
            return bad(
                "recorder.max_file_size_mb must hold at least 4 chunks (recorder.chunk_size_bytes)",
            );
        }
        if self.max_total_size_mb > 0 && self.max_total_size_mb < 2 {
            return bad("recorder.max_total_size_mb must be 0 (no budget) or at least 2");
        }
        if self.on_budget == BudgetAction::DeleteOldest
            && self.max_file_size_mb > 0
            && self.max_total_size_mb > 0
            && self.max_total_size_mb < 2 * self.max_file_size_mb
        {
            return bad(
                "recorder.max_total_size_mb must be at least twice recorder.max_file_size_mb \
                 with on_budget = \"delete-oldest\" (the file being written is never deleted)",
            );
        }
        Ok(())
    }

    /// The file length of a run of `run_duration_s`, s (0: no split by time): the key, or the
    /// default for a run that long ([`AUTO_SPLIT_S`] from [`AUTO_SPLIT_FROM_S`] on).
    pub fn file_duration_s(&self, run_duration_s: f64) -> f64 {
        self.max_file_duration_s
            .unwrap_or(if run_duration_s >= AUTO_SPLIT_FROM_S {
                AUTO_SPLIT_S
            } else {
                0.0
            })
    }

    /// The most bytes of one file (0: no split by size). With a ring budget
    /// (`on_budget = "delete-oldest"`) a file holds at most half the budget, so that an older
    /// one can always be deleted for it.
    pub fn file_size_bytes(&self) -> u64 {
        let own = self.max_file_size_mb * 1_000_000;
        let ring = match self.on_budget {
            BudgetAction::DeleteOldest if self.max_total_size_mb > 0 => {
                self.max_total_size_mb * 1_000_000 / 2
            }
            _ => 0,
        };
        match (own, ring) {
            (0, r) => r,
            (o, 0) => o,
            (o, r) => o.min(r),
        }
    }

    /// The run's log is split into files (a folder with a manifest) rather than one file.
    pub fn splits(&self, run_duration_s: f64) -> bool {
        self.file_duration_s(run_duration_s) > 0.0 || self.file_size_bytes() > 0
    }

    /// The budget, bytes (0: none).
    pub fn total_size_bytes(&self) -> u64 {
        self.max_total_size_mb * 1_000_000
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_duration_is_not_set_expect_a_split_only_for_runs_of_an_hour_or_more() {
        let sut = RecorderConfig::default();
        assert_eq!(sut.file_duration_s(10.0), 0.0);
        assert!(!sut.splits(3599.0));
        assert_eq!(sut.file_duration_s(3600.0), AUTO_SPLIT_S);
        let never = RecorderConfig {
            max_file_duration_s: Some(0.0),
            ..RecorderConfig::default()
        };
        assert!(!never.splits(8.0 * 3600.0));
    }

    #[test]
    fn when_a_ring_budget_is_set_expect_files_of_half_the_budget_at_most() {
        let sut = RecorderConfig {
            max_total_size_mb: 100,
            on_budget: BudgetAction::DeleteOldest,
            ..RecorderConfig::default()
        };
        assert_eq!(sut.file_size_bytes(), 50_000_000);
        assert!(sut.splits(1.0));
        let stop = RecorderConfig {
            max_total_size_mb: 100,
            ..RecorderConfig::default()
        };
        assert!(!stop.splits(1.0));
    }

    #[test]
    fn when_a_ring_budget_is_below_two_files_expect_it_refused_naming_the_keys() {
        let sut = RecorderConfig {
            max_file_size_mb: 10,
            max_total_size_mb: 15,
            on_budget: BudgetAction::DeleteOldest,
            ..RecorderConfig::default()
        };
        let e = sut.validate().unwrap_err().to_string();
        assert!(
            e.contains("max_total_size_mb") && e.contains("max_file_size_mb"),
            "{e}"
        );
        let neg = RecorderConfig {
            max_file_duration_s: Some(-1.0),
            ..RecorderConfig::default()
        };
        assert!(neg.validate().is_err());
    }
}
