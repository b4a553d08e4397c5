//! The live view: the run's topics over the Foxglove WebSocket protocol while it runs
//! (`recorder record --live HOST:PORT`, started by `supervisor run --live`).
//!
//! It lives in the recorder process, fed by the recorder's own subscriptions, and never makes
//! the recorder's loop wait:
//!
//! ```text
//! recorder loop --try_send--> [bounded queue, live.queue_samples] --> live-view thread
//!   (drains iceoryx2,            full: the sample is dropped for        JSON, Foxglove SDK
//!    writes the log)             the live view and counted              channels (RawChannel)
//!                                                                           |
//!                 client <-- [bounded queue per client] <-- relay <-- SDK WebSocketServer
//!                            full: messageData dropped, counted            (127.0.0.1:ephemeral)
//! ```
//!
//! - Decimation by `seq` ([`delta_core::config::LiveConfig`]), in the recorder's loop before
//!   the queue: a topic at `r` Hz carries the samples whose `seq` is a multiple of
//!   `round(loop rate / r)`, the same samples in every run. `/tf` and `/delta/scene` come from
//!   the sensor samples at `live.scene_hz`. Events, `/delta/log` and `/delta/recorder` are
//!   never decimated.
//! - The same JSON records and `jsonschema` schemas as the log ([`crate::schema`],
//!   [`crate::messages`]) and the `foxglove.*` schemas for `/tf`, `/delta/scene`,
//!   `/delta/log` ([`crate::foxglove`]).
//! - Message time (the `messageData` timestamp): the wall-clock time of the sample's time of
//!   validity: realtime, its monotonic time plus the offset of `CLOCK_REALTIME` measured at
//!   start; lockstep, the start of the run plus `seq` periods.
//! - The SDK's server listens on an ephemeral loopback port; the user's address is served by
//!   [`crate::live_relay`], which lets viewers that only know `foxglove.websocket.v1` in and
//!   counts what a slow client loses.
//! - Threads: `live-view` (JSON and the SDK), the SDK's tokio runtime, the relay's threads.
//!   All are created after the recorder moved itself off the controller's core, and inherit
//!   that affinity; none is real-time.

use std::net::{SocketAddr, TcpListener};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use delta_core::config::{ClockMode, LiveConfig, StackConfig};
use delta_core::kinematics::DeltaKinematics;
use delta_ipc::{ControllerState, Event, GatedTorque, SensorSample, SupervisorState, TorqueCmd};
use delta_rt::child_report::LiveCounts;
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use serde::Serialize;
use thiserror::Error;

use crate::convert;
use crate::live_relay::{self, RelayCounters};
use crate::messages::COUNTED_TOPICS as TOPICS;
use crate::messages::{
    ControllerStateRecord, EventRecord, GatedTorqueRecord, LogRecord, RECORD_TOPICS,
    RecorderStatsRecord, SensorRecord, SupervisorStateRecord, TOPIC_LOG, TOPIC_SCENE, TOPIC_TF,
    TorqueCmdRecord,
};
use crate::writer::LogClock;
use crate::{foxglove as fx, schema};

/// After the last sample, the live view waits this long for the SDK and the relay to hand
/// the last messages to the clients before the server stops.
const LINGER: Duration = Duration::from_millis(300);

/// Errors of starting the live view.
#[derive(Debug, Error)]
pub enum LiveError {
    /// The address cannot be listened on (in use, not local, no permission).
    #[error("live view: cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The Foxglove SDK refused a channel or its server.
    #[error("live view: Foxglove SDK: {0}")]
    Sdk(#[from] foxglove::FoxgloveError),
    /// A thread could not be started.
    #[error("live view: cannot start a thread: {0}")]
    Thread(std::io::Error),
}

/// A sample on its way to the live view's thread. The payloads are stored inline: the queue's
/// slots are allocated once, and handing a sample over allocates nothing (boxing the large
/// variants would allocate per sample in the recorder's loop).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum LiveSample {
    /// A sensor sample: `record` for `/delta/sensor`, `pose` for `/tf` and `/delta/scene`.
    Sensor {
        /// The payload.
        sample: SensorSample,
        /// Publish it on `/delta/sensor`.
        record: bool,
        /// Publish the robot's pose from it.
        pose: bool,
    },
    /// `/delta/torque_cmd`.
    TorqueCmd(TorqueCmd),
    /// `/delta/torque`.
    Torque(GatedTorque),
    /// `/delta/controller_state`.
    ControllerState(ControllerState),
    /// `/delta/supervisor_state`.
    SupervisorState(SupervisorState),
    /// `/delta/events` and `/delta/log`.
    Event(Event),
    /// `/delta/recorder`.
    Stats(Box<RecorderStatsRecord>),
}

