//! Replays the fuzz corpus on stable Rust: every file of `tests/fuzz/corpus/<target>/` through
//! the same function its cargo-fuzz binary calls (`chiron_fuzz_targets::TARGETS`). A file that
//! panics is a finding that came back (each fixed finding keeps its input in the corpus).
//! Every target must have a non-empty corpus: a missing folder fails, it is not skipped.

use chiron_fuzz_targets::TARGETS;
use std::path::{Path, PathBuf};

fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("corpus")
        .join(target)
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("corpus folder {}: {e}", dir.display()))
        .map(|e| e.expect("corpus entry").path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

#[test]
fn every_corpus_file_of_every_target_replays_without_a_finding() {
    let mut total = 0;
    for t in TARGETS {
        let dir = corpus_dir(t.name);
        let files = files(&dir);
        assert!(!files.is_empty(), "no corpus for target {}", t.name);
        for f in &files {
            let data = std::fs::read(f).expect("read corpus file");
            let outcome = std::panic::catch_unwind(|| (t.run)(&data));
            assert!(
                outcome.is_ok(),
                "target {}: corpus file {} is a finding",
                t.name,
                f.display()
            );
        }
        eprintln!("{}: {} corpus files replayed", t.name, files.len());
        total += files.len();
    }
    eprintln!(
        "{total} corpus files replayed over {} targets",
        TARGETS.len()
    );
}

#[test]
fn every_fuzz_binary_calls_a_listed_target() {
    // the cargo-fuzz binaries (tests/fuzz/libfuzzer) and the list of targets name the same set
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("libfuzzer")
        .join("fuzz_targets");
    let mut bins: Vec<String> = files(&dir)
        .iter()
        .filter_map(|p| Some(p.file_stem()?.to_str()?.to_string()))
        .collect();
    bins.sort();
    let mut names: Vec<String> = TARGETS.iter().map(|t| t.name.to_string()).collect();
    names.sort();
    assert_eq!(bins, names);
    for t in TARGETS {
        let src = std::fs::read_to_string(dir.join(format!("{}.rs", t.name))).unwrap();
        assert!(
            src.contains(&format!("chiron_fuzz_targets::{}(", t.name)),
            "fuzz_targets/{}.rs does not call chiron_fuzz_targets::{}",
            t.name,
            t.name
        );
    }
}
