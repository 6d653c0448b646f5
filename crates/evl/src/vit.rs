//! DINOv2 ViT-B/14 with registers: the frozen 2D encoder of EVL.
//!
//! Input: images `(N, 3, H, W)` f32 in [0, 1] in the raw (sideways) sensor orientation.
//! Output: the patch tokens of the configured blocks (default 0-based 2, 5, 8, 11), each passed
//! through the final LayerNorm, as `(N, 768, H', W')` feature maps rotated back to the raw
//! orientation. Preprocessing follows the released EVL code: rotate 90 deg clockwise, bilinear
//! resize up to a multiple of the patch size (no antialias), ImageNet normalisation; the position
//! embedding is resized with antialiased bicubic (a = -0.5). Weights are addressed by the reference
//! state_dict paths under `backbone2d.image_tokenizer.model.model`.

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, LayerNorm, Linear, VarBuilder};

use crate::config::Dinov2Config;

/// `[n-1, ..., 1, 0]` as a u32 index tensor.
fn reversed_index(n: usize, dev: &candle_core::Device) -> Result<Tensor> {
    let idx: Vec<u32> = (0..n as u32).rev().collect();
    Tensor::from_vec(idx, n, dev)
}

/// Rotates the last two dims of a square-or-not `(..., H, W)` tensor 90 deg clockwise
/// (`torch.rot90(x, 1, [-1, -2])`): `out[i, j] = x[H - 1 - j, i]`.
pub fn rot90_cw(x: &Tensor) -> Result<Tensor> {
    let h = x.dim(D::Minus2)?;
    let rev = reversed_index(h, x.device())?;
    x.contiguous()?
        .index_select(&rev, x.rank() - 2)?
        .transpose(D::Minus1, D::Minus2)?
        .contiguous()
}

/// Rotates the last two dims 90 deg counter-clockwise (`torch.rot90(x, 1, [-2, -1])`):
/// `out[i, j] = x[j, W - 1 - i]`; the inverse of [`rot90_cw`].
pub fn rot90_ccw(x: &Tensor) -> Result<Tensor> {
    let w = x.dim(D::Minus1)?;
    let rev = reversed_index(w, x.device())?;
    x.contiguous()?
        .index_select(&rev, x.rank() - 1)?
        .transpose(D::Minus1, D::Minus2)?
        .contiguous()
}

/// `(out, in)` matrix of 1D bilinear interpolation, `align_corners=False`, no antialias
/// (`F.interpolate(mode="bilinear")` with an output size; scale = in / out).
///
/// Source coordinates and weights are computed in f32 exactly as PyTorch's CPU kernel does:
/// at coordinates ~200 one f32 ulp is 1.5e-5 px, which shows up in the interpolated values.
pub fn bilinear_matrix(n_in: usize, n_out: usize) -> Vec<f32> {
    let scale = n_in as f32 / n_out as f32;
    let src_of = |i: usize| (scale * (i as f32 + 0.5) - 0.5).max(0.0);
    linear_matrix(n_in, n_out, src_of)
}

/// `(out, in)` matrix of 1D bilinear interpolation with `align_corners=True` (f32 like PyTorch).
pub fn bilinear_matrix_align_corners(n_in: usize, n_out: usize) -> Vec<f32> {
    let scale = if n_out > 1 {
        (n_in - 1) as f32 / (n_out - 1) as f32
    } else {
        0.0
    };
    linear_matrix(n_in, n_out, |i| scale * i as f32)
}

fn linear_matrix(n_in: usize, n_out: usize, src_of: impl Fn(usize) -> f32) -> Vec<f32> {
    let mut m = vec![0f32; n_out * n_in];
    for i in 0..n_out {
        let src = src_of(i);
        let i0 = (src.floor() as usize).min(n_in - 1);
        let i1 = (i0 + 1).min(n_in - 1);
        let l1 = (src - i0 as f32).clamp(0.0, 1.0);
        m[i * n_in + i0] += 1.0 - l1;
        m[i * n_in + i1] += l1;
    }
    m
}

