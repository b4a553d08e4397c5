//! Reading a log back: in one pass over the file, with memory bounded by its largest chunk,
//! whatever its length. [`stream_file`] walks one MCAP file and hands each metadata record and
//! each message (decoded into its record) to a visitor; [`stream_run`] does the same over the
//! files of a split run, in order, saying which file is missing, cut or foreign. `report`,
//! `recover`, `supervisor replay` and the viewer's preparation all read this way. A complete
//! file is read strictly (a cut or damaged one is an error naming the byte offset, with the
//! advice to run `recorder recover`); a cut one can be read as far as it goes (its complete
//! chunks). The same pass checks what an indexed viewer such as Foxglove Studio needs of the
//! file's chunk indexes and statistics ([`FileRead::index_problems`]).
//!
//! [`LogContents`] (every record in memory) is a convenience for tests and the fuzz targets
//! ([`read_log`]); no tool uses it.
//!
//! Hostile input (issue 23, the fuzz targets in `fuzz/`): before the MCAP library sees a
//! record, its header and body are checked ([`check_record`]: a record the file ends inside, a
//! chunk that claims more than [`MAX_CHUNK_UNCOMPRESSED_BYTES`], a record in a chunk that
//! claims more than the chunk holds — the first crash the `mcap_report` fuzz target found —,
//! an attachment too short for its CRC); any other panic of the library is caught at this
//! module's boundary ([`guarded`]) and reported as damage. Every error names the file and the
//! byte offset of the record at fault (in a chunk: the chunk's).

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::ops::ControlFlow;
use std::path::Path;

use mcap::read::ChannelAccumulator;
use mcap::records::{ChunkHeader, Metadata, Record};
use mcap::{MAGIC, Message};
use thiserror::Error;

use crate::manifest::{LocateError, RunFiles};
use crate::messages::{
    ControllerStateRecord, EventRecord, GatedTorqueRecord, LogRecord, RecorderStatsRecord,
    SensorRecord, SupervisorStateRecord, TOPIC_LOG, TOPIC_SCENE, TOPIC_TF, TorqueCmdRecord,
};
use crate::writer::METADATA_SPLIT;

/// Errors of reading a log.
#[derive(Debug, Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// Path of the file.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The file is empty.
    #[error("{path} is empty (0 bytes): not an MCAP file")]
    Empty {
        /// Path of the file.
        path: String,
    },
    /// The file does not start with the MCAP magic.
    #[error("{path} is not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap {
        /// Path of the file.
        path: String,
    },
    /// The file was cut short (no footer and end magic).
    #[error(
        "{path} is truncated at byte offset {offset} ({messages} messages readable before the \
         cut: {reason}); run `recorder recover {path} OUT.mcap` to rebuild it"
    )]
    Truncated {
        /// Path of the file.
        path: String,
        /// Byte offset of the first record that is cut or unreadable.
        offset: u64,
        /// Messages that could be read before the cut.
        messages: u64,
        /// What the MCAP reader said.
        reason: String,
    },
    /// The file is damaged in the middle.
    #[error("{path} is damaged at byte offset {offset} (after {messages} messages): {reason}")]
    Corrupt {
        /// Path of the file.
        path: String,
        /// Byte offset of the record at fault (a chunk: the chunk's record).
        offset: u64,
        /// Messages read before the damage.
        messages: u64,
        /// What the MCAP reader said.
        reason: String,
    },
    /// A message does not decode as its topic's record.
    #[error("{path}: message {index} on {topic} does not decode: {reason}")]
    Decode {
        /// Path of the file.
        path: String,
        /// Topic.
        topic: String,
        /// 0-based index of the message in the file.
        index: u64,
        /// What serde_json said.
        reason: String,
    },
    /// A split run's folder or manifest is not usable.
    #[error(transparent)]
    Locate(#[from] LocateError),
}

/// A message decoded into the record of its topic.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    /// `/delta/sensor`.
    Sensor(SensorRecord),
    /// `/delta/torque_cmd`.
    TorqueCmd(TorqueCmdRecord),
    /// `/delta/torque`.
    Torque(GatedTorqueRecord),
    /// `/delta/controller_state`.
    ControllerState(ControllerStateRecord),
    /// `/delta/supervisor_state`.
    SupervisorState(SupervisorStateRecord),
    /// `/delta/events`.
    Event(EventRecord),
    /// `/delta/recorder`.
    RecorderStats(RecorderStatsRecord),
    /// `/tf`, `/delta/scene`, `/delta/log` (checked to be JSON), or another program's topic.
    Other,
}

fn decode_as<R: LogRecord>(
    path: &str,
    index: u64,
    data: &[u8],
    wrap: fn(R) -> Decoded,
) -> Result<Decoded, ReadError> {
    serde_json::from_slice::<R>(data)
        .map(wrap)
        .map_err(|e| ReadError::Decode {
            path: path.into(),
            topic: R::TOPIC.into(),
            index,
            reason: e.to_string(),
        })
}

/// Decodes message number `index` of the file `path` into its record.
pub fn decode(path: &str, index: u64, msg: &Message<'_>) -> Result<Decoded, ReadError> {
    let data = msg.data.as_ref();
    match msg.channel.topic.as_str() {
        SensorRecord::TOPIC => decode_as(path, index, data, Decoded::Sensor),
        TorqueCmdRecord::TOPIC => decode_as(path, index, data, Decoded::TorqueCmd),
        GatedTorqueRecord::TOPIC => decode_as(path, index, data, Decoded::Torque),
        ControllerStateRecord::TOPIC => decode_as(path, index, data, Decoded::ControllerState),
        SupervisorStateRecord::TOPIC => decode_as(path, index, data, Decoded::SupervisorState),
        EventRecord::TOPIC => decode_as(path, index, data, Decoded::Event),
        RecorderStatsRecord::TOPIC => decode_as(path, index, data, Decoded::RecorderStats),
        TOPIC_TF | TOPIC_SCENE | TOPIC_LOG => serde_json::from_slice::<serde::de::IgnoredAny>(data)
            .map(|_| Decoded::Other)
            .map_err(|e| ReadError::Decode {
                path: path.into(),
                topic: msg.channel.topic.clone(),
                index,
                reason: e.to_string(),
            }),
        _ => Ok(Decoded::Other),
    }
}

