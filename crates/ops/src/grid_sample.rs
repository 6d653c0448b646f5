//! Bilinear sampling of `B,C,H,W` feature maps at `B,N,2` pixel coordinates, with backward.
//!
//! Equivalent to `F.grid_sample(feat, grid, mode="bilinear", padding_mode="border",
//! align_corners=False)` once the normalised grid is mapped to pixel coordinates with
//! [`normalized_to_pixel`] (`((g + 1) * size - 1) / 2`; pixel `i`'s centre is at `i`): coordinates
//! are clamped to `[0, size - 1]`, taps outside the map contribute 0, weights and the
//! accumulation order are PyTorch's. Output `B,C,N`. Gradients flow to the feature map and to the
//! coordinates (zero where a coordinate was clamped, as in PyTorch).

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{OpsError, f32_slice, prepare};

/// Maps a `grid_sample` coordinate in [-1, 1] (`align_corners=False`) to a pixel coordinate.
pub fn normalized_to_pixel(g: f32, size: usize) -> f32 {
    ((g + 1.0) * size as f32 - 1.0) / 2.0
}

/// The four taps of one sample: flat indices into the `H*W` plane (`None` outside) and weights
/// in PyTorch's order nw, ne, sw, se; plus what the coordinate gradient needs.
#[derive(Clone, Copy)]
struct Taps {
    idx: [Option<usize>; 4],
    wt: [f32; 4],
    /// fractional offsets `(ix - ix_nw, iy - iy_nw)`
    frac: [f32; 2],
    /// 0 where the coordinate was clamped by the border padding, else 1
    clip_grad: [f32; 2],
}

#[inline]
fn clip(v: f32, size: usize) -> (f32, f32) {
    let max = (size - 1) as f32;
    if v <= 0.0 {
        (0.0, 0.0)
    } else if v >= max {
        (max, 0.0)
    } else {
        (v, 1.0)
    }
}

/// `v.floor()` without the library call for a clamped, non-negative coordinate: its truncation
/// (exact below 2^23). Negatives, NaN and larger values take `floor`. Without SSE4.1 in the target
/// (the default x86-64 build) `f32::floor` is a library call per sample.
#[inline]
pub fn floor_nonneg(v: f32) -> f32 {
    if (0.0..8_388_608.0).contains(&v) {
        v as u32 as f32
    } else {
        v.floor()
    }
}

#[inline(always)]
fn taps(x: f32, y: f32, h: usize, w: usize) -> Taps {
    let (ix, gx) = clip(x, w);
    let (iy, gy) = clip(y, h);
    let ix_nw = floor_nonneg(ix);
    let iy_nw = floor_nonneg(iy);
    let ix_se = ix_nw + 1.0;
    let iy_se = iy_nw + 1.0;
    let nw = (ix_se - ix) * (iy_se - iy);
    let ne = (ix - ix_nw) * (iy_se - iy);
    let sw = (ix_se - ix) * (iy - iy_nw);
    let se = (ix - ix_nw) * (iy - iy_nw);
    let at = |xx: f32, yy: f32| -> Option<usize> {
        (xx >= 0.0 && yy >= 0.0 && (xx as usize) < w && (yy as usize) < h)
            .then(|| yy as usize * w + xx as usize)
    };
    Taps {
        idx: [
            at(ix_nw, iy_nw),
            at(ix_se, iy_nw),
            at(ix_nw, iy_se),
            at(ix_se, iy_se),
        ],
        wt: [nw, ne, sw, se],
        frac: [ix - ix_nw, iy - iy_nw],
        clip_grad: [gx, gy],
    }
}

/// `(B, C, H, W, N)` from the feature and coordinate layouts.
fn dims(f: &[usize], c: &[usize]) -> Result<(usize, usize, usize, usize, usize)> {
    if f.len() != 4 || f[2] == 0 || f[3] == 0 {
        return Err(OpsError::shape("bilinear_sample_2d", "feature map must be B,C,H,W", f).into());
    }
    if c.len() != 3 || c[0] != f[0] || c[2] != 2 {
        return Err(OpsError::shape(
            "bilinear_sample_2d",
            format!("coordinates must be {},N,2", f[0]),
            c,
        )
        .into());
    }
    Ok((f[0], f[1], f[2], f[3], c[1]))
}

fn all_taps(coords: &[f32], h: usize, w: usize) -> Vec<Taps> {
    coords
        .par_chunks(2)
        .map(|p| taps(p[0], p[1], h, w))
        .collect()
}

