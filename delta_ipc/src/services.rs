//! Service names, per-topic settings, and the ports of each role, opened the same way by every
//! process ([`StackNode`] + `open_*_ports`).
//!
//! Settings, chosen on purpose (docs/PLATFORM.md: the iceoryx2 defaults drop silently):
//! - **No safe overflow** on any topic: a full subscriber buffer never silently replaces the
//!   oldest sample. What happens instead is the publisher's backpressure strategy, chosen per
//!   clock mode ([`backpressure_for`]): in `lockstep` the publisher waits until delivered
//!   (`RetryUntilDelivered`: nothing is ever lost, runs stay bit-for-bit deterministic); in
//!   `realtime` it discards the sample for that one full subscriber (`DiscardData`: a slow
//!   reader never blocks the real-time loop). Either way every receiver counts `seq` gaps
//!   ([`crate::SeqTracker`]), so every drop is counted.
//! - Subscriber buffers: the real-time readers drain every cycle and keep small buffers
//!   ([`buffer_for`]); the recorder asks for `recorder.buffer_samples`; the services allow up
//!   to [`max_buffer_size`].
//! - History 0, 8 subscribers per topic. Publishers ([`max_publishers_for`]): **exactly one
//!   on every topic**, its writer: the gate on `torque`, the controller on `torque_cmd`
//!   (issues 13 and 23: a second publisher is refused when it connects,
//!   [`OpenError::PublisherTaken`], and a service created by someone else with room for more
//!   is refused when it is opened, [`OpenError::PublisherLimit`]). A test probe gets a spare
//!   on `torque` or `torque_cmd` only under a `fault_injection` key. The plant also trusts only
//!   the gate's publisher, and the gate only the controller's, sample by sample
//!   ([`crate::origin`]).
//! - Wake-ups: the topics `sensor`, `torque_cmd` and `torque` each have an event service
//!   `<instance>/<topic>/ready`, notified after every publish.
//! - Every node is created with iceoryx2's signal handling disabled (see [`crate::stop`]),
//!   after removing the resources of dead nodes (`kill -9` leftovers): [`cleanup_dead_nodes`].

use core::fmt::Debug;
use core::time::Duration;

use delta_core::config::{ClockMode, validate_instance_name};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};

use crate::error::{Endpoint, IceoryxCause, InstanceName};
pub use crate::error::{IpcError, OpenError, SendError, WaitError};
pub use crate::topics::{Role, Topic};

/// The service type of the whole stack (inter-process, ports used from one thread).
pub use crate::topics::Ipc;
/// A publisher of the stack.
pub type Pub<T> = Publisher<Ipc, T, ()>;
/// A subscriber of the stack.
pub type Sub<T> = Subscriber<Ipc, T, ()>;
/// A port factory (opened service) of the stack.
pub type PubSubService<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;
/// An opened event service.
pub type EventService = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// What a payload type must be (the bounds iceoryx2 needs, in one name).
pub trait Payload: Debug + Copy + ZeroCopySend + 'static {}
impl<T: Debug + Copy + ZeroCopySend + 'static> Payload for T {}

fn iox(
    instance: &str,
    at: Endpoint,
    action: &'static str,
    cause: impl Into<IceoryxCause>,
) -> OpenError {
    OpenError::Iceoryx {
        instance: InstanceName::new(instance),
        at,
        action,
        cause: cause.into(),
    }
}

macro_rules! cause_from {
    ($($variant:ident($t:ty)),* $(,)?) => {
        $(impl From<$t> for IceoryxCause {
            fn from(e: $t) -> Self {
                IceoryxCause::$variant(e)
            }
        })*
    };
}

cause_from!(
    Name(iceoryx2::prelude::SemanticStringError),
    ServiceName(iceoryx2::service::service_name::ServiceNameError),
    Node(iceoryx2::node::NodeCreationFailure),
    PubSub(PublishSubscribeOpenOrCreateError),
    Event(EventOpenOrCreateError),
    Publisher(iceoryx2::port::publisher::PublisherCreateError),
    Subscriber(iceoryx2::port::subscriber::SubscriberCreateError),
    Notifier(iceoryx2::port::notifier::NotifierCreateError),
    Listener(iceoryx2::port::listener::ListenerCreateError),
);

