//! The machine's own wake-up latency, measured the way `cyclictest` does.
//!
//! `supervisor bench-jitter --baseline` first runs this bare loop, then the stack, and
//! reports the ratio of the controller's wake-up latency to it: the baseline is what the
//! kernel and the hardware give any program, the ratio is what the stack adds.
//!
//! The measurement mirrors `cyclictest -m -p P -i PERIOD_US -a CORE -t 1` (rt-tests'
//! `timerthread` in clock_nanosleep mode):
//! - memory locked (`mlockall(MCL_CURRENT | MCL_FUTURE)`, `-m`);
//! - `/dev/cpu_dma_latency` opened and held at 0 for the whole run (cyclictest's default);
//! - one thread pinned to `CORE` (`-a`) under SCHED_FIFO priority `P` (`-p`);
//! - `next = now + period`; then each cycle `clock_nanosleep(CLOCK_MONOTONIC,
//!   TIMER_ABSTIME, next)`, `now = clock_gettime(CLOCK_MONOTONIC)`, latency `now - next`,
//!   `next += period`, and, like cyclictest, periods already past are skipped (counted here
//!   as `missed_periods`) instead of being caught up with back-to-back wake-ups.
//!
//! Latencies go into a preallocated [`hdrhistogram::Histogram`] (1 ns .. 10 s, 3 significant
//! digits) through [`LatencyRecorder`], which also keeps the exact min, max and the counts
//! over 100 us, 500 us and the period. Nothing in the loop allocates, formats or logs
//! (`supervisor/tests/jitter_baseline_no_alloc.rs` proves it with a counting allocator).
//!
//! Where a real-time setting is refused (no root, no capability, no device), the run goes on
//! without it and says so in [`BaselineReport::warnings`]; with `require` it stops with
//! [`BaselineError::SetupRefused`] instead.

use std::io::Write as _;

use delta_core::config::StackConfig;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Highest latency the histogram resolves, ns (10 s); larger values are recorded as 10 s
/// (the exact maximum is kept apart).
pub const MAX_TRACKABLE_NS: u64 = 10_000_000_000;

/// The thresholds counted besides the period, ns.
pub const OVER_100US_NS: u64 = 100_000;
/// See [`OVER_100US_NS`].
pub const OVER_500US_NS: u64 = 500_000;

/// A real-time set-up step that can be refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SetupStep {
    /// `mlockall`.
    MemoryLock,
    /// Holding `/dev/cpu_dma_latency` at 0.
    DmaLatency,
    /// Pinning the thread to its core.
    Affinity,
    /// SCHED_FIFO at the requested priority.
    Priority,
}

impl SetupStep {
    fn as_str(self) -> &'static str {
        match self {
            Self::MemoryLock => "memory lock (mlockall)",
            Self::DmaLatency => "/dev/cpu_dma_latency hold",
            Self::Affinity => "core pinning",
            Self::Priority => "SCHED_FIFO priority",
        }
    }
}

impl std::fmt::Display for SetupStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Errors of the baseline measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum BaselineError {
    /// The period is 0 or longer than 1 s.
    #[error("period must be between 1 ns and 1 s, got {0} ns")]
    InvalidPeriod(u64),
    /// The duration is not a positive finite number of seconds, or is shorter than a period.
    #[error("duration must be finite, positive and at least one period")]
    InvalidDuration,
    /// The priority is outside 1-99.
    #[error("SCHED_FIFO priority must be 1-99, got {0}")]
    InvalidPriority(u8),
    /// The histogram could not be created.
    #[error("cannot create the latency histogram")]
    Histogram,
    /// `clock_gettime` failed.
    #[error("clock_gettime(CLOCK_MONOTONIC) failed (errno {0})")]
    Clock(i32),
    /// `clock_nanosleep` failed with something other than EINTR.
    #[error("clock_nanosleep failed (errno {0})")]
    Sleep(i32),
    /// A real-time setting was refused and `require` is set.
    #[error("{step} refused (errno {errno}) and realtime.require is set")]
    SetupRefused {
        /// What was refused.
        step: SetupStep,
        /// The OS error, 0 if none was given.
        errno: i32,
    },
    /// The measuring thread could not be started, or died.
    #[error("the measuring thread could not be started or did not finish")]
    Thread,
}

