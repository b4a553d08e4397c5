#!/usr/bin/env bash
# Runs every fuzz target for SECONDS (default 60) each, from the committed seeds; fails on the
# first crash, hang or memory blow-up, leaving the input in target/fuzz-artifacts/<target>/.
# A crash becomes a regression test by copying that file into fuzz/regressions/<target>/
# (tests/tests/fuzz_corpus.rs runs it with `cargo test`). See fuzz/README.md.
set -euo pipefail
cd "$(dirname "$0")"
seconds="${1:-60}"
targets=(config_toml motion_path mcap_report mcap_recover mcap_replay virtual_drive_frames ethercat_replies)
export RUSTC_BOOTSTRAP=1
# -s none: no sanitizer (the parsers are safe Rust; libFuzzer itself finds the panics, the
# timeouts and the memory limits); -a: debug assertions on (an overflow is a crash).
flags=(-s none -a -O)
cargo fuzz build "${flags[@]}"
for t in "${targets[@]}"; do
  work="../target/fuzz-corpus/$t"
  artifacts="../target/fuzz-artifacts/$t/"
  mkdir -p "$work" "$artifacts"
  echo "== fuzz $t for ${seconds} s"
  cargo fuzz run "${flags[@]}" "$t" "$work" "corpus/$t" -- \
    -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -max_len=1048576 \
    -artifact_prefix="$artifacts" -print_final_stats=1 2>&1 | tail -n 25
done
echo "fuzz: every target ran ${seconds} s with no crash, hang or memory blow-up"
