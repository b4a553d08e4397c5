//! `supervisor doctor`: is this PC ready for real time, and what to fix if not.
//!
//! Every check reads the real kernel interfaces (`/sys`, `/proc`, `getrlimit`, the
//! capability set of this process) and grades what it finds as pass / warn / fail, with the
//! reason and the fix. The kernel's preemption model is judged by one function,
//! `delta_rt::machine::classify_preemption` (re-exported here), which the recorder's metadata
//! (`preempt_rt`) uses too, so the log and doctor never disagree about it.
//!
//! Each check is split into a *gather* step (file reads, system calls) and a pure *evaluate*
//! step working on the text it read; the parsers and evaluators are unit-tested on sample
//! strings. A file that cannot be read is a finding of its own ("cannot read ..."), never a
//! panic.
//!
//! Grading: `fail` means the stack will not get the real-time behaviour it is configured
//! for (e.g. SCHED_FIFO refused, `mlockall` refused, controller core off-line);
//! `warn` means it runs, but with more jitter than the machine could give (e.g. no isolated
//! core, THP always on, no cpufreq control). `docs/LAB_PC.md` explains each fix.

use std::fmt::Write as _;

use crate::cli::ArgsDoctor;
use crate::outcome::{CommandError, CommandResult, Outcome};
use delta_core::config::{RealtimeConfig, StackConfig};
use delta_rt::machine::kernel_log;
pub use delta_rt::machine::{
    Preemption, classify_preemption, cmdline_param, parse_dynamic_preempt_log,
    parse_selected_choice,
};
use serde::{Deserialize, Serialize};

/// The grade of one check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Status {
    /// Ready for real time in this respect.
    Pass,
    /// Works, with more latency or less certainty than the machine could give.
    Warn,
    /// The configured real-time behaviour cannot be obtained.
    Fail,
}

impl Status {
    /// Upper-case label for the text report.
    pub fn label(self) -> &'static str {
        match self {
            Self::Pass => "PASS",
            Self::Warn => "WARN",
            Self::Fail => "FAIL",
        }
    }
}

/// One finding of the doctor.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Check {
    /// Stable identifier (kebab-case), e.g. `rt-throttle`.
    pub id: String,
    /// The grade.
    pub status: Status,
    /// What was read, and from where.
    pub found: String,
    /// Why this grade.
    pub reason: String,
    /// What to do about it (`None` when the check passes and nothing is to be done).
    pub fix: Option<String>,
}

impl Check {
    fn new(id: &str, status: Status, found: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            id: id.to_owned(),
            status,
            found: found.into(),
            reason: reason.into(),
            fix: None,
        }
    }

    fn with_fix(mut self, fix: impl Into<String>) -> Self {
        self.fix = Some(fix.into());
        self
    }
}

/// Counts of each grade.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Summary {
    /// Checks that passed.
    pub pass: usize,
    /// Checks that warned.
    pub warn: usize,
    /// Checks that failed.
    pub fail: usize,
}

impl Summary {
    /// Counts the grades of `checks`.
    pub fn of(checks: &[Check]) -> Self {
        let mut s = Self::default();
        for c in checks {
            match c.status {
                Status::Pass => s.pass += 1,
                Status::Warn => s.warn += 1,
                Status::Fail => s.fail += 1,
            }
        }
        s
    }
}

/// What the checks compare the machine against (from `[realtime]` of the configuration).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Targets {
    /// Core the controller is pinned to.
    pub controller_core: Option<usize>,
    /// The highest SCHED_FIFO priority of the stack (the supervisor's gate by default).
    pub highest_priority: u8,
    /// Whether the processes call `mlockall`.
    pub lock_memory: bool,
}

impl Targets {
    /// The targets of a `[realtime]` section.
    pub fn from_realtime(rt: &RealtimeConfig) -> Self {
        Self {
            controller_core: rt.controller_core,
            highest_priority: rt
                .controller_priority
                .max(rt.supervisor_priority)
                .max(rt.plant_priority),
            lock_memory: rt.lock_memory,
        }
    }
}

/// Runs the checks for the configured targets, prints them, and returns the exit code:
/// 0 when nothing failed (and, with `--strict`, nothing warned), 1 otherwise.
pub fn run(args: &ArgsDoctor, cfg: &StackConfig) -> CommandResult {
    let loaded;
    let cfg = match &args.config {
        Some(path) => {
            loaded = StackConfig::from_file(path).map_err(CommandError::bad_input)?;
            &loaded
        }
        None => cfg,
    };
    let mut targets = Targets::from_realtime(&cfg.realtime);
    if args.controller_core.is_some() {
        targets.controller_core = args.controller_core;
    }
    let mut found = checks_for(&targets);
    if let Some(interface) = &args.ethercat {
        check_ethercat_interface(interface).map_err(CommandError::bad_input)?;
        found.extend(ethercat_checks(interface));
    }
    let summary = Summary::of(&found);
    let ready = summary.fail == 0 && (!args.strict || summary.warn == 0);
    if args.json {
        let doc = serde_json::json!({
            "ready": ready,
            "summary": summary,
            "controller_core": targets.controller_core,
            "highest_priority": targets.highest_priority,
            "checks": found,
        });
        println!(
            "{}",
            serde_json::to_string_pretty(&doc).map_err(CommandError::failed)?
        );
    } else {
        print!("{}", render_text(&found, &targets, ready));
    }
    Ok(Outcome::success_if(ready))
}

/// The text report: one line per check, then its reason and fix indented below.
pub fn render_text(checks: &[Check], targets: &Targets, ready: bool) -> String {
    let mut out = String::new();
    let core = targets
        .controller_core
        .map_or_else(|| "none".to_owned(), |c| c.to_string());
    let _ = writeln!(
        out,
        "delta-rt doctor: controller core {core}, highest SCHED_FIFO priority {}",
        targets.highest_priority
    );
    for c in checks {
        let _ = writeln!(out, "{}  {:<22} {}", c.status.label(), c.id, c.found);
        let _ = writeln!(out, "      {:<22} {}", "", c.reason);
        if let Some(fix) = &c.fix {
            let _ = writeln!(out, "      {:<22} fix: {fix}", "");
        }
    }
    let s = Summary::of(checks);
    let _ = writeln!(
        out,
        "{} pass, {} warn, {} fail: {}",
        s.pass,
        s.warn,
        s.fail,
        if ready {
            "ready for real time (see the warnings for less jitter)"
        } else {
            "NOT ready for real time, fix the failures above (docs/LAB_PC.md)"
        }
    );
    out
}

/// All checks for a controller pinned to `controller_core`, with the default priority and
/// memory locking of [`RealtimeConfig`].
pub fn checks(controller_core: Option<usize>) -> Vec<Check> {
    let rt = RealtimeConfig::default();
    let mut targets = Targets::from_realtime(&rt);
    targets.controller_core = controller_core;
    checks_for(&targets)
}

/// All checks against explicit targets.
pub fn checks_for(targets: &Targets) -> Vec<Check> {
    let online = read("/sys/devices/system/cpu/online");
    let isolated = read("/sys/devices/system/cpu/isolated");
    let cmdline = read("/proc/cmdline");
    let core = targets.controller_core;
    let cap_eff = read("/proc/self/status")
        .ok()
        .and_then(|s| parse_cap_eff(&s));
    vec![
        eval_kernel(
            read("/sys/kernel/realtime").ok().as_deref(),
            read("/proc/sys/kernel/version").ok().as_deref(),
            read("/sys/kernel/debug/sched/preempt").ok().as_deref(),
            kernel_log().as_deref().and_then(parse_dynamic_preempt_log),
            cmdline.as_deref().ok(),
        ),
        eval_controller_core(core, online.as_deref().ok()),
        eval_isolated(core, isolated.as_deref().ok(), cmdline.as_deref().ok()),
        eval_nohz_full(
            core,
            read("/sys/devices/system/cpu/nohz_full").ok().as_deref(),
            cmdline.as_deref().ok(),
        ),
        eval_rt_throttle(
            read("/proc/sys/kernel/sched_rt_runtime_us").ok().as_deref(),
            read("/proc/sys/kernel/sched_rt_period_us").ok().as_deref(),
        ),
        eval_rtprio(
            targets.highest_priority,
            getrlimit(libc::RLIMIT_RTPRIO),
            cap_eff,
        ),
        eval_memlock(
            targets.lock_memory,
            getrlimit(libc::RLIMIT_MEMLOCK),
            cap_eff,
        ),
        eval_governor(core, &gather_governors(online.as_deref().ok())),
        eval_smt(
            core,
            core.and_then(|c| {
                read(&format!(
                    "/sys/devices/system/cpu/cpu{c}/topology/thread_siblings_list"
                ))
                .ok()
            })
            .as_deref(),
            isolated.as_deref().ok(),
        ),
        eval_irq_affinity(
            core,
            &gather_irqs(),
            read("/proc/irq/default_smp_affinity").ok().as_deref(),
            irqbalance_running(),
        ),
        eval_dma_latency(open_dma_latency()),
        eval_thp(
            read("/sys/kernel/mm/transparent_hugepage/enabled")
                .ok()
                .as_deref(),
        ),
        eval_clocksource(
            read("/sys/devices/system/clocksource/clocksource0/current_clocksource")
                .ok()
                .as_deref(),
            read("/sys/devices/system/clocksource/clocksource0/available_clocksource")
                .ok()
                .as_deref(),
        ),
    ]
}