/// Percentiles and threshold counts of a latency distribution, ns.
///
/// Percentiles come from the HDR histogram (within 0.1 %, never above the exact maximum);
/// `min_ns`, `max_ns` and the counts are exact. An empty distribution is all zeros.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample, ns.
    pub min_ns: u64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// 99.99th percentile, ns.
    pub p9999_ns: u64,
    /// Largest sample, ns.
    pub max_ns: u64,
    /// Mean, ns.
    pub mean_ns: f64,
    /// Samples over 100 us.
    pub over_100us: u64,
    /// Samples over 500 us.
    pub over_500us: u64,
    /// Samples over one period.
    pub over_period: u64,
    /// The period the last count refers to, ns.
    pub period_ns: u64,
}

impl LatencySummary {
    /// One line in microseconds: `min / p50 / p99 / p99.9 / p99.99 / max`, then the counts.
    pub fn line_us(&self) -> String {
        let us = |ns: u64| ns as f64 / 1000.0;
        format!(
            "min {:.1} / p50 {:.1} / p99 {:.1} / p99.9 {:.1} / p99.99 {:.1} / max {:.1} us; \
             {} samples, {} > 100 us, {} > 500 us, {} > period ({} us)",
            us(self.min_ns),
            us(self.p50_ns),
            us(self.p99_ns),
            us(self.p999_ns),
            us(self.p9999_ns),
            us(self.max_ns),
            self.count,
            self.over_100us,
            self.over_500us,
            self.over_period,
            self.period_ns / 1000
        )
    }
}

/// Ratios of one distribution to a baseline (`stack / baseline`); `None` where the baseline
/// is 0 (no ratio, rather than infinity or NaN).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencyRatio {
    /// Ratio of the medians.
    pub p50: Option<f64>,
    /// Ratio of the 99th percentiles.
    pub p99: Option<f64>,
    /// Ratio of the 99.9th percentiles (the target: within 1.2).
    pub p999: Option<f64>,
    /// Ratio of the maxima.
    pub max: Option<f64>,
}

impl LatencyRatio {
    /// `measured / baseline`, percentile by percentile.
    pub fn of(measured: &LatencySummary, baseline: &LatencySummary) -> Self {
        let r = |a: u64, b: u64| (b > 0).then(|| a as f64 / b as f64);
        Self {
            p50: r(measured.p50_ns, baseline.p50_ns),
            p99: r(measured.p99_ns, baseline.p99_ns),
            p999: r(measured.p999_ns, baseline.p999_ns),
            max: r(measured.max_ns, baseline.max_ns),
        }
    }
}

/// A preallocated latency histogram with exact extremes and threshold counters.
/// [`record`](Self::record) never allocates; reuse it for every per-cycle figure.
#[derive(Debug, Clone)]
pub struct LatencyRecorder {
    hist: Histogram<u64>,
    period_ns: u64,
    count: u64,
    min_ns: u64,
    max_ns: u64,
    over_100us: u64,
    over_500us: u64,
    over_period: u64,
}

impl LatencyRecorder {
    /// A recorder for 1 ns .. [`MAX_TRACKABLE_NS`], counting samples over `period_ns`.
    /// All its memory is allocated and touched here.
    pub fn new(period_ns: u64) -> Result<Self, BaselineError> {
        let hist = Histogram::<u64>::new_with_bounds(1, MAX_TRACKABLE_NS, 3)
            .map_err(|_| BaselineError::Histogram)?;
        let mut sut = Self {
            hist,
            period_ns,
            count: 0,
            min_ns: 0,
            max_ns: 0,
            over_100us: 0,
            over_500us: 0,
            over_period: 0,
        };
        // Writes every counter once, so no page fault waits in the loop for a fresh page.
        sut.reset();
        Ok(sut)
    }

