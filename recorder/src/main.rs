//! `recorder`: record a run to MCAP, report on a log, recover a log cut short.
//!
//! Exit codes: 0 done, 1 error, 2 bad input: bad arguments, a log `report` or `recover` cannot
//! read (missing, empty, not MCAP, cut short, damaged: the message names the file and the byte
//! offset; a split run with a missing, cut or foreign file: `report` prints the report of the
//! rest, `partial`, and exits 2), or `record` refused because the instance is in use (its lock,
//! `delta_rt::instance_lock`, is held by another stack); 3: `record` stopped before the run's
//! end because the recording could not go on (a write failed, or the disk budget was reached
//! with `recorder.on_budget = "stop"`): its files are closed valid, the log is incomplete.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Parser, Subcommand};

/// Writes every topic of a delta-rt run to MCAP; reports on and recovers logs.
#[derive(Debug, Parser)]
#[command(name = "recorder", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Record every topic of a running stack (the supervisor starts this), and/or serve it
    /// live over the Foxglove WebSocket protocol.
    Record {
        /// The resolved configuration of the run (TOML).
        #[arg(long)]
        config: PathBuf,
        /// Instance name (prefix of the services); overrides the configuration's.
        #[arg(long)]
        instance: Option<String>,
        /// Output MCAP file (without it, `--live` is required: live view only, no file).
        #[arg(long, required_unless_present = "live")]
        out: Option<PathBuf>,
        /// Serve the run live on this address (`IP:PORT`) over the Foxglove WebSocket
        /// protocol (`[live]` in the configuration sets the rates).
        #[arg(long, value_name = "IP:PORT")]
        live: Option<std::net::SocketAddr>,
        /// The open descriptor of the instance's lock file, inherited from `supervisor run`
        /// (`delta_rt::instance_lock`). Without it the recorder takes the lock itself, so it
        /// refuses to record beside a running stack of the same instance (exit 2).
        #[arg(long, value_name = "FD")]
        instance_lock_fd: Option<i32>,
    },
    /// Metrics and timing of a log: RMSE, counts and gaps, misses, faults, percentiles. A
    /// split run is one run: its folder or its manifest.
    Report {
        /// The MCAP log, or a split run's folder or manifest.
        file: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Write SVG figures (errors, zoom, estimated mass, torques, latency) into DIR.
        #[arg(long, value_name = "DIR")]
        plots: Option<PathBuf>,
    },
    /// Rebuild a log cut short by a crash: every complete chunk is kept. A split run (its
    /// folder or manifest) is repaired in place: each cut file rebuilt (the cut one kept as
    /// `.cut`), the manifest rewritten.
    Recover {
        /// The damaged log, or a split run's folder or manifest.
        input: PathBuf,
        /// The rebuilt log (must not be the input); none for a split run.
        output: Option<PathBuf>,
    },
}

/// A split run could be read only in part (exit 2, after its report).
#[derive(Debug, thiserror::Error)]
#[error("{0} could be read only in part: {1}")]
struct PartialRun(String, String);

fn report(file: PathBuf, json: bool, plots: Option<PathBuf>) -> anyhow::Result<()> {
    let (rep, figures) = recorder::report::build(&file, plots.is_some())?;
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        print!("{}", recorder::report::render_text(&rep));
    }
    if let (Some(dir), Some(f)) = (plots, figures) {
        let written = recorder::plots::write_plots(
            &dir,
            &f.data,
            &f.wake,
            &f.loop_latency,
            f.torque_limit_nm,
        )?;
        for p in written {
            eprintln!("wrote {}", p.display());
        }
    }
    if rep.partial {
        return Err(PartialRun(rep.file.clone(), rep.problems.join("; ")).into());
    }
    Ok(())
}

