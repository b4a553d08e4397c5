//! `plant_sim --config FILE --instance NAME [--t0-ns N]`: the simulated robot.
//! Exit codes: 0 done (or stopped on request), 1 runtime error, 2 bad arguments or config.
//!
//! The shared child-process entry (arguments, logging, config, real-time set-up, report) is
//! `delta_ipc::child`; this file states what is the plant's own: its role, ports, core and
//! priority, loops and timing stages.

use std::collections::BTreeMap;
use std::process::ExitCode;

use clap::Parser;
use delta_core::config::{RealtimeConfig, StackConfig};
use delta_ipc::child::{ChildArgs, ChildProcess};
use delta_ipc::timing::StageStats;
use delta_ipc::{IpcError, Peers, PlantPorts, Role, StackNode, open_plant_ports};

use plant_sim::{PlantReport, PlantSimError};

/// Counts the loop's allocations (`delta_ipc::alloc_count`).
#[global_allocator]
static ALLOC: delta_ipc::alloc_count::CountingAlloc = delta_ipc::alloc_count::CountingAlloc;

/// The delta-rt simulated robot (plant) process (normally started by `supervisor run`).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
}

/// The plant simulator as a child process of the stack.
struct PlantSim;

impl ChildProcess for PlantSim {
    const ROLE: Role = Role::Plant;
    const NAME: &'static str = "plant_sim";
    type Ports = PlantPorts;
    type Report = PlantReport;
    type Error = PlantSimError;

    fn open_ports(node: &StackNode, cfg: &StackConfig) -> Result<PlantPorts, IpcError> {
        open_plant_ports(node, cfg)
    }

    fn placement(r: &RealtimeConfig) -> (Option<usize>, u8) {
        (r.plant_core, r.plant_priority)
    }

    fn missing_t0() -> PlantSimError {
        PlantSimError::MissingT0
    }

    fn run_lockstep(
        cfg: &StackConfig,
        ports: &PlantPorts,
        peers: Peers,
    ) -> Result<PlantReport, PlantSimError> {
        plant_sim::lockstep::run_lockstep(cfg, ports, peers)
    }

    fn run_realtime(
        cfg: &StackConfig,
        ports: &PlantPorts,
        peers: Peers,
        t0_ns: u64,
    ) -> Result<PlantReport, PlantSimError> {
        plant_sim::driver::run_realtime(cfg, ports, peers, t0_ns)
    }

    fn cycles(report: &PlantReport) -> u64 {
        report.cycles
    }

    fn loop_allocations(report: &PlantReport) -> Option<u64> {
        report.loop_allocations
    }

    fn stages(report: &PlantReport) -> BTreeMap<String, StageStats> {
        let mut stages = BTreeMap::new();
        let t = &report.timing;
        for (name, h) in [
            ("hop_supervisor_plant", &t.hop_supervisor_plant),
            ("sample_to_applied", &t.sample_to_applied),
        ] {
            if let Some(s) = h.stats() {
                stages.insert(name.to_string(), s);
            }
        }
        stages
    }

    fn log_done(report: &PlantReport) {
        tracing::info!(
            "plant done: {} periods, {} torques applied, {} torque gaps, {} saturated, watchdog {}{}",
            report.cycles,
            report.torques_applied,
            report.torque_gaps,
            report.saturated_cycles,
            report
                .watchdog_tripped_at
                .map(|k| format!("tripped at cycle {k}"))
                .unwrap_or_else(|| "not tripped".into()),
            if report.stopped {
                ", stopped on request"
            } else {
                ""
            }
        );
    }
}

fn main() -> ExitCode {
    delta_ipc::child::main::<PlantSim>(|| Args::try_parse().map(|a| a.child))
}
