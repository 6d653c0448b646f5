//! EVL training losses on the heads' outputs against the dense voxel targets.
//!
//! Inputs: [`HeadsOutput`] (batch 1, `B,C,D,H,W`) and [`Targets`] (no batch dimension). Output:
//! the weighted total (a scalar tensor to backpropagate) and every term as f32. Terms (released
//! EVL, REFERENCE section 4): centerness sigmoid focal loss (alpha 0.25, gamma 2, soft targets,
//! mean over all voxels as released, or summed and divided by the number of box centres as
//! CenterNet does, [`CenternessNorm`]), class focal loss on the softmax (mean over box voxels), occupancy L2
//! on the sigmoid (or focal, the paper) over observed voxels, L1 total variation of the
//! occupancy probabilities, and a box loss. The box loss is NOT the released rotated 3D IoU: it
//! is `1 - IoU` of the two boxes after aligning the prediction with the GT box frame (exact
//! centre offset, both sizes, the yaw difference ignored) plus an L1 on the 7 decoded box
//! parameters (sizes, offsets, yaw), which is what trains the yaw; both over box voxels.

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::data::Targets;
use egovox_evl::net3d::HeadsOutput;

/// Loss weights (released EVL defaults in [`LossWeights::default`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    pub occupancy: f64,
    pub tv: f64,
    pub centerness: f64,
    pub class: f64,
    pub iou: f64,
    /// L1 on the decoded box parameters (not in the reference; it carries the yaw).
    pub box_l1: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            occupancy: 10.0,
            tv: 0.01,
            centerness: 10.0,
            class: 0.1,
            iou: 0.5,
            box_l1: 0.5,
        }
    }
}

/// The occupancy loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OccupancyLoss {
    /// Squared error of the sigmoid (released code).
    #[default]
    L2,
    /// Sigmoid focal loss with the soft targets (the paper).
    Focal,
}

/// How the centerness focal loss is normalised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CenternessNorm {
    /// Mean over all voxels (released code). On a 32^3 grid with a few objects the term is
    /// ~1e-3 and barely trains a small model from scratch.
    #[default]
    Mean,
    /// Sum over all voxels divided by the number of box centres in the grid (at least 1), so
    /// each object weighs the same whatever the grid size (CenterNet's normalisation).
    Centres,
}

/// Loss settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    pub weights: LossWeights,
    pub occupancy: OccupancyLoss,
    pub focal_alpha: f64,
    pub focal_gamma: f64,
    #[serde(default)]
    pub centerness_norm: CenternessNorm,
}

impl LossConfig {
    /// Reads a loss config from JSON (every field but `centerness_norm` required).
    pub fn load(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            weights: LossWeights::default(),
            occupancy: OccupancyLoss::L2,
            focal_alpha: 0.25,
            focal_gamma: 2.0,
            centerness_norm: CenternessNorm::Mean,
        }
    }
}

/// Unweighted loss terms and the weighted total of one step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LossTerms {
    pub total: f32,
    pub occupancy: f32,
    pub tv: f32,
    pub centerness: f32,
    pub class: f32,
    pub iou: f32,
    pub box_l1: f32,
}

/// The total loss tensor and its terms.
#[derive(Debug, Clone)]
pub struct Losses {
    /// Scalar: weighted sum of the terms.
    pub total: Tensor,
    pub centerness: Tensor,
    pub class: Tensor,
    pub occupancy: Tensor,
    pub tv: Tensor,
    pub iou: Tensor,
    pub box_l1: Tensor,
}

impl Losses {
    /// The terms as numbers.
    pub fn terms(&self) -> candle_core::Result<LossTerms> {
        let s = |t: &Tensor| -> candle_core::Result<f32> { t.to_scalar::<f32>() };
        Ok(LossTerms {
            total: s(&self.total)?,
            occupancy: s(&self.occupancy)?,
            tv: s(&self.tv)?,
            centerness: s(&self.centerness)?,
            class: s(&self.class)?,
            iou: s(&self.iou)?,
            box_l1: s(&self.box_l1)?,
        })
    }
}

