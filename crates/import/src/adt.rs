//! Aria Digital Twin sequence folders.
//!
//! | input | topic |
//! |---|---|
//! | `video.vrs` camera-rgb, camera-slam-left/right + factory calibration + `aria_trajectory.csv` interpolated at the frame time | `sensor/{rgb,slam-left,slam-right}/frame` (JPEG) |
//! | `depth_images.vrs` (when the sequence has it; z-depth u16 mm) | `gt/depth/{stream}` |
//! | `3d_bounding_box.csv` + `scene_objects.csv` + `instances.json` | `gt/obbs` |
//! | `2d_bounding_box.csv` (objects with a 2D box of visibility > 0, per timestamp) | `gt/visible` |
//! | `--gt-mesh` PLY (efm3d's `adt_mesh/<seq>/gt_mesh.ply`, Y-up like the poses) | `gt/mesh` (z-up) |
//!
//! ADT's world is Y-up (gravity (0, -9.81, 0)); every pose (device and objects) is rotated to
//! egovox's z-up world by [`r_zup_yup`]: `T_zup = R_zup_yup * T_yup`, R = +90 degrees about x,
//! (x, y, z) -> (x, -z, y).
//!
//! Boxes: centre = `T_wo * ((min + max) / 2)`, size = `max - min` along the object's axes,
//! rotation = the object's. Objects with a box and a pose are published; `gt/obbs` has one
//! message per timestamp of the dynamic objects (static objects, timestamp -1, are in every
//! message), or one at the trajectory start when every object is static. Categories map onto
//! the ASE taxonomy where [`map_category`] knows them, else `class_id` -1 and the ADT category.
//! `segmentations.vrs` and the skeleton/eye-gaze files are not imported.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use egovox_geom::Se3;
use egovox_proto::{topics, v1};
use serde_json::Value;

use crate::ImportError;
use crate::gt_objects::{ObjectTables, read_instance_categories};
use crate::mps::{check_gravity, factory_of, write_vrs_frame};
use crate::report::ImportReport;
use crate::sink::{Plan, SceneItem, Sink, prio, stream_rank};
use crate::{ImportKind, ImportOptions, frame_pose, source_dir};
use egovox_aria::Diagnostics;
use egovox_aria::calib::{self, rescale_to, stream_of_label};
use egovox_aria::csv::CsvReader;
use egovox_aria::taxonomy::map_category;
use egovox_aria::trajectory::{r_zup_yup, r_zup_yup_matrix, read_mps_trajectory, rotation_pose};
use egovox_aria::vrs::{PixelType, VrsExport, VrsFrame, VrsSource};
use egovox_aria::{FormatError, Location};

