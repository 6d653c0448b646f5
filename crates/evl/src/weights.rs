//! EVL weights: the deterministic rule generator, the state_dict manifest and strict loading.
//!
//! Inputs: a manifest (`manifest_*.json`: every state_dict key with shape and checksums), a
//! safetensors file, or a torch `.pth` checkpoint (zip + pickle, `state_dict` key).
//! Outputs: candle tensors, addressed by the reference state_dict keys, and `VarBuilder`s over them.
//!
//! API:
//! * [`fnv1a64`], [`splitmix64`], [`rule_u_s`]: the integer hash of `weights_rule.md` §1.
//! * [`WeightRule::for_key`] picks the per-key rule (§2); [`rule_values`] / [`rule_tensor`] generate
//!   a whole tensor (f32, or i64 for `num_batches_tracked`).
//! * [`Manifest::load`] reads a manifest; [`Manifest::specs`] lists `(key, shape, dtype)`.
//! * [`WeightStore`]: a strict key → tensor source (rule-generated lazily, or loaded from
//!   safetensors / `.pth`); [`WeightStore::check_against`] reports the first missing, unexpected
//!   or mis-shaped key; [`WeightStore::var_builder`] gives a candle `VarBuilder` whose `pp` paths
//!   are the state_dict keys.
//!
//! Never: guess a shape, silently skip a key, or accept a tensor whose shape differs from the
//! one requested.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::VarBuilder;
use candle_nn::var_builder::SimpleBackend;
use serde::Deserialize;

/// Errors of weight generation and loading.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid manifest JSON: {source}: {path}")]
    ManifestJson {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("missing weight `{key}` (expected shape {expected:?}) in {source_name}")]
    Missing {
        key: String,
        expected: Vec<usize>,
        source_name: String,
    },
    #[error("unexpected weight `{key}` (shape {found:?}) in {source_name}")]
    Unexpected {
        key: String,
        found: Vec<usize>,
        source_name: String,
    },
    #[error(
        "shape mismatch for weight `{key}`: expected {expected:?}, found {found:?} in {source_name}"
    )]
    ShapeMismatch {
        key: String,
        expected: Vec<usize>,
        found: Vec<usize>,
        source_name: String,
    },
    #[error(
        "dtype mismatch for weight `{key}` of shape {shape:?}: expected {expected:?}, found {found:?} in {source_name}"
    )]
    DtypeMismatch {
        key: String,
        shape: Vec<usize>,
        expected: DType,
        found: DType,
        source_name: String,
    },
    #[error("cannot load {path}: {source}")]
    Load {
        path: PathBuf,
        source: candle_core::Error,
    },
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// FNV-1a 64-bit hash of the UTF-8 bytes of `key`.
pub fn fnv1a64(key: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in key.as_bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// splitmix64 finaliser (one call per element, not a stream).
#[inline(always)]
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// `(u, s)` of element `i` of the key with hash `key_hash`: u in [0, 1), s = 2u - 1, both exact f32.
#[inline(always)]
pub fn rule_u_s(key_hash: u64, i: u64) -> (f32, f32) {
    let m = splitmix64(key_hash ^ i) >> 40;
    // m < 2^24, so the conversion and the scaling by 2^-24 are exact.
    let u = m as f32 * (1.0 / 16_777_216.0);
    (u, 2.0 * u - 1.0)
}

/// The per-key value rule of `weights_rule.md` §2 (first matching row wins).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeightRule {
    /// int64 scalar, value 0.
    NumBatchesTracked,
    /// `s * 0.1`.
    BnRunningMean,
    /// `u * 0.5 + 1`.
    BnRunningVar,
    /// `s * 0.1 + 0.5`.
    LayerscaleGamma,
    /// `s * 0.5`.
    VitTokenOrPosEmbed,
    /// `s * 0.1`.
    Bias,
    /// `s * 0.1 + 1`.
    NormWeight,
    /// `s * sqrt(3 / fan_in)` for nn.Linear weights.
    LinearWeight { a: f32 },
    /// `s * sqrt(3 / fan_in)` for Conv2d/ConvTranspose2d/Conv3d weights.
    ConvWeight { a: f32 },
}

