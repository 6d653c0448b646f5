//! Aria Everyday Objects sequence folders, as `aria_dataset_downloader` lays them out and
//! efm3d's `eval.py --aeo` reads them (`data/aeo/<seq>/main.vrs`).
//!
//! | input (the first of each list that exists and is not empty, as efm3d looks) | topic |
//! |---|---|
//! | `main.vrs` frames + the closed-loop pose at the frame time + the nearest online calibration | `sensor/{rgb,slam-left,slam-right}/frame` (JPEG) |
//! | `closed_loop_framerate_trajectory.csv`, `closed_loop_trajectory.csv`, `mps/slam/closed_loop_trajectory.csv`, `slam/closed_loop_trajectory.csv` | the poses (MPS world: gravity -z, unchanged) |
//! | semi-dense points, observations and `online_calibration.jsonl` beside that trajectory | `sensor/points` |
//! | `scene/3d_bounding_box.csv` or `3d_bounding_box.csv` + `scene/scene_objects.csv` or `scene_objects.csv` | `gt/obbs` |
//! | `scene/instances_fix.csv`, `scene/instances.csv` (`instance_uid, prototype_uid`) or `instances.json` (`category`) | the class of each box |
//! | 2D boxes: `2d_bounding_box.csv`, `2d_bounding_box_rgb.csv` or `sensor_0_2d_bounding_box.csv` (RGB), `..._2` / `_left_slam` / `sensor_1_` and `..._3` / `_right_slam` / `sensor_2_` (SLAM) | `gt/visible` |
//!
//! Classes follow efm3d's AEO rule: a prototype name is looked up exactly in
//! `aeo_to_efm.csv` ([`map_aeo_category`]), and objects of other prototypes are left out of
//! `gt/obbs` (counted in the report). The CSVs are read by ADT's column names when they have
//! them, else by position, as efm3d reads them. A 2D box marks its object visible at its
//! timestamp when it is finite and not efm3d's "outside the image" mark (both x or both y
//! bounds at or below 0, after clamping at 0); a 2D file with 8 columns is ADT's format (one file
//! for the three cameras: stream, object, time, box, visibility ratio).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use egovox_aria::csv::CsvReader;
use egovox_aria::taxonomy::map_aeo_category;
use egovox_aria::trajectory::Trajectory;
use egovox_aria::{Diagnostics, FormatError, Location};
use egovox_geom::Se3;

use crate::gt_objects::{ObjectTables, read_instance_categories};
use crate::mps::{MpsSource, import_mps_source};
use crate::report::ImportReport;
use crate::sink::SceneItem;
use crate::{ImportError, ImportKind, ImportOptions, source_dir};

/// Trajectory files of an AEO sequence, in efm3d's order (`load_trajectory_aeo`), then MPS's
/// own `slam/` folder.
const TRAJECTORIES: &[&str] = &[
    "closed_loop_framerate_trajectory.csv",
    "closed_loop_trajectory.csv",
    "mps/slam/closed_loop_trajectory.csv",
    "slam/closed_loop_trajectory.csv",
];

/// 2D box files per camera (RGB, SLAM left, SLAM right), in efm3d's order (`load_obbs_gt`).
const BOXES_2D: [&[&str]; 3] = [
    &[
        "2d_bounding_box.csv",
        "2d_bounding_box_rgb.csv",
        "sensor_0_2d_bounding_box.csv",
    ],
    &[
        "2d_bounding_box_2.csv",
        "2d_bounding_box_left_slam.csv",
        "sensor_1_2d_bounding_box.csv",
    ],
    &[
        "2d_bounding_box_3.csv",
        "2d_bounding_box_right_slam.csv",
        "sensor_2_2d_bounding_box.csv",
    ],
];

/// The first of `names` under `dir` that is a file with content (efm3d's `exists_nonzero_path`).
fn first_nonempty(dir: &Path, names: &[&str]) -> Option<PathBuf> {
    names
        .iter()
        .map(|n| dir.join(n))
        .find(|p| std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.len() > 0))
}

/// Imports an AEO sequence folder into `out` (see the module docs for the mapping).
pub fn import_aeo(
    src: &Path,
    out: &Path,
    options: &ImportOptions,
) -> Result<ImportReport, ImportError> {
    options.validate()?;
    source_dir(src)?;
    let trajectory = first_nonempty(src, TRAJECTORIES).ok_or_else(|| FormatError::MissingFile {
        path: src.join("mps/slam/closed_loop_trajectory.csv"),
        what: format!(
            "the AEO sequence's closed-loop trajectory (looked for {})",
            TRAJECTORIES.join(", ")
        ),
    })?;
    let slam = trajectory.parent().unwrap_or(src).to_path_buf();
    let vrs = options.vrs.clone().unwrap_or_else(|| src.join("main.vrs"));
    if !options.no_images && !vrs.is_file() {
        return Err(FormatError::MissingFile {
            path: vrs,
            what: "the AEO recording (pass --no-images to import poses, points and boxes only)"
                .into(),
        }
        .into());
    }
    let source = MpsSource {
        src,
        slam,
        trajectory,
        vrs: Some(vrs),
        kind: ImportKind::Aeo,
    };
    import_mps_source(&source, out, options, |traj: &Trajectory, diag| {
        read_aeo_ground_truth(src, traj.samples[0].t_ns, diag)
    })
}

