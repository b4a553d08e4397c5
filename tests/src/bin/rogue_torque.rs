//! `rogue_torque`: a test-only process that tries to publish gated torques next to the
//! supervisor's gate, with the SAME message layout (`delta_ipc::GatedTorque`) and the same
//! instance: what a defective or hostile process on the machine would do (issue 13).
//!
//! ```text
//! rogue_torque --instance I [--config FILE] [--clock lockstep|realtime] [--topic T]
//!              [--rounds N] [--interval-ms MS]     join a running stack (default)
//! rogue_torque --instance I [--config FILE] --create-first [--hold-s S]
//! ```
//!
//! `--topic torque` (default) poses as the gate; `--topic torque_cmd` (issue 23) poses as the
//! controller the same way: commands of [`ROGUE_TAU_NM`], one with the controller's latest
//! `seq` plus one, one with every counter and stamp at `u64::MAX`, notifying
//! `torque_cmd/ready`.
//!
//! - Join (default): opens the existing `I/torque` service whatever its settings and tries to
//!   create a publisher on it (`delta_ipc::services::create_publisher`, the stack's own call).
//!   Refused because the gate holds the only publisher: prints the reason on stderr, exits
//!   [`EXIT_REFUSED`] (3). Otherwise prints `PUBLISHING <service>` and sends `--rounds` rounds
//!   (default 20), `--interval-ms` apart (default 2), each of two torques of
//!   [`ROGUE_TAU_NM`] on every joint and notifies `torque/ready`: one posing as the gate's
//!   next message (the latest `seq` and `gate_seq` it saw from the gate, plus one, stamped
//!   now) and one with every counter and stamp at `u64::MAX`. Prints `SENT <n>`, exits 0.
//! - `--create-first`: creates `I/torque` before any stack, with the stack's settings but room
//!   for two publishers, holds it with a publisher and prints `HOLDING <service>` until
//!   `--hold-s` (default 60) or SIGINT/SIGTERM, exits 0.
//! - Any other failure: exit 1; bad arguments: exit 2.
//!
//! The node is named `rogue-torque-<pid>`, not `<instance>.<role>`: `supervisor run`'s instance
//! check does not see it.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use delta_core::config::{ClockMode, StackConfig};
use delta_ipc::services::{
    IpcSettings, Topic, create_publisher, event_name, max_buffer_size, publish, service_name,
};
use delta_ipc::services::{Payload, PubSubService};
use delta_ipc::{GateVerdictCode, GatedTorque, OpenError, PublisherId, TorqueCmd, TorqueMode};
use iceoryx2::prelude::*;

/// Exit code when the stack refuses the rogue's publisher.
const EXIT_REFUSED: u8 = 3;

/// The rogue's torque on every joint, N m: within the gate's limit (no clamp hides it) and a
/// value the gate never sends, so a log shows at once whether it was applied.
pub const ROGUE_TAU_NM: f64 = 7.654_321;

/// How long a round waits to see one of the gate's messages, ms.
const SEE_GATE_MS: u64 = 200;

struct Args {
    instance: String,
    config: Option<PathBuf>,
    clock: Option<ClockMode>,
    create_first: bool,
    rounds: u64,
    interval: Duration,
    hold: Duration,
    topic: Topic,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        instance: String::new(),
        config: None,
        clock: None,
        create_first: false,
        rounds: 20,
        interval: Duration::from_millis(2),
        hold: Duration::from_secs(60),
        topic: Topic::Torque,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{arg} needs a value"));
        let number = |v: String| -> Result<u64, String> {
            v.parse()
                .map_err(|_| format!("{arg}: not a whole number: {v:?}"))
        };
        match arg.as_str() {
            "--instance" => a.instance = value()?,
            "--config" => a.config = Some(PathBuf::from(value()?)),
            "--clock" => {
                a.clock = Some(match value()?.as_str() {
                    "lockstep" => ClockMode::Lockstep,
                    "realtime" => ClockMode::Realtime,
                    other => return Err(format!("--clock: lockstep or realtime, got {other:?}")),
                })
            }
            "--create-first" => a.create_first = true,
            "--rounds" => a.rounds = number(value()?)?,
            "--interval-ms" => a.interval = Duration::from_millis(number(value()?)?),
            "--hold-s" => a.hold = Duration::from_secs(number(value()?)?),
            "--topic" => {
                a.topic = match value()?.as_str() {
                    "torque" => Topic::Torque,
                    "torque_cmd" => Topic::TorqueCmd,
                    other => return Err(format!("--topic: torque or torque_cmd, got {other:?}")),
                }
            }
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    if a.instance.is_empty() {
        return Err("--instance is required".into());
    }
    Ok(a)
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("rogue_torque: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => {
            eprintln!("rogue_torque: {msg}");
            ExitCode::from(code)
        }
    }
}

