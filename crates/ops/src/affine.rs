//! Per-channel affine map `y = x * alpha[c] + beta[c]` on `B,C,...` tensors, with backward.
//!
//! One pass instead of candle's broadcast multiply + broadcast add (two passes, two
//! allocations); used for eval-mode BatchNorm, whose statistics fold into `alpha`/`beta`.
//! The multiply and the add are rounded separately (no fused multiply-add), like PyTorch.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{OpsError, f32_slice, prepare};

struct ChannelAffine;

impl CustomOp3 for ChannelAffine {
    fn name(&self) -> &'static str {
        "channel_affine"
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
        let dims = l1.dims();
        let c = dims[1];
        let x = f32_slice(self.name(), s1, l1)?;
        let a = f32_slice(self.name(), s2, l2)?;
        let b = f32_slice(self.name(), s3, l3)?;
        let plane: usize = dims[2..].iter().product();
        let mut out = vec![0f32; x.len()];
        if plane > 0 {
            out.par_chunks_mut(plane)
                .zip(x.par_chunks(plane))
                .enumerate()
                .for_each(|(p, (o, xi))| {
                    let (av, bv) = (a[p % c], b[p % c]);
                    for (ov, xv) in o.iter_mut().zip(xi) {
                        *ov = *xv * av + bv;
                    }
                });
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
    fn bwd(
        &self,
        x: &Tensor,
        alpha: &Tensor,
        _beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let zeros = alpha.zeros_like()?;
        let dx = grad.apply_op3_no_bwd(alpha, &zeros, &ChannelAffine)?;
        let (b, c) = (x.dims()[0], x.dims()[1]);
        let g3 = grad.reshape((b, c, ()))?;
        let dalpha = (&g3 * x.reshape((b, c, ()))?)?.sum((0, 2))?;
        let dbeta = g3.sum((0, 2))?;
        Ok((Some(dx), Some(dalpha), Some(dbeta)))
    }
}

/// `x * alpha + beta` with `alpha`, `beta` of shape `C` broadcast over `B,C,...`.
pub fn channel_affine(x: &Tensor, alpha: &Tensor, beta: &Tensor) -> Result<Tensor> {
    let dims = x.dims();
    if dims.len() < 2 || alpha.dims() != [dims[1]] || beta.dims() != [dims[1]] {
        return Err(OpsError::shape(
            "channel_affine",
            format!(
                "input must be B,C,... with alpha and beta of shape C (got {:?}, {:?})",
                alpha.dims(),
                beta.dims()
            ),
            dims,
        )
        .into());
    }
    if super::generic::off_cpu(x) {
        return super::generic::channel_affine(x, alpha, beta);
    }
    let x = prepare("channel_affine", x)?;
    let alpha = prepare("channel_affine", alpha)?;
    let beta = prepare("channel_affine", beta)?;
    x.apply_op3(&alpha, &beta, ChannelAffine)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{check_grad, dot, tensor};
    use candle_core::Var;

    #[test]
    fn matches_broadcast_ops_and_gradients() {
        let x = Var::from_tensor(&tensor(&[2, 3, 4, 5], 71)).unwrap();
        let a = Var::from_tensor(&tensor(&[3], 72)).unwrap();
        let b = Var::from_tensor(&tensor(&[3], 73)).unwrap();
        let y = channel_affine(&x, &a, &b).unwrap();
        let r = x
            .broadcast_mul(&a.reshape((1, 3, 1, 1)).unwrap())
            .unwrap()
            .broadcast_add(&b.reshape((1, 3, 1, 1)).unwrap())
            .unwrap();
        let g = tensor(y.dims(), 74);
        assert_eq!(dot(&y, &g), dot(&r, &g));
        let grads = (&y * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let f =
            |xx: &Tensor, aa: &Tensor, bb: &Tensor| dot(&channel_affine(xx, aa, bb).unwrap(), &g);
        let (xt, at, bt) = (x.as_tensor(), a.as_tensor(), b.as_tensor());
        let ex = check_grad(xt, grads.get(xt).unwrap(), 1e-2, &|p| f(p, at, bt));
        let ea = check_grad(at, grads.get(at).unwrap(), 1e-2, &|p| f(xt, p, bt));
        let eb = check_grad(bt, grads.get(bt).unwrap(), 1e-2, &|p| f(xt, at, p));
        assert!(ex < 1e-3 && ea < 1e-3 && eb < 1e-3, "{ex} {ea} {eb}");
    }
}