/// `(out, in)` matrix of antialiased bicubic resampling (PyTorch `antialias=True`, which is
/// PIL's separable filter with a = -0.5) for a given `scale_factor` = out / in.
pub fn aa_bicubic_matrix(n_in: usize, n_out: usize, scale_factor: f64) -> Vec<f32> {
    fn cubic(x: f64) -> f64 {
        const A: f64 = -0.5;
        let x = x.abs();
        if x < 1.0 {
            ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
        } else if x < 2.0 {
            (((x - 5.0) * x + 8.0) * x - 4.0) * A
        } else {
            0.0
        }
    }
    let scale = 1.0 / scale_factor;
    // Downsampling widens the filter support by the scale (antialiasing).
    let support_scale = scale.max(1.0);
    let support = 2.0 * support_scale;
    let mut m = vec![0f32; n_out * n_in];
    for i in 0..n_out {
        let center = scale * (i as f64 + 0.5);
        let lo = ((center - support + 0.5) as i64).max(0) as usize;
        let hi = ((center + support + 0.5) as i64).min(n_in as i64) as usize;
        let w: Vec<f64> = (lo..hi)
            .map(|j| cubic((j as f64 - center + 0.5) / support_scale))
            .collect();
        let total: f64 = w.iter().sum();
        for (k, j) in (lo..hi).enumerate() {
            m[i * n_in + j] = (w[k] / total) as f32;
        }
    }
    m
}

/// Applies separable 2D resampling matrices to `(N, C, H, W)`: `My (Ho, H)`, `Mx (Wo, W)`.
pub fn resample_separable(x: &Tensor, my: &Tensor, mx: &Tensor) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let ho = my.dim(0)?;
    let wo = mx.dim(0)?;
    // (N*C*H, W) @ (W, Wo) -> (N*C, H, Wo); then My @ each (H, Wo).
    let xw = x.reshape((n * c * h, w))?.matmul(&mx.t()?)?;
    let xw = xw.reshape((n * c, h, wo))?;
    let my = my
        .unsqueeze(0)?
        .broadcast_as((n * c, ho, h))?
        .contiguous()?;
    my.matmul(&xw)?.reshape((n, c, ho, wo))
}

/// One DINOv2 transformer block (pre-norm attention and MLP, LayerScale on both branches).
struct Block {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    ls1: Tensor,
    norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    ls2: Tensor,
    num_heads: usize,
}

fn layer_norm(dim: usize, eps: f64, vb: VarBuilder) -> Result<LayerNorm> {
    let weight = vb.get(dim, "weight")?;
    let bias = vb.get(dim, "bias")?;
    Ok(LayerNorm::new(weight, bias, eps))
}

fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let weight = vb.get((out_dim, in_dim), "weight")?;
    let bias = vb.get(out_dim, "bias")?;
    Ok(Linear::new(weight, Some(bias)))
}

impl Block {
    fn new(cfg: &Dinov2Config, vb: VarBuilder) -> Result<Self> {
        let d = cfg.embed_dim;
        let hidden = (d as f64 * cfg.mlp_ratio) as usize;
        Ok(Self {
            norm1: layer_norm(d, cfg.layer_norm_eps, vb.pp("norm1"))?,
            qkv: linear(d, 3 * d, vb.pp("attn.qkv"))?,
            proj: linear(d, d, vb.pp("attn.proj"))?,
            ls1: vb.get(d, "ls1.gamma")?,
            norm2: layer_norm(d, cfg.layer_norm_eps, vb.pp("norm2"))?,
            fc1: linear(d, hidden, vb.pp("mlp.fc1"))?,
            fc2: linear(hidden, d, vb.pp("mlp.fc2"))?,
            ls2: vb.get(d, "ls2.gamma")?,
            num_heads: cfg.num_heads,
        })
    }

    fn attention(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, c) = x.dims3()?;
        let hd = c / self.num_heads;
        let qkv = self
            .qkv
            .forward(x)?
            .reshape((b, n, 3, self.num_heads, hd))?
            .permute((2, 0, 3, 1, 4))?;
        // Reference: q is scaled by head_dim^-0.5 before q @ k^T (plain attention path).
        let q = (qkv.get(0)?.contiguous()? * (hd as f64).powf(-0.5))?;
        let k = qkv.get(1)?.contiguous()?;
        let v = qkv.get(2)?.contiguous()?;
        let attn = q.matmul(&k.t()?.contiguous()?)?;
        let attn = candle_nn::ops::softmax_last_dim(&attn)?;
        let out = attn.matmul(&v)?.transpose(1, 2)?.reshape((b, n, c))?;
        self.proj.forward(&out)
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let a = self.attention(&self.norm1.forward(x)?)?;
        let x = (x + a.broadcast_mul(&self.ls1)?)?;
        let h = self.fc1.forward(&self.norm2.forward(&x)?)?.gelu_erf()?;
        let m = self.fc2.forward(&h)?;
        x + m.broadcast_mul(&self.ls2)?
    }
}

