//! Object ground truth as efm3d's `load_obbs_gt` reads it from ADT and AEO folders: per-object
//! box extents (`3d_bounding_box.csv`) and poses (`scene_objects.csv`) by time, -1 = static,
//! assembled into `gt/obbs` messages.
//!
//! Boxes: centre = `T_wo * ((min + max) / 2)`, size = `max - min` along the object's axes,
//! rotation = the object's, all in the world given (ADT's Y-up world is rotated to z-up here).
//! There is one message per timestamp of the dynamic objects (static objects are in every
//! message), or one at the trajectory start when every object is static.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use egovox_aria::csv::CsvReader;
use egovox_aria::{Diagnostics, FormatError, Location};
use egovox_geom::{Se3, se3_from_wxyz_t};
use egovox_proto::v1;
use nalgebra::{Translation3, Vector3};

/// Rows per object: (timestamp, value), -1 = static.
type Timed<T> = HashMap<u64, Vec<(i64, T)>>;

/// The value of an object at `t`: the row at exactly `t`, else the static row, else the latest
/// row before `t`.
fn value_at<T>(rows: &[(i64, T)], t: i64) -> Option<&T> {
    rows.iter()
        .find(|(ts, _)| *ts == t)
        .or_else(|| rows.iter().find(|(ts, _)| *ts == -1))
        .or_else(|| {
            rows.iter()
                .filter(|(ts, _)| *ts >= 0 && *ts <= t)
                .max_by_key(|(ts, _)| *ts)
        })
        .map(|(_, v)| v)
}

/// The box extents and poses of a scene's objects.
pub(crate) struct ObjectTables {
    boxes: Timed<[f64; 6]>,
    poses: Timed<Se3>,
    box_path: PathBuf,
    pose_path: PathBuf,
}

impl ObjectTables {
    /// Reads both files; objects with only one of the two are counted as skipped.
    pub(crate) fn read(
        box_path: &Path,
        pose_path: &Path,
        diag: &mut Diagnostics,
    ) -> Result<Self, FormatError> {
        let boxes = read_box_extents(box_path, diag)?;
        let poses = read_object_poses(pose_path, diag)?;
        let no_box = poses.keys().filter(|u| !boxes.contains_key(u)).count() as u64;
        let no_pose: u64 = boxes
            .iter()
            .filter(|(u, _)| !poses.contains_key(u))
            .map(|(_, rows)| rows.len() as u64)
            .sum();
        let pose_rows_no_box: u64 = poses
            .iter()
            .filter(|(u, _)| !boxes.contains_key(u))
            .map(|(_, rows)| rows.len() as u64)
            .sum();
        diag.skipped(box_path, "object without a pose", no_pose);
        diag.skipped(pose_path, "object without a 3D box", pose_rows_no_box);
        if no_box > 0 {
            let name = pose_path.file_name().unwrap_or_default().to_string_lossy();
            diag.note(format!(
                "{no_box} objects of {name} have no 3D box and are not in gt/obbs"
            ));
        }
        Ok(Self {
            boxes,
            poses,
            box_path: box_path.to_path_buf(),
            pose_path: pose_path.to_path_buf(),
        })
    }

    /// The objects with both a box and a pose, in uid order.
    pub(crate) fn objects(&self) -> Vec<u64> {
        let mut uids: Vec<u64> = self
            .poses
            .keys()
            .copied()
            .filter(|u| self.boxes.contains_key(u))
            .collect();
        uids.sort_unstable();
        uids
    }

