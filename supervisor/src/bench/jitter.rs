//! `supervisor bench-jitter [--duration-s N] [--baseline] [--blocks B] [--json]`: runs the
//! realtime stack for N seconds (no recorder) and prints min / p50 / p99 / p99.9 / p99.99 /
//! max of every timing stage (`crate::timing`), with the cycles over 100 us, 500 us and the
//! period, and the late and missed cycles by stage.
//!
//! With `--baseline` it measures the machine itself (`crate::bench::baseline`) beside the
//! stack, in one invocation:
//! 1. once, first: a plain bare loop at the controller's period, priority and core, an
//!    absolute-time sleep like `cyclictest -m -p 80 -i 1000 -a 1 -t 1`;
//! 2. then B blocks (default 4) of N/B seconds each, interleaved so a change in the host's
//!    load hits both sides alike: a *pair* of bare loops at once, one at the controller's
//!    core, priority and wake-up method (sleep-then-spin, `realtime.spin_before_wake_us`),
//!    one at the plant's, then the stack.
//!
//! It prints the miss rates ([`MissRate`]): the stack's late + missed cycles per minute, the
//! pair's over-deadline periods per minute (a period in which either loop woke more than
//! `safety.deadline_us` after its planned time, or skipped it: what the machine alone would
//! make the stack lose; same deadline, same cores), and their ratio (issue 16's target: <=
//! 2); and two ratios of the stack's wake-up latency (the same definition in the bare loops
//! and the controller), per block: stack / the pair's controller loop (same method: what
//! the stack adds to its own wake-up, target p99.9 within 1.2x), and, for the first block,
//! stack / plain loop (the comparison with cyclictest).

use serde::Serialize;

use crate::bench::baseline::{
    BaselineConfig, BaselineReport, LatencyRatio, PairReport, run_baseline, run_pair,
};
use crate::cli::ArgsBenchJitter;
use crate::outcome::{CommandError, CommandResult, Outcome, print_report};
use crate::run::{RunOptions, run_stack};
use crate::summary::RunSummary;
use delta_core::config::{ClockMode, StackConfig};
use delta_rt::attribution::{Stage, StageCounts};

/// What `bench-jitter --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct BenchJitterReport {
    /// The bare loop with a plain absolute sleep, cyclictest's method (with --baseline).
    pub baseline_plain: Option<BaselineReport>,
    /// The blocks, in the order run (one without --baseline unless --blocks says more).
    pub blocks: Vec<JitterBlock>,
    /// The miss rates of the stack and of the bare loops over all blocks (with --baseline).
    pub misses: Option<MissRate>,
    /// The stack's wake-up latency of the first block / the plain bare loop's: the comparison
    /// with cyclictest (with --baseline).
    pub ratio_to_plain: Option<LatencyRatio>,
}

/// One block: the bare pair (with --baseline), then the stack.
#[derive(Debug, Clone, Serialize)]
pub struct JitterBlock {
    /// The two bare loops, run at once just before the stack (with --baseline).
    pub bare: Option<PairReport>,
    /// The stack's run.
    pub run: RunSummary,
    /// The stack's wake-up latency / the pair's controller loop (the same wake-up method):
    /// the stack's overhead (target: p99.9 <= 1.2; with --baseline).
    pub ratio_to_same_method: Option<LatencyRatio>,
}

