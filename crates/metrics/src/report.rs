//! Stable JSON and readable tables of the metrics, shared by `egovox eval` and the evaluator node.
//!
//! Detection JSON: `{"map", "map_25", "map_50", "precision_20", "recall_20", "per_class":
//! {"chair": {"ap", "num_gt", "num_pred"}, ...}}`, classes sorted by name, undefined values
//! (no GT, no detections) as `null`. Surface JSON: `{"acc", "comp", "prec", "recal", "fscore",
//! "prec_1cm", "recal_1cm"}` in metres and fractions. Keys keep this order; floats are printed
//! in their shortest round-trip form.

use std::collections::BTreeMap;
use std::fmt::Write;

use serde::{Deserialize, Serialize};

use crate::detection::DetectionMetrics;
use crate::surface::SurfaceMetrics;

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
}
