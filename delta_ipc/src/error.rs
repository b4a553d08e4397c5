//! The errors of the contract: one small `Copy` enum per operation ([`OpenError`] for nodes,
//! services and ports, [`SendError`] for publishing, [`WaitError`] for waiting on peers), and
//! [`IpcError`], which is any of them. No variant holds a `String`: nothing is formatted or
//! allocated when an error is made (on the real-time path a failed publish costs no
//! allocation); the message is built only when it is displayed.

use core::fmt;

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::listener::ListenerCreateError;
use iceoryx2::port::notifier::{NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::prelude::SemanticStringError;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use thiserror::Error;

use crate::topics::{Role, Topic};

/// Longest instance name (`delta_core::config::validate_instance_name`), bytes.
pub const MAX_INSTANCE_LEN: usize = 48;

/// A validated instance name, stored inline (`Copy`, for the errors).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct InstanceName {
    bytes: [u8; MAX_INSTANCE_LEN],
    len: u8,
}

impl InstanceName {
    /// `name` if it is at most [`MAX_INSTANCE_LEN`] bytes (a validated instance name is);
    /// longer names are cut at a character boundary.
    pub fn new(name: &str) -> Self {
        let mut end = name.len().min(MAX_INSTANCE_LEN);
        while !name.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0u8; MAX_INSTANCE_LEN];
        bytes[..end].copy_from_slice(&name.as_bytes()[..end]);
        Self {
            bytes,
            len: end as u8,
        }
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        core::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("?")
    }
}

impl fmt::Debug for InstanceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl fmt::Display for InstanceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What an [`OpenError::Iceoryx`] was about: the node, a topic's service, or its event
/// service (`<instance>/<topic>/ready`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// The node `<instance>.<role>`.
    Node(Role),
    /// The publish-subscribe service `<instance>/<topic>`.
    Topic(Topic),
    /// The event service `<instance>/<topic>/ready`.
    Event(Topic),
    /// The control event service `<instance>/control` (stop, e-stop).
    Control,
    /// The gate's park request to the controller, `<instance>/park`.
    Park,
}

/// The name of `at` in `instance`, for messages.
struct Named(InstanceName, Endpoint);

impl fmt::Display for Named {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.1 {
            Endpoint::Node(r) => write!(f, "{}.{}", self.0, r.as_str()),
            Endpoint::Topic(t) => write!(f, "{}/{}", self.0, t.as_str()),
            Endpoint::Event(t) => write!(f, "{}/{}/ready", self.0, t.as_str()),
            Endpoint::Control => write!(f, "{}/control", self.0),
            Endpoint::Park => write!(f, "{}/park", self.0),
        }
    }
}

/// iceoryx2's own error behind an [`OpenError::Iceoryx`] (all of them are `Copy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IceoryxCause {
    /// A node name iceoryx2 refused.
    Name(SemanticStringError),
    /// A service name iceoryx2 refused.
    ServiceName(iceoryx2::service::service_name::ServiceNameError),
    /// Creating the node.
    Node(NodeCreationFailure),
    /// Opening a publish-subscribe service.
    PubSub(PublishSubscribeOpenOrCreateError),
    /// Opening an event service.
    Event(EventOpenOrCreateError),
    /// Creating a publisher.
    Publisher(PublisherCreateError),
    /// Creating a subscriber.
    Subscriber(SubscriberCreateError),
    /// Creating a notifier.
    Notifier(NotifierCreateError),
    /// Creating a listener.
    Listener(ListenerCreateError),
}

/// Why a node, a service or a port could not be opened (start-up).
#[derive(Debug, Error, Clone, Copy, PartialEq, Eq)]
pub enum OpenError {
    /// The instance name is not 1 to 48 characters of `[A-Za-z0-9_-]`.
    #[error("instance name must be 1 to 48 characters of [A-Za-z0-9_-], got {0:?}")]
    InvalidInstance(InstanceName),
    /// A service exists with another payload layout: a process built from another version.
    #[error(
        "service '{instance}/{topic}' exists with another payload layout: this process expects \
         type '{}' ({} bytes). A process built from another version of delta-rt is using \
         instance '{instance}': stop it, or run with another --instance",
        topic.type_name(),
        topic.payload_size()
    )]
    IncompatibleTypes {
        /// The instance.
        instance: InstanceName,
        /// The topic.
        topic: Topic,
    },
    /// A service exists with other settings (buffer sizes, overflow, limits).
    #[error(
        "service '{instance}/{topic}' exists with other settings ({cause:?}): another stack \
         with a different configuration is using this instance name; use another --instance"
    )]
    IncompatibleSettings {
        /// The instance.
        instance: InstanceName,
        /// The topic.
        topic: Topic,
        /// What differs.
        cause: PublishSubscribeOpenError,
    },
    /// A service exists with room for more (or fewer) publishers than the stack's: on
    /// `torque`, a process created it first so that it could publish next to the gate.
    #[error(
        "service '{instance}/{topic}' exists allowing {allowed} publisher(s), this process \
         expects exactly {expected}: another process created it (on 'torque' only the \
         supervisor's gate may publish); stop it, or run with another --instance"
    )]
    PublisherLimit {
        /// The instance.
        instance: InstanceName,
        /// The topic.
        topic: Topic,
        /// Publishers the existing service allows.
        allowed: usize,
        /// Publishers the stack's services allow on this topic.
        expected: usize,
    },
    /// Every publisher the service allows exists: this process may not publish on it (on
    /// `torque`, the supervisor's gate holds the only one).
    #[error(
        "refused: service '{instance}/{topic}' already has the {allowed} publisher(s) it \
         allows; on 'torque' only the supervisor's gate publishes gated torques"
    )]
    PublisherTaken {
        /// The instance.
        instance: InstanceName,
        /// The topic.
        topic: Topic,
        /// Publishers the service allows.
        allowed: usize,
    },
    /// Any other failure of iceoryx2.
    #[error("iceoryx2 failure on '{}' while {action}: {cause:?}", Named(*instance, *at))]
    Iceoryx {
        /// The instance.
        instance: InstanceName,
        /// The node or service.
        at: Endpoint,
        /// What we were doing.
        action: &'static str,
        /// iceoryx2's error.
        cause: IceoryxCause,
    },
}

