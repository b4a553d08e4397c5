//! The logs open and play in the real viewer: open-source Foxglove Studio 1.48, headless, driven
//! by the kit in `shared/tools/foxglove_view` with the shipped layout
//! `foxglove/delta-rt-layout.json` ([`assert_plays_in_foxglove`]; `tests/tests/foxglove_viewer.rs`,
//! the soak test).
//!
//! The kit is set up by `tests/setup.sh` ([`crate::kits`]: copied to `target/foxglove_view`,
//! then its `install.sh`: Debian's chromium and `npm ci`; root needed), which `.ci/run` runs
//! first and the tests run when it has not. If it cannot be set up the check fails and says
//! why: it never skips.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, OnceLock};

use serde_json::Value;

use crate::recorder_report;

/// The workspace's root directory.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// The writable, installed copy of the kit: `target/foxglove_view`.
fn kit_dir() -> PathBuf {
    repo_root().join("target/foxglove_view")
}

fn kit_ready(dir: &Path) -> bool {
    dir.join("view.mjs").is_file()
        && dir.join("node_modules/@foxglove/studio-base").is_dir()
        && dir.join("node_modules/playwright-core").is_dir()
        && Path::new("/usr/bin/chromium").exists()
}

/// The installed kit ([`crate::kits`] sets it up); panics with the reason when it cannot.
pub fn kit() -> &'static Path {
    static KIT: OnceLock<PathBuf> = OnceLock::new();
    KIT.get_or_init(|| {
        let dir = kit_dir();
        if !kit_ready(&dir) {
            crate::kits::ensure();
        }
        assert!(
            kit_ready(&dir),
            "the Foxglove viewer kit is not at {} after tests/setup.sh",
            dir.display()
        );
        dir
    })
}

/// One headless browser at a time: two would share the 2 cores and slow each other.
static VIEWER: Mutex<()> = Mutex::new(());

/// Opens `log` in Foxglove Studio with the shipped layout; returns the kit's summary.
fn view(log: &Path, out_dir: &Path, expect_topics: &[String]) -> Value {
    let kit = kit();
    let _one = VIEWER.lock().unwrap_or_else(|e| e.into_inner());
    let layout = repo_root().join("foxglove/delta-rt-layout.json");
    let out = Command::new("node")
        .arg(kit.join("view.mjs"))
        .arg(log)
        .arg(out_dir)
        .arg(&layout)
        .args(["--seek", "0.5", "--play-s", "1"])
        .arg("--expect-topics")
        .arg(expect_topics.join(","))
        .output()
        .expect("run node view.mjs");
    let summary: Value = std::fs::read(out_dir.join("summary.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_else(|| {
            panic!(
                "view.mjs wrote no summary (exit {:?}): {}{}",
                out.status.code(),
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            )
        });
    assert_eq!(
        out.status.code(),
        Some(0),
        "the viewer refused {}: problems {}, errors {}, page errors {}, missing topics {}",
        log.display(),
        summary["problems"],
        summary["errors_shown"],
        summary["page_errors"],
        summary["missing_topics"]
    );
    summary
}

/// Digits of a count as the viewer shows it ("2,000" -> 2000).
fn shown_count(v: &Value) -> Option<u64> {
    let s = v.as_str()?;
    let digits: String = s.chars().filter(char::is_ascii_digit).collect();
    digits.parse().ok()
}

/// The log's topics with a message, and their counts, from `recorder report`.
fn logged_topics(log: &Path) -> Vec<(String, u64)> {
    let rep = recorder_report(log);
    rep["topics"]
        .as_object()
        .expect("topics")
        .iter()
        .filter_map(|(t, s)| {
            let n = s["count"].as_u64().expect("count");
            (n > 0).then(|| (t.clone(), n))
        })
        .collect()
}

/// A panel is drawn when a share of its body is clearly coloured (plot lines, scene
/// primitives), beyond the grey chrome of axes and labels. Measured with the kit on this
/// layout: a plot without data 0.0006, a 3D panel with nothing shown 0.0019; the emptiest drawn
/// panel (a flat line at 0) 0.0065, the robot in 3D 0.05-0.085.
const DRAWN_SATURATED_FRAC: f64 = 0.003;

/// Or when it has many more distinct colours than an empty plot (the anti-aliased line of a
/// flat signal across a long window colours few pixels but many shades). Measured 2026-12-21
/// on the estimated-mass plot of a 20 s log: without data (its path made to name no field)
/// 72 colours and 0.0006 saturated; with its flat line 337 and 0.0054; on the 120 s soak log
/// 212 and 0.0015.
const DRAWN_DISTINCT_COLORS: u64 = 150;

fn drawn(stats: &Value) -> bool {
    stats["saturated_frac"].as_f64().unwrap_or(0.0) > DRAWN_SATURATED_FRAC
        || stats["distinct_colors"].as_u64().unwrap_or(0) >= DRAWN_DISTINCT_COLORS
}