    /// The `gt/obbs` messages (time, boxes) of the objects in `classes` (uid -> class id and
    /// name; other objects are left out, their rows counted as skipped), in the world
    /// `T_out_in * T_world_object`.
    pub(crate) fn messages(
        &self,
        classes: &HashMap<u64, (i32, String)>,
        t_out_in: &Se3,
        start_ns: i64,
        diag: &mut Diagnostics,
    ) -> Result<Vec<(i64, Vec<v1::OrientedBox>)>, FormatError> {
        let all = self.objects();
        let uids: Vec<u64> = all
            .iter()
            .copied()
            .filter(|u| classes.contains_key(u))
            .collect();
        let (boxes, poses) = (&self.boxes, &self.poses);
        let rows = |u: &u64| (boxes[u].len() as u64, poses[u].len() as u64);
        let (used_boxes, used_poses) = uids
            .iter()
            .map(rows)
            .fold((0, 0), |a, r| (a.0 + r.0, a.1 + r.1));
        let (left_boxes, left_poses) = all
            .iter()
            .filter(|u| !classes.contains_key(u))
            .map(rows)
            .fold((0, 0), |a, r| (a.0 + r.0, a.1 + r.1));
        diag.input(&self.box_path).used += used_boxes;
        diag.input(&self.pose_path).used += used_poses;
        diag.skipped(&self.box_path, "object of a class left out", left_boxes);
        diag.skipped(&self.pose_path, "object of a class left out", left_poses);

        let mut times: BTreeSet<i64> = BTreeSet::new();
        for u in &uids {
            let pose_times = poses[u].iter().map(|(t, _)| *t);
            let box_times = boxes[u].iter().map(|(t, _)| *t);
            times.extend(pose_times.chain(box_times).filter(|t| *t >= 0));
        }
        if times.is_empty() {
            times.insert(start_ns);
        }
        let mut missing_at_time = 0u64;
        let mut out = Vec::new();
        for &t in &times {
            let mut list = Vec::with_capacity(uids.len());
            for &uid in &uids {
                let (Some(t_wo), Some(e)) = (value_at(&poses[&uid], t), value_at(&boxes[&uid], t))
                else {
                    missing_at_time += 1;
                    continue;
                };
                let centre = Vector3::new(
                    (e[0] + e[1]) / 2.0,
                    (e[2] + e[3]) / 2.0,
                    (e[4] + e[5]) / 2.0,
                );
                let size = Vector3::new(e[1] - e[0], e[3] - e[2], e[5] - e[4]);
                let t_world_object = t_out_in * t_wo * Translation3::from(centre);
                let (class_id, class_name) = classes[&uid].clone();
                let instance_id = i64::try_from(uid).map_err(|_| {
                    FormatError::parse(
                        Location::file(&self.pose_path).with_column("object_uid"),
                        format!("object uid {uid} does not fit in an i64 instance id"),
                    )
                })?;
                let b = v1::OrientedBox {
                    t_world_object: Some((&t_world_object).into()),
                    size: Some(size.into()),
                    class_id,
                    class_name,
                    instance_id,
                    probability: 1.0,
                    class_probs: Vec::new(),
                };
                // A pose far out plus a box centre can still overflow: checked like the nodes do.
                if let Err(e) = b.to_obb() {
                    diag.skip_row(
                        Location::file(&self.box_path).with_column("object_uid"),
                        "invalid box",
                        format!("object {uid} at {t}: {e}; box left out"),
                    )?;
                    continue;
                }
                list.push(b);
            }
            out.push((t, list));
        }
        if missing_at_time > 0 {
            diag.note(format!(
                "{missing_at_time} (object, gt/obbs time) pairs left out: the object has no pose or box at or before that time"
            ));
        }
        Ok(out)
    }
}

/// Notes once per file that its columns were read by position.
fn note_positions(path: &Path, by_position: bool, diag: &mut Diagnostics) {
    if by_position {
        diag.note(format!(
            "{}: header names differ from ADT's; columns read by position, as efm3d does",
            path.display()
        ));
    }
}

