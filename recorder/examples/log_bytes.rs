//! What a log's bytes are made of, per control cycle (docs/BENCHMARKS.md, "Bytes per cycle"):
//!
//! ```text
//! cargo run --release -p recorder --example log_bytes -- LOG
//! ```
//!
//! LOG: an MCAP file or a split run. Read in one pass; per topic: messages and JSON bytes per
//! cycle, and what that JSON compresses to on its own (zstd level 1, 256 KiB blocks, as the
//! recorder's chunks); the whole stream in file order compressed the same way with blocks of
//! 256 KiB, 1 MiB and 4 MiB (`recorder.chunk_size_bytes`), so the rest of the file (message
//! records, message indexes, chunk headers, summary) shows as what the file holds beyond it.
//! And the same values in a compact binary encoding (every number 8 bytes or a varint, one tag
//! byte per field: what protobuf would take, bit-exact), compressed the same way: what a
//! change of encoding would save.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::ops::ControlFlow;
use std::path::PathBuf;

use recorder::reader::{Item, ReadOptions};
use serde_json::Value;

/// zstd level of the recorder's chunks.
const LEVEL: i32 = recorder::writer::ZSTD_LEVEL as i32;

/// Compresses a stream in blocks of `block` bytes; returns the compressed bytes.
#[derive(Debug)]
struct Blocks {
    block: usize,
    buf: Vec<u8>,
    raw: u64,
    out: u64,
}

impl Blocks {
    fn new(block: usize) -> Self {
        Self {
            block,
            buf: Vec::with_capacity(block),
            raw: 0,
            out: 0,
        }
    }

    fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
        self.raw += bytes.len() as u64;
        if self.buf.len() >= self.block {
            self.close();
        }
    }

    fn close(&mut self) {
        if !self.buf.is_empty() {
            self.out += zstd::bulk::compress(&self.buf, LEVEL).map_or(0, |c| c.len()) as u64;
            self.buf.clear();
        }
    }

    fn finish(mut self) -> (u64, u64) {
        self.close();
        (self.raw, self.out)
    }
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

/// The value in a compact binary encoding: a tag byte per field, integers as varints,
/// other numbers as 8-byte doubles (bit-exact), strings and arrays length-prefixed.
fn binary(v: &Value, out: &mut Vec<u8>) {
    match v {
        Value::Null => out.push(0),
        Value::Bool(b) => out.push(u8::from(*b)),
        Value::Number(n) => match n.as_u64() {
            Some(u) => varint(u, out),
            None => out.extend_from_slice(&n.as_f64().unwrap_or(f64::NAN).to_le_bytes()),
        },
        Value::String(s) => {
            varint(s.len() as u64, out);
            out.extend_from_slice(s.as_bytes());
        }
        Value::Array(a) => {
            varint(a.len() as u64, out);
            a.iter().for_each(|x| binary(x, out));
        }
        Value::Object(o) => {
            for x in o.values() {
                out.push(0x0a);
                binary(x, out);
            }
        }
    }
}

#[derive(Debug)]
struct Topic {
    messages: u64,
    json: Blocks,
    bin: Blocks,
}

fn main() {
    let Some(log) = std::env::args().nth(1).map(PathBuf::from) else {
        eprintln!("usage: log_bytes LOG");
        std::process::exit(2);
    };
    let mut topics: BTreeMap<String, Topic> = BTreeMap::new();
    let mut stream = [
        Blocks::new(256 << 10),
        Blocks::new(1 << 20),
        Blocks::new(4 << 20),
    ];
    let mut bin_stream = Blocks::new(256 << 10);
    let mut cycles = 0u64;
    let mut scratch = Vec::new();
    let read = recorder::reader::stream_run(
        &log,
        ReadOptions {
            lenient: true,
            decode: true,
        },
        |item| {
            if let Item::Message(m, d) = item {
                if matches!(d, recorder::reader::Decoded::ControllerState(_)) {
                    cycles += 1;
                }
                let t = topics
                    .entry(m.channel.topic.clone())
                    .or_insert_with(|| Topic {
                        messages: 0,
                        json: Blocks::new(256 << 10),
                        bin: Blocks::new(256 << 10),
                    });
                t.messages += 1;
                t.json.push(&m.data);
                stream.iter_mut().for_each(|s| s.push(&m.data));
                scratch.clear();
                if let Ok(v) = serde_json::from_slice::<Value>(&m.data) {
                    binary(&v, &mut scratch);
                }
                t.bin.push(&scratch);
                bin_stream.push(&scratch);
            }
            ControlFlow::Continue(())
        },
    )
    .unwrap_or_else(|e| {
        eprintln!("log_bytes: {e}");
        std::process::exit(2)
    });
    let file_bytes: u64 = recorder::manifest::RunFiles::locate(&log)
        .map(|r| {
            r.files
                .iter()
                .filter_map(|f| std::fs::metadata(&f.path).ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0);
    let n = cycles.max(1) as f64;
    let mut o = std::io::stdout().lock();
    let _ = writeln!(
        o,
        "{}: {} cycles, {} messages, {:.1} bytes per cycle on disk",
        log.display(),
        cycles,
        read.messages(),
        file_bytes as f64 / n
    );
    let _ = writeln!(
        o,
        "topic                       msgs/cycle  JSON B/cycle  zstd-1 alone  binary+zstd"
    );
    let mut json_total = 0.0;
    let mut alone_total = 0.0;
    let mut bin_total = 0.0;
    for (name, t) in topics {
        let (raw, z) = t.json.finish();
        let (_, bz) = t.bin.finish();
        json_total += raw as f64;
        alone_total += z as f64;
        bin_total += bz as f64;
        let _ = writeln!(
            o,
            "  {name:<26}{:>10.3}{:>14.1}{:>14.1}{:>13.1}",
            t.messages as f64 / n,
            raw as f64 / n,
            z as f64 / n,
            bz as f64 / n
        );
    }
    let _ = writeln!(
        o,
        "  {:<26}{:>10}{:>14.1}{:>14.1}{:>13.1}",
        "all",
        "",
        json_total / n,
        alone_total / n,
        bin_total / n
    );
    for (s, label) in stream.into_iter().zip(["256 KiB", "1 MiB", "4 MiB"]) {
        let (_, z) = s.finish();
        let _ = writeln!(
            o,
            "the messages in file order, zstd-1 in {label} chunks: {:.1} B/cycle",
            z as f64 / n
        );
    }
    let (_, bz) = bin_stream.finish();
    let _ = writeln!(
        o,
        "the same values in the binary encoding, 256 KiB chunks: {:.1} B/cycle",
        bz as f64 / n
    );
}
