//! Evaluator node: the EFM3D metrics of the live outputs against the recording's ground truth.
//!
//! Inputs: `gt/obbs` (the scene's GT boxes), `pred/obbs` (each snippet's detections with the grid
//! they were predicted in), `scene/obbs` (the tracked scene), `gt/mesh` and `scene/mesh`.
//! Snippet level (EFM3D's protocol): each snippet's detections against the GT boxes visible in
//! any frame of the snippet (`gt/visible`, per frame time) whose centre lies inside the
//! snippet's voxel grid, pooled over snippets; a stream without `gt/visible` falls back to every
//! GT box in the grid, and the report says which rule it used (`detection.snippet_ground_truth`). Each snippet is matched when it comes, against the GT then in
//! force (one that comes before any GT waits for it), and only its detections' scores and matches
//! are kept, so a long run holds about 20 bytes per detection. Sequence level: the last tracked scene against all GT boxes.
//! Surface: the last fused mesh against the GT mesh (10,000 seeded samples, exact distances).
//! Every `every` snippets the running metrics go out on `eval/metrics`; at the end of the stream
//! (all the nodes it follows have ended) it writes `report.json`, `report.md` and PNG plots
//! (precision-recall curves per class at IoU 0.25, per-class AP, surface error histogram) into
//! `out_dir`. A part without GT (or without predictions) is `null`. Malformed inputs are
//! rejected and counted. The metrics themselves live in `egovox-metrics`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use egovox_bus::{Input, NodeContext};
use egovox_geom::VoxelGridSpec;
use egovox_metrics::plot::{Chart, Series, bar_chart, histogram, line_chart};
use egovox_metrics::{
    ASE_CLASSES, Detection, DetectionEvalConfig, DetectionMetrics, DetectionSummary, EvalGroup,
    GroundTruth, MatchPool, SurfaceEvalConfig, SurfaceEvaluation, TriMesh, evaluate_sequence,
    evaluate_surface, match_group,
};
use egovox_proto::{topics, v1};

/// Evaluator node options (one to one with `egovox node evaluator` flags).
#[derive(Debug, Clone)]
pub struct EvaluatorConfig {
    /// Where the report goes at the end of the stream (nothing written when None).
    pub out_dir: Option<PathBuf>,
    /// Nodes whose relayed clocks pace this one (e.g. tracker and fuser); empty: the replayer's.
    pub upstreams: Vec<String>,
    /// Publish running metrics after this many snippets.
    pub every: u64,
    pub surface: SurfaceEvalConfig,
    /// Return at the end of the replayed stream.
    pub stop_on_eos: bool,
}

impl Default for EvaluatorConfig {
    fn default() -> Self {
        Self {
            out_dir: None,
            upstreams: Vec::new(),
            every: 10,
            surface: SurfaceEvalConfig::default(),
            stop_on_eos: false,
        }
    }
}

/// The evaluation at the end of the stream.
#[derive(Debug, Clone, Default)]
pub struct EvaluatorSummary {
    pub snippets: u64,
    /// Snippets left out of the snippet-level metrics: more than [`MAX_SNIPPETS_WITHOUT_GT`]
    /// came before any GT.
    pub unevaluated: u64,
    pub rejected: u64,
    /// `report.json` as written (without the caller's runtime section).
    pub report: serde_json::Value,
    pub snippet_metrics: Option<DetectionMetrics>,
    pub sequence_metrics: Option<DetectionMetrics>,
    pub surface: Option<SurfaceEvaluation>,
    /// Files written.
    pub files: Vec<PathBuf>,
}

enum In {
    Gt(v1::Boxes),
    Visible(v1::Visibility),
    Pred(v1::Boxes),
    Scene(v1::Boxes),
    GtMesh(v1::Mesh),
    SceneMesh(v1::Mesh),
}

/// A box of a message: the box, its class, its score and its instance id.
type MetricBox = (egovox_geom::Obb, u32, f64, i64);

