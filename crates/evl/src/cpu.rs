//! The `cpu` EVL variant: a small CNN trained from scratch, lifting of one or more streams into
//! the RGB-anchored grid, a narrow 3D U-Net, and the released heads and decoding.
//!
//! Input: a [`Snippet`] (images of the configured streams, cameras, poses, points) and the
//! [`VoxelGrid`] to lift into. Output ([`CpuForward`]): the network input `(1, F'+2, D, H, W)`
//! (mean or mean+std features, point mask, free-space mask), the four heads ([`HeadsOutput`],
//! released activations) and per-stage times; [`CpuEvl::decode`] is the released NMS + top-k.
//! Parameters live in one `VarMap`, initialised from a seed, saved/loaded as strict safetensors.
//! Norms are GroupNorm: training uses one snippet per step, so batch statistics would be one
//! sample's anyway; train and eval then behave identically, with no running statistics.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::config::{Aggregation, EncoderConfig, EvlConfig, UpsamplerConfig};
use crate::feature_cache::FrameFeatureCache;
use crate::lifter::{Lifter, voxel_centres};
use crate::net3d::{DecodeConfig, HeadActivation, HeadsOutput, ObbDetections, simple_nms3d};
use crate::snippet::{Snippet, VoxelGrid};
use crate::weights::fnv1a64;
use egovox_geom::Stream;
use egovox_geom::{CameraTw, PoseTw};
use egovox_ops::{
    Conv3dConfig, accumulate_frame_samples, bilinear_sample_2d, channel_affine, conv3d,
    upsample_trilinear3d_x2,
};

/// `sqrt(var + eps)`: keeps the std's gradient finite where all samples agree.
const STD_EPS: f64 = 1e-4;
const NORM_EPS: f64 = 1e-5;

/// Errors of the cpu model.
#[derive(Debug, thiserror::Error)]
pub enum CpuEvlError {
    #[error("invalid cpu EVL config `{name}`: {what}")]
    Config { name: String, what: String },
    #[error("model input: {0}")]
    Input(String),
    /// A checkpoint does not match the model; `key` is the first bad key in sorted order.
    #[error("checkpoint key `{key}`: {what}: {}", path.display())]
    Checkpoint {
        key: String,
        what: String,
        path: PathBuf,
    },
    #[error("cannot read or write the checkpoint ({source}): {}", path.display())]
    Io {
        path: PathBuf,
        source: candle_core::Error,
    },
    #[error(transparent)]
    Snippet(#[from] crate::snippet::SnippetError),
    #[error(transparent)]
    Net3d(#[from] crate::net3d::Net3dError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Seeded parameter creation into a `VarMap`; each key gets its own random stream (seeded by
/// the key's hash), so values do not depend on construction order.
struct Params<'a> {
    map: &'a VarMap,
    seed: u64,
}

/// How a parameter is initialised.
#[derive(Clone, Copy)]
enum Init {
    /// Kaiming normal for ReLU networks: N(0, 2 / fan_in).
    Kaiming {
        fan_in: usize,
    },
    /// PyTorch's default conv init, `std = 1 / sqrt(3 fan_in)`, for the heads' output layers
    /// (so the centerness starts near its bias, sigmoid(-5)).
    Default {
        fan_in: usize,
    },
    Const(f32),
}

impl Params<'_> {
    fn get(&self, name: &str, shape: &[usize], init: Init) -> Result<Tensor, CpuEvlError> {
        let n: usize = shape.iter().product();
        let data: Vec<f32> = match init {
            Init::Const(v) => vec![v; n],
            Init::Kaiming { fan_in } | Init::Default { fan_in } => {
                let gain = if matches!(init, Init::Kaiming { .. }) {
                    2.0
                } else {
                    1.0 / 3.0
                };
                let std = (gain / fan_in.max(1) as f64).sqrt();
                let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ fnv1a64(name));
                (0..n)
                    .map(|_| {
                        // Box-Muller; one normal per draw keeps the stream simple.
                        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
                        let u2: f64 = rng.random();
                        let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                        (z * std) as f32
                    })
                    .collect()
            }
        };
        let var = Var::from_tensor(&Tensor::from_vec(data, shape, &Device::Cpu)?)?;
        let t = var.as_tensor().clone();
        // A poisoned lock only means another thread panicked while inserting: the map is valid.
        let mut map = self.map.data().lock().unwrap_or_else(|e| e.into_inner());
        if map.insert(name.to_string(), var).is_some() {
            return Err(CpuEvlError::Input(format!(
                "parameter `{name}` created twice"
            )));
        }
        Ok(t)
    }

    fn group_norm(&self, name: &str, c: usize) -> Result<GroupNorm, CpuEvlError> {
        let w = self.get(&format!("{name}.weight"), &[c], Init::Const(1.0))?;
        let b = self.get(&format!("{name}.bias"), &[c], Init::Const(0.0))?;
        Ok(GroupNorm {
            weight: w,
            bias: b,
            groups: num_groups(c),
        })
    }

    /// A 2D convolution `k x k`, stored as `(c_out, c_in, k, k)` and run through the crate's
    /// conv3d kernel with a depth of 1 (much faster than candle's CPU conv2d, and its backward).
    fn conv2d(
        &self,
        name: &str,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        bias: bool,
    ) -> Result<Conv2dP, CpuEvlError> {
        let w = self.get(
            &format!("{name}.weight"),
            &[c_out, c_in, k, k],
            Init::Kaiming {
                fan_in: c_in * k * k,
            },
        )?;
        let b = if bias {
            Some(self.get(&format!("{name}.bias"), &[c_out], Init::Const(0.0))?)
        } else {
            None
        };
        Ok(Conv2dP {
            w,
            b,
            k,
            cfg: Conv3dConfig {
                stride: [1, stride, stride],
                padding: [0, k / 2, k / 2],
            },
        })
    }

