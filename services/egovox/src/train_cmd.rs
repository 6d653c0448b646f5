//! `egovox train`: trains the cpu EVL model on a folder of simulated scenes.
//!
//! `egovox train --config crates/evl/configs/cpu.json --data DIR --out models/NAME.safetensors
//! [--steps N] [--resume] [--seed S] [--threads T]` samples snippets from every `DIR/scene_*`,
//! shows a progress bar with the loss terms and ETA, writes a checkpoint
//! (`NAME.ckpt.safetensors` + `NAME.ckpt.json`) and the loss curve (`NAME.loss.png`) every
//! `--checkpoint-every` steps, and the model at `--out` when done. `--no-points` /
//! `--no-free-space` train without that input mask (the paper's ablations). `--resume` continues from
//! the checkpoint next to `--out` with the same seed, exactly as an uninterrupted run.

use std::path::PathBuf;

use anyhow::{Context, bail};
use egovox_evl::config::EvlConfig;
use egovox_evl::cpu::CpuEvl;
use egovox_train::train::{
    CheckpointPaths, LossConfig, TrainConfig, Trainer, TrainingData, set_num_threads,
};

/// Flags of `egovox train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Model config (a `small_cnn` encoder, e.g. crates/evl/configs/cpu.json).
    #[arg(long)]
    pub config: PathBuf,
    /// Folder whose `scene_*` sub-folders are the training scenes (`egovox sim --split train`).
    #[arg(long)]
    pub data: PathBuf,
    /// Output model file (safetensors); checkpoint and loss curve are written beside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Total optimiser steps (the learning-rate schedule spans them).
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
    /// Continue from the checkpoint beside --out.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many steps of the --steps schedule (as an interrupted run would; the
    /// checkpoint allows --resume), e.g. to compare runs at equal steps.
    #[arg(long)]
    pub stop_after: Option<usize>,
    /// Seed of the initialisation, the sampling and the augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Peak learning rate (released EVL: 2e-4).
    #[arg(long, default_value_t = 2e-4)]
    pub lr: f64,
    /// Linear warm-up steps.
    #[arg(long, default_value_t = 50)]
    pub warmup: usize,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 100)]
    pub checkpoint_every: usize,
    /// Frames per snippet.
    #[arg(long, default_value_t = 10)]
    pub frames: usize,
    /// Train without photometric and world-motion augmentation.
    #[arg(long)]
    pub no_augment: bool,
    /// Train without the semi-dense point mask (zeroed in every step; evaluate the model with
    /// `egovox eval snippets --no-points`), the paper's input ablation.
    #[arg(long)]
    pub no_points: bool,
    /// Train without the free-space mask (evaluate with `--no-free-space`).
    #[arg(long)]
    pub no_free_space: bool,
    /// Loss weights and normalisation (JSON, e.g. crates/evl/configs/loss-cpu.json); the
    /// released EVL losses when absent.
    #[arg(long)]
    pub loss: Option<PathBuf>,
}

/// Runs `egovox train`.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    if let Some(t) = args.threads {
        if t == 0 {
            bail!("--threads must be at least 1");
        }
        set_num_threads(t).context("--threads")?;
    }
    let cfg = EvlConfig::load(&args.config)
        .with_context(|| format!("loading the model config {}", args.config.display()))?;
    let model = CpuEvl::new(&cfg, args.seed).context("building the model")?;
    let loss = match &args.loss {
        Some(p) => LossConfig::load(p)
            .map_err(anyhow::Error::msg)
            .context("--loss")?,
        None => LossConfig::default(),
    };
    let tc = TrainConfig {
        loss,
        steps: args.steps,
        base_lr: args.lr,
        warmup_steps: args.warmup,
        seed: args.seed,
        t_frames: args.frames,
        checkpoint_every: args.checkpoint_every,
        augment: !args.no_augment,
        ablation: egovox_evl::cpu::InputAblation {
            no_points: args.no_points,
            no_free_space: args.no_free_space,
        },
        ..TrainConfig::default()
    };
    let data = TrainingData::open(&args.data)
        .with_context(|| format!("opening the training scenes in {}", args.data.display()))?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the output folder {}", dir.display()))?;
    }
    let paths = CheckpointPaths::new(&args.out);
    let mut trainer = Trainer::new(model, tc).context("setting up training")?;
    if args.resume {
        trainer
            .resume(&paths)
            .context("resuming from the checkpoint")?;
        tracing::info!(step = trainer.step, path = %paths.tensors.display(), "resumed");
    }
    tracing::info!(
        model = %cfg.name,
        parameters = trainer.model.num_parameters(),
        scenes = data.scenes.len(),
        steps = args.steps,
        "training"
    );
    let stop = args.stop_after.unwrap_or(args.steps);
    trainer
        .run_until(&data, &paths, stop, true)
        .context("training")?;
    let last = trainer.history.last().copied().unwrap_or_default();
    println!(
        "trained {} steps, final loss {:.4}; model {}, loss curve {}",
        trainer.step,
        last.total,
        paths.model.display(),
        paths.loss_png.display()
    );
    Ok(())
}
