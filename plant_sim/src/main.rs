//! `plant_sim --config FILE --instance NAME [--t0-ns N]`: the simulated robot.
//! Exit codes: 0 done (or stopped on request), 1 runtime error, 2 bad arguments or config.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use delta_core::config::{ClockMode, StackConfig};
use delta_ipc::rt::{RtRequest, setup_realtime};
use delta_ipc::{Peers, Role, StackNode, open_plant_ports};

/// Counts the loop's allocations (`delta_ipc::alloc_count`).
#[global_allocator]
static ALLOC: delta_ipc::alloc_count::CountingAlloc = delta_ipc::alloc_count::CountingAlloc;

/// The delta-rt simulated robot (plant) process (normally started by `supervisor run`).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Resolved stack configuration (TOML) written by the supervisor.
    #[arg(long)]
    config: PathBuf,
    /// Instance name (prefix of every service name); overrides the file's run.instance.
    #[arg(long)]
    instance: Option<String>,
    /// Monotonic start time T0, ns (realtime mode).
    #[arg(long)]
    t0_ns: Option<u64>,
    /// A recorder subscribes too: wait for it before publishing.
    #[arg(long)]
    with_recorder: bool,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .init();
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    let cfg = match load(&args) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("{e:#}");
            return ExitCode::from(2);
        }
    };
    match run(&args, &cfg) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(1)
        }
    }
}

fn load(args: &Args) -> anyhow::Result<StackConfig> {
    let mut cfg = StackConfig::from_file(&args.config)?;
    if let Some(i) = &args.instance {
        cfg.run.instance = i.clone();
        cfg.validate()?;
    }
    Ok(cfg)
}

fn run(args: &Args, cfg: &StackConfig) -> anyhow::Result<()> {
    delta_ipc::signal::install_stop_handler();
    let node = StackNode::new(cfg, Role::Plant).context("plant_sim: opening the node")?;
    let ports = open_plant_ports(&node, cfg).context("plant_sim: opening the ports")?;
    let peers = Peers {
        recorder: args.with_recorder,
    };
    let report = match cfg.run.clock {
        ClockMode::Lockstep => plant_sim::lockstep::run_lockstep(cfg, &ports, peers)?,
        ClockMode::Realtime => {
            let t0 = args.t0_ns.ok_or(plant_sim::PlantSimError::MissingT0)?;
            let r = &cfg.realtime;
            let obtained = setup_realtime(&RtRequest {
                core: r.io_core,
                fifo_priority: Some(r.io_priority),
                lock_memory: r.lock_memory,
                hold_dma_latency: r.hold_dma_latency,
                require: r.require,
            })?;
            tracing::info!("plant real-time set-up: {}", obtained.describe());
            let report = plant_sim::driver::run_realtime(cfg, &ports, peers, t0)?;
            drop(obtained);
            report
        }
    };
    let mut stages = std::collections::BTreeMap::new();
    let t = &report.timing;
    for (name, h) in [
        ("hop_supervisor_plant", &t.hop_supervisor_plant),
        ("sample_to_applied", &t.sample_to_applied),
    ] {
        if let Some(s) = h.stats() {
            stages.insert(name.to_string(), s);
        }
    }
    let child_report = delta_ipc::child_report::ChildReport {
        role: Role::Plant.as_str().into(),
        cycles: report.cycles,
        loop_allocations: report.loop_allocations,
        stages,
    };
    if let Err(e) = child_report.write(&args.config, Role::Plant) {
        tracing::warn!("plant_sim: cannot write the end-of-run report: {e}");
    }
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
    Ok(())
}