impl WeightRule {
    /// The rule of `key` with tensor shape `shape`, or `None` when no row matches.
    pub fn for_key(key: &str, shape: &[usize]) -> Option<Self> {
        let suffix = key.rsplit('.').next().unwrap_or(key);
        let lecun = || {
            let numel: usize = shape.iter().product();
            let fan_in = numel / shape[0].max(1);
            // sqrt in f64, rounded once to f32 (weights_rule.md §2).
            (3.0f64 / fan_in as f64).sqrt() as f32
        };
        Some(match suffix {
            "num_batches_tracked" => Self::NumBatchesTracked,
            "running_mean" => Self::BnRunningMean,
            "running_var" => Self::BnRunningVar,
            "gamma" => Self::LayerscaleGamma,
            "cls_token" | "register_tokens" | "mask_token" | "pos_embed" => {
                Self::VitTokenOrPosEmbed
            }
            "bias" => Self::Bias,
            "weight" => match shape.len() {
                1 => Self::NormWeight,
                2 => Self::LinearWeight { a: lecun() },
                n if n >= 3 => Self::ConvWeight { a: lecun() },
                _ => return None,
            },
            _ => return None,
        })
    }

    /// The manifest's `rule` name of this row.
    pub fn name(&self) -> &'static str {
        match self {
            Self::NumBatchesTracked => "num_batches_tracked",
            Self::BnRunningMean => "bn_running_mean",
            Self::BnRunningVar => "bn_running_var",
            Self::LayerscaleGamma => "layerscale_gamma",
            Self::VitTokenOrPosEmbed => "vit_token_or_pos_embed",
            Self::Bias => "bias",
            Self::NormWeight => "norm_weight",
            Self::LinearWeight { .. } => "linear_weight",
            Self::ConvWeight { .. } => "conv_weight",
        }
    }

    /// `(use_u_as_base, A, B)`; `None` for the integer rule.
    fn affine(&self) -> Option<(bool, f32, Option<f32>)> {
        const TENTH: f32 = 0.1; // 0x3dcccccd
        match *self {
            Self::NumBatchesTracked => None,
            Self::BnRunningMean | Self::Bias => Some((false, TENTH, None)),
            Self::BnRunningVar => Some((true, 0.5, Some(1.0))),
            Self::LayerscaleGamma => Some((false, TENTH, Some(0.5))),
            Self::VitTokenOrPosEmbed => Some((false, 0.5, None)),
            Self::NormWeight => Some((false, TENTH, Some(1.0))),
            Self::LinearWeight { a } | Self::ConvWeight { a } => Some((false, a, None)),
        }
    }
}

/// Values of one rule-generated tensor.
#[derive(Debug, Clone, PartialEq)]
pub enum RuleValues {
    F32(Vec<f32>),
    I64(Vec<i64>),
}

/// Fills `out[j]` with the rule value of flat index `start + j`.
fn fill_affine(out: &mut [f32], key_hash: u64, start: u64, use_u: bool, a: f32, b: Option<f32>) {
    for (j, o) in out.iter_mut().enumerate() {
        let (u, s) = rule_u_s(key_hash, start + j as u64);
        let base = if use_u { u } else { s };
        // Two separately rounded f32 operations, no FMA (weights_rule.md §2).
        let v = base * a;
        *o = match b {
            Some(b) => v + b,
            None => v,
        };
    }
}

/// Generates every element of `key` (shape `shape`) with the rule; `None` if no rule matches.
pub fn rule_values(key: &str, shape: &[usize]) -> Option<RuleValues> {
    let rule = WeightRule::for_key(key, shape)?;
    let numel: usize = shape.iter().product();
    let Some((use_u, a, b)) = rule.affine() else {
        return Some(RuleValues::I64(vec![0; numel]));
    };
    let key_hash = fnv1a64(key);
    let mut out = vec![0f32; numel];
    // Large tensors (the ViT has 86 M values) are split over the available cores.
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    if numel >= 1 << 20 && threads > 1 {
        let chunk = numel.div_ceil(threads);
        std::thread::scope(|scope| {
            for (c, part) in out.chunks_mut(chunk).enumerate() {
                scope.spawn(move || fill_affine(part, key_hash, (c * chunk) as u64, use_u, a, b));
            }
        });
    } else {
        fill_affine(&mut out, key_hash, 0, use_u, a, b);
    }
    Some(RuleValues::F32(out))
}

