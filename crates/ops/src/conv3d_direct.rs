//! Direct stride-1 3D convolution on AVX-512, without a vol2col buffer.
//!
//! The GEMM path copies every input value `k^3` times into a column buffer before multiplying;
//! at 32 channels that copy costs about as much as a third of the multiply. Here each output
//! row `(d, h)` is computed straight from the input: for a block of [`CB`] output channels and
//! two 16-wide vectors of `w` positions, the accumulators (16 zmm registers) stay
//! in registers over all input channels and kernel offsets; per offset the kernel loads the
//! two input vectors of the shifted input row once (masked at the `W` borders, so no padded
//! copy of the input is made) and does `CB x NV` fused multiply-adds with broadcast weights.
//! Kernel offsets whose input plane or row falls into the `D`/`H` zero padding are skipped.
//! Work is split over rayon in chunks of output rows; every row's outputs are written by one
//! thread, so the result does not depend on the thread count.
//!
//! The input gradient of a stride-1 convolution is itself a stride-1 forward convolution (of `dY`
//! with the flipped, channel-transposed kernel), so `dX` runs on this kernel too.
//!
//! `EGOVOX_CONV3D=gemm` turns this path off (for side-by-side measurements and tests).

use std::sync::OnceLock;

use rayon::prelude::*;

use super::SyncPtr;
use super::conv3d::ConvGeom;

/// Output channels per register block.
const CB: usize = 8;
/// f32 lanes of one zmm register.
const LANES: usize = 16;
/// Widest kernel along `W` the stack-allocated mask table holds.
const MAX_KW: usize = 8;
/// Output rows per parallel work item.
const ROWS_PER_ITEM: usize = 16;

/// Which direct kernels this CPU runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    /// The AVX-512 forward and weight-gradient kernels of this file.
    Avx512,
    /// The AVX2 + FMA forward kernel (`conv3d_avx2.rs`); weight gradients stay on the GEMM path.
    Avx2,
    /// vol2col + GEMM everywhere.
    Gemm,
}

fn isa() -> Isa {
    static ISA: OnceLock<Isa> = OnceLock::new();
    *ISA.get_or_init(|| {
        let var = std::env::var("EGOVOX_CONV3D").unwrap_or_default();
        if var == "gemm" {
            Isa::Gemm
        } else if cpu_has_avx512() && var != "avx2" {
            Isa::Avx512
        } else if cpu_has_avx2_fma() {
            Isa::Avx2
        } else {
            Isa::Gemm
        }
    })
}

fn enabled() -> bool {
    isa() != Isa::Gemm
}

#[cfg(target_arch = "x86_64")]
fn cpu_has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

#[cfg(not(target_arch = "x86_64"))]
fn cpu_has_avx2_fma() -> bool {
    false
}

#[cfg(target_arch = "x86_64")]
fn cpu_has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

#[cfg(not(target_arch = "x86_64"))]
fn cpu_has_avx512() -> bool {
    false
}

/// Whether the direct kernel computes this convolution on this CPU.
pub(crate) fn applies(g: &ConvGeom) -> bool {
    geometry_fits(g) && enabled()
}

/// The geometries both direct forward kernels compute.
fn geometry_fits(g: &ConvGeom) -> bool {
    g.stride == [1; 3]
        && g.c_out.is_multiple_of(CB)
        && g.k[2] <= MAX_KW
        && g.k != [1; 3]
        && g.out_dims.iter().all(|&o| o > 0)
}

/// Forward of one batch item (`out`: `c_out x n_out`, overwritten). The caller checks
/// [`applies`] first.
pub(crate) fn forward_item(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    relu: bool,
    out: &mut [f32],
) {
    assert!(
        applies(g),
        "direct conv3d called for an unsupported geometry"
    );
    assert_eq!(x.len(), g.c_in * g.n_in(), "direct conv3d: input size");
    assert_eq!(w.len(), g.c_out * g.k_len(), "direct conv3d: weight size");
    assert_eq!(out.len(), g.c_out * g.n_out(), "direct conv3d: output size");
    if let Some(b) = bias {
        assert_eq!(b.len(), g.c_out, "direct conv3d: bias size");
    }
    match isa() {
        Isa::Avx2 => super::conv3d_avx2::forward_item(g, x, w, bias, relu, out),
        _ => forward_avx512(g, x, w, bias, relu, out),
    }
}