    /// Records one sample, ns. No allocation; values beyond the histogram saturate there
    /// but stay exact in the maximum.
    #[inline]
    pub fn record(&mut self, latency_ns: u64) {
        self.hist.saturating_record(latency_ns);
        if self.count == 0 || latency_ns < self.min_ns {
            self.min_ns = latency_ns;
        }
        if latency_ns > self.max_ns {
            self.max_ns = latency_ns;
        }
        self.count += 1;
        self.over_100us += u64::from(latency_ns > OVER_100US_NS);
        self.over_500us += u64::from(latency_ns > OVER_500US_NS);
        self.over_period += u64::from(latency_ns > self.period_ns);
    }

    /// Forgets every sample (keeps the memory).
    pub fn reset(&mut self) {
        self.hist.reset();
        self.count = 0;
        self.min_ns = 0;
        self.max_ns = 0;
        self.over_100us = 0;
        self.over_500us = 0;
        self.over_period = 0;
    }

    /// Number of samples recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The underlying histogram (for logs that keep the whole distribution).
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }

    /// Percentiles and counts of what was recorded.
    pub fn summary(&self) -> LatencySummary {
        if self.count == 0 {
            return LatencySummary {
                period_ns: self.period_ns,
                ..LatencySummary::default()
            };
        }
        let q = |p: f64| self.hist.value_at_quantile(p).min(self.max_ns);
        LatencySummary {
            count: self.count,
            min_ns: self.min_ns,
            p50_ns: q(0.5),
            p99_ns: q(0.99),
            p999_ns: q(0.999),
            p9999_ns: q(0.9999),
            max_ns: self.max_ns,
            mean_ns: self.hist.mean(),
            over_100us: self.over_100us,
            over_500us: self.over_500us,
            over_period: self.over_period,
            period_ns: self.period_ns,
        }
    }
}

/// The monotonic clock, ns.
#[inline]
pub fn monotonic_now_ns() -> Result<u64, BaselineError> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes into it.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return Err(BaselineError::Clock(last_errno()));
    }
    // The monotonic clock is never negative.
    Ok((ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64))
}

/// Sleeps until the monotonic clock reads `t_ns` (absolute, retried on EINTR).
#[inline]
pub fn sleep_until_ns(t_ns: u64) -> Result<(), BaselineError> {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; with TIMER_ABSTIME the remainder is unused (null).
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        match rc {
            0 => return Ok(()),
            libc::EINTR => continue,
            e => return Err(BaselineError::Sleep(e)),
        }
    }
}

fn last_errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// The bare loop: absolute-time sleeps at a fixed period, wake-up latency recorded.
#[derive(Debug, Clone)]
pub struct SleepLoop {
    period_ns: u64,
    recorder: LatencyRecorder,
    missed_periods: u64,
}

impl SleepLoop {
    /// A loop at `period_ns` (1 ns .. 1 s) with its histogram preallocated.
    pub fn new(period_ns: u64) -> Result<Self, BaselineError> {
        if period_ns == 0 || period_ns > 1_000_000_000 {
            return Err(BaselineError::InvalidPeriod(period_ns));
        }
        Ok(Self {
            period_ns,
            recorder: LatencyRecorder::new(period_ns)?,
            missed_periods: 0,
        })
    }

