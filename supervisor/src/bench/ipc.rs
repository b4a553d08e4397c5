//! `supervisor bench-ipc [--samples N] [--blocks B] [--priority P] [--config FILE] [--json]`:
//! one IPC hop of the stack against a raw iceoryx2 0.10 ping-pong, measured in the same run.
//!
//! Two threads of this one process (ping: core 0, pong: core 1), each at SCHED_FIFO (the
//! controller's priority unless `--priority`), memory locked as the `[realtime]` section says,
//! `/dev/cpu_dma_latency` held at 0 while measuring — all through [`delta_rt::rt`]; a setting
//! that cannot be obtained is a warning and the run goes on without it. Threads rather than
//! processes: the shared-memory path and the wake-up are the same, and one histogram needs no
//! clock shared between processes (the round trip is measured on the ping thread alone).
//!
//! Four modes, one-way latency = round trip / 2:
//! - `raw_busy`: a bare `[u64; 8]` (64 bytes) on a plain publish-subscribe service with
//!   iceoryx2's defaults (subscriber buffer 2), `send_copy`, the peer spins on `receive`.
//! - `raw_event`: the same plus one event service per direction, `notify` after `send_copy`,
//!   the peer waits with `ppoll` on the listener's file descriptor.
//! - `stack_busy`: the same ping-pong through the stack's layer ([`delta_ipc::services`]:
//!   [`StackNode`], `open_topic`, `publisher`, `subscriber`, `publish`, realtime settings:
//!   no safe overflow, `DiscardData`, the roles' buffers): ping publishes a [`SensorSample`]
//!   on `sensor` as the plant does (Role::Plant), pong answers with a [`TorqueCmd`] on
//!   `torque_cmd` as the controller does (Role::Controller).
//! - `stack_event`: the same with the topics' `<topic>/ready` events and
//!   [`delta_ipc::services::wait_event_until_ns`], as the stack waits.
//!
//! In busy modes neither side notifies (nobody would drain the events); in event modes both do.
//! The measurement is split into `B` blocks; every block runs all four modes, in an order
//! rotated block by block, so machine noise hits raw and stack alike. Each mode first runs an
//! unrecorded warm-up. The measured loops do not allocate (preallocated
//! [`StageHist`]s; what reached the allocator is reported as `loop_allocations`).
//! Service names include the pid, so runs never collide.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use crate::cli::ArgsBenchIpc;
use crate::outcome::{CommandError, CommandResult, Outcome, print_report};
use delta_core::config::{ClockMode, StackConfig};
use delta_ipc::services::{
    EventService, Ipc, IpcError, Payload, Pub, PubSubService, Sub, publish, wait_event_until_ns,
};
use delta_ipc::{Role, SensorSample, StackNode, Topic, TorqueCmd};
use delta_rt::clock::monotonic_ns;
use delta_rt::rt::{RtRequest, setup_realtime};
use delta_rt::timing::{StageHist, StageStats};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use serde::Serialize;
use thiserror::Error;

/// The raw payload: 64 bytes, word 0 is the sequence number.
pub type RawPayload = [u64; 8];

/// Largest `--samples`.
pub const MAX_SAMPLES: u64 = 10_000_000;
/// Largest `--blocks`.
pub const MAX_BLOCKS: u64 = 10_000;
/// The ratio stack / raw the issue asks for (one hop within 1.5x of raw).
pub const TARGET_RATIO: f64 = 1.5;
/// How long one side waits for its peer's message before the run is abandoned, ns.
const PEER_TIMEOUT_NS: u64 = 5_000_000_000;
/// Longest single `ppoll` in event mode (the stop flag is checked between them), ns.
const EVENT_SLICE_NS: u64 = 10_000_000;
/// Core of the ping thread.
pub const PING_CORE: usize = 0;
/// Core of the pong thread.
pub const PONG_CORE: usize = 1;

