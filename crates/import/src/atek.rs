//! ATEK WebDataset shards (ATEK's EFM preprocessing: `efm` / `efm_eval` configs) of one sequence.
//!
//! | input (per sample, see `egovox_aria::atek`) | topic |
//! |---|---|
//! | `mfcd#<cam>+images_{i}.jpeg` + the camera's calibration tensors | `sensor/<stream>/frame` (JPEG bytes kept as-is) |
//! | `mtd#ts_world_device` at `mtd#capture_timestamps_ns` | the frames' `t_world_device` |
//! | `msdpd#points_world` (+ stds) per `msdpd#capture_timestamps_ns` | `sensor/points` (EFM3D filter, repeats once) |
//! | `gt_data` `efm_gt` boxes, every camera and time | `gt/obbs` (the scene: each instance once, EFM taxonomy) |
//! | `gt_data` `efm_gt` instances per time, any camera | `gt/visible` per frame time |
//! | `--gt-mesh` PLY (the ASE eval mesh of the sequence), when given | `gt/mesh` |
//!
//! Samples overlap (20 frames with a 10-frame stride): every frame is written once, at its
//! capture time, in time order. A frame repeated by a later sample is counted; one whose bytes
//! differ from the first copy is a warning. The trajectory of all samples is one trajectory;
//! ATEK stamps it from `timedelta.total_seconds()` and can be 1 ns off the camera times, so a
//! trajectory time within 1 us of the main camera's time of the same frame takes that time.
//! A world with gravity (0, -9.81, 0) is rotated to z-up as efm3d's adaptor does; any other
//! gravity than that or (0, 0, -9.81) is an error. Category names map to the EFM taxonomy with
//! efm3d's `atek_to_efm.csv` ([`taxonomy::ATEK_TO_EFM`]); `other` boxes are left out as efm3d
//! leaves them out.
//!
//! Bad input: a shard that is not a tar or is cut short keeps the samples before the damage; a
//! sample with a missing or malformed member is skipped with a warning naming shard, sample and
//! member; every skip is counted in the report.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use egovox_aria::atek::{AtekObject, AtekSample};
use egovox_aria::wds;
use egovox_geom::{CameraCalibration, CameraModelKind, Se3};
use egovox_proto::{topics, v1};
use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::ImportError;
use crate::report::ImportReport;
use crate::sink::{Plan, SceneItem, Sink, prio, stream_rank};
use crate::{ImportKind, ImportOptions, source_dir};
use egovox_aria::Diagnostics;
use egovox_aria::calib;
use egovox_aria::points::{EFM3D_MAX_DIST_STD, EFM3D_MAX_INV_DIST_STD};
use egovox_aria::taxonomy::{self, AtekClass};
use egovox_aria::trajectory::{Trajectory, TrajectorySample};
use egovox_aria::{FormatError, Location};

/// Trajectory times this close to the main camera's time of the same frame take that time.
const SNAP_NS: i64 = 1_000;

/// One camera frame, from the first sample that holds it.
struct Frame {
    jpeg: Vec<u8>,
    calibration: CameraCalibration,
    exposure_ns: i64,
    /// Shard and sample it came from (for messages).
    origin: String,
}

/// One frame's semi-dense points.
struct Points {
    xyz: Vec<[f32; 3]>,
    dist_std: Vec<f32>,
    inv_dist_std: Vec<f32>,
}