    /// Runs `cycles` wake-ups on the calling thread. Allocation-free; the first wake-up is
    /// one period after the call, like cyclictest's.
    pub fn run_cycles(&mut self, cycles: u64) -> Result<(), BaselineError> {
        let period = self.period_ns;
        let mut next_ns = monotonic_now_ns()?.saturating_add(period);
        for _ in 0..cycles {
            sleep_until_ns(next_ns)?;
            let now_ns = monotonic_now_ns()?;
            self.recorder.record(now_ns.saturating_sub(next_ns));
            next_ns = next_ns.saturating_add(period);
            // As cyclictest: a wake-up later than the next deadline skips the periods
            // already past instead of running them back to back.
            while now_ns > next_ns {
                next_ns = next_ns.saturating_add(period);
                self.missed_periods += 1;
            }
        }
        Ok(())
    }

    /// The latencies recorded so far.
    pub fn recorder(&self) -> &LatencyRecorder {
        &self.recorder
    }

    /// Periods skipped because a wake-up came later than the next deadline.
    pub fn missed_periods(&self) -> u64 {
        self.missed_periods
    }
}

/// Holds `/dev/cpu_dma_latency` at a value while alive (the kernel drops the request when
/// the file is closed), so idle CPUs stay out of deep C-states.
#[derive(Debug)]
pub struct DmaLatencyGuard {
    _file: std::fs::File,
}

impl DmaLatencyGuard {
    /// Opens the device and writes `latency_us` (0: no idle state with an exit latency).
    pub fn hold(latency_us: i32) -> std::io::Result<Self> {
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")?;
        file.write_all(&latency_us.to_ne_bytes())?;
        Ok(Self { _file: file })
    }
}

/// What the baseline measures, and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineConfig {
    /// Loop period, ns (cyclictest `-i`, in us there).
    pub period_ns: u64,
    /// Length of the run, s (cyclictest `-D`).
    pub duration_s: f64,
    /// Core to pin to (cyclictest `-a`); `None` leaves the thread free.
    pub core: Option<usize>,
    /// SCHED_FIFO priority, 1-99 (cyclictest `-p`).
    pub priority: u8,
    /// `mlockall` first (cyclictest `-m`).
    pub lock_memory: bool,
    /// Hold `/dev/cpu_dma_latency` at 0 (cyclictest's default).
    pub hold_dma_latency: bool,
    /// Stop instead of warning when a setting is refused.
    pub require: bool,
}

impl Default for BaselineConfig {
    /// The same as `cyclictest -m -p 80 -i 1000 -a 1 -t 1 -D 10`.
    fn default() -> Self {
        Self {
            period_ns: 1_000_000,
            duration_s: 10.0,
            core: Some(1),
            priority: 80,
            lock_memory: true,
            hold_dma_latency: true,
            require: false,
        }
    }
}

impl BaselineConfig {
    /// The baseline of the stack's controller: its period, core, priority and settings.
    pub fn from_stack(cfg: &StackConfig, duration_s: f64) -> Self {
        Self {
            period_ns: cfg.run.period_ns,
            duration_s,
            core: cfg.realtime.controller_core,
            priority: cfg.realtime.controller_priority,
            lock_memory: cfg.realtime.lock_memory,
            hold_dma_latency: cfg.realtime.hold_dma_latency,
            require: cfg.realtime.require,
        }
    }

    /// Checks the values; returns the number of cycles to run.
    pub fn cycles(&self) -> Result<u64, BaselineError> {
        if self.period_ns == 0 || self.period_ns > 1_000_000_000 {
            return Err(BaselineError::InvalidPeriod(self.period_ns));
        }
        if !(1..=99).contains(&self.priority) {
            return Err(BaselineError::InvalidPriority(self.priority));
        }
        if !self.duration_s.is_finite() || self.duration_s <= 0.0 || self.duration_s > 1e7 {
            return Err(BaselineError::InvalidDuration);
        }
        let cycles = (self.duration_s * 1e9 / self.period_ns as f64).floor() as u64;
        if cycles == 0 {
            return Err(BaselineError::InvalidDuration);
        }
        Ok(cycles)
    }