/// Errors of the benchmark.
#[derive(Debug, Error)]
pub enum BenchIpcError {
    /// The arguments or the configuration are not valid (exit code 2).
    #[error("{0}")]
    BadArguments(String),
    /// The stack's layer failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Raw iceoryx2 failed.
    #[error("iceoryx2 failure on '{service}' while {action}: {detail}")]
    Iceoryx {
        /// Service or node name.
        service: String,
        /// What we were doing.
        action: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// A required real-time setting could not be obtained.
    #[error(transparent)]
    Rt(#[from] delta_rt::rt::RtError),
    /// The peer did not answer in time (or stopped).
    #[error("{side}: no message from the peer within {timeout_ms} ms in mode {mode}")]
    PeerTimeout {
        /// Which thread.
        side: &'static str,
        /// The mode.
        mode: &'static str,
        /// Timeout, ms.
        timeout_ms: u64,
    },
    /// The other thread failed first.
    #[error("stopped because the other thread failed")]
    PeerFailed,
    /// A thread could not be started or panicked.
    #[error("thread {0} could not be started or panicked")]
    Thread(&'static str),
}

delta_ipc::ipc_error_from!(BenchIpcError);

impl BenchIpcError {
    /// The command's exit code for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Self::BadArguments(_) => 2,
            _ => 1,
        }
    }
}

/// One of the four measured modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Raw iceoryx2, busy polling.
    RawBusy,
    /// Raw iceoryx2, event wake-up.
    RawEvent,
    /// The stack's layer, busy polling.
    StackBusy,
    /// The stack's layer, event wake-up.
    StackEvent,
}

impl Mode {
    /// Every mode, in the order of the first block.
    pub const ALL: [Mode; 4] = [
        Self::RawBusy,
        Self::StackBusy,
        Self::RawEvent,
        Self::StackEvent,
    ];

    /// The mode's key in the report.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::RawBusy => "raw_busy",
            Self::RawEvent => "raw_event",
            Self::StackBusy => "stack_busy",
            Self::StackEvent => "stack_event",
        }
    }

    fn event(self) -> bool {
        matches!(self, Self::RawEvent | Self::StackEvent)
    }

    fn index(self) -> usize {
        match self {
            Self::RawBusy => 0,
            Self::RawEvent => 1,
            Self::StackBusy => 2,
            Self::StackEvent => 3,
        }
    }
}

/// The validated plan of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Round trips recorded per mode.
    pub samples: u64,
    /// Blocks.
    pub blocks: u64,
    /// Unrecorded round trips per mode before the first block.
    pub warmup: u64,
    /// SCHED_FIFO priority of both threads.
    pub priority: u8,
    /// `mlockall` (from `[realtime]`).
    pub lock_memory: bool,
    /// The stack's configuration (clock forced to realtime, instance `bench-ipc-<pid>`).
    pub cfg: StackConfig,
    /// Prefix of the raw services, `bench-ipc-<pid>-raw`.
    pub raw_prefix: String,
}

impl Plan {
    /// Checks the arguments and loads the configuration.
    pub fn from_args(args: &ArgsBenchIpc) -> Result<Self, BenchIpcError> {
        let bad = |s: String| Err(BenchIpcError::BadArguments(s));
        if !(1..=MAX_SAMPLES).contains(&args.samples) {
            return bad(format!(
                "--samples must be 1 to {MAX_SAMPLES}, got {}",
                args.samples
            ));
        }
        if args.blocks < 1 || args.blocks > MAX_BLOCKS.min(args.samples) {
            return bad(format!(
                "--blocks must be 1 to min({MAX_BLOCKS}, --samples), got {}",
                args.blocks
            ));
        }
        let mut cfg = crate::cli::load_config(&crate::cli::ConfigArgs {
            config: args.config.clone(),
            instance: None,
        })
        .map_err(|e| BenchIpcError::BadArguments(e.to_string()))?;
        let pid = std::process::id();
        cfg.run.clock = ClockMode::Realtime;
        cfg.run.instance = format!("bench-ipc-{pid}");
        cfg.validate()
            .map_err(|e| BenchIpcError::BadArguments(e.to_string()))?;
        let priority = args.priority.unwrap_or(cfg.realtime.controller_priority);
        if !(1..=99).contains(&priority) {
            return bad(format!("--priority must be 1 to 99, got {priority}"));
        }
        Ok(Self {
            samples: args.samples,
            blocks: args.blocks,
            warmup: (args.samples / 10).clamp(1, 1000),
            priority,
            lock_memory: cfg.realtime.lock_memory,
            raw_prefix: format!("bench-ipc-{pid}-raw"),
            cfg,
        })
    }

    /// Round trips of `mode`-independent block `b` (the remainder goes to the first blocks).
    pub fn block_len(&self, b: u64) -> u64 {
        self.samples / self.blocks + u64::from(b < self.samples % self.blocks)
    }

    /// The mode run at position `j` (0-3) of block `b`: the order rotates block by block.
    pub fn mode_at(b: u64, j: usize) -> Mode {
        Mode::ALL[(j + (b % 4) as usize) % 4]
    }
}

