//! One period of the plant process, read -> update -> write (ros2_control's order), as both
//! loops ([`crate::realtime`], [`crate::lockstep`]) run it:
//!
//! - **read**: [`Cycle::read`] takes the hardware's sample at the sampling instant and
//!   publishes it on `sensor` ([`sensor_sample`] is the one place a `SensorSample` is built).
//! - **update**: [`Cycle::receive`] judges each sample from `torque` ([`Verdict`]): one that
//!   does not come from the gate's publisher is refused, a stale or repeated one is dropped, a
//!   fresh one becomes the torque to apply (clamped to the safety limit, zero once the torque
//!   is off) and feeds the watchdog at its arrival on the plant's clock.
//! - **write**: [`Hardware::write`] holds it from its arrival on; [`Cycle::end_period`]
//!   checks the watchdog and closes the period at the next sampling instant.
//!
//! What differs between the loops (when to wake, how long to wait for the torque, what the
//! plant's clock is, the skip-ahead after a stall) stays in their files. Nothing here
//! allocates, locks or logs.

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_ipc::{
    GATED_FLAG_FINAL, GatedTorque, NO_SEQ, PlantPorts, PublisherId, SENSOR_FLAG_FOREIGN_TORQUE,
    SENSOR_FLAG_HARDWARE_FAULT, SENSOR_FLAG_NO_TORQUE_YET, SENSOR_FLAG_TORQUE_NON_FINITE,
    SENSOR_FLAG_WATCHDOG, SensorSample, SeqTracker, TorqueMode,
};

use crate::hardware::{Hardware, Reading};
use delta_core::safety::watchdog::Watchdog;

use crate::{PlantReport, PlantSimError};

/// The torque a gated sample asks for (`Off` and unknown modes: zero), before the plant's own
/// checks ([`Cycle::receive`]).
pub fn torque_of(g: &GatedTorque) -> Vector3<f64> {
    match TorqueMode::from_code(g.mode) {
        TorqueMode::Normal | TorqueMode::SafeStop => Vector3::from(g.tau_nm),
        TorqueMode::Off => Vector3::zeros(),
    }
}

/// The gated torque in effect: which message of the gate it was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Applied {
    /// Its `seq` (the cycle it answers).
    pub seq: u64,
    /// Its `gate_seq` (the gate's message counter).
    pub gate_seq: u64,
    /// Its mode.
    pub mode: TorqueMode,
}

/// What the plant made of one sample received on `torque` ([`Cycle::receive`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Not from the gate's publisher: refused and counted; nothing of it is used (not its
    /// torque, its seq, its stamps, nor does it feed the watchdog).
    Refused,
    /// The gate's, but its `gate_seq` is not after the one in effect: dropped.
    Stale {
        /// Its `seq`.
        seq: u64,
    },
    /// The gate's and fresh: hold `tau_nm` from its arrival.
    Apply {
        /// Its `seq`.
        seq: u64,
        /// The torque to hold, N m: clamped to `safety.torque_limit_nm`, zero once the torque
        /// is off (watchdog, non-finite torque).
        tau_nm: Vector3<f64>,
    },
}

/// Sensor sample `k`, sampled at `t_sample_ns`, stamped as published now. `flags` are the
/// `SENSOR_FLAG_*` bits ([`Cycle::flags`]); `torque_gaps` and `refused_torques` are totals.
pub fn sensor_sample(
    k: u64,
    t_sample_ns: u64,
    r: &Reading,
    applied: Option<Applied>,
    flags: u32,
    torque_gaps: u64,
    refused_torques: u64,
) -> SensorSample {
    // What the hardware holds: zero once the torque is off (watchdog, non-finite torque),
    // whatever was received.
    let off = flags & (SENSOR_FLAG_WATCHDOG | SENSOR_FLAG_TORQUE_NON_FINITE) != 0;
    let mode = match applied {
        Some(a) if !off => a.mode,
        _ => TorqueMode::Off,
    };
    SensorSample {
        seq: k,
        t_sample_ns,
        t_publish_ns: delta_rt::clock::monotonic_ns(),
        q_rad: [r.q_rad[0], r.q_rad[1], r.q_rad[2]],
        tau_applied_nm: [
            r.tau_applied_nm[0],
            r.tau_applied_nm[1],
            r.tau_applied_nm[2],
        ],
        // On the wire NO_SEQ says "none" (with SENSOR_FLAG_NO_TORQUE_YET); inside, `None`.
        tau_applied_seq: applied.map_or(NO_SEQ, |a| a.seq),
        tau_applied_gate_seq: applied.map_or(NO_SEQ, |a| a.gate_seq),
        flags,
        torque_gaps: saturating_u32(torque_gaps),
        tau_applied_mode: mode as u32,
        refused_torques: saturating_u32(refused_torques),
        published: 0, // set by the port (`Outgoing::send`)
    }
}

