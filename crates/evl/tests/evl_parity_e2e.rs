//! End-to-end parity of the assembled released model (`ReleasedEvl`) with the reference: from
//! the raw snippet of every `<variant>_T<n>_inputs` fixture (images, calibrations, poses,
//! points) to decoded boxes, checked at every module boundary the fixture stores.
//!
//! Tolerances (fixture README, "chained end to end"): 2D features, neck and heads within
//! 1e-4 x abs-max; lifted volumes within 1e-3 absolute per voxel; masks, counts and validity
//! exact; NMS maxima and boxes as sets, where only the near-ties the fixture's diagnostics count
//! (and boxes at the top-k cut) may flip.

mod common;

use std::collections::BTreeMap;

use candle_core::{Device, Tensor};
use common::fixtures::{self, Fixture, FixtureSet};
use egovox_evl::config::{EvlConfig, FreeSpaceMode};
use egovox_evl::lifter::SnippetGeometry;
use egovox_evl::released::{ReleasedEvl, ReleasedForward, ReleasedInput};
use egovox_evl::weights::{Manifest, WeightStore};

/// The config and manifest of a fixture set (`lite_T2` -> `lite`).
fn variant_of(set: &str) -> &str {
    set.split('_').next().unwrap_or(set)
}

fn model_for(variant: &str) -> ReleasedEvl {
    let mut cfg = EvlConfig::builtin(variant).unwrap_or_else(|e| panic!("{e}"));
    // the fixtures sample free space deterministically
    cfg.lifter.free_space_mode = FreeSpaceMode::Uniform;
    let manifest = Manifest::load(fixtures::vectors_dir().join(format!("manifest_{variant}.json")))
        .unwrap_or_else(|e| panic!("{e}"));
    let store = WeightStore::from_rule(&manifest, &Device::Cpu);
    ReleasedEvl::load(&cfg, &store).unwrap_or_else(|e| panic!("{variant}: {e}"))
}

fn run(set: &FixtureSet, model: &ReleasedEvl) -> ReleasedForward {
    let inp = &set.inputs;
    let get = |n: &str| {
        inp.full_f32(n)
            .unwrap_or_else(|e| panic!("{e}"))
            .squeeze(0)
            .expect("batch")
    };
    let u8s = get("rgb/img_u8");
    let images = u8s
        .broadcast_div(&Tensor::new(255f32, u8s.device()).expect("scalar"))
        .expect("div");
    let geom = SnippetGeometry::from_tensors(
        &get("rgb/calib"),
        &get("snippet/t_world_snippet").flatten_all().expect("flat"),
        &get("rgb/t_snippet_rig"),
        &get("points/p3s_world"),
    )
    .unwrap_or_else(|e| panic!("{}: {e}", set.name));
    model
        .forward(&ReleasedInput {
            images: &images,
            cams: &geom.cams,
            t_world_snippet: geom.t_world_snippet,
            ts_snippet_rig: &geom.ts_snippet_rig,
            points_world: &geom.points_world,
        })
        .unwrap_or_else(|e| panic!("{}: {e}", set.name))
}

/// NMS maxima whose 5^3 window holds a competitor within 1e-5 (they may flip under float noise).
fn near_ties(fx: &Fixture) -> usize {
    fx.diagnostics
        .as_ref()
        .and_then(|d| d.get("nms_maxima_with_gap_below_1e_5"))
        .and_then(|v| v.as_u64())
        .unwrap_or(0) as usize
}

fn check_2d_and_lifter(set: &FixtureSet, out: &ReleasedForward) {
    let (s, fx) = (set.name.as_str(), &set.outputs);
    let t = out.feat2d.dim(0).expect("T");
    for (k, b) in [2, 5, 8, 11].iter().enumerate() {
        let f0 = out.vit_feats[k].get(0).expect("frame 0");
        fx.assert_rel(s, &format!("dino/feat_layer{b}_f0"), &f0, 1e-4);
    }
    fx.assert_rel(
        s,
        "dpt/feat2d_upsampled_f0",
        &out.feat2d.get(0).expect("f0"),
        1e-4,
    );
    fx.assert_rel(
        s,
        "dpt/feat2d_upsampled_flast",
        &out.feat2d.get(t - 1).expect("flast"),
        1e-4,
    );
    let l = &out.lifted;
    fx.assert_exact(s, "lifter/vox_valid_per_frame", &l.valid_per_frame);
    fx.assert_exact(s, "lifter/counts", &l.counts);
    fx.assert_exact(s, "lifter/point_mask", &l.point_mask);
    fx.assert_exact(s, "lifter/free_mask", &l.free_mask);
    fx.assert_abs(s, "lifter/voxel_feat", &l.voxel_feat, 1e-3);
}