/// Boxes of a message as metric boxes; bad boxes come back as reasons.
fn boxes_of(msg: &v1::Boxes) -> (Vec<MetricBox>, Vec<String>) {
    let mut out = Vec::new();
    let mut bad = Vec::new();
    for (i, b) in msg.boxes.iter().enumerate() {
        match b.to_obb() {
            Ok(o) if b.class_id >= 0 && (b.class_id as usize) < ASE_CLASSES.len() => {
                out.push((
                    o,
                    b.class_id as u32,
                    f64::from(b.probability),
                    b.instance_id,
                ));
            }
            Ok(_) => bad.push(format!(
                "box {i}: class id {} is not an ASE class",
                b.class_id
            )),
            Err(e) => bad.push(format!("box {i}: {e}")),
        }
    }
    (out, bad)
}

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

fn mesh_of(msg: &v1::Mesh, name: &str) -> Result<TriMesh, String> {
    TriMesh::from_flat(name, &msg.vertices, &msg.indices).map_err(|e| e.to_string())
}

fn summary_json(m: &Option<DetectionMetrics>) -> serde_json::Value {
    match m {
        Some(m) => serde_json::to_value(DetectionSummary::new(m, &ASE_CLASSES))
            .unwrap_or(serde_json::Value::Null),
        None => serde_json::Value::Null,
    }
}

/// The report object (`runtime` is filled by whoever knows the run: the demo, the bench).
pub fn report_json(
    snippet: &Option<DetectionMetrics>,
    sequence: &Option<DetectionMetrics>,
    surface: &Option<SurfaceEvaluation>,
    runtime: serde_json::Value,
) -> serde_json::Value {
    serde_json::json!({
        "detection": {
            "snippet": summary_json(snippet),
            "sequence": summary_json(sequence),
        },
        "surface": match surface {
            Some(s) => serde_json::to_value(s.metrics).unwrap_or(serde_json::Value::Null),
            None => serde_json::Value::Null,
        },
        "runtime": runtime,
    })
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.4}"))
}

/// `report.md`: the headline tables in the layout of the paper's (detection, surface).
pub fn report_markdown(report: &serde_json::Value) -> String {
    let mut s = String::from("# egovox evaluation report\n\n## 3D detection\n\n");
    s.push_str("| level | mAP | mAP@0.25 | mAP@0.5 | precision@0.2 | recall@0.2 |\n|---|---|---|---|---|---|\n");
    for level in ["snippet", "sequence"] {
        let d = &report["detection"][level];
        let g = |k: &str| fmt(d[k].as_f64());
        s.push_str(&format!(
            "| {level} | {} | {} | {} | {} | {} |\n",
            g("map"),
            g("map_25"),
            g("map_50"),
            g("precision_20"),
            g("recall_20")
        ));
    }
    for level in ["snippet", "sequence"] {
        let Some(pc) = report["detection"][level]["per_class"].as_object() else {
            continue;
        };
        s.push_str(&format!(
            "\n### Per class ({level} level)\n\n| class | AP | GT | predictions |\n|---|---|---|---|\n"
        ));
        for (name, c) in pc {
            s.push_str(&format!(
                "| {name} | {} | {} | {} |\n",
                fmt(c["ap"].as_f64()),
                c["num_gt"],
                c["num_pred"]
            ));
        }
    }
    s.push_str("\n## Surface\n\n| Acc (m) | Comp (m) | Prec@5cm | Recal@5cm | F-score |\n|---|---|---|---|---|\n");
    let m = &report["surface"];
    let g = |k: &str| fmt(m[k].as_f64());
    s.push_str(&format!(
        "| {} | {} | {} | {} | {} |\n",
        g("acc"),
        g("comp"),
        g("prec"),
        g("recal"),
        g("fscore")
    ));
    if let Some(d) = m["distance"].as_str() {
        s.push_str(&format!("\nSample-to-mesh distance: {d}.\n"));
    }
    if let Some(rule) = report["detection"]["snippet_ground_truth"].as_str() {
        s.push_str(&format!(
            "\nSnippet-level GT: {}.\n",
            match rule {
                "visible" => "boxes visible in a frame of the snippet (gt/visible), centre in its grid",
                _ => "every GT box whose centre is in the snippet's grid (the recording has no gt/visible)",
            }
        ));
    }
    if let Some(rt) = report["runtime"].as_object() {
        s.push_str("\n## Runtime\n\n| key | value |\n|---|---|\n");
        for (k, v) in rt {
            // Rounded for reading; report.json keeps every digit.
            let v = match v.as_f64() {
                Some(x) if v.is_f64() => format!("{x:.3}"),
                _ => v.to_string(),
            };
            s.push_str(&format!("| {k} | {v} |\n"));
        }
    }
    s
}

