//! The machine's own wake-up latency: bare loops measured the way `cyclictest` does.
//!
//! `supervisor bench-jitter --baseline` runs a plain bare loop, then blocks of a bare *pair*
//! ([`run_pair`]: the controller's and the plant's loops at once, on their cores) each
//! followed by the stack, and reports the stack's miss rate and wake-up latency against
//! them: the baselines are what the kernel and the hardware give any program, the ratios
//! are what the stack adds. A pair marks the periods in which either loop woke later than
//! the stack's deadline or skipped ([`OverDeadline`]).
//!
//! Two wake-up methods ([`BaselineConfig::spin_before_wake_ns`]):
//! - plain (`0`): `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, planned)`, as
//!   `cyclictest -m -p P -i PERIOD_US -a CORE -t 1` (rt-tests' `timerthread` in
//!   clock_nanosleep mode);
//! - sleep-then-spin (`> 0`): sleep until `spin` before the planned time, then spin on the
//!   clock until it, the controller's own method (`realtime.spin_before_wake_us`,
//!   [`delta_rt::clock::sleep_then_spin_until_ns`], the very function the controller calls).
//!
//! Set-up as cyclictest's:
//! - memory locked (`mlockall(MCL_CURRENT | MCL_FUTURE)`, `-m`);
//! - `/dev/cpu_dma_latency` opened and held at 0 for the whole run (cyclictest's default);
//! - one thread pinned to `CORE` (`-a`) under SCHED_FIFO priority `P` (`-p`).
//!
//! The wake-up latency is defined exactly as in the controller (`controller/src/realtime.rs`):
//! `planned = start + k period`; after the sleep(-then-spin) `t_wake = clock_gettime(
//! CLOCK_MONOTONIC)`; a wake-up one or more whole periods late skips the periods already
//! past (counted in `missed_periods`, the controller's skipped cycles) and is measured from
//! the last planned time that has passed; latency `t_wake - planned`. So a bare loop's
//! `latency` and the stack's `wake_latency` are the same figure. cyclictest measures a late
//! wake-up from the time it slept for instead (`now - next`, then skips): that figure is
//! kept too, as `latency_cyclictest`, to compare with cyclictest itself; the two differ only
//! when a wake-up is more than a period late.
//!
//! Latencies go into preallocated [`StageHist`]s (1 ns .. 10 s, 3 significant digits, the
//! stack's own timing histogram) and are reported as [`StageStats`] (us), the type of every
//! stage of the stack. Nothing in the loop allocates, formats or logs
//! (`supervisor/tests/jitter_baseline_no_alloc.rs` proves it with a counting allocator).
//!
//! Where a real-time setting is refused (no root, no capability, no device), the run goes on
//! without it and says so in [`BaselineReport::warnings`]; with `require` it stops with
//! [`BaselineError::SetupRefused`] instead.

use std::io::Write as _;

use delta_core::config::StackConfig;
use delta_rt::clock::{SleepOutcome, monotonic_ns, sleep_then_spin_until_ns};
use delta_rt::timing::{StageHist, StageStats};
use serde::{Deserialize, Serialize};
use thiserror::Error;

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
    /// The spin before the wake-up is not shorter than the period.
    #[error("spin before the wake-up must be shorter than the period, got {0} ns")]
    InvalidSpin(u64),
    /// The duration is not a positive finite number of seconds, or is shorter than a period.
    #[error("duration must be finite, positive and at least one period")]
    InvalidDuration,
    /// The priority is outside 1-99.
    #[error("SCHED_FIFO priority must be 1-99, got {0}")]
    InvalidPriority(u8),
    /// The histogram could not be created.
    #[error("cannot create the latency histogram")]
    Histogram,
    /// A stop was requested (SIGINT/SIGTERM) during the measurement.
    #[error("stopped on request before the measurement was complete")]
    Stopped,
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