fn forward_avx512(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    relu: bool,
    out: &mut [f32],
) {
    assert!(
        cpu_has_avx512(),
        "AVX-512 conv3d kernel on a CPU without it"
    );
    let wt = block_weights(g, w, (0..g.c_out).step_by(CB).map(|co0| (co0, CB)));
    run(g, x, &wt, bias, relu, out);
}

/// Weights reordered per register block `(co0, width)` to `[ci][kd][kh][kw][width]`, so the
/// weights one input value is multiplied with are adjacent; the block at `co0` starts at
/// `co0 * k_len` (both direct forward kernels; blocks of [`CB`] here).
pub(super) fn block_weights(
    g: &ConvGeom,
    w: &[f32],
    blocks: impl IntoIterator<Item = (usize, usize)>,
) -> Vec<f32> {
    let k_len = g.k_len();
    let mut wt = vec![0f32; w.len()];
    for (co0, width) in blocks {
        for i in 0..width {
            for ck in 0..k_len {
                wt[co0 * k_len + ck * width + i] = w[(co0 + i) * k_len + ck];
            }
        }
    }
    wt
}

/// Runs `rows(d, h0, h1)` in parallel over every output plane `d` and band `h0..h1` of up to
/// [`ROWS_PER_ITEM`] rows; each call owns those rows of every output channel.
pub(super) fn for_each_row_band(g: &ConvGeom, rows: impl Fn(usize, usize, usize) + Sync) {
    let [od, oh, _] = g.out_dims;
    // Items run over `d` inside a band: rayon hands each thread a contiguous range of items, so
    // the next item (d + 1) finds two of its three input planes' rows of the band still in cache.
    let bands = oh.div_ceil(ROWS_PER_ITEM);
    (0..bands * od).into_par_iter().for_each(|item| {
        let (band, d) = (item / od, item % od);
        let h0 = band * ROWS_PER_ITEM;
        rows(d, h0, (h0 + ROWS_PER_ITEM).min(oh));
    });
}

fn run(g: &ConvGeom, x: &[f32], wt: &[f32], bias: Option<&[f32]>, relu: bool, out: &mut [f32]) {
    let out_ptr = SyncPtr(out.as_mut_ptr());
    for_each_row_band(g, |d, h0, h1| {
        // SAFETY: `forward_avx512` asserted AVX-512F support; the sizes were asserted by
        // `forward_item`; rows (d, h0..h1) of every channel belong to this call.
        unsafe { rows_x86(g, x, wt, bias, relu, out_ptr, d, h0, h1) };
    });
}

#[cfg(not(target_arch = "x86_64"))]
#[allow(clippy::too_many_arguments)]
unsafe fn rows_x86(
    _g: &ConvGeom,
    _x: &[f32],
    _wt: &[f32],
    _bias: Option<&[f32]>,
    _relu: bool,
    _out: SyncPtr,
    _d: usize,
    _h0: usize,
    _h1: usize,
) {
    unreachable!("the direct conv3d kernel needs x86_64 (applies() is false elsewhere)")
}

