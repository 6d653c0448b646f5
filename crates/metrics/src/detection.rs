//! 3D detection average precision in the Omni3D / Cube R-CNN convention that EFM3D reports
//! (REFERENCE.md section 6): COCO's 101-point interpolated AP, IoU thresholds 0.05:0.05:0.50,
//! exact oriented-box 3D IoU, at most 220 detections, mean over the classes present in the GT.
//!
//! Evaluation works on groups of (detections, ground truth): one group per snippet for
//! snippet-level results (each snippet against the boxes visible in it), or a single group for
//! sequence-level results. Within a group and class, detections are matched greedily in
//! descending score to the unmatched GT box of highest IoU (IoU >= threshold), each GT at most
//! once, as in COCO. Matches are then pooled over all groups per class, sorted by score, and
//! turned into a precision/recall curve.
//!
//! Two choices differ from pycocotools only on exact ties: a detection whose best IoU is shared by
//! several GT boxes takes the one listed first (pycocotools takes the last), and equal scores keep
//! the input order (group order, then order within the group), which is pycocotools' mergesort.

use std::collections::BTreeMap;

use egovox_geom::{Obb, iou_3d};
use rayon::prelude::*;

use crate::error::MetricsError;

/// Detections kept per group by default (efm3d: "220 is sufficient for ASE scenes").
pub const DEFAULT_MAX_DETECTIONS: usize = 220;

/// Number of recall points of COCO's interpolated AP.
pub const DEFAULT_RECALL_POINTS: usize = 101;

/// IoU threshold of the reported precision and recall (efm3d's `--iou` default).
pub const DEFAULT_PR_IOU: f64 = 0.2;

/// A predicted box with its class and detection probability.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// The box in the evaluation frame (world or snippet).
    pub obb: Obb,
    /// Class index (e.g. the ASE `sem_id`).
    pub class_id: u32,
    /// Detection probability; higher is matched first.
    pub score: f64,
}

/// A ground-truth box with its class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruth {
    /// The box in the same frame as the detections it is compared with.
    pub obb: Obb,
    /// Class index.
    pub class_id: u32,
}

/// The detections of one snippet (or sequence) and the GT boxes they are judged against.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvalGroup {
    /// Predicted boxes, in any order.
    pub detections: Vec<Detection>,
    /// GT boxes (for snippets: those visible in the snippet).
    pub ground_truth: Vec<GroundTruth>,
}

/// What the detection cap of [`DetectionEvalConfig::max_detections`] counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectionCap {
    /// The highest-scoring `max_detections` of each class in each group (pycocotools and the
    /// torchmetrics code efm3d uses apply `maxDets` per image and category).
    PerClass,
    /// The highest-scoring `max_detections` of each group, all classes together.
    PerGroup,
}

/// Settings of [`evaluate_detections`].
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionEvalConfig {
    /// IoU thresholds whose APs are averaged (default 0.05, 0.10, ..., 0.50).
    pub iou_thresholds: Vec<f64>,
    /// Recall points of the interpolated AP (default 101: 0, 0.01, ..., 1).
    pub recall_points: usize,
    /// Most detections evaluated (default 220), highest score first.
    pub max_detections: usize,
    /// Whether the cap counts per class or per group (default per class, as the released code).
    pub cap: DetectionCap,
    /// IoU threshold of the reported precision and recall (default 0.2).
    pub pr_iou: f64,
}

impl Default for DetectionEvalConfig {
    fn default() -> Self {
        Self {
            iou_thresholds: linspace(0.05, 0.5, 10),
            recall_points: DEFAULT_RECALL_POINTS,
            max_detections: DEFAULT_MAX_DETECTIONS,
            cap: DetectionCap::PerClass,
            pr_iou: DEFAULT_PR_IOU,
        }
    }
}

impl DetectionEvalConfig {
    fn validate(&self) -> Result<(), MetricsError> {
        if self.iou_thresholds.is_empty() {
            return Err(MetricsError::Config("no IoU thresholds".into()));
        }
        for &t in self.iou_thresholds.iter().chain([&self.pr_iou]) {
            if !(0.0..=1.0).contains(&t) {
                return Err(MetricsError::Config(format!(
                    "IoU threshold {t} is not in [0, 1]"
                )));
            }
        }
        if self.recall_points < 2 {
            return Err(MetricsError::Config(format!(
                "recall_points must be at least 2, got {}",
                self.recall_points
            )));
        }
        if self.max_detections == 0 {
            return Err(MetricsError::Config(
                "max_detections must be at least 1".into(),
            ));
        }
        Ok(())
    }
}

