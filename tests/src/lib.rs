//! Helpers for Territory's end-to-end tests: finding the built `territory` binary and running it
//! as a user would.

use std::path::PathBuf;
use std::process::{Command, Output};

/// The `territory` binary: `$TERRITORY_BIN`, else the one built beside this test executable
/// (`target/<profile>/territory`). `tests/run` builds it before running the tests.
pub fn territory_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("TERRITORY_BIN") {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("the test executable has a path");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>/deps/<test>");
    let bin = profile_dir.join(format!("territory{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} is missing: build it first (cargo build --release --locked, as tests/run does) or set TERRITORY_BIN",
        bin.display()
    );
    bin
}

/// Runs `territory ARGS...` and returns its output.
pub fn territory(args: &[&str]) -> Output {
    Command::new(territory_bin())
        .args(args)
        .output()
        .expect("the territory binary runs")
}

/// Runs `territory ARGS...`, asserts it succeeded, and returns its stdout.
pub fn territory_ok(args: &[&str]) -> String {
    let out = territory(args);
    assert!(
        out.status.success(),
        "territory {args:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}
