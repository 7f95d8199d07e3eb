//! Helpers the end-to-end test files share: run the `ara3c` binary and read what it said.
// Each test binary uses a different subset.
#![allow(dead_code)]

pub mod python;
pub mod server;
pub mod train;

use std::path::Path;
use std::process::{Command, Output};

/// Runs `ara3c ARGS` and returns what it did.
pub fn ara3c(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(args)
        .output()
        .expect("run ara3c")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs `ara3c ARGS`, which must succeed; returns its standard output.
pub fn ok(args: &[&str]) -> String {
    let o = ara3c(args);
    assert!(
        o.status.success(),
        "ara3c {}: {}",
        args.join(" "),
        stderr(&o)
    );
    stdout(&o)
}

/// A failure: non-zero exit, an `error:` line naming `needle`, no panic or backtrace.
pub fn assert_clear_error(o: &Output, needle: &str) {
    let err = stderr(o);
    assert!(!o.status.success(), "should fail: {err}");
    assert!(
        err.contains("error") && err.contains(needle),
        "should name {needle}: {err}"
    );
    assert!(
        !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
        "panic: {err}"
    );
}

/// A CSV file's rows with the wall-time column (index 2) removed: what two runs of the same
/// seed must agree on byte for byte.
pub fn without_wall(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(2);
            f.join(",")
        })
        .collect()
}
