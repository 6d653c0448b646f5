//! Analytical FLOP counts of the EVL stages, for the per-stage benchmark (`benches/stages.rs`).
//!
//! Convention: one multiply-add is 2 FLOPs; convolutions, linear layers and matrix products are
//! counted (a convolution as `2 * c_in * c_out * taps` per output element, padded taps included,
//! as every dense kernel computes them); attention counts `Q K^T` and `A V`. Elementwise work
//! (bias, norms, activations, softmax, residual adds, trilinear upsampling) is not counted. The
//! bilinear resizes of the ViT preprocessing and of the DPT run as dense matrix products
//! ([`crate::vit::resample_separable`]); they are counted, separately (`resample` fields), because
//! they are work the implementation does although a direct interpolation would need far less.
//! The lifter, the masks and the decoding are gathers, scatters and comparisons: no count here.

use crate::config::{Dinov2Config, SmallCnnConfig};

/// Output length of a convolution along one axis.
pub fn conv_out_len(n: usize, k: usize, stride: usize, padding: usize) -> usize {
    (n + 2 * padding - k) / stride + 1
}

/// A dense convolution: `taps` kernel elements (`k^2`, `k^3`), `out_elems` output positions.
pub fn conv(c_in: usize, c_out: usize, taps: usize, out_elems: usize) -> u64 {
    2 * (c_in * c_out * taps) as u64 * out_elems as u64
}

/// A transposed convolution: every input position scatters `c_out * taps` products per input
/// channel.
pub fn conv_transpose(c_in: usize, c_out: usize, taps: usize, in_elems: usize) -> u64 {
    2 * (c_in * c_out * taps) as u64 * in_elems as u64
}

/// A linear layer on `rows` vectors.
pub fn linear(rows: usize, d_in: usize, d_out: usize) -> u64 {
    2 * rows as u64 * (d_in * d_out) as u64
}

/// `(m, k) x (k, n)`.
pub fn matmul(m: usize, k: usize, n: usize) -> u64 {
    2 * (m * k) as u64 * n as u64
}

/// [`crate::vit::resample_separable`] of `planes` `(h, w)` planes to `(ho, wo)`: a
/// `(planes*h, w) x (w, wo)` product, then `(ho, h) x (h, wo)` per plane; 0 when the size is kept.
pub fn resample_separable(planes: usize, h: usize, w: usize, ho: usize, wo: usize) -> u64 {
    if (h, w) == (ho, wo) {
        return 0;
    }
    matmul(planes * h, w, wo) + planes as u64 * matmul(ho, h, wo)
}

/// One pre-norm transformer block on `tokens` tokens of width `dim` (the head count does not
/// change the count): qkv, `Q K^T`, `A V`, output projection, and the two MLP layers.
pub fn vit_block(tokens: usize, dim: usize, mlp_hidden: usize) -> u64 {
    let n = tokens;
    linear(n, dim, 3 * dim)
        + matmul(n, dim, n) // Q K^T summed over heads: heads * (n, hd) x (hd, n)
        + matmul(n, n, dim) // A V summed over heads: heads * (n, n) x (n, hd)
        + linear(n, dim, dim)
        + linear(n, dim, mlp_hidden)
        + linear(n, mlp_hidden, dim)
}

/// FLOPs of a DINOv2 forward on `frames` images.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VitFlops {
    /// Token grid `(h, w)` after the patch embedding.
    pub grid: (usize, usize),
    pub patch_embed: u64,
    pub blocks: u64,
    /// Input resize to a multiple of the patch size and position-embedding resize.
    pub resample: u64,
}

impl VitFlops {
    pub fn total(&self) -> u64 {
        self.patch_embed + self.blocks + self.resample
    }
}

/// [`crate::vit::DinoV2::forward`] on `(frames, 3, h, w)` images: the blocks up to the last out
/// block run (all 12 for the released out blocks).
pub fn dinov2(cfg: &Dinov2Config, frames: usize, h: usize, w: usize) -> VitFlops {
    let (h, w) = if cfg.rotate_90_cw { (w, h) } else { (h, w) };
    let p = cfg.patch_size;
    let (hr, wr) = (h.div_ceil(p) * p, w.div_ceil(p) * p);
    let grid = (hr / p, wr / p);
    let patches = grid.0 * grid.1;
    let d = cfg.embed_dim;
    let g = cfg.pretrain_image_size / p;
    let pos = if grid == (g, g) {
        0
    } else {
        resample_separable(d, g, g, grid.0, grid.1)
    };
    let tokens = 1 + cfg.num_register_tokens + patches;
    let hidden = (d as f64 * cfg.mlp_ratio) as usize;
    let depth = cfg.out_blocks.iter().copied().max().map_or(0, |b| b + 1);
    VitFlops {
        grid,
        patch_embed: frames as u64 * conv(3, d, p * p, patches),
        blocks: (frames * depth) as u64 * vit_block(tokens, d, hidden),
        resample: resample_separable(frames * 3, h, w, hr, wr) + pos,
    }
}