/// Stack / raw ratios of one wake mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ratio {
    /// Median ratio.
    pub p50: Option<f64>,
    /// p99 ratio.
    pub p99: Option<f64>,
    /// p99.9 ratio.
    pub p999: Option<f64>,
}

/// Stack / raw ratios.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ratios {
    /// Busy polling.
    pub busy: Ratio,
    /// Event wake-up.
    pub event: Ratio,
}

/// One-way latency of each mode, us (round trip / 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ModeStats {
    /// Raw iceoryx2, busy polling.
    pub raw_busy: Option<StageStats>,
    /// Raw iceoryx2, event wake-up.
    pub raw_event: Option<StageStats>,
    /// The stack's layer, busy polling.
    pub stack_busy: Option<StageStats>,
    /// The stack's layer, event wake-up.
    pub stack_event: Option<StageStats>,
}

/// Payload sizes, bytes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PayloadBytes {
    /// The raw payload.
    pub raw: usize,
    /// The stack's ping ([`SensorSample`]).
    pub stack_ping: usize,
    /// The stack's pong ([`TorqueCmd`]).
    pub stack_pong: usize,
}

/// What `bench-ipc --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct BenchIpcReport {
    /// Round trips recorded per mode.
    pub samples_per_mode: u64,
    /// Blocks (the modes alternate inside every block).
    pub blocks: u64,
    /// Unrecorded round trips per mode before the first block.
    pub warmup_per_mode: u64,
    /// How the peers run.
    pub topology: String,
    /// Payload sizes.
    pub payload_bytes: PayloadBytes,
    /// Real-time settings obtained by the ping thread (`core=.. fifo=.. mlock=.. dma0=..`).
    pub rt_ping: String,
    /// Real-time settings obtained by the pong thread.
    pub rt_pong: String,
    /// Settings asked for and not obtained (empty: everything was obtained).
    pub rt_warnings: Vec<String>,
    /// One-way latency per mode, us.
    pub one_way_us: ModeStats,
    /// Stack / raw.
    pub ratio_stack_over_raw: Ratios,
    /// The target of the ratio (p50 and p99.9).
    pub target_ratio: f64,
    /// p50 and p99.9 ratios of both wake modes within the target.
    pub target_met: bool,
    /// Replies whose sequence number was not the one expected (0 in a sound run).
    pub mismatched_replies: u64,
    /// Allocations that reached the system allocator on both threads while measuring
    /// (`null`: not counted in this binary).
    pub loop_allocations: Option<u64>,
}

/// Runs the command: prints the report; bad arguments are [`CommandError::BadInput`].
pub fn run(args: &ArgsBenchIpc) -> CommandResult {
    let r = Plan::from_args(args)
        .and_then(|plan| measure(&plan))
        .map_err(|e| match e.exit_code() {
            2 => CommandError::bad_input(&e),
            _ => CommandError::failed(&e),
        })?;
    print_report(args.json, &r, render_text)?;
    Ok(Outcome::Success)
}

