//! Lockstep: publish sample k, wait for gated torque k, step one period. No sleeping.

use delta_core::Vector3;
use delta_core::config::StackConfig;
use delta_core::plant::Plant;
use delta_ipc::clock::monotonic_ns;
use delta_ipc::services::{Peers, publish, receive_seq};
use delta_ipc::{
    GatedTorque, LOCKSTEP_PEER_TIMEOUT_NS, NO_SEQ, PlantPorts, SENSOR_FLAG_NO_TORQUE_YET,
    SensorSample, SeqTracker, TorqueMode,
};

use crate::{PlantReport, PlantSimError};

/// Spin before blocking on the event, ns.
pub const LOCKSTEP_SPIN_NS: u64 = 200_000;

/// The torque a gated sample asks for (`Off` and unknown modes: zero).
pub fn torque_of(g: &GatedTorque) -> Vector3<f64> {
    match TorqueMode::from_code(g.mode) {
        TorqueMode::Normal | TorqueMode::SafeStop => Vector3::from(g.tau_nm),
        TorqueMode::Off => Vector3::zeros(),
    }
}

/// Runs `0..cfg.cycles()` periods in lockstep.
pub fn run_lockstep(
    cfg: &StackConfig,
    ports: &PlantPorts,
    peers: Peers,
) -> Result<PlantReport, PlantSimError> {
    let mut plant = Plant::new(cfg)?;
    let connect = core::time::Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    ports.sensor.wait_for_subscribers(peers, connect)?;
    let period_ns = cfg.run.period_ns;
    let mut report = PlantReport::default();
    let mut tracker = SeqTracker::expecting(0);
    let mut applied_seq = NO_SEQ;
    report.timing = delta_ipc::timing::PlantTiming::new(period_ns);
    delta_ipc::alloc_count::arm();
    for k in 0..cfg.cycles() {
        delta_ipc::alloc_count::warm_up(k);
        let q = plant.measure();
        let sample = SensorSample {
            seq: k,
            t_sample_ns: k * period_ns,
            t_publish_ns: monotonic_ns(),
            q_rad: [q[0], q[1], q[2]],
            tau_applied_nm: {
                let t = plant.applied_torque_nm();
                [t[0], t[1], t[2]]
            },
            tau_applied_seq: applied_seq,
            flags: if applied_seq == NO_SEQ {
                SENSOR_FLAG_NO_TORQUE_YET
            } else {
                0
            },
            torque_gaps: tracker.dropped.min(u32::MAX as u64) as u32,
        };
        let t_sample_publish_ns = sample.t_publish_ns;
        publish(
            &ports.sensor.publisher,
            Some(&ports.sensor_ready.port),
            sample,
        )?;
        let got = receive_seq(
            &ports.torque.subscriber,
            &ports.torque_ready.port,
            k,
            |g| g.seq,
            &mut tracker,
            LOCKSTEP_SPIN_NS,
            LOCKSTEP_PEER_TIMEOUT_NS,
        );
        let g = match got {
            Ok(Some(g)) => g,
            Ok(None) => {
                report.stopped = true;
                break;
            }
            Err(()) => {
                return Err(PlantSimError::PeerTimeout {
                    cycle: k,
                    timeout_ms: LOCKSTEP_PEER_TIMEOUT_NS / 1_000_000,
                });
            }
        };
        report
            .timing
            .on_torque(g.t_gate_publish_ns, t_sample_publish_ns, monotonic_ns());
        plant.step(&torque_of(&g))?;
        applied_seq = g.seq;
        report.torques_applied += 1;
        if plant.saturated() {
            report.saturated_cycles += 1;
        }
        report.cycles += 1;
    }
    report.loop_allocations = delta_ipc::alloc_count::disarm_steady();
    report.torque_gaps = tracker.dropped;
    Ok(report)
}
