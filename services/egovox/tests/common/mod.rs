//! Helpers of the tests that run the `egovox` binary.

#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// The binary under test.
pub fn egovox() -> Command {
    Command::new(env!("CARGO_BIN_EXE_egovox"))
}

/// Stdout of a run that must succeed; the failure message shows both streams.
pub fn ok(out: Output, what: &str) -> String {
    ok_both(out, what).0
}

/// Stdout and stderr of a run that must succeed.
pub fn ok_both(out: Output, what: &str) -> (String, String) {
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{what} failed:\n{stdout}\n{stderr}");
    (stdout, stderr)
}

/// `egovox sim --seed SEED --seconds S --out DIR`: a simulated scene folder, which must succeed.
pub fn sim_scene(seed: u64, seconds: f64, out: &Path) {
    ok(
        egovox()
            .args([
                "sim",
                "--seed",
                &seed.to_string(),
                "--seconds",
                &seconds.to_string(),
            ])
            .arg("--out")
            .arg(out)
            .output()
            .unwrap(),
        "sim",
    );
}
