//! Building blocks with reference state_dict names: `Conv3d` (`weight`, `bias`) and an eval-mode
//! `BatchNorm3d` (`weight`, `bias`, `running_mean`, `running_var`).

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use egovox_ops::{Conv3dConfig, channel_affine, conv3d, conv3d_relu};

/// `torch.nn.Conv3d` with a cubic kernel and bias (every conv of the EVL 3D part has one).
#[derive(Clone, Debug)]
pub struct Conv3d {
    weight: Tensor,
    bias: Tensor,
    cfg: Conv3dConfig,
}

impl Conv3d {
    /// Loads `weight` (`c_out, c_in, k, k, k`) and `bias` (`c_out`) under `vb`.
    pub fn load(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        padding: usize,
    ) -> Result<Self> {
        Ok(Conv3d {
            weight: vb.get((c_out, c_in, k, k, k), "weight")?,
            bias: vb.get(c_out, "bias")?,
            cfg: Conv3dConfig::new(stride, padding),
        })
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.weight.dims()[0]
    }

    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    pub fn config(&self) -> Conv3dConfig {
        self.cfg
    }
}

impl Conv3d {
    /// `relu(conv(x))` with the ReLU fused into the convolution.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        conv3d_relu(x, &self.weight, Some(&self.bias), self.cfg)
    }
}

impl Module for Conv3d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        conv3d(x, &self.weight, Some(&self.bias), self.cfg)
    }
}

/// `torch.nn.BatchNorm3d` in eval mode (running statistics, eps 1e-5).
///
/// Like PyTorch's CPU inference kernel it folds the statistics into one per-channel
/// `alpha = weight / sqrt(var + eps)` and `beta = bias - mean * alpha`, then `x * alpha + beta`.
/// `weight` and `bias` stay differentiable; the running statistics are constants.
#[derive(Clone, Debug)]
pub struct BatchNorm3d {
    weight: Tensor,
    bias: Tensor,
    running_mean: Tensor,
    running_var: Tensor,
    eps: f64,
}

impl BatchNorm3d {
    /// Loads the four tensors of `c` channels under `vb` (`num_batches_tracked` is not needed).
    pub fn load(vb: VarBuilder, c: usize) -> Result<Self> {
        Ok(BatchNorm3d {
            weight: vb.get(c, "weight")?,
            bias: vb.get(c, "bias")?,
            running_mean: vb.get(c, "running_mean")?.detach(),
            running_var: vb.get(c, "running_var")?.detach(),
            eps: 1e-5,
        })
    }
}

impl BatchNorm3d {
    /// `(weight, bias, running_mean, running_var, eps)`.
    pub fn parts(&self) -> (&Tensor, &Tensor, &Tensor, &Tensor, f64) {
        (
            &self.weight,
            &self.bias,
            &self.running_mean,
            &self.running_var,
            self.eps,
        )
    }
}

impl Module for BatchNorm3d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let invstd = (&self.running_var + self.eps)?.sqrt()?.recip()?;
        let alpha = (invstd * &self.weight)?;
        let beta = (&self.bias - (&self.running_mean * &alpha)?)?;
        channel_affine(x, &alpha, &beta)
    }
}
