//! `recorder record`: the process the supervisor starts for every run.
//!
//! One iceoryx2 node (`<instance>.recorder`) with a subscriber on every topic
//! (`delta_ipc::open_recorder_ports`, buffers of `recorder.buffer_samples`). A paced loop:
//! drain every subscriber, convert each payload into its log record ([`crate::convert`]),
//! write it ([`crate::split::RunWriter`]: one file or a split run); when nothing was pending,
//! sleep until the next tick of an absolute 2 ms grid (`clock_nanosleep`, no drift; see
//! [`TICK_NS`]). The recorder never publishes, so it never holds the real-time loop:
//!
//! - realtime mode: the publishers discard a sample for a full subscriber (`DiscardData`);
//!   every sample lost that way is a jump in its publisher's count of published samples,
//!   counted per topic apart from the cycles that were never published
//!   ([`crate::losses`]), written to `/delta/recorder` every second and to the
//!   `delta.recorder` metadata at the end, and printed on exit.
//! - lockstep mode: the publishers retry until delivered (`RetryUntilDelivered`), so a full
//!   recorder buffer holds the stack back and nothing is lost.
//!
//! The run ends for the recorder when the supervisor reports `finished`, `torque-off` or an
//! event `run-finished` (then it drains for a short grace period, or until every publisher
//! is gone), or on SIGINT/SIGTERM; the log is always finished properly. The recording ends
//! early when it cannot go on (a write failed, the disk budget is reached with
//! `on_budget = "stop"`): the files are closed valid and the recorder ends
//! ([`RecordSummary::log`] says from when and why; `main` exits 3), which the supervisor's
//! watcher sees at once.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

use delta_core::config::{ClockMode, StackConfig};
use delta_core::kinematics::DeltaKinematics;
use delta_ipc::ports::{Incoming, RecorderPorts};
use delta_ipc::services::{Payload, publisher_count};
use delta_ipc::{
    EventKind, IpcError, PublishedCount, PublisherId, PublisherIdentity, Role, StackNode,
    SupervisorMode,
};
use thiserror::Error;

use crate::convert;
use crate::live::{LiveError, LiveFeed, LivePayload, LiveView};
use crate::losses::TopicLosses;
use crate::machine;
use crate::messages::{COUNTED_TOPICS, RecorderStatsRecord};
use crate::split::{RunOutcome, RunSpec, RunWriter};
use crate::writer::{
    LogClock, METADATA_CONTROLLER_RT, METADATA_MACHINE, METADATA_RECORDER, METADATA_RUN,
    WriterError,
};

/// After the supervisor says the run ended, keep draining until nothing came for this long
/// (samples in flight).
const END_GRACE: Duration = Duration::from_millis(300);
/// Lockstep: after the supervisor says the run ended, wait at most this long for the plant to
/// end (it publishes until it has applied the final torque off; a loaded machine can take
/// longer than [`END_GRACE`] between two of its samples).
const LOCKSTEP_END_CAP: Duration = Duration::from_secs(10);
/// Period of the recorder's paced loop when nothing is pending, ns. The subscriber buffers
/// hold `recorder.buffer_samples` (2 s at 1 kHz by default), so 2 ms is far from coarse; it
/// halves the idle wake-ups of a 1 ms grid (measured: about 1.2 % instead of 2.4 % of a core).
const TICK_NS: u64 = 2_000_000;
/// `/delta/recorder` counters are written this often.
const STATS_INTERVAL: Duration = Duration::from_secs(1);

