//! `supervisor run`: start the processes, gate, watch, summarise, shut down.

use std::path::PathBuf;
use std::time::Duration;

use delta_core::config::{ClockMode, StackConfig};
use delta_ipc::{Peers, Role, StackNode, Topic, open_supervisor_ports};
use delta_rt::instance_lock::InstanceLockError;
use delta_rt::rt::{RtRequest, setup_realtime};
use thiserror::Error;

use crate::launch::children::{
    ChildArgs, LaunchError, Stack, spawn_controller, spawn_plant, spawn_recorder, stop_grace,
    write_config,
};
use crate::outcome::{CommandError, CommandResult, print_report};
use crate::summary::RunSummary;
use delta_rt::child_report::ChildReport;
use gate::GateLoopError;

/// `supervisor run`: resolves the configuration and the log path, runs the stack, prints the
/// summary (text, or one JSON object with `--json`).
pub fn command(args: &crate::cli::RunArgs) -> CommandResult {
    let cfg = crate::cli::run_config(args).map_err(CommandError::bad_input)?;
    let record = match (args.no_record, &args.record) {
        (true, _) => None,
        (false, Some(p)) => Some(p.clone()),
        (false, None) => Some(
            crate::launch::record_path::default_record_path(&cfg).map_err(|e| {
                CommandError::failed(format!("cannot create the directory runs/: {e}"))
            })?,
        ),
    };
    if let Some(p) = &record {
        eprintln!("supervisor run: recording to {}", p.display());
    }
    if let Some(a) = &args.live {
        eprintln!("supervisor run: live view on ws://{a} (Foxglove WebSocket)");
    }
    let opts = RunOptions {
        record,
        live: args.live.clone(),
        allow_fault_injection: args.allow_fault_injection,
        plant: match args.plant {
            crate::cli::PlantArg::Sim => PlantSource::Sim,
            crate::cli::PlantArg::External => PlantSource::External,
            crate::cli::PlantArg::Ethercat => PlantSource::Sim,
        },
    };
    let summary = run_stack(&cfg, &opts).map_err(|e| match e {
        // Refused before any child started: the preflight checks, or a process of another
        // layout or configuration holding a service of the instance.
        // A process that created `torque` with room for a second publisher, or holds its one
        // publisher, is refused the same way (issue 13: only the gate publishes torques).
        RunError::Preflight(_)
        | RunError::InstanceLock(
            InstanceLockError::InUse { .. } | InstanceLockError::InvalidInstance(_),
        )
        | RunError::Ipc(delta_ipc::IpcError::Open(
            delta_ipc::OpenError::IncompatibleTypes { .. }
            | delta_ipc::OpenError::IncompatibleSettings { .. }
            | delta_ipc::OpenError::PublisherLimit { .. }
            | delta_ipc::OpenError::PublisherTaken { .. }
            | delta_ipc::OpenError::InvalidInstance(_),
        )) => CommandError::bad_input(&e),
        _ => CommandError::failed(&e),
    })?;
    print_report(args.json, &summary, RunSummary::to_text)?;
    Ok(summary.outcome())
}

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
    Rt(#[from] delta_rt::rt::RtError),
    /// Refused before anything started (exit code 2).
    #[error(transparent)]
    Preflight(#[from] crate::launch::preflight::PreflightError),
    /// The instance's lock is held by another stack, or cannot be taken (exit code 2).
    #[error(transparent)]
    InstanceLock(#[from] InstanceLockError),
    /// The process watcher thread could not be started.
    #[error("cannot start the process watcher thread: {0}")]
    Watcher(std::io::Error),
    /// A child process ended before the run started (its stderr says why).
    #[error("a process of the stack failed to start: {0}")]
    ChildFailed(String),
}

delta_ipc::ipc_error_from!(RunError);

/// How long `supervisor run --plant external` waits for the external plant to appear, ms.
pub const EXTERNAL_PLANT_WAIT_MS: u64 = 60_000;

/// Where the plant comes from (`supervisor run --plant`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum PlantSource {
    /// The supervisor starts `plant_sim`.
    #[default]
    Sim,
    /// A process started by someone else speaks the plant's side of the contract (e.g.
    /// `cargo run --release -p plant_sim --example external_plant`); the supervisor starts
    /// no plant and waits for it to subscribe to `torque`. Lockstep only.
    External,
}

/// Options of one run beyond the configuration.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Record to this MCAP file.
    pub record: Option<PathBuf>,
    /// Serve the live view on this address (`--live`, not yet checked: [`run_stack`] refuses
    /// one that cannot be parsed or listened on before anything starts).
    pub live: Option<String>,
    /// Run a configuration that arms `[fault_injection]` faults (test feature).
    pub allow_fault_injection: bool,
    /// The plant: started here, or external.
    pub plant: PlantSource,
}

