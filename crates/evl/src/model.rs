//! One model type for the nodes: the `cpu` variant or the released `lite` / `release` EVL,
//! chosen by the config file, with strict loading of their weight files.
//!
//! Input: a config JSON (`crates/evl/configs/{cpu,lite,release}.json` or a user's), a weights
//! file (efm3d's torch `.pth` checkpoint as released: zip + pickle with its `state_dict`; or
//! safetensors) and, for checkpoints without the DINOv2 weights, a backbone file in the layout
//! the reference loads (`dinov2_vitb14_reg4_pretrain.pth`: keys without the
//! `backbone2d.image_tokenizer.model.model.` prefix). Output: an [`EvlModel`] with the two halves
//! the nodes run ([`EvlModel::lift_volume`] in the lifter, [`EvlModel::forward_volume`] and
//! [`EvlModel::decode`] in the detector and occupancy nodes), or an error naming the file, the
//! first bad key with both shapes or dtypes, and which variant the file looks like.
//! [`inspect`] reports what a weights file holds.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::config::{ConfigError, EncoderConfig, EvlConfig};
use crate::cpu::{CpuEvl, CpuEvlError, HeadSet, InputAblation, LiftedVolume};
use crate::feature_cache::FrameFeatureCache;
use crate::net3d::{HeadsOutput, ObbDetections};
use crate::released::{ReleasedError, ReleasedEvl, VIT_PREFIX, state_dict_spec};
use crate::snippet::{Snippet, VoxelGrid};
use crate::weights::{TensorSpec, WeightStore, WeightsError, rule_tensor};
use egovox_geom::Stream;

/// The configs shipped with the crate, embedded so that a deployed binary can name the variant
/// a weights file belongs to without the source tree.
pub const BUILTIN_CONFIGS: [(&str, &str); 3] = [
    ("cpu", include_str!("../configs/cpu.json")),
    ("lite", include_str!("../configs/lite.json")),
    ("release", include_str!("../configs/release.json")),
];

/// Errors of model loading and inspection.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{}: {what}", path.display())]
    File { path: PathBuf, what: String },
    #[error("model config {}: {source}", path.display())]
    Config { path: PathBuf, source: ConfigError },
    /// A strict-load failure; `looks_like` says which shipped variant the file matches best.
    #[error("{source}{}", looks_like.as_ref().map(|v| format!(" (the file looks like {v})")).unwrap_or_default())]
    Weights {
        source: Box<WeightsError>,
        looks_like: Option<String>,
    },
    #[error(transparent)]
    Cpu(#[from] CpuEvlError),
    #[error(transparent)]
    Released(#[from] ReleasedError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// A shipped config by name, from the embedded copies.
pub fn builtin_config(name: &str) -> Option<EvlConfig> {
    let (_, text) = BUILTIN_CONFIGS.iter().find(|(n, _)| *n == name)?;
    serde_json::from_str(text).ok()
}

/// The on-disk format of a weights file, from its first bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightFormat {
    /// A torch checkpoint (`torch.save`: a zip archive holding a pickle).
    Torch,
    Safetensors,
}

impl WeightFormat {
    pub fn name(self) -> &'static str {
        match self {
            WeightFormat::Torch => "torch checkpoint (zip + pickle)",
            WeightFormat::Safetensors => "safetensors",
        }
    }
}

