//! cargo-fuzz target `cia402`: the body is `chiron_fuzz_targets::cia402` (shared with the corpus
//! replay test that runs in `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| chiron_fuzz_targets::cia402(data));
