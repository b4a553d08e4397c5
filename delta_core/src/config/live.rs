//! `[live]`: the live view (`supervisor run --live`).

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// The live view (`supervisor run --live`): what the recorder serves over the Foxglove
/// WebSocket protocol while the run goes on. Rates are per topic, in Hz of the control loop's
/// cycles: a topic at `r` Hz publishes the samples whose `seq` is a multiple of
/// [`LiveConfig::decimation`] `= max(1, round(loop rate / r))` (deterministic: the same
/// samples in every run; at the default 1 kHz loop, 30 Hz is every 33rd cycle, 30.3 Hz).
/// The loop rate itself is full rate. Events, `/delta/log` and `/delta/recorder` are never
/// decimated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveConfig {
    /// `/tf` and `/delta/scene` (the 3D view), Hz.
    pub scene_hz: f64,
    /// `/delta/sensor`, Hz.
    pub sensor_hz: f64,
    /// `/delta/torque_cmd`, Hz.
    pub torque_cmd_hz: f64,
    /// `/delta/torque`, Hz.
    pub torque_hz: f64,
    /// `/delta/controller_state`, Hz.
    pub controller_state_hz: f64,
    /// `/delta/supervisor_state`, Hz.
    pub supervisor_state_hz: f64,
    /// Samples the recorder's loop may hand to the live view's thread ahead of it (a bounded
    /// queue; when it is full the sample is dropped for the live view, counted, and the log
    /// is unaffected).
    pub queue_samples: u64,
    /// Messages queued per connected client (a bounded queue; a client that reads too slowly
    /// loses messages, counted, and nobody else waits for it).
    pub client_queue_messages: u64,
}

impl LiveConfig {
    /// The seq decimation of a topic at `rate_hz` with control period `period_ns`:
    /// `max(1, round((1e9 / period_ns) / rate_hz))`.
    pub fn decimation(rate_hz: f64, period_ns: u64) -> u64 {
        let loop_hz = 1e9 / period_ns as f64;
        ((loop_hz / rate_hz).round() as u64).max(1)
    }

    /// The rates of the five cyclic topics and the scene, by key name (for validation).
    fn rates(&self) -> [(&'static str, f64); 6] {
        [
            ("live.scene_hz", self.scene_hz),
            ("live.sensor_hz", self.sensor_hz),
            ("live.torque_cmd_hz", self.torque_cmd_hz),
            ("live.torque_hz", self.torque_hz),
            ("live.controller_state_hz", self.controller_state_hz),
            ("live.supervisor_state_hz", self.supervisor_state_hz),
        ]
    }
}

impl Default for LiveConfig {
    /// The 3D view at about 30 Hz (a screen's rate), the 1 kHz topics at 100 Hz: plots stay
    /// smooth and a browser keeps up (full rate is allowed: set 1000).
    fn default() -> Self {
        Self {
            scene_hz: 30.0,
            sensor_hz: 100.0,
            torque_cmd_hz: 100.0,
            torque_hz: 100.0,
            controller_state_hz: 100.0,
            supervisor_state_hz: 100.0,
            queue_samples: 4096,
            client_queue_messages: 1024,
        }
    }
}

impl LiveConfig {
    /// Checks `[live]` with the control period `period_ns` (`run.period_ns`: no rate above the
    /// loop's); the message names the key.
    pub(super) fn validate(&self, period_ns: u64) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let loop_hz = 1e9 / period_ns as f64;
        for (name, rate_hz) in self.rates() {
            if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= loop_hz) {
                return bad(format!(
                    "{name} must be a rate in Hz above 0 and at most the loop's {loop_hz} Hz \
                     (full rate), got {rate_hz}"
                ));
            }
        }
        if !(1..=1_000_000).contains(&self.queue_samples) {
            return bad("live.queue_samples must be 1 to 1000000".into());
        }
        if !(1..=1_000_000).contains(&self.client_queue_messages) {
            return bad("live.client_queue_messages must be 1 to 1000000".into());
        }
        Ok(())
    }
}
