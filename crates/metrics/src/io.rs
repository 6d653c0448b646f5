//! Reading the evaluation inputs: efm3d's OBB CSV (through egovox-recording's reader, with class
//! names checked against a taxonomy) and PLY meshes, and pairing prediction and GT boxes into
//! evaluation groups by timestamp as efm3d's `evaluate_obb_csv` does.

use std::collections::BTreeMap;
use std::path::Path;

use egovox_aria::{ply, read_obb_csv};
use egovox_geom::Obb;

use crate::detection::{Detection, EvalGroup, GroundTruth};
use crate::error::MetricsError;
use crate::surface::TriMesh;

/// One box of an OBB CSV: its class is the row's `sem_id`, as efm3d uses it.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxRecord {
    /// `time_ns` of the row.
    pub time_ns: i64,
    /// 1-based line of the row.
    pub line: u64,
    /// The box.
    pub obb: Obb,
    /// `sem_id` column.
    pub class_id: u32,
    /// `name` column.
    pub class_name: String,
    /// `instance` column.
    pub instance_id: i64,
    /// `prob` column; -1 for a box without a probability (efm3d's mark for GT and mappers).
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

    /// Whether the row had a probability (`prob` other than -1).
    pub fn has_score(&self) -> bool {
        self.score != -1.0
    }
}

/// Lower case, spaces and hyphens as underscores: how class names are compared.
fn normalise(name: &str) -> String {
    name.trim().to_ascii_lowercase().replace([' ', '-'], "_")
}

/// Class names by `sem_id`: a known list (the ASE taxonomy, efm3d's `sem_name,sem_id` files), or
/// what OBB CSV files say, with efm3d's rule that a `sem_id` has one name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Taxonomy {
    /// `sem_id` -> (name, where it was first given).
    names: BTreeMap<u32, (String, String)>,
}

impl Taxonomy {
    /// The ASE taxonomy of EFM3D (29 classes).
    pub fn ase() -> Self {
        Self::from_names(&egovox_proto::taxonomy::ASE_CLASSES, "the ASE taxonomy")
    }

    /// Names indexed by `sem_id`.
    pub fn from_names(names: &[&str], origin: &str) -> Self {
        Self {
            names: names
                .iter()
                .enumerate()
                .map(|(i, n)| (i as u32, (n.to_string(), origin.to_string())))
                .collect(),
        }
    }

