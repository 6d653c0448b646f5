//! The released EVL (`lite`, `release`): DINOv2 ViT-B/14 + DPT + lifter + masks + inverted
//! bottleneck FPN neck + four dense heads + box decoding, assembled from the modules of this
//! crate with the reference state_dict layout.
//!
//! Input: a snippet of posed, calibrated RGB frames and semi-dense points ([`ReleasedInput`], or
//! a [`Snippet`] from the live window). Output: the lifted `(F+2, D, H, W)` volume, the heads
//! and the decoded boxes in the voxel frame ([`ReleasedForward`]). Weights come from a
//! [`WeightStore`] (efm3d's `.pth` checkpoint, safetensors, or the deterministic weight rule)
//! checked strictly against [`state_dict_spec`] before any module is built.
//!
//! Never: builds a partial model, or accepts a key, shape or dtype the reference would refuse.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::VarBuilder;
use candle_nn::var_builder::SimpleBackend;

use crate::config::{EncoderConfig, EvlConfig, UpsamplerConfig};
use crate::cpu::{HeadSet, InputAblation, LiftedVolume, StageTimes};
use crate::dpt::Dpt;
use crate::lifter::{Lifter, LifterInput};
use crate::net3d::{
    Evl3d, HeadsOutput, NeckOutput, Net3dConfig, ObbDetections, simple_nms3d, voxel_to_obbs,
};
use crate::snippet::{Snippet, VoxelGrid};
use crate::vit::DinoV2;
use crate::weights::{TensorSpec, WeightStore};
use egovox_geom::Stream;
use egovox_geom::{CameraTw, PoseTw};

/// Where the DINOv2 weights sit in the released state_dict.
pub const VIT_PREFIX: &str = "backbone2d.image_tokenizer.model.model";
/// Where the DPT weights sit in the released state_dict.
pub const DPT_PREFIX: &str = "backbone3d.head";