/// `n` evenly spaced values from `start` to `stop` inclusive, computed as numpy's `linspace`
/// does (`start + i * step`, last value exactly `stop`), so thresholds compare bit for bit with
/// pycocotools' `recThrs` and Omni3D's IoU thresholds.
pub fn linspace(start: f64, stop: f64, n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![start],
        _ => {
            let step = (stop - start) / (n - 1) as f64;
            let mut v: Vec<f64> = (0..n).map(|i| i as f64 * step + start).collect();
            v[n - 1] = stop;
            v
        }
    }
}

/// A precision/recall curve of one class at one IoU threshold, for plotting.
#[derive(Debug, Clone, PartialEq)]
pub struct PrCurve {
    /// The IoU threshold.
    pub iou_threshold: f64,
    /// Scores of the pooled detections, descending.
    pub scores: Vec<f64>,
    /// Recall after each detection.
    pub recall: Vec<f64>,
    /// Precision after each detection (raw, before COCO's monotone envelope).
    pub precision: Vec<f64>,
    /// Interpolated precision at each recall threshold (`recall_thresholds` of the metrics);
    /// its mean is the AP.
    pub interpolated: Vec<f64>,
}

/// Results of one class.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassMetrics {
    /// Class index.
    pub class_id: u32,
    /// GT boxes of the class over all groups.
    pub num_gt: usize,
    /// Detections of the class evaluated over all groups (after the cap).
    pub num_pred: usize,
    /// AP at each IoU threshold; empty when the class has no GT (it is then ignored).
    pub ap_per_iou: Vec<f64>,
    /// Mean of `ap_per_iou`; `None` when the class has no GT.
    pub ap: Option<f64>,
    /// One curve per IoU threshold; empty when the class has no GT.
    pub curves: Vec<PrCurve>,
    /// True positives at the precision/recall IoU threshold.
    pub true_positives_pr_iou: usize,
}

/// Results of [`evaluate_detections`].
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionMetrics {
    /// The IoU thresholds, in the order of every `ap_per_iou`.
    pub iou_thresholds: Vec<f64>,
    /// The recall thresholds of the interpolation (0, 0.01, ..., 1 by default).
    pub recall_thresholds: Vec<f64>,
    /// Mean AP over IoU thresholds and over classes with GT; `None` when no class has GT.
    pub map: Option<f64>,
    /// Mean over classes of the AP at IoU 0.25 (`None` without GT or without that threshold).
    pub map_25: Option<f64>,
    /// Mean over classes of the AP at IoU 0.5.
    pub map_50: Option<f64>,
    /// The IoU threshold of `precision` and `recall`.
    pub pr_iou: f64,
    /// True positives / evaluated detections, all classes pooled; `None` without detections.
    pub precision: Option<f64>,
    /// True positives / GT boxes, all classes pooled; `None` without GT.
    pub recall: Option<f64>,
    /// Groups evaluated.
    pub num_groups: usize,
    /// Every class seen in detections or GT, by class index.
    pub per_class: BTreeMap<u32, ClassMetrics>,
}

impl DetectionMetrics {
    /// Mean over classes with GT of the AP at the IoU threshold `iou` (within 1e-9), if it is
    /// one of the thresholds.
    pub fn map_at(&self, iou: f64) -> Option<f64> {
        let k = self
            .iou_thresholds
            .iter()
            .position(|t| (t - iou).abs() < 1e-9)?;
        mean(
            self.per_class
                .values()
                .filter_map(|c| c.ap_per_iou.get(k).copied()),
        )
    }
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for v in values {
        sum += v;
        n += 1;
    }
    (n > 0).then(|| sum / n as f64)
}

/// Sequence-level evaluation: all detections of a sequence against its GT (one group).
pub fn evaluate_sequence(
    detections: &[Detection],
    ground_truth: &[GroundTruth],
    config: &DetectionEvalConfig,
) -> Result<DetectionMetrics, MetricsError> {
    let group = EvalGroup {
        detections: detections.to_vec(),
        ground_truth: ground_truth.to_vec(),
    };
    evaluate_detections(std::slice::from_ref(&group), config)
}