/// Runs the measurement of `plan` (two threads) and builds the report.
pub fn measure(plan: &Plan) -> Result<BenchIpcReport, BenchIpcError> {
    delta_rt::signal::install_stop_handler();
    // As `StackNode::new` does: iceoryx2's default config is what both sides want; keep its
    // errors only, unless IOX2_LOG_LEVEL says otherwise.
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error);
    let shared = Arc::new(Shared::default());
    let ping = {
        let plan = plan.clone();
        let shared = Arc::clone(&shared);
        std::thread::Builder::new()
            .name("bench-ipc-ping".into())
            .spawn(move || {
                let r = ping_thread(&plan, &shared);
                if r.is_err() {
                    shared.stop.store(true, Ordering::Relaxed);
                }
                r
            })
            .map_err(|_| BenchIpcError::Thread("ping"))?
    };
    let pong = {
        let plan = plan.clone();
        let shared = Arc::clone(&shared);
        std::thread::Builder::new()
            .name("bench-ipc-pong".into())
            .spawn(move || {
                let r = pong_thread(&plan, &shared);
                if r.is_err() {
                    shared.stop.store(true, Ordering::Relaxed);
                }
                r
            })
            .map_err(|_| BenchIpcError::Thread("pong"))?
    };
    let ping = ping.join().map_err(|_| BenchIpcError::Thread("ping"));
    let pong = pong.join().map_err(|_| BenchIpcError::Thread("pong"));
    // Report the first real failure, not the "peer failed" of the other side.
    let (ping, pong) = match (ping.and_then(|r| r), pong.and_then(|r| r)) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(BenchIpcError::PeerFailed), Err(e)) | (Err(e), _) | (_, Err(e)) => return Err(e),
    };
    let stats = |m: Mode| ping.hists[m.index()].stats();
    let one_way_us = ModeStats {
        raw_busy: stats(Mode::RawBusy),
        raw_event: stats(Mode::RawEvent),
        stack_busy: stats(Mode::StackBusy),
        stack_event: stats(Mode::StackEvent),
    };
    let ratio = |stack: Option<StageStats>, raw: Option<StageStats>| {
        let r = |f: fn(&StageStats) -> f64| match (stack, raw) {
            (Some(s), Some(r)) if f(&r) > 0.0 => Some(f(&s) / f(&r)),
            _ => None,
        };
        Ratio {
            p50: r(|s| s.p50_us),
            p99: r(|s| s.p99_us),
            p999: r(|s| s.p999_us),
        }
    };
    let ratios = Ratios {
        busy: ratio(one_way_us.stack_busy, one_way_us.raw_busy),
        event: ratio(one_way_us.stack_event, one_way_us.raw_event),
    };
    let within = |r: Option<f64>| r.is_some_and(|v| v <= TARGET_RATIO);
    let target_met = within(ratios.busy.p50)
        && within(ratios.busy.p999)
        && within(ratios.event.p50)
        && within(ratios.event.p999);
    let mut rt_warnings = ping.rt_warnings;
    rt_warnings.extend(pong.rt_warnings);
    Ok(BenchIpcReport {
        samples_per_mode: plan.samples,
        blocks: plan.blocks,
        warmup_per_mode: plan.warmup,
        topology: format!(
            "two threads of one process: ping on core {PING_CORE}, pong on core {PONG_CORE}, \
             SCHED_FIFO {}",
            plan.priority
        ),
        payload_bytes: PayloadBytes {
            raw: size_of::<RawPayload>(),
            stack_ping: size_of::<SensorSample>(),
            stack_pong: size_of::<TorqueCmd>(),
        },
        rt_ping: ping.rt,
        rt_pong: pong.rt,
        rt_warnings,
        one_way_us,
        ratio_stack_over_raw: ratios,
        target_ratio: TARGET_RATIO,
        target_met,
        mismatched_replies: ping.mismatched,
        loop_allocations: ping.allocations,
    })
}

/// The text report.
pub fn render_text(r: &BenchIpcReport) -> String {
    let mut s = format!(
        "bench-ipc: one-way latency = round trip / 2, us; {} round trips per mode in {} \
         interleaved blocks (+{} warm-up)\n{}\npayloads: raw {} B, stack {} B (SensorSample) / \
         {} B (TorqueCmd)\nping: {}\npong: {}\n",
        r.samples_per_mode,
        r.blocks,
        r.warmup_per_mode,
        r.topology,
        r.payload_bytes.raw,
        r.payload_bytes.stack_ping,
        r.payload_bytes.stack_pong,
        r.rt_ping,
        r.rt_pong
    );
    for w in &r.rt_warnings {
        s += &format!("warning: {w}\n");
    }
    let m = &r.one_way_us;
    for (name, st) in [
        ("raw busy   ", m.raw_busy),
        ("stack busy ", m.stack_busy),
        ("raw event  ", m.raw_event),
        ("stack event", m.stack_event),
    ] {
        s += &match st {
            Some(st) => format!(
                "{name}  min {:.2}  p50 {:.2}  p99 {:.2}  p99.9 {:.2}  max {:.1}  (n {})\n",
                st.min_us, st.p50_us, st.p99_us, st.p999_us, st.max_us, st.samples
            ),
            None => format!("{name}  no samples\n"),
        };
    }
    let f = |v: Option<f64>| v.map_or("n/a".to_string(), |x| format!("{x:.2}"));
    let q = &r.ratio_stack_over_raw;
    s += &format!(
        "stack / raw: busy p50 {} p99 {} p99.9 {}; event p50 {} p99 {} p99.9 {} (target <= {}: {})\n",
        f(q.busy.p50),
        f(q.busy.p99),
        f(q.busy.p999),
        f(q.event.p50),
        f(q.event.p99),
        f(q.event.p999),
        r.target_ratio,
        if r.target_met { "met" } else { "NOT met" }
    );
    s += &format!(
        "mismatched replies {}, loop allocations {}\n",
        r.mismatched_replies,
        r.loop_allocations
            .map_or("not counted".to_string(), |n| n.to_string())
    );
    s
}

