//! Fuzz target `mcap_replay`: the properties are in `delta_tests::fuzz::mcap_replay` (tests/src/fuzz.rs).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| delta_tests::fuzz::mcap_replay(data));
