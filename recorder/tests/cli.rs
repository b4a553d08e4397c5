//! The `recorder` binary: exit codes and messages of `report` and `recover`.

mod common;

use std::process::Command;

use common::*;

fn recorder() -> Command {
    Command::new(env!("CARGO_BIN_EXE_recorder"))
}

#[test]
fn when_report_json_on_good_log_expect_one_object_and_exit_0() {
    let dir = Scratch::new("cli-json");
    let path = dir.path("run.mcap");
    let (rmse_t_mm, _) = write_synthetic(&path, &Synthetic::default());
    let out = recorder()
        .args(["report", "--json"])
        .arg(&path)
        .arg("--plots")
        .arg(dir.path("plots"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((v["rmse_t_mm"].as_f64().unwrap() - rmse_t_mm).abs() < 1e-9);
    assert_eq!(v["topics"]["/delta/torque"]["gaps"], 0);
    assert!(dir.path("plots/cartesian_errors.svg").exists());
}

#[test]
fn when_report_on_bad_files_expect_clear_error_and_nonzero_exit() {
    let dir = Scratch::new("cli-bad");
    let good = dir.path("run.mcap");
    write_synthetic(&good, &Synthetic::default());
    let bytes = std::fs::read(&good).unwrap();
    let cases = [
        ("empty.mcap", Vec::new(), "is empty"),
        (
            "text.mcap",
            b"not an mcap file, just text".to_vec(),
            "not an MCAP file",
        ),
        ("cut.mcap", bytes[..bytes.len() / 2].to_vec(), "truncated"),
    ];
    for (name, content, want) in cases {
        let p = dir.path(name);
        std::fs::write(&p, content).unwrap();
        let out = recorder().arg("report").arg(&p).output().unwrap();
        assert!(!out.status.success(), "{name}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{name}: {err}");
    }
    let missing = recorder()
        .arg("report")
        .arg(dir.path("missing.mcap"))
        .output()
        .unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("cannot read"));
}

#[test]
fn when_recover_on_cut_file_expect_counts_printed_and_report_to_work() {
    let dir = Scratch::new("cli-recover");
    let good = dir.path("run.mcap");
    write_synthetic(
        &good,
        &Synthetic {
            cycles: 3000,
            flush_every: 250,
            ..Synthetic::default()
        },
    );
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.path("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 7 / 10]).unwrap();
    let fixed = dir.path("fixed.mcap");
    let out = recorder()
        .arg("recover")
        .arg(&cut)
        .arg(&fixed)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("recovered") && text.contains(" s "), "{text}");
    let rep = recorder().arg("report").arg(&fixed).output().unwrap();
    assert!(
        rep.status.success(),
        "{}",
        String::from_utf8_lossy(&rep.stderr)
    );
}

#[test]
fn when_recover_on_empty_file_expect_nonzero_exit() {
    let dir = Scratch::new("cli-recover-empty");
    let p = dir.path("empty.mcap");
    std::fs::write(&p, b"").unwrap();
    let out = recorder()
        .arg("recover")
        .arg(&p)
        .arg(dir.path("out.mcap"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("is empty"));
}