/// Writes report.json, report.md and the plots into `dir`; returns the files.
pub fn write_report(
    dir: &Path,
    report: &serde_json::Value,
    snippet: &Option<DetectionMetrics>,
    surface: &Option<SurfaceEvaluation>,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files = Vec::new();
    let json = dir.join("report.json");
    std::fs::write(&json, serde_json::to_string_pretty(report)?)
        .with_context(|| format!("writing {}", json.display()))?;
    files.push(json);
    let md = dir.join("report.md");
    std::fs::write(&md, report_markdown(report))
        .with_context(|| format!("writing {}", md.display()))?;
    files.push(md);
    let name = |c: u32| {
        ASE_CLASSES
            .get(c as usize)
            .copied()
            .unwrap_or("?")
            .to_string()
    };
    if let Some(m) = snippet {
        let k25 = m
            .iou_thresholds
            .iter()
            .position(|t| (t - 0.25).abs() < 1e-9);
        let mut series = Vec::new();
        let mut bars = Vec::new();
        for c in m.per_class.values() {
            let Some(ap) = c.ap else { continue };
            bars.push((name(c.class_id), ap));
            if let Some(curve) = k25.and_then(|k| c.curves.get(k)) {
                let mut pts = vec![(0.0, 1.0)];
                pts.extend(
                    curve
                        .recall
                        .iter()
                        .copied()
                        .zip(curve.precision.iter().copied()),
                );
                series.push(Series {
                    name: name(c.class_id),
                    points: pts,
                });
            }
        }
        let mut chart = Chart::new(
            "precision-recall at IoU 0.25 (snippets)",
            "recall",
            "precision",
        );
        chart.x_range = Some((0.0, 1.0));
        chart.y_range = Some((0.0, 1.0));
        let pr = dir.join("pr_curves.png");
        line_chart(&chart, &series)
            .save(&pr)
            .with_context(|| format!("writing {}", pr.display()))?;
        files.push(pr);
        let mut chart = Chart::new("AP per class (snippets, IoU 0.05:0.50)", "AP", "");
        chart.x_range = Some((0.0, 1.0));
        let ap = dir.join("ap_per_class.png");
        bar_chart(&chart, &bars)
            .save(&ap)
            .with_context(|| format!("writing {}", ap.display()))?;
        files.push(ap);
    }
    if let Some(s) = surface {
        let chart = Chart::new(
            "surface error: predicted samples to GT mesh",
            "distance (m)",
            "samples",
        );
        let h = dir.join("surface_errors.png");
        histogram(&chart, &s.pred_to_gt_m, 40, (0.0, 0.2))
            .save(&h)
            .with_context(|| format!("writing {}", h.display()))?;
        files.push(h);
    }
    Ok(files)
}

/// Snippets held while no GT has come (matched when it does). A recording sends its GT before
/// its first frame, so a stream that has sent this many snippets without GT has none (a live
/// device); the oldest are then dropped from the evaluation, and counted.
pub const MAX_SNIPPETS_WITHOUT_GT: usize = 1024;

/// How far back (before the newest frame) the per-frame visibility is kept.
const VISIBILITY_HORIZON_NS: i64 = 60_000_000_000;

