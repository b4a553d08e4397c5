//! Facts about the machine that more than one tool judges: one function decides each, so
//! `supervisor doctor` and the recorder's metadata never disagree.
//!
//! - [`classify_preemption`]: how preemptible the running kernel is, from `/sys/kernel/realtime`,
//!   `uname -v`, and for PREEMPT_DYNAMIC kernels the current mode; [`is_preempt_rt`] is its
//!   yes / no for the log's `preempt_rt` key.
//! - the parsers it needs (kernel command line, sysfs choices, the boot log), and
//!   [`kernel_log`], the only system call here.
//!
//! Pure functions on the text read, so they are unit-tested on sample strings; reading the
//! files is the caller's (doctor's gather step, the recorder's metadata).

/// The kernel's log buffer (what `dmesg` shows), if this process may read it
/// (`CAP_SYSLOG`, or `kernel.dmesg_restrict = 0`).
pub fn kernel_log() -> Option<String> {
    const SYSLOG_ACTION_READ_ALL: libc::c_int = 3;
    const SYSLOG_ACTION_SIZE_BUFFER: libc::c_int = 10;
    // SAFETY: SIZE_BUFFER ignores the buffer argument.
    let size = unsafe { libc::klogctl(SYSLOG_ACTION_SIZE_BUFFER, std::ptr::null_mut(), 0) };
    let size = usize::try_from(size)
        .ok()
        .filter(|&n| n > 0 && n <= 1 << 26)?;
    let mut buf = vec![0u8; size];
    let len = libc::c_int::try_from(buf.len()).ok()?;
    // SAFETY: `buf` is writable for `len` bytes; the kernel writes at most that many.
    let n = unsafe { libc::klogctl(SYSLOG_ACTION_READ_ALL, buf.as_mut_ptr().cast(), len) };
    let n = usize::try_from(n).ok()?;
    buf.truncate(n.min(size));
    Some(String::from_utf8_lossy(&buf).into_owned())
}

/// The value of `key=` on a kernel command line (the last one wins, as in the kernel).
pub fn cmdline_param<'a>(cmdline: &'a str, key: &str) -> Option<&'a str> {
    cmdline
        .split_whitespace()
        .take_while(|w| *w != "--")
        .filter_map(|w| w.split_once('='))
        .filter(|(k, _)| *k == key)
        .map(|(_, v)| v)
        .last()
}

/// The selected choice of a sysfs multiple-choice file: `always [madvise] never` ->
/// `madvise`; the parenthesised one of debugfs' `none voluntary (full) lazy` -> `full`.
pub fn parse_selected_choice(text: &str) -> Option<&str> {
    text.split_whitespace().find_map(|w| {
        w.strip_prefix('[')
            .and_then(|w| w.strip_suffix(']'))
            .or_else(|| w.strip_prefix('(').and_then(|w| w.strip_suffix(')')))
    })
}

/// How preemptible the running kernel is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preemption {
    /// PREEMPT_RT.
    Rt,
    /// Fully preemptible (`PREEMPT`, or `PREEMPT_DYNAMIC` in `full` mode).
    Full,
    /// `PREEMPT_LAZY` / dynamic `lazy`.
    Lazy,
    /// Voluntary or no preemption.
    NoneOrVoluntary,
    /// `PREEMPT_DYNAMIC` whose current mode could not be read.
    DynamicUnknown,
}

/// The mode of the last `Dynamic Preempt: <mode>` line of the kernel log (printed at boot by
/// PREEMPT_DYNAMIC kernels).
pub fn parse_dynamic_preempt_log(log: &str) -> Option<&str> {
    log.lines()
        .filter_map(|l| l.split_once("Dynamic Preempt:").map(|(_, m)| m.trim()))
        .filter_map(|m| m.split_whitespace().next())
        .next_back()
}

/// Classifies the kernel from `/sys/kernel/realtime`, `uname -v`, and for PREEMPT_DYNAMIC
/// kernels the current mode: debugfs `sched/preempt` first (it follows run-time changes),
/// then the mode the kernel logged at boot, then the command line's `preempt=`.
pub fn classify_preemption(
    realtime_flag: Option<&str>,
    version: Option<&str>,
    dynamic_mode: Option<&str>,
    boot_log_mode: Option<&str>,
    cmdline: Option<&str>,
) -> Preemption {
    if realtime_flag.is_some_and(|s| s.trim() == "1") {
        return Preemption::Rt;
    }
    let tokens: Vec<&str> = version.unwrap_or("").split_whitespace().collect();
    if tokens.contains(&"PREEMPT_RT") {
        return Preemption::Rt;
    }
    let mode_from = |m: &str| match m {
        "full" => Some(Preemption::Full),
        "lazy" => Some(Preemption::Lazy),
        "none" | "voluntary" => Some(Preemption::NoneOrVoluntary),
        _ => None,
    };
    if tokens.contains(&"PREEMPT_DYNAMIC") {
        let debugfs = dynamic_mode
            .and_then(parse_selected_choice)
            .and_then(mode_from);
        let logged = boot_log_mode.and_then(mode_from);
        let arg = cmdline
            .and_then(|c| cmdline_param(c, "preempt"))
            .and_then(mode_from);
        return debugfs
            .or(logged)
            .or(arg)
            .unwrap_or(Preemption::DynamicUnknown);
    }
    if tokens.contains(&"PREEMPT_LAZY") {
        Preemption::Lazy
    } else if tokens.contains(&"PREEMPT") {
        Preemption::Full
    } else {
        Preemption::NoneOrVoluntary
    }
}

/// Whether the running kernel is PREEMPT_RT (the log's `preempt_rt`): [`classify_preemption`]
/// on `/sys/kernel/realtime` and the kernel's version string (`uname -v`), the only two facts
/// that can make it [`Preemption::Rt`].
pub fn is_preempt_rt(realtime_flag: Option<&str>, kernel_version: Option<&str>) -> bool {
    classify_preemption(realtime_flag, kernel_version, None, None, None) == Preemption::Rt
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_version_has_the_preempt_rt_token_expect_rt() {
        assert!(is_preempt_rt(None, Some("#1 SMP PREEMPT_RT Fri")));
        assert!(is_preempt_rt(Some("1\n"), None));
        assert!(!is_preempt_rt(None, Some("#1 SMP PREEMPT_DYNAMIC @0")));
        assert!(!is_preempt_rt(Some("0"), None));
    }

    #[test]
    fn when_preempt_rt_is_only_part_of_a_word_expect_doctor_and_metadata_agree_it_is_not_rt() {
        // The recorder used to match the substring, doctor the token: they disagreed here.
        let v = Some("#1 SMP NO_PREEMPT_RT_PATCH");
        assert!(!is_preempt_rt(None, v));
        assert_ne!(
            classify_preemption(None, v, None, None, None),
            Preemption::Rt
        );
    }
}