enum Item {
    Frame(i64, &'static str),
    Points(i64),
    Boxes,
    Visible(i64),
    Mesh,
}

/// Everything the samples of a sequence hold, merged over their overlap.
#[derive(Default)]
struct Merged {
    frames: BTreeMap<(i64, &'static str), Frame>,
    poses: BTreeMap<i64, [f64; 12]>,
    gravity: Option<[f64; 3]>,
    points: BTreeMap<i64, Points>,
    /// Instance id -> the box as first seen.
    objects: BTreeMap<i64, AtekObject>,
    /// Frame time -> the instances any camera sees then (EFM3D's per-frame GT).
    visible: BTreeMap<i64, std::collections::BTreeSet<i64>>,
    repeated_frames: u64,
    repeated_poses: u64,
    repeated_points: u64,
    snapped_poses: u64,
    duplicate_points: u64,
    /// Points removed by EFM3D's filter (`inv_dist_std` <= 0.005, `dist_std` <= 0.05).
    filtered_points: u64,
    non_finite_points: u64,
    sequence_names: Vec<String>,
}

/// Imports the ATEK shards of one sequence folder (`shards-0000.tar`, ...).
pub fn import_atek(
    src: &Path,
    out: &Path,
    options: &ImportOptions,
) -> Result<ImportReport, ImportError> {
    options.validate()?;
    source_dir(src)?;
    let mut diag = Diagnostics::new(options.strict);
    let shards = wds::list_shards(src).map_err(|e| FormatError::io(src, e))?;
    if shards.is_empty() {
        // A dataset root (efm3d's ase_eval/) holds one folder of shards per sequence.
        let nested = std::fs::read_dir(src)
            .map_err(|e| FormatError::io(src, e))?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| wds::list_shards(p).is_ok_and(|s| !s.is_empty()))
            .count();
        let detail = if nested > 0 {
            format!(
                "no ATEK WebDataset shards (*.tar) in the folder, but {nested} sub-folders hold some: \
                 import one sequence folder at a time, or run `egovox benchmark --ase` over this one"
            )
        } else {
            "no ATEK WebDataset shards (*.tar) in the folder".into()
        };
        return Err(FormatError::Empty {
            path: src.to_path_buf(),
            detail,
        }
        .into());
    }
    let mut merged = Merged::default();
    for shard in &shards {
        read_one_shard(shard, &mut merged, &mut diag)?;
    }
    if merged.frames.is_empty() {
        return Err(FormatError::Empty {
            path: src.to_path_buf(),
            detail: "no readable sample in the shards (see the warnings)".into(),
        }
        .into());
    }
    summarise(&merged, &mut diag);

    // Gravity alignment of the world, as efm3d's adaptor does it.
    let gravity = merged.gravity.unwrap_or([0.0, 0.0, -9.81]);
    let align = world_alignment(gravity).ok_or_else(|| {
        FormatError::parse(
            Location::file(src).with_column("mtd#gravity_in_world"),
            format!(
                "gravity ({}, {}, {}) in world; only (0, 0, -9.81) and (0, -9.81, 0) are known conventions",
                gravity[0], gravity[1], gravity[2]
            ),
        )
    })?;
    if align.rotation.angle() != 0.0 {
        diag.note("world gravity (0, -9.81, 0): poses, points and boxes rotated to z-up (efm3d's alignment)");
    }
    let traj = Trajectory {
        path: src.to_path_buf(),
        samples: merged
            .poses
            .iter()
            .enumerate()
            .map(|(i, (t, m))| TrajectorySample {
                t_ns: *t,
                t_world_device: align * se3_of(m),
                gravity_world: Vector3::new(0.0, 0.0, -9.81),
                line: 0,
                row: i as u64,
            })
            .collect(),
    };

    let mut plan: Plan<Item> = Plan::new();
    let start_ns = merged.frames.keys().next().map_or(0, |k| k.0);
    for &(t, stream) in merged.frames.keys() {
        plan.push(t, prio::FRAME + stream_rank(stream), Item::Frame(t, stream));
    }
    for &t in merged.points.keys() {
        plan.push(t, prio::POINTS, Item::Points(t));
    }
    if !merged.objects.is_empty() {
        plan.push(start_ns, prio::SCENE, Item::Boxes);
    }
    for &t in merged.visible.keys() {
        plan.push(t, prio::SCENE, Item::Visible(t));
    }
    if let Some(mesh) = &options.gt_mesh {
        if !mesh.is_file() {
            return Err(FormatError::MissingFile {
                path: mesh.clone(),
                what: "the GT mesh (--gt-mesh)".into(),
            }
            .into());
        }
        plan.push(start_ns, prio::SCENE, Item::Mesh);
    }

