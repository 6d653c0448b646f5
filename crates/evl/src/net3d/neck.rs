//! The released EVL neck `InvResnetFpn3d`: four stages of inverted-bottleneck residual blocks
//! (widths `[C_in, 64, 96, 128, 160]`, strides `[1, 2, 2, 2]`, 2 blocks per stage, expansion 2)
//! and a 3-level FPN decoder back to full resolution with 64 channels.
//!
//! Bottleneck: `1x1x1 conv -> ReLU -> 3x3x3 conv (stride) -> ReLU -> 1x1x1 conv`, `+ x` when the
//! block keeps stride 1 and width, then BatchNorm (after the add, no ReLU after it). FPN level:
//! `BN(cnn_up(upsample_x2(coarse, align_corners=True) + cnn_lat(skip)))`, where the 1x1x1 lateral
//! maps the fine skip to the coarse width and the 3x3x3 `cnn_up` maps back to the fine width.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

use super::Net3dError;
use super::layers::{BatchNorm3d, Conv3d};
use egovox_ops::upsample_trilinear3d_x2;

/// Released neck widths after the input (`neck_hidden_dims` of the configs is ignored there).
pub const NECK_WIDTHS: [usize; 4] = [64, 96, 128, 160];

/// `InvBottleNeck3d` (`cnn1`, `cnn2`, `cnn3`, `norm`).
#[derive(Clone, Debug)]
pub struct InvBottleneck3d {
    cnn1: Conv3d,
    cnn2: Conv3d,
    cnn3: Conv3d,
    norm: BatchNorm3d,
    residual: bool,
}