// ---------------------------------------------------------------------------------------
// Gathering (I/O)
// ---------------------------------------------------------------------------------------

fn read(path: &str) -> Result<String, std::io::ErrorKind> {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_owned())
        .map_err(|e| e.kind())
}

/// A resource limit as `(soft, hard)`; `None` for infinity. `Err` if `getrlimit` failed.
type Rlimit = Result<(Option<u64>, Option<u64>), i32>;

fn getrlimit(resource: libc::__rlimit_resource_t) -> Rlimit {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `lim` is a valid, writable rlimit; getrlimit only writes into it.
    let rc = unsafe { libc::getrlimit(resource, &mut lim) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error().raw_os_error().unwrap_or(0));
    }
    let conv = |v: libc::rlim_t| (v != libc::RLIM_INFINITY).then_some(v);
    Ok((conv(lim.rlim_cur), conv(lim.rlim_max)))
}

/// `(cpu, governor)` for every online CPU that has a cpufreq directory.
fn gather_governors(online: Option<&str>) -> Vec<(usize, String)> {
    let cpus = online
        .and_then(|s| parse_cpu_list(s).ok())
        .unwrap_or_default();
    cpus.into_iter()
        .filter_map(|c| {
            read(&format!(
                "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
            .ok()
            .map(|g| (c, g))
        })
        .collect()
}

/// One interrupt's routing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IrqRoute {
    /// IRQ number (`/proc/irq/<n>`).
    pub irq: u32,
    /// CPUs it may be delivered to (`smp_affinity_list`).
    pub affinity: Vec<usize>,
    /// CPUs it is actually delivered to (`effective_affinity_list`), where the kernel says.
    pub effective: Option<Vec<usize>>,
}

/// `Err` with the reason when `/proc/irq` cannot be listed.
fn gather_irqs() -> Result<Vec<IrqRoute>, String> {
    let dir = std::fs::read_dir("/proc/irq").map_err(|e| format!("cannot list /proc/irq: {e}"))?;
    let mut out = Vec::new();
    for entry in dir.flatten() {
        let Some(irq) = entry
            .file_name()
            .to_str()
            .and_then(|n| n.parse::<u32>().ok())
        else {
            continue;
        };
        let base = entry.path();
        let list = |name: &str| {
            std::fs::read_to_string(base.join(name))
                .ok()
                .and_then(|s| parse_cpu_list(&s).ok())
        };
        let Some(affinity) = list("smp_affinity_list") else {
            continue;
        };
        out.push(IrqRoute {
            irq,
            affinity,
            effective: list("effective_affinity_list"),
        });
    }
    out.sort_by_key(|r| r.irq);
    Ok(out)
}

fn irqbalance_running() -> bool {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return false;
    };
    dir.flatten()
        .filter(|e| {
            e.file_name()
                .to_str()
                .is_some_and(|n| n.bytes().all(|b| b.is_ascii_digit()))
        })
        .any(|e| {
            std::fs::read_to_string(e.path().join("comm")).is_ok_and(|c| c.trim() == "irqbalance")
        })
}

/// Outcome of opening `/dev/cpu_dma_latency` for writing (nothing is written).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DmaAccess {
    /// Opened for writing.
    Writable,
    /// The device does not exist.
    Missing,
    /// Permission denied.
    Denied,
    /// Another error (errno).
    Other(i32),
}

fn open_dma_latency() -> DmaAccess {
    match std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
    {
        Ok(_) => DmaAccess::Writable,
        Err(e) => match e.kind() {
            std::io::ErrorKind::NotFound => DmaAccess::Missing,
            std::io::ErrorKind::PermissionDenied => DmaAccess::Denied,
            _ => DmaAccess::Other(e.raw_os_error().unwrap_or(0)),
        },
    }
}

// ---------------------------------------------------------------------------------------
// Parsers (pure)
// ---------------------------------------------------------------------------------------

/// A CPU list that could not be parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("malformed CPU list")]
pub struct CpuListError;

/// Parses a kernel CPU list (`0-3,5,8-15:2`); empty text and `(null)` give an empty list.
/// The result is sorted and free of duplicates.
pub fn parse_cpu_list(text: &str) -> Result<Vec<usize>, CpuListError> {
    const MAX_CPUS: usize = 1 << 16;
    let text = text.trim();
    let mut out = Vec::new();
    if text.is_empty() || text == "(null)" {
        return Ok(out);
    }
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (range, stride) = match part.split_once(':') {
            Some((r, s)) => (r, s.trim().parse::<usize>().map_err(|_| CpuListError)?),
            None => (part, 1),
        };
        let (lo, hi) = match range.split_once('-') {
            Some((a, b)) => (parse_usize(a)?, parse_usize(b)?),
            None => {
                let v = parse_usize(range)?;
                (v, v)
            }
        };
        if lo > hi || hi >= MAX_CPUS || stride == 0 {
            return Err(CpuListError);
        }
        out.extend((lo..=hi).step_by(stride));
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

fn parse_usize(s: &str) -> Result<usize, CpuListError> {
    s.trim().parse::<usize>().map_err(|_| CpuListError)
}

/// Formats a sorted CPU list compactly (`[0,1,2,5]` -> `0-2,5`).
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut out = String::new();
    let mut i = 0;
    while i < cpus.len() {
        let start = cpus[i];
        let mut end = start;
        while i + 1 < cpus.len() && cpus[i + 1] == end + 1 {
            i += 1;
            end = cpus[i];
        }
        if !out.is_empty() {
            out.push(',');
        }
        if start == end {
            let _ = write!(out, "{start}");
        } else {
            let _ = write!(out, "{start}-{end}");
        }
        i += 1;
    }
    out
}

/// Parses a hexadecimal CPU mask (`/proc/irq/default_smp_affinity`, e.g. `3` or
/// `ffffffff,00000001`, most significant group first) into a CPU list.
pub fn parse_hex_cpumask(text: &str) -> Result<Vec<usize>, CpuListError> {
    let digits: Vec<u8> = text.trim().bytes().filter(|&b| b != b',').collect();
    if digits.is_empty() {
        return Err(CpuListError);
    }
    let mut out = Vec::new();
    for (pos, &d) in digits.iter().rev().enumerate() {
        let v = (d as char).to_digit(16).ok_or(CpuListError)?;
        for bit in 0..4 {
            if v & (1 << bit) != 0 {
                out.push(pos * 4 + bit);
            }
        }
    }
    Ok(out)
}

/// Whether a bare flag (e.g. `nosmt`) is on a kernel command line.
pub fn cmdline_flag(cmdline: &str, flag: &str) -> bool {
    cmdline
        .split_whitespace()
        .take_while(|w| *w != "--")
        .any(|w| w == flag)
}

/// The CPUs of an `isolcpus=` / `nohz_full=` / `rcu_nocbs=` value; flag words such as
/// `domain`, `managed_irq` or `nohz` are skipped.
pub fn parse_isolcpus_arg(value: &str) -> Result<Vec<usize>, CpuListError> {
    let cpus: Vec<&str> = value
        .split(',')
        .filter(|p| p.trim().starts_with(|c: char| c.is_ascii_digit()))
        .collect();
    parse_cpu_list(&cpus.join(","))
}

/// The effective capability mask (`CapEff:` line of `/proc/<pid>/status`).
pub fn parse_cap_eff(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
}

/// `CAP_IPC_LOCK`: lock memory beyond `RLIMIT_MEMLOCK`.
pub const CAP_IPC_LOCK: u32 = 14;
/// `CAP_SYS_NICE`: real-time scheduling beyond `RLIMIT_RTPRIO`.
pub const CAP_SYS_NICE: u32 = 23;

/// Whether capability number `cap` is in the mask.
pub fn has_cap(mask: u64, cap: u32) -> bool {
    cap < 64 && mask & (1u64 << cap) != 0
}