struct BilinearSample;
struct BilinearSampleBackwardFeat {
    feat_dims: [usize; 4],
}
struct BilinearSampleBackwardCoords;

impl CustomOp2 for BilinearSample {
    fn name(&self) -> &'static str {
        "bilinear_sample_2d"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w, n) = dims(l1.dims(), l2.dims())?;
        let feat = f32_slice(self.name(), s1, l1)?;
        let coords = f32_slice(self.name(), s2, l2)?;
        let mut out = vec![0f32; b * c * n];
        for bi in 0..b {
            let tp = all_taps(&coords[bi * n * 2..(bi + 1) * n * 2], h, w);
            out[bi * c * n..(bi + 1) * c * n]
                .par_chunks_mut(n)
                .zip(feat[bi * c * h * w..(bi + 1) * c * h * w].par_chunks(h * w))
                .for_each(|(o, plane)| {
                    for (ov, t) in o.iter_mut().zip(&tp) {
                        let mut acc = 0f32;
                        for k in 0..4 {
                            if let Some(i) = t.idx[k] {
                                acc += plane[i] * t.wt[k];
                            }
                        }
                        *ov = acc;
                    }
                });
        }
        Ok((CpuStorage::F32(out), Shape::from((b, c, n))))
    }
    fn bwd(
        &self,
        feat: &Tensor,
        coords: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let feat_dims: [usize; 4] = feat.dims4()?.into();
        let dfeat = coords.apply_op2_no_bwd(&grad, &BilinearSampleBackwardFeat { feat_dims })?;
        let dcoords = feat.apply_op3_no_bwd(coords, &grad, &BilinearSampleBackwardCoords)?;
        Ok((Some(dfeat), Some(dcoords)))
    }
}

impl CustomOp2 for BilinearSampleBackwardFeat {
    fn name(&self) -> &'static str {
        "bilinear_sample_2d-backward-feat"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w, n) = dims(&self.feat_dims, l1.dims())?;
        if l2.dims() != [b, c, n] {
            return Err(
                OpsError::shape(self.name(), "unexpected gradient shape", l2.dims()).into(),
            );
        }
        let coords = f32_slice(self.name(), s1, l1)?;
        let g = f32_slice(self.name(), s2, l2)?;
        let mut dfeat = vec![0f32; b * c * h * w];
        for bi in 0..b {
            let tp = all_taps(&coords[bi * n * 2..(bi + 1) * n * 2], h, w);
            dfeat[bi * c * h * w..(bi + 1) * c * h * w]
                .par_chunks_mut(h * w)
                .zip(g[bi * c * n..(bi + 1) * c * n].par_chunks(n))
                .for_each(|(plane, gc)| {
                    for (gv, t) in gc.iter().zip(&tp) {
                        for k in 0..4 {
                            if let Some(i) = t.idx[k] {
                                plane[i] += t.wt[k] * *gv;
                            }
                        }
                    }
                });
        }
        Ok((CpuStorage::F32(dfeat), Shape::from(self.feat_dims.to_vec())))
    }
}

impl CustomOp3 for BilinearSampleBackwardCoords {
    fn name(&self) -> &'static str {
        "bilinear_sample_2d-backward-coords"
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
        let (b, c, h, w, n) = dims(l1.dims(), l2.dims())?;
        if l3.dims() != [b, c, n] {
            return Err(
                OpsError::shape(self.name(), "unexpected gradient shape", l3.dims()).into(),
            );
        }
        let feat = f32_slice(self.name(), s1, l1)?;
        let coords = f32_slice(self.name(), s2, l2)?;
        let g = f32_slice(self.name(), s3, l3)?;
        let mut dc = vec![0f32; b * n * 2];
        for bi in 0..b {
            let fb = &feat[bi * c * h * w..(bi + 1) * c * h * w];
            let gb = &g[bi * c * n..(bi + 1) * c * n];
            dc[bi * n * 2..(bi + 1) * n * 2]
                .par_chunks_mut(2)
                .zip(coords[bi * n * 2..(bi + 1) * n * 2].par_chunks(2))
                .enumerate()
                .for_each(|(j, (d, p))| {
                    let t = taps(p[0], p[1], h, w);
                    let [fx, fy] = t.frac;
                    let (mut gx, mut gy) = (0f32, 0f32);
                    for ch in 0..c {
                        let plane = &fb[ch * h * w..(ch + 1) * h * w];
                        let v = |k: usize| t.idx[k].map_or(0.0, |i| plane[i]);
                        let (nw, ne, sw, se) = (v(0), v(1), v(2), v(3));
                        let go = gb[ch * n + j];
                        // d/dx and d/dy of the bilinear weights (PyTorch's backward formulas)
                        gx += go * ((ne - nw) * (1.0 - fy) + (se - sw) * fy);
                        gy += go * ((sw - nw) * (1.0 - fx) + (se - ne) * fx);
                    }
                    d[0] = gx * t.clip_grad[0];
                    d[1] = gy * t.clip_grad[1];
                });
        }
        Ok((CpuStorage::F32(dc), l2.shape().clone()))
    }
}

