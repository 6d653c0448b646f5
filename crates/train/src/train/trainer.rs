//! The training loop: sample a snippet, build its targets, forward, losses, backward, AdamW.
//!
//! Inputs: a [`TrainingData`] (scenes opened from `scene_*` sub-folders), a [`CpuEvl`] and a
//! [`TrainConfig`]. Outputs: the model updated in place, a per-step loss history, and files
//! written by [`Trainer::run`]: periodic checkpoints (`<out>.ckpt.safetensors` with `model.*`
//! and `optim.*` tensors, `<out>.ckpt.json` with step, seed and history), the final model at
//! `<out>`, and `<out>.loss.png`. Step `k` draws its scene, end frame and augmentation from
//! `(seed, k)` alone (a counter-based random stream), so the checkpoint's step and seed are the
//! complete random state and a resumed run continues exactly as an uninterrupted one.

use std::path::{Path, PathBuf};

use candle_core::Tensor;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::losses::{LossConfig, LossTerms, compute_losses};
use super::plot::save_loss_curve;
use super::schedule::{AdamW, AdamWParams, LrSchedule};
use crate::data::{
    Augmentation, DataError, GeometricAugment, PhotometricAugment, SceneData, Snippet,
    SnippetOptions, TargetBuilder, TargetConfig, Targets, VoxelGrid,
};
use egovox_evl::cpu::{CpuEvl, CpuEvlError};

/// Errors of training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Model(#[from] CpuEvlError),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Snippet(#[from] egovox_evl::snippet::SnippetError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("{what}: {}", path.display())]
    File { what: String, path: PathBuf },
    #[error("loss is not finite at step {step}: {terms:?}")]
    NonFinite { step: usize, terms: LossTerms },
}

/// Training settings (released EVL defaults where the reference has them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub steps: usize,
    pub base_lr: f64,
    pub warmup_steps: usize,
    pub final_lr_ratio: f64,
    pub grad_clip: f64,
    pub adamw: AdamWParams,
    pub seed: u64,
    /// Frames per snippet.
    pub t_frames: usize,
    pub max_points_per_frame: usize,
    /// Steps between checkpoints (0 = only at the end).
    pub checkpoint_every: usize,
    pub loss: LossConfig,
    /// Photometric and world-motion augmentation (the data module's defaults).
    pub augment: bool,
    /// Inputs the model is trained without (the point or free-space mask zeroed in every
    /// forward pass), for the paper's input ablations.
    #[serde(default)]
    pub ablation: egovox_evl::cpu::InputAblation,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 1000,
            base_lr: 2e-4,
            warmup_steps: 50,
            final_lr_ratio: 0.1,
            grad_clip: 1.0,
            adamw: AdamWParams::default(),
            seed: 0,
            t_frames: 10,
            max_points_per_frame: crate::data::DEFAULT_MAX_POINTS_PER_FRAME,
            checkpoint_every: 100,
            loss: LossConfig::default(),
            augment: true,
            ablation: egovox_evl::cpu::InputAblation::default(),
        }
    }
}

impl TrainConfig {
    pub fn schedule(&self) -> LrSchedule {
        LrSchedule {
            base_lr: self.base_lr,
            warmup_steps: self.warmup_steps,
            total_steps: self.steps,
            final_ratio: self.final_lr_ratio,
        }
    }
}

/// The scenes training samples from.
pub struct TrainingData {
    pub scenes: Vec<SceneData>,
}

