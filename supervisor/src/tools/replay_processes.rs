//! `supervisor replay LOG --through-processes`: the recorded samples through the real
//! `controller` process.
//!
//! The release binary `controller` (next to this executable) is started as `supervisor run`
//! starts it ([`crate::launch::children`]), on an instance of its own (`replay-<pid>-<n>`), in
//! lockstep, with the log's configuration (plus `--controller` / `--config`). There is no gate
//! and no plant: this process plays the plant's part of the contract. For each cycle in which
//! the recorded controller stepped its law it publishes that cycle's sensor sample (the
//! `/delta/sensor` record as a `delta_ipc::SensorSample`) and notifies `sensor/ready`, waits
//! for the `torque_cmd` and `controller_state` the process answers, and hands the answer to the
//! same comparison as the in-process replay (`replay::compare`).
//!
//! Realtime logs. The recorded controller did not step in every cycle: in a *stale* cycle
//! sample k had not come within its wait, and it held its last command (flagged
//! `sensor_stale`); a *skipped* cycle (it woke more than a period late) has no command at all.
//! The controller's lockstep loop answers every sample it receives, so it is given only the
//! samples the recorded controller stepped on, in order: its law then steps exactly as it
//! stepped in the run (`ControllerCore::step(seq, q)`, the gaps between steps included, which
//! set the velocity estimate's and the integrators' `dt`). A stale cycle is compared as the
//! hold of the process's previous answer, as the in-process replay does. The controller learns
//! nothing else from the log. What is therefore **not** replayed through the process for a
//! realtime log: its realtime loop (the 1 ms clock, the wait for the sample, the decision that
//! a cycle is stale or skipped: those come from the log) and the hold itself in a stale cycle
//! (the replay holds). The process's own command `seq`, `sensor_gaps` and stage times are its
//! lockstep loop's and are not compared (it counts the samples it was not given as gaps).
//!
//! Injected faults (`[fault_injection]`) are disarmed in the process, as the in-process replay
//! does not inject them either: both compare the law.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use delta_core::config::{ClockMode, FaultInjectionConfig, StackConfig};
use delta_ipc::services::{Ipc, publisher_count, subscriber_count, wait_any_event_until_ns};
use delta_ipc::{
    CMD_FLAG_LAW_ERROR, ControllerState, Incoming, OpenError, Outgoing, Role, SENSOR_FLAG_WATCHDOG,
    SendError, SensorSample, StackNode, Topic, TorqueCmd, Wake,
};
use delta_rt::child_report::{ChildReport, report_path};
use delta_rt::clock::monotonic_ns;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use recorder::messages::SensorRecord;

use super::replay::{
    Answer, Answerer, LogSource, ProcessRun, ReplayError, ReplayFailure, ReplayOut, ReplayPath,
    ReplayReport, empty_report, replay_with,
};
use crate::launch::children::{ChildArgs, LaunchError, Stack, spawn_controller, write_config};

/// How long the controller process may take to open its ports, ns.
const CONNECT_TIMEOUT_NS: u64 = delta_ipc::CONNECT_TIMEOUT_MS * 1_000_000;

/// How long one answer may take, ns (a lockstep answer takes microseconds; this bounds a hang).
const ANSWER_TIMEOUT_NS: u64 = delta_ipc::LOCKSTEP_PEER_TIMEOUT_NS;

/// Longest single wait between two checks of the stop flag and of the process, ns.
const WAIT_SLICE_NS: u64 = 1_000_000;

