//! Shared by the integration tests: box builders and the Python reference runner.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use egovox_geom::Obb;
use egovox_metrics::{Detection, GroundTruth};
use nalgebra::Vector3;

/// A yaw-only box.
pub fn obb(center: [f64; 3], size: [f64; 3], yaw: f64) -> Obb {
    Obb::from_center_size_yaw(Vector3::from(center), Vector3::from(size), yaw)
}

/// A unit cube at (x, 0, 0) as GT.
pub fn gt_cube(x: f64, class_id: u32) -> GroundTruth {
    GroundTruth {
        obb: obb([x, 0.0, 0.0], [1.0; 3], 0.0),
        class_id,
    }
}

/// A unit cube at (x, 0, 0) as a detection.
pub fn det_cube(x: f64, class_id: u32, score: f64) -> Detection {
    Detection {
        obb: obb([x, 0.0, 0.0], [1.0; 3], 0.0),
        class_id,
        score,
    }
}

/// A reference script of this crate.
pub fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(name)
}

/// Whether the Python reference can run. Missing Python or modules fail the test with the pip
/// command to run, unless EGOVOX_SKIP_PYTHON=1 (then the test is skipped with a note).
pub fn python_ready(modules: &[&str], pip_packages: &str) -> bool {
    if std::env::var("EGOVOX_SKIP_PYTHON").is_ok_and(|v| v == "1") {
        eprintln!("EGOVOX_SKIP_PYTHON=1: skipping the Python cross-check");
        return false;
    }
    let probe = Command::new("python3")
        .arg("-c")
        .arg(format!("import {}", modules.join(", ")))
        .output();
    match probe {
        Ok(o) if o.status.success() => true,
        Ok(o) => panic!(
            "the Python reference needs {}: run `python3 -m pip install {pip_packages}` \
             (or set EGOVOX_SKIP_PYTHON=1): {}",
            modules.join(", "),
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => panic!(
            "python3 not found ({e}); install Python 3 and run `python3 -m pip install \
             {pip_packages}` (or set EGOVOX_SKIP_PYTHON=1)"
        ),
    }
}

/// Runs `script` on a case file and parses its JSON output.
pub fn run_python(script: &Path, case: &Path) -> serde_json::Value {
    let out = Command::new("python3")
        .arg(script)
        .arg(case)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the reference prints JSON")
}