/// `v` as `u32`, `u32::MAX` beyond.
fn saturating_u32(v: u64) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

/// What both loops keep from one period to the next.
#[derive(Debug)]
pub struct Cycle {
    /// The gated torque in effect (`None`: none yet).
    pub applied: Option<Applied>,
    /// Seq gaps of the gate's torques (foreign samples are not counted in it).
    pub tracker: SeqTracker,
    /// What the run did.
    pub report: PlantReport,
    /// The only publisher whose torques are applied: the gate's (`crate::connect`).
    gate: PublisherId,
    /// `safety.torque_limit_nm`: the plant clamps every torque to it itself, N m.
    limit_nm: f64,
    /// `run.period_ns`.
    period_ns: u64,
    /// Start of period 0 on the plant's clock (T0 in realtime, 0 in lockstep), ns.
    t_start_ns: u64,
    /// No fresh gated torque for `plant.watchdog_periods`: torque off.
    watchdog: Watchdog,
    /// A non-finite gated torque arrived: torque off for the rest of the run.
    non_finite: bool,
    /// The gate's last message of a complete run was applied: the loop publishes one more
    /// sample (its acknowledgement) and ends.
    final_applied: bool,
    /// The task's first cycle, as the gate forwarded it, once it is known (for
    /// [`Hardware::task_started`]); whether the hardware was told.
    task_start: Option<(u64, bool)>,
}

impl Cycle {
    /// Before the first period of a run of `cfg` that starts at `t_start_ns` on the plant's
    /// clock (realtime: T0; lockstep: 0) and trusts the torques of `gate` only.
    pub fn new(cfg: &StackConfig, gate: PublisherId, t_start_ns: u64) -> Self {
        let period_ns = cfg.run.period_ns;
        let report = PlantReport {
            timing: delta_rt::timing::PlantTiming::new(period_ns),
            watchdog_periods: cfg.plant.watchdog_periods,
            ..PlantReport::default()
        };
        Self {
            applied: None,
            tracker: SeqTracker::expecting(0),
            report,
            gate,
            limit_nm: cfg.safety.torque_limit_nm,
            period_ns,
            t_start_ns,
            watchdog: Watchdog::new(cfg.plant.watchdog_ns(period_ns), t_start_ns),
            non_finite: false,
            final_applied: false,
            task_start: None,
        }
    }

    /// The gate's last message of a complete run is in effect: once the sample after it is
    /// published (the acknowledgement), the loop ends.
    pub fn final_applied(&self) -> bool {
        self.final_applied
    }

    /// The period of the plant's clock that `t_ns` falls in.
    fn period_of(&self, t_ns: u64) -> u64 {
        t_ns.saturating_sub(self.t_start_ns) / self.period_ns
    }

    /// The first period whose end (the next sampling instant) is at or after `t_ns`: the
    /// period in which an instant "passes" when it is checked at the ends of the periods.
    fn period_ending_at_or_after(&self, t_ns: u64) -> u64 {
        t_ns.saturating_sub(self.t_start_ns)
            .div_ceil(self.period_ns)
            .saturating_sub(1)
    }

