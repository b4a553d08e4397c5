//! `supervisor bench-lockstep [--duration-s S] [--repeats R] [--scenario ..] [--controller ..]
//! [--config FILE] [--instance NAME] [--json]`: lockstep throughput of the full multi-process
//! stack (plant, controller, gate; no recorder), in robot seconds per wall second.
//!
//! Each repeat is exactly `supervisor run --clock lockstep --no-record` ([`run_stack`], the
//! same function, nothing copied), under a unique instance `<instance>-<pid>-<r>`. Two speeds
//! per repeat: `loop` = robot time / the gate loop's wall time (`RunSummary::wall_s`, what
//! `supervisor run` prints as `speed_x_realtime`) and `end_to_end` = robot time / the whole call
//! (process start-up, connection and shut-down included). The ceiling is the in-process
//! [`delta_core::sim::simulate`] of the same configuration (same plant, law and gate, no IPC),
//! timed R times. Median / min / max over the repeats; the target is a loop speed of
//! at least 50x.

use std::time::Instant;

use delta_core::config::{ClockMode, StackConfig};
use serde::Serialize;
use thiserror::Error;

use crate::cli::ArgsBenchLockstep;
use crate::outcome::{CommandError, CommandResult, Outcome, print_report};
use crate::run::{RunOptions, run_stack};

/// The target: robot seconds per wall second of the lockstep stack.
pub const TARGET_SPEED_X: f64 = 50.0;
/// Largest `--repeats`.
pub const MAX_REPEATS: u32 = 1000;

/// Errors of the benchmark.
#[derive(Debug, Error)]
pub enum BenchLockstepError {
    /// Bad arguments or configuration (exit code 2).
    #[error("{0}")]
    BadArguments(String),
    /// A run of the stack could not be done.
    #[error("run {repeat}: {source}")]
    Run {
        /// 0-based repeat.
        repeat: u32,
        /// Why.
        source: crate::run::RunError,
    },
    /// A run ended with a fault or a non-zero exit code.
    #[error("run {repeat} ended with exit code {exit_code} ({detail})")]
    RunFailed {
        /// 0-based repeat.
        repeat: u32,
        /// The run's exit code.
        exit_code: i32,
        /// Its faults.
        detail: String,
    },
    /// The in-process simulation failed.
    #[error("in-process simulation: {0}")]
    Sim(#[from] delta_core::sim::SimError),
}

impl BenchLockstepError {
    /// The command's exit code for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Self::BadArguments(_) => 2,
            Self::Run {
                source: crate::run::RunError::Preflight(_),
                ..
            } => 2,
            _ => 1,
        }
    }
}

/// Median / min / max of a figure over the repeats.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
}

impl Spread {
    /// The spread of `values` (`None` when empty or a value is not finite).
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() || values.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        Some(Self {
            median,
            min: v[0],
            max: v[n - 1],
        })
    }
}

/// One run of the stack.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LockstepRepeat {
    /// The run's instance.
    pub instance: String,
    /// Cycles gated.
    pub cycles: u64,
    /// The gate loop's wall time, s.
    pub loop_wall_s: f64,
    /// The whole call's wall time (start-up and shut-down included), s.
    pub end_to_end_wall_s: f64,
    /// Robot s per wall s of the loop.
    pub loop_speed_x: f64,
    /// Robot s per wall s of the whole call.
    pub end_to_end_speed_x: f64,
    /// RMSE_T of the run, mm (eq. 24; equal to the simulation's in lockstep; `None`: no
    /// metric samples).
    pub rmse_t_mm: Option<f64>,
}

/// What `bench-lockstep --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchLockstepReport {
    /// Scenario.
    pub scenario: String,
    /// Control law.
    pub controller: String,
    /// Robot time per run, s.
    pub duration_s: f64,
    /// Repeats.
    pub repeats: u32,
    /// Every run of the stack.
    pub runs: Vec<LockstepRepeat>,
    /// Loop speed over the repeats, robot s per wall s.
    pub loop_speed_x: Spread,
    /// End-to-end speed over the repeats.
    pub end_to_end_speed_x: Spread,
    /// The in-process simulation's speed (the ceiling), robot s per wall s.
    pub sim_speed_x: Spread,
    /// RMSE_T of the in-process simulation, mm.
    pub sim_rmse_t_mm: f64,
    /// Median loop speed / median simulation speed.
    pub fraction_of_ceiling: f64,
    /// The target, robot s per wall s.
    pub target_speed_x: f64,
    /// Median loop speed >= the target.
    pub target_met: bool,
}

