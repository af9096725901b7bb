//! Smoke tests of the `sdc` binary itself (they also make `cargo test` build it for the
//! end-to-end tests in `tests/`).

use std::process::Command;

#[test]
fn help_lists_eval() {
    let out = Command::new(env!("CARGO_BIN_EXE_sdc"))
        .arg("--help")
        .output()
        .expect("sdc runs");
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("eval"));
}

#[test]
fn unknown_flag_is_a_usage_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_sdc"))
        .args(["eval", "--no-such-flag"])
        .output()
        .expect("sdc runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(out.stdout.is_empty());
}