/// All output channels of output rows `(d, h0..h1)`.
///
/// # Safety
/// AVX-512F must be available; `x`, `wt` and `out` must have the sizes of `g`; no other thread
/// writes those rows of `out`.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
unsafe fn rows_x86(
    g: &ConvGeom,
    x: &[f32],
    wt: &[f32],
    bias: Option<&[f32]>,
    relu: bool,
    out: SyncPtr,
    d: usize,
    h0: usize,
    h1: usize,
) {
    let ow = g.out_dims[2];
    let nvec = ow.div_ceil(LANES);
    let k_len = g.k_len();
    for blk in 0..g.c_out / CB {
        let wb = &wt[blk * k_len * CB..(blk + 1) * k_len * CB];
        for h in h0..h1 {
            // Two vectors per pass (16 accumulators); three would need more than the 32 zmm
            // registers with the loaded inputs and spill.
            let mut v0 = 0;
            while v0 < nvec {
                let job = RowJob {
                    g,
                    x,
                    wt: wb,
                    co0: blk * CB,
                    d,
                    h,
                    w0: v0 * LANES,
                };
                // SAFETY: forwarded from this function's contract.
                unsafe {
                    // The common 3-wide kernel gets its own copy with the column loop unrolled,
                    // so its masks and offsets stay in registers.
                    match (nvec - v0 >= 2, g.k[2] == 3) {
                        (true, true) => kernel::<2, 3>(&job, bias, relu, out),
                        (true, false) => kernel::<2, 0>(&job, bias, relu, out),
                        (false, true) => kernel::<1, 3>(&job, bias, relu, out),
                        (false, false) => kernel::<1, 0>(&job, bias, relu, out),
                    }
                }
                v0 += 2;
            }
        }
    }
}

/// One register block: output channels `co0..co0 + CB` of row `(d, h)` from `w0`.
struct RowJob<'a> {
    g: &'a ConvGeom,
    x: &'a [f32],
    /// This channel block's weights, `[ci][kd][kh][kw][CB]`.
    wt: &'a [f32],
    co0: usize,
    d: usize,
    h: usize,
    w0: usize,
}

/// Lanes `l` of the vector starting at input column `start` with `0 <= start + l < iw` and output
/// column `w0 + l < ow`.
#[inline(always)]
fn lane_mask(start: isize, iw: usize, out_left: usize) -> u16 {
    let lo = (-start).clamp(0, LANES as isize) as u32;
    let hi = (iw as isize - start).clamp(0, LANES as isize) as u32;
    let hi = hi.min(out_left.min(LANES) as u32);
    if hi <= lo {
        return 0;
    }
    let upto = if hi == 16 { u16::MAX } else { (1u16 << hi) - 1 };
    upto & !((1u16 << lo) - 1)
}

