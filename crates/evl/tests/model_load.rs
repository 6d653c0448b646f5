//! Loading the nodes' model (`EvlModel`): the released state_dict layout, efm3d's checkpoint
//! formats, the backbone file, and every bad checkpoint refused with file, key and both
//! shapes or dtypes before a model exists.

mod common;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use common::fixtures;
use egovox_evl::config::EvlConfig;
use egovox_evl::model::{self, EvlModel, ModelError, ModelFiles};
use egovox_evl::released::{VIT_PREFIX, state_dict_spec};
use egovox_evl::weights::{Manifest, TensorSpec};

fn cfg(name: &str) -> EvlConfig {
    EvlConfig::builtin(name).unwrap_or_else(|e| panic!("{e}"))
}

fn config_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("configs/{name}.json"))
}

/// Zero-cost tensors (broadcast zeros) with the shapes and dtypes of `spec`.
fn zeros_like_spec(spec: &[TensorSpec], dtype: Option<DType>) -> HashMap<String, Tensor> {
    spec.iter()
        .map(|s| {
            let dt = if s.dtype == DType::F32 {
                dtype.unwrap_or(DType::F32)
            } else {
                s.dtype
            };
            let t = Tensor::zeros((), dt, &Device::Cpu)
                .and_then(|z| z.broadcast_as(s.shape.as_slice()))
                .expect("zeros");
            (s.key.clone(), t)
        })
        .collect()
}

#[test]
fn evl_parity_weights_spec_matches_manifests() {
    for name in ["lite", "release"] {
        let ours = state_dict_spec(&cfg(name)).unwrap_or_else(|e| panic!("{e}"));
        let m = Manifest::load(fixtures::vectors_dir().join(format!("manifest_{name}.json")))
            .unwrap_or_else(|e| panic!("{e}"));
        let as_map = |v: Vec<TensorSpec>| -> BTreeMap<String, (Vec<usize>, DType)> {
            v.into_iter().map(|s| (s.key, (s.shape, s.dtype))).collect()
        };
        assert_eq!(ours.len(), m.state_dict.len(), "{name}: entries");
        assert_eq!(as_map(ours), as_map(m.specs()), "{name}: layout");
    }
}

#[test]
fn lite_checkpoint_with_release_config_names_key_shapes_and_variant() {
    let lite = zeros_like_spec(&state_dict_spec(&cfg("lite")).expect("spec"), None);
    let err = EvlModel::released_from_tensors(&cfg("release"), lite, Path::new("model_lite.pth"))
        .err()
        .expect("lite weights must not load as release");
    let msg = err.to_string();
    assert!(
        msg.starts_with(
            "shape mismatch for weight `backbone3d.head.conv_final.weight`: expected \
             [64, 256, 1, 1], found [32, 256, 1, 1] in model_lite.pth"
        ),
        "{msg}"
    );
    assert!(
        msg.contains("(the file looks like `lite`: 375 of its 375 entries match)"),
        "{msg}"
    );
}