fn check_3d(set: &FixtureSet, out: &ReleasedForward) {
    let (s, fx) = (set.name.as_str(), &set.outputs);
    let n = &out.neck;
    let strip = |t: &Tensor| t.squeeze(0).expect("batch");
    for (name, t) in [
        ("neck/block1", &n.block1),
        ("neck/block2", &n.block2),
        ("neck/block3", &n.block3),
        ("neck/block4", &n.block4),
        ("neck/fpn3", &n.fpn3),
        ("neck/fpn2", &n.fpn2),
        ("neck/fpn1", &n.fpn1),
        ("neck/out", &n.fpn1),
    ] {
        fx.assert_rel(s, name, &strip(t), 1e-4);
    }
    let h = &out.heads;
    for (name, t) in [
        ("head/occ_head_logits", &h.occ_logits),
        ("head/cent_head_logits", &h.cent_logits),
        ("head/bbox_head_logits", &h.bbox_logits),
        ("head/clas_head_logits", &h.clas_logits),
        ("head/occ_pr", &h.occ_pr),
        ("head/cent_pr", &h.cent_pr),
        ("head/bbox_pr", &h.bbox_pr),
        ("head/clas_pr", &h.clas_pr),
    ] {
        fx.assert_rel(s, name, &strip(t), 1e-4);
    }
}

/// NMS maxima as a set: only near-ties may differ; the values at common maxima within 1e-4.
fn check_nms(set: &FixtureSet, out: &ReleasedForward) {
    let fx = &set.outputs;
    let ref_idx = fx.i64_vec("post/cent_pr_nms_nonzero_idx");
    let ref_val = fx.f32_vec("post/cent_pr_nms_nonzero_val");
    let ours: Vec<f32> = out
        .cent_pr_nms
        .flatten_all()
        .and_then(|t| t.to_vec1())
        .expect("nms");
    let ref_map: BTreeMap<usize, f32> = ref_idx
        .iter()
        .map(|&i| usize::try_from(i).expect("index"))
        .zip(ref_val)
        .collect();
    let our_set: Vec<usize> = (0..ours.len()).filter(|&i| ours[i] != 0.0).collect();
    let flips = our_set.iter().filter(|i| !ref_map.contains_key(i)).count()
        + ref_map.keys().filter(|i| ours[**i] == 0.0).count();
    let worst = ref_map
        .iter()
        .filter(|(i, _)| ours[**i] != 0.0)
        .map(|(i, v)| (ours[*i] as f64 - *v as f64).abs())
        .fold(0f64, f64::max);
    println!(
        "{}: NMS maxima ours {} reference {} flips {flips} (near-ties {}), values max|d| {worst:.3e}",
        set.name,
        our_set.len(),
        ref_map.len(),
        near_ties(fx)
    );
    assert!(flips <= near_ties(fx), "{}: {flips} NMS flips", set.name);
    assert!(worst <= 1e-4, "{}: NMS values differ by {worst}", set.name);
}