/// Why a through-processes replay could not be carried out (at run time: exit 1).
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The controller could not be started.
    #[error(transparent)]
    Launch(#[from] LaunchError),
    /// The replay's own ports could not be opened.
    #[error("replay: opening the ports: {0}")]
    Open(#[from] OpenError),
    /// The replay's instance lock could not be taken.
    #[error("replay: {0}")]
    Lock(#[from] delta_rt::instance_lock::InstanceLockError),
    /// A sample could not be published.
    #[error("replay: publishing sample {seq}: {source}")]
    Send {
        /// The sample's seq.
        seq: u64,
        /// Why.
        source: SendError,
    },
    /// The controller process ended before it answered.
    #[error("the controller process ended ({status}) while the replay waited for {what}")]
    Exited {
        /// Its exit status.
        status: String,
        /// What was waited for.
        what: String,
    },
    /// The controller process did not answer in time.
    #[error("the controller process gave no {what} within {timeout_ms} ms")]
    Timeout {
        /// What was waited for.
        what: String,
        /// How long was waited.
        timeout_ms: u64,
    },
    /// The controller process answered something else than the sample it was given.
    #[error("the controller process answered {got}, not {want}")]
    WrongAnswer {
        /// What it answered.
        got: String,
        /// What it was asked.
        want: String,
    },
    /// The lockstep loop cannot take the sample (it waits for `seq >= k` and runs the run's
    /// cycles): this log cannot be replayed through the process from there on.
    #[error(
        "sample {seq} cannot be given to the controller's lockstep loop as its answer {k} (of \
         {cycles}): it takes samples with seq >= its cycle, at most the run's cycles"
    )]
    CannotTake {
        /// The sample's seq.
        seq: u64,
        /// The loop's cycle.
        k: u64,
        /// The loop's length.
        cycles: u64,
    },
    /// The controller process did not end cleanly after the replay.
    #[error("the controller process ended with {0} after the replay")]
    BadExit(String),
    /// SIGINT / SIGTERM.
    #[error("stopped")]
    Stopped,
    /// A sample after [`ControllerProcess::finish`] closed the replay's ports.
    #[error("the replay's ports are closed: the controller process was finished")]
    Closed,
}

/// The ports of the plant's side of the contract, and the subscriber of the controller state.
#[derive(Debug)]
struct ReplayPorts {
    sensor: Outgoing<SensorSample>,
    sensor_ready: Wake<Notifier<Ipc>>,
    torque_cmd: Incoming<TorqueCmd>,
    torque_cmd_ready: Wake<Listener<Ipc>>,
    state: Incoming<ControllerState>,
    /// The gate's park request, as the run's gate sent it (the run's phases).
    park: Wake<Notifier<Ipc>>,
}

impl ReplayPorts {
    fn open(node: &StackNode) -> Result<Self, OpenError> {
        use delta_ipc::ports::{incoming, listener, notifier, outgoing};
        Ok(Self {
            sensor: outgoing(node, Topic::Sensor)?,
            sensor_ready: notifier(node, Topic::Sensor)?,
            torque_cmd: incoming(node, Topic::TorqueCmd)?,
            torque_cmd_ready: listener(node, Topic::TorqueCmd)?,
            state: incoming(node, Topic::ControllerState)?,
            park: node.park_notifier()?,
        })
    }
}

/// The payload the recorded controller received, rebuilt from its `/delta/sensor` record
/// (through the payload type, as the recorder wrote it from one). Flags the log does not
/// carry (start-up, hardware fault) are zero, as is any field of a newer payload; the
/// controller reads `seq`, `t_sample_ns` and `q_rad`.
#[allow(clippy::needless_update)] // fields a newer payload adds, and the log lacks, stay zero
pub fn sensor_payload(r: &SensorRecord) -> SensorSample {
    SensorSample {
        seq: r.seq,
        t_sample_ns: r.t_sample_ns,
        t_publish_ns: r.t_publish_ns,
        q_rad: r.q_rad,
        tau_applied_nm: r.tau_applied_nm,
        tau_applied_seq: r.tau_applied_seq,
        flags: if r.watchdog_tripped {
            SENSOR_FLAG_WATCHDOG
        } else {
            0
        },
        torque_gaps: u32::try_from(r.torque_gaps).unwrap_or(u32::MAX),
        tau_applied_gate_seq: r.tau_applied_gate_seq,
        refused_torques: u32::try_from(r.refused_torques).unwrap_or(u32::MAX),
        ..SensorSample::default()
    }
}

/// The configuration the controller process gets: the replay's (the log's, with
/// `--controller` / `--config`) in lockstep, on `instance`, with no fault armed.
pub fn process_config(cfg: &StackConfig, instance: &str) -> Result<StackConfig, ReplayError> {
    let mut p = cfg.clone();
    p.run.clock = ClockMode::Lockstep;
    p.run.instance = instance.to_owned();
    p.fault_injection = FaultInjectionConfig::default();
    p.validate()
        .map_err(|e| ReplayError::Config(format!("for the controller process: {e}")))?;
    Ok(p)
}