/// Runs the command: prints the report; bad arguments are [`CommandError::BadInput`].
pub fn run(args: &ArgsBenchLockstep) -> CommandResult {
    let r = config(args)
        .and_then(|cfg| measure(&cfg, args.repeats))
        .map_err(|e| match e.exit_code() {
            2 => CommandError::bad_input(&e),
            _ => CommandError::failed(&e),
        })?;
    print_report(args.json, &r, render_text)?;
    Ok(Outcome::Success)
}

/// The configuration of the runs: defaults < file < flags, clock forced to lockstep.
pub fn config(args: &ArgsBenchLockstep) -> Result<StackConfig, BenchLockstepError> {
    let bad = |s: String| BenchLockstepError::BadArguments(s);
    if !(1..=MAX_REPEATS).contains(&args.repeats) {
        return Err(bad(format!(
            "--repeats must be 1 to {MAX_REPEATS}, got {}",
            args.repeats
        )));
    }
    let mut cfg = crate::cli::load_config(&args.config).map_err(|e| bad(e.to_string()))?;
    cfg.run.clock = ClockMode::Lockstep;
    cfg.run.duration_s = args.duration_s;
    // The loop's speed: the task alone (the paper's protocol), `duration_s` of robot time.
    cfg.run.phases = false;
    if let Some(s) = args.scenario {
        cfg.run.scenario = s.into();
    }
    if let Some(c) = args.controller {
        cfg.run.controller = c.into();
    }
    cfg.validate().map_err(|e| bad(e.to_string()))?;
    // The longest per-run suffix "-<pid>-<repeat>" must still give a valid instance name.
    let probe = repeat_instance(&cfg.run.instance, MAX_REPEATS);
    delta_core::config::validate_instance_name(&probe)
        .map_err(|e| bad(format!("--instance too long for the runs' names: {e}")))?;
    Ok(cfg)
}

fn repeat_instance(base: &str, repeat: u32) -> String {
    format!("{base}-{}-{repeat}", std::process::id())
}

/// Runs the stack `repeats` times and the in-process simulation `repeats` times.
pub fn measure(cfg: &StackConfig, repeats: u32) -> Result<BenchLockstepReport, BenchLockstepError> {
    let mut runs = Vec::with_capacity(repeats as usize);
    for repeat in 0..repeats {
        let mut c = cfg.clone();
        c.run.instance = repeat_instance(&cfg.run.instance, repeat);
        let start = Instant::now();
        let s = run_stack(&c, &RunOptions::default())
            .map_err(|source| BenchLockstepError::Run { repeat, source })?;
        let end_to_end_wall_s = start.elapsed().as_secs_f64();
        if s.exit_code != 0 {
            return Err(BenchLockstepError::RunFailed {
                repeat,
                exit_code: s.exit_code,
                detail: s
                    .faults
                    .iter()
                    .map(|f| f.message.clone())
                    .collect::<Vec<_>>()
                    .join("; "),
            });
        }
        let speed = |wall_s: f64| {
            if wall_s > 0.0 {
                cfg.run.duration_s / wall_s
            } else {
                0.0
            }
        };
        runs.push(LockstepRepeat {
            instance: c.run.instance.clone(),
            cycles: s.cycles,
            loop_wall_s: s.wall_s,
            end_to_end_wall_s,
            loop_speed_x: speed(s.wall_s),
            end_to_end_speed_x: speed(end_to_end_wall_s),
            rmse_t_mm: s.rmse_t_mm,
        });
    }
    let mut sim_speeds = Vec::with_capacity(repeats as usize);
    let mut sim_rmse_t_mm = f64::NAN;
    for _ in 0..repeats {
        let start = Instant::now();
        let r = delta_core::sim::simulate(cfg)?;
        let wall_s = start.elapsed().as_secs_f64();
        sim_rmse_t_mm = r.rmse_t_mm;
        sim_speeds.push(if wall_s > 0.0 {
            cfg.run.duration_s / wall_s
        } else {
            0.0
        });
    }
    let spread = |v: Vec<f64>| {
        Spread::of(&v).unwrap_or(Spread {
            median: 0.0,
            min: 0.0,
            max: 0.0,
        })
    };
    let loop_speed_x = spread(runs.iter().map(|r| r.loop_speed_x).collect());
    let end_to_end_speed_x = spread(runs.iter().map(|r| r.end_to_end_speed_x).collect());
    let sim_speed_x = spread(sim_speeds);
    Ok(BenchLockstepReport {
        scenario: cfg.run.scenario.as_str().into(),
        controller: cfg.run.controller.as_str().into(),
        duration_s: cfg.run.duration_s,
        repeats,
        fraction_of_ceiling: if sim_speed_x.median > 0.0 {
            loop_speed_x.median / sim_speed_x.median
        } else {
            0.0
        },
        target_met: loop_speed_x.median >= TARGET_SPEED_X,
        runs,
        loop_speed_x,
        end_to_end_speed_x,
        sim_speed_x,
        sim_rmse_t_mm: if sim_rmse_t_mm.is_finite() {
            sim_rmse_t_mm
        } else {
            0.0
        },
        target_speed_x: TARGET_SPEED_X,
    })
}

