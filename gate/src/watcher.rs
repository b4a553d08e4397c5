//! The supervisor's process watcher: a non-real-time thread that sleeps until a process of the
//! stack dies and hands each death to the gate through a bounded lock-free channel.
//!
//! # Events, not polling
//!
//! - The children: one pidfd each (`pidfd_open(2)`, Linux 5.3 or later); a pidfd becomes
//!   readable when its process exits. The thread sleeps in one `poll(2)` on the pidfds and an
//!   eventfd that ends it, so it wakes for a death (then reaps the child, whose exit status
//!   makes the message) or for its stop, nothing else.
//! - Peers that are not children (`--plant external`: the plant): iceoryx2's dead-node listing
//!   for their roles, every [`NODE_CHECK_INTERVAL_MS`] (a process killed with -9 leaves its node
//!   dead; a listing allocates, ~190 allocations, and lists files: here only, never on the
//!   gate). Without such peers the `poll` has no timeout at all.
//!
//! The thread allocates nothing after its set-up (the death messages are written into
//! buffers reserved then; only a dead-node listing allocates): `with_watcher`'s
//! [`WatcherStats`] counts its wake-ups and, when asked, its allocations
//! (`gate/tests/watcher_alloc.rs`). The gate only does a `try_recv` on the channel
//! (`std::sync::mpsc::sync_channel`, array-backed: no allocation, no lock). The watcher thread is
//! created before the gate's thread takes SCHED_FIFO and its core, so it stays an ordinary
//! thread.
//!
//! Measured (`cargo run --release -p supervisor --example death_reaction`, docs/BENCHMARKS.md,
//! loaded dev VM): kill -9 -> death available to the gate, p50 / p90 0.96-1.12 / 1.43-1.75 ms
//! before (waitpid every 1 ms), 0.50-0.57 / 0.75-0.87 ms with pidfds, of which 0.37-0.38 ms is
//! the kernel tearing the process down.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use delta_core::safety::limiter::FaultReason;
use delta_ipc::Role;

use crate::process::{ChildExit, Proc, ProcessDeath, Watch};

/// How often iceoryx2's nodes are listed for dead peers that are not children, ms.
pub const NODE_CHECK_INTERVAL_MS: u64 = 100;

/// While the channel to the gate is full, the watcher tries again this often, ms.
const RETRY_FULL_MS: i32 = 1;

/// Capacity of the channel to the gate (more than there are processes to die).
const CHANNEL_CAPACITY: usize = 8;

/// Reserved bytes of each death message (`"controller exited: signal: 9 (SIGKILL) (core
/// dumped)"` and the like fit many times over).
const DETAIL_CAPACITY: usize = 160;

/// What the watcher watches besides the children, and how.
#[derive(Debug, Clone, Default)]
pub struct WatchPlan {
    /// The instance (the node names of the peers are `<instance>.<role>`).
    pub instance: String,
    /// Peers that are not children, watched through iceoryx2's dead-node listing (the
    /// plant with `--plant external`).
    pub external: Vec<Role>,
    /// Pin the watcher thread there (realtime: the plant's / housekeeping core, never the
    /// controller's: on a kernel without full preemption its system calls would delay the
    /// controller's wake-up). `None`: anywhere.
    pub core: Option<usize>,
    /// Count the watcher thread's allocations after its set-up (`delta_rt::alloc_count`; the
    /// counter is process-wide: only in a process where no other thread is armed, e.g. a test
    /// or the `death_reaction` example, never in `supervisor run`, whose gate is armed).
    pub count_allocations: bool,
    /// Remove the iceoryx2 resources of a child that did not end by itself (SIGKILL, a
    /// crash), once it is reaped. Lockstep runs need it: their publishers retry until
    /// delivered, and a dead subscriber's full queue would block them for good. It allocates
    /// (iceoryx2 lists the nodes), on this non-real-time thread only and only on such a death.
    pub cleanup_after_abnormal_exit: bool,
}

