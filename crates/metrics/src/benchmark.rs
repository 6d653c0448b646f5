//! The EFM3D benchmark's tables from per-sequence results, as efm3d's `eval.py` aggregates them:
//! per-sequence metrics averaged over the sequences (its `mean_metrics.json`) and the sequence
//! level mAP of all sequences jointly, one evaluation group per sequence (its
//! `joint_metrics.json`: `obb_eval_dataset` over `tracked_scene_obbs.csv` vs
//! `gt_scene_obbs.csv`). Results are files, so shards of a benchmark run on different machines
//! merge by reading their folders.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::detection::{DetectionEvalConfig, DetectionMetrics, EvalGroup, evaluate_detections};
use crate::error::MetricsError;
use crate::io::{Taxonomy, read_obb_boxes};
use crate::surface::SurfaceMetrics;

/// File names inside a sequence's result folder.
pub const RESULT_FILE: &str = "result.json";
/// Why a sequence has no result.
pub const SKIPPED_FILE: &str = "skipped.json";
/// The tracked scene (efm3d's `tracked_scene_obbs.csv`).
pub const TRACKED_OBBS_FILE: &str = "scene_obbs.csv";
/// The GT scene (efm3d's `gt_scene_obbs.csv`).
pub const GT_OBBS_FILE: &str = "gt_scene_obbs.csv";

/// One sequence's numbers (written as `result.json` in its folder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceResult {
    /// `ase`, `sim`, `adt` or `aeo`.
    pub dataset: String,
    /// The sequence's name (its folder in the dataset).
    pub sequence: String,
    /// Snippets evaluated.
    pub snippets: u64,
    /// Snippet-level mAP (IoU 0.05:0.50).
    pub snippet_map: Option<f64>,
    /// Snippet-level mAP at IoU 0.25.
    pub snippet_map_25: Option<f64>,
    /// Sequence-level mAP of this sequence alone.
    pub sequence_map: Option<f64>,
    /// Sequence-level mAP at IoU 0.25.
    pub sequence_map_25: Option<f64>,
    /// Surface metrics of the fused mesh against the GT mesh.
    pub surface: Option<SurfaceMetrics>,
    /// Wall time of the sequence's run (import and graph), seconds.
    pub wall_s: f64,
}

/// A sequence left out, and why (written as `skipped.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedSequence {
    /// `ase`, `adt` or `aeo`.
    pub dataset: String,
    /// The sequence's name.
    pub sequence: String,
    /// What went wrong.
    pub reason: String,
}

/// What a benchmark folder (or several, merged) holds.
#[derive(Debug, Clone, Default)]
pub struct BenchmarkResults {
    /// Each result with its folder.
    pub done: Vec<(PathBuf, SequenceResult)>,
    /// Sequences without a result.
    pub skipped: Vec<SkippedSequence>,
}

impl BenchmarkResults {
    /// Reads every `<out>/<dataset>/<sequence>/{result,skipped}.json` of the folders. A sequence
    /// present in several folders counts once (the first done one).
    pub fn read(outs: &[PathBuf]) -> Result<Self, MetricsError> {
        let mut r = BenchmarkResults::default();
        for out in outs {
            for ds in sorted_dirs(out)? {
                for seq in sorted_dirs(&ds)? {
                    let done = seq.join(RESULT_FILE);
                    let skipped = seq.join(SKIPPED_FILE);
                    if done.is_file() {
                        let res: SequenceResult = read_json(&done)?;
                        let dup = r
                            .done
                            .iter()
                            .any(|(_, d)| d.dataset == res.dataset && d.sequence == res.sequence);
                        if !dup {
                            r.done.push((seq.clone(), res));
                        }
                    } else if skipped.is_file() {
                        r.skipped.push(read_json(&skipped)?);
                    }
                }
            }
        }
        // A sequence skipped by one shard and done by another is done.
        let done_names: Vec<(String, String)> = r
            .done
            .iter()
            .map(|(_, d)| (d.dataset.clone(), d.sequence.clone()))
            .collect();
        r.skipped
            .retain(|s| !done_names.contains(&(s.dataset.clone(), s.sequence.clone())));
        r.done
            .sort_by(|a, b| (&a.1.dataset, &a.1.sequence).cmp(&(&b.1.dataset, &b.1.sequence)));
        Ok(r)
    }

    /// The results of one dataset.
    pub fn of(&self, dataset: &str) -> Vec<&(PathBuf, SequenceResult)> {
        self.done
            .iter()
            .filter(|(_, r)| r.dataset == dataset)
            .collect()
    }
}

