//! The evaluation of a live stream, one message at a time, as the evaluator node runs it.
//!
//! Snippet level (EFM3D's protocol): each snippet's detections against the GT boxes visible in
//! any frame of the snippet (per-frame visibility) whose centre lies inside the snippet's voxel
//! grid, pooled over snippets; without visibility, every GT box in the grid. Each snippet is
//! matched when it comes, against the GT then in force (one that comes before any GT waits for
//! it), and only its detections' scores and matches are kept, so a long run holds about 20 bytes
//! per detection. Sequence level: the last tracked scene against all GT boxes. Surface: the last
//! scene mesh against the GT mesh. [`crate::evaluate_snippets`] is the same snippet protocol
//! offline.

use std::collections::{BTreeMap, HashSet, VecDeque};

use egovox_geom::VoxelGridSpec;

use crate::{
    Detection, DetectionEvalConfig, DetectionMetrics, EvalGroup, GroundTruth, MatchPool,
    MetricsError, SnippetGroundTruth, SurfaceEvalConfig, SurfaceEvaluation, TriMesh,
    evaluate_sequence, evaluate_surface, match_group,
};

/// The GT boxes whose centre lies inside `grid` (the snippet's view).
pub fn gt_in_grid(gt: &[GroundTruth], grid: &VoxelGridSpec) -> Vec<GroundTruth> {
    let t_voxel_world = grid.t_world_voxel.inverse();
    gt.iter()
        .filter(|g| {
            let c = t_voxel_world * nalgebra::Point3::from(g.obb.t_world_object.translation.vector);
            (0..3).all(|k| c[k] >= grid.extent_min[k] && c[k] < grid.extent_max[k])
        })
        .copied()
        .collect()
}

/// Snippets held while no GT has come (matched when it does). A recording sends its GT before
/// its first frame, so a stream that has sent this many snippets without GT has none (a live
/// device); the oldest are then dropped from the evaluation, and counted.
pub const MAX_SNIPPETS_WITHOUT_GT: usize = 1024;

/// How far back (before the newest frame) the per-frame visibility is kept.
const VISIBILITY_HORIZON_NS: i64 = 60_000_000_000;

/// The evaluation of a live stream, fed one message at a time: GT boxes (replaced whenever new
/// GT comes), per-frame visibility, each snippet's detections with the grid they were predicted
/// in, the tracked scene, and the meshes. Snippets are matched as they come and only their
/// matches are kept; the metrics can be read at any time.
pub struct StreamingEvaluation {
    cfg: DetectionEvalConfig,
    /// Snippets added so far (evaluated or not).
    snippets: u64,
    /// The GT boxes in force; `None` until the first GT message.
    gt: Option<Vec<GroundTruth>>,
    /// The instance id of each box of `gt`, in the same order.
    gt_ids: Vec<i64>,
    /// Instances visible per frame time (`gt/visible`); empty for a stream without visibility.
    visible: BTreeMap<i64, Vec<i64>>,
    /// Snippets that came before any GT: detections, the grid they were predicted in and their
    /// window (first and last frame time).
    pending: VecDeque<(Vec<Detection>, VoxelGridSpec, (i64, i64))>,
    /// Every snippet matched so far, each against the GT in force when it came (or, for those
    /// that came before any GT, against the first GT). Holds each detection's score and matches,
    /// not the snippets: memory grows by about 20 bytes per evaluated detection.
    pool: MatchPool,
    /// Snippets dropped unmatched (more than [`MAX_SNIPPETS_WITHOUT_GT`] came before any GT).
    dropped_without_gt: u64,
    scene: Option<Vec<Detection>>,
    gt_mesh: Option<TriMesh>,
    scene_mesh: Option<TriMesh>,
}

impl StreamingEvaluation {
    /// An empty evaluation matching with `cfg`.
    pub fn new(cfg: DetectionEvalConfig) -> Self {
        Self {
            cfg,
            snippets: 0,
            gt: None,
            gt_ids: Vec::new(),
            visible: BTreeMap::new(),
            pending: VecDeque::new(),
            pool: MatchPool::default(),
            dropped_without_gt: 0,
            scene: None,
            gt_mesh: None,
            scene_mesh: None,
        }
    }

