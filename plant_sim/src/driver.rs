//! Realtime: sample at T0 + k period, apply gated torques when they arrive.
//!
//! Period k: sleep (absolute) until `t_k = T0 + k period`; measure and publish sensor k;
//! then, until `t_{k+1}`, wait on the `torque/ready` event (timeout: the time left in the
//! period); each fresh gated torque is applied from its arrival time on: the plant is advanced
//! with the previous torque up to that instant (`Plant::advance`), then holds the new one (zero-
//! order hold with the real transport delay). At `t_{k+1}` (absolute sleep for the exact
//! instant) the rest of the period is integrated and `Plant::end_period` called. The watchdog
//! turns the torque off when no fresh torque was published for `plant.watchdog_periods`
//! periods (time-based on the publication time, see [`crate::Watchdog`]).
//! A wake-up late by more than a period integrates the lost time with the held torque (the
//! robot does not stop while the simulator stalls) and skips the samples that were due.

use core::time::Duration;

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::plant::Plant;
use delta_ipc::clock::{SleepOutcome, monotonic_ns, sleep_until_ns};
use delta_ipc::services::{Peers, publish, wait_event_until_ns};
use delta_ipc::{
    NO_SEQ, PlantPorts, SENSOR_FLAG_NO_TORQUE_YET, SENSOR_FLAG_WATCHDOG, SensorSample, SeqTracker,
};

use crate::lockstep::torque_of;
use crate::{PlantReport, PlantSimError, Watchdog};

/// Runs `0..cfg.cycles()` periods against the wall clock from `t0_ns`.
pub fn run_realtime(
    cfg: &StackConfig,
    ports: &PlantPorts,
    peers: Peers,
    t0_ns: u64,
) -> Result<PlantReport, PlantSimError> {
    let mut plant = Plant::new(cfg)?;
    let connect = Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    ports.sensor.wait_for_subscribers(peers, connect)?;

    let period_ns = cfg.run.period_ns;
    let cycles = cfg.cycles();
    let mut report = PlantReport::default();
    let mut tracker = SeqTracker::expecting(0);
    let mut watchdog = Watchdog::new(cfg.plant.watchdog_periods, cfg.run.period_ns, t0_ns);
    let faults = crate::fault::PlantFaults::new(&cfg.fault_injection);
    let mut tau = Vector3::zeros();
    let mut applied_seq = NO_SEQ;

    report.timing = delta_ipc::timing::PlantTiming::new(period_ns);
    let mut k: u64 = 0;
    delta_ipc::alloc_count::arm();
    while k < cycles {
        let t_k = t0_ns + k * period_ns;
        if sleep_until_ns(t_k) == SleepOutcome::StopRequested {
            report.stopped = true;
            break;
        }
        let mut flags = 0;
        if watchdog.tripped() {
            flags |= SENSOR_FLAG_WATCHDOG;
        }
        if applied_seq == NO_SEQ {
            flags |= SENSOR_FLAG_NO_TORQUE_YET;
        }
        let q = plant.measure();
        let applied = plant.applied_torque_nm();
        if faults.publishes(k) {
            publish(
                &ports.sensor.publisher,
                Some(&ports.sensor_ready.port),
                SensorSample {
                    seq: k,
                    t_sample_ns: t_k,
                    t_publish_ns: monotonic_ns(),
                    q_rad: [q[0], q[1], q[2]],
                    tau_applied_nm: [applied[0], applied[1], applied[2]],
                    tau_applied_seq: applied_seq,
                    flags,
                    torque_gaps: tracker.dropped.min(u32::MAX as u64) as u32,
                },
            )?;
        }

        // Apply torques as they arrive until the end of the period.
        let t_next = t_k + period_ns;
        let mut t_done = t_k; // plant time integrated so far in this period
        loop {
            while let Ok(Some(g)) = ports.torque.subscriber.receive() {
                tracker.observe(g.seq);
                if applied_seq != NO_SEQ && g.seq <= applied_seq {
                    continue; // stale or repeated
                }
                let t_recv = monotonic_ns();
                report
                    .timing
                    .on_torque(g.t_gate_publish_ns, g.t_sample_ns, t_recv);
                let now = t_recv.clamp(t_done, t_next);
                if now > t_done {
                    plant.advance(&tau, (now - t_done) as f64 * 1e-9)?;
                    t_done = now;
                }
                applied_seq = g.seq;
                watchdog.fed(g.t_gate_publish_ns);
                report.torques_applied += 1;
                if !watchdog.tripped() {
                    tau = torque_of(&g);
                }
            }
            let now = monotonic_ns();
            if now >= t_next || delta_ipc::signal::stop_requested() {
                break;
            }
            wait_event_until_ns(&ports.torque_ready.port, t_next);
        }
        // The exact end of the period (the event wait's timeout is coarse).
        let _ = sleep_until_ns(t_next);
        if t_next > t_done {
            plant.advance(&tau, (t_next - t_done) as f64 * 1e-9)?;
        }
        plant.end_period();
        if plant.saturated() {
            report.saturated_cycles += 1;
        }
        report.cycles += 1;
        if watchdog.check(t_next) {
            if report.watchdog_tripped_at.is_none() {
                report.watchdog_tripped_at = Some(k);
            }
            tau = Vector3::zeros();
        }
        k += 1;

        // Stalled past whole periods: integrate the lost time with the held torque.
        let now = monotonic_ns();
        if now >= t0_ns + (k + 1) * period_ns && k < cycles {
            let behind = (now - (t0_ns + k * period_ns)) / period_ns;
            // The watchdog is not evaluated here: torques sent while the plant slept wait in
            // its buffer and feed it (by their publication time) in the next period.
            for _ in 0..behind.min(cycles - k) {
                plant.step(&tau)?;
                report.cycles += 1;
                k += 1;
            }
        }
    }
    report.loop_allocations = delta_ipc::alloc_count::disarm();
    report.torque_gaps = tracker.dropped;
    Ok(report)
}
