//! The lockstep loop: wait for sensor k (bounded spin, then the event), step, publish. No
//! sleeping; deterministic (the same inputs give the same outputs bit for bit).

use delta_core::config::StackConfig;
use delta_ipc::services::{Peers, receive_seq};
use delta_ipc::{ControllerPorts, LOCKSTEP_PEER_TIMEOUT_NS, LOCKSTEP_SPIN_NS, SeqTracker};
use delta_rt::clock::monotonic_ns;

use crate::cycle::{Cycle, CycleStamps};
use crate::{ControllerError, LoopReport};

/// Runs cycles `0..max_cycles(cfg)` (`delta_core::phases`) in lockstep, until the run's phases are done.
pub fn run_lockstep(
    cfg: &StackConfig,
    ports: &ControllerPorts,
    peers: Peers,
) -> Result<LoopReport, ControllerError> {
    let mut cycle = Cycle::new(cfg)?;
    let connect = core::time::Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    ports.torque_cmd.wait_for_subscribers(peers, connect)?;
    ports.state.wait_for_subscribers(peers, connect)?;

    let mut report = LoopReport::default();
    let mut tracker = SeqTracker::expecting(0);
    delta_rt::alloc_count::arm();
    for k in 0..delta_core::phases::max_cycles(cfg) {
        delta_rt::alloc_count::warm_up(k);
        // read: wait for sample k.
        let got = receive_seq(
            &ports.sensor.subscriber,
            &ports.sensor_ready.port,
            k,
            |s| s.seq,
            &mut tracker,
            LOCKSTEP_SPIN_NS,
            LOCKSTEP_PEER_TIMEOUT_NS,
        );
        let sample = match got {
            Ok(Some(s)) => s,
            Ok(None) => {
                report.stopped = true;
                break;
            }
            Err(()) => {
                return Err(ControllerError::PeerTimeout {
                    cycle: k,
                    timeout_ms: LOCKSTEP_PEER_TIMEOUT_NS / 1_000_000,
                });
            }
        };
        let t_recv = monotonic_ns();
        // update: every lockstep sample is new, so the law steps in every cycle.
        cycle.read_park_request(ports);
        let update = cycle.update(&sample, true, &mut report);
        // write
        let stamps = CycleStamps {
            t_sample_ns: sample.t_sample_ns,
            t_sensor_recv_ns: t_recv,
            t_wake_ns: t_recv,
            wake_latency_ns: 0,
            compute_ns: update.compute_ns,
            flags: update.flags,
            sensor_gaps: tracker.dropped.min(u32::MAX as u64) as u32,
        };
        cycle.write(ports, k, &sample, &stamps)?;
        report.cycles_done += 1;
        if cycle.done() {
            break; // parked: the gate makes the category-1 stop
        }
    }
    report.loop_allocations = delta_rt::alloc_count::disarm_steady();
    report.sensor_gaps = tracker.dropped;
    if cycle.done() {
        crate::linger_until_plant_ends(cfg, ports);
    }
    Ok(report)
}