impl InvBottleneck3d {
    /// Hidden width `floor(c_in * expansion)` (reference `int(math.floor(dim_in * expansion))`).
    pub fn load(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        stride: usize,
        expansion: f64,
    ) -> Result<Self, Net3dError> {
        let hidden = (c_in as f64 * expansion).floor() as usize;
        Ok(InvBottleneck3d {
            cnn1: Conv3d::load(vb.pp("cnn1"), c_in, hidden, 1, 1, 0)?,
            cnn2: Conv3d::load(vb.pp("cnn2"), hidden, hidden, 3, stride, 1)?,
            cnn3: Conv3d::load(vb.pp("cnn3"), hidden, c_out, 1, 1, 0)?,
            norm: BatchNorm3d::load(vb.pp("norm"), c_out)?,
            residual: stride == 1 && c_in == c_out,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor, Net3dError> {
        let y = self.cnn1.forward_relu(x)?;
        let y = self.cnn2.forward_relu(&y)?;
        let y = self.cnn3.forward(&y)?;
        let y = if self.residual { (y + x)? } else { y };
        Ok(self.norm.forward(&y)?)
    }
}

/// `InvResnetBlock3d`: bottlenecks under `inv_bottles.{i}`; only the first one strides.
#[derive(Clone, Debug)]
pub struct InvResnetBlock3d {
    inv_bottles: Vec<InvBottleneck3d>,
}

impl InvResnetBlock3d {
    pub fn load(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        num_bottles: usize,
        stride: usize,
        expansion: f64,
    ) -> Result<Self, Net3dError> {
        let vb = vb.pp("inv_bottles");
        let mut inv_bottles = Vec::with_capacity(num_bottles);
        for i in 0..num_bottles {
            let (ci, s) = if i == 0 { (c_in, stride) } else { (c_out, 1) };
            inv_bottles.push(InvBottleneck3d::load(vb.pp(i), ci, c_out, s, expansion)?);
        }
        Ok(InvResnetBlock3d { inv_bottles })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor, Net3dError> {
        let mut x = x.clone();
        for b in &self.inv_bottles {
            x = b.forward(&x)?;
        }
        Ok(x)
    }
}

/// `FpnUpConv3d` (`cnn_up`, `cnn_lat`, `norm`): coarse `c_coarse` + fine skip `c_fine` -> `c_fine`.
#[derive(Clone, Debug)]
pub struct FpnUpConv3d {
    cnn_up: Conv3d,
    cnn_lat: Conv3d,
    norm: BatchNorm3d,
}

impl FpnUpConv3d {
    pub fn load(vb: VarBuilder, c_coarse: usize, c_fine: usize) -> Result<Self, Net3dError> {
        Ok(FpnUpConv3d {
            cnn_up: Conv3d::load(vb.pp("cnn_up"), c_coarse, c_fine, 3, 1, 1)?,
            cnn_lat: Conv3d::load(vb.pp("cnn_lat"), c_fine, c_coarse, 1, 1, 0)?,
            norm: BatchNorm3d::load(vb.pp("norm"), c_fine)?,
        })
    }

    pub fn forward(&self, coarse: &Tensor, skip: &Tensor) -> Result<Tensor, Net3dError> {
        let (_, _, d, h, w) = coarse.dims5()?;
        let (_, _, fd, fh, fw) = skip.dims5()?;
        if [2 * d, 2 * h, 2 * w] != [fd, fh, fw] {
            return Err(Net3dError::Shape {
                what: format!("FPN skip must be twice the coarse grid {:?}", [d, h, w]),
                got: skip.dims().to_vec(),
            });
        }
        let up = upsample_trilinear3d_x2(coarse, true)?;
        let lat = self.cnn_lat.forward(skip)?;
        let y = self.cnn_up.forward(&(up + lat)?)?;
        Ok(self.norm.forward(&y)?)
    }
}

/// All stage and FPN outputs of the neck (`fpn1` is the neck output).
#[derive(Clone, Debug)]
pub struct NeckOutput {
    pub block1: Tensor,
    pub block2: Tensor,
    pub block3: Tensor,
    pub block4: Tensor,
    pub fpn3: Tensor,
    pub fpn2: Tensor,
    pub fpn1: Tensor,
}

/// `InvResnetFpn3d` with the released configuration.
#[derive(Clone, Debug)]
pub struct InvResnetFpn3d {
    block1: InvResnetBlock3d,
    block2: InvResnetBlock3d,
    block3: InvResnetBlock3d,
    block4: InvResnetBlock3d,
    fpn1: FpnUpConv3d,
    fpn2: FpnUpConv3d,
    fpn3: FpnUpConv3d,
}

impl InvResnetFpn3d {
    /// Loads the neck under `vb` (the `neck` prefix of the checkpoint) for `c_in` input channels.
    pub fn load(vb: VarBuilder, c_in: usize, expansion: f64) -> Result<Self, Net3dError> {
        let [w1, w2, w3, w4] = NECK_WIDTHS;
        Ok(InvResnetFpn3d {
            block1: InvResnetBlock3d::load(vb.pp("block1"), c_in, w1, 2, 1, expansion)?,
            block2: InvResnetBlock3d::load(vb.pp("block2"), w1, w2, 2, 2, expansion)?,
            block3: InvResnetBlock3d::load(vb.pp("block3"), w2, w3, 2, 2, expansion)?,
            block4: InvResnetBlock3d::load(vb.pp("block4"), w3, w4, 2, 2, expansion)?,
            fpn1: FpnUpConv3d::load(vb.pp("fpn1"), w2, w1)?,
            fpn2: FpnUpConv3d::load(vb.pp("fpn2"), w3, w2)?,
            fpn3: FpnUpConv3d::load(vb.pp("fpn3"), w4, w3)?,
        })
    }

    /// Output channels (64).
    pub fn out_channels(&self) -> usize {
        NECK_WIDTHS[0]
    }

    /// Runs the neck and keeps every intermediate.
    pub fn forward_all(&self, x: &Tensor) -> Result<NeckOutput, Net3dError> {
        let block1 = self.block1.forward(x)?;
        let block2 = self.block2.forward(&block1)?;
        let block3 = self.block3.forward(&block2)?;
        let block4 = self.block4.forward(&block3)?;
        let fpn3 = self.fpn3.forward(&block4, &block3)?;
        let fpn2 = self.fpn2.forward(&fpn3, &block2)?;
        let fpn1 = self.fpn1.forward(&fpn2, &block1)?;
        Ok(NeckOutput {
            block1,
            block2,
            block3,
            block4,
            fpn3,
            fpn2,
            fpn1,
        })
    }

    /// Runs the neck: `B,C_in,D,H,W` -> `B,64,D,H,W` (D, H, W divisible by 8).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor, Net3dError> {
        Ok(self.forward_all(x)?.fpn1)
    }
}