/// # Safety
/// As [`rows_x86`]; `KW` is 0 or `g.k[2]`; `job.w0 + 16 * NV` may exceed `ow` (the tail is
/// masked).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel<const NV: usize, const KW: usize>(
    job: &RowJob<'_>,
    bias: Option<&[f32]>,
    relu: bool,
    out: SyncPtr,
) {
    use std::arch::x86_64::*;
    let g = job.g;
    let [id, ih, iw] = g.in_dims;
    let [kd, kh, _] = g.k;
    // KW > 0: the kernel width known at compile time (equal to g.k[2], checked by the caller).
    let kw = if KW > 0 { KW } else { g.k[2] };
    let [pd, ph, pw] = g.pad;
    let [_, oh, ow] = g.out_dims;
    let n_in = id * ih * iw;
    let n_out = g.n_out();
    let kvol = kd * kh * kw;

    // Load masks and column offsets per kernel column and vector.
    let mut masks = [[0u16; NV]; MAX_KW];
    let mut starts = [[0isize; NV]; MAX_KW];
    for c in 0..kw {
        for j in 0..NV {
            let wv = job.w0 + j * LANES;
            let start = wv as isize + c as isize - pw as isize;
            starts[c][j] = start;
            masks[c][j] = lane_mask(start, iw, ow.saturating_sub(wv));
        }
    }

    let mut acc = [[_mm512_setzero_ps(); NV]; CB];
    let xp = job.x.as_ptr();
    let wp = job.wt.as_ptr();
    for ci in 0..g.c_in {
        for a in 0..kd {
            let di = (job.d + a) as isize - pd as isize;
            if di < 0 || di >= id as isize {
                continue;
            }
            for b in 0..kh {
                let hi = (job.h + b) as isize - ph as isize;
                if hi < 0 || hi >= ih as isize {
                    continue;
                }
                let row = ci * n_in + (di as usize * ih + hi as usize) * iw;
                let wk = (ci * kvol + (a * kh + b) * kw) * CB;
                for c in 0..kw {
                    let mut xv = [_mm512_setzero_ps(); NV];
                    for j in 0..NV {
                        // SAFETY: masked-off lanes are not read; the others index
                        // `row + start + l` with `0 <= start + l < iw`, inside `x`.
                        xv[j] = unsafe {
                            _mm512_maskz_loadu_ps(
                                masks[c][j],
                                xp.wrapping_offset(row as isize + starts[c][j]),
                            )
                        };
                    }
                    // SAFETY: `wk + c*CB + CB <= wt.len()` by the weight layout.
                    let wc = unsafe { wp.add(wk + c * CB) };
                    for (i, acc_i) in acc.iter_mut().enumerate() {
                        let wv = _mm512_set1_ps(unsafe { *wc.add(i) });
                        for j in 0..NV {
                            acc_i[j] = _mm512_fmadd_ps(wv, xv[j], acc_i[j]);
                        }
                    }
                }
            }
        }
    }

    let pos = (job.d * oh + job.h) * ow;
    for (i, acc_i) in acc.iter().enumerate() {
        let co = job.co0 + i;
        let bv = _mm512_set1_ps(bias.map_or(0.0, |b| b[co]));
        for (j, a) in acc_i.iter().enumerate() {
            let wv = job.w0 + j * LANES;
            if wv >= ow {
                break;
            }
            let left = (ow - wv).min(LANES) as u32;
            let m = if left == 16 {
                u16::MAX
            } else {
                (1u16 << left) - 1
            };
            let mut v = _mm512_add_ps(*a, bv);
            if relu {
                v = _mm512_max_ps(v, _mm512_setzero_ps());
            }
            // SAFETY: lanes `wv..wv + left` of row `pos` in channel `co` are inside `out` and
            // belong to this work item.
            unsafe {
                _mm512_mask_storeu_ps(out.0.add(co * n_out + pos + wv), m, v);
            }
        }
    }
}

/// Whether [`backward_weight_item`] computes the weight gradient of this convolution: stride 1,
/// a 3x3x3 kernel and output channels in multiples of 16.
pub(crate) fn weight_grad_applies(g: &ConvGeom) -> bool {
    g.stride == [1; 3]
        && g.k == [3; 3]
        && g.c_out.is_multiple_of(LANES)
        && g.out_dims.iter().all(|&o| o > 0)
        && isa() == Isa::Avx512
}

/// Number of fixed output-plane partitions of the weight gradient (the sum over them runs in a
/// fixed order, so the result does not depend on the thread count).
const DW_PARTS: usize = 8;
/// Output positions per band of the weight gradient: a band's `dY` for 32 output channels
/// (32 KB) stays in L1 while every input channel and kernel plane passes over it.
const DW_BAND_POSITIONS: usize = 256;

/// Weight gradient of one batch item, added into `dw` (`c_out x c_in*27`): for every input
/// channel and kernel plane `a`, the nine `(b, c)` taps times 16 or 32 output channels are
/// accumulated in registers over a band of output rows. Each band's `dY` is transposed to
/// position-major once (so a position's output channels are one or two vector loads) and each
/// input row the band needs is copied, zero-padded, into a small scratch row (so no tap needs a
/// bounds check); nothing of the size of the volumes is allocated. The caller checks
/// [`weight_grad_applies`] first.
pub(crate) fn backward_weight_item(g: &ConvGeom, x: &[f32], dy: &[f32], dw: &mut [f32]) {
    assert!(
        weight_grad_applies(g),
        "direct conv3d weight gradient: unsupported geometry"
    );
    assert_eq!(x.len(), g.c_in * g.n_in(), "direct conv3d: input size");
    assert_eq!(dy.len(), g.c_out * g.n_out(), "direct conv3d: dY size");
    assert_eq!(dw.len(), g.c_out * g.k_len(), "direct conv3d: dW size");
    let (c_in, c_out) = (g.c_in, g.c_out);
    let od = g.out_dims[0];
    let parts = DW_PARTS.min(od);
    let per = od.div_ceil(parts);
    // partial[ci][tap][co]
    let partials: Vec<Vec<f32>> = (0..parts)
        .into_par_iter()
        .map(|p| {
            let mut acc = vec![0f32; c_in * 27 * c_out];
            let (d0, d1) = (p * per, ((p + 1) * per).min(od));
            if d0 < d1 {
                weight_grad_planes(g, x, dy, d0, d1, &mut acc);
            }
            acc
        })
        .collect();
    // Sum the partitions in their own layout (contiguous, in partition order), then transpose
    // once into dW.
    let mut parts = partials.into_iter();
    let mut sum = parts.next().expect("at least one partition (od > 0)");
    for part in parts {
        for (s, v) in sum.iter_mut().zip(&part) {
            *s += *v;
        }
    }
    let k_len = g.k_len();
    for (ck, src) in sum.chunks_exact(c_out).enumerate() {
        for (co, v) in src.iter().enumerate() {
            dw[co * k_len + ck] += *v;
        }
    }
}

