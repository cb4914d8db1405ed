//! Bad input on the command line gives a clear error (no processes are started).

use std::process::Command;

fn exe() -> Command {
    Command::new(env!("CARGO_BIN_EXE_chiron-experiment"))
}

#[test]
fn unknown_experiment_is_named_with_the_known_ones() {
    let out = exe()
        .args(["no-such-experiment", "--out"])
        .arg(std::env::temp_dir().join("chiron-exp-unknown"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown experiment 'no-such-experiment'"),
        "{err}"
    );
    assert!(
        err.contains("rough-terrain") && err.contains("attitude-slopes"),
        "{err}"
    );
}

#[test]
fn missing_name_says_what_to_give() {
    let out = exe().output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no experiment named"));
}

#[test]
fn unwritable_output_folder_is_an_error_naming_it() {
    // A folder below a regular file can never be created (even as root).
    let file = std::env::temp_dir().join(format!("chiron-exp-file-{}", std::process::id()));
    std::fs::write(&file, b"x").unwrap();
    let out_dir = file.join("report");
    let out = exe()
        .args(["rough-terrain", "--short", "--out"])
        .arg(&out_dir)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&file);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("output folder") && err.contains(&out_dir.display().to_string()),
        "{err}"
    );
}

#[test]
fn list_shows_every_experiment() {
    let out = exe().arg("--list").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for n in chiron_experiment::experiment::names() {
        assert!(
            text.lines().any(|l| l.starts_with(n)),
            "{n} not listed:\n{text}"
        );
    }
}