/// `3d_bounding_box.csv`: each object's box in its own coordinates
/// (`[xmin, xmax, ymin, ymax, zmin, zmax]`, m) by time; ADT's column names, else the first
/// eight columns in that order (uid, time, extents); bad rows skipped and counted.
fn read_box_extents(
    box_path: &Path,
    diag: &mut Diagnostics,
) -> Result<Timed<[f64; 6]>, FormatError> {
    let mut boxes: Timed<[f64; 6]> = HashMap::new();
    let mut r = CsvReader::open(box_path)?;
    let (cols, by_position) = r.columns_or_positions(&[
        "object_uid",
        "timestamp[ns]",
        "p_local_obj_xmin[m]",
        "p_local_obj_xmax[m]",
        "p_local_obj_ymin[m]",
        "p_local_obj_ymax[m]",
        "p_local_obj_zmin[m]",
        "p_local_obj_zmax[m]",
    ])?;
    note_positions(box_path, by_position, diag);
    let (c_uid, c_t, c_ext) = (cols[0], cols[1], &cols[2..]);
    let mut box_rows = 0;
    'rows: while r.next_row()? {
        box_rows += 1;
        let uid = r.u64(c_uid)?;
        let t = r.i64(c_t)?;
        let mut e = [0f64; 6];
        for (k, &c) in c_ext.iter().enumerate() {
            e[k] = r.f64(c)?;
            if !e[k].is_finite() {
                diag.skip_row(
                    r.at(c),
                    "non-finite value",
                    format!("`{}` is not finite; box skipped", r.str(c)),
                )?;
                continue 'rows;
            }
        }
        if e[1] < e[0] || e[3] < e[2] || e[5] < e[4] {
            diag.skip_row(
                r.here(),
                "max < min",
                format!("object {uid}: a maximum is below its minimum; box skipped"),
            )?;
            continue;
        }
        // Finite bounds can still be too far apart for an f64 size or centre.
        if (0..3).any(|k| {
            !(e[2 * k + 1] - e[2 * k]).is_finite() || !(e[2 * k + 1] + e[2 * k]).is_finite()
        }) {
            diag.skip_row(
                r.here(),
                "box too large",
                format!("object {uid}: its size or centre overflows; box skipped"),
            )?;
            continue;
        }
        let rows = boxes.entry(uid).or_default();
        if rows.iter().any(|(ts, _)| *ts == t) {
            diag.skip_row(
                r.at(c_t),
                "duplicate timestamp",
                format!("object {uid} has two boxes at {t}; the later is skipped"),
            )?;
            continue;
        }
        rows.push((t, e));
    }
    diag.input(box_path).rows += box_rows;
    Ok(boxes)
}

/// `scene_objects.csv`: each object's `T_world_object` (quaternion w first) by time; ADT's
/// column names, else the first nine columns in that order (uid, time, t_xyz, q_wxyz); bad rows
/// skipped and counted.
fn read_object_poses(pose_path: &Path, diag: &mut Diagnostics) -> Result<Timed<Se3>, FormatError> {
    let mut poses: Timed<Se3> = HashMap::new();
    let mut r = CsvReader::open(pose_path)?;
    let (cols, by_position) = r.columns_or_positions(&[
        "object_uid",
        "timestamp[ns]",
        "t_wo_x[m]",
        "t_wo_y[m]",
        "t_wo_z[m]",
        "q_wo_w",
        "q_wo_x",
        "q_wo_y",
        "q_wo_z",
    ])?;
    note_positions(pose_path, by_position, diag);
    let (c_uid, c_t, c_p) = (cols[0], cols[1], &cols[2..]);
    let mut pose_rows = 0;
    'rows: while r.next_row()? {
        pose_rows += 1;
        let uid = r.u64(c_uid)?;
        let t = r.i64(c_t)?;
        let mut v = [0f64; 7];
        for (k, &c) in c_p.iter().enumerate() {
            v[k] = r.f64(c)?;
            if !v[k].is_finite() {
                diag.skip_row(
                    r.at(c),
                    "non-finite value",
                    format!("`{}` is not finite; pose skipped", r.str(c)),
                )?;
                continue 'rows;
            }
        }
        let pose = match se3_from_wxyz_t(v[3], v[4], v[5], v[6], [v[0], v[1], v[2]]) {
            Ok(p) => p,
            Err(e) => {
                diag.skip_row(
                    r.at(c_p[3]),
                    "invalid quaternion",
                    format!("object {uid}: {e}; pose skipped"),
                )?;
                continue;
            }
        };
        let rows = poses.entry(uid).or_default();
        if rows.iter().any(|(ts, _)| *ts == t) {
            diag.skip_row(
                r.at(c_t),
                "duplicate timestamp",
                format!("object {uid} has two poses at {t}; the later is skipped"),
            )?;
            continue;
        }
        rows.push((t, pose));
    }
    diag.input(pose_path).rows += pose_rows;
    Ok(poses)
}