/// The text report.
pub fn render_text(r: &BenchLockstepReport) -> String {
    let line = |name: &str, s: &Spread| {
        format!(
            "{name}  median {:.1}x  min {:.1}x  max {:.1}x\n",
            s.median, s.min, s.max
        )
    };
    let mut s = format!(
        "bench-lockstep: {} / {}, {} s of robot time, {} repeats (robot s per wall s)\n",
        r.controller, r.scenario, r.duration_s, r.repeats
    );
    for (i, run) in r.runs.iter().enumerate() {
        s += &format!(
            "  run {i}: {} cycles, loop {:.3} s ({:.1}x), end to end {:.3} s ({:.1}x), RMSE_T {} mm\n",
            run.cycles,
            run.loop_wall_s,
            run.loop_speed_x,
            run.end_to_end_wall_s,
            run.end_to_end_speed_x,
            run.rmse_t_mm
                .map_or("n/a".to_string(), |v| format!("{v:.4}"))
        );
    }
    s += &line("stack loop        ", &r.loop_speed_x);
    s += &line("stack end to end  ", &r.end_to_end_speed_x);
    s += &line("in-process ceiling", &r.sim_speed_x);
    s += &format!("in-process RMSE_T {:.4} mm\n", r.sim_rmse_t_mm);
    s += &format!(
        "loop / ceiling {:.3}; target >= {}x: {}\n",
        r.fraction_of_ceiling,
        r.target_speed_x,
        if r.target_met { "met" } else { "NOT met" }
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::ConfigArgs;

    #[test]
    fn when_count_is_odd_expect_middle_value_as_median() {
        let s = Spread::of(&[3.0, 1.0, 2.0]).unwrap();
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
    }

    #[test]
    fn when_count_is_even_expect_mean_of_middle_values() {
        let s = Spread::of(&[4.0, 1.0, 2.0, 3.0]).unwrap();
        assert_eq!(s.median, 2.5);
    }

    #[test]
    fn when_empty_or_not_finite_expect_no_spread() {
        assert!(Spread::of(&[]).is_none());
        assert!(Spread::of(&[1.0, f64::NAN]).is_none());
    }

    #[test]
    fn when_repeats_is_zero_expect_bad_arguments() {
        let args = ArgsBenchLockstep {
            duration_s: 1.0,
            repeats: 0,
            scenario: None,
            controller: None,
            config: ConfigArgs {
                config: None,
                instance: None,
            },
            json: true,
        };
        assert_eq!(config(&args).unwrap_err().exit_code(), 2);
    }
}
