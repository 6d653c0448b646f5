//! `egovox benchmark` on a miniature of efm3d's ASE eval layout: two sequences of ATEK shards
//! (written by ATEK itself, testdata/atek) with their meshes, and one broken sequence. Two
//! shards of the run merge into the same tables; the tables agree with `egovox eval obbs` on
//! the same outputs; a finished sequence is not run again; the broken one is listed with why.

mod common;

use std::path::{Path, PathBuf};

use common::{egovox, ok_both, sim_scene};

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
    }
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// `egovox eval obbs --json` of a sequence's tracked scene against its GT scene.
fn eval_scene(seq: &Path) -> serde_json::Value {
    let (eval, _) = ok_both(
        egovox()
            .args(["eval", "obbs", "--json", "--pred"])
            .arg(seq.join("scene_obbs.csv"))
            .arg("--gt")
            .arg(seq.join("gt_scene_obbs.csv"))
            .output()
            .unwrap(),
        "eval obbs",
    );
    serde_json::from_str(eval.trim()).unwrap()
}

#[test]
fn benchmark_shards_merge_resume_and_match_eval() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let shards = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../testdata/atek/sim_seed1");
    let ase = root.join("data/ase_eval");
    for name in ["seq_a", "seq_b"] {
        copy_dir(&shards, &ase.join(name));
    }
    std::fs::create_dir_all(ase.join("seq_broken")).unwrap();
    std::fs::write(ase.join("seq_broken/shards-0000.tar"), b"not a tar").unwrap();
    // The shards' source scene gives the GT mesh, named as efm3d's ase_mesh folder names it.
    let scene = root.join("scene_1");
    sim_scene(1, 3.0, &scene);
    let meshes = root.join("data/ase_mesh");
    std::fs::create_dir_all(&meshes).unwrap();
    for name in ["seq_a", "seq_b"] {
        std::fs::copy(
            scene.join("gt_mesh.ply"),
            meshes.join(format!("scene_ply_{name}.ply")),
        )
        .unwrap();
    }

    let run = |shard: &str, out: &PathBuf| {
        ok_both(
            egovox()
                .arg("benchmark")
                .arg("--ase")
                .arg(&ase)
                .args(["--shard", shard, "--num-snips", "4", "--out"])
                .arg(out)
                .output()
                .unwrap(),
            "benchmark",
        )
    };
    let (o0, o1) = (root.join("out0"), root.join("out1"));
    let (_, log0) = run("0/2", &o0);
    let (_, log1) = run("1/2", &o1);
    // Sequences in name order: seq_a, seq_b, seq_broken; shard 0 has a and broken, 1 has b.
    assert!(
        log0.contains("ase/seq_a:") && log0.contains("ase/seq_broken: skipped"),
        "{log0}"
    );
    assert!(
        log1.contains("ase/seq_b:") && !log1.contains("seq_a"),
        "{log1}"
    );
    let (_, again) = run("0/2", &o0);
    assert!(
        again.contains("ase/seq_a: done earlier, skipped"),
        "{again}"
    );

    let merged = root.join("merged");
    let (md, _) = ok_both(
        egovox()
            .args(["benchmark", "merge"])
            .arg(&o0)
            .arg(&o1)
            .arg("--out")
            .arg(&merged)
            .output()
            .unwrap(),
        "merge",
    );
    let file = std::fs::read_to_string(merged.join("BENCHMARK.md")).unwrap();
    assert_eq!(md.trim_end(), file.trim_end(), "printed and written tables");
    assert!(md.contains("| EVL (paper) | 0.40 | 0.75 |"), "{md}");
    assert!(md.contains("| ase | seq_broken |"), "{md}");

    // Each sequence's numbers against `egovox eval obbs` on its own output files, and the
    // egovox row against the per-sequence results.
    let mut snippet_maps = Vec::new();
    for (out, name) in [(&o0, "seq_a"), (&o1, "seq_b")] {
        let seq = out.join("ase").join(name);
        let r = json(&seq.join("result.json"));
        assert!(
            r["snippets"].as_u64().unwrap() >= 1 && r["snippets"].as_u64().unwrap() <= 4,
            "{r}"
        );
        let e = eval_scene(&seq);
        let (a, b) = (r["sequence_map"].as_f64(), e["map"].as_f64());
        assert!(
            a.zip(b).is_some_and(|(a, b)| (a - b).abs() < 1e-9),
            "{name}: result {a:?} vs eval obbs {b:?}"
        );
        let report = json(&seq.join("report.json"));
        assert_eq!(report["detection"]["snippet_ground_truth"], "visible");
        assert!(seq.join("input.mcap").is_file());
        snippet_maps.push(r["snippet_map"].as_f64().unwrap());
        let row = format!(
            "| {name} | {} | {:.3} |",
            r["snippets"],
            snippet_maps.last().unwrap()
        );
        assert!(md.contains(&row), "{row} not in\n{md}");
    }
    let mean = snippet_maps.iter().sum::<f64>() / 2.0;
    assert!(md.contains(&format!("| egovox | {mean:.3} |")), "{md}");
}

