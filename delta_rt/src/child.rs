//! The entry of a child process of the stack (`controller`, `plant_sim`): what both mains
//! share, so that each main only states what differs (its role, its ports, its loops).
//!
//! `<child> --config FILE [--instance NAME] [--t0-ns N] [--with-recorder]
//! [--instance-lock-fd FD]` ([`ChildArgs`]).
//! [`main`] does, in this order: logging to stderr (`RUST_LOG`, default `info`), argument
//! parsing, loading the resolved configuration (`--instance` overrides `run.instance` and is
//! validated), the instance's lock ([`crate::instance_lock`]: the supervisor's, inherited as
//! `--instance-lock-fd`, or taken here when started by hand; held until the process exits, and
//! refused with exit 2 when another stack holds it), the stop handler (SIGINT/SIGTERM), the node and the ports, then the loop of the
//! configured clock: lockstep as is; realtime after `--t0-ns` is checked and the real-time
//! set-up ([`crate::rt::setup_realtime`]) is made on the loop's thread, held for the whole
//! loop. After the loop it writes the end-of-run report ([`crate::child_report`]) and logs one
//! `done` line.
//!
//! Log lines keep the binary's own target (`controller`, `plant_sim`), so `RUST_LOG` filters
//! and the log output are the same as when each main did this itself.
//!
//! Exit codes: 0 done (or stopped on request, or `--help` / `--version`), 1 runtime error,
//! 2 bad arguments or config, or the instance is in use (its lock is held).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use delta_core::config::{ClockMode, RealtimeConfig, StackConfig};

use crate::child_report::ChildReport;
use crate::instance_lock::InstanceLock;
use crate::rt::{RtRequest, setup_realtime};
use crate::timing::StageStats;
use delta_ipc::{OpenError, Peers, Role, StackNode};

/// Logs at `$level` with the target of the child binary named `$name` (the target a main's
/// own `tracing` call has: its crate name), so that moving the code here changes no log line.
macro_rules! child_log {
    ($name:expr, $level:ident, $($arg:tt)+) => {
        match $name {
            "controller" => tracing::$level!(target: "controller", $($arg)+),
            "plant_sim" => tracing::$level!(target: "plant_sim", $($arg)+),
            _ => tracing::$level!($($arg)+),
        }
    };
}

/// The command line every child process takes (flatten it into the binary's own
/// `clap::Parser`, which carries the binary's name, version and about text).
#[derive(Debug, Clone, PartialEq, Eq, clap::Args)]
pub struct ChildArgs {
    /// Resolved stack configuration (TOML) written by the supervisor.
    #[arg(long)]
    pub config: PathBuf,
    /// Instance name (prefix of every service name); overrides the file's run.instance.
    #[arg(long)]
    pub instance: Option<String>,
    /// Monotonic start time T0, ns (realtime mode).
    #[arg(long)]
    pub t0_ns: Option<u64>,
    /// A recorder subscribes too: wait for it before publishing.
    #[arg(long)]
    pub with_recorder: bool,
    /// The open descriptor of the instance's lock file, inherited from `supervisor run`
    /// (`delta_rt::instance_lock`). Without it the process takes the lock itself, so it
    /// refuses to run beside a running stack of the same instance.
    #[arg(long, value_name = "FD")]
    pub instance_lock_fd: Option<i32>,
}

/// What differs between the child processes: implemented once by each main.
pub trait ChildProcess {
    /// Its role in the stack (node name, report file, log lines).
    const ROLE: Role;
    /// Its name in error and warning messages and its log target: the binary's (crate's)
    /// name, e.g. `plant_sim`.
    const NAME: &'static str;
    /// The ports it opens.
    type Ports;
    /// What its loops return.
    type Report;
    /// The error of its loops.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Opens its ports on `node`.
    fn open_ports(node: &StackNode) -> Result<Self::Ports, OpenError>;
    /// Its core and SCHED_FIFO priority (realtime mode), from the `[realtime]` section.
    fn placement(r: &RealtimeConfig) -> (Option<usize>, u8);
    /// The error for a realtime run started without `--t0-ns`.
    fn missing_t0() -> Self::Error;
    /// The lockstep loop.
    fn run_lockstep(
        cfg: &StackConfig,
        ports: &Self::Ports,
        peers: Peers,
    ) -> Result<Self::Report, Self::Error>;
    /// The realtime loop, from the monotonic start time `t0_ns`.
    fn run_realtime(
        cfg: &StackConfig,
        ports: &Self::Ports,
        peers: Peers,
        t0_ns: u64,
    ) -> Result<Self::Report, Self::Error>;
    /// Cycles the loop ran (end-of-run report).
    fn cycles(report: &Self::Report) -> u64;
    /// Allocations counted on the loop thread (end-of-run report).
    fn loop_allocations(report: &Self::Report) -> Option<u64>;
    /// Samples it published on each of its output topics (end-of-run report): the plant's
    /// `sensor`, the controller's `torque_cmd` (one `controller_state` with each).
    fn published(report: &Self::Report) -> u64;
    /// Timing stages only this process sees (end-of-run report); none by default.
    fn stages(_report: &Self::Report) -> BTreeMap<String, StageStats> {
        BTreeMap::new()
    }
    /// Logs the one `done` line of the run.
    fn log_done(report: &Self::Report);
}

