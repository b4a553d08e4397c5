//! Sets `cfg(delta_root)` when the tests are built by root (issue 27, "honest skips").
//!
//! The EtherCAT tests need root (veth pairs, network namespaces, raw sockets). Built by another
//! user they are `#[ignore]`d with the reason (`#[cfg_attr(not(delta_root), ignore = "...")]`),
//! so the test runner itself reports them as ignored, never as passed; run as root they run.
//! A test built by root but run by another user fails (`delta_tests::require_root`), it does
//! not pass. `.ci/run` (root) fails if the runner reports any of them ignored.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(delta_root)");
    println!("cargo::rerun-if-changed=build.rs");
    // A change of user (su, sudo) changes these: the script runs again for the new user.
    println!("cargo::rerun-if-env-changed=USER");
    println!("cargo::rerun-if-env-changed=HOME");
    // The user building is the user running `cargo test` (cargo runs build scripts as itself).
    let root = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .and_then(|l| l.split_whitespace().nth(2).map(|euid| euid == "0"))
        })
        .unwrap_or(false);
    if root {
        println!("cargo::rustc-cfg=delta_root");
    }
}