type Failure = (u8, String);

fn fail(what: &str, e: &dyn core::fmt::Debug) -> Failure {
    (1, format!("{what}: {e:?}"))
}

/// The stack's IPC settings for `args` (the configuration file, the instance, the clock).
fn settings(args: &Args) -> Result<IpcSettings, Failure> {
    let mut cfg = match &args.config {
        Some(p) => StackConfig::from_file(p).map_err(|e| (2, e.to_string()))?,
        None => StackConfig::default(),
    };
    cfg.run.instance = args.instance.clone();
    if let Some(c) = args.clock {
        cfg.run.clock = c;
    }
    cfg.validate().map_err(|e| (2, e.to_string()))?;
    Ok(delta_rt::ipc_settings(&cfg))
}

fn run(args: &Args) -> Result<(), Failure> {
    let settings = settings(args)?;
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Fatal);
    delta_rt::signal::install_stop_handler();
    let nn: NodeName = format!("rogue-torque-{}", std::process::id())
        .as_str()
        .try_into()
        .map_err(|e| fail("naming the node", &e))?;
    let node = NodeBuilder::new()
        .config(delta_ipc::services::iceoryx_config())
        .name(&nn)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| fail("creating the node", &e))?;
    if args.topic == Topic::TorqueCmd {
        return join(args, &settings, &node, Topic::TorqueCmd, forge_cmd);
    }
    let name = service_name(&settings.instance, Topic::Torque);
    let sn: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| fail("naming the service", &e))?;
    let builder = node.service_builder(&sn).publish_subscribe::<GatedTorque>();
    if args.create_first {
        let service = builder
            .enable_safe_overflow(false)
            .history_size(0)
            .subscriber_max_buffer_size(max_buffer_size(&settings))
            .max_publishers(2)
            .max_subscribers(8)
            .create()
            .map_err(|e| fail(&format!("creating service '{name}'"), &e))?;
        let _publisher =
            create_publisher(&settings, &service, Topic::Torque).map_err(|e| (1, e.to_string()))?;
        println!("HOLDING {name} with room for 2 publishers");
        let _ = std::io::stdout().flush();
        let start = Instant::now();
        while start.elapsed() < args.hold && !delta_rt::signal::stop_requested() {
            std::thread::sleep(Duration::from_millis(10));
        }
        return Ok(());
    }

    join(args, &settings, &node, Topic::Torque, forge_torque)
}

/// The rogue's gated torques: one posing as the gate's next message (after `seen`, stamped
/// `now`), one with every counter and stamp at `u64::MAX`.
fn forge_torque(seen: Option<GatedTorque>, now: u64) -> Vec<GatedTorque> {
    let pose = seen.map(|g| GatedTorque {
        seq: g.seq.saturating_add(1),
        gate_seq: g.gate_seq.saturating_add(1),
        t_sample_ns: g.t_sample_ns,
        t_cmd_publish_ns: now,
        t_gate_recv_ns: now,
        t_gate_publish_ns: now,
        tau_nm: [ROGUE_TAU_NM; 3],
        mode: TorqueMode::Normal as u32,
        verdict: GateVerdictCode::Pass as u32,
        run_phase: g.run_phase,
        flags: g.flags,
        task_start_seq: g.task_start_seq,
    });
    let max = GatedTorque {
        seq: u64::MAX,
        gate_seq: u64::MAX,
        t_sample_ns: u64::MAX,
        t_cmd_publish_ns: u64::MAX,
        t_gate_recv_ns: u64::MAX,
        t_gate_publish_ns: u64::MAX,
        tau_nm: [ROGUE_TAU_NM; 3],
        mode: TorqueMode::Normal as u32,
        verdict: GateVerdictCode::Pass as u32,
        run_phase: u32::MAX,
        // The run's final message, as far as the rogue can claim: a plant that trusted it
        // would end its loop.
        flags: delta_ipc::GATED_FLAG_FINAL,
        task_start_seq: 0,
    };
    pose.into_iter().chain([max]).collect()
}

