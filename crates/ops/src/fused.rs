//! Inference-only fused dense heads: `conv(kxkxk) -> BatchNorm(eval) -> ReLU -> conv(1x1x1)` for
//! several heads that share their input, evaluated tile by tile.
//!
//! The first convolutions of all heads become one GEMM over one shared vol2col tile; BN (folded
//! as PyTorch's inference kernel does: `alpha = w / sqrt(var + eps)`, `beta = b - mean * alpha`)
//! and ReLU are applied in place on the tile, and each head's 1x1x1 conv reads it from cache.
//! The hidden volumes (e.g. 4 x 256 channels at 96^3) are never materialised. The arithmetic per
//! element is the unfused one (same sums, same order of bias, BN and ReLU). No autograd: train
//! with the unfused modules.

use candle_core::{Device, Result, Tensor};
use rayon::prelude::*;

use super::conv3d::{ConvGeom, vol2col};
use super::gemm_util::{MatRef, sgemm, sgemm_raw};
use super::{Conv3dConfig, OpsError, SyncPtr, prepare};

/// The tensors of one head, in PyTorch layouts.
pub struct HeadTensors<'a> {
    /// `hidden, c_in, k, k, k`
    pub w1: &'a Tensor,
    pub b1: &'a Tensor,
    pub bn_weight: &'a Tensor,
    pub bn_bias: &'a Tensor,
    pub bn_mean: &'a Tensor,
    pub bn_var: &'a Tensor,
    pub bn_eps: f64,
    /// `c_out, hidden, 1, 1, 1`
    pub w2: &'a Tensor,
    pub b2: &'a Tensor,
}

struct Head {
    offset: usize,
    hidden: usize,
    c_out: usize,
    w2: Vec<f32>,
    b2: Vec<f32>,
}

/// Several `conv -> BN -> ReLU -> 1x1x1 conv` heads on one input, packed for the fused kernel.
pub struct FusedHeads {
    c_in: usize,
    k: [usize; 3],
    cfg: Conv3dConfig,
    /// all first-layer weights stacked: `sum(hidden) x (c_in * k^3)`
    w1: Vec<f32>,
    b1: Vec<f32>,
    alpha: Vec<f32>,
    beta: Vec<f32>,
    heads: Vec<Head>,
}

impl std::fmt::Debug for FusedHeads {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedHeads")
            .field("c_in", &self.c_in)
            .field("k", &self.k)
            .field("hidden", &self.b1.len())
            .field("heads", &self.heads.len())
            .finish()
    }
}

fn host_vec(t: &Tensor) -> Result<Vec<f32>> {
    prepare("fused_heads", t)?.flatten_all()?.to_vec1()
}

impl FusedHeads {
    /// Packs `heads` (all with the same first-layer input width and kernel).
    pub fn new(heads: &[HeadTensors<'_>], cfg: Conv3dConfig) -> Result<Self> {
        let Some(first) = heads.first() else {
            return Err(OpsError::Config {
                op: "fused_heads",
                what: "no heads".to_string(),
            }
            .into());
        };
        let (_, c_in, kd, kh, kw) = first.w1.dims5()?;
        let mut packed = FusedHeads {
            c_in,
            k: [kd, kh, kw],
            cfg,
            w1: Vec::new(),
            b1: Vec::new(),
            alpha: Vec::new(),
            beta: Vec::new(),
            heads: Vec::new(),
        };
        for h in heads {
            let (hidden, ci, a, b, c) = h.w1.dims5()?;
            if (ci, a, b, c) != (c_in, kd, kh, kw) {
                return Err(OpsError::shape(
                    "fused_heads",
                    format!("first-layer weight must be hidden,{c_in},{kd},{kh},{kw}"),
                    h.w1.dims(),
                )
                .into());
            }
            let (c_out, h2, one_a, one_b, one_c) = h.w2.dims5()?;
            if (h2, one_a, one_b, one_c) != (hidden, 1, 1, 1) {
                return Err(OpsError::shape(
                    "fused_heads",
                    format!("second-layer weight must be c_out,{hidden},1,1,1"),
                    h.w2.dims(),
                )
                .into());
            }
            let offset = packed.b1.len();
            packed.w1.extend(host_vec(h.w1)?);
            let b1 = host_vec(h.b1)?;
            let (gamma, beta, mean, var) = (
                host_vec(h.bn_weight)?,
                host_vec(h.bn_bias)?,
                host_vec(h.bn_mean)?,
                host_vec(h.bn_var)?,
            );
            let b2 = host_vec(h.b2)?;
            if [b1.len(), gamma.len(), beta.len(), mean.len(), var.len()] != [hidden; 5]
                || b2.len() != c_out
            {
                return Err(OpsError::Config {
                    op: "fused_heads",
                    what: format!("bias / BatchNorm sizes must be {hidden} and {c_out}"),
                }
                .into());
            }
            packed.b1.extend(b1);
            for c in 0..hidden {
                // PyTorch batch_norm (CPU, eval): invstd = 1 / sqrt(var + eps) in f32
                let invstd = 1.0 / (var[c] + h.bn_eps as f32).sqrt();
                let a = invstd * gamma[c];
                packed.alpha.push(a);
                packed.beta.push(beta[c] - mean[c] * a);
            }
            packed.heads.push(Head {
                offset,
                hidden,
                c_out,
                w2: host_vec(h.w2)?,
                b2,
            });
        }
        Ok(packed)
    }

    /// Runs all heads on `x` (`B,C_in,D,H,W`); one `B,c_out,D',H',W'` tensor per head.
    pub fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        let x = prepare("fused_heads", x)?;
        let (b, c, d, h, w) = x.dims5()?;
        if c != self.c_in {
            return Err(OpsError::shape(
                "fused_heads",
                format!("input must be B,{},D,H,W", self.c_in),
                x.dims(),
            )
            .into());
        }
        let g = ConvGeom::new(c, [d, h, w], self.b1.len(), self.k, self.cfg)?;
        let xv: Vec<f32> = x.flatten_all()?.to_vec1()?;
        let n_out = g.n_out();
        let mut outs: Vec<Vec<f32>> = self
            .heads
            .iter()
            .map(|hd| vec![0f32; b * hd.c_out * n_out])
            .collect();
        for bi in 0..b {
            let xb = &xv[bi * c * g.n_in()..(bi + 1) * c * g.n_in()];
            let ptrs: Vec<SyncPtr> = outs
                .iter_mut()
                .zip(&self.heads)
                .map(|(o, hd)| SyncPtr(o[bi * hd.c_out * n_out..].as_mut_ptr()))
                .collect();
            self.forward_item(&g, xb, &ptrs);
        }
        let [od, oh, ow] = g.out_dims;
        outs.into_iter()
            .zip(&self.heads)
            .map(|(o, hd)| Tensor::from_vec(o, (b, hd.c_out, od, oh, ow), &Device::Cpu))
            .collect()
    }

