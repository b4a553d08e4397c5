//! Latency histograms of the report: what percentiles of a log of any length need, in bounded
//! memory (exact percentiles would need every value).

use hdrhistogram::Histogram;
use serde::Serialize;

/// Highest value a histogram tracks, ns (10 s, as the stack's own stage histograms); larger
/// values are saturated to it (the maximum stays exact).
const MAX_TRACKED_NS: u64 = 10_000_000_000;

/// Percentiles of one timing quantity, us.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Number of samples.
    pub samples: u64,
    /// Median, us.
    pub p50: f64,
    /// 99th percentile, us.
    pub p99: f64,
    /// 99.9th percentile, us.
    pub p999: f64,
    /// Largest, us (exact).
    pub max: f64,
}

/// A histogram of durations, ns: HDR with 3 significant digits (a percentile is the upper
/// end of its bucket: at most 0.1 % above the value, never below it; the stack's summary
/// reports its timing the same way), and the exact largest value. Negative durations (a clock
/// step between two processes' stamps) count as 0.
#[derive(Debug, Clone)]
pub struct Hist {
    h: Option<Histogram<u64>>,
    max_ns: u64,
}

impl Default for Hist {
    fn default() -> Self {
        Self {
            h: Histogram::<u64>::new_with_bounds(1, MAX_TRACKED_NS, 3).ok(),
            max_ns: 0,
        }
    }
}

impl Hist {
    /// Records one duration, ns.
    pub fn record_ns(&mut self, v_ns: i64) {
        let v = u64::try_from(v_ns).unwrap_or(0);
        self.max_ns = self.max_ns.max(v);
        if let Some(h) = self.h.as_mut() {
            h.saturating_record(v.min(MAX_TRACKED_NS));
        }
    }

    /// Values recorded.
    pub fn len(&self) -> u64 {
        self.h.as_ref().map_or(0, Histogram::len)
    }

    /// Nothing recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The percentiles in us (`None` without values).
    pub fn percentiles(&self) -> Option<Percentiles> {
        let h = self.h.as_ref().filter(|h| !h.is_empty())?;
        let us = |v: u64| v.min(self.max_ns) as f64 / 1000.0;
        Some(Percentiles {
            samples: h.len(),
            p50: us(h.value_at_quantile(0.50)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: self.max_ns as f64 / 1000.0,
        })
    }

    /// The recorded values as `(value ns, count)`, one per bucket (for the plots).
    pub fn buckets(&self) -> Vec<(u64, u64)> {
        self.h.as_ref().map_or_else(Vec::new, |h| {
            h.iter_recorded()
                .map(|v| (v.value_iterated_to().min(self.max_ns), v.count_at_value()))
                .collect()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_percentiles_of_1_to_1000_us_expect_nearest_rank_within_the_resolution() {
        let mut sut = Hist::default();
        for x in 1..=1000i64 {
            sut.record_ns(x * 1000);
        }
        let p = sut.percentiles().unwrap();
        for (got, want) in [(p.p50, 500.0), (p.p99, 990.0), (p.p999, 999.0)] {
            assert!(got >= want && got <= want * 1.001, "{got} vs {want}");
        }
        assert_eq!((p.max, p.samples), (1000.0, 1000));
        assert!(Hist::default().percentiles().is_none());
    }

    #[test]
    fn when_a_duration_is_negative_or_huge_expect_it_counted_at_the_ends() {
        let mut sut = Hist::default();
        sut.record_ns(-5);
        sut.record_ns(20_000_000_000);
        let p = sut.percentiles().unwrap();
        assert_eq!(p.samples, 2);
        assert_eq!(p.max, 20_000_000.0);
    }
}