/// What the watcher thread did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WatcherStats {
    /// Returns from `poll` (deaths, node checks, the stop, interruptions).
    pub wakeups: u64,
    /// Deaths handed to the gate.
    pub deaths: u64,
    /// iceoryx2 dead-node listings made.
    pub node_checks: u64,
    /// Allocations of the watcher thread after its set-up, when counted
    /// ([`WatchPlan::count_allocations`] and the counting allocator installed).
    pub allocations: Option<u64>,
}

/// The gate's end of the channel.
struct ChannelWatch {
    rx: Receiver<ProcessDeath>,
}

impl Watch for ChannelWatch {
    fn poll(&mut self) -> Option<ProcessDeath> {
        self.rx.try_recv().ok()
    }
}

/// The fault a death of `role` is.
fn reason_of(role: Role) -> Option<FaultReason> {
    match role {
        Role::Controller => Some(FaultReason::ControllerDead),
        Role::Plant => Some(FaultReason::PlantDead),
        Role::Recorder => Some(FaultReason::RecorderDead),
        Role::Supervisor | Role::Probe => None,
    }
}

/// A pidfd of the child `pid` (close-on-exec).
fn pidfd_open(pid: u32) -> io::Result<OwnedFd> {
    // SAFETY: pidfd_open(2) takes a pid and flags and returns a new descriptor or -1.
    let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
    if fd < 0 {
        let e = io::Error::last_os_error();
        return Err(io::Error::new(
            e.kind(),
            format!("pidfd_open({pid}): {e} (the watcher needs Linux 5.3 or later)"),
        ));
    }
    // SAFETY: a new descriptor, owned by nobody else.
    Ok(unsafe { OwnedFd::from_raw_fd(fd as RawFd) })
}

/// An eventfd that ends the watcher's `poll` when written.
fn stop_eventfd() -> io::Result<OwnedFd> {
    // SAFETY: eventfd(2) returns a new descriptor or -1.
    let fd = unsafe { libc::eventfd(0, libc::EFD_CLOEXEC) };
    if fd < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: a new descriptor, owned by nobody else.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

/// Writes the eventfd on drop: the watcher stops even when the gate's closure panics.
struct StopOnDrop<'a>(&'a OwnedFd);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        let one: u64 = 1;
        // SAFETY: an 8-byte write from a live u64 to the eventfd we own.
        unsafe {
            libc::write(
                self.0.as_raw_fd(),
                (&raw const one).cast::<libc::c_void>(),
                core::mem::size_of::<u64>(),
            );
        }
    }
}

/// The roles in `roles` whose node of `instance` iceoryx2 lists as dead (allocates).
fn dead_nodes_of(instance: &str, roles: &[Role], dead: &mut [bool]) {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    let _ = Node::<ipc::Service>::list(delta_ipc::services::iceoryx_config(), |state| {
        if let NodeState::Dead(view) = &state
            && let Some(details) = view.details()
        {
            let name = details.name().as_str();
            let role = name
                .strip_prefix(instance)
                .and_then(|r| r.strip_prefix('.'));
            for (i, r) in roles.iter().enumerate() {
                if role == Some(r.as_str()) {
                    dead[i] = true;
                }
            }
        }
        CallbackProgression::Continue
    });
}

/// The watcher thread's state, all of it reserved before the loop.
struct Watcher<'a> {
    procs: &'a mut [Proc],
    /// `pollfd`s: `[0]` the stop eventfd, `[1 + i]` the pidfd of `procs[i]` (`fd = -1`: not
    /// watched any more, or never: already exited).
    fds: Vec<libc::pollfd>,
    /// A message buffer per child, then per external peer.
    details: Vec<String>,
    pending: VecDeque<ProcessDeath>,
    plan: &'a WatchPlan,
    /// External peers already reported dead.
    reported: Vec<bool>,
    dead_now: Vec<bool>,
    stats: WatcherStats,
}

