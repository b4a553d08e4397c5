//! Lockstep: read and publish sample k, wait for the gate's torque k, write it, end the
//! period. No sleeping; virtual time (`t_k = k period_ns`). Generic over [`Hardware`] (in
//! practice the simulation: a real drive does not wait for virtual time).
//!
//! The plant's clock here is the virtual one, in periods: a gated torque arrives at the start
//! of the period it is received in (`t_k`), the watchdog is fed with `t_k` and checked at the
//! end of every period (`t_{k+1}`), so it trips in period `M + plant.watchdog_periods` when
//! the last fresh gated torque came in period `M` (a gate that answers with stale or repeated
//! messages, or only a foreign publisher talks). Virtual time does not pass while the plant
//! waits: a silent gate stops the plant (no torque is integrated meanwhile) and, after
//! `LOCKSTEP_PEER_TIMEOUT_NS` of wall time, ends the run with an error (the hardware is
//! disabled: torque off). The wait for torque k is bounded from its start: a foreign publisher
//! that floods `torque` does not extend it.

use delta_core::config::{NS_PER_MS, StackConfig};
use delta_ipc::services::{Peers, wait_for};
use delta_ipc::{
    GateIdentity, LOCKSTEP_PEER_TIMEOUT_NS, LOCKSTEP_SPIN_NS, PlantPorts, PublisherId,
};
use delta_rt::clock::monotonic_ns;

use crate::cycle::{Cycle, Verdict};
use crate::hardware::Hardware;
use crate::{PlantReport, PlantSimError};

/// Runs `0..max_cycles(cfg)` (`delta_core::phases`) periods of `hw` in lockstep (a complete run ends after the
/// acknowledgement of the gate's final torque off), applying the torques of the publisher
/// of `gate` only ([`crate::connect`]): enables it, runs the loop, and disables it on every
/// exit path.
pub fn run_lockstep<H: Hardware>(
    hw: &mut H,
    cfg: &StackConfig,
    ports: &PlantPorts,
    peers: Peers,
    gate: &GateIdentity,
) -> Result<PlantReport, PlantSimError>
where
    PlantSimError: From<H::Error>,
{
    let gate_id = crate::connect(ports, peers, gate)?;
    crate::warn_if_limits_below_safety(hw, cfg);
    crate::hardware::run_enabled(hw, 0, |hw| lockstep_loop(hw, cfg, ports, gate_id))
}

fn lockstep_loop<H: Hardware>(
    hw: &mut H,
    cfg: &StackConfig,
    ports: &PlantPorts,
    gate_id: PublisherId,
) -> Result<PlantReport, PlantSimError>
where
    PlantSimError: From<H::Error>,
{
    let period_ns = cfg.run.period_ns;
    let mut cycle = Cycle::new(cfg, gate_id, 0);
    delta_rt::alloc_count::arm();
    for k in 0..delta_core::phases::max_cycles(cfg) {
        delta_rt::alloc_count::warm_up(k);
        let t_k = k * period_ns;
        // read
        let t_sample_publish_ns = cycle.read(hw, ports, k, t_k, true)?;
        if cycle.final_applied() {
            break; // sample k acknowledged the run's final torque off
        }
        // update: every sample until the gate's answer to sample k (seq >= k). Refused and
        // stale ones change nothing; a fresh one is held from t_k (all at the same virtual
        // instant: the last one wins).
        let mut tau_k_nm = None;
        let got = wait_for(
            &ports.torque.subscriber,
            &ports.torque_ready.port,
            |sample| {
                let origin = PublisherId::of_sample(sample);
                match cycle.receive(origin, sample, t_sample_publish_ns, monotonic_ns(), t_k) {
                    Verdict::Refused => None,
                    Verdict::Stale { seq } => (seq >= k).then_some(()),
                    Verdict::Apply { seq, tau_nm } => {
                        tau_k_nm = Some(tau_nm);
                        (seq >= k).then_some(())
                    }
                }
            },
            LOCKSTEP_SPIN_NS,
            LOCKSTEP_PEER_TIMEOUT_NS,
        );
        match got {
            Ok(Some(())) => {}
            Ok(None) => {
                cycle.report.stopped = true;
                break;
            }
            Err(()) => {
                return Err(PlantSimError::PeerTimeout {
                    cycle: k,
                    timeout_ms: LOCKSTEP_PEER_TIMEOUT_NS / NS_PER_MS,
                });
            }
        }
        // write
        if let Some(tau_nm) = tau_k_nm {
            hw.write(&tau_nm, t_k)?;
        }
        cycle.end_period(hw, t_k + period_ns)?;
    }
    Ok(cycle.finish())
}