/// A fresh instance name for one replay: `replay-<pid>-<n>`.
pub fn replay_instance() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "replay-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// The running controller process and this side's ports. Dropping it stops the process
/// (SIGTERM, then SIGKILL) and removes its configuration and report files.
#[derive(Debug)]
pub struct ControllerProcess {
    /// This side's ports, closed by [`ControllerProcess::finish`] (the sensor publisher gone,
    /// a controller done with its run stops lingering).
    ports: Option<ReplayPorts>,
    _node: StackNode,
    stack: Stack,
    config_path: PathBuf,
    instance: String,
    /// Cycles of the process's lockstep loop at most (`StackConfig::max_cycles`).
    cycles: u64,
    /// Samples answered so far (= the loop's next cycle).
    answered: u64,
    /// The process announced the run's phases done: its loop ended by itself.
    done: bool,
}

/// How the controller ended, if it has exited.
fn exit_of(stack: &mut Stack) -> Option<gate::process::ChildExit> {
    use gate::process::ChildExit;
    let p = stack.procs.first_mut()?;
    if p.exited.is_none() {
        p.exited = match p.child.try_wait() {
            Ok(Some(st)) => Some(ChildExit::Status(st)),
            Ok(None) => None,
            Err(_) => Some(ChildExit::Unknown),
        };
    }
    p.exited
}

/// Waits until `take` gives a value: yields for `LOCKSTEP_SPIN_NS` (a lockstep answer takes
/// microseconds), then waits on `listener` with `ppoll` (iceoryx2's own timed wait rounds up to
/// a scheduler tick, docs/PLATFORM.md) in slices of at most 1 ms or, without one, naps `nap`;
/// between slices checks the stop flag and whether the process still lives.
fn wait_for<T>(
    stack: &mut Stack,
    listener: Option<&Listener<Ipc>>,
    nap: Duration,
    timeout_ns: u64,
    what: impl Fn() -> String,
    mut take: impl FnMut() -> Option<T>,
) -> Result<T, ProcessError> {
    let start = monotonic_ns();
    loop {
        if let Some(v) = take() {
            return Ok(v);
        }
        let now = monotonic_ns();
        let waited = now.saturating_sub(start);
        if waited < delta_ipc::LOCKSTEP_SPIN_NS {
            std::thread::yield_now();
            continue;
        }
        if delta_ipc::stop::stop_requested() {
            return Err(ProcessError::Stopped);
        }
        if let Some(status) = exit_of(stack) {
            // What it published before it ended is still there.
            return take().ok_or_else(|| ProcessError::Exited {
                status: status.to_string(),
                what: what(),
            });
        }
        if waited >= timeout_ns {
            return Err(ProcessError::Timeout {
                what: what(),
                timeout_ms: timeout_ns / 1_000_000,
            });
        }
        match listener {
            Some(l) => wait_any_event_until_ns(&[l], now + WAIT_SLICE_NS),
            None => std::thread::sleep(nap),
        }
    }
}

impl ControllerProcess {
    /// Opens this side's ports on `cfg`'s instance, starts the `controller` binary with `cfg`
    /// (from [`process_config`]) and waits until its ports are open.
    pub fn start(cfg: &StackConfig) -> Result<Self, ProcessError> {
        // The replay's instance is its own (`replay-<pid>-<n>`); it holds the instance lock
        // like a supervisor, and the controller inherits it.
        let lock = delta_rt::instance_lock::InstanceLock::acquire(
            &cfg.run.instance,
            Role::Supervisor.as_str(),
        )?;
        let node = StackNode::new(&delta_rt::ipc_settings(cfg), Role::Supervisor)?;
        let ports = ReplayPorts::open(&node)?;
        let config_path = write_config(cfg)?;
        // The controller only: it ends within a period of SIGTERM, or is stuck.
        let mut stack =
            Stack::new(config_path.clone(), lock).with_stop_grace(Duration::from_secs(3));
        let lock_fd = stack.lock_fd();
        stack.push(spawn_controller(&ChildArgs {
            config_path: config_path.clone(),
            instance: cfg.run.instance.clone(),
            t0_ns: None,
            with_recorder: false,
            lock_fd,
        })?);
        // Its sensor subscriber and listener come first, its publishers after them.
        wait_for(
            &mut stack,
            None,
            Duration::from_millis(1),
            CONNECT_TIMEOUT_NS,
            || "its ports (sensor subscriber, torque_cmd and controller_state publishers)".into(),
            || {
                (subscriber_count(&ports.sensor.service) >= 1
                    && publisher_count(&ports.torque_cmd.service) >= 1
                    && publisher_count(&ports.state.service) >= 1)
                    .then_some(())
            },
        )?;
        Ok(Self {
            ports: Some(ports),
            _node: node,
            stack,
            config_path,
            instance: cfg.run.instance.clone(),
            cycles: delta_core::phases::max_cycles(cfg),
            answered: 0,
            done: false,
        })
    }