/// State of a running evaluation.
#[derive(Default)]
struct State {
    /// The GT boxes in force; `None` until the first GT message.
    gt: Option<Vec<GroundTruth>>,
    /// The instance id of each box of `gt`, in the same order.
    gt_ids: Vec<i64>,
    /// Instances visible per frame time (`gt/visible`); empty for a stream without visibility.
    visible: std::collections::BTreeMap<i64, Vec<i64>>,
    /// Snippets that came before any GT: detections, the grid they were predicted in and their
    /// window (first and last frame time).
    pending: std::collections::VecDeque<(Vec<Detection>, VoxelGridSpec, (i64, i64))>,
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

impl State {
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
        let seen: std::collections::HashSet<i64> = self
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
    fn set_visible(&mut self, t_ns: i64, mut ids: Vec<i64>) {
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
    fn snippet_rule(&self) -> &'static str {
        if self.visible.is_empty() {
            "in_grid"
        } else {
            "visible"
        }
    }

    /// A snippet's detections: matched now against the GT in its grid, or held until GT comes.
    fn add_snippet(
        &mut self,
        index: u64,
        detections: Vec<Detection>,
        grid: VoxelGridSpec,
        window: (i64, i64),
        cfg: &DetectionEvalConfig,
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
        match match_group(&group, index as usize, cfg).and_then(|m| self.pool.add(&m)) {
            Ok(()) => {}
            Err(e) => tracing::error!(error = %e, "snippet {index} not evaluated"),
        }
    }

    /// New GT (boxes and their instance ids): later snippets are matched against it, and those
    /// held for want of GT now.
    fn set_gt(&mut self, gt: Vec<GroundTruth>, ids: Vec<i64>, cfg: &DetectionEvalConfig) {
        self.gt = Some(gt);
        self.gt_ids = ids;
        let held = std::mem::take(&mut self.pending);
        let first = self.pool.groups() as u64 + self.dropped_without_gt;
        for (i, (d, g, w)) in held.into_iter().enumerate() {
            self.add_snippet(first + i as u64, d, g, w, cfg);
        }
    }

    fn snippet_metrics(&self, cfg: &DetectionEvalConfig) -> Option<DetectionMetrics> {
        if self.pool.groups() == 0 || self.gt.as_ref().is_none_or(Vec::is_empty) {
            return None;
        }
        self.pool.metrics(cfg).ok()
    }