/// Waits (at most [`EXTERNAL_PLANT_WAIT_MS`]) until a plant subscribes to `torque`, saying on
/// stderr what it waits for. The controller is started after it: it gives up on a plant that
/// is silent for `LOCKSTEP_PEER_TIMEOUT_NS`.
fn wait_for_external_plant(
    cfg: &StackConfig,
    ports: &delta_ipc::SupervisorPorts,
) -> Result<(), RunError> {
    eprintln!(
        "supervisor run: waiting up to {} s for an external plant on instance {:?} ({} \
         cycles, lockstep), e.g. `cargo run --release -p plant_sim --example external_plant \
         -- --instance {} --duration-s {}`",
        EXTERNAL_PLANT_WAIT_MS / 1000,
        cfg.run.instance,
        cfg.cycles(),
        cfg.run.instance,
        cfg.run.duration_s
    );
    delta_ipc::services::wait_until(
        Duration::from_millis(EXTERNAL_PLANT_WAIT_MS),
        || delta_ipc::services::subscriber_count(&ports.torque.service) >= 1,
        "no external plant subscribed to 'torque'",
    )?;
    eprintln!("supervisor run: the external plant is there; starting the controller");
    Ok(())
}

/// Runs the stack described by `cfg` and returns its summary.
pub fn run_stack(cfg: &StackConfig, opts: &RunOptions) -> Result<RunSummary, RunError> {
    crate::launch::preflight::check_fault_injection(cfg, opts.allow_fault_injection)?;
    crate::launch::preflight::check_external_plant(cfg, opts.plant == PlantSource::External)?;
    crate::launch::preflight::check_ethercat(cfg)?;
    // One stack per instance: the lock first (atomic, held by every process of the stack until
    // the last exits), then the processes that do not take it (an external plant, another
    // build) by their live iceoryx2 nodes. Both before this process creates its node.
    let lock = delta_rt::instance_lock::InstanceLock::acquire(
        &cfg.run.instance,
        Role::Supervisor.as_str(),
    )?;
    crate::launch::preflight::check_instance_free(&cfg.run.instance)?;
    let live = opts
        .live
        .as_deref()
        .map(crate::launch::preflight::check_live_address)
        .transpose()?;
    delta_rt::signal::install_stop_handler();
    let node = StackNode::new(&delta_rt::ipc_settings(cfg), Role::Supervisor)?;
    let ports = open_supervisor_ports(&node)?;
    let config_path = write_config(cfg)?;
    let stack_config_path = config_path.clone();
    let mut stack = Stack::new(config_path.clone(), lock).with_stop_grace(stop_grace(cfg));

    let realtime = cfg.run.clock == ClockMode::Realtime;
    let t0_ns = realtime.then(|| {
        let now = delta_rt::clock::monotonic_ns();
        match cfg.hardware.plant {
            // The drives sample at SYNC0: T0 on its grid makes every t_k a SYNC0 instant. The
            // plant opens the bus before T0 (`hardware.ethercat.start_margin_ms`).
            delta_core::config::PlantKind::Ethercat => delta_core::config::ethercat_aligned_t0(
                now + cfg.hardware.ethercat.start_margin_ms * 1_000_000,
                cfg.run.period_ns,
            ),
            delta_core::config::PlantKind::Sim => now + START_MARGIN_NS,
        }
    });
    let peers = Peers {
        recorder: opts.record.is_some() || live.is_some(),
    };
    let child = ChildArgs {
        config_path,
        instance: cfg.run.instance.clone(),
        t0_ns,
        with_recorder: peers.recorder,
        lock_fd: stack.lock_fd(),
    };
    if peers.recorder {
        stack.push(spawn_recorder(&child, opts.record.as_deref(), live)?);
    }
    match opts.plant {
        PlantSource::Sim => stack.push(spawn_plant(&child)?),
        PlantSource::External => wait_for_external_plant(cfg, &ports)?,
    }
    stack.push(spawn_controller(&child)?);

    // Wait for the children's ports; a child that dies meanwhile ends the wait at once.
    let connect = Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    let mut died: Option<String> = None;
    delta_ipc::services::wait_until(
        connect,
        || {
            if let Some(d) = stack.reap_exited() {
                died = Some(d.detail);
                return true;
            }
            use delta_ipc::services::subscriber_count as n;
            n(&ports.torque.service) >= peers.subscribers(Topic::Torque)
                && n(&ports.state.service) >= peers.subscribers(Topic::SupervisorState)
                && n(&ports.events.service) >= peers.subscribers(Topic::Events)
        },
        "the plant has not subscribed to 'torque'",
    )?;
    if let Some(detail) = died {
        return Err(RunError::ChildFailed(detail));
    }
    // The gate trusts only the controller's publisher of `torque_cmd` (`gate::origin`).
    let controller_pid = stack
        .procs
        .iter()
        .find(|p| p.role == Role::Controller)
        .map(|p| p.child.id());
    let origin = gate::origin::pin_controller(
        &ports.torque_cmd.service,
        &cfg.run.instance,
        controller_pid,
        connect,
    )?;

    // The processes are watched from an ordinary thread (`crate::launch::watcher`: pidfds of the
    // children, iceoryx2's dead nodes of an external plant), created before this thread takes
    // SCHED_FIFO and its core; the gate only reads what it reports.
    let plan = gate::watcher::WatchPlan {
        instance: cfg.run.instance.clone(),
        external: match opts.plant {
            PlantSource::Sim => Vec::new(),
            PlantSource::External => vec![Role::Plant],
        },
        core: if realtime {
            cfg.realtime.plant_core
        } else {
            None
        },
        count_allocations: false,
    };
    let (gated, _watcher_stats) =
        gate::watcher::with_watcher(&mut stack.procs, &plan, |watch| -> Result<_, RunError> {
            Ok(match t0_ns {
                Some(t0) => {
                    let r = &cfg.realtime;
                    // Given back at the end of the run: the next run of this process (the
                    // blocks of bench-jitter) starts its watcher and children from a
                    // thread of normal scheduling on every core.
                    let _restore = delta_rt::rt::SchedulingGuard::save();
                    let obtained = setup_realtime(&RtRequest {
                        core: r.supervisor_core,
                        fifo_priority: Some(r.supervisor_priority),
                        lock_memory: r.lock_memory,
                        hold_dma_latency: false,
                        require: r.require,
                    })?;
                    let o = gate::run_realtime(cfg, &ports, watch, t0, origin)?;
                    (o, obtained.describe())
                }
                None => (
                    gate::run_lockstep(cfg, &ports, watch, origin)?,
                    "lockstep (none requested)".to_string(),
                ),
            })
        })
        .map_err(RunError::Watcher)?;
    let (outcome, rt_desc) = gated?;

    // Let the children finish by themselves; stop them if they do not. A stop request
    // (SIGINT/SIGTERM to the supervisor; in process groups of their own, the children did not
    // get the terminal's signal, `crate::launch::children`) ended in the category-1 stop, whose
    // final torque off the plant acknowledged: they end as after a complete run (the plant
    // once it has applied it, the recorder once it has its last sample). Stopping them at once
    // lost the plant's last samples from the log on a loaded machine. After a fault, or a
    // stop that did not end in the final torque off (the paper's protocol, a second Ctrl-C),
    // they are stopped at once.
    let ended_in_order = !outcome.stopped || (outcome.run_complete && !outcome.stop_escalated);
    let clean_exit = if outcome.fault.is_none() && ended_in_order {
        stack.wait_all(Duration::from_secs(3))
    } else {
        false
    };
    stack.shutdown();
    let children_ok = clean_exit && stack.all_succeeded();

    if outcome.stopped {
        eprintln!(
            "supervisor: {}",
            if outcome.stop_escalated {
                "stopped: a second Ctrl-C turned the torque off at once (stop category 0)"
            } else {
                "stopped: safe stop, then torque off (stop category 1; a second Ctrl-C during \
                 it turns the torque off at once)"
            }
        );
    }
    let exit_code = if outcome.stopped {
        EXIT_STOPPED
    } else if outcome.fault.is_some() || !children_ok {
        1
    } else {
        0
    };
    let mut faults: Vec<_> = outcome.fault.iter().cloned().collect();
    if outcome.fault.is_none() && !outcome.stopped && !children_ok {
        for p in &stack.procs {
            if !p.exited.is_some_and(|e| e.success()) {
                // The recorder's death does not stop the robot (`recorder.required` off): the
                // run goes on, and the summary says from which cycle on the log is missing.
                let lost_at = match p.role {
                    Role::Recorder => outcome.recorder_lost_at,
                    _ => None,
                };
                let exit = p.exited.map(|e| e.numbers()).unwrap_or_default();
                faults.push(gate::report::FaultRecord {
                    exit_code: exit.exit_code,
                    signal: exit.signal,
                    code: 0,
                    reason: format!("{}-failed", p.role.as_str()),
                    cycle: lost_at.unwrap_or(outcome.cycles),
                    detected_cycle: lost_at.unwrap_or(outcome.cycles),
                    message: format!(
                        "{} ended with {}",
                        p.role.as_str(),
                        p.exited
                            .map_or_else(|| "no exit status".into(), |e| e.to_string())
                    ),
                });
            }
        }
    }
    let wall_s = outcome.wall_ns as f64 * 1e-9;
    let controller_report = ChildReport::take(&stack_config_path, Role::Controller);
    let plant_report = ChildReport::take(&stack_config_path, Role::Plant);
    let recorder = ChildReport::take(&stack_config_path, Role::Recorder).and_then(|r| r.recorder);
    let timing = outcome.timing.report(plant_report.as_ref());
    let published = crate::summary::Published {
        sensor: plant_report.as_ref().and_then(|r| r.published),
        torque_cmd: controller_report.as_ref().and_then(|r| r.published),
    };
    let loop_allocations = gate::timing::LoopAllocations {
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
        phases: if cfg.run.phases {
            crate::summary::PhaseTime::of_run(&outcome.phase_starts, outcome.cycles, cfg.period_s())
        } else {
            Vec::new()
        },
        cycles_completed: outcome.completed,
        cycles_late: outcome.late,
        cycles_missed: outcome.missed,
        rmse_t_mm: outcome.metrics.rmse_t_mm(),
        rmse_j_deg: outcome.metrics.rmse_j_deg(),
        metric_samples: outcome.metrics.samples(),
        max_abs_torque_nm: outcome.max_abs_tau_nm,
        saturated_cycles: outcome.clamped,
        deadline_misses: outcome.late + outcome.missed,
        late_by_stage: outcome.late_by_stage,
        final_state: outcome.final_mode.as_str().into(),
        faults,
        theta_hat_final: outcome.theta_hat_final,
        wall_s,
        speed_x_realtime: if wall_s > 0.0 {
            outcome.cycles as f64 * cfg.period_s() / wall_s
        } else {
            0.0
        },
        wake_latency_us: outcome.wake_hist.percentiles_us(),
        loop_latency_us: outcome.loop_hist.percentiles_us(),
        drops: outcome.drops,
        published,
        plant_applied: outcome.plant_applied,
        torque_off_acknowledged: outcome.torque_off_acknowledged,
        stale_sensor_cycles: outcome.stale_cycles,
        foreign_commands: outcome.foreign_commands,
        rt_supervisor: rt_desc,
        exit_code,
        timing,
        loop_allocations,
        recorder,
        processes: stack.exits(),
    })
}
