//! The bare wake-up latency baseline of this machine, as `cyclictest` measures it.
//!
//! ```text
//! cargo run --release -p supervisor --example jitter_baseline -- --duration-s 30
//! cyclictest -m -p 80 -i 1000 -a 1 -t 1 -D 30 -q     # the same measurement, for comparison
//! ```
//!
//! Prints min / p50 / p99 / p99.9 / p99.99 / max and the counts over 100 us, 500 us and the
//! period (`--json` for scripts). Exit code 0 on success, 1 on a measurement error, 2 when a
//! real-time setting was refused and `--require` was given.

use clap::Parser;
use supervisor::bench::baseline::{BaselineConfig, BaselineError, run_baseline};

/// Bare clock_nanosleep loop, pinned, SCHED_FIFO, dma latency held at 0.
#[derive(Debug, Parser)]
struct Args {
    /// Length of the run, s (cyclictest -D).
    #[arg(long, default_value_t = 10.0)]
    duration_s: f64,
    /// Period, us (cyclictest -i).
    #[arg(long, default_value_t = 1000)]
    period_us: u64,
    /// Core to pin to (cyclictest -a); negative: not pinned.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    core: i64,
    /// SCHED_FIFO priority (cyclictest -p).
    #[arg(long, default_value_t = 80)]
    priority: u8,
    /// Do not lock memory (cyclictest without -m).
    #[arg(long)]
    no_mlock: bool,
    /// Do not hold /dev/cpu_dma_latency at 0 (cyclictest --latency=-1 has no equivalent).
    #[arg(long)]
    no_dma_latency: bool,
    /// Sleep-then-spin: sleep until this long before each wake-up, then spin, us (0: plain
    /// sleep, as cyclictest; the stack's controller uses realtime.spin_before_wake_us).
    #[arg(long, default_value_t = 0)]
    spin_before_wake_us: u64,
    /// Fail instead of warning when a real-time setting is refused.
    #[arg(long)]
    require: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

fn main() {
    let args = Args::parse();
    let cfg = BaselineConfig {
        period_ns: args.period_us.saturating_mul(1000),
        duration_s: args.duration_s,
        core: usize::try_from(args.core).ok(),
        priority: args.priority,
        lock_memory: !args.no_mlock,
        hold_dma_latency: !args.no_dma_latency,
        require: args.require,
        spin_before_wake_ns: args.spin_before_wake_us.saturating_mul(1000),
    };
    match run_baseline(&cfg) {
        Ok(report) => {
            if args.json {
                match serde_json::to_string_pretty(&report) {
                    Ok(s) => println!("{s}"),
                    Err(e) => {
                        eprintln!("jitter_baseline: cannot encode the report: {e}");
                        std::process::exit(1);
                    }
                }
            } else {
                print!("{}", report.render_text());
            }
        }
        Err(e) => {
            eprintln!("jitter_baseline: {e}");
            let code = if matches!(e, BaselineError::SetupRefused { .. }) {
                2
            } else {
                1
            };
            std::process::exit(code);
        }
    }
}
