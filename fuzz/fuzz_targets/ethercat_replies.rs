//! Fuzz target `ethercat_replies`: the properties are in `delta_tests::fuzz::ethercat_replies` (tests/src/fuzz.rs).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| delta_tests::fuzz::ethercat_replies(data));