/// The matches of one class within one group.
#[derive(Debug, Clone)]
struct ClassGroupMatches {
    class_id: u32,
    /// Scores of the evaluated detections, descending.
    scores: Vec<f64>,
    /// `tp[k][d]`: whether detection `d` matched a GT at threshold `k` (the last entry is the
    /// precision/recall threshold).
    tp: Vec<Vec<bool>>,
    num_gt: usize,
}

/// The matches of one group's detections to its GT at every IoU threshold: the costly part of
/// an evaluation (the 3D IoUs), made once per group. [`pool_matches`] turns any number of them
/// into metrics, so a running evaluation adds a group without redoing the ones before.
#[derive(Debug, Clone)]
pub struct GroupMatches {
    /// Per class present in the group (detections or GT), in class order.
    classes: Vec<ClassGroupMatches>,
}

/// Matches one group (validated first; `index` names it in errors).
pub fn match_group(
    group: &EvalGroup,
    index: usize,
    config: &DetectionEvalConfig,
) -> Result<GroupMatches, MetricsError> {
    config.validate()?;
    validate_group(group, index)?;
    Ok(match_valid_group(group, config))
}

fn match_valid_group(group: &EvalGroup, config: &DetectionEvalConfig) -> GroupMatches {
    let mut thresholds = config.iou_thresholds.clone();
    thresholds.push(config.pr_iou);
    let mut per_class: BTreeMap<u32, (Vec<usize>, Vec<usize>)> = BTreeMap::new();
    for d in capped_order(group, config) {
        per_class
            .entry(group.detections[d].class_id)
            .or_default()
            .0
            .push(d);
    }
    for (i, gt) in group.ground_truth.iter().enumerate() {
        per_class.entry(gt.class_id).or_default().1.push(i);
    }
    let classes = per_class
        .into_iter()
        .map(|(class_id, (dets, gts))| {
            let ious: Vec<Vec<f64>> = dets
                .iter()
                .map(|&d| {
                    gts.iter()
                        .map(|&i| iou_3d(&group.detections[d].obb, &group.ground_truth[i].obb))
                        .collect()
                })
                .collect();
            ClassGroupMatches {
                class_id,
                scores: dets.iter().map(|&d| group.detections[d].score).collect(),
                tp: thresholds
                    .iter()
                    .map(|&t| greedy_match(&ious, gts.len(), t))
                    .collect(),
                num_gt: gts.len(),
            }
        })
        .collect();
    GroupMatches { classes }
}

/// Evaluates groups of detections against their GT and pools the matches over groups.
pub fn evaluate_detections(
    groups: &[EvalGroup],
    config: &DetectionEvalConfig,
) -> Result<DetectionMetrics, MetricsError> {
    config.validate()?;
    validate_groups(groups)?;
    // Groups are independent: matched in parallel, collected in group order (results do not
    // depend on the thread count).
    let matches: Vec<GroupMatches> = groups
        .par_iter()
        .map(|g| match_valid_group(g, config))
        .collect();
    pool_matches(&matches, config)
}

/// The metrics of matched groups, pooled in the order given (what [`evaluate_detections`]
/// computes for the same groups).
pub fn pool_matches(
    groups: &[GroupMatches],
    config: &DetectionEvalConfig,
) -> Result<DetectionMetrics, MetricsError> {
    let mut pool = MatchPool::default();
    for g in groups {
        pool.add(g)?;
    }
    pool.metrics(config)
}

/// Matched groups pooled class by class, in the order they were added: every evaluated
/// detection's score and whether it matched at each IoU threshold, and each class's GT count.
/// This is all the metrics of the groups need, so a running evaluation adds each group's
/// [`GroupMatches`] as it comes and keeps about 20 bytes per detection, not the groups.
#[derive(Debug, Clone, Default)]
pub struct MatchPool {
    /// IoU thresholds of the matches (with the precision/recall one last), once one was added.
    thresholds: Option<usize>,
    classes: BTreeMap<u32, PooledClass>,
    groups: usize,
}

/// One class of a [`MatchPool`].
#[derive(Debug, Clone, Default)]
struct PooledClass {
    /// Scores in the order added: group order, descending within a group.
    scores: Vec<f64>,
    /// `tp[k][i]`: whether detection `i` matched a GT at threshold `k`.
    tp: Vec<Vec<bool>>,
    num_gt: usize,
}