    /// The GT boxes in force, if any came.
    pub fn gt(&self) -> Option<&[GroundTruth]> {
        self.gt.as_deref()
    }

    /// Snippets added so far.
    pub fn snippets(&self) -> u64 {
        self.snippets
    }

    /// Snippets not in the snippet metrics: dropped while no GT came, or still waiting for it.
    pub fn unevaluated(&self) -> u64 {
        self.dropped_without_gt + self.pending.len() as u64
    }

    /// The tracked scene, replacing the previous one (the sequence-level prediction).
    pub fn set_scene(&mut self, scene: Vec<Detection>) {
        self.scene = Some(scene);
    }

    /// The GT mesh.
    pub fn set_gt_mesh(&mut self, mesh: TriMesh) {
        self.gt_mesh = Some(mesh);
    }

    /// The fused scene mesh, replacing the previous one.
    pub fn set_scene_mesh(&mut self, mesh: TriMesh) {
        self.scene_mesh = Some(mesh);
    }

    /// The surface metrics of the last scene mesh against the GT mesh; `None` until both came.
    pub fn surface(
        &self,
        cfg: &SurfaceEvalConfig,
    ) -> Option<Result<SurfaceEvaluation, MetricsError>> {
        match (&self.scene_mesh, &self.gt_mesh) {
            (Some(p), Some(g)) => Some(evaluate_surface(p, g, cfg)),
            _ => None,
        }
    }

    /// The snippet-level GT of a window and grid: the boxes visible in any frame of the window
    /// (when the stream has `gt/visible`) whose centre is inside the grid.
    fn snippet_ground_truth(
        &self,
        gt: &[GroundTruth],
        grid: &VoxelGridSpec,
        (start, end): (i64, i64),
    ) -> Vec<GroundTruth> {
        if self.visible.is_empty() {
            return gt_in_grid(gt, grid);
        }
        let seen: HashSet<i64> = self
            .visible
            .range(start..=end.max(start))
            .flat_map(|(_, ids)| ids.iter().copied())
            .collect();
        let visible: Vec<GroundTruth> = gt
            .iter()
            .zip(&self.gt_ids)
            .filter(|(_, id)| seen.contains(id))
            .map(|(g, _)| *g)
            .collect();
        gt_in_grid(&visible, grid)
    }

    /// Records the instances visible at `t_ns`. Entries older than a minute before the newest
    /// one go once no snippet waits for GT (snippet windows span seconds).
    pub fn set_visible(&mut self, t_ns: i64, mut ids: Vec<i64>) {
        ids.sort_unstable();
        ids.dedup();
        self.visible.insert(t_ns, ids);
        if self.pending.is_empty()
            && let Some((&newest, _)) = self.visible.last_key_value()
        {
            let keep = self
                .visible
                .split_off(&newest.saturating_sub(VISIBILITY_HORIZON_NS));
            self.visible = keep;
        }
    }

    /// Which snippet-level GT rule applies (for the report).
    pub fn snippet_rule(&self) -> SnippetGroundTruth {
        if self.visible.is_empty() {
            SnippetGroundTruth::InGrid
        } else {
            SnippetGroundTruth::Visible
        }
    }

    /// A snippet's detections, the grid they were predicted in and the snippet's window (first
    /// and last frame time): matched now against the GT in its grid, or held until GT comes.
    pub fn add_snippet(
        &mut self,
        detections: Vec<Detection>,
        grid: VoxelGridSpec,
        window: (i64, i64),
    ) {
        let index = self.snippets;
        self.snippets += 1;
        self.match_snippet(index, detections, grid, window);
    }