    fn conv3d(
        &self,
        name: &str,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
    ) -> Result<Conv3dP, CpuEvlError> {
        let w = self.get(
            &format!("{name}.weight"),
            &[c_out, c_in, k, k, k],
            Init::Kaiming {
                fan_in: c_in * k * k * k,
            },
        )?;
        let b = self.get(&format!("{name}.bias"), &[c_out], Init::Const(0.0))?;
        Ok(Conv3dP {
            w,
            b,
            cfg: Conv3dConfig::new(stride, k / 2),
        })
    }
}

/// Groups of a GroupNorm over `c` channels: 8 when possible (GroupNorm paper default of
/// >= 4 channels per group for narrow layers), else the largest divisor of `c` <= 8.
fn num_groups(c: usize) -> usize {
    (1..=8.min(c))
        .rev()
        .find(|g| c.is_multiple_of(*g))
        .unwrap_or(1)
}

/// GroupNorm over `B,C,...` with batch statistics in train and eval alike. The statistics
/// fold into one per-(sample, channel) affine map (`channel_affine` over `1, B*C, ...`), which
/// needs 3 passes over the data instead of candle_nn's 9; autograd flows through the map and
/// the statistics.
#[derive(Clone, Debug)]
struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    groups: usize,
}

impl GroupNorm {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let dims = x.dims().to_vec();
        let (b, c) = (dims[0], dims[1]);
        let g = self.groups;
        let xg = x.reshape((b, g, ()))?;
        let mean = xg.mean_keepdim(2)?;
        // var = E[x^2] - E[x]^2, clamped at 0 against rounding
        let var = (xg.sqr()?.mean_keepdim(2)? - mean.sqr()?)?.relu()?;
        let inv = (var + NORM_EPS)?.sqrt()?.recip()?;
        let per_c = |t: &Tensor| t.broadcast_as((b, g, c / g))?.reshape(b * c);
        let w = self
            .weight
            .unsqueeze(0)?
            .broadcast_as((b, c))?
            .reshape(b * c)?;
        let bias = self
            .bias
            .unsqueeze(0)?
            .broadcast_as((b, c))?
            .reshape(b * c)?;
        let alpha = (per_c(&inv)? * w)?;
        let beta = (bias - (per_c(&mean)? * &alpha)?)?;
        let y = channel_affine(&x.reshape((1, b * c, ()))?, &alpha, &beta)?;
        y.reshape(dims)
    }
}

/// A 2D convolution on `(N, C, H, W)` maps as a depth-1 3D convolution.
#[derive(Clone, Debug)]
struct Conv2dP {
    w: Tensor,
    b: Option<Tensor>,
    k: usize,
    cfg: Conv3dConfig,
}

impl Conv2dP {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (n, c, h, w) = x.dims4()?;
        let (o, ci) = self.w.dims4().map(|(o, ci, _, _)| (o, ci))?;
        let w5 = self.w.reshape((o, ci, 1, self.k, self.k))?;
        let y = conv3d(&x.reshape((n, c, 1, h, w))?, &w5, self.b.as_ref(), self.cfg)?;
        let (_, oc, _, oh, ow) = y.dims5()?;
        y.reshape((n, oc, oh, ow))
    }
}

/// A 3D convolution with bias, through the crate's differentiable CPU kernel.
#[derive(Clone, Debug)]
struct Conv3dP {
    w: Tensor,
    b: Tensor,
    cfg: Conv3dConfig,
}

impl Conv3dP {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        conv3d(x, &self.w, Some(&self.b), self.cfg)
    }
}

/// `conv -> GroupNorm -> ReLU`.
#[derive(Clone, Debug)]
struct ConvNormRelu3d {
    conv: Conv3dP,
    norm: GroupNorm,
}

impl ConvNormRelu3d {
    fn new(
        p: &Params,
        name: &str,
        c_in: usize,
        c_out: usize,
        stride: usize,
    ) -> Result<Self, CpuEvlError> {
        Self::new_k(p, name, c_in, c_out, 3, stride)
    }