// ---------------------------------------------------------------------------------------
// Evaluation (pure)
// ---------------------------------------------------------------------------------------

const FIX_CMDLINE: &str = "boot with isolcpus=N nohz_full=N rcu_nocbs=N irqaffinity=<others> \
     (N = the controller core) and set realtime.controller_core = N (docs/LAB_PC.md)";

/// PREEMPT_RT kernel.
pub fn eval_kernel(
    realtime_flag: Option<&str>,
    version: Option<&str>,
    dynamic_mode: Option<&str>,
    boot_log_mode: Option<&str>,
    cmdline: Option<&str>,
) -> Check {
    let id = "kernel-preempt-rt";
    let mut found = format!(
        "uname -v: {}; /sys/kernel/realtime: {}",
        version.unwrap_or("unreadable"),
        realtime_flag.unwrap_or("absent")
    );
    if let Some(m) = dynamic_mode.and_then(parse_selected_choice) {
        let _ = write!(found, "; sched/preempt: {m}");
    } else if let Some(m) = boot_log_mode {
        let _ = write!(found, "; boot log: Dynamic Preempt: {m}");
    }
    let fix = "install and boot a PREEMPT_RT kernel (Debian/Ubuntu: apt install \
               linux-image-rt-amd64; Ubuntu Pro: pro enable realtime-kernel)";
    match classify_preemption(realtime_flag, version, dynamic_mode, boot_log_mode, cmdline) {
        Preemption::Rt => Check::new(id, Status::Pass, found, "PREEMPT_RT kernel"),
        Preemption::Full => Check::new(
            id,
            Status::Warn,
            found,
            "fully preemptible but not PREEMPT_RT: interrupt handlers and spinlocks still \
             delay the controller by up to hundreds of us",
        )
        .with_fix(fix),
        Preemption::Lazy => Check::new(
            id,
            Status::Warn,
            found,
            "lazy preemption, not PREEMPT_RT: real-time tasks preempt at once, but kernel \
             sections still delay them",
        )
        .with_fix(fix),
        Preemption::DynamicUnknown => Check::new(
            id,
            Status::Warn,
            found,
            "PREEMPT_DYNAMIC kernel, current mode unknown (debugfs sched/preempt and \
             the kernel log not readable, no preempt= argument); at best fully preemptible, not PREEMPT_RT",
        )
        .with_fix(format!("{fix}; at least boot with preempt=full")),
        Preemption::NoneOrVoluntary => Check::new(
            id,
            Status::Fail,
            found,
            "voluntary or no kernel preemption: a system call on another task can hold the \
             CPU for milliseconds",
        )
        .with_fix(format!("{fix}; with PREEMPT_DYNAMIC at least boot with preempt=full")),
    }
}

/// The controller core exists and is on-line.
pub fn eval_controller_core(core: Option<usize>, online: Option<&str>) -> Check {
    let id = "controller-core";
    let Some(online_text) = online else {
        return Check::new(
            id,
            Status::Warn,
            "cannot read /sys/devices/system/cpu/online",
            "cannot tell which CPUs are on-line",
        );
    };
    let found = format!("online CPUs {online_text}");
    let Some(core) = core else {
        return Check::new(
            id,
            Status::Warn,
            found,
            "realtime.controller_core is not set: the controller migrates between cores",
        )
        .with_fix("set realtime.controller_core to an isolated core");
    };
    match parse_cpu_list(online_text) {
        Ok(cpus) if cpus.contains(&core) => Check::new(
            id,
            Status::Pass,
            found,
            format!("controller core {core} is on-line"),
        ),
        Ok(_) => Check::new(
            id,
            Status::Fail,
            found,
            format!("controller core {core} is not on-line: pinning it will fail"),
        )
        .with_fix("set realtime.controller_core to an on-line (isolated) core"),
        Err(_) => Check::new(id, Status::Warn, found, "cannot parse the on-line CPU list"),
    }
}

/// The controller core is isolated from the scheduler (`isolcpus`).
pub fn eval_isolated(core: Option<usize>, isolated: Option<&str>, cmdline: Option<&str>) -> Check {
    let id = "isolated-cores";
    let sys = isolated.and_then(|s| parse_cpu_list(s).ok());
    let arg = cmdline.and_then(|c| cmdline_param(c, "isolcpus"));
    let found = format!(
        "/sys/devices/system/cpu/isolated: {}; isolcpus= {}",
        match &sys {
            Some(v) if v.is_empty() => "none".to_owned(),
            Some(v) => format_cpu_list(v),
            None => "unreadable".to_owned(),
        },
        arg.unwrap_or("absent")
    );
    let mut cpus = sys.unwrap_or_default();
    if let Some(a) = arg.and_then(|a| parse_isolcpus_arg(a).ok()) {
        cpus.extend(a);
        cpus.sort_unstable();
        cpus.dedup();
    }
    match core {
        _ if cpus.is_empty() => Check::new(
            id,
            Status::Warn,
            found,
            "no isolated core: other tasks and kernel threads share the controller's core",
        )
        .with_fix(FIX_CMDLINE),
        None => Check::new(
            id,
            Status::Warn,
            found,
            format!(
                "cores {} are isolated but no controller core is set",
                format_cpu_list(&cpus)
            ),
        )
        .with_fix("set realtime.controller_core to one of the isolated cores"),
        Some(c) if cpus.contains(&c) => Check::new(
            id,
            Status::Pass,
            found,
            format!("controller core {c} is isolated"),
        ),
        Some(c) => Check::new(
            id,
            Status::Fail,
            found,
            format!(
                "cores {} are isolated but the controller is pinned to core {c}",
                format_cpu_list(&cpus)
            ),
        )
        .with_fix("set realtime.controller_core to one of the isolated cores"),
    }
}

/// The controller core runs tickless (`nohz_full`) and without RCU callbacks (`rcu_nocbs`).
pub fn eval_nohz_full(
    core: Option<usize>,
    nohz_full: Option<&str>,
    cmdline: Option<&str>,
) -> Check {
    let id = "nohz-full";
    let nohz = nohz_full
        .and_then(|s| parse_cpu_list(s).ok())
        .unwrap_or_default();
    let rcu = cmdline
        .and_then(|c| cmdline_param(c, "rcu_nocbs"))
        .and_then(|v| parse_isolcpus_arg(v).ok());
    let found = format!(
        "/sys/devices/system/cpu/nohz_full: {}; rcu_nocbs= {}",
        match nohz_full {
            None => "absent".to_owned(),
            Some(_) if nohz.is_empty() => "none".to_owned(),
            Some(_) => format_cpu_list(&nohz),
        },
        rcu.as_deref()
            .map_or_else(|| "absent".to_owned(), format_cpu_list)
    );
    let Some(c) = core else {
        return Check::new(id, Status::Warn, found, "no controller core is set")
            .with_fix("set realtime.controller_core");
    };
    let tickless = nohz.contains(&c);
    let no_rcu = rcu.as_ref().is_some_and(|r| r.contains(&c));
    match (tickless, no_rcu) {
        (true, true) => Check::new(
            id,
            Status::Pass,
            found,
            format!("core {c} is tickless and has no RCU callbacks"),
        ),
        (true, false) => Check::new(
            id,
            Status::Warn,
            found,
            format!("core {c} is tickless but runs RCU callbacks"),
        )
        .with_fix(format!("add rcu_nocbs={c} to the kernel command line")),
        (false, _) => Check::new(
            id,
            Status::Warn,
            found,
            format!("core {c} takes the scheduler tick (up to 1000 interrupts/s)"),
        )
        .with_fix(format!(
            "add nohz_full={c} rcu_nocbs={c} to the kernel command line"
        )),
    }
}

/// The RT throttle (`sched_rt_runtime_us`).
pub fn eval_rt_throttle(runtime_us: Option<&str>, period_us: Option<&str>) -> Check {
    let id = "rt-throttle";
    let Some(rt) = runtime_us else {
        return Check::new(
            id,
            Status::Warn,
            "cannot read /proc/sys/kernel/sched_rt_runtime_us",
            "cannot tell whether real-time tasks are throttled",
        );
    };
    let found = format!(
        "sched_rt_runtime_us = {rt}, sched_rt_period_us = {}",
        period_us.unwrap_or("unreadable")
    );
    match rt.trim().parse::<i64>() {
        Ok(-1) => Check::new(
            id,
            Status::Pass,
            found,
            "real-time tasks are never throttled",
        ),
        Ok(v) => Check::new(
            id,
            Status::Warn,
            found,
            format!(
                "real-time tasks may use only {v} us per period: a loop that sleeps every \
                 cycle is unaffected, a busy-spinning one is stopped for the rest of the \
                 period (stalls of tens of ms)"
            ),
        )
        .with_fix(
            "sysctl -w kernel.sched_rt_runtime_us=-1 (persist in /etc/sysctl.d/90-delta-rt.conf); \
             or never busy-spin (realtime.spin_before_wake_us small)",
        ),
        Err(_) => Check::new(id, Status::Warn, found, "unparsable value"),
    }
}