/// Errors of building or running the released model.
#[derive(Debug, thiserror::Error)]
pub enum ReleasedError {
    #[error("the released EVL cannot run config `{name}`: {what}")]
    Config { name: String, what: String },
    #[error("{0}")]
    Input(String),
    #[error(transparent)]
    Weights(#[from] crate::weights::WeightsError),
    #[error(transparent)]
    Net3d(#[from] crate::net3d::Net3dError),
    #[error(transparent)]
    Lifter(#[from] crate::lifter::LifterError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// The DINOv2 and DPT hyper-parameters of a config the released structure can run.
fn parts(cfg: &EvlConfig) -> Result<(&crate::config::Dinov2Config, usize, usize), ReleasedError> {
    let invalid = |what: &str| ReleasedError::Config {
        name: cfg.name.clone(),
        what: what.to_string(),
    };
    let EncoderConfig::Dinov2(vit) = &cfg.encoder else {
        return Err(invalid("the encoder must be `dinov2`"));
    };
    let UpsamplerConfig::Dpt {
        hidden_dim,
        out_dim,
    } = cfg.upsampler
    else {
        return Err(invalid("the upsampler must be `dpt`"));
    };
    if cfg.streams != [egovox_geom::Stream::Rgb] {
        return Err(invalid("the released model lifts the RGB stream only"));
    }
    if cfg.aggregation != crate::config::Aggregation::Mean {
        return Err(invalid("the released lifter aggregates by the masked mean"));
    }
    if cfg.neck.widths != crate::net3d::NECK_WIDTHS {
        return Err(invalid("the released neck has widths [64, 96, 128, 160]"));
    }
    Ok((vit, hidden_dim, out_dim))
}

/// Records the key, shape and dtype of every tensor a module asks for and hands out zero-cost
/// broadcast zeros, so the state_dict layout of a config is read off the module code itself.
#[derive(Clone, Default)]
struct SpecRecorder {
    specs: Arc<Mutex<Vec<TensorSpec>>>,
}

impl SimpleBackend for SpecRecorder {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.specs
            .lock()
            .map_err(|_| candle_core::Error::Msg("spec recorder poisoned".into()))?
            .push(TensorSpec {
                key: name.to_string(),
                shape: s.dims().to_vec(),
                dtype,
            });
        Tensor::zeros((), dtype, dev)?.broadcast_as(s)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("the spec recorder needs the shape of `{name}`")
    }

    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

/// Every state_dict entry the released model of `cfg` has (parameters and buffers), in the
/// order the modules ask for them. Besides what inference reads, the reference state_dict holds
/// DINOv2's `mask_token` (masked pre-training only) and each BatchNorm's `num_batches_tracked`
/// (int64 scalar); a strict load needs them too.
pub fn state_dict_spec(cfg: &EvlConfig) -> Result<Vec<TensorSpec>, ReleasedError> {
    let (vit_cfg, hidden, out_dim) = parts(cfg)?;
    let rec = SpecRecorder::default();
    let vb = VarBuilder::from_backend(Box::new(rec.clone()), DType::F32, Device::Cpu);
    DinoV2::new(vit_cfg, vb.pp(VIT_PREFIX))?;
    Dpt::new(vit_cfg.embed_dim, hidden, out_dim, vb.pp(DPT_PREFIX))?;
    Evl3d::load(vb, Net3dConfig::from_evl_config(cfg)?)?;
    let recorded = rec
        .specs
        .lock()
        .map_err(|_| ReleasedError::Input("spec recorder poisoned".into()))?
        .clone();
    let mut out = Vec::with_capacity(recorded.len() + 32);
    let mut seen = std::collections::HashSet::new();
    for s in recorded {
        if !seen.insert(s.key.clone()) {
            continue; // a tensor asked for twice (shared weights) is one entry
        }
        let bn_prefix = s.key.strip_suffix(".running_var").map(str::to_string);
        if s.key == format!("{VIT_PREFIX}.register_tokens") {
            out.push(s);
            out.push(TensorSpec {
                key: format!("{VIT_PREFIX}.mask_token"),
                shape: vec![1, vit_cfg.embed_dim],
                dtype: DType::F32,
            });
            continue;
        }
        out.push(s);
        if let Some(p) = bn_prefix {
            out.push(TensorSpec {
                key: format!("{p}.num_batches_tracked"),
                shape: vec![],
                dtype: DType::I64,
            });
        }
    }
    Ok(out)
}

/// One snippet as the released model reads it (batch dimension removed): RGB images, one
/// camera per frame, poses and semi-dense points.
pub struct ReleasedInput<'a> {
    /// `(T, 3, H, W)` f32 in [0, 1], sensor orientation.
    pub images: &'a Tensor,
    pub cams: &'a [CameraTw],
    pub t_world_snippet: PoseTw,
    pub ts_snippet_rig: &'a [PoseTw],
    /// World points per frame; rows with a NaN are padding.
    pub points_world: &'a [Vec<[f32; 3]>],
}

/// Everything one full forward pass computes, module boundary by module boundary.
pub struct ReleasedForward {
    /// `T x 4` ViT feature maps `(T, 768, h, w)`, raw image orientation (one per out block).
    pub vit_feats: Vec<Tensor>,
    /// `(T, F, 16h, 16w)` DPT output.
    pub feat2d: Tensor,
    /// The lifter's outputs (`voxel_feat` is the neck input without its batch dimension).
    pub lifted: crate::lifter::LifterOutput,
    pub neck: NeckOutput,
    pub heads: HeadsOutput,
    /// Centerness after the heat-map NMS.
    pub cent_pr_nms: Tensor,
    /// Top-k boxes in the voxel frame.
    pub obbs: Vec<ObbDetections>,
    pub times: StageTimes,
}

/// The released EVL model.
pub struct ReleasedEvl {
    pub cfg: EvlConfig,
    vit: DinoV2,
    dpt: Dpt,
    lifter: Lifter,
    net: Evl3d,
    num_parameters: usize,
}

impl ReleasedEvl {
    /// Builds the model of `cfg` from `store` after a strict check of every key, shape and
    /// dtype (the first missing, mis-shaped or unexpected entry is the error).
    pub fn load(cfg: &EvlConfig, store: &WeightStore) -> Result<Self, ReleasedError> {
        cfg.validate().map_err(|e| ReleasedError::Config {
            name: cfg.name.clone(),
            what: e.to_string(),
        })?;
        let spec = state_dict_spec(cfg)?;
        store.check_against(&spec)?;
        let (vit_cfg, hidden, out_dim) = parts(cfg)?;
        let vb = store.var_builder(DType::F32);
        let vit = DinoV2::new(vit_cfg, vb.pp(VIT_PREFIX))?;
        let dpt = Dpt::new(vit_cfg.embed_dim, hidden, out_dim, vb.pp(DPT_PREFIX))?;
        let net = Evl3d::load(vb, Net3dConfig::from_evl_config(cfg)?)?;
        let num_parameters = spec
            .iter()
            .filter(|s| s.dtype == DType::F32)
            .map(|s| s.shape.iter().product::<usize>())
            .sum();
        Ok(Self {
            cfg: cfg.clone(),
            vit,
            dpt,
            lifter: Lifter::new(&cfg.lifter),
            net,
            num_parameters,
        })
    }

    /// Number of float scalars in the state_dict (parameters and BatchNorm statistics).
    pub fn num_parameters(&self) -> usize {
        self.num_parameters
    }

    /// Sets the decoding's detection threshold.
    pub fn set_det_thresh(&mut self, t: f32) {
        self.net.cfg.decode.det_thresh = t;
        self.cfg.decoding.det_thresh = f64::from(t);
    }

    /// The image streams the model lifts.
    pub fn streams(&self) -> Vec<Stream> {
        vec![Stream::Rgb]
    }

    /// Channels of the lifted volume (F + 2).
    pub fn volume_channels(&self) -> usize {
        self.cfg.neck_input_dim()
    }

    /// Image encoder + upsampler: `(T, 3, H, W)` images to `(T, F, 16h, 16w)` feature maps and
    /// the ViT's multi-layer features. The ViT runs on all frames at once, the DPT frame by
    /// frame (its 256-channel maps at 144^2 and 288^2 stay small that way).
    pub fn encode(&self, images: &Tensor) -> Result<(Vec<Tensor>, Tensor), ReleasedError> {
        let (t, c, _, _) = images.dims4()?;
        if c != 3 {
            return Err(ReleasedError::Input(format!(
                "the released model takes 3-channel RGB images, got {c} channels"
            )));
        }
        let feats = self.vit.forward(images)?;
        let maps = (0..t)
            .map(|f| {
                let fs = feats
                    .iter()
                    .map(|x| x.narrow(0, f, 1))
                    .collect::<candle_core::Result<Vec<_>>>()?;
                self.dpt.forward(&fs)
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok((feats, Tensor::cat(&maps, 0)?))
    }

    /// The whole model on one snippet, every module boundary kept.
    pub fn forward(&self, input: &ReleasedInput) -> Result<ReleasedForward, ReleasedError> {
        let mut times = StageTimes::default();
        let t0 = Instant::now();
        let (vit_feats, feat2d) = self.encode(input.images)?;
        times.encode = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let lifted = self.lifter.forward(&LifterInput {
            feat2d: &feat2d,
            cams: input.cams,
            t_world_snippet: input.t_world_snippet,
            ts_snippet_rig: input.ts_snippet_rig,
            points_world: input.points_world,
        })?;
        times.lift = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let neck = self
            .net
            .neck
            .forward_all(&lifted.voxel_feat.unsqueeze(0)?)?;
        times.net3d = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let heads = self.net.heads.forward(&neck.fpn1)?;
        times.heads = t0.elapsed().as_secs_f64();
        let (cent_pr_nms, obbs) = self.decode(&heads)?;
        Ok(ReleasedForward {
            vit_feats,
            feat2d,
            lifted,
            neck,
            heads,
            cent_pr_nms,
            obbs,
            times,
        })
    }

    /// The first half, what the lifter node runs: encoder, upsampler, lifting and masks into
    /// `grid` (which must be the released grid of the snippet: gravity aligned at the last RGB
    /// camera). Returns the `(1, F+2, D, H, W)` volume.
    pub fn lift_volume(
        &self,
        snippet: &Snippet,
        grid: &VoxelGrid,
        ablation: InputAblation,
    ) -> Result<LiftedVolume, ReleasedError> {
        if grid.dims_dhw != self.cfg.lifter.voxel_size_dhw
            || grid.extent != self.cfg.lifter.voxel_extent
        {
            return Err(ReleasedError::Input(format!(
                "the grid is {:?} over {:?}, the model's {:?} over {:?}",
                grid.dims_dhw,
                grid.extent,
                self.cfg.lifter.voxel_size_dhw,
                self.cfg.lifter.voxel_extent
            )));
        }
        let rgb = snippet
            .stream(Stream::Rgb)
            .ok_or_else(|| ReleasedError::Input("the snippet has no RGB frames".into()))?;
        let mut times = StageTimes::default();
        let t0 = Instant::now();
        let (_, feat2d) = self.encode(&rgb.images)?;
        times.encode = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let out = self.lifter.forward(&LifterInput {
            feat2d: &feat2d,
            cams: &rgb.cams,
            t_world_snippet: snippet.t_world_snippet,
            ts_snippet_rig: &snippet.ts_snippet_rig,
            points_world: &snippet.points_world,
        })?;
        times.lift = t0.elapsed().as_secs_f64();
        let (a, b) = (&out.t_world_voxel, &grid.t_world_voxel);
        let gap = (a.r - b.r).abs().max().max((a.t - b.t).abs().max());
        if gap > 1e-6 {
            return Err(ReleasedError::Input(format!(
                "the grid's pose differs from the lifter's anchor by {gap:.3e}"
            )));
        }
        let f = self.cfg.lifted_feature_dim();
        let mut parts = vec![out.voxel_feat.narrow(0, 0, f)?];
        let mask = |m: &Tensor, off: bool| -> candle_core::Result<Tensor> {
            if off { m.zeros_like() } else { Ok(m.clone()) }?.unsqueeze(0)
        };
        parts.push(mask(&out.point_mask, ablation.no_points)?);
        parts.push(mask(&out.free_mask, ablation.no_free_space)?);
        let volume = Tensor::cat(&parts, 0)?.unsqueeze(0)?;
        Ok(LiftedVolume {
            volume,
            counts: out.counts,
            times,
        })
    }

    /// The second half: the neck and the heads `which` asks for on a `(1, F+2, D, H, W)`
    /// volume (heads not asked for are empty). Returns the heads and the neck and heads times.
    pub fn forward_volume(
        &self,
        volume: &Tensor,
        which: HeadSet,
    ) -> Result<(HeadsOutput, f64, f64), ReleasedError> {
        crate::cpu::check_volume(
            volume,
            self.volume_channels(),
            self.cfg.lifter.voxel_size_dhw,
        )
        .map_err(ReleasedError::Input)?;
        let t0 = Instant::now();
        let feat = self.net.neck.forward(volume)?;
        let neck_s = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let heads = match which {
            HeadSet::Occupancy => self.net.heads.forward_occupancy(&feat)?,
            HeadSet::All | HeadSet::Detection => self.net.heads.forward(&feat)?,
        };
        Ok((heads, neck_s, t0.elapsed().as_secs_f64()))
    }

    /// The released post-processing: heat-map NMS of the centerness, then threshold + top-k
    /// boxes in the voxel frame.
    pub fn decode(
        &self,
        heads: &HeadsOutput,
    ) -> Result<(Tensor, Vec<ObbDetections>), ReleasedError> {
        self.decode_at(heads, None)
    }

    /// [`Self::decode`] with another detection threshold than the config's (when given).
    pub fn decode_at(
        &self,
        heads: &HeadsOutput,
        det_thresh: Option<f32>,
    ) -> Result<(Tensor, Vec<ObbDetections>), ReleasedError> {
        let mut d = self.net.cfg.decode;
        if let Some(t) = det_thresh {
            d.det_thresh = t;
        }
        let nms = simple_nms3d(&heads.cent_pr, d.nms_radius)?;
        let obbs = voxel_to_obbs(&nms, &heads.bbox_pr, &heads.clas_pr, &d)?;
        Ok((nms, obbs))
    }
}