    fn new_k(
        p: &Params,
        name: &str,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
    ) -> Result<Self, CpuEvlError> {
        Ok(Self {
            conv: p.conv3d(&format!("{name}.conv"), c_in, c_out, k, stride)?,
            norm: p.group_norm(&format!("{name}.norm"), c_out)?,
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.norm.forward(&self.conv.forward(x)?)?.relu()
    }
}

/// The small image encoder: a stride-2 3x3 stem per input kind (RGB 3 channels, grey 1), then
/// shared stride-2 3x3 stages, each `conv -> GroupNorm -> ReLU`, and a 1x1 output conv.
#[derive(Clone, Debug)]
struct SmallCnn {
    stem_rgb: Conv2dP,
    stem_grey: Option<Conv2dP>,
    norm0: GroupNorm,
    stages: Vec<(Conv2dP, GroupNorm)>,
    out: Conv2dP,
    mean_rgb: Tensor,
    std_rgb: Tensor,
    mean_grey: f64,
    std_grey: f64,
}

impl SmallCnn {
    fn new(
        p: &Params,
        cfg: &crate::config::SmallCnnConfig,
        grey: bool,
    ) -> Result<Self, CpuEvlError> {
        let c0 = cfg.channels[0];
        let stem_rgb = p.conv2d("encoder.stem_rgb", 3, c0, 3, 2, false)?;
        let stem_grey = if grey {
            Some(p.conv2d("encoder.stem_grey", 1, c0, 3, 2, false)?)
        } else {
            None
        };
        let norm0 = p.group_norm("encoder.norm0", c0)?;
        let mut stages = Vec::new();
        for (i, w) in cfg.channels.windows(2).enumerate() {
            stages.push((
                p.conv2d(&format!("encoder.stages.{i}.conv"), w[0], w[1], 3, 2, false)?,
                p.group_norm(&format!("encoder.stages.{i}.norm"), w[1])?,
            ));
        }
        let c_last = cfg.channels[cfg.channels.len() - 1];
        let out = p.conv2d("encoder.out", c_last, cfg.out_dim, 1, 1, true)?;
        let dev = Device::Cpu;
        // Grey images are normalised with the mean of the RGB statistics.
        let mean_grey = cfg.norm_mean.iter().map(|&v| f64::from(v)).sum::<f64>() / 3.0;
        let std_grey = cfg.norm_std.iter().map(|&v| f64::from(v)).sum::<f64>() / 3.0;
        Ok(Self {
            stem_rgb,
            stem_grey,
            norm0,
            stages,
            out,
            mean_rgb: Tensor::from_slice(&cfg.norm_mean, (1, 3, 1, 1), &dev)?,
            std_rgb: Tensor::from_slice(&cfg.norm_std, (1, 3, 1, 1), &dev)?,
            mean_grey,
            std_grey,
        })
    }

    /// `(T, C, H, W)` images in [0, 1] -> `(T, F, H/2^n, W/2^n)` features.
    fn forward(&self, images: &Tensor) -> Result<Tensor, CpuEvlError> {
        let (_, c, _, _) = images.dims4()?;
        let x = match (c, &self.stem_grey) {
            (3, _) => self.stem_rgb.forward(
                &images
                    .broadcast_sub(&self.mean_rgb)?
                    .broadcast_div(&self.std_rgb)?,
            )?,
            (1, Some(stem)) => {
                stem.forward(&images.affine(1.0 / self.std_grey, -self.mean_grey / self.std_grey)?)?
            }
            _ => {
                return Err(CpuEvlError::Input(format!(
                    "the encoder takes 3-channel RGB{} images, got {c} channels",
                    if self.stem_grey.is_some() {
                        " or 1-channel grey"
                    } else {
                        ""
                    }
                )));
            }
        };
        let mut x = self.norm0.forward(&x)?.relu()?;
        for (conv, norm) in &self.stages {
            x = norm.forward(&conv.forward(&x)?)?.relu()?;
        }
        Ok(self.out.forward(&x)?)
    }

    fn stride(&self) -> usize {
        1 << (self.stages.len() + 1)
    }
}

/// A narrow 3D U-Net: a full-resolution stem, stride-2 down levels (`widths[1..]`), and an
/// FPN-style decoder (trilinear x2, 1x1x1 lateral, skip add, 3x3x3 conv) back to `widths[0]`
/// channels at full resolution.
#[derive(Clone, Debug)]
struct UNet3d {
    stem: ConvNormRelu3d,
    down: Vec<(ConvNormRelu3d, ConvNormRelu3d)>,
    up: Vec<(Conv3dP, ConvNormRelu3d)>,
}

impl UNet3d {
    fn new(p: &Params, c_in: usize, widths: &[usize]) -> Result<Self, CpuEvlError> {
        // 1x1x1: the full-resolution 3x3x3 context comes from the decoder's last block.
        let stem = ConvNormRelu3d::new_k(p, "neck.stem", c_in, widths[0], 1, 1)?;
        let mut down = Vec::new();
        let mut up = Vec::new();
        for (i, w) in widths.windows(2).enumerate() {
            down.push((
                ConvNormRelu3d::new(p, &format!("neck.down.{i}.reduce"), w[0], w[1], 2)?,
                ConvNormRelu3d::new(p, &format!("neck.down.{i}.block"), w[1], w[1], 1)?,
            ));
            up.push((
                p.conv3d(&format!("neck.up.{i}.lateral"), w[1], w[0], 1, 1)?,
                ConvNormRelu3d::new(p, &format!("neck.up.{i}.block"), w[0], w[0], 1)?,
            ));
        }
        Ok(Self { stem, down, up })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut skips = vec![self.stem.forward(x)?];
        for (reduce, block) in &self.down {
            let last = &skips[skips.len() - 1];
            let y = block.forward(&reduce.forward(last)?)?;
            skips.push(y);
        }
        let mut x = skips
            .pop()
            .ok_or_else(|| candle_core::Error::Msg("no levels".into()))?;
        for (lateral, block) in self.up.iter().rev() {
            let skip = skips
                .pop()
                .ok_or_else(|| candle_core::Error::Msg("missing skip".into()))?;
            let y = lateral.forward(&upsample_trilinear3d_x2(&x, false)?)?;
            x = block.forward(&(y + skip)?)?;
        }
        Ok(x)
    }
}

/// One released-layout head (`conv1 3x3x3 -> norm -> ReLU -> conv2 1x1x1`) with a trainable
/// GroupNorm in place of the eval-only BatchNorm.
#[derive(Clone, Debug)]
struct CpuHead {
    conv1: Conv3dP,
    norm1: GroupNorm,
    conv2: Conv3dP,
}

impl CpuHead {
    fn new(
        p: &Params,
        name: &str,
        c_in: usize,
        hidden: usize,
        c_out: usize,
        bias_init: f32,
    ) -> Result<Self, CpuEvlError> {
        let conv1 = p.conv3d(&format!("{name}.conv1"), c_in, hidden, 3, 1)?;
        let norm1 = p.group_norm(&format!("{name}.norm1"), hidden)?;
        let w2 = p.get(
            &format!("{name}.conv2.weight"),
            &[c_out, hidden, 1, 1, 1],
            Init::Default { fan_in: hidden },
        )?;
        let b2 = p.get(
            &format!("{name}.conv2.bias"),
            &[c_out],
            Init::Const(bias_init),
        )?;
        Ok(Self {
            conv1,
            norm1,
            conv2: Conv3dP {
                w: w2,
                b: b2,
                cfg: Conv3dConfig::new(1, 0),
            },
        })
    }
}

/// The released box activation (see `net3d::heads`): sizes `size_min + size_range *
/// sigmoid`, offsets `offset_max * tanh`, yaw `yaw_max * tanh`, on `B,7,D,H,W` logits.
pub fn activate_bbox(logits: &Tensor, a: &HeadActivation) -> candle_core::Result<Tensor> {
    let sizes = candle_nn::ops::sigmoid(&logits.narrow(1, 0, 3)?)?
        .affine(f64::from(a.size_range), f64::from(a.size_min))?;
    let offsets = (logits.narrow(1, 3, 3)?.tanh()? * f64::from(a.offset_max))?;
    let yaw = (logits.narrow(1, 6, 1)?.tanh()? * f64::from(a.yaw_max))?;
    Tensor::cat(&[sizes, offsets, yaw], 1)
}

/// Wall time of each stage of one forward pass (s).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub encode: f64,
    pub lift: f64,
    pub masks: f64,
    pub net3d: f64,
    pub heads: f64,
}

/// Everything one forward pass returns.
#[derive(Debug, Clone)]
pub struct CpuForward {
    /// `(1, F'+2, D, H, W)`: aggregated features, point mask, free-space mask.
    pub volume: Tensor,
    /// `(D, H, W)` number of valid samples per voxel over all frames of all streams.
    pub counts: Tensor,
    pub heads: HeadsOutput,
    pub times: StageTimes,
}

/// Inputs removed (the masks of the lifted volume zeroed), for ablations at inference and in
/// training.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct InputAblation {
    /// Zero the semi-dense point mask.
    pub no_points: bool,
    /// Zero the free-space mask.
    pub no_free_space: bool,
}

