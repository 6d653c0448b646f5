//! egovox-metrics: the EFM3D benchmark's numbers.
//!
//! Job: 3D detection mAP (Omni3D / Cube R-CNN style COCO AP over IoU 0.05:0.05:0.50 with exact
//! oriented 3D IoU, snippet- and sequence-level) and surface metrics (accuracy, completeness,
//! precision/recall at 5 cm and 1 cm, F-score, from exact point-to-triangle distances).
//! Inputs: boxes and meshes as values, or efm3d OBB CSV and PLY files. Outputs: metric structs
//! with per-class results and precision/recall curves, and stable JSON or tables of them.
//! It never touches the bus, never logs, and never approximates a distance or an IoU; every
//! result is deterministic (seeded sampling, stable sorts, thread count does not matter).

#![warn(missing_docs)]

pub mod benchmark;
pub mod bvh;
pub mod detection;
pub mod error;
pub mod host;
pub mod io;
pub mod plot;
pub mod report;
pub mod stats;
pub mod streaming;
pub mod surface;

pub use bvh::{ClosestPoint, TriangleBvh, closest_point_on_triangle};
pub use detection::{
    ClassMetrics, DEFAULT_MAX_DETECTIONS, DEFAULT_PR_IOU, DEFAULT_RECALL_POINTS, Detection,
    DetectionCap, DetectionEvalConfig, DetectionMetrics, EvalGroup, GroundTruth, GroupMatches,
    MatchPool, PrCurve, evaluate_detections, evaluate_sequence, linspace, match_group,
    pool_matches,
};
pub use error::MetricsError;
pub use io::{BoxRecord, PairedGroups, Taxonomy, pair_by_time, read_obb_boxes, read_ply_mesh};
pub use report::{
    ClassSummary, DetectionReport, DetectionSummary, LatencySummary, Report, Runtime,
    SnippetGroundTruth, surface_json, surface_table,
};
pub use surface::{
    DEFAULT_SURFACE_SAMPLES, SurfaceDistance, SurfaceEvalConfig, SurfaceEvaluation, SurfaceMetrics,
    TriMesh, distances_to_surface, efm3d_distances, evaluate_surface, points_to_surface,
    sample_surface, surface_metrics,
};

/// The ASE class names by `sem_id`, the default taxonomy of the box readers.
pub use egovox_proto::taxonomy::ASE_CLASSES;

/// Result of [`evaluate_obb_files`].
#[derive(Debug, Clone, PartialEq)]
pub struct ObbFileEvaluation {
    /// The metrics.
    pub metrics: DetectionMetrics,
    /// The JSON-ready summary (class names of the taxonomy used).
    pub summary: DetectionSummary,
    /// The classes: the given taxonomy, else those the two files name.
    pub taxonomy: Taxonomy,
    /// Prediction timestamps without GT, skipped.
    pub pred_only_times: Vec<i64>,
    /// GT timestamps without predictions, skipped.
    pub gt_only_times: Vec<i64>,
}

/// Evaluates an efm3d prediction OBB CSV against a GT one: one group per shared timestamp, or
/// one group when each file holds a single timestamp (scene level). Classes are `sem_id`s; their
/// names come from `taxonomy` (every row checked against it) or, as efm3d does, from the files
/// (one name per `sem_id` across both files, a conflict is an error). GT rows may have `prob`
/// -1; predictions need scores (not all -1).
pub fn evaluate_obb_files(
    pred: &std::path::Path,
    gt: &std::path::Path,
    config: &DetectionEvalConfig,
    taxonomy: Option<&Taxonomy>,
) -> Result<ObbFileEvaluation, MetricsError> {
    let gt_boxes = read_obb_boxes(gt, taxonomy)?;
    let pred_boxes = read_obb_boxes(pred, taxonomy)?;
    if !pred_boxes.is_empty() && pred_boxes.iter().all(|b| !b.has_score()) {
        return Err(MetricsError::NoScores {
            path: pred.to_path_buf(),
        });
    }
    let from_files = Taxonomy::of_records(&[(gt, &gt_boxes), (pred, &pred_boxes)])?;
    let taxonomy = taxonomy.cloned().unwrap_or(from_files);
    let paired = pair_by_time(&pred_boxes, &gt_boxes);
    let groups: Vec<EvalGroup> = paired.groups.into_iter().map(|(_, g)| g).collect();
    let metrics = evaluate_detections(&groups, config)?;
    let names = taxonomy.names_by_id();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let summary = DetectionSummary::new(&metrics, &names);
    Ok(ObbFileEvaluation {
        metrics,
        summary,
        taxonomy,
        pred_only_times: paired.pred_only_times,
        gt_only_times: paired.gt_only_times,
    })
}

/// Reads two PLY meshes and computes the surface metrics.
pub fn evaluate_ply_files(
    pred: &std::path::Path,
    gt: &std::path::Path,
    config: &SurfaceEvalConfig,
) -> Result<SurfaceEvaluation, MetricsError> {
    let pred = read_ply_mesh(pred)?;
    let gt = read_ply_mesh(gt)?;
    evaluate_surface(&pred, &gt, config)
}
