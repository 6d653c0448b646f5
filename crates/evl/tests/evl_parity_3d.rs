//! Parity of the EVL 3D part (neck, heads, NMS, box decoding) with the reference fixtures.
//!
//! Every `*3d_outputs.safetensors` set in the vectors folder is run: the rule-generated input
//! volume (`weights_rule.md` §5, key `fixture.<set>.input`) goes through `Evl3d` with
//! rule-generated weights, and every stored tensor is compared. Tolerances (fixture README):
//! chained float tensors within 1e-4 x abs-max, the NMS maxima and the top-k selection exactly
//! (up to near-ties listed in the fixture diagnostics), boxes within 1e-4 x abs-max per field.

mod common;

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use common::fixtures::{self, Fixture};
use egovox_evl::net3d::{Evl3d, Evl3dOutput, Net3dConfig, OBB_ROW_LEN};
use egovox_evl::weights::{Manifest, WeightStore, fnv1a64, rule_u_s};

/// Relative tolerance (x abs-max of the reference) for chained float tensors.
const REL_TOL: f64 = 1e-4;

/// `(set name, path)` of every `*3d_outputs.safetensors` fixture, sorted.
fn sets_3d(dir: &Path) -> Vec<(String, PathBuf)> {
    let rd = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{e}: {}", dir.display()));
    let mut sets: Vec<(String, PathBuf)> = rd
        .filter_map(|e| {
            let e = e.ok()?;
            let file = e.file_name().to_str()?.to_string();
            let name = file.strip_suffix("_outputs.safetensors")?;
            name.ends_with("3d").then(|| (name.to_string(), e.path()))
        })
        .collect();
    sets.sort();
    sets
}

/// The input rule of `weights_rule.md` §5: `s`, then two binary mask channels from `u`.
fn rule_volume(key: &str, dims: [usize; 4]) -> Tensor {
    let [c, d, h, w] = dims;
    let hash = fnv1a64(key);
    let plane = d * h * w;
    let v: Vec<f32> = (0..c * plane)
        .map(|i| {
            let (u, s) = rule_u_s(hash, i as u64);
            match i / plane {
                ch if ch + 2 < c => s,
                ch if ch + 2 == c => f32::from(u < 0.05),
                _ => f32::from(u < 0.25),
            }
        })
        .collect();
    Tensor::from_vec(v, (1, c, d, h, w), &Device::Cpu).expect("volume")
}

struct Run {
    name: String,
    fx: Fixture,
    out: Evl3dOutput,
    cfg: Net3dConfig,
}

fn run_set(name: &str, path: &Path) -> Run {
    let dev = Device::Cpu;
    let fx = Fixture::load(path, &dev).unwrap_or_else(|e| panic!("{e}"));
    let shape = fx
        .meta("input/volume")
        .unwrap_or_else(|e| panic!("{e}"))
        .shape
        .clone();
    let [c, d, h, w]: [usize; 4] = shape.as_slice().try_into().expect("C,D,H,W input");
    assert!(
        d == h && h == w,
        "{name}: cubic grid expected, got {shape:?}"
    );
    let cfg = Net3dConfig::evl(c - 2, d);

    let input = rule_volume(&format!("fixture.{name}.input"), [c, d, h, w]);
    let cmp = fx
        .compare("input/volume", &input)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        cmp.mismatches, 0,
        "{name}: rule-generated input differs: {cmp}"
    );

    // lite3d -> manifest_lite.json: the shapes our modules request are checked against it
    let model = name.trim_end_matches("3d");
    let manifest = Manifest::load(fixtures::vectors_dir().join(format!("manifest_{model}.json")))
        .unwrap_or_else(|e| panic!("{e}"));
    let store = WeightStore::from_rule(&manifest, &dev);
    let net =
        Evl3d::load(store.var_builder(DType::F32), cfg.clone()).unwrap_or_else(|e| panic!("{e}"));

    let t0 = Instant::now();
    let out = net.forward(&input).unwrap_or_else(|e| panic!("{e}"));
    eprintln!("{name}: forward {:.1} s", t0.elapsed().as_secs_f64());
    Run {
        name: name.to_string(),
        fx,
        out,
        cfg,
    }
}

