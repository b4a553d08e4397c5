//! Fuzz target `config_toml`: the properties are in `delta_tests::fuzz::config_toml` (tests/src/fuzz.rs).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| delta_tests::fuzz::config_toml(data));
