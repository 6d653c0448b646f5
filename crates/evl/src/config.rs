//! EVL model configuration: 2D encoder, upsampler, lifter grid, 3D neck, heads and decoding.
//!
//! Input: a JSON file (`crates/evl/configs/{release,lite}.json`; the reference's
//! `evl_inf.yaml` / `evl_inf_desktop.yaml` values). Output: a validated [`EvlConfig`].
//! The encoder is an enum so that models other than DINOv2 (e.g. a small CNN for CPU
//! inference) are described by the same file format. Unknown fields are rejected, so a typo
//! in a config never silently falls back to a default.

use std::path::{Path, PathBuf};

use egovox_geom::Stream;
use serde::{Deserialize, Serialize};

/// Errors of config loading.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid EVL config: {source}: {path}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("invalid EVL config `{name}`: {what}")]
    Invalid { name: String, what: String },
}

/// The complete EVL configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvlConfig {
    /// Short name, e.g. `release` or `lite`.
    pub name: String,
    /// Input image side (px) the model is run at (ATEK RGB: 240).
    pub image_size: usize,
    pub encoder: EncoderConfig,
    pub upsampler: UpsamplerConfig,
    pub lifter: LifterConfig,
    pub neck: NeckConfig,
    pub heads: HeadsConfig,
    pub decoding: DecodingConfig,
    /// How the lifted samples of all frames are reduced (released code: mean).
    #[serde(default)]
    pub aggregation: Aggregation,
    /// Image streams the model lifts (released code: RGB only; the paper: RGB + both SLAM).
    #[serde(default = "default_streams")]
    pub streams: Vec<Stream>,
}

/// Reduction over the frames of all streams of the per-voxel samples (masked by validity).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Aggregation {
    /// Masked mean: F channels (released EVL).
    #[default]
    Mean,
    /// Masked mean and standard deviation: 2F channels (the paper's best ablation).
    MeanStd,
}

fn default_streams() -> Vec<Stream> {
    vec![Stream::Rgb]
}

/// The 2D image encoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EncoderConfig {
    /// DINOv2 ViT with registers (released EVL: ViT-B/14, 4 registers, frozen).
    Dinov2(Dinov2Config),
    /// A small strided CNN producing one feature map (for CPU inference; no reference weights).
    SmallCnn(SmallCnnConfig),
}

/// DINOv2 ViT hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dinov2Config {
    pub patch_size: usize,
    pub embed_dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: f64,
    pub num_register_tokens: usize,
    /// Image side the position embedding was trained for (518 -> 37x37 grid).
    pub pretrain_image_size: usize,
    /// 0-based blocks whose (final-LayerNorm'd) patch tokens are returned (blocks 3/6/9/12).
    pub out_blocks: Vec<usize>,
    pub layer_norm_eps: f64,
    /// Rotate images 90 deg clockwise before the ViT and the features back after (Aria RGB is
    /// stored sideways).
    pub rotate_90_cw: bool,
    /// ImageNet normalisation applied after resizing.
    pub norm_mean: [f32; 3],
    pub norm_std: [f32; 3],
    /// Whether the encoder weights are frozen during training.
    pub frozen: bool,
}

/// A small CNN encoder: `channels.len()` stride-2 3x3 conv + ReLU stages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmallCnnConfig {
    pub channels: Vec<usize>,
    pub out_dim: usize,
    pub norm_mean: [f32; 3],
    pub norm_std: [f32; 3],
}

/// The 2D feature upsampler in front of the lifter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum UpsamplerConfig {
    /// DPT head (reference `DPTOri`): 4 levels of `hidden_dim`, output `out_dim` at 16x tokens.
    Dpt { hidden_dim: usize, out_dim: usize },
    /// No upsampler: the encoder output is lifted directly (reference `head_type: none`).
    None,
}

/// How the free-space mask samples each ray.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FreeSpaceMode {
    /// Deterministic samples at `linspace(0, 1, n)` of the ray segment (what the fixtures use).
    Uniform,
    /// The reference default: each sample but the last jittered by `rand * range / n`.
    Random,
}

/// Voxel grid and lifting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LifterConfig {
    /// Voxels along (D, H, W) = (z, y, x).
    pub voxel_size_dhw: [usize; 3],
    /// `[x_min, x_max, y_min, y_max, z_min, z_max]` in the voxel frame, metres.
    pub voxel_extent: [f64; 6],
    /// Samples per free-space ray.
    pub free_space_samples: usize,
    pub free_space_mode: FreeSpaceMode,
    /// Seed of the random free-space mode.
    pub free_space_seed: u64,
    /// Ray segment bounds of the free-space sampling (m).
    pub free_space_d_near: f64,
    pub free_space_d_far: f64,
    /// Point counts are clamped to this before normalising (reference: 50).
    pub max_points_per_voxel: usize,
}

/// 3D inverted-bottleneck FPN neck.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NeckConfig {
    /// Stage widths after the input (released code hard-codes [64, 96, 128, 160]).
    pub widths: Vec<usize>,
    /// Output channels (== widths[0]).
    pub out_dim: usize,
    pub expansion: usize,
}

/// Dense 3D heads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsConfig {
    pub hidden_dim: usize,
    pub num_classes: usize,
    /// Initial bias of the centerness head (reference: -5).
    pub centerness_bias_init: f64,
}