/// What the visitor is handed, in file order.
#[derive(Debug)]
pub enum Item<'a> {
    /// A metadata record.
    Metadata(&'a Metadata),
    /// A message and its record (decoded when the read asks for it, else [`Decoded::Other`]).
    Message(&'a Message<'a>, &'a Decoded),
    /// A file of a split run could not be read, or not wholly ([`stream_run`]): what follows
    /// comes after a gap.
    Problem {
        /// The file.
        file: &'a str,
        /// What is wrong with it.
        problem: &'a str,
    },
}

/// How a file is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadOptions {
    /// A cut file is read as far as it goes (its complete chunks), and damage ends the read
    /// (said in [`FileRead::stopped_early`]) rather than failing it.
    pub lenient: bool,
    /// Messages are decoded into their records (a message that does not decode fails the
    /// read); without, every message is [`Decoded::Other`].
    pub decode: bool,
}

impl ReadOptions {
    /// Strict, decoded: what `recorder report` reads.
    pub const STRICT: Self = Self {
        lenient: false,
        decode: true,
    };
    /// As far as it goes, decoded.
    pub const LENIENT: Self = Self {
        lenient: true,
        decode: true,
    };
}

/// What reading one file found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FileRead {
    /// The file.
    pub path: String,
    /// It ends properly (footer and end magic).
    pub complete: bool,
    /// Messages read.
    pub messages: u64,
    /// Messages per topic.
    pub counts: BTreeMap<String, u64>,
    /// Earliest and latest log time, ns since the Unix epoch.
    pub log_time_span_ns: Option<(u64, u64)>,
    /// Why a lenient read stopped before the end (with the byte offset), if it did.
    pub stopped_early: Option<String>,
    /// What Foxglove Studio would refuse in the file's chunk indexes and statistics; empty
    /// when it opens the file (not checked for a cut file: it has no summary).
    pub index_problems: Vec<String>,
    /// The visitor ended the read early.
    pub visitor_stopped: bool,
}

/// Most bytes a chunk may claim uncompressed (the library allocates what a chunk claims
/// before it decompresses it): 256 MiB, far above the recorder's chunks
/// (`recorder.chunk_size_bytes`, 256 KiB) and `recover`'s (1 MiB).
pub const MAX_CHUNK_UNCOMPRESSED_BYTES: u64 = 256 * 1024 * 1024;

/// Opcode, length and body offset of a top-level record header, bytes.
const RECORD_HEADER_LEN: usize = 1 + 8;

/// A defect of the file's record structure, found by [`check_records`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// Byte offset of the record at fault.
    pub offset: u64,
    /// What is wrong with it.
    pub reason: String,
    /// The file ends inside this record (cut short) rather than holding a bad one.
    pub cut: bool,
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn le_u64(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// Bytes of an attachment body before its data length: log and create time, then the name
/// and media type (each a u32 length and its bytes). `None` if the body is too short.
fn attachment_header_len(body: &[u8]) -> Option<usize> {
    let mut at = 16;
    for _ in 0..2 {
        let n = le_u32(body, at)? as usize;
        at = at.checked_add(4)?.checked_add(n)?;
    }
    (at <= body.len()).then_some(at)
}

/// Checks one record (`op`, `body`) as [`check_records`] says; a chunk's records too, after
/// decompressing it (zstd or none, within its claimed size) when `top` (chunks do not nest).
/// Returns a top-level chunk's records, decompressed (`None`: not a chunk, or a compression
/// left to the library).
fn check_record(op: u8, body: &[u8], top: bool) -> Result<Option<Cow<'_, [u8]>>, String> {
    match op {
        mcap::records::op::CHUNK if top => {
            // message_start_time, message_end_time, uncompressed_size, crc, compression
            // (u32 length + text), compressed_size, then the data.
            let short = || "chunk header too short".to_owned();
            let uncompressed = le_u64(body, 16).ok_or_else(short)?;
            let name_len = le_u32(body, 28).ok_or_else(short)? as usize;
            let name_end = 32usize.checked_add(name_len).ok_or_else(short)?;
            let compression = body.get(32..name_end).ok_or_else(short)?;
            let compressed = le_u64(body, name_end).ok_or_else(short)?;
            let data_at = name_end + 8;
            if uncompressed > MAX_CHUNK_UNCOMPRESSED_BYTES {
                return Err(format!(
                    "chunk claims {uncompressed} bytes uncompressed, more than the \
                     {MAX_CHUNK_UNCOMPRESSED_BYTES} a reader allows"
                ));
            }
            let data = body
                .get(data_at..)
                .and_then(|d| d.get(..usize::try_from(compressed).ok()?))
                .ok_or_else(|| {
                    format!("chunk claims {compressed} compressed bytes, it holds fewer")
                })?;
            let content = match compression {
                b"" => Cow::Borrowed(data),
                b"zstd" => Cow::Owned(
                    zstd::bulk::decompress(data, uncompressed as usize)
                        .map_err(|e| format!("chunk does not decompress: {e}"))?,
                ),
                // Left to the library (it refuses what it cannot decompress).
                _ => return Ok(None),
            };
            if content.len() as u64 != uncompressed {
                return Err(format!(
                    "chunk claims {uncompressed} bytes uncompressed, it holds {}",
                    content.len()
                ));
            }
            // The records inside: each within the chunk (the library reserves what a record
            // claims: found by the `mcap_report` fuzz target, a 1.4e17-byte allocation).
            let mut at = 0usize;
            while at < content.len() {
                let (Some(&op), Some(len)) = (content.get(at), le_u64(&content, at + 1)) else {
                    return Err(format!(
                        "a record header is cut at {at} bytes into the chunk"
                    ));
                };
                let body_at = at + RECORD_HEADER_LEN;
                let left = (content.len() - body_at) as u64;
                if len > left {
                    return Err(format!(
                        "record 0x{op:02x} at {at} bytes into the chunk claims {len} bytes, the \
                         chunk has {left} after it"
                    ));
                }
                check_record(op, &content[body_at..body_at + len as usize], false)?;
                at = body_at + len as usize;
            }
            Ok(Some(content))
        }
        mcap::records::op::ATTACHMENT => {
            let fits = attachment_header_len(body).and_then(|h| {
                let data = le_u64(body, h)?;
                let need = (h as u64)
                    .checked_add(8)?
                    .checked_add(data)?
                    .checked_add(4)?;
                (need <= body.len() as u64).then_some(())
            });
            fits.map(|()| None)
                .ok_or_else(|| "attachment too short for its header, data and CRC".to_owned())
        }
        _ => Ok(None),
    }
}