/// Ratios of one distribution to a baseline (`measured / baseline`); `None` where the
/// baseline is 0 (no ratio, rather than infinity or NaN).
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
    pub fn of(measured: &StageStats, baseline: &StageStats) -> Self {
        let r = |a: f64, b: f64| (b > 0.0 && a.is_finite()).then(|| a / b);
        Self {
            p50: r(measured.p50_us, baseline.p50_us),
            p99: r(measured.p99_us, baseline.p99_us),
            p999: r(measured.p999_us, baseline.p999_us),
            max: r(measured.max_us, baseline.max_us),
        }
    }

    /// One line: `p50 x  p99 x  p99.9 x (target <= 1.2)  max x` (`n/a`: no ratio).
    pub fn line(&self) -> String {
        let f = |v: Option<f64>| v.map_or("n/a".to_string(), |x| format!("{x:.2}"));
        format!(
            "p50 {}  p99 {}  p99.9 {} (target <= 1.2)  max {}",
            f(self.p50),
            f(self.p99),
            f(self.p999),
            f(self.max)
        )
    }
}

fn last_errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// A bare loop: absolute-time wake-ups at a fixed period (plain sleep, or sleep-then-spin
/// as the controller), wake-up latency recorded as the controller defines it.
#[derive(Debug, Clone)]
pub struct SleepLoop {
    period_ns: u64,
    spin_ns: u64,
    latency: StageHist,
    latency_cyclictest: StageHist,
    missed_periods: u64,
}

impl SleepLoop {
    /// A loop at `period_ns` (1 ns .. 1 s) that sleeps until `spin_before_wake_ns` before each
    /// wake-up time and spins from there (0: plain sleep; must be shorter than the period),
    /// with its histograms preallocated.
    pub fn new(period_ns: u64, spin_before_wake_ns: u64) -> Result<Self, BaselineError> {
        if period_ns == 0 || period_ns > 1_000_000_000 {
            return Err(BaselineError::InvalidPeriod(period_ns));
        }
        if spin_before_wake_ns >= period_ns {
            return Err(BaselineError::InvalidSpin(spin_before_wake_ns));
        }
        Ok(Self {
            period_ns,
            spin_ns: spin_before_wake_ns,
            latency: StageHist::new(period_ns),
            latency_cyclictest: StageHist::new(period_ns),
            missed_periods: 0,
        })
    }

    /// Runs `cycles` periods on the calling thread (each woken, or skipped by a wake-up a
    /// period late or more). Allocation-free; the first wake-up is one period after the
    /// call, like cyclictest's. Stops with [`BaselineError::Stopped`]
    /// when SIGINT/SIGTERM is received ([`delta_rt::signal`]).
    pub fn run_cycles(&mut self, cycles: u64) -> Result<(), BaselineError> {
        self.run_from(monotonic_ns().saturating_add(self.period_ns), cycles, None)
    }

    /// Runs `cycles` periods planned from `first_wake_ns` on the calling thread; with `over`,
    /// marks each period skipped or woken later than its deadline (period `k` planned at
    /// `first_wake_ns + k period`). Allocation-free, as [`Self::run_cycles`].
    pub fn run_from(
        &mut self,
        first_wake_ns: u64,
        cycles: u64,
        over: Option<&OverDeadline>,
    ) -> Result<(), BaselineError> {
        let period = self.period_ns;
        let mut planned = first_wake_ns;
        let mut k = 0u64;
        while k < cycles {
            if sleep_then_spin_until_ns(planned, self.spin_ns) == SleepOutcome::StopRequested {
                return Err(BaselineError::Stopped);
            }
            let t_wake = monotonic_ns();
            self.latency_cyclictest
                .record_ns(t_wake.saturating_sub(planned));
            // As the controller: a wake-up a whole period late or more skips the periods
            // already past and runs the last one that has begun.
            if t_wake >= planned.saturating_add(period) {
                // Not past the run's last period (as the controller stops at its last cycle).
                let behind = ((t_wake - planned) / period).min(cycles - k);
                self.missed_periods += behind;
                if let Some(o) = over {
                    (k..k + behind).for_each(|i| o.mark(i));
                }
                planned = planned.saturating_add(behind.saturating_mul(period));
                k += behind;
                if k >= cycles {
                    break;
                }
            }
            let latency_ns = t_wake.saturating_sub(planned);
            self.latency.record_ns(latency_ns);
            if let Some(o) = over
                && latency_ns > o.deadline_ns()
            {
                o.mark(k);
            }
            planned = planned.saturating_add(period);
            k += 1;
        }
        Ok(())
    }

