//! The model-quality gate: the shipped model (models/evl-cpu.safetensors with the tracker
//! settings beside it) over two small simulated scenes generated here, through `egovox
//! benchmark --sim` (the whole graph in lockstep), must stay above floors set a little under
//! what it reaches. The seeds (11, 12) are outside the train and val splits and are not the
//! demo recording's (7).
//!
//! Retraining the shipped model or retuning its tracker settings moves these numbers: update the
//! floors in the same commit, with the new values and the reason. Values of the shipped model
//! (lockstep, stride 0.5 s, debug test build; the graph is deterministic in lockstep, so they
//! differ between machines only by floating-point kernel differences):
//! snippet mAP 0.350, sequence mAP 0.276, surface Acc 0.441 m, Prec@5cm 0.372 (means of the two
//! scenes; scene 11: 0.361 / 0.332 / 0.269 / 0.451, scene 12: 0.340 / 0.221 / 0.613 / 0.294).

mod common;

use std::path::Path;

use common::{egovox, ok_both, sim_scene};

/// Lowest acceptable values: about 15 % under the shipped model's (Acc: about 15 % over).
const MIN_SNIPPET_MAP: f64 = 0.30;
const MIN_SEQUENCE_MAP: f64 = 0.235;
const MAX_SURFACE_ACC_M: f64 = 0.51;
const MIN_SURFACE_PREC: f64 = 0.315;

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn shipped_model_stays_above_the_quality_floors() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = dir.path().join("gate");
    for seed in [11u64, 12] {
        sim_scene(seed, 6.0, &scenes.join(format!("scene_{seed}")));
    }
    let out = dir.path().join("out");
    let (md, _) = ok_both(
        egovox()
            .arg("benchmark")
            .arg("--sim")
            .arg(&scenes)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap(),
        "benchmark --sim",
    );
    let mut snippet = Vec::new();
    let mut sequence = Vec::new();
    let mut acc = Vec::new();
    let mut prec = Vec::new();
    for seed in [11u64, 12] {
        let r = json(&out.join(format!("sim/scene_{seed}/result.json")));
        snippet.push(r["snippet_map"].as_f64().expect("snippet mAP"));
        sequence.push(r["sequence_map"].as_f64().expect("sequence mAP"));
        acc.push(r["surface"]["acc"].as_f64().expect("surface acc"));
        prec.push(r["surface"]["prec"].as_f64().expect("surface prec"));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (s, q, a, p) = (mean(&snippet), mean(&sequence), mean(&acc), mean(&prec));
    let got = format!(
        "snippet mAP {s:.3}, sequence mAP {q:.3}, surface Acc {a:.3} m, Prec@5cm {p:.3}\n{md}"
    );
    eprintln!("{got}");
    assert!(
        s >= MIN_SNIPPET_MAP,
        "snippet mAP below {MIN_SNIPPET_MAP}: {got}"
    );
    assert!(
        q >= MIN_SEQUENCE_MAP,
        "sequence mAP below {MIN_SEQUENCE_MAP}: {got}"
    );
    assert!(
        a <= MAX_SURFACE_ACC_M,
        "surface Acc above {MAX_SURFACE_ACC_M} m: {got}"
    );
    assert!(
        p >= MIN_SURFACE_PREC,
        "surface Prec@5cm below {MIN_SURFACE_PREC}: {got}"
    );
}
