//! Writes a synthetic 1 kHz log (every topic, `/tf` and `/delta/scene` every 10 cycles) and
//! prints the writer's throughput, CPU time and the file size per minute of robot time.
//!
//! `cargo run --release -p recorder --example synthetic_log -- OUT.mcap [SECONDS]`

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

fn cpu_time_s() -> f64 {
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `ru` is a valid, writable rusage.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let out = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: synthetic_log OUT.mcap [SECONDS]"))?;
    let seconds: u64 = args.next().map_or(Ok(60), |s| s.parse())?;
    let spec = common::Synthetic {
        cycles: seconds * 1000,
        chunk_size_bytes: delta_core::config::RecorderConfig::default().chunk_size_bytes,
        ..common::Synthetic::default()
    };
    let cpu0 = cpu_time_s();
    let t0 = Instant::now();
    common::write_synthetic(std::path::Path::new(&out), &spec);
    let wall = t0.elapsed().as_secs_f64();
    let cpu = cpu_time_s() - cpu0;
    let bytes = std::fs::metadata(&out)?.len();
    let contents = recorder::reader::read_log(std::path::Path::new(&out))?;
    println!(
        "{} messages ({} cycles) in {wall:.3} s wall, {cpu:.3} s CPU: {:.0} messages/s, \
         {:.1} us CPU per 1 ms cycle ({:.2} % of one core at 1 kHz); {bytes} bytes = {:.2} MB per minute",
        contents.messages,
        spec.cycles,
        contents.messages as f64 / wall,
        cpu / spec.cycles as f64 * 1e6,
        cpu / seconds as f64 * 100.0,
        bytes as f64 / seconds as f64 * 60.0 / 1e6,
    );
    Ok(())
}
