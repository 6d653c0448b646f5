//! Reading the evaluation inputs: efm3d's OBB CSV (through egovox-recording's reader, with class
//! names checked against a taxonomy) and PLY meshes, and pairing prediction and GT boxes into
//! evaluation groups by timestamp as efm3d's `evaluate_obb_csv` does.

use std::collections::BTreeMap;
use std::path::Path;

use egovox_geom::Obb;
use egovox_recording::import::{ply, read_obb_csv};

use crate::detection::{Detection, EvalGroup, GroundTruth};
use crate::error::MetricsError;
use crate::surface::TriMesh;

/// One box of an OBB CSV with its class resolved against the taxonomy.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxRecord {
    /// `time_ns` of the row.
    pub time_ns: i64,
    /// 1-based line of the row.
    pub line: u64,
    /// The box.
    pub obb: Obb,
    /// Index of the class in the taxonomy.
    pub class_id: u32,
    /// `instance` column.
    pub instance_id: i64,
    /// `prob` column.
    pub score: f64,
}

impl BoxRecord {
    /// The record as a detection.
    pub fn detection(&self) -> Detection {
        Detection {
            obb: self.obb,
            class_id: self.class_id,
            score: self.score,
        }
    }

    /// The record as a GT box.
    pub fn ground_truth(&self) -> GroundTruth {
        GroundTruth {
            obb: self.obb,
            class_id: self.class_id,
        }
    }
}

/// Lower case, spaces and hyphens as underscores: how the taxonomy's names are compared.
fn normalise(name: &str) -> String {
    name.trim().to_ascii_lowercase().replace([' ', '-'], "_")
}

/// Reads an efm3d OBB CSV; `taxonomy` lists the class names by class index (e.g.
/// [`egovox_proto::taxonomy::ASE_CLASSES`]). A missing column, a bad value or a class name the
/// taxonomy lacks is an error naming the file and line.
pub fn read_obb_boxes(path: &Path, taxonomy: &[&str]) -> Result<Vec<BoxRecord>, MetricsError> {
    let names: BTreeMap<String, u32> = taxonomy
        .iter()
        .enumerate()
        .map(|(i, n)| (normalise(n), i as u32))
        .collect();
    let rows = read_obb_csv(path)?;
    rows.into_iter()
        .map(|row| {
            let class_id = *names.get(&normalise(&row.obb.class_name)).ok_or_else(|| {
                MetricsError::UnknownClass {
                    path: path.to_path_buf(),
                    line: row.line,
                    name: row.obb.class_name.clone(),
                    known: taxonomy.join(", "),
                }
            })?;
            let obb = row.obb.to_obb().map_err(|e| MetricsError::InvalidBox {
                what: format!("{}:{}", path.display(), row.line),
                detail: e.to_string(),
            })?;
            Ok(BoxRecord {
                time_ns: row.time_ns,
                line: row.line,
                obb,
                class_id,
                instance_id: row.obb.instance_id,
                score: f64::from(row.obb.probability),
            })
        })
        .collect()
}

/// Prediction and GT boxes paired into evaluation groups.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PairedGroups {
    /// `(time_ns of the predictions, group)`, ascending time.
    pub groups: Vec<(i64, EvalGroup)>,
    /// Prediction timestamps without GT (skipped).
    pub pred_only_times: Vec<i64>,
    /// GT timestamps without predictions (skipped).
    pub gt_only_times: Vec<i64>,
}

/// Groups boxes by `time_ns`. When each side has a single timestamp (scene-level files such as
/// `tracked_scene_obbs.csv` vs `gt_scene_obbs.csv`) they form one group whatever the times;
/// otherwise (snippet-level files) equal timestamps are paired and the rest skipped.
pub fn pair_by_time(pred: &[BoxRecord], gt: &[BoxRecord]) -> PairedGroups {
    let (p, g) = (by_time(pred), by_time(gt));
    let group = |d: &[&BoxRecord], t: &[&BoxRecord]| EvalGroup {
        detections: d.iter().map(|b| b.detection()).collect(),
        ground_truth: t.iter().map(|b| b.ground_truth()).collect(),
    };
    if p.len() <= 1 && g.len() <= 1 {
        let time = p.keys().chain(g.keys()).next().copied().unwrap_or(0);
        let d = p.values().next().map_or(&[][..], |v| v.as_slice());
        let t = g.values().next().map_or(&[][..], |v| v.as_slice());
        return PairedGroups {
            groups: vec![(time, group(d, t))],
            ..Default::default()
        };
    }
    let mut out = PairedGroups::default();
    for (time, d) in &p {
        match g.get(time) {
            Some(t) => out.groups.push((*time, group(d, t))),
            None => out.pred_only_times.push(*time),
        }
    }
    out.gt_only_times = g.keys().filter(|t| !p.contains_key(t)).copied().collect();
    out
}

fn by_time(records: &[BoxRecord]) -> BTreeMap<i64, Vec<&BoxRecord>> {
    let mut m: BTreeMap<i64, Vec<&BoxRecord>> = BTreeMap::new();
    for b in records {
        m.entry(b.time_ns).or_default().push(b);
    }
    m
}

/// Reads a PLY triangle mesh (ascii or binary) as a validated [`TriMesh`] named by its path.
pub fn read_ply_mesh(path: &Path) -> Result<TriMesh, MetricsError> {
    let mesh = ply::read_ply(path)?;
    TriMesh::from_flat(path.display().to_string(), &mesh.vertices, &mesh.indices)
}
