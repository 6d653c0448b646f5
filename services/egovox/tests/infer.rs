//! `egovox infer` as efm3d's infer.py: ATEK shards written by ATEK itself (testdata/atek) are
//! imported into the output folder and run through the demo graph in lockstep; the report uses
//! the shards' per-frame visibility; a second run reuses the import; unknown inputs are refused
//! with what was looked for.

mod common;

use std::path::{Path, PathBuf};

use common::{egovox, ok};

fn atek_sequence() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../testdata/atek/sim_seed1")
}

#[test]
fn infer_imports_atek_shards_and_runs_the_demo_graph() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let first = ok(
        egovox()
            .arg("infer")
            .arg(atek_sequence())
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap(),
        "infer",
    );
    assert!(first.contains("importing"), "{first}");
    assert!(out.join("input.mcap").is_file());
    assert!(!out.join("input.mcap.partial").exists());
    for f in [
        "scene_obbs.csv",
        "report.json",
        "report.md",
        "recording.mcap",
    ] {
        assert!(out.join(f).is_file(), "{f} missing:\n{first}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["detection"]["snippet_ground_truth"], "visible");
    assert!(
        report["runtime"]["evaluated_snippets"]
            .as_u64()
            .unwrap_or(0)
            > 0,
        "{report}"
    );
    assert!(report["detection"]["snippet"].is_object(), "{report}");

    // The import is kept and reused.
    let again = ok(
        egovox()
            .arg("infer")
            .arg(atek_sequence())
            .arg("--out")
            .arg(&out)
            .args(["--surface", "none"])
            .output()
            .unwrap(),
        "infer again",
    );
    assert!(
        again.contains("using the import of an earlier run"),
        "{again}"
    );

    // An input egovox does not know.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let bad = egovox().arg("infer").arg(&empty).output().unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("not a known layout"), "{err}");
}
