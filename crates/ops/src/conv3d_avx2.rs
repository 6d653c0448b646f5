//! Direct stride-1 3D convolution on AVX2 + FMA, for x86-64 CPUs without AVX-512.
//!
//! The same scheme as the AVX-512 kernel in `conv3d_direct.rs` (accumulators held in registers
//! over all input channels and kernel offsets, `D`/`H` padding skipped), shaped for 16 ymm
//! registers: [`CB`] = 4 output channels x 2 eight-wide vectors of `w` positions (8
//! accumulators). AVX2 has no cheap masked loads, so the input
//! is first copied once with its `W` padding made explicit (`x_pad`: every row `iw + 2 * pw`
//! wide, zeros at both ends); every load is then a plain unaligned load, and only the stores of
//! a row's last vector are masked.

use rayon::prelude::*;

use super::SyncPtr;
use super::conv3d::ConvGeom;
use super::conv3d_direct::{block_weights, for_each_row_band};

/// Output channels per register block: blocks of [`CB_WIDE`], the rest in blocks of [`CB`].
const CB_WIDE: usize = 6;
const CB: usize = 4;
/// f32 lanes of one ymm register.
const LANES: usize = 8;

/// Forward of one batch item (`out`: `c_out x n_out`, overwritten). The caller checks the
/// geometry (stride 1, `c_out` a multiple of 8, `k_w <= 8`), the sizes, and AVX2 + FMA support.
pub(super) fn forward_item(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    relu: bool,
    out: &mut [f32],
) {
    assert!(
        g.stride == [1; 3] && g.c_out.is_multiple_of(CB),
        "AVX2 conv3d called for an unsupported geometry"
    );
    let wt = block_weights(g, w, channel_blocks(g.c_out));
    let x_pad = pad_w(g, x);
    let out_ptr = SyncPtr(out.as_mut_ptr());
    for_each_row_band(g, |d, h0, h1| {
        // SAFETY: the caller checked AVX2 + FMA; `x_pad` and `wt` have the layouts built above;
        // rows (d, h0..h1) of every channel belong to this call alone.
        unsafe { rows(g, &x_pad, &wt, bias, relu, out_ptr, d, h0, h1) };
    });
}

/// Width of a padded input row.
fn padded_width(g: &ConvGeom) -> usize {
    g.in_dims[2] + 2 * g.pad[2]
}

/// The input with explicit zero columns at both ends of every row (`[ci][d][h][iw + 2 pw]`),
/// plus one vector of slack at the end: the last vector of a row may read past the row's valid
/// columns (those lanes are never stored) and, on the last row, past the rows.
fn pad_w(g: &ConvGeom, x: &[f32]) -> Vec<f32> {
    let iw = g.in_dims[2];
    let pw = g.pad[2];
    let wp = padded_width(g);
    let n_rows = g.c_in * g.in_dims[0] * g.in_dims[1];
    let mut x_pad = super::output_buffer(n_rows * wp + LANES);
    if iw == 0 {
        return x_pad; // all padding
    }
    x_pad[..n_rows * wp]
        .par_chunks_mut(wp * 64)
        .zip(x.par_chunks(iw * 64))
        .for_each(|(dst, src)| {
            for (d, s) in dst.chunks_exact_mut(wp).zip(src.chunks_exact(iw)) {
                d[pw..pw + iw].copy_from_slice(s);
            }
        });
    x_pad
}

/// `(first channel, width)` of the register blocks: 6 wide (12 accumulators) where what is left
/// allows, 4 wide for the rest (`c_out` is a multiple of 4: 32 = 6 * 4 + 4 * 2, 64 = 6 * 10 + 4).
fn channel_blocks(c_out: usize) -> Vec<(usize, usize)> {
    let mut blocks = Vec::new();
    let mut co0 = 0;
    while co0 < c_out {
        let left = c_out - co0;
        let width = if left.is_multiple_of(CB_WIDE) || left >= CB_WIDE + CB {
            CB_WIDE
        } else {
            CB
        };
        blocks.push((co0, width));
        co0 += width;
    }
    blocks
}

/// One register block: output channels `co0..co0 + width` of row `(d, h)` from column `w0`.
struct RowJob<'a> {
    g: &'a ConvGeom,
    /// The padded input of [`pad_w`].
    x_pad: &'a [f32],
    /// This channel block's weights, `[ci][kd][kh][kw][width]`.
    wt: &'a [f32],
    co0: usize,
    d: usize,
    h: usize,
    w0: usize,
}

#[cfg(not(target_arch = "x86_64"))]
#[allow(clippy::too_many_arguments)]
unsafe fn rows(
    _g: &ConvGeom,
    _x_pad: &[f32],
    _wt: &[f32],
    _bias: Option<&[f32]>,
    _relu: bool,
    _out: SyncPtr,
    _d: usize,
    _h0: usize,
    _h1: usize,
) {
    unreachable!("the AVX2 conv3d kernel needs x86_64 (it is never selected elsewhere)")
}