/// Which heads [`CpuEvl::forward_volume`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeadSet {
    All,
    /// Centerness, box and class (the detector node).
    Detection,
    /// Occupancy only (the occupancy node).
    Occupancy,
}

/// The output of [`CpuEvl::lift_volume`].
#[derive(Debug, Clone)]
pub struct LiftedVolume {
    /// `(1, F'+2, D, H, W)`: aggregated features, point mask, free-space mask.
    pub volume: Tensor,
    /// `(D, H, W)` valid samples per voxel.
    pub counts: Tensor,
    /// Encode, lift and masks times (the rest 0).
    pub times: StageTimes,
}

/// Sampling positions of one frame: pixel `(x, y)` per voxel (grid_sample convention, pixel
/// `i`'s centre at `i`) and the projection validity (0 or 1).
struct FrameSamples {
    coords: Vec<f32>,
    valid: Vec<f32>,
}

/// Projects voxel centres into a camera already scaled to its feature map: released lifter
/// validity (inside the image and the valid radius, z > 0) and position `(u - 0.5, v - 0.5)`
/// (grid_sample with align_corners=False on the rescaled camera).
fn frame_samples(cam: &CameraTw, t_cam_world: &PoseTw, centres: &[Vector3<f64>]) -> FrameSamples {
    let n = centres.len();
    let mut s = FrameSamples {
        coords: vec![0f32; 2 * n],
        valid: vec![0f32; n],
    };
    for (i, pw) in centres.iter().enumerate() {
        let pc = t_cam_world.transform(pw);
        // behind the camera: never valid, so not projected
        if pc.z <= 0.0 {
            continue;
        }
        let uv = cam.project(&pc);
        if cam.is_valid(uv, pc.z) {
            s.valid[i] = 1.0;
            s.coords[2 * i] = (uv[0] - 0.5) as f32;
            s.coords[2 * i + 1] = (uv[1] - 0.5) as f32;
        }
    }
    s
}

/// The lifted features from voxel-major sums of the samples and of their squares (`N x C`
/// each) and the sample counts: channel-major mean (`C x N`), then std when `with_std`, with
/// the arithmetic of the tensor path in [`CpuEvl::lift`] (`1 / max(n, 1)`, `mean = sum * inv`,
/// `var = relu(sum_sq * inv - mean^2)`, `std = sqrt(var + eps)`), element by element.
fn mean_std_channel_major(sum: &[f32], sum_sq: &[f32], count: &[f32], with_std: bool) -> Vec<f32> {
    let n = count.len();
    let c = sum.len() / n.max(1);
    let inv: Vec<f32> = count.iter().map(|&k| 1.0 / k.max(1.0)).collect();
    let eps = STD_EPS as f32;
    let mut out = vec![0f32; if with_std { 2 * c * n } else { c * n }];
    out.par_chunks_mut(n).enumerate().for_each(|(k, plane)| {
        let (ch, std) = (k % c, k >= c);
        for (v, o) in plane.iter_mut().enumerate() {
            let mean = sum[v * c + ch] * inv[v];
            *o = if std {
                let var = (sum_sq[v * c + ch] * inv[v] - mean * mean).max(0.0);
                (var + eps).sqrt()
            } else {
                mean
            };
        }
    });
    out
}

/// Checks that `volume` is the `(1, channels, D, H, W)` input of a model's 3D half.
pub(crate) fn check_volume(
    volume: &Tensor,
    channels: usize,
    dhw: [usize; 3],
) -> Result<(), String> {
    let got = volume.dims();
    if got.len() != 5 || got[0] != 1 || got[1] != channels || [got[2], got[3], got[4]] != dhw {
        return Err(format!(
            "the volume is {got:?}, the model takes [1, {channels}, {}, {}, {}]",
            dhw[0], dhw[1], dhw[2]
        ));
    }
    Ok(())
}

/// The cpu EVL model.
pub struct CpuEvl {
    pub cfg: EvlConfig,
    varmap: VarMap,
    encoder: SmallCnn,
    net: UNet3d,
    occ_head: CpuHead,
    cent_head: CpuHead,
    bbox_head: CpuHead,
    clas_head: CpuHead,
    act: HeadActivation,
    decode_cfg: DecodeConfig,
    lifter: Lifter,
    /// Lift without the autograd graph (see [`CpuEvl::set_inference`]).
    inference: bool,
}