/// The rule-generated tensor of `key` on `device` (f32, or i64 for `num_batches_tracked`).
pub fn rule_tensor(key: &str, shape: &[usize], device: &Device) -> Result<Tensor, WeightsError> {
    let values = rule_values(key, shape).ok_or_else(|| WeightsError::Missing {
        key: key.to_string(),
        expected: shape.to_vec(),
        source_name: "the weight rule (no rule row matches this key)".to_string(),
    })?;
    let t = match values {
        RuleValues::F32(v) => Tensor::from_vec(v, shape, device)?,
        RuleValues::I64(v) => Tensor::from_vec(v, shape, device)?,
    };
    Ok(t)
}

/// One state_dict entry of a manifest.
#[derive(Debug, Clone, Deserialize)]
pub struct ManifestEntry {
    pub key: String,
    pub shape: Vec<usize>,
    pub dtype: String,
    /// `parameter` or `buffer`.
    pub kind: String,
    pub numel: usize,
    /// Absent for buffers.
    #[serde(default)]
    pub requires_grad: bool,
    pub rule: String,
    #[serde(rename = "rule_A_f32")]
    pub rule_a_f32: Option<f32>,
    #[serde(rename = "rule_B_f32")]
    pub rule_b_f32: Option<f32>,
    pub fan_in: Option<f64>,
    /// Checksums of the generated values (absent for the int64 scalars, see `gen_values`).
    pub gen_sum_f64: Option<f64>,
    #[serde(default)]
    pub gen_first4: Vec<f64>,
    pub gen_last: Option<f64>,
    /// All values, for tiny tensors (`num_batches_tracked`).
    pub gen_values: Option<Vec<f64>>,
}

/// A `manifest_*.json`: every state_dict entry of one EVL configuration, in order.
#[derive(Debug, Clone, Deserialize)]
pub struct Manifest {
    /// The reference config file the manifest was made from.
    pub config: String,
    #[serde(rename = "voxel_size_DHW")]
    pub voxel_size_dhw: [usize; 3],
    pub voxel_extent: [f64; 6],
    pub lifter_out_dim: usize,
    pub neck_input_channels: usize,
    pub num_classes: usize,
    pub state_dict: Vec<ManifestEntry>,
}

/// The expected key, shape and dtype of one tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorSpec {
    pub key: String,
    pub shape: Vec<usize>,
    pub dtype: DType,
}

impl Manifest {
    /// Reads and parses a manifest JSON file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, WeightsError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| WeightsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| WeightsError::ManifestJson {
            path: path.to_path_buf(),
            source,
        })
    }

    /// `(key, shape, dtype)` of every entry, in state_dict order.
    pub fn specs(&self) -> Vec<TensorSpec> {
        self.state_dict
            .iter()
            .map(|e| TensorSpec {
                key: e.key.clone(),
                shape: e.shape.clone(),
                dtype: if e.dtype == "int64" {
                    DType::I64
                } else {
                    DType::F32
                },
            })
            .collect()
    }

    /// The entry of `key`, if present.
    pub fn entry(&self, key: &str) -> Option<&ManifestEntry> {
        self.state_dict.iter().find(|e| e.key == key)
    }
}

/// Where a [`WeightStore`] takes its tensors from.
#[derive(Clone)]
enum StoreData {
    /// Generated on demand from the rule (the 86 M ViT values would cost 350 MB to keep twice).
    Rule(Arc<BTreeMap<String, TensorSpec>>),
    /// Loaded eagerly from a file.
    Loaded(Arc<HashMap<String, Tensor>>),
}

