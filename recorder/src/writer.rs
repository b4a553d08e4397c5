//! The MCAP writer of a run: channels, JSON messages, time stamps, flushing, metadata.
//!
//! Every channel is registered when the file is created, so its schema is in the file even if
//! no message ever arrives. Messages are JSON (`json` message encoding, `jsonschema` schemas);
//! the MCAP log time is ns since the Unix epoch ([`LogClock`]), the publish time the sample's
//! own time. The file is chunked and zstd-compressed on the writing thread (no compression
//! threads), and [`LogWriter::maybe_flush`] closes the open chunk at least every
//! `recorder.flush_interval_ms`, so a crash loses at most that much.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use delta_core::config::RecorderConfig;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;
use thiserror::Error;

use crate::foxglove::{self, RobotGeometry};
use crate::messages::{
    ControllerStateRecord, EventRecord, GatedTorqueRecord, LogRecord, RECORD_TOPICS,
    RecorderStatsRecord, SensorRecord, SupervisorStateRecord, TOPIC_LOG, TOPIC_SCENE, TOPIC_TF,
    TorqueCmdRecord,
};
use crate::schema;

/// Name of the metadata record describing the run (configuration, controller, scenario...).
pub const METADATA_RUN: &str = "delta.run";
/// Name of the metadata record with the machine's facts.
pub const METADATA_MACHINE: &str = "delta.machine";
/// Name of the metadata record with the real-time settings the controller obtained.
pub const METADATA_CONTROLLER_RT: &str = "delta.controller_realtime";
/// Name of the metadata record with the recorder's final counters (received/lost per topic).
pub const METADATA_RECORDER: &str = "delta.recorder";

/// Errors of writing a log.
#[derive(Debug, Error)]
pub enum WriterError {
    /// The output file could not be created.
    #[error("cannot create log file {path}: {source}")]
    Create {
        /// Path of the file.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The MCAP library failed (usually an I/O error of the disk).
    #[error("MCAP write failed: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message could not be serialised.
    #[error("JSON serialisation failed: {0}")]
    Json(#[from] serde_json::Error),
}

/// How log times (ns since the Unix epoch) are derived from the samples' own times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogClock {
    /// Realtime mode: sample times are `CLOCK_MONOTONIC`; log time = sample time + the
    /// offset between the realtime and monotonic clocks, measured once at start.
    Monotonic {
        /// `CLOCK_REALTIME - CLOCK_MONOTONIC` at start, ns.
        offset_ns: i128,
    },
    /// Lockstep mode: sample times are virtual (`k period`) but stage stamps are monotonic;
    /// log time = start of the run (epoch) + cycle k x period, for every record.
    Virtual {
        /// Wall-clock time of the start of the run, ns since the Unix epoch.
        start_epoch_ns: u64,
        /// Control period, ns.
        period_ns: u64,
    },
}

/// Reads a POSIX clock, ns.
fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes into it.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// `CLOCK_MONOTONIC`, ns (the clock of the samples' times in realtime mode).
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// `CLOCK_REALTIME`, ns since the Unix epoch.
pub fn epoch_ns() -> u64 {
    clock_ns(libc::CLOCK_REALTIME)
}

impl LogClock {
    /// For realtime mode: measures the offset between the two clocks now.
    pub fn monotonic_now() -> Self {
        let mono = monotonic_ns();
        let real = epoch_ns();
        Self::Monotonic {
            offset_ns: real as i128 - mono as i128,
        }
    }

    /// For lockstep mode: cycle 0 is now.
    pub fn virtual_from_now(period_ns: u64) -> Self {
        Self::Virtual {
            start_epoch_ns: epoch_ns(),
            period_ns,
        }
    }

    /// Log time of a record of cycle `cycle` whose own time is `t_ns`.
    pub fn log_time_ns(&self, cycle: u64, t_ns: u64) -> u64 {
        match *self {
            Self::Monotonic { offset_ns } => {
                (t_ns as i128 + offset_ns).clamp(0, u64::MAX as i128) as u64
            }
            Self::Virtual {
                start_epoch_ns,
                period_ns,
            } => start_epoch_ns.saturating_add(cycle.saturating_mul(period_ns)),
        }
    }
}

/// Channel ids of every topic of the log.
#[derive(Debug, Clone, Copy)]
struct Channels {
    /// The project's records, in [`LogRecord::INDEX`] order.
    records: [u16; RECORD_TOPICS.len()],
    tf: u16,
    scene: u16,
    log: u16,
}

/// Per-topic message counts written so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WrittenCounts {
    /// Records written per topic, in [`RECORD_TOPICS`] order.
    pub records: [u64; RECORD_TOPICS.len()],
    /// `/tf` messages (as many as `/delta/scene`).
    pub poses: u64,
    /// `/delta/log` lines.
    pub log_lines: u64,
    /// All messages.
    pub total: u64,
}

