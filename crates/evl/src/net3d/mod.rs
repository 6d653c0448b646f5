//! The released EVL 3D part: the `InvResnetFpn3d` neck, the four dense heads and box decoding.
//!
//! Input: the lifted volume `B,F+2,D,H,W` (features, point mask, free-space mask) in the voxel
//! frame. Output ([`Evl3dOutput`]): neck intermediates, raw and activated heads, the NMS'd
//! centerness and the top-k boxes as ObbTW rows in the voxel frame ([`transform_rows`] moves them
//! to the snippet or world frame). Module paths mirror the reference state_dict keys
//! (`neck.block1.inv_bottles.0.cnn1.weight`, `occ_head.bn1.running_var`, ...), so a checkpoint
//! loads through a `VarBuilder` at its root. BatchNorm runs in eval mode only.

mod decode;
mod heads;
mod layers;
mod neck;

use candle_core::Tensor;
use candle_nn::VarBuilder;
use egovox_geom::{Obb, Se3};
use egovox_metrics::detection::Detection;
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

pub use decode::{
    DecodeConfig, DecodedBox, OBB_ROW_LEN, ObbDetections, ObbRow, PAD_VAL, PoseTw, ROW_INST_ID,
    ROW_POSE, ROW_PROB, ROW_SEM_ID, compose_pose, invert_pose, simple_nms3d, transform_rows,
    voxel_to_obbs,
};
pub use heads::{EvlHeads, HeadActivation, HeadsOutput, VolumeCnnHead};
pub use layers::{BatchNorm3d, Conv3d};
pub use neck::{
    FpnUpConv3d, InvBottleneck3d, InvResnetBlock3d, InvResnetFpn3d, NECK_WIDTHS, NeckOutput,
};

/// Errors of the 3D network and decoding.
#[derive(Debug, thiserror::Error)]
pub enum Net3dError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("{what}: got shape {got:?}")]
    Shape { what: String, got: Vec<usize> },
    #[error("invalid 3D network configuration: {0}")]
    Config(String),
}

/// Configuration of the 3D part.
#[derive(Clone, Debug, PartialEq)]
pub struct Net3dConfig {
    /// Neck input channels: lifted features + 2 masks (release 66, lite 34).
    pub in_channels: usize,
    pub expansion: f64,
    pub head_hidden: usize,
    pub num_classes: usize,
    /// Grid size `[D, H, W]`.
    pub voxel_dims: [usize; 3],
    /// `[x_min, x_max, y_min, y_max, z_min, z_max]` (m).
    pub voxel_extent: [f64; 6],
    pub decode: DecodeConfig,
    pub activation: HeadActivation,
}

impl Net3dConfig {
    /// The released defaults for `feat_dim` lifted channels on an `n^3` grid over the 4 m cube.
    pub fn evl(feat_dim: usize, n: usize) -> Self {
        let extent = [-2.0, 2.0, 0.0, 4.0, -2.0, 2.0];
        let voxel_m = 4.0 / n as f64;
        Net3dConfig {
            in_channels: feat_dim + 2,
            expansion: 2.0,
            head_hidden: 256,
            num_classes: 29,
            voxel_dims: [n; 3],
            voxel_extent: extent,
            decode: DecodeConfig::evl(extent, voxel_m),
            activation: HeadActivation::evl(voxel_m),
        }
    }

    /// EVL release: 96^3 grid, 64 feature channels.
    pub fn release() -> Self {
        Self::evl(64, 96)
    }

    /// EVL lite: 48^3 grid, 32 feature channels.
    pub fn lite() -> Self {
        Self::evl(32, 48)
    }

