//! `plant_sim --config FILE --instance NAME [--t0-ns N]`: the simulated robot.
//! Exit codes: 0 done (or stopped on request), 1 runtime error, 2 bad arguments or config.
//!
//! The shared child-process entry (arguments, logging, config, real-time set-up, report) is
//! `delta_rt::child`; this file states what is the plant's own: its role, ports, core and
//! priority, loops and timing stages.

use std::collections::BTreeMap;
use std::process::ExitCode;

use clap::Parser;
use delta_core::config::{PlantKind, RealtimeConfig, StackConfig};
use delta_ipc::{GateIdentity, OpenError, Peers, PlantPorts, Role, StackNode, open_plant_ports};
use delta_rt::child::{ChildArgs, ChildProcess};
use delta_rt::timing::StageStats;

use ethercat::EthercatHardware;
use plant_sim::{PlantReport, PlantSimError, SimHardware};

/// Counts the loop's allocations (`delta_rt::alloc_count`).
#[global_allocator]
static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;

/// The delta-rt simulated robot (plant) process (normally started by `supervisor run`).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
}

/// The plant simulator as a child process of the stack.
struct PlantSim;

/// The gate this plant trusts: the publisher of `<instance>.supervisor` created by the plant's
/// parent process (`supervisor run` starts the plant after it opened the gate's publisher).
fn gate_of(cfg: &StackConfig) -> GateIdentity {
    GateIdentity::of_instance(&cfg.run.instance).in_process(std::os::unix::process::parent_id())
}

impl ChildProcess for PlantSim {
    const ROLE: Role = Role::Plant;
    const NAME: &'static str = "plant_sim";
    type Ports = PlantPorts;
    type Report = PlantReport;
    type Error = PlantSimError;

    fn open_ports(node: &StackNode) -> Result<PlantPorts, OpenError> {
        open_plant_ports(node)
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
        let mut hw = SimHardware::new(cfg)?;
        plant_sim::lockstep::run_lockstep(&mut hw, cfg, ports, peers, &gate_of(cfg))
    }

    fn run_realtime(
        cfg: &StackConfig,
        ports: &PlantPorts,
        peers: Peers,
        t0_ns: u64,
    ) -> Result<PlantReport, PlantSimError> {
        let gate = gate_of(cfg);
        match cfg.hardware.plant {
            PlantKind::Sim => {
                let mut hw = SimHardware::new(cfg)?;
                plant_sim::realtime::run_realtime(&mut hw, cfg, ports, peers, &gate, t0_ns)
            }
            PlantKind::Ethercat => {
                // Up to SAFE-OP with DC SYNC0 before the loop; `enable` requests OP and runs
                // the CiA 402 enable sequence; `disable` (and `Drop`) the quick stop.
                let mut hw = EthercatHardware::open(cfg)?;
                plant_sim::realtime::run_realtime(&mut hw, cfg, ports, peers, &gate, t0_ns)
            }
        }
    }

    fn cycles(report: &PlantReport) -> u64 {
        report.cycles
    }

    fn loop_allocations(report: &PlantReport) -> Option<u64> {
        report.loop_allocations
    }

    fn published(report: &PlantReport) -> u64 {
        report.sensor_published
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
        let last = report
            .last_gate_torque_cycle
            .map_or_else(|| "none".to_string(), |m| m.to_string());
        tracing::info!(
            "plant done: {} periods, {} torques applied, {} torques refused (not from the \
             gate), {} clamped to the safety limit, {} torque gaps, {} saturated, last gate \
             torque in cycle {last}, watchdog {} (limit {} periods), non-finite torque {}{}",
            report.cycles,
            report.torques_applied,
            report.torques_refused,
            report.torques_clamped,
            report.torque_gaps,
            report.saturated_cycles,
            report
                .watchdog_tripped_at
                .map(|k| format!("tripped at cycle {k}"))
                .unwrap_or_else(|| "not tripped".into()),
            report.watchdog_periods,
            report
                .non_finite_at
                .map(|k| format!("at cycle {k} (torque off)"))
                .unwrap_or_else(|| "none".into()),
            if report.stopped {
                ", stopped on request"
            } else {
                ""
            }
        );
    }
}

fn main() -> ExitCode {
    delta_rt::child::main::<PlantSim>(|| Args::try_parse().map(|a| a.child))
}
