//! `supervisor identify` (issue 29): a lockstep run of the stack on the simulated plant,
//! recorded and fitted from its log; the excitation (`--excite`, in process, not through the
//! stack's processes) recorded as a log of the recorder's layout and fitted from it; the
//! estimates against the plant's true values (from `[robot]` and `[plant]`: Theta within
//! 3 %, friction within 10 %), the JSON keys, the snippet that `supervisor compare --config`
//! takes as it is; bad input is exit 2 with no snippet.

use std::path::Path;
use std::process::Command;

use delta_core::config::StackConfig;
use delta_tests::{TempDir, bin, config_file, record_run, run, unique_instance};
use serde_json::Value;

/// `supervisor identify ARGS --json`: (exit code, JSON or null, stderr).
fn identify(args: &[&str]) -> (i32, Value, String) {
    let out = Command::new(bin("supervisor"))
        .arg("identify")
        .args(args)
        .arg("--json")
        .output()
        .expect("run supervisor identify");
    let json = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
    (
        out.status.code().unwrap_or(-1),
        json,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn vec3(j: &Value, key: &str) -> [f64; 3] {
    let a = j[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} missing: {j}"));
    assert_eq!(a.len(), 3, "{key}: {j}");
    std::array::from_fn(|i| a[i].as_f64().unwrap_or_else(|| panic!("{key}[{i}]: {j}")))
}

const KEYS: [&str; 9] = [
    "theta",
    "theta_std",
    "viscous_nms_per_rad",
    "viscous_nms_per_rad_std",
    "coulomb_nm",
    "coulomb_nm_std",
    "residual_rms_nm",
    "validation_rms_nm",
    "snippet",
];

/// The plant's true values: `[I_arm i_arm_scale, m_tp + payload, m_req m_req_scale]`,
/// viscous, Coulomb.
fn truth(cfg: &StackConfig) -> ([f64; 3], f64, f64) {
    let (r, p) = (&cfg.robot, &cfg.plant);
    (
        [
            r.i_arm_kgm2() * p.i_arm_scale,
            r.m_tp_kg() + p.payload_kg,
            r.m_req_kgm() * p.m_req_scale,
        ],
        p.viscous_friction_nms_per_rad,
        p.coulomb_friction_nm,
    )
}

/// Checks the keys and the estimates of `j` against `cfg`'s plant: Theta within 3 %, the
/// friction within 10 %.
fn assert_estimates(j: &Value, cfg: &StackConfig) {
    for k in KEYS {
        assert!(!j[k].is_null(), "{k} missing: {j}");
    }
    assert!(
        j["condition_number"].as_f64().expect("condition_number") < 100.0,
        "{j}"
    );
    let (theta, b, c) = truth(cfg);
    let est = vec3(j, "theta");
    for i in 0..3 {
        let e = est[i] / theta[i] - 1.0;
        assert!(e.abs() < 0.03, "theta[{i}] {} vs {}: {j}", est[i], theta[i]);
    }
    for (key, t) in [("viscous_nms_per_rad", b), ("coulomb_nm", c)] {
        for (i, v) in vec3(j, key).iter().enumerate() {
            assert!((v / t - 1.0).abs() < 0.10, "{key}[{i}] {v} vs {t}: {j}");
        }
    }
    for v in vec3(j, "residual_rms_nm")
        .into_iter()
        .chain(vec3(j, "validation_rms_nm"))
    {
        assert!(v.is_finite() && v >= 0.0, "{j}");
    }
}

#[test]
fn when_the_excitation_of_the_simulated_plant_is_fitted_expect_its_true_values_and_a_usable_snippet()
 {
    let dir = TempDir::new("ident-exc");
    let log = dir.path("exc.mcap");
    let log_s = log.to_str().unwrap();
    let (code, j, err) = identify(&["--excite", "--record", log_s]);
    assert_eq!(code, 0, "{j} {err}");
    let cfg = StackConfig::default();
    assert_estimates(&j, &cfg);
    let snippet = j["snippet"].as_str().expect("snippet path").to_owned();
    assert_eq!(Path::new(&snippet), dir.path("exc.model.toml"));
    let svg = std::fs::read_to_string(dir.path("exc.torque_fit.svg")).expect("the plot");
    assert!(svg.starts_with("<svg") && svg.contains("predicted tau_3"));

    // The same log fitted again: the same estimates.
    let (code, again, err) = identify(&["--from", log_s]);
    assert_eq!(code, 0, "{again} {err}");
    assert_eq!(again["theta"], j["theta"]);
    assert_eq!(again["coulomb_nm"], j["coulomb_nm"]);

    // The snippet as it is, as the configuration of the comparison.
    let loaded = StackConfig::from_file(Path::new(&snippet)).expect("the snippet loads");
    assert!(loaded.model.theta.is_some() && loaded.model.coulomb_nm.is_some());
    let inst = format!("id29_{}", unique_instance("cmp"));
    let res = run(&[
        "compare",
        "--config",
        &snippet,
        "--duration-s",
        "2",
        "--json",
        "--instance",
        &inst,
    ]);
    assert_eq!(res.code, 0, "{}", res.stderr);
    assert!(res.json.is_some(), "{}", res.stdout);
}

#[test]
fn when_the_mismatch_is_larger_than_the_default_expect_the_same_accuracy() {
    let dir = TempDir::new("ident-large");
    let text = "[plant]\ni_arm_scale = 1.3\nm_req_scale = 0.7\npayload_kg = 0.3\n";
    let cfg_file = config_file("ident-large", text);
    let log = dir.path("large.mcap");
    let (code, j, err) = identify(&[
        "--excite",
        "--config",
        &cfg_file.path_str(),
        "--record",
        log.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{j} {err}");
    let cfg = StackConfig::from_file(cfg_file.path()).unwrap();
    assert_estimates(&j, &cfg);
}

#[test]
fn when_a_lockstep_stack_run_is_fitted_expect_the_plants_true_values() {
    // The stack's own processes in lockstep (plant_sim with the default mismatch, noise and
    // encoder), the paper's ellipse with the run's phases, recorded: the fit takes the
    // sensor samples of the log.
    let dir = TempDir::new("ident-run");
    let log = dir.path("run.mcap");
    let inst = format!("id29_{}", unique_instance("run"));
    let res = record_run("lockstep", "10", &inst, &log, &[]);
    assert_eq!(res.code, 0, "{}", res.stderr);
    let (code, j, err) = identify(&["--from", log.to_str().unwrap()]);
    assert_eq!(code, 0, "{j} {err}");
    assert_estimates(&j, &StackConfig::default());
    assert!(dir.path("run.model.toml").is_file());

    // An excitation validated on the stack's run.
    let exc = dir.path("exc.mcap");
    let (code, v, err) = identify(&[
        "--excite",
        "--duration-s",
        "30",
        "--record",
        exc.to_str().unwrap(),
        "--validate",
        log.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{v} {err}");
    assert!(
        v["validation"].as_str().unwrap().contains("run.mcap"),
        "{v}"
    );
    let val = vec3(&v, "validation_rms_nm");
    assert!(val.iter().all(|x| x.is_finite() && *x < 0.01), "{v}");
}

#[test]
fn when_the_input_is_bad_expect_exit_2_and_no_snippet() {
    let dir = TempDir::new("ident-bad");
    let missing = dir.path("missing.mcap");
    let (code, _, err) = identify(&["--from", missing.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("no such file"), "{err}");

    let (code, _, err) = identify(&[]);
    assert_eq!(code, 2, "{err}");

    // Not a log.
    let junk = dir.path("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let (code, _, err) = identify(&["--from", junk.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(!dir.path("junk.model.toml").exists());

    // Too short: a 0.5 s task of the paper's protocol (no phases around it). (A 0.5 s task
    // with its phases, 1.9 s under the controller's torque, is enough on this plant.)
    let short = dir.path("short.mcap");
    let inst = format!("id29_{}", unique_instance("short"));
    let protocol = config_file("ident-short", "[run]\nphases = false\n");
    let res = record_run(
        "lockstep",
        "0.5",
        &inst,
        &short,
        &["--config", &protocol.path_str()],
    );
    assert_eq!(res.code, 0, "{}", res.stderr);
    let (code, _, err) = identify(&["--from", short.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("too short"), "{err}");
    assert!(!dir.path("short.model.toml").exists());
}
