//! `supervisor run`: start the processes, gate, watch, summarise, shut down.

use std::path::PathBuf;
use std::time::Duration;

use delta_core::config::{ClockMode, StackConfig};
use delta_ipc::{Peers, Role, StackNode, open_supervisor_ports};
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

/// Runs the stack described by `cfg` and returns its summary: the refusals before anything
/// starts, the children, the gate (on this thread, with the watcher beside it), the children's
/// end, the summary.
pub fn run_stack(cfg: &StackConfig, opts: &RunOptions) -> Result<RunSummary, RunError> {
    let (lock, live) = refuse_before_start(cfg, opts)?;
    delta_rt::signal::install_stop_handler();
    let node = StackNode::new(&delta_rt::ipc_settings(cfg), Role::Supervisor)?;
    let ports = open_supervisor_ports(&node)?;
    let config_path = write_config(cfg)?;
    let mut stack = Stack::new(config_path.clone(), lock).with_stop_grace(stop_grace(cfg));
    let t0_ns = t0_of(cfg);
    let child = ChildArgs {
        config_path: config_path.clone(),
        instance: cfg.run.instance.clone(),
        t0_ns,
        with_recorder: opts.record.is_some() || live.is_some(),
        lock_fd: stack.lock_fd(),
    };
    start_children(cfg, opts, &ports, &mut stack, &child, live)?;
    let origin = wait_for_children(cfg, &ports, &mut stack, child.with_recorder)?;
    let (outcome, rt_desc) = gate_the_run(cfg, opts, &ports, &mut stack, t0_ns, origin)?;
    let children_ok = end_children(&mut stack, &outcome);
    Ok(summarise(
        cfg,
        &outcome,
        &stack,
        &config_path,
        rt_desc,
        children_ok,
    ))
}

/// The refusals before anything starts (exit 2): fault injection, an external plant, the
/// EtherCAT configuration, the instance (its lock first, held by every process of the stack
/// until the last exits, then the processes that do not take it, by their live iceoryx2
/// nodes; both before this process creates its node), the live view's address.
fn refuse_before_start(
    cfg: &StackConfig,
    opts: &RunOptions,
) -> Result<
    (
        delta_rt::instance_lock::InstanceLock,
        Option<std::net::SocketAddr>,
    ),
    RunError,
> {
    use crate::launch::preflight as pre;
    pre::check_fault_injection(cfg, opts.allow_fault_injection)?;
    pre::check_external_plant(cfg, opts.plant == PlantSource::External)?;
    pre::check_ethercat(cfg)?;
    let lock = delta_rt::instance_lock::InstanceLock::acquire(
        &cfg.run.instance,
        Role::Supervisor.as_str(),
    )?;
    pre::check_instance_free(&cfg.run.instance)?;
    let live = opts
        .live
        .as_deref()
        .map(pre::check_live_address)
        .transpose()?;
    Ok((lock, live))
}

/// T0, the start of cycle 0 on the monotonic clock (realtime only): far enough ahead for the
/// children to be up by then.
fn t0_of(cfg: &StackConfig) -> Option<u64> {
    (cfg.run.clock == ClockMode::Realtime).then(|| {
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
    })
}

/// The recorder (if the run records or serves the live view), the plant (or the wait for an
/// external one), then the controller.
fn start_children(
    cfg: &StackConfig,
    opts: &RunOptions,
    ports: &delta_ipc::SupervisorPorts,
    stack: &mut Stack,
    child: &ChildArgs,
    live: Option<std::net::SocketAddr>,
) -> Result<(), RunError> {
    if child.with_recorder {
        stack.push(spawn_recorder(child, opts.record.as_deref(), live)?);
    }
    match opts.plant {
        PlantSource::Sim => stack.push(spawn_plant(child)?),
        PlantSource::External => wait_for_external_plant(cfg, ports)?,
    }
    stack.push(spawn_controller(child)?);
    Ok(())
}

/// Waits for the children's ports (a child that dies meanwhile ends the wait at once), then
/// pins the controller's publisher of `torque_cmd`, the only one the gate trusts
/// (`gate::origin`).
fn wait_for_children(
    cfg: &StackConfig,
    ports: &delta_ipc::SupervisorPorts,
    stack: &mut Stack,
    recorder: bool,
) -> Result<gate::origin::CommandOrigin, RunError> {
    let peers = Peers { recorder };
    let connect = Duration::from_millis(delta_ipc::CONNECT_TIMEOUT_MS);
    let mut died: Option<String> = None;
    // Every peer of the gate's ports (subscribers and listeners) before it arms: the last
    // one missing names the timeout.
    let mut missing = Some("the children's ports");
    let waited = delta_ipc::services::wait_until(
        connect,
        || {
            if let Some(d) = stack.reap_exited() {
                died = Some(d.detail);
                return true;
            }
            missing = ports.missing_peer(peers);
            missing.is_none()
        },
        "the gate's peers",
    );
    if let (Err(delta_ipc::WaitError::NotReady { waited_ms, .. }), Some(what)) = (&waited, missing)
    {
        return Err(delta_ipc::WaitError::NotReady {
            what,
            waited_ms: *waited_ms,
        }
        .into());
    }
    waited?;
    if let Some(detail) = died {
        return Err(RunError::ChildFailed(detail));
    }
    let controller_pid = stack
        .procs
        .iter()
        .find(|p| p.role == Role::Controller)
        .map(|p| p.child.id());
    Ok(gate::origin::pin_controller(
        &ports.torque_cmd.service,
        &cfg.run.instance,
        controller_pid,
        connect,
    )?)
}