    /// Wake-up latencies recorded so far, as the controller defines them.
    pub fn latency(&self) -> &StageHist {
        &self.latency
    }

    /// Wake-up latencies recorded so far, as cyclictest defines them (a late wake-up from
    /// the time slept for, however late).
    pub fn latency_cyclictest(&self) -> &StageHist {
        &self.latency_cyclictest
    }

    /// Periods skipped because a wake-up came a whole period late or more.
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
    /// Wake-up method: sleep until this long before each wake-up time, then spin on the
    /// clock, ns (0: a plain absolute sleep, as cyclictest; the stack's controller uses
    /// `realtime.spin_before_wake_us`). Shorter than the period.
    #[serde(default)]
    pub spin_before_wake_ns: u64,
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
            spin_before_wake_ns: 0,
        }
    }
}

impl BaselineConfig {
    /// The baseline of the stack's controller: its period, core, priority, settings and
    /// wake-up method (`realtime.spin_before_wake_us`).
    pub fn from_stack(cfg: &StackConfig, duration_s: f64) -> Self {
        Self {
            period_ns: cfg.run.period_ns,
            duration_s,
            core: cfg.realtime.controller_core,
            priority: cfg.realtime.controller_priority,
            lock_memory: cfg.realtime.lock_memory,
            hold_dma_latency: cfg.realtime.hold_dma_latency,
            require: cfg.realtime.require,
            spin_before_wake_ns: cfg.realtime.spin_before_wake_us.saturating_mul(1000),
        }
    }

    /// The same loop with a plain absolute sleep (cyclictest's method).
    pub fn plain(&self) -> Self {
        Self {
            spin_before_wake_ns: 0,
            ..self.clone()
        }
    }

    /// The wake-up method, for reports: `plain sleep` or `sleep-then-spin N us`.
    pub fn method(&self) -> String {
        if self.spin_before_wake_ns == 0 {
            "plain sleep".into()
        } else {
            format!(
                "sleep-then-spin {} us",
                self.spin_before_wake_ns as f64 / 1000.0
            )
        }
    }