/// Walks the top-level records of an MCAP file (after the start magic, up to the end magic or
/// the end of the bytes) without decompressing anything, and returns the first record that
/// the MCAP library must not be given: one the file ends inside, a chunk that claims more than
/// [`MAX_CHUNK_UNCOMPRESSED_BYTES`] uncompressed or more compressed bytes than it holds, a
/// chunk whose records (zstd-decompressed here) claim more bytes than the chunk holds (the
/// library reserves what a record claims), an attachment too short for its data and CRC (the
/// library's `parse_record` slices past it and panics). `Ok` does not mean the file is good:
/// the library still checks everything else.
pub fn check_records(bytes: &[u8]) -> Result<(), Damage> {
    let mut at = MAGIC.len();
    let damage = |offset: usize, cut: bool, reason: String| Damage {
        offset: offset as u64,
        reason,
        cut,
    };
    while at < bytes.len() {
        if bytes.len() - at == MAGIC.len() && bytes[at..].starts_with(MAGIC) {
            return Ok(());
        }
        let (Some(&op), Some(len)) = (bytes.get(at), le_u64(bytes, at + 1)) else {
            return Err(damage(
                at,
                true,
                "the file ends inside a record header".into(),
            ));
        };
        let body_at = at + RECORD_HEADER_LEN;
        let left = (bytes.len() - body_at) as u64;
        if len > left {
            return Err(damage(
                at,
                true,
                format!("record 0x{op:02x} claims {len} bytes, the file has {left} after it"),
            ));
        }
        let body = &bytes[body_at..body_at + len as usize];
        if let Err(reason) = check_record(op, body, true) {
            return Err(damage(at, false, reason));
        }
        at = body_at + len as usize;
    }
    Ok(())
}

/// Runs `f`, a call into the MCAP library, and turns a panic of it into `Err` (a damaged
/// file must give an error naming the file and offset, not a crash). The panic hook still
/// prints the panic: under a fuzzer (libFuzzer aborts on it) every such case is found and
/// then guarded in [`check_records`].
pub fn guarded<R>(f: impl FnOnce() -> R) -> Result<R, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|p| {
        p.downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "the MCAP reader failed".into())
    })
}

/// Bytes of the footer's body (summary start, summary offset start, summary CRC).
const FOOTER_BODY_LEN: u64 = 8 + 8 + 4;

/// The most bytes one top-level record may have (a chunk holds at most
/// [`MAX_CHUNK_UNCOMPRESSED_BYTES`], and compresses).
pub const MAX_RECORD_BYTES: u64 = MAX_CHUNK_UNCOMPRESSED_BYTES + (1 << 20);

/// The start magic of the bytes of `path` (named in the error).
pub fn check_magic(path: &str, bytes: &[u8]) -> Result<(), ReadError> {
    if bytes.is_empty() {
        return Err(ReadError::Empty { path: path.into() });
    }
    if !bytes.starts_with(MAGIC) {
        return Err(ReadError::NotMcap { path: path.into() });
    }
    Ok(())
}

/// Whether the bytes end like a finished MCAP file (end magic after a footer).
pub fn ends_properly(bytes: &[u8]) -> bool {
    bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC) && mcap::read::footer(bytes).is_ok()
}

/// Where a walk through a file stopped before its end.
#[derive(Debug, Clone)]
struct Halt {
    offset: u64,
    reason: String,
}

/// A chunk of the data section, as read: its offset and its messages' log times.
#[derive(Debug, Clone, Copy)]
struct ChunkSeen {
    offset: u64,
    lo: u64,
    hi: u64,
    n: u64,
}

/// One pass through one file.
struct Pass<'a, F> {
    path: &'a str,
    opts: ReadOptions,
    visit: F,
    channels: ChannelAccumulator<'static>,
    out: FileRead,
    chunks: Vec<ChunkSeen>,
    /// The chunk indexes checked so far: their problems, how many, and the messages they
    /// reach (count, earliest and latest log time).
    index: IndexCheck,
    statistics: Option<mcap::records::Statistics>,
    summary_start: Option<u64>,
    in_summary: bool,
}

