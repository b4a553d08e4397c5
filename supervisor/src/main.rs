//! `supervisor`: the one command of delta-rt. Every command returns one
//! [`supervisor::outcome::CommandResult`]; its error is printed here, and
//! [`supervisor::outcome::exit_code`] maps it: 0 success, 1 fault or runtime error, 2 bad
//! arguments or configuration (nothing started), 130 stopped by SIGINT/SIGTERM.

use std::process::ExitCode;

use clap::Parser;
use delta_core::config::StackConfig;
use delta_ipc::control::ControlRequest;
use supervisor::cli::{Cli, Command, EthercatCommand};
use supervisor::outcome::{CommandResult, exit_code};
use supervisor::{bench, compare, run, tools};

/// Counts the gate loop's allocations (`delta_rt::alloc_count`).
#[global_allocator]
static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(delta_rt::log_filter("warn"))
        .init();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    let (name, result) = dispatch(&cli.command);
    if let Err(e) = &result {
        eprintln!("supervisor {name}: {e}");
    }
    ExitCode::from(exit_code(&result))
}

/// Runs the command; returns its name (for messages) and its result.
fn dispatch(command: &Command) -> (&'static str, CommandResult) {
    let defaults = StackConfig::default;
    match command {
        Command::Run(a) => ("run", run::command(a)),
        Command::Compare(a) => ("compare", compare::command(a)),
        Command::Model(a) => ("model", tools::model::run(a, &defaults())),
        // The study is the paper's protocol (the robot at rest at the start, the task only).
        Command::Study(a) => (
            "study",
            tools::study::run(a, &StackConfig::paper_protocol()),
        ),
        Command::Doctor(a) => ("doctor", tools::doctor::run(a, &defaults())),
        Command::BenchJitter(a) => ("bench-jitter", bench::jitter::run(a)),
        Command::BenchIpc(a) => ("bench-ipc", bench::ipc::run(a)),
        Command::BenchLockstep(a) => ("bench-lockstep", bench::lockstep::run(a)),
        Command::Replay(a) => ("replay", tools::replay_command::run(a)),
        Command::Identify(a) => ("identify", tools::identify::run(a)),
        Command::Stop(a) => ("stop", tools::control::run(a, ControlRequest::Stop)),
        Command::Estop(a) => ("estop", tools::control::run(a, ControlRequest::EStop)),
        Command::Ethercat(EthercatCommand::Scan(a)) => {
            ("ethercat scan", tools::ethercat_scan::run(a))
        }
        Command::Ethercat(EthercatCommand::Check(a)) => {
            ("ethercat check", tools::ethercat_check::run(a))
        }
    }
}
