//! cargo-fuzz target `yaml_can_mapping`: the body is `chiron_fuzz_targets::yaml_can_mapping` (shared with the corpus
//! replay test that runs in `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| chiron_fuzz_targets::yaml_can_mapping(data));
