//! Real-time set-up of a process: SCHED_FIFO, core pinning, `mlockall`, and holding
//! `/dev/cpu_dma_latency` at 0 (docs/PLATFORM.md: it cuts cross-core wake-up latency a lot).
//!
//! Each step reports what was actually obtained ([`RtObtained`]); a step that fails is a
//! warning (logged once, at set-up, never in the loop) unless `require` is set, in which case
//! it is an error. Call [`setup_realtime`] on the thread that runs the loop, before the loop.

use std::fs::File;
use std::io::Write;

use thiserror::Error;

/// What a process asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtRequest {
    /// Core to pin the calling thread to.
    pub core: Option<usize>,
    /// SCHED_FIFO priority (1-99); `None` keeps the normal scheduler.
    pub fifo_priority: Option<u8>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: bool,
    /// Write 0 to `/dev/cpu_dma_latency` and keep the file open.
    pub hold_dma_latency: bool,
    /// Fail instead of warning.
    pub require: bool,
}

impl RtRequest {
    /// Nothing at all (lockstep runs and tests).
    pub const NONE: RtRequest = RtRequest {
        core: None,
        fifo_priority: None,
        lock_memory: false,
        hold_dma_latency: false,
        require: false,
    };
}

/// A real-time setting that could not be obtained while `require` was set.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum RtError {
    /// Pinning failed.
    #[error("cannot pin to core {core} (cores available: {available})")]
    Pin {
        /// Requested core.
        core: usize,
        /// Number of cores seen.
        available: usize,
    },
    /// SCHED_FIFO failed.
    #[error(
        "cannot set SCHED_FIFO priority {priority}: {reason} (needs root or CAP_SYS_NICE / rtprio limit)"
    )]
    Fifo {
        /// Requested priority.
        priority: u8,
        /// The OS's message.
        reason: String,
    },
    /// `mlockall` failed.
    #[error("mlockall failed: {0} (needs root or a memlock limit)")]
    Mlock(String),
    /// `/dev/cpu_dma_latency` could not be held.
    #[error("cannot hold /dev/cpu_dma_latency at 0: {0}")]
    DmaLatency(String),
}

/// What was obtained. Keep it alive for the whole run: it holds the dma latency file open.
#[derive(Debug, Default)]
pub struct RtObtained {
    /// Core the thread is pinned to.
    pub pinned_core: Option<usize>,
    /// SCHED_FIFO priority obtained.
    pub fifo_priority: Option<u8>,
    /// Memory locked.
    pub memory_locked: bool,
    /// `/dev/cpu_dma_latency` held at 0.
    pub dma_latency_held: bool,
    /// What was asked for and not obtained, one line each (empty when everything worked).
    pub warnings: Vec<String>,
    dma_file: Option<File>,
}

impl RtObtained {
    /// One line for logs and metadata, e.g. `core=1 fifo=80 mlock=yes dma0=yes`.
    pub fn describe(&self) -> String {
        let yn = |b: bool| if b { "yes" } else { "no" };
        format!(
            "core={} fifo={} mlock={} dma0={}",
            self.pinned_core
                .map(|c| c.to_string())
                .unwrap_or_else(|| "free".into()),
            self.fifo_priority
                .map(|p| p.to_string())
                .unwrap_or_else(|| "no".into()),
            yn(self.memory_locked),
            yn(self.dma_latency_held)
        )
    }
}

/// Applies `req` to the calling thread and process. See the module docs.
pub fn setup_realtime(req: &RtRequest) -> Result<RtObtained, RtError> {
    let mut out = RtObtained::default();
    let fail = |out: &mut RtObtained, e: RtError| -> Result<(), RtError> {
        if req.require {
            Err(e)
        } else {
            tracing::warn!("real-time set-up: {e}; continuing without it");
            out.warnings.push(e.to_string());
            Ok(())
        }
    };

    if req.lock_memory {
        // SAFETY: plain syscall on flags.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            out.memory_locked = true;
        } else {
            let e = std::io::Error::last_os_error().to_string();
            fail(&mut out, RtError::Mlock(e))?;
        }
    }

    if let Some(core) = req.core {
        // Checked against the cores on line, not against this thread's current mask: a thread
        // started from one pinned elsewhere (a child of a pinned parent) may still move.
        let online = online_cores();
        let ok = core < online
            && core < libc::CPU_SETSIZE as usize
            && core_affinity::set_for_current(core_affinity::CoreId { id: core });
        if ok {
            out.pinned_core = Some(core);
        } else {
            fail(
                &mut out,
                RtError::Pin {
                    core,
                    available: online,
                },
            )?;
        }
    }

    if let Some(priority) = req.fifo_priority {
        use thread_priority::{
            RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
            set_thread_priority_and_policy, thread_native_id,
        };
        let value: Result<thread_priority::ThreadPriorityValue, String> = priority.try_into();
        match value {
            Err(reason) => fail(&mut out, RtError::Fifo { priority, reason })?,
            Ok(v) => match set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(v),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            ) {
                Ok(()) => out.fifo_priority = Some(priority),
                Err(e) => fail(
                    &mut out,
                    RtError::Fifo {
                        priority,
                        reason: format!("{e:?}"),
                    },
                )?,
            },
        }
    }

    if req.hold_dma_latency {
        match File::options()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .and_then(|mut f| f.write_all(&0i32.to_ne_bytes()).map(|()| f))
        {
            Ok(f) => {
                out.dma_file = Some(f);
                out.dma_latency_held = true;
            }
            Err(e) => fail(&mut out, RtError::DmaLatency(e.to_string()))?,
        }
    }
    Ok(out)
}