    /// Checks the values; returns the number of cycles to run.
    pub fn cycles(&self) -> Result<u64, BaselineError> {
        if self.period_ns == 0 || self.period_ns > 1_000_000_000 {
            return Err(BaselineError::InvalidPeriod(self.period_ns));
        }
        if self.spin_before_wake_ns >= self.period_ns {
            return Err(BaselineError::InvalidSpin(self.spin_before_wake_ns));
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

    /// The equivalent cyclictest command line (for the report and the docs; cyclictest has
    /// no sleep-then-spin, so it is the equivalent of the plain loop).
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
    /// Wake-up latency as the controller defines it (the stack's `wake_latency`, see the
    /// module docs), us.
    pub latency: StageStats,
    /// Wake-up latency as cyclictest defines it (a wake-up more than a period late counts
    /// from the time slept for), us; equal to `latency` when no wake-up was that late.
    pub latency_cyclictest: StageStats,
    /// Periods skipped because a wake-up came a whole period late or more.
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
            "baseline (bare loop, {}, period {} us, {:.1} s): {}\n",
            self.config.method(),
            self.config.period_ns / 1000,
            self.wall_s,
            self.latency.line()
        );
        if self.latency_cyclictest != self.latency {
            out.push_str(&format!(
                "  as cyclictest counts late wake-ups: {}\n",
                self.latency_cyclictest.line()
            ));
        }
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
        if self.config.spin_before_wake_ns == 0 {
            out.push_str(&format!(
                "  compare with: {}\n",
                self.config.cyclictest_command()
            ));
        }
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

/// Periods in which a bare loop of a pair woke later than the deadline or skipped the period:
/// one bit per period, shared by the pair's threads (preallocated; set with a relaxed
/// `fetch_or`, never allocates), so a period both loops lost counts once, as the stack's
/// cycle would.
#[derive(Debug)]
pub struct OverDeadline {
    bits: Vec<std::sync::atomic::AtomicU64>,
    periods: u64,
    deadline_ns: u64,
}

impl OverDeadline {
    /// A map of `periods` periods, all on time; a wake-up later than `deadline_ns` after its
    /// planned time is over.
    pub fn new(periods: u64, deadline_ns: u64) -> Self {
        let words = periods.div_ceil(64) as usize;
        Self {
            bits: (0..words)
                .map(|_| std::sync::atomic::AtomicU64::new(0))
                .collect(),
            periods,
            deadline_ns,
        }
    }

    /// The deadline, ns.
    pub fn deadline_ns(&self) -> u64 {
        self.deadline_ns
    }

    /// Marks period `k` over (periods past the map are ignored).
    pub fn mark(&self, k: u64) {
        if k < self.periods {
            self.bits[(k / 64) as usize]
                .fetch_or(1 << (k % 64), std::sync::atomic::Ordering::Relaxed);
        }
    }

    /// Periods marked over.
    pub fn count(&self) -> u64 {
        self.bits
            .iter()
            .map(|w| u64::from(w.load(std::sync::atomic::Ordering::Relaxed).count_ones()))
            .sum()
    }
}

/// The process-wide set-up of a measurement: memory lock and the dma latency hold (returned:
/// the hold ends when it is dropped).
fn process_setup(
    cfg: &BaselineConfig,
    obtained: &mut Obtained,
    warnings: &mut Vec<String>,
) -> Result<Option<DmaLatencyGuard>, BaselineError> {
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
                warnings,
            )?;
        }
    }
    if !cfg.hold_dma_latency {
        return Ok(None);
    }
    match DmaLatencyGuard::hold(0) {
        Ok(g) => {
            obtained.dma_latency_held = true;
            Ok(Some(g))
        }
        Err(e) => {
            refused(
                SetupStep::DmaLatency,
                e.raw_os_error().unwrap_or(0),
                cfg.require,
                "idle CPUs may enter deep C-states; wake-ups cost tens of us more",
                warnings,
            )?;
            Ok(None)
        }
    }
}

/// What a loop thread returns: the loop, what it obtained, its warnings, its wall time (ns).
type LoopResult = Result<(SleepLoop, Obtained, Vec<String>, u64), BaselineError>;

/// Starts a pinned SCHED_FIFO thread that runs `cycles` wake-ups of a [`SleepLoop`] from
/// `first_wake_ns` (`None`: one period after its set-up), marking `over` when given.
fn spawn_loop(
    cfg: &BaselineConfig,
    cycles: u64,
    first_wake_ns: Option<u64>,
    over: Option<std::sync::Arc<OverDeadline>>,
) -> Result<std::thread::JoinHandle<LoopResult>, BaselineError> {
    let mut sleep_loop = SleepLoop::new(cfg.period_ns, cfg.spin_before_wake_ns)?;
    let (core, priority, require) = (cfg.core, cfg.priority, cfg.require);
    std::thread::Builder::new()
        .name("jitter-baseline".into())
        .spawn(move || -> LoopResult {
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
            let t0 = monotonic_ns();
            let first = first_wake_ns.unwrap_or_else(|| t0.saturating_add(sleep_loop.period_ns));
            sleep_loop.run_from(first, cycles, over.as_deref())?;
            let t1 = monotonic_ns();
            Ok((sleep_loop, obtained, warnings, t1.saturating_sub(t0)))
        })
        .map_err(|_| BaselineError::Thread)
}

