//! Parity of the EVL weights, 2D encoder, DPT and lifter with the reference fixtures.
//!
//! Every `<set>_inputs` / `<set>_outputs` pair in the vectors folder is run (not only `lite_T2`);
//! tolerances are those of the fixture README: a module fed the stored reference inputs within
//! 1e-5 x abs-max, lifted volumes within 1e-3 absolute, masks / counts / validity exact.

mod common;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

use candle_core::{DType, Device, Tensor};
use common::fixtures::{self, FixtureSet};
use egovox_evl::config::FreeSpaceMode;
use egovox_evl::config::{EncoderConfig, EvlConfig};
use egovox_evl::dpt::Dpt;
use egovox_evl::lifter::{Lifter, LifterOutput, SnippetGeometry, voxel_centres};
use egovox_evl::vit::DinoV2;
use egovox_evl::weights::{Manifest, WeightStore, rule_tensor};

fn vectors() -> PathBuf {
    fixtures::vectors_dir()
}

fn manifest(name: &str) -> Manifest {
    let path = vectors().join(format!("manifest_{name}.json"));
    Manifest::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn fixture_sets() -> Vec<FixtureSet> {
    let dir = vectors();
    let names = fixtures::discover_sets(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        !names.is_empty(),
        "no *_inputs/*_outputs fixture pairs in {}",
        dir.display()
    );
    names
        .iter()
        .map(|n| FixtureSet::load(&dir, n, &Device::Cpu).unwrap_or_else(|e| panic!("{e}")))
        .collect()
}

#[test]
fn evl_parity_weights_rule_matches_manifests() {
    let dev = Device::Cpu;
    for name in ["lite", "release"] {
        let m = manifest(name);
        assert_eq!(m.state_dict.len(), 375, "{name}");
        let mut checked = 0;
        let mut worst_sum = 0f64;
        for e in &m.state_dict {
            let t = rule_tensor(&e.key, &e.shape, &dev).unwrap_or_else(|err| panic!("{err}"));
            assert_eq!(t.dims(), e.shape.as_slice(), "{}", e.key);
            let flat = t
                .flatten_all()
                .expect("flatten")
                .to_dtype(DType::F64)
                .expect("f64");
            let n = flat.elem_count();
            let head: Vec<f64> = flat
                .narrow(0, 0, n.min(4))
                .expect("narrow")
                .to_vec1()
                .expect("vec");
            let last: f64 = flat.get(n - 1).expect("last").to_scalar().expect("scalar");
            let sum: f64 = flat.sum_all().expect("sum").to_scalar().expect("scalar");
            let abs_sum: f64 = flat
                .abs()
                .expect("abs")
                .sum_all()
                .expect("sum")
                .to_scalar()
                .expect("scalar");
            if let Some(values) = &e.gen_values {
                let all: Vec<f64> = flat.to_vec1().expect("vec");
                assert_eq!(&all, values, "{} values", e.key);
                continue;
            }
            // The JSON prints f32 values with 16-17 digits: compare after rounding to f32.
            let to_f32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
            assert_eq!(
                to_f32(&head),
                to_f32(&e.gen_first4[..head.len()]),
                "{} first4",
                e.key
            );
            assert_eq!(
                Some(last as f32),
                e.gen_last.map(|x| x as f32),
                "{} last",
                e.key
            );
            // The accumulation order differs from PyTorch's, so compare relative to sum |x|.
            let want = e.gen_sum_f64.expect("gen_sum_f64");
            let tol = 1e-9 * abs_sum.max(1.0);
            assert!((sum - want).abs() <= tol, "{} sum {sum} vs {want}", e.key);
            worst_sum = worst_sum.max((sum - want).abs() / abs_sum.max(1.0));
            checked += 1;
        }
        assert_eq!(checked, 375 - 15, "{name}: float tensors checked");
        println!(
            "{name}: 375 entries, first4/last bit-exact, max |sum - gen_sum_f64| / sum|x| = {worst_sum:.2e}"
        );
    }
}

#[test]
fn evl_parity_weights_pth_heads_only() {
    let dev = Device::Cpu;
    let path = vectors().join("heads_only.pth");
    let store =
        WeightStore::from_pth(&path, Some("state_dict"), &dev).unwrap_or_else(|e| panic!("{e}"));
    let m = manifest("lite");
    let shapes = store.shapes();
    // 32 = 4 heads x 9 entries minus the four conv1 weights (the README's "36" counts those too).
    assert_eq!(shapes.len(), 32, "tensors in {}", path.display());
    // The file holds the head tensors of the lite model: strict check against that subset.
    let expected: Vec<_> = m
        .specs()
        .into_iter()
        .filter(|s| shapes.contains_key(&s.key))
        .collect();
    assert_eq!(expected.len(), shapes.len());
    store
        .check_against(&expected)
        .unwrap_or_else(|e| panic!("{e}"));
    for spec in &expected {
        let loaded = store.get(&spec.key, &spec.shape).expect("get");
        let rule = rule_tensor(&spec.key, &spec.shape, &dev).expect("rule");
        assert_eq!(loaded.dtype(), rule.dtype(), "{}", spec.key);
        let diff: f64 = (loaded.to_dtype(DType::F64).expect("f64")
            - rule.to_dtype(DType::F64).expect("f64"))
        .expect("sub")
        .abs()
        .expect("abs")
        .flatten_all()
        .expect("flat")
        .max(0)
        .expect("max")
        .to_scalar()
        .expect("scalar");
        assert_eq!(diff, 0.0, "{} differs from the rule", spec.key);
    }
    // Strict loading of the full model from this file names the first missing key.
    let err = store
        .check_against(&m.specs())
        .expect_err("incomplete checkpoint");
    assert!(
        err.to_string().starts_with("missing weight `backbone2d.image_tokenizer.model.model.cls_token` (expected shape [1, 1, 768])"),
        "{err}"
    );
    // And through a VarBuilder, a wrong shape names key, expected and found.
    let vb = store.var_builder(DType::F32);
    let err = vb
        .pp("occ_head")
        .pp("conv2")
        .get((2, 256, 1, 1, 1), "weight")
        .expect_err("shape");
    assert!(
        err.to_string().contains(
            "`occ_head.conv2.weight`: expected [2, 256, 1, 1, 1], found [1, 256, 1, 1, 1]"
        ),
        "{err}"
    );
}

#[test]
fn evl_parity_weights_rule_store_strict() {
    let m = manifest("release");
    let store = WeightStore::from_rule(&m, &Device::Cpu);
    store.check_against(&m.specs()).expect("complete");
    let lite = manifest("lite");
    let err = store
        .check_against(&lite.specs())
        .expect_err("release vs lite");
    assert!(err.to_string().starts_with("shape mismatch for weight `backbone3d.head.conv_final.weight`: expected [32, 256, 1, 1], found [64, 256, 1, 1]"), "{err}");
    let t = store
        .var_builder(DType::F32)
        .pp("occ_head.bn1")
        .get(256, "weight")
        .expect("get");
    assert_eq!(t.dims(), &[256]);
}

fn frame(t: &Tensor, i: usize) -> Tensor {
    // (1, T, ...) -> (1, ...) of frame i.
    t.narrow(1, i, 1)
        .expect("narrow")
        .squeeze(1)
        .expect("squeeze")
}

/// `rgb/img` as the model receives it: `u8 as f32 / 255` (a true division, bit-exact).
fn rgb_images(set: &FixtureSet) -> Tensor {
    let u8s = set.inputs.full_f32("rgb/img_u8").expect("rgb/img_u8");
    let d = Tensor::new(255f32, u8s.device()).expect("scalar");
    u8s.broadcast_div(&d).expect("div")
}

fn lite_vit(dev: &Device) -> (EvlConfig, WeightStore, DinoV2) {
    let cfg = EvlConfig::builtin("lite").unwrap_or_else(|e| panic!("{e}"));
    let store = WeightStore::from_rule(&manifest("lite"), dev);
    let EncoderConfig::Dinov2(vit_cfg) = &cfg.encoder else {
        panic!("lite config must use the DINOv2 encoder");
    };
    let vb = store.var_builder(DType::F32);
    let vit = DinoV2::new(vit_cfg, vb.pp("backbone2d.image_tokenizer.model.model"))
        .unwrap_or_else(|e| panic!("{e}"));
    (cfg, store, vit)
}

#[test]
fn evl_parity_vit_lite() {
    let dev = Device::Cpu;
    let (_, _, vit) = lite_vit(&dev);
    for set in fixture_sets() {
        let s = set.name.as_str();
        let out = &set.outputs;
        let img = rgb_images(&set);
        let img0 = frame(&img, 0);
        let (feats, trace) = vit.forward_trace(&img0).expect("vit forward");
        // Module boundaries fed (in effect) the reference inputs: 1e-5 x abs-max.
        out.assert_rel(
            s,
            "vit/input_resized_rotated_f0",
            &trace.input_resized_rotated,
            1e-5,
        );
        out.assert_rel(s, "vit/input_normalized_f0", &trace.input_normalized, 1e-5);
        out.assert_rel(s, "vit/pos_embed_interp", &trace.pos_embed_interp, 1e-5);
        out.assert_rel(s, "vit/tokens_in_f0", &trace.tokens_in, 1e-5);
        // Chained through 12 blocks: 1e-4 x abs-max (README, end to end 2D features).
        for (k, b) in [2, 5, 8, 11].iter().enumerate() {
            out.assert_rel(
                s,
                &format!("vit/patchtokens_layer{b}_f0"),
                &trace.patch_tokens[k],
                1e-4,
            );
            out.assert_rel(s, &format!("dino/feat_layer{b}_f0"), &feats[k], 1e-4);
        }
    }
}

/// ViT + DPT of every frame of a set, computed once per test process (several tests use it).
struct Chain2d {
    /// `(T, 32, 288, 288)`.
    feat2d: Tensor,
    dpt_trace_f0: egovox_evl::dpt::DptTrace,
}

fn chain_2d(set: &FixtureSet) -> std::sync::Arc<Chain2d> {
    static CACHE: OnceLock<Mutex<HashMap<String, std::sync::Arc<Chain2d>>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    let mut guard = cache.lock().expect("cache lock");
    if let Some(c) = guard.get(&set.name) {
        return c.clone();
    }
    let dev = Device::Cpu;
    let (cfg, store, vit) = lite_vit(&dev);
    let egovox_evl::config::UpsamplerConfig::Dpt {
        hidden_dim,
        out_dim,
    } = cfg.upsampler
    else {
        panic!("lite config must use the DPT upsampler");
    };
    let vb = store.var_builder(DType::F32);
    let dpt = Dpt::new(768, hidden_dim, out_dim, vb.pp("backbone3d.head")).expect("dpt");
    let img = rgb_images(set).squeeze(0).expect("squeeze batch");
    let t = img.dim(0).expect("T");
    let mut outs = Vec::with_capacity(t);
    let mut trace0 = None;
    for i in 0..t {
        let feats = vit
            .forward(&img.narrow(0, i, 1).expect("frame"))
            .expect("vit");
        let (out, trace) = dpt.forward_trace(&feats).expect("dpt forward");
        outs.push(out);
        if i == 0 {
            trace0 = Some(trace);
        }
    }
    let chain = std::sync::Arc::new(Chain2d {
        feat2d: Tensor::cat(&outs, 0).expect("cat"),
        dpt_trace_f0: trace0.expect("at least one frame"),
    });
    guard.insert(set.name.clone(), chain.clone());
    chain
}

#[test]
fn evl_parity_dpt_lite() {
    for set in fixture_sets() {
        let s = set.name.as_str();
        let out = &set.outputs;
        let chain = chain_2d(&set);
        let tr = &chain.dpt_trace_f0;
        // Chained from the image through the ViT: 1e-4 x abs-max.
        out.assert_rel(s, "dpt/conv_0_f0", &tr.conv_0, 1e-4);
        out.assert_rel(s, "dpt/resample_conv0_f0", &tr.resample_conv0, 1e-4);
        out.assert_rel(s, "dpt/ref_3_f0", &tr.ref_3, 1e-4);
        out.assert_rel(s, "dpt/ref_2_f0", &tr.ref_2, 1e-4);
        out.assert_rel(s, "dpt/ref_1_f0", &tr.ref_1, 1e-4);
        out.assert_rel(s, "dpt/ref_0_f0", &tr.ref_0, 1e-4);
        out.assert_rel(s, "dpt/conv_up1_f0", &tr.conv_up1, 1e-4);
        out.assert_rel(s, "dpt/conv_final_f0", &tr.conv_final, 1e-4);
        let t = chain.feat2d.dim(0).expect("T");
        out.assert_rel(
            s,
            "dpt/feat2d_upsampled_f0",
            &chain.feat2d.get(0).expect("f0"),
            1e-4,
        );
        out.assert_rel(
            s,
            "dpt/feat2d_upsampled_flast",
            &chain.feat2d.get(t - 1).expect("flast"),
            1e-4,
        );
    }
}

fn snippet_geometry(set: &FixtureSet) -> SnippetGeometry {
    let inp = &set.inputs;
    let get = |n: &str| {
        inp.full_f32(n)
            .unwrap_or_else(|e| panic!("{e}"))
            .squeeze(0)
            .expect("batch")
    };
    SnippetGeometry::from_tensors(
        &get("rgb/calib"),
        &get("snippet/t_world_snippet").flatten_all().expect("flat"),
        &get("rgb/t_snippet_rig"),
        &get("points/p3s_world"),
    )
    .unwrap_or_else(|e| panic!("{}: {e}", set.name))
}

/// The lite lifter in the fixtures' deterministic free-space mode.
fn lite_lifter() -> Lifter {
    let mut cfg = EvlConfig::builtin("lite")
        .unwrap_or_else(|e| panic!("{e}"))
        .lifter;
    cfg.free_space_mode = FreeSpaceMode::Uniform;
    Lifter::new(&cfg)
}

/// Checks the geometry-only outputs (poses, validity, counts, masks, centres): exact or ~f32.
fn check_lifter_geometry(set: &FixtureSet, out: &LifterOutput) {
    let (s, fix) = (set.name.as_str(), &set.outputs);
    let t_wv: Vec<f32> = out
        .t_world_voxel
        .to_row12()
        .iter()
        .map(|&v| v as f32)
        .collect();
    let dev = Device::Cpu;
    fix.assert_rel(
        s,
        "lifter/T_world_voxel",
        &Tensor::new(t_wv, &dev).expect("t"),
        1e-5,
    );
    let ts: Vec<f32> = out
        .ts_world_rig
        .iter()
        .flat_map(|p| p.to_row12())
        .map(|v| v as f32)
        .collect();
    fix.assert_rel(
        s,
        "lifter/Ts_world_rig",
        &Tensor::new(ts, &dev).expect("t"),
        1e-5,
    );
    fix.assert_rel(s, "lifter/vox_pts_world", &out.pts_world, 1e-5);
    let e = [-2.0, 2.0, 0.0, 4.0, -2.0, 2.0];
    for (axis, name) in ["x", "y", "z"].iter().enumerate() {
        let c: Vec<f32> = voxel_centres(e[2 * axis], e[2 * axis + 1], 48)
            .iter()
            .map(|&v| v as f32)
            .collect();
        fix.assert_rel(
            s,
            &format!("lifter/vox_lin_{name}"),
            &Tensor::new(c, &dev).expect("t"),
            1e-6,
        );
    }
    fix.assert_exact(s, "lifter/vox_valid_per_frame", &out.valid_per_frame);
    fix.assert_exact(s, "lifter/counts", &out.counts);
    fix.assert_exact(s, "lifter/point_mask", &out.point_mask);
    fix.assert_exact(s, "lifter/free_mask", &out.free_mask);
}

#[test]
fn evl_parity_lifter_only_lite() {
    let dev = Device::Cpu;
    let lifter = lite_lifter();
    for set in fixture_sets() {
        let (s, fix) = (set.name.as_str(), &set.outputs);
        let geom = snippet_geometry(&set);
        let t = geom.cams.len();
        let feat =
            fixtures::rule_s_tensor("fixture.lifter_only.feat2d", &[1, t, 32, 288, 288], &dev)
                .expect("rule features")
                .squeeze(0)
                .expect("batch");
        let out = lifter
            .forward(&geom.lifter_input(&feat))
            .unwrap_or_else(|e| panic!("{s}: {e}"));
        check_lifter_geometry(&set, &out);
        let mean = out.voxel_feat.narrow(0, 0, 32).expect("mean");
        fix.assert_abs(s, "lifter_only/voxel_feat_mean", &mean, 1e-3);
        // The channel sum concentrates the reference's own f32 projection error at grazing
        // angles (README: up to 0.041 at the worst voxel of the full tensor vs float64); the
        // sampled voxels stay within the per-voxel 1e-3.
        fix.assert_abs(
            s,
            "lifter_only/voxel_feat_mean_chsum",
            &mean.sum(0).expect("sum"),
            1e-3,
        );
    }
}

#[test]
fn evl_parity_lifter_lite() {
    let lifter = lite_lifter();
    for set in fixture_sets() {
        let (s, fix) = (set.name.as_str(), &set.outputs);
        let geom = snippet_geometry(&set);
        let chain = chain_2d(&set);
        let out = lifter
            .forward(&geom.lifter_input(&chain.feat2d))
            .unwrap_or_else(|e| panic!("{s}: {e}"));
        check_lifter_geometry(&set, &out);
        // Chained from the image (ViT + DPT + lifting): 1e-3 absolute per voxel.
        fix.assert_abs(s, "lifter/vox_feats_flast", &out.feats_last, 1e-3);
        fix.assert_abs(
            s,
            "lifter/voxel_feat_mean",
            &out.voxel_feat.narrow(0, 0, 32).expect("mean"),
            1e-3,
        );
        fix.assert_abs(s, "lifter/voxel_feat", &out.voxel_feat, 1e-3);
    }
}

#[test]
fn evl_parity_lifter_free_space_random_lite() {
    // Random mode cannot match the reference bit for bit (torch.rand); compare its statistics
    // with the reference's seeds recorded in the fixture diagnostics.
    let dev = Device::Cpu;
    let uniform = lite_lifter();
    let mut cfg = EvlConfig::builtin("lite")
        .unwrap_or_else(|e| panic!("{e}"))
        .lifter;
    cfg.free_space_mode = FreeSpaceMode::Random;
    let random = Lifter::new(&cfg);
    for set in fixture_sets() {
        let s = set.name.as_str();
        let Some(diag) = set
            .outputs
            .diagnostics
            .as_ref()
            .and_then(|d| d.get("random_mode_free_mask"))
        else {
            println!("{s}: no random-mode diagnostics, skipped");
            continue;
        };
        let runs = diag["vs_uniform"].as_array().expect("vs_uniform array");
        let voxels: Vec<f64> = runs
            .iter()
            .map(|r| r["voxels"].as_f64().expect("voxels"))
            .collect();
        let ious: Vec<f64> = runs
            .iter()
            .map(|r| r["iou_vs_uniform"].as_f64().expect("iou"))
            .collect();
        let geom = snippet_geometry(&set);
        let t = geom.cams.len();
        let feat = Tensor::zeros((t, 1, 288, 288), DType::F32, &dev).expect("zeros");
        let u = uniform.forward(&geom.lifter_input(&feat)).expect("uniform");
        let r = random.forward(&geom.lifter_input(&feat)).expect("random");
        let um: Vec<f32> = u.free_mask.flatten_all().expect("f").to_vec1().expect("v");
        let rm: Vec<f32> = r.free_mask.flatten_all().expect("f").to_vec1().expect("v");
        let n_r = rm.iter().filter(|&&v| v > 0.0).count() as f64;
        let inter = um
            .iter()
            .zip(&rm)
            .filter(|(a, b)| **a > 0.0 && **b > 0.0)
            .count() as f64;
        let union = um
            .iter()
            .zip(&rm)
            .filter(|(a, b)| **a > 0.0 || **b > 0.0)
            .count() as f64;
        let iou = inter / union;
        let (vmin, vmax) = voxels
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let imean = ious.iter().sum::<f64>() / ious.len() as f64;
        println!(
            "{s}: random free mask {n_r} voxels (reference {vmin}..{vmax}), IoU vs uniform {iou:.3} (reference mean {imean:.3})"
        );
        // Within 3 % of the reference's voxel counts and 0.05 of its IoU.
        assert!(
            n_r >= 0.97 * vmin && n_r <= 1.03 * vmax,
            "{s}: {n_r} voxels"
        );
        assert!((iou - imean).abs() <= 0.05, "{s}: IoU {iou}");
    }
}

#[test]
fn evl_parity_weights_safetensors_roundtrip() {
    // A safetensors checkpoint with the rule values of the lite heads loads strictly and
    // bit-exactly through the same store.
    let dev = Device::Cpu;
    let m = manifest("lite");
    let specs: Vec<_> = m
        .specs()
        .into_iter()
        .filter(|s| s.key.contains("_head."))
        .collect();
    let tensors: HashMap<String, Tensor> = specs
        .iter()
        .map(|s| {
            (
                s.key.clone(),
                rule_tensor(&s.key, &s.shape, &dev).expect("rule"),
            )
        })
        .collect();
    let path = std::env::temp_dir().join(format!(
        "egovox_evl_heads_{}.safetensors",
        std::process::id()
    ));
    candle_core::safetensors::save(&tensors, &path).expect("save");
    let store = WeightStore::from_safetensors(&path, &dev).unwrap_or_else(|e| panic!("{e}"));
    let _ = std::fs::remove_file(&path);
    store
        .check_against(&specs)
        .unwrap_or_else(|e| panic!("{e}"));
    for s in &specs {
        let a = store
            .get(&s.key, &s.shape)
            .expect("get")
            .to_dtype(DType::F64)
            .expect("f64");
        let b = tensors[&s.key].to_dtype(DType::F64).expect("f64");
        let d: f64 = (a - b)
            .expect("sub")
            .abs()
            .expect("abs")
            .flatten_all()
            .expect("f")
            .max(0)
            .expect("m")
            .to_scalar()
            .expect("s");
        assert_eq!(d, 0.0, "{}", s.key);
    }
}