/// All output channels of output rows `(d, h0..h1)`.
///
/// # Safety
/// AVX2 and FMA must be available; `x_pad` and `wt` must have the layouts of [`pad_w`] and
/// `block_weights` over [`channel_blocks`] for `g`; `out` must hold `c_out x n_out` values, and no other thread may
/// write those rows.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows(
    g: &ConvGeom,
    x_pad: &[f32],
    wt: &[f32],
    bias: Option<&[f32]>,
    relu: bool,
    out: SyncPtr,
    d: usize,
    h0: usize,
    h1: usize,
) {
    let nvec = g.out_dims[2].div_ceil(LANES);
    let k_len = g.k_len();
    let blocks = channel_blocks(g.c_out);
    // Rows outer, channel blocks inner: all blocks of a row read the same input rows while they
    // are in L2 (with the blocks outer, every block streamed the item's whole input band again,
    // which at 64 channels does not fit in L2; 64->64 @ 64^3 took 503 ms instead of 434 ms).
    for h in h0..h1 {
        for &(co0, width) in &blocks {
            let wb = &wt[co0 * k_len..(co0 + width) * k_len];
            let mut v0 = 0;
            while v0 < nvec {
                let job = RowJob {
                    g,
                    x_pad,
                    wt: wb,
                    co0,
                    d,
                    h,
                    w0: v0 * LANES,
                };
                // Two vectors per pass (12 or 8 accumulators). Three would leave too few of the
                // 16 ymm registers for the loaded inputs and broadcasts (the accumulators spilled
                // and 32->32 @ 32^3 took 22 ms instead of 16).
                let nv = (nvec - v0).min(2);
                // SAFETY: forwarded from this function's contract. The common 3-wide kernel gets
                // its own copy with the column loop unrolled.
                unsafe {
                    match (width == CB_WIDE, nv, g.k[2] == 3) {
                        (true, 2, true) => kernel::<CB_WIDE, 2, 3>(&job, bias, relu, out),
                        (true, 2, false) => kernel::<CB_WIDE, 2, 0>(&job, bias, relu, out),
                        (true, _, true) => kernel::<CB_WIDE, 1, 3>(&job, bias, relu, out),
                        (true, _, false) => kernel::<CB_WIDE, 1, 0>(&job, bias, relu, out),
                        (false, 2, true) => kernel::<CB, 2, 3>(&job, bias, relu, out),
                        (false, 2, false) => kernel::<CB, 2, 0>(&job, bias, relu, out),
                        (false, _, true) => kernel::<CB, 1, 3>(&job, bias, relu, out),
                        (false, _, false) => kernel::<CB, 1, 0>(&job, bias, relu, out),
                    }
                }
                v0 += nv;
            }
        }
    }
}

/// # Safety
/// As [`rows`]; `KW` is 0 or `g.k[2]`; `job.w0 + 8 * NV` may exceed `ow` (the tail is not
/// stored).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn kernel<const C: usize, const NV: usize, const KW: usize>(
    job: &RowJob<'_>,
    bias: Option<&[f32]>,
    relu: bool,
    out: SyncPtr,
) {
    use std::arch::x86_64::*;
    let g = job.g;
    let [id, ih, _] = g.in_dims;
    let [kd, kh, _] = g.k;
    let kw = if KW > 0 { KW } else { g.k[2] };
    let [pd, ph, _] = g.pad;
    let [_, oh, ow] = g.out_dims;
    let wp = padded_width(g);
    let n_out = g.n_out();
    let kvol = kd * kh * kw;

    let mut acc = [[_mm256_setzero_ps(); NV]; C];
    let xp = job.x_pad.as_ptr();
    let wtp = job.wt.as_ptr();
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
                // Output column o with kernel column c reads padded column o + c.
                let row = ((ci * id + di as usize) * ih + hi as usize) * wp + job.w0;
                let wk = (ci * kvol + (a * kh + b) * kw) * C;
                for c in 0..kw {
                    let mut xv = [_mm256_setzero_ps(); NV];
                    for (j, v) in xv.iter_mut().enumerate() {
                        // SAFETY: column w0 + 8j + c + 7 <= (nvec - 1) * 8 + 7 + kw - 1
                        // < wp + 8, and `x_pad` has 8 values of slack after its last row.
                        *v = unsafe { _mm256_loadu_ps(xp.add(row + c + j * LANES)) };
                    }
                    // SAFETY: `wk + c*C + C <= wt.len()` by the weight layout.
                    let wc = unsafe { wtp.add(wk + c * C) };
                    for (i, acc_i) in acc.iter_mut().enumerate() {
                        let wv = _mm256_set1_ps(unsafe { *wc.add(i) });
                        for j in 0..NV {
                            acc_i[j] = _mm256_fmadd_ps(wv, xv[j], acc_i[j]);
                        }
                    }
                }
            }
        }
    }

    let pos = (job.d * oh + job.h) * ow;
    let lane_ids = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    for (i, acc_i) in acc.iter().enumerate() {
        let co = job.co0 + i;
        let bv = _mm256_set1_ps(bias.map_or(0.0, |b| b[co]));
        for (j, a) in acc_i.iter().enumerate() {
            let wv = job.w0 + j * LANES;
            if wv >= ow {
                break;
            }
            let left = (ow - wv).min(LANES);
            let mut v = _mm256_add_ps(*a, bv);
            if relu {
                v = _mm256_max_ps(v, _mm256_setzero_ps());
            }
            // SAFETY: lanes `wv..wv + left` of row `pos` in channel `co` are inside `out` and
            // belong to this work item; the masked store writes no other lane.
            unsafe {
                let dst = out.0.add(co * n_out + pos + wv);
                if left == LANES {
                    _mm256_storeu_ps(dst, v);
                } else {
                    let m = _mm256_cmpgt_epi32(_mm256_set1_epi32(left as i32), lane_ids);
                    _mm256_maskstore_ps(dst, m, v);
                }
            }
        }
    }
}
