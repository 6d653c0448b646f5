//! Stable JSON and readable tables of the metrics, shared by `egovox eval` and the evaluator node,
//! and [`Report`], the evaluation of a run (`report.json`, `report.md` and the plots).
//!
//! Detection JSON: `{"map", "map_25", "map_50", "precision_20", "recall_20", "per_class":
//! {"chair": {"ap", "num_gt", "num_pred"}, ...}}`, classes sorted by name, undefined values
//! (no GT, no detections) as `null`. Surface JSON: `{"acc", "comp", "prec", "recal", "fscore",
//! "prec_1cm", "recal_1cm", "distance"}` in metres and fractions. `report.json`: `{"detection":
//! {"snippet", "sequence", "snippet_ground_truth"}, "surface", "runtime"}`. Keys keep these
//! orders; floats are printed in their shortest round-trip form.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::MetricsError;
use crate::detection::DetectionMetrics;
use crate::plot::{Chart, Series, bar_chart, histogram, line_chart};
use crate::surface::{SurfaceEvaluation, SurfaceMetrics};

/// One class of a [`DetectionSummary`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassSummary {
    /// AP averaged over the IoU thresholds; `null` when the class has no GT.
    pub ap: Option<f64>,
    /// GT boxes.
    pub num_gt: usize,
    /// Detections evaluated (after the detection cap).
    pub num_pred: usize,
}

/// The headline detection numbers, in the order the JSON prints them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionSummary {
    /// mAP over IoU 0.05:0.05:0.50 and classes with GT.
    pub map: Option<f64>,
    /// mAP at IoU 0.25.
    pub map_25: Option<f64>,
    /// mAP at IoU 0.5.
    pub map_50: Option<f64>,
    /// Precision at the precision/recall IoU (0.2 by default).
    pub precision_20: Option<f64>,
    /// Recall at the precision/recall IoU.
    pub recall_20: Option<f64>,
    /// Per class, by class name.
    pub per_class: BTreeMap<String, ClassSummary>,
}

impl DetectionSummary {
    /// The summary of `metrics`; `class_names[i]` names class `i` (`class_{i}` past the end).
    pub fn new(metrics: &DetectionMetrics, class_names: &[&str]) -> Self {
        let per_class = metrics
            .per_class
            .values()
            .map(|c| {
                let name = class_names
                    .get(c.class_id as usize)
                    .map_or_else(|| format!("class_{}", c.class_id), |n| n.to_string());
                (
                    name,
                    ClassSummary {
                        ap: c.ap,
                        num_gt: c.num_gt,
                        num_pred: c.num_pred,
                    },
                )
            })
            .collect();
        Self {
            map: metrics.map,
            map_25: metrics.map_25,
            map_50: metrics.map_50,
            precision_20: metrics.precision,
            recall_20: metrics.recall,
            per_class,
        }
    }

    /// One line of JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("string keys and numbers always serialize")
    }

    /// A table for people: headline numbers, then one row per class.
    pub fn to_table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "mAP (IoU 0.05:0.05:0.50)  {}", fmt_opt(self.map));
        let _ = writeln!(s, "mAP@0.25                  {}", fmt_opt(self.map_25));
        let _ = writeln!(s, "mAP@0.50                  {}", fmt_opt(self.map_50));
        let _ = writeln!(
            s,
            "precision@IoU0.2          {}",
            fmt_opt(self.precision_20)
        );
        let _ = writeln!(s, "recall@IoU0.2             {}", fmt_opt(self.recall_20));
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "{:<20} {:>8} {:>7} {:>8}",
            "class", "AP", "num_gt", "num_pred"
        );
        for (name, c) in &self.per_class {
            let _ = writeln!(
                s,
                "{:<20} {:>8} {:>7} {:>8}",
                name,
                fmt_opt(c.ap),
                c.num_gt,
                c.num_pred
            );
        }
        s
    }
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.4}"))
}

/// One line of JSON of the surface metrics.
pub fn surface_json(metrics: &SurfaceMetrics) -> String {
    serde_json::to_string(metrics).expect("numbers always serialize")
}

/// A table of the surface metrics for people.
pub fn surface_table(m: &SurfaceMetrics) -> String {
    let mut s = String::new();
    let rows = [
        ("accuracy (pred->GT, m)", m.acc),
        ("completeness (GT->pred, m)", m.comp),
        ("precision@5cm", m.prec),
        ("recall@5cm", m.recal),
        ("F-score@5cm", m.fscore),
        ("precision@1cm", m.prec_1cm),
        ("recall@1cm", m.recal_1cm),
    ];
    for (name, v) in rows {
        let _ = writeln!(s, "{name:<28} {v:.4}");
    }
    let _ = writeln!(s, "{:<28} {}", "distance", m.distance.name());
    s
}

