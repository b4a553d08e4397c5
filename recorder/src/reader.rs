//! Reading a log back: every message decoded into its record, the metadata records, counts
//! per topic. Complete files are read strictly; a file cut short by a crash is refused by
//! [`read_log`] (with the advice to run `recorder recover`) and read as far as it goes by
//! [`read_log_lenient`].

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
        "{path} is truncated ({messages} messages readable before the cut: {reason}); \
         run `recorder recover {path} OUT.mcap` to rebuild it"
    )]
    Truncated {
        /// Path of the file.
        path: String,
        /// Messages that could be read before the cut.
        messages: u64,
        /// What the MCAP reader said.
        reason: String,
    },
    /// The file is damaged in the middle.
    #[error("{path} is damaged after {messages} messages: {reason}")]
    Corrupt {
        /// Path of the file.
        path: String,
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
    if bytes.is_empty() {
        return Err(ReadError::Empty { path: p });
    }
    if !bytes.starts_with(MAGIC) {
        return Err(ReadError::NotMcap { path: p });
    }
    Ok(bytes)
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
    let complete = ends_properly(&bytes);
    let contents = read_bytes(path, &bytes, !complete)?;
    if let Some(reason) = contents.stopped_early {
        let p = path.display().to_string();
        return Err(if complete {
            ReadError::Corrupt {
                path: p,
                messages: contents.messages,
                reason,
            }
        } else {
            ReadError::Truncated {
                path: p,
                messages: contents.messages,
                reason,
            }
        });
    }
    if !complete {
        return Err(ReadError::Truncated {
            path: path.display().to_string(),
            messages: contents.messages,
            reason: "no footer or end magic".into(),
        });
    }
    Ok(LogContents {
        index_problems: index_problems(&bytes),
        ..contents
    })
}

/// Reads as much of a log as can be read: a cut file gives every message of its complete
/// chunks, and [`LogContents::stopped_early`] says why it stopped.
pub fn read_log_lenient(path: &Path) -> Result<LogContents, ReadError> {
    let bytes = load_bytes(path)?;
    read_bytes(path, &bytes, true)
}

fn read_bytes(path: &Path, bytes: &[u8], lenient: bool) -> Result<LogContents, ReadError> {
    let p = path.display().to_string();
    let mut c = LogContents {
        metadata: read_metadata(bytes),
        complete: ends_properly(bytes),
        ..LogContents::default()
    };
    let stream = if lenient {
        MessageStream::new_with_options(bytes, Options::IgnoreEndMagic.into())
    } else {
        MessageStream::new(bytes)
    };
    let stream = stream.map_err(|e| ReadError::Corrupt {
        path: p.clone(),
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
            SensorRecord::TOPIC => decode(&p, i, data, &mut c.sensor)?,
            TorqueCmdRecord::TOPIC => decode(&p, i, data, &mut c.torque_cmd)?,
            GatedTorqueRecord::TOPIC => decode(&p, i, data, &mut c.torque)?,
            ControllerStateRecord::TOPIC => decode(&p, i, data, &mut c.controller_state)?,
            SupervisorStateRecord::TOPIC => decode(&p, i, data, &mut c.supervisor_state)?,
            EventRecord::TOPIC => decode(&p, i, data, &mut c.events)?,
            RecorderStatsRecord::TOPIC => decode(&p, i, data, &mut c.recorder_stats)?,
            TOPIC_TF | TOPIC_SCENE | TOPIC_LOG => {
                serde_json::from_slice::<serde::de::IgnoredAny>(data).map_err(|e| {
                    ReadError::Decode {
                        path: p.clone(),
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
    Ok(c)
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