impl Watcher<'_> {
    /// The child `i` exited (its pidfd is readable): reap it and queue its death.
    fn on_exit(&mut self, i: usize) {
        self.fds[1 + i].fd = -1;
        let p = &mut self.procs[i];
        // A readable pidfd means the process has exited: this wait returns at once.
        let exit = ChildExit::from_wait(p.child.wait());
        p.exited = Some(exit);
        if self.plan.cleanup_after_abnormal_exit && !exit.success() {
            // A process that did not end by itself (SIGKILL, a crash) left its iceoryx2 ports
            // behind: in lockstep a publisher retries until delivered, and a dead subscriber's
            // full queue would block it for good. Removing the dead node's resources releases
            // it (this thread is not real-time; the gate is what waits).
            let _ = delta_ipc::services::cleanup_dead_nodes();
        }
        let Some(reason) = reason_of(p.role) else {
            return;
        };
        let mut detail = std::mem::take(&mut self.details[i]);
        detail.clear();
        let _ = write!(detail, "{} exited: {exit}", p.role.as_str());
        self.pending.push_back(ProcessDeath {
            reason,
            detail,
            finished: exit.success(),
            exit: exit.numbers(),
        });
    }

    /// Lists iceoryx2's nodes for the external peers; queues each newly dead one.
    fn check_nodes(&mut self) {
        self.stats.node_checks += 1;
        self.dead_now.fill(false);
        dead_nodes_of(&self.plan.instance, &self.plan.external, &mut self.dead_now);
        for (j, role) in self.plan.external.iter().enumerate() {
            if !self.dead_now[j] || self.reported[j] {
                continue;
            }
            self.reported[j] = true;
            let Some(reason) = reason_of(*role) else {
                continue;
            };
            let mut detail = std::mem::take(&mut self.details[self.procs.len() + j]);
            detail.clear();
            let _ = write!(
                detail,
                "the {} node of this instance is dead",
                role.as_str()
            );
            self.pending.push_back(ProcessDeath {
                reason,
                detail,
                finished: false,
                // An external peer: not our child, its exit is unknown.
                exit: Default::default(),
            });
        }
    }

    /// Hands the queued deaths to the gate; false when the gate's end is gone.
    fn flush(&mut self, tx: &SyncSender<ProcessDeath>) -> bool {
        while let Some(d) = self.pending.pop_front() {
            match tx.try_send(d) {
                Ok(()) => self.stats.deaths += 1,
                Err(TrySendError::Full(d)) => {
                    self.pending.push_front(d);
                    return true;
                }
                Err(TrySendError::Disconnected(_)) => return false,
            }
        }
        true
    }

    fn run(&mut self, tx: &SyncSender<ProcessDeath>) {
        let node_interval = Duration::from_millis(NODE_CHECK_INTERVAL_MS);
        let mut next_node_check = Instant::now() + node_interval;
        loop {
            let timeout_ms: i32 = if !self.pending.is_empty() {
                RETRY_FULL_MS
            } else if self.plan.external.is_empty() {
                -1
            } else {
                let left = next_node_check.saturating_duration_since(Instant::now());
                i32::try_from(left.as_millis()).unwrap_or(i32::MAX)
            };
            // SAFETY: `fds` is a live array of `fds.len()` pollfds.
            let n = unsafe {
                libc::poll(
                    self.fds.as_mut_ptr(),
                    self.fds.len() as libc::nfds_t,
                    timeout_ms,
                )
            };
            self.stats.wakeups += 1;
            if n < 0 {
                let e = io::Error::last_os_error();
                if e.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                // Not expected (the descriptors are ours): do not spin on it.
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
            if self.fds[0].revents != 0 {
                return;
            }
            for i in 0..self.procs.len() {
                if self.fds[1 + i].fd >= 0 && self.fds[1 + i].revents != 0 {
                    self.on_exit(i);
                }
            }
            if !self.plan.external.is_empty() && Instant::now() >= next_node_check {
                self.check_nodes();
                next_node_check = Instant::now() + node_interval;
            }
            if !self.flush(tx) {
                return;
            }
        }
    }
}