/// Writes one run's log.
pub struct LogWriter<W: Write + Seek> {
    mcap: Writer<W>,
    channels: Channels,
    clock: LogClock,
    buf: Vec<u8>,
    flush_interval: Duration,
    last_flush: Instant,
    counts: WrittenCounts,
}

impl<W: Write + Seek> std::fmt::Debug for LogWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("clock", &self.clock)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

impl LogWriter<BufWriter<File>> {
    /// Creates the file at `path` (replacing it) and registers every channel.
    pub fn create(path: &Path, cfg: &RecorderConfig, clock: LogClock) -> Result<Self, WriterError> {
        let file = File::create(path).map_err(|source| WriterError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Self::new(BufWriter::with_capacity(256 * 1024, file), cfg, clock)
    }
}

fn add_record_channel<R: LogRecord, W: Write + Seek>(
    w: &mut Writer<W>,
    meta: &BTreeMap<String, String>,
) -> Result<u16, WriterError> {
    let schema_id = w.add_schema(
        R::SCHEMA_NAME,
        "jsonschema",
        &schema::record_schema_bytes::<R>(),
    )?;
    Ok(w.add_channel(schema_id, R::TOPIC, "json", meta)?)
}

fn add_foxglove_channel<W: Write + Seek>(
    w: &mut Writer<W>,
    topic: &str,
    name: &str,
    schema_text: &str,
    meta: &BTreeMap<String, String>,
) -> Result<u16, WriterError> {
    let schema_id = w.add_schema(name, "jsonschema", schema_text.as_bytes())?;
    Ok(w.add_channel(schema_id, topic, "json", meta)?)
}

/// zstd level of the chunks. Level 1 rather than zstd's default 3: on this stack's JSON
/// (full-precision floats) it gives files about 8 % smaller for about 40 % less compression
/// CPU (measured on a 30 s realtime log: 14.2 MB at level 1, 15.5 MB at level 3, 14.4 MB at
/// level 12 for four times the CPU). Lossless either way.
pub const ZSTD_LEVEL: u32 = 1;

impl<W: Write + Seek> LogWriter<W> {
    /// Starts a log on `w` with the chunking and flushing of `cfg`.
    pub fn new(w: W, cfg: &RecorderConfig, clock: LogClock) -> Result<Self, WriterError> {
        let mut mcap = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .chunk_size(Some(cfg.chunk_size_bytes))
            .compression_threads(0)
            .compression_level(ZSTD_LEVEL)
            .profile("")
            .library(concat!("delta-rt recorder ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        let meta = BTreeMap::new();
        let channels = Channels {
            records: [
                add_record_channel::<SensorRecord, W>(&mut mcap, &meta)?,
                add_record_channel::<TorqueCmdRecord, W>(&mut mcap, &meta)?,
                add_record_channel::<GatedTorqueRecord, W>(&mut mcap, &meta)?,
                add_record_channel::<ControllerStateRecord, W>(&mut mcap, &meta)?,
                add_record_channel::<SupervisorStateRecord, W>(&mut mcap, &meta)?,
                add_record_channel::<EventRecord, W>(&mut mcap, &meta)?,
                add_record_channel::<RecorderStatsRecord, W>(&mut mcap, &meta)?,
            ],
            tf: add_foxglove_channel(
                &mut mcap,
                TOPIC_TF,
                "foxglove.FrameTransforms",
                schema::FOXGLOVE_FRAME_TRANSFORMS,
                &meta,
            )?,
            scene: add_foxglove_channel(
                &mut mcap,
                TOPIC_SCENE,
                "foxglove.SceneUpdate",
                schema::FOXGLOVE_SCENE_UPDATE,
                &meta,
            )?,
            log: add_foxglove_channel(
                &mut mcap,
                TOPIC_LOG,
                "foxglove.Log",
                schema::FOXGLOVE_LOG,
                &meta,
            )?,
        };
        Ok(Self {
            mcap,
            channels,
            clock,
            buf: Vec::with_capacity(4096),
            flush_interval: Duration::from_millis(cfg.flush_interval_ms),
            last_flush: Instant::now(),
            counts: WrittenCounts::default(),
        })
    }

    /// The clock that turns sample times into log times.
    pub fn clock(&self) -> LogClock {
        self.clock
    }

    /// Messages written so far.
    pub fn counts(&self) -> WrittenCounts {
        self.counts
    }

    fn write_json<T: Serialize>(
        &mut self,
        channel_id: u16,
        sequence: u64,
        log_time: u64,
        publish_time: u64,
        msg: &T,
    ) -> Result<(), WriterError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg)?;
        let header = MessageHeader {
            channel_id,
            // MCAP's sequence is 32 bits; the full `seq` is in the message.
            sequence: sequence as u32,
            log_time,
            publish_time,
        };
        self.mcap.write_to_known_channel(&header, &self.buf)?;
        self.counts.total += 1;
        Ok(())
    }