    /// Evaluates the watchdog at `now_ns` (the plant's clock): on a trip, records the period
    /// in which the limit passed and returns the instant it did.
    fn watchdog_check(&mut self, now_ns: u64) -> Option<u64> {
        let t_trip_ns = self.watchdog.check(now_ns)?;
        self.report.watchdog_tripped_at = Some(self.period_ending_at_or_after(t_trip_ns));
        Some(t_trip_ns)
    }

    /// True once the torque is off for good (watchdog tripped or a non-finite torque).
    pub fn torque_off_latched(&self) -> bool {
        self.watchdog.tripped() || self.non_finite
    }

    /// The `SENSOR_FLAG_*` bits of the next sample (`hardware_fault`: the hardware's own).
    pub fn flags(&self, hardware_fault: bool) -> u32 {
        let mut flags = 0;
        if self.watchdog.tripped() {
            flags |= SENSOR_FLAG_WATCHDOG;
        }
        if self.applied.is_none() {
            flags |= SENSOR_FLAG_NO_TORQUE_YET;
        }
        if hardware_fault {
            flags |= SENSOR_FLAG_HARDWARE_FAULT;
        }
        if self.non_finite {
            flags |= SENSOR_FLAG_TORQUE_NON_FINITE;
        }
        if self.report.torques_refused > 0 {
            flags |= SENSOR_FLAG_FOREIGN_TORQUE;
        }
        flags
    }

    /// read: the hardware's sample `k` at `t_sample_ns`, published (and notified) unless
    /// `publish_it` is false (fault injection). Returns the sample's publication time. For the
    /// lockstep loop, which needs every sample: a period without a reading is an error.
    pub fn read<H: Hardware>(
        &mut self,
        hw: &mut H,
        ports: &PlantPorts,
        k: u64,
        t_sample_ns: u64,
        publish_it: bool,
    ) -> Result<u64, PlantSimError>
    where
        PlantSimError: From<H::Error>,
    {
        let reading = hw
            .read(t_sample_ns)?
            .ok_or(PlantSimError::NoReading { cycle: k })?;
        self.publish_reading(hw, ports, k, t_sample_ns, &reading, publish_it)
    }

    /// A period without a reading ([`Hardware::read`] gave none): a missed cycle, counted; no
    /// sample is published for it.
    pub fn reading_missing(&mut self) {
        self.report.readings_missing += 1;
    }

    /// The second half of [`Cycle::read`]: `reading`, just read from `hw`, published as
    /// sample `k` at `t_sample_ns`.
    pub fn publish_reading<H: Hardware>(
        &mut self,
        hw: &H,
        ports: &PlantPorts,
        k: u64,
        t_sample_ns: u64,
        reading: &Reading,
        publish_it: bool,
    ) -> Result<u64, PlantSimError> {
        // The status after this read: a fault seen in this sample's frame flags this sample,
        // not the next one.
        let flags = self.flags(hw.status().fault_code != 0);
        let sample = sensor_sample(
            k,
            t_sample_ns,
            reading,
            self.applied,
            flags,
            self.tracker.dropped,
            self.report.torques_refused,
        );
        if publish_it {
            ports.sensor.send(Some(&ports.sensor_ready.port), sample)?;
            self.report.sensor_published += 1;
        }
        Ok(sample.t_publish_ns)
    }

