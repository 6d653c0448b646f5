//! The same ops from candle's own tensor operations, for tensors off the CPU (candle's CUDA
//! backend above all, where the hand-written kernels of `ops` do not run).
//!
//! Every function here is built only from operations candle implements on all its backends and
//! differentiates itself (`conv2d`, `index_select`, `gather`, `maximum`, `where_cond`,
//! broadcast arithmetic), so gradients come from candle's autograd. The public ops dispatch here
//! for any tensor not on the CPU (and for all with `EGOVOX_OPS=generic`); on the CPU the tests
//! compare both implementations.
//!
//! Differences from the CPU kernels, all in corner cases: max pooling compares with candle's
//! `maximum` (NaN is not guaranteed to propagate) and its gradient goes to every tied maximum
//! rather than the first; sums run in another order (float rounding).

use std::sync::OnceLock;

use candle_core::{D, DType, Result, Tensor};

use super::OpsError;
use super::conv3d::Conv3dConfig;
use super::pool3d::Pool3dConfig;

/// `x` padded by `p` values of `value` on both sides of `dim`.
fn pad_const(x: &Tensor, dim: usize, p: usize, value: f32) -> Result<Tensor> {
    if p == 0 {
        return Ok(x.clone());
    }
    let mut dims = x.dims().to_vec();
    dims[dim] = p;
    let side = Tensor::full(value, dims, x.device())?.to_dtype(x.dtype())?;
    Tensor::cat(&[&side, x, &side], dim)
}

/// The slices `start, start + step, ..` (`n` of them) of `x` along `dim`.
fn strided(x: &Tensor, dim: usize, start: usize, step: usize, n: usize) -> Result<Tensor> {
    if step == 1 {
        return x.narrow(dim, start, n);
    }
    let idx: Vec<u32> = (0..n).map(|i| (start + i * step) as u32).collect();
    x.index_select(&Tensor::new(idx, x.device())?, dim)
}

/// Output size of a window of `k` with stride `s` over `n` (already padded) positions.
fn windows(op: &'static str, n: usize, k: usize, s: usize, axis: usize) -> Result<usize> {
    if k == 0 || s == 0 || n < k {
        return Err(OpsError::Config {
            op,
            what: format!("kernel {k}, stride {s} over {n} padded positions on axis {axis}"),
        }
        .into());
    }
    Ok((n - k) / s + 1)
}

/// `conv3d` as a sum over the kernel's depth planes of 2D convolutions: plane `a` of the kernel
/// meets input planes `a, a + sD, ..`, which are batched as `B * D'` images.
pub(crate) fn conv3d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    cfg: Conv3dConfig,
    relu: bool,
) -> Result<Tensor> {
    let (b, c, _, _, _) = x.dims5()?;
    let (o, wc, kd, kh, kw) = w.dims5()?;
    if wc != c {
        return Err(OpsError::shape(
            "conv3d",
            format!("weight has {wc} input channels"),
            x.dims(),
        )
        .into());
    }
    let [sd, sh, sw] = cfg.stride;
    let [pd, ph, pw] = cfg.padding;
    let xp = pad_const(
        &pad_const(&pad_const(x, 2, pd, 0.0)?, 3, ph, 0.0)?,
        4,
        pw,
        0.0,
    )?;
    let (_, _, dp, hp, wp) = xp.dims5()?;
    let od = windows("conv3d", dp, kd, sd, 0)?;
    let oh = windows("conv3d", hp, kh, sh, 1)?;
    let ow = windows("conv3d", wp, kw, sw, 2)?;
    let mut acc: Option<Tensor> = None;
    for a in 0..kd {
        let planes = strided(&xp, 2, a, sd, od)?
            .permute((0, 2, 1, 3, 4))?
            .contiguous()?
            .reshape((b * od, c, hp, wp))?;
        let wa = w.narrow(2, a, 1)?.squeeze(2)?.contiguous()?;
        let ya = if sh == sw {
            planes.conv2d(&wa, 0, sh, 1, 1)?
        } else {
            let full = planes.conv2d(&wa, 0, 1, 1, 1)?;
            strided(&strided(&full, 2, 0, sh, oh)?, 3, 0, sw, ow)?
        };
        acc = Some(match acc {
            None => ya,
            Some(s) => (s + ya)?,
        });
    }
    let y = acc
        .expect("kernel depth >= 1 (checked by windows)")
        .reshape((b, od, o, oh, ow))?
        .permute((0, 2, 1, 3, 4))?;
    let y = match bias {
        Some(bias) => y.broadcast_add(&bias.reshape((1, o, 1, 1, 1))?)?,
        None => y,
    };
    let y = if relu { y.relu()? } else { y };
    y.contiguous()
}