/// The rogue's commands: one posing as the controller's next (after `seen`, stamped `now`),
/// one with every counter and stamp at `u64::MAX`.
fn forge_cmd(seen: Option<TorqueCmd>, now: u64) -> Vec<TorqueCmd> {
    let pose = seen.map(|c| TorqueCmd {
        seq: c.seq.saturating_add(1),
        t_sample_ns: c.t_sample_ns,
        t_sensor_recv_ns: now,
        t_wake_ns: now,
        t_publish_ns: now,
        tau_nm: [ROGUE_TAU_NM; 3],
        flags: 0,
        phase: c.phase,
        phase_start_seq: c.phase_start_seq,
        published: c.published.saturating_add(1),
    });
    let max = TorqueCmd {
        seq: u64::MAX,
        t_sample_ns: u64::MAX,
        t_sensor_recv_ns: u64::MAX,
        t_wake_ns: u64::MAX,
        t_publish_ns: u64::MAX,
        tau_nm: [ROGUE_TAU_NM; 3],
        flags: 0,
        // A transition the gate's plan has no room for.
        phase: delta_core::phases::RunPhase::Done.code(),
        phase_start_seq: u64::MAX,
        published: u64::MAX,
    };
    pose.into_iter().chain([max]).collect()
}

/// Joins `topic` of a running stack (whatever settings its service has), then sends what
/// `forge` makes of the latest sample seen from the stack's own publisher, `--rounds` times.
fn join<T: Payload>(
    args: &Args,
    settings: &IpcSettings,
    node: &Node<ipc::Service>,
    topic: Topic,
    forge: fn(Option<T>, u64) -> Vec<T>,
) -> Result<(), Failure> {
    let name = service_name(&settings.instance, topic);
    let sn: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| fail("naming the service", &e))?;
    let service = node
        .service_builder(&sn)
        .publish_subscribe::<T>()
        .open()
        .map_err(|e| fail(&format!("opening service '{name}'"), &e))?;
    let publisher = match create_publisher(settings, &service, topic) {
        Ok(p) => p,
        Err(e @ OpenError::PublisherTaken { .. }) => return Err((EXIT_REFUSED, e.to_string())),
        Err(e) => return Err((1, e.to_string())),
    };
    let own = PublisherId::of_publisher(&publisher);
    let ev: ServiceName = event_name(&settings.instance, topic)
        .as_str()
        .try_into()
        .map_err(|e| fail("naming the event service", &e))?;
    let ready = node
        .service_builder(&ev)
        .event()
        .open_or_create()
        .map_err(|e| fail("opening the event service", &e))?;
    let notifier = ready
        .notifier_builder()
        .create()
        .map_err(|e| fail("creating a notifier", &e))?;
    println!("PUBLISHING {name}");
    let _ = std::io::stdout().flush();

    let mut sent = 0u64;
    for _ in 0..args.rounds {
        if delta_rt::signal::stop_requested() {
            break;
        }
        let seen = latest_from_stack(&service, own);
        let now = delta_ipc::time::monotonic_ns();
        for g in forge(seen, now) {
            publish(&publisher, Some(&notifier), g).map_err(|e| (1, e.to_string()))?;
            sent += 1;
        }
        std::thread::sleep(args.interval);
    }
    println!("SENT {sent}");
    let _ = std::io::stdout().flush();
    Ok(())
}

/// The latest message of anyone but us (the gate, the controller) on `service`, seen by a
/// subscriber that lives only for this call (so that the rogue never holds back a lockstep
/// publisher), or `None` after [`SEE_GATE_MS`].
fn latest_from_stack<T: Payload>(service: &PubSubService<T>, own: PublisherId) -> Option<T> {
    let sub = service.subscriber_builder().buffer_size(8).create().ok()?;
    let start = Instant::now();
    let mut latest = None;
    while latest.is_none() && start.elapsed() < Duration::from_millis(SEE_GATE_MS) {
        while let Ok(Some(s)) = sub.receive() {
            if PublisherId::of_sample(&s) != own {
                latest = Some(*s);
            }
        }
        std::thread::yield_now();
    }
    latest
}
