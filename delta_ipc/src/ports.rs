//! The ports of each role: `open_*_ports(node)` is the one call every process makes, so they all
//! open the same services with the same settings.

use core::cell::Cell;
use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;

use crate::payload::{
    ControllerState, Event, GatedTorque, SensorSample, SetPublished, SupervisorState, TorqueCmd,
};
use crate::services::{
    EventService, Ipc, OpenError, Peers, Pub, PubSubService, Role, SendError, StackNode, Sub,
    Topic, WaitError, subscriber_count, wait_until,
};

/// A published topic: its service (for connection counts), the publisher and its count of
/// the samples it published ([`Outgoing::send`]).
#[derive(Debug)]
pub struct Outgoing<T: crate::services::Payload> {
    /// The opened service.
    pub service: PubSubService<T>,
    /// The publisher.
    pub publisher: Pub<T>,
    /// The topic.
    pub topic: Topic,
    /// Samples published so far (the last `published` sent).
    published: Cell<u64>,
}

/// A subscribed topic.
#[derive(Debug)]
pub struct Incoming<T: crate::services::Payload> {
    /// The opened service.
    pub service: PubSubService<T>,
    /// The subscriber.
    pub subscriber: Sub<T>,
    /// The topic.
    pub topic: Topic,
}

/// An event service with the port of this process.
#[derive(Debug)]
pub struct Wake<P: core::fmt::Debug> {
    /// The opened service.
    pub service: EventService,
    /// The notifier or listener.
    pub port: P,
}

/// Opens `topic` on `node` and creates a publisher on it.
pub fn outgoing<T: crate::services::Payload>(
    node: &StackNode,
    topic: Topic,
) -> Result<Outgoing<T>, OpenError> {
    let service = node.open_topic::<T>(topic)?;
    let publisher = node.publisher(&service, topic)?;
    Ok(Outgoing {
        service,
        publisher,
        topic,
        published: Cell::new(0),
    })
}

/// Opens `topic` on `node` and creates a subscriber on it.
pub fn incoming<T: crate::services::Payload>(
    node: &StackNode,
    topic: Topic,
) -> Result<Incoming<T>, OpenError> {
    let service = node.open_topic::<T>(topic)?;
    let subscriber = node.subscriber(&service, topic)?;
    Ok(Incoming {
        service,
        subscriber,
        topic,
    })
}

/// Opens the event service of `topic` and creates a notifier on it.
pub fn notifier(node: &StackNode, topic: Topic) -> Result<Wake<Notifier<Ipc>>, OpenError> {
    let service = node.open_event(topic)?;
    let port = node.notifier(&service, topic)?;
    Ok(Wake { service, port })
}

/// Opens the event service of `topic` and creates a listener on it.
pub fn listener(node: &StackNode, topic: Topic) -> Result<Wake<Listener<Ipc>>, OpenError> {
    let service = node.open_event(topic)?;
    let port = node.listener(&service, topic)?;
    Ok(Wake { service, port })
}

impl<T: crate::services::Payload + SetPublished> Outgoing<T> {
    /// Publishes `value` with the next `published` count ([`crate::PublishedCount`]) and
    /// notifies `notifier` if given; returns how many subscribers got it. The count goes up
    /// only when the sample was handed to iceoryx2, whether or not every subscriber had room
    /// for it: a subscriber that sees it jump lost the samples in between. No allocation.
    pub fn send(&self, notifier: Option<&Notifier<Ipc>>, mut value: T) -> Result<usize, SendError> {
        let n = self.published.get() + 1;
        value.set_published(n);
        let delivered = crate::services::publish(&self.publisher, notifier, value)?;
        self.published.set(n);
        Ok(delivered)
    }

    /// Samples published so far.
    pub fn published(&self) -> u64 {
        self.published.get()
    }
}

