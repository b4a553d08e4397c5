//! The run's motion end to end (issue 28): the per-cycle figures of a pick-and-place run in
//! the summary and in the recorder's report, and the summary's name for a waypoint run.
//! Lockstep runs: deterministic, no timing asserted.

use delta_tests::{TempDir, num, recorder_report, run, unique_instance};
use serde_json::Value;

/// Cycles of the short pick-and-place run.
const CYCLES: usize = 3;

/// The control period of the defaults, s.
const PERIOD_S: f64 = 1e-3;

/// Bound on the place error (the error norm at the end of the place dwell) of a lockstep
/// pick-and-place run with the defaults (AFF-ST-SMC, 0.1 kg picked and released, the
/// standard cycle at `motion.max_*`), mm. Measured 2026-12-25 (docs/MOTION.md): 0.0170,
/// 0.0114 and 0.0088 mm in the first three cycles (the first pick's transient fading), an
/// error floor at rest of 0.009-0.011 mm after them. 0.05 mm is 3x the worst measured: the
/// run is deterministic, so the bound is not for noise but for a regression of the tracking
/// at rest (a law that no longer absorbs the payload's step leaves 0.1 mm and more), while
/// staying far below a gripper's tolerance (0.1-0.5 mm).
const PLACE_ERROR_BOUND_MM: f64 = 0.05;

fn instance(tag: &str) -> String {
    format!("cyc_{}", unique_instance(tag))
}

fn finite(v: &Value, key: &str) -> f64 {
    let x = num(v, key);
    assert!(x.is_finite(), "{key} = {x} in {v}");
    x
}

#[test]
fn when_a_pick_place_run_ends_expect_one_figure_set_per_cycle_also_in_the_report() {
    let dir = TempDir::new("cyc-pp");
    let cfg = dir.path("pp.toml");
    std::fs::write(&cfg, format!("[motion.pick_place]\ncycles = {CYCLES}\n")).unwrap();
    let log = dir.path("pp.mcap");
    let sut = run(&[
        "run",
        "--scenario",
        "pick-place",
        "--clock",
        "lockstep",
        "--config",
        &cfg.display().to_string(),
        "--instance",
        &instance("pp"),
        "--record",
        &log.display().to_string(),
        "--json",
    ]);
    assert_eq!(sut.code, 0, "stderr: {}", sut.stderr);
    let j = sut.summary();
    assert_eq!(j["scenario"], "pick-place");
    let m = &j["motion"];
    assert_eq!(m["name"], "pick-place");
    let planned = finite(m, "planned_cycle_s");
    let cycles = m["cycles"].as_array().expect("motion.cycles");
    assert_eq!(cycles.len(), CYCLES, "{m}");
    for (i, c) in cycles.iter().enumerate() {
        assert_eq!(c["index"], i as u64, "{c}");
        let t = finite(c, "cycle_time_s");
        assert!(
            (t - planned).abs() <= PERIOD_S + 1e-9,
            "cycle {i}: {t} s, plan {planned} s"
        );
        let rmse = finite(c, "rmse_t_mm");
        let max = finite(c, "max_error_mm");
        let place = finite(c, "place_error_mm");
        let settle = finite(c, "settle_s");
        assert!(rmse > 0.0 && max >= rmse, "cycle {i}: {c}");
        assert!(place > 0.0 && place <= max, "cycle {i}: {c}");
        assert!(
            place < PLACE_ERROR_BOUND_MM,
            "cycle {i}: place error {place} mm >= {PLACE_ERROR_BOUND_MM} mm"
        );
        // Settled within the place dwell (0.1 s by default).
        assert!((0.0..=0.1 + PERIOD_S).contains(&settle), "cycle {i}: {c}");
    }
    let stats = &m["cycle_stats"];
    assert_eq!(stats["cycles"], CYCLES as u64);
    // The recorder's report computes the same figures from the log's states.
    let r = recorder_report(&log);
    assert_eq!(r["motion_cycles"], m["cycles"], "report vs summary");
}

#[test]
fn when_a_pick_place_run_prints_text_expect_the_cycle_lines() {
    let dir = TempDir::new("cyc-pp-text");
    let cfg = dir.path("pp.toml");
    std::fs::write(&cfg, "[motion.pick_place]\ncycles = 2\n").unwrap();
    let sut = run(&[
        "run",
        "--scenario",
        "pick-place",
        "--clock",
        "lockstep",
        "--config",
        &cfg.display().to_string(),
        "--instance",
        &instance("ppt"),
    ]);
    assert_eq!(sut.code, 0, "stderr: {}", sut.stderr);
    let out = &sut.stdout;
    assert!(out.contains("/ pick-place /"), "{out}");
    assert!(out.contains("cycles (median / worst of 2)"), "{out}");
    for line in ["cycle time", "place error", "settle"] {
        assert!(out.contains(line), "{line} missing: {out}");
    }
}

#[test]
fn when_a_path_file_runs_expect_the_summary_to_name_it() {
    let dir = TempDir::new("cyc-path");
    let path = dir.path("square.csv");
    std::fs::write(
        &path,
        "# a small square below home\nx_m,y_m,z_m,dwell_s\n0.0,0.0,-0.45,0.05\n\
         0.03,0.0,-0.45,0\n0.03,0.03,-0.45,0\n0.0,0.0,-0.45,0.05\n",
    )
    .unwrap();
    let path_s = path.display().to_string();
    let sut = run(&[
        "run",
        "--path",
        &path_s,
        "--clock",
        "lockstep",
        "--instance",
        &instance("path"),
        "--json",
    ]);
    assert_eq!(sut.code, 0, "stderr: {}", sut.stderr);
    let j = sut.summary();
    assert_eq!(j["scenario"], format!("path {path_s}"), "{j}");
    assert_eq!(j["motion"]["name"], "waypoints");
    assert_eq!(j["motion"]["scenario"], "nominal");
    assert_eq!(j["motion"]["path"], path_s.as_str());
    assert_eq!(j["motion"]["cycles"].as_array().map(Vec::len), Some(0));
    assert!(j["motion"]["cycle_stats"].is_null());
}
