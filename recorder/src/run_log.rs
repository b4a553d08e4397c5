//! The recorder's log, or none: `recorder record --live ADDR` without `--out` serves the live
//! view only and writes no file. Each method passes on to [`LogWriter`] or does nothing.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::time::Instant;

use crate::foxglove::RobotGeometry;
use crate::messages::{EventRecord, LogRecord};
use crate::writer::{LogWriter, WriterError};

/// The log of a run, if one is written.
#[derive(Debug)]
pub struct RunLog(pub Option<LogWriter<BufWriter<File>>>);

impl RunLog {
    /// See [`LogWriter::write_record`].
    pub fn write_record<R: LogRecord>(&mut self, rec: &R) -> Result<(), WriterError> {
        self.0.as_mut().map_or(Ok(()), |w| w.write_record(rec))
    }

    /// See [`LogWriter::write_pose`].
    pub fn write_pose(
        &mut self,
        seq: u64,
        t_ns: u64,
        g: &RobotGeometry,
    ) -> Result<(), WriterError> {
        self.0
            .as_mut()
            .map_or(Ok(()), |w| w.write_pose(seq, t_ns, g))
    }

    /// See [`LogWriter::write_event`].
    pub fn write_event(&mut self, ev: &EventRecord) -> Result<(), WriterError> {
        self.0.as_mut().map_or(Ok(()), |w| w.write_event(ev))
    }

    /// See [`LogWriter::write_metadata`].
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), WriterError> {
        self.0
            .as_mut()
            .map_or(Ok(()), |w| w.write_metadata(name, entries))
    }

    /// See [`LogWriter::maybe_flush`].
    pub fn maybe_flush(&mut self, now: Instant) -> Result<bool, WriterError> {
        self.0.as_mut().map_or(Ok(false), |w| w.maybe_flush(now))
    }

    /// See [`LogWriter::flush`].
    pub fn flush(&mut self) -> Result<(), WriterError> {
        self.0.as_mut().map_or(Ok(()), |w| w.flush())
    }

    /// Messages written so far (0 without a log).
    pub fn messages_written(&self) -> u64 {
        self.0.as_ref().map_or(0, |w| w.counts().total)
    }

    /// See [`LogWriter::finish`].
    pub fn finish(self) -> Result<(), WriterError> {
        self.0.map_or(Ok(()), |w| w.finish().map(drop))
    }
}
