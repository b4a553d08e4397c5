//! Reading a log back: every message decoded into its record, the metadata records, counts
//! per topic. Complete files are read strictly; a file cut short by a crash is refused by
//! [`read_log`] (with the advice to run `recorder recover`) and read as far as it goes by
//! [`read_log_lenient`].
//!
//! Hostile input (issue 23, the fuzz targets in `fuzz/`): before the MCAP library sees the
//! bytes, [`check_records`] walks the file's records (a chunk's too) and refuses what would
//! make it allocate without bound (a chunk that claims more than
//! [`MAX_CHUNK_UNCOMPRESSED_BYTES`], a record in a chunk that claims more than the chunk holds:
//! the first crash the `mcap_report` fuzz target found) or panic (an attachment too short for
//! its CRC); any other panic of the library is caught at
//! this module's boundary ([`guarded`]) and reported as damage. Every error names the file and
//! the byte offset of the record at fault.

use std::collections::BTreeMap;
use std::path::Path;

use mcap::read::{LinearReader, Options};
use mcap::records::Record;
use mcap::{MAGIC, MessageStream};
use thiserror::Error;

use crate::messages::{
    ControllerStateRecord, EventRecord, GatedTorqueRecord, LogRecord, RecorderStatsRecord,
    SensorRecord, SupervisorStateRecord, TOPIC_LOG, TOPIC_SCENE, TOPIC_TF, TorqueCmdRecord,
};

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
}

/// Everything a log holds, decoded.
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
    /// summary ([`index_problems`]); empty when it opens. Not checked for a cut file (it has
    /// no summary: `recorder recover` writes one).
    pub index_problems: Vec<String>,
}

fn decode<R: LogRecord>(
    path: &str,
    index: u64,
    data: &[u8],
    out: &mut Vec<R>,
) -> Result<(), ReadError> {
    let rec = serde_json::from_slice::<R>(data).map_err(|e| ReadError::Decode {
        path: path.into(),
        topic: R::TOPIC.into(),
        index,
        reason: e.to_string(),
    })?;
    out.push(rec);
    Ok(())
}

/// Reads the file into memory and checks the start magic.
pub fn load_bytes(path: &Path) -> Result<Vec<u8>, ReadError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: p.clone(),
        source,
    })?;
    check_magic(&p, &bytes)?;
    Ok(bytes)
}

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
fn check_record(op: u8, body: &[u8], top: bool) -> Result<(), String> {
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
                b"" => std::borrow::Cow::Borrowed(data),
                b"zstd" => std::borrow::Cow::Owned(
                    zstd::bulk::decompress(data, uncompressed as usize)
                        .map_err(|e| format!("chunk does not decompress: {e}"))?,
                ),
                // Left to the library (it refuses what it cannot decompress).
                _ => return Ok(()),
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
            Ok(())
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
            fits.ok_or_else(|| "attachment too short for its header, data and CRC".to_owned())
        }
        _ => Ok(()),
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

/// The offset of the first record of `bytes` that cannot be read (a chunk's records are read
/// too, so a bad chunk is named by its own offset); the end of the bytes when none is found.
/// Only called on the way to an error.
pub fn damage_offset(bytes: &[u8]) -> u64 {
    if let Err(d) = check_records(bytes) {
        return d.offset;
    }
    let at = std::cell::Cell::new(MAGIC.len());
    let found = guarded(|| {
        while at.get() + RECORD_HEADER_LEN <= bytes.len() {
            let op = bytes[at.get()];
            let len = le_u64(bytes, at.get() + 1)?;
            let body_at = at.get() + RECORD_HEADER_LEN;
            let body = bytes.get(body_at..body_at.saturating_add(len as usize))?;
            match mcap::read::parse_record(op, body).ok()? {
                Record::Chunk { header, data } => {
                    let mut records = mcap::read::ChunkReader::new(header, &data).ok()?;
                    if !records.all(|rec| rec.is_ok()) {
                        return None;
                    }
                }
                Record::Footer(_) => return Some(bytes.len()),
                _ => {}
            }
            at.set(body_at + body.len());
        }
        None
    });
    match found {
        Ok(Some(end)) => end as u64,
        // The record at `at` failed, or the reader panicked in it.
        Ok(None) | Err(_) => at.get() as u64,
    }
}