    /// update: the sample `g` received from `origin`, at `t_recv_ns` (monotonic, for the
    /// timing statistics) and `t_plant_ns` (the plant's clock: the monotonic arrival in
    /// realtime, the period's start in lockstep), for a sample taken (realtime) or published
    /// (lockstep) at `t_ref_ns`.
    ///
    /// - Not from the gate's publisher: [`Verdict::Refused`], counted
    ///   (`SensorSample::refused_torques`, `SENSOR_FLAG_FOREIGN_TORQUE` from then on).
    /// - Its `gate_seq` not after the one in effect: [`Verdict::Stale`] (the gate's own counter
    ///   orders its messages, so a torque-off answering an old sample is still applied).
    /// - Otherwise it is in effect from now on, counted and acknowledged, and feeds the
    ///   watchdog at `t_plant_ns`: [`Verdict::Apply`] with its torque clamped to
    ///   `safety.torque_limit_nm`; a non-finite torque turns the torque off for the rest of
    ///   the run (`SENSOR_FLAG_TORQUE_NON_FINITE`), as the watchdog does once tripped.
    pub fn receive(
        &mut self,
        origin: PublisherId,
        g: &GatedTorque,
        t_ref_ns: u64,
        t_recv_ns: u64,
        t_plant_ns: u64,
    ) -> Verdict {
        if origin != self.gate {
            self.report.torques_refused += 1;
            return Verdict::Refused;
        }
        self.tracker.observe(g.seq);
        if self.applied.is_some_and(|a| g.gate_seq <= a.gate_seq) {
            return Verdict::Stale { seq: g.seq };
        }
        self.report
            .timing
            .on_torque(g.t_gate_publish_ns, t_ref_ns, t_recv_ns);
        self.applied = Some(Applied {
            seq: g.seq,
            gate_seq: g.gate_seq,
            mode: TorqueMode::from_code(g.mode),
        });
        self.report.torques_applied += 1;
        self.final_applied |= g.flags & GATED_FLAG_FINAL != 0;
        if self.task_start.is_none() && g.task_start_seq != NO_SEQ {
            self.task_start = Some((g.task_start_seq, false));
        }
        // The watchdog first: an arrival that ends a gap longer than the limit (the plant
        // itself stalled, or the gate was silent) does not hide the gap, it trips.
        self.watchdog_check(t_plant_ns);
        if !self.watchdog.tripped() {
            self.report.last_gate_torque_cycle = Some(self.period_of(t_plant_ns));
            self.watchdog.fed(t_plant_ns);
        }
        let wanted_nm = torque_of(g);
        if !self.non_finite && wanted_nm.iter().any(|v| !v.is_finite()) {
            self.non_finite = true;
            self.report.non_finite_at = Some(self.period_of(t_plant_ns));
        }
        let tau_nm = if self.torque_off_latched() {
            Vector3::zeros()
        } else {
            let clamped_nm = delta_core::safety::limiter::plant_clamp_nm(wanted_nm, self.limit_nm);
            if clamped_nm != wanted_nm {
                self.report.torques_clamped += 1;
            }
            clamped_nm
        };
        Verdict::Apply { seq: g.seq, tau_nm }
    }

    /// Closes the period that ends at `t_end_ns` (the next sampling instant): the watchdog
    /// first (if the limit passed within the period, the torque is off from that instant and
    /// the trip is recorded in this period), then the hardware ends the period and it is
    /// counted. Called for every period, those a stalled loop lost included.
    pub fn end_period<H: Hardware>(&mut self, hw: &mut H, t_end_ns: u64) -> Result<(), H::Error> {
        if let Some((k_task, false)) = self.task_start {
            hw.task_started(k_task);
            self.task_start = Some((k_task, true));
        }
        if let Some(t_trip_ns) = self.watchdog_check(t_end_ns) {
            hw.torque_off(t_trip_ns)?;
        }
        hw.end_period(t_end_ns)?;
        if hw.status().saturated {
            self.report.saturated_cycles += 1;
        }
        self.report.cycles += 1;
        Ok(())
    }

