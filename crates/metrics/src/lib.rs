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

pub mod bvh;
pub mod detection;
pub mod error;
pub mod io;
pub mod plot;
pub mod report;
pub mod surface;

pub use bvh::{ClosestPoint, TriangleBvh, closest_point_on_triangle};
pub use detection::{
    ClassMetrics, DEFAULT_MAX_DETECTIONS, DEFAULT_PR_IOU, DEFAULT_RECALL_POINTS, Detection,
    DetectionCap, DetectionEvalConfig, DetectionMetrics, EvalGroup, GroundTruth, GroupMatches,
    MatchPool, PrCurve, evaluate_detections, evaluate_sequence, linspace, match_group,
    pool_matches,
};
pub use error::MetricsError;
pub use io::{BoxRecord, PairedGroups, pair_by_time, read_obb_boxes, read_ply_mesh};
pub use report::{ClassSummary, DetectionSummary, surface_json, surface_table};
pub use surface::{
    DEFAULT_SURFACE_SAMPLES, SurfaceEvalConfig, SurfaceEvaluation, SurfaceMetrics, TriMesh,
    distances_to_surface, evaluate_surface, sample_surface, surface_metrics,
};

/// The ASE class names by `sem_id`, the default taxonomy of the box readers.
pub use egovox_proto::taxonomy::ASE_CLASSES;

/// Result of [`evaluate_obb_files`].
#[derive(Debug, Clone, PartialEq)]
pub struct ObbFileEvaluation {
    /// The metrics.
    pub metrics: DetectionMetrics,
    /// The JSON-ready summary (ASE class names).
    pub summary: DetectionSummary,
    /// Prediction timestamps without GT, skipped.
    pub pred_only_times: Vec<i64>,
    /// GT timestamps without predictions, skipped.
    pub gt_only_times: Vec<i64>,
}

/// Evaluates an efm3d prediction OBB CSV against a GT one (ASE taxonomy): one group per shared
/// timestamp, or one group when each file holds a single timestamp (scene level).
pub fn evaluate_obb_files(
    pred: &std::path::Path,
    gt: &std::path::Path,
    config: &DetectionEvalConfig,
) -> Result<ObbFileEvaluation, MetricsError> {
    let pred_boxes = read_obb_boxes(pred, &ASE_CLASSES)?;
    let gt_boxes = read_obb_boxes(gt, &ASE_CLASSES)?;
    let paired = pair_by_time(&pred_boxes, &gt_boxes);
    let groups: Vec<EvalGroup> = paired.groups.into_iter().map(|(_, g)| g).collect();
    let metrics = evaluate_detections(&groups, config)?;
    let summary = DetectionSummary::new(&metrics, &ASE_CLASSES);
    Ok(ObbFileEvaluation {
        metrics,
        summary,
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