fn recover(input: PathBuf, output: Option<PathBuf>) -> anyhow::Result<()> {
    let Some(output) = output else {
        let r = recorder::recover::recover_run(&input)?;
        if r.repaired.is_empty() && r.set_aside.is_empty() {
            println!(
                "every file of {} ended properly: nothing rebuilt",
                r.dir.display()
            );
        }
        for f in &r.repaired {
            println!(
                "recovered {} messages spanning {:.3} s into {} (the cut file kept as {})",
                f.summary.messages,
                f.summary.span_s(),
                r.dir.join(&f.name).display(),
                f.kept_as.display()
            );
            if let Some(why) = &f.summary.stopped_because {
                println!("  reading stopped at the cut: {why}");
            }
        }
        for (name, kept) in &r.set_aside {
            println!(
                "{name} held no complete chunk (opened just before the recorder died): set \
                 aside as {}, the run ends with the file before it",
                kept.display()
            );
        }
        for (name, why) in &r.unrepairable {
            println!("could not rebuild {name}: {why}");
        }
        for name in &r.missing {
            println!("missing: {name} (listed in the manifest, not in the folder)");
        }
        println!(
            "manifest rewritten: {}",
            r.dir.join(recorder::manifest::MANIFEST_FILE).display()
        );
        return Ok(());
    };
    if std::fs::metadata(&input).is_ok_and(|m| m.is_dir())
        || input
            .file_name()
            .is_some_and(|n| n == recorder::manifest::MANIFEST_FILE)
    {
        return Err(recorder::recover::RecoverError::Usage(format!(
            "{} is a split run: it is repaired in place (recorder recover {}), without OUT",
            input.display(),
            input.display()
        ))
        .into());
    }
    let s = recorder::recover::recover(&input, &output)?;
    println!(
        "recovered {} messages spanning {:.3} s into {}{}",
        s.messages,
        s.span_s(),
        output.display(),
        if s.input_was_complete {
            " (the input was complete)"
        } else {
            ""
        }
    );
    for (topic, n) in &s.per_topic {
        println!("  {topic:<28}{n:>10}");
    }
    if let Some(why) = &s.stopped_because {
        println!("reading stopped at the cut: {why}");
    }
    Ok(())
}

/// The recorder's exit code when the recording stopped before the run's end (a write failed,
/// or the disk budget was reached with `on_budget = "stop"`): the log is incomplete.
const EXIT_RECORDING_STOPPED: u8 = 3;

fn record(
    config: PathBuf,
    instance: Option<String>,
    out: Option<PathBuf>,
    live: Option<std::net::SocketAddr>,
    instance_lock_fd: Option<i32>,
) -> anyhow::Result<ExitCode> {
    let mut cfg = delta_core::config::StackConfig::from_file(&config)
        .with_context(|| format!("loading {}", config.display()))?;
    if let Some(i) = instance {
        cfg.run.instance = i;
        cfg.validate()?;
    }
    // Held until the recording ends: every process of the stack holds the instance's lock.
    let _lock = delta_rt::instance_lock::InstanceLock::for_process(
        &cfg.run.instance,
        instance_lock_fd,
        delta_ipc::Role::Recorder.as_str(),
    )?;
    let s = recorder::record::run(&cfg, &config, out.as_deref(), live)?;
    if let Some(by) = delta_rt::signal::stopped_by() {
        eprintln!("recorder: {by}");
    }
    print_record_summary(&s);
    // For the supervisor's summary (read and removed by `supervisor run`).
    let report = delta_rt::child_report::ChildReport {
        role: delta_ipc::Role::Recorder.as_str().into(),
        cycles: s.received.first().copied().unwrap_or(0),
        loop_allocations: None,
        published: None,
        stages: Default::default(),
        recorder: Some(delta_rt::child_report::RecorderCounts {
            topics: s.topics.clone(),
            received: s.received.clone(),
            lost: s.lost.clone(),
            never_published: s.never_published.clone(),
            foreign: s.foreign.clone(),
            log: s.log.as_ref().map(|l| l.path.display().to_string()),
            live: s.live.clone(),
            recording: s.log.as_ref().map(recording_outcome),
        }),
    };
    if let Err(e) = report.write(&config, delta_ipc::Role::Recorder) {
        eprintln!("recorder: cannot write the end-of-run report: {e}");
    }
    Ok(if s.log.as_ref().is_some_and(|l| l.stop.is_some()) {
        ExitCode::from(EXIT_RECORDING_STOPPED)
    } else {
        ExitCode::SUCCESS
    })
}

