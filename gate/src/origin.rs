//! The gate trusts only the controller (issue 23): a command is gated only when iceoryx2 says
//! it came from the controller's publisher of `torque_cmd`, pinned before the loop
//! ([`pin_controller`]: the one publisher of the node `<instance>.controller` created by the
//! controller process the supervisor started), as the plant trusts only the gate's publisher
//! of `torque` (`delta_ipc::origin`). The origin is the connection a sample arrived on, not
//! anything its sender wrote.
//!
//! In a real run the service allows one publisher, the controller's, so a second one is
//! refused when it connects; with `fault_injection.torque_cmd_spare_publisher` (tests only) a
//! rogue can publish, and every one of its commands is ignored here: not fed to the monitor,
//! not counted as a seq gap, counted in [`CommandOrigin::refused`] and reported as a
//! `foreign-command` event ([`CommandOrigin::admit`] says when). Allocation-free after
//! [`pin_controller`].

use core::time::Duration;

use delta_ipc::origin::wait_for_publisher;
use delta_ipc::{PublisherId, PublisherIdentity, Received, Role, TorqueCmd, WaitError};

/// Pins the controller's publisher of `torque_cmd` on `service`: the one publisher of the node
/// `<instance>.controller` (created by process `pid`, when the supervisor started it). Waits at
/// most `timeout` for it (start-up only; allocates).
pub fn pin_controller(
    service: &delta_ipc::services::PubSubService<TorqueCmd>,
    instance: &str,
    pid: Option<u32>,
    timeout: Duration,
) -> Result<CommandOrigin, WaitError> {
    let mut who = PublisherIdentity::of_role(instance, Role::Controller);
    if let Some(pid) = pid {
        who = who.in_process(pid);
    }
    wait_for_publisher(service, &who, timeout).map(CommandOrigin::new)
}

/// What the gate decides about one received command's origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// From the controller: gate it.
    Controller,
    /// From anyone else: ignore it. `report`: the total of refused commands, when it is time
    /// for a `foreign-command` event (the first, then every time the total doubles, so a flood
    /// cannot flood the event log).
    Refused {
        /// The new total, when an event is due.
        report: Option<u64>,
    },
}

/// The gate's check of who sent each command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandOrigin {
    controller: PublisherId,
    refused: u64,
    next_report: u64,
}

impl CommandOrigin {
    /// Trusts only `controller`.
    pub fn new(controller: PublisherId) -> Self {
        Self {
            controller,
            refused: 0,
            next_report: 1,
        }
    }

    /// The controller's publisher.
    pub fn controller(&self) -> PublisherId {
        self.controller
    }

    /// Commands refused so far (not from the controller's publisher).
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Decides on `sample` by its iceoryx2 origin.
    pub fn admit(&mut self, sample: &Received<TorqueCmd>) -> Admission {
        self.admit_from(PublisherId::of_sample(sample))
    }

    /// Decides on a command that came from `origin`.
    pub fn admit_from(&mut self, origin: PublisherId) -> Admission {
        if origin == self.controller {
            return Admission::Controller;
        }
        self.refused += 1;
        let report = (self.refused >= self.next_report).then(|| {
            self.next_report = self.next_report.saturating_mul(2);
            self.refused
        });
        Admission::Refused { report }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONTROLLER: PublisherId = PublisherId::from_raw(0xc0);
    const ROGUE: PublisherId = PublisherId::from_raw(0xbad);

    #[test]
    fn when_a_command_is_from_the_controller_expect_it_admitted_and_nothing_counted() {
        let mut sut = CommandOrigin::new(CONTROLLER);
        assert_eq!(sut.admit_from(CONTROLLER), Admission::Controller);
        assert_eq!(sut.refused(), 0);
    }

    #[test]
    fn when_commands_come_from_another_publisher_expect_each_refused_and_reported_at_powers_of_two()
    {
        let mut sut = CommandOrigin::new(CONTROLLER);
        let reports: Vec<u64> = (0..20)
            .filter_map(|_| match sut.admit_from(ROGUE) {
                Admission::Refused { report } => report,
                Admission::Controller => panic!("a rogue's command admitted"),
            })
            .collect();
        assert_eq!(reports, vec![1, 2, 4, 8, 16]);
        assert_eq!(sut.refused(), 20);
        assert_eq!(sut.admit_from(CONTROLLER), Admission::Controller);
        assert_eq!(sut.refused(), 20);
    }
}