/// Samples `feat` (`B,C,H,W`) bilinearly at `coords` (`B,N,2`, pixel `(x, y)`), giving `B,C,N`.
///
/// Border padding and `align_corners=False` pixel centres, as described in the module docs.
pub fn bilinear_sample_2d(feat: &Tensor, coords: &Tensor) -> Result<Tensor> {
    if super::generic::off_cpu(feat) {
        dims(feat.dims(), coords.dims())?;
        return super::generic::bilinear_sample_2d(&feat.contiguous()?, &coords.contiguous()?);
    }
    let feat = prepare("bilinear_sample_2d", feat)?;
    let coords = prepare("bilinear_sample_2d", coords)?;
    dims(feat.dims(), coords.dims())?;
    feat.apply_op2(&coords, BilinearSample)
}

/// Adds, for each of `N` points, the bilinear samples of a `T,C,H,W` feature map over the `T`
/// frames and their squares: `sum[n, c] += v` and `sum_sq[n, c] += v * v` for every frame where
/// `valid[t, n]` is non-zero, `v` being [`bilinear_sample_2d`]'s value at `coords[t, n]` (same
/// taps, weights and border rule). `feat_hwc` is the map channel-last (`T,H,W,C`), so that a tap
/// reads its `C` values in one run; `sum` and `sum_sq` are point-major (`N,C`).
///
/// The inference path of mean(+std) lifting: it keeps no `T,C,N` samples and builds no graph,
/// so nothing flows back to the feature map (training samples with [`bilinear_sample_2d`]).
pub fn accumulate_frame_samples(
    feat_hwc: &[f32],
    [t, c, h, w]: [usize; 4],
    coords: &[f32],
    valid: &[f32],
    sum: &mut [f32],
    sum_sq: &mut [f32],
) -> Result<()> {
    let n = valid.len() / t.max(1);
    let op = "accumulate_frame_samples";
    if h == 0 || w == 0 || c == 0 || feat_hwc.len() != t * h * w * c {
        return Err(OpsError::shape(op, "feature map must be T,H,W,C", &[feat_hwc.len()]).into());
    }
    if valid.len() != t * n || coords.len() != 2 * t * n {
        return Err(
            OpsError::shape(op, format!("coordinates must be {t},N,2"), &[coords.len()]).into(),
        );
    }
    if sum.len() != n * c || sum_sq.len() != n * c {
        return Err(OpsError::shape(
            op,
            format!("sums must be N,{c}"),
            &[sum.len(), sum_sq.len()],
        )
        .into());
    }
    // The channel loops specialised for the usual widths (the constant is propagated into the
    // inlined body, so its loops unroll and vectorise); any other width runs the same code.
    match c {
        8 => accumulate_chunks(feat_hwc, [t, 8, h, w], n, coords, valid, sum, sum_sq),
        16 => accumulate_chunks(feat_hwc, [t, 16, h, w], n, coords, valid, sum, sum_sq),
        32 => accumulate_chunks(feat_hwc, [t, 32, h, w], n, coords, valid, sum, sum_sq),
        64 => accumulate_chunks(feat_hwc, [t, 64, h, w], n, coords, valid, sum, sum_sq),
        _ => accumulate_chunks(feat_hwc, [t, c, h, w], n, coords, valid, sum, sum_sq),
    }
    Ok(())
}