#[test]
fn released_checkpoint_loads_and_backbone_file_completes_it() {
    let spec = state_dict_spec(&cfg("lite")).expect("spec");
    let full = zeros_like_spec(&spec, None);
    let m = EvlModel::released_from_tensors(&cfg("lite"), full.clone(), Path::new("w"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(m.variant(), "lite");
    assert_eq!(m.volume_channels(), 34);
    // efm3d's manifest: 111,138,662 parameters and 4,431 buffer values, 15 of them the int64
    // BatchNorm counters
    assert_eq!(m.num_parameters(), 111_138_662 + 4_431 - 15);

    // A checkpoint without the ViT: refused, then completed by a backbone file whose keys
    // carry no prefix (the layout of `dinov2_vitb14_reg4_pretrain.pth`).
    let prefix = format!("{VIT_PREFIX}.");
    let (vit, rest): (HashMap<_, _>, HashMap<_, _>) =
        full.into_iter().partition(|(k, _)| k.starts_with(&prefix));
    let err = EvlModel::released_from_tensors(&cfg("lite"), rest.clone(), Path::new("ckpt.pth"))
        .err()
        .expect("no ViT");
    assert!(
        err.to_string().starts_with(&format!(
            "missing weight `{VIT_PREFIX}.patch_embed.proj.weight`"
        )),
        "{err}"
    );
    let vit: HashMap<String, Tensor> = vit
        .into_iter()
        .map(|(k, t)| (k[prefix.len()..].to_string(), t))
        .collect();
    let mut merged = rest;
    model::merge_backbone(&mut merged, vit);
    EvlModel::released_from_tensors(&cfg("lite"), merged, Path::new("ckpt.pth"))
        .unwrap_or_else(|e| panic!("{e}"));
}

fn load_err(config: &str, weights: &Path) -> String {
    match EvlModel::load(&ModelFiles::new(config_path(config), weights)) {
        Ok(_) => panic!("{} must not load", weights.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn truncated_and_keyless_torch_checkpoints_are_refused() {
    let dir = tempfile::tempdir().expect("tmp");
    let heads = fixtures::vectors_dir().join("heads_only.pth");
    let bytes = std::fs::read(&heads).expect("heads_only.pth");
    let cut = dir.path().join("truncated.pth");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let e = load_err("lite", &cut);
    assert!(
        e.starts_with(&format!(
            "{}: cannot read the torch checkpoint",
            cut.display()
        )),
        "{e}"
    );

    let keyless = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/no_state_dict.pth");
    let e = load_err("lite", &keyless);
    assert!(
        e.contains("the torch checkpoint has no `state_dict` entry"),
        "{e}"
    );

    // The heads of lite alone: a strict load names the first missing key and the best match.
    let e = load_err("lite", &heads);
    assert!(
        e.starts_with(&format!(
            "missing weight `{VIT_PREFIX}.patch_embed.proj.weight`"
        )),
        "{e}"
    );
    assert!(e.contains("the file looks like"), "{e}");

    let e = load_err("lite", &dir.path().join("absent.pth"));
    assert!(e.contains("absent.pth: No such file"), "{e}");
    let junk = dir.path().join("junk.bin");
    std::fs::write(&junk, b"not a checkpoint at all").expect("write");
    let e = load_err("lite", &junk);
    assert!(
        e.contains("neither a torch checkpoint nor safetensors"),
        "{e}"
    );
}

#[test]
fn float16_safetensors_are_refused_where_float32_is_expected() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("half.safetensors");
    let key = format!("{VIT_PREFIX}.cls_token");
    let t = Tensor::zeros((1, 1, 768), DType::F16, &Device::Cpu).expect("zeros");
    candle_core::safetensors::save(&HashMap::from([(key.clone(), t)]), &path).expect("save");
    let e = load_err("lite", &path);
    assert!(
        e.starts_with(&format!(
            "dtype mismatch for weight `{key}` of shape [1, 1, 768]: expected F32, found F16 in {}",
            path.display()
        )),
        "{e}"
    );
}

#[test]
fn cpu_model_loads_through_the_same_type_and_inspect_names_it() {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/evl-cpu.safetensors");
    let m = EvlModel::load(&ModelFiles::new(config_path("cpu"), &weights))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(m.variant(), "cpu");
    let report = model::inspect(&weights, Some(&config_path("cpu")), None).expect("inspect");
    assert_eq!(report.variant.as_deref(), Some("cpu"));
    assert_eq!(report.parameters, m.num_parameters());
    assert!(matches!(report.strict, Some((_, Ok(())))));
    // against a released config, inspect reports the failure instead of erroring
    let report = model::inspect(&weights, Some(&config_path("lite")), None).expect("inspect");
    let Some((_, Err(e))) = &report.strict else {
        panic!("cpu weights must not load as lite");
    };
    assert!(e.contains("the file looks like `cpu`"), "{e}");
    // a backbone file for the cpu model is a user error, named
    let files = ModelFiles {
        backbone: Some(weights.clone()),
        ..ModelFiles::new(config_path("cpu"), &weights)
    };
    let e = EvlModel::load(&files)
        .err()
        .map(|e: ModelError| e.to_string());
    assert!(e.is_some_and(|e| e.contains("has no DINOv2 backbone")));
}
