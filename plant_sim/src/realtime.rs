//! Realtime: sample at T0 + k period, apply gated torques when they arrive.
//!
//! Period k: sleep-then-spin (`realtime.spin_before_wake_us`) until `t_k = T0 + k period`;
//! read and publish sensor k; then busy-poll the `torque` subscriber for gated torque k for
//! at most `realtime.plant_torque_spin_us` (the gate runs on the controller's core by default,
//! or preempts this poll on a shared core: it has the higher priority), then wait on the `torque/ready` event until
//! [`INTEGRATION_MARGIN_NS`] + `spin_before_wake_us` before `t_{k+1}`. Each fresh gated torque
//! is written to the hardware at its arrival time (the simulation integrates the previous
//! torque up to that instant, then holds the new one: zero-order hold with the real transport
//! delay). Once torque k is applied (or the wait is over) the period is ended
//! ([`Hardware::end_period`]: the simulation integrates the rest of it ahead of `t_{k+1}`); a
//! torque arriving after that is applied from its arrival in the next period. So the plant
//! sleeps once per period, like the controller, and its sampling instant gets the
//! sleep-then-spin precision.
//! Only the gate's torques are applied ([`Cycle::receive`]: the origin of each sample, the
//! safety limit, non-finite values). The watchdog runs on the plant's monotonic clock: fed
//! at the arrival of each fresh gated torque, checked before every feed and at the end of
//! every period ([`Cycle::end_period`], see [`crate::Watchdog`]); it turns the torque off at
//! the first period past `plant.watchdog_periods` without one. A wake-up late by more than a
//! period ends the lost periods with the held torque (the robot does not stop while the loop
//! stalls), each checked by the watchdog like any other, and skips the samples that were due.
//! A reading valid at a later period than the one asked for ([`crate::hardware::Reading`]'s
//! `t_valid_ns`: a drive's frame that came back after later input latches) is handled the
//! same way: the periods before it are lost, and it is published as the sample of its own
//! period, so that a sample's time is always the instant its encoders were read.
//! A period the hardware has no reading for (a drive's frame lost, [`Hardware::read`]) is a
//! missed cycle: no sample is published for it, the torques that arrive are applied as ever.
//! The thread sleeps in every period (the RT throttle, docs/PLATFORM.md).
//!
//! Generic over [`Hardware`]: the protocol here is the same for the simulation and a drive.

use delta_core::config::StackConfig;
use delta_ipc::services::{Peers, wait_event_until_ns};
use delta_ipc::{GateIdentity, PlantPorts, PublisherId};
use delta_rt::clock::{SleepOutcome, monotonic_ns, sleep_then_spin_until_ns};

use crate::cycle::{Cycle, Verdict};
use crate::hardware::Hardware;
use crate::{PlantReport, PlantSimError};

/// The plant stops waiting for torque k this long before the sleep-then-spin to the next
/// sampling instant begins, so that integrating the rest of the period never makes the next
/// sample late, ns.
pub const INTEGRATION_MARGIN_NS: u64 = 50_000;

/// Runs `0..max_cycles(cfg)` (`delta_core::phases`) periods of `hw` against the wall clock from `t0_ns` (a complete
/// run ends after the acknowledgement of the gate's final torque off), applying the
/// torques of the publisher of `gate` only ([`crate::connect`]): enables it, runs the loop,
/// and disables it on every exit path.
pub fn run_realtime<H: Hardware>(
    hw: &mut H,
    cfg: &StackConfig,
    ports: &PlantPorts,
    peers: Peers,
    gate: &GateIdentity,
    t0_ns: u64,
) -> Result<PlantReport, PlantSimError>
where
    PlantSimError: From<H::Error>,
{
    let gate_id = crate::connect(ports, peers, gate)?;
    crate::warn_if_limits_below_safety(hw, cfg);
    crate::hardware::run_enabled(hw, t0_ns, |hw| {
        realtime_loop(hw, cfg, ports, gate_id, t0_ns)
    })
}