    /// Ends the process: it ends by itself once its run is done (its phases done, or the
    /// paper's protocol's every cycle answered) and this side's sensor publisher is gone, else
    /// it is stopped (SIGTERM) after the last sample; checks it exited with 0.
    pub fn finish(&mut self) -> Result<ProcessRun, ProcessError> {
        self.ports = None;
        let complete = self.done || self.answered >= self.cycles;
        let finished = complete && self.stack.wait_all(Duration::from_secs(5));
        self.stack.shutdown();
        let pid = self.stack.procs.first().map_or(0, |p| p.child.id());
        let exit = exit_of(&mut self.stack);
        let report = ChildReport::take(&self.config_path, Role::Controller);
        if !self.stack.all_succeeded() {
            return Err(ProcessError::BadExit(
                exit.map_or_else(|| "unknown".into(), |e| e.to_string()),
            ));
        }
        let exit = exit.map(|e| e.numbers()).unwrap_or_default();
        Ok(ProcessRun {
            instance: self.instance.clone(),
            pid,
            samples_answered: self.answered,
            loop_cycles: report.map(|r| r.cycles),
            ended: if finished { "finished" } else { "stopped" },
            exit,
            not_replayed: None,
        })
    }
}

impl Answerer for ControllerProcess {
    type Error = ProcessError;

    /// Publishes `sample`, waits for the process's `torque_cmd` and `controller_state`
    /// answering it. `q_meas_rad` is not used: the process gets the sample as it was
    /// published. A park request is sent before the sample, as the run's gate had sent it.
    fn answer(
        &mut self,
        sample: &SensorRecord,
        _q_meas_rad: [f64; 3],
        park_requested: bool,
    ) -> Result<Answer, ProcessError> {
        let ports = self.ports.as_ref().ok_or(ProcessError::Closed)?;
        if park_requested {
            delta_ipc::control::send_park_request(&ports.park.port);
        }
        let k = self.answered;
        if k >= self.cycles || sample.seq < k {
            return Err(ProcessError::CannotTake {
                seq: sample.seq,
                k,
                cycles: self.cycles,
            });
        }
        ports
            .sensor
            .send(Some(&ports.sensor_ready.port), sensor_payload(sample))
            .map_err(|source| ProcessError::Send {
                seq: sample.seq,
                source,
            })?;
        let sub = &ports.torque_cmd.subscriber;
        let cmd = wait_for(
            &mut self.stack,
            Some(&ports.torque_cmd_ready.port),
            Duration::ZERO,
            ANSWER_TIMEOUT_NS,
            || format!("torque_cmd answering sample {}", sample.seq),
            || sub.receive().ok().flatten().map(|s| *s),
        )?;
        if cmd.seq != k || cmd.t_sample_ns != sample.t_sample_ns {
            return Err(ProcessError::WrongAnswer {
                got: format!("torque_cmd {} (t_sample_ns {})", cmd.seq, cmd.t_sample_ns),
                want: format!(
                    "sample {} (t_sample_ns {}) as its cycle {k}",
                    sample.seq, sample.t_sample_ns
                ),
            });
        }
        // Published right after the command, without an event.
        let sub = &ports.state.subscriber;
        let st = wait_for(
            &mut self.stack,
            None,
            Duration::from_micros(50),
            ANSWER_TIMEOUT_NS,
            || format!("controller_state {k}"),
            || sub.receive().ok().flatten().map(|s| *s),
        )?;
        if st.seq != k {
            return Err(ProcessError::WrongAnswer {
                got: format!("controller_state {}", st.seq),
                want: format!("controller_state {k}"),
            });
        }
        self.answered += 1;
        self.done |= cmd.phase == delta_core::phases::RunPhase::Done.code();
        Ok(Answer {
            tau_nm: cmd.tau_nm,
            law_error: cmd.flags & CMD_FLAG_LAW_ERROR != 0,
            s_radps: st.s,
            theta_hat: st.theta_hat,
        })
    }
}

