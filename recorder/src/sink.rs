//! Where a log file's bytes go: [`SpoolFile`], a file written a whole chunk at a time, and
//! [`Reserve`], disk space held back so that a file can always be closed.
//!
//! The MCAP writer writes a chunk's records as it compresses them and seeks back within the
//! chunk to fill in its header; it flushes its output when the chunk is complete. A
//! `SpoolFile` keeps every byte since the last flush in memory (at most one compressed chunk
//! and its message indexes, or the summary section) and appends them to the file at the
//! flush: the file only ever holds whole records, ending at a chunk boundary. When the append
//! fails (a full disk, any I/O error) the file is cut back to the last boundary and the bytes
//! stay in memory, so that the writer's state is intact: after space is found (the reserve
//! released) the same flush can be tried again, and the file finished with its summary.

use std::fs::{File, OpenOptions};
use std::io::{self, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// The sizes of a [`SpoolFile`], readable while the MCAP writer owns the file.
#[derive(Debug, Clone, Default)]
pub struct SpoolMeter(Arc<[AtomicU64; 2]>);

impl SpoolMeter {
    /// Bytes on disk.
    pub fn committed(&self) -> u64 {
        self.0[0].load(Ordering::Relaxed)
    }

    /// Bytes waiting for the next flush.
    pub fn pending(&self) -> u64 {
        self.0[1].load(Ordering::Relaxed)
    }

    fn set(&self, committed: u64, pending: usize) {
        self.0[0].store(committed, Ordering::Relaxed);
        self.0[1].store(pending as u64, Ordering::Relaxed);
    }
}

/// A file written in whole chunks (see the module's documentation).
#[derive(Debug)]
pub struct SpoolFile {
    file: File,
    path: PathBuf,
    meter: SpoolMeter,
    /// Bytes in the file (every one of them part of a complete record).
    committed: u64,
    /// Bytes since the last flush, at offsets `committed..`.
    pending: Vec<u8>,
    /// The writer's position, from the start of the file.
    pos: u64,
}

impl SpoolFile {
    /// Creates the file at `path` (replacing it).
    pub fn create(path: &Path) -> io::Result<Self> {
        let file = File::create(path)?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            meter: SpoolMeter::default(),
            committed: 0,
            pending: Vec::with_capacity(512 * 1024),
            pos: 0,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its sizes, for whoever does not own it.
    pub fn meter(&self) -> SpoolMeter {
        self.meter.clone()
    }

    /// Bytes on disk.
    pub fn committed(&self) -> u64 {
        self.committed
    }

    /// Bytes waiting for the next flush.
    pub fn pending(&self) -> u64 {
        self.pending.len() as u64
    }

    /// Appends the pending bytes to the file. On failure the file is cut back to what it held
    /// (whole records) and the bytes are kept for the next attempt.
    fn commit(&mut self) -> io::Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let written = self
            .file
            .seek(SeekFrom::Start(self.committed))
            .and_then(|_| self.file.write_all(&self.pending));
        if let Err(e) = written {
            // Whatever part of the append landed is taken back (best effort: the disk failed).
            let _ = self.file.set_len(self.committed);
            return Err(e);
        }
        self.committed += self.pending.len() as u64;
        self.pending.clear();
        self.meter.set(self.committed, 0);
        // Keep the buffer once it has grown to a chunk, not a larger one (a summary).
        if self.pending.capacity() > 4 << 20 {
            self.pending.shrink_to(512 * 1024);
        }
        Ok(())
    }

    /// Gives up what is pending: the file keeps its whole records (a file cut at its last
    /// complete chunk, which `recorder recover` finishes).
    pub fn abandon(&mut self) {
        self.pending.clear();
        self.pos = self.committed;
        self.meter.set(self.committed, 0);
        let _ = self.file.set_len(self.committed);
    }
}

impl Write for SpoolFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let at = (self.pos - self.committed) as usize;
        let end = at + buf.len();
        if end > self.pending.len() {
            self.pending.resize(end, 0);
        }
        self.pending[at..end].copy_from_slice(buf);
        self.pos += buf.len() as u64;
        self.meter.set(self.committed, self.pending.len());
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.commit()
    }
}

impl Seek for SpoolFile {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let end = self.committed + self.pending.len() as u64;
        let target = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::End(d) => end.checked_add_signed(d),
            SeekFrom::Current(d) => self.pos.checked_add_signed(d),
        };
        match target {
            // The MCAP writer only seeks within the chunk it is writing.
            Some(p) if p >= self.committed && p <= end => {
                self.pos = p;
                Ok(p)
            }
            _ => Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "seek to {to:?} outside the unflushed part {}..{end} of {}",
                    self.committed,
                    self.path.display()
                ),
            )),
        }
    }
}