    /// The equivalent cyclictest command line (for the report and the docs).
    pub fn cyclictest_command(&self) -> String {
        let mut s = String::from("cyclictest");
        if self.lock_memory {
            s.push_str(" -m");
        }
        s.push_str(&format!(
            " -p {} -i {}",
            self.priority,
            self.period_ns / 1000
        ));
        if let Some(c) = self.core {
            s.push_str(&format!(" -a {c}"));
        }
        s.push_str(&format!(" -t 1 -D {} -q", self.duration_s.ceil() as u64));
        s
    }
}

/// The real-time settings actually obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Obtained {
    /// `mlockall` succeeded.
    pub memory_locked: bool,
    /// `/dev/cpu_dma_latency` was held at 0.
    pub dma_latency_held: bool,
    /// The core the thread was pinned to.
    pub core: Option<usize>,
    /// The SCHED_FIFO priority the thread ran at (`None`: normal scheduling).
    pub priority: Option<u8>,
}

/// The result of a baseline run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineReport {
    /// What was asked for.
    pub config: BaselineConfig,
    /// What was obtained.
    pub obtained: Obtained,
    /// Wake-up latency (`now - deadline` after each absolute sleep).
    pub latency: LatencySummary,
    /// Periods skipped because a wake-up came later than the next deadline.
    pub missed_periods: u64,
    /// Wall time of the loop, s.
    pub wall_s: f64,
    /// Settings refused, and what that means for the figures.
    pub warnings: Vec<String>,
}

impl BaselineReport {
    /// Human-readable report.
    pub fn render_text(&self) -> String {
        let mut out = format!(
            "baseline (bare clock_nanosleep loop, period {} us, {:.1} s): {}\n",
            self.config.period_ns / 1000,
            self.wall_s,
            self.latency.line_us()
        );
        out.push_str(&format!(
            "  obtained: core {}, priority {}, memory {}, dma latency {}; {} periods skipped\n",
            self.obtained
                .core
                .map_or_else(|| "free".to_owned(), |c| c.to_string()),
            self.obtained.priority.map_or_else(
                || "normal (not SCHED_FIFO)".to_owned(),
                |p| format!("FIFO {p}")
            ),
            if self.obtained.memory_locked {
                "locked"
            } else {
                "not locked"
            },
            if self.obtained.dma_latency_held {
                "held at 0"
            } else {
                "not held"
            },
            self.missed_periods
        ));
        out.push_str(&format!(
            "  compare with: {}\n",
            self.config.cyclictest_command()
        ));
        for w in &self.warnings {
            out.push_str(&format!("  warning: {w}\n"));
        }
        out
    }
}

fn refused(
    step: SetupStep,
    errno: i32,
    require: bool,
    what: &str,
    warnings: &mut Vec<String>,
) -> Result<(), BaselineError> {
    if require {
        return Err(BaselineError::SetupRefused { step, errno });
    }
    warnings.push(format!("{step} refused (errno {errno}): {what}"));
    Ok(())
}