/// The whole child process: see the module docs. `parse` is the binary's own
/// `Args::try_parse`, mapped to its flattened [`ChildArgs`].
pub fn main<C: ChildProcess>(parse: impl FnOnce() -> Result<ChildArgs, clap::Error>) -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(crate::log_filter("info"))
        .init();
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    let cfg = match load(&args) {
        Ok(c) => c,
        Err(e) => {
            child_log!(C::NAME, error, "{e:#}");
            return ExitCode::from(2);
        }
    };
    // Held until `main` returns: every process of the stack holds the instance's lock.
    let _lock =
        match InstanceLock::for_process(&cfg.run.instance, args.instance_lock_fd, C::ROLE.as_str())
        {
            Ok(l) => l,
            Err(e) => {
                child_log!(C::NAME, error, "{}: refused: {e}", C::NAME);
                return ExitCode::from(2);
            }
        };
    match run::<C>(&args, &cfg) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            child_log!(C::NAME, error, "{e:#}");
            ExitCode::from(1)
        }
    }
}

/// The resolved configuration, with `--instance` applied (and validated).
pub fn load(args: &ChildArgs) -> anyhow::Result<StackConfig> {
    let mut cfg = StackConfig::from_file(&args.config)?;
    if let Some(i) = &args.instance {
        cfg.run.instance = i.clone();
        cfg.validate()?;
    }
    Ok(cfg)
}

fn run<C: ChildProcess>(args: &ChildArgs, cfg: &StackConfig) -> anyhow::Result<()> {
    crate::signal::install_stop_handler();
    let node = StackNode::new(&crate::ipc_settings(cfg), C::ROLE)
        .with_context(|| format!("{}: opening the node", C::NAME))?;
    let ports = C::open_ports(&node).with_context(|| format!("{}: opening the ports", C::NAME))?;
    let peers = Peers {
        recorder: args.with_recorder,
    };
    let report = match cfg.run.clock {
        ClockMode::Lockstep => C::run_lockstep(cfg, &ports, peers)?,
        ClockMode::Realtime => {
            let t0 = args.t0_ns.ok_or_else(C::missing_t0)?;
            let r = &cfg.realtime;
            let (core, priority) = C::placement(r);
            let obtained = setup_realtime(&RtRequest {
                core,
                fifo_priority: Some(priority),
                lock_memory: r.lock_memory,
                hold_dma_latency: r.hold_dma_latency,
                require: r.require,
            })?;
            child_log!(
                C::NAME,
                info,
                "{} real-time set-up: {}",
                C::ROLE.as_str(),
                obtained.describe()
            );
            let report = C::run_realtime(cfg, &ports, peers, t0)?;
            drop(obtained);
            report
        }
    };
    let child_report = ChildReport {
        role: C::ROLE.as_str().into(),
        cycles: C::cycles(&report),
        loop_allocations: C::loop_allocations(&report),
        published: Some(C::published(&report)),
        stages: C::stages(&report),
        recorder: None,
    };
    if let Err(e) = child_report.write(&args.config, C::ROLE) {
        child_log!(
            C::NAME,
            warn,
            "{}: cannot write the end-of-run report: {e}",
            C::NAME
        );
    }
    C::log_done(&report);
    if let Some(by) = crate::signal::stopped_by() {
        child_log!(C::NAME, info, "{}: {by}", C::NAME);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Args {
        #[command(flatten)]
        child: ChildArgs,
    }

    #[test]
    fn when_all_flags_given_expect_them_parsed() {
        let a = Args::try_parse_from([
            "child",
            "--config",
            "/tmp/x.toml",
            "--instance",
            "i1",
            "--t0-ns",
            "42",
            "--with-recorder",
            "--instance-lock-fd",
            "7",
        ]);
        let Ok(a) = a else {
            panic!("parse failed: {a:?}");
        };
        assert_eq!(
            a.child,
            ChildArgs {
                config: PathBuf::from("/tmp/x.toml"),
                instance: Some("i1".into()),
                t0_ns: Some(42),
                with_recorder: true,
                instance_lock_fd: Some(7),
            }
        );
    }

    #[test]
    fn when_config_missing_expect_usage_error_on_stderr() {
        let e = Args::try_parse_from(["child"]).map(|_| ());
        assert!(e.is_err_and(|e| e.use_stderr()));
    }

    #[test]
    fn when_config_file_does_not_exist_expect_load_error() {
        let args = ChildArgs {
            config: PathBuf::from("/nonexistent/delta-rt/child-test.toml"),
            instance: None,
            t0_ns: None,
            with_recorder: false,
            instance_lock_fd: None,
        };
        assert!(load(&args).is_err());
    }
}
