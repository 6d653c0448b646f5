//! 3D max and average pooling (`max_pool3d`, `avg_pool3d` of PyTorch, `ceil_mode=False`).
//!
//! Max pooling pads with -inf, propagates NaN, and is computed separably (W, then H, then D):
//! keeping the earlier element on ties gives the value of the first maximum in `(d, h, w)` scan
//! order, exactly PyTorch's result. Its backward routes each output gradient to that first
//! maximum (PyTorch's argmax). Average pooling counts the zero padding (`count_include_pad=True`).

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{OpsError, f32_slice, prepare};

/// Kernel size, stride and padding per axis `(D, H, W)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pool3dConfig {
    pub kernel: [usize; 3],
    pub stride: [usize; 3],
    pub padding: [usize; 3],
}

impl Pool3dConfig {
    /// Cubic window `k`, stride `s`, padding `p` on all axes.
    pub fn new(kernel: usize, stride: usize, padding: usize) -> Self {
        Pool3dConfig {
            kernel: [kernel; 3],
            stride: [stride; 3],
            padding: [padding; 3],
        }
    }

    /// Output size of each axis for an input of `dims` (D, H, W).
    fn out_dims(&self, op: &'static str, dims: [usize; 3]) -> Result<[usize; 3]> {
        let mut out = [0; 3];
        for a in 0..3 {
            let (k, s, p) = (self.kernel[a], self.stride[a], self.padding[a]);
            if k == 0 || s == 0 || 2 * p > k {
                return Err(OpsError::Config {
                    op,
                    what: format!(
                        "kernel {k}, stride {s}, padding {p} on axis {a} (need padding <= kernel/2)"
                    ),
                }
                .into());
            }
            if dims[a] + 2 * p < k {
                return Err(OpsError::Config {
                    op,
                    what: format!(
                        "kernel {k} larger than padded input {} on axis {a}",
                        dims[a] + 2 * p
                    ),
                }
                .into());
            }
            out[a] = (dims[a] + 2 * p - k) / s + 1;
        }
        Ok(out)
    }

    /// Input window `[lo, hi)` of output index `o` on `axis`, clipped to the input of size `n`.
    #[inline]
    fn window(&self, axis: usize, o: usize, n: usize) -> (usize, usize) {
        let start = (o * self.stride[axis]) as isize - self.padding[axis] as isize;
        let end = start + self.kernel[axis] as isize;
        (start.max(0) as usize, (end.min(n as isize)).max(0) as usize)
    }
}

/// PyTorch's max: the later value wins only if strictly greater, NaN always wins.
#[inline]
fn take_max(best: f32, v: f32) -> f32 {
    if v > best || v.is_nan() { v } else { best }
}

fn dims5(op: &'static str, l: &Layout) -> Result<[usize; 5]> {
    let d = l.dims();
    if d.len() != 5 {
        return Err(OpsError::shape(op, "input must be B,C,D,H,W", d).into());
    }
    Ok([d[0], d[1], d[2], d[3], d[4]])
}

/// Separable max over one axis of a `(outer, n, inner)` array into `(outer, out_n, inner)`.
fn max_axis(
    cfg: &Pool3dConfig,
    axis: usize,
    src: &[f32],
    n: usize,
    inner: usize,
    out_n: usize,
    dst: &mut [f32],
) {
    dst.par_chunks_mut(out_n * inner)
        .zip(src.par_chunks(n * inner))
        .for_each(|(d, s)| {
            for o in 0..out_n {
                let (lo, hi) = cfg.window(axis, o, n);
                let row = &mut d[o * inner..(o + 1) * inner];
                row.fill(f32::NEG_INFINITY);
                for i in lo..hi {
                    for (r, v) in row.iter_mut().zip(&s[i * inner..(i + 1) * inner]) {
                        *r = take_max(*r, *v);
                    }
                }
            }
        });
}

fn max_pool_fwd(cfg: &Pool3dConfig, x: &[f32], dims: [usize; 5], od: [usize; 3]) -> Vec<f32> {
    let [b, c, d, h, w] = dims;
    let planes = b * c;
    let mut t1 = vec![0f32; planes * d * h * od[2]];
    max_axis(cfg, 2, x, w, 1, od[2], &mut t1);
    let mut t2 = vec![0f32; planes * d * od[1] * od[2]];
    max_axis(cfg, 1, &t1, h, od[2], od[1], &mut t2);
    drop(t1);
    let mut out = vec![0f32; planes * od[0] * od[1] * od[2]];
    max_axis(cfg, 0, &t2, d, od[1] * od[2], od[0], &mut out);
    out
}