/// The report of a finished loop thread.
fn report_of(
    cfg: &BaselineConfig,
    mut obtained: Obtained,
    mut warnings: Vec<String>,
    handle: std::thread::JoinHandle<LoopResult>,
) -> Result<BaselineReport, BaselineError> {
    let (sleep_loop, thread_obtained, thread_warnings, wall_ns) =
        handle.join().map_err(|_| BaselineError::Thread)??;
    obtained.core = thread_obtained.core;
    obtained.priority = thread_obtained.priority;
    warnings.extend(thread_warnings);
    Ok(BaselineReport {
        config: cfg.clone(),
        obtained,
        latency: sleep_loop
            .latency()
            .stats()
            .ok_or(BaselineError::Histogram)?,
        latency_cyclictest: sleep_loop
            .latency_cyclictest()
            .stats()
            .ok_or(BaselineError::Histogram)?,
        missed_periods: sleep_loop.missed_periods(),
        wall_s: wall_ns as f64 / 1e9,
        warnings,
    })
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
    let _dma = process_setup(cfg, &mut obtained, &mut warnings)?;
    let handle = spawn_loop(cfg, cycles, None, None)?;
    report_of(cfg, obtained, warnings, handle)
}

/// The two bare loops of a pair, run at once on the stack's two real-time cores, and the
/// periods in which either was over the deadline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairReport {
    /// The loop at the controller's core, priority and wake-up method.
    pub controller: BaselineReport,
    /// The loop at the plant's core, priority and wake-up method.
    pub plant: BaselineReport,
    /// Periods run (both loops share their planned times).
    pub periods: u64,
    /// Periods in which either loop woke later than `deadline_us` after the planned time or
    /// skipped the period: what the machine alone would make the stack lose.
    pub over_deadline: u64,
    /// The deadline, us (the stack's `safety.deadline_us`).
    pub deadline_us: f64,
}