    let id = options.recording_id_for(src, ImportKind::Atek);
    let mut sink = Sink::create(out, options.writer.clone(), &id, "atek", src)?;
    for (t, _, _, item) in plan.into_sorted() {
        match item {
            Item::Frame(t, stream) => {
                let Some(f) = merged.frames.remove(&(t, stream)) else {
                    continue;
                };
                let at = Location::file(src).with_column(f.origin.clone());
                let Some((pose, gravity)) =
                    crate::frame_pose(&traj, t, &at, "frame", options, &mut diag)?
                else {
                    diag.skipped(src, "frame without a pose", 1);
                    continue;
                };
                let path = src.join(&f.origin);
                let (image, cal) =
                    crate::stored_image(f.jpeg, &f.calibration, stream, options, &path)?;
                let topic = topics::camera_frame_topic(stream);
                let header = sink.header(&topic, t);
                let msg = crate::camera_frame(
                    header,
                    stream,
                    Some(image),
                    &cal,
                    &pose,
                    &gravity,
                    f.exposure_ns,
                    None,
                );
                sink.write(&topic, t, &msg)?;
            }
            Item::Points(t) => {
                let Some(p) = merged.points.remove(&t) else {
                    continue;
                };
                let centre = traj
                    .pose_at(t, options.pose_tolerance_ns, options.max_pose_gap_ns)
                    .pose()
                    .map(|(pose, _)| pose * Point3::origin());
                let header = sink.header(topics::POINTS, t);
                let msg = points_message(&p, &align, centre, options.max_points_per_frame, header);
                if p.xyz.len() > options.max_points_per_frame {
                    diag.skipped(
                        src,
                        "point over the per-frame cap",
                        (p.xyz.len() - options.max_points_per_frame) as u64,
                    );
                }
                sink.write(topics::POINTS, t, &msg)?;
            }
            Item::Mesh => {
                let path = options.gt_mesh.as_ref().expect("planned with a mesh");
                let msg = crate::read_gt_mesh(path, &mut diag)?;
                SceneItem::Mesh(Box::new(msg)).write(&mut sink, t)?;
            }
            Item::Visible(t) => {
                let ids = merged.visible.remove(&t).unwrap_or_default();
                SceneItem::Visible(ids.into_iter().collect()).write(&mut sink, t)?;
            }
            Item::Boxes => {
                let boxes = scene_boxes(&merged.objects, &align, src, &mut diag)?;
                SceneItem::Boxes(boxes).write(&mut sink, t)?;
            }
        }
    }
    let summary = sink.finish()?;
    Ok(ImportReport::new(diag, "atek", src, out, summary))
}

/// Reads one shard's samples into `merged`; damage is a warning that keeps what came before.
fn read_one_shard(
    shard: &Path,
    merged: &mut Merged,
    diag: &mut Diagnostics,
) -> Result<(), FormatError> {
    let read = wds::read_shard(shard).map_err(|e| FormatError::io(shard, e))?;
    let name = shard
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().to_string());
    diag.input(shard).rows += read.samples.len() as u64;
    if let Some(e) = &read.error {
        diag.warn(
            Location::file(shard),
            format!(
                "{e}; the {} complete samples before it are imported",
                read.samples.len()
            ),
        )?;
        diag.skipped(shard, "damaged tar (the sample being read)", 1);
    }
    for raw in &read.samples {
        let sample = match AtekSample::parse(raw) {
            Ok(s) => s,
            Err(e) => {
                diag.warn(Location::file(shard), format!("{e}; sample skipped"))?;
                diag.skipped(shard, "sample with a missing or malformed member", 1);
                continue;
            }
        };
        if let Err(detail) = merge_sample(&sample, &format!("{name}:{}", sample.key), merged) {
            diag.warn(
                Location::file(shard),
                format!("sample `{}`: {detail}; sample skipped", sample.key),
            )?;
            diag.skipped(shard, "sample inconsistent with the sequence", 1);
            continue;
        }
        diag.input(shard).used += 1;
        for member in &sample.unread {
            diag.skipped(shard, &format!("member `{member}` not imported"), 1);
        }
    }
    Ok(())
}