impl CpuEvl {
    /// A freshly initialised model (deterministic given `seed`).
    pub fn new(cfg: &EvlConfig, seed: u64) -> Result<Self, CpuEvlError> {
        let invalid = |what: String| CpuEvlError::Config {
            name: cfg.name.clone(),
            what,
        };
        cfg.validate().map_err(|e| invalid(e.to_string()))?;
        let EncoderConfig::SmallCnn(enc) = &cfg.encoder else {
            return Err(invalid("the cpu model needs a `small_cnn` encoder".into()));
        };
        if cfg.upsampler != UpsamplerConfig::None {
            return Err(invalid(
                "the cpu model lifts the encoder output: upsampler must be `none`".into(),
            ));
        }
        if enc.channels.is_empty() || enc.out_dim == 0 {
            return Err(invalid(
                "small_cnn needs at least one stage and out_dim > 0".into(),
            ));
        }
        let widths = &cfg.neck.widths;
        if widths.is_empty() || widths.contains(&0) {
            return Err(invalid("neck.widths must be non-empty and positive".into()));
        }
        let div = 1usize << (widths.len() - 1);
        if cfg.lifter.voxel_size_dhw.iter().any(|n| n % div != 0) {
            return Err(invalid(format!(
                "{} neck levels need grid sizes divisible by {div}, got {:?}",
                widths.len(),
                cfg.lifter.voxel_size_dhw
            )));
        }
        let varmap = VarMap::new();
        let p = Params { map: &varmap, seed };
        let grey = cfg.streams.iter().any(|s| *s != Stream::Rgb);
        let encoder = SmallCnn::new(&p, enc, grey)?;
        let net = UNet3d::new(&p, cfg.neck_input_dim(), widths)?;
        let (c, hid) = (widths[0], cfg.heads.hidden_dim);
        let occ_head = CpuHead::new(&p, "occ_head", c, hid, 1, 0.0)?;
        let cent_head = CpuHead::new(
            &p,
            "cent_head",
            c,
            hid,
            1,
            cfg.heads.centerness_bias_init as f32,
        )?;
        let bbox_head = CpuHead::new(&p, "bbox_head", c, hid, 7, 0.0)?;
        let clas_head = CpuHead::new(&p, "clas_head", c, hid, cfg.heads.num_classes, 0.0)?;
        let dec = &cfg.decoding;
        let act = HeadActivation {
            size_min: dec.size_min as f32,
            size_range: dec.size_range as f32,
            offset_max: (2.0 * cfg.voxel_m()) as f32,
            yaw_max: dec.yaw_max as f32,
        };
        let decode_cfg = DecodeConfig {
            voxel_extent: cfg.lifter.voxel_extent,
            nms_radius: cfg.nms_radius(),
            top_k: dec.top_k,
            det_thresh: dec.det_thresh as f32,
        };
        Ok(Self {
            cfg: cfg.clone(),
            varmap,
            encoder,
            net,
            occ_head,
            cent_head,
            bbox_head,
            clas_head,
            act,
            decode_cfg,
            lifter: Lifter::new(&cfg.lifter),
            inference: false,
        })
    }

    /// Inference only (on: what [`CpuEvl::from_files`] gives): the lifting sums each voxel's
    /// samples as it draws them instead of keeping all `T x C x N` of them for the gradient, the
    /// same values for a fraction of the time and memory. Off (a new model, for training), the
    /// lifted volume has gradients back to the image encoder.
    pub fn set_inference(&mut self, on: bool) {
        self.inference = on;
    }