/// Late and missed cycles per minute, the stack against the bare loops, over all blocks.
#[derive(Debug, Clone, Serialize)]
pub struct MissRate {
    /// The deadline both sides are held to, us (`safety.deadline_us`).
    pub deadline_us: f64,
    /// The stack's cycles reached (the cycles never reached because a run ended on a fault
    /// are left out; they are in `stack_runs_faulted`).
    pub stack_cycles: u64,
    /// The stack's late + missed cycles among them.
    pub stack_late_missed: u64,
    /// `stack_late_missed` per minute of cycles reached.
    pub stack_per_min: f64,
    /// The bare pairs' periods.
    pub bare_periods: u64,
    /// The bare pairs' over-deadline periods.
    pub bare_over_deadline: u64,
    /// `bare_over_deadline` per minute of periods.
    pub bare_per_min: f64,
    /// `stack_per_min / bare_per_min` over all blocks (`None` when the bare loops had none:
    /// no ratio, not infinity).
    pub ratio_all: Option<f64>,
    /// Blocks whose stack run did not fault: the fair comparison. A host stall long enough
    /// to fault the stack (`max_consecutive_misses` in a row) ends its run, so the rest of
    /// that stall is not counted for the stack, while the bare loops of the block count
    /// every period they lost: such a block is left out of both sides here.
    pub clean_blocks: u64,
    /// The stack's late + missed per minute over the clean blocks.
    pub stack_per_min_clean: f64,
    /// The bare pairs' over-deadline periods per minute over the clean blocks.
    pub bare_per_min_clean: f64,
    /// `stack_per_min_clean / bare_per_min_clean` (`None`: no clean block, or the bare loops
    /// had none). Issue 16's target: <= 2.
    pub ratio: Option<f64>,
    /// The stack's late and missed cycles by stage, summed over the blocks.
    pub late_by_stage: StageCounts,
    /// Blocks whose stack run ended on a fault (its reasons are in its summary).
    pub stack_runs_faulted: u64,
}

/// The stack's late + missed cycles of a run, and its cycles reached (without the cycles
/// never reached because the run ended first).
fn late_missed_reached(run: &RunSummary) -> (u64, u64) {
    let ended = run.late_by_stage.get(Stage::RunEnded);
    (
        (run.cycles_late + run.cycles_missed).saturating_sub(ended),
        run.cycles.saturating_sub(ended),
    )
}

impl MissRate {
    /// The rates of `blocks` (those with a bare pair), periods of `period_ns`.
    pub fn of(blocks: &[JitterBlock], period_ns: u64, deadline_us: f64) -> Self {
        let per_min = |n: u64, cycles: u64| {
            let minutes = cycles as f64 * period_ns as f64 / 60e9;
            if minutes > 0.0 {
                n as f64 / minutes
            } else {
                0.0
            }
        };
        // [all blocks, clean blocks]: (stack cycles, stack late+missed, bare periods, over)
        let mut sums = [[0u64; 4]; 2];
        let mut late_by_stage = StageCounts::default();
        let mut stack_runs_faulted = 0;
        for b in blocks {
            let (lm, reached) = late_missed_reached(&b.run);
            let (periods, over) = b
                .bare
                .as_ref()
                .map_or((0, 0), |p| (p.periods, p.over_deadline));
            let clean = b.run.faults.is_empty();
            for (i, s) in sums.iter_mut().enumerate() {
                if i == 0 || clean {
                    for (acc, v) in s.iter_mut().zip([reached, lm, periods, over]) {
                        *acc += v;
                    }
                }
            }
            for (i, n) in b.run.late_by_stage.0.iter().enumerate() {
                late_by_stage.0[i] += n;
            }
            stack_runs_faulted += u64::from(!clean);
        }
        let rate = |s: [u64; 4]| (per_min(s[1], s[0]), per_min(s[3], s[2]));
        let ratio = |(stack, bare): (f64, f64)| (bare > 0.0).then(|| stack / bare);
        let (stack_per_min, bare_per_min) = rate(sums[0]);
        let (stack_per_min_clean, bare_per_min_clean) = rate(sums[1]);
        Self {
            deadline_us,
            stack_cycles: sums[0][0],
            stack_late_missed: sums[0][1],
            stack_per_min,
            bare_periods: sums[0][2],
            bare_over_deadline: sums[0][3],
            bare_per_min,
            ratio_all: ratio((stack_per_min, bare_per_min)),
            clean_blocks: blocks.len() as u64 - stack_runs_faulted,
            stack_per_min_clean,
            bare_per_min_clean,
            ratio: ratio((stack_per_min_clean, bare_per_min_clean)),
            late_by_stage,
            stack_runs_faulted,
        }
    }

