//! 3D convolution (`torch.nn.functional.conv3d`, groups = 1, dilation = 1) with backward.
//!
//! Forward: vol2col of a tile of output rows (a row = one `(d, h)` line of `W_out` outputs) into
//! a `(C_in*kD*kH*kW) x tile` buffer that stays in L2, then one GEMM `W (C_out x K) * col`.
//! Tiles run in parallel on rayon (one single-threaded GEMM each). A 1x1x1 stride-1 convolution
//! is a plain GEMM on the input. Backward: `dX` = col2im of `W^T * dY` (tiles grouped in depth
//! chunks; chunks that cannot overlap in the input run concurrently), `dW` = `dY * col^T`
//! accumulated in a fixed number of partitions (deterministic for any thread count).

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::conv3d_direct;
use super::gemm_util::{MatRef, sgemm};
use super::{OpsError, SyncPtr, f32_slice, prepare};

/// Stride and zero padding per axis `(D, H, W)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv3dConfig {
    pub stride: [usize; 3],
    pub padding: [usize; 3],
}

impl Default for Conv3dConfig {
    fn default() -> Self {
        Conv3dConfig {
            stride: [1; 3],
            padding: [0; 3],
        }
    }
}

impl Conv3dConfig {
    /// The same stride and padding on all three axes (PyTorch's integer arguments).
    pub fn new(stride: usize, padding: usize) -> Self {
        Conv3dConfig {
            stride: [stride; 3],
            padding: [padding; 3],
        }
    }
}

/// Geometry of one convolution for a single batch item.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConvGeom {
    pub c_in: usize,
    pub c_out: usize,
    pub in_dims: [usize; 3],
    pub k: [usize; 3],
    pub stride: [usize; 3],
    pub pad: [usize; 3],
    pub out_dims: [usize; 3],
}

/// Target size of one vol2col tile, in f32 values (2 MiB, the L2 of one core: about 300
/// columns for a 64-channel 3x3x3 input, where the GEMM kernels measured fastest).
const COL_TILE_FLOATS: usize = 1 << 19;
/// Largest GEMM depth (input channels x kernel volume) of one forward GEMM: 64 channels x 27.
const FWD_CHUNK_K: usize = 1728;
/// Columns per parallel work item of the pointwise GEMM path.
const POINTWISE_COLS: usize = 4096;
/// Fixed number of partial `dW` accumulators (independent of the thread count so the result
/// does not depend on it).
const DW_PARTITIONS: usize = 8;

impl ConvGeom {
    pub fn new(
        c_in: usize,
        in_dims: [usize; 3],
        c_out: usize,
        k: [usize; 3],
        cfg: Conv3dConfig,
    ) -> std::result::Result<Self, OpsError> {
        let mut out_dims = [0; 3];
        for a in 0..3 {
            if cfg.stride[a] == 0 || k[a] == 0 {
                return Err(OpsError::Config {
                    op: "conv3d",
                    what: format!("zero stride or kernel size on axis {a}"),
                });
            }
            let span = in_dims[a] + 2 * cfg.padding[a];
            if span < k[a] {
                return Err(OpsError::Config {
                    op: "conv3d",
                    what: format!(
                        "kernel {} larger than padded input {} on axis {a}",
                        k[a], span
                    ),
                });
            }
            out_dims[a] = (span - k[a]) / cfg.stride[a] + 1;
        }
        Ok(ConvGeom {
            c_in,
            c_out,
            in_dims,
            k,
            stride: cfg.stride,
            pad: cfg.padding,
            out_dims,
        })
    }

    pub fn k_len(&self) -> usize {
        self.c_in * self.k[0] * self.k[1] * self.k[2]
    }
    pub fn n_in(&self) -> usize {
        self.in_dims.iter().product()
    }
    pub fn n_out(&self) -> usize {
        self.out_dims.iter().product()
    }
    pub fn out_rows(&self) -> usize {
        self.out_dims[0] * self.out_dims[1]
    }
    fn is_pointwise(&self) -> bool {
        self.k == [1; 3] && self.stride == [1; 3] && self.pad == [0; 3]
    }
    /// Output rows per vol2col tile.
    pub fn tile_rows(&self) -> usize {
        let cols = (COL_TILE_FLOATS / self.k_len()).clamp(64, 4096);
        (cols / self.out_dims[2]).max(1)
    }
    /// Output positions `o` on an axis whose input index `o*s + kk - p` is inside `[0, n)`.
    fn valid_range(&self, axis: usize, kk: usize) -> (usize, usize) {
        let (s, p, n, o) = (
            self.stride[axis] as isize,
            self.pad[axis] as isize,
            self.in_dims[axis] as isize,
            self.out_dims[axis] as isize,
        );
        let kk = kk as isize;
        // smallest o with o*s + kk - p >= 0
        let lo = if p > kk { (p - kk + s - 1) / s } else { 0 };
        // largest o with o*s + kk - p <= n - 1
        let hi_num = n - 1 + p - kk;
        let hi = if hi_num < 0 { 0 } else { hi_num / s + 1 };
        let hi = hi.min(o);
        let lo = lo.min(hi);
        (lo as usize, hi as usize)
    }
}

