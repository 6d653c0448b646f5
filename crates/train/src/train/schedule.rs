//! Learning-rate schedule and the AdamW optimiser with gradient-norm clipping.
//!
//! Schedule (released EVL): linear warm-up from 0 to the base rate, then cosine decay to
//! `final_ratio` times the base rate at the last step. The optimiser is candle_nn's AdamW update
//! (decoupled weight decay, bias-corrected moments) written out here because candle_nn keeps its
//! moments private, and a resumable checkpoint must hold them. Inputs: named parameters and the
//! gradients of a backward pass. Output: parameters updated in place.

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

/// Warm-up + cosine learning rate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LrSchedule {
    pub base_lr: f64,
    pub warmup_steps: usize,
    pub total_steps: usize,
    /// The rate at the last step, relative to `base_lr` (released: 2e-5 / 2e-4 = 0.1).
    pub final_ratio: f64,
}

impl LrSchedule {
    /// The rate of 0-based `step`.
    pub fn lr(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.base_lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let decay = self.total_steps.saturating_sub(self.warmup_steps).max(1);
        let s = ((step - self.warmup_steps) as f64 / decay as f64).min(1.0);
        let cos = 0.5 * (1.0 + (std::f64::consts::PI * s).cos());
        self.base_lr * (self.final_ratio + (1.0 - self.final_ratio) * cos)
    }
}

/// AdamW hyper-parameters (candle_nn / PyTorch defaults but the rate).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWParams {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamWParams {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

struct Slot {
    name: String,
    var: Var,
    m: Var,
    v: Var,
}

/// AdamW over named parameters.
pub struct AdamW {
    slots: Vec<Slot>,
    /// Updates done so far (the bias-correction exponent).
    pub step_t: usize,
    pub params: AdamWParams,
}

impl AdamW {
    pub fn new(vars: Vec<(String, Var)>, params: AdamWParams) -> candle_core::Result<Self> {
        let slots = vars
            .into_iter()
            .map(|(name, var)| {
                let m = Var::zeros(var.shape(), var.dtype(), var.device())?;
                let v = Var::zeros(var.shape(), var.dtype(), var.device())?;
                Ok(Slot { name, var, m, v })
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self {
            slots,
            step_t: 0,
            params,
        })
    }

    /// The global L2 norm of the gradients of all parameters.
    pub fn grad_norm(&self, grads: &GradStore) -> candle_core::Result<f64> {
        let mut sq = 0f64;
        for s in &self.slots {
            if let Some(g) = grads.get(&s.var) {
                sq += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
            }
        }
        Ok(sq.sqrt())
    }

    /// One update at rate `lr`, the gradients scaled down so that their global norm is at most
    /// `max_norm` (PyTorch `clip_grad_norm_`). Returns the norm before clipping.
    pub fn step(&mut self, grads: &GradStore, lr: f64, max_norm: f64) -> candle_core::Result<f64> {
        let norm = self.grad_norm(grads)?;
        let clip = if max_norm > 0.0 && norm > max_norm {
            max_norm / (norm + 1e-6)
        } else {
            1.0
        };
        self.step_t += 1;
        let p = self.params;
        let scale_m = 1.0 / (1.0 - p.beta1.powi(self.step_t as i32));
        let scale_v = 1.0 / (1.0 - p.beta2.powi(self.step_t as i32));
        for s in &self.slots {
            let Some(g) = grads.get(&s.var) else { continue };
            let g = (g * clip)?;
            let m = ((s.m.as_tensor() * p.beta1)? + (&g * (1.0 - p.beta1))?)?;
            let v = ((s.v.as_tensor() * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let update = ((&m * scale_m)? / ((&v * scale_v)?.sqrt()? + p.eps)?)?;
            let theta = ((s.var.as_tensor() * (1.0 - lr * p.weight_decay))? - (update * lr)?)?;
            s.m.set(&m)?;
            s.v.set(&v)?;
            s.var.set(&theta)?;
        }
        Ok(norm)
    }

    /// The moments as `optim.m.<name>` / `optim.v.<name>` tensors.
    pub fn state_tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for s in &self.slots {
            out.insert(format!("optim.m.{}", s.name), s.m.as_tensor().clone());
            out.insert(format!("optim.v.{}", s.name), s.v.as_tensor().clone());
        }
        out
    }

    /// Restores the moments from [`Self::state_tensors`]; returns the first missing or
    /// mismatched key as the error.
    pub fn set_state(&mut self, tensors: &HashMap<String, Tensor>) -> Result<(), String> {
        for s in &self.slots {
            for (kind, var) in [("m", &s.m), ("v", &s.v)] {
                let key = format!("optim.{kind}.{}", s.name);
                let t = tensors.get(&key).ok_or_else(|| key.clone())?;
                if t.dims() != var.dims() {
                    return Err(key);
                }
                var.set(t).map_err(|_| key.clone())?;
            }
        }
        Ok(())
    }
}