/// Imports an ADT sequence folder into `out` (see the module docs for the mapping).
pub fn import_adt(
    src: &Path,
    out: &Path,
    options: &ImportOptions,
) -> Result<ImportReport, ImportError> {
    options.validate()?;
    source_dir(src)?;
    let mut diag = Diagnostics::new(options.strict);
    let traj_path = src.join("aria_trajectory.csv");
    if !traj_path.is_file() {
        return Err(FormatError::MissingFile {
            path: traj_path,
            what: "the ADT device trajectory".into(),
        }
        .into());
    }
    let mut traj = read_mps_trajectory(&traj_path, &mut diag)?;
    traj.rotate_world(&r_zup_yup_matrix());
    check_gravity(&traj, &mut diag)?;
    diag.note(
        "ADT Y-up world rotated to z-up: R_zup_yup = +90 deg about x, (x, y, z) -> (x, -z, y), q(w,x,y,z) = (0.7071068, 0.7071068, 0, 0)",
    );
    let start_ns = traj.samples[0].t_ns;

    let mut plan: Plan<SceneItem> = Plan::new();
    for (t, boxes) in read_adt_boxes(src, start_ns, &mut diag)? {
        plan.push(t, prio::SCENE, SceneItem::Boxes(boxes));
    }
    let boxes_2d = src.join("2d_bounding_box.csv");
    if boxes_2d.is_file() {
        for (t, ids) in read_adt_visibility(&boxes_2d, &mut diag)? {
            plan.push(t, prio::SCENE, SceneItem::Visible(ids));
        }
    }
    if let Some(mesh) = &options.gt_mesh {
        let mut msg = crate::read_gt_mesh(mesh, &mut diag)?;
        // ADT's meshes are in its Y-up world, as its poses: (x, y, z) -> (x, -z, y).
        for v in msg.vertices.chunks_exact_mut(3) {
            let (y, z) = (v[1], v[2]);
            v[1] = -z;
            v[2] = y;
        }
        for n in msg.normals.chunks_exact_mut(3) {
            let (y, z) = (n[1], n[2]);
            n[1] = -z;
            n[2] = y;
        }
        diag.note(format!(
            "GT mesh {} rotated from ADT's Y-up world to z-up",
            mesh.display()
        ));
        plan.push(start_ns, prio::SCENE, SceneItem::Mesh(Box::new(msg)));
    }
    if src.join("segmentations.vrs").is_file() {
        diag.note("segmentations.vrs not imported: instance segmentation (no egovox topic)");
    }

    let video = options.vrs.clone().unwrap_or_else(|| src.join("video.vrs"));
    let depth = options
        .depth_vrs
        .clone()
        .or_else(|| Some(src.join("depth_images.vrs")).filter(|p| p.is_file()));
    let labels: Vec<&str> = calib::camera_labels().to_vec();
    let mut vrs = if options.no_images {
        diag.note("--no-images: video.vrs is not read (no frames, no depth)");
        None
    } else if video.is_file() {
        if depth.is_none() {
            diag.note("no depth_images.vrs in the sequence: no gt/depth");
        }
        Some(VrsExport::spawn(
            &video,
            depth.as_deref(),
            &labels,
            &options.python,
            false,
        )?)
    } else {
        return Err(FormatError::MissingFile {
            path: video,
            what: "the ADT recording (pass --no-images to import boxes only)".into(),
        }
        .into());
    };

    let mut writer_options = options.writer.clone();
    if let Some(meta) = read_metadata(src) {
        for (k, v) in meta {
            writer_options.metadata.insert(format!("adt_{k}"), v);
        }
    }
    let id = options.recording_id_for(src, ImportKind::Adt);
    let mut sink = Sink::create(out, writer_options, &id, "adt", src)?;
    let mut planned = plan.into_sorted();
    if let Some(v) = vrs.as_mut() {
        let vrs_path = v.path().to_path_buf();
        let device = v.device.clone();
        for u in &device.unsupported_cameras {
            diag.note(format!("{u}: camera model not supported, not imported"));
        }
        // Depth frames seen per stream, for --depth-every.
        let mut depth_seen: BTreeMap<&str, u64> = BTreeMap::new();
        while let Some(frame) = v.next_frame()? {
            let stream = stream_of_label(&frame.label).unwrap_or("");
            let base = if frame.source == VrsSource::Depth {
                prio::DEPTH
            } else {
                prio::FRAME
            };
            let key = (frame.t_ns, base + stream_rank(stream));
            while planned.peek().is_some_and(|(t, p, _, _)| (*t, *p) <= key) {
                let (t, _, _, item) = planned.next().expect("peeked");
                item.write(&mut sink, t)?;
            }
            let src_path = if frame.source == VrsSource::Depth {
                depth.clone().unwrap_or_else(|| vrs_path.clone())
            } else {
                vrs_path.clone()
            };
            diag.input(&src_path).rows += 1;
            let at = Location::file(&src_path)
                .with_column(format!("{} frame {}", frame.label, frame.index));
            let Some(cal) = factory_of(&device, stream) else {
                diag.skip_row(
                    at,
                    "no calibration",
                    format!(
                        "no factory calibration for `{}`; frame skipped",
                        frame.label
                    ),
                )?;
                continue;
            };
            let Some((pose, gravity)) =
                frame_pose(&traj, frame.t_ns, &at, "frame", options, &mut diag)?
            else {
                diag.skipped(&src_path, "outside the trajectory", 1);
                continue;
            };
            if frame.source == VrsSource::Depth {
                let n = depth_seen.entry(stream).or_insert(0u64);
                let keep = options.keeps_depth(stream, *n);
                *n += 1;
                if !keep {
                    diag.skipped(&src_path, "left out by --depth-every/--depth-streams", 1);
                    continue;
                }
                write_depth(&mut sink, &src_path, stream, &frame, &cal, &pose, options)?;
            } else {
                write_vrs_frame(
                    &mut sink, &vrs_path, stream, &frame, &cal, &pose, &gravity, options,
                )?;
            }
            diag.input(&src_path).used += 1;
        }
    }
    for (t, _, _, item) in planned {
        item.write(&mut sink, t)?;
    }
    let summary = sink.finish()?;
    Ok(ImportReport::new(diag, "adt", src, out, summary))
}