/// Runs the baseline: process-wide set-up (memory lock, dma latency hold), then a pinned
/// SCHED_FIFO thread running [`SleepLoop`] for the configured duration. Blocks until done.
///
/// `mlockall` is process-wide and stays in force afterwards (the stack wants it anyway);
/// the dma latency hold ends when this returns.
pub fn run_baseline(cfg: &BaselineConfig) -> Result<BaselineReport, BaselineError> {
    let cycles = cfg.cycles()?;
    let mut warnings = Vec::new();
    let mut obtained = Obtained::default();

    if cfg.lock_memory {
        // SAFETY: mlockall has no memory-safety preconditions.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            obtained.memory_locked = true;
        } else {
            refused(
                SetupStep::MemoryLock,
                last_errno(),
                cfg.require,
                "page faults may add to the latency (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)",
                &mut warnings,
            )?;
        }
    }
    let _dma = if cfg.hold_dma_latency {
        match DmaLatencyGuard::hold(0) {
            Ok(g) => {
                obtained.dma_latency_held = true;
                Some(g)
            }
            Err(e) => {
                refused(
                    SetupStep::DmaLatency,
                    e.raw_os_error().unwrap_or(0),
                    cfg.require,
                    "idle CPUs may enter deep C-states; wake-ups cost tens of us more",
                    &mut warnings,
                )?;
                None
            }
        }
    } else {
        None
    };

    let mut sleep_loop = SleepLoop::new(cfg.period_ns)?;
    let core = cfg.core;
    let priority = cfg.priority;
    let require = cfg.require;
    let handle = std::thread::Builder::new()
        .name("jitter-baseline".into())
        .spawn(move || -> Result<_, BaselineError> {
            let mut warnings = Vec::new();
            let mut obtained = Obtained::default();
            if let Some(c) = core {
                // libc's CPU_SET indexes a fixed-size set: stay inside it.
                let in_set = c < libc::CPU_SETSIZE as usize;
                if in_set && core_affinity::set_for_current(core_affinity::CoreId { id: c }) {
                    obtained.core = Some(c);
                } else {
                    refused(
                        SetupStep::Affinity,
                        0,
                        require,
                        "the thread may migrate between cores",
                        &mut warnings,
                    )?;
                }
            }
            match set_fifo(priority) {
                Ok(()) => obtained.priority = Some(priority),
                Err(errno) => refused(
                    SetupStep::Priority,
                    errno,
                    require,
                    "the loop ran as a normal task: figures are not real-time figures \
                     (needs CAP_SYS_NICE or LimitRTPRIO)",
                    &mut warnings,
                )?,
            }
            let t0 = monotonic_now_ns()?;
            sleep_loop.run_cycles(cycles)?;
            let t1 = monotonic_now_ns()?;
            Ok((sleep_loop, obtained, warnings, t1.saturating_sub(t0)))
        })
        .map_err(|_| BaselineError::Thread)?;
    let (sleep_loop, thread_obtained, thread_warnings, wall_ns) =
        handle.join().map_err(|_| BaselineError::Thread)??;
    obtained.core = thread_obtained.core;
    obtained.priority = thread_obtained.priority;
    warnings.extend(thread_warnings);

    Ok(BaselineReport {
        config: cfg.clone(),
        obtained,
        latency: sleep_loop.recorder().summary(),
        missed_periods: sleep_loop.missed_periods(),
        wall_s: wall_ns as f64 / 1e9,
        warnings,
    })
}

