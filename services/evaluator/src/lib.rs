//! Evaluator node: the EFM3D metrics of the live outputs against the recording's ground truth.
//!
//! Inputs: `gt/obbs` (the scene's GT boxes), `pred/obbs` (each snippet's detections with the grid
//! they were predicted in), `scene/obbs` (the tracked scene), `gt/mesh` and `scene/mesh` (or, when
//! no whole mesh followed them, the blocks of `scene/mesh/blocks`).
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

use std::path::PathBuf;

use anyhow::Context;
use egovox_bus::{Input, NodeContext};
use egovox_geom::VoxelGridSpec;
use egovox_metrics::streaming::StreamingEvaluation;
use egovox_metrics::{
    ASE_CLASSES, Detection, DetectionEvalConfig, DetectionMetrics, GroundTruth, Report,
    SurfaceEvalConfig, SurfaceEvaluation, TriMesh,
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
    /// Snippets left out of the snippet-level metrics: more than
    /// [`egovox_metrics::streaming::MAX_SNIPPETS_WITHOUT_GT`] came before any GT.
    pub unevaluated: u64,
    pub rejected: u64,
    /// `report.json` as written (the runtime section holds the evaluator's counts only).
    pub report: Report,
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
    SceneMeshBlocks(v1::MeshUpdate),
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

fn mesh_of(msg: &v1::Mesh, name: &str) -> Result<TriMesh, String> {
    TriMesh::from_flat(name, &msg.vertices, &msg.indices).map_err(|e| e.to_string())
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
    let publisher = ctx.publisher::<v1::Metrics>(topics::EVAL_METRICS).await?;
    let ups: Vec<&str> = cfg.upstreams.iter().map(String::as_str).collect();
    let mut inbox = ctx.inbox_following_all::<In>(&ups).await?;
    inbox.subscribe(topics::GT_OBBS, In::Gt).await?;
    inbox.subscribe(topics::GT_VISIBLE, In::Visible).await?;
    inbox.subscribe(topics::PRED_OBBS, In::Pred).await?;
    inbox.subscribe(topics::SCENE_OBBS, In::Scene).await?;
    inbox.subscribe(topics::GT_MESH, In::GtMesh).await?;
    inbox.subscribe(topics::SCENE_MESH, In::SceneMesh).await?;
    inbox
        .subscribe(topics::SCENE_MESH_BLOCKS, In::SceneMeshBlocks)
        .await?;
    ctx.announce().await?;
    // The surface from block updates, used when no whole mesh came after them (a live stream
    // stopped before the fuser's final scene/mesh).
    let mut blocks = egovox_proto::mesh::MeshBlockSet::new();
    let mut blocks_newer = false;

    let mut st = StreamingEvaluation::new(DetectionEvalConfig::default());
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
                if st.gt() != Some(gt.as_slice()) {
                    st.set_gt(gt, ids);
                }
            }
            In::Visible(m) => match m.header.as_ref() {
                Some(h) => st.set_visible(h.stamp_ns, m.instance_ids),
                None => reject("visibility without a header (no frame time)"),
            },
            In::Scene(m) => {
                let (b, bad) = boxes_of(&m);
                bad.iter().for_each(|r| reject(r));
                st.set_scene(detections(b));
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
                st.add_snippet(detections(b), grid, window);
                summary.snippets = st.snippets();
                if summary.snippets.is_multiple_of(cfg.every.max(1)) {
                    let sm = st.snippet_metrics();
                    let mut report =
                        Report::new(sm.as_ref(), None, None, st.snippet_rule(), &ASE_CLASSES);
                    report.runtime.evaluated_snippets = summary.snippets;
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
                        report_json: report.to_json(),
                    };
                    publisher.put(&msg, log_ns).await?;
                }
            }
            In::GtMesh(m) => match mesh_of(&m, "gt/mesh") {
                Ok(t) => st.set_gt_mesh(t),
                Err(e) => reject(&e),
            },
            In::SceneMesh(m) => {
                if m.indices.is_empty() {
                    continue;
                }
                match mesh_of(&m, "scene/mesh") {
                    Ok(t) => {
                        st.set_scene_mesh(t);
                        blocks_newer = false;
                    }
                    Err(e) => reject(&e),
                }
            }
            In::SceneMeshBlocks(u) => match blocks.apply(&u) {
                Ok(_) => blocks_newer = true,
                Err(e) => reject(&e),
            },
        }
    }
    if blocks_newer && !blocks.is_empty() {
        match mesh_of(&blocks.to_mesh(None), "scene/mesh/blocks") {
            Ok(t) => st.set_scene_mesh(t),
            Err(e) => tracing::warn!(error = %e, "the block surface is not a mesh"),
        }
    }

    summary.unevaluated = st.unevaluated();
    summary.snippet_metrics = st.snippet_metrics();
    summary.sequence_metrics = st.sequence_metrics();
    summary.surface = match st.surface(&cfg.surface) {
        Some(Ok(s)) => Some(s),
        Some(Err(e)) => {
            tracing::warn!(error = %e, "surface not evaluated");
            None
        }
        None => None,
    };
    summary.report = Report::new(
        summary.snippet_metrics.as_ref(),
        summary.sequence_metrics.as_ref(),
        summary.surface.as_ref().map(|s| &s.metrics),
        st.snippet_rule(),
        &ASE_CLASSES,
    );
    summary.report.runtime.evaluated_snippets = summary.snippets;
    summary.report.runtime.unevaluated = summary.unevaluated;
    if let Some(dir) = &cfg.out_dir {
        summary.files = summary
            .report
            .write(
                dir,
                summary.snippet_metrics.as_ref(),
                summary.surface.as_ref(),
                &ASE_CLASSES,
            )
            .with_context(|| format!("writing the report into {}", dir.display()))?;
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
                report_json: summary.report.to_json(),
            },
            0,
        )
        .await?;
    ctx.close().await;
    Ok(summary)
}