fn check_close(run: &Run, key: &str, t: &Tensor) -> f64 {
    let c = run.fx.compare(key, t).unwrap_or_else(|e| panic!("{e}"));
    eprintln!("{}: {c}", run.name);
    assert!(
        c.rel() <= REL_TOL,
        "{}: {c} exceeds {REL_TOL:e} x abs-max",
        run.name
    );
    c.rel()
}

fn check_tensors(run: &Run) {
    let o = &run.out;
    let n = &o.neck;
    for (key, t) in [
        ("neck/block1", &n.block1),
        ("neck/block2", &n.block2),
        ("neck/block3", &n.block3),
        ("neck/block4", &n.block4),
        ("neck/fpn3", &n.fpn3),
        ("neck/fpn2", &n.fpn2),
        ("neck/fpn1", &n.fpn1),
        ("neck/out", &n.fpn1),
        ("head/occ_head_logits", &o.heads.occ_logits),
        ("head/cent_head_logits", &o.heads.cent_logits),
        ("head/bbox_head_logits", &o.heads.bbox_logits),
        ("head/clas_head_logits", &o.heads.clas_logits),
        ("head/occ_pr", &o.heads.occ_pr),
        ("head/cent_pr", &o.heads.cent_pr),
        ("head/bbox_pr", &o.heads.bbox_pr),
        ("head/clas_pr", &o.heads.clas_pr),
        ("post/cent_pr_nms", &o.cent_pr_nms),
    ] {
        check_close(run, key, t);
    }
}

/// Near-ties: maxima whose window has a second value within 1e-5 may flip under float noise.
fn allowed_nms_flips(fx: &Fixture) -> usize {
    fx.diagnostics
        .as_ref()
        .and_then(|d| d.get("nms_maxima_with_gap_below_1e_5"))
        .and_then(|v| v.as_u64())
        .unwrap_or(0) as usize
}

fn check_nms(run: &Run) {
    let ref_idx: Vec<usize> = run
        .fx
        .i64_vec("post/cent_pr_nms_nonzero_idx")
        .into_iter()
        .map(|i| usize::try_from(i).expect("index"))
        .collect();
    let ref_val = run.fx.f32_vec("post/cent_pr_nms_nonzero_val");
    let ours: Vec<f32> = run
        .out
        .cent_pr_nms
        .flatten_all()
        .and_then(|t| t.to_vec1())
        .expect("nms");
    let our_idx: Vec<usize> = (0..ours.len()).filter(|&i| ours[i] != 0.0).collect();
    let ref_set: std::collections::BTreeSet<usize> = ref_idx.iter().copied().collect();
    let our_set: std::collections::BTreeSet<usize> = our_idx.iter().copied().collect();
    let missing: Vec<_> = ref_set.difference(&our_set).collect();
    let extra: Vec<_> = our_set.difference(&ref_set).collect();
    eprintln!(
        "{}: NMS maxima ours {} reference {} (missing {missing:?}, extra {extra:?})",
        run.name,
        our_idx.len(),
        ref_idx.len()
    );
    let allowed = allowed_nms_flips(&run.fx);
    assert!(
        missing.len() + extra.len() <= allowed,
        "{}: NMS differs in {} voxels (near-ties allowed: {allowed})",
        run.name,
        missing.len() + extra.len()
    );
    let mut worst = 0f64;
    for (i, v) in ref_idx.iter().zip(&ref_val) {
        if our_set.contains(i) {
            worst = worst.max((ours[*i] as f64 - *v as f64).abs());
        }
    }
    eprintln!("{}: NMS values max|d| {worst:.3e}", run.name);
    assert!(
        worst <= REL_TOL,
        "{}: NMS values differ by {worst}",
        run.name
    );
}

fn max_abs(a: &[f32]) -> f64 {
    a.iter().fold(0f64, |m, v| m.max(v.abs() as f64))
}