impl Drop for ControllerProcess {
    fn drop(&mut self) {
        self.stack.shutdown();
        let _ = std::fs::remove_file(report_path(&self.config_path, Role::Controller));
    }
}

/// Why a through-processes replay did not give a report.
#[derive(Debug, thiserror::Error)]
pub enum ReplayProcessesError {
    /// Bad input (the log, the configuration): exit 2, nothing was started.
    #[error(transparent)]
    Input(#[from] ReplayError),
    /// It failed at run time: exit 1.
    #[error(transparent)]
    Process(#[from] ProcessError),
}

/// Replays the log `src` through the controller process of `cfg` (the log's configuration,
/// with `--controller` / `--config`) and compares with its commands, in one pass over the log
/// (writing `out` if given). What can be checked about the input before the process is
/// started is (`supervisor replay` has read the log's configuration and its summaries' topic
/// counts); a cut log without the topics is refused at its end.
pub fn replay_through_processes(
    src: LogSource<'_>,
    cfg: &StackConfig,
    what_if: bool,
    out: Option<&mut ReplayOut>,
) -> Result<ReplayReport, ReplayProcessesError> {
    // The law must build from the configuration (the process would exit 2 otherwise).
    super::replay::InProcess::new(cfg)?;
    let pcfg = process_config(cfg, &replay_instance())?;
    delta_rt::signal::install_stop_handler();
    let mut controller = ControllerProcess::start(&pcfg)?;
    let path = match src {
        LogSource::Path(p) => p.display().to_string(),
        LogSource::Bytes(name, _) => name.to_owned(),
    };
    let report = empty_report(&path, cfg, what_if, ReplayPath::ThroughProcesses);
    let mut report = match replay_with(src, report, &mut controller, out) {
        Ok(r) => r,
        Err(ReplayFailure::Input(e)) => return Err(ReplayProcessesError::Input(e)),
        Err(ReplayFailure::Answer(e)) => return Err(ReplayProcessesError::Process(e)),
    };
    let mut run = controller.finish()?;
    run.not_replayed = not_replayed(cfg.run.clock, &report);
    report.controller_process = Some(run);
    Ok(report)
}

/// What a through-processes replay of a log of `clock` did not run in the process, if
/// anything.
fn not_replayed(clock: ClockMode, r: &ReplayReport) -> Option<String> {
    let realtime = clock == ClockMode::Realtime;
    (realtime || r.cycles_held > 0).then(|| {
        format!(
            "{}the run's timing decisions, which cycles stepped, were stale ({}) or skipped (up \
             to {} without a record), come from the log; the stale cycles are held by the replay \
             (the process's previous answer), not by the process",
            if realtime {
                "its realtime loop (lockstep instead); "
            } else {
                ""
            },
            r.cycles_held,
            r.cycles_without_record
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_a_record_is_rebuilt_expect_the_fields_the_controller_reads() {
        let r = SensorRecord {
            seq: 7,
            t_sample_ns: 7_000_000,
            t_publish_ns: 7_000_100,
            q_rad: [0.1, -0.2, 0.3],
            tau_applied_nm: [1.0, 2.0, 3.0],
            tau_applied_seq: 6,
            watchdog_tripped: true,
            torque_gaps: 2,
            ..SensorRecord::default()
        };
        let s = sensor_payload(&r);
        assert_eq!((s.seq, s.t_sample_ns, s.q_rad), (7, 7_000_000, r.q_rad));
        assert_eq!(s.flags, SENSOR_FLAG_WATCHDOG);
        assert_eq!((s.tau_applied_seq, s.torque_gaps), (6, 2));
    }

    #[test]
    fn when_a_realtime_config_is_replayed_expect_lockstep_without_faults() {
        let mut cfg = StackConfig::default();
        cfg.run.clock = ClockMode::Realtime;
        cfg.fault_injection.controller_nan_at_cycle = Some(3);
        let p = process_config(&cfg, "replay-1-0").expect("valid");
        assert_eq!(p.run.clock, ClockMode::Lockstep);
        assert_eq!(p.run.instance, "replay-1-0");
        assert_eq!(p.fault_injection, FaultInjectionConfig::default());
        assert_eq!(p.control, cfg.control);
    }

    #[test]
    fn when_instances_are_made_expect_each_new_and_valid() {
        let a = replay_instance();
        let b = replay_instance();
        assert_ne!(a, b);
        assert!(delta_core::config::validate_instance_name(&a).is_ok());
    }
}
