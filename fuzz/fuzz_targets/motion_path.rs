//! Fuzz target `motion_path`: the properties are in `delta_tests::fuzz::motion_path` (tests/src/fuzz.rs).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| delta_tests::fuzz::motion_path(data));
