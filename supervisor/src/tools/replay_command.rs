//! `supervisor replay`: the command. It reads the arguments, then replays the log in process
//! ([`super::replay`], the engine and its report) or through the real `controller` process
//! ([`super::replay_processes`]), and prints the report. The two replays depend on the engine
//! only, never on each other or on this command.

use super::replay::{
    InProcess, LogSource, ReplayError, ReplayFailure, ReplayOut, ReplayPath, empty_report, prepare,
    render_text, replay_with,
};
use super::replay_processes::{ProcessError, ReplayProcessesError, replay_through_processes};
use crate::cli::ArgsReplay;
use crate::outcome::{CommandError, CommandResult, Outcome, print_report};

/// `supervisor replay`.
pub fn run(args: &ArgsReplay) -> CommandResult {
    let path = args.log.display().to_string();
    let src = LogSource::Path(&args.log);
    let overlay =
        match &args.config {
            Some(p) => Some(std::fs::read_to_string(p).map_err(|e| {
                CommandError::bad_input(format!("cannot read {}: {e}", p.display()))
            })?),
            None => None,
        };
    let (_, mut cfg) = prepare(src, overlay.as_deref()).map_err(CommandError::bad_input)?;
    let logged_controller = cfg.run.controller;
    if let Some(k) = args.controller {
        cfg.run.controller = k.into();
    }
    let what_if = overlay.is_some() || cfg.run.controller != logged_controller;
    let by = if args.through_processes {
        ReplayPath::ThroughProcesses
    } else {
        ReplayPath::InProcess
    };
    let input = |e: ReplayError| match e {
        ReplayError::Output { .. } => CommandError::failed(e),
        e => CommandError::bad_input(e),
    };
    let mut out = match &args.record {
        Some(o) => {
            Some(ReplayOut::create(o, &path, &cfg, what_if, by).map_err(CommandError::failed)?)
        }
        None => None,
    };
    let result = if args.through_processes {
        use ReplayProcessesError as E;
        match replay_through_processes(src, &cfg, what_if, out.as_mut()) {
            Ok(r) => Ok(r),
            Err(E::Input(e)) => Err(input(e)),
            Err(E::Process(ProcessError::Stopped)) => return Ok(Outcome::Stopped),
            Err(E::Process(e)) => Err(CommandError::failed(e)),
        }
    } else {
        let mut controller = InProcess::new(&cfg).map_err(CommandError::bad_input)?;
        let report = empty_report(&path, &cfg, what_if, by);
        replay_with(src, report, &mut controller, out.as_mut()).map_err(|f| match f {
            ReplayFailure::Input(e) => input(e),
            ReplayFailure::Answer(never) => match never {},
        })
    };
    let r = match result {
        Ok(r) => r,
        Err(e) => {
            if let Some(o) = &args.record {
                drop(out);
                let _ = std::fs::remove_file(o);
            }
            return Err(e);
        }
    };
    if let Some(o) = out {
        o.finish().map_err(CommandError::failed)?;
    }
    print_report(args.json, &r, render_text)?;
    // A what-if is expected to differ; a regression check is not.
    Ok(Outcome::success_if(what_if || r.first_mismatch.is_none()))
}
