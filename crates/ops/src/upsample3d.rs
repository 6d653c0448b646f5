//! Trilinear resizing of `B,C,D,H,W` volumes (`F.interpolate(mode="trilinear")`) with backward.
//!
//! Separable: linear interpolation along W, then H, then D, which evaluates PyTorch's nested
//! 8-tap formula `sum_d w_d (sum_h w_h (sum_w w_w x))` in the same order. Source indices and
//! weights follow PyTorch's `area_pixel_compute_source_index` in f32, for both `align_corners`
//! conventions (the released EVL decoder uses `align_corners=True`). Backward applies the
//! transposed passes in reverse order.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{OpsError, f32_slice, prepare};

/// Two taps `(i0, i1, w0, w1)` per output index of one axis.
pub(super) fn taps(
    n_in: usize,
    n_out: usize,
    align_corners: bool,
) -> Vec<(usize, usize, f32, f32)> {
    let scale = if align_corners {
        if n_out > 1 {
            (n_in - 1) as f32 / (n_out - 1) as f32
        } else {
            0.0
        }
    } else {
        n_in as f32 / n_out as f32
    };
    (0..n_out)
        .map(|o| {
            let real = if align_corners {
                scale * o as f32
            } else {
                (scale * (o as f32 + 0.5) - 0.5).max(0.0)
            };
            let i0 = (real.floor() as usize).min(n_in - 1);
            let lambda = (real - i0 as f32).clamp(0.0, 1.0);
            let i1 = if i0 < n_in - 1 { i0 + 1 } else { i0 };
            (i0, i1, 1.0 - lambda, lambda)
        })
        .collect()
}

/// One forward pass along an axis: `src` is `(outer, n, inner)`, `dst` is `(outer, m, inner)`.
fn resample_axis(
    src: &[f32],
    n: usize,
    inner: usize,
    tp: &[(usize, usize, f32, f32)],
    dst: &mut [f32],
) {
    let m = tp.len();
    dst.par_chunks_mut(m * inner)
        .zip(src.par_chunks(n * inner))
        .for_each(|(d, s)| {
            for (o, &(i0, i1, w0, w1)) in tp.iter().enumerate() {
                let a = &s[i0 * inner..(i0 + 1) * inner];
                let b = &s[i1 * inner..(i1 + 1) * inner];
                for ((r, x0), x1) in d[o * inner..(o + 1) * inner].iter_mut().zip(a).zip(b) {
                    *r = *x0 * w0 + *x1 * w1;
                }
            }
        });
}

/// The transpose of [`resample_axis`]: `gdst` `(outer, m, inner)` into `gsrc` `(outer, n, inner)`.
fn resample_axis_t(
    gdst: &[f32],
    n: usize,
    inner: usize,
    tp: &[(usize, usize, f32, f32)],
    gsrc: &mut [f32],
) {
    let m = tp.len();
    gsrc.par_chunks_mut(n * inner)
        .zip(gdst.par_chunks(m * inner))
        .for_each(|(s, d)| {
            s.fill(0.0);
            for (o, &(i0, i1, w0, w1)) in tp.iter().enumerate() {
                let g = &d[o * inner..(o + 1) * inner];
                for (r, gv) in s[i0 * inner..(i0 + 1) * inner].iter_mut().zip(g) {
                    *r += *gv * w0;
                }
                for (r, gv) in s[i1 * inner..(i1 + 1) * inner].iter_mut().zip(g) {
                    *r += *gv * w1;
                }
            }
        });
}

#[derive(Clone, Copy)]
struct Trilinear {
    out: [usize; 3],
    align_corners: bool,
}

struct TrilinearBackward {
    fwd: Trilinear,
    in_dims: [usize; 5],
}

fn dims5(l: &Layout) -> Result<[usize; 5]> {
    let d = l.dims();
    if d.len() != 5 {
        return Err(OpsError::shape("upsample_trilinear3d", "input must be B,C,D,H,W", d).into());
    }
    Ok([d[0], d[1], d[2], d[3], d[4]])
}

impl CustomOp1 for Trilinear {
    fn name(&self) -> &'static str {
        "upsample_trilinear3d"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let [b, c, d, h, w] = dims5(l)?;
        let x = f32_slice(self.name(), s, l)?;
        let [od, oh, ow] = self.out;
        let ac = self.align_corners;
        let mut t1 = vec![0f32; b * c * d * h * ow];
        resample_axis(x, w, 1, &taps(w, ow, ac), &mut t1);
        let mut t2 = vec![0f32; b * c * d * oh * ow];
        resample_axis(&t1, h, ow, &taps(h, oh, ac), &mut t2);
        drop(t1);
        let mut out = vec![0f32; b * c * od * oh * ow];
        resample_axis(&t2, d, oh * ow, &taps(d, od, ac), &mut out);
        Ok((CpuStorage::F32(out), Shape::from((b, c, od, oh, ow))))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let grad = grad.contiguous()?;
        let in_dims: [usize; 5] = arg.dims5()?.into();
        Ok(Some(grad.apply_op1_no_bwd(&TrilinearBackward {
            fwd: *self,
            in_dims,
        })?))
    }
}