fn file_err(path: &Path, what: impl Into<String>) -> ModelError {
    ModelError::File {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// Tells a torch zip from a safetensors file (8-byte little-endian header length, then JSON).
pub fn sniff_format(path: &Path) -> Result<WeightFormat, ModelError> {
    let mut f = std::fs::File::open(path).map_err(|e| file_err(path, e.to_string()))?;
    let mut head = [0u8; 9];
    let n = f
        .read(&mut head)
        .map_err(|e| file_err(path, e.to_string()))?;
    if n >= 4 && head[..4] == *b"PK\x03\x04" {
        return Ok(WeightFormat::Torch);
    }
    if n == 9 && head[8] == b'{' {
        return Ok(WeightFormat::Safetensors);
    }
    Err(file_err(
        path,
        format!(
            "neither a torch checkpoint nor safetensors ({n} bytes read, starting {:02x?})",
            &head[..n]
        ),
    ))
}

/// Every tensor of a weights file. Torch checkpoints are read under `state_key` when given
/// (efm3d's checkpoints: `state_dict`), else as a plain state_dict.
pub fn read_tensors(
    path: &Path,
    state_key: Option<&str>,
) -> Result<(WeightFormat, HashMap<String, Tensor>), ModelError> {
    let format = sniff_format(path)?;
    let tensors = match format {
        WeightFormat::Safetensors => candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| file_err(path, format!("cannot read the safetensors file: {e}")))?,
        WeightFormat::Torch => {
            let pairs = candle_core::pickle::read_all_with_key(path, state_key).map_err(|e| {
                let msg = e.to_string();
                match state_key {
                    Some(k) if msg.contains(&format!("key {k} not found")) => file_err(
                        path,
                        format!(
                            "the torch checkpoint has no `{k}` entry (efm3d's checkpoints keep \
                             the model's weights under `{k}`)"
                        ),
                    ),
                    _ => file_err(path, format!("cannot read the torch checkpoint: {msg}")),
                }
            })?;
            pairs.into_iter().collect()
        }
    };
    if tensors.is_empty() {
        return Err(file_err(path, "the file holds no tensors"));
    }
    Ok((format, tensors))
}

/// Where a model's files are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelFiles {
    pub config: PathBuf,
    pub weights: PathBuf,
    /// DINOv2 weights for checkpoints that lack them (released variants only).
    pub backbone: Option<PathBuf>,
}

impl ModelFiles {
    pub fn new(config: impl Into<PathBuf>, weights: impl Into<PathBuf>) -> Self {
        Self {
            config: config.into(),
            weights: weights.into(),
            backbone: None,
        }
    }
}

/// Adds the DINOv2 weights of a backbone file (keys with or without the ViT prefix) to a
/// checkpoint's tensors. An entry of the checkpoint wins over the backbone file's (as in the
/// reference, where the checkpoint is loaded after the pretrained ViT).
pub fn merge_backbone(tensors: &mut HashMap<String, Tensor>, vit: HashMap<String, Tensor>) {
    for (k, t) in vit {
        let key = if k.starts_with(VIT_PREFIX) {
            k
        } else {
            format!("{VIT_PREFIX}.{k}")
        };
        tensors.entry(key).or_insert(t);
    }
}

/// The tensors of the weights file and, when given, the backbone file's.
fn released_tensors(files: &ModelFiles) -> Result<HashMap<String, Tensor>, ModelError> {
    let (_, mut tensors) = read_tensors(&files.weights, Some("state_dict"))?;
    if let Some(bb) = &files.backbone {
        let (_, vit) = read_tensors(bb, None)?;
        merge_backbone(&mut tensors, vit);
    }
    Ok(tensors)
}

/// The state_dict layout (key, shape, dtype) of a config's model.
pub fn config_spec(cfg: &EvlConfig) -> Result<Vec<TensorSpec>, ModelError> {
    match cfg.encoder {
        EncoderConfig::SmallCnn(_) => Ok(CpuEvl::new(cfg, 0)?
            .named_vars()
            .into_iter()
            .map(|(key, v)| TensorSpec {
                key,
                shape: v.dims().to_vec(),
                dtype: DType::F32,
            })
            .collect()),
        EncoderConfig::Dinov2(_) => Ok(state_dict_spec(cfg)?),
    }
}

/// How well a file's tensors match one variant's layout.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct VariantMatch {
    pub variant: String,
    /// Entries whose key and shape are in both.
    pub matching: usize,
    /// Entries the variant has.
    pub expected: usize,
    /// Entries of the file the variant does not have.
    pub extra: usize,
}

impl VariantMatch {
    fn exact(&self) -> bool {
        self.matching == self.expected && self.extra == 0
    }
}

impl std::fmt::Display for VariantMatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "`{}`: {} of its {} entries match{}",
            self.variant,
            self.matching,
            self.expected,
            if self.extra > 0 {
                format!(", {} entries of the file are not in it", self.extra)
            } else {
                String::new()
            }
        )
    }
}

