//! cargo-fuzz target `can_frame`: the body is `chiron_fuzz_targets::can_frame` (shared with the corpus
//! replay test that runs in `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| chiron_fuzz_targets::can_frame(data));
