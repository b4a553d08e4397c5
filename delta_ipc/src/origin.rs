//! Who sent a sample, and which publisher is the supervisor's gate (issue 13: the plant
//! trusts only the gate) or the controller (issue 23: the gate trusts only the controller).
//!
//! iceoryx2 tells a subscriber which publisher each sample came from: `Sample::origin()`, the
//! publisher's system-wide id, which the subscriber takes from its own connection to that
//! publisher (the connection the sample was received on), not from anything the sender wrote
//! into the sample or its header. A service also lists its publishers with the node each one
//! belongs to (`PublisherDetails::node_id`), and a node id carries the process id of its
//! creator.
//!
//! How the plant learns the gate's publisher ([`wait_for_gate_publisher`]): before its loop it
//! looks for the publishers of `torque` whose node is named `<instance>.supervisor` and, when
//! the plant was started by the supervisor ([`GateIdentity::in_process`]: the plant's parent
//! process), whose node was created by that process. Exactly one must match (it waits for it,
//! bounded: an external plant may start before the supervisor); its id is pinned for the whole
//! run. The service allows one publisher and the supervisor creates it before it starts the
//! plant, so in a real run that is the only publisher there is; the check by name and process
//! keeps the plant safe when the service limit does not hold (a test configuration with a spare
//! publisher, or a publisher that connected before the plant started). A gate that restarts
//! gets a new id: its torques are refused, which is the safe side.
//!
//! The gate pins the controller's publisher of `torque_cmd` the same way
//! ([`PublisherIdentity::of_role`] with [`Role::Controller`], in the controller process the
//! supervisor started, [`wait_for_publisher`]), and the recorder asks of each new origin
//! whether it is the stack's own writer ([`PublisherIdentity::owns`]).

use core::fmt;
use core::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use crate::error::WaitError;
use crate::services::{Payload, Pub, PubSubService, node_name};
pub use crate::topics::Received;
use crate::topics::{Ipc, Role};

/// The system-wide id of a publisher (iceoryx2's `UniquePublisherId`, by its raw value, so
/// that it is `Copy`, comparable and can be made in tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PublisherId(u128);

impl PublisherId {
    /// The id with raw value `raw` (tests, logs).
    pub const fn from_raw(raw: u128) -> Self {
        Self(raw)
    }

    /// The raw value.
    pub const fn raw(self) -> u128 {
        self.0
    }

    /// The publisher `sample` was received from (iceoryx2's connection, not the sample's
    /// contents). No allocation: called on the real-time path.
    pub fn of_sample<T: Payload>(sample: &Received<T>) -> Self {
        Self(sample.origin().value())
    }

    /// The id of one of our own publishers.
    pub fn of_publisher<T: Payload>(publisher: &Pub<T>) -> Self {
        Self(publisher.id().value())
    }
}

impl fmt::Display for PublisherId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:x}", self.0)
    }
}

/// Which publisher of a topic belongs to one process of the stack: the one of the node
/// `<instance>.<role>`, created by process `pid` when given.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PublisherIdentity {
    node_name: String,
    pid: Option<u32>,
}

/// Which publisher of `torque` is the supervisor's gate ([`GateIdentity::of_instance`]).
pub type GateIdentity = PublisherIdentity;

impl PublisherIdentity {
    /// The gate of `instance`: the publisher of the node `<instance>.supervisor`.
    pub fn of_instance(instance: &str) -> Self {
        Self::of_role(instance, Role::Supervisor)
    }

    /// The publisher of the node `<instance>.<role>`.
    pub fn of_role(instance: &str, role: Role) -> Self {
        Self {
            node_name: node_name(instance, role),
            pid: None,
        }
    }

    /// ...whose node was created by process `pid` (a plant the supervisor started: its parent
    /// process, `std::os::unix::process::parent_id()`).
    pub fn in_process(mut self, pid: u32) -> Self {
        self.pid = Some(pid);
        self
    }

    /// The gate's node name.
    pub fn node_name(&self) -> &str {
        &self.node_name
    }