/// Matches of the file's `(key, shape)`s against every shipped variant, best first.
pub fn match_variants(shapes: &BTreeMap<String, Vec<usize>>) -> Vec<VariantMatch> {
    let mut out: Vec<VariantMatch> = BUILTIN_CONFIGS
        .iter()
        .filter_map(|(name, _)| {
            let cfg = builtin_config(name)?;
            let spec = config_spec(&cfg).ok()?;
            let matching = spec
                .iter()
                .filter(|s| shapes.get(&s.key) == Some(&s.shape))
                .count();
            let known: std::collections::HashSet<&str> =
                spec.iter().map(|s| s.key.as_str()).collect();
            let extra = shapes
                .keys()
                .filter(|k| !known.contains(k.as_str()))
                .count();
            Some(VariantMatch {
                variant: name.to_string(),
                matching,
                expected: spec.len(),
                extra,
            })
        })
        .collect();
    // Best: most matching entries relative to the union of both key sets.
    let score = |m: &VariantMatch| m.matching as f64 / (m.expected + m.extra).max(1) as f64;
    out.sort_by(|a, b| score(b).total_cmp(&score(a)));
    out
}

/// The best variant match of a set of tensors, when any entry matches at all.
fn looks_like(tensors: &HashMap<String, Tensor>) -> Option<String> {
    let shapes: BTreeMap<String, Vec<usize>> = tensors
        .iter()
        .map(|(k, t)| (k.clone(), t.dims().to_vec()))
        .collect();
    match_variants(&shapes)
        .into_iter()
        .find(|m| m.matching > 0)
        .map(|m| m.to_string())
}

/// The model the nodes run: the `cpu` variant or the released EVL.
pub enum EvlModel {
    Cpu(Box<CpuEvl>),
    Released(Box<ReleasedEvl>),
}

impl EvlModel {
    /// Loads the model of `files.config` with strict weights (any format of [`read_tensors`]).
    pub fn load(files: &ModelFiles) -> Result<Self, ModelError> {
        let cfg = EvlConfig::load(&files.config).map_err(|source| ModelError::Config {
            path: files.config.clone(),
            source,
        })?;
        Self::from_config(&cfg, files)
    }

    /// [`Self::load`] with the config already read.
    pub fn from_config(cfg: &EvlConfig, files: &ModelFiles) -> Result<Self, ModelError> {
        match cfg.encoder {
            EncoderConfig::SmallCnn(_) => {
                if let Some(bb) = &files.backbone {
                    return Err(file_err(
                        bb,
                        format!("the `{}` model has no DINOv2 backbone to load", cfg.name),
                    ));
                }
                let (_, tensors) = read_tensors(&files.weights, Some("state_dict"))
                    .or_else(|_| read_tensors(&files.weights, None))?;
                let mut model = CpuEvl::new(cfg, 0)?;
                model
                    .set_from(&tensors, "", &files.weights)
                    .map_err(|e| match e {
                        CpuEvlError::Checkpoint { key, what, path } => file_err(
                            &path,
                            format!(
                                "weight `{key}`: {what}{}",
                                looks_like(&tensors)
                                    .map(|v| format!(" (the file looks like {v})"))
                                    .unwrap_or_default()
                            ),
                        ),
                        other => other.into(),
                    })?;
                model.set_inference(true);
                Ok(EvlModel::Cpu(Box::new(model)))
            }
            EncoderConfig::Dinov2(_) => {
                Self::released_from_tensors(cfg, released_tensors(files)?, &files.weights)
            }
        }
    }

    /// The released model of `cfg` from tensors already read (`source` names them in errors).
    pub fn released_from_tensors(
        cfg: &EvlConfig,
        tensors: HashMap<String, Tensor>,
        source: &Path,
    ) -> Result<Self, ModelError> {
        let hint = looks_like(&tensors);
        let store = WeightStore::from_tensors(tensors, source.display().to_string(), &Device::Cpu);
        match ReleasedEvl::load(cfg, &store) {
            Ok(m) => Ok(EvlModel::Released(Box::new(m))),
            Err(ReleasedError::Weights(source)) => Err(ModelError::Weights {
                source: Box::new(source),
                looks_like: hint,
            }),
            Err(e) => Err(e.into()),
        }
    }

    /// The model's configuration.
    pub fn cfg(&self) -> &EvlConfig {
        match self {
            EvlModel::Cpu(m) => &m.cfg,
            EvlModel::Released(m) => &m.cfg,
        }
    }