/// Errors of the recording process.
#[derive(Debug, Error)]
pub enum RecordError {
    /// The log could not be started.
    #[error(transparent)]
    Write(#[from] WriterError),
    /// The IPC services could not be opened.
    #[error("IPC: {0}")]
    Ipc(#[from] IpcError),
    /// The live view could not start.
    #[error(transparent)]
    Live(#[from] LiveError),
}

delta_ipc::ipc_error_from!(RecordError);

/// What the recorder kept and lost, per topic.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSummary {
    /// Topic names (the stack's topics, in [`COUNTED_TOPICS`] order).
    pub topics: Vec<String>,
    /// Samples received per topic (from the stack's writer of the topic).
    pub received: Vec<u64>,
    /// Samples published but not recorded, per topic ([`crate::losses`]).
    pub lost: Vec<u64>,
    /// Cycles never published per topic (missed or skipped by the stack, [`crate::losses`]).
    pub never_published: Vec<u64>,
    /// Samples from publishers other than the stack's writer, per topic (recorded, not
    /// counted in the above).
    pub foreign: Vec<u64>,
    /// Why the recorder stopped.
    pub stopped_because: String,
    /// The log (`None`: live view only): its files, what the budget deleted, and why and
    /// from when the recording stopped early, if it did.
    pub log: Option<RunOutcome>,
    /// The live view's counters, if it was on.
    pub live: Option<delta_rt::child_report::LiveCounts>,
}

/// The process of the stack that writes each of [`COUNTED_TOPICS`].
pub const WRITERS: [Role; 6] = [
    Role::Plant,
    Role::Controller,
    Role::Supervisor,
    Role::Controller,
    Role::Supervisor,
    Role::Supervisor,
];

/// Keeps the recorder off the controller's core (best effort; returns whether it did).
fn avoid_controller_core(cfg: &StackConfig) -> bool {
    let Some(ctrl) = cfg.realtime.controller_core else {
        return false;
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cores < 2 || ctrl >= cores {
        return false;
    }
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes within it; sched_setaffinity reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for c in (0..cores).filter(|&c| c != ctrl) {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// Pid of the live node `<instance>.controller`, from iceoryx2's node list.
fn controller_pid(instance: &str) -> Option<u32> {
    use iceoryx2::node::NodeView as _;
    use iceoryx2::prelude::*;
    let want = format!("{instance}.controller");
    let mut pid = None;
    let _ = Node::<ipc::Service>::list(delta_ipc::services::iceoryx_config(), |state| {
        if let NodeState::Alive(view) = &state
            && let Some(d) = view.details()
            && d.name().as_str() == want
        {
            pid = u32::try_from(d.process_id().value()).ok();
        }
        CallbackProgression::Continue
    });
    pid
}

struct Counters {
    trackers: [TopicLosses; 6],
    writers: [PublisherIdentity; 6],
    last_cycle: u64,
    stats_seq: u64,
}

impl Counters {
    fn stats(&self, final_stats: bool) -> RecorderStatsRecord {
        RecorderStatsRecord {
            seq: self.stats_seq,
            t_ns: delta_rt::clock::monotonic_ns(),
            cycle: self.last_cycle,
            topics: COUNTED_TOPICS.iter().map(|t| (*t).to_owned()).collect(),
            received: self.trackers.iter().map(|t| t.received).collect(),
            lost: self.trackers.iter().map(|t| t.lost).collect(),
            never_published: self.trackers.iter().map(|t| t.never_published()).collect(),
            foreign: self.trackers.iter().map(|t| t.foreign).collect(),
            final_stats,
            // Filled by the live view when it is on (`LiveFeed::fill_stats`).
            live_on: false,
            live_queued: vec![0; COUNTED_TOPICS.len()],
            live_queue_dropped: vec![0; COUNTED_TOPICS.len()],
            live_client_dropped: 0,
            live_clients: 0,
        }
    }
}

/// What the writer of `cfg`'s run is made with.
fn run_spec(cfg: &StackConfig, config_path: &Path) -> RunSpec {
    let clock = match cfg.run.clock {
        ClockMode::Realtime => LogClock::monotonic_now(),
        ClockMode::Lockstep => LogClock::virtual_from_now(cfg.run.period_ns),
    };
    RunSpec {
        cfg: cfg.recorder.clone(),
        run_duration_s: cfg.run.duration_s,
        period_ns: cfg.run.period_ns,
        clock,
        scene_path_m: convert::reference_path_m(cfg),
        metadata: vec![
            (
                METADATA_RUN.to_owned(),
                convert::run_metadata(cfg, config_path),
            ),
            (METADATA_MACHINE.to_owned(), machine::machine_facts()),
        ],
        run_id: format!(
            "{}-{}-{}",
            cfg.run.instance,
            crate::writer::epoch_ns(),
            std::process::id()
        ),
    }
}

/// Drains one subscriber: counts each sample ([`TopicLosses`]), hands it to the live view,
/// then to `write`. Returns how many it received.
fn drain<T: Payload + PublishedCount + LivePayload>(
    port: &Incoming<T>,
    losses: &mut TopicLosses,
    writer: &PublisherIdentity,
    mut live: Option<&mut LiveFeed>,
    mut write: impl FnMut(&T),
) -> usize {
    let mut n = 0;
    while let Ok(Some(sample)) = port.subscriber.receive() {
        n += 1;
        let origin = PublisherId::of_sample(&sample);
        let v = *sample;
        drop(sample);
        losses.observe(origin, v.seq(), &v, || writer.owns(&port.service, origin));
        if let Some(feed) = live.as_deref_mut() {
            feed.offer(&v);
        }
        write(&v);
    }
    n
}

/// The recorder's loop state: its counters, how the run's end is seen, the live view.
struct Recording {
    instance: String,
    kin: DeltaKinematics,
    limit_nm: f64,
    scene_decimation: u64,
    lockstep: bool,
    counters: Counters,
    live: Option<(LiveFeed, LiveView)>,
    faults: crate::fault::RecorderFaults,
    rt_written: bool,
    next_tick: u64,
    last_stats: Instant,
    /// When the supervisor said the run ended.
    ended_at: Option<Instant>,
    /// The last drain that found something, once the run has ended (the grace counts from it).
    last_after_end: Option<Instant>,
}

impl Recording {
    fn new(cfg: &StackConfig, live: Option<(LiveFeed, LiveView)>) -> Self {
        Self {
            instance: cfg.run.instance.clone(),
            kin: DeltaKinematics::new(&cfg.robot),
            limit_nm: cfg.safety.torque_limit_nm,
            scene_decimation: u64::from(cfg.recorder.scene_decimation.max(1)),
            lockstep: cfg.run.clock == ClockMode::Lockstep,
            counters: Counters {
                trackers: Default::default(),
                writers: WRITERS.map(|r| PublisherIdentity::of_role(&cfg.run.instance, r)),
                last_cycle: 0,
                stats_seq: 0,
            },
            live,
            faults: crate::fault::RecorderFaults::new(&cfg.fault_injection),
            rt_written: false,
            next_tick: delta_rt::clock::monotonic_ns(),
            last_stats: Instant::now(),
            ended_at: None,
            last_after_end: None,
        }
    }

    /// Drains every subscriber into the log; returns how many samples came.
    fn drain(&mut self, ports: &RecorderPorts, mut log: Option<&mut RunWriter>) -> usize {
        let c = &mut self.counters;
        macro_rules! feed {
            () => {
                self.live.as_mut().map(|(f, _)| f)
            };
        }
        let (kin, limit, dec) = (&self.kin, self.limit_nm, self.scene_decimation);
        let [sensor, cmd, torque, state, sup, events] = &mut c.trackers;
        let w = &c.writers;
        let mut n = drain(&ports.sensor, sensor, &w[0], feed!(), |s| {
            if let Some(log) = log.as_deref_mut() {
                log.write_record(&convert::sensor_record(s));
                if s.seq % dec == 0
                    && let Some(g) = convert::geometry_of(kin, &s.q_rad)
                {
                    log.write_pose(s.seq, s.t_sample_ns, &g);
                }
            }
        });
        n += drain(&ports.torque_cmd, cmd, &w[1], feed!(), |t| {
            if let Some(log) = log.as_deref_mut() {
                log.write_record(&convert::torque_cmd_record(t));
            }
        });
        n += drain(&ports.torque, torque, &w[2], feed!(), |t| {
            if let Some(log) = log.as_deref_mut() {
                log.write_record(&convert::torque_record(t, limit));
            }
        });
        let last_cycle = &mut c.last_cycle;
        n += drain(&ports.controller_state, state, &w[3], feed!(), |s| {
            *last_cycle = (*last_cycle).max(s.seq);
            if let Some(log) = log.as_deref_mut() {
                log.write_record(&convert::controller_state_record(s));
            }
        });
        let ended_at = &mut self.ended_at;
        n += drain(&ports.supervisor_state, sup, &w[4], feed!(), |s| {
            let mode = convert::supervisor_mode(s.state);
            if matches!(
                mode,
                Some(SupervisorMode::Finished | SupervisorMode::TorqueOff)
            ) {
                ended_at.get_or_insert_with(Instant::now);
            }
            if let Some(log) = log.as_deref_mut() {
                log.write_record(&convert::supervisor_state_record(s));
            }
        });
        n += drain(&ports.events, events, &w[5], feed!(), |e| {
            if EventKind::from_code(e.kind) == Some(EventKind::RunFinished) {
                ended_at.get_or_insert_with(Instant::now);
            }
            if let Some(log) = log.as_deref_mut() {
                log.write_event(&convert::event_record(e));
            }
        });
        n
    }

    /// What comes after a drain: the controller's real-time settings (once its first state
    /// arrived: it has set them up by then), the injected stall, the counters every second,
    /// the flush and the split.
    fn after_drain(&mut self, log: Option<&mut RunWriter>, n: usize) {
        let now = Instant::now();
        if n > 0 && self.ended_at.is_some() {
            self.last_after_end = Some(now);
        }
        self.faults.after_drain(self.counters.last_cycle);
        let Some(log) = log else {
            self.write_stats(None, now);
            return;
        };
        if !self.rt_written && self.counters.trackers[3].received > 0 {
            self.rt_written = true;
            match controller_pid(&self.instance) {
                Some(pid) => {
                    log.write_metadata(METADATA_CONTROLLER_RT, machine::sched_metadata(pid))
                }
                None => tracing::warn!("controller node not found: its scheduling is not logged"),
            }
        }
        self.write_stats(Some(&mut *log), now);
        log.maybe_flush(now);
        log.after_drain(now);
    }

    /// `/delta/recorder` every [`STATS_INTERVAL`].
    fn write_stats(&mut self, log: Option<&mut RunWriter>, now: Instant) {
        if now.duration_since(self.last_stats) < STATS_INTERVAL {
            return;
        }
        let stats = self.stats(false);
        if let Some(log) = log {
            log.write_record(&stats);
        }
        self.counters.stats_seq += 1;
        self.last_stats = now;
    }

    /// The counters now, the live view's filled in and handed the record.
    fn stats(&mut self, final_stats: bool) -> RecorderStatsRecord {
        let mut stats = self.counters.stats(final_stats);
        if let Some((feed, _)) = self.live.as_mut() {
            feed.fill_stats(&mut stats);
            feed.offer_stats(&stats);
        }
        stats
    }

    /// Why the loop ends now, if it does (after a drain that found `n` samples): the run
    /// ended (quiet for the grace, and in lockstep the plant gone), a stop was requested, or
    /// the recording stopped. Otherwise it sleeps until the next tick when nothing came.
    fn end(&mut self, n: usize, ports: &RecorderPorts, log: Option<&RunWriter>) -> Option<String> {
        if let Some(stop) = log.and_then(RunWriter::stopped) {
            return Some(format!("the recording stopped: {}", stop.reason));
        }
        if n > 0 {
            return None;
        }
        let now = Instant::now();
        if let Some(t) = self.ended_at {
            let plant_gone = publisher_count(&ports.sensor.service) == 0;
            let publishers_gone = plant_gone
                && publisher_count(&ports.torque.service) == 0
                && publisher_count(&ports.controller_state.service) == 0;
            let quiet = now.duration_since(self.last_after_end.unwrap_or(t)) >= END_GRACE;
            let plant_done =
                !self.lockstep || plant_gone || now.duration_since(t) >= LOCKSTEP_END_CAP;
            if publishers_gone || (quiet && plant_done) {
                return Some("the run ended".into());
            }
        }
        if delta_rt::signal::stop_requested() {
            return Some("stop requested (SIGINT/SIGTERM)".into());
        }
        let mono = delta_rt::clock::monotonic_ns();
        self.next_tick = self.next_tick.saturating_add(TICK_NS).max(mono);
        delta_rt::clock::sleep_until_ns(self.next_tick);
        None
    }

    /// Ends the recording: the final counters into the log and its `delta.recorder` metadata,
    /// every file closed, the live view stopped.
    fn finish(mut self, log: Option<RunWriter>, stopped_because: String) -> RecordSummary {
        let stats = self.stats(true);
        let log = log.map(|mut log| {
            log.write_record(&stats);
            let mut meta = BTreeMap::new();
            for (i, topic) in COUNTED_TOPICS.iter().enumerate() {
                meta.insert(format!("{topic}.received"), stats.received[i].to_string());
                meta.insert(format!("{topic}.lost"), stats.lost[i].to_string());
                meta.insert(
                    format!("{topic}.never_published"),
                    stats.never_published[i].to_string(),
                );
                meta.insert(format!("{topic}.foreign"), stats.foreign[i].to_string());
            }
            meta.insert("stopped_because".into(), stopped_because.clone());
            log.finish(Some((METADATA_RECORDER, meta)))
        });
        let live = self.live.take().map(|(feed, view)| view.finish(feed));
        RecordSummary {
            topics: stats.topics,
            received: stats.received,
            lost: stats.lost,
            never_published: stats.never_published,
            foreign: stats.foreign,
            stopped_because,
            log,
            live,
        }
    }
}

/// Records the stack `cfg.run.instance` into `out` (if given: a file, or a split run's
/// folder, [`RunWriter`]) and serves it live on `live` (if given, [`crate::live`]) until the
/// run ends or the recording cannot go on.
pub fn run(
    cfg: &StackConfig,
    config_path: &Path,
    out: Option<&Path>,
    live: Option<SocketAddr>,
) -> Result<RecordSummary, RecordError> {
    delta_rt::signal::install_stop_handler();
    let pinned = avoid_controller_core(cfg);
    // After the move off the controller's core: the live view's threads inherit it.
    let live = live.map(|addr| LiveView::start(addr, cfg)).transpose()?;
    let mut log = out
        .map(|p| RunWriter::open(p, run_spec(cfg, config_path)))
        .transpose()?;
    let node = StackNode::new(&delta_rt::ipc_settings(cfg), Role::Recorder)?;
    let ports = delta_ipc::open_recorder_ports(&node)?;
    tracing::info!(
        instance = %cfg.run.instance,
        out = %log.as_ref().map_or("(none)".into(), |l| l.path().display().to_string()),
        off_controller_core = pinned,
        "recording"
    );
    let mut rec = Recording::new(cfg, live);
    let stopped_because = loop {
        let n = rec.drain(&ports, log.as_mut());
        rec.after_drain(log.as_mut(), n);
        if let Some(why) = rec.end(n, &ports, log.as_ref()) {
            break why;
        }
    };
    Ok(rec.finish(log, stopped_because))
}
