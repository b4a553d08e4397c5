//! Per-cycle timing of the stack: preallocated HDR histograms of the stages of a cycle.
//!
//! A [`StageHist`] is allocated once (1 ns .. 10 s, 3 significant digits) and recording into
//! it never allocates; it also counts the cycles over 100 us, over 500 us and over the period.
//! [`StageStats`] is what is reported (us): min / p50 / p99 / p99.9 / p99.99 / max.
//!
//! Stage names (keys of every report, see docs/BENCHMARKS.md):
//! - `wake_latency`: controller wake-up minus its planned wake-up time (realtime only).
//! - `compute`: time in the control law (`ControllerState::compute_ns`).
//! - `hop_sensor_controller`: sensor published (plant) -> received (controller).
//! - `hop_controller_supervisor`: `torque_cmd` published -> received at the gate.
//! - `hop_supervisor_plant`: gated torque published -> received (plant).
//! - `sample_to_applied`: sensor sampling instant -> gated torque applied by the plant
//!   (lockstep: sensor published -> applied, since the sampling time is virtual).
//! - `deadline_slack`: deadline minus the command's arrival at the gate (realtime; a late
//!   command records 0 and is counted late in the run summary).

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Highest value a stage histogram tracks, ns (10 s); larger values are saturated to it.
pub const MAX_TRACKED_NS: u64 = 10_000_000_000;

/// A preallocated latency histogram of one stage, ns, with threshold counters.
#[derive(Debug, Clone)]
pub struct StageHist {
    hist: Option<Histogram<u64>>,
    period_ns: u64,
    over_100us: u64,
    over_500us: u64,
    over_period: u64,
}

impl StageHist {
    /// Allocates the histogram (start-up only); `period_ns` is the "over the period" limit.
    pub fn new(period_ns: u64) -> Self {
        Self {
            hist: Histogram::<u64>::new_with_bounds(1, MAX_TRACKED_NS, 3).ok(),
            period_ns,
            over_100us: 0,
            over_500us: 0,
            over_period: 0,
        }
    }

    /// Records one value, ns (saturating; never allocates).
    pub fn record_ns(&mut self, v_ns: u64) {
        if v_ns > 100_000 {
            self.over_100us += 1;
        }
        if v_ns > 500_000 {
            self.over_500us += 1;
        }
        if v_ns > self.period_ns {
            self.over_period += 1;
        }
        if let Some(h) = self.hist.as_mut() {
            h.saturating_record(v_ns.clamp(1, MAX_TRACKED_NS));
        }
    }

    /// Values recorded.
    pub fn len(&self) -> u64 {
        self.hist.as_ref().map_or(0, |h| h.len())
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The statistics in us (`None` when empty).
    pub fn stats(&self) -> Option<StageStats> {
        let h = self.hist.as_ref()?;
        if h.is_empty() {
            return None;
        }
        let us = |v: u64| v as f64 / 1000.0;
        Some(StageStats {
            min_us: us(h.min()),
            p50_us: us(h.value_at_quantile(0.5)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            p9999_us: us(h.value_at_quantile(0.9999)),
            max_us: us(h.max()),
            samples: h.len(),
            over_100us: self.over_100us,
            over_500us: self.over_500us,
            over_period: self.over_period,
        })
    }
}

impl Default for StageHist {
    /// A histogram with a 1 ms period.
    fn default() -> Self {
        Self::new(1_000_000)
    }
}

/// Statistics of one stage, us (histogram resolution: 3 significant digits).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StageStats {
    /// Minimum, us.
    pub min_us: f64,
    /// Median, us.
    pub p50_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// 99.9th percentile, us.
    pub p999_us: f64,
    /// 99.99th percentile, us.
    pub p9999_us: f64,
    /// Maximum, us.
    pub max_us: f64,
    /// Values recorded.
    pub samples: u64,
    /// Values over 100 us.
    pub over_100us: u64,
    /// Values over 500 us.
    pub over_500us: u64,
    /// Values over the period.
    pub over_period: u64,
}

impl StageStats {
    /// One text line: `min .. max us` and the threshold counts.
    pub fn line(&self) -> String {
        format!(
            "min {:.1}  p50 {:.1}  p99 {:.1}  p99.9 {:.1}  p99.99 {:.1}  max {:.1} us  (n {}, >100us {}, >500us {}, >period {})",
            self.min_us,
            self.p50_us,
            self.p99_us,
            self.p999_us,
            self.p9999_us,
            self.max_us,
            self.samples,
            self.over_100us,
            self.over_500us,
            self.over_period
        )
    }
}

/// The plant's own timing: what only the plant can see (the arrival of gated torques).
#[derive(Debug, Clone, Default)]
pub struct PlantTiming {
    /// Gated torque published (supervisor) -> received (plant).
    pub hop_supervisor_plant: StageHist,
    /// Sensor sampling instant -> gated torque applied.
    pub sample_to_applied: StageHist,
}

impl PlantTiming {
    /// Preallocated histograms for `period_ns`.
    pub fn new(period_ns: u64) -> Self {
        Self {
            hop_supervisor_plant: StageHist::new(period_ns),
            sample_to_applied: StageHist::new(period_ns),
        }
    }

    /// Records the arrival of a gated torque published at `t_gate_publish_ns`, received at
    /// `t_recv_ns`, answering a sample taken (realtime) or published (lockstep) at `t_ref_ns`.
    pub fn on_torque(&mut self, t_gate_publish_ns: u64, t_ref_ns: u64, t_recv_ns: u64) {
        self.hop_supervisor_plant
            .record_ns(t_recv_ns.saturating_sub(t_gate_publish_ns));
        self.sample_to_applied
            .record_ns(t_recv_ns.saturating_sub(t_ref_ns));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_values_cross_thresholds_expect_them_counted() {
        let mut sut = StageHist::new(1_000_000);
        for v in [50_000, 200_000, 600_000, 2_000_000] {
            sut.record_ns(v);
        }
        let s = sut.stats().unwrap();
        assert_eq!((s.over_100us, s.over_500us, s.over_period), (3, 2, 1));
        assert!((s.min_us - 50.0).abs() < 0.1, "{s:?}");
        assert_eq!(s.samples, 4);
    }

    #[test]
    fn when_nothing_recorded_expect_no_stats() {
        assert!(StageHist::new(1_000_000).stats().is_none());
    }

    #[test]
    fn when_clock_goes_backwards_expect_zero_not_wraparound() {
        let mut sut = PlantTiming::new(1_000_000);
        sut.on_torque(10, 10, 5);
        let s = sut.hop_supervisor_plant.stats().unwrap();
        assert!(s.max_us < 1.0, "{s:?}");
    }
}