struct MaxPool3d(Pool3dConfig);
struct MaxPool3dBackward(Pool3dConfig);
struct AvgPool3d(Pool3dConfig);
struct AvgPool3dBackward {
    cfg: Pool3dConfig,
    in_dims: [usize; 5],
}

impl CustomOp1 for MaxPool3d {
    fn name(&self) -> &'static str {
        "max_pool3d"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let dims = dims5("max_pool3d", l)?;
        let od = self.0.out_dims("max_pool3d", [dims[2], dims[3], dims[4]])?;
        let x = f32_slice("max_pool3d", s, l)?;
        let out = max_pool_fwd(&self.0, x, dims, od);
        Ok((
            CpuStorage::F32(out),
            Shape::from((dims[0], dims[1], od[0], od[1], od[2])),
        ))
    }
    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let grad = grad.contiguous()?;
        Ok(Some(arg.apply_op3_no_bwd(
            res,
            &grad,
            &MaxPool3dBackward(self.0),
        )?))
    }
}

impl CustomOp3 for MaxPool3dBackward {
    fn name(&self) -> &'static str {
        "max_pool3d-backward"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = dims5("max_pool3d", l1)?;
        let [_, _, d, h, w] = dims;
        let od = self.0.out_dims("max_pool3d", [d, h, w])?;
        let x = f32_slice("max_pool3d", s1, l1)?;
        let y = f32_slice("max_pool3d", s2, l2)?;
        let gy = f32_slice("max_pool3d", s3, l3)?;
        let (n_in, n_out) = (d * h * w, od[0] * od[1] * od[2]);
        if y.len() != gy.len() || y.len() != dims[0] * dims[1] * n_out {
            return Err(OpsError::shape("max_pool3d backward", "gradient shape", l3.dims()).into());
        }
        let mut dx = vec![0f32; x.len()];
        let cfg = &self.0;
        dx.par_chunks_mut(n_in)
            .zip(x.par_chunks(n_in))
            .zip(y.par_chunks(n_out).zip(gy.par_chunks(n_out)))
            .for_each(|((dxp, xp), (yp, gp))| {
                let mut o = 0;
                for z in 0..od[0] {
                    let (z0, z1) = cfg.window(0, z, d);
                    for yy in 0..od[1] {
                        let (y0, y1) = cfg.window(1, yy, h);
                        for xx in 0..od[2] {
                            let (x0, x1) = cfg.window(2, xx, w);
                            let target = yp[o];
                            // the first element in scan order that equals the max (NaN: the
                            // first NaN), i.e. PyTorch's argmax
                            'scan: for a in z0..z1 {
                                for b in y0..y1 {
                                    let row = (a * h + b) * w;
                                    for c in x0..x1 {
                                        let v = xp[row + c];
                                        if v == target || (target.is_nan() && v.is_nan()) {
                                            dxp[row + c] += gp[o];
                                            break 'scan;
                                        }
                                    }
                                }
                            }
                            o += 1;
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

impl CustomOp1 for AvgPool3d {
    fn name(&self) -> &'static str {
        "avg_pool3d"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let dims = dims5("avg_pool3d", l)?;
        let [b, c, d, h, w] = dims;
        let od = self.0.out_dims("avg_pool3d", [d, h, w])?;
        let x = f32_slice("avg_pool3d", s, l)?;
        let cfg = &self.0;
        let (n_in, n_out) = (d * h * w, od[0] * od[1] * od[2]);
        let inv = 1.0 / (cfg.kernel.iter().product::<usize>() as f32);
        let mut out = vec![0f32; b * c * n_out];
        out.par_chunks_mut(n_out)
            .zip(x.par_chunks(n_in))
            .for_each(|(op, xp)| {
                let mut o = 0;
                for z in 0..od[0] {
                    let (z0, z1) = cfg.window(0, z, d);
                    for yy in 0..od[1] {
                        let (y0, y1) = cfg.window(1, yy, h);
                        for xx in 0..od[2] {
                            let (x0, x1) = cfg.window(2, xx, w);
                            let mut acc = 0f32;
                            for a in z0..z1 {
                                for bb in y0..y1 {
                                    let row = (a * h + bb) * w;
                                    acc += xp[row + x0..row + x1].iter().sum::<f32>();
                                }
                            }
                            op[o] = acc * inv;
                            o += 1;
                        }
                    }
                }
            });
        Ok((
            CpuStorage::F32(out),
            Shape::from((b, c, od[0], od[1], od[2])),
        ))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let grad = grad.contiguous()?;
        let in_dims: [usize; 5] = arg.dims5()?.into();
        Ok(Some(grad.apply_op1_no_bwd(&AvgPool3dBackward {
            cfg: self.0,
            in_dims,
        })?))
    }
}

impl CustomOp1 for AvgPool3dBackward {
    fn name(&self) -> &'static str {
        "avg_pool3d-backward"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let [b, c, d, h, w] = self.in_dims;
        let cfg = &self.cfg;
        let od = cfg.out_dims("avg_pool3d", [d, h, w])?;
        let (n_in, n_out) = (d * h * w, od[0] * od[1] * od[2]);
        let gy = f32_slice("avg_pool3d", s, l)?;
        if gy.len() != b * c * n_out {
            return Err(OpsError::shape("avg_pool3d backward", "gradient shape", l.dims()).into());
        }
        let inv = 1.0 / (cfg.kernel.iter().product::<usize>() as f32);
        let mut dx = vec![0f32; b * c * n_in];
        dx.par_chunks_mut(n_in)
            .zip(gy.par_chunks(n_out))
            .for_each(|(dxp, gp)| {
                let mut o = 0;
                for z in 0..od[0] {
                    let (z0, z1) = cfg.window(0, z, d);
                    for yy in 0..od[1] {
                        let (y0, y1) = cfg.window(1, yy, h);
                        for xx in 0..od[2] {
                            let (x0, x1) = cfg.window(2, xx, w);
                            let gv = gp[o] * inv;
                            for a in z0..z1 {
                                for bb in y0..y1 {
                                    let row = (a * h + bb) * w;
                                    for v in &mut dxp[row + x0..row + x1] {
                                        *v += gv;
                                    }
                                }
                            }
                            o += 1;
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(dx), Shape::from(self.in_dims.to_vec())))
    }
}

/// Applies `op` to a 5D tensor, accepting an unbatched 4D `C,D,H,W` input too.
fn with_batch(
    x: &Tensor,
    name: &'static str,
    f: impl Fn(&Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    let x = if super::generic::off_cpu(x) {
        x.contiguous()?
    } else {
        prepare(name, x)?
    };
    match x.rank() {
        5 => f(&x),
        4 => f(&x.unsqueeze(0)?)?.squeeze(0),
        _ => Err(OpsError::shape(name, "input must be B,C,D,H,W or C,D,H,W", x.dims()).into()),
    }
}

/// `max_pool3d(x, kernel, stride, padding)` of PyTorch (-inf padding, NaN propagating).
pub fn max_pool3d(x: &Tensor, cfg: Pool3dConfig) -> Result<Tensor> {
    with_batch(x, "max_pool3d", |x| {
        if super::generic::off_cpu(x) {
            super::generic::max_pool3d(x, cfg)
        } else {
            x.apply_op1(MaxPool3d(cfg))
        }
    })
}

/// `avg_pool3d(x, kernel, stride, padding)` of PyTorch with `count_include_pad=True`.
pub fn avg_pool3d(x: &Tensor, cfg: Pool3dConfig) -> Result<Tensor> {
    with_batch(x, "avg_pool3d", |x| {
        if super::generic::off_cpu(x) {
            super::generic::avg_pool3d(x, cfg)
        } else {
            x.apply_op1(AvgPool3d(cfg))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{check_grad, dot, tensor};
    use candle_core::{Device, Var};

    fn pool_ref(x: &Tensor, cfg: Pool3dConfig, max: bool) -> Vec<f64> {
        let (b, c, d, h, w) = x.dims5().unwrap();
        let od = cfg.out_dims("t", [d, h, w]).unwrap();
        let xv: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let mut out = Vec::new();
        for p in 0..b * c {
            for z in 0..od[0] {
                for y in 0..od[1] {
                    for xx in 0..od[2] {
                        let mut best = f64::NEG_INFINITY;
                        let mut sum = 0f64;
                        for a in 0..cfg.kernel[0] {
                            for bb in 0..cfg.kernel[1] {
                                for cc in 0..cfg.kernel[2] {
                                    let zi =
                                        (z * cfg.stride[0] + a) as isize - cfg.padding[0] as isize;
                                    let yi =
                                        (y * cfg.stride[1] + bb) as isize - cfg.padding[1] as isize;
                                    let xi = (xx * cfg.stride[2] + cc) as isize
                                        - cfg.padding[2] as isize;
                                    if zi < 0
                                        || yi < 0
                                        || xi < 0
                                        || zi >= d as isize
                                        || yi >= h as isize
                                        || xi >= w as isize
                                    {
                                        continue;
                                    }
                                    let v = xv[((p * d + zi as usize) * h + yi as usize) * w
                                        + xi as usize]
                                        as f64;
                                    best = best.max(v);
                                    sum += v;
                                }
                            }
                        }
                        let k = cfg.kernel.iter().product::<usize>() as f64;
                        out.push(if max { best } else { sum / k });
                    }
                }
            }
        }
        out
    }

    #[test]
    fn forward_matches_reference() {
        let x = tensor(&[2, 3, 7, 6, 8], 21);
        for cfg in [
            Pool3dConfig::new(3, 1, 1),
            Pool3dConfig::new(2, 2, 0),
            Pool3dConfig::new(5, 1, 2),
            Pool3dConfig {
                kernel: [3, 2, 3],
                stride: [2, 1, 3],
                padding: [1, 0, 1],
            },
        ] {
            for max in [true, false] {
                let y = if max {
                    max_pool3d(&x, cfg)
                } else {
                    avg_pool3d(&x, cfg)
                }
                .unwrap();
                let yv: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
                let r = pool_ref(&x, cfg, max);
                let err = yv
                    .iter()
                    .zip(&r)
                    .map(|(a, b)| (*a as f64 - b).abs())
                    .fold(0.0, f64::max);
                assert!(err < 1e-6, "{cfg:?} max={max}: {err}");
            }
        }
    }

    #[test]
    fn max_pool_ties_and_nan_follow_pytorch() {
        // Ties: the gradient goes to the first maximum in scan order only.
        let x = Var::from_tensor(
            &Tensor::new(&[1f32, 3.0, 3.0, 2.0], &Device::Cpu)
                .unwrap()
                .reshape((1, 1, 1, 1, 4))
                .unwrap(),
        )
        .unwrap();
        let y = max_pool3d(
            &x,
            Pool3dConfig {
                kernel: [1, 1, 4],
                stride: [1; 3],
                padding: [0; 3],
            },
        )
        .unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        let gx: Vec<f32> = g.get(&x).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(gx, vec![0.0, 1.0, 0.0, 0.0]);
        let x = Tensor::new(&[1f32, f32::NAN, 5.0], &Device::Cpu)
            .unwrap()
            .reshape((1, 1, 1, 1, 3))
            .unwrap();
        let y = max_pool3d(
            &x,
            Pool3dConfig {
                kernel: [1, 1, 3],
                stride: [1; 3],
                padding: [0, 0, 1],
            },
        )
        .unwrap();
        let yv: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        assert!(yv.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn gradients_match_finite_differences() {
        for cfg in [Pool3dConfig::new(3, 1, 1), Pool3dConfig::new(2, 2, 1)] {
            for max in [true, false] {
                let x = Var::from_tensor(&tensor(&[1, 2, 4, 5, 3], 31)).unwrap();
                let pool = |t: &Tensor| {
                    if max {
                        max_pool3d(t, cfg)
                    } else {
                        avg_pool3d(t, cfg)
                    }
                    .unwrap()
                };
                let y = pool(&x);
                let g = tensor(y.dims(), 32);
                let grads = (&y * &g).unwrap().sum_all().unwrap().backward().unwrap();
                // small eps: max pooling is piecewise linear, random inputs have no near-ties
                let err = check_grad(x.as_tensor(), grads.get(&x).unwrap(), 1e-3, &|p| {
                    dot(&pool(p), &g)
                });
                assert!(err < 2e-3, "{cfg:?} max={max}: {err}");
            }
        }
    }
}
