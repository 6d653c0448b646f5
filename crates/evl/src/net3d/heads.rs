//! The four dense EVL heads on the neck output, and their activations.
//!
//! Each head (`VolumeCNNHead`, 2 layers): `Conv3d 3x3x3 (64 -> hidden) -> BN -> ReLU -> Conv3d
//! 1x1x1`. Occupancy (1 ch) and centerness (1 ch) go through a sigmoid; the box head (7 ch) gives
//! sizes `size_min + size_range * sigmoid` (m), centre offsets `offset_max * tanh` with
//! `offset_max = 2 * voxel_m`, and yaw `yaw_max * tanh` (rad); the class head (29 ch) a softmax
//! over channels. Module paths: `occ_head`, `cent_head`, `bbox_head`, `clas_head`.
//! [`EvlHeads::forward`] evaluates the four heads with the fused tile kernel (inference);
//! [`EvlHeads::forward_differentiable`] runs the layer by layer graph for training.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

use super::Net3dError;
use super::layers::{BatchNorm3d, Conv3d};
use egovox_ops::{FusedHeads, HeadTensors};

/// `VolumeCNNHead` with `num_layers = 2` (`conv1`, `bn1`, `conv2`).
#[derive(Clone, Debug)]
pub struct VolumeCnnHead {
    conv1: Conv3d,
    bn1: BatchNorm3d,
    conv2: Conv3d,
}

impl VolumeCnnHead {
    pub fn load(
        vb: VarBuilder,
        c_in: usize,
        hidden: usize,
        c_out: usize,
    ) -> Result<Self, Net3dError> {
        Ok(VolumeCnnHead {
            conv1: Conv3d::load(vb.pp("conv1"), c_in, hidden, 3, 1, 1)?,
            bn1: BatchNorm3d::load(vb.pp("bn1"), hidden)?,
            conv2: Conv3d::load(vb.pp("conv2"), hidden, c_out, 1, 1, 0)?,
        })
    }

    /// Raw logits.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor, Net3dError> {
        // BN sits between the conv and the ReLU here, so the ReLU cannot be fused
        let y = self.bn1.forward(&self.conv1.forward(x)?)?.relu()?;
        Ok(self.conv2.forward(&y)?)
    }

    fn tensors(&self) -> HeadTensors<'_> {
        let (bn_weight, bn_bias, bn_mean, bn_var, bn_eps) = self.bn1.parts();
        HeadTensors {
            w1: self.conv1.weight(),
            b1: self.conv1.bias(),
            bn_weight,
            bn_bias,
            bn_mean,
            bn_var,
            bn_eps,
            w2: self.conv2.weight(),
            b2: self.conv2.bias(),
        }
    }
}

/// Constants of the head activations (released EVL defaults in [`HeadActivation::evl`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadActivation {
    pub size_min: f32,
    pub size_range: f32,
    pub offset_max: f32,
    pub yaw_max: f32,
}

impl HeadActivation {
    /// Sizes in [0.1, 6.0] m, offsets up to two voxels, yaw up to 1.6 rad.
    pub fn evl(voxel_m: f64) -> Self {
        HeadActivation {
            size_min: 0.1,
            // the reference multiplies by the f64 `6.0 - 0.1`, rounded to f32 by the tensor op
            size_range: (6.0f64 - 0.1) as f32,
            offset_max: (2.0 * voxel_m) as f32,
            yaw_max: 1.6,
        }
    }
}

/// Raw and activated outputs of the four heads, all `B,C,D,H,W`.
#[derive(Clone, Debug)]
pub struct HeadsOutput {
    pub occ_logits: Tensor,
    pub cent_logits: Tensor,
    pub bbox_logits: Tensor,
    pub clas_logits: Tensor,
    /// sigmoid(occupancy)
    pub occ_pr: Tensor,
    /// sigmoid(centerness)
    pub cent_pr: Tensor,
    /// sizes (3, m), offsets (3, m), yaw (1, rad)
    pub bbox_pr: Tensor,
    /// class softmax
    pub clas_pr: Tensor,
}

/// The occupancy, centerness, box and class heads.
#[derive(Clone, Debug)]
pub struct EvlHeads {
    occ_head: VolumeCnnHead,
    cent_head: VolumeCnnHead,
    bbox_head: VolumeCnnHead,
    clas_head: VolumeCnnHead,
    act: HeadActivation,
    /// the four heads packed for [`FusedHeads`] (a copy of the weights above), for weights on
    /// the CPU (the fused kernel is CPU code)
    fused: Option<std::sync::Arc<FusedHeads>>,
}

