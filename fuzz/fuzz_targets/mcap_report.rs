//! Fuzz target `mcap_report`: the properties are in `delta_tests::fuzz::mcap_report` (tests/src/fuzz.rs).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| delta_tests::fuzz::mcap_report(data));