/// FLOPs of a DPT forward on `frames` sets of 4 token maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DptFlops {
    /// Output map `(16h, 16w)`.
    pub out_hw: (usize, usize),
    pub convs: u64,
    /// The bilinear (align_corners) resizes as dense products.
    pub resample: u64,
}

impl DptFlops {
    pub fn total(&self) -> u64 {
        self.convs + self.resample
    }
}

/// [`crate::dpt::Dpt::forward`] on `frames` sets of `(c_in, h, w)` maps: 1x1 projections, the x4 /
/// x2 transposed convs, the x1 and x1/2 convs, the residual conv units of the fusion blocks
/// (2 convs each, 1 unit at the coarsest level, 2 elsewhere), the two resizes and output convs.
pub fn dpt(
    c_in: usize,
    hidden: usize,
    out_dim: usize,
    frames: usize,
    h: usize,
    w: usize,
) -> DptFlops {
    let c = hidden;
    let hw = h * w;
    let conv3 = |n: usize| conv(c, c, 9, n);
    // Level sizes: x4 and x2 padded to exactly 4h / 2h, x1, and the stride-2 level.
    let l3 = (conv_out_len(h, 3, 2, 1), conv_out_len(w, 3, 2, 1));
    let levels = [(4 * h, 4 * w), (2 * h, 2 * w), (h, w), l3];
    let mut convs = 4 * conv(c_in, c, 1, hw)
        + conv_transpose(c, c, 9, hw) // resample_conv0 (k3, s4)
        + conv_transpose(c, c, 9, hw) // resample_conv1 (k3, s2, p1)
        + conv3(hw)
        + conv3(l3.0 * l3.1);
    let mut resample = 0;
    // Fusion from coarse (ref_3, one unit) to fine (ref_0): each unit is two 3x3 convs.
    convs += 2 * conv3(l3.0 * l3.1);
    for i in (0..3).rev() {
        let (fh, fw) = levels[i];
        let (ch, cw) = levels[i + 1];
        resample += resample_separable(c, ch, cw, fh, fw);
        convs += 4 * conv3(fh * fw);
    }
    let (h0, w0) = levels[0];
    resample += resample_separable(c, h0, w0, 2 * h0, 2 * w0);
    convs += conv3(4 * h0 * w0); // conv_up1
    resample += resample_separable(c, 2 * h0, 2 * w0, 4 * h0, 4 * w0);
    convs += conv(c, out_dim, 1, 16 * h0 * w0); // conv_final
    DptFlops {
        out_hw: (4 * h0, 4 * w0),
        convs: frames as u64 * convs,
        resample: frames as u64 * resample,
    }
}

/// Voxels of a `[d, h, w]` grid.
fn voxels(dims: [usize; 3]) -> usize {
    dims.iter().product()
}

/// A `k^3` convolution's output grid.
fn conv3d_out(dims: [usize; 3], k: usize, stride: usize) -> [usize; 3] {
    dims.map(|n| conv_out_len(n, k, stride, k / 2))
}

/// One inverted bottleneck (`1x1x1 -> 3x3x3 (stride) -> 1x1x1`, hidden `floor(c_in * expansion)`);
/// returns the FLOPs and the output grid.
pub fn inv_bottleneck3d(
    c_in: usize,
    c_out: usize,
    stride: usize,
    expansion: f64,
    dims: [usize; 3],
) -> (u64, [usize; 3]) {
    let hidden = (c_in as f64 * expansion).floor() as usize;
    let out = conv3d_out(dims, 3, stride);
    let f = conv(c_in, hidden, 1, voxels(dims))
        + conv(hidden, hidden, 27, voxels(out))
        + conv(hidden, c_out, 1, voxels(out));
    (f, out)
}