    /// The config's name (`cpu`, `lite`, `release`, or a user's).
    pub fn variant(&self) -> &str {
        &self.cfg().name
    }

    /// Float scalars of the weights.
    pub fn num_parameters(&self) -> usize {
        match self {
            EvlModel::Cpu(m) => m.num_parameters(),
            EvlModel::Released(m) => m.num_parameters(),
        }
    }

    /// The image streams the model lifts, in config order.
    pub fn streams(&self) -> Vec<Stream> {
        match self {
            EvlModel::Cpu(m) => m.streams(),
            EvlModel::Released(m) => m.streams(),
        }
    }

    /// Channels of the lifted volume (aggregated features + 2 masks).
    pub fn volume_channels(&self) -> usize {
        self.cfg().neck_input_dim()
    }

    /// Sets the decoding's detection threshold.
    pub fn set_det_thresh(&mut self, t: f32) {
        match self {
            EvlModel::Cpu(m) => m.set_det_thresh(t),
            EvlModel::Released(m) => m.set_det_thresh(t),
        }
    }

    /// The first half (lifter node): encoder, lifting and masks into `grid`.
    pub fn lift_volume(
        &self,
        snippet: &Snippet,
        grid: &VoxelGrid,
        ablation: InputAblation,
    ) -> Result<LiftedVolume, ModelError> {
        Ok(match self {
            EvlModel::Cpu(m) => m.lift_volume(snippet, grid, ablation)?,
            EvlModel::Released(m) => m.lift_volume(snippet, grid, ablation)?,
        })
    }

    /// [`Self::lift_volume`] reusing the encoder outputs of frames in `cache` (the cpu model;
    /// the released models encode every frame of every snippet for now).
    pub fn lift_volume_cached(
        &self,
        snippet: &Snippet,
        grid: &VoxelGrid,
        ablation: InputAblation,
        cache: &mut FrameFeatureCache,
    ) -> Result<LiftedVolume, ModelError> {
        Ok(match self {
            EvlModel::Cpu(m) => m.lift_volume_cached(snippet, grid, ablation, Some(cache))?,
            EvlModel::Released(m) => m.lift_volume(snippet, grid, ablation)?,
        })
    }

    /// The second half (detector, occupancy): 3D network and the heads `which` asks for.
    pub fn forward_volume(
        &self,
        volume: &Tensor,
        which: HeadSet,
    ) -> Result<(HeadsOutput, f64, f64), ModelError> {
        Ok(match self {
            EvlModel::Cpu(m) => m.forward_volume(volume, which)?,
            EvlModel::Released(m) => m.forward_volume(volume, which)?,
        })
    }

    /// Heat-map NMS and top-k boxes in the voxel frame.
    pub fn decode(&self, heads: &HeadsOutput) -> Result<(Tensor, Vec<ObbDetections>), ModelError> {
        self.decode_at(heads, None)
    }

    /// [`Self::decode`] at another detection threshold than the config's (when given), so that
    /// nodes sharing one model can each keep their own.
    pub fn decode_at(
        &self,
        heads: &HeadsOutput,
        det_thresh: Option<f32>,
    ) -> Result<(Tensor, Vec<ObbDetections>), ModelError> {
        Ok(match self {
            EvlModel::Cpu(m) => m.decode_at(heads, det_thresh)?,
            EvlModel::Released(m) => m.decode_at(heads, det_thresh)?,
        })
    }
}

/// What [`inspect`] found in a weights file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct WeightsReport {
    pub path: PathBuf,
    pub format: String,
    pub tensors: usize,
    /// Scalars of floating-point tensors.
    pub parameters: usize,
    /// Tensor count per dtype.
    pub dtypes: BTreeMap<String, usize>,
    /// Whether the DINOv2 ViT's weights are in the file.
    pub has_backbone: bool,
    /// Every shipped variant, best match first.
    pub variants: Vec<VariantMatch>,
    /// The variant the file is, when one matches exactly.
    pub variant: Option<String>,
    /// `(config path, Ok or the strict-load error)` when a config was given.
    pub strict: Option<(PathBuf, Result<(), String>)>,
}

