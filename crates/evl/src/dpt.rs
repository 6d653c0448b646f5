//! DPT upsampler (reference `DPTOri`): multi-layer ViT tokens to a dense 2D feature map.
//!
//! Input: 4 feature maps `(N, C_in, h, w)` (DINOv2 blocks 3/6/9/12, raw image orientation).
//! Output: `(N, out_dim, 16h, 16w)` (18x18 tokens -> 288x288, not the 240 px image size).
//! Structure: 1x1 convs to `hidden`, resampling x4 (ConvTranspose k3 s4 + zero pad), x2
//! (ConvTranspose k3 s2 p1 + pad), x1 (3x3 conv), x1/2 (3x3 conv s2), fusion from coarse to fine
//! with residual conv units and bilinear (align_corners=True) upsampling, then x2, 3x3 conv,
//! ReLU, x2, 1x1 conv. Weights under `backbone3d.head` of the reference state_dict.

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{ConvTranspose2d, ConvTranspose2dConfig, VarBuilder};

use crate::vit::{bilinear_matrix_align_corners, resample_separable};

/// A 2D convolution run by egovox-ops' conv3d kernels on a depth-1 volume (`k x k` taps as
/// `1 x k x k`), faster than candle's CPU conv2d on the DPT's 256-channel maps (measured in
/// docs/BENCHMARKS.md); off the CPU the same op takes candle's path. Weights and bias as
/// PyTorch's `Conv2d`.
#[derive(Debug, Clone)]
struct Conv2d {
    /// `C_out x C_in x 1 x k x k`.
    weight: Tensor,
    bias: Tensor,
    cfg: egovox_ops::Conv3dConfig,
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        egovox_ops::conv3d(&x.unsqueeze(2)?, &self.weight, Some(&self.bias), self.cfg)?.squeeze(2)
    }
}

fn conv2d(
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    padding: usize,
    vb: VarBuilder,
) -> Result<Conv2d> {
    Ok(Conv2d {
        weight: vb.get((c_out, c_in, k, k), "weight")?.unsqueeze(2)?,
        bias: vb.get(c_out, "bias")?,
        cfg: egovox_ops::Conv3dConfig {
            stride: [1, stride, stride],
            padding: [0, padding, padding],
        },
    })
}

fn conv_transpose2d(
    c: usize,
    k: usize,
    stride: usize,
    padding: usize,
    vb: VarBuilder,
) -> Result<ConvTranspose2d> {
    let cfg = ConvTranspose2dConfig {
        stride,
        padding,
        ..Default::default()
    };
    // PyTorch layout (in, out, kh, kw), which candle uses too.
    Ok(ConvTranspose2d::new(
        vb.get((c, c, k, k), "weight")?,
        Some(vb.get(c, "bias")?),
        cfg,
    ))
}

/// Bilinear resize (align_corners=True) of `(N, C, H, W)` to `(ho, wo)`.
pub fn resize_bilinear_align_corners(x: &Tensor, ho: usize, wo: usize) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    if (h, w) == (ho, wo) {
        return Ok(x.clone());
    }
    let dev = x.device();
    let my = Tensor::from_vec(bilinear_matrix_align_corners(h, ho), (ho, h), dev)?;
    let mx = Tensor::from_vec(bilinear_matrix_align_corners(w, wo), (wo, w), dev)?;
    resample_separable(x, &my, &mx)
}

/// `relu(conv(relu(conv(x)))) + x`.
struct ResidualConvUnit {
    conv0: Conv2d,
    conv2: Conv2d,
}

impl ResidualConvUnit {
    fn new(c: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            conv0: conv2d(c, c, 3, 1, 1, vb.pp("conv.0"))?,
            conv2: conv2d(c, c, 3, 1, 1, vb.pp("conv.2"))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.conv0.forward(x)?.relu()?;
        let y = self.conv2.forward(&y)?.relu()?;
        y + x
    }
}

/// Fusion block: `rcu2(rcu1(x) + skip)` (or `rcu2(x)` at the coarsest level).
struct FusionBlock {
    rcu1: Option<ResidualConvUnit>,
    rcu2: ResidualConvUnit,
}

impl FusionBlock {
    fn new(c: usize, with_skip: bool, vb: VarBuilder) -> Result<Self> {
        let rcu1 = if with_skip {
            Some(ResidualConvUnit::new(c, vb.pp("resConfUnit1"))?)
        } else {
            None
        };
        Ok(Self {
            rcu1,
            rcu2: ResidualConvUnit::new(c, vb.pp("resConfUnit2"))?,
        })
    }

    fn forward(&self, x: &Tensor, skip: Option<&Tensor>) -> Result<Tensor> {
        let x = match (&self.rcu1, skip) {
            (Some(rcu1), Some(skip)) => (rcu1.forward(x)? + skip)?,
            (None, Some(_)) => candle_core::bail!("fusion block built without skip got a skip"),
            _ => x.clone(),
        };
        self.rcu2.forward(&x)
    }
}

