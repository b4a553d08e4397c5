//! The stack's names, a leaf of the contract: the [`Topic`]s and their payloads, the
//! [`Role`]s that open ports, the iceoryx2 service flavour ([`Ipc`]) and a received sample
//! ([`Received`]). The errors name them, the services and the origin checks use them: they
//! import nothing else of this crate but the payloads.

use iceoryx2::prelude::*;

use crate::payload::{
    ControllerState, Event, GatedTorque, SensorSample, SupervisorState, TorqueCmd,
};

/// The iceoryx2 service flavour of the stack (inter-process).
pub type Ipc = ipc::Service;

/// A received sample of the stack: its payload and who sent it.
pub type Received<T> = iceoryx2::sample::Sample<Ipc, T, ()>;

/// The topics of the stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// [`SensorSample`], plant -> controller, supervisor.
    Sensor,
    /// [`TorqueCmd`], controller -> supervisor.
    TorqueCmd,
    /// [`GatedTorque`], supervisor -> plant.
    Torque,
    /// [`ControllerState`], controller -> supervisor, recorder.
    ControllerState,
    /// [`SupervisorState`], supervisor -> recorder.
    SupervisorState,
    /// [`Event`], supervisor -> recorder.
    Events,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 6] = [
        Self::Sensor,
        Self::TorqueCmd,
        Self::Torque,
        Self::ControllerState,
        Self::SupervisorState,
        Self::Events,
    ];

    /// The topic part of the service name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sensor => "sensor",
            Self::TorqueCmd => "torque_cmd",
            Self::Torque => "torque",
            Self::ControllerState => "controller_state",
            Self::SupervisorState => "supervisor_state",
            Self::Events => "events",
        }
    }

    /// The iceoryx2 type name of the topic's payload.
    pub fn type_name(self) -> &'static str {
        // SAFETY: calling `type_name` is harmless; only implementing it is unsafe.
        unsafe {
            match self {
                Self::Sensor => SensorSample::type_name(),
                Self::TorqueCmd => TorqueCmd::type_name(),
                Self::Torque => GatedTorque::type_name(),
                Self::ControllerState => ControllerState::type_name(),
                Self::SupervisorState => SupervisorState::type_name(),
                Self::Events => Event::type_name(),
            }
        }
    }

    /// Size of the topic's payload, bytes.
    pub fn payload_size(self) -> usize {
        match self {
            Self::Sensor => size_of::<SensorSample>(),
            Self::TorqueCmd => size_of::<TorqueCmd>(),
            Self::Torque => size_of::<GatedTorque>(),
            Self::ControllerState => size_of::<ControllerState>(),
            Self::SupervisorState => size_of::<SupervisorState>(),
            Self::Events => size_of::<Event>(),
        }
    }
}

/// Who opens the ports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The simulated robot or a hardware driver.
    Plant,
    /// The controller.
    Controller,
    /// The supervisor (gate + launcher).
    Supervisor,
    /// The recorder.
    Recorder,
    /// A test probe or tool.
    Probe,
}

impl Role {
    /// The name used in node names.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Plant => "plant",
            Self::Controller => "controller",
            Self::Supervisor => "supervisor",
            Self::Recorder => "recorder",
            Self::Probe => "probe",
        }
    }
}