impl MatchPool {
    /// Adds one group's matches; matches made with another number of IoU thresholds than the
    /// groups before are refused.
    pub fn add(&mut self, group: &GroupMatches) -> Result<(), MetricsError> {
        let mut thresholds = self.thresholds;
        for m in &group.classes {
            if let Some(n) = thresholds
                && m.tp.len() != n
            {
                return Err(MetricsError::Config(format!(
                    "matches made with {} IoU thresholds pooled with matches made with {}",
                    m.tp.len().saturating_sub(1),
                    n.saturating_sub(1)
                )));
            }
            thresholds = Some(m.tp.len());
        }
        self.thresholds = thresholds;
        for m in &group.classes {
            let c = self.classes.entry(m.class_id).or_default();
            if c.tp.is_empty() {
                c.tp = vec![Vec::new(); m.tp.len()];
            }
            c.scores.extend_from_slice(&m.scores);
            for (pooled, tp) in c.tp.iter_mut().zip(&m.tp) {
                pooled.extend_from_slice(tp);
            }
            c.num_gt += m.num_gt;
        }
        self.groups += 1;
        Ok(())
    }

    /// Groups added so far.
    pub fn groups(&self) -> usize {
        self.groups
    }

    /// Detections held (all classes).
    pub fn detections(&self) -> usize {
        self.classes.values().map(|c| c.scores.len()).sum()
    }

    /// The metrics of the groups added so far.
    pub fn metrics(&self, config: &DetectionEvalConfig) -> Result<DetectionMetrics, MetricsError> {
        config.validate()?;
        let recall_thresholds = linspace(0.0, 1.0, config.recall_points);
        let n_thr = config.iou_thresholds.len();
        if let Some(n) = self.thresholds
            && n != n_thr + 1
        {
            return Err(MetricsError::Config(format!(
                "matches made with {} IoU thresholds pooled with a config of {}",
                n.saturating_sub(1),
                n_thr
            )));
        }
        let (mut total_tp, mut total_det, mut total_gt) = (0usize, 0usize, 0usize);
        let mut per_class = BTreeMap::new();
        for (&class_id, c) in &self.classes {
            // A stable sort by descending score: equal scores keep the group order, as
            // pycocotools' mergesort does.
            let mut order: Vec<usize> = (0..c.scores.len()).collect();
            order.sort_by(|&a, &b| c.scores[b].total_cmp(&c.scores[a]));
            let num_pred = order.len();
            let tp_pr = c.tp[n_thr].iter().filter(|&&t| t).count();
            total_tp += tp_pr;
            total_det += num_pred;
            total_gt += c.num_gt;
            let mut curves = Vec::new();
            let mut ap_per_iou = Vec::new();
            if c.num_gt > 0 {
                let scores: Vec<f64> = order.iter().map(|&i| c.scores[i]).collect();
                for (k, &t) in config.iou_thresholds.iter().enumerate() {
                    let tp: Vec<bool> = order.iter().map(|&i| c.tp[k][i]).collect();
                    let curve = pr_curve(t, scores.clone(), &tp, c.num_gt, &recall_thresholds);
                    ap_per_iou.push(mean(curve.interpolated.iter().copied()).unwrap_or(0.0));
                    curves.push(curve);
                }
            }
            let ap = mean(ap_per_iou.iter().copied());
            per_class.insert(
                class_id,
                ClassMetrics {
                    class_id,
                    num_gt: c.num_gt,
                    num_pred,
                    ap_per_iou,
                    ap,
                    curves,
                    true_positives_pr_iou: tp_pr,
                },
            );
        }

        let mut metrics = DetectionMetrics {
            iou_thresholds: config.iou_thresholds.clone(),
            recall_thresholds,
            map: mean(per_class.values().filter_map(|c| c.ap)),
            map_25: None,
            map_50: None,
            pr_iou: config.pr_iou,
            precision: (total_det > 0).then(|| total_tp as f64 / total_det as f64),
            recall: (total_gt > 0).then(|| total_tp as f64 / total_gt as f64),
            num_groups: self.groups,
            per_class,
        };
        metrics.map_25 = metrics.map_at(0.25);
        metrics.map_50 = metrics.map_at(0.5);
        Ok(metrics)
    }
}

fn validate_groups(groups: &[EvalGroup]) -> Result<(), MetricsError> {
    for (g, group) in groups.iter().enumerate() {
        validate_group(group, g)?;
    }
    Ok(())
}