impl<F: FnMut(Item<'_>) -> ControlFlow<()>> Pass<'_, F> {
    /// Hands one message to the visitor (decoded when asked).
    fn message(&mut self, msg: Message<'static>) -> Result<ControlFlow<()>, ReadError> {
        let index = self.out.messages;
        let decoded = if self.opts.decode {
            decode(self.path, index, &msg)?
        } else {
            Decoded::Other
        };
        self.out.messages += 1;
        *self
            .out
            .counts
            .entry(msg.channel.topic.clone())
            .or_default() += 1;
        let t = msg.log_time;
        self.out.log_time_span_ns = Some(
            self.out
                .log_time_span_ns
                .map_or((t, t), |(a, b)| (a.min(t), b.max(t))),
        );
        Ok((self.visit)(Item::Message(&msg, &decoded)))
    }

    /// A schema, channel or message record (of the data section or a chunk).
    fn data_record(
        &mut self,
        rec: Record<'static>,
    ) -> Result<ControlFlow<()>, Result<String, ReadError>> {
        match rec {
            Record::Schema { header, data } => self
                .channels
                .add_schema(header, data)
                .map_err(|e| Ok(e.to_string()))?,
            Record::Channel(c) => self
                .channels
                .add_channel(c)
                .map_err(|e| Ok(e.to_string()))?,
            Record::Message { header, data } => {
                let channel = self.channels.get(header.channel_id).ok_or_else(|| {
                    Ok(format!(
                        "message {} names channel {}, which is not defined before it",
                        self.out.messages, header.channel_id
                    ))
                })?;
                let msg = Message {
                    channel,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data,
                };
                return self.message(msg).map_err(Err);
            }
            _ => {}
        }
        Ok(ControlFlow::Continue(()))
    }

    /// One top-level record at `offset` (checked by [`check_record`]; `content` is a chunk's
    /// records, decompressed). `Err(Ok(reason))`: the file is damaged here; `Err(Err(e))`: a
    /// message does not decode.
    fn record(
        &mut self,
        offset: u64,
        op: u8,
        body: &[u8],
        content: Option<Cow<'_, [u8]>>,
    ) -> Result<ControlFlow<()>, Result<String, ReadError>> {
        let rec = guarded(|| mcap::read::parse_record(op, body).map(Record::into_owned))
            .map_err(Ok)?
            .map_err(|e| Ok(e.to_string()))?;
        if self.in_summary {
            match rec {
                Record::ChunkIndex(ci) => self.index.chunk_index(&ci, &self.chunks),
                Record::Statistics(st) => self.statistics = Some(st),
                Record::Footer(f) => self.summary_start = Some(f.summary_start),
                _ => {}
            }
            return Ok(ControlFlow::Continue(()));
        }
        match rec {
            Record::Chunk { header, data } => self.chunk(offset, header, &data, content),
            Record::Metadata(m) => Ok((self.visit)(Item::Metadata(&m))),
            Record::DataEnd(_) => {
                self.in_summary = true;
                Ok(ControlFlow::Continue(()))
            }
            Record::Footer(f) => {
                self.summary_start = Some(f.summary_start);
                Ok(ControlFlow::Continue(()))
            }
            other => self.data_record(other),
        }
    }

    /// The records of a chunk.
    fn chunk(
        &mut self,
        offset: u64,
        header: ChunkHeader,
        data: &[u8],
        content: Option<Cow<'_, [u8]>>,
    ) -> Result<ControlFlow<()>, Result<String, ReadError>> {
        // Decompressed once, by the check: the library reads the plain records.
        let (header, bytes): (ChunkHeader, &[u8]) = match &content {
            Some(c) => (
                ChunkHeader {
                    compression: String::new(),
                    compressed_size: c.len() as u64,
                    ..header
                },
                c.as_ref(),
            ),
            None => (header, data),
        };
        let records = guarded(|| {
            mcap::read::ChunkReader::new(header, bytes).and_then(|r| {
                r.map(|rec| rec.map(Record::into_owned))
                    .collect::<Result<Vec<_>, _>>()
            })
        })
        .map_err(Ok)?
        .map_err(|e| Ok(e.to_string()))?;
        let mut seen = ChunkSeen {
            offset,
            lo: u64::MAX,
            hi: 0,
            n: 0,
        };
        for rec in records {
            if let Record::Message { header, .. } = &rec {
                seen.lo = seen.lo.min(header.log_time);
                seen.hi = seen.hi.max(header.log_time);
                seen.n += 1;
            }
            if self.data_record(rec)?.is_break() {
                self.chunks.push(seen);
                return Ok(ControlFlow::Break(()));
            }
        }
        self.chunks.push(seen);
        Ok(ControlFlow::Continue(()))
    }

    /// What an indexed viewer (Foxglove Studio's `@mcap/core` reader) needs of a finished
    /// file, from its summary and its chunks as read: every chunk has message indexes, and its
    /// time range bounds exactly its messages' log times; the statistics' message count and
    /// time range match the messages. Foxglove Studio refuses a whole file with a chunk
    /// without message indexes, and a chunk whose time range is 0..0 makes the data seem to
    /// span decades; readers that iterate a file notice neither, which is why this exists.
    fn index_problems(&self) -> Vec<String> {
        if self.summary_start == Some(0) {
            return vec!["no summary section".into()];
        }
        let ix = &self.index;
        let mut problems = ix.problems.clone();
        if ix.more > 0 {
            problems.push(format!("... and {} more chunk problems", ix.more));
        }
        match &self.statistics {
            None => problems.push("no statistics record".into()),
            Some(st) => {
                if st.message_count != ix.count {
                    problems.push(format!(
                        "statistics count {} messages, the chunks hold {}",
                        st.message_count, ix.count
                    ));
                }
                if ix.count > 0
                    && (st.message_start_time, st.message_end_time) != (ix.first, ix.last)
                {
                    problems.push(format!(
                        "statistics claim log times {}..{} but the messages span {}..{}",
                        st.message_start_time, st.message_end_time, ix.first, ix.last
                    ));
                }
            }
        }
        problems
    }
}

/// The summary's chunk indexes, checked one by one against the chunks as read.
#[derive(Debug, Clone)]
struct IndexCheck {
    problems: Vec<String>,
    /// Problems beyond [`MAX_INDEX_PROBLEMS`].
    more: u64,
    n: usize,
    first: u64,
    last: u64,
    count: u64,
}

impl Default for IndexCheck {
    fn default() -> Self {
        Self {
            problems: Vec::new(),
            more: 0,
            n: 0,
            first: u64::MAX,
            last: 0,
            count: 0,
        }
    }
}

/// The most index problems listed one by one (a hostile file can claim millions).
const MAX_INDEX_PROBLEMS: usize = 100;

impl IndexCheck {
    fn problem(&mut self, p: String) {
        if self.problems.len() < MAX_INDEX_PROBLEMS {
            self.problems.push(p);
        } else {
            self.more += 1;
        }
    }

    /// One chunk index: it has message indexes, and its time range bounds exactly the
    /// messages of the chunk it points to.
    fn chunk_index(&mut self, ci: &mcap::records::ChunkIndex, chunks: &[ChunkSeen]) {
        let i = self.n;
        self.n += 1;
        if ci.message_index_offsets.is_empty() || ci.message_index_length == 0 {
            self.problem(format!("chunk {i} has no message index"));
        }
        let Ok(k) = chunks.binary_search_by_key(&ci.chunk_start_offset, |c| c.offset) else {
            self.problem(format!(
                "chunk {i} unreadable: no chunk at byte offset {}",
                ci.chunk_start_offset
            ));
            return;
        };
        let c = chunks[k];
        if c.n == 0 {
            self.problem(format!("chunk {i} holds no message"));
            return;
        }
        if (ci.message_start_time, ci.message_end_time) != (c.lo, c.hi) {
            self.problem(format!(
                "chunk {i} claims log times {}..{} but its messages span {}..{}",
                ci.message_start_time, ci.message_end_time, c.lo, c.hi
            ));
        }
        self.first = self.first.min(c.lo);
        self.last = self.last.max(c.hi);
        self.count += c.n;
    }
}

fn io_err(path: &str) -> impl Fn(std::io::Error) -> ReadError + '_ {
    move |source| ReadError::Io {
        path: path.into(),
        source,
    }
}

