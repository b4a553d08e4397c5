//! The realtime loop: the controller owns the 1 ms clock.
//!
//! Cycle k: sleep (absolute, `clock_nanosleep(TIMER_ABSTIME)`, optionally sleep-then-spin)
//! until `T0 + k period + phase_offset`; poll the sensor subscriber for sample k for at most
//! `sensor_wait_us` (reusing the last sample, flagged stale, if it did not come); step the law;
//! publish `torque_cmd` k (+ notify) and `controller_state` k. The thread sleeps in every cycle
//! (docs/PLATFORM.md: the RT throttle stalls a SCHED_FIFO thread that never sleeps). A wake-up more
//! than a period late skips the cycles that have passed (the supervisor counts them missed).
//! No allocation, no logging, no blocking call on a peer inside the loop.

use delta_core::config::StackConfig;
use delta_ipc::services::Peers;
use delta_ipc::{ControllerPorts, SensorSample, SeqTracker};
use delta_rt::clock::{SleepOutcome, monotonic_ns, sleep_then_spin_until_ns};

use crate::cycle::{Cycle, CycleStamps};
use crate::{ControllerError, LoopReport};

/// Runs cycles `0..max_cycles(cfg)` (`delta_core::phases`) against the wall clock, starting at `t0_ns`, until the
/// run's phases are done.
pub fn run_realtime(
    cfg: &StackConfig,
    ports: &ControllerPorts,
    peers: Peers,
    t0_ns: u64,
) -> Result<LoopReport, ControllerError> {
    let mut cycle = Cycle::new(cfg)?;
    let connect = core::time::Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    ports.torque_cmd.wait_for_subscribers(peers, connect)?;
    ports.state.wait_for_subscribers(peers, connect)?;

    let period_ns = cfg.run.period_ns;
    let phase_ns = cfg.realtime.phase_offset_us * 1000;
    let wait_ns = cfg.realtime.sensor_wait_us * 1000;
    let spin_ns = cfg.realtime.spin_before_wake_us * 1000;
    let cycles = delta_core::phases::max_cycles(cfg);

    let mut report = LoopReport::default();
    let mut tracker = SeqTracker::expecting(0);
    let mut last: Option<SensorSample> = None;
    let mut k: u64 = 0;
    delta_rt::alloc_count::arm();
    while k < cycles {
        delta_rt::alloc_count::warm_up(k);
        let mut planned = t0_ns + k * period_ns + phase_ns;
        if sleep_then_spin_until_ns(planned, spin_ns) == SleepOutcome::StopRequested {
            report.stopped = true;
            break;
        }
        let t_wake = monotonic_ns();
        if t_wake >= planned + period_ns {
            let behind = (t_wake - planned) / period_ns;
            k += behind;
            report.skipped_cycles += behind;
            if k >= cycles {
                break;
            }
            planned += behind * period_ns;
        }
        let wake_latency_ns = t_wake.saturating_sub(planned);

        // read: poll for sample k (bounded).
        let poll_end = t_wake + wait_ns;
        let mut fresh = false;
        let mut t_recv = t_wake;
        loop {
            while let Ok(Some(s)) = ports.sensor.subscriber.receive() {
                tracker.observe(s.seq);
                if last.is_none_or(|l| s.seq > l.seq) {
                    last = Some(*s);
                    t_recv = monotonic_ns();
                }
            }
            if last.is_some_and(|l| l.seq >= k) {
                fresh = true;
                break;
            }
            if monotonic_ns() >= poll_end {
                break;
            }
            core::hint::spin_loop();
        }
        delta_ipc::services::drain_events(&ports.sensor_ready.port);
        let Some(sample) = last else {
            // Nothing ever arrived: no command this cycle (the supervisor counts it missed).
            k += 1;
            continue;
        };
        if fresh && sample.seq > k {
            // The plant is ahead of this cycle (we woke late within the period): answer the
            // newest sample; the cycles in between are counted missed by the supervisor.
            report.skipped_cycles += sample.seq - k;
            k = sample.seq;
        }
        // update: a law step on a new measurement, else the last command held (stale).
        cycle.read_park_request(ports);
        let update = cycle.update(&sample, fresh, &mut report);
        // write
        let stamps = CycleStamps {
            t_sample_ns: sample.t_sample_ns,
            t_sensor_recv_ns: t_recv,
            t_wake_ns: t_wake,
            wake_latency_ns,
            compute_ns: update.compute_ns,
            flags: update.flags,
            sensor_gaps: tracker.dropped.min(u32::MAX as u64) as u32,
        };
        cycle.write(ports, k, &sample, &stamps)?;
        report.cycles_done += 1;
        if cycle.done() {
            break; // parked: the gate makes the category-1 stop
        }
        k += 1;
    }
    report.loop_allocations = delta_rt::alloc_count::disarm_steady();
    report.sensor_gaps = tracker.dropped;
    if cycle.done() {
        crate::linger_until_plant_ends(cfg, ports);
    }
    Ok(report)
}