    fn forward_item(&self, g: &ConvGeom, x: &[f32], outs: &[SyncPtr]) {
        let (k_len, n_out, m1) = (g.k_len(), g.n_out(), self.b1.len());
        let ow = g.out_dims[2];
        let tile_rows = g.tile_rows();
        let n_tiles = g.out_rows().div_ceil(tile_rows);
        (0..n_tiles).into_par_iter().for_each_init(
            || (Vec::new(), Vec::new()),
            |(col, hid): &mut (Vec<f32>, Vec<f32>), t| {
                let r0 = t * tile_rows;
                let r1 = (r0 + tile_rows).min(g.out_rows());
                let nt = (r1 - r0) * ow;
                col.resize(k_len * nt, 0.0);
                hid.resize(m1 * nt, 0.0);
                vol2col(g, x, r0, r1, &mut col[..k_len * nt]);
                let hid = &mut hid[..m1 * nt];
                sgemm(
                    m1,
                    nt,
                    k_len,
                    hid,
                    0,
                    nt,
                    false,
                    MatRef::new(&self.w1, 0, k_len, 1),
                    MatRef::new(&col[..k_len * nt], 0, nt, 1),
                    1,
                );
                for (ch, row) in hid.chunks_mut(nt).enumerate() {
                    let (bias, a, bb) = (self.b1[ch], self.alpha[ch], self.beta[ch]);
                    for v in row {
                        // conv bias, then BN, then ReLU: the unfused order
                        *v = ((*v + bias) * a + bb).max(0.0);
                    }
                }
                for (hd, ptr) in self.heads.iter().zip(outs) {
                    // SAFETY: tile t owns columns r0*ow..r1*ow of every output channel.
                    unsafe {
                        sgemm_raw(
                            hd.c_out,
                            nt,
                            hd.hidden,
                            ptr.at(r0 * ow),
                            n_out,
                            false,
                            MatRef::new(&hd.w2, 0, hd.hidden, 1),
                            MatRef::new(hid, hd.offset * nt, nt, 1),
                        );
                    }
                    for (co, bv) in hd.b2.iter().enumerate() {
                        // SAFETY: as above.
                        let s = unsafe { ptr.slice(co * n_out + r0 * ow, nt) };
                        for v in s {
                            *v += *bv;
                        }
                    }
                }
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv3d;
    use crate::testutil::{max_abs, tensor};

    #[test]
    fn matches_unfused_layers() {
        let x = tensor(&[2, 5, 6, 7, 8], 61);
        let cfg = Conv3dConfig::new(1, 1);
        let mk = |hidden: usize, c_out: usize, seed: u64| {
            (
                tensor(&[hidden, 5, 3, 3, 3], seed),
                tensor(&[hidden], seed + 1),
                tensor(&[hidden], seed + 2).affine(0.1, 1.0).unwrap(),
                tensor(&[hidden], seed + 3),
                tensor(&[hidden], seed + 4),
                (tensor(&[hidden], seed + 5).abs().unwrap() + 0.5).unwrap(),
                tensor(&[c_out, hidden, 1, 1, 1], seed + 6),
                tensor(&[c_out], seed + 7),
            )
        };
        let hs = [mk(6, 1, 100), mk(4, 3, 200)];
        let tensors: Vec<HeadTensors> = hs
            .iter()
            .map(|h| HeadTensors {
                w1: &h.0,
                b1: &h.1,
                bn_weight: &h.2,
                bn_bias: &h.3,
                bn_mean: &h.4,
                bn_var: &h.5,
                bn_eps: 1e-5,
                w2: &h.6,
                b2: &h.7,
            })
            .collect();
        let fused = FusedHeads::new(&tensors, cfg).unwrap().forward(&x).unwrap();
        for (h, f) in hs.iter().zip(&fused) {
            let y = conv3d(&x, &h.0, Some(&h.1), cfg).unwrap();
            let invstd = (&h.5 + 1e-5).unwrap().sqrt().unwrap().recip().unwrap();
            let a = (invstd * &h.2).unwrap();
            let b = (&h.3 - (&h.4 * &a).unwrap()).unwrap();
            let s = (1, a.dims1().unwrap(), 1, 1, 1);
            let y = y
                .broadcast_mul(&a.reshape(s).unwrap())
                .unwrap()
                .broadcast_add(&b.reshape(s).unwrap())
                .unwrap()
                .relu()
                .unwrap();
            let y = conv3d(&y, &h.6, Some(&h.7), Conv3dConfig::default()).unwrap();
            let err = max_abs(&(y - f).unwrap());
            assert!(err < 1e-5, "{err}");
        }
    }
}
