//! `egovox eval`: the EFM3D benchmark metrics of files, through egovox-metrics.
//!
//! * `egovox eval obbs --pred P.csv --gt G.csv [--json]`: 3D detection mAP of efm3d OBB CSVs
//!   (one group per shared timestamp, or one group for scene-level files with one timestamp).
//! * `egovox eval mesh --pred P.ply --gt G.ply [--samples N] [--seed S] [--json]`: accuracy,
//!   completeness, precision/recall at 5 cm and 1 cm and F-score of two meshes (metres).
//!
//! `--json` prints one line of stable JSON; without it, a table.

use std::path::PathBuf;

use anyhow::Context;
use egovox_metrics::{
    DEFAULT_SURFACE_SAMPLES, DetectionEvalConfig, SurfaceEvalConfig, evaluate_obb_files,
    evaluate_ply_files, surface_json, surface_table,
};

/// Flags of `egovox eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    #[command(subcommand)]
    pub what: EvalCommand,
}

/// What to evaluate.
#[derive(clap::Subcommand, Debug)]
pub enum EvalCommand {
    /// 3D detection mAP of predicted boxes against GT boxes (efm3d OBB CSV files).
    Obbs {
        /// Predicted boxes (snippet_obbs.csv or tracked_scene_obbs.csv).
        #[arg(long)]
        pred: PathBuf,
        /// GT boxes (gt_obbs.csv or gt_scene_obbs.csv).
        #[arg(long)]
        gt: PathBuf,
        /// Print one line of JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Surface metrics of a predicted mesh against the GT mesh (PLY files).
    Mesh {
        /// Predicted mesh.
        #[arg(long)]
        pred: PathBuf,
        /// GT mesh.
        #[arg(long)]
        gt: PathBuf,
        /// Points sampled on each mesh.
        #[arg(long, default_value_t = DEFAULT_SURFACE_SAMPLES)]
        samples: usize,
        /// Seed of the sampling.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print one line of JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// Runs `egovox eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    match args.what {
        EvalCommand::Obbs { pred, gt, json } => {
            let r = evaluate_obb_files(&pred, &gt, &DetectionEvalConfig::default()).with_context(
                || format!("evaluating {} against {}", pred.display(), gt.display()),
            )?;
            if !r.pred_only_times.is_empty() || !r.gt_only_times.is_empty() {
                tracing::warn!(
                    pred_only = r.pred_only_times.len(),
                    gt_only = r.gt_only_times.len(),
                    "timestamps present in only one file were skipped"
                );
            }
            if json {
                println!("{}", r.summary.to_json());
            } else {
                print!("{}", r.summary.to_table());
                println!("groups evaluated: {}", r.metrics.num_groups);
            }
        }
        EvalCommand::Mesh {
            pred,
            gt,
            samples,
            seed,
            json,
        } => {
            let config = SurfaceEvalConfig {
                samples,
                seed,
                ..Default::default()
            };
            let e = evaluate_ply_files(&pred, &gt, &config).with_context(|| {
                format!("evaluating {} against {}", pred.display(), gt.display())
            })?;
            if json {
                println!("{}", surface_json(&e.metrics));
            } else {
                print!("{}", surface_table(&e.metrics));
            }
        }
    }
    Ok(())
}