fn fmt_limit(l: Option<u64>) -> String {
    l.map_or_else(|| "unlimited".to_owned(), |v| v.to_string())
}

/// SCHED_FIFO at the controller's priority is allowed (`RLIMIT_RTPRIO` or `CAP_SYS_NICE`).
pub fn eval_rtprio(priority: u8, rlimit: Rlimit, cap_eff: Option<u64>) -> Check {
    let id = "rtprio-limit";
    let cap = cap_eff.is_some_and(|m| has_cap(m, CAP_SYS_NICE));
    let found = match rlimit {
        Ok((soft, hard)) => format!(
            "RLIMIT_RTPRIO soft {} hard {}; CAP_SYS_NICE {}",
            fmt_limit(soft),
            fmt_limit(hard),
            if cap { "yes" } else { "no" }
        ),
        Err(e) => format!("getrlimit(RLIMIT_RTPRIO) failed (errno {e})"),
    };
    let soft_ok = matches!(rlimit, Ok((None, _)))
        || matches!(rlimit, Ok((Some(v), _)) if v >= u64::from(priority));
    let hard_ok = matches!(rlimit, Ok((_, None)))
        || matches!(rlimit, Ok((_, Some(v))) if v >= u64::from(priority));
    if cap {
        Check::new(
            id,
            Status::Pass,
            found,
            format!("CAP_SYS_NICE allows SCHED_FIFO {priority}"),
        )
    } else if soft_ok {
        Check::new(
            id,
            Status::Pass,
            found,
            format!("RLIMIT_RTPRIO allows SCHED_FIFO {priority}"),
        )
    } else if hard_ok {
        Check::new(
            id,
            Status::Pass,
            found,
            format!(
                "the hard RLIMIT_RTPRIO allows SCHED_FIFO {priority} (the soft limit is raised at start)"
            ),
        )
    } else {
        Check::new(
            id,
            Status::Fail,
            found,
            format!("SCHED_FIFO {priority} will be refused: the loop runs as a normal task"),
        )
        .with_fix(format!(
            "LimitRTPRIO={priority} or AmbientCapabilities=CAP_SYS_NICE in the systemd unit \
             (deploy/), or '@realtime - rtprio 95' in /etc/security/limits.d/, or \
             setcap cap_sys_nice,cap_ipc_lock+ep on the binaries"
        ))
    }
}

/// `mlockall` of the whole process is allowed (`RLIMIT_MEMLOCK` or `CAP_IPC_LOCK`).
pub fn eval_memlock(lock_memory: bool, rlimit: Rlimit, cap_eff: Option<u64>) -> Check {
    let id = "memlock-limit";
    let cap = cap_eff.is_some_and(|m| has_cap(m, CAP_IPC_LOCK));
    let found = match rlimit {
        Ok((soft, hard)) => format!(
            "RLIMIT_MEMLOCK soft {} hard {} (bytes); CAP_IPC_LOCK {}",
            fmt_limit(soft),
            fmt_limit(hard),
            if cap { "yes" } else { "no" }
        ),
        Err(e) => format!("getrlimit(RLIMIT_MEMLOCK) failed (errno {e})"),
    };
    let unlimited = matches!(rlimit, Ok((None, _)) | Ok((_, None)));
    let fix = "LimitMEMLOCK=infinity or AmbientCapabilities=CAP_IPC_LOCK in the systemd unit, \
               or '@realtime - memlock unlimited' in /etc/security/limits.d/";
    if cap || unlimited {
        Check::new(
            id,
            Status::Pass,
            found,
            if cap {
                "CAP_IPC_LOCK allows mlockall"
            } else {
                "unlimited RLIMIT_MEMLOCK allows mlockall"
            },
        )
    } else if !lock_memory {
        Check::new(
            id,
            Status::Warn,
            found,
            "realtime.lock_memory is off, and the limit would not allow it: page faults can \
             stall the loop",
        )
        .with_fix(fix)
    } else {
        Check::new(
            id,
            Status::Fail,
            found,
            "mlockall(MCL_CURRENT | MCL_FUTURE) locks every mapping (iceoryx2's shared memory \
             too): a finite limit makes it or later mappings fail",
        )
        .with_fix(fix)
    }
}

/// CPU frequency governor (`performance` wanted on the controller core).
pub fn eval_governor(core: Option<usize>, governors: &[(usize, String)]) -> Check {
    let id = "cpu-governor";
    if governors.is_empty() {
        return Check::new(
            id,
            Status::Warn,
            "no /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor",
            "no cpufreq interface: on a VM the host sets the frequency; on bare metal the \
             driver is missing or disabled in firmware, and frequency changes cannot be ruled out",
        )
        .with_fix(
            "on bare metal: enable the cpufreq driver (intel_pstate/amd-pstate/acpi-cpufreq) \
             and set the performance governor; on a VM: pin the host's frequency",
        );
    }
    let found = governors
        .iter()
        .map(|(c, g)| format!("cpu{c}: {g}"))
        .collect::<Vec<_>>()
        .join(", ");
    let slow: Vec<usize> = governors
        .iter()
        .filter(|(_, g)| g != "performance")
        .map(|(c, _)| *c)
        .collect();
    let fix = "cpupower frequency-set -g performance (or echo performance > \
               /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor)";
    match core {
        Some(c) if slow.contains(&c) => Check::new(
            id,
            Status::Warn,
            found,
            format!("controller core {c} is not at the performance governor: frequency ramps add latency"),
        )
        .with_fix(fix),
        Some(c) if !governors.iter().any(|(g, _)| *g == c) => Check::new(
            id,
            Status::Warn,
            found,
            format!("controller core {c} has no cpufreq directory"),
        ),
        _ if slow.is_empty() => Check::new(id, Status::Pass, found, "performance governor everywhere"),
        _ => Check::new(
            id,
            Status::Warn,
            found,
            format!(
                "cores {} are not at the performance governor",
                format_cpu_list(&slow)
            ),
        )
        .with_fix(fix),
    }
}

/// SMT siblings of the controller core (they share its execution units and caches).
pub fn eval_smt(core: Option<usize>, siblings: Option<&str>, isolated: Option<&str>) -> Check {
    let id = "smt-siblings";
    let Some(c) = core else {
        return Check::new(
            id,
            Status::Warn,
            "no controller core",
            "no controller core is set",
        );
    };
    let Some(text) = siblings else {
        return Check::new(
            id,
            Status::Warn,
            format!("cannot read cpu{c}/topology/thread_siblings_list"),
            "cannot tell whether the controller core has an SMT sibling",
        );
    };
    let found = format!("cpu{c} thread siblings: {text}");
    let Ok(list) = parse_cpu_list(text) else {
        return Check::new(id, Status::Warn, found, "unparsable sibling list");
    };
    let others: Vec<usize> = list.into_iter().filter(|&s| s != c).collect();
    let iso = isolated
        .and_then(|s| parse_cpu_list(s).ok())
        .unwrap_or_default();
    if others.is_empty() {
        Check::new(
            id,
            Status::Pass,
            found,
            format!("core {c} has no SMT sibling"),
        )
    } else if others.iter().all(|s| iso.contains(s)) {
        Check::new(
            id,
            Status::Pass,
            found,
            format!(
                "sibling(s) {} are isolated too; keep them idle",
                format_cpu_list(&others)
            ),
        )
    } else {
        Check::new(
            id,
            Status::Warn,
            found,
            format!(
                "sibling(s) {} share core {c}'s execution units and run other work",
                format_cpu_list(&others)
            ),
        )
        .with_fix(format!(
            "isolate the siblings too (isolcpus={c},{}) and leave them idle, or disable SMT \
             (nosmt, or echo off > /sys/devices/system/cpu/smt/control)",
            format_cpu_list(&others)
        ))
    }
}

