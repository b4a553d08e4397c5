//! Fuzz target `virtual_drive_frames`: the properties are in `delta_tests::fuzz::virtual_drive_frames` (tests/src/fuzz.rs).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| delta_tests::fuzz::virtual_drive_frames(data));