/// Reads `n` bytes at `at` into `buf`.
fn read_at<R: Read + Seek>(
    src: &mut R,
    at: u64,
    n: usize,
    buf: &mut Vec<u8>,
) -> std::io::Result<()> {
    buf.resize(n, 0);
    src.seek(SeekFrom::Start(at))?;
    src.read_exact(buf)
}

/// Walks the records of the file, from the start magic on; returns where it stopped before
/// the end, if it did. Damage of the records is a [`Halt`]; I/O and decode errors are errors.
fn walk<R: Read + Seek, F: FnMut(Item<'_>) -> ControlFlow<()>>(
    src: &mut R,
    len: u64,
    pass: &mut Pass<'_, F>,
) -> Result<Option<Halt>, ReadError> {
    let path = pass.path;
    let mut at = MAGIC.len() as u64;
    let mut buf = Vec::new();
    let mut head = Vec::with_capacity(RECORD_HEADER_LEN);
    let halt = |offset: u64, reason: String| Ok(Some(Halt { offset, reason }));
    src.seek(SeekFrom::Start(at)).map_err(io_err(path))?;
    loop {
        let left = len - at;
        if left == 0 {
            return halt(at, "no footer or end magic".into());
        }
        if left < RECORD_HEADER_LEN as u64 {
            read_at(src, at, left as usize, &mut head).map_err(io_err(path))?;
            if head == MAGIC {
                return Ok(None);
            }
            return halt(at, "the file ends inside a record header".into());
        }
        read_at(src, at, RECORD_HEADER_LEN, &mut head).map_err(io_err(path))?;
        let op = head[0];
        let rlen = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
        let after = left - RECORD_HEADER_LEN as u64;
        if rlen > after {
            return halt(
                at,
                format!("record 0x{op:02x} claims {rlen} bytes, the file has {after} after it"),
            );
        }
        if rlen > MAX_RECORD_BYTES {
            return halt(
                at,
                format!("record 0x{op:02x} claims {rlen} bytes, more than a reader allows"),
            );
        }
        buf.resize(rlen as usize, 0);
        src.read_exact(&mut buf).map_err(io_err(path))?;
        let content = match check_record(op, &buf, true) {
            Ok(c) => c,
            Err(reason) => return halt(at, reason),
        };
        match pass.record(at, op, &buf, content) {
            Ok(ControlFlow::Continue(())) => {}
            Ok(ControlFlow::Break(())) => {
                pass.out.visitor_stopped = true;
                return Ok(None);
            }
            Err(Ok(reason)) => return halt(at, reason),
            Err(Err(e)) => return Err(e),
        }
        at += RECORD_HEADER_LEN as u64 + rlen;
    }
}

