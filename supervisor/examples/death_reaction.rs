//! How long a child's death takes to reach the gate's side of the process watcher, and what
//! the watcher thread costs meanwhile.
//!
//! ```text
//! cargo run --release -p supervisor --example death_reaction -- --runs 200
//! ```
//!
//! Each run starts three `sleep 600` children in a launcher `Stack` (roles controller, plant,
//! recorder, as `supervisor run` has them), starts the watcher (`with_watcher`), waits a random
//! 5-25 ms (so the kill falls at any phase of the watcher), kills one child with SIGKILL and
//! polls the gate's end of the channel (`Watch::poll`, what the gate calls every wake-up)
//! every 20 us (`--spin`: without pause) until the death arrives: the delay is kill -> death
//! available to the gate (plus up to one 20 us sleep and its wake-up). The gate itself
//! polls once per cycle (realtime) or per period (lockstep), which adds up to one period on
//! top whatever the watcher does.
//!
//! Also printed: the watcher thread's wake-ups and the allocations it made after its set-up
//! (`WatcherStats`; this binary installs `delta_rt::alloc_count::CountingAlloc` and only the
//! watcher thread is armed), per second of watching.
//!
//! The measurement before the pidfd watcher (waitpid every 1 ms, iceoryx2's node list every
//! 10 ms) is this example at commit 7452e3a (it counted the wake-ups with a wrapper of the old
//! `Watch` impl of the launcher).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use clap::Parser;
use delta_ipc::Role;
use delta_rt::instance_lock::InstanceLock;
use gate::process::Proc;
use gate::watcher::{WatchPlan, with_watcher};
use supervisor::launch::children::Stack;

#[global_allocator]
static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;

/// Kill -> death seen by the gate's side of the watcher channel.
#[derive(Debug, Parser)]
struct Args {
    /// Kills to measure.
    #[arg(long, default_value_t = 200)]
    runs: u32,
    /// Spin on the channel instead of polling it every 20 us (the spinning thread then takes
    /// a core from the others).
    #[arg(long)]
    spin: bool,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn sleeper(role: Role) -> Proc {
    let child = Command::new("sleep")
        .arg("600")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start sleep: {e}"));
    Proc {
        role,
        child,
        exited: None,
    }
}

fn percentile_us(sorted_ns: &[u64], p: f64) -> f64 {
    if sorted_ns.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted_ns.len() - 1) as f64 * p).round() as usize;
    sorted_ns[i] as f64 * 1e-3
}

fn main() {
    let args = Args::parse();
    let roles = [Role::Controller, Role::Plant, Role::Recorder];
    let mut delays_ns: Vec<u64> = Vec::with_capacity(args.runs as usize);
    let mut wakeups = 0u64;
    let mut allocations = 0u64;
    let mut watched_s = 0.0f64;
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    for run in 0..args.runs {
        let instance = format!("death-reaction-{}", std::process::id());
        let lock = InstanceLock::acquire(&instance, "supervisor")
            .unwrap_or_else(|e| panic!("instance lock: {e}"));
        let mut stack = Stack::new(
            std::env::temp_dir().join("delta-death-reaction-none.toml"),
            lock,
        );
        for role in roles {
            stack.push(sleeper(role));
        }
        let victim = stack.procs[run as usize % roles.len()].child.id();
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let spin = args.spin;
        let wait = Duration::from_micros(5_000 + seed % 20_000);
        let started = Instant::now();
        let plan = WatchPlan {
            instance: instance.clone(),
            count_allocations: true,
            ..WatchPlan::default()
        };
        let (delay, stats) = with_watcher(&mut stack.procs, &plan, |w| {
            std::thread::sleep(wait);
            let t_kill = delta_rt::clock::monotonic_ns();
            // SAFETY: kill(2) on our own unreaped child.
            unsafe { libc::kill(victim as libc::pid_t, libc::SIGKILL) };
            let deadline = Instant::now() + Duration::from_secs(2);
            loop {
                if w.poll().is_some() {
                    return Some(delta_rt::clock::monotonic_ns() - t_kill);
                }
                if Instant::now() > deadline {
                    return None;
                }
                if spin {
                    std::hint::spin_loop();
                } else {
                    std::thread::sleep(Duration::from_micros(20));
                }
            }
        })
        .unwrap_or_else(|e| panic!("watcher thread: {e}"));
        wakeups += stats.wakeups;
        allocations += stats.allocations.unwrap_or(0);
        watched_s += started.elapsed().as_secs_f64();
        match delay {
            Some(d) => delays_ns.push(d),
            None => eprintln!("run {run}: the death was not seen within 2 s"),
        }
    }
    let floor_ns = floor(args.runs, &mut seed);
    let (watch, fl) = (Pcts::of(delays_ns), Pcts::of(floor_ns));
    let per_s = |n: u64| n as f64 / watched_s;
    if args.json {
        println!(
            "{{\"runs\":{},\"delay_us\":{},\"floor_us\":{},\"watcher_wakeups_per_s\":{:.0},\
             \"watcher_allocations_per_s\":{:.0}}}",
            args.runs,
            watch.json(),
            fl.json(),
            per_s(wakeups),
            per_s(allocations)
        );
    } else {
        println!(
            "kill -9 -> death at the gate's end of the channel: {}",
            watch.text()
        );
        println!(
            "floor, kill -9 -> pidfd readable on the killing thread (no watcher): {}",
            fl.text()
        );
        println!(
            "watcher thread: {:.0} wake-ups/s, {:.0} allocations/s ({wakeups} wake-ups, \
             {allocations} allocations in {watched_s:.2} s of watching)",
            per_s(wakeups),
            per_s(allocations)
        );
    }
}