/// `<instance>/<topic>`.
pub fn service_name(instance: &str, topic: Topic) -> String {
    format!("{instance}/{}", topic.as_str())
}

/// `<instance>/<topic>/ready`: the event service notified after each publish on `topic`.
pub fn event_name(instance: &str, topic: Topic) -> String {
    format!("{instance}/{}/ready", topic.as_str())
}

/// What the contract needs to know of a stack's configuration: the instance, the clock mode
/// (the publishers' backpressure) and the recorder's buffer (the services' largest). The
/// runtime makes it from a `StackConfig` (`delta_rt::ipc_settings`); a driver may fill it in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcSettings {
    /// Prefix of every service name (`run.instance`).
    pub instance: String,
    /// Clock mode (`run.clock`): chooses the backpressure ([`backpressure_for`]).
    pub clock: ClockMode,
    /// The recorder's subscriber buffer, samples (`recorder.buffer_samples`).
    pub recorder_buffer_samples: usize,
    /// Test only (`fault_injection.torque_spare_publisher`): the `torque` service allows a
    /// second publisher besides the gate's, so that the plant's own check of the origin of
    /// each torque can be tested. `false` in every real run.
    pub torque_spare_publisher: bool,
    /// Test only (`fault_injection.torque_cmd_spare_publisher`): the `torque_cmd` service
    /// allows a second publisher besides the controller's, so that the gate's own check of
    /// the origin of each command can be tested. `false` in every real run.
    pub torque_cmd_spare_publisher: bool,
}

/// Publishers the `torque` service allows: one, the supervisor's gate.
pub const TORQUE_PUBLISHERS: usize = 1;

/// Publishers every topic allows in a real run: its one writer (the plant, the controller,
/// the gate). No spare: a second publisher is refused when it connects.
pub const TOPIC_PUBLISHERS: usize = 1;

/// Publishers the service of `topic` allows: [`TOPIC_PUBLISHERS`] ([`TORQUE_PUBLISHERS`] on
/// `torque`), one more on `torque` with [`IpcSettings::torque_spare_publisher`] and on
/// `torque_cmd` with [`IpcSettings::torque_cmd_spare_publisher`] (test settings only).
pub fn max_publishers_for(settings: &IpcSettings, topic: Topic) -> usize {
    match topic {
        Topic::Torque => TORQUE_PUBLISHERS + usize::from(settings.torque_spare_publisher),
        Topic::TorqueCmd => TOPIC_PUBLISHERS + usize::from(settings.torque_cmd_spare_publisher),
        _ => TOPIC_PUBLISHERS,
    }
}

/// The node name of `role` in `instance`: `<instance>.<role>`.
pub fn node_name(instance: &str, role: Role) -> String {
    format!("{instance}.{}", role.as_str())
}

/// Largest subscriber buffer a service allows (the recorder's, and at least the
/// supervisor's 256 controller states).
pub fn max_buffer_size(settings: &IpcSettings) -> usize {
    settings.recorder_buffer_samples.max(256)
}

/// The subscriber buffer of `role` on `topic`, samples.
pub fn buffer_for(settings: &IpcSettings, role: Role, topic: Topic) -> usize {
    match (role, topic) {
        (Role::Recorder, _) => max_buffer_size(settings),
        (Role::Controller, Topic::Sensor) => 2,
        // The supervisor's summary (RMSE) is computed from every controller state: keep a
        // quarter of a second, so a stall of the supervisor itself loses none of them.
        (Role::Supervisor, Topic::ControllerState) => 256,
        (_, _) => 8,
    }
}

/// The publishers' backpressure strategy for a clock mode (see the module docs).
pub fn backpressure_for(clock: ClockMode) -> BackpressureStrategy {
    match clock {
        ClockMode::Lockstep => BackpressureStrategy::RetryUntilDelivered,
        ClockMode::Realtime => BackpressureStrategy::DiscardData,
    }
}