/// Which GT boxes a snippet's detections are matched against (the recording decides).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SnippetGroundTruth {
    /// Boxes visible in a frame of the snippet (`gt/visible`) whose centre is in its grid
    /// (EFM3D's protocol).
    Visible,
    /// Every GT box whose centre is in the snippet's grid (a recording without `gt/visible`).
    #[default]
    InGrid,
}

impl SnippetGroundTruth {
    /// The rule in words, for reports.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Visible => {
                "boxes visible in a frame of the snippet (gt/visible), centre in its grid"
            }
            Self::InGrid => {
                "every GT box whose centre is in the snippet's grid (the recording has no gt/visible)"
            }
        }
    }
}

/// The detection part of a [`Report`]; a level without GT or predictions is `null`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DetectionReport {
    /// Each snippet's detections against its GT, pooled over snippets.
    pub snippet: Option<DetectionSummary>,
    /// The tracked scene against every GT box.
    pub sequence: Option<DetectionSummary>,
    /// The snippet-level GT rule applied.
    pub snippet_ground_truth: SnippetGroundTruth,
}

/// What a run cost: the evaluator's counts, and what the caller that ran the graph adds (the
/// demo, the benchmark); a value nobody measured is left out of the JSON.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Runtime {
    /// Snippets the evaluator received (`pred/obbs` messages).
    pub evaluated_snippets: u64,
    /// Of them, left out of the snippet metrics (too many came before any GT).
    pub unevaluated: u64,
    /// Volumes the lifter produced.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lifted_snippets: Option<u64>,
    /// Lifter time per snippet (encode, lift, masks), ms.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lift_ms_per_snippet: Option<f64>,
    /// Detector time per snippet (3D net, box heads, decoding), ms.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detect_ms_per_snippet: Option<f64>,
    /// Occupancy node time per snippet, ms (absent when the detector computes the occupancy
    /// from its own 3D net pass).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub occupancy_ms_per_snippet: Option<f64>,
    /// Frames and point messages the lifter dropped because it fell behind (realtime).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lifter_dropped: Option<u64>,
    /// Snippet latency, ms: from the replayer's publication of a snippet's newest RGB frame to
    /// the snippet's boxes on `pred/obbs`, as one process sees both; p50, p99 and max over the
    /// snippets of the run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub snippet_latency_ms: Option<LatencySummary>,
    /// Wall-clock time of the run, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_s: Option<f64>,
    /// Recording time replayed, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording_s: Option<f64>,
    /// `recording_s / wall_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realtime_factor: Option<f64>,
    /// How the replayer paced the run (`realtime`, `lockstep`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pace: Option<String>,
    /// The replay rate (0: as fast as the graph allows).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate: Option<f64>,
}

/// Percentiles of a latency, ms.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Median.
    pub p50: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Largest value.
    pub max: f64,
    /// How many values.
    pub count: u64,
}

/// The evaluation of a run, as `report.json` holds it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Report {
    /// Snippet- and sequence-level 3D detection.
    pub detection: DetectionReport,
    /// The fused mesh against the GT mesh; `null` without either.
    pub surface: Option<SurfaceMetrics>,
    /// What the run cost.
    pub runtime: Runtime,
}

impl Report {
    /// The report of these metrics (class names from `class_names`), with an empty runtime.
    pub fn new(
        snippet: Option<&DetectionMetrics>,
        sequence: Option<&DetectionMetrics>,
        surface: Option<&SurfaceMetrics>,
        snippet_ground_truth: SnippetGroundTruth,
        class_names: &[&str],
    ) -> Self {
        Self {
            detection: DetectionReport {
                snippet: snippet.map(|m| DetectionSummary::new(m, class_names)),
                sequence: sequence.map(|m| DetectionSummary::new(m, class_names)),
                snippet_ground_truth,
            },
            surface: surface.copied(),
            runtime: Runtime::default(),
        }
    }