/// Boxes as a set keyed by their voxel: every reference box above the top-k cut's noise band
/// is found with the same class, centre and size within 1e-4 x abs-max (voxel and world frame).
fn check_boxes(set: &FixtureSet, out: &ReleasedForward) {
    let fx = &set.outputs;
    let s = set.name.as_str();
    let dets = &out.obbs[0];
    let ours: BTreeMap<usize, _> = dets
        .boxes()
        .into_iter()
        .map(|b| (b.voxel_index, b))
        .collect();
    let ref_vox = fx.i64_vec("boxes/voxel_flat_index");
    let ref_prob = fx.f32_vec("boxes_voxel/prob");
    let ref_centre = fx.f32_vec("boxes_voxel/centre");
    let ref_size = fx.f32_vec("boxes_voxel/size");
    let ref_yaw = fx.f32_vec("boxes_voxel/yaw");
    let ref_sem = fx.i64_vec("boxes_voxel/sem_id");
    let ref_world = fx.f32_vec("boxes_world/centre");
    let n_ref = ref_vox.iter().filter(|&&v| v >= 0).count();
    // A box whose probability is this close to the last kept one may trade places with a box
    // just below the cut (README: 128th/129th differ by 5e-4 in lite_T2).
    let cut = ref_prob[n_ref - 1] + 1e-4;
    let t_wv = out.lifted.t_world_voxel;
    let (mut matched, mut at_cut_missing) = (0, 0);
    let mut worst = [0f64; 4];
    for i in 0..n_ref {
        let vox = ref_vox[i] as usize;
        let Some(b) = ours.get(&vox) else {
            assert!(
                ref_prob[i] <= cut,
                "{s}: reference box {i} (voxel {vox}, prob {}) is missing",
                ref_prob[i]
            );
            at_cut_missing += 1;
            continue;
        };
        matched += 1;
        assert_eq!(b.sem_id as i64, ref_sem[i], "{s}: class of box {i}");
        let world = t_wv.transform(&nalgebra::Vector3::new(
            b.centre[0] as f64,
            b.centre[1] as f64,
            b.centre[2] as f64,
        ));
        for k in 0..3 {
            worst[0] = worst[0].max((b.centre[k] - ref_centre[3 * i + k]).abs() as f64);
            worst[1] = worst[1].max((b.size[k] - ref_size[3 * i + k]).abs() as f64);
            worst[3] = worst[3].max((world[k] - ref_world[3 * i + k] as f64).abs());
        }
        worst[2] = worst[2].max((b.yaw - ref_yaw[i]).abs() as f64);
        assert!(
            (b.prob - ref_prob[i]).abs() <= 1e-4,
            "{s}: prob of box {i}: {} vs {}",
            b.prob,
            ref_prob[i]
        );
    }
    println!(
        "{s}: boxes matched {matched} of {n_ref} (missing at the top-k cut {at_cut_missing}, \
         ours {}), max|d| centre {:.2e} m, size {:.2e} m, yaw {:.2e} rad, world centre {:.2e} m",
        ours.len(),
        worst[0],
        worst[1],
        worst[2],
        worst[3]
    );
    assert!(
        at_cut_missing <= near_ties(fx).max(1),
        "{s}: {at_cut_missing} boxes missing"
    );
    // 1e-4 x abs-max: centres span the 4 m grid, sizes up to 6 m, yaw up to 1.6 rad
    assert!(
        worst[0] <= 4e-4 && worst[3] <= 4e-4,
        "{s}: centres {worst:?}"
    );
    assert!(worst[1] <= 6e-4, "{s}: sizes {worst:?}");
    assert!(worst[2] <= 1.6e-4, "{s}: yaw {worst:?}");
}

#[test]
fn evl_parity_end_to_end_lite() {
    let dir = fixtures::vectors_dir();
    let names = fixtures::discover_sets(&dir).unwrap_or_else(|e| panic!("{e}"));
    let sets: Vec<&String> = names
        .iter()
        .filter(|n| variant_of(n) == "lite" || variant_of(n) == "release")
        .collect();
    assert!(
        !sets.is_empty(),
        "no <variant>_T<n> fixture sets in {}",
        dir.display()
    );
    let mut models: BTreeMap<String, ReleasedEvl> = BTreeMap::new();
    for name in sets {
        let variant = variant_of(name).to_string();
        let model = models
            .entry(variant.clone())
            .or_insert_with(|| model_for(&variant));
        let set = FixtureSet::load(&dir, name, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
        let out = run(&set, model);
        println!("{name}: stage times {:?}", out.times);
        check_2d_and_lifter(&set, &out);
        check_3d(&set, &out);
        check_nms(&set, &out);
        check_boxes(&set, &out);
    }
}