/// The iceoryx2 configuration of every process of the stack, given in code (iceoryx2's
/// defaults: `/tmp/iceoryx2`, `/dev/shm/iox2_*`), never read from a file. iceoryx2's
/// `Config::global_config()` looks for `./config/iceoryx2.toml` under the working directory,
/// then the user's and `/etc/iceoryx2/`, and warns on every start that it found none: the
/// stack would behave differently from another directory, and every run printed a
/// third-party warning. Every node ([`StackNode::new`]) and every node listing uses this one.
pub fn iceoryx_config() -> &'static Config {
    static CONFIG: std::sync::OnceLock<Config> = std::sync::OnceLock::new();
    CONFIG.get_or_init(Config::default)
}

/// Removes the resources of dead nodes (processes killed with -9). Returns how many dead nodes
/// were cleaned and how many could not be.
pub fn cleanup_dead_nodes() -> (u64, u64) {
    let mut cleaned = 0;
    let mut failed = 0;
    let _ = Node::<Ipc>::list(iceoryx_config(), |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => cleaned += 1,
                Err(_) => failed += 1,
            }
        }
        CallbackProgression::Continue
    });
    (cleaned, failed)
}

/// The iceoryx2 node of one process of one stack instance.
#[derive(Debug)]
pub struct StackNode {
    node: Node<Ipc>,
    settings: IpcSettings,
    role: Role,
    /// Dead nodes cleaned when this node was created.
    pub dead_nodes_cleaned: u64,
}

impl StackNode {
    /// Cleans dead nodes, then creates the node `<instance>.<role>` (iceoryx2 signal handling
    /// disabled).
    pub fn new(settings: &IpcSettings, role: Role) -> Result<Self, OpenError> {
        let instance = &settings.instance;
        validate_instance_name(instance)
            .map_err(|_| OpenError::InvalidInstance(InstanceName::new(instance)))?;
        let at = Endpoint::Node(role);
        // iceoryx2's own log: errors only, unless IOX2_LOG_LEVEL says otherwise (its warnings
        // of a normal run are none: the config is given in code, `iceoryx_config`).
        iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error);
        let (cleaned, _failed) = cleanup_dead_nodes();
        let name_str = node_name(instance, role);
        let name: NodeName = name_str
            .as_str()
            .try_into()
            .map_err(|e| iox(instance, at, "naming the node", e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(iceoryx_config())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| iox(instance, at, "creating the node", e))?;
        let cleaned = cleaned + node.try_cleanup_dead_nodes().cleanups;
        Ok(Self {
            node,
            settings: settings.clone(),
            role,
            dead_nodes_cleaned: cleaned,
        })
    }

    /// The iceoryx2 node.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// The instance name.
    pub fn instance(&self) -> &str {
        &self.settings.instance
    }

    /// The settings it was created with.
    pub fn settings(&self) -> &IpcSettings {
        &self.settings
    }

    /// The role.
    pub fn role(&self) -> Role {
        self.role
    }

