//! `foreign_peer`: a test-only process built against **another message layout**, as a process
//! of another delta-rt version would be. It opens (or creates) the stack's `sensor` service,
//! named the stack's way (`delta_ipc::services::service_name`), with the stack's service
//! settings, but with a payload that has the SAME iceoryx2 type name as ours
//! (`delta_rt.SensorSample.v3`) and a different size. iceoryx2 compares type name, size and
//! alignment, so whichever side comes second is refused.
//!
//! ```text
//! foreign_peer --instance I [--node-name N] [--hold-s S]
//! ```
//!
//! - Service opened: prints `HOLDING <service> ...` on stdout, holds the service (with a
//!   publisher) for `--hold-s` seconds (default 60) or until SIGINT/SIGTERM, exits 0.
//! - Refused because of the layout: prints the reason naming the service on stderr, exits
//!   [`EXIT_REFUSED`] (3).
//! - Any other failure: exit 1; bad arguments: exit 2.
//!
//! The node is named `foreign-peer-<pid>` unless `--node-name` says otherwise (a name
//! `<instance>.<role>` makes it look like a stack process to `supervisor run`'s instance check).

use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use delta_core::config::StackConfig;
use delta_ipc::payload::SensorSample;
use delta_ipc::services::{Topic, max_buffer_size, service_name};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};

/// Exit code when the service exists with another layout.
const EXIT_REFUSED: u8 = 3;

/// The other layout: the same type name as [`SensorSample`], fewer fields (another size).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("delta_rt.SensorSample.v3")]
struct ForeignSensorSample {
    /// Cycle index.
    seq: u64,
    /// Sampling time, ns.
    t_sample_ns: u64,
    /// Joint angles, rad.
    q_rad: [f64; 3],
}

struct Args {
    instance: String,
    node_name: Option<String>,
    hold: Duration,
}

fn parse_args() -> Result<Args, String> {
    let mut instance = None;
    let mut node_name = None;
    let mut hold = Duration::from_secs(60);
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--instance" => instance = Some(value()?),
            "--node-name" => node_name = Some(value()?),
            "--hold-s" => {
                let v = value()?;
                let s: f64 = v
                    .parse()
                    .map_err(|_| format!("--hold-s: not a number: {v:?}"))?;
                if !(s.is_finite() && s >= 0.0) {
                    return Err(format!("--hold-s must be finite and >= 0, got {v}"));
                }
                hold = Duration::from_secs_f64(s);
            }
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    Ok(Args {
        instance: instance.ok_or("--instance is required")?,
        node_name,
        hold,
    })
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("foreign_peer: {e}");
            return ExitCode::from(2);
        }
    };
    match hold(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => {
            eprintln!("foreign_peer: {msg}");
            ExitCode::from(code)
        }
    }
}

fn hold(args: &Args) -> Result<(), (u8, String)> {
    let ours = size_of::<SensorSample>();
    let theirs = size_of::<ForeignSensorSample>();
    if ours == theirs {
        return Err((1, format!("the foreign layout has our size ({ours} bytes)")));
    }
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Fatal);
    delta_rt::signal::install_stop_handler();
    let fail = |what: &str, e: &dyn core::fmt::Debug| (1, format!("{what}: {e:?}"));

    let node_name = args
        .node_name
        .clone()
        .unwrap_or_else(|| format!("foreign-peer-{}", std::process::id()));
    let nn: NodeName = node_name
        .as_str()
        .try_into()
        .map_err(|e| fail("naming the node", &e))?;
    let node = NodeBuilder::new()
        .config(delta_ipc::services::iceoryx_config())
        .name(&nn)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| fail("creating the node", &e))?;

    let cfg = StackConfig::default();
    let name = service_name(&args.instance, Topic::Sensor);
    let sn: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| fail("naming the service", &e))?;
    // SAFETY: calling `type_name` is harmless; only implementing it is unsafe.
    let type_name = unsafe { ForeignSensorSample::type_name() };
    let service = node
        .service_builder(&sn)
        .publish_subscribe::<ForeignSensorSample>()
        .enable_safe_overflow(false)
        .history_size(0)
        .subscriber_max_buffer_size(max_buffer_size(&delta_rt::ipc_settings(&cfg)))
        .max_publishers(2)
        .max_subscribers(8)
        .open_or_create()
        .map_err(|e| match e {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleTypes,
            ) => (
                EXIT_REFUSED,
                format!(
                    "refused: service '{name}' exists with another payload layout than this \
                     process's '{type_name}' ({theirs} bytes)"
                ),
            ),
            other => fail(&format!("opening service '{name}'"), &other),
        })?;
    let _publisher = service
        .publisher_builder()
        .create()
        .map_err(|e| fail("creating a publisher", &e))?;
    println!("HOLDING {name} as '{type_name}' ({theirs} bytes; the stack's is {ours} bytes)");
    let _ = std::io::stdout().flush();
    let start = Instant::now();
    while start.elapsed() < args.hold && !delta_rt::signal::stop_requested() {
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}
