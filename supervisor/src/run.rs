//! `supervisor run`: start the processes, gate, watch, summarise, shut down.

use std::path::PathBuf;
use std::time::Duration;

use delta_core::config::{ClockMode, StackConfig};
use delta_ipc::rt::{RtRequest, setup_realtime};
use delta_ipc::{Peers, Role, StackNode, Topic, open_supervisor_ports};
use thiserror::Error;

use crate::gate_loop::{self, GateLoopError};
use crate::launcher::{
    ChildArgs, LaunchError, Stack, spawn_controller, spawn_plant, spawn_recorder, write_config,
};
use crate::summary::RunSummary;
use delta_ipc::child_report::ChildReport;

/// How far in the future T0 is set in realtime mode, so the children are up by then, ns.
pub const START_MARGIN_NS: u64 = 1_000_000_000;

/// Exit code of a run stopped by SIGINT/SIGTERM.
pub const EXIT_STOPPED: i32 = 130;

/// Errors that prevent a run (faults are not errors: they are in the summary).
#[derive(Debug, Error)]
pub enum RunError {
    /// IPC set-up failed.
    #[error(transparent)]
    Ipc(#[from] delta_ipc::IpcError),
    /// Starting a process failed.
    #[error(transparent)]
    Launch(#[from] LaunchError),
    /// The gate loop failed.
    #[error(transparent)]
    Gate(#[from] GateLoopError),
    /// A required real-time setting could not be obtained.
    #[error(transparent)]
    Rt(#[from] delta_ipc::rt::RtError),
    /// Refused before anything started (exit code 2).
    #[error(transparent)]
    Preflight(#[from] crate::preflight::PreflightError),
    /// The process watcher thread could not be started.
    #[error("cannot start the process watcher thread: {0}")]
    Watcher(std::io::Error),
    /// A child process ended before the run started (its stderr says why).
    #[error("a process of the stack failed to start: {0}")]
    ChildFailed(String),
}

/// Options of one run beyond the configuration.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Record to this MCAP file.
    pub record: Option<PathBuf>,
    /// Run a configuration that arms `[fault_injection]` faults (test feature).
    pub allow_fault_injection: bool,
}

/// Runs the stack described by `cfg` and returns its summary.
pub fn run_stack(cfg: &StackConfig, opts: &RunOptions) -> Result<RunSummary, RunError> {
    crate::preflight::check_fault_injection(cfg, opts.allow_fault_injection)?;
    crate::preflight::check_instance_free(&cfg.run.instance)?;
    delta_ipc::signal::install_stop_handler();
    let node = StackNode::new(cfg, Role::Supervisor)?;
    let ports = open_supervisor_ports(&node, cfg)?;
    let config_path = write_config(cfg)?;
    let stack_config_path = config_path.clone();
    let mut stack = Stack::new(config_path.clone(), &cfg.run.instance);

    let realtime = cfg.run.clock == ClockMode::Realtime;
    let t0_ns = realtime.then(|| delta_ipc::clock::monotonic_ns() + START_MARGIN_NS);
    let peers = Peers {
        recorder: opts.record.is_some(),
    };
    let child = ChildArgs {
        config_path,
        instance: cfg.run.instance.clone(),
        t0_ns,
        with_recorder: peers.recorder,
    };
    if let Some(out) = &opts.record {
        stack.push(spawn_recorder(&child, out)?);
    }
    stack.push(spawn_plant(&child)?);
    stack.push(spawn_controller(&child)?);

    // Wait for the children's ports; a child that dies meanwhile ends the wait at once.
    let connect = Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    let mut died: Option<String> = None;
    delta_ipc::services::wait_until(
        connect,
        || {
            if let Some(d) = crate::gate_loop::Watch::poll(&mut stack) {
                died = Some(d.detail);
                return true;
            }
            use delta_ipc::services::subscriber_count as n;
            n(&ports.torque.service) >= peers.subscribers(Topic::Torque)
                && n(&ports.state.service) >= peers.subscribers(Topic::SupervisorState)
                && n(&ports.events.service) >= peers.subscribers(Topic::Events)
        },
        || "the plant has not subscribed to 'torque'".to_string(),
    )?;
    if let Some(detail) = died {
        return Err(RunError::ChildFailed(detail));
    }

    // The processes are watched from an ordinary thread (`crate::watcher`), created before
    // this thread takes SCHED_FIFO and its core; the gate only reads what it reports.
    let watcher_core = if realtime {
        cfg.realtime.plant_core
    } else {
        None
    };
    let gated =
        crate::watcher::with_watcher(&mut stack, watcher_core, |watch| -> Result<_, RunError> {
            Ok(match t0_ns {
                Some(t0) => {
                    let r = &cfg.realtime;
                    let obtained = setup_realtime(&RtRequest {
                        core: r.supervisor_core,
                        fifo_priority: Some(r.supervisor_priority),
                        lock_memory: r.lock_memory,
                        hold_dma_latency: false,
                        require: r.require,
                    })?;
                    let o = gate_loop::run_realtime(cfg, &ports, watch, t0)?;
                    (o, obtained.describe())
                }
                None => (
                    gate_loop::run_lockstep(cfg, &ports, watch)?,
                    "lockstep (none requested)".to_string(),
                ),
            })
        })
        .map_err(RunError::Watcher)?;
    let (outcome, rt_desc) = gated?;

    // Let the children finish by themselves; stop them if they do not.
    let clean_exit = if outcome.fault.is_none() {
        stack.wait_all(Duration::from_secs(3))
    } else {
        false
    };
    stack.shutdown(Duration::from_secs(2));
    let children_ok = clean_exit && stack.all_succeeded();

    let exit_code = if outcome.stopped {
        EXIT_STOPPED
    } else if outcome.fault.is_some() || !children_ok {
        1
    } else {
        0
    };
    let mut faults: Vec<_> = outcome.fault.iter().cloned().collect();
    if outcome.fault.is_none() && !children_ok {
        for p in &stack.procs {
            if p.exited.as_deref() != Some("exit status: 0") {
                // The recorder's death does not stop the robot (`recorder.required` off): the
                // run goes on, and the summary says from which cycle on the log is missing.
                let lost_at = match p.role {
                    Role::Recorder => outcome.recorder_lost_at,
                    _ => None,
                };
                faults.push(crate::summary::FaultRecord {
                    code: 0,
                    reason: format!("{}-failed", p.role.as_str()),
                    cycle: lost_at.unwrap_or(outcome.cycles),
                    detected_cycle: lost_at.unwrap_or(outcome.cycles),
                    message: format!(
                        "{} ended with {}",
                        p.role.as_str(),
                        p.exited.as_deref().unwrap_or("?")
                    ),
                });
            }
        }
    }
    let wall_s = outcome.wall_ns as f64 * 1e-9;
    let controller_report = ChildReport::take(&stack_config_path, Role::Controller);
    let plant_report = ChildReport::take(&stack_config_path, Role::Plant);
    let timing = outcome.timing.report(plant_report.as_ref());
    let loop_allocations = crate::timing::LoopAllocations {
        controller: controller_report.and_then(|r| r.loop_allocations),
        plant: plant_report.and_then(|r| r.loop_allocations),
        supervisor: outcome.loop_allocations,
    };
    Ok(RunSummary {
        controller: cfg.run.controller.as_str().into(),
        scenario: cfg.run.scenario.as_str().into(),
        clock: cfg.run.clock.as_str().into(),
        instance: cfg.run.instance.clone(),
        cycles: outcome.cycles,
        cycles_completed: outcome.completed,
        cycles_late: outcome.late,
        cycles_missed: outcome.missed,
        rmse_t_mm: outcome.metrics.rmse_t_mm(),
        rmse_j_deg: outcome.metrics.rmse_j_deg(),
        metric_samples: outcome.metrics.samples(),
        max_abs_torque_nm: outcome.max_abs_tau_nm,
        saturated_cycles: outcome.clamped,
        deadline_misses: outcome.late + outcome.missed,
        final_state: outcome.final_mode.as_str().into(),
        faults,
        theta_hat_final: outcome.theta_hat_final,
        wall_s,
        speed_x_realtime: if wall_s > 0.0 {
            cfg.run.duration_s / wall_s
        } else {
            0.0
        },
        wake_latency_us: outcome.wake_hist.percentiles_us(),
        loop_latency_us: outcome.loop_hist.percentiles_us(),
        drops: outcome.drops,
        stale_sensor_cycles: outcome.stale_cycles,
        rt_supervisor: rt_desc,
        exit_code,
        timing,
        loop_allocations,
    })
}