    /// Opens (or creates) the publish-subscribe service of `topic` with the stack's settings.
    /// A service that exists with room for more publishers than the stack's
    /// ([`max_publishers_for`]) is refused ([`OpenError::PublisherLimit`]): iceoryx2 opens a
    /// service that allows *at least* what is asked, so a process that created `torque` first
    /// with room for two could otherwise publish next to the gate.
    pub fn open_topic<T: Payload>(&self, topic: Topic) -> Result<PubSubService<T>, OpenError> {
        let name = service_name(self.instance(), topic);
        let sn: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| self.iox(Endpoint::Topic(topic), "naming the service", e))?;
        let expected = max_publishers_for(&self.settings, topic);
        let service = self
            .node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .enable_safe_overflow(false)
            .history_size(0)
            .subscriber_max_buffer_size(max_buffer_size(&self.settings))
            .max_publishers(expected)
            .max_subscribers(8)
            .open_or_create()
            .map_err(|e| map_pubsub_error(e, self.instance(), topic))?;
        let allowed = service.static_config().max_publishers();
        if allowed != expected {
            return Err(OpenError::PublisherLimit {
                instance: InstanceName::new(self.instance()),
                topic,
                allowed,
                expected,
            });
        }
        Ok(service)
    }

    /// Opens (or creates) the event service `<instance>/<topic>/ready`.
    pub fn open_event(&self, topic: Topic) -> Result<EventService, OpenError> {
        let at = Endpoint::Event(topic);
        let name = event_name(self.instance(), topic);
        let sn: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| self.iox(at, "naming the service", e))?;
        self.node
            .service_builder(&sn)
            .event()
            .open_or_create()
            .map_err(|e| self.iox(at, "opening the event service", e))
    }

    /// A publisher on `topic` with the clock mode's backpressure strategy (see
    /// [`create_publisher`]).
    pub fn publisher<T: Payload>(
        &self,
        service: &PubSubService<T>,
        topic: Topic,
    ) -> Result<Pub<T>, OpenError> {
        create_publisher(&self.settings, service, topic)
    }

    /// A subscriber on `topic` with the role's buffer size.
    pub fn subscriber<T: Payload>(
        &self,
        service: &PubSubService<T>,
        topic: Topic,
    ) -> Result<Sub<T>, OpenError> {
        service
            .subscriber_builder()
            .buffer_size(buffer_for(&self.settings, self.role, topic))
            .create()
            .map_err(|e| self.iox(Endpoint::Topic(topic), "creating a subscriber", e))
    }

    /// A notifier on the event service of `topic`.
    pub fn notifier(
        &self,
        service: &EventService,
        topic: Topic,
    ) -> Result<Notifier<Ipc>, OpenError> {
        service
            .notifier_builder()
            .create()
            .map_err(|e| self.iox(Endpoint::Event(topic), "creating a notifier", e))
    }

    /// A listener on the event service of `topic`.
    pub fn listener(
        &self,
        service: &EventService,
        topic: Topic,
    ) -> Result<Listener<Ipc>, OpenError> {
        service
            .listener_builder()
            .create()
            .map_err(|e| self.iox(Endpoint::Event(topic), "creating a listener", e))
    }

    /// The error of `action` on `at` of this node's instance.
    pub(crate) fn open_error(
        &self,
        at: Endpoint,
        action: &'static str,
        cause: impl Into<IceoryxCause>,
    ) -> OpenError {
        self.iox(at, action, cause)
    }

    fn iox(&self, at: Endpoint, action: &'static str, cause: impl Into<IceoryxCause>) -> OpenError {
        iox(self.instance(), at, action, cause)
    }
}

/// A publisher on the service of `topic` (opened by any node) with the backpressure strategy
/// of `settings`' clock mode. A service whose publishers are all taken refuses it:
/// [`OpenError::PublisherTaken`] (on `torque`: the gate holds the only one).
pub fn create_publisher<T: Payload>(
    settings: &IpcSettings,
    service: &PubSubService<T>,
    topic: Topic,
) -> Result<Pub<T>, OpenError> {
    use iceoryx2::port::publisher::PublisherCreateError;
    service
        .publisher_builder()
        .backpressure_strategy(backpressure_for(settings.clock))
        .create()
        .map_err(|e| match e {
            PublisherCreateError::ExceedsMaxSupportedPublishers => OpenError::PublisherTaken {
                instance: InstanceName::new(&settings.instance),
                topic,
                allowed: service.static_config().max_publishers(),
            },
            other => iox(
                &settings.instance,
                Endpoint::Topic(topic),
                "creating a publisher",
                other,
            ),
        })
}

fn map_pubsub_error(
    e: PublishSubscribeOpenOrCreateError,
    instance: &str,
    topic: Topic,
) -> OpenError {
    use PublishSubscribeOpenError as O;
    let instance_name = InstanceName::new(instance);
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::IncompatibleTypes) => {
            OpenError::IncompatibleTypes {
                instance: instance_name,
                topic,
            }
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            o @ (O::IncompatibleOverflowBehavior
            | O::DoesNotSupportRequestedMinBufferSize
            | O::DoesNotSupportRequestedMinHistorySize
            | O::DoesNotSupportRequestedAmountOfPublishers
            | O::DoesNotSupportRequestedAmountOfSubscribers
            | O::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | O::IncompatibleAttributes
            | O::IncompatibleMessagingPattern),
        ) => OpenError::IncompatibleSettings {
            instance: instance_name,
            topic,
            cause: o,
        },
        other => iox(
            instance,
            Endpoint::Topic(topic),
            "opening the service",
            other,
        ),
    }
}

