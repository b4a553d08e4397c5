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
    /// `recorder recover` restores the log up to the death.
    pub required: bool,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            chunk_size_bytes: 256 * 1024,
            flush_interval_ms: 500,
            buffer_samples: 2048,
            scene_decimation: 10,
            required: false,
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
        Ok(())
    }
}
