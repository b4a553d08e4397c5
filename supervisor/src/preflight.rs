//! Checks `supervisor run` makes before anything starts: fault injection is refused unless
//! explicitly allowed, and a second stack on an instance name in use is refused.

use delta_core::config::StackConfig;
use thiserror::Error;

/// Why a run is refused before anything starts (exit code 2).
#[derive(Debug, Error)]
pub enum PreflightError {
    /// The configuration arms a fault but `--allow-fault-injection` was not given.
    #[error(
        "the configuration enables fault injection ({names}); fault injection is a test feature: \
         pass --allow-fault-injection to run it, or remove the [fault_injection] settings"
    )]
    FaultInjectionNotAllowed {
        /// The armed faults.
        names: String,
    },
    /// Processes of a stack with this instance name are running.
    #[error(
        "instance {instance:?} is in use: live iceoryx2 node(s) {nodes} (another stack runs \
         under this name; stop it or pick another --instance)"
    )]
    InstanceInUse {
        /// The instance.
        instance: String,
        /// The live nodes found.
        nodes: String,
    },
}

/// Refuses a configuration with armed faults unless `allowed`.
pub fn check_fault_injection(cfg: &StackConfig, allowed: bool) -> Result<(), PreflightError> {
    let names = cfg.fault_injection.enabled_names();
    if names.is_empty() || allowed {
        Ok(())
    } else {
        Err(PreflightError::FaultInjectionNotAllowed {
            names: names.join(", "),
        })
    }
}

/// The names of the live iceoryx2 nodes of `instance` (`<instance>.<role>`).
pub fn live_nodes_of(instance: &str) -> Vec<String> {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    let mut found = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = &state
            && let Some(details) = view.details()
        {
            let name = details.name().as_str();
            if name.split_once('.').is_some_and(|(i, _)| i == instance) {
                found.push(name.to_string());
            }
        }
        CallbackProgression::Continue
    });
    found
}

/// Refuses to start when live nodes of `instance` exist (dead ones are cleaned by
/// `StackNode::new`, so a crashed stack does not block a restart).
pub fn check_instance_free(instance: &str) -> Result<(), PreflightError> {
    let nodes = live_nodes_of(instance);
    if nodes.is_empty() {
        Ok(())
    } else {
        Err(PreflightError::InstanceInUse {
            instance: instance.to_string(),
            nodes: nodes.join(", "),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_faults_are_armed_without_the_flag_expect_refusal_naming_them() {
        let mut cfg = StackConfig::default();
        assert!(check_fault_injection(&cfg, false).is_ok());
        cfg.fault_injection.controller_abort_at_cycle = Some(3);
        let err = check_fault_injection(&cfg, false).unwrap_err();
        assert!(
            err.to_string().contains("controller_abort_at_cycle"),
            "{err}"
        );
        assert!(check_fault_injection(&cfg, true).is_ok());
    }

    #[test]
    fn when_no_node_of_an_instance_lives_expect_instance_free() {
        assert!(check_instance_free("no-such-instance-preflight").is_ok());
    }
}