/// What the two threads share: a stop flag and a rendezvous counter.
#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    arrived: AtomicUsize,
}

impl Shared {
    /// Waits until both threads have called `meet` `phase` times (phase counts from 1), or
    /// fails when the other thread stopped. Sleeps between checks (never in a measured loop).
    fn meet(&self, phase: usize) -> Result<(), BenchIpcError> {
        self.arrived.fetch_add(1, Ordering::SeqCst);
        let start = monotonic_ns();
        while self.arrived.load(Ordering::SeqCst) < 2 * phase {
            if self.stop.load(Ordering::Relaxed) {
                return Err(BenchIpcError::PeerFailed);
            }
            if monotonic_ns().saturating_sub(start) > PEER_TIMEOUT_NS {
                return Err(BenchIpcError::PeerTimeout {
                    side: "rendezvous",
                    mode: "set-up",
                    timeout_ms: PEER_TIMEOUT_NS / 1_000_000,
                });
            }
            std::thread::sleep(Duration::from_micros(100));
        }
        Ok(())
    }
}

/// One direction pair of ports: what a thread sends and what it receives, with the events.
struct Ports<O: Payload, I: Payload> {
    publisher: Pub<O>,
    subscriber: Sub<I>,
    notifier: Notifier<Ipc>,
    listener: Listener<Ipc>,
}

/// Everything a thread holds: the nodes and services (kept alive) and both sets of ports.
struct ThreadPorts<SO: Payload, SI: Payload> {
    raw: Ports<RawPayload, RawPayload>,
    stack: Ports<SO, SI>,
    _raw_node: Node<Ipc>,
    _raw_services: (
        PubSubService<RawPayload>,
        PubSubService<RawPayload>,
        EventService,
        EventService,
    ),
    _stack_node: StackNode,
    _stack_services: (
        PubSubService<SensorSample>,
        PubSubService<TorqueCmd>,
        EventService,
        EventService,
    ),
}

fn iox<E: core::fmt::Debug>(
    service: &str,
    action: &'static str,
) -> impl FnOnce(E) -> BenchIpcError {
    let service = service.to_owned();
    move |e| BenchIpcError::Iceoryx {
        service,
        action,
        detail: format!("{e:?}"),
    }
}

/// A service name of iceoryx2.
fn sname(name: &str) -> Result<ServiceName, BenchIpcError> {
    name.try_into().map_err(iox(name, "naming the service"))
}

/// The raw services: `<prefix>/ping`, `<prefix>/pong` with iceoryx2's defaults, and their
/// events `<prefix>/ping/ready`, `<prefix>/pong/ready`.
fn raw_services(
    node: &Node<Ipc>,
    prefix: &str,
) -> Result<
    (
        PubSubService<RawPayload>,
        PubSubService<RawPayload>,
        EventService,
        EventService,
    ),
    BenchIpcError,
> {
    let ps = |topic: &str| -> Result<PubSubService<RawPayload>, BenchIpcError> {
        let name = format!("{prefix}/{topic}");
        node.service_builder(&sname(&name)?)
            .publish_subscribe::<RawPayload>()
            .open_or_create()
            .map_err(iox(&name, "opening the raw service"))
    };
    let ev = |topic: &str| -> Result<EventService, BenchIpcError> {
        let name = format!("{prefix}/{topic}/ready");
        node.service_builder(&sname(&name)?)
            .event()
            .open_or_create()
            .map_err(iox(&name, "opening the raw event service"))
    };
    Ok((ps("ping")?, ps("pong")?, ev("ping")?, ev("pong")?))
}