/// The released neck [`crate::net3d::InvResnetFpn3d`]: stages of 2 bottlenecks at `widths`
/// (strides 1, 2, 2, ...), then FPN levels `1x1x1 lateral (fine -> coarse width)` and
/// `3x3x3 up conv (coarse -> fine width)` at each finer grid.
pub fn inv_resnet_fpn3d(c_in: usize, widths: &[usize], expansion: f64, dims: [usize; 3]) -> u64 {
    let mut total = 0;
    let mut grids = Vec::with_capacity(widths.len());
    let (mut c, mut g) = (c_in, dims);
    for (i, &w) in widths.iter().enumerate() {
        let stride = if i == 0 { 1 } else { 2 };
        let (f0, g1) = inv_bottleneck3d(c, w, stride, expansion, g);
        let (f1, _) = inv_bottleneck3d(w, w, 1, expansion, g1);
        total += f0 + f1;
        (c, g) = (w, g1);
        grids.push(g1);
    }
    for i in 0..widths.len().saturating_sub(1) {
        let (fine, coarse) = (widths[i], widths[i + 1]);
        let n = voxels(grids[i]);
        total += conv(fine, coarse, 1, n) + conv(coarse, fine, 27, n);
    }
    total
}

/// The dense heads: all first `3x3x3 c_in -> hidden` convs (run as one GEMM) and the `1x1x1`
/// output convs of `c_outs` channels, on `vox` voxels.
pub fn dense_heads(c_in: usize, hidden: usize, c_outs: &[usize], vox: usize) -> u64 {
    conv(c_in, hidden * c_outs.len(), 27, vox)
        + c_outs.iter().map(|&o| conv(hidden, o, 1, vox)).sum::<u64>()
}

/// The output channels of the four EVL heads (occupancy, centerness, box, class).
pub fn evl_head_outputs(num_classes: usize) -> [usize; 4] {
    [1, 1, 7, num_classes]
}

/// The cpu model's small CNN on `frames` `(h, w)` images of `c_img` channels: stride-2 3x3 stem
/// and stages, then a 1x1 output conv. Returns the FLOPs and the feature-map size.
pub fn small_cnn(
    cfg: &SmallCnnConfig,
    c_img: usize,
    frames: usize,
    h: usize,
    w: usize,
) -> (u64, (usize, usize)) {
    let down = |(h, w): (usize, usize)| (conv_out_len(h, 3, 2, 1), conv_out_len(w, 3, 2, 1));
    let mut hw = down((h, w));
    let mut f = conv(c_img, cfg.channels[0], 9, hw.0 * hw.1);
    for pair in cfg.channels.windows(2) {
        hw = down(hw);
        f += conv(pair[0], pair[1], 9, hw.0 * hw.1);
    }
    let last = cfg.channels[cfg.channels.len() - 1];
    f += conv(last, cfg.out_dim, 1, hw.0 * hw.1);
    (frames as u64 * f, hw)
}