fn check_boxes(run: &Run) {
    let fx = &run.fx;
    let dets = &run.out.obbs[0];
    let k = run.cfg.decode.top_k;
    assert_eq!(dets.rows.len(), k);
    let valid: Vec<u8> = fx
        .raw("boxes_voxel/valid")
        .and_then(|t| Ok(t.flatten_all()?.to_vec1::<u8>()?))
        .unwrap_or_else(|e| panic!("{e}"));
    let n_valid = valid.iter().filter(|v| **v != 0).count();
    assert_eq!(
        dets.num_valid(),
        n_valid,
        "{}: number of valid boxes",
        run.name
    );

    let ref_vox = fx.i64_vec("boxes/voxel_flat_index");
    let our_vox: Vec<i64> = dets.voxel_index.iter().map(|&v| v as i64).collect();
    assert_eq!(
        our_vox,
        ref_vox[..n_valid],
        "{}: selected voxels / order",
        run.name
    );

    let boxes = dets.boxes();
    let fields: [(&str, Vec<f32>); 4] = [
        (
            "boxes_voxel/centre",
            boxes.iter().flat_map(|b| b.centre).collect(),
        ),
        (
            "boxes_voxel/size",
            boxes.iter().flat_map(|b| b.size).collect(),
        ),
        ("boxes_voxel/yaw", boxes.iter().map(|b| b.yaw).collect()),
        ("boxes_voxel/prob", boxes.iter().map(|b| b.prob).collect()),
    ];
    for (key, ours) in fields {
        let r = fx.f32_vec(key);
        let amax = max_abs(&r);
        let worst = ours
            .iter()
            .zip(&r)
            .fold(0f64, |m, (a, b)| m.max((*a as f64 - *b as f64).abs()));
        eprintln!("{}: {key} max|d| {worst:.3e} (abs-max {amax:.3})", run.name);
        assert!(
            worst <= REL_TOL * amax,
            "{}: {key} differs by {worst}",
            run.name
        );
    }
    let sem = fx.i64_vec("boxes_voxel/sem_id");
    let our_sem: Vec<i64> = boxes.iter().map(|b| b.sem_id as i64).collect();
    assert_eq!(our_sem, sem[..n_valid], "{}: classes", run.name);

    // raw rows, padding included (inst_id / sem_id exact, the rest within tolerance)
    let raw = fx.f32_vec("boxes_voxel/raw34");
    let amax = max_abs(
        &raw.iter()
            .copied()
            .filter(|v| v.abs() < 1e3)
            .collect::<Vec<_>>(),
    );
    let mut worst = 0f64;
    for (i, row) in dets.rows.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let d = (*v as f64 - raw[i * OBB_ROW_LEN + j] as f64).abs();
            if j == 30 || j == 31 {
                assert_eq!(d, 0.0, "{}: row {i} field {j}", run.name);
            }
            worst = worst.max(d);
        }
    }
    eprintln!("{}: raw34 rows max|d| {worst:.3e}", run.name);
    assert!(
        worst <= REL_TOL * amax,
        "{}: raw rows differ by {worst}",
        run.name
    );

    let probs = fx.f32_vec("boxes/probs_full");
    let nc = run.cfg.num_classes;
    let mut worst = 0f64;
    for (i, cp) in dets.class_probs.iter().enumerate() {
        for (j, v) in cp.iter().enumerate() {
            worst = worst.max((*v as f64 - probs[i * nc + j] as f64).abs());
        }
    }
    eprintln!("{}: class probabilities max|d| {worst:.3e}", run.name);
    assert!(
        worst <= REL_TOL * max_abs(&probs),
        "{}: class probs differ by {worst}",
        run.name
    );
}

fn check_set(name: &str) {
    let dir = fixtures::vectors_dir();
    let sets = sets_3d(&dir);
    let Some((_, path)) = sets.iter().find(|(n, _)| n == name) else {
        panic!(
            "fixture {name}_outputs.safetensors not found in {}",
            dir.display()
        );
    };
    let run = run_set(name, path);
    check_tensors(&run);
    check_nms(&run);
    check_boxes(&run);
}

#[test]
fn evl_parity_3d_lite() {
    check_set("lite3d");
}

#[test]
fn evl_parity_3d_release() {
    check_set("release3d");
}

/// Sets other than the two above (e.g. a held-out one dropped in beside them) also run.
#[test]
fn evl_parity_3d_other_sets() {
    let dir = fixtures::vectors_dir();
    let sets = sets_3d(&dir);
    assert!(
        sets.iter().any(|(n, _)| n == "lite3d"),
        "no *3d_outputs.safetensors fixtures in {}",
        dir.display()
    );
    for (name, _) in sets
        .iter()
        .filter(|(n, _)| n != "lite3d" && n != "release3d")
    {
        check_set(name);
    }
}