    /// The parameters (for the optimiser), sorted by key.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let map = self.varmap.data().lock().unwrap_or_else(|e| e.into_inner());
        let mut v: Vec<(String, Var)> = map.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Number of trainable scalars.
    pub fn num_parameters(&self) -> usize {
        self.named_vars().iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// The image streams the model lifts, in config order.
    pub fn streams(&self) -> Vec<Stream> {
        self.cfg.streams.clone()
    }

    /// Saves all parameters as safetensors.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), CpuEvlError> {
        let path = path.as_ref();
        let tensors: HashMap<String, Tensor> = self
            .named_vars()
            .into_iter()
            .map(|(k, v)| (k, v.as_tensor().clone()))
            .collect();
        candle_core::safetensors::save(&tensors, path).map_err(|source| CpuEvlError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Loads parameters saved by [`Self::save`]: every key must be present with its shape and
    /// no other key may exist; nothing is changed unless the whole file matches.
    /// Sets the decoding's detection threshold (the config's `decoding.det_thresh`).
    pub fn set_det_thresh(&mut self, t: f32) {
        self.decode_cfg.det_thresh = t;
        self.cfg.decoding.det_thresh = f64::from(t);
    }

    /// The model of a config file with the weights of a safetensors file (strict: a missing or
    /// mismatched weight is an error naming the first bad key).
    pub fn from_files(config: &Path, weights: &Path) -> Result<Self, CpuEvlError> {
        let cfg = EvlConfig::load(config).map_err(|e| CpuEvlError::Config {
            name: config.display().to_string(),
            what: e.to_string(),
        })?;
        if !weights.exists() {
            return Err(CpuEvlError::Io {
                path: weights.to_path_buf(),
                source: candle_core::Error::Msg("no such file".into()),
            });
        }
        let mut model = Self::new(&cfg, 0)?;
        model.load(weights)?;
        model.set_inference(true);
        Ok(model)
    }

    pub fn load(&self, path: impl AsRef<Path>) -> Result<(), CpuEvlError> {
        let path = path.as_ref();
        let file = candle_core::safetensors::load(path, &Device::Cpu).map_err(|source| {
            CpuEvlError::Io {
                path: path.to_path_buf(),
                source,
            }
        })?;
        self.set_from(&file, "", path)
    }

    /// Sets the parameters from `tensors` whose keys are the parameter keys behind `prefix`
    /// (strict, as [`Self::load`]).
    pub fn set_from(
        &self,
        tensors: &HashMap<String, Tensor>,
        prefix: &str,
        path: &Path,
    ) -> Result<(), CpuEvlError> {
        let vars = self.named_vars();
        let expected: HashMap<&str, &Var> = vars.iter().map(|(k, v)| (k.as_str(), v)).collect();
        let keys: BTreeSet<&str> = expected
            .keys()
            .copied()
            .chain(tensors.keys().filter_map(|k| k.strip_prefix(prefix)))
            .collect();
        let bad = |key: &str, what: String| CpuEvlError::Checkpoint {
            key: format!("{prefix}{key}"),
            what,
            path: path.to_path_buf(),
        };
        for key in &keys {
            let (Some(var), Some(t)) = (expected.get(key), tensors.get(&format!("{prefix}{key}")))
            else {
                return Err(if expected.contains_key(key) {
                    bad(key, "missing from the file".into())
                } else {
                    bad(key, "not a parameter of this model".into())
                });
            };
            if t.dims() != var.dims() || t.dtype() != DType::F32 {
                return Err(bad(
                    key,
                    format!(
                        "{:?} {:?} in the file, the model has F32 {:?}",
                        t.dtype(),
                        t.dims(),
                        var.dims()
                    ),
                ));
            }
        }
        for (key, var) in &vars {
            if let Some(t) = tensors.get(&format!("{prefix}{key}")) {
                var.set(t)?;
            }
        }
        Ok(())
    }

    /// Runs the encoder, lifting, masks, 3D net and heads on a snippet lifted into `grid`.
    pub fn forward(&self, snippet: &Snippet, grid: &VoxelGrid) -> Result<CpuForward, CpuEvlError> {
        self.forward_ablated(snippet, grid, InputAblation::default())
    }

    /// [`Self::forward`] with inputs removed (the masks zeroed) as `ablation` says.
    pub fn forward_ablated(
        &self,
        snippet: &Snippet,
        grid: &VoxelGrid,
        ablation: InputAblation,
    ) -> Result<CpuForward, CpuEvlError> {
        let lifted = self.lift_volume(snippet, grid, ablation)?;
        let (heads, net3d, heads_s) = self.forward_volume(&lifted.volume, HeadSet::All)?;
        let mut times = lifted.times;
        times.net3d = net3d;
        times.heads = heads_s;
        Ok(CpuForward {
            volume: lifted.volume,
            counts: lifted.counts,
            heads,
            times,
        })
    }

    /// The first half of the model, what the lifter node runs: encoder, lifting and masks.
    /// Returns the `(1, F'+2, D, H, W)` volume the 3D net takes.
    pub fn lift_volume(
        &self,
        snippet: &Snippet,
        grid: &VoxelGrid,
        ablation: InputAblation,
    ) -> Result<LiftedVolume, CpuEvlError> {
        self.lift_volume_cached(snippet, grid, ablation, None)
    }

    /// [`Self::lift_volume`] with the encoder outputs of frames already encoded taken from
    /// `cache` (and the new ones added to it): the same volume, each frame encoded once.
    pub fn lift_volume_cached(
        &self,
        snippet: &Snippet,
        grid: &VoxelGrid,
        ablation: InputAblation,
        mut cache: Option<&mut FrameFeatureCache>,
    ) -> Result<LiftedVolume, CpuEvlError> {
        let mut times = StageTimes::default();
        if grid.dims_dhw != self.cfg.lifter.voxel_size_dhw {
            return Err(CpuEvlError::Input(format!(
                "the grid is {:?}, the model's {:?}",
                grid.dims_dhw, self.cfg.lifter.voxel_size_dhw
            )));
        }
        let t0 = Instant::now();
        let mut feats = Vec::new();
        for stream in self.streams() {
            let s = snippet.stream(stream).ok_or_else(|| {
                CpuEvlError::Input(format!("stream `{}` is not in the snippet", stream.name()))
            })?;
            let f = match cache.as_deref_mut() {
                Some(c) => c.features(stream, &s.images, &snippet.times_ns, |x| {
                    self.encoder.forward(x)
                })?,
                None => self.encoder.forward(&s.images)?,
            };
            feats.push((f, &s.cams));
        }
        times.encode = t0.elapsed().as_secs_f64();

        let t0 = Instant::now();
        let (agg, counts) = self.lift(&feats, snippet, grid)?;
        times.lift = t0.elapsed().as_secs_f64();

        let t0 = Instant::now();
        let t_voxel_world = grid.t_world_voxel.inverse();
        let ts_world_cam = snippet
            .ts_world_rgb_camera()
            .ok_or_else(|| CpuEvlError::Input("the snippet has no RGB calibration".into()))?;
        let [nd, nh, nw] = grid.dims_dhw;
        let nvox = nd * nh * nw;
        let (point_mask, free_mask) = rayon::join(
            || {
                if ablation.no_points {
                    vec![0f32; nvox]
                } else {
                    self.lifter
                        .point_mask(&snippet.points_world, &t_voxel_world)
                }
            },
            || {
                if ablation.no_free_space {
                    vec![0f32; nvox]
                } else {
                    self.lifter
                        .free_mask(&snippet.points_world, &ts_world_cam, &t_voxel_world)
                }
            },
        );
        let dev = Device::Cpu;
        let masks = Tensor::cat(
            &[
                Tensor::from_vec(point_mask, (1, nd, nh, nw), &dev)?,
                Tensor::from_vec(free_mask, (1, nd, nh, nw), &dev)?,
            ],
            0,
        )?;
        let volume = Tensor::cat(&[&agg, &masks], 0)?.unsqueeze(0)?;
        times.masks = t0.elapsed().as_secs_f64();
        Ok(LiftedVolume {
            volume,
            counts,
            times,
        })
    }

    /// Channels of the lifted volume: the aggregated features and the two masks.
    pub fn volume_channels(&self) -> usize {
        self.cfg.neck_input_dim()
    }

    /// The second half of the model: the 3D net and the heads `which` asks for on a
    /// `(1, F'+2, D, H, W)` volume. Heads not asked for are empty tensors in the output.
    /// Returns the heads and the 3D-net and heads times (s).
    pub fn forward_volume(
        &self,
        volume: &Tensor,
        which: HeadSet,
    ) -> Result<(HeadsOutput, f64, f64), CpuEvlError> {
        check_volume(
            volume,
            self.volume_channels(),
            self.cfg.lifter.voxel_size_dhw,
        )
        .map_err(CpuEvlError::Input)?;
        let t0 = Instant::now();
        let feat = self.net.forward(volume)?;
        let net3d = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let heads = match which {
            HeadSet::All => self.heads(&feat)?,
            HeadSet::Detection => self.heads_subset(&feat, false)?,
            HeadSet::Occupancy => self.heads_subset(&feat, true)?,
        };
        Ok((heads, net3d, t0.elapsed().as_secs_f64()))
    }

    /// Only the occupancy head (`occupancy`) or only the three box heads.
    fn heads_subset(&self, feat: &Tensor, occupancy: bool) -> Result<HeadsOutput, CpuEvlError> {
        let empty = || Tensor::zeros(0, DType::F32, &Device::Cpu);
        let run = |h: &CpuHead| -> Result<Tensor, CpuEvlError> {
            let y = h.conv1.forward(feat)?;
            Ok(h.conv2.forward(&h.norm1.forward(&y)?.relu()?)?)
        };
        if occupancy {
            let occ_logits = run(&self.occ_head)?;
            return Ok(HeadsOutput {
                occ_pr: candle_nn::ops::sigmoid(&occ_logits)?,
                occ_logits,
                cent_pr: empty()?,
                bbox_pr: empty()?,
                clas_pr: empty()?,
                cent_logits: empty()?,
                bbox_logits: empty()?,
                clas_logits: empty()?,
            });
        }
        let cent_logits = run(&self.cent_head)?;
        let bbox_logits = run(&self.bbox_head)?;
        let clas_logits = run(&self.clas_head)?;
        Ok(HeadsOutput {
            occ_pr: empty()?,
            occ_logits: empty()?,
            cent_pr: candle_nn::ops::sigmoid(&cent_logits)?,
            bbox_pr: activate_bbox(&bbox_logits, &self.act)?,
            clas_pr: candle_nn::ops::softmax(&clas_logits, 1)?,
            cent_logits,
            bbox_logits,
            clas_logits,
        })
    }

    fn heads(&self, feat: &Tensor) -> Result<HeadsOutput, CpuEvlError> {
        let heads = [
            &self.occ_head,
            &self.cent_head,
            &self.bbox_head,
            &self.clas_head,
        ];
        // The four first convs run as one (their weights concatenated): one wide GEMM is much
        // faster than four narrow ones, and the parameters keep the released per-head layout.
        let w1 = Tensor::cat(&heads.map(|h| &h.conv1.w), 0)?;
        let b1 = Tensor::cat(&heads.map(|h| &h.conv1.b), 0)?;
        let hidden = conv3d(feat, &w1, Some(&b1), heads[0].conv1.cfg)?;
        let hd = self.cfg.heads.hidden_dim;
        let mut logits = Vec::with_capacity(4);
        for (i, h) in heads.iter().enumerate() {
            let y = h.norm1.forward(&hidden.narrow(1, i * hd, hd)?)?.relu()?;
            logits.push(h.conv2.forward(&y)?);
        }
        let [occ_logits, cent_logits, bbox_logits, clas_logits]: [Tensor; 4] = logits
            .try_into()
            .map_err(|_| CpuEvlError::Input("four heads".into()))?;
        Ok(HeadsOutput {
            occ_pr: candle_nn::ops::sigmoid(&occ_logits)?,
            cent_pr: candle_nn::ops::sigmoid(&cent_logits)?,
            bbox_pr: activate_bbox(&bbox_logits, &self.act)?,
            clas_pr: candle_nn::ops::softmax(&clas_logits, 1)?,
            occ_logits,
            cent_logits,
            bbox_logits,
            clas_logits,
        })
    }

    /// The released post-processing: heat-map NMS of the centerness, then threshold + top-k
    /// boxes in the voxel frame. Returns the NMS'd centerness and the detections.
    pub fn decode(&self, heads: &HeadsOutput) -> Result<(Tensor, Vec<ObbDetections>), CpuEvlError> {
        self.decode_at(heads, None)
    }

    /// [`Self::decode`] with another detection threshold than the config's (when given).
    pub fn decode_at(
        &self,
        heads: &HeadsOutput,
        det_thresh: Option<f32>,
    ) -> Result<(Tensor, Vec<ObbDetections>), CpuEvlError> {
        let mut dc = self.decode_cfg;
        if let Some(t) = det_thresh {
            dc.det_thresh = t;
        }
        let nms = simple_nms3d(&heads.cent_pr.detach(), dc.nms_radius)?;
        let obbs = crate::net3d::voxel_to_obbs(
            &nms,
            &heads.bbox_pr.detach(),
            &heads.clas_pr.detach(),
            &dc,
        )?;
        Ok((nms, obbs))
    }

    /// Lifts the feature maps of every stream into `grid` and reduces over all frames of all
    /// streams (masked by projection validity): mean, or mean and std. Returns the
    /// `(F', D, H, W)` features and the `(D, H, W)` sample counts.
    fn lift(
        &self,
        feats: &[(Tensor, &Vec<CameraTw>)],
        snippet: &Snippet,
        grid: &VoxelGrid,
    ) -> Result<(Tensor, Tensor), CpuEvlError> {
        let e = grid.extent;
        let [nd, nh, nw] = grid.dims_dhw;
        let nvox = nd * nh * nw;
        let (xs, ys, zs) = (
            voxel_centres(e[0], e[1], nw),
            voxel_centres(e[2], e[3], nh),
            voxel_centres(e[4], e[5], nd),
        );
        let mut centres = Vec::with_capacity(nvox);
        for z in &zs {
            for y in &ys {
                for x in &xs {
                    centres.push(grid.t_world_voxel.transform(&Vector3::new(*x, *y, *z)));
                }
            }
        }
        let ts_world_rig = snippet.ts_world_rig();
        let dev = Device::Cpu;
        let mut sum1: Option<Tensor> = None;
        let mut sum2: Option<Tensor> = None;
        let mut count = vec![0f32; nvox];
        // Inference: per-voxel sums of the samples and of their squares, voxel-major.
        let mut sums: Option<(Vec<f32>, Vec<f32>)> = None;
        for (fmap, cams) in feats {
            let (t, c, hf, wf) = fmap.dims4()?;
            if cams.len() != t || ts_world_rig.len() != t {
                return Err(CpuEvlError::Input(format!(
                    "{t} feature maps, {} cameras, {} rig poses",
                    cams.len(),
                    ts_world_rig.len()
                )));
            }
            let frames: Vec<FrameSamples> = (0..t)
                .into_par_iter()
                .map(|f| {
                    let cam = &cams[f];
                    let t_world_cam = ts_world_rig[f].compose(&cam.t_camera_rig.inverse());
                    // The camera is rescaled to the feature map (reference `CameraTW.scale_to`).
                    let cam = cam.scale(wf as f64 / cam.width, hf as f64 / cam.height);
                    frame_samples(&cam, &t_world_cam.inverse(), &centres)
                })
                .collect();
            let mut coords = Vec::with_capacity(2 * t * nvox);
            let mut valid = Vec::with_capacity(t * nvox);
            for fs in &frames {
                coords.extend_from_slice(&fs.coords);
                valid.extend_from_slice(&fs.valid);
                for (n, v) in count.iter_mut().zip(&fs.valid) {
                    *n += v;
                }
            }
            if self.inference {
                let hwc: Vec<f32> = fmap
                    .permute((0, 2, 3, 1))?
                    .contiguous()?
                    .flatten_all()?
                    .to_vec1()?;
                let (s1, s2) =
                    sums.get_or_insert_with(|| (vec![0f32; nvox * c], vec![0f32; nvox * c]));
                if s1.len() != nvox * c {
                    return Err(CpuEvlError::Input(format!(
                        "streams with {} and {c} feature channels",
                        s1.len() / nvox
                    )));
                }
                accumulate_frame_samples(&hwc, [t, c, hf, wf], &coords, &valid, s1, s2)?;
                continue;
            }
            let coords = Tensor::from_vec(coords, (t, nvox, 2), &dev)?;
            let valid = Tensor::from_vec(valid, (t, 1, nvox), &dev)?;
            // Invalid samples are 0 (released lifter).
            let sampled = bilinear_sample_2d(fmap, &coords)?.broadcast_mul(&valid)?;
            debug_assert_eq!(sampled.dims(), &[t, c, nvox]);
            // Sums over frames as a (1, T) x (T, C*N) product: one GEMM instead of a strided
            // reduction.
            let ones = Tensor::ones((1, t), DType::F32, &dev)?;
            let sampled = sampled.reshape((t, c * nvox))?;
            let s1 = ones.matmul(&sampled)?.reshape((c, nvox))?;
            sum1 = Some(match sum1 {
                None => s1,
                Some(acc) => (acc + s1)?,
            });
            if self.cfg.aggregation == Aggregation::MeanStd {
                let s2 = ones.matmul(&sampled.sqr()?)?.reshape((c, nvox))?;
                sum2 = Some(match sum2 {
                    None => s2,
                    Some(acc) => (acc + s2)?,
                });
            }
        }
        if let Some((s1, s2)) = sums {
            let agg = mean_std_channel_major(
                &s1,
                &s2,
                &count,
                self.cfg.aggregation == Aggregation::MeanStd,
            );
            let channels = agg.len() / nvox;
            return Ok((
                Tensor::from_vec(agg, (channels, nd, nh, nw), &dev)?,
                Tensor::from_vec(count, (nd, nh, nw), &dev)?,
            ));
        }
        let sum1 = sum1.ok_or_else(|| CpuEvlError::Input("no streams".into()))?;
        // Invalid samples are 0, so dividing by max(count, 1) is the masked mean.
        let inv: Vec<f32> = count.iter().map(|&n| 1.0 / n.max(1.0)).collect();
        let inv = Tensor::from_vec(inv, (1, nvox), &dev)?;
        let mean = sum1.broadcast_mul(&inv)?;
        let agg = match sum2 {
            Some(sum2) => {
                let var = (sum2.broadcast_mul(&inv)? - mean.sqr()?)?.relu()?;
                let std = (var + STD_EPS)?.sqrt()?;
                Tensor::cat(&[mean, std], 0)?
            }
            None => mean,
        };
        let agg = agg.reshape((agg.dim(0)?, nd, nh, nw))?;
        Ok((agg, Tensor::from_vec(count, (nd, nh, nw), &dev)?))
    }

    /// Output stride of the encoder (feature map = image / stride).
    pub fn encoder_stride(&self) -> usize {
        self.encoder.stride()
    }
}