/// Input index for output index `o` and kernel offset `kk` on `axis`, if inside the input.
#[inline]
fn in_index(g: &ConvGeom, axis: usize, o: usize, kk: usize) -> Option<usize> {
    let i = (o * g.stride[axis] + kk) as isize - g.pad[axis] as isize;
    (i >= 0 && (i as usize) < g.in_dims[axis]).then_some(i as usize)
}

/// Fills `col` (`k_len x nt`, row-major) with the inputs seen by output rows `r0..r1`.
pub(crate) fn vol2col(g: &ConvGeom, x: &[f32], r0: usize, r1: usize, col: &mut [f32]) {
    vol2col_channels(g, x, r0, r1, 0..g.c_in, col);
}

/// [`vol2col`] restricted to the input channels `chans` (`col` has `chans.len() * k^3` rows).
fn vol2col_channels(
    g: &ConvGeom,
    x: &[f32],
    r0: usize,
    r1: usize,
    chans: std::ops::Range<usize>,
    col: &mut [f32],
) {
    let [_, ih, iw] = g.in_dims;
    let [kd, kh, kw] = g.k;
    let [_, oh, ow] = g.out_dims;
    let sw = g.stride[2];
    let nt = (r1 - r0) * ow;
    let n_in = g.n_in();
    let c_first = chans.start;
    for ci in chans {
        for a in 0..kd {
            for b in 0..kh {
                for c in 0..kw {
                    let row = (((ci - c_first) * kd + a) * kh + b) * kw + c;
                    let dst_row = &mut col[row * nt..(row + 1) * nt];
                    let (wlo, whi) = g.valid_range(2, c);
                    for (j, r) in (r0..r1).enumerate() {
                        let dst = &mut dst_row[j * ow..(j + 1) * ow];
                        let (Some(di), Some(hi)) =
                            (in_index(g, 0, r / oh, a), in_index(g, 1, r % oh, b))
                        else {
                            dst.fill(0.0);
                            continue;
                        };
                        dst[..wlo].fill(0.0);
                        dst[whi..].fill(0.0);
                        if wlo == whi {
                            continue;
                        }
                        // wi = wo*sw + c - pw; wlo guarantees it is >= 0.
                        let base = ci * n_in + (di * ih + hi) * iw + wlo * sw + c - g.pad[2];
                        if sw == 1 {
                            dst[wlo..whi].copy_from_slice(&x[base..base + (whi - wlo)]);
                        } else {
                            for (t, v) in dst[wlo..whi].iter_mut().enumerate() {
                                *v = x[base + t * sw];
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Adds `col` (`k_len x nt`) back into the input-shaped `dx` (the adjoint of [`vol2col`]).
///
/// # Safety
/// The input planes touched by output rows `r0..r1` must not be written by another thread.
unsafe fn col2vol_add(g: &ConvGeom, col: &[f32], r0: usize, r1: usize, dx: SyncPtr) {
    let [_, ih, iw] = g.in_dims;
    let [kd, kh, kw] = g.k;
    let [_, oh, ow] = g.out_dims;
    let sw = g.stride[2];
    let nt = (r1 - r0) * ow;
    let n_in = g.n_in();
    for ci in 0..g.c_in {
        for a in 0..kd {
            for b in 0..kh {
                for c in 0..kw {
                    let row = ((ci * kd + a) * kh + b) * kw + c;
                    let src_row = &col[row * nt..(row + 1) * nt];
                    let (wlo, whi) = g.valid_range(2, c);
                    if wlo == whi {
                        continue;
                    }
                    for (j, r) in (r0..r1).enumerate() {
                        let (Some(di), Some(hi)) =
                            (in_index(g, 0, r / oh, a), in_index(g, 1, r % oh, b))
                        else {
                            continue;
                        };
                        let src = &src_row[j * ow + wlo..j * ow + whi];
                        let base = ci * n_in + (di * ih + hi) * iw + wlo * sw + c - g.pad[2];
                        let span = (whi - wlo - 1) * sw + 1;
                        // SAFETY: in bounds by `valid_range`; exclusivity by the caller.
                        let dst = unsafe { dx.slice(base, span) };
                        if sw == 1 {
                            for (d, s) in dst.iter_mut().zip(src) {
                                *d += *s;
                            }
                        } else {
                            for (t, s) in src.iter().enumerate() {
                                dst[t * sw] += *s;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Forward for one batch item: `out` is `c_out x n_out`. Stride-1 convolutions on AVX-512 CPUs
/// take the direct kernel, the others vol2col + GEMM.
pub(crate) fn forward_item(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    relu: bool,
    out: &mut [f32],
) {
    if conv3d_direct::applies(g) {
        conv3d_direct::forward_item(g, x, w, bias, relu, out);
    } else {
        forward_item_gemm(g, x, w, bias, relu, out);
    }
}

/// [`forward_item`] by vol2col + GEMM (any stride).
pub(crate) fn forward_item_gemm(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    relu: bool,
    out: &mut [f32],
) {
    let (n_out, k_len) = (g.n_out(), g.k_len());
    let out_ptr = SyncPtr(out.as_mut_ptr());
    // The GEMMs write a compact `c_out x nt` tile (writing straight into the output, whose
    // channel rows are a whole volume apart, made the micro-kernels stall on every store);
    // the copy out adds the bias and applies the optional ReLU.
    let store = |tile: &[f32], c0: usize, nt: usize| {
        for co in 0..g.c_out {
            let bv = bias.map_or(0.0, |b| b[co]);
            let src = &tile[co * nt..(co + 1) * nt];
            // SAFETY: columns c0..c0+nt of each output channel belong to this work item.
            let dst = unsafe { out_ptr.slice(co * n_out + c0, nt) };
            if relu {
                for (d, v) in dst.iter_mut().zip(src) {
                    *d = (*v + bv).max(0.0);
                }
            } else {
                for (d, v) in dst.iter_mut().zip(src) {
                    *d = *v + bv;
                }
            }
        }
    };
    if g.is_pointwise() {
        let n_chunks = n_out.div_ceil(POINTWISE_COLS);
        (0..n_chunks)
            .into_par_iter()
            .for_each_init(Vec::new, |tile: &mut Vec<f32>, t| {
                let c0 = t * POINTWISE_COLS;
                let nt = POINTWISE_COLS.min(n_out - c0);
                tile.resize(g.c_out * nt, 0.0);
                sgemm(
                    g.c_out,
                    nt,
                    g.c_in,
                    &mut tile[..g.c_out * nt],
                    0,
                    nt,
                    false,
                    MatRef::new(w, 0, k_len, 1),
                    MatRef::new(x, c0, n_out, 1),
                    1,
                );
                store(&tile[..g.c_out * nt], c0, nt);
            });
        return;
    }
    let ow = g.out_dims[2];
    // Wide inputs are split into channel chunks of at most FWD_CHUNK_K GEMM rows, accumulated
    // into the tile, so the weight panel and the col tile stay near the L2 size.
    let kk = g.k[0] * g.k[1] * g.k[2];
    let chunk_ci = (FWD_CHUNK_K / kk).clamp(1, g.c_in);
    let chunk_k = chunk_ci * kk;
    let cols = (COL_TILE_FLOATS / chunk_k).clamp(64, 4096);
    let tile_rows = (cols / ow).max(1);
    let n_tiles = g.out_rows().div_ceil(tile_rows);
    (0..n_tiles).into_par_iter().for_each_init(
        || (Vec::new(), Vec::new()),
        |(col, tile): &mut (Vec<f32>, Vec<f32>), t| {
            let r0 = t * tile_rows;
            let r1 = (r0 + tile_rows).min(g.out_rows());
            let nt = (r1 - r0) * ow;
            tile.resize(g.c_out * nt, 0.0);
            let mut c0 = 0;
            while c0 < g.c_in {
                let c1 = (c0 + chunk_ci).min(g.c_in);
                let rows = (c1 - c0) * kk;
                col.resize(rows * nt, 0.0);
                vol2col_channels(g, x, r0, r1, c0..c1, &mut col[..rows * nt]);
                sgemm(
                    g.c_out,
                    nt,
                    rows,
                    &mut tile[..g.c_out * nt],
                    0,
                    nt,
                    c0 > 0,
                    MatRef::new(w, c0 * kk, k_len, 1),
                    MatRef::new(&col[..rows * nt], 0, nt, 1),
                    1,
                );
                c0 = c1;
            }
            store(&tile[..g.c_out * nt], r0 * ow, nt);
        },
    );
}

/// Input gradient for one batch item: `dx` (`c_in x n_in`) is overwritten.
pub(crate) fn backward_input_item(g: &ConvGeom, dy: &[f32], w: &[f32], dx: &mut [f32]) {
    let (n_out, k_len) = (g.n_out(), g.k_len());
    if g.is_pointwise() {
        let n = n_out;
        let dx_ptr = SyncPtr(dx.as_mut_ptr());
        let n_chunks = n.div_ceil(POINTWISE_COLS);
        (0..n_chunks)
            .into_par_iter()
            .for_each_init(Vec::new, |tile: &mut Vec<f32>, t| {
                let c0 = t * POINTWISE_COLS;
                let nt = POINTWISE_COLS.min(n - c0);
                tile.resize(g.c_in * nt, 0.0);
                sgemm(
                    g.c_in,
                    nt,
                    g.c_out,
                    &mut tile[..g.c_in * nt],
                    0,
                    nt,
                    false,
                    MatRef::new(w, 0, 1, k_len),
                    MatRef::new(dy, c0, n, 1),
                    1,
                );
                for ci in 0..g.c_in {
                    // SAFETY: chunk t owns columns c0..c0+nt of every row of `dx`.
                    let d = unsafe { dx_ptr.slice(ci * n + c0, nt) };
                    d.copy_from_slice(&tile[ci * nt..(ci + 1) * nt]);
                }
            });
        return;
    }
    if g.stride == [1; 3] && (0..3).all(|a| g.pad[a] < g.k[a]) {
        // Stride 1: dX is the forward convolution of dY with the flipped, transposed kernel and
        // padding k-1-p, which runs on the faster forward path.
        let [kd, kh, kw] = g.k;
        let mut wt = vec![0f32; w.len()];
        for co in 0..g.c_out {
            for ci in 0..g.c_in {
                for a in 0..kd {
                    for b in 0..kh {
                        for c in 0..kw {
                            let src = (((co * g.c_in + ci) * kd + a) * kh + b) * kw + c;
                            let dst = (((ci * g.c_out + co) * kd + (kd - 1 - a)) * kh
                                + (kh - 1 - b))
                                * kw
                                + (kw - 1 - c);
                            wt[dst] = w[src];
                        }
                    }
                }
            }
        }
        let cfg = Conv3dConfig {
            stride: [1; 3],
            padding: [
                g.k[0] - 1 - g.pad[0],
                g.k[1] - 1 - g.pad[1],
                g.k[2] - 1 - g.pad[2],
            ],
        };
        if let Ok(gt) = ConvGeom::new(g.c_out, g.out_dims, g.c_in, g.k, cfg)
            && gt.out_dims == g.in_dims
        {
            forward_item(&gt, dy, &wt, None, false, dx);
            return;
        }
    }
    dx.fill(0.0);
    let dx_ptr = SyncPtr(dx.as_mut_ptr());
    let [od, oh, ow] = g.out_dims;
    let tile_rows = g.tile_rows();
    // Output-depth chunks j and j+2 read disjoint input planes when a chunk spans at least
    // kD/sD output planes, so even chunks run together, then odd ones.
    let chunk_planes = g.k[0].div_ceil(g.stride[0]).max(2);
    let n_chunks = od.div_ceil(chunk_planes);
    for phase in 0..2 {
        let chunks: Vec<usize> = (phase..n_chunks).step_by(2).collect();
        chunks
            .into_par_iter()
            .for_each_init(Vec::new, |dcol: &mut Vec<f32>, ch| {
                let rows_end = ((ch + 1) * chunk_planes).min(od) * oh;
                let mut r0 = ch * chunk_planes * oh;
                while r0 < rows_end {
                    let r1 = (r0 + tile_rows).min(rows_end);
                    let nt = (r1 - r0) * ow;
                    dcol.resize(k_len * nt, 0.0);
                    let buf = &mut dcol[..k_len * nt];
                    sgemm(
                        k_len,
                        nt,
                        g.c_out,
                        buf,
                        0,
                        nt,
                        false,
                        MatRef::new(w, 0, 1, k_len),
                        MatRef::new(dy, r0 * ow, n_out, 1),
                        1,
                    );
                    // SAFETY: chunks of one phase touch disjoint input depth planes (above).
                    unsafe { col2vol_add(g, buf, r0, r1, dx_ptr) };
                    r0 = r1;
                }
            });
    }
}

/// Weight gradient for one batch item, added into `dw` (`c_out x k_len`).
pub(crate) fn backward_weight_item(g: &ConvGeom, x: &[f32], dy: &[f32], dw: &mut [f32]) {
    if conv3d_direct::weight_grad_applies(g) {
        conv3d_direct::backward_weight_item(g, x, dy, dw);
    } else {
        backward_weight_item_gemm(g, x, dy, dw);
    }
}

/// [`backward_weight_item`] by vol2col + GEMM (any geometry).
pub(crate) fn backward_weight_item_gemm(g: &ConvGeom, x: &[f32], dy: &[f32], dw: &mut [f32]) {
    let (n_out, k_len) = (g.n_out(), g.k_len());
    let pointwise = g.is_pointwise();
    let ow = g.out_dims[2];
    let tile_rows = g.tile_rows();
    // Work units: column chunks (pointwise) or output-row tiles.
    let (n_units, unit_cols) = if pointwise {
        (n_out.div_ceil(POINTWISE_COLS), POINTWISE_COLS)
    } else {
        (g.out_rows().div_ceil(tile_rows), tile_rows * ow)
    };
    let parts = DW_PARTITIONS.min(n_units);
    let per_part = n_units.div_ceil(parts);
    let partials: Vec<Vec<f32>> = (0..parts)
        .into_par_iter()
        .map(|p| {
            let mut acc = vec![0f32; g.c_out * k_len];
            let mut col = Vec::new();
            for u in p * per_part..((p + 1) * per_part).min(n_units) {
                let c0 = u * unit_cols;
                let nt = unit_cols.min(n_out - c0);
                let rhs = if pointwise {
                    // X^T chunk: element (j, i) = x[i*n + c0 + j]
                    MatRef::new(x, c0, 1, n_out)
                } else {
                    let r0 = u * tile_rows;
                    let r1 = (r0 + tile_rows).min(g.out_rows());
                    col.resize(k_len * nt, 0.0);
                    vol2col(g, x, r0, r1, &mut col[..k_len * nt]);
                    MatRef::new(&col[..k_len * nt], 0, 1, nt)
                };
                sgemm(
                    g.c_out,
                    k_len,
                    nt,
                    &mut acc,
                    0,
                    k_len,
                    true,
                    MatRef::new(dy, c0, n_out, 1),
                    rhs,
                    1,
                );
            }
            acc
        })
        .collect();
    for part in partials {
        for (d, p) in dw.iter_mut().zip(&part) {
            *d += *p;
        }
    }
}

/// Shapes of a conv3d call: `(batch, geometry)` from `x: B,C,D,H,W` and `w: O,C,kD,kH,kW`.
fn geometry(x: &[usize], w: &[usize], cfg: Conv3dConfig) -> Result<(usize, ConvGeom)> {
    if x.len() != 5 {
        return Err(OpsError::shape("conv3d", "input must be B,C,D,H,W", x).into());
    }
    if w.len() != 5 || w[1] != x[1] {
        return Err(OpsError::shape(
            "conv3d",
            format!("weight must be C_out,{},kD,kH,kW", x[1]),
            w,
        )
        .into());
    }
    let g = ConvGeom::new(x[1], [x[2], x[3], x[4]], w[0], [w[2], w[3], w[4]], cfg)?;
    Ok((x[0], g))
}

fn forward_cpu(
    cfg: Conv3dConfig,
    relu: bool,
    xs: &CpuStorage,
    xl: &Layout,
    ws: &CpuStorage,
    wl: &Layout,
    bias: Option<(&CpuStorage, &Layout)>,
) -> Result<(CpuStorage, Shape)> {
    let (batch, g) = geometry(xl.dims(), wl.dims(), cfg)?;
    let x = f32_slice("conv3d", xs, xl)?;
    let w = f32_slice("conv3d", ws, wl)?;
    let b = match bias {
        Some((bs, bl)) => {
            if bl.dims() != [g.c_out] {
                return Err(OpsError::shape("conv3d", "bias must be C_out", bl.dims()).into());
            }
            Some(f32_slice("conv3d", bs, bl)?)
        }
        None => None,
    };
    let (n_in, n_out) = (g.c_in * g.n_in(), g.c_out * g.n_out());
    let mut out = super::output_buffer(batch * n_out);
    for bi in 0..batch {
        forward_item(
            &g,
            &x[bi * n_in..(bi + 1) * n_in],
            w,
            b,
            relu,
            &mut out[bi * n_out..(bi + 1) * n_out],
        );
    }
    let [od, oh, ow] = g.out_dims;
    Ok((
        CpuStorage::F32(out),
        Shape::from((batch, g.c_out, od, oh, ow)),
    ))
}

/// `conv3d` without bias; `.1`: ReLU fused on the output.
struct Conv3dOp(Conv3dConfig, bool);
/// `conv3d` with bias; `.1`: ReLU fused on the output.
struct Conv3dBiasOp(Conv3dConfig, bool);

/// The gradient before a fused ReLU: `grad * (res > 0)`, as PyTorch's ReLU backward.
fn relu_grad(relu: bool, res: &Tensor, grad: &Tensor) -> Result<Tensor> {
    if relu {
        grad * res.gt(0f64)?.to_dtype(grad.dtype())?
    } else {
        Ok(grad.clone())
    }
}

/// `dX` from `(dY, W)`; `in_dims` is the full `B,C,D,H,W` shape of `X`.
struct Conv3dBackwardInput {
    cfg: Conv3dConfig,
    in_dims: [usize; 5],
}

/// `dW` from `(X, dY)`; `w_dims` is the full weight shape.
struct Conv3dBackwardWeight {
    cfg: Conv3dConfig,
    w_dims: [usize; 5],
}

fn grads(
    cfg: Conv3dConfig,
    x: &Tensor,
    w: &Tensor,
    grad: &Tensor,
) -> Result<(Option<Tensor>, Option<Tensor>)> {
    let grad = grad.contiguous()?;
    let in_dims: [usize; 5] = x.dims5()?.into();
    let w_dims: [usize; 5] = w.dims5()?.into();
    // The two gradients run side by side: each is a parallel loop whose last items leave a thread
    // idle, and on small volumes those tails were a visible part of the backward.
    let (dx, dw) = rayon::join(
        || grad.apply_op2_no_bwd(w, &Conv3dBackwardInput { cfg, in_dims }),
        || x.apply_op2_no_bwd(&grad, &Conv3dBackwardWeight { cfg, w_dims }),
    );
    Ok((Some(dx?), Some(dw?)))
}

impl CustomOp2 for Conv3dOp {
    fn name(&self) -> &'static str {
        "conv3d"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        forward_cpu(self.0, self.1, s1, l1, s2, l2, None)
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        grads(self.0, x, w, &relu_grad(self.1, res, grad)?)
    }
}

impl CustomOp3 for Conv3dBiasOp {
    fn name(&self) -> &'static str {
        "conv3d-bias"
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
        forward_cpu(self.0, self.1, s1, l1, s2, l2, Some((s3, l3)))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = relu_grad(self.1, res, grad)?;
        let (dx, dw) = grads(self.0, x, w, &grad)?;
        let db = channel_sums(&grad)?;
        Ok((dx, dw, Some(db)))
    }
}

impl CustomOp2 for Conv3dBackwardInput {
    fn name(&self) -> &'static str {
        "conv3d-backward-input"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (batch, g) = geometry(&self.in_dims, l2.dims(), self.cfg)?;
        let [od, oh, ow] = g.out_dims;
        if l1.dims() != [batch, g.c_out, od, oh, ow] {
            return Err(
                OpsError::shape("conv3d backward", "unexpected dY shape", l1.dims()).into(),
            );
        }
        let dy = f32_slice("conv3d", s1, l1)?;
        let w = f32_slice("conv3d", s2, l2)?;
        let (n_in, n_out) = (g.c_in * g.n_in(), g.c_out * g.n_out());
        let mut dx = super::output_buffer(batch * n_in);
        for bi in 0..batch {
            backward_input_item(
                &g,
                &dy[bi * n_out..(bi + 1) * n_out],
                w,
                &mut dx[bi * n_in..(bi + 1) * n_in],
            );
        }
        Ok((CpuStorage::F32(dx), Shape::from(self.in_dims.to_vec())))
    }
}

impl CustomOp2 for Conv3dBackwardWeight {
    fn name(&self) -> &'static str {
        "conv3d-backward-weight"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (batch, g) = geometry(l1.dims(), &self.w_dims, self.cfg)?;
        let [od, oh, ow] = g.out_dims;
        if l2.dims() != [batch, g.c_out, od, oh, ow] {
            return Err(
                OpsError::shape("conv3d backward", "unexpected dY shape", l2.dims()).into(),
            );
        }
        let x = f32_slice("conv3d", s1, l1)?;
        let dy = f32_slice("conv3d", s2, l2)?;
        let (n_in, n_out) = (g.c_in * g.n_in(), g.c_out * g.n_out());
        let mut dw = vec![0f32; g.c_out * g.k_len()];
        for bi in 0..batch {
            backward_weight_item(
                &g,
                &x[bi * n_in..(bi + 1) * n_in],
                &dy[bi * n_out..(bi + 1) * n_out],
                &mut dw,
            );
        }
        Ok((CpuStorage::F32(dw), Shape::from(self.w_dims.to_vec())))
    }
}

/// Sum over batch and space per channel of a `B,C,D,H,W` tensor (the bias gradient), summed
/// per contiguous channel volume (candle's `sum` over dims 0, 2, 3, 4 walks the volume with
/// strides and took longer than the whole weight gradient).
fn channel_sums(t: &Tensor) -> Result<Tensor> {
    let (b, c, d, h, w) = t.dims5()?;
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    let candle_core::Storage::Cpu(cpu) = &*storage else {
        return Err(OpsError::Unsupported {
            op: "conv3d",
            got: "a non-CPU tensor".to_string(),
        }
        .into());
    };
    let v = f32_slice("conv3d", cpu, layout)?;
    let n = d * h * w;
    let sums: Vec<f32> = (0..c)
        .into_par_iter()
        .map(|ch| {
            (0..b)
                .map(|bi| block_sum(&v[(bi * c + ch) * n..][..n]))
                .sum::<f64>() as f32
        })
        .collect();
    Tensor::from_vec(sums, c, t.device())
}

/// Sum of `v`: blocks of 1024 values are summed in 16 independent f32 lanes (which the compiler
/// vectorizes; one running sum would be one long dependency chain), the block sums in f64 (a
/// channel can hold millions of values).
fn block_sum(v: &[f32]) -> f64 {
    const LANES: usize = 16;
    v.chunks(1024)
        .map(|block| {
            let mut lanes = [0f32; LANES];
            let mut it = block.chunks_exact(LANES);
            for c in &mut it {
                for (l, x) in lanes.iter_mut().zip(c) {
                    *l += *x;
                }
            }
            let tail: f32 = it.remainder().iter().sum();
            lanes.iter().map(|&l| l as f64).sum::<f64>() + tail as f64
        })
        .sum()
}

/// The gradients `(dX, dW, dBias)` of [`conv3d`] for an output gradient `dy`, without building an
/// autograd graph (what the backward pass runs; public for benchmarks and custom training loops).
pub fn conv3d_backward(
    x: &Tensor,
    w: &Tensor,
    dy: &Tensor,
    cfg: Conv3dConfig,
) -> Result<(Tensor, Tensor, Tensor)> {
    let x = prepare("conv3d", x)?;
    let w = prepare("conv3d", w)?;
    let dy = prepare("conv3d", dy)?;
    let (dx, dw) = grads(cfg, &x, &w, &dy)?;
    let db = channel_sums(&dy)?;
    match (dx, dw) {
        (Some(dx), Some(dw)) => Ok((dx, dw, db)),
        _ => Err(OpsError::Config {
            op: "conv3d",
            what: "backward produced no gradient".to_string(),
        }
        .into()),
    }
}

/// `conv3d(x, w, bias)` like PyTorch: `x` is `B,C_in,D,H,W` (or unbatched `C_in,D,H,W`), `w` is
/// `C_out,C_in,kD,kH,kW`, `bias` is `C_out`. Differentiable w.r.t. all three.
pub fn conv3d(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, cfg: Conv3dConfig) -> Result<Tensor> {
    conv3d_impl(x, w, bias, cfg, false)
}

/// `relu(conv3d(x, w, bias))` in one pass (the ReLU runs on each output tile in cache).
pub fn conv3d_relu(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    cfg: Conv3dConfig,
) -> Result<Tensor> {
    conv3d_impl(x, w, bias, cfg, true)
}

fn conv3d_impl(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    cfg: Conv3dConfig,
    relu: bool,
) -> Result<Tensor> {
    let unbatched = x.rank() == 4;
    if super::generic::off_cpu(x) {
        let x = if unbatched {
            x.unsqueeze(0)?
        } else {
            x.clone()
        };
        let y = super::generic::conv3d(&x, w, bias, cfg, relu)?;
        return if unbatched { y.squeeze(0) } else { Ok(y) };
    }
    let x = prepare("conv3d", x)?;
    let x = if unbatched { x.unsqueeze(0)? } else { x };
    let w = prepare("conv3d", w)?;
    let y = match bias {
        Some(b) => {
            let b = prepare("conv3d", b)?;
            x.apply_op3(&w, &b, Conv3dBiasOp(cfg, relu))?
        }
        None => x.apply_op2(&w, Conv3dOp(cfg, relu))?,
    };
    if unbatched { y.squeeze(0) } else { Ok(y) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{check_grad, dot, tensor};
    use candle_core::Var;

    /// Direct 7-loop convolution in f64: the independent reference.
    fn conv_ref(x: &Tensor, w: &Tensor, b: Option<&Tensor>, cfg: Conv3dConfig) -> Vec<f64> {
        let (bn, ci, d, h, wd) = x.dims5().unwrap();
        let (co, _, kd, kh, kw) = w.dims5().unwrap();
        let g = ConvGeom::new(ci, [d, h, wd], co, [kd, kh, kw], cfg).unwrap();
        let xv: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let wv: Vec<f32> = w.flatten_all().unwrap().to_vec1().unwrap();
        let bv: Option<Vec<f32>> = b.map(|b| b.to_vec1().unwrap());
        let [od, oh, ow] = g.out_dims;
        let mut out = vec![0f64; bn * co * od * oh * ow];
        for n in 0..bn {
            for o in 0..co {
                for z in 0..od {
                    for y in 0..oh {
                        for xx in 0..ow {
                            let mut acc = bv.as_ref().map_or(0.0, |b| b[o] as f64);
                            for c in 0..ci {
                                for a in 0..kd {
                                    for bb in 0..kh {
                                        for cc in 0..kw {
                                            let (Some(di), Some(hi), Some(wi)) = (
                                                in_index(&g, 0, z, a),
                                                in_index(&g, 1, y, bb),
                                                in_index(&g, 2, xx, cc),
                                            ) else {
                                                continue;
                                            };
                                            let xi = (((n * ci + c) * d + di) * h + hi) * wd + wi;
                                            let wi_ = (((o * ci + c) * kd + a) * kh + bb) * kw + cc;
                                            acc += xv[xi] as f64 * wv[wi_] as f64;
                                        }
                                    }
                                }
                            }
                            out[(((n * co + o) * od + z) * oh + y) * ow + xx] = acc;
                        }
                    }
                }
            }
        }
        out
    }

    fn max_abs_diff(a: &Tensor, b: &[f64]) -> f64 {
        let av: Vec<f32> = a.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(av.len(), b.len());
        av.iter()
            .zip(b)
            .map(|(x, y)| (*x as f64 - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn forward_matches_direct_reference() {
        let cases = [
            ([2, 3, 5, 6, 7], [4, 3, 3, 3, 3], Conv3dConfig::new(1, 1)),
            ([1, 3, 7, 6, 9], [5, 3, 3, 3, 3], Conv3dConfig::new(2, 1)),
            ([1, 4, 4, 5, 6], [3, 4, 1, 1, 1], Conv3dConfig::default()),
            (
                [1, 2, 6, 5, 4],
                [3, 2, 2, 3, 1],
                Conv3dConfig {
                    stride: [2, 1, 3],
                    padding: [0, 1, 2],
                },
            ),
        ];
        for (xs, ws, cfg) in cases {
            let x = tensor(&xs, 1);
            let w = tensor(&ws, 2);
            let b = tensor(&[ws[0]], 3);
            for bias in [None, Some(&b)] {
                let y = conv3d(&x, &w, bias, cfg).unwrap();
                let r = conv_ref(&x, &w, bias, cfg);
                let err = max_abs_diff(&y, &r);
                assert!(err < 1e-5, "{xs:?} {ws:?} {cfg:?}: max err {err}");
            }
        }
    }

    #[test]
    fn large_tiles_match_reference() {
        // Enough rows for several vol2col tiles and parallel work items.
        let x = tensor(&[1, 8, 10, 20, 30], 4);
        let w = tensor(&[6, 8, 3, 3, 3], 5);
        for cfg in [Conv3dConfig::new(1, 1), Conv3dConfig::new(2, 1)] {
            let y = conv3d(&x, &w, None, cfg).unwrap();
            let err = max_abs_diff(&y, &conv_ref(&x, &w, None, cfg));
            assert!(err < 1e-4, "{cfg:?}: {err}");
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let cases = [
            ([1, 2, 4, 3, 5], [3, 2, 3, 3, 3], Conv3dConfig::new(1, 1)),
            ([2, 2, 5, 4, 5], [2, 2, 3, 3, 3], Conv3dConfig::new(2, 1)),
            ([1, 3, 3, 2, 4], [2, 3, 1, 1, 1], Conv3dConfig::default()),
            (
                [1, 2, 5, 4, 6],
                [2, 2, 2, 1, 3],
                Conv3dConfig {
                    stride: [1, 2, 2],
                    padding: [1, 0, 1],
                },
            ),
        ];
        for (xs, ws, cfg) in cases {
            let x = Var::from_tensor(&tensor(&xs, 11)).unwrap();
            let w = Var::from_tensor(&tensor(&ws, 12)).unwrap();
            let b = Var::from_tensor(&tensor(&[ws[0]], 13)).unwrap();
            let y = conv3d(&x, &w, Some(&b), cfg).unwrap();
            let g = tensor(y.dims(), 14);
            let loss = (&y * &g).unwrap().sum_all().unwrap();
            let grads = loss.backward().unwrap();
            let (xt, wt, bt) = (x.as_tensor(), w.as_tensor(), b.as_tensor());
            let f = |xx: &Tensor, ww: &Tensor, bb: &Tensor| {
                let r = conv_ref(xx, ww, Some(bb), cfg);
                let gv: Vec<f32> = g.flatten_all().unwrap().to_vec1().unwrap();
                r.iter().zip(&gv).map(|(a, b)| a * *b as f64).sum::<f64>()
            };
            let eps = 1e-2;
            let ex = check_grad(xt, grads.get(xt).unwrap(), eps, &|p| f(p, wt, bt));
            let ew = check_grad(wt, grads.get(wt).unwrap(), eps, &|p| f(xt, p, bt));
            let eb = check_grad(bt, grads.get(bt).unwrap(), eps, &|p| f(xt, wt, p));
            assert!(
                ex < 1e-4 && ew < 1e-4 && eb < 1e-4,
                "{cfg:?}: {ex} {ew} {eb}"
            );
            // The op's own forward agrees with the loss used above.
            let direct = dot(&y, &g);
            assert!((direct - f(xt, wt, bt)).abs() < 1e-4);
        }
    }

    #[test]
    fn fused_relu_matches_separate_relu_with_gradients() {
        let cfg = Conv3dConfig::new(1, 1);
        let x = Var::from_tensor(&tensor(&[1, 2, 4, 3, 5], 15)).unwrap();
        let w = Var::from_tensor(&tensor(&[3, 2, 3, 3, 3], 16)).unwrap();
        let b = Var::from_tensor(&tensor(&[3], 17)).unwrap();
        let fused = conv3d_relu(&x, &w, Some(&b), cfg).unwrap();
        let plain = conv3d(&x, &w, Some(&b), cfg).unwrap().relu().unwrap();
        let g = tensor(fused.dims(), 18);
        assert_eq!(dot(&fused, &g), dot(&plain, &g));
        let gf = (&fused * &g)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let gp = (&plain * &g)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for v in [x.as_tensor(), w.as_tensor(), b.as_tensor()] {
            let a: Vec<f32> = gf.get(v).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            let p: Vec<f32> = gp.get(v).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(a, p);
        }
    }

    #[test]
    fn rejects_bad_shapes() {
        let x = tensor(&[1, 2, 4, 4, 4], 1);
        let w = tensor(&[3, 5, 3, 3, 3], 2);
        assert!(conv3d(&x, &w, None, Conv3dConfig::new(1, 1)).is_err());
        let w = tensor(&[3, 2, 7, 3, 3], 2);
        assert!(conv3d(&x, &w, None, Conv3dConfig::new(1, 1)).is_err());
    }
}