/// The `gt/obbs` and `gt/visible` items of an AEO folder (static boxes at `start_ns`).
pub(crate) fn read_aeo_ground_truth(
    src: &Path,
    start_ns: i64,
    diag: &mut Diagnostics,
) -> Result<Vec<(i64, SceneItem)>, FormatError> {
    let mut items = Vec::new();
    let box_path = first_nonempty(src, &["scene/3d_bounding_box.csv", "3d_bounding_box.csv"]);
    let pose_path = first_nonempty(src, &["scene/scene_objects.csv", "scene_objects.csv"]);
    match (box_path, pose_path) {
        (Some(box_path), Some(pose_path)) => {
            let tables = ObjectTables::read(&box_path, &pose_path, diag)?;
            let classes = aeo_classes(src, &tables.objects(), diag)?;
            // AEO's objects are in the MPS world of the trajectory: no change of frame.
            for (t, boxes) in tables.messages(&classes, &Se3::identity(), start_ns, diag)? {
                items.push((t, SceneItem::Boxes(boxes)));
            }
        }
        _ => diag.note("no 3d_bounding_box.csv / scene_objects.csv (or scene/...): no gt/obbs"),
    }
    // efm3d's choice: the RGB file alone, ADT's all-camera format when it has 8 columns, the
    // three cameras when both SLAM files exist too.
    let [rgb, left, right] = BOXES_2D.map(|names| first_nonempty(src, names));
    let mut visible: BTreeMap<i64, BTreeSet<i64>> = BTreeMap::new();
    match (rgb, left, right) {
        (None, ..) => diag.note(
            "no RGB 2D box file: no gt/visible (the evaluator falls back to the boxes in the grid)",
        ),
        (Some(rgb), _, _) if header_len(&rgb)? == 8 => {
            read_2d_boxes(&rgb, true, &mut visible, diag)?;
        }
        (Some(rgb), Some(left), Some(right)) => {
            for f in [rgb, left, right] {
                read_2d_boxes(&f, false, &mut visible, diag)?;
            }
        }
        (Some(rgb), ..) => {
            diag.note("2D boxes of the RGB camera only (both SLAM files are needed for the three)");
            read_2d_boxes(&rgb, false, &mut visible, diag)?;
        }
    }
    for (t, ids) in visible {
        items.push((t, SceneItem::Visible(ids.into_iter().collect())));
    }
    Ok(items)
}

/// The number of header columns of a CSV file.
fn header_len(path: &Path) -> Result<usize, FormatError> {
    Ok(CsvReader::open(path)?.header().len())
}

/// The class (EFM `sem_id` and name) of each object whose prototype AEO's mapping knows.
fn aeo_classes(
    src: &Path,
    objects: &[u64],
    diag: &mut Diagnostics,
) -> Result<HashMap<u64, (i32, String)>, FormatError> {
    let Some(path) = first_nonempty(
        src,
        &[
            "scene/instances_fix.csv",
            "scene/instances.csv",
            "instances.json",
        ],
    ) else {
        return Err(FormatError::MissingFile {
            path: src.join("scene/instances.csv"),
            what: "the AEO instance list (scene/instances_fix.csv, scene/instances.csv or instances.json): without it no box has a class".into(),
        });
    };
    let prototypes = if path.extension().is_some_and(|e| e == "json") {
        read_instance_categories(&path, diag)?
    } else {
        read_instances_csv(&path, diag)?
    };
    let mut classes = HashMap::new();
    let mut unmapped: BTreeMap<&str, usize> = BTreeMap::new();
    let mut without_entry = 0usize;
    for uid in objects {
        match prototypes.get(uid) {
            Some(proto) => match map_aeo_category(proto) {
                Some((id, name)) => {
                    classes.insert(*uid, (id, name.to_string()));
                }
                None => *unmapped.entry(proto.as_str()).or_default() += 1,
            },
            None => without_entry += 1,
        }
    }
    if !unmapped.is_empty() {
        let list: Vec<String> = unmapped.iter().map(|(p, n)| format!("{p} ({n})")).collect();
        diag.note(format!(
            "objects of prototypes outside aeo_to_efm left out of gt/obbs, as efm3d does: {}",
            list.join(", ")
        ));
    }
    if without_entry > 0 {
        diag.warn(
            Location::file(&path),
            format!("{without_entry} objects with a box and a pose have no instance entry; left out of gt/obbs"),
        )?;
    }
    Ok(classes)
}