/// Cores on line (`sysconf(_SC_NPROCESSORS_ONLN)`, at least 1).
pub fn online_cores() -> usize {
    // SAFETY: plain sysconf.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    usize::try_from(n).unwrap_or(1).max(1)
}

/// A CPU set of every core on line: what a new process should start with.
pub fn all_cores_set() -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is plain data; all zeros is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for c in 0..online_cores().min(libc::CPU_SETSIZE as usize) {
        // SAFETY: c is inside the set.
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    set
}

/// The calling thread's scheduling (policy, priority, cores), restored when dropped: a
/// thread that takes SCHED_FIFO and a core for a while (the supervisor's gate, one run of
/// several in one process) gives them back, so the threads and processes it starts later do
/// not inherit them.
#[derive(Debug)]
pub struct SchedulingGuard {
    policy: libc::c_int,
    param: libc::sched_param,
    cores: libc::cpu_set_t,
}

impl SchedulingGuard {
    /// Saves the calling thread's scheduling.
    pub fn save() -> Self {
        // SAFETY: queries of the calling thread (0) into live, initialised storage.
        unsafe {
            let mut param: libc::sched_param = std::mem::zeroed();
            let policy = libc::sched_getscheduler(0);
            libc::sched_getparam(0, &mut param);
            let mut cores: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut cores) != 0 {
                cores = all_cores_set();
            }
            Self {
                policy: policy.max(libc::SCHED_OTHER),
                param,
                cores,
            }
        }
    }
}

impl Drop for SchedulingGuard {
    fn drop(&mut self) {
        // SAFETY: sets the calling thread's (0) scheduling from values it had.
        unsafe {
            libc::sched_setscheduler(0, self.policy, &self.param);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.cores);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_a_guard_drops_expect_the_threads_cores_and_policy_back() {
        std::thread::spawn(|| {
            let before = SchedulingGuard::save();
            {
                let _g = SchedulingGuard::save();
                // Pin to core 0 (always on line); FIFO only where permitted.
                assert!(core_affinity::set_for_current(core_affinity::CoreId {
                    id: 0
                }));
            }
            let after = SchedulingGuard::save();
            // SAFETY: comparing plain data.
            let same = unsafe { libc::CPU_EQUAL(&before.cores, &after.cores) };
            assert!(same, "the cores are restored");
            assert_eq!(before.policy, after.policy);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn when_pinning_to_a_core_outside_the_threads_mask_expect_it_still_pinned() {
        if online_cores() < 2 {
            return;
        }
        std::thread::spawn(|| {
            // As a child of a parent pinned to core 1: its mask holds core 1 only.
            assert!(core_affinity::set_for_current(core_affinity::CoreId {
                id: 1
            }));
            let sut = setup_realtime(&RtRequest {
                core: Some(0),
                ..RtRequest::NONE
            })
            .unwrap();
            assert_eq!(sut.pinned_core, Some(0), "{:?}", sut.warnings);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn when_nothing_is_requested_expect_nothing_obtained_and_no_warning() {
        let sut = setup_realtime(&RtRequest::NONE).unwrap();
        assert!(sut.warnings.is_empty());
        assert_eq!(sut.describe(), "core=free fifo=no mlock=no dma0=no");
    }

    #[test]
    fn when_core_does_not_exist_and_not_required_expect_a_warning() {
        let req = RtRequest {
            core: Some(10_000),
            ..RtRequest::NONE
        };
        let sut = setup_realtime(&req).unwrap();
        assert_eq!(sut.pinned_core, None);
        assert_eq!(sut.warnings.len(), 1);
    }

    #[test]
    fn when_core_does_not_exist_and_required_expect_an_error() {
        let req = RtRequest {
            core: Some(10_000),
            require: true,
            ..RtRequest::NONE
        };
        assert!(matches!(setup_realtime(&req), Err(RtError::Pin { .. })));
    }
}
