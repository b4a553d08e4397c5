//! The park request, the first notification of the stop path, allocates nothing once the gate
//! has waited for its peers (`SupervisorPorts::missing_peer`) and connected its notifiers
//! (`SupervisorPorts::connect_notifiers`): real iceoryx2 ports of the gate, the plant and the
//! controller, in this process.
//!
//! iceoryx2 connects a notifier to a listener lazily, at the first notification after the
//! listener appeared, and allocates doing so. The controller opens its park listener last; on
//! CI a loaded machine let the gate arm before it existed, and the park request of a Ctrl-C
//! allocated 15 times in the gate. The second test is that case: it shows the count is real.

use delta_core::config::ClockMode;
use delta_ipc::{
    IpcSettings, Peers, Role, StackNode, open_controller_ports, open_plant_ports,
    open_supervisor_ports,
};
use gate::ports::GatePorts;

#[global_allocator]
static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;

fn settings(tag: &str) -> IpcSettings {
    IpcSettings {
        instance: format!("ut{}-{tag}", std::process::id()),
        clock: ClockMode::Realtime,
        recorder_buffer_samples: 64,
        torque_spare_publisher: false,
        torque_cmd_spare_publisher: false,
    }
}

/// Allocations made by this thread during `f` (armed around it only).
fn allocations_of(f: impl FnOnce()) -> u64 {
    delta_rt::alloc_count::arm();
    f();
    delta_rt::alloc_count::disarm().expect("the counting allocator is installed")
}

#[test]
fn when_every_peer_is_there_before_the_notifiers_connect_expect_the_park_request_not_to_allocate() {
    let s = settings("park-ready");
    let peers = Peers { recorder: false };
    let gate_node = StackNode::new(&s, Role::Supervisor).unwrap();
    let gate = open_supervisor_ports(&gate_node).unwrap();
    assert_eq!(
        gate.missing_peer(peers),
        Some("a subscriber of 'torque' (the plant)")
    );
    let plant_node = StackNode::new(&s, Role::Plant).unwrap();
    let _plant = open_plant_ports(&plant_node).unwrap();
    assert_eq!(
        gate.missing_peer(peers),
        Some("a listener of 'park' (the controller)")
    );
    let controller_node = StackNode::new(&s, Role::Controller).unwrap();
    let _controller = open_controller_ports(&controller_node).unwrap();
    assert_eq!(gate.missing_peer(peers), None);
    assert_eq!(
        gate.missing_peer(Peers { recorder: true }),
        Some("a subscriber of 'torque' (the plant)"),
        "a recorder is one more subscriber of every topic"
    );

    gate.connect_notifiers();
    assert_eq!(allocations_of(|| gate.request_park()), 0);
}

#[test]
fn when_the_park_listener_comes_after_the_notifiers_connected_expect_the_park_request_to_allocate()
{
    let s = settings("park-late");
    let gate_node = StackNode::new(&s, Role::Supervisor).unwrap();
    let gate = open_supervisor_ports(&gate_node).unwrap();
    let plant_node = StackNode::new(&s, Role::Plant).unwrap();
    let _plant = open_plant_ports(&plant_node).unwrap();
    gate.connect_notifiers();
    // The controller's ports, the park listener among them, after the connection.
    let controller_node = StackNode::new(&s, Role::Controller).unwrap();
    let _controller = open_controller_ports(&controller_node).unwrap();
    assert!(allocations_of(|| gate.request_park()) > 0);
}
