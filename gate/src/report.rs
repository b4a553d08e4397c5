//! What the gate reports: the latched fault, the latency histograms, the seq gaps, what the
//! plant last applied. The run's summary (`supervisor::summary`) shows them; the gate fills
//! them without allocating in its loop (the fault's record is made at the end of the run).

use delta_rt::timing::StageHist;
use serde::Serialize;

/// A latency histogram in ns: the stack's one preallocated stage histogram
/// ([`delta_rt::timing::StageHist`]), viewed as the summary's `{p50, p99, p999, max}`.
#[derive(Debug, Clone)]
pub struct LatencyHist {
    hist: StageHist,
}

impl LatencyHist {
    /// 1 ns .. 10 s, 3 significant digits, allocated once here.
    pub fn new() -> Self {
        Self {
            // No "over the period" count is reported from this view.
            hist: StageHist::new(u64::MAX),
        }
    }

    /// Records one value (saturating; no allocation).
    pub fn record_ns(&mut self, v_ns: u64) {
        self.hist.record_ns(v_ns);
    }

    /// Number of values recorded.
    pub fn len(&self) -> u64 {
        self.hist.len()
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.hist.is_empty()
    }

    /// Percentiles in microseconds (`None` when empty).
    pub fn percentiles_us(&self) -> Option<Percentiles> {
        self.hist.stats().map(|s| Percentiles {
            p50: s.p50_us,
            p99: s.p99_us,
            p999: s.p999_us,
            max: s.max_us,
            samples: s.samples,
        })
    }
}

impl Default for LatencyHist {
    fn default() -> Self {
        Self::new()
    }
}

/// Latency percentiles, us.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median, us.
    pub p50: f64,
    /// 99th percentile, us.
    pub p99: f64,
    /// 99.9th percentile, us.
    pub p999: f64,
    /// Maximum, us.
    pub max: f64,
    /// Values recorded.
    pub samples: u64,
}

/// A latched fault, as reported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultRecord {
    /// Wire code.
    pub code: u32,
    /// Name.
    pub reason: String,
    /// Cycle it was latched in.
    pub cycle: u64,
    /// Cycle in which the supervisor detected it: realtime, the wall-clock cycle
    /// `(t_detect - T0) / period` (minus `cycle`: the reaction delay in cycles); lockstep, the
    /// same as `cycle`.
    pub detected_cycle: u64,
    /// Details.
    pub message: String,
    /// A process's death or failure: its exit status (`null` otherwise, or when it was
    /// ended by a signal).
    pub exit_code: Option<i32>,
    /// A process's death or failure: the signal that ended it (`null` otherwise).
    pub signal: Option<i32>,
}

/// Samples lost on the way, per receiver (seq gaps), counted by the supervisor.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Drops {
    /// `torque_cmd` samples missing at the gate.
    pub torque_cmd: u64,
    /// `controller_state` samples missing at the supervisor.
    pub controller_state: u64,
    /// `sensor` samples missing at the supervisor.
    pub sensor: u64,
}

/// What the plant last reported applying: the torque in effect at its last sample, read from
/// the plant (not the gate's own bookkeeping).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlantApplied {
    /// The sample's cycle.
    pub seq: u64,
    /// Torque in effect, N m.
    pub tau_nm: [f64; 3],
    /// Its mode: `normal`, `safe-stop` or `off`.
    pub mode: &'static str,
    /// The gate message it came from (`None`: none yet).
    pub gate_seq: Option<u64>,
    /// The plant's watchdog had turned the torque off.
    pub watchdog_tripped: bool,
    /// Torques the plant refused (not from the gate), total.
    pub refused_torques: u32,
}

impl PlantApplied {
    /// From the plant's sensor sample.
    pub fn of(s: &delta_ipc::SensorSample) -> Self {
        Self {
            seq: s.seq,
            tau_nm: s.tau_applied_nm,
            mode: match delta_ipc::TorqueMode::from_code(s.tau_applied_mode) {
                delta_ipc::TorqueMode::Normal => "normal",
                delta_ipc::TorqueMode::SafeStop => "safe-stop",
                delta_ipc::TorqueMode::Off => "off",
            },
            gate_seq: (s.tau_applied_gate_seq != delta_ipc::NO_SEQ)
                .then_some(s.tau_applied_gate_seq),
            watchdog_tripped: s.flags & delta_ipc::SENSOR_FLAG_WATCHDOG != 0,
            refused_torques: s.refused_torques,
        }
    }
}
