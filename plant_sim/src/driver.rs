//! Realtime: sample at T0 + k period, apply gated torques when they arrive.
//!
//! Period k: sleep-then-spin (`realtime.spin_before_wake_us`) until `t_k = T0 + k period`;
//! measure and publish sensor k; then busy-poll the `torque` subscriber for gated torque k for
//! at most `realtime.plant_torque_spin_us` (the gate runs on the controller's core by default,
//! or preempts this poll on a shared core: it has the higher priority), then wait on the `torque/ready` event until
//! [`INTEGRATION_MARGIN_NS`] + `spin_before_wake_us` before `t_{k+1}`. Each fresh gated torque
//! is applied from its arrival time on: the plant is advanced with the previous torque up to
//! that instant (`Plant::advance`), then holds the new one (zero-order hold with the real
//! transport delay). Once torque k is applied (or the wait is over) the rest of the period is
//! integrated ahead of `t_{k+1}` and `Plant::end_period` called; a torque arriving after that
//! is applied from its arrival in the next period. So the plant sleeps once per period, like
//! the controller, and its sampling instant gets the sleep-then-spin precision.
//! The watchdog turns the torque off when no fresh torque was published for
//! `plant.watchdog_periods` periods (time-based on the publication time, see
//! [`crate::Watchdog`]). A wake-up late by more than a period integrates the lost time with the
//! held torque (the robot does not stop while the simulator stalls) and skips the samples that
//! were due. The thread sleeps in every period (the RT throttle, PLATFORM.md).

use core::time::Duration;

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::plant::Plant;
use delta_ipc::clock::{SleepOutcome, monotonic_ns, sleep_then_spin_until_ns};
use delta_ipc::services::{Peers, publish, wait_event_until_ns};
use delta_ipc::{
    NO_SEQ, PlantPorts, SENSOR_FLAG_NO_TORQUE_YET, SENSOR_FLAG_WATCHDOG, SensorSample, SeqTracker,
};

use crate::lockstep::torque_of;
use crate::{PlantReport, PlantSimError, Watchdog};

/// The plant stops waiting for torque k this long before the sleep-then-spin to the next
/// sampling instant begins, so that integrating the rest of the period never makes the next
/// sample late, ns.
pub const INTEGRATION_MARGIN_NS: u64 = 50_000;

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

    let wake_spin_ns = cfg.realtime.spin_before_wake_us * 1000;
    let torque_spin_ns = cfg.realtime.plant_torque_spin_us * 1000;

    report.timing = delta_ipc::timing::PlantTiming::new(period_ns);
    let mut k: u64 = 0;
    delta_ipc::alloc_count::arm();
    while k < cycles {
        delta_ipc::alloc_count::warm_up(k);
        let t_k = t0_ns + k * period_ns;
        if sleep_then_spin_until_ns(t_k, wake_spin_ns) == SleepOutcome::StopRequested {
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
        let t_wait_end = t_next
            .saturating_sub(wake_spin_ns + INTEGRATION_MARGIN_NS)
            .max(t_k);
        let spin_end = monotonic_ns() + torque_spin_ns;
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
            let waiting_for_k = applied_seq == NO_SEQ || applied_seq < k;
            if !waiting_for_k || now >= t_wait_end || delta_ipc::signal::stop_requested() {
                // Torque k is applied (one gated torque per sample; anything later is applied
                // in the next period from its arrival), or it is too late for this period.
                break;
            }
            if now < spin_end {
                core::hint::spin_loop();
                continue;
            }
            wait_event_until_ns(&ports.torque_ready.port, t_wait_end);
        }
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
    report.loop_allocations = delta_ipc::alloc_count::disarm_steady();
    report.torque_gaps = tracker.dropped;
    Ok(report)
}