/// `B,C,D,H,W` pooled separably, along D, then H, then W, each window reduced with `reduce`
/// over its strided slices (candle's own 2D pooling differentiates only windows equal to their
/// stride).
fn pool3d(
    op: &'static str,
    x: &Tensor,
    cfg: Pool3dConfig,
    pad_value: f32,
    reduce: impl Fn(Tensor, Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    let mut t = x.clone();
    for axis in 0..3 {
        let (k, st, p) = (cfg.kernel[axis], cfg.stride[axis], cfg.padding[axis]);
        t = pad_const(&t, axis + 2, p, pad_value)?;
        let n = windows(op, t.dim(axis + 2)?, k, st, axis)?;
        let mut acc: Option<Tensor> = None;
        for a in 0..k {
            let slices = strided(&t, axis + 2, a, st, n)?;
            acc = Some(match acc {
                None => slices,
                Some(s) => reduce(s, slices)?,
            });
        }
        t = acc.expect("kernel >= 1 (checked by windows)");
    }
    t.contiguous()
}

/// `max_pool3d` (-inf padding).
pub(crate) fn max_pool3d(x: &Tensor, cfg: Pool3dConfig) -> Result<Tensor> {
    pool3d("max_pool3d", x, cfg, f32::NEG_INFINITY, |a, b| {
        a.maximum(&b)
    })
}

/// `avg_pool3d` counting the zero padding.
pub(crate) fn avg_pool3d(x: &Tensor, cfg: Pool3dConfig) -> Result<Tensor> {
    let count = cfg.kernel.iter().product::<usize>() as f64;
    pool3d("avg_pool3d", x, cfg, 0.0, |a, b| a + b)? / count
}

/// Linear resampling of `x` along `dim` with the taps `(i0, i1, w0, w1)` of each output index.
fn resample(x: &Tensor, dim: usize, taps: &[(usize, usize, f32, f32)]) -> Result<Tensor> {
    let dev = x.device();
    let i0: Vec<u32> = taps.iter().map(|t| t.0 as u32).collect();
    let i1: Vec<u32> = taps.iter().map(|t| t.1 as u32).collect();
    let mut shape = vec![1; x.rank()];
    shape[dim] = taps.len();
    let w0 = Tensor::from_vec(
        taps.iter().map(|t| t.2).collect::<Vec<_>>(),
        shape.clone(),
        dev,
    )?;
    let w1 = Tensor::from_vec(taps.iter().map(|t| t.3).collect::<Vec<_>>(), shape, dev)?;
    let a = x
        .index_select(&Tensor::new(i0, dev)?, dim)?
        .broadcast_mul(&w0.to_dtype(x.dtype())?)?;
    let b = x
        .index_select(&Tensor::new(i1, dev)?, dim)?
        .broadcast_mul(&w1.to_dtype(x.dtype())?)?;
    a + b
}

/// Trilinear resizing along W, then H, then D (the CPU kernel's order).
pub(crate) fn upsample_trilinear3d(
    x: &Tensor,
    out: [usize; 3],
    align_corners: bool,
) -> Result<Tensor> {
    let (_, _, d, h, w) = x.dims5()?;
    let t = resample(x, 4, &super::upsample3d::taps(w, out[2], align_corners))?;
    let t = resample(&t, 3, &super::upsample3d::taps(h, out[1], align_corners))?;
    resample(&t, 2, &super::upsample3d::taps(d, out[0], align_corners))
}

/// Bilinear sampling of `feat` (`B,C,H,W`) at pixel coordinates `coords` (`B,N,2`), border
/// padding: coordinates clamped to the map (no gradient where clamped), the taps beyond the last
/// row or column weighted 0. Gives `B,C,N`.
pub(crate) fn bilinear_sample_2d(feat: &Tensor, coords: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = feat.dims4()?;
    let n = coords.dim(1)?;
    let dt = feat.dtype();
    let coords = coords.to_dtype(dt)?;
    // Clamped to the map; the gradient is zero where a coordinate was clamped, on the border
    // included (as PyTorch's border padding).
    let clip = |v: Tensor, size: usize| -> Result<Tensor> {
        let max = (size - 1) as f64;
        let inside = v.gt(0.0)?.mul(&v.lt(max)?)?;
        inside.where_cond(&v, &v.clamp(0f32, max as f32)?.detach())
    };
    let ix = clip(coords.narrow(D::Minus1, 0, 1)?.squeeze(D::Minus1)?, w)?;
    let iy = clip(coords.narrow(D::Minus1, 1, 1)?.squeeze(D::Minus1)?, h)?;
    // The corner indices carry no gradient; the fractional parts do.
    let x0 = ix.floor()?.detach();
    let y0 = iy.floor()?.detach();
    let fx = (&ix - &x0)?;
    let fy = (&iy - &y0)?;
    // x0 + 1 lies beyond the map only at the last column, where its weight fx is 0: clamp the
    // index and mask the weight so no out-of-range read happens.
    let x1 = (&x0 + 1.0)?;
    let y1 = (&y0 + 1.0)?;
    let x1_in = x1.le((w - 1) as f64)?.to_dtype(dt)?;
    let y1_in = y1.le((h - 1) as f64)?.to_dtype(dt)?;
    let x1 = x1.clamp(0f32, (w - 1) as f32)?;
    let y1 = y1.clamp(0f32, (h - 1) as f32)?;
    let flat = feat.reshape((b, c, h * w))?;
    let gather = |yy: &Tensor, xx: &Tensor| -> Result<Tensor> {
        let idx = ((yy * w as f64)? + xx)?.to_dtype(DType::U32)?;
        let idx = idx.unsqueeze(1)?.broadcast_as((b, c, n))?.contiguous()?;
        flat.gather(&idx, 2)
    };
    let one_x = fx.affine(-1.0, 1.0)?;
    let one_y = fy.affine(-1.0, 1.0)?;
    let fx1 = (&fx * &x1_in)?;
    let fy1 = (&fy * &y1_in)?;
    let weights = [
        (&one_x * &one_y)?,
        (&fx1 * &one_y)?,
        (&one_x * &fy1)?,
        (&fx1 * &fy1)?,
    ];
    let taps = [
        gather(&y0, &x0)?,
        gather(&y0, &x1)?,
        gather(&y1, &x0)?,
        gather(&y1, &x1)?,
    ];
    let mut out: Option<Tensor> = None;
    for (v, wt) in taps.iter().zip(&weights) {
        let term = v.broadcast_mul(&wt.unsqueeze(1)?)?;
        out = Some(match out {
            None => term,
            Some(s) => (s + term)?,
        });
    }
    Ok(out.expect("four taps"))
}

/// `x * alpha + beta` per channel of `B,C,...`.
pub(crate) fn channel_affine(x: &Tensor, alpha: &Tensor, beta: &Tensor) -> Result<Tensor> {
    let mut shape = vec![1; x.rank()];
    shape[1] = x.dim(1)?;
    x.broadcast_mul(&alpha.reshape(shape.clone())?)?
        .broadcast_add(&beta.reshape(shape)?)
}

/// Whether a public op takes the generic path: for every tensor not on the CPU (on the CPU the
/// kernels of this module run, and take f32 only), and for all tensors when `EGOVOX_OPS=generic`
/// is set (to check on a CPU what a CUDA build computes, e.g. with the parity tests).
pub fn off_cpu(t: &Tensor) -> bool {
    static FORCED: OnceLock<bool> = OnceLock::new();
    !t.device().is_cpu()
        || *FORCED.get_or_init(|| std::env::var("EGOVOX_OPS").is_ok_and(|v| v == "generic"))
}

#[cfg(test)]
mod tests {
    //! The generic path against the CPU kernels (themselves tested against references and
    //! finite differences), values and gradients, on the CPU.
    use super::*;
    use crate::testutil::{max_abs, tensor};
    use candle_core::Var;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        max_abs(&(a - b).unwrap())
    }

    /// Both implementations of one op on the same inputs: outputs and the gradients of
    /// `sum(out * g)` with respect to every input agree within `tol` (relative to 1 + |value|).
    fn same(
        what: &str,
        inputs: &[Tensor],
        tol: f32,
        kernel: &dyn Fn(&[Tensor]) -> Result<Tensor>,
        generic: &dyn Fn(&[Tensor]) -> Result<Tensor>,
    ) {
        let run = |f: &dyn Fn(&[Tensor]) -> Result<Tensor>| {
            let vars: Vec<Var> = inputs
                .iter()
                .map(|t| Var::from_tensor(t).unwrap())
                .collect();
            let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
            let y = f(&ts).unwrap();
            let g = tensor(y.dims(), 991);
            let grads = (&y * &g).unwrap().sum_all().unwrap().backward().unwrap();
            let gs: Vec<Tensor> = vars
                .iter()
                .map(|v| grads.get(v.as_tensor()).expect("a gradient").clone())
                .collect();
            (y, gs)
        };
        let (yk, gk) = run(kernel);
        let (yg, gg) = run(generic);
        assert_eq!(yk.dims(), yg.dims(), "{what}: output shape");
        let scale = |t: &Tensor| 1.0 + max_abs(t);
        let d = max_diff(&yk, &yg);
        assert!(d <= tol * scale(&yk), "{what}: outputs differ by {d}");
        for (i, (a, b)) in gk.iter().zip(&gg).enumerate() {
            let d = max_diff(a, b);
            assert!(
                d <= tol * scale(a),
                "{what}: gradient of input {i} differs by {d}"
            );
        }
    }

    #[test]
    fn conv3d_matches_the_cpu_kernels() {
        // (c_in, c_out, dims, kernel, stride, padding, bias, relu)
        type Case = (
            usize,
            usize,
            [usize; 3],
            [usize; 3],
            [usize; 3],
            [usize; 3],
            bool,
            bool,
        );
        let cases: &[Case] = &[
            (3, 8, [5, 6, 7], [3, 3, 3], [1; 3], [1; 3], true, false),
            (4, 16, [6, 6, 6], [3, 3, 3], [2; 3], [1; 3], true, true),
            (
                2,
                3,
                [5, 4, 6],
                [1, 3, 2],
                [1, 2, 1],
                [0, 1, 1],
                false,
                false,
            ),
            (5, 4, [4, 4, 4], [1, 1, 1], [1; 3], [0; 3], true, true),
            (
                2,
                8,
                [7, 5, 9],
                [5, 3, 3],
                [2, 1, 3],
                [2, 0, 1],
                false,
                true,
            ),
        ];
        for (n, &(ci, co, dims, k, stride, padding, bias, relu)) in cases.iter().enumerate() {
            let cfg = Conv3dConfig { stride, padding };
            let s = 10 * n as u64;
            let mut inputs = vec![
                tensor(&[2, ci, dims[0], dims[1], dims[2]], s + 1),
                tensor(&[co, ci, k[0], k[1], k[2]], s + 2),
            ];
            if bias {
                inputs.push(tensor(&[co], s + 3));
            }
            let kernel = |t: &[Tensor]| {
                if relu {
                    crate::conv3d_relu(&t[0], &t[1], t.get(2), cfg)
                } else {
                    crate::conv3d(&t[0], &t[1], t.get(2), cfg)
                }
            };
            let generic = |t: &[Tensor]| conv3d(&t[0], &t[1], t.get(2), cfg, relu);
            same(
                &format!("conv3d case {n}"),
                &inputs,
                1e-4,
                &kernel,
                &generic,
            );
        }
    }

    #[test]
    fn pooling_matches_the_cpu_kernels() {
        for (n, cfg) in [
            Pool3dConfig::new(2, 2, 0),
            Pool3dConfig::new(3, 2, 1),
            Pool3dConfig {
                kernel: [1, 3, 2],
                stride: [1, 2, 2],
                padding: [0, 1, 1],
            },
        ]
        .into_iter()
        .enumerate()
        {
            let x = [tensor(&[2, 3, 6, 7, 5], 40 + n as u64)];
            same(
                &format!("max_pool3d case {n}"),
                &x,
                1e-6,
                &|t| crate::max_pool3d(&t[0], cfg),
                &|t| max_pool3d(&t[0], cfg),
            );
            same(
                &format!("avg_pool3d case {n}"),
                &x,
                1e-5,
                &|t| crate::avg_pool3d(&t[0], cfg),
                &|t| avg_pool3d(&t[0], cfg),
            );
        }
    }

    #[test]
    fn trilinear_matches_the_cpu_kernel() {
        for align_corners in [false, true] {
            for out in [[8, 6, 10], [3, 5, 2], [4, 1, 7]] {
                let x = [tensor(&[2, 3, 4, 3, 5], 60)];
                same(
                    &format!("trilinear to {out:?}, align_corners {align_corners}"),
                    &x,
                    1e-5,
                    &|t| crate::upsample_trilinear3d(&t[0], out, align_corners),
                    &|t| upsample_trilinear3d(&t[0], out, align_corners),
                );
            }
        }
    }

    #[test]
    fn bilinear_sampling_matches_the_cpu_kernel() {
        let (h, w) = (5usize, 7usize);
        let feat = tensor(&[2, 3, h, w], 80);
        // Inside, on the last row/column, beyond every border, and near integer positions.
        let mut xy = vec![
            1.3, 2.7, 0.0, 0.0, 6.0, 4.0, 6.0, 1.5, 2.5, 4.0, -3.0, 2.0, 9.0, -1.0, 3.2, 7.5, 0.01,
            3.99,
        ];
        let per = xy.len() / 2;
        xy.extend(xy.clone().iter().map(|v| v * 0.7 + 0.3));
        let coords = Tensor::from_vec(
            xy.iter().map(|&v| v as f32).collect::<Vec<_>>(),
            (2, per, 2),
            &candle_core::Device::Cpu,
        )
        .unwrap();
        same(
            "bilinear_sample_2d",
            &[feat, coords],
            1e-5,
            &|t| crate::bilinear_sample_2d(&t[0], &t[1]),
            &|t| bilinear_sample_2d(&t[0], &t[1]),
        );
    }

    #[test]
    fn channel_affine_matches_the_cpu_kernel() {
        let inputs = [
            tensor(&[2, 3, 4, 5], 90),
            tensor(&[3], 91),
            tensor(&[3], 92),
        ];
        same(
            "channel_affine",
            &inputs,
            1e-6,
            &|t| crate::channel_affine(&t[0], &t[1], &t[2]),
            &|t| channel_affine(&t[0], &t[1], &t[2]),
        );
    }
}