    /// Reads efm3d's taxonomy CSV (`config/taxonomy/ase_sem_name_to_id.csv`: a header with
    /// `sem_name` and `sem_id` columns, one class per row). Errors name the file and line.
    pub fn read_csv(path: &Path) -> Result<Self, MetricsError> {
        let text = std::fs::read_to_string(path).map_err(|source| MetricsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let bad = |line: usize, detail: String| MetricsError::Taxonomy {
            path: path.to_path_buf(),
            line: line as u64,
            detail,
        };
        let mut lines = text.lines().enumerate();
        let (_, header) = lines
            .next()
            .ok_or_else(|| bad(1, "the file is empty".into()))?;
        let cols: Vec<String> = header.split(',').map(|c| c.trim().to_string()).collect();
        let col = |n: &str| {
            cols.iter()
                .position(|c| c == n)
                .ok_or_else(|| bad(1, format!("no `{n}` column (header: {header})")))
        };
        let (c_name, c_id) = (col("sem_name")?, col("sem_id")?);
        let mut t = Taxonomy::default();
        for (i, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            let (Some(name), Some(id)) = (cells.get(c_name), cells.get(c_id)) else {
                return Err(bad(i + 1, format!("{} cells, too few", cells.len())));
            };
            let id: u32 = id
                .parse()
                .map_err(|_| bad(i + 1, format!("sem_id `{id}` is not a class index")))?;
            t.add(id, name, &format!("{}:{}", path.display(), i + 1))?;
        }
        Ok(t)
    }

    /// Adds a name for `sem_id`; a different name than the one already given is an error.
    fn add(&mut self, sem_id: u32, name: &str, origin: &str) -> Result<(), MetricsError> {
        match self.names.get(&sem_id) {
            Some((known, first)) if normalise(known) != normalise(name) => {
                Err(MetricsError::ClassConflict {
                    sem_id,
                    first: format!("`{known}` ({first})"),
                    second: format!("`{name}` ({origin})"),
                })
            }
            Some(_) => Ok(()),
            None => {
                self.names
                    .insert(sem_id, (name.to_string(), origin.to_string()));
                Ok(())
            }
        }
    }

    /// The classes that boxes name, with efm3d's rule: one name per `sem_id` across all of
    /// them, a conflict is an error naming both places.
    pub fn of_records(files: &[(&Path, &[BoxRecord])]) -> Result<Self, MetricsError> {
        let mut t = Taxonomy::default();
        for (path, records) in files {
            for r in *records {
                t.add(
                    r.class_id,
                    &r.class_name,
                    &format!("{}:{}", path.display(), r.line),
                )?;
            }
        }
        Ok(t)
    }

    /// The name of a class.
    pub fn name(&self, sem_id: u32) -> Option<&str> {
        self.names.get(&sem_id).map(|(n, _)| n.as_str())
    }

    /// Names indexed by `sem_id` up to the largest one (`sem_id_<k>` where none is known), for
    /// reports.
    pub fn names_by_id(&self) -> Vec<String> {
        let n = self.names.keys().next_back().map_or(0, |k| *k as usize + 1);
        (0..n as u32)
            .map(|i| {
                self.name(i)
                    .map_or_else(|| format!("sem_id_{i}"), str::to_string)
            })
            .collect()
    }

    /// Number of classes.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether no class is known.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Checks a box's class against this list: its `sem_id` must be here with the same name.
    fn check(&self, path: &Path, r: &BoxRecord) -> Result<(), MetricsError> {
        match self.name(r.class_id) {
            Some(n) if normalise(n) == normalise(&r.class_name) => Ok(()),
            // A name the list knows under another id, or not at all.
            _ if self
                .names
                .values()
                .all(|(n, _)| normalise(n) != normalise(&r.class_name)) =>
            {
                Err(MetricsError::UnknownClass {
                    path: path.to_path_buf(),
                    line: r.line,
                    name: r.class_name.clone(),
                    known: self
                        .names
                        .values()
                        .map(|(n, _)| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                })
            }
            known => Err(MetricsError::ClassConflict {
                sem_id: r.class_id,
                first: format!("`{}` (the taxonomy)", known.unwrap_or("no class")),
                second: format!("`{}` ({}:{})", r.class_name, path.display(), r.line),
            }),
        }
    }
}

/// Reads an efm3d OBB CSV. The class of a box is its `sem_id`; with a `taxonomy` each row's
/// `sem_id` and `name` must agree with it. A missing column, a bad value, a negative `sem_id` or
/// a class the taxonomy does not have is an error naming the file and line. `prob` -1 (no
/// probability) is kept as the score -1.
pub fn read_obb_boxes(
    path: &Path,
    taxonomy: Option<&Taxonomy>,
) -> Result<Vec<BoxRecord>, MetricsError> {
    let rows = read_obb_csv(path)?;
    let mut out = Vec::with_capacity(rows.len());
    for row in rows {
        let class_id = u32::try_from(row.obb.class_id).map_err(|_| MetricsError::InvalidBox {
            what: format!("{}:{}", path.display(), row.line),
            detail: format!("sem_id {} is not a class index", row.obb.class_id),
        })?;
        let obb = row.obb.to_obb().map_err(|e| MetricsError::InvalidBox {
            what: format!("{}:{}", path.display(), row.line),
            detail: e.to_string(),
        })?;
        let r = BoxRecord {
            time_ns: row.time_ns,
            line: row.line,
            obb,
            class_id,
            class_name: row.obb.class_name.clone(),
            instance_id: row.obb.instance_id,
            score: row.prob.map_or(-1.0, f64::from),
        };
        if let Some(t) = taxonomy {
            t.check(path, &r)?;
        }
        out.push(r);
    }
    Ok(out)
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