/// Adds one sample to the sequence. Checks everything first, so a sample is merged whole or
/// not at all.
fn merge_sample(s: &AtekSample, origin: &str, m: &mut Merged) -> Result<(), String> {
    // Calibrations.
    let mut cams = Vec::with_capacity(s.cameras.len());
    for c in &s.cameras {
        let Some(stream) = calib::stream_of_label(&c.label) else {
            return Err(format!(
                "camera label `{}` is not an Aria RGB or SLAM camera",
                c.label
            ));
        };
        let Some(first) = c.jpeg.first() else {
            return Err(format!("camera `{}` has no frames", c.label));
        };
        let (_, w, h) = crate::images::sniff(first)
            .map_err(|e| format!("`mfcd#{}+images_0.jpeg`: {e}", c.label))?;
        let params = fisheye_params(&c.projection_params)
            .map_err(|e| format!("`mfcd#{}+projection_params`: {e}", c.label))?;
        let cal = CameraCalibration::new(
            c.label.clone(),
            CameraModelKind::Fisheye624,
            params,
            w,
            h,
            c.valid_radius,
            0.0,
            se3_of(&c.t_device_camera),
            "",
        )
        .map_err(|e| format!("camera `{}`: {e}", c.label))?;
        cams.push((stream, c, cal));
    }
    let traj = s
        .trajectory
        .as_ref()
        .ok_or("no trajectory (`mtd#ts_world_device`)")?;
    if let Some(g) = m.gravity
        && g != traj.gravity_in_world
    {
        return Err(format!(
            "gravity {:?} differs from the sequence's {:?}",
            traj.gravity_in_world, g
        ));
    }
    // Merge.
    m.gravity = Some(traj.gravity_in_world);
    if let Some(name) = &s.sequence_name
        && !m.sequence_names.contains(name)
    {
        m.sequence_names.push(name.clone());
    }
    let main_times: &[i64] = s
        .cameras
        .iter()
        .find(|c| c.label == "camera-rgb")
        .or(s.cameras.first())
        .map_or(&[], |c| c.timestamps_ns.as_slice());
    for (i, (t, pose)) in traj
        .timestamps_ns
        .iter()
        .zip(&traj.ts_world_device)
        .enumerate()
    {
        let t = match main_times.get(i) {
            Some(&tc) if tc != *t && (tc - t).abs() <= SNAP_NS => {
                m.snapped_poses += 1;
                tc
            }
            _ => *t,
        };
        if m.poses.insert(t, *pose).is_some() {
            m.repeated_poses += 1;
        }
    }
    for (stream, c, cal) in cams {
        for (i, &t) in c.timestamps_ns.iter().enumerate() {
            if let Some(prev) = m.frames.get(&(t, stream)) {
                m.repeated_frames += 1;
                if prev.jpeg != c.jpeg[i] {
                    return Err(format!(
                        "frame {t} ns of `{}` differs from its copy in {}",
                        c.label, prev.origin
                    ));
                }
                continue;
            }
            let exposure_ns = (c.exposure_s[i] * 1e9).round() as i64;
            m.frames.insert(
                (t, stream),
                Frame {
                    jpeg: c.jpeg[i].clone(),
                    calibration: cal.clone(),
                    exposure_ns,
                    origin: format!("{origin}.mfcd#{}+images_{i}.jpeg", c.label),
                },
            );
        }
    }
    if let Some(p) = &s.semidense {
        m.non_finite_points += p.non_finite as u64;
        for (t, f) in p.timestamps_ns.iter().zip(&p.frames) {
            if m.points.contains_key(t) {
                m.repeated_points += 1;
                continue;
            }
            let (points, dups, filtered) = distinct_points(f);
            m.duplicate_points += dups;
            m.filtered_points += filtered;
            m.points.insert(*t, points);
        }
    }
    // Visibility: every main-camera frame of a sample with GT has an entry (ATEK drops samples
    // with a frame that no camera sees anything in), so frames without one see nothing.
    if !s.gt.is_empty() {
        for &t in main_times {
            m.visible.entry(t).or_default();
        }
    }
    for g in &s.gt {
        let seen = m.visible.entry(g.t_ns).or_default();
        for objects in g.cameras.values() {
            for o in objects {
                if o.category_name != "other" {
                    seen.insert(o.instance_id);
                }
                m.objects.entry(o.instance_id).or_insert_with(|| o.clone());
            }
        }
    }
    Ok(())
}