/// ADT's layout (`data/adt/<seq>/`, `data/adt_mesh/<seq>/gt_mesh.ply`) with the real ADT clip:
/// the sequence runs, its mesh goes into the import as `gt/mesh`, and the ADT table is written.
/// The clip's VRS is read through projectaria-tools (`EGOVOX_SKIP_PYTHON=1` skips this test).
#[test]
fn benchmark_reads_the_adt_layout() {
    if std::env::var("EGOVOX_SKIP_PYTHON").as_deref() == Ok("1") {
        eprintln!("EGOVOX_SKIP_PYTHON=1: skipped");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let clip = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../testdata/aria/adt_test_sequence");
    let adt = dir.path().join("data/adt");
    copy_dir(&clip, &adt.join("clip"));
    let mesh_dir = dir.path().join("data/adt_mesh/clip");
    std::fs::create_dir_all(&mesh_dir).unwrap();
    std::fs::write(
        mesh_dir.join("gt_mesh.ply"),
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let (md, log) = ok_both(
        egovox()
            .arg("benchmark")
            .arg("--adt")
            .arg(&adt)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap(),
        "benchmark --adt",
    );
    assert!(log.contains("adt/clip:"), "{log}");
    assert!(
        md.contains("## ADT (surface)") && md.contains("| EVL (paper) | 0.182 |"),
        "{md}"
    );
    assert!(out.join("adt/clip/result.json").is_file());
    let (inspect, _) = ok_both(
        egovox()
            .arg("inspect")
            .arg(out.join("adt/clip/input.mcap"))
            .output()
            .unwrap(),
        "inspect",
    );
    assert!(
        inspect.contains("gt/mesh") && inspect.contains("gt/visible"),
        "{inspect}"
    );
}

/// Copies a folder tree.
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dst = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
}

/// AEO's layout (`data/aeo/<seq>/main.vrs` + MPS + GT, `aeo_sequences.txt`) with the AEO-like
/// sequence written from the real ADT clip (testdata/aria/aeo_like) and one listed sequence that
/// is not there: the first runs, its GT scene is exported for the sequence-level mAP, which
/// agrees with `egovox eval obbs`; the second is reported as skipped. The clip holds 3 frames per
/// camera, fewer than one snippet needs, so the model makes no detections here and the mAP is 0:
/// this checks the layout, the GT and the tables, not detection quality. The VRS is read
/// through projectaria-tools (`EGOVOX_SKIP_PYTHON=1` skips this test).
#[test]
fn benchmark_reads_the_aeo_layout() {
    if std::env::var("EGOVOX_SKIP_PYTHON").as_deref() == Ok("1") {
        eprintln!("EGOVOX_SKIP_PYTHON=1: skipped");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../testdata/aria");
    let aeo = dir.path().join("data/aeo");
    let seq = aeo.join("aeo_seq_clip");
    copy_tree(&data.join("aeo_like"), &seq);
    std::fs::remove_file(seq.join("make_aeo_like.py")).unwrap();
    std::fs::copy(
        data.join("adt_test_sequence/video.vrs"),
        seq.join("main.vrs"),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("data/aeo_sequences.txt"),
        "aeo_seq_clip\naeo_seq_missing\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let (md, log) = ok_both(
        egovox()
            .arg("benchmark")
            .arg("--aeo")
            .arg(&aeo)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap(),
        "benchmark --aeo",
    );
    assert!(log.contains("aeo/aeo_seq_clip:"), "{log}");
    assert!(
        log.contains("aeo/aeo_seq_missing: skipped: in the sequence list but not in"),
        "{log}"
    );
    assert!(
        md.contains("## AEO (3D detection)") && md.contains("| EVL (paper) | 0.22 | 25 |"),
        "{md}"
    );
    assert!(md.contains("| aeo | aeo_seq_missing |"), "{md}");
    let s = out.join("aeo/aeo_seq_clip");
    // The GT scene: the 54 objects AEO's mapping keeps, once each.
    let gt = std::fs::read_to_string(s.join("gt_scene_obbs.csv")).unwrap();
    assert_eq!(gt.lines().count(), 1 + 54, "{gt}");
    let r = json(&s.join("result.json"));
    let e = eval_scene(&s);
    assert_eq!(r["snippets"], 0, "{r}");
    let num_gt: u64 = e["per_class"]
        .as_object()
        .unwrap()
        .values()
        .map(|c| c["num_gt"].as_u64().unwrap())
        .sum();
    assert_eq!(num_gt, 54, "{e}");
    assert_eq!(r["sequence_map"].as_f64(), e["map"].as_f64(), "{r} vs {e}");
    let joint = e["map"].as_f64().map(|m| format!("{m:.3}"));
    let row = format!("| egovox | {} | 1 |", joint.as_deref().unwrap_or("-"));
    assert!(md.contains(&row), "{row} not in\n{md}");
}

/// `--sim`: simulated scene folders through the same per-sequence pipeline, each with its own
/// mesh and visibility; the sequence-level mAP agrees with `egovox eval obbs` on the outputs.
#[test]
fn benchmark_runs_simulated_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = dir.path().join("val");
    sim_scene(500000, 2.5, &scenes.join("scene_500000"));
    let out = dir.path().join("out");
    let (md, log) = ok_both(
        egovox()
            .arg("benchmark")
            .arg("--sim")
            .arg(&scenes)
            .args(["--num-snips", "2", "--out"])
            .arg(&out)
            .output()
            .unwrap(),
        "benchmark --sim",
    );
    assert!(log.contains("sim/scene_500000:"), "{log}");
    assert!(md.contains("## Simulated scenes"), "{md}");
    let seq = out.join("sim/scene_500000");
    let r = json(&seq.join("result.json"));
    assert!(r["snippets"].as_u64().unwrap() >= 1, "{r}");
    let report = json(&seq.join("report.json"));
    assert_eq!(report["detection"]["snippet_ground_truth"], "visible");
    let e = eval_scene(&seq);
    let (a, b) = (r["sequence_map"].as_f64(), e["map"].as_f64());
    assert!(
        a.zip(b).is_some_and(|(a, b)| (a - b).abs() < 1e-9),
        "result {a:?} vs eval obbs {b:?}"
    );
}