    fn sequence_metrics(&self, cfg: &DetectionEvalConfig) -> Option<DetectionMetrics> {
        let scene = self.scene.as_ref()?;
        let gt = self.gt.as_ref().filter(|g| !g.is_empty())?;
        evaluate_sequence(scene, gt, cfg).ok()
    }
}

fn detections(boxes: Vec<MetricBox>) -> Vec<Detection> {
    boxes
        .into_iter()
        .map(|(obb, class_id, score, _)| Detection {
            obb,
            class_id,
            score,
        })
        .collect()
}

/// Runs the evaluator until shutdown (or the end of the stream with `stop_on_eos`).
pub async fn run(ctx: NodeContext, cfg: EvaluatorConfig) -> anyhow::Result<EvaluatorSummary> {
    let det_cfg = DetectionEvalConfig::default();
    let publisher = ctx.publisher::<v1::Metrics>(topics::EVAL_METRICS).await?;
    let ups: Vec<&str> = cfg.upstreams.iter().map(String::as_str).collect();
    let mut inbox = ctx.inbox_following_all::<In>(&ups).await?;
    inbox.subscribe(topics::GT_OBBS, In::Gt).await?;
    inbox.subscribe(topics::GT_VISIBLE, In::Visible).await?;
    inbox.subscribe(topics::PRED_OBBS, In::Pred).await?;
    inbox.subscribe(topics::SCENE_OBBS, In::Scene).await?;
    inbox.subscribe(topics::GT_MESH, In::GtMesh).await?;
    inbox.subscribe(topics::SCENE_MESH, In::SceneMesh).await?;
    ctx.announce().await?;

    let mut st = State::default();
    let mut summary = EvaluatorSummary::default();
    let mut seq = 0u64;
    while let Some(input) = inbox.next().await {
        let received = match input {
            Input::Message(m) => m,
            Input::EndOfStream(_) if cfg.stop_on_eos => break,
            Input::EndOfStream(_) => continue,
        };
        let topic = received.topic.clone();
        let log_ns = received.log_time_ns.unwrap_or(0);
        let mut reject = |why: &str| {
            summary.rejected += 1;
            ctx.reject(&topic, why);
        };
        match received.value {
            In::Gt(m) => {
                let (b, bad) = boxes_of(&m);
                bad.iter().for_each(|r| reject(r));
                let ids: Vec<i64> = b.iter().map(|x| x.3).collect();
                let gt: Vec<GroundTruth> = b
                    .into_iter()
                    .map(|(obb, class_id, _, _)| GroundTruth { obb, class_id })
                    .collect();
                // The same GT again (a looping replay sends it every pass) changes nothing.
                if st.gt.as_ref() != Some(&gt) {
                    st.set_gt(gt, ids, &det_cfg);
                }
            }
            In::Visible(m) => match m.header.as_ref() {
                Some(h) => st.set_visible(h.stamp_ns, m.instance_ids),
                None => reject("visibility without a header (no frame time)"),
            },
            In::Scene(m) => {
                let (b, bad) = boxes_of(&m);
                bad.iter().for_each(|r| reject(r));
                st.scene = Some(detections(b));
            }
            In::Pred(m) => {
                let grid = match m.grid.as_ref().map(VoxelGridSpec::try_from) {
                    Some(Ok(g)) => g,
                    Some(Err(e)) => {
                        reject(&format!("grid: {e}"));
                        continue;
                    }
                    None => {
                        reject("snippet boxes without the grid they were predicted in");
                        continue;
                    }
                };
                let (b, bad) = boxes_of(&m);
                bad.iter().for_each(|r| reject(r));
                let window = (m.window_start_ns, m.window_end_ns);
                st.add_snippet(summary.snippets, detections(b), grid, window, &det_cfg);
                summary.snippets += 1;
                if summary.snippets.is_multiple_of(cfg.every.max(1)) {
                    let sm = st.snippet_metrics(&det_cfg);
                    let report = report_json(&sm, &None, &None, serde_json::Value::Null);
                    let mut values = std::collections::HashMap::new();
                    values.insert("snippets".to_string(), summary.snippets as f64);
                    if let Some(m) = &sm {
                        for (k, v) in [
                            ("snippet.map", m.map),
                            ("snippet.map_25", m.map_25),
                            ("snippet.map_50", m.map_50),
                        ] {
                            if let Some(v) = v {
                                values.insert(k.to_string(), v);
                            }
                        }
                    }
                    seq += 1;
                    let msg = v1::Metrics {
                        header: Some(v1::Header {
                            stamp_ns: m.header.as_ref().map_or(0, |h| h.stamp_ns),
                            seq,
                            recording_id: String::new(),
                        }),
                        values,
                        report_json: report.to_string(),
                    };
                    publisher.put(&msg, log_ns).await?;
                }
            }
            In::GtMesh(m) => match mesh_of(&m, "gt/mesh") {
                Ok(t) => st.gt_mesh = Some(t),
                Err(e) => reject(&e),
            },
            In::SceneMesh(m) => {
                if m.indices.is_empty() {
                    continue;
                }
                match mesh_of(&m, "scene/mesh") {
                    Ok(t) => st.scene_mesh = Some(t),
                    Err(e) => reject(&e),
                }
            }
        }
    }

    summary.unevaluated = st.dropped_without_gt + st.pending.len() as u64;
    summary.snippet_metrics = st.snippet_metrics(&det_cfg);
    summary.sequence_metrics = st.sequence_metrics(&det_cfg);
    summary.surface = match (&st.scene_mesh, &st.gt_mesh) {
        (Some(p), Some(g)) => match evaluate_surface(p, g, &cfg.surface) {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::warn!(error = %e, "surface not evaluated");
                None
            }
        },
        _ => None,
    };
    summary.report = report_json(
        &summary.snippet_metrics,
        &summary.sequence_metrics,
        &summary.surface,
        serde_json::json!({ "snippets": summary.snippets, "unevaluated": summary.unevaluated }),
    );
    summary.report["detection"]["snippet_ground_truth"] = st.snippet_rule().into();
    if let Some(dir) = &cfg.out_dir {
        summary.files = write_report(
            dir,
            &summary.report,
            &summary.snippet_metrics,
            &summary.surface,
        )?;
    }
    // The final metrics on the topic too, for whoever watches.
    let mut values = std::collections::HashMap::new();
    values.insert("snippets".to_string(), summary.snippets as f64);
    seq += 1;
    publisher
        .put(
            &v1::Metrics {
                header: Some(v1::Header {
                    stamp_ns: 0,
                    seq,
                    recording_id: String::new(),
                }),
                values,
                report_json: summary.report.to_string(),
            },
            0,
        )
        .await?;
    ctx.close().await;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use egovox_geom::{Obb, Se3};
    use egovox_metrics::evaluate_detections;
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
        let cfg = DetectionEvalConfig::default();
        let mut st = State::default();
        let s = snippets();
        st.add_snippet(0, s[0].clone(), grid(), W, &cfg);
        assert_eq!(st.snippet_metrics(&cfg), None, "no GT yet");
        assert_eq!(st.pending.len(), 1);
        st.set_gt(gt(&[0.0]), vec![1], &cfg);
        assert!(st.pending.is_empty());
        st.add_snippet(1, s[1].clone(), grid(), W, &cfg);
        let both_on_first = batch(&[(s[0].clone(), gt(&[0.0])), (s[1].clone(), gt(&[0.0]))]);
        assert_eq!(st.snippet_metrics(&cfg), Some(both_on_first.clone()));

