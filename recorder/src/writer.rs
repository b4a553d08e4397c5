//! The MCAP writer of a run: channels, JSON messages, time stamps, flushing, metadata.
//!
//! Messages are JSON (`json` message encoding, `jsonschema` schemas). Times follow one rule in
//! both clock modes ([`LogClock`], docs/RECORDER.md "Time stamps"): the MCAP log time is the
//! run's start on the wall clock plus the record's time of validity since the run's start; the
//! publish time is when the process published it, on the same time base.
//!
//! Every chunk of the file holds messages, so every chunk has message indexes and a time range
//! that bounds exactly its messages' log times (Foxglove Studio refuses a file with a chunk
//! without message indexes, and a chunk with the time range 0..0 makes the data seem to span
//! decades). Therefore every schema and channel is registered together with the first message,
//! in its chunk, and nothing closes a chunk before that message: metadata written before it
//! goes outside any chunk, and [`LogWriter::flush`] before it writes no chunk. Then each
//! channel's schema is in the file as soon as any message is, even for a topic that never
//! carries one. The file is chunked and zstd-compressed on the writing thread (no
//! compression threads), and [`LogWriter::maybe_flush`] closes the open chunk at least every
//! `recorder.flush_interval_ms`, so a crash loses at most that much.

use std::collections::BTreeMap;
use std::io::{Seek, Write};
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
use crate::sink::{SpoolFile, SpoolMeter};

/// Name of the metadata record describing the run (configuration, controller, scenario...).
pub const METADATA_RUN: &str = "delta.run";
/// Name of the metadata record with the machine's facts.
pub const METADATA_MACHINE: &str = "delta.machine";
/// Name of the metadata record with the real-time settings the controller obtained.
pub const METADATA_CONTROLLER_RT: &str = "delta.controller_realtime";
/// Name of the metadata record with the recorder's final counters (received/lost per topic).
pub const METADATA_RECORDER: &str = "delta.recorder";
/// Name of the metadata record that places a file in its split run (`crate::split`): the run's
/// name and id, the file's index and its first cycle.
pub const METADATA_SPLIT: &str = "delta.split";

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
    /// The file could not be written (a full disk, any I/O error).
    #[error("writing {path} failed: {source}")]
    Io {
        /// Path of the file.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
}

/// How a record's own times become its MCAP log and publish times, ns since the Unix epoch.
///
/// One rule for both clocks: log time = the run's start on the wall clock + the record's time
/// of validity since the run's start; publish time = when the process published it, on the
/// same time base (never before the log time).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogClock {
    /// Realtime mode: times of validity and publication are `CLOCK_MONOTONIC`; both are
    /// shifted to the epoch by the offset between the two clocks, measured once at start.
    Monotonic {
        /// `CLOCK_REALTIME - CLOCK_MONOTONIC` at start, ns.
        offset_ns: i128,
    },
    /// Lockstep mode: virtual time. The time of validity of every record of cycle k is
    /// `k x period` (the sensor's `t_sample_ns`), and virtual time stands still within a
    /// cycle, so the publish time equals the log time. (The processes' monotonic stage stamps
    /// stay in the messages' fields.)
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

    /// `(log_time, publish_time)` of a record of cycle `cycle`, valid at `valid_ns` and
    /// published at `published_ns` (both on the record's own clock).
    pub fn stamps(&self, cycle: u64, valid_ns: u64, published_ns: u64) -> (u64, u64) {
        match *self {
            Self::Monotonic { offset_ns } => {
                let to_epoch = |t: u64| (t as i128 + offset_ns).clamp(0, u64::MAX as i128) as u64;
                (to_epoch(valid_ns), to_epoch(published_ns.max(valid_ns)))
            }
            Self::Virtual {
                start_epoch_ns,
                period_ns,
            } => {
                let t = start_epoch_ns.saturating_add(cycle.saturating_mul(period_ns));
                (t, t)
            }
        }
    }

    /// Log time of a record of cycle `cycle` valid at `valid_ns`.
    pub fn log_time_ns(&self, cycle: u64, valid_ns: u64) -> u64 {
        self.stamps(cycle, valid_ns, valid_ns).0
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

/// Per-topic message counts written so far, and what they span.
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
    /// Chunks closed.
    pub chunks: u64,
    /// Earliest and latest log time written, ns since the Unix epoch.
    pub log_time_ns: Option<(u64, u64)>,
    /// Lowest and highest control cycle written (the records' `cycle`).
    pub cycles: Option<(u64, u64)>,
}