/// Disk space held back in a file of its own, so that on a full disk the file being written
/// can still be closed (its last chunk and its summary written): released, then used.
#[derive(Debug)]
pub struct Reserve {
    path: PathBuf,
    file: Option<File>,
    /// Bytes allocated.
    held: u64,
}

/// The reserve grows in steps of this many bytes.
const RESERVE_STEP: u64 = 256 * 1024;

impl Reserve {
    /// A reserve at `path`, holding nothing yet.
    pub fn new(path: PathBuf) -> Self {
        Self {
            path,
            file: None,
            held: 0,
        }
    }

    /// Bytes held.
    pub fn held(&self) -> u64 {
        self.held
    }

    /// Holds at least `bytes` (rounded up to a step). Fails when the disk has not that much.
    pub fn hold(&mut self, bytes: u64) -> io::Result<()> {
        if bytes <= self.held {
            return Ok(());
        }
        let want = bytes.div_ceil(RESERVE_STEP) * RESERVE_STEP;
        if self.file.is_none() {
            self.file = Some(
                OpenOptions::new()
                    .create(true)
                    .truncate(true)
                    .write(true)
                    .open(&self.path)?,
            );
        }
        let Some(file) = self.file.as_mut() else {
            return Ok(());
        };
        allocate(file, self.held, want - self.held)?;
        self.held = want;
        Ok(())
    }

    /// Gives the space back to the disk (deletes the file).
    pub fn release(&mut self) {
        if self.file.take().is_some() {
            let _ = std::fs::remove_file(&self.path);
        }
        self.held = 0;
    }
}

impl Drop for Reserve {
    fn drop(&mut self) {
        self.release();
    }
}

/// Allocates `len` bytes of `file` from `offset` on: `fallocate(2)` (no data written), else
/// zeros written where the filesystem cannot allocate.
fn allocate(file: &mut File, offset: u64, len: u64) -> io::Result<()> {
    use std::os::fd::AsRawFd;
    // SAFETY: fallocate takes an open descriptor, a mode and a range; it touches nothing in
    // this process's memory.
    let rc = unsafe { libc::fallocate(file.as_raw_fd(), 0, offset as i64, len as i64) };
    if rc == 0 {
        return Ok(());
    }
    let e = io::Error::last_os_error();
    if e.raw_os_error() != Some(libc::EOPNOTSUPP) {
        return Err(e);
    }
    file.seek(SeekFrom::Start(offset))?;
    let zeros = vec![0u8; 64 * 1024];
    let mut left = len;
    while left > 0 {
        let n = left.min(zeros.len() as u64) as usize;
        file.write_all(&zeros[..n])?;
        left -= n as u64;
    }
    file.sync_data()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("delta-sink-{}-{name}", std::process::id()))
    }

    #[test]
    fn when_bytes_are_written_and_patched_expect_the_file_to_hold_them_only_after_the_flush() {
        let p = scratch("spool");
        let mut sut = SpoolFile::create(&p).unwrap();
        sut.write_all(b"headerXXXXbody").unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().len(), 0);
        sut.seek(SeekFrom::Start(6)).unwrap();
        sut.write_all(b"1234").unwrap();
        sut.seek(SeekFrom::End(0)).unwrap();
        sut.write_all(b"!").unwrap();
        sut.flush().unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"header1234body!");
        assert_eq!((sut.committed(), sut.pending()), (15, 0));
        // The committed part cannot be sought into again.
        assert!(sut.seek(SeekFrom::Start(3)).is_err());
        sut.write_all(b"more").unwrap();
        sut.abandon();
        assert_eq!(std::fs::read(&p).unwrap(), b"header1234body!");
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn when_a_reserve_is_held_and_released_expect_its_file_sized_then_gone() {
        let p = scratch("reserve");
        let mut sut = Reserve::new(p.clone());
        sut.hold(1000).unwrap();
        assert_eq!(sut.held(), RESERVE_STEP);
        assert_eq!(std::fs::metadata(&p).unwrap().len(), RESERVE_STEP);
        sut.hold(RESERVE_STEP + 1).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().len(), 2 * RESERVE_STEP);
        sut.release();
        assert!(!p.exists());
    }
}
