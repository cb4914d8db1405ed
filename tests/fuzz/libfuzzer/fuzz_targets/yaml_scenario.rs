//! cargo-fuzz target `yaml_scenario`: the body is `chiron_fuzz_targets::yaml_scenario` (shared with the corpus
//! replay test that runs in `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| chiron_fuzz_targets::yaml_scenario(data));
