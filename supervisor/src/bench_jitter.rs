//! `supervisor bench-jitter [--duration-s N] [--baseline] [--json]`: runs the realtime stack
//! for N seconds (no recorder) and prints min / p50 / p99 / p99.9 / p99.99 / max of every
//! timing stage (`crate::timing`), with the cycles over 100 us, 500 us and the period. With
//! `--baseline` it first measures the machine itself (`crate::jitter_baseline`: a bare
//! absolute-time sleep loop at the controller's priority and core, dma latency held at 0,
//! like `cyclictest -m -p 80 -i 1000 -a 1 -t 1`) and prints the ratio of the stack's wake-up
//! latency to it (the target: p99.9 within 1.2x).

use serde::Serialize;

use crate::cli::ConfigArgs;
use crate::jitter_baseline::{BaselineConfig, BaselineReport, run_baseline};
use crate::run::{RunOptions, run_stack};
use crate::summary::RunSummary;
use delta_core::config::ClockMode;

/// `supervisor bench-jitter`.
#[derive(Debug, Clone, clap::Args)]
pub struct ArgsBenchJitter {
    /// Seconds of realtime stack (and of baseline, with --baseline).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub duration_s: f64,
    /// First measure the bare machine (cyclictest-like loop) and print the ratio.
    #[arg(long)]
    pub baseline: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Configuration and instance.
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Ratio of the stack's controller wake-up latency to the baseline's (`None`: baseline 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WakeRatio {
    /// p50 ratio.
    pub p50: Option<f64>,
    /// p99 ratio.
    pub p99: Option<f64>,
    /// p99.9 ratio (target <= 1.2).
    pub p999: Option<f64>,
    /// max ratio.
    pub max: Option<f64>,
}

/// What `bench-jitter --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct BenchJitterReport {
    /// The bare-loop baseline (with --baseline).
    pub baseline: Option<BaselineReport>,
    /// The stack's run.
    pub run: RunSummary,
    /// Stack wake-up latency / baseline (with --baseline).
    pub wake_ratio: Option<WakeRatio>,
}

fn ratio(stack: &RunSummary, base: &BaselineReport) -> Option<WakeRatio> {
    let w = stack.timing.wake_latency_us?;
    let b = &base.latency;
    let r = |a_us: f64, b_ns: u64| (b_ns > 0).then(|| a_us * 1000.0 / b_ns as f64);
    Some(WakeRatio {
        p50: r(w.p50_us, b.p50_ns),
        p99: r(w.p99_us, b.p99_ns),
        p999: r(w.p999_us, b.p999_ns),
        max: r(w.max_us, b.max_ns),
    })
}

/// Runs the command; returns the exit code (0 ok, 1 run failed, 2 bad arguments).
pub fn run(args: &ArgsBenchJitter) -> i32 {
    let mut cfg = match crate::cli::load_config(&args.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("supervisor bench-jitter: {e}");
            return 2;
        }
    };
    cfg.run.clock = ClockMode::Realtime;
    cfg.run.duration_s = args.duration_s;
    if let Err(e) = cfg.validate() {
        eprintln!("supervisor bench-jitter: {e}");
        return 2;
    }
    let baseline = if args.baseline {
        let mut b = BaselineConfig::from_stack(&cfg, args.duration_s);
        b.hold_dma_latency = true;
        match run_baseline(&b) {
            Ok(r) => Some(r),
            Err(e) => {
                eprintln!("supervisor bench-jitter: baseline failed: {e}");
                return 1;
            }
        }
    } else {
        None
    };
    let run = match run_stack(&cfg, &RunOptions::default()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("supervisor bench-jitter: {e}");
            return 1;
        }
    };
    let wake_ratio = baseline.as_ref().and_then(|b| ratio(&run, b));
    let code = if run.exit_code == 0 { 0 } else { 1 };
    let report = BenchJitterReport {
        baseline,
        run,
        wake_ratio,
    };
    if args.json {
        match serde_json::to_string(&report) {
            Ok(j) => println!("{j}"),
            Err(e) => {
                eprintln!("supervisor bench-jitter: {e}");
                return 1;
            }
        }
    } else {
        print!("{}", render_text(&report));
    }
    code
}

/// The text report.
pub fn render_text(r: &BenchJitterReport) -> String {
    let mut s = String::new();
    if let Some(b) = &r.baseline {
        s += &b.render_text();
    }
    s += &format!(
        "stack (realtime, {} cycles, late {}, missed {}, {:.1} s):\n",
        r.run.cycles, r.run.cycles_late, r.run.cycles_missed, r.run.wall_s
    );
    s += &r.run.timing.to_text();
    if let Some(w) = &r.wake_ratio {
        let f = |v: Option<f64>| v.map_or("n/a".to_string(), |x| format!("{x:.2}"));
        s += &format!(
            "wake latency stack / baseline: p50 {}  p99 {}  p99.9 {} (target <= 1.2)  max {}\n",
            f(w.p50),
            f(w.p99),
            f(w.p999),
            f(w.max)
        );
    }
    s += "compare with: cyclictest -m -p 80 -i 1000 -a 1 -t 1 -D <N> -q (see docs/BENCHMARKS.md)\n";
    s
}