    /// The report of the run, with the loop's allocation count.
    pub fn finish(mut self) -> PlantReport {
        self.report.loop_allocations = delta_rt::alloc_count::disarm_steady();
        self.report.torque_gaps = self.tracker.dropped;
        self.report
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SimHardware;
    use delta_ipc::{GateVerdictCode, SENSOR_FLAG_FOREIGN_TORQUE as FOREIGN};

    const GATE: PublisherId = PublisherId::from_raw(0x6a7e);
    const ROGUE: PublisherId = PublisherId::from_raw(0x0bad);
    const P: u64 = 1_000_000;

    fn torque(seq: u64, gate_seq: u64, tau_nm: [f64; 3]) -> GatedTorque {
        GatedTorque {
            seq,
            gate_seq,
            t_sample_ns: seq * P,
            tau_nm,
            mode: TorqueMode::Normal as u32,
            verdict: GateVerdictCode::Pass as u32,
            ..GatedTorque::default()
        }
    }

    /// A rogue's worst message: every counter and stamp at u64::MAX (the wire's NO_SEQ).
    fn rogue_max(tau_nm: [f64; 3]) -> GatedTorque {
        GatedTorque {
            seq: u64::MAX,
            gate_seq: u64::MAX,
            t_sample_ns: u64::MAX,
            t_cmd_publish_ns: u64::MAX,
            t_gate_recv_ns: u64::MAX,
            t_gate_publish_ns: u64::MAX,
            tau_nm,
            mode: TorqueMode::Normal as u32,
            verdict: GateVerdictCode::Pass as u32,
            run_phase: u32::MAX,
            flags: u32::MAX,
            task_start_seq: u64::MAX,
        }
    }

    fn sut() -> (Cycle, StackConfig) {
        let cfg = StackConfig::default();
        (Cycle::new(&cfg, GATE, 0), cfg)
    }

    #[test]
    fn when_a_torque_is_not_from_the_gates_publisher_expect_refused_counted_flagged_and_unused() {
        let (mut c, _) = sut();
        assert!(matches!(
            c.receive(GATE, &torque(0, 0, [1.0; 3]), 0, 0, 0),
            Verdict::Apply { .. }
        ));
        let before = (c.applied, c.tracker);
        // The rogue as the next message of the gate, and with every counter at u64::MAX.
        for g in [torque(1, 1, [9.0; 3]), rogue_max([9.0; 3])] {
            assert_eq!(c.receive(ROGUE, &g, 0, P, P), Verdict::Refused);
        }
        assert_eq!((c.applied, c.tracker), before, "nothing of it is in effect");
        assert_eq!(c.report.torques_refused, 2);
        assert_eq!(c.report.torques_applied, 1);
        assert_ne!(c.flags(false) & FOREIGN, 0);
        // The gate's next message is still fresh: the rogue took none of its gate_seqs.
        assert_eq!(
            c.receive(GATE, &torque(1, 1, [2.0; 3]), 0, P, P),
            Verdict::Apply {
                seq: 1,
                tau_nm: Vector3::from([2.0; 3])
            }
        );
        assert_ne!(
            c.flags(false) & FOREIGN,
            0,
            "the flag stays for the rest of the run"
        );
    }

    #[test]
    fn when_a_rogue_sends_u64_max_stamps_expect_the_watchdog_still_trips_on_time() {
        let (mut c, cfg) = sut();
        let mut hw = SimHardware::new(&cfg).unwrap();
        let w = u64::from(cfg.plant.watchdog_periods);
        c.receive(GATE, &torque(0, 0, [1.0; 3]), 0, 0, 0);
        c.end_period(&mut hw, P).unwrap();
        // From period 1 on only the rogue talks (the gate went quiet after period 0).
        let mut trip = None;
        for k in 1..3 * w {
            c.receive(ROGUE, &rogue_max([5.0; 3]), 0, k * P, k * P);
            c.end_period(&mut hw, (k + 1) * P).unwrap();
            if trip.is_none() && c.report.watchdog_tripped_at.is_some() {
                trip = c.report.watchdog_tripped_at;
            }
        }
        assert_eq!(trip, Some(w), "the last gate torque arrived in period 0");
        assert_eq!(
            hw.read(3 * w * P)
                .unwrap()
                .expect("a reading")
                .tau_applied_nm,
            Vector3::zeros()
        );
        assert_ne!(c.flags(false) & SENSOR_FLAG_WATCHDOG, 0);
    }

    #[test]
    fn when_an_arrival_ends_a_gap_longer_than_the_limit_expect_the_trip_in_the_period_it_passed() {
        // The plant itself stalled from period 3 on; on waking it drains a fresh gate torque
        // before it ends the periods it lost: the arrival does not hide the gap.
        let (mut c, cfg) = sut();
        let w = u64::from(cfg.plant.watchdog_periods);
        c.receive(GATE, &torque(3, 3, [1.0; 3]), 0, 3 * P, 3 * P + P / 2);
        let late = c.receive(GATE, &torque(4, 4, [1.0; 3]), 0, 100 * P, 100 * P + 7);
        assert_eq!(
            late,
            Verdict::Apply {
                seq: 4,
                tau_nm: Vector3::zeros()
            }
        );
        assert_eq!(c.report.watchdog_tripped_at, Some(3 + w));
        assert_eq!(
            c.report.last_gate_torque_cycle,
            Some(3),
            "no feed once tripped"
        );
    }

    #[test]
    fn when_a_gated_torque_is_not_finite_expect_torque_off_latched_and_flagged() {
        let (mut c, _) = sut();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (mut c, _) = sut();
            let v = c.receive(GATE, &torque(0, 0, [0.5, bad, 0.5]), 0, 0, 3 * P);
            assert_eq!(
                v,
                Verdict::Apply {
                    seq: 0,
                    tau_nm: Vector3::zeros()
                },
                "{bad}"
            );
            assert_eq!(c.report.non_finite_at, Some(3));
        }
        c.receive(GATE, &torque(0, 0, [f64::NAN, 0.0, 0.0]), 0, 0, 0);
        let next = c.receive(GATE, &torque(1, 1, [1.0; 3]), 0, P, P);
        assert_eq!(
            next,
            Verdict::Apply {
                seq: 1,
                tau_nm: Vector3::zeros()
            },
            "latched"
        );
        let flags = c.flags(false);
        assert_ne!(flags & SENSOR_FLAG_TORQUE_NON_FINITE, 0);
        let r = Reading {
            q_rad: Vector3::zeros(),
            tau_applied_nm: Vector3::zeros(),
            t_valid_ns: 2 * P,
        };
        let s = sensor_sample(2, 2 * P, &r, c.applied, flags, 0, 0);
        assert_eq!(s.tau_applied_mode, TorqueMode::Off as u32);
        assert_eq!(s.tau_applied_gate_seq, 1, "acknowledged, not applied");
    }