    /// The process the gate's node must belong to, if any.
    pub fn pid(&self) -> Option<u32> {
        self.pid
    }

    /// True when `id` is a publisher of `service` now, of this identity's node. Allocates
    /// (iceoryx2's lists): not for the real-time path.
    pub fn owns<T: Payload>(&self, service: &PubSubService<T>, id: PublisherId) -> bool {
        let mut node = None;
        service.dynamic_config().list_publishers(|d| {
            if d.publisher_id.value() == id.0 {
                node = Some(d.node_id);
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        node.is_some_and(|n| self.is_gate_node(&n))
    }

    /// True when the node `node_id` (alive, as listed now) is this identity's.
    fn is_gate_node(&self, node_id: &iceoryx2::identifiers::UniqueNodeId) -> bool {
        let pid_ok = self.pid.is_none_or(|want| {
            node_id
                .pid::<Ipc>()
                .is_ok_and(|p| u32::try_from(p.value()) == Ok(want))
        });
        if !pid_ok {
            return false;
        }
        let mut named = false;
        let _ = Node::<Ipc>::list(crate::services::iceoryx_config(), |state| {
            if let NodeState::Alive(view) = &state
                && view.id() == node_id
            {
                named = view
                    .details()
                    .as_ref()
                    .is_some_and(|d| d.name().as_str() == self.node_name);
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        named
    }
}

/// The publishers of `service` that are `gate`'s ([`PublisherIdentity`]), now. Allocates
/// (start-up only).
pub fn gate_publishers<T: Payload>(
    service: &PubSubService<T>,
    gate: &PublisherIdentity,
) -> Vec<PublisherId> {
    let mut all = Vec::new();
    service.dynamic_config().list_publishers(|d| {
        all.push((PublisherId(d.publisher_id.value()), d.node_id));
        CallbackProgression::Continue
    });
    all.into_iter()
        .filter(|(_, node)| gate.is_gate_node(node))
        .map(|(id, _)| id)
        .collect()
}

/// Waits (polling every 1 ms, honouring stop requests) until exactly one publisher of
/// `service` is the gate's, and returns its id; [`WaitError::GateNotFound`] after `timeout`
/// (none, or more than one: the plant cannot tell which to trust).
pub fn wait_for_gate_publisher<T: Payload>(
    service: &PubSubService<T>,
    gate: &GateIdentity,
    timeout: Duration,
) -> Result<PublisherId, WaitError> {
    wait_for_publisher(service, gate, timeout).map_err(|e| match e {
        WaitError::PublisherNotFound {
            candidates,
            waited_ms,
        } => WaitError::GateNotFound {
            candidates,
            waited_ms,
        },
        other => other,
    })
}

/// Waits (polling every 1 ms, honouring stop requests) until exactly one publisher of
/// `service` is `who`'s, and returns its id; [`WaitError::PublisherNotFound`] after `timeout`
/// (none, or more than one: nobody can tell which to trust).
pub fn wait_for_publisher<T: Payload>(
    service: &PubSubService<T>,
    who: &PublisherIdentity,
    timeout: Duration,
) -> Result<PublisherId, WaitError> {
    let mut found = Vec::new();
    let waited = crate::services::wait_until(
        timeout,
        || {
            found = gate_publishers(service, who);
            found.len() == 1
        },
        "",
    );
    match waited {
        Ok(()) => Ok(found[0]),
        Err(WaitError::NotReady { waited_ms, .. }) => Err(WaitError::PublisherNotFound {
            candidates: found.len(),
            waited_ms,
        }),
        Err(other) => Err(other),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::payload::GatedTorque;
    use crate::services::{IpcSettings, StackNode, Topic, create_publisher};
    use delta_core::config::ClockMode;

    fn settings(instance: &str, spare: bool) -> IpcSettings {
        IpcSettings {
            instance: instance.into(),
            clock: ClockMode::Lockstep,
            recorder_buffer_samples: 64,
            torque_spare_publisher: spare,
            torque_cmd_spare_publisher: false,
        }
    }

    fn instance(tag: &str) -> String {
        format!("ut{}-{tag}", std::process::id())
    }

    #[test]
    fn when_a_second_process_publishes_on_torque_expect_only_the_supervisors_publisher_is_the_gate()
    {
        let inst = instance("origin-gate");
        let s = settings(&inst, true);
        let gate_node = StackNode::new(&s, Role::Supervisor).unwrap();
        let gate_svc = gate_node.open_topic::<GatedTorque>(Topic::Torque).unwrap();
        let gate_pub = gate_node.publisher(&gate_svc, Topic::Torque).unwrap();
        let rogue_node = StackNode::new(&s, Role::Probe).unwrap();
        let rogue_svc = rogue_node.open_topic::<GatedTorque>(Topic::Torque).unwrap();
        let rogue_pub = rogue_node.publisher(&rogue_svc, Topic::Torque).unwrap();
        let plant_node = StackNode::new(&s, Role::Plant).unwrap();
        let svc = plant_node.open_topic::<GatedTorque>(Topic::Torque).unwrap();
        let sub = plant_node.subscriber(&svc, Topic::Torque).unwrap();

        let me = std::process::id();
        let gate = GateIdentity::of_instance(&inst).in_process(me);
        let found = wait_for_gate_publisher(&svc, &gate, Duration::from_secs(2)).unwrap();
        assert_eq!(found, PublisherId::of_publisher(&gate_pub));
        assert_ne!(found, PublisherId::of_publisher(&rogue_pub));

        // The origin of each received sample is the publisher it came from, whatever it says.
        rogue_pub.send_copy(GatedTorque::default()).unwrap();
        gate_pub.send_copy(GatedTorque::default()).unwrap();
        let a = sub.receive().unwrap().unwrap();
        let b = sub.receive().unwrap().unwrap();
        let origins = [PublisherId::of_sample(&a), PublisherId::of_sample(&b)];
        assert!(
            origins.contains(&found) && origins.contains(&PublisherId::of_publisher(&rogue_pub))
        );

        // A gate required in another process is not found: no candidate, bounded wait.
        let elsewhere = GateIdentity::of_instance(&inst).in_process(me + 1);
        let err = wait_for_gate_publisher(&svc, &elsewhere, Duration::from_millis(20)).unwrap_err();
        assert!(
            matches!(err, WaitError::GateNotFound { candidates: 0, .. }),
            "{err}"
        );
    }

    #[test]
    fn when_the_gate_holds_the_torque_publisher_expect_a_second_one_refused_naming_the_service() {
        let inst = instance("origin-taken");
        let s = settings(&inst, false);
        let gate_node = StackNode::new(&s, Role::Supervisor).unwrap();
        let svc = gate_node.open_topic::<GatedTorque>(Topic::Torque).unwrap();
        let _gate_pub = gate_node.publisher(&svc, Topic::Torque).unwrap();
        let rogue_node = StackNode::new(&s, Role::Probe).unwrap();
        let rogue_svc = rogue_node.open_topic::<GatedTorque>(Topic::Torque).unwrap();
        let err = create_publisher(&s, &rogue_svc, Topic::Torque).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(err, crate::OpenError::PublisherTaken { allowed: 1, .. })
                && text.contains(&format!("'{inst}/torque'")),
            "{text}"
        );
    }

    #[test]
    fn when_torque_was_created_with_room_for_two_publishers_expect_the_stack_refuses_it() {
        let inst = instance("origin-limit");
        let spare = settings(&inst, true);
        let first = StackNode::new(&spare, Role::Probe).unwrap();
        let _held = first.open_topic::<GatedTorque>(Topic::Torque).unwrap();
        let stack = StackNode::new(&settings(&inst, false), Role::Supervisor).unwrap();
        let err = stack.open_topic::<GatedTorque>(Topic::Torque).unwrap_err();
        assert!(
            matches!(
                err,
                crate::OpenError::PublisherLimit {
                    allowed: 2,
                    expected: 1,
                    ..
                }
            ),
            "{err}"
        );
        assert!(
            err.to_string().contains(&format!("'{inst}/torque'")),
            "{err}"
        );
    }
}