    /// The text lines.
    pub fn render_text(&self) -> String {
        let r = |v: Option<f64>| v.map_or_else(|| "n/a".to_owned(), |r| format!("{r:.2}"));
        format!(
            "miss rate, deadline {} us, all blocks: stack {:.1}/min ({} late+missed of {} \
             cycles reached), bare loops {:.1}/min ({} over-deadline of {} periods), ratio {}\n\
             miss rate, the {} blocks whose stack run did not fault: stack {:.1}/min, bare \
             loops {:.1}/min, ratio {} (target <= 2)\n  stack late/missed by stage: {}\n  \
             stack runs ended on a fault: {}\n",
            self.deadline_us,
            self.stack_per_min,
            self.stack_late_missed,
            self.stack_cycles,
            self.bare_per_min,
            self.bare_over_deadline,
            self.bare_periods,
            r(self.ratio_all),
            self.clean_blocks,
            self.stack_per_min_clean,
            self.bare_per_min_clean,
            r(self.ratio),
            self.late_by_stage.line(),
            self.stack_runs_faulted
        )
    }
}

/// The bare pair of a block: the controller's loop and the plant's, at their cores,
/// priorities and the stack's wake-up method.
fn pair_configs(cfg: &StackConfig, block_s: f64) -> (BaselineConfig, BaselineConfig) {
    let mut controller = BaselineConfig::from_stack(cfg, block_s);
    controller.hold_dma_latency = true;
    let plant = BaselineConfig {
        core: cfg.realtime.plant_core,
        priority: cfg.realtime.plant_priority,
        ..controller.clone()
    };
    (controller, plant)
}

/// Runs the command: prints the report; [`Outcome::Failure`] when a stack run faulted.
pub fn run(args: &ArgsBenchJitter) -> CommandResult {
    let mut cfg = crate::cli::load_config(&args.config).map_err(CommandError::bad_input)?;
    cfg.run.clock = ClockMode::Realtime;
    // The loop's timing, in the steady cycle: the task alone (the paper's protocol), so a
    // block is `duration_s / period` cycles, each one measured.
    cfg.run.phases = false;
    let blocks = args
        .blocks
        .unwrap_or(if args.baseline { DEFAULT_BLOCKS } else { 1 });
    if blocks == 0 || !args.duration_s.is_finite() || args.duration_s <= 0.0 {
        return Err(CommandError::bad_input(
            "--blocks must be at least 1 and --duration-s positive",
        ));
    }
    let block_s = args.duration_s / blocks as f64;
    cfg.run.duration_s = block_s;
    cfg.validate().map_err(CommandError::bad_input)?;
    let failed = |e: crate::bench::baseline::BaselineError| {
        CommandError::failed(format!("baseline failed: {e}"))
    };
    let baseline_plain = if args.baseline {
        let (controller, _) = pair_configs(&cfg, block_s);
        Some(run_baseline(&controller.plain()).map_err(failed)?)
    } else {
        None
    };
    let deadline_ns = cfg.safety.deadline_us * 1000;
    let mut out = Vec::new();
    for _ in 0..blocks {
        let bare = if args.baseline {
            let (controller, plant) = pair_configs(&cfg, block_s);
            Some(run_pair(&controller, &plant, deadline_ns).map_err(failed)?)
        } else {
            None
        };
        let run = run_stack(&cfg, &RunOptions::default()).map_err(CommandError::failed)?;
        let ratio_to_same_method = bare.as_ref().and_then(|p| ratio(&run, &p.controller));
        out.push(JitterBlock {
            bare,
            run,
            ratio_to_same_method,
        });
    }
    let ratio_to_plain = baseline_plain
        .as_ref()
        .and_then(|b| ratio(&out.first()?.run, b));
    let misses = args
        .baseline
        .then(|| MissRate::of(&out, cfg.run.period_ns, cfg.safety.deadline_us as f64));
    let outcome = Outcome::success_if(out.iter().all(|b| b.run.exit_code == 0));
    let report = BenchJitterReport {
        baseline_plain,
        blocks: out,
        misses,
        ratio_to_plain,
    };
    print_report(args.json, &report, render_text)?;
    Ok(outcome)
}