impl<T: crate::services::Payload> Outgoing<T> {
    /// Waits until the topic has the subscribers `peers` expects.
    pub fn wait_for_subscribers(&self, peers: Peers, timeout: Duration) -> Result<(), WaitError> {
        let want = peers.subscribers(self.topic);
        wait_until(timeout, || subscriber_count(&self.service) >= want, "").map_err(|e| match e {
            WaitError::NotReady { waited_ms, .. } => WaitError::PeersMissing {
                topic: self.topic,
                have: subscriber_count(&self.service),
                want,
                waited_ms,
            },
            other => other,
        })
    }
}

/// Ports of the plant (or a hardware driver).
#[derive(Debug)]
pub struct PlantPorts {
    /// Publishes `sensor`.
    pub sensor: Outgoing<SensorSample>,
    /// Notifies `sensor/ready`.
    pub sensor_ready: Wake<Notifier<Ipc>>,
    /// Receives `torque`.
    pub torque: Incoming<GatedTorque>,
    /// Listens on `torque/ready`.
    pub torque_ready: Wake<Listener<Ipc>>,
}

/// Opens the plant's ports.
pub fn open_plant_ports(node: &StackNode) -> Result<PlantPorts, OpenError> {
    Ok(PlantPorts {
        torque: incoming(node, Topic::Torque)?,
        torque_ready: listener(node, Topic::Torque)?,
        sensor: outgoing(node, Topic::Sensor)?,
        sensor_ready: notifier(node, Topic::Sensor)?,
    })
}

/// Ports of the controller.
#[derive(Debug)]
pub struct ControllerPorts {
    /// Receives `sensor`.
    pub sensor: Incoming<SensorSample>,
    /// Listens on `sensor/ready`.
    pub sensor_ready: Wake<Listener<Ipc>>,
    /// Publishes `torque_cmd`.
    pub torque_cmd: Outgoing<TorqueCmd>,
    /// Notifies `torque_cmd/ready`.
    pub torque_cmd_ready: Wake<Notifier<Ipc>>,
    /// Publishes `controller_state`.
    pub state: Outgoing<ControllerState>,
    /// Listens for the gate's park request (`<instance>/park`, [`crate::control`]).
    pub park: Wake<Listener<Ipc>>,
}

/// Opens the controller's ports.
pub fn open_controller_ports(node: &StackNode) -> Result<ControllerPorts, OpenError> {
    Ok(ControllerPorts {
        sensor: incoming(node, Topic::Sensor)?,
        sensor_ready: listener(node, Topic::Sensor)?,
        torque_cmd: outgoing(node, Topic::TorqueCmd)?,
        torque_cmd_ready: notifier(node, Topic::TorqueCmd)?,
        state: outgoing(node, Topic::ControllerState)?,
        park: node.park_listener()?,
    })
}

/// Ports of the supervisor.
#[derive(Debug)]
pub struct SupervisorPorts {
    /// Receives `torque_cmd`.
    pub torque_cmd: Incoming<TorqueCmd>,
    /// Listens on `torque_cmd/ready`.
    pub torque_cmd_ready: Wake<Listener<Ipc>>,
    /// Receives `sensor` (the latest q for the safe stop).
    pub sensor: Incoming<SensorSample>,
    /// Listens on `sensor/ready` (drives the safe stop).
    pub sensor_ready: Wake<Listener<Ipc>>,
    /// Receives `controller_state` (metrics).
    pub controller_state: Incoming<ControllerState>,
    /// Publishes `torque`.
    pub torque: Outgoing<GatedTorque>,
    /// Notifies `torque/ready`.
    pub torque_ready: Wake<Notifier<Ipc>>,
    /// Publishes `supervisor_state`.
    pub state: Outgoing<SupervisorState>,
    /// Publishes `events`.
    pub events: Outgoing<Event>,
    /// Listens on the control input (`delta_ipc::control`: stop, e-stop).
    pub control: Wake<Listener<Ipc>>,
    /// Asks the controller to park (`<instance>/park`, [`crate::control`]).
    pub park: Wake<Notifier<Ipc>>,
}