impl TrainingData {
    /// Opens every `scene_*` sub-folder of `dir`, in name order.
    pub fn open(dir: &Path) -> Result<Self, TrainError> {
        let entries = std::fs::read_dir(dir).map_err(|source| DataError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut dirs = Vec::new();
        for e in entries {
            let e = e.map_err(|source| DataError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
            let is_scene = e.file_name().to_string_lossy().starts_with("scene_");
            if is_scene && e.path().is_dir() {
                dirs.push(e.path());
            }
        }
        dirs.sort();
        let scenes = dirs
            .iter()
            .map(SceneData::open)
            .collect::<Result<Vec<_>, _>>()?;
        Self::from_scenes(scenes).map_err(|_| TrainError::File {
            what: "no `scene_*` sub-folder".into(),
            path: dir.to_path_buf(),
        })
    }

    /// From scenes already opened (at least one).
    pub fn from_scenes(scenes: Vec<SceneData>) -> Result<Self, TrainError> {
        if scenes.is_empty() {
            return Err(TrainError::Data(DataError::Request("no scenes".into())));
        }
        Ok(Self { scenes })
    }
}

/// One training sample: the (augmented) snippet, its grid and its targets.
pub struct Sample {
    pub snippet: Snippet,
    pub grid: VoxelGrid,
    pub targets: Targets,
    /// Scene index and end frame.
    pub scene: usize,
    pub end_frame: usize,
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    pub step: usize,
    pub terms: LossTerms,
    pub lr: f64,
    pub grad_norm: f64,
}

/// Where a run writes its files, from the model path `<out>`.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointPaths {
    pub model: PathBuf,
    pub tensors: PathBuf,
    pub state: PathBuf,
    pub loss_png: PathBuf,
}

impl CheckpointPaths {
    pub fn new(model: &Path) -> Self {
        let with = |ext: &str| model.with_extension(ext);
        Self {
            model: model.to_path_buf(),
            tensors: with("ckpt.safetensors"),
            state: with("ckpt.json"),
            loss_png: with("loss.png"),
        }
    }
}

/// The JSON part of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointState {
    model: String,
    step: usize,
    seed: u64,
    /// Masks trained without (absent in checkpoints written before the ablations: none).
    #[serde(default)]
    no_points: bool,
    #[serde(default)]
    no_free_space: bool,
    adam_step: usize,
    history: Vec<LossTerms>,
}