/// Box decoding and post-processing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecodingConfig {
    pub det_thresh: f64,
    pub top_k: usize,
    /// Splat sigma in voxels; the NMS radius is `splat_sigma + 1` when `nms_radius` is unset.
    pub splat_sigma: usize,
    /// Box sizes are `size_min + size_range * sigmoid` (m).
    pub size_min: f64,
    pub size_range: f64,
    /// Yaw is `yaw_max * tanh` (rad).
    pub yaw_max: f64,
}

impl EvlConfig {
    /// Reads, parses and validates a config JSON file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let cfg: Self = serde_json::from_str(&text).map_err(|source| ConfigError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config shipped in `crates/evl/configs/<name>.json`.
    pub fn builtin(name: &str) -> Result<Self, ConfigError> {
        Self::load(Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("configs/{name}.json")))
    }

    fn invalid(&self, what: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            name: self.name.clone(),
            what: what.into(),
        }
    }

    /// Checks the relations the model relies on (cubic voxels, divisible sizes, channel counts).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let [d, h, w] = self.lifter.voxel_size_dhw;
        if d == 0 || h == 0 || w == 0 {
            return Err(self.invalid("voxel_size_dhw must be positive"));
        }
        let e = self.lifter.voxel_extent;
        let (vx, vy, vz) = (
            (e[1] - e[0]) / w as f64,
            (e[3] - e[2]) / h as f64,
            (e[5] - e[4]) / d as f64,
        );
        // Reference Lifter asserts cubic voxels to 1e-5.
        if (vx - vy).abs() >= 1e-5 || (vx - vz).abs() >= 1e-5 || vx <= 0.0 {
            return Err(self.invalid(format!("voxels must be cubes, got {vx}x{vy}x{vz} m")));
        }
        if let EncoderConfig::Dinov2(v) = &self.encoder {
            if v.num_heads == 0 || v.embed_dim % v.num_heads != 0 {
                return Err(self.invalid("embed_dim must be a multiple of num_heads"));
            }
            if v.patch_size == 0 || v.pretrain_image_size % v.patch_size != 0 {
                return Err(self.invalid("pretrain_image_size must be a multiple of patch_size"));
            }
            if let Some(&b) = v.out_blocks.iter().find(|&&b| b >= v.depth) {
                return Err(self.invalid(format!("out block {b} >= depth {}", v.depth)));
            }
            if matches!(self.upsampler, UpsamplerConfig::Dpt { .. }) && v.out_blocks.len() != 4 {
                return Err(self.invalid("the DPT upsampler needs exactly 4 out_blocks"));
            }
        }
        if self.streams.first() != Some(&Stream::Rgb) {
            return Err(self.invalid("streams must start with `rgb` (the voxel grid's anchor)"));
        }
        if self.neck.widths.first() != Some(&self.neck.out_dim) {
            return Err(self.invalid("neck.out_dim must equal neck.widths[0]"));
        }
        Ok(())
    }

    /// Voxel side length (m).
    pub fn voxel_m(&self) -> f64 {
        let e = self.lifter.voxel_extent;
        (e[1] - e[0]) / self.lifter.voxel_size_dhw[2] as f64
    }

    /// Channels of the lifted 2D features (per voxel, before the two mask channels).
    pub fn lifted_feature_dim(&self) -> usize {
        match (&self.upsampler, &self.encoder) {
            (UpsamplerConfig::Dpt { out_dim, .. }, _) => *out_dim,
            (UpsamplerConfig::None, EncoderConfig::Dinov2(v)) => v.embed_dim,
            (UpsamplerConfig::None, EncoderConfig::SmallCnn(c)) => c.out_dim,
        }
    }

    /// Channels of the aggregated features (F for the mean, 2F for mean and std).
    pub fn aggregated_feature_dim(&self) -> usize {
        match self.aggregation {
            Aggregation::Mean => self.lifted_feature_dim(),
            Aggregation::MeanStd => 2 * self.lifted_feature_dim(),
        }
    }

    /// Channels of the neck input: aggregated features + point mask + free-space mask.
    pub fn neck_input_dim(&self) -> usize {
        self.aggregated_feature_dim() + 2
    }

    /// NMS radius in voxels (reference: `max(1, int(0.12 / voxel_m)) + 1`).
    pub fn nms_radius(&self) -> usize {
        ((0.12 / self.voxel_m()) as usize).max(1) + 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_configs_load_and_match_manifest_facts() {
        let lite = EvlConfig::builtin("lite").expect("lite");
        assert_eq!(lite.lifter.voxel_size_dhw, [48, 48, 48]);
        assert_eq!(lite.neck_input_dim(), 34);
        assert_eq!(lite.nms_radius(), 2);
        let release = EvlConfig::builtin("release").expect("release");
        assert_eq!(release.lifter.voxel_size_dhw, [96, 96, 96]);
        assert_eq!(release.neck_input_dim(), 66);
        assert_eq!(release.nms_radius(), 3);
        assert_eq!(lite.encoder, release.encoder);
    }

    #[test]
    fn unknown_field_is_rejected() {
        let mut v: serde_json::Value =
            serde_json::to_value(EvlConfig::builtin("lite").expect("lite")).expect("to json");
        v["lifter"]["voxel_sizes"] = serde_json::json!(3);
        let err = serde_json::from_value::<EvlConfig>(v).expect_err("unknown field");
        assert!(err.to_string().contains("voxel_sizes"), "{err}");
    }
}
