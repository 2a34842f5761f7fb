//! Arbitrary well-formed policies through every evaluation path, in f32 and f64.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| dsp_tests::oracles::differential(data));
