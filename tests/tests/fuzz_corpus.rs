//! Every committed fuzz input through its target's properties, as a normal test (issue 23):
//! the seeds (`fuzz/corpus/<target>/`) and every crash a fuzz run found
//! (`fuzz/regressions/<target>/`: a crash becomes a regression test by copying its
//! `crash-*` file there). The properties are `delta_tests::fuzz`, the same calls the
//! cargo-fuzz targets make (`fuzz/fuzz_targets/`).

use std::path::{Path, PathBuf};

use delta_tests::fuzz;

/// The repository's `fuzz/` directory.
fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

/// The files of `fuzz/<kind>/<target>/`, sorted (none when the directory does not exist).
fn inputs(kind: &str, target: &str) -> Vec<PathBuf> {
    let dir = fuzz_dir().join(kind).join(target);
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Runs `check` on every seed and regression input of `target`; fails naming the input whose
/// property failed. Asserts that the target has seeds.
fn run_all(target: &str, check: fn(&[u8])) {
    let seeds = inputs("corpus", target);
    assert!(
        !seeds.is_empty(),
        "no seed corpus for {target} in {}",
        fuzz_dir().join("corpus").join(target).display()
    );
    let regressions = inputs("regressions", target);
    for path in seeds.iter().chain(&regressions) {
        let data = std::fs::read(path).expect("read a fuzz input");
        let name = path.display().to_string();
        let r = std::panic::catch_unwind(|| check(&data));
        assert!(r.is_ok(), "{target}: the input {name} fails its property");
    }
    println!(
        "FUZZ {target}: {} seeds, {} regressions: every property holds",
        seeds.len(),
        regressions.len()
    );
}

#[test]
fn when_the_config_corpus_is_parsed_expect_every_property_held() {
    run_all("config_toml", fuzz::config_toml);
}

#[test]
fn when_the_path_file_corpus_is_parsed_and_planned_expect_every_property_held() {
    run_all("motion_path", fuzz::motion_path);
}

#[test]
fn when_the_mcap_corpus_is_reported_expect_every_property_held() {
    run_all("mcap_report", fuzz::mcap_report);
}

#[test]
fn when_the_mcap_corpus_is_recovered_expect_every_property_held() {
    run_all("mcap_recover", fuzz::mcap_recover);
}

#[test]
fn when_the_mcap_corpus_is_replayed_expect_every_property_held() {
    run_all("mcap_replay", fuzz::mcap_replay);
}

#[test]
fn when_the_virtual_drives_process_the_frame_corpus_expect_every_property_held() {
    run_all("virtual_drive_frames", fuzz::virtual_drive_frames);
}

#[test]
fn when_the_master_receives_the_reply_corpus_expect_every_property_held() {
    run_all("ethercat_replies", fuzz::ethercat_replies);
}

/// Writes the EtherCAT seeds: the frames of a clean start-up of the master against three
/// virtual drives (`virtual_drive_frames`), and replies to it (`ethercat_replies`: the whole
/// start-up with no overlay, with one bit flipped, and single datagrams). Run by hand when
/// the start-up changes: `cargo test -p delta_tests --test fuzz_corpus -- --ignored`.
#[test]
#[ignore = "writes fuzz/corpus/{virtual_drive_frames,ethercat_replies}/"]
fn write_the_ethercat_seeds() {
    let frames = fuzz::init_frames();
    assert!(frames.len() > 10, "{} frames", frames.len());
    let dir = fuzz_dir().join("corpus");
    let write = |target: &str, name: &str, data: &[u8]| {
        let d = dir.join(target);
        std::fs::create_dir_all(&d).expect("mkdir");
        std::fs::write(d.join(name), data).expect("write a seed");
    };
    // The target takes at most 4096 frames per input: the start of the start-up (discovery,
    // addresses, the EEPROM) and its end (mailboxes, SDOs, states).
    let first = fuzz::encode_frames(frames.iter().take(2000).map(Vec::as_slice));
    write("virtual_drive_frames", "start-up-first.bin", &first);
    let last = frames.len().saturating_sub(2000);
    let end = fuzz::encode_frames(frames.iter().skip(last).map(Vec::as_slice));
    write("virtual_drive_frames", "start-up-last.bin", &end);
    write("ethercat_replies", "start-up-clean.bin", &[0x80]);
    // One bit flipped in the 40th reply, at byte 20 (its first datagram's header).
    let mut flip = vec![0x80];
    for _ in 0..39 {
        flip.extend_from_slice(&[0, 0, 0]);
    }
    flip.extend_from_slice(&[20, 0, 1, 0x10]);
    write("ethercat_replies", "start-up-one-bit.bin", &flip);
    write(
        "ethercat_replies",
        "datagrams.bin",
        &[
            0, 0x30, 1, 2, 0, 0xff, 0xff, 1, 0x10, 0, 0, 0, 2, 0x20, 1, 1, 0, 0x5a, 3, 0, 1, 0, 0,
        ],
    );
    println!("FUZZ seeds written: {} start-up frames", frames.len());
}