/// SCHED_FIFO at `priority` for the calling thread; `Err(errno)` when refused.
fn set_fifo(priority: u8) -> Result<(), i32> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let value = ThreadPriorityValue::try_from(priority).map_err(|_| libc::EINVAL)?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(errno) => errno,
        _ => libc::EPERM,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_nothing_recorded_expect_zero_summary_without_nan() {
        let sut = LatencyRecorder::new(1_000_000);
        let s = sut.map(|r| r.summary());
        assert_eq!(
            s,
            Ok(LatencySummary {
                period_ns: 1_000_000,
                ..LatencySummary::default()
            })
        );
    }

    #[test]
    fn when_samples_recorded_expect_exact_extremes_and_threshold_counts() {
        let Ok(mut sut) = LatencyRecorder::new(1_000_000) else {
            panic!("histogram");
        };
        for v in [5_000, 20_000, 150_000, 600_000, 2_000_000] {
            sut.record(v);
        }
        let s = sut.summary();
        assert_eq!(s.count, 5);
        assert_eq!(s.min_ns, 5_000);
        assert_eq!(s.max_ns, 2_000_000);
        assert_eq!((s.over_100us, s.over_500us, s.over_period), (3, 2, 1));
        assert!(s.p50_ns >= 150_000 && s.p50_ns <= 150_200);
        assert!(s.p9999_ns <= s.max_ns);
    }

    #[test]
    fn when_latency_exceeds_histogram_expect_exact_max_kept() {
        let Ok(mut sut) = LatencyRecorder::new(1_000_000) else {
            panic!("histogram");
        };
        sut.record(MAX_TRACKABLE_NS * 3);
        assert_eq!(sut.summary().max_ns, MAX_TRACKABLE_NS * 3);
    }

    #[test]
    fn when_baseline_is_zero_expect_no_ratio() {
        let base = LatencySummary {
            p50_ns: 10,
            p99_ns: 0,
            ..LatencySummary::default()
        };
        let m = LatencySummary {
            p50_ns: 12,
            p99_ns: 5,
            ..LatencySummary::default()
        };
        let sut = LatencyRatio::of(&m, &base);
        assert_eq!(sut.p50, Some(1.2));
        assert_eq!(sut.p99, None);
    }

    #[test]
    fn when_config_is_invalid_expect_error() {
        let ok = BaselineConfig::default();
        assert_eq!(ok.cycles(), Ok(10_000));
        let bad = |f: fn(&mut BaselineConfig)| {
            let mut c = BaselineConfig::default();
            f(&mut c);
            c.cycles()
        };
        assert_eq!(
            bad(|c| c.period_ns = 0),
            Err(BaselineError::InvalidPeriod(0))
        );
        assert_eq!(
            bad(|c| c.priority = 0),
            Err(BaselineError::InvalidPriority(0))
        );
        assert_eq!(
            bad(|c| c.duration_s = f64::NAN),
            Err(BaselineError::InvalidDuration)
        );
        assert_eq!(
            bad(|c| c.duration_s = 1e-6),
            Err(BaselineError::InvalidDuration)
        );
    }

    #[test]
    fn when_config_from_stack_expect_controller_settings() {
        let cfg = StackConfig::default();
        let sut = BaselineConfig::from_stack(&cfg, 5.0);
        assert_eq!(sut.period_ns, cfg.run.period_ns);
        assert_eq!(sut.core, cfg.realtime.controller_core);
        assert_eq!(sut.priority, cfg.realtime.controller_priority);
        assert_eq!(
            BaselineConfig::default().cyclictest_command(),
            "cyclictest -m -p 80 -i 1000 -a 1 -t 1 -D 10 -q"
        );
    }

    #[test]
    fn when_loop_runs_expect_one_sample_per_cycle() {
        let Ok(mut sut) = SleepLoop::new(200_000) else {
            panic!("loop");
        };
        assert_eq!(sut.run_cycles(20), Ok(()));
        assert_eq!(sut.recorder().count(), 20);
    }

    #[test]
    fn when_baseline_runs_unprivileged_or_not_expect_report_or_recorded_warnings() {
        let cfg = BaselineConfig {
            period_ns: 500_000,
            duration_s: 0.02,
            core: Some(0),
            lock_memory: false,
            ..BaselineConfig::default()
        };
        let Ok(sut) = run_baseline(&cfg) else {
            panic!("baseline failed");
        };
        assert_eq!(sut.latency.count, 40);
        // Every refused setting is reported as a warning.
        let refused = usize::from(sut.obtained.priority.is_none())
            + usize::from(sut.obtained.core.is_none())
            + usize::from(!sut.obtained.dma_latency_held);
        assert_eq!(sut.warnings.len(), refused);
    }

    #[test]
    fn when_core_does_not_exist_and_required_expect_setup_refused() {
        let cfg = BaselineConfig {
            period_ns: 500_000,
            duration_s: 0.01,
            core: Some(100_000),
            lock_memory: false,
            hold_dma_latency: false,
            require: true,
            ..BaselineConfig::default()
        };
        assert_eq!(
            run_baseline(&cfg).map(|_| ()),
            Err(BaselineError::SetupRefused {
                step: SetupStep::Affinity,
                errno: 0
            })
        );
    }
}