/// Intermediates of one DPT forward (names of the reference modules).
pub struct DptTrace {
    pub conv_0: Tensor,
    /// ConvTranspose output before the zero pad.
    pub resample_conv0: Tensor,
    pub ref_3: Tensor,
    pub ref_2: Tensor,
    pub ref_1: Tensor,
    pub ref_0: Tensor,
    /// Before the ReLU.
    pub conv_up1: Tensor,
    pub conv_final: Tensor,
}

/// The DPT upsampler.
pub struct Dpt {
    convs: [Conv2d; 4],
    resample0: ConvTranspose2d,
    resample1: ConvTranspose2d,
    resample2: Conv2d,
    resample3: Conv2d,
    refs: [FusionBlock; 4],
    conv_up1: Conv2d,
    conv_final: Conv2d,
}

impl Dpt {
    /// Builds the DPT; `vb` points at `backbone3d.head`.
    pub fn new(input_dim: usize, hidden: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let c = |i: usize| conv2d(input_dim, hidden, 1, 1, 0, vb.pp(format!("conv_{i}")));
        let r = |i: usize| FusionBlock::new(hidden, i != 3, vb.pp(format!("ref_{i}")));
        Ok(Self {
            convs: [c(0)?, c(1)?, c(2)?, c(3)?],
            resample0: conv_transpose2d(hidden, 3, 4, 0, vb.pp("resample_conv0"))?,
            resample1: conv_transpose2d(hidden, 3, 2, 1, vb.pp("resample_conv1"))?,
            resample2: conv2d(hidden, hidden, 3, 1, 1, vb.pp("resample_conv2"))?,
            resample3: conv2d(hidden, hidden, 3, 2, 1, vb.pp("resample_conv3"))?,
            refs: [r(0)?, r(1)?, r(2)?, r(3)?],
            conv_up1: conv2d(hidden, hidden, 3, 1, 1, vb.pp("conv_up1"))?,
            conv_final: conv2d(hidden, out_dim, 1, 1, 0, vb.pp("conv_final"))?,
        })
    }

    /// Runs the DPT and records its intermediates.
    pub fn forward_trace(&self, feats: &[Tensor]) -> Result<(Tensor, DptTrace)> {
        if feats.len() != 4 {
            candle_core::bail!("DPT needs 4 feature maps, got {}", feats.len());
        }
        let f0 = self.convs[0].forward(&feats[0])?;
        let f1 = self.convs[1].forward(&feats[1])?;
        let f2 = self.convs[2].forward(&feats[2])?;
        let f3 = self.convs[3].forward(&feats[3])?;
        // Single-sided (right/bottom) zero padding makes the x4 / x2 levels exactly 4h / 2h.
        let pad = |t: &Tensor| -> Result<Tensor> {
            t.pad_with_zeros(D::Minus1, 0, 1)?
                .pad_with_zeros(D::Minus2, 0, 1)
        };
        let r0 = self.resample0.forward(&f0)?;
        let l0 = pad(&r0)?;
        let l1 = pad(&self.resample1.forward(&f1)?)?;
        let l2 = self.resample2.forward(&f2)?;
        let l3 = self.resample3.forward(&f3)?;

        let size = |t: &Tensor| -> Result<(usize, usize)> {
            let (_, _, h, w) = t.dims4()?;
            Ok((h, w))
        };
        let ref_3 = self.refs[3].forward(&l3, None)?;
        let (h, w) = size(&l2)?;
        let ref_2 =
            self.refs[2].forward(&l2, Some(&resize_bilinear_align_corners(&ref_3, h, w)?))?;
        let (h, w) = size(&l1)?;
        let ref_1 =
            self.refs[1].forward(&l1, Some(&resize_bilinear_align_corners(&ref_2, h, w)?))?;
        let (h, w) = size(&l0)?;
        let ref_0 =
            self.refs[0].forward(&l0, Some(&resize_bilinear_align_corners(&ref_1, h, w)?))?;
        let up = resize_bilinear_align_corners(&ref_0, 2 * h, 2 * w)?;
        let conv_up1 = self.conv_up1.forward(&up)?;
        let up = resize_bilinear_align_corners(&conv_up1.relu()?, 4 * h, 4 * w)?;
        let out = self.conv_final.forward(&up)?;
        let trace = DptTrace {
            conv_0: f0,
            resample_conv0: r0,
            ref_3,
            ref_2,
            ref_1,
            ref_0,
            conv_up1,
            conv_final: out.clone(),
        };
        Ok((out, trace))
    }

    /// The upsampled feature map `(N, out_dim, 16h, 16w)`.
    pub fn forward(&self, feats: &[Tensor]) -> Result<Tensor> {
        Ok(self.forward_trace(feats)?.0)
    }
}