/// splitmix64 of `(seed, step)`: unrelated streams for neighbouring steps.
fn mix(seed: u64, step: u64) -> u64 {
    let mut z = seed ^ step.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Model, optimiser and the state of a run.
pub struct Trainer {
    pub model: CpuEvl,
    pub cfg: TrainConfig,
    pub optim: AdamW,
    builder: TargetBuilder,
    /// Steps done.
    pub step: usize,
    pub history: Vec<LossTerms>,
}

impl Trainer {
    pub fn new(model: CpuEvl, cfg: TrainConfig) -> Result<Self, TrainError> {
        let optim = AdamW::new(model.named_vars(), cfg.adamw)?;
        let builder = TargetBuilder::new(TargetConfig::from_evl(&model.cfg));
        Ok(Self {
            model,
            cfg,
            optim,
            builder,
            step: 0,
            history: Vec::new(),
        })
    }

    /// The sample of step `step` (a pure function of the seed, the step and the data).
    pub fn sample(&self, data: &TrainingData, step: usize) -> Result<Sample, TrainError> {
        let mut rng = ChaCha8Rng::seed_from_u64(mix(self.cfg.seed, step as u64));
        let scene_idx = rng.random_range(0..data.scenes.len());
        let scene = &data.scenes[scene_idx];
        let t = self.cfg.t_frames;
        let n = scene.num_frames();
        if t == 0 || n < t {
            return Err(DataError::Request(format!(
                "snippets of {t} frames do not fit the {n} frames of {}",
                scene.dir.display()
            ))
            .into());
        }
        let end_frame = rng.random_range(t - 1..n);
        let opts = SnippetOptions {
            t_frames: t,
            streams: self.model.streams(),
            max_points_per_frame: self.cfg.max_points_per_frame,
            load_depth: true,
        };
        self.sample_at(scene, scene_idx, end_frame, &opts, step)
    }

    /// The sample ending at `end_frame` of `scene` (augmented with sample id `step`).
    pub fn sample_at(
        &self,
        scene: &SceneData,
        scene_idx: usize,
        end_frame: usize,
        opts: &SnippetOptions,
        step: usize,
    ) -> Result<Sample, TrainError> {
        let mut snippet = scene.snippet_with(end_frame, opts)?;
        let mut voxel_yaw = 0.0;
        if self.cfg.augment {
            let aug = Augmentation {
                seed: self.cfg.seed,
                photometric: Some(PhotometricAugment::default()),
                geometric: Some(GeometricAugment::default()),
            };
            voxel_yaw = aug.apply(&mut snippet, step as u64)?.voxel_yaw;
        }
        let grid = VoxelGrid::for_snippet(&snippet, &self.model.cfg.lifter)?;
        let grid = if voxel_yaw != 0.0 {
            grid.rotated_about_z(voxel_yaw)
        } else {
            grid
        };
        let targets = self.builder.build(&snippet, &grid)?;
        Ok(Sample {
            snippet,
            grid,
            targets,
            scene: scene_idx,
            end_frame,
        })
    }

    /// Forward, losses, backward and one AdamW update on `sample`.
    pub fn train_step(&mut self, sample: &Sample) -> Result<StepReport, TrainError> {
        let fwd = self
            .model
            .forward_ablated(&sample.snippet, &sample.grid, self.cfg.ablation)?;
        let losses = compute_losses(&fwd.heads, &sample.targets, &self.cfg.loss)?;
        let terms = losses.terms()?;
        if !terms.total.is_finite() {
            return Err(TrainError::NonFinite {
                step: self.step,
                terms,
            });
        }
        let grads = losses.total.backward()?;
        let lr = self.cfg.schedule().lr(self.step);
        let grad_norm = self.optim.step(&grads, lr, self.cfg.grad_clip)?;
        let report = StepReport {
            step: self.step,
            terms,
            lr,
            grad_norm,
        };
        self.step += 1;
        self.history.push(terms);
        Ok(report)
    }

    /// Writes the checkpoint (tensors, then the JSON state that makes it complete).
    pub fn save_checkpoint(&self, paths: &CheckpointPaths) -> Result<(), TrainError> {
        let mut tensors: std::collections::HashMap<String, Tensor> = self.optim.state_tensors();
        for (k, v) in self.model.named_vars() {
            tensors.insert(format!("model.{k}"), v.as_tensor().clone());
        }
        candle_core::safetensors::save(&tensors, &paths.tensors).map_err(|e| TrainError::File {
            what: format!("cannot write the checkpoint ({e})"),
            path: paths.tensors.clone(),
        })?;
        let state = CheckpointState {
            model: self.model.cfg.name.clone(),
            step: self.step,
            seed: self.cfg.seed,
            no_points: self.cfg.ablation.no_points,
            no_free_space: self.cfg.ablation.no_free_space,
            adam_step: self.optim.step_t,
            history: self.history.clone(),
        };
        let json = serde_json::to_string(&state).map_err(|e| TrainError::File {
            what: format!("cannot encode the checkpoint state ({e})"),
            path: paths.state.clone(),
        })?;
        std::fs::write(&paths.state, json).map_err(|e| TrainError::File {
            what: format!("cannot write the checkpoint state ({e})"),
            path: paths.state.clone(),
        })
    }

    /// Restores model, optimiser, step and history from a checkpoint; the seed and model name
    /// must match the current run.
    pub fn resume(&mut self, paths: &CheckpointPaths) -> Result<(), TrainError> {
        let text = std::fs::read_to_string(&paths.state).map_err(|e| TrainError::File {
            what: format!("cannot read the checkpoint state ({e})"),
            path: paths.state.clone(),
        })?;
        let state: CheckpointState = serde_json::from_str(&text).map_err(|e| TrainError::File {
            what: format!("invalid checkpoint state ({e})"),
            path: paths.state.clone(),
        })?;
        if state.seed != self.cfg.seed || state.model != self.model.cfg.name {
            return Err(TrainError::File {
                what: format!(
                    "the checkpoint is of model `{}` seed {}, this run is `{}` seed {}",
                    state.model, state.seed, self.model.cfg.name, self.cfg.seed
                ),
                path: paths.state.clone(),
            });
        }
        let ablation = egovox_evl::cpu::InputAblation {
            no_points: state.no_points,
            no_free_space: state.no_free_space,
        };
        if ablation != self.cfg.ablation {
            return Err(TrainError::File {
                what: format!(
                    "the checkpoint was trained with {ablation:?}, this run asks for {:?}",
                    self.cfg.ablation
                ),
                path: paths.state.clone(),
            });
        }
        let tensors = candle_core::safetensors::load(&paths.tensors, &candle_core::Device::Cpu)
            .map_err(|e| TrainError::File {
                what: format!("cannot read the checkpoint ({e})"),
                path: paths.tensors.clone(),
            })?;
        let model: std::collections::HashMap<String, Tensor> = tensors
            .iter()
            .filter(|(k, _)| k.starts_with("model."))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        self.model.set_from(&model, "model.", &paths.tensors)?;
        self.optim
            .set_state(&tensors)
            .map_err(|key| TrainError::File {
                what: format!("optimiser key `{key}` missing or mismatched"),
                path: paths.tensors.clone(),
            })?;
        self.optim.step_t = state.adam_step;
        self.step = state.step;
        self.history = state.history;
        Ok(())
    }

    /// Trains until `cfg.steps` steps are done, with a progress bar when `progress`, writing
    /// checkpoints every `checkpoint_every` steps and the model and loss curve at the end.
    pub fn run(
        &mut self,
        data: &TrainingData,
        paths: &CheckpointPaths,
        progress: bool,
    ) -> Result<(), TrainError> {
        self.run_until(data, paths, self.cfg.steps, progress)
    }

    /// As [`Self::run`] but stops after step `stop` (<= `cfg.steps`; the schedule still spans
    /// `cfg.steps`), as an interrupted run would.
    pub fn run_until(
        &mut self,
        data: &TrainingData,
        paths: &CheckpointPaths,
        stop: usize,
        progress: bool,
    ) -> Result<(), TrainError> {
        let stop = stop.min(self.cfg.steps);
        let total = self.cfg.steps as u64;
        let pb = if progress {
            indicatif::ProgressBar::new(total)
        } else {
            indicatif::ProgressBar::hidden()
        };
        let style = indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} [{elapsed_precise} < {eta_precise}] {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        pb.set_style(style);
        pb.set_position(self.step as u64);
        while self.step < stop {
            let sample = self.sample(data, self.step)?;
            let r = self.train_step(&sample)?;
            let t = r.terms;
            pb.set_message(format!(
                "loss {:.4} occ {:.4} tv {:.4} cent {:.4} cls {:.3} iou {:.3} l1 {:.3} lr {:.2e}",
                t.total, t.occupancy, t.tv, t.centerness, t.class, t.iou, t.box_l1, r.lr
            ));
            pb.inc(1);
            let every = self.cfg.checkpoint_every;
            if every > 0 && self.step.is_multiple_of(every) && self.step < stop {
                self.save_checkpoint(paths)?;
                self.write_loss_curve(paths)?;
                tracing::info!(step = self.step, path = %paths.tensors.display(), "checkpoint saved");
            }
        }
        pb.finish();
        self.save_checkpoint(paths)?;
        self.write_loss_curve(paths)?;
        self.model.save(&paths.model)?;
        tracing::info!(path = %paths.model.display(), steps = self.step, "model saved");
        Ok(())
    }

    fn write_loss_curve(&self, paths: &CheckpointPaths) -> Result<(), TrainError> {
        save_loss_curve(&self.history, &paths.loss_png).map_err(|e| TrainError::File {
            what: format!("cannot write the loss curve ({e})"),
            path: paths.loss_png.clone(),
        })
    }
}

/// Sizes the global rayon pool that every kernel of the model runs on (once per process).
pub fn set_num_threads(threads: usize) -> Result<(), TrainError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .map_err(|e| {
            TrainError::Data(DataError::Request(format!(
                "cannot use {threads} threads ({e})"
            )))
        })
}