/// Output planes `d0..d1` of the weight gradient, added into `acc` (`[ci][27][c_out]`).
fn weight_grad_planes(g: &ConvGeom, x: &[f32], dy: &[f32], d0: usize, d1: usize, acc: &mut [f32]) {
    let (c_in, c_out, n_out) = (g.c_in, g.c_out, g.n_out());
    let [_, oh, ow] = g.out_dims;
    let [id, ih, iw] = g.in_dims;
    let [pd, ph, pw] = g.pad;
    let band_rows = (DW_BAND_POSITIONS / ow).clamp(1, oh);
    // Scratch: the band's dY for one block of output channels (position-major) and the input
    // rows of one (channel, plane) with their W padding: row r is input row h0 + r - ph.
    let xrow = ow + 2;
    let mut ybuf = vec![0f32; band_rows * ow * 2 * LANES];
    let mut xbuf = vec![0f32; (band_rows + 2) * xrow];
    // Columns of a scratch row that hold input values (the rest stay zero).
    let (j0, j1) = (pw.min(xrow), (iw + pw).min(xrow));
    for d in d0..d1 {
        let mut h0 = 0;
        while h0 < oh {
            let h1 = (h0 + band_rows).min(oh);
            let (p0, np) = ((d * oh + h0) * ow, (h1 - h0) * ow);
            let mut cob = 0;
            while cob < c_out {
                let cv = if c_out - cob >= 2 * LANES { 2 } else { 1 };
                let nc = cv * LANES;
                for c in 0..nc {
                    let src = &dy[(cob + c) * n_out + p0..][..np];
                    for (j, v) in src.iter().enumerate() {
                        ybuf[j * nc + c] = *v;
                    }
                }
                for ci in 0..c_in {
                    for a in 0..3 {
                        // Input plane of kernel plane a (padded index d + a).
                        let plane = (d + a).checked_sub(pd).filter(|&di| di < id);
                        for r in 0..h1 - h0 + 2 {
                            let dst = &mut xbuf[r * xrow..][..xrow];
                            let row = (h0 + r).checked_sub(ph).filter(|&hi| hi < ih);
                            match (plane, row) {
                                (Some(di), Some(hi)) if j0 < j1 => {
                                    let src = &x[((ci * id + di) * ih + hi) * iw..][..iw];
                                    dst[..j0].fill(0.0);
                                    dst[j0..j1].copy_from_slice(&src[..j1 - j0]);
                                    dst[j1..].fill(0.0);
                                }
                                _ => dst.fill(0.0),
                            }
                        }
                        let out = &mut acc[(ci * 27 + a * 9) * c_out..][..9 * c_out];
                        // SAFETY: `weight_grad_applies` includes AVX-512F; `ybuf` holds
                        // `np * nc` values, `xbuf` `(h1 - h0 + 2) * (ow + 2)`, and `out` nine
                        // taps of `c_out` with `cob + nc <= c_out`.
                        unsafe {
                            if cv == 2 {
                                weight_grad_band::<2>(&ybuf, &xbuf, h1 - h0, ow, c_out, cob, out);
                            } else {
                                weight_grad_band::<1>(&ybuf, &xbuf, h1 - h0, ow, c_out, cob, out);
                            }
                        }
                    }
                }
                cob += nc;
            }
            h0 = h1;
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn weight_grad_band<const CV: usize>(
    _ybuf: &[f32],
    _xbuf: &[f32],
    _rows: usize,
    _ow: usize,
    _c_out: usize,
    _cob: usize,
    _out: &mut [f32],
) {
    unreachable!("the direct conv3d kernel needs x86_64 (weight_grad_applies() is false elsewhere)")
}

/// One band and one (input channel, kernel plane): the nine taps `(b, c)` for output channels
/// `cob..cob + 16 * CV`, added into `out` (`[9][c_out]`).
///
/// `ybuf` holds `rows * ow` positions of `16 * CV` channels, `xbuf` `rows + 2` padded rows of
/// `ow + 2`, `out` `9 * c_out` values, and `cob + 16 * CV <= c_out` (asserted).
///
/// # Safety
/// AVX-512F must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn weight_grad_band<const CV: usize>(
    ybuf: &[f32],
    xbuf: &[f32],
    rows: usize,
    ow: usize,
    c_out: usize,
    cob: usize,
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    let nc = CV * LANES;
    assert!(ybuf.len() >= rows * ow * nc && xbuf.len() >= (rows + 2) * (ow + 2));
    assert!(out.len() >= 9 * c_out && cob + nc <= c_out);
    let xrow = ow + 2;
    let mut s = [[_mm512_setzero_ps(); CV]; 9];
    for r in 0..rows {
        // Scratch rows r + b hold the inputs of taps (b, *) for output row r.
        let xr = [0, 1, 2].map(|b| xbuf[(r + b) * xrow..][..xrow].as_ptr());
        let yr = ybuf[r * ow * nc..][..ow * nc].as_ptr();
        // Two positions per step: their taps share two of the three inputs of each row, so a
        // step broadcasts 12 inputs for 36 multiply-adds instead of 18.
        let mut w = 0;
        while w + 2 <= ow {
            let mut y = [[_mm512_setzero_ps(); CV]; 2];
            for (p, yp) in y.iter_mut().enumerate() {
                for (v, yv) in yp.iter_mut().enumerate() {
                    // SAFETY: position w + p < ow of this row, channel v * 16 + 16 <= nc.
                    *yv = unsafe { _mm512_loadu_ps(yr.add((w + p) * nc + v * LANES)) };
                }
            }
            for (b, xrb) in xr.iter().enumerate() {
                for j in 0..4 {
                    // SAFETY: w + j <= w + 3 < ow + 2 = scratch row length.
                    let xv = _mm512_set1_ps(unsafe { *xrb.add(w + j) });
                    // Input w + j is tap c = j of position w and tap j - 1 of position w + 1.
                    if j < 3 {
                        for v in 0..CV {
                            s[b * 3 + j][v] = _mm512_fmadd_ps(xv, y[0][v], s[b * 3 + j][v]);
                        }
                    }
                    if j > 0 {
                        for v in 0..CV {
                            let t = b * 3 + j - 1;
                            s[t][v] = _mm512_fmadd_ps(xv, y[1][v], s[t][v]);
                        }
                    }
                }
            }
            w += 2;
        }
        if w < ow {
            let mut y = [_mm512_setzero_ps(); CV];
            for (v, yv) in y.iter_mut().enumerate() {
                // SAFETY: position w < ow of this row, channel v * 16 + 16 <= nc.
                *yv = unsafe { _mm512_loadu_ps(yr.add(w * nc + v * LANES)) };
            }
            for (b, xrb) in xr.iter().enumerate() {
                for c in 0..3 {
                    // SAFETY: w + c < ow + 2 = scratch row length.
                    let xv = _mm512_set1_ps(unsafe { *xrb.add(w + c) });
                    for v in 0..CV {
                        s[b * 3 + c][v] = _mm512_fmadd_ps(xv, y[v], s[b * 3 + c][v]);
                    }
                }
            }
        }
    }
    for (t, sv) in s.iter().enumerate() {
        for (v, vec) in sv.iter().enumerate() {
            let dst = &mut out[t * c_out + cob + v * LANES..][..LANES];
            // SAFETY: 16 values of `dst` (bounds-checked slice above).
            unsafe {
                let cur = _mm512_loadu_ps(dst.as_ptr());
                _mm512_storeu_ps(dst.as_mut_ptr(), _mm512_add_ps(cur, *vec));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv3d::{Conv3dConfig, forward_item_gemm};

    fn fill(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2_654_435_761).max(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s as f32 / u32::MAX as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// The direct kernel equals the vol2col + GEMM path (itself tested against a naive
    /// convolution and finite differences) on odd widths, borders, kernels and channel counts.
    type Forward = fn(&ConvGeom, &[f32], &[f32], Option<&[f32]>, bool, &mut [f32]);

    /// The direct kernels of this CPU (the AVX2 one is checked on AVX-512 CPUs too).
    fn direct_kernels() -> Vec<(&'static str, Forward)> {
        let mut k: Vec<(&'static str, Forward)> = Vec::new();
        if cpu_has_avx512() {
            k.push(("avx512", forward_avx512));
        }
        if cpu_has_avx2_fma() {
            k.push(("avx2", crate::conv3d_avx2::forward_item));
        }
        k
    }

    #[test]
    fn direct_equals_gemm_path() {
        let kernels = direct_kernels();
        if kernels.is_empty() {
            eprintln!("skipped: neither AVX-512F nor AVX2 + FMA on this CPU");
            return;
        }
        /// (c_in, c_out, dims, kernel, padding)
        type Case = (usize, usize, [usize; 3], [usize; 3], [usize; 3]);
        let cases: &[Case] = &[
            (3, 8, [5, 6, 7], [3, 3, 3], [1, 1, 1]),
            (16, 16, [8, 8, 16], [3, 3, 3], [1, 1, 1]),
            (32, 32, [6, 5, 32], [3, 3, 3], [1, 1, 1]),
            (8, 24, [4, 4, 48], [3, 3, 3], [0, 0, 0]),
            (5, 8, [3, 4, 64], [3, 3, 3], [1, 1, 1]),
            (4, 16, [4, 3, 70], [1, 3, 3], [0, 1, 1]),
            (6, 8, [7, 7, 9], [5, 5, 5], [2, 2, 2]),
            (2, 8, [5, 5, 20], [3, 2, 4], [1, 0, 3]),
            (7, 8, [2, 2, 1], [3, 3, 3], [1, 1, 1]),
        ];
        for (n, &(c_in, c_out, dims, k, pad)) in cases.iter().enumerate() {
            let cfg = Conv3dConfig {
                stride: [1; 3],
                padding: pad,
            };
            let g = ConvGeom::new(c_in, dims, c_out, k, cfg).unwrap();
            assert!(geometry_fits(&g), "case {n} should take the direct kernel");
            let x = fill(c_in * g.n_in(), 1 + n as u32);
            let w = fill(c_out * g.k_len(), 100 + n as u32);
            let b = fill(c_out, 200 + n as u32);
            for (bias, relu) in [(None, false), (Some(b.as_slice()), true)] {
                let mut gemm = vec![f32::NAN; c_out * g.n_out()];
                forward_item_gemm(&g, &x, &w, bias, relu, &mut gemm);
                for &(name, forward) in &kernels {
                    let mut direct = vec![f32::NAN; c_out * g.n_out()];
                    forward(&g, &x, &w, bias, relu, &mut direct);
                    for (i, (d, r)) in direct.iter().zip(&gemm).enumerate() {
                        assert!(
                            (d - r).abs() <= 1e-4 * (1.0 + r.abs()),
                            "{name} case {n} (bias {}, relu {relu}) output {i}: direct {d}, gemm {r}",
                            bias.is_some()
                        );
                    }
                }
            }
        }
    }

    /// The direct weight gradient equals the GEMM path's.
    #[test]
    fn direct_weight_gradient_equals_gemm_path() {
        if !cpu_has_avx512() {
            eprintln!("skipped: no AVX-512F on this CPU, the direct kernel is never used here");
            return;
        }
        type Case = (usize, usize, [usize; 3], [usize; 3]);
        let cases: &[Case] = &[
            (3, 16, [5, 6, 7], [1, 1, 1]),
            (8, 32, [6, 5, 33], [1, 1, 1]),
            (5, 48, [4, 4, 9], [0, 0, 0]),
            (4, 64, [9, 3, 4], [1, 0, 1]),
            // bands of 3 rows over 8 (the last one shorter), one row per band, W beyond a band
            (3, 32, [3, 8, 70], [1, 1, 1]),
            (2, 16, [2, 3, 260], [1, 0, 1]),
        ];
        for (n, &(c_in, c_out, dims, pad)) in cases.iter().enumerate() {
            let cfg = Conv3dConfig {
                stride: [1; 3],
                padding: pad,
            };
            let g = ConvGeom::new(c_in, dims, c_out, [3; 3], cfg).unwrap();
            assert!(
                weight_grad_applies(&g),
                "case {n} should take the direct kernel"
            );
            let x = fill(c_in * g.n_in(), 300 + n as u32);
            let dy = fill(c_out * g.n_out(), 400 + n as u32);
            // Both add into dW: start from the same non-zero values.
            let start = fill(c_out * g.k_len(), 500 + n as u32);
            let mut direct = start.clone();
            let mut gemm = start.clone();
            backward_weight_item(&g, &x, &dy, &mut direct);
            crate::conv3d::backward_weight_item_gemm(&g, &x, &dy, &mut gemm);
            for (i, (d, r)) in direct.iter().zip(&gemm).enumerate() {
                assert!(
                    (d - r).abs() <= 1e-3 * (1.0 + r.abs()),
                    "case {n} dW {i}: direct {d}, gemm {r}"
                );
            }
        }
    }

    #[test]
    fn geometries_it_does_not_take() {
        let g = |c_out, k, stride| {
            ConvGeom::new(
                4,
                [8, 8, 8],
                c_out,
                k,
                Conv3dConfig {
                    stride,
                    padding: [1; 3],
                },
            )
            .unwrap()
        };
        assert!(
            !applies(&g(12, [3; 3], [1; 3])),
            "c_out not a multiple of 8"
        );
        assert!(!applies(&g(16, [3; 3], [2; 3])), "strided");
        assert!(!applies(&g(16, [1; 3], [1; 3])), "pointwise stays a GEMM");
        assert!(
            !weight_grad_applies(&g(8, [3; 3], [1; 3])),
            "dW: c_out not a multiple of 16"
        );
        assert!(!weight_grad_applies(&g(16, [3; 3], [2; 3])), "dW: strided");
        assert!(
            !weight_grad_applies(&g(16, [1, 3, 3], [1; 3])),
            "dW: not 3x3x3"
        );
    }

    #[test]
    fn lane_masks_cover_exactly_the_valid_columns() {
        // Row of 20 inputs, 20 outputs (padding 1, kernel 3): first vector, offset c = 0 reads
        // column -1 in lane 0 (masked).
        assert_eq!(lane_mask(-1, 20, 20), 0xFFFE);
        assert_eq!(lane_mask(0, 20, 20), 0xFFFF);
        // Second vector starts at 16: 4 outputs left, input columns 16..20 valid.
        assert_eq!(lane_mask(16, 20, 4), 0x000F);
        // Offset c = 2 of the second vector reads 17..21: column 20 is padding.
        assert_eq!(lane_mask(17, 20, 4), 0x0007);
        assert_eq!(lane_mask(25, 20, 4), 0);
        assert_eq!(lane_mask(-20, 20, 16), 0);
    }
}