    fn match_snippet(
        &mut self,
        index: u64,
        detections: Vec<Detection>,
        grid: VoxelGridSpec,
        window: (i64, i64),
    ) {
        let Some(gt) = &self.gt else {
            if self.pending.len() == MAX_SNIPPETS_WITHOUT_GT {
                if self.dropped_without_gt == 0 {
                    tracing::warn!(
                        "no ground truth after {MAX_SNIPPETS_WITHOUT_GT} snippets: the oldest \
                         go unevaluated from now on"
                    );
                }
                self.pending.pop_front();
                self.dropped_without_gt += 1;
            }
            self.pending.push_back((detections, grid, window));
            return;
        };
        let group = EvalGroup {
            ground_truth: self.snippet_ground_truth(gt, &grid, window),
            detections,
        };
        // Boxes were validated on arrival; a group that still fails is a bug to see.
        match match_group(&group, index as usize, &self.cfg).and_then(|m| self.pool.add(&m)) {
            Ok(()) => {}
            Err(e) => tracing::error!(error = %e, "snippet {index} not evaluated"),
        }
    }

    /// New GT (boxes and their instance ids): later snippets are matched against it, and those
    /// held for want of GT now.
    pub fn set_gt(&mut self, gt: Vec<GroundTruth>, ids: Vec<i64>) {
        self.gt = Some(gt);
        self.gt_ids = ids;
        let held = std::mem::take(&mut self.pending);
        let first = self.pool.groups() as u64 + self.dropped_without_gt;
        for (i, (d, g, w)) in held.into_iter().enumerate() {
            self.match_snippet(first + i as u64, d, g, w);
        }
    }

    /// The snippet-level metrics so far; `None` without GT or before any snippet was matched.
    pub fn snippet_metrics(&self) -> Option<DetectionMetrics> {
        if self.pool.groups() == 0 || self.gt.as_ref().is_none_or(Vec::is_empty) {
            return None;
        }
        self.pool.metrics(&self.cfg).ok()
    }

