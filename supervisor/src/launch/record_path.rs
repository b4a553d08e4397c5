//! Where `supervisor run` records: `--record PATH`, else by default
//! `runs/<YYYYmmdd-HHMMSS>-<controller>-<scenario>.mcap` (local time, relative to the
//! working directory), `--no-record` for none.

use std::path::{Path, PathBuf};

use delta_core::config::StackConfig;

/// The directory of the default recordings, relative to the working directory.
pub const RUNS_DIR: &str = "runs";

/// Local date and time `YYYYmmdd-HHMMSS` of `unix_s` (UTC if the local time is unknown).
pub fn timestamp(unix_s: i64) -> String {
    let t: libc::time_t = unix_s as libc::time_t;
    // SAFETY: `tm` is a plain C struct (all-zero is valid); localtime_r only writes into it.
    let mut tm: libc::tm = unsafe { std::mem::zeroed() };
    // SAFETY: both pointers are valid for the duration of the call.
    let ok = unsafe { !libc::localtime_r(&t, &mut tm).is_null() };
    if !ok {
        // SAFETY: as above.
        unsafe { libc::gmtime_r(&t, &mut tm) };
    }
    format!(
        "{:04}{:02}{:02}-{:02}{:02}{:02}",
        tm.tm_year + 1900,
        tm.tm_mon + 1,
        tm.tm_mday,
        tm.tm_hour,
        tm.tm_min,
        tm.tm_sec
    )
}

/// `dir/<timestamp>-<controller>-<scenario>.mcap`, with `-2`, `-3`... before `.mcap` if
/// that file exists already (two runs within one second never overwrite each other).
pub fn default_record_path_in(dir: &Path, cfg: &StackConfig, unix_s: i64) -> PathBuf {
    let stem = format!(
        "{}-{}-{}",
        timestamp(unix_s),
        cfg.run.controller.as_str(),
        cfg.run.scenario.as_str()
    );
    let mut path = dir.join(format!("{stem}.mcap"));
    let mut n = 2u32;
    while path.exists() && n < 10_000 {
        path = dir.join(format!("{stem}-{n}.mcap"));
        n += 1;
    }
    path
}

/// The default recording of a run started now, under [`RUNS_DIR`] (created if missing).
pub fn default_record_path(cfg: &StackConfig) -> std::io::Result<PathBuf> {
    let dir = Path::new(RUNS_DIR);
    std::fs::create_dir_all(dir)?;
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    Ok(default_record_path_in(dir, cfg, unix_s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_default_path_is_built_expect_date_time_controller_scenario() {
        let cfg = StackConfig::default();
        let dir = std::env::temp_dir().join(format!("rp-{}", std::process::id()));
        let p = default_record_path_in(&dir, &cfg, 1_700_000_000);
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        // 15 characters of date-time, then the controller and the scenario.
        assert_eq!(name.len(), 15 + "-aff-st-smc-nominal.mcap".len(), "{name}");
        assert!(name.ends_with("-aff-st-smc-nominal.mcap"), "{name}");
        assert_eq!(&name[8..9], "-");
        assert!(name[..8].chars().all(|c| c.is_ascii_digit()), "{name}");
    }

    #[test]
    fn when_default_file_exists_expect_a_numbered_name() {
        let cfg = StackConfig::default();
        let dir = std::env::temp_dir().join(format!("rp-exists-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let first = default_record_path_in(&dir, &cfg, 1_700_000_000);
        std::fs::write(&first, b"x").expect("write");
        let second = default_record_path_in(&dir, &cfg, 1_700_000_000);
        let _ = std::fs::remove_dir_all(&dir);
        assert_ne!(first, second);
        assert!(second.to_string_lossy().ends_with("-nominal-2.mcap"));
    }
}
