//! The end-of-run report a child process (controller, plant) leaves for the supervisor.
//!
//! After its loop a child writes one JSON file next to the resolved configuration it was
//! given (`<config>.<role>.report.json`, see [`report_path`]); the supervisor reads it once the
//! child has exited and folds it into the run summary (`loop_allocations`, the plant's
//! timing stages). Written outside the loop, so it may allocate.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::Role;
use crate::timing::StageStats;

/// What a child reports after its loop.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChildReport {
    /// `controller` or `plant`.
    pub role: String,
    /// Cycles the loop ran.
    pub cycles: u64,
    /// Allocations counted on the loop thread after start-up (`None`: not counted, the
    /// counting allocator is not installed).
    pub loop_allocations: Option<u64>,
    /// Timing stages only this process sees, by stage name (see [`crate::timing`]).
    pub stages: BTreeMap<String, StageStats>,
}

/// Where the child of `role` started with `config` writes its report.
pub fn report_path(config: &Path, role: Role) -> PathBuf {
    let mut s = config.as_os_str().to_owned();
    s.push(format!(".{}.report.json", role.as_str()));
    PathBuf::from(s)
}

impl ChildReport {
    /// Writes the report for the child of `role` started with `config`.
    pub fn write(&self, config: &Path, role: Role) -> std::io::Result<()> {
        let text = serde_json::to_string(self).map_err(std::io::Error::other)?;
        std::fs::write(report_path(config, role), text)
    }

    /// Reads and removes the report of `role` (`None` when absent or unreadable).
    pub fn take(config: &Path, role: Role) -> Option<Self> {
        let path = report_path(config, role);
        let text = std::fs::read_to_string(&path).ok();
        let _ = std::fs::remove_file(&path);
        serde_json::from_str(&text?).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_report_is_written_expect_it_read_back_once() {
        let cfg =
            std::env::temp_dir().join(format!("delta-rt-report-test-{}.toml", std::process::id()));
        let r = ChildReport {
            role: "plant".into(),
            cycles: 7,
            loop_allocations: Some(0),
            stages: BTreeMap::new(),
        };
        r.write(&cfg, Role::Plant).unwrap();
        assert_eq!(ChildReport::take(&cfg, Role::Plant), Some(r));
        assert_eq!(ChildReport::take(&cfg, Role::Plant), None);
    }
}