/// Waits (polling every 1 ms, honouring stop requests) until `ready()` is true or `timeout`
/// passes; `what` says what was waited for in the error.
pub fn wait_until(
    timeout: Duration,
    mut ready: impl FnMut() -> bool,
    what: &'static str,
) -> Result<(), WaitError> {
    let start = std::time::Instant::now();
    loop {
        if ready() {
            return Ok(());
        }
        if crate::stop::stop_requested() {
            return Err(WaitError::StopRequested);
        }
        if start.elapsed() >= timeout {
            return Err(WaitError::NotReady {
                what,
                waited_ms: timeout.as_millis() as u64,
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// How many subscribers each topic must have before its publisher starts, so that nobody
/// misses the first samples (history is 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peers {
    /// A recorder takes part (one more subscriber on every topic).
    pub recorder: bool,
}

impl Peers {
    /// Subscribers expected on `topic`.
    pub fn subscribers(&self, topic: Topic) -> usize {
        let core = match topic {
            Topic::Sensor => 2,          // controller, supervisor
            Topic::TorqueCmd => 1,       // supervisor
            Topic::Torque => 1,          // plant
            Topic::ControllerState => 1, // supervisor
            Topic::SupervisorState | Topic::Events => 0,
        };
        core + usize::from(self.recorder)
    }
}

/// Subscriber count of a service now.
pub fn subscriber_count<T: Payload>(service: &PubSubService<T>) -> usize {
    service.dynamic_config().number_of_subscribers()
}

/// Listener count of an event service now.
pub fn listener_count(service: &EventService) -> usize {
    service.dynamic_config().number_of_listeners()
}

/// Publisher count of a service now.
pub fn publisher_count<T: Payload>(service: &PubSubService<T>) -> usize {
    service.dynamic_config().number_of_publishers()
}

/// Receives everything pending on `sub`, calling `f` on each sample in order; returns how
/// many were received. Errors of the connection count as "nothing received".
pub fn drain<T: Payload>(sub: &Sub<T>, mut f: impl FnMut(T)) -> usize {
    let mut n = 0;
    while let Ok(Some(sample)) = sub.receive() {
        f(*sample);
        n += 1;
    }
    n
}

/// Publishes a copy of `value` and notifies `notifier` if given. Returns how many subscribers
/// got it.
pub fn publish<T: Payload>(
    publisher: &Pub<T>,
    notifier: Option<&Notifier<Ipc>>,
    value: T,
) -> Result<usize, SendError> {
    let n = publisher.send_copy(value).map_err(SendError::Publish)?;
    if let Some(notifier) = notifier {
        notifier.notify().map_err(SendError::Notify)?;
    }
    Ok(n)
}

/// Drains pending notifications of `listener` without blocking.
pub fn drain_events(listener: &Listener<Ipc>) {
    let _ = listener.try_wait(|_| {});
}

/// Waits on `listener` for at most `timeout` (notifications are consumed).
pub fn wait_event(listener: &Listener<Ipc>, timeout: Duration) {
    let _ = listener.timed_wait(|_| {}, timeout);
}

/// Lockstep receive: waits for the first sample with `seq_of(sample) >= want` (older ones are
/// counted and discarded), spinning on the subscriber for `spin_ns`, then blocking on the
/// event in slices of at most 10 ms (so stop requests are seen). Returns `Ok(None)` on a stop
/// request and `Err(())` after `timeout_ns` without it (the caller knows what timed out).
#[allow(clippy::result_unit_err)]
pub fn receive_seq<T: Payload>(
    sub: &Sub<T>,
    listener: &Listener<Ipc>,
    want: u64,
    seq_of: impl Fn(&T) -> u64,
    tracker: &mut crate::SeqTracker,
    spin_ns: u64,
    timeout_ns: u64,
) -> Result<Option<T>, ()> {
    wait_for(
        sub,
        listener,
        |sample| {
            let s = seq_of(sample);
            tracker.observe(s);
            (s >= want).then_some(**sample)
        },
        spin_ns,
        timeout_ns,
    )
}

/// Lockstep wait: hands every sample of `sub`, in order, to `take` until it answers `Some`,
/// spinning on the subscriber for `spin_ns`, then blocking on the event in slices of at most
/// 10 ms (so stop requests are seen). `take` sees the whole sample (payload and origin,
/// [`crate::origin::PublisherId::of_sample`]); the samples it declines are consumed. Returns
/// `Ok(None)` on a stop request and `Err(())` `timeout_ns` after the call, however many
/// samples were declined meanwhile (a peer that floods the topic does not extend the wait).
#[allow(clippy::result_unit_err)]
pub fn wait_for<T: Payload, R>(
    sub: &Sub<T>,
    listener: &Listener<Ipc>,
    mut take: impl FnMut(&crate::topics::Received<T>) -> Option<R>,
    spin_ns: u64,
    timeout_ns: u64,
) -> Result<Option<R>, ()> {
    let start = crate::time::monotonic_ns();
    loop {
        while let Ok(Some(sample)) = sub.receive() {
            if let Some(r) = take(&sample) {
                return Ok(Some(r));
            }
        }
        let now = crate::time::monotonic_ns();
        if now.saturating_sub(start) < spin_ns {
            // Yielding rather than a pure spin: the peer we wait for may need this core.
            std::thread::yield_now();
            continue;
        }
        if crate::stop::stop_requested() {
            return Ok(None);
        }
        if now.saturating_sub(start) >= timeout_ns {
            return Err(());
        }
        wait_event(listener, Duration::from_millis(10));
    }
}

/// Waits on `listener` until a notification arrives or the monotonic time `t_ns`; see
/// [`wait_any_event_until_ns`].
pub fn wait_event_until_ns(listener: &Listener<Ipc>, t_ns: u64) {
    wait_any_event_until_ns(&[listener], t_ns);
}

/// Most listeners [`wait_any_event_until_ns`] waits on at once.
pub const MAX_WAIT_LISTENERS: usize = 4;

/// [`poll_events_until_ns`], then consumes the pending notifications of every listener.
pub fn wait_any_event_until_ns(listeners: &[&Listener<Ipc>], t_ns: u64) {
    poll_events_until_ns(listeners, t_ns);
    for l in listeners {
        drain_events(l);
    }
}

/// Waits until a notification arrives on any of `listeners` (at most
/// [`MAX_WAIT_LISTENERS`]) or the monotonic time `t_ns`, with nanosecond resolution: `ppoll`
/// on the listeners' sockets, hrtimer based. iceoryx2's own `Listener::timed_wait` uses
/// `SO_RCVTIMEO`, whose resolution is a scheduler tick (up to 4 ms), and epoll's is 1 ms: both
/// too coarse inside a 1 ms period. Allocation-free (unlike a `WaitSet` wait). Returns early
/// on a signal. The notifications are NOT consumed: a caller on the latency path reads its
/// samples first and drains ([`drain_events`]) after, one system call later.
pub fn poll_events_until_ns(listeners: &[&Listener<Ipc>], t_ns: u64) {
    use iceoryx2::prelude::FileDescriptorBased;
    let now = crate::time::monotonic_ns();
    if now < t_ns && !listeners.is_empty() {
        let left = t_ns - now;
        let mut pfds = [libc::pollfd {
            fd: -1,
            events: 0,
            revents: 0,
        }; MAX_WAIT_LISTENERS];
        let n = listeners.len().min(MAX_WAIT_LISTENERS);
        for (pfd, l) in pfds.iter_mut().zip(listeners.iter()) {
            // SAFETY: the fd stays valid for the listener's lifetime; we only poll it.
            pfd.fd = unsafe { l.file_descriptor().native_handle() };
            pfd.events = libc::POLLIN;
        }
        let ts = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: valid pollfd array of length >= n, valid timespec, null sigmask.
        unsafe {
            libc::ppoll(pfds.as_mut_ptr(), n as libc::nfds_t, &ts, core::ptr::null());
        }
    }
}
