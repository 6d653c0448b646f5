//! Training of the cpu EVL model on folders of simulated (ASE-layout) scenes.
//!
//! Inputs: a [`egovox_evl::cpu::CpuEvl`], a [`TrainConfig`] and a folder of `scene_*` sub-folders.
//! Outputs: the trained model (safetensors), a resumable checkpoint (model, AdamW moments,
//! step, seed and loss history) and a loss-curve PNG. [`losses`] holds the loss terms,
//! [`schedule`] the learning rate and the optimiser, [`trainer`] the loop; every random draw
//! derives from `(seed, step)`, so a run, and a resumed run, are deterministic.

pub mod losses;
mod plot;
pub mod schedule;
pub mod trainer;

pub use losses::{
    CenternessNorm, LossConfig, LossTerms, LossWeights, Losses, OccupancyLoss, compute_losses,
};
pub use plot::save_loss_curve;
pub use schedule::{AdamW, AdamWParams, LrSchedule};
pub use trainer::{
    CheckpointPaths, Sample, StepReport, TrainConfig, TrainError, Trainer, TrainingData,
    set_num_threads,
};
