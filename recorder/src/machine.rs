//! Facts about the machine and the build, for the log's metadata record.
//!
//! Read from `/proc` and `/sys` without spawning anything; a fact that cannot be read is
//! written as `"unknown"`, never guessed.

use std::collections::BTreeMap;

/// Git revision of the source tree this binary was built from (`git rev-parse HEAD` at build
/// time, `unknown` outside a repository or before the first commit).
pub const GIT_REVISION: &str = env!("DELTA_GIT_REVISION");

const UNKNOWN: &str = "unknown";

fn read_trimmed(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_owned())
}

/// Whether the running kernel is PREEMPT_RT: the one judgement `supervisor doctor` makes too
/// (`delta_rt::machine::classify_preemption`).
pub use delta_rt::machine::is_preempt_rt;

/// The CPU's model name from `/proc/cpuinfo` text.
pub fn cpu_model(cpuinfo: &str) -> Option<String> {
    cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_owned())
}

/// Machine facts as metadata key-value pairs: `kernel_release`, `kernel_version`,
/// `preempt_rt`, `cpu_model`, `cpu_cores`, `isolated_cores`, `rt_runtime_us`, `hostname`,
/// `git_revision`, `recorder_version`.
pub fn machine_facts() -> BTreeMap<String, String> {
    let release = read_trimmed("/proc/sys/kernel/osrelease");
    let version = read_trimmed("/proc/sys/kernel/version");
    let rt_flag = read_trimmed("/sys/kernel/realtime");
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| cpu_model(&t));
    let cores = std::thread::available_parallelism()
        .map(|n| n.get().to_string())
        .unwrap_or_else(|_| UNKNOWN.into());
    let mut m = BTreeMap::new();
    let or_unknown = |v: Option<String>| v.unwrap_or_else(|| UNKNOWN.into());
    m.insert(
        "preempt_rt".into(),
        is_preempt_rt(rt_flag.as_deref(), version.as_deref()).to_string(),
    );
    m.insert("kernel_release".into(), or_unknown(release));
    m.insert("kernel_version".into(), or_unknown(version));
    m.insert("cpu_model".into(), or_unknown(cpu));
    m.insert("cpu_cores".into(), cores);
    m.insert(
        "isolated_cores".into(),
        read_trimmed("/sys/devices/system/cpu/isolated")
            .map(|s| if s.is_empty() { "none".into() } else { s })
            .unwrap_or_else(|| UNKNOWN.into()),
    );
    m.insert(
        "rt_runtime_us".into(),
        or_unknown(read_trimmed("/proc/sys/kernel/sched_rt_runtime_us")),
    );
    m.insert(
        "hostname".into(),
        or_unknown(read_trimmed("/proc/sys/kernel/hostname")),
    );
    m.insert("git_revision".into(), GIT_REVISION.into());
    m.insert(
        "recorder_version".into(),
        env!("CARGO_PKG_VERSION").to_owned(),
    );
    m
}

/// Scheduling of one thread as the kernel reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ThreadSched {
    /// Thread id.
    pub tid: u32,
    /// Thread name (`comm`).
    pub name: String,
    /// `SCHED_OTHER`, `SCHED_FIFO`, `SCHED_RR`, ...
    pub policy: &'static str,
    /// Real-time priority (0 for normal threads).
    pub rt_priority: u32,
    /// CPUs the thread may run on (`Cpus_allowed_list`).
    pub cpus_allowed: String,
}

fn policy_name(p: u32) -> &'static str {
    match p {
        0 => "SCHED_OTHER",
        1 => "SCHED_FIFO",
        2 => "SCHED_RR",
        3 => "SCHED_BATCH",
        5 => "SCHED_IDLE",
        6 => "SCHED_DEADLINE",
        _ => "unknown",
    }
}

