//! The stack's control input: the event service `<instance>/control`. Any process of the
//! machine may notify it (`supervisor stop|estop --instance X`, or a hardware e-stop button's
//! process: open the service, create a notifier, notify [`CONTROL_ESTOP`]); the supervisor's
//! gate listens and takes each request once per wake-up, without blocking or allocating.
//!
//! | event id | request | the gate's reaction |
//! | --- | --- | --- |
//! | [`CONTROL_STOP`] (1) | a stop request, as SIGTERM | stop category 1: the safe stop, then torque off; not a fault |
//! | [`CONTROL_ESTOP`] (2) | the e-stop input | `emergency-stop` latched for the run, stop category `safety.estop_category` |
//!
//! Other ids are ignored (the safe side of a peer built against another contract).
//!
//! The gate's own request to the controller is the event service `<instance>/park`
//! ([`PARK_REQUEST`]): a stop request during the run's phases (`delta_core::phases`) asks the
//! controller to park before the category-1 stop. The gate notifies it once per wake-up
//! while the park is requested; the controller takes it once per cycle
//! ([`take_park_request`]), without blocking (an event never blocks its notifier, so a hung
//! controller cannot hold the gate up).

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::{EventId, ServiceName};
use iceoryx2::service::ipc::Service as Ipc;

use crate::error::{Endpoint, OpenError};
use crate::ports::Wake;
use crate::services::{EventService, StackNode};

/// Event id of a stop request.
pub const CONTROL_STOP: usize = 1;
/// Event id of an e-stop.
pub const CONTROL_ESTOP: usize = 2;

/// A request on the control input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlRequest {
    /// Stop (category 1, not a fault).
    Stop,
    /// Emergency stop (latched).
    EStop,
}

impl ControlRequest {
    /// Its event id.
    pub fn event_id(self) -> usize {
        match self {
            Self::Stop => CONTROL_STOP,
            Self::EStop => CONTROL_ESTOP,
        }
    }

    /// The request of an event id (`None`: unknown).
    pub fn from_event_id(id: usize) -> Option<Self> {
        match id {
            CONTROL_STOP => Some(Self::Stop),
            CONTROL_ESTOP => Some(Self::EStop),
            _ => None,
        }
    }
}

/// `<instance>/control`.
pub fn control_name(instance: &str) -> String {
    format!("{instance}/control")
}

/// Event id of the gate's park request on `<instance>/park`.
pub const PARK_REQUEST: usize = 1;

/// `<instance>/park`.
pub fn park_name(instance: &str) -> String {
    format!("{instance}/park")
}

impl StackNode {
    /// Opens (or creates) the control event service of this node's instance.
    pub fn open_control(&self) -> Result<EventService, OpenError> {
        let name = control_name(self.instance());
        let sn: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| self.open_error(Endpoint::Control, "naming the service", e))?;
        self.node()
            .service_builder(&sn)
            .event()
            .open_or_create()
            .map_err(|e| self.open_error(Endpoint::Control, "opening the event service", e))
    }

    /// The control input's listener (the supervisor's gate).
    pub fn control_listener(&self) -> Result<Wake<Listener<Ipc>>, OpenError> {
        let service = self.open_control()?;
        let port = service
            .listener_builder()
            .create()
            .map_err(|e| self.open_error(Endpoint::Control, "creating a listener", e))?;
        Ok(Wake { service, port })
    }

    /// A notifier on the control input (`supervisor stop|estop`, a button's process).
    pub fn control_notifier(&self) -> Result<Wake<Notifier<Ipc>>, OpenError> {
        let service = self.open_control()?;
        let port = service
            .notifier_builder()
            .create()
            .map_err(|e| self.open_error(Endpoint::Control, "creating a notifier", e))?;
        Ok(Wake { service, port })
    }
}

impl StackNode {
    /// Opens (or creates) the park event service of this node's instance.
    fn open_park(&self) -> Result<EventService, OpenError> {
        let name = park_name(self.instance());
        let sn: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| self.open_error(Endpoint::Park, "naming the service", e))?;
        self.node()
            .service_builder(&sn)
            .event()
            .open_or_create()
            .map_err(|e| self.open_error(Endpoint::Park, "opening the event service", e))
    }

    /// The park request's listener (the controller).
    pub fn park_listener(&self) -> Result<Wake<Listener<Ipc>>, OpenError> {
        let service = self.open_park()?;
        let port = service
            .listener_builder()
            .create()
            .map_err(|e| self.open_error(Endpoint::Park, "creating a listener", e))?;
        Ok(Wake { service, port })
    }

    /// The park request's notifier (the supervisor's gate).
    pub fn park_notifier(&self) -> Result<Wake<Notifier<Ipc>>, OpenError> {
        let service = self.open_park()?;
        let port = service
            .notifier_builder()
            .create()
            .map_err(|e| self.open_error(Endpoint::Park, "creating a notifier", e))?;
        Ok(Wake { service, port })
    }
}

/// The gate asks the controller to park (nothing happens without a listener).
pub fn send_park_request(notifier: &Notifier<Ipc>) {
    let _ = notifier.notify_with_custom_event_id(EventId::new(PARK_REQUEST));
}

/// The controller takes the pending park requests without blocking: true if one came.
/// Allocation-free.
pub fn take_park_request(listener: &Listener<Ipc>) -> bool {
    let mut park = false;
    let _ = listener.try_wait(|a| park |= a.id.as_value() == PARK_REQUEST);
    park
}

/// Sends `request` on `notifier`; the number of listeners it reached (0: no supervisor runs
/// on the instance).
pub fn send_control(
    notifier: &Notifier<Ipc>,
    request: ControlRequest,
) -> Result<usize, iceoryx2::port::notifier::NotifierNotifyError> {
    notifier.notify_with_custom_event_id(EventId::new(request.event_id()))
}

/// Takes the pending requests of `listener` without blocking: (a stop was requested, an
/// e-stop was requested). Allocation-free.
pub fn take_control(listener: &Listener<Ipc>) -> (bool, bool) {
    let (mut stop, mut estop) = (false, false);
    let _ = listener.try_wait(|a| match ControlRequest::from_event_id(a.id.as_value()) {
        Some(ControlRequest::Stop) => stop = true,
        Some(ControlRequest::EStop) => estop = true,
        None => {}
    });
    (stop, estop)
}
