//! Helpers shared by the cross-check tests: where the data is, and how to run the Python
//! reference scripts (with the skip / require logic).

#![allow(dead_code)]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers: a panic is the failure report

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// `../shared/datasets` if present (full data), else the short copies in `tests/data`.
/// `VIWO_EVAL_FIXTURES_ONLY=1` forces the short copies (to test the fallback).
pub fn data_root() -> (PathBuf, bool) {
    let forced = std::env::var("VIWO_EVAL_FIXTURES_ONLY").is_ok_and(|v| v == "1");
    let shared = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/datasets"
    ));
    if shared.join("evo_test").is_dir() && !forced {
        (shared.to_path_buf(), true)
    } else {
        eprintln!(
            "note: {} not found or VIWO_EVAL_FIXTURES_ONLY=1: using the short fixtures in tests/data",
            shared.display()
        );
        (
            Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data")).to_path_buf(),
            false,
        )
    }
}

/// A script in the repository's `scripts/`.
pub fn script(name: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts")).join(name)
}

fn python() -> String {
    std::env::var("VIWO_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// Whether `VIWO_REQUIRE_CROSSCHECK=1`.
pub fn required() -> bool {
    std::env::var("VIWO_REQUIRE_CROSSCHECK").is_ok_and(|v| v == "1")
}

/// Runs `python3 script args` with `stdin`, returns stdout; `None` (after printing a skip
/// message) if the Python package is missing and the cross-check is not required.
pub fn run_python(script_name: &str, args: &[&str], stdin: &str, package: &str) -> Option<String> {
    let spawned = Command::new(python())
        .arg(script(script_name))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match spawned {
        Ok(c) => c,
        Err(e) => return missing(package, &format!("cannot start {}: {e}", python())),
    };
    if let Some(mut s) = child.stdin.take() {
        // A script that exits before reading (a missing package: exit code 3) closes the
        // pipe; its exit status below says what happened.
        if let Err(e) = s.write_all(stdin.as_bytes())
            && e.kind() != std::io::ErrorKind::BrokenPipe
        {
            panic!("writing to {script_name}: {e}");
        }
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    match out.status.code() {
        Some(0) => Some(String::from_utf8(out.stdout).unwrap()),
        Some(3) => missing(package, stderr.trim()),
        _ => panic!("{script_name} failed ({}):\n{stderr}", out.status),
    }
}

fn missing(package: &str, why: &str) -> Option<String> {
    if required() {
        panic!(
            "VIWO_REQUIRE_CROSSCHECK=1 but the reference is unavailable ({why}): pip install {package}"
        );
    }
    eprintln!(
        "SKIPPED: cross-check against {package} not run ({why}); `pip install {package}` to run it, \
         VIWO_REQUIRE_CROSSCHECK=1 to make this a failure"
    );
    None
}
