//! Arbitrary bytes into the bytecode decoder.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| dsp_tests::oracles::decode(data));