fn widen(span: &mut Option<(u64, u64)>, v: u64) {
    *span = Some(span.map_or((v, v), |(a, b)| (a.min(v), b.max(v))));
}

/// Writes one run's log.
pub struct LogWriter<W: Write + Seek> {
    mcap: Writer<W>,
    /// Registered with the first message (see the module's documentation).
    channels: Option<Channels>,
    clock: LogClock,
    buf: Vec<u8>,
    flush_interval: Duration,
    last_flush: Instant,
    counts: WrittenCounts,
    /// The reference path drawn in every `/delta/scene` (empty: none).
    scene_path: Vec<foxglove::Xyz>,
    /// Target size of a chunk (uncompressed message bytes), `recorder.chunk_size_bytes`.
    chunk_size_bytes: u64,
    /// Message bytes in the open chunk.
    open_chunk_bytes: u64,
}

impl<W: Write + Seek> std::fmt::Debug for LogWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("clock", &self.clock)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

/// A log written to a file, a chunk at a time ([`SpoolFile`]).
pub type FileLogWriter = LogWriter<SpoolFile>;

impl LogWriter<SpoolFile> {
    /// Creates the file at `path` (replacing it).
    pub fn create(path: &Path, cfg: &RecorderConfig, clock: LogClock) -> Result<Self, WriterError> {
        let file = SpoolFile::create(path).map_err(|source| WriterError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Self::new(file, cfg, clock)
    }

    /// Creates the file at `path` (replacing it); returns its meter too.
    pub fn create_metered(
        path: &Path,
        cfg: &RecorderConfig,
        clock: LogClock,
    ) -> Result<(Self, SpoolMeter), WriterError> {
        let file = SpoolFile::create(path).map_err(|source| WriterError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let meter = file.meter();
        Ok((Self::new(file, cfg, clock)?, meter))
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

/// Registers every schema and channel of the log (into the open chunk, with the message
/// that caused it).
fn register_channels<W: Write + Seek>(mcap: &mut Writer<W>) -> Result<Channels, WriterError> {
    let meta = BTreeMap::new();
    Ok(Channels {
        records: [
            add_record_channel::<SensorRecord, W>(mcap, &meta)?,
            add_record_channel::<TorqueCmdRecord, W>(mcap, &meta)?,
            add_record_channel::<GatedTorqueRecord, W>(mcap, &meta)?,
            add_record_channel::<ControllerStateRecord, W>(mcap, &meta)?,
            add_record_channel::<SupervisorStateRecord, W>(mcap, &meta)?,
            add_record_channel::<EventRecord, W>(mcap, &meta)?,
            add_record_channel::<RecorderStatsRecord, W>(mcap, &meta)?,
        ],
        tf: add_foxglove_channel(
            mcap,
            TOPIC_TF,
            "foxglove.FrameTransforms",
            schema::FOXGLOVE_FRAME_TRANSFORMS,
            &meta,
        )?,
        scene: add_foxglove_channel(
            mcap,
            TOPIC_SCENE,
            "foxglove.SceneUpdate",
            schema::FOXGLOVE_SCENE_UPDATE,
            &meta,
        )?,
        log: add_foxglove_channel(mcap, TOPIC_LOG, "foxglove.Log", schema::FOXGLOVE_LOG, &meta)?,
    })
}

/// Bytes of every schema of the log (what a summary repeats).
pub fn schema_bytes() -> u64 {
    let records = [
        schema::record_schema_bytes::<SensorRecord>().len(),
        schema::record_schema_bytes::<TorqueCmdRecord>().len(),
        schema::record_schema_bytes::<GatedTorqueRecord>().len(),
        schema::record_schema_bytes::<ControllerStateRecord>().len(),
        schema::record_schema_bytes::<SupervisorStateRecord>().len(),
        schema::record_schema_bytes::<EventRecord>().len(),
        schema::record_schema_bytes::<RecorderStatsRecord>().len(),
    ];
    let foxglove = [
        schema::FOXGLOVE_FRAME_TRANSFORMS,
        schema::FOXGLOVE_SCENE_UPDATE,
        schema::FOXGLOVE_LOG,
    ];
    (records.iter().sum::<usize>() + foxglove.iter().map(|s| s.len()).sum::<usize>()) as u64
}

/// Bytes of an MCAP message record besides its data: opcode, length, channel id, sequence,
/// log and publish times.
const MESSAGE_RECORD_OVERHEAD_BYTES: usize = 1 + 8 + 2 + 4 + 8 + 8;

/// zstd level of the chunks. Level 1 rather than zstd's default 3: on this stack's JSON
/// (full-precision floats) it gives files about 8 % smaller for about 40 % less compression
/// CPU (measured on a 30 s realtime log: 14.2 MB at level 1, 15.5 MB at level 3, 14.4 MB at
/// level 12 for four times the CPU). Lossless either way.
pub const ZSTD_LEVEL: u32 = 1;

impl<W: Write + Seek> LogWriter<W> {
    /// Starts a log on `w` with the chunking and flushing of `cfg`.
    pub fn new(w: W, cfg: &RecorderConfig, clock: LogClock) -> Result<Self, WriterError> {
        let mcap = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            // The writer closes chunks itself ([`LogWriter::write_json`]): the library closes
            // a chunk that has grown past the target *before* the next message, which leaves
            // a chunk of schemas and channels only when they alone exceed the target.
            .chunk_size(None)
            .compression_threads(0)
            .compression_level(ZSTD_LEVEL)
            .profile("")
            .library(concat!("delta-rt recorder ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        Ok(Self {
            mcap,
            channels: None,
            clock,
            buf: Vec::with_capacity(4096),
            flush_interval: Duration::from_millis(cfg.flush_interval_ms),
            last_flush: Instant::now(),
            counts: WrittenCounts::default(),
            scene_path: Vec::new(),
            chunk_size_bytes: cfg.chunk_size_bytes,
            open_chunk_bytes: 0,
        })
    }

    /// Draws `path_m` (points of the plate centre's reference path, base frame, m) in every
    /// `/delta/scene` message from now on.
    pub fn set_scene_path(&mut self, path_m: &[nalgebra::Vector3<f64>]) {
        self.scene_path = path_m.iter().map(|p| foxglove::Xyz::from(*p)).collect();
    }

    /// The clock that turns sample times into log times.
    pub fn clock(&self) -> LogClock {
        self.clock
    }

    /// Messages written so far.
    pub fn counts(&self) -> WrittenCounts {
        self.counts
    }

    /// The channel ids, registering every channel on the first call.
    fn channels(&mut self) -> Result<Channels, WriterError> {
        match self.channels {
            Some(c) => Ok(c),
            None => {
                let c = register_channels(&mut self.mcap)?;
                self.channels = Some(c);
                Ok(c)
            }
        }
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
        widen(&mut self.counts.log_time_ns, log_time);
        // A chunk closes after the message that fills it, so every chunk holds a message.
        self.open_chunk_bytes += (self.buf.len() + MESSAGE_RECORD_OVERHEAD_BYTES) as u64;
        if self.open_chunk_bytes >= self.chunk_size_bytes {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes one record of the project's own topics; its log and publish times come from
    /// its time of validity and publication through the [`LogClock`].
    pub fn write_record<R: LogRecord>(&mut self, rec: &R) -> Result<(), WriterError> {
        let channel = self.channels()?.records[R::INDEX];
        let (log_time, publish_time) =
            self.clock
                .stamps(rec.cycle(), rec.valid_time_ns(), rec.published_ns());
        self.write_json(channel, rec.seq(), log_time, publish_time, rec)?;
        self.counts.records[R::INDEX] += 1;
        widen(&mut self.counts.cycles, rec.cycle());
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
        let channels = self.channels()?;
        let log_time = self.clock.log_time_ns(seq, t_ns);
        let tf = foxglove::frame_transforms(log_time, geometry);
        self.write_json(channels.tf, seq, log_time, log_time, &tf)?;
        let scene = foxglove::scene_update(log_time, geometry, &self.scene_path);
        self.write_json(channels.scene, seq, log_time, log_time, &scene)?;
        self.counts.poses += 1;
        Ok(())
    }

    /// Writes an event to `/delta/events` and, as a `foxglove.Log` line, to `/delta/log`.
    pub fn write_event(&mut self, ev: &EventRecord) -> Result<(), WriterError> {
        self.write_record(ev)?;
        let log_time = self.clock.log_time_ns(ev.cycle, ev.t_ns);
        let line = foxglove::event_log_line(log_time, ev);
        let channel = self.channels()?.log;
        self.write_json(channel, ev.cycle, log_time, log_time, &line)?;
        self.counts.log_lines += 1;
        Ok(())
    }

    /// Writes a metadata record (closes the open chunk first, as the MCAP library does; before
    /// the first message no chunk is open, so none is written).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), WriterError> {
        self.mcap.write_metadata(&Metadata {
            name: name.into(),
            metadata: entries,
        })?;
        self.open_chunk_bytes = 0;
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
        if self.open_chunk_bytes > 0 {
            self.counts.chunks += 1;
        }
        // Zeroed first: a failed flush has closed the chunk all the same (its bytes wait in
        // the output), and the next message opens a new one.
        self.open_chunk_bytes = 0;
        self.mcap.flush()?;
        Ok(())
    }

    /// Writes the summary and the footer; the file is complete.
    pub fn finish(self) -> Result<W, WriterError> {
        let (closed, w) = self.close();
        closed.map(|()| w)
    }

    /// Writes the summary and the footer and flushes the output; returns the output whether
    /// that worked or not (a [`SpoolFile`] keeps what it could not write, for another try).
    pub fn close(mut self) -> (Result<(), WriterError>, W) {
        if self.open_chunk_bytes > 0 {
            self.counts.chunks += 1;
        }
        let finished = self.mcap.finish().map(drop);
        let mut w = self.mcap.into_inner();
        let flushed = finished.and_then(|()| w.flush().map_err(mcap::McapError::Io));
        (flushed.map_err(WriterError::from), w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_realtime_record_is_stamped_expect_validity_and_publication_on_the_epoch() {
        let sut = LogClock::Monotonic {
            offset_ns: 1_700_000_000_000_000_000,
        };
        let (log, publish) = sut.stamps(7, 5_000_000, 5_030_000);
        assert_eq!(log, 1_700_000_000_005_000_000);
        assert_eq!(publish, 1_700_000_000_005_030_000);
    }

    #[test]
    fn when_publication_stamp_precedes_validity_expect_publish_time_not_before_log_time() {
        let sut = LogClock::Monotonic { offset_ns: 10 };
        assert_eq!(sut.stamps(0, 100, 0), (110, 110));
    }

    #[test]
    fn when_lockstep_record_is_stamped_expect_cycle_times_period_for_both_times() {
        let sut = LogClock::Virtual {
            start_epoch_ns: 1_000,
            period_ns: 1_000_000,
        };
        // The monotonic stamps of lockstep records do not move them in virtual time.
        assert_eq!(sut.stamps(3, 123, 987_654_321), (3_001_000, 3_001_000));
    }
}