/// A strict key → tensor source, by reference state_dict key.
#[derive(Clone)]
pub struct WeightStore {
    data: StoreData,
    source_name: String,
    device: Device,
}

impl WeightStore {
    /// Rule-generated weights for every entry of `manifest`, created lazily on `device`.
    pub fn from_rule(manifest: &Manifest, device: &Device) -> Self {
        let specs = manifest
            .specs()
            .into_iter()
            .map(|s| (s.key.clone(), s))
            .collect();
        Self {
            data: StoreData::Rule(Arc::new(specs)),
            source_name: format!("the weight rule for {}", manifest.config),
            device: device.clone(),
        }
    }

    /// Tensors of a safetensors file (all keys, as stored).
    pub fn from_safetensors(path: impl AsRef<Path>, device: &Device) -> Result<Self, WeightsError> {
        let path = path.as_ref();
        let tensors =
            candle_core::safetensors::load(path, device).map_err(|source| WeightsError::Load {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self::from_tensors(
            tensors,
            path.display().to_string(),
            device,
        ))
    }

    /// Tensors of a torch `.pth` checkpoint; `state_key` selects a dict entry (e.g. `state_dict`).
    pub fn from_pth(
        path: impl AsRef<Path>,
        state_key: Option<&str>,
        device: &Device,
    ) -> Result<Self, WeightsError> {
        let path = path.as_ref();
        let load_err = |source| WeightsError::Load {
            path: path.to_path_buf(),
            source,
        };
        let pairs = candle_core::pickle::read_all_with_key(path, state_key).map_err(load_err)?;
        let mut tensors = HashMap::with_capacity(pairs.len());
        for (k, t) in pairs {
            tensors.insert(k, t.to_device(device)?);
        }
        Ok(Self::from_tensors(
            tensors,
            path.display().to_string(),
            device,
        ))
    }

    /// Wraps already loaded tensors; `source_name` appears in error messages.
    pub fn from_tensors(
        tensors: HashMap<String, Tensor>,
        source_name: impl Into<String>,
        device: &Device,
    ) -> Self {
        Self {
            data: StoreData::Loaded(Arc::new(tensors)),
            source_name: source_name.into(),
            device: device.clone(),
        }
    }

    /// What the store reads from (a path or the rule), as used in error messages.
    pub fn source_name(&self) -> &str {
        &self.source_name
    }

    /// All keys with their shapes, sorted by key.
    pub fn shapes(&self) -> BTreeMap<String, Vec<usize>> {
        match &self.data {
            StoreData::Rule(specs) => specs
                .iter()
                .map(|(k, s)| (k.clone(), s.shape.clone()))
                .collect(),
            StoreData::Loaded(ts) => ts
                .iter()
                .map(|(k, t)| (k.clone(), t.dims().to_vec()))
                .collect(),
        }
    }

    /// Whether `key` is present.
    pub fn contains(&self, key: &str) -> bool {
        match &self.data {
            StoreData::Rule(specs) => specs.contains_key(key),
            StoreData::Loaded(ts) => ts.contains_key(key),
        }
    }

    /// The tensor of `key`, which must have shape `expected` (stored dtype).
    pub fn get(&self, key: &str, expected: &[usize]) -> Result<Tensor, WeightsError> {
        let missing = || WeightsError::Missing {
            key: key.to_string(),
            expected: expected.to_vec(),
            source_name: self.source_name.clone(),
        };
        let mismatch = |found: &[usize]| WeightsError::ShapeMismatch {
            key: key.to_string(),
            expected: expected.to_vec(),
            found: found.to_vec(),
            source_name: self.source_name.clone(),
        };
        match &self.data {
            StoreData::Rule(specs) => {
                let spec = specs.get(key).ok_or_else(missing)?;
                if spec.shape != expected {
                    return Err(mismatch(&spec.shape));
                }
                rule_tensor(key, &spec.shape, &self.device)
            }
            StoreData::Loaded(ts) => {
                let t = ts.get(key).ok_or_else(missing)?;
                if t.dims() != expected {
                    return Err(mismatch(t.dims()));
                }
                Ok(t.clone())
            }
        }
    }

    /// The stored dtype of `key` (the rule's: I64 for `num_batches_tracked`, else F32).
    pub fn dtype(&self, key: &str) -> Option<DType> {
        match &self.data {
            StoreData::Rule(specs) => specs.get(key).map(|s| s.dtype),
            StoreData::Loaded(ts) => ts.get(key).map(|t| t.dtype()),
        }
    }

    /// Strict check against the expected entries (torch `strict=True`): the first mis-shaped
    /// or mis-typed entry in `expected` order (what tells a checkpoint of another variant
    /// apart), else the first missing one, else the first unexpected key (sorted). A float16 or
    /// bfloat16 tensor where float32 is expected is refused rather than silently widened.
    pub fn check_against(&self, expected: &[TensorSpec]) -> Result<(), WeightsError> {
        let found = self.shapes();
        for spec in expected {
            let Some(shape) = found.get(&spec.key) else {
                continue;
            };
            if *shape != spec.shape {
                return Err(WeightsError::ShapeMismatch {
                    key: spec.key.clone(),
                    expected: spec.shape.clone(),
                    found: shape.clone(),
                    source_name: self.source_name.clone(),
                });
            }
            let dtype = self.dtype(&spec.key).unwrap_or(spec.dtype);
            if dtype != spec.dtype {
                return Err(WeightsError::DtypeMismatch {
                    key: spec.key.clone(),
                    shape: shape.clone(),
                    expected: spec.dtype,
                    found: dtype,
                    source_name: self.source_name.clone(),
                });
            }
        }
        if let Some(spec) = expected.iter().find(|s| !found.contains_key(&s.key)) {
            return Err(WeightsError::Missing {
                key: spec.key.clone(),
                expected: spec.shape.clone(),
                source_name: self.source_name.clone(),
            });
        }
        let wanted: std::collections::HashSet<&str> =
            expected.iter().map(|s| s.key.as_str()).collect();
        if let Some((key, shape)) = found.iter().find(|(k, _)| !wanted.contains(k.as_str())) {
            return Err(WeightsError::Unexpected {
                key: key.clone(),
                found: shape.clone(),
                source_name: self.source_name.clone(),
            });
        }
        Ok(())
    }

    /// A candle `VarBuilder` over this store (tensors converted to `dtype`); module code addresses
    /// weights with `vb.pp("backbone2d").pp(...)` exactly as the reference state_dict keys.
    pub fn var_builder(&self, dtype: DType) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self.clone()), dtype, self.device.clone())
    }
}

