//! The process watcher's thread allocates nothing after its set-up, over many wake-ups: one
//! per death of many children killed one at a time, each handed to the gate's side.
//!
//! This test binary installs the stack's counting allocator (`delta_rt::alloc_count`); only the
//! watcher thread is armed (`WatchPlan::count_allocations`), so the test's own allocations
//! (spawning, the gate side's vectors) are not counted.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use delta_core::safety::limiter::FaultReason;
use delta_ipc::Role;
use gate::process::Proc;
use gate::watcher::{WatchPlan, with_watcher};

#[global_allocator]
static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;

const CHILDREN: usize = 40;

#[test]
fn when_children_die_one_by_one_expect_each_death_delivered_and_no_allocation_on_the_watcher() {
    let roles = [Role::Controller, Role::Plant, Role::Recorder];
    let mut procs: Vec<Proc> = (0..CHILDREN)
        .map(|i| Proc {
            role: roles[i % roles.len()],
            child: Command::new("sleep")
                .arg("600")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .spawn()
                .expect("spawn sleep"),
            exited: None,
        })
        .collect();
    let pids: Vec<u32> = procs.iter().map(|p| p.child.id()).collect();
    let plan = WatchPlan {
        instance: "watcher-alloc".into(),
        count_allocations: true,
        ..WatchPlan::default()
    };
    let (deaths, stats) = with_watcher(&mut procs, &plan, |w| {
        let mut deaths = Vec::with_capacity(CHILDREN);
        for pid in &pids {
            // SAFETY: kill(2) on our own unreaped child.
            unsafe { libc::kill(*pid as libc::pid_t, libc::SIGKILL) };
            let start = Instant::now();
            loop {
                if let Some(d) = w.poll() {
                    deaths.push(d);
                    break;
                }
                assert!(
                    start.elapsed() < Duration::from_secs(5),
                    "death of {pid} not seen"
                );
                std::thread::sleep(Duration::from_micros(200));
            }
        }
        deaths
    })
    .expect("watcher");
    assert_eq!(deaths.len(), CHILDREN);
    for (i, d) in deaths.iter().enumerate() {
        let role = roles[i % roles.len()];
        let reason = match role {
            Role::Controller => FaultReason::ControllerDead,
            Role::Plant => FaultReason::PlantDead,
            _ => FaultReason::RecorderDead,
        };
        assert_eq!(d.reason, reason);
        assert_eq!(
            d.detail,
            format!("{} exited: signal: 9 (SIGKILL)", role.as_str())
        );
    }
    println!("WATCHER {stats:?}");
    assert_eq!(stats.deaths, CHILDREN as u64);
    assert!(
        stats.wakeups >= CHILDREN as u64,
        "one wake-up per death at least: {stats:?}"
    );
    assert_eq!(
        stats.allocations,
        Some(0),
        "the watcher thread allocated after its set-up: {stats:?}"
    );
}
