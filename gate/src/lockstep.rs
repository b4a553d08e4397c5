//! The lockstep gate: virtual time. Cycle k is `now_ns = k * period` for the monitor (no
//! deadlines). Running, it waits for command k (a bounded yield-spin, then the event, in
//! slices of [`LOCKSTEP_WAIT_SLICE_NS`]), feeds it with its sample and forwards what the
//! monitor answers. In a safe stop it answers sensor sample k, once per k, until the monitor
//! turns the torque off. A wait that times out is an [`Input::Waited`]: the monitor decides
//! when the controller is silent, or the plant gone.

use core::time::Duration;

use delta_core::config::StackConfig;
use delta_core::safety::monitor::{Input, Phase};
use delta_core::safety::timing::LOCKSTEP_WAIT_SLICE_NS;
use delta_ipc::LOCKSTEP_SPIN_NS;
use delta_ipc::services::{receive_seq, wait_for};
use delta_ipc::{EventKind, NO_JOINT, SupervisorPorts};
use delta_rt::clock::monotonic_ns;

use super::origin::CommandOrigin;
use super::{GateIo, GateLoopError, GateOutcome, GatePorts, Watch, monitor};

/// How long the gate waits after its loop for the controller states still in flight.
const STATES_IN_FLIGHT: Duration = Duration::from_millis(2000);

/// Runs the gate for a whole lockstep run.
pub fn run_lockstep(
    cfg: &StackConfig,
    ports: &SupervisorPorts,
    watch: &mut dyn Watch,
    origin: CommandOrigin,
) -> Result<GateOutcome, GateLoopError> {
    let mut mon = monitor(cfg, None);
    let mut io = GateIo::new(cfg, ports, origin);
    let period_ns = cfg.run.period_ns;
    let at = |k: u64| k * period_ns;
    let cycles = delta_core::phases::max_cycles(cfg);
    let t_start = monotonic_ns();
    io.event(0, EventKind::RunStarted, 0, NO_JOINT, 0.0, "lockstep");
    let mut k = 0u64;
    let mut waited_ns = 0u64;
    ports.connect_notifiers();
    delta_rt::alloc_count::arm();
    while k < cycles {
        delta_rt::alloc_count::warm_up(k);
        io.drain_sensor(&mut mon, |s| at(s.seq))?;
        if mon.phase() == Phase::Running {
            // Command k from the controller's publisher (anyone else's is ignored, counted).
            let got = wait_for(
                &ports.torque_cmd.subscriber,
                &ports.torque_cmd_ready.port,
                |c| {
                    if !io.is_from_controller(delta_ipc::PublisherId::of_sample(c), k) {
                        return None;
                    }
                    io.stats.cmd_tracker.observe(c.seq);
                    (c.seq >= k).then_some(**c)
                },
                LOCKSTEP_SPIN_NS,
                LOCKSTEP_WAIT_SLICE_NS,
            );
            match got {
                Ok(Some(cmd)) => {
                    waited_ns = 0;
                    let t_recv = monotonic_ns();
                    io.drain_sensor(&mut mon, |s| at(s.seq))?;
                    io.stats.timing.on_cmd(&cmd, t_recv, None);
                    io.command(&mut mon, at(cmd.seq), &cmd, at(cmd.seq), t_recv)?;
                    io.drain_states(&mon);
                    // A refused command (fault latched) leaves sample k unanswered, and the
                    // lockstep plant waits for torque k: the safe stop answers it.
                    k = if mon.phase() == Phase::Running {
                        cmd.seq + 1
                    } else {
                        cmd.seq
                    };
                }
                Ok(None) => {} // a stop request (below)
                Err(()) => {
                    waited_ns += LOCKSTEP_WAIT_SLICE_NS;
                    io.feed(&mut mon, at(k), Input::Waited { waited_ns })?;
                }
            }
        } else {
            // Answer sensor sample k; keep draining the controller's output.
            while ports.receive_command().is_some() {}
            io.drain_states(&mon);
            // Sample k may be in already (e.g. with the command that latched the fault).
            if mon.last_sample_seq().is_none_or(|seq| seq < k) {
                let got = receive_seq(
                    &ports.sensor.subscriber,
                    &ports.sensor_ready.port,
                    k,
                    |s| s.seq,
                    &mut io.stats.sensor_tracker,
                    LOCKSTEP_SPIN_NS,
                    LOCKSTEP_WAIT_SLICE_NS,
                );
                match got {
                    Ok(Some(s)) => io.sensor(&mut mon, at(s.seq), &s)?,
                    _ => {
                        if delta_rt::signal::take_stop_request() {
                            // A new request during the stop (a second Ctrl-C: torque off now).
                            io.feed(&mut mon, at(k), super::stop_input())?;
                        } else {
                            waited_ns += LOCKSTEP_WAIT_SLICE_NS;
                            io.feed(&mut mon, at(k), Input::Waited { waited_ns })?;
                        }
                        if mon.is_done() {
                            break; // the plant is gone
                        }
                        continue;
                    }
                }
            }
            waited_ns = 0;
            io.feed(&mut mon, at(k), Input::Answer)?;
            k += 1;
            if mon.is_done() {
                break;
            }
        }
        if let Some(death) = watch.poll() {
            io.death(&mut mon, at(k), death, k)?;
        }
        super::take_requests(&mut io, &mut mon, at(k))?;
    }
    let loop_allocations = delta_rt::alloc_count::disarm_steady();
    Ok(io.finish(&mon, t_start, loop_allocations, STATES_IN_FLIGHT))
}