/// The body of [`accumulate_frame_samples`] once its arguments are checked: chunks of points in
/// parallel, each over every frame.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn accumulate_chunks(
    feat_hwc: &[f32],
    [t, c, h, w]: [usize; 4],
    n: usize,
    coords: &[f32],
    valid: &[f32],
    sum: &mut [f32],
    sum_sq: &mut [f32],
) {
    const CHUNK: usize = 256;
    sum.par_chunks_mut(CHUNK * c)
        .zip(sum_sq.par_chunks_mut(CHUNK * c))
        .enumerate()
        .for_each(|(k, (s1, s2))| {
            let first = k * CHUNK;
            let mut v = vec![0f32; c];
            for f in 0..t {
                let frame = &feat_hwc[f * h * w * c..(f + 1) * h * w * c];
                for (j, (a1, a2)) in s1
                    .chunks_exact_mut(c)
                    .zip(s2.chunks_exact_mut(c))
                    .enumerate()
                {
                    let i = f * n + first + j;
                    if valid[i] == 0.0 {
                        continue;
                    }
                    let tp = taps(coords[2 * i], coords[2 * i + 1], h, w);
                    v.fill(0.0);
                    for q in 0..4 {
                        if let Some(p) = tp.idx[q] {
                            let wt = tp.wt[q];
                            for (x, y) in v.iter_mut().zip(&frame[p * c..(p + 1) * c]) {
                                *x += y * wt;
                            }
                        }
                    }
                    for ((x1, x2), y) in a1.iter_mut().zip(a2.iter_mut()).zip(&v) {
                        *x1 += y;
                        *x2 += y * y;
                    }
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{check_grad, dot, pseudo, tensor};
    use candle_core::{Device, Var};

    /// Reference: bilinear interpolation of the clamped coordinate in f64 with explicit
    /// out-of-range taps set to 0.
    fn reference(feat: &Tensor, coords: &Tensor) -> Vec<f64> {
        let (b, c, h, w) = feat.dims4().unwrap();
        let n = coords.dims()[1];
        let fv: Vec<f32> = feat.flatten_all().unwrap().to_vec1().unwrap();
        let cv: Vec<f32> = coords.flatten_all().unwrap().to_vec1().unwrap();
        let mut out = vec![0f64; b * c * n];
        for bi in 0..b {
            for j in 0..n {
                let x = (cv[(bi * n + j) * 2] as f64).clamp(0.0, (w - 1) as f64);
                let y = (cv[(bi * n + j) * 2 + 1] as f64).clamp(0.0, (h - 1) as f64);
                let (x0, y0) = (x.floor(), y.floor());
                for ch in 0..c {
                    let v = |xx: f64, yy: f64| -> f64 {
                        if xx < 0.0 || yy < 0.0 || xx >= w as f64 || yy >= h as f64 {
                            0.0
                        } else {
                            fv[((bi * c + ch) * h + yy as usize) * w + xx as usize] as f64
                        }
                    };
                    let (fx, fy) = (x - x0, y - y0);
                    out[(bi * c + ch) * n + j] = v(x0, y0) * (1.0 - fx) * (1.0 - fy)
                        + v(x0 + 1.0, y0) * fx * (1.0 - fy)
                        + v(x0, y0 + 1.0) * (1.0 - fx) * fy
                        + v(x0 + 1.0, y0 + 1.0) * fx * fy;
                }
            }
        }
        out
    }

    fn coords(b: usize, n: usize, h: usize, w: usize, seed: u64) -> Tensor {
        // spread beyond the map on both sides to exercise the border clamp
        let v: Vec<f32> = pseudo(b * n * 2, seed)
            .chunks(2)
            .flat_map(|p| {
                [
                    p[0] * 0.7 * w as f32 + 0.5 * w as f32 - 0.5,
                    p[1] * 0.7 * h as f32 + 0.5 * h as f32 - 0.5,
                ]
            })
            .collect();
        Tensor::from_vec(v, (b, n, 2), &Device::Cpu).unwrap()
    }

    #[test]
    fn floor_nonneg_is_floor() {
        let mut v = -3.0f32;
        while v < 300.0 {
            assert_eq!(floor_nonneg(v).to_bits(), v.floor().to_bits(), "{v}");
            v += 0.037;
        }
        for v in [
            0.0,
            1.0 - f32::EPSILON,
            8_388_607.5,
            8_388_608.0,
            1e30,
            -0.5,
            -1e30,
        ] {
            assert_eq!(floor_nonneg(v), v.floor(), "{v}");
        }
        assert!(floor_nonneg(f32::NAN).is_nan());
    }

    #[test]
    fn forward_matches_reference() {
        let feat = tensor(&[2, 3, 5, 7], 51);
        let c = coords(2, 40, 5, 7, 52);
        let y = bilinear_sample_2d(&feat, &c).unwrap();
        let yv: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        let r = reference(&feat, &c);
        let err = yv
            .iter()
            .zip(&r)
            .map(|(a, b)| (*a as f64 - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-6, "{err}");
        // exact pixel centres return the pixel values
        let c = Tensor::new(&[[[2f32, 3.0], [0.0, 0.0], [6.0, 4.0]]], &Device::Cpu).unwrap();
        let y: Vec<f32> = bilinear_sample_2d(&feat.narrow(0, 0, 1).unwrap(), &c)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let fv: Vec<f32> = feat.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(&y[..3], &[fv[3 * 7 + 2], fv[0], fv[4 * 7 + 6]]);
    }

    #[test]
    fn accumulated_samples_equal_masked_sums_of_the_samples() {
        // 3 frames, 5 channels (not a multiple of anything), 600 points: more than two chunks.
        let (t, ch, h, w, n) = (3, 5, 6, 9, 600);
        let feat = tensor(&[t, ch, h, w], 61);
        let c = coords(t, n, h, w, 62);
        let valid: Vec<f32> = pseudo(t * n, 63)
            .iter()
            .map(|v| if *v > -0.4 { 1.0 } else { 0.0 })
            .collect();
        assert!(valid.contains(&0.0) && valid.contains(&1.0));
        let samples: Vec<f32> = bilinear_sample_2d(&feat, &c)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let hwc: Vec<f32> = feat
            .permute((0, 2, 3, 1))
            .unwrap()
            .contiguous()
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let cv: Vec<f32> = c.flatten_all().unwrap().to_vec1().unwrap();
        // Sums start from what was there (they accumulate over streams).
        let mut sum = vec![1f32; n * ch];
        let mut sum_sq = vec![2f32; n * ch];
        accumulate_frame_samples(&hwc, [t, ch, h, w], &cv, &valid, &mut sum, &mut sum_sq).unwrap();
        for i in 0..n {
            for k in 0..ch {
                let (mut s1, mut s2) = (1f64, 2f64);
                for f in 0..t {
                    let v = (samples[(f * ch + k) * n + i] * valid[f * n + i]) as f64;
                    s1 += v;
                    s2 += v * v;
                }
                assert!(
                    (sum[i * ch + k] as f64 - s1).abs() < 1e-5,
                    "point {i} channel {k}"
                );
                assert!(
                    (sum_sq[i * ch + k] as f64 - s2).abs() < 1e-5,
                    "point {i} channel {k}"
                );
            }
        }
        let err =
            accumulate_frame_samples(&hwc, [t, ch, h, w], &cv[2..], &valid, &mut sum, &mut sum_sq);
        assert!(err.is_err());
        // No channels is an error, not a panic.
        let err = accumulate_frame_samples(&[], [t, 0, h, w], &cv, &valid, &mut [], &mut []);
        assert!(err.is_err());
    }

    #[test]
    fn normalized_mapping_is_half_pixel_shifted() {
        // EVL samples pixel u at grid u/(W/2) - 1, i.e. at pixel u - 0.5.
        let w = 288;
        let u = 100.25f32;
        let p = normalized_to_pixel(u / (w as f32 / 2.0) - 1.0, w);
        assert!((p - (u - 0.5)).abs() < 1e-4);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let feat = Var::from_tensor(&tensor(&[1, 2, 4, 5], 53)).unwrap();
        let c = Var::from_tensor(&coords(1, 12, 4, 5, 54)).unwrap();
        let y = bilinear_sample_2d(&feat, &c).unwrap();
        let g = tensor(y.dims(), 55);
        let grads = (&y * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let ef = check_grad(feat.as_tensor(), grads.get(&feat).unwrap(), 1e-2, &|p| {
            dot(&bilinear_sample_2d(p, c.as_tensor()).unwrap(), &g)
        });
        assert!(ef < 1e-4, "feat: {ef}");
        // coordinates: piecewise bilinear, so a small step (no sample sits on a pixel line)
        let ec = check_grad(c.as_tensor(), grads.get(&c).unwrap(), 1e-3, &|p| {
            dot(&bilinear_sample_2d(feat.as_tensor(), p).unwrap(), &g)
        });
        assert!(ec < 5e-3, "coords: {ec}");
    }
}