/// Interrupts routed to the controller core.
pub fn eval_irq_affinity(
    core: Option<usize>,
    irqs: &Result<Vec<IrqRoute>, String>,
    default_mask: Option<&str>,
    irqbalance: bool,
) -> Check {
    let id = "irq-affinity";
    let Some(c) = core else {
        return Check::new(
            id,
            Status::Warn,
            "no controller core",
            "no controller core is set",
        );
    };
    let irqs = match irqs {
        Ok(v) => v,
        Err(e) => return Check::new(id, Status::Warn, e.clone(), "cannot read the IRQ routing"),
    };
    let on_core: Vec<u32> = irqs
        .iter()
        .filter(|r| r.effective.as_ref().unwrap_or(&r.affinity).contains(&c))
        .map(|r| r.irq)
        .collect();
    let allowed: usize = irqs.iter().filter(|r| r.affinity.contains(&c)).count();
    let default_has = default_mask
        .and_then(|m| parse_hex_cpumask(m).ok())
        .is_some_and(|v| v.contains(&c));
    let shown: Vec<String> = on_core.iter().take(12).map(u32::to_string).collect();
    let found = format!(
        "{} IRQs, {} delivered to core {c} ({}{}), {allowed} allowed on it; \
         default_smp_affinity {}; irqbalance {}",
        irqs.len(),
        on_core.len(),
        shown.join(","),
        if on_core.len() > shown.len() {
            ",..."
        } else {
            ""
        },
        default_mask.unwrap_or("unreadable"),
        if irqbalance { "running" } else { "not running" }
    );
    let fix = format!(
        "boot with irqaffinity=<cores other than {c}> (or write them to \
         /proc/irq/*/smp_affinity_list); with irqbalance, set IRQBALANCE_BANNED_CPULIST={c}"
    );
    if on_core.is_empty() && !default_has {
        Check::new(
            id,
            Status::Pass,
            found,
            format!("no device interrupt is delivered to core {c}"),
        )
    } else if on_core.is_empty() {
        Check::new(
            id,
            Status::Warn,
            found,
            format!("no interrupt is delivered to core {c} now, but new ones may be (default affinity includes it)"),
        )
        .with_fix(fix)
    } else {
        Check::new(
            id,
            Status::Warn,
            found,
            format!(
                "{} device interrupt(s) are delivered to core {c} and preempt the controller",
                on_core.len()
            ),
        )
        .with_fix(fix)
    }
}

/// Write access to `/dev/cpu_dma_latency` (holding it at 0 keeps the CPUs out of deep idle).
pub fn eval_dma_latency(access: DmaAccess) -> Check {
    let id = "cpu-dma-latency";
    match access {
        DmaAccess::Writable => Check::new(
            id,
            Status::Pass,
            "/dev/cpu_dma_latency is writable",
            "the stack can hold it at 0 (realtime.hold_dma_latency)",
        ),
        DmaAccess::Missing => Check::new(
            id,
            Status::Warn,
            "/dev/cpu_dma_latency does not exist",
            "deep idle states cannot be held off: wake-ups can cost tens of us more",
        )
        .with_fix("boot with processor.max_cstate=1 intel_idle.max_cstate=0 (or idle=poll)"),
        DmaAccess::Denied => Check::new(
            id,
            Status::Fail,
            "/dev/cpu_dma_latency: permission denied",
            "the stack cannot hold the CPUs out of deep idle: wake-ups can cost tens of us more",
        )
        .with_fix(
            "a udev rule: KERNEL==\"cpu_dma_latency\", GROUP=\"realtime\", MODE=\"0660\" \
             (deploy/99-delta-rt.rules), and add the user to the group",
        ),
        DmaAccess::Other(e) => Check::new(
            id,
            Status::Warn,
            format!("/dev/cpu_dma_latency: cannot open (errno {e})"),
            "cannot tell whether the CPUs can be held out of deep idle",
        ),
    }
}

/// Transparent huge pages (`always` brings khugepaged compaction stalls).
pub fn eval_thp(enabled: Option<&str>) -> Check {
    let id = "transparent-hugepages";
    let Some(text) = enabled else {
        return Check::new(
            id,
            Status::Pass,
            "/sys/kernel/mm/transparent_hugepage/enabled absent",
            "kernel without transparent huge pages",
        );
    };
    let found = format!("transparent_hugepage/enabled: {text}");
    match parse_selected_choice(text) {
        Some("never") | Some("madvise") => Check::new(
            id,
            Status::Pass,
            found,
            "huge pages only where asked for: no compaction stalls behind the loop's back",
        ),
        Some("always") => Check::new(
            id,
            Status::Warn,
            found,
            "always: page faults may compact memory and khugepaged may merge pages, stalls of ms",
        )
        .with_fix(
            "echo madvise > /sys/kernel/mm/transparent_hugepage/enabled, or boot with \
             transparent_hugepage=madvise",
        ),
        _ => Check::new(id, Status::Warn, found, "unparsable value"),
    }
}

/// The clock source (a slow one makes every `clock_gettime` a system call).
pub fn eval_clocksource(current: Option<&str>, available: Option<&str>) -> Check {
    let id = "clocksource";
    let Some(cur) = current else {
        return Check::new(
            id,
            Status::Warn,
            "cannot read current_clocksource",
            "cannot tell which clock source the kernel uses",
        );
    };
    let found = format!(
        "current {cur}; available {}",
        available.unwrap_or("unreadable")
    );
    match cur.trim() {
        "tsc" | "arch_sys_counter" => Check::new(
            id,
            Status::Pass,
            found,
            "hardware counter read in user space (vDSO)",
        ),
        "kvm-clock" | "hyperv_clocksource_tsc_page" | "xen" => Check::new(
            id,
            Status::Pass,
            found,
            "paravirtual clock read in user space (vDSO); on bare metal expect tsc",
        ),
        other => Check::new(
            id,
            Status::Warn,
            found,
            format!(
                "{other}: reading the clock may be a system call, and the kernel may have \
                 judged the TSC unstable"
            ),
        )
        .with_fix(
            "echo tsc > /sys/devices/system/clocksource/clocksource0/current_clocksource \
             (boot: clocksource=tsc tsc=reliable, only on a machine with an invariant TSC)",
        ),
    }
}

// ---------------------------------------------------------------------------------------
// The EtherCAT interface (`--ethercat IF`)
// ---------------------------------------------------------------------------------------

/// `--ethercat IF`: a valid interface name of an interface that exists, or why not (exit 2).
pub fn check_ethercat_interface(interface: &str) -> Result<(), String> {
    delta_core::config::check_interface_name(interface)
        .map_err(|e| format!("--ethercat {interface:?}: {e}"))?;
    if std::path::Path::new("/sys/class/net")
        .join(interface)
        .exists()
    {
        Ok(())
    } else {
        Err(format!(
            "--ethercat {interface:?}: no such network interface (see `ip link`)"
        ))
    }
}

/// The checks of the EtherCAT bus's interface (it exists: [`check_ethercat_interface`]).
pub fn ethercat_checks(interface: &str) -> Vec<Check> {
    let net = format!("/sys/class/net/{interface}");
    vec![
        eval_ethercat_raw_socket(interface, open_ethercat_socket(interface)),
        eval_ethercat_link(
            interface,
            read(&format!("{net}/operstate")).ok().as_deref(),
            // Reading `carrier` of an interface that is down fails (EINVAL): no carrier.
            read(&format!("{net}/carrier")).ok().as_deref(),
        ),
        eval_ethercat_coalescing(interface, gather_coalescing(interface)),
    ]
}

/// EtherCAT's EtherType.
const ETHERTYPE_ETHERCAT: u16 = 0x88A4;

/// Whether a raw `AF_PACKET` socket for EtherCAT frames opens and binds to the interface.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawSocketAccess {
    /// Opened and bound (closed again at once).
    Open,
    /// `EPERM` / `EACCES`: neither root nor CAP_NET_RAW.
    Denied,
    /// Another errno (of `socket`, `if_nametoindex` or `bind`).
    Other(i32),
}

fn open_ethercat_socket(interface: &str) -> RawSocketAccess {
    let errno = || std::io::Error::last_os_error().raw_os_error().unwrap_or(0);
    let classify = |e: i32| {
        if e == libc::EPERM || e == libc::EACCES {
            RawSocketAccess::Denied
        } else {
            RawSocketAccess::Other(e)
        }
    };
    let Ok(name) = std::ffi::CString::new(interface) else {
        return RawSocketAccess::Other(libc::EINVAL);
    };
    // SAFETY: plain syscalls on a descriptor of our own (closed on every path) and local
    // structures of the right size.
    unsafe {
        let fd = libc::socket(
            libc::AF_PACKET,
            libc::SOCK_RAW,
            i32::from(ETHERTYPE_ETHERCAT.to_be()),
        );
        if fd < 0 {
            return classify(errno());
        }
        let ifindex = libc::if_nametoindex(name.as_ptr());
        let result = if ifindex == 0 {
            classify(errno())
        } else {
            let mut sll: libc::sockaddr_ll = std::mem::zeroed();
            sll.sll_family = libc::AF_PACKET as u16;
            sll.sll_protocol = ETHERTYPE_ETHERCAT.to_be();
            sll.sll_ifindex = ifindex as i32;
            if libc::bind(
                fd,
                &sll as *const libc::sockaddr_ll as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_ll>() as u32,
            ) < 0
            {
                classify(errno())
            } else {
                RawSocketAccess::Open
            }
        };
        libc::close(fd);
        result
    }
}

