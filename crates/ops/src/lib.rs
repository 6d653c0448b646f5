//! 3D and sampling operators that candle 0.11 lacks, as CPU f32 custom ops with backward passes.
//!
//! Inputs/outputs are candle tensors in PyTorch layouts (`B,C,D,H,W` volumes, `B,C,H,W` maps):
//! [`conv3d`] / [`conv3d_relu`] (stride, padding, optional bias; a direct AVX-512 kernel for
//! stride 1, vol2col + GEMM otherwise, parallel over output rows or tiles), [`channel_affine`] (per-channel `x * a + b`, i.e. eval-mode BatchNorm),
//! [`max_pool3d`] / [`avg_pool3d`], [`upsample_trilinear3d`] (`align_corners` either way, as
//! `nn.Upsample(mode="trilinear")`) and [`bilinear_sample_2d`] (`grid_sample` bilinear, border
//! padding, `align_corners=False`), each differentiable through candle's autograd, and the
//! inference-only [`FusedHeads`] (`conv -> BN -> ReLU -> 1x1x1 conv` heads evaluated per tile).
//! Only the CPU device and f32 are supported; other devices or dtypes are rejected with an error,
//! never converted silently. The crate knows tensors and operators only: no model, no file format.

mod affine;
/// conv3d timings for `benches/conv3d.rs` (the `bench` feature; not part of the API).
#[cfg(feature = "bench")]
#[doc(hidden)]
pub mod bench;
mod conv3d;
mod conv3d_avx2;
mod conv3d_direct;
mod fused;
mod gemm_util;
mod generic;
pub use generic::off_cpu;
mod grid_sample;
mod pool3d;
mod upsample3d;

pub use affine::channel_affine;
pub use conv3d::{Conv3dConfig, conv3d, conv3d_backward, conv3d_relu};
pub use fused::{FusedHeads, HeadTensors};
pub use grid_sample::{
    accumulate_frame_samples, bilinear_sample_2d, floor_nonneg, normalized_to_pixel,
};
pub use pool3d::{Pool3dConfig, avg_pool3d, max_pool3d};
pub use upsample3d::{upsample_trilinear3d, upsample_trilinear3d_x2};

/// Validation errors of the operators (wrapped into `candle_core::Error` at the op boundary).
#[derive(Debug, thiserror::Error)]
pub enum OpsError {
    /// A tensor has the wrong rank or an incompatible shape.
    #[error("{op}: {what}: got shape {got:?}")]
    Shape {
        op: &'static str,
        what: String,
        got: Vec<usize>,
    },
    /// The configuration gives an empty output or an invalid window.
    #[error("{op}: invalid configuration: {what}")]
    Config { op: &'static str, what: String },
    /// Only CPU f32 tensors are supported.
    #[error("{op}: only contiguous f32 CPU tensors are supported, got {got}")]
    Unsupported { op: &'static str, got: String },
}

impl OpsError {
    pub(crate) fn shape(op: &'static str, what: impl Into<String>, got: &[usize]) -> Self {
        OpsError::Shape {
            op,
            what: what.into(),
            got: got.to_vec(),
        }
    }
}

impl From<OpsError> for candle_core::Error {
    fn from(e: OpsError) -> Self {
        candle_core::Error::wrap(e)
    }
}

/// Borrows the f32 data of a contiguous CPU storage (the public entry points make inputs
/// contiguous before calling the op, so a strided layout here is a bug upstream).
pub(crate) fn f32_slice<'a>(
    op: &'static str,
    storage: &'a candle_core::CpuStorage,
    layout: &candle_core::Layout,
) -> candle_core::Result<&'a [f32]> {
    let data = match storage {
        candle_core::CpuStorage::F32(v) => v.as_slice(),
        _ => {
            return Err(OpsError::Unsupported {
                op,
                got: "a non-f32 storage".to_string(),
            }
            .into());
        }
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => Err(OpsError::Unsupported {
            op,
            got: "a strided layout".to_string(),
        }
        .into()),
    }
}

/// Checks the device/dtype of a public-API input and makes it contiguous.
pub(crate) fn prepare(
    op: &'static str,
    t: &candle_core::Tensor,
) -> candle_core::Result<candle_core::Tensor> {
    if !t.device().is_cpu() || t.dtype() != candle_core::DType::F32 {
        return Err(OpsError::Unsupported {
            op,
            got: format!("{:?} on {:?}", t.dtype(), t.device().location()),
        }
        .into());
    }
    t.contiguous()
}