/// Percentiles of delays, us.
struct Pcts {
    n: usize,
    p50: f64,
    p90: f64,
    p99: f64,
    max: f64,
}

impl Pcts {
    fn of(mut ns: Vec<u64>) -> Self {
        ns.sort_unstable();
        Self {
            n: ns.len(),
            p50: percentile_us(&ns, 0.5),
            p90: percentile_us(&ns, 0.9),
            p99: percentile_us(&ns, 0.99),
            max: percentile_us(&ns, 1.0),
        }
    }

    fn text(&self) -> String {
        format!(
            "{} seen, p50 {:.1} us, p90 {:.1} us, p99 {:.1} us, max {:.1} us",
            self.n, self.p50, self.p90, self.p99, self.max
        )
    }

    fn json(&self) -> String {
        format!(
            "{{\"seen\":{},\"p50\":{:.1},\"p90\":{:.1},\"p99\":{:.1},\"max\":{:.1}}}",
            self.n, self.p50, self.p90, self.p99, self.max
        )
    }
}

/// What no watcher can beat: kill -9 -> the child's pidfd readable, waited for by the killing
/// thread itself in `poll` (the kernel's teardown of the process and one wake-up).
fn floor(runs: u32, seed: &mut u64) -> Vec<u64> {
    let mut out = Vec::with_capacity(runs as usize);
    for _ in 0..runs {
        let mut p = sleeper(Role::Controller);
        // SAFETY: pidfd_open(2) on our unreaped child; returns a new descriptor or -1.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, p.child.id() as libc::pid_t, 0) };
        if fd < 0 {
            panic!("pidfd_open: {}", std::io::Error::last_os_error());
        }
        *seed ^= *seed << 13;
        *seed ^= *seed >> 7;
        *seed ^= *seed << 17;
        std::thread::sleep(Duration::from_micros(5_000 + *seed % 20_000));
        let mut pfd = libc::pollfd {
            fd: fd as i32,
            events: libc::POLLIN,
            revents: 0,
        };
        let t_kill = delta_rt::clock::monotonic_ns();
        // SAFETY: kill(2) on our own unreaped child; poll(2) on one live pollfd; close(2) of
        // the descriptor opened above.
        unsafe {
            libc::kill(p.child.id() as libc::pid_t, libc::SIGKILL);
            while libc::poll(&mut pfd, 1, 2000) < 0 {}
            out.push(delta_rt::clock::monotonic_ns() - t_kill);
            libc::close(fd as i32);
        }
        let _ = p.child.wait();
    }
    out
}