    /// `report.json`'s text (pretty-printed).
    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).expect("string keys and numbers always serialize")
    }

    /// One line of JSON (what `eval/metrics` carries).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("string keys and numbers always serialize")
    }

    /// `report.md`: the headline tables in the layout of the paper's (detection, surface).
    pub fn to_markdown(&self) -> String {
        let mut s = String::from("# egovox evaluation report\n\n## 3D detection\n\n");
        s.push_str("| level | mAP | mAP@0.25 | mAP@0.5 | precision@0.2 | recall@0.2 |\n|---|---|---|---|---|---|\n");
        let levels = [
            ("snippet", &self.detection.snippet),
            ("sequence", &self.detection.sequence),
        ];
        for (level, d) in levels {
            let g = |f: fn(&DetectionSummary) -> Option<f64>| fmt_opt(d.as_ref().and_then(f));
            let _ = writeln!(
                s,
                "| {level} | {} | {} | {} | {} | {} |",
                g(|d| d.map),
                g(|d| d.map_25),
                g(|d| d.map_50),
                g(|d| d.precision_20),
                g(|d| d.recall_20)
            );
        }
        for (level, d) in levels {
            let Some(d) = d else { continue };
            let _ = write!(
                s,
                "\n### Per class ({level} level)\n\n| class | AP | GT | predictions |\n|---|---|---|---|\n"
            );
            for (name, c) in &d.per_class {
                let _ = writeln!(
                    s,
                    "| {name} | {} | {} | {} |",
                    fmt_opt(c.ap),
                    c.num_gt,
                    c.num_pred
                );
            }
        }
        s.push_str("\n## Surface\n\n| Acc (m) | Comp (m) | Prec@5cm | Recal@5cm | F-score |\n|---|---|---|---|---|\n");
        let m = self.surface.as_ref();
        let g = |f: fn(&SurfaceMetrics) -> f64| fmt_opt(m.map(f));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} |",
            g(|m| m.acc),
            g(|m| m.comp),
            g(|m| m.prec),
            g(|m| m.recal),
            g(|m| m.fscore)
        );
        if let Some(m) = m {
            let _ = writeln!(s, "\nSample-to-mesh distance: {}.", m.distance.name());
        }
        let _ = writeln!(
            s,
            "\nSnippet-level GT: {}.",
            self.detection.snippet_ground_truth.describe()
        );
        s.push_str("\n## Runtime\n\n| key | value |\n|---|---|\n");
        // Every value the JSON holds, in its order; rounded for reading (report.json keeps
        // every digit).
        if let Ok(serde_json::Value::Object(rt)) = serde_json::to_value(&self.runtime) {
            for (k, v) in rt {
                let v = match v.as_f64() {
                    Some(x) if v.is_f64() => format!("{x:.3}"),
                    _ => v.to_string(),
                };
                let _ = writeln!(s, "| {k} | {v} |");
            }
        }
        s
    }

    /// The final numbers, one line per part, for a terminal.
    pub fn to_lines(&self) -> String {
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        let mut s = String::new();
        for (level, d) in [
            ("snippet", &self.detection.snippet),
            ("sequence", &self.detection.sequence),
        ] {
            let _ = match d {
                None => writeln!(s, "  detection ({level} level): no GT or no predictions"),
                Some(d) => writeln!(
                    s,
                    "  detection ({level} level): mAP {} mAP@0.25 {} mAP@0.5 {} precision@0.2 {} recall@0.2 {}",
                    f(d.map),
                    f(d.map_25),
                    f(d.map_50),
                    f(d.precision_20),
                    f(d.recall_20)
                ),
            };
        }
        let _ = match &self.surface {
            None => writeln!(s, "  surface: no GT mesh or no fused mesh"),
            Some(m) => writeln!(
                s,
                "  surface: acc {} m, comp {} m, prec@5cm {}, recal@5cm {}, F-score {}",
                f(Some(m.acc)),
                f(Some(m.comp)),
                f(Some(m.prec)),
                f(Some(m.recal)),
                f(Some(m.fscore))
            ),
        };
        s
    }

    /// Writes `report.json`, `report.md` and the plots into `dir`: precision-recall curves per
    /// class at IoU 0.25 and AP per class (from the snippet metrics), and the histogram of the
    /// predicted samples' distances to the GT mesh (from the surface evaluation). Returns the
    /// files written.
    pub fn write(
        &self,
        dir: &Path,
        snippet: Option<&DetectionMetrics>,
        surface: Option<&SurfaceEvaluation>,
        class_names: &[&str],
    ) -> Result<Vec<PathBuf>, MetricsError> {
        let io_err = |path: &Path| {
            let path = path.to_path_buf();
            move |source| MetricsError::Write { path, source }
        };
        let img_err = |path: &Path| {
            let path = path.to_path_buf();
            move |e: image::ImageError| MetricsError::Write {
                path,
                source: std::io::Error::other(e),
            }
        };
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let mut files = Vec::new();
        let json = dir.join("report.json");
        std::fs::write(&json, self.to_json_pretty()).map_err(io_err(&json))?;
        files.push(json);
        let md = dir.join("report.md");
        std::fs::write(&md, self.to_markdown()).map_err(io_err(&md))?;
        files.push(md);
        let name = |c: u32| {
            class_names
                .get(c as usize)
                .map_or_else(|| format!("class_{c}"), |n| n.to_string())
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
                    let mut points = vec![(0.0, 1.0)];
                    points.extend(
                        curve
                            .recall
                            .iter()
                            .copied()
                            .zip(curve.precision.iter().copied()),
                    );
                    series.push(Series {
                        name: name(c.class_id),
                        points,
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
                .map_err(img_err(&pr))?;
            files.push(pr);
            let mut chart = Chart::new("AP per class (snippets, IoU 0.05:0.50)", "AP", "");
            chart.x_range = Some((0.0, 1.0));
            let ap = dir.join("ap_per_class.png");
            bar_chart(&chart, &bars).save(&ap).map_err(img_err(&ap))?;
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
                .map_err(img_err(&h))?;
            files.push(h);
        }
        Ok(files)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_keys_keep_their_order() {
        let m = SurfaceMetrics {
            acc: 0.5,
            comp: 1.0,
            prec: 0.25,
            recal: 0.125,
            fscore: 0.0,
            prec_1cm: 0.0,
            recal_1cm: 1.0,
            distance: crate::surface::SurfaceDistance::Exact,
        };
        assert_eq!(
            surface_json(&m),
            r#"{"acc":0.5,"comp":1.0,"prec":0.25,"recal":0.125,"fscore":0.0,"prec_1cm":0.0,"recal_1cm":1.0,"distance":"exact"}"#
        );
        let d = DetectionSummary {
            map: Some(0.5),
            map_25: None,
            map_50: Some(0.0),
            precision_20: Some(1.0),
            recall_20: Some(0.5),
            per_class: BTreeMap::from([(
                "chair".to_string(),
                ClassSummary {
                    ap: Some(0.5),
                    num_gt: 2,
                    num_pred: 1,
                },
            )]),
        };
        assert_eq!(
            d.to_json(),
            r#"{"map":0.5,"map_25":null,"map_50":0.0,"precision_20":1.0,"recall_20":0.5,"per_class":{"chair":{"ap":0.5,"num_gt":2,"num_pred":1}}}"#
        );
        assert!(d.to_table().contains("chair"));
    }

    #[test]
    fn report_serialises_once_and_reads_back() {
        let surface = SurfaceMetrics {
            acc: 0.25,
            comp: 0.5,
            prec: 0.75,
            recal: 0.5,
            fscore: 0.6,
            prec_1cm: 0.125,
            recal_1cm: 0.0625,
            distance: crate::surface::SurfaceDistance::Efm3d,
        };
        let mut r = Report {
            surface: Some(surface),
            ..Default::default()
        };
        r.detection.snippet_ground_truth = SnippetGroundTruth::Visible;
        r.runtime.evaluated_snippets = 3;
        r.runtime.wall_s = Some(1.5);
        let json = r.to_json();
        assert!(
            json.starts_with(r#"{"detection":{"snippet":null,"sequence":null,"snippet_ground_truth":"visible"},"surface":{"acc":0.25,"#),
            "{json}"
        );
        // Values nobody measured are left out; the evaluator's counts are always there.
        assert!(
            json.ends_with(r#""runtime":{"evaluated_snippets":3,"unevaluated":0,"wall_s":1.5}}"#),
            "{json}"
        );
        let back: Report = serde_json::from_str(&r.to_json_pretty()).unwrap();
        assert_eq!(back, r);
        let md = r.to_markdown();
        assert!(md.contains("| snippet | - | - | - | - | - |"), "{md}");
        assert!(
            md.contains("| 0.2500 | 0.5000 | 0.7500 | 0.5000 | 0.6000 |"),
            "{md}"
        );
        assert!(md.contains("Sample-to-mesh distance: efm3d."), "{md}");
        assert!(md.contains("gt/visible), centre in its grid"), "{md}");
        assert!(md.contains("| wall_s | 1.500 |"), "{md}");
        assert!(
            r.to_lines()
                .contains("detection (snippet level): no GT or no predictions")
        );
    }

    #[test]
    fn report_files_are_written() {
        let dir = tempfile::tempdir().unwrap();
        let files = Report::default()
            .write(dir.path(), None, None, &["chair"])
            .unwrap();
        let names: Vec<_> = files
            .iter()
            .map(|f| f.file_name().unwrap().to_string_lossy().to_string())
            .collect();
        assert_eq!(names, ["report.json", "report.md"]);
        // A directory that cannot be made is named in the error.
        let blocked = dir.path().join("report.json").join("sub");
        let err = Report::default()
            .write(&blocked, None, None, &[])
            .unwrap_err();
        assert!(err.to_string().contains("report.json"), "{err}");
    }
}