impl CustomOp1 for TrilinearBackward {
    fn name(&self) -> &'static str {
        "upsample_trilinear3d-backward"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let [b, c, d, h, w] = self.in_dims;
        let [od, oh, ow] = self.fwd.out;
        if l.dims() != [b, c, od, oh, ow] {
            return Err(OpsError::shape(self.name(), "unexpected gradient shape", l.dims()).into());
        }
        let g = f32_slice(self.name(), s, l)?;
        let ac = self.fwd.align_corners;
        let mut t2 = vec![0f32; b * c * d * oh * ow];
        resample_axis_t(g, d, oh * ow, &taps(d, od, ac), &mut t2);
        let mut t1 = vec![0f32; b * c * d * h * ow];
        resample_axis_t(&t2, h, ow, &taps(h, oh, ac), &mut t1);
        drop(t2);
        let mut dx = vec![0f32; b * c * d * h * w];
        resample_axis_t(&t1, w, 1, &taps(w, ow, ac), &mut dx);
        Ok((CpuStorage::F32(dx), Shape::from(self.in_dims.to_vec())))
    }
}

/// Resizes `x` (`B,C,D,H,W`) to `out = [D', H', W']` trilinearly, like
/// `F.interpolate(x, size=out, mode="trilinear", align_corners=...)`.
pub fn upsample_trilinear3d(x: &Tensor, out: [usize; 3], align_corners: bool) -> Result<Tensor> {
    let generic = super::generic::off_cpu(x);
    let x = if generic {
        x.contiguous()?
    } else {
        prepare("upsample_trilinear3d", x)?
    };
    let dims = x.dims();
    if dims.len() != 5 || dims[2..].contains(&0) || out.contains(&0) {
        return Err(OpsError::shape(
            "upsample_trilinear3d",
            format!("input must be non-empty B,C,D,H,W (target {out:?})"),
            dims,
        )
        .into());
    }
    if generic {
        return super::generic::upsample_trilinear3d(&x, out, align_corners);
    }
    x.apply_op1(Trilinear { out, align_corners })
}

/// `nn.Upsample(scale_factor=2, mode="trilinear", align_corners=...)`.
pub fn upsample_trilinear3d_x2(x: &Tensor, align_corners: bool) -> Result<Tensor> {
    let (_, _, d, h, w) = x.dims5()?;
    upsample_trilinear3d(x, [2 * d, 2 * h, 2 * w], align_corners)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{check_grad, dot, tensor};
    use candle_core::Var;

    /// Direct 8-tap trilinear reference in f64 with the same index convention.
    fn reference(x: &Tensor, out: [usize; 3], ac: bool) -> Vec<f64> {
        let (b, c, d, h, w) = x.dims5().unwrap();
        let xv: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let coord = |o: usize, n: usize, m: usize| -> (usize, usize, f64) {
            let real = if ac {
                if m > 1 {
                    o as f64 * (n - 1) as f64 / (m - 1) as f64
                } else {
                    0.0
                }
            } else {
                ((o as f64 + 0.5) * n as f64 / m as f64 - 0.5).max(0.0)
            };
            let i0 = (real.floor() as usize).min(n - 1);
            let i1 = (i0 + 1).min(n - 1);
            (i0, i1, real - i0 as f64)
        };
        let mut res = Vec::new();
        for p in 0..b * c {
            for z in 0..out[0] {
                let (z0, z1, lz) = coord(z, d, out[0]);
                for y in 0..out[1] {
                    let (y0, y1, ly) = coord(y, h, out[1]);
                    for xx in 0..out[2] {
                        let (x0, x1, lx) = coord(xx, w, out[2]);
                        let v = |a: usize, bb: usize, cc: usize| {
                            xv[((p * d + a) * h + bb) * w + cc] as f64
                        };
                        let mut acc = 0.0;
                        for (zi, wz) in [(z0, 1.0 - lz), (z1, lz)] {
                            for (yi, wy) in [(y0, 1.0 - ly), (y1, ly)] {
                                for (xi, wx) in [(x0, 1.0 - lx), (x1, lx)] {
                                    acc += wz * wy * wx * v(zi, yi, xi);
                                }
                            }
                        }
                        res.push(acc);
                    }
                }
            }
        }
        res
    }

    #[test]
    fn forward_matches_reference_both_conventions() {
        let x = tensor(&[2, 3, 3, 4, 5], 41);
        for ac in [true, false] {
            for out in [[6, 8, 10], [5, 7, 3], [3, 4, 5]] {
                let y = upsample_trilinear3d(&x, out, ac).unwrap();
                let yv: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
                let r = reference(&x, out, ac);
                let err = yv
                    .iter()
                    .zip(&r)
                    .map(|(a, b)| (*a as f64 - b).abs())
                    .fold(0.0, f64::max);
                assert!(err < 1e-6, "ac={ac} {out:?}: {err}");
            }
        }
    }

    #[test]
    fn align_corners_true_keeps_corners() {
        let x = tensor(&[1, 1, 2, 3, 4], 42);
        let y = upsample_trilinear3d_x2(&x, true).unwrap();
        let xv: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let yv: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(xv[0], yv[0]);
        assert_eq!(xv[xv.len() - 1], yv[yv.len() - 1]);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        for ac in [true, false] {
            let x = Var::from_tensor(&tensor(&[1, 2, 3, 2, 4], 43)).unwrap();
            let up = |t: &Tensor| upsample_trilinear3d(t, [6, 5, 7], ac).unwrap();
            let y = up(&x);
            let g = tensor(y.dims(), 44);
            let grads = (&y * &g).unwrap().sum_all().unwrap().backward().unwrap();
            let err = check_grad(x.as_tensor(), grads.get(&x).unwrap(), 1e-2, &|p| {
                dot(&up(p), &g)
            });
            assert!(err < 1e-3, "ac={ac}: {err}");
        }
    }
}