impl std::fmt::Display for WeightsReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "file:       {}", self.path.display())?;
        writeln!(f, "format:     {}", self.format)?;
        let dtypes: Vec<String> = self
            .dtypes
            .iter()
            .map(|(d, n)| format!("{n} {d}"))
            .collect();
        writeln!(f, "tensors:    {} ({})", self.tensors, dtypes.join(", "))?;
        writeln!(f, "parameters: {} scalars", self.parameters)?;
        writeln!(
            f,
            "backbone:   {}",
            if self.has_backbone {
                "DINOv2 weights included"
            } else {
                "no DINOv2 weights (give --backbone-weights for lite/release)"
            }
        )?;
        match &self.variant {
            Some(v) => writeln!(f, "variant:    {v} (every key and shape match)")?,
            None => writeln!(f, "variant:    none matches exactly")?,
        }
        for m in &self.variants {
            writeln!(f, "  {m}")?;
        }
        if let Some((cfg, res)) = &self.strict {
            match res {
                Ok(()) => writeln!(f, "strict load against {}: ok", cfg.display())?,
                Err(e) => writeln!(f, "strict load against {}: FAILS: {e}", cfg.display())?,
            }
        }
        Ok(())
    }
}

/// Reads a weights file (and optionally checks it strictly against a config, with a backbone
/// file when given) and reports what it holds.
pub fn inspect(
    weights: &Path,
    config: Option<&Path>,
    backbone: Option<&Path>,
) -> Result<WeightsReport, ModelError> {
    let (format, tensors) =
        read_tensors(weights, Some("state_dict")).or_else(|e| match sniff_format(weights) {
            // a plain state_dict (e.g. the DINOv2 backbone file)
            Ok(WeightFormat::Torch) => read_tensors(weights, None),
            _ => Err(e),
        })?;
    let shapes: BTreeMap<String, Vec<usize>> = tensors
        .iter()
        .map(|(k, t)| (k.clone(), t.dims().to_vec()))
        .collect();
    let mut dtypes = BTreeMap::new();
    let mut parameters = 0;
    for t in tensors.values() {
        *dtypes.entry(format!("{:?}", t.dtype())).or_insert(0) += 1;
        if t.dtype().is_float() {
            parameters += t.elem_count();
        }
    }
    let variants = match_variants(&shapes);
    let variant = variants
        .iter()
        .find(|m| m.exact())
        .map(|m| m.variant.clone());
    let strict = config.map(|c| {
        let files = ModelFiles {
            config: c.to_path_buf(),
            weights: weights.to_path_buf(),
            backbone: backbone.map(Path::to_path_buf),
        };
        (
            c.to_path_buf(),
            EvlModel::load(&files)
                .map(|_| ())
                .map_err(|e| e.to_string()),
        )
    });
    Ok(WeightsReport {
        path: weights.to_path_buf(),
        format: format.name().to_string(),
        tensors: tensors.len(),
        parameters,
        dtypes,
        has_backbone: tensors.keys().any(|k| k.starts_with(VIT_PREFIX)),
        variants,
        variant,
        strict,
    })
}

/// Writes the whole state_dict of a released config with the deterministic weight rule of the
/// reference fixtures (`weights_rule.md`) as safetensors: a full-size checkpoint in efm3d's key
/// layout, for tests and benchmarks (its boxes mean nothing; its FLOPs and memory are real).
pub fn write_rule_weights(cfg: &EvlConfig, out: &Path) -> Result<usize, ModelError> {
    let spec = config_spec(cfg)?;
    if matches!(cfg.encoder, EncoderConfig::SmallCnn(_)) {
        return Err(file_err(
            out,
            "the weight rule describes the released variants (the cpu model trains its own)",
        ));
    }
    let mut tensors = HashMap::with_capacity(spec.len());
    for s in &spec {
        let t =
            rule_tensor(&s.key, &s.shape, &Device::Cpu).map_err(|source| ModelError::Weights {
                source: Box::new(source),
                looks_like: None,
            })?;
        tensors.insert(s.key.clone(), t);
    }
    candle_core::safetensors::save(&tensors, out)
        .map_err(|e| file_err(out, format!("cannot write safetensors: {e}")))?;
    Ok(spec.len())
}