fn write_depth(
    sink: &mut Sink,
    path: &Path,
    stream: &str,
    frame: &VrsFrame,
    cal: &egovox_geom::CameraCalibration,
    pose: &Se3,
    options: &ImportOptions,
) -> Result<(), ImportError> {
    if frame.pixel != PixelType::U16 || frame.channels != 1 {
        return Err(FormatError::Image {
            path: path.to_path_buf(),
            detail: format!(
                "depth stream {} frame {}: expected 1-channel u16, got {} channels of {:?}",
                frame.stream_id, frame.index, frame.channels, frame.pixel
            ),
        }
        .into());
    }
    let cal = rescale_to(cal, frame.width, frame.height).map_err(|detail| FormatError::Image {
        path: path.to_path_buf(),
        detail,
    })?;
    let data = match options.depth_encoding {
        v1::DepthEncoding::U16Mm => frame.data.clone(),
        enc => {
            let mm: Vec<u16> = frame
                .data
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect();
            egovox_proto::depth::encode_depth_mm(&mm, frame.width, frame.height, enc).map_err(
                |e| FormatError::Image {
                    path: path.to_path_buf(),
                    detail: format!(
                        "depth stream {} frame {}: {e}",
                        frame.stream_id, frame.index
                    ),
                },
            )?
        }
    };
    let topic = topics::gt_depth_topic(stream);
    let msg = v1::DepthFrame {
        header: sink.header(&topic, frame.t_ns),
        stream: stream.to_string(),
        kind: v1::DepthKind::ZDepth as i32,
        encoding: options.depth_encoding as i32,
        width: frame.width,
        height: frame.height,
        data,
        calibration: Some((&cal).into()),
        t_world_device: Some(pose.into()),
    };
    sink.write(&topic, frame.t_ns, &msg)
}

/// The objects visible per frame time for `gt/visible`: every `object_uid` of
/// `2d_bounding_box.csv` with a `visibility_ratio[%]` above 0, per `timestamp[ns]` (of any camera
/// stream; a snippet's visibility is the union over its time window).
fn read_adt_visibility(
    path: &Path,
    diag: &mut Diagnostics,
) -> Result<Vec<(i64, Vec<i64>)>, FormatError> {
    let mut r = CsvReader::open(path)?;
    let c_uid = r.column("object_uid")?;
    let c_t = r.column("timestamp[ns]")?;
    let c_vis = r.column("visibility_ratio[%]")?;
    let mut per_time: BTreeMap<i64, BTreeSet<i64>> = BTreeMap::new();
    while r.next_row()? {
        diag.input(path).rows += 1;
        let uid = r.u64(c_uid)?;
        let Ok(uid) = i64::try_from(uid) else {
            diag.skip_row(
                r.at(c_uid),
                "object uid out of range",
                format!("object uid {uid} does not fit in an i64 instance id"),
            )?;
            continue;
        };
        let t = r.i64(c_t)?;
        let vis = r.f64(c_vis)?;
        if !vis.is_finite() {
            diag.skip_row(r.at(c_vis), "non-finite value", "visibility is not finite")?;
            continue;
        }
        let set = per_time.entry(t).or_default();
        if vis > 0.0 {
            set.insert(uid);
            diag.input(path).used += 1;
        } else {
            diag.skipped(path, "2D box with visibility 0", 1);
        }
    }
    Ok(per_time
        .into_iter()
        .map(|(t, ids)| (t, ids.into_iter().collect()))
        .collect())
}