/// Blocks of `--baseline` when `--blocks` is not given.
pub const DEFAULT_BLOCKS: u64 = 4;

/// The stack's wake-up latency / the baseline's (`None`: no wake-up latency in the run).
fn ratio(stack: &RunSummary, base: &BaselineReport) -> Option<LatencyRatio> {
    Some(LatencyRatio::of(
        &stack.timing.wake_latency_us?,
        &base.latency,
    ))
}

/// The text report.
pub fn render_text(r: &BenchJitterReport) -> String {
    let mut s = String::new();
    if let Some(b) = &r.baseline_plain {
        s += &b.render_text();
    }
    for (i, b) in r.blocks.iter().enumerate() {
        s += &format!("== block {} of {}\n", i + 1, r.blocks.len());
        if let Some(p) = &b.bare {
            s += &format!(
                "bare pair (controller's and plant's loops at once): {} over-deadline \
                 ({} us) of {} periods\n",
                p.over_deadline, p.deadline_us, p.periods
            );
            s += &p.controller.render_text();
            s += &p.plant.render_text();
        }
        s += &format!(
            "stack (realtime, {} cycles, late {}, missed {}, {:.1} s):\n",
            b.run.cycles, b.run.cycles_late, b.run.cycles_missed, b.run.wall_s
        );
        s += &b.run.timing.to_text();
        s += &format!("late/missed by stage: {}\n", b.run.late_by_stage.line());
        for f in &b.run.faults {
            s += &format!(
                "fault: {} at cycle {} ({}); the rest of the block is not reached\n",
                f.reason, f.cycle, f.message
            );
        }
        if let Some(w) = &b.ratio_to_same_method {
            s += &format!(
                "wake latency stack / same-method bare loop (the stack's overhead): {}\n",
                w.line()
            );
        }
    }
    if let Some(w) = &r.ratio_to_plain {
        s += &format!(
            "wake latency stack (block 1) / plain bare loop (vs cyclictest's method): {}\n",
            w.line()
        );
    }
    if let Some(m) = &r.misses {
        s += &m.render_text();
    }
    s += "compare with: cyclictest -m -p 80 -i 1000 -a 1 -t 1 -D <N> -q (see docs/BENCHMARKS.md)\n";
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::baseline::run_pair;

    fn short(core: Option<usize>) -> BaselineConfig {
        BaselineConfig {
            period_ns: 500_000,
            duration_s: 0.01,
            core,
            lock_memory: false,
            hold_dma_latency: false,
            spin_before_wake_ns: 50_000,
            ..BaselineConfig::default()
        }
    }

    #[test]
    fn when_a_pair_runs_expect_both_loops_over_every_period_and_the_union_counted() {
        let (c, p) = (short(None), short(None));
        // A 0 ns deadline: every period is over in both loops, and counted once.
        let Ok(sut) = run_pair(&c, &p, 0) else {
            panic!("pair failed");
        };
        assert_eq!(sut.periods, 20);
        assert_eq!(sut.over_deadline, 20);
        for l in [&sut.controller, &sut.plant] {
            assert_eq!(l.latency.samples + l.missed_periods, 20);
            assert!(l.render_text().contains("sleep-then-spin 50 us"));
        }
        // A deadline of a whole second: only the periods a loop skipped (a wake-up a period
        // late or more, which a loaded machine gives) are over, each counted once.
        let Ok(sut) = run_pair(&c, &p, 1_000_000_000) else {
            panic!("pair failed");
        };
        let (mc, mp) = (sut.controller.missed_periods, sut.plant.missed_periods);
        assert!(
            mc.max(mp) <= sut.over_deadline && sut.over_deadline <= mc + mp,
            "over {} for skipped {mc} and {mp}",
            sut.over_deadline
        );
    }

    #[test]
    fn when_the_pair_loops_differ_in_duration_expect_an_error() {
        let mut p = short(None);
        p.duration_s = 0.02;
        assert!(run_pair(&short(None), &p, 0).is_err());
    }
}
