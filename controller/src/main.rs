//! `controller --config FILE --instance NAME [--t0-ns N]`: the controller process.
//! Exit codes: 0 done (or stopped on request), 1 runtime error, 2 bad arguments or config.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use delta_core::config::{ClockMode, StackConfig};
use delta_ipc::rt::{RtRequest, setup_realtime};
use delta_ipc::{Peers, Role, StackNode, open_controller_ports};

/// Counts the loop's allocations (`delta_ipc::alloc_count`).
#[global_allocator]
static ALLOC: delta_ipc::alloc_count::CountingAlloc = delta_ipc::alloc_count::CountingAlloc;

/// The delta-rt controller process (normally started by `supervisor run`).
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
    let node = StackNode::new(cfg, Role::Controller).context("controller: opening the node")?;
    let ports = open_controller_ports(&node, cfg).context("controller: opening the ports")?;
    let peers = Peers {
        recorder: args.with_recorder,
    };
    let report = match cfg.run.clock {
        ClockMode::Lockstep => controller::lockstep::run_lockstep(cfg, &ports, peers)?,
        ClockMode::Realtime => {
            let t0 = args.t0_ns.ok_or(controller::ControllerError::MissingT0)?;
            let r = &cfg.realtime;
            let obtained = setup_realtime(&RtRequest {
                core: r.controller_core,
                fifo_priority: Some(r.controller_priority),
                lock_memory: r.lock_memory,
                hold_dma_latency: r.hold_dma_latency,
                require: r.require,
            })?;
            tracing::info!("controller real-time set-up: {}", obtained.describe());
            let report = controller::rt_loop::run_realtime(cfg, &ports, peers, t0)?;
            drop(obtained);
            report
        }
    };
    let child_report = delta_ipc::child_report::ChildReport {
        role: Role::Controller.as_str().into(),
        cycles: report.cycles_done,
        loop_allocations: report.loop_allocations,
        stages: Default::default(),
    };
    if let Err(e) = child_report.write(&args.config, Role::Controller) {
        tracing::warn!("controller: cannot write the end-of-run report: {e}");
    }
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
    Ok(())
}
