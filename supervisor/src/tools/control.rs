//! `supervisor stop|estop --instance X`: a request on the control input of the stack running
//! on instance X (`delta_ipc::control`). The gate takes it at its next wake-up (at most
//! `gate::realtime::WAKE_AT_LEAST_EVERY_NS` later in realtime; the listener is in its wait
//! set, so usually at once). Exit 0 when a supervisor received it, 1 when none runs on the
//! instance, 2 for a bad instance name.

use delta_core::config::{StackConfig, validate_instance_name};
use delta_ipc::Role;
use delta_ipc::control::{ControlRequest, send_control};
use delta_ipc::services::StackNode;

use crate::cli::ArgsControl;
use crate::outcome::{CommandError, CommandResult, Outcome};

/// Sends `request` to the stack of `a.instance`.
pub fn run(a: &ArgsControl, request: ControlRequest) -> CommandResult {
    validate_instance_name(&a.instance)
        .map_err(|e| CommandError::bad_input(format!("--instance: {e}")))?;
    let mut cfg = StackConfig::default();
    cfg.run.instance = a.instance.clone();
    let node =
        StackNode::new(&delta_rt::ipc_settings(&cfg), Role::Probe).map_err(CommandError::failed)?;
    let notifier = node.control_notifier().map_err(CommandError::failed)?;
    let what = match request {
        ControlRequest::Stop => "stop request",
        ControlRequest::EStop => "e-stop",
    };
    match send_control(&notifier.port, request) {
        Ok(0) => Err(CommandError::failed(format!(
            "no supervisor is running on instance '{}': the {what} reached nobody",
            a.instance
        ))),
        Ok(_) => {
            println!("{what} sent to instance '{}'", a.instance);
            Ok(Outcome::Success)
        }
        Err(e) => Err(CommandError::failed(format!(
            "sending the {what} to instance '{}': {e:?}",
            a.instance
        ))),
    }
}
