//! `supervisor`: the one command of delta-rt. Exit codes: 0 clean run, 1 fault or runtime
//! error, 2 bad arguments or configuration (nothing started), 130 stopped by SIGINT/SIGTERM.

use std::process::ExitCode;

use clap::Parser;
use supervisor::cli::{Cli, Command, load_config, run_config};
use supervisor::run::{RunOptions, run_stack};

/// Counts the gate loop's allocations (`delta_ipc::alloc_count`).
#[global_allocator]
static ALLOC: delta_ipc::alloc_count::CountingAlloc = delta_ipc::alloc_count::CountingAlloc;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .init();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    ExitCode::from(dispatch(cli).clamp(0, 255) as u8)
}

fn dispatch(cli: Cli) -> i32 {
    match cli.command {
        Command::Run(args) => {
            let cfg = match run_config(&args) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("supervisor run: {e}");
                    return 2;
                }
            };
            let record = match (args.no_record, &args.record) {
                (true, _) => None,
                (false, Some(p)) => Some(p.clone()),
                (false, None) => match supervisor::record_path::default_record_path(&cfg) {
                    Ok(p) => Some(p),
                    Err(e) => {
                        eprintln!("supervisor run: cannot create the directory runs/: {e}");
                        return 1;
                    }
                },
            };
            if let Some(p) = &record {
                eprintln!("supervisor run: recording to {}", p.display());
            }
            let opts = RunOptions {
                record,
                allow_fault_injection: args.allow_fault_injection,
            };
            match run_stack(&cfg, &opts) {
                Ok(s) => {
                    if args.json {
                        match serde_json::to_string(&s) {
                            Ok(j) => println!("{j}"),
                            Err(e) => {
                                eprintln!("supervisor run: {e}");
                                return 1;
                            }
                        }
                    } else {
                        print!("{}", s.to_text());
                    }
                    s.exit_code
                }
                Err(e @ supervisor::run::RunError::Preflight(_)) => {
                    eprintln!("supervisor run: {e}");
                    2
                }
                // Refused while opening its own ports, before any child is started: a
                // process of another layout or configuration holds a service of the instance.
                Err(
                    e @ supervisor::run::RunError::Ipc(
                        delta_ipc::IpcError::IncompatibleTypes { .. }
                        | delta_ipc::IpcError::IncompatibleSettings { .. }
                        | delta_ipc::IpcError::InvalidInstance(_),
                    ),
                ) => {
                    eprintln!("supervisor run: {e}");
                    2
                }
                Err(e) => {
                    eprintln!("supervisor run: {e}");
                    1
                }
            }
        }
        Command::Compare(args) => {
            let mut cfg = match load_config(&args.config) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("supervisor compare: {e}");
                    return 2;
                }
            };
            if let Some(s) = args.scenario {
                cfg.run.scenario = s.into();
            }
            if let Some(d) = args.duration_s {
                cfg.run.duration_s = d;
            }
            if let Err(e) = cfg.validate() {
                eprintln!("supervisor compare: {e}");
                return 2;
            }
            if let Err(e) = supervisor::preflight::check_fault_injection(&cfg, false) {
                eprintln!("supervisor compare: {e}");
                return 2;
            }
            match supervisor::compare::compare(&cfg) {
                Ok(r) => {
                    if args.json {
                        match serde_json::to_string(&r) {
                            Ok(j) => println!("{j}"),
                            Err(e) => {
                                eprintln!("supervisor compare: {e}");
                                return 1;
                            }
                        }
                    } else {
                        print!("{}", r.to_text());
                    }
                    if r.all_clean && r.all_match_sim { 0 } else { 1 }
                }
                Err(e) => {
                    eprintln!("supervisor compare: {e}");
                    1
                }
            }
        }
        Command::Model(args) => {
            let cfg = delta_core::config::StackConfig::default();
            match supervisor::model_cmd::run(&args, &cfg) {
                Ok(()) => 0,
                Err(e) => {
                    eprintln!("supervisor model: {e}");
                    e.exit_code()
                }
            }
        }
        Command::Study(args) => {
            let cfg = delta_core::config::StackConfig::default();
            match supervisor::study::run(&args, &cfg) {
                Ok(code) => code,
                Err(e) => {
                    eprintln!("supervisor study: {e:#}");
                    1
                }
            }
        }
        Command::BenchJitter(args) => supervisor::bench_jitter::run(&args),
        Command::BenchIpc(args) => supervisor::bench_ipc::run(&args),
        Command::BenchLockstep(args) => supervisor::bench_lockstep::run(&args),
        Command::Doctor(args) => {
            let cfg = delta_core::config::StackConfig::default();
            match supervisor::doctor::run(&args, &cfg) {
                Ok(code) => code,
                Err(e) => {
                    eprintln!("supervisor doctor: {e:#}");
                    1
                }
            }
        }
    }
}
