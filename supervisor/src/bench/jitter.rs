//! `supervisor bench-jitter [--duration-s N] [--baseline] [--json]`: runs the realtime stack
//! for N seconds (no recorder) and prints min / p50 / p99 / p99.9 / p99.99 / max of every
//! timing stage (`crate::timing`), with the cycles over 100 us, 500 us and the period. With
//! `--baseline` it first measures the machine itself (`crate::bench::baseline`) with two bare
//! loops at the controller's period, priority and core, dma latency held at 0, one after the
//! other:
//! 1. plain: an absolute-time sleep loop, like `cyclictest -m -p 80 -i 1000 -a 1 -t 1`;
//! 2. same method: the controller's own wake-up, sleep-then-spin
//!    (`realtime.spin_before_wake_us`; with 0 the stack sleeps plainly and loop 1 serves);
//!
//! and prints two ratios of the stack's wake-up latency (the same definition in the bare loops
//! and the controller): stack / same-method loop, what the stack adds to its own wake-up
//! method (the fair overhead figure, the target: p99.9 within 1.2x), and
//! stack / plain loop, the comparison with cyclictest.

use serde::Serialize;

use crate::bench::baseline::{BaselineConfig, BaselineReport, LatencyRatio, run_baseline};
use crate::cli::ArgsBenchJitter;
use crate::outcome::{CommandError, CommandResult, Outcome, print_report};
use crate::run::{RunOptions, run_stack};
use crate::summary::RunSummary;
use delta_core::config::ClockMode;

/// What `bench-jitter --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct BenchJitterReport {
    /// The bare loop with a plain absolute sleep, cyclictest's method (with --baseline).
    pub baseline_plain: Option<BaselineReport>,
    /// The bare loop with the stack's wake-up method, sleep-then-spin (with --baseline; the
    /// plain loop itself when the stack sleeps plainly).
    pub baseline_same_method: Option<BaselineReport>,
    /// The stack's run.
    pub run: RunSummary,
    /// Stack wake-up latency / same-method bare loop: the stack's overhead (target: p99.9
    /// <= 1.2; with --baseline).
    pub ratio_to_same_method: Option<LatencyRatio>,
    /// Stack wake-up latency / plain bare loop: the comparison with cyclictest (with
    /// --baseline).
    pub ratio_to_plain: Option<LatencyRatio>,
}

/// The stack's wake-up latency / the baseline's (`None`: no wake-up latency in the run).
fn ratio(stack: &RunSummary, base: &BaselineReport) -> Option<LatencyRatio> {
    Some(LatencyRatio::of(
        &stack.timing.wake_latency_us?,
        &base.latency,
    ))
}

/// Runs the two bare loops of `--baseline`: (plain, same method).
fn run_baselines(
    same: &BaselineConfig,
) -> Result<(BaselineReport, BaselineReport), crate::bench::baseline::BaselineError> {
    let plain = run_baseline(&same.plain())?;
    if same.spin_before_wake_ns == 0 {
        return Ok((plain.clone(), plain));
    }
    Ok((plain, run_baseline(same)?))
}

/// Runs the command: prints the report; [`Outcome::Failure`] when the run faulted.
pub fn run(args: &ArgsBenchJitter) -> CommandResult {
    let mut cfg = crate::cli::load_config(&args.config).map_err(CommandError::bad_input)?;
    cfg.run.clock = ClockMode::Realtime;
    cfg.run.duration_s = args.duration_s;
    cfg.validate().map_err(CommandError::bad_input)?;
    let (baseline_plain, baseline_same_method) = if args.baseline {
        let mut b = BaselineConfig::from_stack(&cfg, args.duration_s);
        b.hold_dma_latency = true;
        let (plain, same) =
            run_baselines(&b).map_err(|e| CommandError::failed(format!("baseline failed: {e}")))?;
        (Some(plain), Some(same))
    } else {
        (None, None)
    };
    let run = run_stack(&cfg, &RunOptions::default()).map_err(CommandError::failed)?;
    let ratio_to_same_method = baseline_same_method.as_ref().and_then(|b| ratio(&run, b));
    let ratio_to_plain = baseline_plain.as_ref().and_then(|b| ratio(&run, b));
    let outcome = Outcome::success_if(run.exit_code == 0);
    let report = BenchJitterReport {
        baseline_plain,
        baseline_same_method,
        run,
        ratio_to_same_method,
        ratio_to_plain,
    };
    print_report(args.json, &report, render_text)?;
    Ok(outcome)
}

/// The text report.
pub fn render_text(r: &BenchJitterReport) -> String {
    let mut s = String::new();
    if let Some(b) = &r.baseline_plain {
        s += &b.render_text();
    }
    if let Some(b) = &r.baseline_same_method {
        if b.config.spin_before_wake_ns == 0 {
            s += "(the stack wakes by a plain sleep too: the loop above is its same-method baseline)\n";
        } else {
            s += &b.render_text();
        }
    }
    s += &format!(
        "stack (realtime, {} cycles, late {}, missed {}, {:.1} s):\n",
        r.run.cycles, r.run.cycles_late, r.run.cycles_missed, r.run.wall_s
    );
    s += &r.run.timing.to_text();
    s += &format!("late/missed by stage: {}\n", r.run.late_by_stage.line());
    if let Some(w) = &r.ratio_to_same_method {
        s += &format!(
            "wake latency stack / same-method bare loop (the stack's overhead): {}\n",
            w.line()
        );
    }
    if let Some(w) = &r.ratio_to_plain {
        s += &format!(
            "wake latency stack / plain bare loop (vs cyclictest's method):     {}\n",
            w.line()
        );
    }
    s += "compare with: cyclictest -m -p 80 -i 1000 -a 1 -t 1 -D <N> -q (see docs/BENCHMARKS.md)\n";
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn short(spin_before_wake_ns: u64) -> BaselineConfig {
        BaselineConfig {
            period_ns: 500_000,
            duration_s: 0.01,
            core: None,
            lock_memory: false,
            hold_dma_latency: false,
            spin_before_wake_ns,
            ..BaselineConfig::default()
        }
    }

    #[test]
    fn when_stack_sleeps_then_spins_expect_plain_and_same_method_loops() {
        let Ok((plain, same)) = run_baselines(&short(50_000)) else {
            panic!("baseline failed");
        };
        assert_eq!(plain.config.spin_before_wake_ns, 0);
        assert_eq!(same.config.spin_before_wake_ns, 50_000);
        assert_eq!((plain.latency.samples, same.latency.samples), (20, 20));
        assert!(same.render_text().contains("sleep-then-spin 50 us"));
        assert!(plain.render_text().contains("compare with: cyclictest"));
    }

    #[test]
    fn when_stack_sleeps_plainly_expect_one_loop_for_both() {
        let Ok((plain, same)) = run_baselines(&short(0)) else {
            panic!("baseline failed");
        };
        assert_eq!(plain, same);
    }
}