fn sorted_dirs(dir: &Path) -> Result<Vec<PathBuf>, MetricsError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| MetricsError::Io {
            path: dir.to_path_buf(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    v.sort();
    Ok(v)
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, MetricsError> {
    let text = std::fs::read_to_string(path).map_err(|source| MetricsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| MetricsError::Taxonomy {
        path: path.to_path_buf(),
        line: e.line() as u64,
        detail: format!("not a benchmark result: {e}"),
    })
}

/// The sequence-level mAP of several sequences jointly: one group per sequence, its tracked
/// scene against its GT scene (classes from the files, efm3d's rule).
pub fn joint_sequence_metrics(
    dirs: &[&Path],
    config: &DetectionEvalConfig,
) -> Result<Option<DetectionMetrics>, MetricsError> {
    let mut groups = Vec::new();
    let mut files = Vec::new();
    for d in dirs {
        let (pred_path, gt_path) = (d.join(TRACKED_OBBS_FILE), d.join(GT_OBBS_FILE));
        if !pred_path.is_file() || !gt_path.is_file() {
            continue;
        }
        let pred = read_obb_boxes(&pred_path, None)?;
        let gt = read_obb_boxes(&gt_path, None)?;
        groups.push(EvalGroup {
            detections: pred.iter().map(|b| b.detection()).collect(),
            ground_truth: gt.iter().map(|b| b.ground_truth()).collect(),
        });
        files.push((gt_path, gt));
        files.push((pred_path, pred));
    }
    if groups.is_empty() || groups.iter().all(|g| g.ground_truth.is_empty()) {
        return Ok(None);
    }
    let refs: Vec<(&Path, &[crate::io::BoxRecord])> = files
        .iter()
        .map(|(p, b)| (p.as_path(), b.as_slice()))
        .collect();
    Taxonomy::of_records(&refs)?;
    Ok(Some(evaluate_detections(&groups, config)?))
}

fn mean(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = values.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn f3(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.3}"))
}

/// The paper's EVL rows (EFM3D, tables 2 and 3).
const PAPER_ASE: &str = "| EVL (paper) | 0.40 | 0.75 | 0.057 | 0.877 | 0.822 | 0.405 | 100 |";
const PAPER_ADT: &str = "| EVL (paper) | 0.182 | 3.105 | 0.594 | 0.106 | 6 |";
const PAPER_AEO: &str = "| EVL (paper) | 0.22 | 25 |";

/// `BENCHMARK.md`: per dataset the paper's table with egovox's row and EVL's, the sequences
/// and what was skipped. `header` says how the numbers were made (command, model, distance).
pub fn benchmark_markdown(
    results: &BenchmarkResults,
    header: &str,
    config: &DetectionEvalConfig,
) -> Result<String, MetricsError> {
    let mut s = String::from("# EFM3D benchmark\n\n");
    s.push_str(header);
    s.push_str(
        "\n\nSnippet mAP and surface metrics are per-sequence values averaged over the sequences \
         (efm3d's `mean_metrics.json`); sequence mAP is one evaluation of all sequences' tracked \
         scenes, one group per sequence (efm3d's `joint_metrics.json`). mAP over IoU \
         0.05:0.05:0.50; surface distances in metres, precision and recall at 5 cm.\n",
    );
    for ds in ["ase", "sim", "adt", "aeo"] {
        let rows = results.of(ds);
        if rows.is_empty() {
            continue;
        }
        let dirs: Vec<&Path> = rows.iter().map(|(d, _)| d.as_path()).collect();
        let joint = joint_sequence_metrics(&dirs, config)?;
        let snip = mean(rows.iter().map(|(_, r)| r.snippet_map));
        let surf = |f: fn(&SurfaceMetrics) -> f64| {
            mean(rows.iter().map(|(_, r)| r.surface.as_ref().map(f)))
        };
        let n = rows.len();
        let distance = rows
            .iter()
            .find_map(|(_, r)| r.surface.map(|m| m.distance.name()))
            .unwrap_or("-");
        match ds {
            "ase" | "sim" => {
                let title = if ds == "ase" {
                    "ASE"
                } else {
                    "Simulated scenes (egovox sim; the paper's rows are ASE's, for scale only)"
                };
                let _ = writeln!(s, "\n## {title}\n");
                s.push_str("| | snippet mAP | sequence mAP | Acc | Comp | Prec | Recal | sequences |\n|---|---|---|---|---|---|---|---|\n");
                let _ = writeln!(
                    s,
                    "| egovox | {} | {} | {} | {} | {} | {} | {n} |",
                    f3(snip),
                    f3(joint.as_ref().and_then(|m| m.map)),
                    f3(surf(|m| m.acc)),
                    f3(surf(|m| m.comp)),
                    f3(surf(|m| m.prec)),
                    f3(surf(|m| m.recal))
                );
                let _ = writeln!(s, "{PAPER_ASE}");
            }
            "adt" => {
                let _ = writeln!(s, "\n## ADT (surface)\n");
                s.push_str(
                    "| | Acc | Comp | Prec | Recal | sequences |\n|---|---|---|---|---|---|\n",
                );
                let _ = writeln!(
                    s,
                    "| egovox | {} | {} | {} | {} | {n} |",
                    f3(surf(|m| m.acc)),
                    f3(surf(|m| m.comp)),
                    f3(surf(|m| m.prec)),
                    f3(surf(|m| m.recal))
                );
                let _ = writeln!(s, "{PAPER_ADT}");
            }
            _ => {
                let _ = writeln!(s, "\n## AEO (3D detection)\n");
                s.push_str("| | sequence mAP | sequences |\n|---|---|---|\n");
                let _ = writeln!(
                    s,
                    "| egovox | {} | {n} |",
                    f3(joint.as_ref().and_then(|m| m.map))
                );
                let _ = writeln!(s, "{PAPER_AEO}");
            }
        }
        let _ = writeln!(s, "\nSample-to-mesh distance: {distance}.\n");
        s.push_str("| sequence | snippets | snippet mAP | sequence mAP | Acc | Comp | Prec | Recal | wall (s) |\n|---|---|---|---|---|---|---|---|---|\n");
        for (_, r) in &rows {
            let m = r.surface.as_ref();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {:.0} |",
                r.sequence,
                r.snippets,
                f3(r.snippet_map),
                f3(r.sequence_map),
                f3(m.map(|m| m.acc)),
                f3(m.map(|m| m.comp)),
                f3(m.map(|m| m.prec)),
                f3(m.map(|m| m.recal)),
                r.wall_s
            );
        }
    }
    if !results.skipped.is_empty() {
        s.push_str("\n## Skipped sequences\n\n| dataset | sequence | reason |\n|---|---|---|\n");
        for k in &results.skipped {
            let _ = writeln!(
                s,
                "| {} | {} | {} |",
                k.dataset,
                k.sequence,
                k.reason.replace('|', "/").replace('\n', " ")
            );
        }
    }
    Ok(s)
}