/// `metadata.json` as strings (scene, serial, ...), when present and readable.
fn read_metadata(src: &Path) -> Option<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(src.join("metadata.json")).ok()?;
    let v: Value = serde_json::from_str(&text).ok()?;
    Some(
        v.as_object()?
            .iter()
            .filter_map(|(k, v)| match v {
                Value::String(s) if !s.is_empty() => Some((k.clone(), s.clone())),
                Value::Number(n) => Some((k.clone(), n.to_string())),
                Value::Bool(b) => Some((k.clone(), b.to_string())),
                _ => None,
            })
            .collect(),
    )
}

/// Reads ADT's boxes, poses and instances and builds the `gt/obbs` messages (time, boxes).
/// Categories map onto the ASE taxonomy where [`map_category`] knows them, else `class_id` -1
/// and the ADT category; an object without an instance entry has class -1 and no name.
pub(crate) fn read_adt_boxes(
    src: &Path,
    start_ns: i64,
    diag: &mut Diagnostics,
) -> Result<Vec<(i64, Vec<v1::OrientedBox>)>, FormatError> {
    let box_path = src.join("3d_bounding_box.csv");
    let pose_path = src.join("scene_objects.csv");
    let inst_path = src.join("instances.json");
    if !box_path.is_file() || !pose_path.is_file() {
        diag.note("no 3d_bounding_box.csv / scene_objects.csv: no gt/obbs");
        return Ok(Vec::new());
    }
    let instances = if inst_path.is_file() {
        read_instance_categories(&inst_path, diag)?
    } else {
        diag.note("no instances.json: every box has class_id -1 and no class name");
        HashMap::new()
    };
    let tables = ObjectTables::read(&box_path, &pose_path, diag)?;
    let mut classes = HashMap::new();
    let mut unknown_instances = BTreeSet::new();
    for uid in tables.objects() {
        let class = match instances.get(&uid) {
            Some(category) => match map_category(category) {
                Some((id, name)) => (id, name.to_string()),
                None => (-1, category.clone()),
            },
            None => {
                unknown_instances.insert(uid);
                (-1, String::new())
            }
        };
        classes.insert(uid, class);
    }
    let out = tables.messages(&classes, &rotation_pose(r_zup_yup()), start_ns, diag)?;
    for uid in unknown_instances {
        diag.warn(
            Location::file(&inst_path),
            format!("object {uid} has no entry; its box has class_id -1 and no class name"),
        )?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by probing what the import_csv fuzz target checks (every box passes `to_obb`):
    /// finite bounds 2e308 apart gave an infinite size, and a pose far out plus the box centre
    /// an infinite position, both written to `gt/obbs`.
    #[test]
    fn overflowing_boxes_are_skipped() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("3d_bounding_box.csv"),
            "object_uid,timestamp[ns],p_local_obj_xmin[m],p_local_obj_xmax[m],p_local_obj_ymin[m],p_local_obj_ymax[m],p_local_obj_zmin[m],p_local_obj_zmax[m]\n\
             1,-1,-1e308,1e308,0,1,0,1\n\
             2,-1,1.7e308,1.7e308,0,1,0,1\n\
             3,-1,5e307,5e307,0,1,0,1\n\
             4,-1,0,1,0,1,0,1\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join("scene_objects.csv"),
            "object_uid,timestamp[ns],t_wo_x[m],t_wo_y[m],t_wo_z[m],q_wo_w,q_wo_x,q_wo_y,q_wo_z\n\
             1,-1,0,0,0,1,0,0,0\n2,-1,0,0,0,1,0,0,0\n3,-1,1.7976931348623157e308,0,0,1,0,0,0\n4,-1,0,0,0,1,0,0,0\n",
        )
        .unwrap();
        let mut diag = Diagnostics::new(false);
        let groups = read_adt_boxes(dir.path(), 0, &mut diag).unwrap();
        assert_eq!(groups.len(), 1);
        let ids: Vec<i64> = groups[0].1.iter().map(|b| b.instance_id).collect();
        assert_eq!(ids, [4]);
        let w: Vec<String> = diag.warnings().iter().map(|w| w.to_string()).collect();
        assert!(
            w[0].contains(":2:") && w[0].contains("object 1: its size or centre overflows"),
            "{w:?}"
        );
        assert!(w[1].contains(":3:") && w[1].contains("object 2"), "{w:?}");
        assert!(
            w[2].contains("object 3 at 0") && w[2].contains("box left out"),
            "{w:?}"
        );
    }
}