/// A payload the recorder hands to the live view.
pub trait LivePayload: Copy {
    /// Its index in [`TOPICS`] (the recorder's counters).
    const TOPIC: usize;
    /// Its cycle (`seq`; events: their running number, never decimated).
    fn seq(&self) -> u64;
    /// The queued sample.
    fn into_sample(self, record: bool, pose: bool) -> LiveSample;
}

macro_rules! live_payload {
    ($t:ty, $i:expr, $variant:ident) => {
        impl LivePayload for $t {
            const TOPIC: usize = $i;
            fn seq(&self) -> u64 {
                self.seq
            }
            fn into_sample(self, _record: bool, _pose: bool) -> LiveSample {
                LiveSample::$variant(self)
            }
        }
    };
}

impl LivePayload for SensorSample {
    const TOPIC: usize = 0;
    fn seq(&self) -> u64 {
        self.seq
    }
    fn into_sample(self, record: bool, pose: bool) -> LiveSample {
        LiveSample::Sensor {
            sample: self,
            record,
            pose,
        }
    }
}
live_payload!(TorqueCmd, 1, TorqueCmd);
live_payload!(GatedTorque, 2, Torque);
live_payload!(ControllerState, 3, ControllerState);
live_payload!(SupervisorState, 4, SupervisorState);
live_payload!(Event, 5, Event);

/// The recorder's end of the live view: decimates, hands samples over without waiting, counts.
#[derive(Debug)]
pub struct LiveFeed {
    tx: SyncSender<LiveSample>,
    /// Seq decimation of the five cyclic topics, in [`TOPICS`] order.
    decimation: [u64; 5],
    scene_decimation: u64,
    queued: [u64; TOPICS.len()],
    queue_dropped: [u64; TOPICS.len()],
    relay: Arc<RelayCounters>,
    addr: SocketAddr,
}

impl LiveFeed {
    /// Hands `p` to the live view if its `seq` is kept by the topic's decimation; never
    /// waits: a full queue drops it for the live view (counted).
    pub fn offer<P: LivePayload>(&mut self, p: &P) {
        let i = P::TOPIC;
        let seq = p.seq();
        let record = self
            .decimation
            .get(i)
            .is_none_or(|d| seq.is_multiple_of(*d));
        let pose = i == SensorSample::TOPIC && seq.is_multiple_of(self.scene_decimation);
        if !record && !pose {
            return;
        }
        match self.tx.try_send(p.into_sample(record, pose)) {
            Ok(()) => self.queued[i] += 1,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.queue_dropped[i] += 1
            }
        }
    }

    /// Hands a `/delta/recorder` record to the live view (not counted per topic).
    pub fn offer_stats(&mut self, stats: &RecorderStatsRecord) {
        let _ = self.tx.try_send(LiveSample::Stats(Box::new(stats.clone())));
    }

    /// Fills the `live_*` fields of a `/delta/recorder` record.
    pub fn fill_stats(&self, stats: &mut RecorderStatsRecord) {
        stats.live_on = true;
        stats.live_queued = self.queued.to_vec();
        stats.live_queue_dropped = self.queue_dropped.to_vec();
        stats.live_client_dropped = self.relay.client_dropped.load(Ordering::Relaxed);
        stats.live_clients = self.relay.clients.load(Ordering::Relaxed);
    }

    /// The counters now, for the end-of-run report.
    pub fn counts(&self) -> LiveCounts {
        LiveCounts {
            address: self.addr.to_string(),
            queued: self.queued.to_vec(),
            queue_dropped: self.queue_dropped.to_vec(),
            client_dropped: self.relay.client_dropped.load(Ordering::Relaxed),
            connections: self.relay.connections.load(Ordering::Relaxed),
        }
    }
}

