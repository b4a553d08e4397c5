//! The lockstep loop: wait for sensor k (bounded spin, then the event), step, publish. No
//! sleeping; deterministic (the same inputs give the same outputs bit for bit).

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::control::ControllerCore;
use delta_ipc::clock::monotonic_ns;
use delta_ipc::services::{Peers, receive_seq};
use delta_ipc::{CMD_FLAG_LAW_ERROR, ControllerPorts, LOCKSTEP_PEER_TIMEOUT_NS, SeqTracker};

use crate::publish::{CycleStamps, publish_cycle};
use crate::{ControllerError, LoopReport};

/// How long a lockstep wait spins on the subscriber before blocking on the event, ns.
pub const LOCKSTEP_SPIN_NS: u64 = 200_000;

/// Runs cycles `0..cfg.cycles()` in lockstep.
pub fn run_lockstep(
    cfg: &StackConfig,
    ports: &ControllerPorts,
    peers: Peers,
) -> Result<LoopReport, ControllerError> {
    let mut core = ControllerCore::new(cfg)?;
    let mut faults = crate::fault::ControllerFaults::new(&cfg.fault_injection);
    let connect = core::time::Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    ports.torque_cmd.wait_for_subscribers(peers, connect)?;
    ports.state.wait_for_subscribers(peers, connect)?;

    let mut report = LoopReport::default();
    let mut tracker = SeqTracker::expecting(0);
    delta_ipc::alloc_count::arm();
    for k in 0..cfg.cycles() {
        delta_ipc::alloc_count::warm_up(k);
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
        let q = Vector3::from(sample.q_rad);
        let t0 = monotonic_ns();
        let step = core.step(k, &q);
        let compute_ns = monotonic_ns().saturating_sub(t0);
        let mut stamps = CycleStamps {
            t_sample_ns: sample.t_sample_ns,
            t_sensor_recv_ns: t_recv,
            t_wake_ns: t_recv,
            wake_latency_ns: 0,
            compute_ns,
            flags: 0,
            sensor_gaps: tracker.dropped.min(u32::MAX as u64) as u32,
        };
        if step.is_err() {
            stamps.flags |= CMD_FLAG_LAW_ERROR;
            report.law_errors += 1;
        }
        faults.before_publish(k);
        let step = faults.poison(k, step.as_ref().ok());
        publish_cycle(ports, k, &sample.q_rad, step, &stamps)?;
        report.cycles_done += 1;
    }
    report.loop_allocations = delta_ipc::alloc_count::disarm_steady();
    report.sensor_gaps = tracker.dropped;
    Ok(report)
}