    /// The sequence-level metrics: the last tracked scene against every GT box.
    pub fn sequence_metrics(&self) -> Option<DetectionMetrics> {
        let scene = self.scene.as_ref()?;
        let gt = self.gt.as_ref().filter(|g| !g.is_empty())?;
        evaluate_sequence(scene, gt, &self.cfg).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate_detections;
    use egovox_geom::{Obb, Se3};
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn obb(x: f64) -> Obb {
        Obb {
            t_world_object: Se3::from_parts(
                Translation3::new(x, 0.0, 0.5),
                UnitQuaternion::identity(),
            ),
            size: Vector3::new(0.6, 0.5, 1.0),
        }
    }

    fn grid() -> VoxelGridSpec {
        VoxelGridSpec::new(
            Se3::identity(),
            [8, 8, 8],
            Vector3::new(-2.0, -2.0, -2.0),
            Vector3::new(2.0, 2.0, 2.0),
        )
        .unwrap()
    }

    /// A snippet window.
    const W: (i64, i64) = (0, 900);

    fn det(x: f64, score: f64) -> Detection {
        Detection {
            obb: obb(x),
            class_id: 1,
            score,
        }
    }

    fn gt(xs: &[f64]) -> Vec<GroundTruth> {
        xs.iter()
            .map(|&x| GroundTruth {
                obb: obb(x),
                class_id: 1,
            })
            .collect()
    }

    /// The snippets of the tests: the first finds the box at 0, the second misses it and
    /// detects one at 1 with a higher score.
    fn snippets() -> Vec<Vec<Detection>> {
        vec![vec![det(0.0, 0.6)], vec![det(1.0, 0.9), det(0.4, 0.3)]]
    }

    fn batch(groups: &[(Vec<Detection>, Vec<GroundTruth>)]) -> DetectionMetrics {
        let groups: Vec<EvalGroup> = groups
            .iter()
            .map(|(d, g)| EvalGroup {
                detections: d.clone(),
                ground_truth: g.clone(),
            })
            .collect();
        evaluate_detections(&groups, &DetectionEvalConfig::default()).unwrap()
    }

    #[test]
    fn snippets_before_gt_wait_for_it_and_later_gt_applies_to_later_snippets() {
        let mut st = StreamingEvaluation::new(DetectionEvalConfig::default());
        let s = snippets();
        st.add_snippet(s[0].clone(), grid(), W);
        assert_eq!(st.snippet_metrics(), None, "no GT yet");
        assert_eq!(st.pending.len(), 1);
        st.set_gt(gt(&[0.0]), vec![1]);
        assert!(st.pending.is_empty());
        st.add_snippet(s[1].clone(), grid(), W);
        let both_on_first = batch(&[(s[0].clone(), gt(&[0.0])), (s[1].clone(), gt(&[0.0]))]);
        assert_eq!(st.snippet_metrics(), Some(both_on_first.clone()));

        // The same GT again changes nothing; another GT is the truth for the snippets after it.
        let mut again = StreamingEvaluation::new(DetectionEvalConfig::default());
        again.set_gt(gt(&[0.0]), vec![1]);
        again.add_snippet(s[0].clone(), grid(), W);
        again.set_gt(gt(&[1.0]), vec![2]);
        again.add_snippet(s[1].clone(), grid(), W);
        let each_on_its_own = batch(&[(s[0].clone(), gt(&[0.0])), (s[1].clone(), gt(&[1.0]))]);
        assert_eq!(again.snippet_metrics(), Some(each_on_its_own.clone()));
        assert_ne!(each_on_its_own.map, both_on_first.map);
    }

    #[test]
    fn a_stream_without_gt_holds_a_bounded_number_of_snippets() {
        let mut st = StreamingEvaluation::new(DetectionEvalConfig::default());
        for _ in 0..MAX_SNIPPETS_WITHOUT_GT + 5 {
            st.add_snippet(vec![det(0.0, 0.5)], grid(), W);
        }
        assert_eq!(st.pending.len(), MAX_SNIPPETS_WITHOUT_GT);
        assert_eq!(st.dropped_without_gt, 5);
        assert_eq!(
            (st.snippets(), st.unevaluated()),
            (
                MAX_SNIPPETS_WITHOUT_GT as u64 + 5,
                MAX_SNIPPETS_WITHOUT_GT as u64 + 5
            )
        );
        st.set_gt(gt(&[0.0]), vec![1]);
        assert_eq!(st.pool.groups(), MAX_SNIPPETS_WITHOUT_GT);
        assert_eq!(st.snippet_metrics().unwrap().map, Some(1.0));
    }

    #[test]
    fn snippet_gt_is_the_boxes_visible_in_the_window() {
        let mut st = StreamingEvaluation::new(DetectionEvalConfig::default());
        // Two GT boxes in the grid; instance 7 is seen at 100 ns, instance 8 only at 2000 ns.
        st.set_gt(gt(&[0.0, 1.0]), vec![7, 8]);
        let all = st.snippet_ground_truth(&gt(&[0.0, 1.0]), &grid(), W);
        assert_eq!(all.len(), 2, "no visibility yet: every box in the grid");
        assert_eq!(st.snippet_rule(), SnippetGroundTruth::InGrid);
        st.set_visible(100, vec![7]);
        st.set_visible(2000, vec![8, 8]);
        assert_eq!(st.snippet_rule(), SnippetGroundTruth::Visible);
        let seen = st.snippet_ground_truth(&gt(&[0.0, 1.0]), &grid(), W);
        assert_eq!(seen, gt(&[0.0]));
        let later = st.snippet_ground_truth(&gt(&[0.0, 1.0]), &grid(), (1000, 2000));
        assert_eq!(later, gt(&[1.0]));
        assert!(
            st.snippet_ground_truth(&gt(&[0.0, 1.0]), &grid(), (200, 1900))
                .is_empty()
        );
        // Old entries are forgotten past the horizon.
        st.set_visible(2000 + VISIBILITY_HORIZON_NS + 1, vec![]);
        assert!(!st.visible.contains_key(&100));
    }
}