/// Why a publication failed (the real-time path: no allocation).
#[derive(Debug, Error, Clone, Copy, PartialEq, Eq)]
pub enum SendError {
    /// iceoryx2 could not send the sample.
    #[error("publishing failed: {0:?}")]
    Publish(iceoryx2::port::SendError),
    /// iceoryx2 could not notify the listeners.
    #[error("notifying failed: {0:?}")]
    Notify(NotifierNotifyError),
}

/// Why a wait for peers ended without them (start-up; the lockstep receive returns its own
/// `Err(())`, the caller knows what timed out).
#[derive(Debug, Error, Clone, Copy, PartialEq, Eq)]
pub enum WaitError {
    /// A topic did not get the subscribers its publisher waits for.
    #[error(
        "timed out after {waited_ms} ms waiting for peers: topic '{}' has {have} of {want} \
         subscribers",
        topic.as_str()
    )]
    PeersMissing {
        /// The topic.
        topic: Topic,
        /// Subscribers it had at the end.
        have: usize,
        /// Subscribers it waited for.
        want: usize,
        /// How long we waited, ms.
        waited_ms: u64,
    },
    /// Something else did not become ready.
    #[error("timed out after {waited_ms} ms waiting for peers: {what}")]
    NotReady {
        /// What was waited for.
        what: &'static str,
        /// How long we waited, ms.
        waited_ms: u64,
    },
    /// The plant found no single publisher of the supervisor's gate on `torque`
    /// ([`crate::origin::wait_for_gate_publisher`]).
    #[error(
        "timed out after {waited_ms} ms waiting for the supervisor's gate on 'torque': \
         {candidates} publisher(s) of its node, exactly one needed (the plant applies torques \
         from the gate's publisher only)"
    )]
    GateNotFound {
        /// Publishers of the gate's node found at the end.
        candidates: usize,
        /// How long we waited, ms.
        waited_ms: u64,
    },
    /// No single publisher of the expected process was found on a topic
    /// ([`crate::origin::wait_for_publisher`]; the gate's check of `torque_cmd`).
    #[error(
        "timed out after {waited_ms} ms waiting for the controller's publisher on \
         'torque_cmd': {candidates} publisher(s) of its node, exactly one needed (the gate \
         applies commands from the controller's publisher only)"
    )]
    PublisherNotFound {
        /// Publishers of the node found at the end.
        candidates: usize,
        /// How long we waited, ms.
        waited_ms: u64,
    },
    /// A stop was requested while waiting.
    #[error("stop requested")]
    StopRequested,
}

/// Any error of the contract.
#[derive(Debug, Error, Clone, Copy, PartialEq, Eq)]
pub enum IpcError {
    /// Opening.
    #[error(transparent)]
    Open(#[from] OpenError),
    /// Publishing.
    #[error(transparent)]
    Send(#[from] SendError),
    /// Waiting for peers.
    #[error(transparent)]
    Wait(#[from] WaitError),
}

/// `From<OpenError>`, `From<SendError>` and `From<WaitError>` for an error type with a
/// `From<IpcError>` (e.g. a thiserror variant `Ipc(#[from] IpcError)`), so that `?` works on
/// every operation of the contract: `delta_ipc::ipc_error_from!(MyError);`.
#[macro_export]
macro_rules! ipc_error_from {
    ($t:ty) => {
        impl From<$crate::OpenError> for $t {
            fn from(e: $crate::OpenError) -> Self {
                Self::from($crate::IpcError::from(e))
            }
        }
        impl From<$crate::SendError> for $t {
            fn from(e: $crate::SendError) -> Self {
                Self::from($crate::IpcError::from(e))
            }
        }
        impl From<$crate::WaitError> for $t {
            fn from(e: $crate::WaitError) -> Self {
                Self::from($crate::IpcError::from(e))
            }
        }
    };
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_instance_name_is_stored_inline_expect_it_read_back() {
        let sut = InstanceName::new("t123-4-ext_plant");
        assert_eq!(sut.as_str(), "t123-4-ext_plant");
        assert_eq!(
            InstanceName::new(&"x".repeat(60)).as_str().len(),
            MAX_INSTANCE_LEN
        );
    }

    #[test]
    fn when_types_differ_expect_the_message_to_name_service_and_instance() {
        let sut = OpenError::IncompatibleTypes {
            instance: InstanceName::new("demo"),
            topic: Topic::Sensor,
        };
        let text = sut.to_string();
        assert!(text.contains("service 'demo/sensor' exists with another payload layout"));
        assert!(text.contains("delta_rt.SensorSample.v3"), "{text}");
        assert!(text.contains("instance 'demo'"), "{text}");
    }

    #[test]
    fn when_errors_are_made_expect_them_copy_and_small() {
        fn is_copy<T: Copy>() {}
        is_copy::<OpenError>();
        is_copy::<SendError>();
        is_copy::<WaitError>();
        is_copy::<IpcError>();
        assert!(size_of::<SendError>() <= 16, "{}", size_of::<SendError>());
        assert!(size_of::<WaitError>() <= 40, "{}", size_of::<WaitError>());
    }
}