/// Every assertion of the viewer check on one log; a split run (its folder or manifest) is one
/// run: each of its files is checked on its own (each must open alone, with the layout).
pub fn assert_plays_in_foxglove(log: &Path, out_dir: &Path) {
    let run = recorder::manifest::RunFiles::locate(log)
        .unwrap_or_else(|e| panic!("{}: {e}", log.display()));
    if run.is_split() {
        assert!(
            !run.files.is_empty(),
            "{}: a split run without files",
            log.display()
        );
        for f in &run.files {
            assert!(f.missing.is_none(), "{}: {:?}", f.path.display(), f.missing);
            let name = f.path.file_name().expect("a file name").to_owned();
            assert_file_plays_in_foxglove(&f.path, &out_dir.join(name), true);
        }
        return;
    }
    assert_file_plays_in_foxglove(log, out_dir, false);
}

/// The topics each panel of the shipped layout plots (from its `paths`), by panel id.
fn panel_topics() -> Vec<(String, Vec<String>)> {
    let text = std::fs::read(repo_root().join("foxglove/delta-rt-layout.json")).expect("layout");
    let layout: Value = serde_json::from_slice(&text).expect("layout JSON");
    layout["configById"]
        .as_object()
        .expect("configById")
        .iter()
        .map(|(id, cfg)| {
            let topics = cfg["paths"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|p| p["value"].as_str()?.split('.').next().map(str::to_owned))
                .collect();
            (id.clone(), topics)
        })
        .collect()
}

/// Every assertion of the viewer check on one MCAP file. `part`: a file of a split run, whose
/// last file may hold only the end of the run after the controller was done (the plant's and
/// the gate's final stop): a panel of topics the file has no message on is not asked to draw.
fn assert_file_plays_in_foxglove(log: &Path, out_dir: &Path, part: bool) {
    let topics = logged_topics(log);
    let names: Vec<String> = topics.iter().map(|(t, _)| t.clone()).collect();
    let controller = ["/delta/torque_cmd", "/delta/controller_state"];
    for core in [
        "/delta/sensor",
        "/delta/torque_cmd",
        "/delta/torque",
        "/delta/controller_state",
        "/delta/supervisor_state",
        "/tf",
        "/delta/scene",
    ]
    .into_iter()
    .filter(|t| !(part && controller.contains(t)))
    {
        assert!(
            names.iter().any(|n| n == core),
            "the log has no message on {core}: {names:?}"
        );
    }
    let s = view(log, out_dir, &names);
    assert_eq!(s["loaded"], true, "not loaded: {s}");
    for key in ["problems", "errors_shown", "page_errors", "missing_topics"] {
        assert_eq!(
            s[key].as_array().map(Vec::len),
            Some(0),
            "{key}: {}",
            s[key]
        );
    }
    let listed = s["topics"].as_array().expect("topics listed");
    for (topic, count) in &topics {
        let row = listed
            .iter()
            .find(|r| r["topic"] == topic.as_str())
            .unwrap_or_else(|| panic!("{topic} not listed: {listed:?}"));
        assert_eq!(
            shown_count(&row["count"]),
            Some(*count),
            "{topic}: the viewer counts {} messages, the log holds {count}",
            row["count"]
        );
    }
    let at_half = s["panel_stats"]
        .as_object()
        .and_then(|m| m.iter().find(|(k, _)| k.contains("seek_50pct")))
        .map(|(_, v)| v.clone())
        .unwrap_or_else(|| panic!("no panel statistics after the seek to 50 %: {s}"));
    let panels = at_half.as_object().expect("panels");
    let plotted = panel_topics();
    let has_data = |id: &str| {
        plotted
            .iter()
            .find(|(p, _)| p == id)
            .is_none_or(|(_, ts)| ts.is_empty() || ts.iter().any(|t| names.contains(t)))
    };
    let mut plots = 0;
    let mut without_data = 0;
    let mut three_d = 0;
    let mut transitions = 0;
    for (id, stats) in panels {
        let is_plot = id.starts_with("Plot!");
        let is_3d = id.starts_with("3D!");
        // The run's phase (`/delta/supervisor_state.run_phase`, issue 21).
        let is_states = id.starts_with("StateTransitions!");
        if !(is_plot || is_3d || is_states) {
            continue;
        }
        if part && !has_data(id) {
            without_data += 1;
            continue;
        }
        assert!(drawn(stats), "panel {id} is blank after the seek: {stats}");
        plots += usize::from(is_plot);
        three_d += usize::from(is_3d);
        transitions += usize::from(is_states);
    }
    assert_eq!(
        three_d, 1,
        "the layout's 3D panel was not measured: {at_half}"
    );
    assert_eq!(
        transitions, 1,
        "the layout's phase panel was not measured: {at_half}"
    );
    if without_data > 0 {
        println!(
            "{}: {without_data} panel(s) of topics without a message in this file (the run's end \
             after the controller was done), not asked to draw",
            log.display()
        );
    }
    assert!(
        plots + without_data >= 5,
        "only {plots} plot panels measured: {at_half}"
    );
}
