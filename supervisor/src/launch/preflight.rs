//! Checks `supervisor run` makes before anything starts: fault injection is refused unless
//! explicitly allowed, an instance whose iceoryx2 nodes are alive is refused (after the
//! instance's lock, `delta_rt::instance_lock`, was taken), and an external plant is refused in
//! realtime mode.

use delta_core::config::{ClockMode, StackConfig};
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
    /// The `--live` address cannot be parsed.
    #[error(
        "--live {address:?}: not an address to listen on ({why}); give HOST:PORT with an IP \
         address or localhost, e.g. 127.0.0.1:8765"
    )]
    LiveAddressInvalid {
        /// What was given.
        address: String,
        /// Why it is not an address.
        why: String,
    },
    /// The `--live` address cannot be listened on (in use, not an address of this machine).
    #[error(
        "--live {address}: cannot listen there: {source} (pick another port or stop what uses it)"
    )]
    LiveAddressUnavailable {
        /// The address.
        address: std::net::SocketAddr,
        /// The OS error.
        source: std::io::Error,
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
    /// `--plant external` with the realtime clock.
    #[error(
        "--plant external runs in lockstep only (--clock lockstep): in realtime mode every \
         process needs the start time T0, which the supervisor hands only to the processes it \
         starts"
    )]
    ExternalPlantNeedsLockstep,
    /// `--plant ethercat` on an interface that does not exist.
    #[error(
        "--ethercat-interface {0:?}: no such network interface (see `ip link`; the EtherCAT \
         bus's NIC)"
    )]
    EthercatNoInterface(String),
    /// `--plant ethercat` without the right to open a raw socket.
    #[error(
        "--plant ethercat: cannot open a raw Ethernet socket on {interface:?}: {source} (run \
         as root, or give the binaries CAP_NET_RAW)"
    )]
    EthercatNoPermission {
        /// The interface.
        interface: String,
        /// The OS error.
        source: std::io::Error,
    },
}

/// For `hardware.plant = "ethercat"`: the interface exists and a raw socket (EtherType
/// 0x88A4) can be opened on it, before anything starts.
pub fn check_ethercat(cfg: &StackConfig) -> Result<(), PreflightError> {
    if cfg.hardware.plant != delta_core::config::PlantKind::Ethercat {
        return Ok(());
    }
    let interface = &cfg.hardware.ethercat.interface;
    // The name was validated (no '/'): a path component of /sys/class/net.
    if !std::path::Path::new("/sys/class/net")
        .join(interface)
        .exists()
    {
        return Err(PreflightError::EthercatNoInterface(interface.clone()));
    }
    // SAFETY: plain socket(2); closed at once.
    let fd = unsafe {
        libc::socket(
            libc::AF_PACKET,
            libc::SOCK_RAW,
            i32::from(0x88A4u16.to_be()),
        )
    };
    if fd < 0 {
        return Err(PreflightError::EthercatNoPermission {
            interface: interface.clone(),
            source: std::io::Error::last_os_error(),
        });
    }
    // SAFETY: fd is ours.
    unsafe { libc::close(fd) };
    Ok(())
}

/// Refuses an external plant (`external`: `--plant external`) unless the clock is lockstep.
pub fn check_external_plant(cfg: &StackConfig, external: bool) -> Result<(), PreflightError> {
    if external && cfg.run.clock != ClockMode::Lockstep {
        Err(PreflightError::ExternalPlantNeedsLockstep)
    } else {
        Ok(())
    }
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

/// Parses a `--live` address: `IP:PORT` (`[v6]:PORT` for IPv6) or `localhost:PORT`.
pub fn parse_live_address(text: &str) -> Result<std::net::SocketAddr, PreflightError> {
    let invalid = |why: String| PreflightError::LiveAddressInvalid {
        address: text.to_string(),
        why,
    };
    if let Some(port) = text.strip_prefix("localhost:") {
        let port: u16 = port
            .parse()
            .map_err(|e| invalid(format!("port {port:?}: {e}")))?;
        return Ok(std::net::SocketAddr::from(([127, 0, 0, 1], port)));
    }
    text.parse().map_err(|e| invalid(format!("{e}")))
}

/// Refuses a `--live` address that cannot be parsed or listened on (it is bound once and
/// released; the recorder binds it again moments later).
pub fn check_live_address(text: &str) -> Result<std::net::SocketAddr, PreflightError> {
    let address = parse_live_address(text)?;
    std::net::TcpListener::bind(address)
        .map(drop)
        .map_err(|source| PreflightError::LiveAddressUnavailable { address, source })?;
    Ok(address)
}

/// The names of the live iceoryx2 nodes of `instance` (`<instance>.<role>`).
pub fn live_nodes_of(instance: &str) -> Vec<String> {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    let mut found = Vec::new();
    let _ = Node::<ipc::Service>::list(delta_ipc::services::iceoryx_config(), |state| {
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
///
/// The instance's lock (`delta_rt::instance_lock`, taken just before) is what keeps two
/// stacks apart; this check still catches the processes that speak the IPC contract without
/// taking the lock: an external plant (`plant_sim --example external_plant`, a driver's own
/// process), a peer of another build (`tests/tests/peer_layout.rs`).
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
    fn when_the_ethercat_interface_does_not_exist_expect_refusal_naming_it() {
        let mut cfg = StackConfig::default();
        cfg.hardware.ethercat.interface = "nosuchecat0".into();
        assert!(
            check_ethercat(&cfg).is_ok(),
            "the simulation needs no interface"
        );
        cfg.hardware.plant = delta_core::config::PlantKind::Ethercat;
        let err = check_ethercat(&cfg).unwrap_err();
        assert!(matches!(err, PreflightError::EthercatNoInterface(_)));
        assert!(err.to_string().contains("nosuchecat0"), "{err}");
        cfg.hardware.ethercat.interface = "lo".into();
        // As root the raw socket opens; otherwise the refusal says what is missing.
        match check_ethercat(&cfg) {
            Ok(()) => {}
            Err(e) => assert!(e.to_string().contains("CAP_NET_RAW"), "{e}"),
        }
    }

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
    fn when_live_address_is_not_host_port_expect_refusal_naming_it() {
        for bad in [
            "8765",
            "nohost:80",
            "127.0.0.1:99999",
            "127.0.0.1:",
            "localhost:x",
        ] {
            let err = parse_live_address(bad).unwrap_err();
            assert!(err.to_string().contains(bad), "{err}");
        }
        assert_eq!(
            parse_live_address("localhost:9000").unwrap(),
            "127.0.0.1:9000".parse().unwrap()
        );
        assert!(parse_live_address("[::1]:8765").is_ok());
    }

    #[test]
    fn when_live_address_is_in_use_expect_refusal_naming_it() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = taken.local_addr().unwrap().to_string();
        let err = check_live_address(&addr).unwrap_err();
        assert!(err.to_string().contains(&addr), "{err}");
        drop(taken);
        assert!(check_live_address(&addr).is_ok());
    }

    #[test]
    fn when_plant_is_external_expect_lockstep_only() {
        let mut cfg = StackConfig::default();
        cfg.run.clock = ClockMode::Realtime;
        assert!(matches!(
            check_external_plant(&cfg, true),
            Err(PreflightError::ExternalPlantNeedsLockstep)
        ));
        assert!(check_external_plant(&cfg, false).is_ok());
        cfg.run.clock = ClockMode::Lockstep;
        assert!(check_external_plant(&cfg, true).is_ok());
    }

    #[test]
    fn when_no_node_of_an_instance_lives_expect_instance_free() {
        assert!(check_instance_free("no-such-instance-preflight").is_ok());
    }
}