/// The running live view: its thread and the SDK's server.
#[derive(Debug)]
pub struct LiveView {
    thread: JoinHandle<()>,
    server: WebSocketServerHandle,
}

impl LiveView {
    /// Listens on `addr` and starts the SDK's server and the live view's thread.
    pub fn start(addr: SocketAddr, cfg: &StackConfig) -> Result<(LiveFeed, LiveView), LiveError> {
        let listener =
            TcpListener::bind(addr).map_err(|source| LiveError::Bind { addr, source })?;
        let addr = listener.local_addr().unwrap_or(addr);
        let ctx = Context::new();
        let channels = Channels::new(&ctx)?;
        let server = ctx
            .websocket_server()
            .name(concat!("delta-rt recorder ", env!("CARGO_PKG_VERSION")))
            .bind("127.0.0.1", 0)
            .start_blocking()?;
        let backend = SocketAddr::from(([127, 0, 0, 1], server.port()));
        let relay = Arc::new(RelayCounters::default());
        live_relay::spawn(
            listener,
            backend,
            cfg.live.client_queue_messages as usize,
            relay.clone(),
        )
        .map_err(LiveError::Thread)?;

        let (tx, rx) = sync_channel(cfg.live.queue_samples as usize);
        let publisher = Publisher {
            channels,
            // The log's time rule (`LogClock`): the wall-clock time of each record's time of
            // validity.
            clock: match cfg.run.clock {
                ClockMode::Realtime => LogClock::monotonic_now(),
                ClockMode::Lockstep => LogClock::virtual_from_now(cfg.run.period_ns),
            },
            kin: DeltaKinematics::new(&cfg.robot),
            path_m: convert::reference_path_m(cfg)
                .into_iter()
                .map(fx::Xyz::from)
                .collect(),
            limit_nm: cfg.safety.torque_limit_nm,
            buf: Vec::with_capacity(4096),
        };
        let thread = std::thread::Builder::new()
            .name("live-view".into())
            .spawn(move || publisher.run(rx))
            .map_err(LiveError::Thread)?;
        let l = &cfg.live;
        let period = cfg.run.period_ns;
        let feed = LiveFeed {
            tx,
            decimation: [
                LiveConfig::decimation(l.sensor_hz, period),
                LiveConfig::decimation(l.torque_cmd_hz, period),
                LiveConfig::decimation(l.torque_hz, period),
                LiveConfig::decimation(l.controller_state_hz, period),
                LiveConfig::decimation(l.supervisor_state_hz, period),
            ],
            scene_decimation: LiveConfig::decimation(l.scene_hz, period),
            queued: [0; TOPICS.len()],
            queue_dropped: [0; TOPICS.len()],
            relay,
            addr,
        };
        tracing::info!(
            %addr,
            decimation = ?feed.decimation,
            scene_decimation = feed.scene_decimation,
            "live view: serving the run over the Foxglove WebSocket protocol"
        );
        Ok((feed, LiveView { thread, server }))
    }

    /// Ends the live view after the last sample of `feed`: the thread publishes what is
    /// queued, the clients get a moment to receive it, the server stops. Returns the final
    /// counters.
    pub fn finish(self, feed: LiveFeed) -> LiveCounts {
        let counts = feed.counts();
        drop(feed); // the thread ends once it has published what was queued
        let _ = self.thread.join();
        std::thread::sleep(LINGER);
        self.server.stop().detach_all();
        counts
    }
}