/// A raw pointer that parallel workers use to write disjoint parts of one output buffer.
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr(pub *mut f32);
// SAFETY: every user writes index ranges that no other worker touches at the same time
// (documented at each use).
unsafe impl Send for SyncPtr {}
unsafe impl Sync for SyncPtr {}

impl SyncPtr {
    /// The pointer `offset` elements further (a method, so closures capture the whole wrapper).
    pub(crate) fn at(&self, offset: usize) -> *mut f32 {
        self.0.wrapping_add(offset)
    }

    /// # Safety
    /// `offset..offset + len` must be in bounds and not accessed by any other thread meanwhile.
    #[allow(clippy::mut_from_ref)]
    pub(crate) unsafe fn slice(&self, offset: usize, len: usize) -> &mut [f32] {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(offset), len) }
    }
}

/// Outputs at least this large ask for transparent huge pages: glibc maps every allocation of
/// 32 MB or more on its own and unmaps it on free, so the advice never touches the heap that
/// smaller buffers share (the live model's volumes, 8 MB at most, are left as they are).
const HUGE_OUTPUT_BYTES: usize = 32 << 20;

/// A zeroed `f32` buffer for an op's output. Buffers of volume size come fresh from the kernel,
/// and first touching them costs one page fault per 4 KB page: about 22 ms for 64 MB here, a
/// tenth of a 64-channel 64^3 convolution. Those get `MADV_HUGEPAGE`, so the kernel maps them in
/// 2 MB pages where it has them (7 ms for the same 64 MB); where transparent huge pages are off,
/// or on other systems, nothing changes.
pub(crate) fn output_buffer(n: usize) -> Vec<f32> {
    let v = vec![0f32; n];
    #[cfg(target_os = "linux")]
    if n * 4 >= HUGE_OUTPUT_BYTES {
        const HUGE: usize = 2 << 20;
        let start = v.as_ptr() as usize;
        let (lo, hi) = (start.next_multiple_of(HUGE), (start + n * 4) / HUGE * HUGE);
        if hi > lo {
            // SAFETY: [lo, hi) lies inside the allocation of `v`; MADV_HUGEPAGE only changes
            // how the kernel backs those pages, not their contents (still zero).
            unsafe { libc::madvise(lo as *mut libc::c_void, hi - lo, libc::MADV_HUGEPAGE) };
        }
    }
    v
}

#[cfg(test)]
pub(crate) mod testutil {
    //! Central finite differences in f64 over a scalar loss `sum(out * g)`.
    use candle_core::{Device, Tensor};

    /// Deterministic pseudo-random values in [-1, 1).
    pub fn pseudo(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    pub fn tensor(shape: &[usize], seed: u64) -> Tensor {
        let n = shape.iter().product();
        Tensor::from_vec(pseudo(n, seed), shape, &Device::Cpu).expect("test tensor")
    }

    /// Max |analytic - numeric| relative to max(1, |numeric|) over all inputs of `f`.
    /// `f` maps the perturbed input (as f32) to the f64 loss.
    pub fn check_grad(x: &Tensor, analytic: &Tensor, eps: f32, f: &dyn Fn(&Tensor) -> f64) -> f64 {
        let xv: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let av: Vec<f32> = analytic.flatten_all().unwrap().to_vec1().unwrap();
        let mut worst = 0f64;
        for i in 0..xv.len() {
            let mut p = xv.clone();
            p[i] += eps;
            let lp = f(&Tensor::from_vec(p.clone(), x.shape(), x.device()).unwrap());
            p[i] = xv[i] - eps;
            let lm = f(&Tensor::from_vec(p, x.shape(), x.device()).unwrap());
            let num = (lp - lm) / (2.0 * eps as f64);
            let err = (num - av[i] as f64).abs() / num.abs().max(1.0);
            worst = worst.max(err);
        }
        worst
    }

    /// `sum(out * g)` accumulated in f64.
    pub fn dot(out: &Tensor, g: &Tensor) -> f64 {
        let a: Vec<f32> = out.flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = g.flatten_all().unwrap().to_vec1().unwrap();
        a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum()
    }

    /// Largest absolute value of a tensor.
    pub fn max_abs(t: &Tensor) -> f32 {
        t.abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }
}