/// Reads the log `src` (named `path` in errors) in one pass, handing every metadata record
/// and message to `visit` in file order (it may end the read with `Break`). Strict
/// ([`ReadOptions::lenient`] off): a cut file is an error ([`ReadError::Truncated`], the
/// advice to run `recorder recover`), damage too ([`ReadError::Corrupt`]); lenient: the read
/// stops there and says so ([`FileRead::stopped_early`]). Memory: the largest record (a
/// chunk), and 32 bytes per chunk for the index checks.
pub fn stream_file<R: Read + Seek>(
    path: &str,
    mut src: R,
    opts: ReadOptions,
    visit: impl FnMut(Item<'_>) -> ControlFlow<()>,
) -> Result<FileRead, ReadError> {
    let len = src.seek(SeekFrom::End(0)).map_err(io_err(path))?;
    let mut start = Vec::new();
    read_at(
        &mut src,
        0,
        len.min(MAGIC.len() as u64) as usize,
        &mut start,
    )
    .map_err(io_err(path))?;
    check_magic(path, &start)?;
    let complete = ends_with_footer(&mut src, len);
    if !opts.lenient && !complete {
        // Only on the way to an error: what can be read before the cut.
        let r = stream_file(
            path,
            src,
            ReadOptions {
                lenient: true,
                decode: false,
            },
            no_visit as fn(Item<'_>) -> ControlFlow<()>,
        )?;
        let (offset, reason) = r
            .stopped_early
            .as_deref()
            .and_then(|s| s.strip_prefix("at byte offset "))
            .and_then(|s| s.split_once(": "))
            .map_or((len, "no footer or end magic".to_owned()), |(o, r)| {
                (o.parse().unwrap_or(len), r.to_owned())
            });
        return Err(ReadError::Truncated {
            path: path.into(),
            offset,
            messages: r.messages,
            reason,
        });
    }
    let mut pass = Pass {
        path,
        opts,
        visit,
        channels: ChannelAccumulator::default(),
        out: FileRead {
            path: path.into(),
            complete,
            ..FileRead::default()
        },
        chunks: Vec::new(),
        index: IndexCheck::default(),
        statistics: None,
        summary_start: None,
        in_summary: false,
    };
    match walk(&mut src, len, &mut pass)? {
        None if complete && !pass.out.visitor_stopped => {
            pass.out.index_problems = pass.index_problems();
        }
        None => {}
        Some(h) if opts.lenient => {
            pass.out.stopped_early = Some(format!("at byte offset {}: {}", h.offset, h.reason));
        }
        Some(h) => {
            return Err(ReadError::Corrupt {
                path: path.into(),
                offset: h.offset,
                messages: pass.out.messages,
                reason: h.reason,
            });
        }
    }
    Ok(pass.out)
}

/// Whether the `len` bytes of `src` end like a finished MCAP file (a footer, then the end
/// magic): two reads at its end.
fn ends_with_footer<R: Read + Seek>(src: &mut R, len: u64) -> bool {
    let tail = MAGIC.len() as u64 + FOOTER_BODY_LEN;
    let mut end = Vec::new();
    len >= 2 * MAGIC.len() as u64 + RECORD_HEADER_LEN as u64 + FOOTER_BODY_LEN
        && read_at(src, len - tail, tail as usize, &mut end).is_ok()
        && end.ends_with(MAGIC)
}

/// Whether the file at `path` ends like a finished MCAP file (read at its end only).
pub fn file_ends_properly(path: &Path) -> bool {
    open_file(path).is_ok_and(|mut src| {
        src.seek(SeekFrom::End(0))
            .is_ok_and(|len| ends_with_footer(&mut src, len))
    })
}

/// A visitor that takes nothing.
fn no_visit(_: Item<'_>) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

/// Opens the file at `path` for [`stream_file`].
pub fn open_file(path: &Path) -> Result<BufReader<File>, ReadError> {
    File::open(path)
        .map(|f| BufReader::with_capacity(256 * 1024, f))
        .map_err(|source| ReadError::Io {
            path: path.display().to_string(),
            source,
        })
}

/// The message count of every topic of a complete file, from its summary (its statistics and
/// channels) alone: a few reads at its end. `None` for a file without a usable summary.
pub fn summary_counts(path: &Path) -> Option<BTreeMap<String, u64>> {
    let mut src = open_file(path).ok()?;
    let len = src.seek(SeekFrom::End(0)).ok()?;
    let tail = MAGIC.len() as u64 + FOOTER_BODY_LEN;
    let mut buf = Vec::new();
    read_at(&mut src, len.checked_sub(tail)?, tail as usize, &mut buf).ok()?;
    if !buf.ends_with(MAGIC) {
        return None;
    }
    let summary_start = u64::from_le_bytes(buf[..8].try_into().ok()?);
    if summary_start == 0 || summary_start >= len {
        return None;
    }
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut stats = None;
    let mut at = summary_start;
    while at + RECORD_HEADER_LEN as u64 <= len - tail {
        read_at(&mut src, at, RECORD_HEADER_LEN, &mut buf).ok()?;
        let op = buf[0];
        let rlen = u64::from_le_bytes(buf[1..9].try_into().ok()?);
        if rlen > len - at || rlen > MAX_RECORD_BYTES {
            return None;
        }
        read_at(
            &mut src,
            at + RECORD_HEADER_LEN as u64,
            rlen as usize,
            &mut buf,
        )
        .ok()?;
        match guarded(|| mcap::read::parse_record(op, &buf).map(Record::into_owned)).ok()? {
            Ok(Record::Channel(c)) => {
                topics.insert(c.id, c.topic);
            }
            Ok(Record::Statistics(s)) => stats = Some(s),
            Ok(Record::Footer(_)) => break,
            Ok(_) => {}
            Err(_) => return None,
        }
        at += RECORD_HEADER_LEN as u64 + rlen;
    }
    let stats = stats?;
    Some(
        topics
            .iter()
            .map(|(id, t)| {
                (
                    t.clone(),
                    stats.channel_message_counts.get(id).copied().unwrap_or(0),
                )
            })
            .collect(),
    )
}

/// What reading one file of a run found.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFileRead {
    /// The file's name (or path, for a single log).
    pub name: String,
    /// What its read found (`None`: it could not be read at all).
    pub read: Option<FileRead>,
    /// What is wrong with it (missing, cut, damaged, foreign), if anything.
    pub problem: Option<String>,
}

/// What reading a run found.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunRead {
    /// Every file, in order.
    pub files: Vec<RunFileRead>,
    /// Files of the folder left out (not in the manifest), each with why.
    pub left_out: Vec<(String, String)>,
    /// Files the disk budget deleted, as the manifest lists them (oldest first).
    pub dropped: Vec<String>,
    /// Some file could not be read wholly: what was read is only part of the run.
    pub partial: bool,
    /// The visitor ended the read early.
    pub visitor_stopped: bool,
}

impl RunRead {
    /// Messages read, all files.
    pub fn messages(&self) -> u64 {
        self.files
            .iter()
            .filter_map(|f| f.read.as_ref())
            .map(|r| r.messages)
            .sum()
    }

    /// Every file ends properly.
    pub fn complete(&self) -> bool {
        self.files
            .iter()
            .all(|f| f.read.as_ref().is_some_and(|r| r.complete))
    }

    /// Index problems of every file, each prefixed with its file when the run is split.
    pub fn index_problems(&self) -> Vec<String> {
        let many = self.files.len() > 1;
        self.files
            .iter()
            .filter_map(|f| f.read.as_ref().map(|r| (f, r)))
            .flat_map(|(f, r)| {
                r.index_problems.iter().map(move |p| {
                    if many {
                        format!("{}: {p}", f.name)
                    } else {
                        p.clone()
                    }
                })
            })
            .collect()
    }

    /// The problems, one line each: `file: problem`.
    pub fn problems(&self) -> Vec<String> {
        self.files
            .iter()
            .filter_map(|f| f.problem.as_ref().map(|p| format!("{}: {p}", f.name)))
            .chain(self.left_out.iter().map(|(f, p)| format!("{f}: {p}")))
            .collect()
    }
}

/// Reads the log at `path` — an MCAP file, a split run's folder or its manifest — in one pass
/// over its files, in order, handing every metadata record and message to `visit`.
///
/// A single file is read as [`stream_file`] reads it with `opts`. A split run: a complete
/// file is read strictly, a cut one leniently (its complete chunks); any file that is missing,
/// cut, damaged, does not decode, or is foreign (its `delta.split` metadata names another run
/// or index, or it has none) is a problem of that file: the visitor is handed
/// [`Item::Problem`] at its place, the rest of the run is read, and the read is `partial`.
/// A foreign file hands the visitor nothing of its own.
pub fn stream_run(
    path: &Path,
    opts: ReadOptions,
    mut visit: impl FnMut(Item<'_>) -> ControlFlow<()>,
) -> Result<RunRead, ReadError> {
    let run = RunFiles::locate(path)?;
    let Some(run_id) = run.run_id().map(str::to_owned) else {
        let p = path.display().to_string();
        let read = stream_file(&p, open_file(path)?, opts, &mut visit)?;
        return Ok(RunRead {
            partial: read.stopped_early.is_some(),
            visitor_stopped: read.visitor_stopped,
            files: vec![RunFileRead {
                name: p,
                read: Some(read),
                problem: None,
            }],
            left_out: Vec::new(),
            dropped: Vec::new(),
        });
    };
    let dir = run.display();
    let mut out = RunRead {
        left_out: run.problems.clone(),
        dropped: run
            .manifest
            .iter()
            .flat_map(|m| m.dropped.iter().map(|f| f.name.clone()))
            .collect(),
        ..RunRead::default()
    };
    for f in &run.files {
        let name = f.path.file_name().map_or_else(
            || f.path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        let (read, problem) = match &f.missing {
            Some(why) => (None, Some(why.clone())),
            None => read_run_file(f, &run_id, &dir, opts, &mut visit),
        };
        if let Some(p) = &problem {
            out.partial = true;
            if visit(Item::Problem {
                file: &name,
                problem: p,
            })
            .is_break()
            {
                out.visitor_stopped = true;
            }
        }
        let stopped = read.as_ref().is_some_and(|r| r.visitor_stopped);
        out.files.push(RunFileRead {
            name,
            read,
            problem,
        });
        if stopped || out.visitor_stopped {
            out.visitor_stopped = true;
            break;
        }
    }
    Ok(out)
}

/// Reads one file of a split run (see [`stream_run`]).
fn read_run_file(
    f: &crate::manifest::RunFile,
    run_id: &str,
    dir: &str,
    opts: ReadOptions,
    visit: &mut impl FnMut(Item<'_>) -> ControlFlow<()>,
) -> (Option<FileRead>, Option<String>) {
    let p = f.path.display().to_string();
    let src = match open_file(&f.path) {
        Ok(s) => s,
        Err(e) => return (None, Some(e.to_string())),
    };
    // The run's metadata comes before the first message: held until `delta.split` says the
    // file is the run's.
    let mut held: Vec<Metadata> = Vec::new();
    let mut own: Option<Result<(), String>> = None;
    let want_index = f.index.map(|i| i.to_string());
    let mut check = |item: Item<'_>| -> ControlFlow<()> {
        match (&own, item) {
            (Some(Ok(())), item) => visit(item),
            (Some(Err(_)), _) => ControlFlow::Break(()),
            (None, Item::Metadata(m)) if m.name == METADATA_SPLIT => {
                let id = m.metadata.get("run_id").map(String::as_str);
                let index = m.metadata.get("index");
                own = Some(if id != Some(run_id) {
                    Err(format!(
                        "foreign: it belongs to run {} (id {}), not to this run (id {run_id})",
                        m.metadata.get("run").map_or("?", String::as_str),
                        id.unwrap_or("?")
                    ))
                } else if index != want_index.as_ref() {
                    Err(format!(
                        "foreign: it is file {} of the run, not file {}",
                        index.map_or("?", String::as_str),
                        want_index.as_deref().unwrap_or("?")
                    ))
                } else {
                    Ok(())
                });
                if own == Some(Ok(())) {
                    for h in held.drain(..) {
                        if visit(Item::Metadata(&h)).is_break() {
                            return ControlFlow::Break(());
                        }
                    }
                    return visit(Item::Metadata(m));
                }
                ControlFlow::Break(())
            }
            (None, Item::Metadata(m)) => {
                held.push(m.clone());
                ControlFlow::Continue(())
            }
            (None, _) => {
                own = Some(Err(
                    "foreign: it has no delta.split metadata, so it is no file of this run".into(),
                ));
                ControlFlow::Break(())
            }
        }
    };
    let first = stream_file(&p, src, opts, &mut check);
    let result = match first {
        Err(ReadError::Truncated { .. }) if !opts.lenient => {
            let again = open_file(&f.path).and_then(|src| {
                stream_file(
                    &p,
                    src,
                    ReadOptions {
                        lenient: true,
                        ..opts
                    },
                    &mut check,
                )
            });
            again.map(|r| {
                let why = format!(
                    "cut short ({}): its complete chunks are read; run `recorder recover {dir}` \
                     to repair it",
                    r.stopped_early.as_deref().unwrap_or("no footer")
                );
                (r, Some(why))
            })
        }
        other => other.map(|r| {
            let why = r.stopped_early.clone().map(|s| format!("cut short ({s})"));
            (r, why)
        }),
    };
    let own = own.unwrap_or_else(|| {
        Err("foreign: it has no delta.split metadata, so it is no file of this run".into())
    });
    match (result, own) {
        (_, Err(foreign)) => (None, Some(foreign)),
        (Ok((r, why)), Ok(())) => (Some(r), why),
        (Err(e), Ok(())) => (None, Some(e.to_string())),
    }
}

/// Everything a log holds, decoded: a convenience for tests and the fuzz targets (every
/// record in memory). The tools stream instead ([`stream_run`]).
#[derive(Debug, Clone, Default)]
pub struct LogContents {
    /// Metadata records by name (a later record of the same name extends an earlier one).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// `/delta/sensor`.
    pub sensor: Vec<SensorRecord>,
    /// `/delta/torque_cmd`.
    pub torque_cmd: Vec<TorqueCmdRecord>,
    /// `/delta/torque`.
    pub torque: Vec<GatedTorqueRecord>,
    /// `/delta/controller_state`.
    pub controller_state: Vec<ControllerStateRecord>,
    /// `/delta/supervisor_state`.
    pub supervisor_state: Vec<SupervisorStateRecord>,
    /// `/delta/events`.
    pub events: Vec<EventRecord>,
    /// `/delta/recorder`.
    pub recorder_stats: Vec<RecorderStatsRecord>,
    /// Every record in the order of the file(s), as indexes into the vectors above: what a
    /// streaming reader of these contents sees ([`LogContents::replay`]).
    pub order: Vec<(u8, u32, u64)>,
    /// Message count of every topic in the file (including the Foxglove ones).
    pub counts: BTreeMap<String, u64>,
    /// Messages in the file.
    pub messages: u64,
    /// Earliest and latest log time, ns since the Unix epoch.
    pub log_time_span_ns: Option<(u64, u64)>,
    /// The file ends properly (footer and end magic). False for a leniently read cut file.
    pub complete: bool,
    /// Why a lenient read stopped early, if it did.
    pub stopped_early: Option<String>,
    /// What an indexed viewer such as Foxglove Studio would refuse in the file's chunks and
    /// summary; empty when it opens. Not checked for a cut file.
    pub index_problems: Vec<String>,
}

impl LogContents {
    /// Takes one item of a read.
    pub fn take(&mut self, item: Item<'_>) {
        let (msg, decoded) = match item {
            Item::Metadata(m) => {
                self.metadata
                    .entry(m.name.clone())
                    .or_default()
                    .extend(m.metadata.clone());
                return;
            }
            Item::Problem { .. } => return,
            Item::Message(msg, decoded) => (msg, decoded),
        };
        *self.counts.entry(msg.channel.topic.clone()).or_default() += 1;
        self.messages += 1;
        let t = msg.log_time;
        self.log_time_span_ns = Some(
            self.log_time_span_ns
                .map_or((t, t), |(a, b)| (a.min(t), b.max(t))),
        );
        let (kind, index) = match decoded.clone() {
            Decoded::Sensor(r) => (0, push(&mut self.sensor, r)),
            Decoded::TorqueCmd(r) => (1, push(&mut self.torque_cmd, r)),
            Decoded::Torque(r) => (2, push(&mut self.torque, r)),
            Decoded::ControllerState(r) => (3, push(&mut self.controller_state, r)),
            Decoded::SupervisorState(r) => (4, push(&mut self.supervisor_state, r)),
            Decoded::Event(r) => (5, push(&mut self.events, r)),
            Decoded::RecorderStats(r) => (6, push(&mut self.recorder_stats, r)),
            Decoded::Other => return,
        };
        self.order.push((kind, index, t));
    }

    /// The records again, in the order they were read, as a stream reader sees them.
    pub fn replay(&self, mut visit: impl FnMut(&Decoded, u64)) {
        for &(kind, i, log_time) in &self.order {
            let i = i as usize;
            let d = match kind {
                0 => Decoded::Sensor(self.sensor[i]),
                1 => Decoded::TorqueCmd(self.torque_cmd[i]),
                2 => Decoded::Torque(self.torque[i].clone()),
                3 => Decoded::ControllerState(self.controller_state[i]),
                4 => Decoded::SupervisorState(self.supervisor_state[i].clone()),
                5 => Decoded::Event(self.events[i].clone()),
                _ => Decoded::RecorderStats(self.recorder_stats[i].clone()),
            };
            visit(&d, log_time);
        }
    }
}

fn push<T>(v: &mut Vec<T>, r: T) -> u32 {
    v.push(r);
    (v.len() - 1) as u32
}

/// Reads the bytes of a log into memory, for [`LogContents`].
fn contents_of(path: &str, bytes: &[u8], opts: ReadOptions) -> Result<LogContents, ReadError> {
    let mut c = LogContents::default();
    let r = stream_file(path, std::io::Cursor::new(bytes), opts, |item| {
        c.take(item);
        ControlFlow::Continue(())
    })?;
    c.complete = r.complete;
    c.stopped_early = r.stopped_early;
    c.index_problems = r.index_problems;
    Ok(c)
}

/// Reads the bytes of a complete log (`path` names it in errors); a cut or damaged file is
/// an error naming the byte offset at fault. What `recorder report` reads, in memory.
pub fn read_log_bytes(path: &str, bytes: &[u8]) -> Result<LogContents, ReadError> {
    contents_of(path, bytes, ReadOptions::STRICT)
}

/// Reads as much of the bytes of a log as can be read: a cut file gives every message of its
/// complete chunks, and [`LogContents::stopped_early`] says why it stopped (with the byte
/// offset).
pub fn read_log_lenient_bytes(path: &str, bytes: &[u8]) -> Result<LogContents, ReadError> {
    contents_of(path, bytes, ReadOptions::LENIENT)
}

/// Reads a complete log (a file, or every file of a split run) into memory; a cut or damaged
/// file is an error.
pub fn read_log(path: &Path) -> Result<LogContents, ReadError> {
    read_into(path, ReadOptions::STRICT)
}

/// Reads as much of a log as can be read into memory.
pub fn read_log_lenient(path: &Path) -> Result<LogContents, ReadError> {
    read_into(path, ReadOptions::LENIENT)
}

fn read_into(path: &Path, opts: ReadOptions) -> Result<LogContents, ReadError> {
    let mut c = LogContents::default();
    let r = stream_run(path, opts, |item| {
        c.take(item);
        ControlFlow::Continue(())
    })?;
    c.complete = r.complete() && !r.partial;
    c.index_problems = r.index_problems();
    c.stopped_early = r
        .files
        .iter()
        .find_map(|f| f.read.as_ref().and_then(|r| r.stopped_early.clone()))
        .or_else(|| r.problems().into_iter().next());
    Ok(c)
}

/// What an indexed viewer (Foxglove Studio) would refuse in the complete log `bytes` (see
/// [`FileRead::index_problems`]); a file that does not read gives its error as the one
/// problem.
pub fn index_problems(bytes: &[u8]) -> Vec<String> {
    match stream_file(
        "the log",
        std::io::Cursor::new(bytes),
        ReadOptions {
            lenient: false,
            decode: false,
        },
        |_| ControlFlow::Continue(()),
    ) {
        Ok(r) => r.index_problems,
        Err(e) => vec![e.to_string()],
    }
}