/// Reads the bytes of a complete log (`path` names it in errors); a cut or damaged file is
/// an error naming the byte offset at fault. What `recorder report` reads.
pub fn read_log_bytes(path: &str, bytes: &[u8]) -> Result<LogContents, ReadError> {
    check_magic(path, bytes)?;
    let complete = ends_properly(bytes);
    let contents = read_bytes(path, bytes, !complete)?;
    if let Some(reason) = contents.stopped_early {
        let offset = damage_offset(bytes);
        return Err(if complete {
            ReadError::Corrupt {
                path: path.into(),
                offset,
                messages: contents.messages,
                reason,
            }
        } else {
            ReadError::Truncated {
                path: path.into(),
                offset,
                messages: contents.messages,
                reason,
            }
        });
    }
    if !complete {
        return Err(ReadError::Truncated {
            path: path.into(),
            offset: damage_offset(bytes),
            messages: contents.messages,
            reason: "no footer or end magic".into(),
        });
    }
    let problems = guarded(|| index_problems(bytes)).unwrap_or_else(|p| vec![p]);
    Ok(LogContents {
        index_problems: problems,
        ..contents
    })
}

/// Reads as much of the bytes of a log as can be read (`path` names it in errors): a cut file
/// gives every message of its complete chunks, and [`LogContents::stopped_early`] says why it
/// stopped (with the byte offset).
pub fn read_log_lenient_bytes(path: &str, bytes: &[u8]) -> Result<LogContents, ReadError> {
    check_magic(path, bytes)?;
    let mut c = read_bytes(path, bytes, true)?;
    if let Some(why) = c.stopped_early.take() {
        c.stopped_early = Some(format!("at byte offset {}: {why}", damage_offset(bytes)));
    }
    Ok(c)
}

/// Whether the bytes end like a finished MCAP file (end magic after a footer).
pub fn ends_properly(bytes: &[u8]) -> bool {
    bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC) && mcap::read::footer(bytes).is_ok()
}

/// The metadata records of the file, as far as they can be read.
pub fn read_metadata(bytes: &[u8]) -> BTreeMap<String, BTreeMap<String, String>> {
    let mut out: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    let Ok(reader) = LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into()) else {
        return out;
    };
    for rec in reader {
        match rec {
            Ok(Record::Metadata(m)) => out.entry(m.name).or_default().extend(m.metadata),
            Ok(Record::DataEnd(_)) | Err(_) => break,
            Ok(_) => {}
        }
    }
    out
}

/// Reads a complete log; a cut or damaged file is an error.
pub fn read_log(path: &Path) -> Result<LogContents, ReadError> {
    let bytes = load_bytes(path)?;
    read_log_bytes(&path.display().to_string(), &bytes)
}

/// Reads as much of a log as can be read: a cut file gives every message of its complete
/// chunks, and [`LogContents::stopped_early`] says why it stopped.
pub fn read_log_lenient(path: &Path) -> Result<LogContents, ReadError> {
    let bytes = load_bytes(path)?;
    read_log_lenient_bytes(&path.display().to_string(), &bytes)
}

/// The part of `bytes` the MCAP library may read: all of it, or up to the first record
/// [`check_records`] refuses (a lenient read stops there; `stopped` says why).
pub fn readable_part<'a>(bytes: &'a [u8], stopped: &mut Option<String>) -> &'a [u8] {
    match check_records(bytes) {
        Ok(()) => bytes,
        Err(d) => {
            *stopped = Some(d.reason);
            &bytes[..d.offset as usize]
        }
    }
}

fn read_bytes(p: &str, bytes: &[u8], lenient: bool) -> Result<LogContents, ReadError> {
    let mut refused = None;
    let part = readable_part(bytes, &mut refused);
    let lenient = lenient || refused.is_some();
    let mut c = LogContents {
        metadata: guarded(|| read_metadata(part)).unwrap_or_default(),
        complete: ends_properly(bytes),
        ..LogContents::default()
    };
    let read = guarded(|| -> Result<(), ReadError> { read_messages(p, part, lenient, &mut c) });
    match read {
        Ok(r) => r?,
        Err(panic) => c.stopped_early = Some(format!("the MCAP reader failed: {panic}")),
    }
    if c.stopped_early.is_none() {
        c.stopped_early = refused;
    }
    Ok(c)
}