/// The gate, on this thread (realtime: SCHED_FIFO on its core, given back at the end), with
/// the processes watched from an ordinary thread (`gate::watcher`: pidfds of the children,
/// iceoryx2's dead nodes of an external plant), created before this thread takes SCHED_FIFO
/// and its core; the gate only reads what it reports. Returns what the gate observed and the
/// real-time settings it got.
fn gate_the_run(
    cfg: &StackConfig,
    opts: &RunOptions,
    ports: &delta_ipc::SupervisorPorts,
    stack: &mut Stack,
    t0_ns: Option<u64>,
    origin: gate::origin::CommandOrigin,
) -> Result<(gate::GateOutcome, String), RunError> {
    let plan = gate::watcher::WatchPlan {
        instance: cfg.run.instance.clone(),
        external: match opts.plant {
            PlantSource::Sim => Vec::new(),
            PlantSource::External => vec![Role::Plant],
        },
        core: t0_ns.and(cfg.realtime.plant_core),
        count_allocations: false,
        // Lockstep (no T0): its publishers block on a dead subscriber.
        cleanup_after_abnormal_exit: t0_ns.is_none(),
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
                    let o = gate::run_realtime(cfg, ports, watch, t0, origin)?;
                    (o, obtained.describe())
                }
                None => (
                    gate::run_lockstep(cfg, ports, watch, origin)?,
                    "lockstep (none requested)".to_string(),
                ),
            })
        })
        .map_err(RunError::Watcher)?;
    gated
}

/// Lets the children finish by themselves, or stops them; true when every one of them ended
/// by itself with status 0.
///
/// A stop request (SIGINT/SIGTERM to the supervisor; in process groups of their own, the
/// children did not get the terminal's signal, `crate::launch::children`) ended in the
/// category-1 stop, whose final torque off the plant acknowledged: they end as after a
/// complete run (the plant once it has applied it, the recorder once it has its last sample).
/// Stopping them at once lost the plant's last samples from the log on a loaded machine. After
/// a fault, or a stop that did not end in the final torque off (the paper's protocol, a second
/// Ctrl-C), they are stopped at once.
fn end_children(stack: &mut Stack, outcome: &gate::GateOutcome) -> bool {
    let ended_in_order = !outcome.stopped || (outcome.run_complete && !outcome.stop_escalated);
    let clean_exit = if outcome.fault.is_none() && ended_in_order {
        stack.wait_all(Duration::from_secs(3))
    } else {
        false
    };
    stack.shutdown();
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
    clean_exit && stack.all_succeeded()
}

/// The faults of the run: the gate's, else (a run that was not stopped) every child that did
/// not end with status 0. The recorder's death does not stop the robot (`recorder.required`
/// off): the run goes on, and the fault says from which cycle on the log is missing.
fn run_faults(
    outcome: &gate::GateOutcome,
    stack: &Stack,
    children_ok: bool,
) -> Vec<gate::report::FaultRecord> {
    if let Some(f) = &outcome.fault {
        return vec![f.clone()];
    }
    if outcome.stopped || children_ok {
        return Vec::new();
    }
    stack
        .procs
        .iter()
        .filter(|p| !p.exited.is_some_and(|e| e.success()))
        .map(|p| {
            let lost_at = match p.role {
                Role::Recorder => outcome.recorder_lost_at,
                _ => None,
            };
            let exit = p.exited.map(|e| e.numbers()).unwrap_or_default();
            gate::report::FaultRecord {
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
            }
        })
        .collect()
}

/// The run's summary: what the gate observed, the children's own end-of-run reports.
fn summarise(
    cfg: &StackConfig,
    outcome: &gate::GateOutcome,
    stack: &Stack,
    config_path: &std::path::Path,
    rt_desc: String,
    children_ok: bool,
) -> RunSummary {
    let exit_code = if outcome.stopped {
        EXIT_STOPPED
    } else if outcome.fault.is_some() || !children_ok {
        1
    } else {
        0
    };
    let faults = run_faults(outcome, stack, children_ok);
    let wall_s = outcome.wall_ns as f64 * 1e-9;
    let controller_report = ChildReport::take(config_path, Role::Controller);
    let plant_report = ChildReport::take(config_path, Role::Plant);
    let recorder = ChildReport::take(config_path, Role::Recorder).and_then(|r| r.recorder);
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
    let motion = crate::summary::MotionSummary::of_run(cfg, outcome.motion_cycles.clone());
    RunSummary {
        controller: cfg.run.controller.as_str().into(),
        scenario: motion.label.clone(),
        motion,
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
    }
}