/// Parses `/proc/<pid>/task/<tid>/stat`: (name, rt_priority, policy).
pub fn parse_task_stat(stat: &str) -> Option<(String, u32, &'static str)> {
    let open = stat.find('(')?;
    let close = stat.rfind(')')?;
    let name = stat.get(open + 1..close)?.to_owned();
    let rest: Vec<&str> = stat.get(close + 1..)?.split_whitespace().collect();
    // Field n of proc(5) is rest[n - 3]: rt_priority is field 40, policy field 41.
    let prio = rest.get(37)?.parse().ok()?;
    let policy = policy_name(rest.get(38)?.parse().ok()?);
    Some((name, prio, policy))
}

/// The scheduling every thread of process `pid` actually has, read from `/proc`.
pub fn process_sched(pid: u32) -> Vec<ThreadSched> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for e in dir.flatten() {
        let Ok(tid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let base = format!("/proc/{pid}/task/{tid}");
        let Some((name, rt_priority, policy)) = std::fs::read_to_string(format!("{base}/stat"))
            .ok()
            .and_then(|s| parse_task_stat(&s))
        else {
            continue;
        };
        let cpus_allowed = std::fs::read_to_string(format!("{base}/status"))
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("Cpus_allowed_list:"))
                    .map(|l| l["Cpus_allowed_list:".len()..].trim().to_owned())
            })
            .unwrap_or_else(|| UNKNOWN.into());
        out.push(ThreadSched {
            tid,
            name,
            policy,
            rt_priority,
            cpus_allowed,
        });
    }
    out.sort_by_key(|t| t.tid);
    out
}

/// Metadata entries describing the scheduling process `pid` obtained: one entry per thread
/// (`thread.<tid>`), plus `pid` and `vm_locked_kb` (memory locked by `mlockall`).
pub fn sched_metadata(pid: u32) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("pid".into(), pid.to_string());
    for t in process_sched(pid) {
        m.insert(
            format!("thread.{}", t.tid),
            format!(
                "{} {} priority {} cpus {}",
                t.name, t.policy, t.rt_priority, t.cpus_allowed
            ),
        );
    }
    let locked = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmLck:")).map(|l| {
                l["VmLck:".len()..]
                    .trim()
                    .trim_end_matches("kB")
                    .trim()
                    .to_owned()
            })
        })
        .unwrap_or_else(|| UNKNOWN.into());
    m.insert("vm_locked_kb".into(), locked);
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_version_says_preempt_rt_expect_true() {
        assert!(is_preempt_rt(None, Some("#1 SMP PREEMPT_RT Fri")));
        assert!(is_preempt_rt(Some("1\n"), None));
        assert!(!is_preempt_rt(None, Some("#1 SMP PREEMPT_DYNAMIC @0")));
        assert!(!is_preempt_rt(Some("0"), None));
    }

    #[test]
    fn when_cpuinfo_has_model_name_expect_it() {
        let text = "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Processor\n";
        assert_eq!(
            cpu_model(text).as_deref(),
            Some("Intel(R) Xeon(R) Processor")
        );
        assert_eq!(cpu_model("nothing"), None);
    }

    #[test]
    fn when_task_stat_is_parsed_expect_priority_and_policy() {
        let mut fields = vec!["S"; 39];
        fields[37] = "80";
        fields[38] = "1";
        let stat = format!("1234 (ctrl loop) {}", fields.join(" "));
        assert_eq!(
            parse_task_stat(&stat),
            Some(("ctrl loop".to_owned(), 80, "SCHED_FIFO"))
        );
    }

    #[test]
    fn when_own_process_is_read_expect_at_least_one_thread() {
        let m = sched_metadata(std::process::id());
        assert!(m.keys().any(|k| k.starts_with("thread.")), "{m:?}");
    }

    #[test]
    fn machine_facts_name_every_key() {
        let m = machine_facts();
        for k in [
            "preempt_rt",
            "kernel_release",
            "cpu_model",
            "cpu_cores",
            "git_revision",
        ] {
            assert!(m.contains_key(k), "{k}");
        }
    }
}