/// A frame's points that pass EFM3D's filter (as every importer applies it), without the exact
/// repeats (ATEK lists a point seen by both SLAM cameras twice); and how many repeats and
/// filtered points there were.
fn distinct_points(f: &egovox_aria::atek::AtekPoints) -> (Points, u64, u64) {
    let mut seen = std::collections::HashSet::with_capacity(f.xyz_world.len());
    let mut p = Points {
        xyz: Vec::with_capacity(f.xyz_world.len()),
        dist_std: Vec::with_capacity(f.xyz_world.len()),
        inv_dist_std: Vec::with_capacity(f.xyz_world.len()),
    };
    let (mut dups, mut filtered) = (0, 0);
    for i in 0..f.xyz_world.len() {
        let x = f.xyz_world[i];
        if !(f64::from(f.inv_dist_std[i]) <= EFM3D_MAX_INV_DIST_STD
            && f64::from(f.dist_std[i]) <= EFM3D_MAX_DIST_STD)
        {
            filtered += 1;
            continue;
        }
        let key = (
            x.map(f32::to_bits),
            f.dist_std[i].to_bits(),
            f.inv_dist_std[i].to_bits(),
        );
        if !seen.insert(key) {
            dups += 1;
            continue;
        }
        p.xyz.push(x);
        p.dist_std.push(f.dist_std[i]);
        p.inv_dist_std.push(f.inv_dist_std[i]);
    }
    (p, dups, filtered)
}

/// The `sensor/points` message of a frame: at most `cap` points, the most certain ones
/// (smallest `inv_dist_std`), in their stored order.
fn points_message(
    p: &Points,
    align: &Se3,
    centre: Option<Point3<f64>>,
    cap: usize,
    header: Option<v1::Header>,
) -> v1::PointObservations {
    let mut keep: Vec<usize> = (0..p.xyz.len()).collect();
    if keep.len() > cap {
        keep.sort_by(|a, b| {
            p.inv_dist_std[*a]
                .total_cmp(&p.inv_dist_std[*b])
                .then(a.cmp(b))
        });
        keep.truncate(cap);
        keep.sort_unstable();
    }
    let identity = align.rotation.angle() == 0.0;
    let mut msg = v1::PointObservations {
        header,
        camera_center_world: centre.map(|c| Vector3::new(c.x, c.y, c.z).into()),
        ..Default::default()
    };
    msg.xyz_world.reserve(3 * keep.len());
    for i in keep {
        let x = p.xyz[i];
        if identity {
            msg.xyz_world.extend_from_slice(&x);
        } else {
            let q = align * Point3::new(f64::from(x[0]), f64::from(x[1]), f64::from(x[2]));
            msg.xyz_world
                .extend_from_slice(&[q.x as f32, q.y as f32, q.z as f32]);
        }
        msg.inv_dist_std.push(p.inv_dist_std[i]);
        msg.dist_std.push(p.dist_std[i]);
    }
    msg
}

/// The scene's GT boxes: every instance seen in any sample, once, in the EFM taxonomy.
fn scene_boxes(
    objects: &BTreeMap<i64, AtekObject>,
    align: &Se3,
    src: &Path,
    diag: &mut Diagnostics,
) -> Result<Vec<v1::OrientedBox>, FormatError> {
    let mut boxes = Vec::with_capacity(objects.len());
    let mut unknown: HashMap<String, u64> = HashMap::new();
    let mut other = 0u64;
    for o in objects.values() {
        let (class_id, class_name) = match taxonomy::map_atek_category(&o.category_name) {
            AtekClass::Efm(id, name) => (id, name.to_string()),
            AtekClass::Other => {
                other += 1;
                continue;
            }
            AtekClass::Unknown => {
                *unknown.entry(o.category_name.clone()).or_default() += 1;
                (-1, o.category_name.clone())
            }
        };
        let t_world_object = align * se3_of(&o.t_world_object);
        let b = v1::OrientedBox {
            t_world_object: Some((&t_world_object).into()),
            size: Some(Vector3::from(o.dimensions).into()),
            class_id,
            class_name,
            instance_id: o.instance_id,
            probability: 1.0,
            class_probs: Vec::new(),
        };
        if let Err(e) = b.to_obb() {
            diag.skip_row(
                Location::file(src).with_column("gt_data"),
                "invalid box",
                format!("instance {}: {e}; box left out", o.instance_id),
            )?;
            continue;
        }
        boxes.push(b);
    }
    if other > 0 {
        diag.skipped(
            src,
            "GT box of ATEK category `other` (efm3d drops them)",
            other,
        );
    }
    let mut unknown: Vec<_> = unknown.into_iter().collect();
    unknown.sort();
    for (name, n) in unknown {
        diag.note(format!(
            "{n} GT boxes of ATEK category `{name}`, which efm3d's atek_to_efm mapping does not know: class_id -1"
        ));
    }
    Ok(boxes)
}