/// The SDK channels, one per topic of the log.
struct Channels {
    /// The SDK's context (its server and channels hold it weakly: it must live as long).
    _ctx: Arc<Context>,
    /// The project's records, in [`RECORD_TOPICS`] order.
    records: [Arc<RawChannel>; RECORD_TOPICS.len()],
    tf: Arc<RawChannel>,
    scene: Arc<RawChannel>,
    log: Arc<RawChannel>,
}

fn record_channel<R: LogRecord>(ctx: &Arc<Context>) -> Result<Arc<RawChannel>, LiveError> {
    let schema = Schema::new(
        R::SCHEMA_NAME,
        "jsonschema",
        schema::record_schema_bytes::<R>(),
    );
    Ok(ctx
        .channel_builder(R::TOPIC)
        .message_encoding("json")
        .schema(schema)
        .build_raw()?)
}

fn foxglove_channel(
    ctx: &Arc<Context>,
    topic: &str,
    name: &str,
    text: &'static str,
) -> Result<Arc<RawChannel>, LiveError> {
    let schema = Schema::new(name, "jsonschema", text.as_bytes());
    Ok(ctx
        .channel_builder(topic)
        .message_encoding("json")
        .schema(schema)
        .build_raw()?)
}

impl Channels {
    fn new(ctx: &Arc<Context>) -> Result<Self, LiveError> {
        Ok(Self {
            _ctx: ctx.clone(),
            records: [
                record_channel::<SensorRecord>(ctx)?,
                record_channel::<TorqueCmdRecord>(ctx)?,
                record_channel::<GatedTorqueRecord>(ctx)?,
                record_channel::<ControllerStateRecord>(ctx)?,
                record_channel::<SupervisorStateRecord>(ctx)?,
                record_channel::<EventRecord>(ctx)?,
                record_channel::<RecorderStatsRecord>(ctx)?,
            ],
            tf: foxglove_channel(
                ctx,
                TOPIC_TF,
                "foxglove.FrameTransforms",
                schema::FOXGLOVE_FRAME_TRANSFORMS,
            )?,
            scene: foxglove_channel(
                ctx,
                TOPIC_SCENE,
                "foxglove.SceneUpdate",
                schema::FOXGLOVE_SCENE_UPDATE,
            )?,
            log: foxglove_channel(ctx, TOPIC_LOG, "foxglove.Log", schema::FOXGLOVE_LOG)?,
        })
    }
}

/// The live view's thread: turns samples into JSON and logs them on the SDK's channels.
struct Publisher {
    channels: Channels,
    clock: LogClock,
    kin: DeltaKinematics,
    /// The plate's reference path, drawn in every scene as in the log.
    path_m: Vec<fx::Xyz>,
    limit_nm: f64,
    buf: Vec<u8>,
}

impl Publisher {
    fn run(mut self, rx: Receiver<LiveSample>) {
        for sample in rx {
            self.publish(sample);
        }
    }

    fn log<T: Serialize>(&mut self, channel: usize, epoch_ns: u64, msg: &T) {
        let ch = match channel {
            CH_TF => &self.channels.tf,
            CH_SCENE => &self.channels.scene,
            CH_LOG => &self.channels.log,
            i => &self.channels.records[i],
        };
        if !ch.has_sinks() {
            return; // nobody subscribed: no JSON
        }
        self.buf.clear();
        if serde_json::to_writer(&mut self.buf, msg).is_ok() {
            ch.log_with_meta(&self.buf, PartialMetadata::with_log_time(epoch_ns));
        }
    }

    fn record<R: LogRecord>(&mut self, rec: &R) {
        let t = self.clock.log_time_ns(rec.cycle(), rec.valid_time_ns());
        self.log(R::INDEX, t, rec);
    }

