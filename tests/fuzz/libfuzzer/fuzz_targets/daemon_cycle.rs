//! cargo-fuzz target `daemon_cycle`: the body is `chiron_fuzz_targets::daemon_cycle` (shared with the corpus
//! replay test that runs in `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| chiron_fuzz_targets::daemon_cycle(data));