/// `x^gamma` for `x >= 0` with a finite gradient at 0 (the common gammas exactly).
fn pow_gamma(x: &Tensor, gamma: f64) -> candle_core::Result<Tensor> {
    if gamma == 2.0 {
        x.sqr()
    } else if gamma == 1.0 {
        Ok(x.clone())
    } else if gamma == 0.0 {
        x.ones_like()
    } else {
        x.clamp(1e-12, f64::INFINITY)?.powf(gamma)
    }
}

/// `sum(x * mask) / max(sum(mask), 1)`.
fn masked_mean(x: &Tensor, mask: &Tensor) -> candle_core::Result<Tensor> {
    let n = mask.sum_all()?.to_scalar::<f32>()?.max(1.0);
    x.broadcast_mul(mask)?.sum_all()? / f64::from(n)
}

/// Per-element sigmoid focal loss (torchvision `sigmoid_focal_loss`) of `logits` against soft
/// targets in [0, 1]; the BCE is evaluated from the logits for stability.
pub fn sigmoid_focal(
    logits: &Tensor,
    target: &Tensor,
    alpha: f64,
    gamma: f64,
) -> candle_core::Result<Tensor> {
    let p = candle_nn::ops::sigmoid(logits)?;
    // BCE(x, t) = max(x, 0) - x t + log(1 + exp(-|x|))
    let ce = ((logits.relu()? - (logits * target)?)?
        + logits.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?)?;
    let one_minus_t = target.affine(-1.0, 1.0)?;
    let p_t = ((&p * target)? + (p.affine(-1.0, 1.0)? * &one_minus_t)?)?;
    let modulator = pow_gamma(&p_t.affine(-1.0, 1.0)?, gamma)?;
    let loss = (ce * modulator)?;
    if alpha >= 0.0 {
        let alpha_t = (target.affine(alpha, 0.0)? + one_minus_t.affine(1.0 - alpha, 0.0)?)?;
        loss * alpha_t
    } else {
        Ok(loss)
    }
}

/// Focal cross-entropy of class logits `B,K,D,H,W` against ids `(D, H, W)`, masked mean.
pub fn class_focal(
    logits: &Tensor,
    ids: &Tensor,
    mask: &Tensor,
    gamma: f64,
) -> candle_core::Result<Tensor> {
    let (_, k, d, h, w) = logits.dims5()?;
    let ids: Vec<u32> = ids.flatten_all()?.to_dtype(DType::U32)?.to_vec1()?;
    let n = d * h * w;
    let mut onehot = vec![0f32; k * n];
    for (i, &c) in ids.iter().enumerate() {
        // Ids outside the head's classes cannot be scored; their voxels contribute 0.
        if (c as usize) < k {
            onehot[c as usize * n + i] = 1.0;
        }
    }
    let onehot = Tensor::from_vec(onehot, (1, k, d, h, w), &Device::Cpu)?;
    let logp = candle_nn::ops::log_softmax(logits, 1)?;
    let logp_y = (logp * onehot)?.sum_keepdim(1)?;
    let p_y = logp_y.exp()?;
    let loss = (pow_gamma(&p_y.affine(-1.0, 1.0)?, gamma)? * logp_y.neg()?)?;
    masked_mean(&loss, &mask.reshape((1, 1, d, h, w))?)
}

/// `1 - IoU` of predicted and GT boxes aligned in the GT box frame, per voxel `(1,1,D,H,W)`.
/// Both `B,7,D,H,W` = sizes (m), offsets (m; centre = voxel centre - offset), yaw (rad).
pub fn aligned_iou_loss(pred: &Tensor, gt: &Tensor) -> candle_core::Result<Tensor> {
    let sp = pred.narrow(1, 0, 3)?;
    let sg = gt.narrow(1, 0, 3)?;
    // pred centre - GT centre (same voxel) = GT offset - predicted offset.
    let delta = (gt.narrow(1, 3, 3)? - pred.narrow(1, 3, 3)?)?;
    let yaw = gt.narrow(1, 6, 1)?;
    let (c, s) = (yaw.cos()?, yaw.sin()?);
    let dx = delta.narrow(1, 0, 1)?;
    let dy = delta.narrow(1, 1, 1)?;
    let dz = delta.narrow(1, 2, 1)?;
    let dx_g = ((&c * &dx)? + (&s * &dy)?)?;
    let dy_g = ((&c * &dy)? - (&s * &dx)?)?;
    let delta_g = Tensor::cat(&[dx_g, dy_g, dz], 1)?;
    let half_p = (&sp * 0.5)?;
    let half_g = (&sg * 0.5)?;
    let lo = (&delta_g - &half_p)?.maximum(&half_g.neg()?)?;
    let hi = (&delta_g + &half_p)?.minimum(&half_g)?;
    let overlap = (hi - lo)?.relu()?;
    let prod = |t: &Tensor| -> candle_core::Result<Tensor> {
        (t.narrow(1, 0, 1)? * t.narrow(1, 1, 1)?)? * t.narrow(1, 2, 1)?
    };
    let inter = prod(&overlap)?;
    let union = ((prod(&sp)? + prod(&sg)?)? - &inter)?;
    let iou = (inter / (union + 1e-6)?)?;
    iou.affine(-1.0, 1.0)
}