impl SimpleBackend for WeightStore {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let t = WeightStore::get(self, name, s.dims()).map_err(candle_core::Error::wrap)?;
        t.to_device(dev)?.to_dtype(dtype)
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let t = match &self.data {
            StoreData::Rule(specs) => {
                let spec = specs.get(name).ok_or_else(|| {
                    candle_core::Error::wrap(WeightsError::Missing {
                        key: name.to_string(),
                        expected: vec![],
                        source_name: self.source_name.clone(),
                    })
                })?;
                rule_tensor(name, &spec.shape, dev).map_err(candle_core::Error::wrap)?
            }
            StoreData::Loaded(ts) => ts
                .get(name)
                .ok_or_else(|| {
                    candle_core::Error::wrap(WeightsError::Missing {
                        key: name.to_string(),
                        expected: vec![],
                        source_name: self.source_name.clone(),
                    })
                })?
                .clone(),
        };
        t.to_device(dev)?.to_dtype(dtype)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.contains(name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hash_self_checks() {
        assert_eq!(fnv1a64(""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64("a"), 0xaf63dc4c8601ec8c);
        assert_eq!(splitmix64(0), 0xe220a8397b1dcdaf);
    }

    #[test]
    fn worked_examples_bit_exact() {
        let key = "backbone2d.image_tokenizer.model.model.blocks.0.attn.qkv.weight";
        assert_eq!(fnv1a64(key), 0x63e843d7ef044c4e);
        let RuleValues::F32(v) = rule_values(key, &[2304, 768]).expect("rule") else {
            panic!("f32 expected");
        };
        let bits: Vec<u32> = v[..4].iter().map(|x| x.to_bits()).collect();
        assert_eq!(bits, [0xbc323be8, 0x3bc6ebd0, 0xbd3464fa, 0x3d169854]);

        let key = "neck.block1.inv_bottles.0.norm.running_var";
        let RuleValues::F32(v) = rule_values(key, &[64]).expect("rule") else {
            panic!("f32 expected");
        };
        let bits: Vec<u32> = v[..4].iter().map(|x| x.to_bits()).collect();
        assert_eq!(bits, [0x3fb27e26, 0x3f821335, 0x3fb983d3, 0x3f8255fc]);

        let key = "cent_head.conv1.weight";
        let rule = WeightRule::for_key(key, &[256, 64, 3, 3, 3]).expect("rule");
        assert_eq!(
            rule,
            WeightRule::ConvWeight {
                a: f32::from_bits(0x3d2aaaab)
            }
        );
        let RuleValues::F32(v) = rule_values(key, &[256, 64, 3, 3, 3]).expect("rule") else {
            panic!("f32 expected");
        };
        let bits: Vec<u32> = v[..4].iter().map(|x| x.to_bits()).collect();
        assert_eq!(bits, [0xbd25488c, 0xbc8ea703, 0xbbac2120, 0xbc4402b0]);

        let key = "backbone2d.image_tokenizer.model.model.blocks.3.ls1.gamma";
        let RuleValues::F32(v) = rule_values(key, &[768]).expect("rule") else {
            panic!("f32 expected");
        };
        let bits: Vec<u32> = v[..4].iter().map(|x| x.to_bits()).collect();
        assert_eq!(bits, [0x3eec33a8, 0x3edf910e, 0x3ee71243, 0x3ee6d9fe]);

        let RuleValues::F32(v) = rule_values("occ_head.bn1.weight", &[256]).expect("rule") else {
            panic!("f32 expected");
        };
        let bits: Vec<u32> = v[..4].iter().map(|x| x.to_bits()).collect();
        assert_eq!(bits, [0x3f6c73d6, 0x3f688381, 0x3f83698d, 0x3f8bbd03]);
    }

    #[test]
    fn strict_errors_name_key_and_shapes() {
        let dev = Device::Cpu;
        let mut ts = HashMap::new();
        ts.insert(
            "a.weight".to_string(),
            Tensor::zeros((2, 3), DType::F32, &dev).expect("zeros"),
        );
        ts.insert(
            "extra".to_string(),
            Tensor::zeros(4, DType::F32, &dev).expect("zeros"),
        );
        let store = WeightStore::from_tensors(ts, "test.safetensors", &dev);
        let spec = |k: &str, s: &[usize]| TensorSpec {
            key: k.to_string(),
            shape: s.to_vec(),
            dtype: DType::F32,
        };
        let err = store
            .check_against(&[spec("a.weight", &[3, 2])])
            .expect_err("mismatch");
        assert_eq!(
            err.to_string(),
            "shape mismatch for weight `a.weight`: expected [3, 2], found [2, 3] in test.safetensors"
        );
        let err = store
            .check_against(&[spec("a.weight", &[2, 3]), spec("b.bias", &[3])])
            .expect_err("missing");
        assert!(
            err.to_string().starts_with("missing weight `b.bias`"),
            "{err}"
        );
        let err = store
            .check_against(&[spec("a.weight", &[2, 3])])
            .expect_err("unexpected");
        assert!(
            err.to_string().starts_with("unexpected weight `extra`"),
            "{err}"
        );

        let vb = store.var_builder(DType::F32);
        let err = vb.pp("a").get((3, 2), "weight").expect_err("vb mismatch");
        assert!(
            err.to_string()
                .contains("`a.weight`: expected [3, 2], found [2, 3]"),
            "{err}"
        );
    }
}
