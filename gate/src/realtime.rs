//! The realtime gate: event-driven and allocation-free. It `ppoll`s the `torque_cmd/ready`
//! listener (in a safe stop also `sensor/ready`, which drives it) until the instant the next
//! cycle's deadline passes ([`Monitor::next_deadline_ns`]), and at least every
//! [`WAKE_AT_LEAST_EVERY_NS`]. It runs at `realtime.supervisor_priority` on the controller's
//! core, above the controller and the plant, so the controller's notification wakes it at once
//! on the same core (docs/ARCHITECTURE.md, "The realtime cycle").
//!
//! One wake-up: the commands first (the latency path; each one's sample is drained before it
//! is gated), then the samples, the controller states, a [`Input::Tick`] (deadlines and
//! silence), the watcher's deaths, a stop request and an [`Input::Answer`] (the safe stop).
//! The time of the wake-up is the monitor's `now_ns`; a command's is its arrival.

use core::time::Duration;

use delta_core::config::StackConfig;
use delta_core::safety::monitor::{Input, Phase};
use delta_ipc::services::{drain_events, poll_events_until_ns, wait_any_event_until_ns};
use delta_ipc::{EventKind, NO_JOINT, SupervisorPorts};
use delta_rt::clock::monotonic_ns;

use super::origin::CommandOrigin;
use super::{GateIo, GateLoopError, GateOutcome, GatePorts, Watch, monitor};

/// The realtime gate wakes at least this often, ns (watcher reports, stop requests). Longer
/// than a period plus the deadline: in a running loop the next deadline comes first, so no
/// timer of the gate fires while the controller works on the same core.
pub const WAKE_AT_LEAST_EVERY_NS: u64 = 2_000_000;

/// How long the gate waits after its loop for the controller states still in flight.
const STATES_IN_FLIGHT: Duration = Duration::from_millis(20);

/// Runs the gate for a whole realtime run that starts at `t0_ns`.
pub fn run_realtime(
    cfg: &StackConfig,
    ports: &SupervisorPorts,
    watch: &mut dyn Watch,
    t0_ns: u64,
    origin: CommandOrigin,
) -> Result<GateOutcome, GateLoopError> {
    let mut mon = monitor(cfg, Some(t0_ns));
    let mut io = GateIo::new(cfg, ports, origin);
    let deadline_ns = cfg.safety.deadline_us * 1000;
    io.event(0, EventKind::RunStarted, 0, NO_JOINT, 0.0, "realtime");
    let mut wake_by_ns = t0_ns;
    ports.connect_notifiers();
    delta_rt::alloc_count::arm();
    loop {
        delta_rt::alloc_count::warm_up(mon.next_cycle());
        let running = mon.phase() == Phase::Running;
        if running {
            // Commands wake us; the notifications are drained after the command is gated
            // (below), and the sensor's are only drained (its samples are read when a
            // command comes, or when the deadline passes).
            poll_events_until_ns(
                &[&ports.torque_cmd_ready.port, &ports.control.port],
                wake_by_ns,
            );
        } else {
            // Safe stop: every sensor sample is answered.
            wait_any_event_until_ns(
                &[
                    &ports.sensor_ready.port,
                    &ports.torque_cmd_ready.port,
                    &ports.control.port,
                ],
                wake_by_ns,
            );
        }
        let now = monotonic_ns();
        // Commands first (the latency path), then everything else.
        while let Some((from, cmd)) = ports.receive_command() {
            if !io.is_from_controller(from, mon.next_cycle()) {
                continue;
            }
            let t_recv = monotonic_ns();
            // The samples first, before every command (the plant's flags are checked first):
            // a late sample, flagged, can arrive between two commands of one wake-up.
            io.drain_sensor(&mut mon, |_| now)?;
            io.stats.cmd_tracker.observe(cmd.seq);
            let step = io.command(&mut mon, t_recv, &cmd, cmd.t_sample_ns, t_recv)?;
            if !step.notes.ignored {
                io.stats.timing.on_cmd(&cmd, t_recv, Some(deadline_ns));
            }
        }
        if running {
            drain_events(&ports.torque_cmd_ready.port);
            drain_events(&ports.sensor_ready.port);
        }
        io.drain_sensor(&mut mon, |_| now)?;
        io.drain_states(&mon);
        io.feed(&mut mon, now, Input::Tick)?;
        if let Some(death) = watch.poll() {
            let cycle = mon.next_cycle();
            io.death(&mut mon, monotonic_ns(), death, cycle)?;
        }
        super::take_requests(&mut io, &mut mon, now)?;
        io.feed(&mut mon, now, Input::Answer)?;
        if mon.is_done() || mon.run_over(now) {
            break;
        }
        // Next wake-up: when the first cycle not yet overdue passes its deadline (a command
        // usually comes first), and at least every `WAKE_AT_LEAST_EVERY_NS`.
        let now = monotonic_ns();
        let at_least = now + WAKE_AT_LEAST_EVERY_NS;
        wake_by_ns = mon
            .next_deadline_ns(now)
            .map_or(at_least, |t| t.min(at_least));
    }
    let loop_allocations = delta_rt::alloc_count::disarm_steady();
    Ok(io.finish(&mon, t0_ns, loop_allocations, STATES_IN_FLIGHT))
}