/// L1 total variation of `B,C,D,H,W`: the mean absolute difference along each axis, summed.
pub fn total_variation(x: &Tensor) -> candle_core::Result<Tensor> {
    let mut tv: Option<Tensor> = None;
    for axis in 2..5 {
        let n = x.dim(axis)?;
        if n < 2 {
            continue;
        }
        let diff = (x.narrow(axis, 1, n - 1)? - x.narrow(axis, 0, n - 1)?)?
            .abs()?
            .mean_all()?;
        tv = Some(match tv {
            None => diff,
            Some(acc) => (acc + diff)?,
        });
    }
    match tv {
        Some(t) => Ok(t),
        None => Tensor::new(0f32, x.device()),
    }
}

/// All terms and the weighted total for one snippet.
pub fn compute_losses(
    heads: &HeadsOutput,
    targets: &Targets,
    cfg: &LossConfig,
) -> candle_core::Result<Losses> {
    let b = |t: &Tensor| t.unsqueeze(0);
    let (alpha, gamma) = (cfg.focal_alpha, cfg.focal_gamma);
    let cent_t = b(&targets.centerness)?;
    let cent_focal = sigmoid_focal(&heads.cent_logits, &cent_t, alpha, gamma)?;
    let centerness = match cfg.centerness_norm {
        CenternessNorm::Mean => cent_focal.mean_all()?,
        CenternessNorm::Centres => {
            // The splat is exactly 1 at each centre voxel and below 1 elsewhere.
            let centres = cent_t.ge(1.0f32)?.to_dtype(DType::F32)?.sum_all()?;
            let n = centres.to_scalar::<f32>()?.max(1.0);
            (cent_focal.sum_all()? / f64::from(n))?
        }
    };
    let class = class_focal(
        &heads.clas_logits,
        &targets.class_ids,
        &targets.class_mask,
        gamma,
    )?;
    let occ_t = b(&targets.occupancy)?;
    let occ_mask = b(&targets.occupancy_mask)?;
    let occ = match cfg.occupancy {
        OccupancyLoss::L2 => (&heads.occ_pr - &occ_t)?.sqr()?,
        OccupancyLoss::Focal => sigmoid_focal(&heads.occ_logits, &occ_t, alpha, gamma)?,
    };
    let occupancy = masked_mean(&occ, &occ_mask)?;
    let tv = total_variation(&heads.occ_pr)?;
    let box_t = b(&targets.boxes)?;
    let box_mask = b(&targets.box_mask)?;
    let iou = masked_mean(&aligned_iou_loss(&heads.bbox_pr, &box_t)?, &box_mask)?;
    let l1 = (&heads.bbox_pr - &box_t)?.abs()?.sum_keepdim(1)?;
    let box_l1 = masked_mean(&l1, &box_mask)?;
    let w = &cfg.weights;
    let total = [
        (&occupancy, w.occupancy),
        (&tv, w.tv),
        (&centerness, w.centerness),
        (&class, w.class),
        (&iou, w.iou),
        (&box_l1, w.box_l1),
    ]
    .into_iter()
    .try_fold(Tensor::new(0f32, &Device::Cpu)?, |acc, (t, wt)| {
        acc + (t * wt)?
    })?;
    Ok(Losses {
        total,
        centerness,
        class,
        occupancy,
        tv,
        iou,
        box_l1,
    })
}