/// `instances.csv`: `instance_uid, prototype_uid` by position after the header, as efm3d's
/// `load_instances` reads it.
fn read_instances_csv(
    path: &Path,
    diag: &mut Diagnostics,
) -> Result<HashMap<u64, String>, FormatError> {
    let mut r = CsvReader::open(path)?;
    let mut out = HashMap::new();
    while r.next_row()? {
        diag.input(path).rows += 1;
        let uid = r.u64(0)?;
        let proto = r.str(1).to_string();
        if proto.is_empty() {
            diag.skip_row(
                r.at(1),
                "empty prototype",
                format!("instance {uid} has no prototype"),
            )?;
            continue;
        }
        if let Some(old) = out.insert(uid, proto.clone())
            && old != proto
        {
            return Err(FormatError::parse(
                r.at(1),
                format!("instance {uid} is listed as `{old}` and as `{proto}`"),
            ));
        }
        diag.input(path).used += 1;
    }
    Ok(out)
}

/// Adds the objects a 2D box file shows, per timestamp, to `visible`. `adt` = ADT's 8-column
/// format (stream, object, time, x_min, x_max, y_min, y_max, ratio), else efm3d's 6 columns
/// (object, time, x_min, x_max, y_min, y_max); both by position after the header.
fn read_2d_boxes(
    path: &Path,
    adt: bool,
    visible: &mut BTreeMap<i64, BTreeSet<i64>>,
    diag: &mut Diagnostics,
) -> Result<(), FormatError> {
    let mut r = CsvReader::open(path)?;
    let first = usize::from(adt);
    let (c_uid, c_t, c_box) = (first, first + 1, first + 2..first + 6);
    'rows: while r.next_row()? {
        diag.input(path).rows += 1;
        let mut b = [0f64; 4];
        for (k, c) in c_box.clone().enumerate() {
            // genfromtxt fills missing cells with NaN: efm3d skips those rows.
            let s = r.str(c);
            let v = if s.is_empty() { f64::NAN } else { r.f64(c)? };
            if !v.is_finite() {
                diag.skipped(path, "2D box with a missing or non-finite bound", 1);
                continue 'rows;
            }
            b[k] = v.max(0.0);
        }
        let uid = r.u64(c_uid)?;
        let t = r.i64(c_t)?;
        let Ok(uid) = i64::try_from(uid) else {
            diag.skip_row(
                r.at(c_uid),
                "object uid out of range",
                format!("object uid {uid} does not fit in an i64 instance id"),
            )?;
            continue;
        };
        let [x_min, x_max, y_min, y_max] = b;
        if (x_min <= 0.0 && x_max <= 0.0) || (y_min <= 0.0 && y_max <= 0.0) {
            diag.skipped(path, "2D box outside the image (efm3d's mark)", 1);
            continue;
        }
        visible.entry(t).or_default().insert(uid);
        diag.input(path).used += 1;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn visibility_follows_efm3d_rules() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sensor_0_2d_bounding_box.csv");
        std::fs::write(
            &p,
            "# Object_UID, timestamp [nanoseconds], x_min [pixel], x_max [pixel], y_min [pixel], y_max [pixel]\n\
             1,100,10,20,10,20\n\
             2,100,-5,0,10,20\n\
             3,100,10,20,nan,20\n\
             4,100,10,20,,20\n\
             5,200,-3,20,-1,20\n",
        )
        .unwrap();
        let mut visible = BTreeMap::new();
        let mut diag = Diagnostics::new(false);
        read_2d_boxes(&p, false, &mut visible, &mut diag).unwrap();
        let got: Vec<(i64, Vec<i64>)> = visible
            .into_iter()
            .map(|(t, s)| (t, s.into_iter().collect()))
            .collect();
        // 2: both x bounds at or below 0; 3 and 4: a missing bound; 5: clamped to 0 but both
        // maxima positive, so visible.
        assert_eq!(got, [(100, vec![1]), (200, vec![5])]);
    }

    #[test]
    fn conflicting_instance_rows_are_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("instances.csv");
        std::fs::write(
            &p,
            "instance_uid,prototype_uid\n7,Chair\n8,Table\n7,Couch\n",
        )
        .unwrap();
        let e = read_instances_csv(&p, &mut Diagnostics::new(false))
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("instances.csv:4") && e.contains("`Chair` and as `Couch`"),
            "{e}"
        );
    }
}