/// What `ETHTOOL_GCOALESCE` answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coalescing {
    /// The driver's settings.
    Settings {
        /// `rx-usecs`: how long the NIC delays a receive interrupt.
        rx_usecs: u32,
        /// `rx-frames`: how many frames it waits for.
        rx_frames: u32,
        /// `adaptive-rx`: the driver tunes `rx-usecs` itself.
        adaptive_rx: bool,
    },
    /// `EOPNOTSUPP`: the driver has no interrupt coalescing (veth, other virtual NICs).
    NotSupported,
    /// Another errno.
    Other(i32),
}

/// `ETHTOOL_GCOALESCE` (linux/ethtool.h).
const ETHTOOL_GCOALESCE: u32 = 0x0000_000e;
/// `SIOCETHTOOL` (linux/sockios.h).
const SIOCETHTOOL: libc::c_ulong = 0x8946;

/// The interrupt coalescing of `interface`, through the SIOCETHTOOL ioctl.
fn gather_coalescing(interface: &str) -> Coalescing {
    // struct ethtool_coalesce: cmd then 22 more u32 (rx_coalesce_usecs,
    // rx_max_coalesced_frames, ..., use_adaptive_rx_coalesce at index 10, ...).
    let mut ec = [0u32; 23];
    ec[0] = ETHTOOL_GCOALESCE;
    // SAFETY: a socket of our own (closed below) and an ifreq whose data pointer points to
    // `ec`, a buffer of the size of struct ethtool_coalesce that outlives the call.
    unsafe {
        let fd = libc::socket(libc::AF_INET, libc::SOCK_DGRAM, 0);
        if fd < 0 {
            return Coalescing::Other(std::io::Error::last_os_error().raw_os_error().unwrap_or(0));
        }
        let mut req: libc::ifreq = std::mem::zeroed();
        for (d, s) in req.ifr_name.iter_mut().zip(interface.bytes().take(15)) {
            *d = s as libc::c_char;
        }
        req.ifr_ifru.ifru_data = ec.as_mut_ptr().cast();
        let rc = libc::ioctl(fd, SIOCETHTOOL as _, &mut req);
        let e = std::io::Error::last_os_error().raw_os_error().unwrap_or(0);
        libc::close(fd);
        if rc < 0 {
            return if e == libc::EOPNOTSUPP {
                Coalescing::NotSupported
            } else {
                Coalescing::Other(e)
            };
        }
    }
    Coalescing::Settings {
        rx_usecs: ec[1],
        rx_frames: ec[2],
        adaptive_rx: ec[10] != 0,
    }
}

/// The raw socket the EtherCAT master needs (root or CAP_NET_RAW).
pub fn eval_ethercat_raw_socket(interface: &str, access: RawSocketAccess) -> Check {
    let id = "ethercat-raw-socket";
    match access {
        RawSocketAccess::Open => Check::new(
            id,
            Status::Pass,
            format!("a raw socket for EtherType 0x88A4 opens on {interface}"),
            "the EtherCAT master can send and receive its frames",
        ),
        RawSocketAccess::Denied => Check::new(
            id,
            Status::Fail,
            format!("a raw socket on {interface}: permission denied"),
            "`supervisor run --plant ethercat` cannot open the bus",
        )
        .with_fix(
            "run as root, or give the binaries the capability: setcap cap_net_raw+ep \
             target/release/plant_sim target/release/supervisor",
        ),
        RawSocketAccess::Other(e) => Check::new(
            id,
            Status::Fail,
            format!(
                "a raw socket on {interface}: {}",
                std::io::Error::from_raw_os_error(e)
            ),
            "`supervisor run --plant ethercat` cannot open the bus",
        ),
    }
}

/// The link: `operstate` up and a carrier.
pub fn eval_ethercat_link(
    interface: &str,
    operstate: Option<&str>,
    carrier: Option<&str>,
) -> Check {
    let id = "ethercat-link";
    let state = operstate.unwrap_or("unreadable").trim();
    let has_carrier = carrier.map(str::trim) == Some("1");
    let found = format!(
        "{interface}: operstate {state}, carrier {}",
        if has_carrier { "yes" } else { "no" }
    );
    match (state, has_carrier) {
        ("up", true) => Check::new(id, Status::Pass, found, "the link is up"),
        // Some drivers report no operational state; the carrier says the cable is there.
        ("unknown", true) => Check::new(
            id,
            Status::Warn,
            found,
            "the driver reports no operational state; the carrier is there",
        ),
        (_, _) => Check::new(
            id,
            Status::Fail,
            found,
            "the link is down: no frame reaches the drives",
        )
        .with_fix(format!(
            "ip link set {interface} up; check the cable to the first drive and that it is \
             powered"
        )),
    }
}