/// The log's account for the supervisor's summary.
fn recording_outcome(l: &recorder::split::RunOutcome) -> delta_rt::child_report::RecordingOutcome {
    delta_rt::child_report::RecordingOutcome {
        complete: l.stop.is_none() && l.dropped_files == 0,
        manifest: l.manifest.as_ref().map(|m| m.display().to_string()),
        files: l.files.clone(),
        dropped_files: l.dropped_files,
        dropped_bytes: l.dropped_bytes,
        first_cycle_kept: l.first_cycle_kept,
        stopped: l
            .stop
            .as_ref()
            .map(|s| delta_rt::child_report::RecordingStop {
                kind: s.kind.into(),
                from_cycle: s.from_cycle,
                from_log_time_ns: s.from_log_time_ns,
                reason: s.reason.clone(),
                file: s.file.display().to_string(),
                file_complete: s.file_complete,
            }),
        max_close_ms: l.max_close_ms,
    }
}

/// The recorder's exit lines: what it wrote, received and lost.
fn print_record_summary(s: &recorder::record::RecordSummary) {
    match &s.log {
        Some(l) => {
            eprintln!(
                "recorder: {} messages written to {} ({})",
                l.messages,
                l.path.display(),
                s.stopped_because
            );
            if l.files.len() > 1 || l.manifest.is_some() {
                eprintln!(
                    "recorder: {} files, the longest close {:.1} ms{}",
                    l.files.len(),
                    l.max_close_ms,
                    if l.dropped_files > 0 {
                        format!(
                            "; {} oldest files ({} bytes) deleted by the disk budget",
                            l.dropped_files, l.dropped_bytes
                        )
                    } else {
                        String::new()
                    }
                );
            }
            if let Some(stop) = &l.stop {
                eprintln!(
                    "recorder: the log is INCOMPLETE from cycle {} on ({}): {}",
                    stop.from_cycle, stop.kind, stop.reason
                );
            }
        }
        None => eprintln!("recorder: no log written ({})", s.stopped_because),
    }
    eprintln!("recorder: topic                       received      lost  never published");
    for i in 0..s.topics.len() {
        eprintln!(
            "recorder:   {:<28}{:>10}{:>10}{:>17}",
            s.topics[i], s.received[i], s.lost[i], s.never_published[i]
        );
    }
    // "0 lost" when the recorder kept every sample that was published, whatever the stack
    // missed.
    eprintln!(
        "recorder: {}",
        recorder::losses::summary_line(&s.lost, &s.never_published, &s.foreign)
    );
    if let Some(l) = &s.live {
        eprintln!(
            "recorder: live view on {}: {} connection(s), queued {:?}, dropped (queue full) \
             {:?}, dropped for slow clients {}",
            l.address, l.connections, l.queued, l.queue_dropped, l.client_dropped
        );
    }
}

/// Errors that are the input's fault (exit 2): the instance in use (another stack holds its
/// lock: refused before anything started, as `supervisor run` refuses it), a log that cannot
/// be read, a `recover` output that is the input or cannot be created. Writing failures are
/// the machine's (exit 1).
fn is_bad_input(e: &anyhow::Error) -> bool {
    use recorder::recover::RecoverError;
    e.downcast_ref::<delta_rt::instance_lock::InstanceLockError>()
        .is_some()
        || e.downcast_ref::<recorder::reader::ReadError>().is_some()
        || e.downcast_ref::<PartialRun>().is_some()
        || e.downcast_ref::<RecoverError>()
            .is_some_and(|r| !matches!(r, RecoverError::Write(_)))
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Record {
            config,
            instance,
            out,
            live,
            instance_lock_fd,
        } => record(config, instance, out, live, instance_lock_fd),
        Command::Report { file, json, plots } => {
            report(file, json, plots).map(|()| ExitCode::SUCCESS)
        }
        Command::Recover { input, output } => recover(input, output).map(|()| ExitCode::SUCCESS),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("recorder: error: {e:#}");
            ExitCode::from(if is_bad_input(&e) { 2 } else { 1 })
        }
    }
}
