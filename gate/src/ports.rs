//! [`GatePorts`]: every message the gate takes in and sends out, as one trait. A run's gate
//! uses the supervisor's iceoryx2 ports (`delta_ipc::SupervisorPorts`); the unit tests drive
//! the same gate against a fake that records what it sent ([`crate::fake`], tests only). The
//! waiting (when the gate sleeps until a notification) stays with the loops
//! ([`crate::realtime`], [`crate::lockstep`]): it is the clock's business, not the decisions'.
//!
//! Every method is non-blocking and allocation-free: the gate calls them in its loop.

use delta_ipc::services::publish;
use delta_ipc::{
    ControllerState, Event, GatedTorque, IpcError, PublisherId, SensorSample, SupervisorPorts,
    SupervisorState, TorqueCmd,
};

/// What the gate receives and publishes (module docs).
pub trait GatePorts {
    /// The next command on `torque_cmd`, with the publisher it came from (iceoryx2's origin
    /// of the sample, not anything its sender wrote).
    fn receive_command(&self) -> Option<(PublisherId, TorqueCmd)>;
    /// The next sensor sample.
    fn receive_sensor(&self) -> Option<SensorSample>;
    /// The next controller state (for the statistics only).
    fn receive_controller_state(&self) -> Option<ControllerState>;
    /// The pending requests of the control input: (stop, e-stop).
    fn take_control(&self) -> (bool, bool);
    /// Publishes a gated torque (and notifies the plant).
    fn publish_torque(&self, g: GatedTorque) -> Result<(), IpcError>;
    /// Publishes `supervisor_state` (best effort: a state that cannot be sent is not a fault).
    fn publish_state(&self, s: SupervisorState);
    /// Publishes an event (best effort).
    fn publish_event(&self, e: Event);
    /// Asks the controller to park (best effort: an event never blocks the gate).
    fn request_park(&self);
}

impl GatePorts for SupervisorPorts {
    fn receive_command(&self) -> Option<(PublisherId, TorqueCmd)> {
        match self.torque_cmd.subscriber.receive() {
            Ok(Some(c)) => Some((PublisherId::of_sample(&c), *c)),
            _ => None,
        }
    }

    fn receive_sensor(&self) -> Option<SensorSample> {
        match self.sensor.subscriber.receive() {
            Ok(Some(s)) => Some(*s),
            _ => None,
        }
    }

    fn receive_controller_state(&self) -> Option<ControllerState> {
        match self.controller_state.subscriber.receive() {
            Ok(Some(s)) => Some(*s),
            _ => None,
        }
    }

    fn take_control(&self) -> (bool, bool) {
        delta_ipc::control::take_control(&self.control.port)
    }

    fn publish_torque(&self, g: GatedTorque) -> Result<(), IpcError> {
        publish(&self.torque.publisher, Some(&self.torque_ready.port), g)?;
        Ok(())
    }

    fn publish_state(&self, s: SupervisorState) {
        let _ = self.state.send(None, s);
    }

    fn publish_event(&self, e: Event) {
        let _ = publish(&self.events.publisher, None, e);
    }

    fn request_park(&self) {
        delta_ipc::control::send_park_request(&self.park.port);
    }
}