fn validate_group(group: &EvalGroup, g: usize) -> Result<(), MetricsError> {
    {
        for (d, det) in group.detections.iter().enumerate() {
            let what = || format!("detection {d} of group {g}");
            det.obb.validate().map_err(|e| MetricsError::InvalidBox {
                what: what(),
                detail: e.to_string(),
            })?;
            if !det.score.is_finite() {
                return Err(MetricsError::InvalidBox {
                    what: what(),
                    detail: format!("score {} is not finite", det.score),
                });
            }
        }
        for (i, gt) in group.ground_truth.iter().enumerate() {
            gt.obb.validate().map_err(|e| MetricsError::InvalidBox {
                what: format!("GT box {i} of group {g}"),
                detail: e.to_string(),
            })?;
        }
    }
    Ok(())
}

/// Indices of the detections of `group` that are evaluated, in descending score (stable).
fn capped_order(group: &EvalGroup, config: &DetectionEvalConfig) -> Vec<usize> {
    let dets = &group.detections;
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score));
    match config.cap {
        DetectionCap::PerGroup => order.truncate(config.max_detections),
        DetectionCap::PerClass => {
            let mut kept: BTreeMap<u32, usize> = BTreeMap::new();
            order.retain(|&d| {
                let n = kept.entry(dets[d].class_id).or_default();
                *n += 1;
                *n <= config.max_detections
            });
        }
    }
    order
}

/// COCO's greedy matching of detections (rows of `ious`, descending score) to `num_gt` GT boxes:
/// each detection takes the unmatched GT of highest IoU, if that IoU is at least `threshold`.
fn greedy_match(ious: &[Vec<f64>], num_gt: usize, threshold: f64) -> Vec<bool> {
    // pycocotools caps the threshold just below 1 so that IoU 1 thresholds still match.
    let threshold = threshold.min(1.0 - 1e-10);
    let mut gt_taken = vec![false; num_gt];
    ious.iter()
        .map(|row| {
            let mut best: Option<(usize, f64)> = None;
            for (i, &iou) in row.iter().enumerate() {
                if gt_taken[i] || iou < threshold {
                    continue;
                }
                if best.is_none_or(|(_, b)| iou > b) {
                    best = Some((i, iou));
                }
            }
            if let Some((i, _)) = best {
                gt_taken[i] = true;
            }
            best.is_some()
        })
        .collect()
}