    /// From the full model configuration.
    pub fn from_evl_config(cfg: &crate::config::EvlConfig) -> Result<Self, Net3dError> {
        let [d, h, w] = cfg.lifter.voxel_size_dhw;
        if d % 8 != 0 || h % 8 != 0 || w % 8 != 0 {
            return Err(Net3dError::Config(format!(
                "the neck needs grid sizes divisible by 8, got {:?}",
                cfg.lifter.voxel_size_dhw
            )));
        }
        let voxel_m = cfg.voxel_m();
        let dec = &cfg.decoding;
        Ok(Net3dConfig {
            in_channels: cfg.neck_input_dim(),
            expansion: cfg.neck.expansion as f64,
            head_hidden: cfg.heads.hidden_dim,
            num_classes: cfg.heads.num_classes,
            voxel_dims: [d, h, w],
            voxel_extent: cfg.lifter.voxel_extent,
            decode: DecodeConfig {
                voxel_extent: cfg.lifter.voxel_extent,
                nms_radius: cfg.nms_radius(),
                top_k: dec.top_k,
                det_thresh: dec.det_thresh as f32,
            },
            activation: HeadActivation {
                size_min: dec.size_min as f32,
                size_range: dec.size_range as f32,
                offset_max: (2.0 * voxel_m) as f32,
                yaw_max: dec.yaw_max as f32,
            },
        })
    }
}

/// Everything the 3D part computes for one input volume.
#[derive(Clone, Debug)]
pub struct Evl3dOutput {
    pub neck: NeckOutput,
    pub heads: HeadsOutput,
    /// Centerness after heat-map NMS, `B,1,D,H,W`.
    pub cent_pr_nms: Tensor,
    /// Top-k boxes per batch item, voxel frame.
    pub obbs: Vec<ObbDetections>,
}

/// Neck + heads + decoding.
#[derive(Clone, Debug)]
pub struct Evl3d {
    pub neck: InvResnetFpn3d,
    pub heads: EvlHeads,
    pub cfg: Net3dConfig,
}

impl Evl3d {
    /// Loads from a `VarBuilder` at the checkpoint root (keys `neck.*`, `occ_head.*`, ...).
    pub fn load(vb: VarBuilder, cfg: Net3dConfig) -> Result<Self, Net3dError> {
        let neck = InvResnetFpn3d::load(vb.pp("neck"), cfg.in_channels, cfg.expansion)?;
        let heads = EvlHeads::load(
            vb,
            neck.out_channels(),
            cfg.head_hidden,
            cfg.num_classes,
            cfg.activation,
        )?;
        Ok(Evl3d { neck, heads, cfg })
    }

    /// Runs the network and the post-processing on `volume` (`B,C_in,D,H,W`).
    pub fn forward(&self, volume: &Tensor) -> Result<Evl3dOutput, Net3dError> {
        let (_, c, d, h, w) = volume.dims5()?;
        if c != self.cfg.in_channels || [d, h, w] != self.cfg.voxel_dims {
            return Err(Net3dError::Shape {
                what: format!(
                    "the volume must be B,{},{:?}",
                    self.cfg.in_channels, self.cfg.voxel_dims
                ),
                got: volume.dims().to_vec(),
            });
        }
        let neck = self.neck.forward_all(volume)?;
        let heads = self.heads.forward(&neck.fpn1)?;
        let cent_pr_nms = simple_nms3d(&heads.cent_pr, self.cfg.decode.nms_radius)?;
        let obbs = voxel_to_obbs(
            &cent_pr_nms,
            &heads.bbox_pr,
            &heads.clas_pr,
            &self.cfg.decode,
        )?;
        Ok(Evl3dOutput {
            neck,
            heads,
            cent_pr_nms,
            obbs,
        })
    }
}

/// The valid rows of a decoding as metric detections (in the frame of the rows).
pub fn detections_from_rows(dets: &ObbDetections) -> Vec<Detection> {
    dets.rows[..dets.num_valid()]
        .iter()
        .map(|r| {
            let p = ROW_POSE;
            let rot = Matrix3::new(
                r[p] as f64,
                r[p + 1] as f64,
                r[p + 2] as f64,
                r[p + 3] as f64,
                r[p + 4] as f64,
                r[p + 5] as f64,
                r[p + 6] as f64,
                r[p + 7] as f64,
                r[p + 8] as f64,
            );
            let t = Vector3::new(r[p + 9] as f64, r[p + 10] as f64, r[p + 11] as f64);
            let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&rot));
            Detection {
                obb: Obb {
                    t_world_object: Se3::from_parts(Translation3::from(t), q),
                    size: Vector3::new(
                        (r[1] - r[0]) as f64,
                        (r[3] - r[2]) as f64,
                        (r[5] - r[4]) as f64,
                    ),
                },
                class_id: r[ROW_SEM_ID] as u32,
                score: r[ROW_PROB] as f64,
            }
        })
        .collect()
}
