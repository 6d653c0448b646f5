//! The released `lite` model through `egovox demo`: a full-size checkpoint in efm3d's key layout
//! (written by `egovox model rule-weights` from the reference fixtures' weight rule) runs the
//! whole graph in lockstep on a one-snippet recording and writes the report; `egovox model
//! inspect` names the variant and refuses it against the release config.

mod common;

use std::path::{Path, PathBuf};

use common::{egovox, ok, sim_scene};

fn config(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../crates/evl/configs/{name}.json"))
}

#[test]
fn lite_checkpoint_runs_the_demo_graph_and_inspect_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    sim_scene(5, 1.0, &scene);
    let rec = dir.path().join("one-snippet.mcap");
    ok(
        egovox()
            .args(["import", "ase"])
            .arg(&scene)
            .arg("-o")
            .arg(&rec)
            .output()
            .unwrap(),
        "import",
    );
    let weights = dir.path().join("lite.safetensors");
    let made = ok(
        egovox()
            .args(["model", "rule-weights", "--model-config"])
            .arg(config("lite"))
            .arg("-o")
            .arg(&weights)
            .output()
            .unwrap(),
        "rule-weights",
    );
    assert!(made.contains("wrote 375 tensors of `lite`"), "{made}");

    let report = ok(
        egovox()
            .args(["model", "inspect"])
            .arg(&weights)
            .arg("--model-config")
            .arg(config("lite"))
            .output()
            .unwrap(),
        "inspect",
    );
    assert!(report.contains("variant:    lite"), "{report}");
    assert!(report.contains(": ok"), "{report}");
    let wrong = egovox()
        .args(["model", "inspect"])
        .arg(&weights)
        .arg("--model-config")
        .arg(config("release"))
        .output()
        .unwrap();
    assert!(!wrong.status.success());
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(
        err.contains(
            "`backbone3d.head.conv_final.weight`: expected [64, 256, 1, 1], found [32, 256, 1, 1]"
        ),
        "{err}"
    );

    let out = dir.path().join("out");
    let demo = ok(
        egovox()
            .args(["demo", "--recording"])
            .arg(&rec)
            .arg("--model-config")
            .arg(config("lite"))
            .arg("--weights")
            .arg(&weights)
            .args(["--pace", "lockstep", "--rate", "0", "--out"])
            .arg(&out)
            .output()
            .unwrap(),
        "demo",
    );
    assert!(
        demo.contains("model: `lite` (111.1 M parameters)"),
        "{demo}"
    );
    assert!(demo.contains("lifter: 10 frames"), "{demo}");
    assert!(demo.contains("detections per snippet: 128"), "{demo}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(json.is_object(), "report.json");
}