impl SupervisorPorts {
    /// Connects the gate's notifiers to every listener there is now. iceoryx2 connects a
    /// notifier lazily, at its first notification after a listener appeared, and allocates
    /// doing so (a socket name, a path hash): the park request is first sent on a stop path,
    /// long after start-up. The gate calls this once every child is up, before its loop is
    /// armed, so that no stop or fault path allocates (`DELTA_ALLOC_TRACE=1` found it).
    /// The first of the gate's peers not there yet (`None`: all are): a subscriber of each
    /// of its publishers (`peers` says whether the recorder takes part) and a listener of each
    /// of its notifiers. The gate waits for all before it arms: a listener created after
    /// [`Self::connect_notifiers`] would be connected at the first notification, which
    /// allocates; the controller opens its park listener last, and a loaded machine let a
    /// run's gate arm before it (the park request, on the stop path, then allocated 15 times).
    pub fn missing_peer(&self, peers: crate::Peers) -> Option<&'static str> {
        use crate::services::{listener_count, subscriber_count};
        if subscriber_count(&self.torque.service) < peers.subscribers(Topic::Torque) {
            return Some("a subscriber of 'torque' (the plant)");
        }
        if listener_count(&self.torque_ready.service) < 1 {
            return Some("a listener of 'torque/ready' (the plant)");
        }
        if listener_count(&self.park.service) < 1 {
            return Some("a listener of 'park' (the controller)");
        }
        if subscriber_count(&self.state.service) < peers.subscribers(Topic::SupervisorState) {
            return Some("a subscriber of 'supervisor_state' (the recorder)");
        }
        if subscriber_count(&self.events.service) < peers.subscribers(Topic::Events) {
            return Some("a subscriber of 'events' (the recorder)");
        }
        None
    }

    pub fn connect_notifiers(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.park.port.update_connections();
        let _ = self.torque_ready.port.update_connections();
    }
}

/// Opens the supervisor's ports.
pub fn open_supervisor_ports(node: &StackNode) -> Result<SupervisorPorts, OpenError> {
    Ok(SupervisorPorts {
        torque_cmd: incoming(node, Topic::TorqueCmd)?,
        torque_cmd_ready: listener(node, Topic::TorqueCmd)?,
        sensor: incoming(node, Topic::Sensor)?,
        sensor_ready: listener(node, Topic::Sensor)?,
        controller_state: incoming(node, Topic::ControllerState)?,
        torque: outgoing(node, Topic::Torque)?,
        torque_ready: notifier(node, Topic::Torque)?,
        state: outgoing(node, Topic::SupervisorState)?,
        events: outgoing(node, Topic::Events)?,
        control: node.control_listener()?,
        park: node.park_notifier()?,
    })
}

/// Ports of the recorder: a subscriber on every topic, with the recorder's buffer.
#[derive(Debug)]
pub struct RecorderPorts {
    /// `sensor`.
    pub sensor: Incoming<SensorSample>,
    /// `torque_cmd`.
    pub torque_cmd: Incoming<TorqueCmd>,
    /// `torque`.
    pub torque: Incoming<GatedTorque>,
    /// `controller_state`.
    pub controller_state: Incoming<ControllerState>,
    /// `supervisor_state`.
    pub supervisor_state: Incoming<SupervisorState>,
    /// `events`.
    pub events: Incoming<Event>,
}

/// Opens the recorder's ports (the node must have [`Role::Recorder`] for the large buffers).
pub fn open_recorder_ports(node: &StackNode) -> Result<RecorderPorts, OpenError> {
    debug_assert_eq!(node.role(), Role::Recorder);
    Ok(RecorderPorts {
        sensor: incoming(node, Topic::Sensor)?,
        torque_cmd: incoming(node, Topic::TorqueCmd)?,
        torque: incoming(node, Topic::Torque)?,
        controller_state: incoming(node, Topic::ControllerState)?,
        supervisor_state: incoming(node, Topic::SupervisorState)?,
        events: incoming(node, Topic::Events)?,
    })
}