    #[test]
    fn when_a_gated_torque_exceeds_the_safety_limit_expect_the_plant_clamps_it() {
        let (mut c, cfg) = sut();
        let l = cfg.safety.torque_limit_nm;
        let v = c.receive(GATE, &torque(0, 0, [l + 5.0, -1e9, 1.0]), 0, 0, 0);
        assert_eq!(
            v,
            Verdict::Apply {
                seq: 0,
                tau_nm: Vector3::new(l, -l, 1.0)
            }
        );
        assert_eq!(c.report.torques_clamped, 1);
        // Within the limit: applied bit for bit (lockstep runs stay identical).
        let exact = [l, -l, 0.1 + 0.2];
        assert_eq!(
            c.receive(GATE, &torque(1, 1, exact), 0, P, P),
            Verdict::Apply {
                seq: 1,
                tau_nm: Vector3::from(exact)
            }
        );
        assert_eq!(c.report.torques_clamped, 1);
    }

    #[test]
    fn when_the_gate_repeats_a_gate_seq_expect_stale_and_no_watchdog_feed() {
        let (mut c, cfg) = sut();
        let mut hw = SimHardware::new(&cfg).unwrap();
        let w = u64::from(cfg.plant.watchdog_periods);
        c.receive(GATE, &torque(0, 5, [1.0; 3]), 0, 0, 0);
        c.end_period(&mut hw, P).unwrap();
        for k in 1..=w {
            // A defect upstream: the gate answers every sample with the same gate_seq.
            assert_eq!(
                c.receive(GATE, &torque(k, 5, [1.0; 3]), 0, k * P, k * P),
                Verdict::Stale { seq: k }
            );
            c.end_period(&mut hw, (k + 1) * P).unwrap();
        }
        assert_eq!(c.report.watchdog_tripped_at, Some(w));
        assert_eq!(c.report.last_gate_torque_cycle, Some(0));
    }
}