impl EvlHeads {
    /// Loads the heads from the checkpoint root `vb` (paths `occ_head.*`, ...).
    pub fn load(
        vb: VarBuilder,
        c_in: usize,
        hidden: usize,
        num_classes: usize,
        act: HeadActivation,
    ) -> Result<Self, Net3dError> {
        let occ_head = VolumeCnnHead::load(vb.pp("occ_head"), c_in, hidden, 1)?;
        let cent_head = VolumeCnnHead::load(vb.pp("cent_head"), c_in, hidden, 1)?;
        let bbox_head = VolumeCnnHead::load(vb.pp("bbox_head"), c_in, hidden, 7)?;
        let clas_head = VolumeCnnHead::load(vb.pp("clas_head"), c_in, hidden, num_classes)?;
        let fused = if vb.device().is_cpu() {
            Some(std::sync::Arc::new(FusedHeads::new(
                &[
                    occ_head.tensors(),
                    cent_head.tensors(),
                    bbox_head.tensors(),
                    clas_head.tensors(),
                ],
                occ_head.conv1.config(),
            )?))
        } else {
            None
        };
        Ok(EvlHeads {
            occ_head,
            cent_head,
            bbox_head,
            clas_head,
            act,
            fused,
        })
    }

    /// Box activation of `B,7,D,H,W` logits (see the module docs).
    pub fn activate_bbox(&self, logits: &Tensor) -> Result<Tensor, Net3dError> {
        let a = self.act;
        let sizes = candle_nn::ops::sigmoid(&logits.narrow(1, 0, 3)?)?
            .affine(a.size_range as f64, a.size_min as f64)?;
        let offsets = (logits.narrow(1, 3, 3)?.tanh()? * a.offset_max as f64)?;
        let yaw = (logits.narrow(1, 6, 1)?.tanh()? * a.yaw_max as f64)?;
        Ok(Tensor::cat(&[sizes, offsets, yaw], 1)?)
    }

    /// Runs the four heads on the neck output with the fused kernel (no autograd graph; the
    /// outputs equal [`Self::forward_differentiable`] up to float rounding). Off the CPU the
    /// heads run layer by layer, still without a graph.
    pub fn forward(&self, feat: &Tensor) -> Result<HeadsOutput, Net3dError> {
        let fused = match &self.fused {
            Some(f) if !egovox_ops::off_cpu(feat) => f,
            _ => return self.forward_differentiable(&feat.detach()),
        };
        let logits = fused.forward(&feat.detach())?;
        let [occ, cent, bbox, clas]: [Tensor; 4] = logits
            .try_into()
            .map_err(|_| Net3dError::Config("fused heads returned a wrong count".to_string()))?;
        self.activate(occ, cent, bbox, clas)
    }

    /// Only the occupancy head (what the occupancy node needs); the other outputs are empty.
    pub fn forward_occupancy(&self, feat: &Tensor) -> Result<HeadsOutput, Net3dError> {
        let occ_logits = self.occ_head.forward(&feat.detach())?;
        let (dtype, dev) = (occ_logits.dtype(), occ_logits.device().clone());
        let empty = || Tensor::zeros(0, dtype, &dev);
        Ok(HeadsOutput {
            occ_pr: candle_nn::ops::sigmoid(&occ_logits)?,
            occ_logits,
            cent_logits: empty()?,
            bbox_logits: empty()?,
            clas_logits: empty()?,
            cent_pr: empty()?,
            bbox_pr: empty()?,
            clas_pr: empty()?,
        })
    }

    /// Runs the four heads layer by layer, differentiable w.r.t. the input and the weights.
    pub fn forward_differentiable(&self, feat: &Tensor) -> Result<HeadsOutput, Net3dError> {
        let occ_logits = self.occ_head.forward(feat)?;
        let cent_logits = self.cent_head.forward(feat)?;
        let bbox_logits = self.bbox_head.forward(feat)?;
        let clas_logits = self.clas_head.forward(feat)?;
        self.activate(occ_logits, cent_logits, bbox_logits, clas_logits)
    }

    fn activate(
        &self,
        occ_logits: Tensor,
        cent_logits: Tensor,
        bbox_logits: Tensor,
        clas_logits: Tensor,
    ) -> Result<HeadsOutput, Net3dError> {
        let occ_pr = candle_nn::ops::sigmoid(&occ_logits)?;
        let cent_pr = candle_nn::ops::sigmoid(&cent_logits)?;
        let bbox_pr = self.activate_bbox(&bbox_logits)?;
        let clas_pr = candle_nn::ops::softmax(&clas_logits, 1)?;
        Ok(HeadsOutput {
            occ_logits,
            cent_logits,
            bbox_logits,
            clas_logits,
            occ_pr,
            cent_pr,
            bbox_pr,
            clas_pr,
        })
    }
}
