//! Fuzz target `mcap_recover`: the properties are in `delta_tests::fuzz::mcap_recover` (tests/src/fuzz.rs).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| delta_tests::fuzz::mcap_recover(data));