/// Precision/recall of pooled detections (descending score) and COCO's interpolated precision
/// at each recall threshold: the precision envelope (max over higher recalls) sampled at the
/// first detection whose recall reaches the threshold, 0 past the last.
fn pr_curve(
    iou_threshold: f64,
    scores: Vec<f64>,
    tp: &[bool],
    num_gt: usize,
    recall_thresholds: &[f64],
) -> PrCurve {
    let (mut n_tp, mut n_fp) = (0usize, 0usize);
    let mut recall = Vec::with_capacity(tp.len());
    let mut precision = Vec::with_capacity(tp.len());
    for &t in tp {
        if t {
            n_tp += 1;
        } else {
            n_fp += 1;
        }
        recall.push(n_tp as f64 / num_gt as f64);
        precision.push(n_tp as f64 / (n_tp + n_fp) as f64);
    }
    let mut envelope = precision.clone();
    for i in (0..envelope.len().saturating_sub(1)).rev() {
        envelope[i] = envelope[i].max(envelope[i + 1]);
    }
    let interpolated = recall_thresholds
        .iter()
        .map(|&r| {
            let i = recall.partition_point(|&x| x < r);
            envelope.get(i).copied().unwrap_or(0.0)
        })
        .collect();
    PrCurve {
        iou_threshold,
        scores,
        recall,
        precision,
        interpolated,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn cube(x: f64, class_id: u32) -> GroundTruth {
        GroundTruth {
            obb: Obb::from_center_size_yaw(Vector3::new(x, 0.0, 0.0), Vector3::repeat(1.0), 0.0),
            class_id,
        }
    }

    fn det(x: f64, class_id: u32, score: f64) -> Detection {
        Detection {
            obb: cube(x, class_id).obb,
            class_id,
            score,
        }
    }

    #[test]
    fn pooled_group_matches_equal_the_whole_evaluation() {
        // Groups of varied classes, scores and overlaps; pooling matches made one group at a
        // time (a running evaluation) must give exactly the batch result.
        let groups: Vec<EvalGroup> = (0..7)
            .map(|g| {
                let gx = g as f64 * 0.07;
                EvalGroup {
                    detections: (0..5)
                        .map(|i| det(gx + i as f64 * 0.3, (i % 3) as u32, 0.9 - 0.1 * i as f64))
                        .collect(),
                    ground_truth: (0..4)
                        .map(|i| cube(i as f64 * 0.31, ((i + g) % 3) as u32))
                        .collect(),
                }
            })
            .collect();
        let cfg = DetectionEvalConfig::default();
        let batch = evaluate_detections(&groups, &cfg).unwrap();
        let mut running = Vec::new();
        let mut pool = MatchPool::default();
        for (i, g) in groups.iter().enumerate() {
            let m = match_group(g, i, &cfg).unwrap();
            pool.add(&m).unwrap();
            running.push(m);
            let so_far = pool.metrics(&cfg).unwrap();
            assert_eq!(
                format!("{so_far:?}"),
                format!("{:?}", evaluate_detections(&groups[..=i], &cfg).unwrap())
            );
        }
        assert_eq!(pool.groups(), groups.len());
        assert_eq!(pool.detections(), 5 * groups.len());
        assert_eq!(
            format!("{:?}", pool_matches(&running, &cfg).unwrap()),
            format!("{batch:?}")
        );
        assert!(batch.map.is_some());
        // A bad box is named by its group.
        let mut bad = groups[0].clone();
        bad.detections[0].score = f64::NAN;
        let err = match_group(&bad, 3, &cfg).unwrap_err().to_string();
        assert!(err.contains("detection 0 of group 3"), "{err}");
        // Matches pooled under another threshold set are refused.
        let other = DetectionEvalConfig {
            iou_thresholds: vec![0.25],
            ..Default::default()
        };
        assert!(pool_matches(&running, &other).is_err());
        assert!(pool.metrics(&other).is_err());
        // A pool takes matches of one threshold set only.
        let fewer = match_group(&groups[0], 0, &other).unwrap();
        let err = pool.add(&fewer).unwrap_err().to_string();
        assert!(err.contains("1 IoU thresholds"), "{err}");
        assert_eq!(pool.groups(), groups.len(), "a refused group is not added");
    }

    #[test]
    fn linspace_matches_numpy_values() {
        let r = linspace(0.0, 1.0, 101);
        assert_eq!(r.len(), 101);
        assert_eq!(r[29], 0.29);
        assert_eq!(r[100], 1.0);
        // np.linspace(0.05, 0.5, 10).tolist(), printed by numpy 2.4.
        let numpy = [
            0.05,
            0.1,
            0.15000000000000002,
            0.2,
            0.25,
            0.3,
            0.35000000000000003,
            0.4,
            0.45,
            0.5,
        ];
        assert_eq!(linspace(0.05, 0.5, 10), numpy);
    }

    #[test]
    fn greedy_match_prefers_highest_iou_and_takes_each_gt_once() {
        let ious = vec![vec![0.3, 0.6], vec![0.9, 0.5], vec![0.4, 0.1]];
        assert_eq!(greedy_match(&ious, 2, 0.25), vec![true, true, false]);
        assert_eq!(greedy_match(&ious, 2, 0.7), vec![false, true, false]);
    }

    #[test]
    fn interpolated_precision_uses_envelope() {
        // TP, FP, TP with 2 GT: precision 1, 0.5, 0.667; recall 0.5, 0.5, 1.
        let thr = linspace(0.0, 1.0, 101);
        let c = pr_curve(0.5, vec![3.0, 2.0, 1.0], &[true, false, true], 2, &thr);
        assert_eq!(c.interpolated[0], 1.0);
        assert_eq!(c.interpolated[50], 1.0);
        assert!((c.interpolated[51] - 2.0 / 3.0).abs() < 1e-12);
        assert!((c.interpolated[100] - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn per_group_cap_counts_all_classes() {
        let group = EvalGroup {
            detections: vec![det(0.0, 0, 0.9), det(5.0, 1, 0.8), det(10.0, 2, 0.7)],
            ground_truth: vec![cube(0.0, 0), cube(5.0, 1), cube(10.0, 2)],
        };
        let cfg = DetectionEvalConfig {
            max_detections: 2,
            cap: DetectionCap::PerGroup,
            ..Default::default()
        };
        let m = evaluate_detections(std::slice::from_ref(&group), &cfg).unwrap();
        assert_eq!(m.per_class[&2].num_pred, 0);
        assert_eq!(m.per_class[&2].ap, Some(0.0));
        let m = evaluate_detections(
            &[group],
            &DetectionEvalConfig {
                max_detections: 2,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(m.map, Some(1.0));
    }
}
