//! Arbitrary text into the policy.json and infix parsers.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| dsp_tests::oracles::policy_json(data));