/// Runs `f` with a [`Watch`] fed by a watcher thread that sleeps until one of `procs` exits
/// (pidfds) or, for the peers of [`WatchPlan::external`], checks iceoryx2's dead nodes every
/// [`NODE_CHECK_INTERVAL_MS`]. Each death is handed over once; the thread reaps the child
/// and sets its [`Proc::exited`]. The thread is stopped (an eventfd) and joined when `f`
/// returns or panics.
///
/// # Errors
/// A pidfd or the eventfd could not be created (Linux before 5.3), or the thread could not
/// be started.
pub fn with_watcher<R>(
    procs: &mut [Proc],
    plan: &WatchPlan,
    f: impl FnOnce(&mut dyn Watch) -> R,
) -> io::Result<(R, WatcherStats)> {
    let stop = stop_eventfd()?;
    let mut pidfds = Vec::with_capacity(procs.len());
    let mut fds = Vec::with_capacity(1 + procs.len());
    fds.push(libc::pollfd {
        fd: stop.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    });
    for p in procs.iter() {
        let fd = if p.exited.is_none() {
            let pidfd = pidfd_open(p.child.id())?;
            let raw = pidfd.as_raw_fd();
            pidfds.push(pidfd);
            raw
        } else {
            -1
        };
        fds.push(libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        });
    }
    let n_details = procs.len() + plan.external.len();
    let mut watcher = Watcher {
        procs,
        fds,
        details: (0..n_details)
            .map(|_| String::with_capacity(DETAIL_CAPACITY))
            .collect(),
        pending: VecDeque::with_capacity(n_details),
        plan,
        reported: vec![false; plan.external.len()],
        dead_now: vec![false; plan.external.len()],
        stats: WatcherStats::default(),
    };
    let (tx, rx) = sync_channel(CHANNEL_CAPACITY);
    std::thread::scope(|scope| {
        let handle = std::thread::Builder::new()
            .name("delta-watcher".into())
            .spawn_scoped(scope, move || {
                if let Some(id) = plan.core {
                    // Best effort: a refused pinning leaves the thread free (as `None`).
                    let _ = core_affinity::set_for_current(core_affinity::CoreId { id });
                }
                if plan.count_allocations {
                    delta_rt::alloc_count::arm();
                }
                watcher.run(&tx);
                if plan.count_allocations {
                    watcher.stats.allocations = delta_rt::alloc_count::disarm();
                }
                drop(pidfds);
                watcher.stats
            })?;
        let r = {
            let _stop = StopOnDrop(&stop);
            f(&mut ChannelWatch { rx })
        };
        let stats = handle.join().unwrap_or_default();
        Ok((r, stats))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::{Command, Stdio};

    fn proc_of(role: Role, script: &str) -> Proc {
        let child = Command::new("sh")
            .args(["-c", script])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .expect("spawn sh");
        Proc {
            role,
            child,
            exited: None,
        }
    }

    fn kill_all(procs: &mut [Proc]) {
        for p in procs.iter_mut().filter(|p| p.exited.is_none()) {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }

    fn plan() -> WatchPlan {
        WatchPlan {
            instance: "watcher-unit".into(),
            ..WatchPlan::default()
        }
    }

    /// Polls `w` until `n` deaths arrived or 5 s passed.
    fn receive(w: &mut dyn Watch, n: usize) -> Vec<ProcessDeath> {
        let start = Instant::now();
        let mut got = Vec::new();
        while got.len() < n && start.elapsed() < Duration::from_secs(5) {
            match w.poll() {
                Some(d) => got.push(d),
                None => std::thread::sleep(Duration::from_millis(1)),
            }
        }
        got
    }

    #[test]
    fn when_a_child_exits_expect_the_gate_side_to_receive_it_once_with_its_status() {
        let mut procs = vec![
            proc_of(Role::Controller, "sleep 0.05; exit 3"),
            proc_of(Role::Plant, "sleep 30"),
        ];
        let (got, stats) = with_watcher(&mut procs, &plan(), |w| {
            let mut got = receive(w, 1);
            // No second report of the same death.
            std::thread::sleep(Duration::from_millis(30));
            while let Some(d) = w.poll() {
                got.push(d);
            }
            got
        })
        .expect("watcher");
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!(got[0].reason, FaultReason::ControllerDead);
        assert_eq!(got[0].detail, "controller exited: exit status: 3");
        assert!(!got[0].finished);
        assert!(matches!(procs[0].exited, Some(ChildExit::Status(s)) if s.code() == Some(3)));
        assert!(procs[1].exited.is_none());
        assert_eq!(stats.deaths, 1);
        // Woken by the death and the stop only (an interrupted poll may add one).
        assert!(stats.wakeups <= 3, "{stats:?}");
        assert_eq!(stats.node_checks, 0);
        kill_all(&mut procs);
    }

    #[test]
    fn when_nothing_dies_expect_nothing_and_the_thread_stopped_at_once() {
        let mut procs = vec![proc_of(Role::Plant, "sleep 30")];
        let (got, stats) = with_watcher(&mut procs, &plan(), |w| {
            std::thread::sleep(Duration::from_millis(10));
            (w.poll(), Instant::now())
        })
        .expect("watcher");
        // From the gate's side returning to the watcher joined: the stop's eventfd wakes its
        // poll, which has no timeout here (without it the join would never return). Loose: a
        // stall of this shared VM's host is tens of ms.
        let stopping = got.1.elapsed();
        assert!(got.0.is_none());
        assert!(stopping < Duration::from_secs(2), "{stopping:?}");
        // Woken by the stop only (an interrupted poll may add one).
        assert!(stats.wakeups <= 2, "{stats:?}");
        kill_all(&mut procs);
    }

    #[test]
    fn when_more_die_than_the_channel_holds_expect_every_death_delivered() {
        let mut procs: Vec<Proc> = (0..12).map(|_| proc_of(Role::Recorder, "exit 0")).collect();
        let (got, stats) = with_watcher(&mut procs, &plan(), |w| {
            // Let all of them die before the gate reads anything: the channel fills up.
            std::thread::sleep(Duration::from_millis(300));
            receive(w, 12)
        })
        .expect("watcher");
        assert_eq!(got.len(), 12, "{got:?}");
        assert!(
            got.iter()
                .all(|d| d.finished && d.detail == "recorder exited: exit status: 0")
        );
        assert_eq!(stats.deaths, 12);
        assert!(procs.iter().all(|p| p.exited.is_some()));
    }

    #[test]
    fn when_the_gate_side_panics_expect_the_watcher_stopped_and_joined() {
        let mut procs = vec![proc_of(Role::Plant, "sleep 30")];
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            with_watcher(&mut procs, &plan(), |_| panic!("gate failed"))
        }));
        assert!(r.is_err());
        kill_all(&mut procs);
    }

    #[test]
    fn when_an_external_peer_is_watched_expect_node_checks_at_the_interval() {
        let mut procs: Vec<Proc> = Vec::new();
        let plan = WatchPlan {
            external: vec![Role::Plant],
            ..plan()
        };
        let start = Instant::now();
        let (got, stats) = with_watcher(&mut procs, &plan, |w| {
            std::thread::sleep(Duration::from_millis(350));
            w.poll()
        })
        .expect("watcher");
        // Bounds from the time the watcher ran (measured around it, not assumed): a check is
        // at least NODE_CHECK_INTERVAL_MS after the thread's start and after the one before,
        // so there are at most elapsed / interval of them; and at least one in 350 ms unless
        // the host kept the thread off a CPU for 250 ms.
        let elapsed = start.elapsed();
        let most = elapsed.as_millis() as u64 / NODE_CHECK_INTERVAL_MS;
        assert!(got.is_none(), "no node of this instance, none dead");
        assert!(
            (1..=most).contains(&stats.node_checks),
            "{stats:?} in {elapsed:?} (at most {most})"
        );
    }
}