    fn publish(&mut self, sample: LiveSample) {
        match sample {
            LiveSample::Sensor {
                sample,
                record: r,
                pose,
            } => {
                if r {
                    self.record(&convert::sensor_record(&sample));
                }
                if pose && let Some(g) = convert::geometry_of(&self.kin, &sample.q_rad) {
                    let t = self.clock.log_time_ns(sample.seq, sample.t_sample_ns);
                    self.log(CH_TF, t, &fx::frame_transforms(t, &g));
                    self.log(CH_SCENE, t, &fx::scene_update(t, &g, &self.path_m));
                }
            }
            LiveSample::TorqueCmd(t) => self.record(&convert::torque_cmd_record(&t)),
            LiveSample::Torque(t) => {
                let limit = self.limit_nm;
                self.record(&convert::torque_record(&t, limit))
            }
            LiveSample::ControllerState(c) => self.record(&convert::controller_state_record(&c)),
            LiveSample::SupervisorState(s) => self.record(&convert::supervisor_state_record(&s)),
            LiveSample::Event(e) => {
                let ev = convert::event_record(&e);
                self.record(&ev);
                let t = self.clock.log_time_ns(ev.cycle, ev.t_ns);
                self.log(CH_LOG, t, &fx::event_log_line(t, &ev));
            }
            LiveSample::Stats(s) => self.record(s.as_ref()),
        }
    }
}

/// Channel numbers past the records (see [`Publisher::log`]).
const CH_TF: usize = RECORD_TOPICS.len();
const CH_SCENE: usize = RECORD_TOPICS.len() + 1;
const CH_LOG: usize = RECORD_TOPICS.len() + 2;

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(capacity: usize) -> (LiveFeed, Receiver<LiveSample>) {
        let (tx, rx) = sync_channel(capacity);
        let sut = LiveFeed {
            tx,
            decimation: [10, 1, 1, 1, 1],
            scene_decimation: 33,
            queued: [0; TOPICS.len()],
            queue_dropped: [0; TOPICS.len()],
            relay: Arc::new(RelayCounters::default()),
            addr: SocketAddr::from(([127, 0, 0, 1], 8765)),
        };
        (sut, rx)
    }

    fn sensor(seq: u64) -> SensorSample {
        SensorSample {
            seq,
            t_sample_ns: seq * 1_000_000,
            t_publish_ns: seq * 1_000_000,
            q_rad: [0.0; 3],
            tau_applied_nm: [0.0; 3],
            tau_applied_seq: 0,
            tau_applied_gate_seq: delta_ipc::NO_SEQ,
            flags: 0,
            torque_gaps: 0,
            tau_applied_mode: 2,
            refused_torques: 0,
            published: seq + 1,
        }
    }

    #[test]
    fn when_samples_are_offered_expect_only_multiples_of_the_decimations_queued() {
        let (mut sut, rx) = feed(1000);
        for seq in 0..100 {
            sut.offer(&sensor(seq));
        }
        drop(sut);
        let kept: Vec<(u64, bool, bool)> = rx
            .iter()
            .map(|s| match s {
                LiveSample::Sensor {
                    sample,
                    record,
                    pose,
                } => (sample.seq, record, pose),
                other => panic!("{other:?}"),
            })
            .collect();
        // Multiples of 10 for /delta/sensor, of 33 for the pose: 0 (both), 10, 20, 30, 33, ...
        let seqs: Vec<u64> = kept.iter().map(|k| k.0).collect();
        assert_eq!(seqs, [0, 10, 20, 30, 33, 40, 50, 60, 66, 70, 80, 90, 99]);
        assert_eq!(kept[0], (0, true, true));
        assert_eq!(kept[4], (33, false, true));
        assert_eq!(kept[1], (10, true, false));
    }

    #[test]
    fn when_the_queue_is_full_expect_the_sample_dropped_and_counted_not_waited_for() {
        let (mut sut, _rx) = feed(2);
        for seq in 0..100 {
            sut.offer(&sensor(seq));
        }
        let c = sut.counts();
        assert_eq!(c.queued[0], 2);
        assert_eq!(c.queue_dropped[0], 13 - 2);
        let mut stats = RecorderStatsRecord::default();
        sut.fill_stats(&mut stats);
        assert!(stats.live_on);
        assert_eq!(stats.live_queue_dropped[0], 11);
    }
}
