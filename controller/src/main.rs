//! `controller --config FILE --instance NAME [--t0-ns N]`: the controller process.
//! Exit codes: 0 done (or stopped on request), 1 runtime error, 2 bad arguments or config.
//!
//! The shared child-process entry (arguments, logging, config, real-time set-up, report) is
//! `delta_rt::child`; this file states what is the controller's own: its role, ports, core
//! and priority, and loops.

use std::process::ExitCode;

use clap::Parser;
use delta_core::config::{RealtimeConfig, StackConfig};
use delta_ipc::{ControllerPorts, OpenError, Peers, Role, StackNode, open_controller_ports};
use delta_rt::child::{ChildArgs, ChildProcess};

use controller::{ControllerError, LoopReport};

/// Counts the loop's allocations (`delta_rt::alloc_count`).
#[global_allocator]
static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;

/// The delta-rt controller process (normally started by `supervisor run`).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
}

/// The controller as a child process of the stack.
struct Controller;

impl ChildProcess for Controller {
    const ROLE: Role = Role::Controller;
    const NAME: &'static str = "controller";
    type Ports = ControllerPorts;
    type Report = LoopReport;
    type Error = ControllerError;

    fn open_ports(node: &StackNode) -> Result<ControllerPorts, OpenError> {
        open_controller_ports(node)
    }

    fn placement(r: &RealtimeConfig) -> (Option<usize>, u8) {
        (r.controller_core, r.controller_priority)
    }

    fn missing_t0() -> ControllerError {
        ControllerError::MissingT0
    }

    fn run_lockstep(
        cfg: &StackConfig,
        ports: &ControllerPorts,
        peers: Peers,
    ) -> Result<LoopReport, ControllerError> {
        controller::lockstep::run_lockstep(cfg, ports, peers)
    }

    fn run_realtime(
        cfg: &StackConfig,
        ports: &ControllerPorts,
        peers: Peers,
        t0_ns: u64,
    ) -> Result<LoopReport, ControllerError> {
        controller::realtime::run_realtime(cfg, ports, peers, t0_ns)
    }

    fn cycles(report: &LoopReport) -> u64 {
        report.cycles_done
    }

    fn loop_allocations(report: &LoopReport) -> Option<u64> {
        report.loop_allocations
    }

    fn published(report: &LoopReport) -> u64 {
        // Every written cycle publishes one torque_cmd and one controller_state (a failed
        // publication ends the loop with an error).
        report.cycles_done
    }

    fn log_done(report: &LoopReport) {
        tracing::info!(
            "controller done: {} cycles, {} stale, {} skipped, {} law errors, {} sensor gaps{}",
            report.cycles_done,
            report.stale_cycles,
            report.skipped_cycles,
            report.law_errors,
            report.sensor_gaps,
            if report.stopped {
                ", stopped on request"
            } else {
                ""
            }
        );
    }
}

fn main() -> ExitCode {
    delta_rt::child::main::<Controller>(|| Args::try_parse().map(|a| a.child))
}