/// Intermediate tensors of one ViT forward, for parity tests and debugging.
pub struct VitTrace {
    /// Rotated and resized image before normalisation `(N, 3, Hr, Wr)`.
    pub input_resized_rotated: Tensor,
    /// After ImageNet normalisation.
    pub input_normalized: Tensor,
    /// Interpolated position embedding `(1 + h*w, C)`.
    pub pos_embed_interp: Tensor,
    /// Token sequence entering block 0 `(N, 1 + R + h*w, C)`.
    pub tokens_in: Tensor,
    /// Normalised patch tokens of each out block in the rotated frame `(N, h*w, C)`.
    pub patch_tokens: Vec<Tensor>,
}

/// DINOv2 ViT with registers.
pub struct DinoV2 {
    cfg: Dinov2Config,
    patch_embed: Conv2d,
    cls_token: Tensor,
    register_tokens: Tensor,
    /// `(1, 1 + G*G, C)` for the pre-training grid G.
    pos_embed: Tensor,
    blocks: Vec<Block>,
    norm: LayerNorm,
}

impl DinoV2 {
    /// Builds the ViT; `vb` points at `backbone2d.image_tokenizer.model.model`.
    pub fn new(cfg: &Dinov2Config, vb: VarBuilder) -> Result<Self> {
        let d = cfg.embed_dim;
        let p = cfg.patch_size;
        let grid = cfg.pretrain_image_size / p;
        let conv_cfg = Conv2dConfig {
            stride: p,
            ..Default::default()
        };
        let patch_embed = Conv2d::new(
            vb.get((d, 3, p, p), "patch_embed.proj.weight")?,
            Some(vb.get(d, "patch_embed.proj.bias")?),
            conv_cfg,
        );
        // `mask_token` exists in the checkpoint but is only used for masked training.
        let blocks = (0..cfg.depth)
            .map(|i| Block::new(cfg, vb.pp(format!("blocks.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            cfg: cfg.clone(),
            patch_embed,
            cls_token: vb.get((1, 1, d), "cls_token")?,
            register_tokens: vb.get((1, cfg.num_register_tokens, d), "register_tokens")?,
            pos_embed: vb.get((1, 1 + grid * grid, d), "pos_embed")?,
            blocks,
            norm: layer_norm(d, cfg.layer_norm_eps, vb.pp("norm"))?,
        })
    }

    /// The configuration this ViT was built with.
    pub fn config(&self) -> &Dinov2Config {
        &self.cfg
    }

    /// Rotation (if configured), bilinear resize up to a multiple of the patch size, and
    /// ImageNet normalisation; returns (resized, normalised).
    pub fn preprocess(&self, images: &Tensor) -> Result<(Tensor, Tensor)> {
        let dev = images.device();
        let x = if self.cfg.rotate_90_cw {
            rot90_cw(images)?
        } else {
            images.clone()
        };
        let (_, _, h, w) = x.dims4()?;
        let p = self.cfg.patch_size;
        let (ho, wo) = (h.div_ceil(p) * p, w.div_ceil(p) * p);
        let resized = if (ho, wo) == (h, w) {
            x
        } else {
            let my = Tensor::from_vec(bilinear_matrix(h, ho), (ho, h), dev)?;
            let mx = Tensor::from_vec(bilinear_matrix(w, wo), (wo, w), dev)?;
            resample_separable(&x, &my, &mx)?
        };
        let mean = Tensor::from_slice(&self.cfg.norm_mean, (1, 3, 1, 1), dev)?;
        let std = Tensor::from_slice(&self.cfg.norm_std, (1, 3, 1, 1), dev)?;
        let normalized = resized.broadcast_sub(&mean)?.broadcast_div(&std)?;
        Ok((resized, normalized))
    }

    /// Position embedding for an `h x w` token grid: cls row unchanged, patch rows resized with
    /// antialiased bicubic at `scale_factor = (h / G, w / G)` (reference interpolate_offset 0).
    pub fn interpolate_pos_embed(&self, h: usize, w: usize) -> Result<Tensor> {
        let d = self.cfg.embed_dim;
        let g = self.cfg.pretrain_image_size / self.cfg.patch_size;
        let pos = self.pos_embed.squeeze(0)?;
        if h == g && w == g {
            return Ok(pos);
        }
        let dev = pos.device();
        let cls = pos.narrow(0, 0, 1)?;
        let grid = pos
            .narrow(0, 1, g * g)?
            .reshape((1, g, g, d))?
            .permute((0, 3, 1, 2))?
            .contiguous()?;
        let my = Tensor::from_vec(aa_bicubic_matrix(g, h, h as f64 / g as f64), (h, g), dev)?;
        let mx = Tensor::from_vec(aa_bicubic_matrix(g, w, w as f64 / g as f64), (w, g), dev)?;
        let patch = resample_separable(&grid, &my, &mx)?
            .permute((0, 2, 3, 1))?
            .reshape((h * w, d))?;
        Tensor::cat(&[cls, patch], 0)
    }

    /// Runs the ViT and records every module boundary.
    pub fn forward_trace(&self, images: &Tensor) -> Result<(Vec<Tensor>, VitTrace)> {
        let (resized, normalized) = self.preprocess(images)?;
        let n = normalized.dim(0)?;
        let d = self.cfg.embed_dim;
        let patches = self.patch_embed.forward(&normalized)?;
        let (_, _, h, w) = patches.dims4()?;
        let patches = patches.flatten_from(2)?.transpose(1, 2)?;
        let pos = self.interpolate_pos_embed(h, w)?;
        let cls = self.cls_token.broadcast_as((n, 1, d))?;
        let x = Tensor::cat(&[&cls, &patches], 1)?.broadcast_add(&pos.unsqueeze(0)?)?;
        // Registers go after the cls token and get no position embedding.
        let regs = self
            .register_tokens
            .broadcast_as((n, self.cfg.num_register_tokens, d))?;
        let mut x = Tensor::cat(&[&x.narrow(1, 0, 1)?, &regs, &x.narrow(1, 1, h * w)?], 1)?;
        let tokens_in = x.clone();
        let skip = 1 + self.cfg.num_register_tokens;
        let last = self.cfg.out_blocks.iter().copied().max().unwrap_or(0);
        let mut patch_tokens = Vec::with_capacity(self.cfg.out_blocks.len());
        for (i, block) in self.blocks.iter().enumerate().take(last + 1) {
            x = block.forward(&x)?;
            if self.cfg.out_blocks.contains(&i) {
                patch_tokens.push(self.norm.forward(&x)?.narrow(1, skip, h * w)?);
            }
        }
        let feats = patch_tokens
            .iter()
            .map(|t| {
                let f = t.reshape((n, h, w, d))?.permute((0, 3, 1, 2))?;
                if self.cfg.rotate_90_cw {
                    rot90_ccw(&f)
                } else {
                    f.contiguous()
                }
            })
            .collect::<Result<Vec<_>>>()?;
        let trace = VitTrace {
            input_resized_rotated: resized,
            input_normalized: normalized,
            pos_embed_interp: pos,
            tokens_in,
            patch_tokens,
        };
        Ok((feats, trace))
    }

    /// Multi-layer features `(N, C, h, w)` in the raw image orientation, one per out block.
    pub fn forward(&self, images: &Tensor) -> Result<Vec<Tensor>> {
        Ok(self.forward_trace(images)?.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn rotations_are_inverse_and_clockwise() {
        let dev = Device::Cpu;
        // 2x3 image: [[0,1,2],[3,4,5]]; clockwise -> [[3,0],[4,1],[5,2]].
        let x = Tensor::arange(0f32, 6.0, &dev)
            .expect("arange")
            .reshape((1, 2, 3))
            .expect("reshape");
        let r = rot90_cw(&x).expect("rot");
        let v: Vec<Vec<f32>> = r.squeeze(0).expect("sq").to_vec2().expect("vec");
        assert_eq!(v, vec![vec![3.0, 0.0], vec![4.0, 1.0], vec![5.0, 2.0]]);
        let back: Vec<f32> = rot90_ccw(&r)
            .expect("rot")
            .flatten_all()
            .expect("f")
            .to_vec1()
            .expect("v");
        assert_eq!(back, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    fn resampling_rows_sum_to_one() {
        for m in [
            bilinear_matrix(240, 252),
            bilinear_matrix_align_corners(9, 18),
            aa_bicubic_matrix(37, 18, 18.0 / 37.0),
        ] {
            let n_in = if m.len() == 252 * 240 {
                240
            } else if m.len() == 18 * 9 {
                9
            } else {
                37
            };
            for row in m.chunks(n_in) {
                let s: f32 = row.iter().sum();
                assert!((s - 1.0).abs() < 1e-6, "{s}");
            }
        }
    }
}