/// The cpu model's 3D U-Net: a `1x1x1` stem to `widths[0]`, per level a stride-2 and a stride-1
/// `3x3x3` conv, and per decoder level a `1x1x1` lateral (coarse -> fine width, at the fine
/// grid after the upsampling) and a `3x3x3` conv.
pub fn unet3d(c_in: usize, widths: &[usize], dims: [usize; 3]) -> u64 {
    let mut grids = vec![dims];
    let mut f = conv(c_in, widths[0], 1, voxels(dims));
    for pair in widths.windows(2) {
        let g = conv3d_out(grids[grids.len() - 1], 3, 2);
        f += conv(pair[0], pair[1], 27, voxels(g)) + conv(pair[1], pair[1], 27, voxels(g));
        grids.push(g);
    }
    for (i, pair) in widths.windows(2).enumerate() {
        let n = voxels(grids[i]);
        f += conv(pair[1], pair[0], 1, n) + conv(pair[0], pair[0], 27, n);
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{EncoderConfig, EvlConfig};

    #[test]
    fn conv3d_count_matches_hand_computation() {
        // 32 -> 32 channels, 3x3x3, 32^3 outputs: 2 * 32 * 32 * 27 * 32768.
        assert_eq!(conv(32, 32, 27, 32 * 32 * 32), 1_811_939_328);
        // A stride-2 conv halves each side: 48^3 -> 24^3 outputs.
        assert_eq!(conv_out_len(48, 3, 2, 1), 24);
        assert_eq!(conv(64, 96, 27, 24 * 24 * 24), 2 * 64 * 96 * 27 * 13_824);
        // The inverted bottleneck 64 -> 96 at stride 2 (expansion 2, hidden 128) on 48^3:
        // 1x1x1 at 48^3, 3x3x3 and 1x1x1 at 24^3.
        let (f, out) = inv_bottleneck3d(64, 96, 2, 2.0, [48; 3]);
        assert_eq!(out, [24; 3]);
        let hand: u64 =
            2 * (64 * 128) * 110_592 + 2 * (128 * 128 * 27) * 13_824 + 2 * (128 * 96) * 13_824;
        assert_eq!(f, hand);
    }

    #[test]
    fn vit_block_count_matches_hand_computation() {
        // 3 tokens, width 4, MLP 8: qkv 2*3*4*12 = 288, QK^T 2*3*3*4 = 72, AV 72,
        // proj 2*3*4*4 = 96, fc1 2*3*4*8 = 192, fc2 192.
        assert_eq!(vit_block(3, 4, 8), 288 + 72 + 72 + 96 + 192 + 192);
        // ViT-B on a 240 px image: 18x18 patches + cls + 4 registers = 329 tokens;
        // 2 n d (3d + d + 2 * 4d) + 4 n^2 d.
        let n: u64 = 329;
        let d: u64 = 768;
        assert_eq!(
            vit_block(329, 768, 3072),
            2 * n * d * (12 * d) + 4 * n * n * d
        );
    }

    #[test]
    fn lite_counts_follow_the_config() {
        let cfg = EvlConfig::builtin("lite").expect("lite");
        let EncoderConfig::Dinov2(v) = &cfg.encoder else {
            panic!("lite uses DINOv2");
        };
        let vit = dinov2(v, 10, 240, 240);
        assert_eq!(vit.grid, (18, 18));
        assert_eq!(vit.blocks, 120 * vit_block(329, 768, 3072));
        let dpt = dpt(768, 256, 32, 10, 18, 18);
        assert_eq!(dpt.out_hw, (288, 288));
        // The four heads' first convs on 48^3: 4 x 2 * 64 * 256 * 27 per voxel.
        let heads = dense_heads(64, 256, &evl_head_outputs(29), 48 * 48 * 48);
        let first = 4 * 2 * 64 * 256 * 27 * 110_592u64;
        assert_eq!(heads, first + 2 * 256 * 38 * 110_592);
    }

    #[test]
    fn dpt_output_size_matches_the_module() {
        use candle_core::{DType, Device, Tensor};
        let dev = Device::Cpu;
        let vb = candle_nn::VarBuilder::zeros(DType::F32, &dev);
        let m = crate::dpt::Dpt::new(8, 4, 2, vb).expect("dpt");
        let feats: Vec<Tensor> = (0..4)
            .map(|_| Tensor::zeros((1, 8, 5, 5), DType::F32, &dev).expect("zeros"))
            .collect();
        let out = m.forward(&feats).expect("forward");
        let f = dpt(8, 4, 2, 1, 5, 5);
        assert_eq!(out.dims(), &[1, 2, f.out_hw.0, f.out_hw.1]);
    }

    #[test]
    fn cpu_encoder_and_unet_counts() {
        let cfg = EvlConfig::builtin("cpu").expect("cpu");
        let EncoderConfig::SmallCnn(c) = &cfg.encoder else {
            panic!("cpu uses the small CNN");
        };
        // 240 -> 120 -> 60 -> 30 (stride 8, as CpuEvl::encoder_stride says).
        let (f, hw) = small_cnn(c, 3, 1, 240, 240);
        assert_eq!(hw, (30, 30));
        let hand: u64 = 2 * 3 * 16 * 9 * 14_400
            + 2 * 16 * 32 * 9 * 3_600
            + 2 * 32 * 32 * 9 * 900
            + 2 * 32 * 16 * 900;
        assert_eq!(f, hand);
        // Two levels: 1x1x1 stem, down convs at 4^3, lateral + 3x3x3 block at 8^3.
        let u = unet3d(3, &[2, 4], [8; 3]);
        let hand: u64 =
            2 * 3 * 2 * 512 + 2 * (2 * 4 * 27 + 4 * 4 * 27) * 64 + 2 * (4 * 2 + 2 * 2 * 27) * 512;
        assert_eq!(u, hand);
    }
}
