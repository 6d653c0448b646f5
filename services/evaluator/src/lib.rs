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
use egovox_metrics::streaming::StreamingEvaluation;
use egovox_metrics::{
    ASE_CLASSES, Detection, DetectionEvalConfig, DetectionMetrics, DetectionSummary, GroundTruth,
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
    ctx.announce().await?;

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
                Ok(t) => st.set_gt_mesh(t),
                Err(e) => reject(&e),
            },
            In::SceneMesh(m) => {
                if m.indices.is_empty() {
                    continue;
                }
                match mesh_of(&m, "scene/mesh") {
                    Ok(t) => st.set_scene_mesh(t),
                    Err(e) => reject(&e),
                }
            }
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
