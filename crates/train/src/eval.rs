//! Snippet-level 3D detection evaluation of the cpu model on scene folders (EFM3D's per-snippet
//! protocol, REFERENCE section 6).
//!
//! Inputs: a [`CpuEvl`] with its weights, scene folders (`SceneData`), how many snippets per scene
//! and an optional input ablation. For each snippet the model's decoded boxes (voxel frame) are
//! one [`EvalGroup`] with the snippet's visible GT boxes whose centre lies inside the voxel grid
//! (the boxes the model can predict); groups pool into [`DetectionMetrics`] (mAP over IoU
//! 0.05:0.05:0.50, 101-point AP, 220 detections per class and snippet) computed by
//! `egovox-metrics`. Snippet end frames are spread evenly over each scene, so the result is a
//! pure function of the data, the weights and the settings.

use egovox_metrics::detection::{
    DetectionEvalConfig, DetectionMetrics, EvalGroup, GroundTruth, evaluate_detections,
};

use crate::data::{DataError, SceneData, SnippetOptions};
use egovox_evl::cpu::{CpuEvl, CpuEvlError, InputAblation};
use egovox_evl::net3d::detections_from_rows;
use egovox_evl::snippet::VoxelGrid;

/// Settings of [`evaluate_snippets`].
#[derive(Debug, Clone, PartialEq)]
pub struct SnippetEvalConfig {
    /// Snippets per scene, end frames evenly spaced from the first full snippet to the last frame.
    pub snippets_per_scene: usize,
    /// Frames per snippet (EFM3D: 10).
    pub t_frames: usize,
    /// Points kept per frame.
    pub max_points_per_frame: usize,
    /// Inputs removed at inference.
    pub ablation: InputAblation,
    pub metrics: DetectionEvalConfig,
}

impl Default for SnippetEvalConfig {
    fn default() -> Self {
        Self {
            snippets_per_scene: 10,
            t_frames: 10,
            max_points_per_frame: crate::data::DEFAULT_MAX_POINTS_PER_FRAME,
            ablation: InputAblation::default(),
            metrics: DetectionEvalConfig::default(),
        }
    }
}

/// Errors of the evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Model(#[from] CpuEvlError),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Snippet(#[from] egovox_evl::snippet::SnippetError),
    #[error(transparent)]
    Metrics(#[from] egovox_metrics::MetricsError),
    #[error("{0}")]
    Request(String),
}

/// What [`evaluate_snippets`] returns.
#[derive(Debug, Clone)]
pub struct SnippetEvaluation {
    pub metrics: DetectionMetrics,
    /// Snippets evaluated, GT boxes and detections over all of them.
    pub snippets: usize,
    pub num_gt: usize,
    pub num_detections: usize,
    /// Mean forward time per snippet (s).
    pub mean_forward_s: f64,
}

/// End frames of `count` snippets of `t` frames spread evenly over `n` frames.
pub fn snippet_end_frames(n: usize, t: usize, count: usize) -> Vec<usize> {
    if t == 0 || n < t || count == 0 {
        return Vec::new();
    }
    let (lo, hi) = (t - 1, n - 1);
    if count == 1 {
        return vec![hi];
    }
    let mut ends: Vec<usize> = (0..count)
        .map(|i| lo + ((hi - lo) as f64 * i as f64 / (count - 1) as f64).round() as usize)
        .collect();
    ends.dedup();
    ends
}

/// The snippet's visible GT boxes whose centre is inside `grid`, in the voxel frame.
pub fn ground_truth_in_grid(snippet: &crate::data::Snippet, grid: &VoxelGrid) -> Vec<GroundTruth> {
    crate::data::targets::voxel_boxes_of(snippet, grid)
        .into_iter()
        .filter(|b| b.centre_voxel.is_some())
        .map(|b| GroundTruth {
            obb: b.obb,
            class_id: b.sem_id,
        })
        .collect()
}

/// Runs the model on evenly spaced snippets of every scene and evaluates them snippet by snippet.
pub fn evaluate_snippets(
    model: &CpuEvl,
    scenes: &[SceneData],
    cfg: &SnippetEvalConfig,
) -> Result<SnippetEvaluation, EvalError> {
    let opts = SnippetOptions {
        t_frames: cfg.t_frames,
        streams: model.streams(),
        max_points_per_frame: cfg.max_points_per_frame,
        load_depth: false,
    };
    let mut groups = Vec::new();
    let mut forward_s = 0.0;
    for scene in scenes {
        for end in snippet_end_frames(scene.num_frames(), cfg.t_frames, cfg.snippets_per_scene) {
            let snippet = scene.snippet_with(end, &opts)?;
            let grid = VoxelGrid::for_snippet(&snippet, &model.cfg.lifter)?;
            let t0 = std::time::Instant::now();
            let fwd = model.forward_ablated(&snippet, &grid, cfg.ablation)?;
            let (_, dets) = model.decode(&fwd.heads)?;
            forward_s += t0.elapsed().as_secs_f64();
            let dets = dets
                .first()
                .ok_or_else(|| EvalError::Request("the decoder returned no batch item".into()))?;
            groups.push(EvalGroup {
                detections: detections_from_rows(dets),
                ground_truth: ground_truth_in_grid(&snippet, &grid),
            });
        }
    }
    if groups.is_empty() {
        return Err(EvalError::Request(format!(
            "no snippet of {} frames fits the scenes",
            cfg.t_frames
        )));
    }
    let metrics = evaluate_detections(&groups, &cfg.metrics)?;
    Ok(SnippetEvaluation {
        snippets: groups.len(),
        num_gt: groups.iter().map(|g| g.ground_truth.len()).sum(),
        num_detections: groups.iter().map(|g| g.detections.len()).sum(),
        mean_forward_s: forward_s / groups.len() as f64,
        metrics,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn end_frames_are_spread_and_fit() {
        assert_eq!(snippet_end_frames(100, 10, 4), vec![9, 39, 69, 99]);
        assert_eq!(snippet_end_frames(100, 10, 1), vec![99]);
        assert_eq!(snippet_end_frames(5, 10, 3), Vec::<usize>::new());
        // more snippets than end frames: no duplicates
        assert_eq!(snippet_end_frames(11, 10, 5), vec![9, 10]);
    }
}
