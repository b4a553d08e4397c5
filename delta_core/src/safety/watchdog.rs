//! The plant's watchdog, the last line of defence, one of the safety decisions: the rule is
//! here, with the others; the plant process runs it (`plant_sim::cycle`) on its own clock,
//! whether or not the supervisor is alive.

/// The plant's watchdog, on the plant's own clock: no fresh gated torque *arrived* for
/// `plant.watchdog_periods` periods turns the torque off (latched for the rest of the run).
///
/// It is fed at the arrival of each fresh torque of the gate, with the plant's clock
/// (monotonic in realtime, virtual `k period` in lockstep), never with a time stamp of the
/// sender: a peer's stamp (`u64::MAX`, a clock running ahead) cannot hold it off. It is
/// checked at the end of every period, the periods a stalled loop lost included
/// (`plant_sim::cycle::Cycle::end_period`), and before every feed (an arrival that ends a gap
/// longer than the limit does not hide it). The trip is recorded in the period in which the
/// limit passed: with the last arrival in period `M` (`t_M <= t_arrival < t_{M+1}`), period
/// `M + watchdog_periods`, exactly. The torque is off from that instant, or, when the plant
/// was itself stalled past it and finds out on waking, from the end of the period it was in
/// (the simulation integrates period by period; a drive simply held the torque meanwhile). A
/// plant that itself stalled for longer than the limit trips too: during the stall it held a
/// torque nobody had checked, whatever the gate was doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdog {
    limit_ns: u64,
    last_fed_ns: u64,
    tripped: bool,
}

impl Watchdog {
    /// Trips when no torque arrived for `limit_ns`, counted from `start_ns` until the first.
    pub fn new(limit_ns: u64, start_ns: u64) -> Self {
        Self {
            limit_ns: limit_ns.max(1),
            last_fed_ns: start_ns,
            tripped: false,
        }
    }

    /// A fresh gated torque arrived at `t_arrival_ns` (the plant's own clock).
    pub fn fed(&mut self, t_arrival_ns: u64) {
        if !self.tripped {
            self.last_fed_ns = t_arrival_ns;
        }
    }

    /// The first instant past the limit, ns: more than the limit after the last arrival.
    pub fn trip_ns(&self) -> u64 {
        self.last_fed_ns
            .saturating_add(self.limit_ns)
            .saturating_add(1)
    }

    /// Evaluates the period that ends at `t_end_ns`: `Some(t_trip_ns)` when the watchdog trips
    /// now (the limit passed at `t_trip_ns <= t_end_ns`), `None` when it does not or had already.
    pub fn check(&mut self, t_end_ns: u64) -> Option<u64> {
        if self.tripped || t_end_ns < self.trip_ns() {
            return None;
        }
        self.tripped = true;
        Some(self.trip_ns())
    }

    /// True once tripped.
    pub fn tripped(&self) -> bool {
        self.tripped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;

    #[test]
    fn when_torques_stop_for_the_limit_expect_trip_at_the_first_period_end_past_it_latched() {
        let mut sut = Watchdog::new(3 * P, 0);
        sut.fed(P);
        assert_eq!(sut.check(2 * P), None);
        assert_eq!(sut.check(4 * P), None, "exactly the limit is not beyond it");
        assert_eq!(
            sut.check(5 * P),
            Some(4 * P + 1),
            "off at the instant the limit passed"
        );
        sut.fed(5 * P);
        assert!(sut.tripped(), "latched");
        assert_eq!(sut.check(6 * P), None, "reported once");
    }

    #[test]
    fn when_the_last_arrival_is_in_period_m_expect_the_trip_in_period_m_plus_the_limit() {
        // Checked at the end of every period k (t_{k+1}); the arrival anywhere in period M.
        for offset_ns in [0, 1, P / 2, P - 1] {
            let (m, w) = (7u64, 30u64);
            let mut sut = Watchdog::new(w * P, 0);
            sut.fed(m * P + offset_ns);
            let trip = (m..m + 2 * w).find(|k| sut.check((k + 1) * P).is_some());
            assert_eq!(trip, Some(m + w), "offset {offset_ns}");
        }
    }

    #[test]
    fn when_no_torque_ever_arrives_expect_trip_after_the_limit_from_start() {
        let mut sut = Watchdog::new(3 * P, 100 * P);
        assert_eq!(sut.check(103 * P), None);
        assert_eq!(sut.check(104 * P), Some(103 * P + 1));
    }
}