/// Opens both sets of ports of one side. `ping` selects the direction.
fn open_side<SO: Payload, SI: Payload>(
    plan: &Plan,
    ping: bool,
    stack_ports: impl FnOnce(
        &StackNode,
        &(
            PubSubService<SensorSample>,
            PubSubService<TorqueCmd>,
            EventService,
            EventService,
        ),
    ) -> Result<Ports<SO, SI>, IpcError>,
) -> Result<ThreadPorts<SO, SI>, BenchIpcError> {
    let raw_node = NodeBuilder::new()
        .config(delta_ipc::services::iceoryx_config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(iox(&plan.raw_prefix, "creating the raw node"))?;
    let rs = raw_services(&raw_node, &plan.raw_prefix)?;
    let (out_svc, in_svc, out_ev, in_ev) = if ping {
        (&rs.0, &rs.1, &rs.2, &rs.3)
    } else {
        (&rs.1, &rs.0, &rs.3, &rs.2)
    };
    let p = &plan.raw_prefix;
    let raw = Ports {
        publisher: out_svc
            .publisher_builder()
            .create()
            .map_err(iox(p, "creating a raw publisher"))?,
        subscriber: in_svc
            .subscriber_builder()
            .create()
            .map_err(iox(p, "creating a raw subscriber"))?,
        notifier: out_ev
            .notifier_builder()
            .create()
            .map_err(iox(p, "creating a raw notifier"))?,
        listener: in_ev
            .listener_builder()
            .create()
            .map_err(iox(p, "creating a raw listener"))?,
    };
    let role = if ping { Role::Plant } else { Role::Controller };
    let node = StackNode::new(&delta_rt::ipc_settings(&plan.cfg), role)?;
    let ss = (
        node.open_topic::<SensorSample>(Topic::Sensor)?,
        node.open_topic::<TorqueCmd>(Topic::TorqueCmd)?,
        node.open_event(Topic::Sensor)?,
        node.open_event(Topic::TorqueCmd)?,
    );
    let stack = stack_ports(&node, &ss)?;
    Ok(ThreadPorts {
        raw,
        stack,
        _raw_node: raw_node,
        _raw_services: rs,
        _stack_node: node,
        _stack_services: ss,
    })
}

/// Waits with `ppoll` on the raw listener's file descriptor until a notification arrives or the
/// monotonic time `t_ns`, then consumes the pending notifications.
fn raw_wait_until_ns(listener: &Listener<Ipc>, t_ns: u64) {
    let now = monotonic_ns();
    if now < t_ns {
        let left = t_ns - now;
        // SAFETY: the fd stays valid for the listener's lifetime; we only poll it.
        let fd = unsafe { listener.file_descriptor().native_handle() };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: valid pollfd array of length 1, valid timespec, null sigmask.
        unsafe {
            libc::ppoll(&mut pfd, 1, &ts, core::ptr::null());
        }
    }
    let _ = listener.try_wait(|_| {});
}

/// Receives the next message in `mode` (busy: spin on `receive`; event: `ppoll`, raw or the
/// stack's), or `None` after [`PEER_TIMEOUT_NS`] or when the other thread stopped.
fn receive<I: Payload>(
    sub: &Sub<I>,
    listener: &Listener<Ipc>,
    mode: Mode,
    stop: &AtomicBool,
) -> Option<I> {
    let deadline_ns = monotonic_ns() + PEER_TIMEOUT_NS;
    let mut spins: u32 = 0;
    loop {
        if let Ok(Some(sample)) = sub.receive() {
            return Some(*sample);
        }
        if mode.event() {
            let now = monotonic_ns();
            if now >= deadline_ns || stop.load(Ordering::Relaxed) {
                return None;
            }
            let until = (now + EVENT_SLICE_NS).min(deadline_ns);
            match mode {
                Mode::StackEvent => wait_event_until_ns(listener, until),
                _ => raw_wait_until_ns(listener, until),
            }
        } else {
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(4096)
                && (stop.load(Ordering::Relaxed) || monotonic_ns() >= deadline_ns)
            {
                return None;
            }
            core::hint::spin_loop();
        }
    }
}

fn send_raw(
    ports: &Ports<RawPayload, RawPayload>,
    mode: Mode,
    value: RawPayload,
) -> Result<(), BenchIpcError> {
    ports
        .publisher
        .send_copy(value)
        .map_err(iox("raw", "publishing"))?;
    if mode.event() {
        ports.notifier.notify().map_err(iox("raw", "notifying"))?;
    }
    Ok(())
}

fn timeout(side: &'static str, mode: Mode, stop: &AtomicBool) -> BenchIpcError {
    if stop.load(Ordering::Relaxed) {
        BenchIpcError::PeerFailed
    } else {
        BenchIpcError::PeerTimeout {
            side,
            mode: mode.as_str(),
            timeout_ms: PEER_TIMEOUT_NS / 1_000_000,
        }
    }
}

/// What the ping thread measured.
struct PingOutcome {
    hists: [StageHist; 4],
    rt: String,
    rt_warnings: Vec<String>,
    mismatched: u64,
    allocations: Option<u64>,
}

/// What the pong thread obtained.
struct PongOutcome {
    rt: String,
    rt_warnings: Vec<String>,
}

/// The ping side: sends, waits for the answer, records round trip / 2.
struct Pinger {
    ports: ThreadPorts<SensorSample, TorqueCmd>,
    seq: u64,
    mismatched: u64,
}

impl Pinger {
    /// `count` round trips in `mode`, recorded into `hist` when given. Does not allocate.
    fn run(
        &mut self,
        mode: Mode,
        count: u64,
        mut hist: Option<&mut StageHist>,
        stop: &AtomicBool,
    ) -> Result<(), BenchIpcError> {
        for _ in 0..count {
            self.seq += 1;
            let seq = self.seq;
            let t0_ns = monotonic_ns();
            match mode {
                Mode::RawBusy | Mode::RawEvent => {
                    let mut v: RawPayload = [0; 8];
                    v[0] = seq;
                    v[1] = t0_ns;
                    send_raw(&self.ports.raw, mode, v)?;
                    loop {
                        let p = &self.ports.raw;
                        let r = receive(&p.subscriber, &p.listener, mode, stop)
                            .ok_or_else(|| timeout("ping", mode, stop))?;
                        if r[0] == seq {
                            break;
                        }
                        self.mismatched += 1;
                    }
                }
                Mode::StackBusy | Mode::StackEvent => {
                    let p = &self.ports.stack;
                    let sample = SensorSample {
                        seq,
                        t_sample_ns: t0_ns,
                        t_publish_ns: t0_ns,
                        q_rad: [0.1, 0.2, 0.3],
                        tau_applied_nm: [0.0; 3],
                        tau_applied_seq: delta_ipc::NO_SEQ,
                        tau_applied_gate_seq: delta_ipc::NO_SEQ,
                        flags: 0,
                        torque_gaps: 0,
                        tau_applied_mode: 2,
                        refused_torques: 0,
                        published: 0,
                    };
                    publish(&p.publisher, mode.event().then_some(&p.notifier), sample)?;
                    loop {
                        let r = receive(&p.subscriber, &p.listener, mode, stop)
                            .ok_or_else(|| timeout("ping", mode, stop))?;
                        if r.seq == seq {
                            break;
                        }
                        self.mismatched += 1;
                    }
                }
            }
            let t1_ns = monotonic_ns();
            if let Some(h) = hist.as_deref_mut() {
                h.record_ns(t1_ns.saturating_sub(t0_ns) / 2);
            }
        }
        Ok(())
    }
}

/// The pong side: answers every message at once.
fn pong_run(
    ports: &ThreadPorts<TorqueCmd, SensorSample>,
    mode: Mode,
    count: u64,
    stop: &AtomicBool,
) -> Result<(), BenchIpcError> {
    for _ in 0..count {
        match mode {
            Mode::RawBusy | Mode::RawEvent => {
                let p = &ports.raw;
                let r = receive(&p.subscriber, &p.listener, mode, stop)
                    .ok_or_else(|| timeout("pong", mode, stop))?;
                send_raw(p, mode, r)?;
            }
            Mode::StackBusy | Mode::StackEvent => {
                let p = &ports.stack;
                let s = receive(&p.subscriber, &p.listener, mode, stop)
                    .ok_or_else(|| timeout("pong", mode, stop))?;
                let now = monotonic_ns();
                let cmd = TorqueCmd {
                    seq: s.seq,
                    t_sample_ns: s.t_sample_ns,
                    t_sensor_recv_ns: now,
                    t_wake_ns: now,
                    t_publish_ns: now,
                    tau_nm: s.q_rad,
                    flags: 0,
                    phase: 0,
                    phase_start_seq: 0,
                    published: 0,
                };
                publish(&p.publisher, mode.event().then_some(&p.notifier), cmd)?;
            }
        }
    }
    Ok(())
}

fn ping_thread(plan: &Plan, shared: &Shared) -> Result<PingOutcome, BenchIpcError> {
    let rt = setup_realtime(&RtRequest {
        core: Some(PING_CORE),
        fifo_priority: Some(plan.priority),
        lock_memory: plan.lock_memory,
        hold_dma_latency: true,
        require: plan.cfg.realtime.require,
    })?;
    // The ping side creates every service first, so the two threads never race to create one.
    let ports = open_side(plan, true, |node, ss| {
        Ok(Ports {
            publisher: node.publisher(&ss.0, Topic::Sensor)?,
            subscriber: node.subscriber(&ss.1, Topic::TorqueCmd)?,
            notifier: node.notifier(&ss.2, Topic::Sensor)?,
            listener: node.listener(&ss.3, Topic::TorqueCmd)?,
        })
    })?;
    shared.meet(1)?; // services created
    shared.meet(2)?; // the pong side's ports exist
    let mut hists: [StageHist; 4] =
        core::array::from_fn(|_| StageHist::new(plan.cfg.run.period_ns));
    let mut pinger = Pinger {
        ports,
        seq: 0,
        mismatched: 0,
    };
    let stop = &shared.stop;
    for mode in Mode::ALL {
        pinger.run(mode, plan.warmup, None, stop)?;
    }
    pinger.mismatched = 0;
    delta_rt::alloc_count::arm();
    shared.meet(3)?; // both armed
    for b in 0..plan.blocks {
        let n = plan.block_len(b);
        for j in 0..4 {
            let mode = Plan::mode_at(b, j);
            pinger.run(mode, n, Some(&mut hists[mode.index()]), stop)?;
        }
    }
    shared.meet(4)?; // the pong side has disarmed: the count is both threads'
    let allocations = delta_rt::alloc_count::disarm();
    Ok(PingOutcome {
        hists,
        rt: rt.describe(),
        rt_warnings: rt.warnings.clone(),
        mismatched: pinger.mismatched,
        allocations,
    })
}

fn pong_thread(plan: &Plan, shared: &Shared) -> Result<PongOutcome, BenchIpcError> {
    let rt = setup_realtime(&RtRequest {
        core: Some(PONG_CORE),
        fifo_priority: Some(plan.priority),
        lock_memory: false,
        hold_dma_latency: false,
        require: plan.cfg.realtime.require,
    })?;
    shared.meet(1)?;
    let ports = open_side(plan, false, |node, ss| {
        Ok(Ports {
            publisher: node.publisher(&ss.1, Topic::TorqueCmd)?,
            subscriber: node.subscriber(&ss.0, Topic::Sensor)?,
            notifier: node.notifier(&ss.3, Topic::TorqueCmd)?,
            listener: node.listener(&ss.2, Topic::Sensor)?,
        })
    })?;
    shared.meet(2)?;
    let stop = &shared.stop;
    for mode in Mode::ALL {
        pong_run(&ports, mode, plan.warmup, stop)?;
    }
    delta_rt::alloc_count::arm();
    shared.meet(3)?;
    for b in 0..plan.blocks {
        let n = plan.block_len(b);
        for j in 0..4 {
            pong_run(&ports, Plan::mode_at(b, j), n, stop)?;
        }
    }
    let _ = delta_rt::alloc_count::disarm();
    shared.meet(4)?;
    Ok(PongOutcome {
        rt: rt.describe(),
        rt_warnings: rt.warnings.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(samples: u64, blocks: u64) -> ArgsBenchIpc {
        ArgsBenchIpc {
            samples,
            blocks,
            priority: None,
            config: None,
            json: true,
        }
    }

    #[test]
    fn when_samples_is_zero_expect_bad_arguments() {
        let e = Plan::from_args(&args(0, 1)).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{e}");
    }

    #[test]
    fn when_blocks_exceed_samples_expect_bad_arguments() {
        let e = Plan::from_args(&args(3, 4)).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{e}");
    }

    #[test]
    fn when_blocks_split_samples_expect_every_sample_planned_once() {
        let sut = Plan::from_args(&args(1003, 20)).unwrap();
        let total: u64 = (0..sut.blocks).map(|b| sut.block_len(b)).sum();
        assert_eq!(total, 1003);
    }

    #[test]
    fn when_blocks_rotate_expect_each_mode_once_per_block_and_first_position_shared() {
        for b in 0..8 {
            let mut seen = [false; 4];
            for j in 0..4 {
                seen[Plan::mode_at(b, j).index()] = true;
            }
            assert!(seen.iter().all(|s| *s), "block {b}");
        }
        let firsts: Vec<Mode> = (0..4).map(|b| Plan::mode_at(b, 0)).collect();
        for m in Mode::ALL {
            assert!(firsts.contains(&m));
        }
    }

    #[test]
    fn when_run_in_process_expect_every_mode_filled_and_no_mismatch() {
        let mut plan = Plan::from_args(&args(200, 4)).unwrap();
        // Not in a shared test process: mlockall(MCL_FUTURE) would hold for every other test.
        plan.lock_memory = false;
        let r = measure(&plan).unwrap();
        for st in [
            r.one_way_us.raw_busy,
            r.one_way_us.raw_event,
            r.one_way_us.stack_busy,
            r.one_way_us.stack_event,
        ] {
            let st = st.expect("stats");
            assert_eq!(st.samples, 200);
            assert!(st.min_us.is_finite() && st.max_us >= st.min_us);
        }
        assert_eq!(r.mismatched_replies, 0);
        assert_eq!(r.payload_bytes.raw, 64);
    }
}
