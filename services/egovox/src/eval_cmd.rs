//! `egovox eval`: the EFM3D benchmark metrics of files, through egovox-metrics.
//!
//! * `egovox eval obbs --pred P.csv --gt G.csv [--taxonomy T.csv] [--json]`: 3D detection mAP of
//!   efm3d OBB CSVs (one group per shared timestamp, or one group for scene-level files with one
//!   timestamp); classes are `sem_id`s named by the files (efm3d's rule) or by `--taxonomy`.
//! * `egovox eval mesh --pred P.ply --gt G.ply [--samples N] [--seed S] [--distance exact|efm3d]
//!   [--json]`: accuracy, completeness, precision/recall at 5 cm and 1 cm and F-score of two
//!   meshes (metres), with exact distances or efm3d's approximation; the output names which.
//!
//! * `egovox eval snippets --config C --model M --data DIR [--count N] [--per-scene K]
//!   [--no-points] [--no-free-space] [--json]`: snippet-level detection mAP of a cpu EVL model
//!   on the `scene_*` folders of DIR (e.g. `egovox sim --split val`).
//!
//! `--json` prints one line of stable JSON; without it, a table.

use std::path::PathBuf;

use anyhow::Context;
use egovox_metrics::{
    DEFAULT_SURFACE_SAMPLES, DetectionEvalConfig, SurfaceDistance, SurfaceEvalConfig, Taxonomy,
    evaluate_obb_files, evaluate_ply_files, surface_json, surface_table,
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
        /// GT boxes (gt_obbs.csv or gt_scene_obbs.csv; `prob` -1 allowed).
        #[arg(long)]
        gt: PathBuf,
        /// Check every row's `sem_id` and `name` against efm3d's taxonomy CSV (`sem_name,sem_id`,
        /// e.g. ase_sem_name_to_id.csv); default: the classes the two files name (one name per
        /// sem_id, a conflict is an error).
        #[arg(long)]
        taxonomy: Option<PathBuf>,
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
        /// Sample-to-mesh distance: `exact` (closest point of the surface) or `efm3d` (efm3d's
        /// eval.py: plane distance of the nearest triangle a sample projects into, else the
        /// nearest vertex; efm3d samples 1000 points per mesh).
        #[arg(long, default_value = "exact")]
        distance: SurfaceDistance,
        /// Print one line of JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Snippet-level detection mAP of a cpu EVL model on scene folders.
    Snippets {
        /// Model config (e.g. crates/evl/configs/cpu.json).
        #[arg(long)]
        config: PathBuf,
        /// Model weights (safetensors).
        #[arg(long)]
        model: PathBuf,
        /// Folder whose `scene_*` sub-folders are evaluated (e.g. `egovox sim --split val`).
        #[arg(long)]
        data: PathBuf,
        /// Evaluate only the first N scenes (name order).
        #[arg(long)]
        count: Option<usize>,
        /// Snippets per scene, evenly spaced.
        #[arg(long, default_value_t = 10)]
        per_scene: usize,
        /// Zero the semi-dense point mask (input ablation).
        #[arg(long)]
        no_points: bool,
        /// Zero the free-space mask (input ablation).
        #[arg(long)]
        no_free_space: bool,
        /// Detection threshold (default: the model config's).
        #[arg(long)]
        det_thresh: Option<f32>,
        /// Print one line of JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// Runs `egovox eval snippets`.
#[allow(clippy::too_many_arguments)]
fn eval_snippets(
    config: &std::path::Path,
    model: &std::path::Path,
    data: &std::path::Path,
    count: Option<usize>,
    per_scene: usize,
    (no_points, no_free_space): (bool, bool),
    det_thresh: Option<f32>,
    json: bool,
) -> anyhow::Result<()> {
    use egovox_evl::cpu::{CpuEvl, InputAblation};
    use egovox_train::eval::{SnippetEvalConfig, evaluate_snippets};
    let cfg = egovox_evl::config::EvlConfig::load(config)
        .with_context(|| format!("loading the model config {}", config.display()))?;
    let mut net = CpuEvl::new(&cfg, 0).context("building the model")?;
    if let Some(t) = det_thresh {
        net.set_det_thresh(t);
    }
    net.load(model)
        .with_context(|| format!("loading the weights {}", model.display()))?;
    net.set_inference(true);
    let mut scenes = egovox_train::train::TrainingData::open(data)
        .with_context(|| format!("opening the scenes in {}", data.display()))?
        .scenes;
    if let Some(n) = count {
        scenes.truncate(n);
    }
    let ecfg = SnippetEvalConfig {
        snippets_per_scene: per_scene,
        ablation: InputAblation {
            no_points,
            no_free_space,
        },
        ..SnippetEvalConfig::default()
    };
    let r = evaluate_snippets(&net, &scenes, &ecfg).context("evaluating snippets")?;
    let summary = egovox_metrics::DetectionSummary::new(&r.metrics, &egovox_metrics::ASE_CLASSES);
    if json {
        println!("{}", summary.to_json());
    } else {
        print!("{}", summary.to_table());
        println!(
            "scenes {}, snippets {}, GT boxes {}, detections {}, forward {:.0} ms per snippet",
            scenes.len(),
            r.snippets,
            r.num_gt,
            r.num_detections,
            1e3 * r.mean_forward_s
        );
    }
    Ok(())
}

/// Runs `egovox eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    match args.what {
        EvalCommand::Snippets {
            config,
            model,
            data,
            count,
            per_scene,
            no_points,
            no_free_space,
            det_thresh,
            json,
        } => eval_snippets(
            &config,
            &model,
            &data,
            count,
            per_scene,
            (no_points, no_free_space),
            det_thresh,
            json,
        )?,
        EvalCommand::Obbs {
            pred,
            gt,
            taxonomy,
            json,
        } => {
            let taxonomy = taxonomy
                .map(|t| {
                    Taxonomy::read_csv(&t)
                        .with_context(|| format!("reading the taxonomy {}", t.display()))
                })
                .transpose()?;
            let r = evaluate_obb_files(
                &pred,
                &gt,
                &DetectionEvalConfig::default(),
                taxonomy.as_ref(),
            )
            .with_context(|| format!("evaluating {} against {}", pred.display(), gt.display()))?;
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
            distance,
            json,
        } => {
            let config = SurfaceEvalConfig {
                samples,
                seed,
                distance,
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