/// `instances.json` (ADT's layout, also accepted in AEO folders): instance id -> `category`.
pub(crate) fn read_instance_categories(
    path: &Path,
    diag: &mut Diagnostics,
) -> Result<HashMap<u64, String>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        FormatError::parse(
            Location::line(path, e.line() as u64),
            format!("not JSON: {e}"),
        )
    })?;
    let obj = v.as_object().ok_or_else(|| {
        FormatError::parse(
            Location::file(path),
            "expected an object of instance id -> instance",
        )
    })?;
    let mut out = HashMap::new();
    for (k, inst) in obj {
        let uid: u64 = k.parse().map_err(|_| {
            FormatError::parse(
                Location::file(path).with_column(k.clone()),
                "instance key is not an integer id",
            )
        })?;
        out.insert(uid, inst["category"].as_str().unwrap_or("").to_string());
    }
    let input = diag.input(path);
    input.rows += out.len() as u64;
    input.used += out.len() as u64;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_lookup_prefers_exact_then_static_then_latest() {
        let rows = vec![(-1, 'a'), (10, 'b'), (20, 'c')];
        assert_eq!(value_at(&rows, 20), Some(&'c'));
        assert_eq!(value_at(&rows, 15), Some(&'a'));
        let dynamic = vec![(10, 'b'), (20, 'c')];
        assert_eq!(value_at(&dynamic, 15), Some(&'b'));
        assert_eq!(value_at(&dynamic, 5), None);
    }

    /// efm3d reads these files by position: other header names give the same tables.
    #[test]
    fn renamed_headers_are_read_by_position() {
        let dir = tempfile::tempdir().unwrap();
        let (b, p) = (dir.path().join("b.csv"), dir.path().join("p.csv"));
        std::fs::write(&b, "# Object UID, Timestamp ( ns ), p_local_obj.xmin, p_local_obj.xmax, p_local_obj.ymin, p_local_obj.ymax, p_local_obj.zmin, p_local_obj.zmax\n7,-1,-1,1,-2,2,0,1\n").unwrap();
        std::fs::write(&p, "uid,ts,tx,ty,tz,qw,qx,qy,qz\n7,-1,1,2,3,1,0,0,0\n").unwrap();
        let mut diag = Diagnostics::new(false);
        let tables = ObjectTables::read(&b, &p, &mut diag).unwrap();
        let classes = HashMap::from([(7u64, (3, "chair".to_string()))]);
        let m = tables
            .messages(&classes, &Se3::identity(), 5, &mut diag)
            .unwrap();
        assert_eq!(m.len(), 1);
        assert_eq!(m[0].0, 5);
        let obb = m[0].1[0].to_obb().unwrap();
        assert_eq!(obb.size, Vector3::new(2.0, 4.0, 1.0));
        assert_eq!(
            obb.t_world_object.translation.vector,
            Vector3::new(1.0, 2.0, 3.5)
        );
        assert_eq!(
            diag.notes()
                .iter()
                .filter(|n| n.contains("by position"))
                .count(),
            2
        );
        // Too few columns, named or not: an error naming the file.
        std::fs::write(&p, "uid,ts,tx\n7,-1,1\n").unwrap();
        let e = ObjectTables::read(&b, &p, &mut diag)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("p.csv") && e.contains("9 columns"), "{e}");
    }
}
