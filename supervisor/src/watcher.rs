//! The supervisor's process watcher: a non-real-time thread that asks the other processes how
//! they are (the launcher's `waitpid`, iceoryx2's dead-node listing) and hands each death to
//! the gate through a bounded lock-free channel.
//!
//! Listing the iceoryx2 nodes allocates (~190 allocations per call, measured with
//! `delta_ipc/examples/alloc_probe.rs`) and makes system calls whose cost is not bounded, so it
//! has no place in the gate's real-time loop: the gate only does a `try_recv` on the channel
//! (`std::sync::mpsc::sync_channel`, array-backed: no allocation, no lock). The watcher thread is
//! created before the gate's thread takes SCHED_FIFO and its core, so it stays an ordinary
//! thread, free to run on any core.

use core::time::Duration;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

use crate::gate_loop::{ProcessDeath, Watch};

/// How often the watcher asks, ms. A death reaches the gate at most this late (plus the time
/// the watched call takes).
pub const WATCH_INTERVAL_MS: u64 = 1;

/// The gate's end of the channel.
struct ChannelWatch {
    rx: Receiver<ProcessDeath>,
}

impl Watch for ChannelWatch {
    fn poll(&mut self) -> Option<ProcessDeath> {
        self.rx.try_recv().ok()
    }
}

fn watch_loop(watched: &mut dyn Watch, tx: &SyncSender<ProcessDeath>, stop: &AtomicBool) {
    let mut pending: Option<ProcessDeath> = None;
    while !stop.load(Ordering::Acquire) {
        if pending.is_none() {
            pending = watched.poll();
        }
        if let Some(d) = pending.take() {
            match tx.try_send(d) {
                Ok(()) => continue, // another death may be waiting: ask again at once
                Err(TrySendError::Full(d)) => pending = Some(d),
                Err(TrySendError::Disconnected(_)) => return,
            }
        }
        std::thread::sleep(Duration::from_millis(WATCH_INTERVAL_MS));
    }
}

/// Runs `f` with a [`Watch`] fed by a watcher thread that polls `watched` every
/// [`WATCH_INTERVAL_MS`]; the thread is stopped and joined when `f` returns. `core`: pin the
/// watcher there (realtime: the plant's / housekeeping core, never the controller's: on a
/// kernel without full preemption its system calls would delay the controller's wake-up;
/// measured: the controller's wake-up p99 115 us with the watcher free, vs 1.8 us for the bare
/// loop). `None`: anywhere.
///
/// # Errors
/// The watcher thread could not be started.
pub fn with_watcher<R>(
    watched: &mut (dyn Watch + Send),
    core: Option<usize>,
    f: impl FnOnce(&mut dyn Watch) -> R,
) -> std::io::Result<R> {
    let stop = AtomicBool::new(false);
    let (tx, rx) = sync_channel(8);
    std::thread::scope(|scope| {
        let stop_ref = &stop;
        let handle = std::thread::Builder::new()
            .name("delta-watcher".into())
            .spawn_scoped(scope, move || {
                if let Some(id) = core {
                    // Best effort: a refused pinning leaves the thread free (as `None`).
                    let _ = core_affinity::set_for_current(core_affinity::CoreId { id });
                }
                watch_loop(watched, &tx, stop_ref)
            })?;
        let r = f(&mut ChannelWatch { rx });
        stop.store(true, Ordering::Release);
        let _ = handle.join();
        Ok(r)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use delta_core::gate::FaultReason;

    struct DiesAfter {
        calls: u32,
        after: u32,
    }

    impl Watch for DiesAfter {
        fn poll(&mut self) -> Option<ProcessDeath> {
            self.calls += 1;
            (self.calls == self.after).then(|| ProcessDeath {
                reason: FaultReason::ControllerDead,
                detail: "controller exited".into(),
                finished: false,
            })
        }
    }

    #[test]
    fn when_a_process_dies_expect_the_gate_side_to_receive_it_once() {
        let mut watched = DiesAfter { calls: 0, after: 3 };
        let got = with_watcher(&mut watched, None, |w| {
            let start = std::time::Instant::now();
            let mut deaths = Vec::new();
            while start.elapsed() < Duration::from_secs(5) && deaths.is_empty() {
                if let Some(d) = w.poll() {
                    deaths.push(d);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            // No second report of the same death.
            std::thread::sleep(Duration::from_millis(20));
            while let Some(d) = w.poll() {
                deaths.push(d);
            }
            deaths
        })
        .expect("watcher thread");
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!(got[0].reason, FaultReason::ControllerDead);
        assert!(watched.calls >= 3);
    }

    #[test]
    fn when_nothing_dies_expect_nothing_and_the_thread_joined() {
        let mut watched = DiesAfter {
            calls: 0,
            after: u32::MAX,
        };
        let got = with_watcher(&mut watched, None, |w| {
            std::thread::sleep(Duration::from_millis(10));
            w.poll()
        })
        .expect("watcher thread");
        assert!(got.is_none());
    }
}