/// The report's notes on the merge.
fn summarise(m: &Merged, diag: &mut Diagnostics) {
    if !m.sequence_names.is_empty() {
        diag.note(format!("sequence {}", m.sequence_names.join(", ")));
    }
    diag.note(format!(
        "overlapping samples: {} repeated frames, {} repeated poses and {} repeated point frames written once",
        m.repeated_frames, m.repeated_poses, m.repeated_points
    ));
    if m.snapped_poses > 0 {
        diag.note(format!(
            "{} trajectory times within 1 us of the RGB frame time took that time",
            m.snapped_poses
        ));
    }
    if m.duplicate_points > 0 {
        diag.note(format!(
            "{} points listed twice in a frame (seen by both SLAM cameras) written once",
            m.duplicate_points
        ));
    }
    diag.note(format!(
        "{} points removed by the EFM3D filter (inv_dist_std <= 0.005, dist_std <= 0.05)",
        m.filtered_points
    ));
    if m.non_finite_points > 0 {
        diag.note(format!(
            "{} points with a non-finite coordinate left out",
            m.non_finite_points
        ));
    }
}

/// 15 Fisheye624 parameters from ATEK's 15 (one focal) or 16 (`fx fy`, equal).
fn fisheye_params(p: &[f64]) -> Result<Vec<f64>, String> {
    match p.len() {
        15 => Ok(p.to_vec()),
        16 if (p[0] - p[1]).abs() <= 1e-9 * p[0].abs() => {
            let mut v = vec![p[0]];
            v.extend_from_slice(&p[2..]);
            Ok(v)
        }
        16 => Err(format!(
            "fx {} and fy {} differ; egovox's Fisheye624 has one focal length",
            p[0], p[1]
        )),
        n => Err(format!("{n} parameters (Fisheye624 has 15)")),
    }
}

/// A row-major `[R | t]` as a pose; R is made exactly orthonormal (tensors are float32).
fn se3_of(m: &[f64; 12]) -> Se3 {
    let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let rot = Rotation3::from_matrix_eps(&r, 1e-12, 100, Rotation3::identity());
    Se3::from_parts(
        Translation3::new(m[3], m[7], m[11]),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// `T_zup_world` for a world gravity: identity for (0, 0, -9.81), efm3d's rotation for
/// (0, -9.81, 0); None otherwise (tolerance 1e-3, as efm3d checks).
fn world_alignment(g: [f64; 3]) -> Option<Se3> {
    let near = |a: [f64; 3]| (0..3).all(|i| (g[i] - a[i]).abs() <= 1e-3);
    if near([0.0, 0.0, -9.81]) {
        Some(Se3::identity())
    } else if near([0.0, -9.81, 0.0]) {
        Some(egovox_aria::trajectory::rotation_pose(
            UnitQuaternion::from_rotation_matrix(&egovox_aria::trajectory::r_zup_yup_matrix()),
        ))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_conventions() {
        assert_eq!(world_alignment([0.0, 0.0, -9.81]), Some(Se3::identity()));
        let r = world_alignment([0.0, -9.81, 0.0]).unwrap();
        let g = r * Vector3::new(0.0, -9.81, 0.0);
        assert!((g - Vector3::new(0.0, 0.0, -9.81)).norm() < 1e-12);
        assert!(world_alignment([9.81, 0.0, 0.0]).is_none());
    }

    #[test]
    fn fisheye_parameter_counts() {
        let p15: Vec<f64> = (1..=15).map(f64::from).collect();
        assert_eq!(fisheye_params(&p15).unwrap(), p15);
        let mut p16 = vec![1.0];
        p16.extend_from_slice(&p15);
        assert_eq!(fisheye_params(&p16).unwrap(), p15);
        p16[1] = 2.0;
        assert!(fisheye_params(&p16).is_err());
        assert!(fisheye_params(&p15[..12]).is_err());
    }

    #[test]
    fn near_orthonormal_rotations_are_projected() {
        let m = [
            1.0, 1e-7, 0.0, 1.0, //
            0.0, 1.0, 0.0, 2.0, //
            0.0, 0.0, 1.0, 3.0,
        ];
        let p = se3_of(&m);
        assert!((p.translation.vector - Vector3::new(1.0, 2.0, 3.0)).norm() == 0.0);
        let r = p.rotation.to_rotation_matrix();
        assert!((r.matrix() * r.matrix().transpose() - Matrix3::identity()).norm() < 1e-12);
    }
}
