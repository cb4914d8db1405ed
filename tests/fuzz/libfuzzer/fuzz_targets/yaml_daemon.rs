//! cargo-fuzz target `yaml_daemon`: the body is `chiron_fuzz_targets::yaml_daemon` (shared with the corpus
//! replay test that runs in `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| chiron_fuzz_targets::yaml_daemon(data));