        // The same GT again changes nothing; another GT is the truth for the snippets after it.
        let mut again = State::default();
        again.set_gt(gt(&[0.0]), vec![1], &cfg);
        again.add_snippet(0, s[0].clone(), grid(), W, &cfg);
        again.set_gt(gt(&[1.0]), vec![2], &cfg);
        again.add_snippet(1, s[1].clone(), grid(), W, &cfg);
        let each_on_its_own = batch(&[(s[0].clone(), gt(&[0.0])), (s[1].clone(), gt(&[1.0]))]);
        assert_eq!(again.snippet_metrics(&cfg), Some(each_on_its_own.clone()));
        assert_ne!(each_on_its_own.map, both_on_first.map);
    }

    #[test]
    fn a_stream_without_gt_holds_a_bounded_number_of_snippets() {
        let cfg = DetectionEvalConfig::default();
        let mut st = State::default();
        for i in 0..MAX_SNIPPETS_WITHOUT_GT + 5 {
            st.add_snippet(i as u64, vec![det(0.0, 0.5)], grid(), W, &cfg);
        }
        assert_eq!(st.pending.len(), MAX_SNIPPETS_WITHOUT_GT);
        assert_eq!(st.dropped_without_gt, 5);
        st.set_gt(gt(&[0.0]), vec![1], &cfg);
        assert_eq!(st.pool.groups(), MAX_SNIPPETS_WITHOUT_GT);
        assert_eq!(st.snippet_metrics(&cfg).unwrap().map, Some(1.0));
    }

    #[test]
    fn snippet_gt_is_the_boxes_visible_in_the_window() {
        let cfg = DetectionEvalConfig::default();
        let mut st = State::default();
        // Two GT boxes in the grid; instance 7 is seen at 100 ns, instance 8 only at 2000 ns.
        st.set_gt(gt(&[0.0, 1.0]), vec![7, 8], &cfg);
        let all = st.snippet_ground_truth(&gt(&[0.0, 1.0]), &grid(), W);
        assert_eq!(all.len(), 2, "no visibility yet: every box in the grid");
        assert_eq!(st.snippet_rule(), "in_grid");
        st.set_visible(100, vec![7]);
        st.set_visible(2000, vec![8, 8]);
        assert_eq!(st.snippet_rule(), "visible");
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