    /// Writes one record of the project's own topics; its log time comes from its publish
    /// time through the [`LogClock`].
    pub fn write_record<R: LogRecord>(&mut self, rec: &R) -> Result<(), WriterError> {
        let channel = self.channels.records[R::INDEX];
        let publish = rec.publish_time_ns();
        let log_time = self.clock.log_time_ns(rec.cycle(), publish);
        self.write_json(channel, rec.seq(), log_time, publish, rec)?;
        self.counts.records[R::INDEX] += 1;
        Ok(())
    }

    /// Writes `/tf` and `/delta/scene` for the robot's pose at cycle `seq`, sample time
    /// `t_ns`.
    pub fn write_pose(
        &mut self,
        seq: u64,
        t_ns: u64,
        geometry: &RobotGeometry,
    ) -> Result<(), WriterError> {
        let log_time = self.clock.log_time_ns(seq, t_ns);
        let tf = foxglove::frame_transforms(log_time, geometry);
        self.write_json(self.channels.tf, seq, log_time, t_ns, &tf)?;
        let scene = foxglove::scene_update(log_time, geometry);
        self.write_json(self.channels.scene, seq, log_time, t_ns, &scene)?;
        self.counts.poses += 1;
        Ok(())
    }

    /// Writes an event to `/delta/events` and, as a `foxglove.Log` line, to `/delta/log`.
    pub fn write_event(&mut self, ev: &EventRecord) -> Result<(), WriterError> {
        self.write_record(ev)?;
        let log_time = self.clock.log_time_ns(ev.cycle, ev.t_ns);
        let level = if ev.is_fault {
            foxglove::LogLevel::Error
        } else if ev.kind.contains("miss")
            || ev.kind.contains("clamp")
            || ev.kind.contains("stop")
            || ev.kind.contains("off")
        {
            foxglove::LogLevel::Warning
        } else {
            foxglove::LogLevel::Info
        };
        let line = foxglove::Log {
            timestamp: foxglove::Timestamp::from_ns(log_time),
            level: level as u8,
            message: format!(
                "cycle {}: {}{}{}",
                ev.cycle,
                ev.kind,
                if ev.reason_name.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", ev.reason_name)
                },
                if ev.message.is_empty() {
                    String::new()
                } else {
                    format!(": {}", ev.message)
                }
            ),
            name: "supervisor".into(),
            file: String::new(),
            line: 0,
        };
        self.write_json(self.channels.log, ev.cycle, log_time, ev.t_ns, &line)?;
        self.counts.log_lines += 1;
        Ok(())
    }

    /// Writes a metadata record (closes the open chunk first, as the MCAP library does).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), WriterError> {
        self.mcap.write_metadata(&Metadata {
            name: name.into(),
            metadata: entries,
        })?;
        Ok(())
    }

    /// Closes the open chunk and flushes it to the file if `flush_interval_ms` has passed
    /// since the last flush. Returns whether it flushed.
    pub fn maybe_flush(&mut self, now: Instant) -> Result<bool, WriterError> {
        if now.duration_since(self.last_flush) >= self.flush_interval {
            self.flush()?;
            self.last_flush = now;
            Ok(true)
        } else {
            Ok(false)
        }
    }

    /// Closes the open chunk and flushes it to the file now.
    pub fn flush(&mut self) -> Result<(), WriterError> {
        self.mcap.flush()?;
        Ok(())
    }

    /// Writes the summary and the footer; the file is complete.
    pub fn finish(mut self) -> Result<W, WriterError> {
        self.mcap.finish()?;
        Ok(self.mcap.into_inner())
    }
}
