//! Event wake-up latency, same core vs cross-core: why the gate shares the controller's core
//! (docs/ARCHITECTURE.md, "The realtime cycle").
//!
//! A notifier thread (core 1, SCHED_FIFO 80, like the controller) wakes once per ms, spins
//! 20 us, stamps the time and notifies an iceoryx2 event; a waiter thread (`CORE`, `PRIO`)
//! sleeps in `delta_ipc::services::wait_event_until_ns` (ppoll, as the gate) and records
//! notify -> resume. Threads of one process: a process switch (the real gate) costs more.
//!
//! `cargo run --release -p delta_rt --example wake_probe -- [CORE] [PRIO]` (as root;
//! default 1 85: the gate's place; `0 85`: across cores).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use delta_rt::clock::{monotonic_ns, sleep_until_ns};
use iceoryx2::prelude::*;

type Error = Box<dyn core::error::Error + Send + Sync>;

fn realtime(core: usize, prio: u8) -> Result<(), Error> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(prio.try_into().map_err(|e| format!("{e:?}"))?),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("SCHED_FIFO {prio}: {e:?}"))?;
    if !core_affinity::set_for_current(core_affinity::CoreId { id: core }) {
        return Err(format!("cannot pin to core {core}").into());
    }
    Ok(())
}

fn spin_for_ns(ns: u64) {
    let end = monotonic_ns() + ns;
    while monotonic_ns() < end {
        core::hint::spin_loop();
    }
}

fn main() -> Result<(), Error> {
    let mut args = std::env::args().skip(1);
    let core: usize = args.next().map_or(Ok(1), |s| s.parse())?;
    let prio: u8 = args.next().map_or(Ok(85), |s| s.parse())?;
    // Held for the whole run, as the stack does.
    let _dma = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .and_then(|mut f| {
            use std::io::Write;
            f.write_all(&0i32.to_ne_bytes()).map(|()| f)
        });
    let name = format!("wake_probe_{}", std::process::id());
    let stamp = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let (w_stamp, w_done, w_name) = (stamp.clone(), done.clone(), name.clone());
    let waiter = std::thread::spawn(move || -> Result<hdrhistogram::Histogram<u64>, Error> {
        realtime(core, prio)?;
        let node = NodeBuilder::new().create::<ipc::Service>()?;
        let ev = node
            .service_builder(&w_name.as_str().try_into()?)
            .event()
            .open_or_create()?;
        let listener = ev.listener_builder().create()?;
        let mut hist = hdrhistogram::Histogram::<u64>::new(3)?;
        while !w_done.load(Ordering::Acquire) {
            delta_ipc::services::wait_event_until_ns(&listener, monotonic_ns() + 5_000_000);
            let t = monotonic_ns();
            let s = w_stamp.swap(0, Ordering::AcqRel);
            if s != 0 {
                hist.record(t.saturating_sub(s))?;
            }
        }
        Ok(hist)
    });
    std::thread::sleep(std::time::Duration::from_millis(300));
    realtime(1, 80)?;
    let node = NodeBuilder::new().create::<ipc::Service>()?;
    let ev = node
        .service_builder(&name.as_str().try_into()?)
        .event()
        .open_or_create()?;
    let notifier = ev.notifier_builder().create()?;
    let mut t = monotonic_ns();
    for _ in 0..5000 {
        t += 1_000_000;
        sleep_until_ns(t);
        spin_for_ns(20_000);
        stamp.store(monotonic_ns(), Ordering::Release);
        notifier.notify()?;
        spin_for_ns(30_000);
    }
    done.store(true, Ordering::Release);
    notifier.notify()?;
    let h = waiter.join().map_err(|_| "waiter panicked")??;
    let q = |p: f64| h.value_at_quantile(p) as f64 / 1e3;
    println!(
        "waiter core {core} prio {prio}: n {} p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1} us",
        h.len(),
        q(0.5),
        q(0.99),
        q(0.999),
        h.max() as f64 / 1e3
    );
    Ok(())
}