fn realtime_loop<H: Hardware>(
    hw: &mut H,
    cfg: &StackConfig,
    ports: &PlantPorts,
    gate_id: PublisherId,
    t0_ns: u64,
) -> Result<PlantReport, PlantSimError>
where
    PlantSimError: From<H::Error>,
{
    let period_ns = cfg.run.period_ns;
    let cycles = delta_core::phases::max_cycles(cfg);
    let mut cycle = Cycle::new(cfg, gate_id, t0_ns);
    let faults = crate::fault::PlantFaults::new(&cfg.fault_injection);

    let wake_spin_ns = cfg.realtime.spin_before_wake_ns();
    let torque_spin_ns = cfg.realtime.plant_torque_spin_ns();

    let mut k: u64 = 0;
    delta_rt::alloc_count::arm();
    while k < cycles {
        delta_rt::alloc_count::warm_up(k);
        let mut t_k = t0_ns + k * period_ns;
        if sleep_then_spin_until_ns(t_k, wake_spin_ns) == SleepOutcome::StopRequested {
            cycle.report.stopped = true;
            break;
        }
        // read
        match hw.read(t_k)? {
            Some(reading) => {
                // Read at a later period (a drive's frame that came back after later input
                // latches carries the last one's): the periods before it are lost, as after a
                // late wake-up, and the reading is the sample of its own period, stamped with
                // its own time.
                let late = reading
                    .t_valid_ns
                    .saturating_sub(t_k)
                    .saturating_add(period_ns / 2)
                    / period_ns;
                for _ in 0..late.min(cycles - 1 - k) {
                    cycle.end_period(hw, t_k + period_ns)?;
                    k += 1;
                    t_k += period_ns;
                }
                cycle.publish_reading(hw, ports, k, t_k, &reading, faults.publishes(k))?;
                if cycle.final_applied() {
                    break; // this sample acknowledged the run's final torque off
                }
            }
            // No reading (a drive's frame lost): a missed cycle. The torques that arrive are
            // still applied; the controller holds its command meanwhile.
            None => cycle.reading_missing(),
        }

        // update + write: apply torques as they arrive until the end of the period.
        let t_next = t_k + period_ns;
        let t_wait_end = t_next
            .saturating_sub(wake_spin_ns + INTEGRATION_MARGIN_NS)
            .max(t_k);
        let spin_end = monotonic_ns() + torque_spin_ns;
        loop {
            while let Ok(Some(sample)) = ports.torque.subscriber.receive() {
                // The plant's clock: the arrival, not any stamp of the sender.
                let t_recv = monotonic_ns();
                let origin = PublisherId::of_sample(&sample);
                let verdict = cycle.receive(origin, &sample, sample.t_sample_ns, t_recv, t_recv);
                if let Verdict::Apply { tau_nm, .. } = verdict {
                    hw.write(&tau_nm, t_recv.min(t_next))?;
                }
                // Refused (not the gate's) or stale: nothing changes.
            }
            let now = monotonic_ns();
            let waiting_for_k = cycle.applied.is_none_or(|a| a.seq < k);
            if !waiting_for_k || now >= t_wait_end || delta_rt::signal::stop_requested() {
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
        cycle.end_period(hw, t_next)?;
        k += 1;

        // Stalled past whole periods: the lost periods pass with the held torque, each checked
        // by the watchdog (nothing arrived during them on the plant's clock: torques sent
        // meanwhile wait in the buffer and count from their arrival in the next period).
        let now = monotonic_ns();
        if now >= t0_ns + (k + 1) * period_ns && k < cycles {
            let behind = (now - (t0_ns + k * period_ns)) / period_ns;
            for _ in 0..behind.min(cycles - k) {
                cycle.end_period(hw, t0_ns + (k + 1) * period_ns)?;
                k += 1;
            }
        }
    }
    Ok(cycle.finish())
}