fn read_messages(
    p: &str,
    bytes: &[u8],
    lenient: bool,
    c: &mut LogContents,
) -> Result<(), ReadError> {
    let stream = if lenient {
        MessageStream::new_with_options(bytes, Options::IgnoreEndMagic.into())
    } else {
        MessageStream::new(bytes)
    };
    let stream = stream.map_err(|e| ReadError::Corrupt {
        path: p.into(),
        offset: damage_offset(bytes),
        messages: 0,
        reason: e.to_string(),
    })?;
    for msg in stream {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                c.stopped_early = Some(e.to_string());
                break;
            }
        };
        let i = c.messages;
        let data = msg.data.as_ref();
        match msg.channel.topic.as_str() {
            SensorRecord::TOPIC => decode(p, i, data, &mut c.sensor)?,
            TorqueCmdRecord::TOPIC => decode(p, i, data, &mut c.torque_cmd)?,
            GatedTorqueRecord::TOPIC => decode(p, i, data, &mut c.torque)?,
            ControllerStateRecord::TOPIC => decode(p, i, data, &mut c.controller_state)?,
            SupervisorStateRecord::TOPIC => decode(p, i, data, &mut c.supervisor_state)?,
            EventRecord::TOPIC => decode(p, i, data, &mut c.events)?,
            RecorderStatsRecord::TOPIC => decode(p, i, data, &mut c.recorder_stats)?,
            TOPIC_TF | TOPIC_SCENE | TOPIC_LOG => {
                serde_json::from_slice::<serde::de::IgnoredAny>(data).map_err(|e| {
                    ReadError::Decode {
                        path: p.into(),
                        topic: msg.channel.topic.clone(),
                        index: i,
                        reason: e.to_string(),
                    }
                })?;
            }
            _ => {}
        }
        *c.counts.entry(msg.channel.topic.clone()).or_default() += 1;
        c.messages += 1;
        c.log_time_span_ns = Some(match c.log_time_span_ns {
            None => (msg.log_time, msg.log_time),
            Some((a, b)) => (a.min(msg.log_time), b.max(msg.log_time)),
        });
    }
    Ok(())
}

/// What an indexed viewer (Foxglove Studio's `@mcap/core` reader) needs of a finished file,
/// checked from its summary section and its chunks: every chunk has message indexes, and its
/// time range bounds exactly its messages' log times; the statistics' message count and time
/// range match the messages. Returns one line per defect (empty: none).
///
/// Foxglove Studio refuses a whole file with a chunk without message indexes, and a chunk
/// whose time range is 0..0 makes the data seem to span decades; readers that iterate a file
/// (`MessageStream`) notice neither, which is why this check exists.
pub fn index_problems(bytes: &[u8]) -> Vec<String> {
    let summary = match mcap::read::Summary::read(bytes) {
        Ok(Some(s)) => s,
        Ok(None) => return vec!["no summary section".into()],
        Err(e) => return vec![format!("summary unreadable: {e}")],
    };
    let mut problems = Vec::new();
    let (mut first, mut last, mut count) = (u64::MAX, 0u64, 0u64);
    for (i, chunk) in summary.chunk_indexes.iter().enumerate() {
        if chunk.message_index_offsets.is_empty() || chunk.message_index_length == 0 {
            problems.push(format!("chunk {i} has no message index"));
        }
        let messages = match summary.stream_chunk(bytes, chunk) {
            Ok(m) => m,
            Err(e) => {
                problems.push(format!("chunk {i} unreadable: {e}"));
                continue;
            }
        };
        let (mut lo, mut hi, mut n) = (u64::MAX, 0u64, 0u64);
        for m in messages {
            match m {
                Ok(m) => {
                    lo = lo.min(m.log_time);
                    hi = hi.max(m.log_time);
                    n += 1;
                }
                Err(e) => problems.push(format!("chunk {i}: {e}")),
            }
        }
        if n == 0 {
            problems.push(format!("chunk {i} holds no message"));
            continue;
        }
        if (chunk.message_start_time, chunk.message_end_time) != (lo, hi) {
            problems.push(format!(
                "chunk {i} claims log times {}..{} but its messages span {lo}..{hi}",
                chunk.message_start_time, chunk.message_end_time
            ));
        }
        first = first.min(lo);
        last = last.max(hi);
        count += n;
    }
    match summary.stats {
        None => problems.push("no statistics record".into()),
        Some(st) => {
            if st.message_count != count {
                problems.push(format!(
                    "statistics count {} messages, the chunks hold {count}",
                    st.message_count
                ));
            }
            if count > 0 && (st.message_start_time, st.message_end_time) != (first, last) {
                problems.push(format!(
                    "statistics claim log times {}..{} but the messages span {first}..{last}",
                    st.message_start_time, st.message_end_time
                ));
            }
        }
    }
    problems
}