/// Interrupt coalescing delays every reply frame by up to `rx-usecs`.
pub fn eval_ethercat_coalescing(interface: &str, c: Coalescing) -> Check {
    let id = "ethercat-coalescing";
    match c {
        Coalescing::Settings {
            rx_usecs,
            rx_frames,
            adaptive_rx,
        } => {
            let found = format!(
                "{interface}: rx-usecs {rx_usecs}, rx-frames {rx_frames}, adaptive-rx {}",
                if adaptive_rx { "on" } else { "off" }
            );
            if adaptive_rx {
                Check::new(
                    id,
                    Status::Warn,
                    found,
                    "the driver tunes the receive interrupt delay itself: replies come late by \
                     a varying amount",
                )
                .with_fix(format!("ethtool -C {interface} adaptive-rx off rx-usecs 0"))
            } else if rx_usecs > 0 {
                Check::new(
                    id,
                    Status::Warn,
                    found,
                    format!(
                        "the NIC delays the receive interrupt by up to {rx_usecs} us: every \
                         reply frame comes that much later"
                    ),
                )
                .with_fix(format!("ethtool -C {interface} rx-usecs 0"))
            } else {
                Check::new(id, Status::Pass, found, "a reply frame interrupts at once")
            }
        }
        Coalescing::NotSupported => Check::new(
            id,
            Status::Pass,
            format!("{interface}: interrupt coalescing not supported by the driver"),
            "nothing to tune: the driver has no interrupt coalescing (veth and other virtual \
             NICs)",
        ),
        Coalescing::Other(e) => Check::new(
            id,
            Status::Warn,
            format!(
                "{interface}: ETHTOOL_GCOALESCE failed: {}",
                std::io::Error::from_raw_os_error(e)
            ),
            "cannot tell whether the NIC delays its receive interrupts",
        )
        .with_fix(format!(
            "ethtool -c {interface}; set rx-usecs 0 if it is not"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_the_ethercat_raw_socket_opens_expect_pass_and_denied_expect_fail_with_the_fix() {
        let ok = eval_ethercat_raw_socket("eth1", RawSocketAccess::Open);
        assert_eq!(ok.status, Status::Pass);
        assert!(ok.found.contains("eth1") && ok.found.contains("0x88A4"));
        let denied = eval_ethercat_raw_socket("eth1", RawSocketAccess::Denied);
        assert_eq!(denied.status, Status::Fail);
        assert!(
            denied
                .fix
                .as_deref()
                .is_some_and(|f| f.contains("cap_net_raw"))
        );
        let other = eval_ethercat_raw_socket("eth1", RawSocketAccess::Other(libc::ENODEV));
        assert_eq!(other.status, Status::Fail);
        assert!(other.found.contains("No such device"), "{}", other.found);
    }

    #[test]
    fn when_the_ethercat_link_is_up_with_carrier_expect_pass_else_fail_naming_the_state() {
        assert_eq!(
            eval_ethercat_link("eth1", Some("up\n"), Some("1\n")).status,
            Status::Pass
        );
        let down = eval_ethercat_link("eth1", Some("down"), None);
        assert_eq!(down.status, Status::Fail);
        assert_eq!(down.found, "eth1: operstate down, carrier no");
        assert!(
            down.fix
                .as_deref()
                .is_some_and(|f| f.contains("ip link set eth1 up"))
        );
        // A veth whose peer is down: lowerlayerdown, no carrier.
        let peer_down = eval_ethercat_link("eth1", Some("lowerlayerdown"), Some("0"));
        assert_eq!(peer_down.status, Status::Fail);
        assert!(peer_down.found.contains("lowerlayerdown"));
        // Up but no carrier (no cable) is down too.
        assert_eq!(
            eval_ethercat_link("eth1", Some("up"), Some("0")).status,
            Status::Fail
        );
        assert_eq!(
            eval_ethercat_link("eth1", Some("unknown"), Some("1")).status,
            Status::Warn
        );
        assert_eq!(eval_ethercat_link("eth1", None, None).status, Status::Fail);
    }

    #[test]
    fn when_rx_usecs_is_above_zero_expect_warn_with_the_ethtool_fix() {
        let c = eval_ethercat_coalescing(
            "eth1",
            Coalescing::Settings {
                rx_usecs: 3,
                rx_frames: 0,
                adaptive_rx: false,
            },
        );
        assert_eq!(c.status, Status::Warn);
        assert_eq!(c.fix.as_deref(), Some("ethtool -C eth1 rx-usecs 0"));
        assert!(c.reason.contains("3 us"));
        let zero = eval_ethercat_coalescing(
            "eth1",
            Coalescing::Settings {
                rx_usecs: 0,
                rx_frames: 1,
                adaptive_rx: false,
            },
        );
        assert_eq!(zero.status, Status::Pass);
        let adaptive = eval_ethercat_coalescing(
            "eth1",
            Coalescing::Settings {
                rx_usecs: 0,
                rx_frames: 0,
                adaptive_rx: true,
            },
        );
        assert_eq!(adaptive.status, Status::Warn);
        assert!(
            adaptive
                .fix
                .as_deref()
                .is_some_and(|f| f.contains("adaptive-rx off"))
        );
    }

    #[test]
    fn when_coalescing_is_not_supported_expect_a_finding_not_a_failure() {
        let c = eval_ethercat_coalescing("veth0", Coalescing::NotSupported);
        assert_eq!(c.status, Status::Pass);
        assert!(c.found.contains("not supported"), "{}", c.found);
        let other = eval_ethercat_coalescing("veth0", Coalescing::Other(libc::EPERM));
        assert_eq!(other.status, Status::Warn);
    }

    #[test]
    fn when_the_ethercat_interface_does_not_exist_or_is_invalid_expect_the_reason() {
        let e = check_ethercat_interface("nosuchecat0").unwrap_err();
        assert!(e.contains("no such network interface"), "{e}");
        let e = check_ethercat_interface("a/b").unwrap_err();
        assert!(e.contains("\"a/b\""), "{e}");
        check_ethercat_interface("lo").unwrap();
    }

    #[test]
    fn when_loopback_is_checked_expect_three_ethercat_findings() {
        // Gathering on a real interface: whatever the machine gives, three findings, none
        // a panic (loopback has no coalescing, its operstate is "unknown").
        let found = ethercat_checks("lo");
        let ids: Vec<&str> = found.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "ethercat-raw-socket",
                "ethercat-link",
                "ethercat-coalescing"
            ]
        );
        assert!(
            found[1].found.starts_with("lo: operstate"),
            "{}",
            found[1].found
        );
    }

    #[test]
    fn when_cpu_list_has_ranges_and_singles_expect_sorted_cpus() {
        assert_eq!(parse_cpu_list("0-2,5,7-8\n"), Ok(vec![0, 1, 2, 5, 7, 8]));
        assert_eq!(parse_cpu_list("3"), Ok(vec![3]));
        assert_eq!(parse_cpu_list("0-7:2"), Ok(vec![0, 2, 4, 6]));
        assert_eq!(parse_cpu_list("5,1,1"), Ok(vec![1, 5]));
    }

    #[test]
    fn when_cpu_list_is_empty_or_null_expect_no_cpus() {
        assert_eq!(parse_cpu_list(""), Ok(vec![]));
        assert_eq!(parse_cpu_list("(null)\n"), Ok(vec![]));
    }

    #[test]
    fn when_cpu_list_is_malformed_expect_error() {
        assert_eq!(parse_cpu_list("3-1"), Err(CpuListError));
        assert_eq!(parse_cpu_list("a"), Err(CpuListError));
        assert_eq!(parse_cpu_list("0-99999999"), Err(CpuListError));
        assert_eq!(parse_cpu_list("0-3:0"), Err(CpuListError));
    }

    #[test]
    fn when_cpus_are_formatted_expect_compact_ranges() {
        assert_eq!(format_cpu_list(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
        assert_eq!(format_cpu_list(&[]), "");
    }

    #[test]
    fn when_hex_mask_is_parsed_expect_its_bits() {
        assert_eq!(parse_hex_cpumask("3\n"), Ok(vec![0, 1]));
        assert_eq!(parse_hex_cpumask("00000001,00000000"), Ok(vec![32]));
        assert_eq!(parse_hex_cpumask("zz"), Err(CpuListError));
    }

    #[test]
    fn when_isolcpus_has_flags_expect_only_cpus() {
        assert_eq!(parse_isolcpus_arg("managed_irq,domain,2-3"), Ok(vec![2, 3]));
        assert_eq!(parse_isolcpus_arg("1"), Ok(vec![1]));
    }

    #[test]
    fn when_cmdline_has_params_expect_last_value_before_double_dash() {
        let c = "ro quiet isolcpus=1 nohz_full=1 isolcpus=2-3 nosmt -- isolcpus=7";
        assert_eq!(cmdline_param(c, "isolcpus"), Some("2-3"));
        assert_eq!(cmdline_param(c, "rcu_nocbs"), None);
        assert!(cmdline_flag(c, "nosmt"));
        assert!(!cmdline_flag(c, "quietly"));
    }

    #[test]
    fn when_choice_file_is_parsed_expect_selected_value() {
        assert_eq!(
            parse_selected_choice("always [madvise] never"),
            Some("madvise")
        );
        assert_eq!(
            parse_selected_choice("none voluntary (full) lazy"),
            Some("full")
        );
        assert_eq!(parse_selected_choice("always madvise never"), None);
    }

    #[test]
    fn when_status_has_capeff_expect_capabilities() {
        let status = "Name:\tx\nCapPrm:\t0000000000000000\nCapEff:\t0000000000804000\n";
        let m = parse_cap_eff(status);
        assert_eq!(m, Some(0x80_4000));
        assert!(m.is_some_and(|m| has_cap(m, CAP_SYS_NICE) && has_cap(m, CAP_IPC_LOCK)));
        assert!(!has_cap(0, CAP_SYS_NICE));
        assert_eq!(parse_cap_eff("Name: x"), None);
    }

    #[test]
    fn when_kernel_is_rt_expect_pass() {
        let v = "#1 SMP PREEMPT_RT Debian 6.1.0-rt";
        assert_eq!(
            eval_kernel(None, Some(v), None, None, None).status,
            Status::Pass
        );
        assert_eq!(
            eval_kernel(Some("1"), Some("#1 SMP"), None, None, None).status,
            Status::Pass
        );
    }

    #[test]
    fn when_kernel_is_dynamic_expect_mode_decides() {
        let v = Some("#1 SMP PREEMPT_DYNAMIC @0");
        assert_eq!(
            classify_preemption(None, v, None, None, None),
            Preemption::DynamicUnknown
        );
        assert_eq!(
            classify_preemption(
                None,
                v,
                Some("none voluntary (full) lazy"),
                Some("none"),
                None
            ),
            Preemption::Full
        );
        assert_eq!(
            classify_preemption(None, v, None, None, Some("quiet preempt=none")),
            Preemption::NoneOrVoluntary
        );
        assert_eq!(eval_kernel(None, v, None, None, None).status, Status::Warn);
        assert_eq!(
            eval_kernel(None, v, None, Some("full"), None).status,
            Status::Warn
        );
        assert_eq!(
            eval_kernel(None, v, None, Some("none"), None).status,
            Status::Fail
        );
        assert_eq!(
            eval_kernel(None, v, Some("(none) voluntary full"), None, None).status,
            Status::Fail
        );
    }

    #[test]
    fn when_kernel_log_has_dynamic_preempt_expect_its_mode() {
        let log = "<6>[    0.248362] Dynamic Preempt: none\n<6>[    0.2] rcu: Preemptible\n";
        assert_eq!(parse_dynamic_preempt_log(log), Some("none"));
        assert_eq!(
            parse_dynamic_preempt_log("Dynamic Preempt: voluntary\nDynamic Preempt: full"),
            Some("full")
        );
        assert_eq!(parse_dynamic_preempt_log("nothing here"), None);
    }

    #[test]
    fn when_kernel_is_voluntary_expect_fail() {
        let c = eval_kernel(None, Some("#1 SMP Debian 6.1.0"), None, None, None);
        assert_eq!(c.status, Status::Fail);
        assert!(c.fix.is_some());
    }

    #[test]
    fn when_controller_core_is_isolated_expect_pass() {
        assert_eq!(eval_isolated(Some(1), Some("1"), None).status, Status::Pass);
        assert_eq!(
            eval_isolated(Some(2), Some(""), Some("isolcpus=domain,2-3")).status,
            Status::Pass
        );
    }

    #[test]
    fn when_other_cores_are_isolated_expect_fail() {
        assert_eq!(
            eval_isolated(Some(1), Some("2-3"), None).status,
            Status::Fail
        );
    }

    #[test]
    fn when_nothing_is_isolated_expect_warn() {
        let c = eval_isolated(Some(1), Some(""), Some("quiet"));
        assert_eq!(c.status, Status::Warn);
        assert!(c.fix.is_some());
    }

    #[test]
    fn when_core_is_tickless_without_rcu_offload_expect_warn() {
        assert_eq!(
            eval_nohz_full(Some(1), Some("1"), Some("nohz_full=1 rcu_nocbs=1")).status,
            Status::Pass
        );
        assert_eq!(
            eval_nohz_full(Some(1), Some("1"), Some("nohz_full=1")).status,
            Status::Warn
        );
        assert_eq!(eval_nohz_full(Some(1), None, None).status, Status::Warn);
    }

    #[test]
    fn when_rt_throttle_is_on_expect_warn_and_off_expect_pass() {
        assert_eq!(
            eval_rt_throttle(Some("950000"), Some("1000000")).status,
            Status::Warn
        );
        assert_eq!(
            eval_rt_throttle(Some("-1"), Some("1000000")).status,
            Status::Pass
        );
        assert_eq!(eval_rt_throttle(None, None).status, Status::Warn);
    }

    #[test]
    fn when_rtprio_limit_or_capability_allows_priority_expect_pass() {
        assert_eq!(
            eval_rtprio(80, Ok((Some(0), Some(0))), Some(0)).status,
            Status::Fail
        );
        assert_eq!(
            eval_rtprio(80, Ok((Some(0), Some(0))), Some(1 << CAP_SYS_NICE)).status,
            Status::Pass
        );
        assert_eq!(
            eval_rtprio(80, Ok((Some(95), Some(95))), None).status,
            Status::Pass
        );
        assert_eq!(
            eval_rtprio(80, Ok((Some(0), Some(99))), None).status,
            Status::Pass
        );
        assert_eq!(
            eval_rtprio(80, Ok((Some(50), Some(50))), None).status,
            Status::Fail
        );
        assert_eq!(eval_rtprio(80, Err(1), None).status, Status::Fail);
    }

    #[test]
    fn when_memlock_is_finite_without_capability_expect_fail() {
        let finite = Ok((Some(8 << 20), Some(8 << 20)));
        assert_eq!(eval_memlock(true, finite, Some(0)).status, Status::Fail);
        assert_eq!(eval_memlock(false, finite, Some(0)).status, Status::Warn);
        assert_eq!(
            eval_memlock(true, finite, Some(1 << CAP_IPC_LOCK)).status,
            Status::Pass
        );
        assert_eq!(
            eval_memlock(true, Ok((None, None)), None).status,
            Status::Pass
        );
    }

    #[test]
    fn when_no_cpufreq_expect_warn_with_reason() {
        let c = eval_governor(Some(1), &[]);
        assert_eq!(c.status, Status::Warn);
        assert!(c.reason.contains("VM"));
    }

    #[test]
    fn when_controller_core_governor_is_powersave_expect_warn() {
        let g = vec![(0, "performance".to_owned()), (1, "powersave".to_owned())];
        assert_eq!(eval_governor(Some(1), &g).status, Status::Warn);
        let g = vec![(0, "performance".to_owned()), (1, "performance".to_owned())];
        assert_eq!(eval_governor(Some(1), &g).status, Status::Pass);
    }

    #[test]
    fn when_sibling_is_busy_expect_warn_and_isolated_expect_pass() {
        assert_eq!(eval_smt(Some(1), Some("1"), Some("")).status, Status::Pass);
        assert_eq!(
            eval_smt(Some(1), Some("1,5"), Some("1")).status,
            Status::Warn
        );
        assert_eq!(
            eval_smt(Some(1), Some("1,5"), Some("1,5")).status,
            Status::Pass
        );
        assert_eq!(
            eval_smt(Some(1), Some("1-2"), Some("1")).status,
            Status::Warn
        );
    }

    #[test]
    fn when_irqs_are_delivered_to_controller_core_expect_warn() {
        let irqs = Ok(vec![
            IrqRoute {
                irq: 24,
                affinity: vec![0, 1],
                effective: Some(vec![0]),
            },
            IrqRoute {
                irq: 25,
                affinity: vec![0, 1],
                effective: Some(vec![1]),
            },
        ]);
        let c = eval_irq_affinity(Some(1), &irqs, Some("1"), false);
        assert_eq!(c.status, Status::Warn);
        assert!(c.found.contains("1 delivered to core 1 (25)"));
        let irqs_ok = Ok(vec![IrqRoute {
            irq: 24,
            affinity: vec![0],
            effective: None,
        }]);
        assert_eq!(
            eval_irq_affinity(Some(1), &irqs_ok, Some("1"), false).status,
            Status::Pass
        );
        assert_eq!(
            eval_irq_affinity(Some(1), &irqs_ok, Some("3"), false).status,
            Status::Warn
        );
    }

    #[test]
    fn when_dma_latency_is_denied_expect_fail() {
        assert_eq!(eval_dma_latency(DmaAccess::Writable).status, Status::Pass);
        assert_eq!(eval_dma_latency(DmaAccess::Denied).status, Status::Fail);
        assert_eq!(eval_dma_latency(DmaAccess::Missing).status, Status::Warn);
    }

    #[test]
    fn when_thp_is_always_expect_warn() {
        assert_eq!(
            eval_thp(Some("[always] madvise never")).status,
            Status::Warn
        );
        assert_eq!(
            eval_thp(Some("always [madvise] never")).status,
            Status::Pass
        );
        assert_eq!(
            eval_thp(Some("always madvise [never]")).status,
            Status::Pass
        );
        assert_eq!(eval_thp(None).status, Status::Pass);
    }

    #[test]
    fn when_clocksource_is_hpet_expect_warn() {
        assert_eq!(
            eval_clocksource(Some("tsc"), Some("tsc hpet")).status,
            Status::Pass
        );
        assert_eq!(
            eval_clocksource(Some("hpet"), Some("tsc hpet")).status,
            Status::Warn
        );
        assert_eq!(eval_clocksource(None, None).status, Status::Warn);
    }

    #[test]
    fn when_checks_run_on_this_machine_expect_every_check_once_with_reason() {
        let sut = checks(Some(0));
        let mut ids: Vec<&str> = sut.iter().map(|c| c.id.as_str()).collect();
        let n = ids.len();
        ids.dedup();
        assert_eq!(ids.len(), n);
        assert_eq!(n, 13);
        assert!(
            sut.iter()
                .all(|c| !c.reason.is_empty() && !c.found.is_empty())
        );
        let json = serde_json::to_string(&sut);
        assert!(json.is_ok());
    }

    #[test]
    fn when_deploy_example_config_is_loaded_expect_valid_realtime_targets() {
        let cfg = StackConfig::from_toml_str(
            include_str!("../../../deploy/stack.example.toml"),
            Some("deploy/stack.example.toml"),
        );
        let targets = cfg.map(|c| Targets::from_realtime(&c.realtime));
        assert_eq!(
            targets.map_err(|e| e.to_string()),
            Ok(Targets {
                controller_core: Some(1),
                highest_priority: 85,
                lock_memory: true,
            })
        );
    }

    #[test]
    fn when_summary_counts_expect_one_per_grade() {
        let sut = vec![
            Check::new("a", Status::Pass, "x", "y"),
            Check::new("b", Status::Warn, "x", "y"),
            Check::new("c", Status::Fail, "x", "y"),
            Check::new("d", Status::Fail, "x", "y"),
        ];
        assert_eq!(
            Summary::of(&sut),
            Summary {
                pass: 1,
                warn: 1,
                fail: 2
            }
        );
        let text = render_text(
            &sut,
            &Targets {
                controller_core: Some(1),
                highest_priority: 85,
                lock_memory: true,
            },
            false,
        );
        assert!(text.contains("NOT ready"));
    }
}