/// Runs two bare loops at once, `controller` and `plant` (the same period and duration), on
/// the same planned times from 20 ms after the call, and counts the periods either was over
/// `deadline_ns` in ([`PairReport::over_deadline`]). The process-wide set-up is
/// `controller`'s.
pub fn run_pair(
    controller: &BaselineConfig,
    plant: &BaselineConfig,
    deadline_ns: u64,
) -> Result<PairReport, BaselineError> {
    let cycles = controller.cycles()?;
    if plant.period_ns != controller.period_ns || plant.cycles()? != cycles {
        return Err(BaselineError::InvalidDuration);
    }
    let mut warnings = Vec::new();
    let mut obtained = Obtained::default();
    let _dma = process_setup(controller, &mut obtained, &mut warnings)?;
    let over = std::sync::Arc::new(OverDeadline::new(cycles, deadline_ns));
    // Both threads are set up (pinned, FIFO) well before the first shared wake-up.
    let first = monotonic_ns().saturating_add(20_000_000);
    let hc = spawn_loop(
        controller,
        cycles,
        Some(first),
        Some(std::sync::Arc::clone(&over)),
    )?;
    let hp = spawn_loop(
        plant,
        cycles,
        Some(first),
        Some(std::sync::Arc::clone(&over)),
    )?;
    let controller_report = report_of(controller, obtained, warnings.clone(), hc)?;
    let plant_report = report_of(plant, obtained, warnings, hp)?;
    Ok(PairReport {
        controller: controller_report,
        plant: plant_report,
        periods: cycles,
        over_deadline: over.count(),
        deadline_us: deadline_ns as f64 / 1000.0,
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

    fn stats(p50_us: f64, p99_us: f64) -> StageStats {
        StageStats {
            min_us: 0.0,
            p50_us,
            p99_us,
            p999_us: p99_us,
            p9999_us: p99_us,
            max_us: p99_us,
            samples: 1,
            over_100us: 0,
            over_500us: 0,
            over_period: 0,
        }
    }

    #[test]
    fn when_baseline_is_zero_expect_no_ratio() {
        let sut = LatencyRatio::of(&stats(12.0, 5.0), &stats(10.0, 0.0));
        assert_eq!(sut.p50, Some(1.2));
        assert_eq!(sut.p99, None);
        assert_eq!(sut.max, None);
        assert!(sut.line().contains("p99 n/a"), "{}", sut.line());
    }

    #[test]
    fn when_spin_is_not_shorter_than_period_expect_invalid_spin() {
        assert_eq!(
            SleepLoop::new(100_000, 100_000).map(|_| ()),
            Err(BaselineError::InvalidSpin(100_000))
        );
        let c = BaselineConfig {
            spin_before_wake_ns: 2_000_000,
            ..BaselineConfig::default()
        };
        assert_eq!(c.cycles(), Err(BaselineError::InvalidSpin(2_000_000)));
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
            sut.spin_before_wake_ns,
            cfg.realtime.spin_before_wake_us * 1000
        );
        assert_eq!(sut.plain().spin_before_wake_ns, 0);
        assert_eq!(sut.plain().period_ns, sut.period_ns);
        assert_eq!(
            BaselineConfig::default().cyclictest_command(),
            "cyclictest -m -p 80 -i 1000 -a 1 -t 1 -D 10 -q"
        );
    }

    #[test]
    fn when_loop_runs_expect_every_period_woken_or_skipped() {
        for spin_ns in [0, 50_000] {
            let Ok(mut sut) = SleepLoop::new(200_000, spin_ns) else {
                panic!("loop");
            };
            assert_eq!(sut.run_cycles(20), Ok(()));
            // One sample per wake-up; a wake-up a period late or more skips the periods past.
            assert_eq!(sut.latency().len() + sut.missed_periods(), 20);
            // cyclictest's figure has every wake-up, one past the run's last period too.
            let (cyc, ctl) = (sut.latency_cyclictest().len(), sut.latency().len());
            assert!(ctl <= cyc && cyc <= ctl + 1, "{cyc} against {ctl}");
            if sut.missed_periods() == 0 {
                assert_eq!(cyc, ctl);
            }
        }
    }

    #[test]
    fn when_wake_ups_come_periods_late_expect_the_run_to_end_at_its_last_period() {
        // 1 us periods: every wake-up is periods late, so skips reach the run's end.
        let Ok(mut sut) = SleepLoop::new(1_000, 0) else {
            panic!("loop");
        };
        let over = OverDeadline::new(500, 0);
        let first = monotonic_ns() + 1_000;
        assert_eq!(sut.run_from(first, 500, Some(&over)), Ok(()));
        assert!(sut.missed_periods() > 0, "1 us periods skip");
        assert_eq!(sut.latency().len() + sut.missed_periods(), 500);
        assert_eq!(over.count(), 500, "every period woken late or skipped");
    }

    #[test]
    fn when_over_deadline_marks_repeat_expect_each_period_counted_once() {
        let sut = OverDeadline::new(130, 500_000);
        for k in [0, 0, 63, 64, 64, 129, 130, 1000] {
            sut.mark(k);
        }
        // 130 and 1000 are past the map.
        assert_eq!(sut.count(), 4);
        assert_eq!(sut.deadline_ns(), 500_000);
    }

    #[test]
    fn when_loop_runs_expect_controller_latency_within_a_period_and_cyclictest_not_below() {
        let Ok(mut sut) = SleepLoop::new(100_000, 20_000) else {
            panic!("loop");
        };
        assert_eq!(sut.run_cycles(50), Ok(()));
        let (Some(c), Some(ct)) = (sut.latency().stats(), sut.latency_cyclictest().stats()) else {
            panic!("no stats");
        };
        // The controller's definition never reaches a period; cyclictest's is never smaller.
        assert_eq!(c.over_period, 0);
        assert!(ct.max_us >= c.max_us, "{c:?} {ct:?}");
        println!(
            "sleep-then-spin 20 us, 100 us period: {} ({} periods skipped)",
            c.line(),
            sut.missed_periods()
        );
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
        // 40 periods, each woken or skipped (a loaded machine skips some).
        assert_eq!(sut.latency.samples + sut.missed_periods, 40);
        // cyclictest's records every wake-up; the controller's only those that run a
        // period: a wake-up past the run's last period (a stall at the end) is in the first
        // only (seen in CI: 37 against 36).
        let (cyc, ctl) = (sut.latency_cyclictest.samples, sut.latency.samples);
        assert!(ctl <= cyc && cyc <= ctl + 1, "{cyc} against {ctl}");
        if sut.missed_periods == 0 {
            assert_eq!(cyc, ctl);
        }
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
