//! Aria Synthetic Environments scene folders (and egovox's simulator output, the same layout).
//!
//! | input | topic |
//! |---|---|
//! | `rgb/vignette%07d.jpg` + `trajectory.csv` row i | `sensor/rgb/frame` (JPEG bytes kept as-is) |
//! | `depth/depth%07d.png` (u16 mm, ray distance) | `gt/depth/rgb` |
//! | `slam-left/`, `slam-right/` images (simulator) | `sensor/slam-left/frame`, `sensor/slam-right/frame` |
//! | `depth-slam-left/` ... (simulator) | `gt/depth/slam-left`, `gt/depth/slam-right` |
//! | `semidense_points.csv.gz` + `semidense_observations.csv.gz` | `sensor/points` per frame time |
//! | `gt_scene_obbs.csv` (efm3d CSV), else `ase_scene_language.txt` `make_bbox`/`make_window` | `gt/obbs` |
//! | `gt_mesh.ply` | `gt/mesh` |
//! | `obb_visibility.csv` (`visible` = 1), else `visible_obbs.csv` | `gt/visible` per frame |
//! | `calibration.json` (simulator), else the ASE RGB calibration rescaled to the image size | frame calibrations |
//!
//! Frame i has the time and pose of data row i of `trajectory.csv`. `instances/` and
//! `object_instances_to_classes.json` are not imported (there is no segmentation topic); the
//! report says how many files were left.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use egovox_geom::{CameraCalibration, Se3};
use egovox_proto::{topics, v1};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use serde_json::Value;

use crate::ImportError;
use crate::images;
use crate::report::ImportReport;
use crate::sink::{Plan, SceneItem, Sink, prio, stream_rank};
use crate::{ImportKind, ImportOptions, source_dir};
use egovox_aria::Diagnostics;
use egovox_aria::calib::{self, ase_rgb_calibration, read_calibration_json};
use egovox_aria::obb_csv::{group_by_time, read_obb_csv_with};
use egovox_aria::points::{self, PointCloud};
use egovox_aria::taxonomy::{ASE_CLASSES, ase_class_id, map_category};
use egovox_aria::trajectory::{Trajectory, read_mps_trajectory};
use egovox_aria::{FormatError, Location};

enum Item {
    Frame {
        stream: &'static str,
        path: PathBuf,
        sample: usize,
    },
    Depth {
        stream: &'static str,
        path: PathBuf,
        sample: usize,
    },
    Points(std::ops::Range<usize>),
    GlobalPoints,
    Boxes(usize),
    Mesh,
    Visible(Vec<i64>),
}

/// Imports an ASE-layout scene folder (see the module docs for the file -> topic mapping).
pub fn import_ase(
    src: &Path,
    out: &Path,
    options: &ImportOptions,
) -> Result<ImportReport, ImportError> {
    options.validate()?;
    source_dir(src)?;
    let mut diag = Diagnostics::new(options.strict);
    let (scene, plan) = read_scene(src, options, &mut diag)?;
    let id = options.recording_id_for(src, ImportKind::Ase);
    let mut sink = Sink::create(out, options.writer.clone(), &id, "ase", src)?;
    write_scene(scene, plan, src, options, &mut sink, &mut diag)?;
    let summary = sink.finish()?;
    Ok(ImportReport::new(diag, "ase", src, out, summary))
}

/// What the write pass needs of a scene folder, read before anything is written.
struct AseScene {
    traj: Trajectory,
    cals: HashMap<&'static str, CameraCalibration>,
    cloud: Option<PointCloud>,
    obs: Vec<points::Observation>,
    /// Camera serial of each observation's camera index.
    serials: Vec<String>,
    /// The GT box sets, by [`Item::Boxes`] index.
    box_sets: Vec<Vec<v1::OrientedBox>>,
    mesh: PathBuf,
}

/// Reads a scene folder's trajectory, cameras, points and GT, and plans every message in
/// time order (nothing is written yet; images are read when written).
fn read_scene(
    src: &Path,
    options: &ImportOptions,
    diag: &mut Diagnostics,
) -> Result<(AseScene, Plan<Item>), FormatError> {
    let traj_path = src.join("trajectory.csv");
    if !traj_path.is_file() {
        return Err(FormatError::MissingFile {
            path: traj_path,
            what: "the ASE trajectory (frame i = row i)".into(),
        });
    }
    let traj = read_mps_trajectory(&traj_path, diag)?;
    let n_rows = traj.samples.last().map_or(0, |s| s.row + 1);
    let mut by_row: Vec<Option<usize>> = vec![None; n_rows as usize];
    for (i, s) in traj.samples.iter().enumerate() {
        by_row[s.row as usize] = Some(i);
    }
    let (cals, folders) = read_cameras(src, diag)?;
    let mut plan: Plan<Item> = Plan::new();
    plan_images(
        src, options, &traj, &by_row, &cals, &folders, &mut plan, diag,
    )?;
    let classes_path = src.join("object_instances_to_classes.json");
    let instance_classes = if classes_path.is_file() {
        read_instance_classes(&classes_path, diag)?
    } else {
        BTreeMap::new()
    };
    let start_ns = traj.samples[0].t_ns;
    // Points.
    let (cloud, obs, serials) = read_points(src, diag)?;
    if let Some(cloud) = &cloud {
        if obs.is_empty() {
            plan.push(start_ns, prio::POINTS, Item::GlobalPoints);
            diag.note(format!(
                "no semidense_observations.csv.gz: the {} filtered points are published once at the first frame",
                cloud.len()
            ));
        } else {
            for g in points::group_by_time(&obs) {
                plan.push(obs[g.start].t_ns, prio::POINTS, Item::Points(g));
            }
        }
    }

    // GT boxes.
    let mut box_sets: Vec<Vec<v1::OrientedBox>> = Vec::new();
    let obb_csv = src.join("gt_scene_obbs.csv");
    let lang = src.join("ase_scene_language.txt");
    if obb_csv.is_file() {
        for (t, boxes) in group_by_time(read_obb_csv_with(&obb_csv, diag)?) {
            let t = if t < start_ns {
                diag.note(format!(
                    "gt_scene_obbs.csv boxes stamped {t} ns (before the first frame) are published at the first frame"
                ));
                start_ns
            } else {
                t
            };
            plan.push(t, prio::SCENE, Item::Boxes(box_sets.len()));
            box_sets.push(boxes);
        }
        if lang.is_file() {
            diag.note("GT boxes from gt_scene_obbs.csv; ase_scene_language.txt not used for boxes");
        }
    } else if lang.is_file() {
        let boxes = scene_language_boxes(&lang, &instance_classes, diag)?;
        plan.push(start_ns, prio::SCENE, Item::Boxes(box_sets.len()));
        box_sets.push(boxes);
    }
    for (t, ids) in read_visibility(src, &traj, &by_row, diag)? {
        plan.push(t, prio::SCENE, Item::Visible(ids));
    }
    let mesh = src.join("gt_mesh.ply");
    if mesh.is_file() {
        plan.push(start_ns, prio::SCENE, Item::Mesh);
    }

    let scene = AseScene {
        traj,
        cals,
        cloud,
        obs,
        serials,
        box_sets,
        mesh,
    };
    Ok((scene, plan))
}

/// Image, depth and instance folders named in calibration.json, by stream: `[image, depth,
/// instances]`.
type StreamFolders = HashMap<&'static str, [Option<String>; 3]>;

/// The calibration of every stream in `calibration.json` (the ASE RGB calibration when it has
/// none for RGB) and the folders it names.
fn read_cameras(
    src: &Path,
    diag: &mut Diagnostics,
) -> Result<(HashMap<&'static str, CameraCalibration>, StreamFolders), FormatError> {
    let cal_path = src.join("calibration.json");
    let mut cals: HashMap<&'static str, CameraCalibration> = HashMap::new();
    let mut folders: StreamFolders = HashMap::new();
    if cal_path.is_file() {
        for e in read_calibration_json(&cal_path, diag)? {
            cals.insert(e.stream, e.calibration);
            folders.insert(
                e.stream,
                [e.image_folder, e.depth_folder, e.instance_folder],
            );
        }
    }
    if !cals.contains_key("rgb") {
        cals.insert("rgb", ase_rgb_calibration());
        diag.note(
            "RGB calibration: the ASE RGB calibration (704x704, REFERENCE.md section 2), rescaled to the image size",
        );
    }
    Ok((cals, folders))
}

/// Plans the frames of every stream (images and GT depth), and counts the files not imported
/// (streams without calibration, instance masks, folders nobody reads).
#[expect(
    clippy::too_many_arguments,
    reason = "the scene's parts the plan draws on"
)]
fn plan_images(
    src: &Path,
    options: &ImportOptions,
    traj: &Trajectory,
    by_row: &[Option<usize>],
    cals: &HashMap<&'static str, CameraCalibration>,
    folders: &StreamFolders,
    plan: &mut Plan<Item>,
    diag: &mut Diagnostics,
) -> Result<(), FormatError> {
    let named = |stream: &str, k: usize, default: Option<PathBuf>| -> Option<PathBuf> {
        folders
            .get(stream)
            .and_then(|f| f[k].as_ref())
            .map(|f| src.join(f))
            .filter(|d| d.is_dir())
            .or(default.filter(|d| d.is_dir()))
    };

    let mut streams: Vec<(&'static str, PathBuf, Option<PathBuf>)> = Vec::new();
    let mut used_dirs: Vec<PathBuf> = Vec::new();
    let Some(rgb_dir) = named("rgb", 0, Some(src.join("rgb"))) else {
        return Err(FormatError::MissingFile {
            path: src.join("rgb"),
            what: "the RGB frames folder (rgb/vignette%07d.jpg)".into(),
        });
    };
    streams.push(("rgb", rgb_dir, named("rgb", 1, Some(src.join("depth")))));
    for s in ["slam-left", "slam-right"] {
        let Some(dir) = named(s, 0, find_slam_dir(src, s)) else {
            continue;
        };
        if !cals.contains_key(s) {
            diag.warn(
                Location::file(&dir),
                format!(
                    "no calibration for `{s}` in calibration.json; its frames are not imported"
                ),
            )?;
            let n = list_indexed(&dir, diag, &["jpg", "jpeg", "png"])?.len() as u64;
            diag.input(&dir).rows += n;
            diag.skipped(&dir, "no calibration", n);
            used_dirs.push(dir);
            continue;
        }
        let depth = named(s, 1, find_slam_depth_dir(src, s));
        streams.push((s, dir, depth));
    }
    for (stream, dir, depth) in &streams {
        let frames = list_indexed(dir, diag, &["jpg", "jpeg", "png"])?;
        plan_files(&frames, dir, stream, None, by_row, traj, plan, diag)?;
        used_dirs.push(dir.clone());
        if let Some(d) = depth {
            let files = list_indexed(d, diag, &["png"])?;
            plan_files(&files, d, stream, Some(options), by_row, traj, plan, diag)?;
            used_dirs.push(d.clone());
        }
    }
    for s in ["rgb", "slam-left", "slam-right"] {
        let default = match s {
            "rgb" => Some(src.join("instances")),
            other => Some(src.join(format!("{}_instances", other.replace('-', "_")))),
        };
        if let Some(inst) = named(s, 2, default) {
            let n = list_indexed(&inst, diag, &["png"])?.len() as u64;
            diag.input(&inst).rows += n;
            diag.skipped(&inst, "not imported (no segmentation topic)", n);
            used_dirs.push(inst);
        }
    }
    note_unused(src, &used_dirs, diag)?;

    Ok(())
}

/// Writes the planned messages in time order.
fn write_scene(
    mut scene: AseScene,
    plan: Plan<Item>,
    src: &Path,
    options: &ImportOptions,
    sink: &mut Sink,
    diag: &mut Diagnostics,
) -> Result<(), ImportError> {
    let AseScene {
        traj,
        cals,
        cloud,
        obs,
        serials,
        box_sets,
        mesh,
    } = &mut scene;
    let serial_streams: HashMap<String, &'static str> = cals
        .iter()
        .filter(|(_, c)| !c.serial.is_empty())
        .map(|(s, c)| (c.serial.clone(), *s))
        .collect();
    let mut unknown_serials = 0u64;
    let empty = PointCloud::default();
    let cloud_ref = cloud.as_ref().unwrap_or(&empty);
    for (t, _, _, item) in plan.into_sorted() {
        match item {
            Item::Frame {
                stream,
                path,
                sample,
            } => {
                let s = &traj.samples[sample];
                let bytes = std::fs::read(&path).map_err(|e| FormatError::io(&path, e))?;
                let (image, cal) =
                    crate::stored_image(bytes, &cals[stream], stream, options, &path)?;
                let topic = topics::camera_frame_topic(stream);
                let header = sink.header(&topic, t);
                let msg = crate::camera_frame(
                    header,
                    stream,
                    Some(image),
                    &cal,
                    &s.t_world_device,
                    &s.gravity_world,
                    0,
                    None,
                );
                sink.write(&topic, t, &msg)?;
            }
            Item::Depth {
                stream,
                path,
                sample,
            } => {
                let s = &traj.samples[sample];
                let bytes = std::fs::read(&path).map_err(|e| FormatError::io(&path, e))?;
                let img_err = |detail: String| FormatError::Image {
                    path: path.clone(),
                    detail,
                };
                let (mm, w, h) = images::decode_depth_png(&bytes).map_err(img_err)?;
                let data = egovox_proto::depth::encode_depth_mm(&mm, w, h, options.depth_encoding)
                    .map_err(|e| img_err(e.to_string()))?;
                let cal = calib::rescale_to(&cals[stream], w, h).map_err(img_err)?;
                let topic = topics::gt_depth_topic(stream);
                let msg = v1::DepthFrame {
                    header: sink.header(&topic, t),
                    stream: stream.to_string(),
                    kind: v1::DepthKind::RayDistance as i32,
                    encoding: options.depth_encoding as i32,
                    width: w,
                    height: h,
                    data,
                    calibration: Some((&cal).into()),
                    t_world_device: Some((&s.t_world_device).into()),
                };
                sink.write(&topic, t, &msg)?;
            }
            Item::Points(range) => {
                let group = &obs[range];
                let serial = &serials[group[0].camera as usize];
                let one_camera = group.iter().all(|o| o.camera == group[0].camera);
                let stream = serial_streams.get(serial).copied().filter(|_| one_camera);
                let pose = traj
                    .pose_at(t, options.pose_tolerance_ns, options.max_pose_gap_ns)
                    .pose();
                let centre = pose.map(|(p, _)| match stream {
                    Some(s) => {
                        p * nalgebra::Point3::from(cals[s].t_device_camera.translation.vector)
                    }
                    None => p * nalgebra::Point3::origin(),
                });
                if stream.is_none() {
                    unknown_serials += 1;
                }
                let header = sink.header(topics::POINTS, t);
                let (msg, st) = points::frame_points(
                    cloud_ref,
                    group,
                    options.max_points_per_frame,
                    stream.unwrap_or(""),
                    centre,
                    header,
                );
                account_points(src, diag, st);
                sink.write(topics::POINTS, t, &msg)?;
            }
            Item::GlobalPoints => {
                let header = sink.header(topics::POINTS, t);
                sink.write(topics::POINTS, t, &points::global_points(cloud_ref, header))?;
            }
            Item::Boxes(i) => {
                SceneItem::Boxes(std::mem::take(&mut box_sets[i])).write(sink, t)?;
            }
            Item::Visible(instance_ids) => SceneItem::Visible(instance_ids).write(sink, t)?,
            Item::Mesh => {
                let msg = crate::read_gt_mesh(mesh, diag)?;
                SceneItem::Mesh(Box::new(msg)).write(sink, t)?;
            }
        }
    }
    if unknown_serials > 0 {
        diag.note(format!(
            "{unknown_serials} point observation groups have no single known camera (serial not in calibration.json, or several cameras): camera centre = device origin, stream empty, no pixel coordinates"
        ));
    }
    Ok(())
}

/// Adds the per-frame point statistics to the observations file's summary.
pub(crate) fn account_points(src: &Path, diag: &mut Diagnostics, st: points::GroupStats) {
    let path = src.join("semidense_observations.csv.gz");
    diag.input(&path).used += st.used;
    diag.skipped(
        &path,
        "point removed by the EFM3D filter or unknown",
        st.unknown,
    );
    diag.skipped(
        &path,
        "same point seen by another camera (merged)",
        st.merged,
    );
    diag.skipped(&path, "over the per-frame point cap", st.capped);
}

/// Filtered points (when the folder has them), observations sorted by time, camera serials.
pub(crate) type PointsInput = (Option<PointCloud>, Vec<points::Observation>, Vec<String>);

/// Reads the points and observations of an ASE or MPS folder, when present.
pub(crate) fn read_points(dir: &Path, diag: &mut Diagnostics) -> Result<PointsInput, FormatError> {
    let pts = [
        "semidense_points.csv.gz",
        "global_points.csv.gz",
        "semidense_points.csv",
    ]
    .iter()
    .map(|n| dir.join(n))
    .find(|p| p.is_file());
    let Some(pts) = pts else {
        diag.note("no semidense_points.csv.gz (or global_points.csv.gz): no sensor/points");
        return Ok((None, Vec::new(), Vec::new()));
    };
    let cloud = points::read_semidense_points(&pts, diag)?;
    let obs_path = dir.join("semidense_observations.csv.gz");
    let (obs, serials) = if obs_path.is_file() {
        points::read_observations(&obs_path, diag)?
    } else {
        (Vec::new(), Vec::new())
    };
    Ok((Some(cloud), obs, serials))
}

#[expect(
    clippy::too_many_arguments,
    reason = "the planning context of one folder"
)]
fn plan_files(
    files: &BTreeMap<u64, PathBuf>,
    dir: &Path,
    stream: &'static str,
    depth: Option<&ImportOptions>,
    by_row: &[Option<usize>],
    traj: &Trajectory,
    plan: &mut Plan<Item>,
    diag: &mut Diagnostics,
) -> Result<(), FormatError> {
    let what = if depth.is_some() {
        "depth image"
    } else {
        "frame"
    };
    diag.input(dir).rows += files.len() as u64;
    for (&i, path) in files {
        if let Some(options) = depth
            && !options.keeps_depth(stream, i)
        {
            diag.skipped(dir, "left out by --depth-every/--depth-streams", 1);
            continue;
        }
        match by_row.get(i as usize).copied().flatten() {
            Some(sample) => {
                let t = traj.samples[sample].t_ns;
                let path = path.clone();
                if depth.is_some() {
                    plan.push(
                        t,
                        prio::DEPTH + stream_rank(stream),
                        Item::Depth {
                            stream,
                            path,
                            sample,
                        },
                    );
                } else {
                    plan.push(
                        t,
                        prio::FRAME + stream_rank(stream),
                        Item::Frame {
                            stream,
                            path,
                            sample,
                        },
                    );
                }
                diag.input(dir).used += 1;
            }
            None => {
                let reason = if (i as usize) < by_row.len() {
                    "trajectory row skipped"
                } else {
                    "no trajectory row"
                };
                diag.warn(
                    Location::file(path),
                    format!(
                        "{what} {i} has no valid row {i} in {}; skipped",
                        traj.path.display()
                    ),
                )?;
                diag.skipped(dir, reason, 1);
            }
        }
    }
    // Rows without a file: missing frames.
    if depth.is_none() {
        for (row, s) in by_row.iter().enumerate() {
            if s.is_some() && !files.contains_key(&(row as u64)) {
                let sample = &traj.samples[s.unwrap_or(0)];
                diag.warn(
                    Location::line(&traj.path, sample.line),
                    format!(
                        "trajectory row {row} has no {stream} frame in {}",
                        dir.display()
                    ),
                )?;
                diag.skipped(&traj.path, &format!("row without a {stream} frame"), 1);
            }
        }
    }
    Ok(())
}

/// Image files of a folder by the frame index at the end of their name (`vignette0000012.jpg`
/// -> 12). Files without an index, or repeating one, are warnings.
fn list_indexed(
    dir: &Path,
    diag: &mut Diagnostics,
    exts: &[&str],
) -> Result<BTreeMap<u64, PathBuf>, FormatError> {
    let mut out = BTreeMap::new();
    let rd = std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))?;
    let mut entries: Vec<PathBuf> = Vec::new();
    for e in rd {
        entries.push(e.map_err(|e| FormatError::io(dir, e))?.path());
    }
    entries.sort();
    for p in entries {
        let ext_ok = p
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| exts.iter().any(|x| x.eq_ignore_ascii_case(e)));
        if !p.is_file() || !ext_ok {
            continue;
        }
        let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let digits: String = stem
            .chars()
            .rev()
            .take_while(char::is_ascii_digit)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        let Ok(i) = digits.parse::<u64>() else {
            diag.warn(Location::file(&p), "file name has no frame index; ignored")?;
            continue;
        };
        if let Some(prev) = out.insert(i, p.clone()) {
            diag.warn(
                Location::file(&p),
                format!(
                    "frame index {i} repeats {}; the later file is used",
                    prev.display()
                ),
            )?;
        }
    }
    Ok(out)
}

/// Files read by the ASE importer besides the stream folders.
const KNOWN_FILES: [&str; 12] = [
    "trajectory.csv",
    "calibration.json",
    "semidense_points.csv.gz",
    "global_points.csv.gz",
    "semidense_points.csv",
    "semidense_observations.csv.gz",
    "ase_scene_language.txt",
    "object_instances_to_classes.json",
    "gt_mesh.ply",
    "gt_scene_obbs.csv",
    "obb_visibility.csv",
    "visible_obbs.csv",
];

/// The GT instances visible in each frame, for `gt/visible`: `obb_visibility.csv` (rows with
/// `visible` = 1; a row names its `frame`, i.e. trajectory row, or its `time_ns`), else
/// `visible_obbs.csv` (efm3d CSV, one row per visible box and frame time). Every frame of the
/// trajectory gets a message (empty when nothing is visible); none without either file.
fn read_visibility(
    src: &Path,
    traj: &Trajectory,
    by_row: &[Option<usize>],
    diag: &mut Diagnostics,
) -> Result<Vec<(i64, Vec<i64>)>, FormatError> {
    let mut per_time: BTreeMap<i64, std::collections::BTreeSet<i64>> = traj
        .samples
        .iter()
        .map(|s| (s.t_ns, Default::default()))
        .collect();
    let vis = src.join("obb_visibility.csv");
    let obbs = src.join("visible_obbs.csv");
    if vis.is_file() {
        let mut r = egovox_aria::csv::CsvReader::open(&vis)?;
        let c_inst = r.column("instance")?;
        let c_vis = r.column("visible")?;
        let c_frame = r.find("frame");
        let c_time = r.find("time_ns");
        if c_frame.is_none() && c_time.is_none() {
            r.column("frame")?;
        }
        while r.next_row()? {
            diag.input(&vis).rows += 1;
            if r.u64(c_vis)? == 0 {
                diag.skipped(&vis, "instance seen but not visible", 1);
                continue;
            }
            let t = match c_frame {
                Some(c) => {
                    let frame = r.u64(c)?;
                    let sample = by_row.get(frame as usize).copied().flatten();
                    match sample {
                        Some(i) => traj.samples[i].t_ns,
                        None => {
                            diag.skip_row(
                                r.at(c),
                                "frame without a trajectory row",
                                format!("frame {frame} has no row in trajectory.csv"),
                            )?;
                            continue;
                        }
                    }
                }
                None => r.i64(c_time.expect("checked above"))?,
            };
            let Some(set) = per_time.get_mut(&t) else {
                diag.skip_row(
                    r.here(),
                    "time of no frame",
                    format!("{t} ns is not the time of a trajectory row"),
                )?;
                continue;
            };
            set.insert(r.i64(c_inst)?);
            diag.input(&vis).used += 1;
        }
    } else if obbs.is_file() {
        // The reader counts the rows it read and used.
        for row in read_obb_csv_with(&obbs, diag)? {
            let Some(set) = per_time.get_mut(&row.time_ns) else {
                diag.input(&obbs).used -= 1;
                diag.skip_row(
                    Location::line(&obbs, row.line),
                    "time of no frame",
                    format!("{} ns is not the time of a trajectory row", row.time_ns),
                )?;
                continue;
            };
            set.insert(row.obb.instance_id);
        }
    } else {
        return Ok(Vec::new());
    }
    Ok(per_time
        .into_iter()
        .map(|(t, ids)| (t, ids.into_iter().collect()))
        .collect())
}

/// Notes the entries of the scene folder that the import does not read.
fn note_unused(
    src: &Path,
    used_dirs: &[PathBuf],
    diag: &mut Diagnostics,
) -> Result<(), FormatError> {
    let mut unused = Vec::new();
    for e in std::fs::read_dir(src).map_err(|e| FormatError::io(src, e))? {
        let p = e.map_err(|e| FormatError::io(src, e))?.path();
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        if KNOWN_FILES.contains(&name.as_str()) || used_dirs.iter().any(|d| d.starts_with(&p)) {
            continue;
        }
        unused.push(name);
    }
    if !unused.is_empty() {
        unused.sort();
        diag.note(format!(
            "not imported (no egovox topic): {}",
            unused.join(", ")
        ));
    }
    Ok(())
}

fn find_slam_dir(src: &Path, stream: &str) -> Option<PathBuf> {
    let under = stream.replace('-', "_");
    for name in [stream.to_string(), under, format!("camera-{stream}")] {
        let d = src.join(&name);
        if d.is_dir() {
            for sub in ["images", "rgb", "frames"] {
                if d.join(sub).is_dir() {
                    return Some(d.join(sub));
                }
            }
            return Some(d);
        }
    }
    None
}

fn find_slam_depth_dir(src: &Path, stream: &str) -> Option<PathBuf> {
    let under = stream.replace('-', "_");
    [
        src.join(format!("depth-{stream}")),
        src.join(format!("depth_{under}")),
        src.join(format!("{stream}-depth")),
        src.join(format!("{under}_depth")),
        src.join(stream).join("depth"),
        src.join(&under).join("depth"),
    ]
    .into_iter()
    .find(|d| d.is_dir())
}

pub(crate) fn read_instance_classes(
    path: &Path,
    diag: &mut Diagnostics,
) -> Result<BTreeMap<String, String>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| {
        FormatError::parse(
            Location::line(path, e.line() as u64),
            format!("not JSON: {e}"),
        )
    })?;
    let map: BTreeMap<String, String> = v
        .as_object()
        .map(|m| {
            m.iter()
                .filter_map(|(k, v)| v.as_str().map(|s| (k.clone(), s.to_string())))
                .collect()
        })
        .unwrap_or_default();
    let input = diag.input(path);
    input.rows += map.len() as u64;
    input.used += map.len() as u64;
    Ok(map)
}

/// GT boxes of a SceneScript scene language file: `make_bbox` (class, position = box centre,
/// angle_z = yaw, scale = full side lengths) and `make_window` (on its wall: yaw of the wall,
/// size width x wall thickness x height). Walls and doors are counted as not imported.
pub(crate) fn scene_language_boxes(
    path: &Path,
    instance_classes: &BTreeMap<String, String>,
    diag: &mut Diagnostics,
) -> Result<Vec<v1::OrientedBox>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let mut walls: HashMap<i64, (f64, f64)> = HashMap::new();
    let mut boxes = Vec::new();
    let mut rows = 0;
    for (i, raw) in text.lines().enumerate() {
        let line = i as u64 + 1;
        if raw.trim().is_empty() {
            continue;
        }
        rows += 1;
        let mut parts = raw.split(',').map(str::trim);
        let cmd = parts.next().unwrap_or("");
        let mut kv: HashMap<&str, &str> = HashMap::new();
        for p in parts {
            match p.split_once('=') {
                Some((k, v)) => {
                    kv.insert(k.trim(), v.trim());
                }
                None => {
                    return Err(FormatError::parse(
                        Location::line(path, line),
                        format!("`{p}` is not key=value"),
                    ));
                }
            }
        }
        let num = |k: &str| -> Result<f64, FormatError> {
            let v = kv.get(k).ok_or_else(|| {
                FormatError::parse(
                    Location::cell(path, line, k),
                    format!("`{cmd}` without `{k}`"),
                )
            })?;
            v.parse::<f64>().map_err(|_| {
                FormatError::parse(
                    Location::cell(path, line, k),
                    format!("`{v}` is not a number"),
                )
            })
        };
        let make =
            |centre: Vector3<f64>, yaw: f64, size: Vector3<f64>, class: (i32, String), id: i64| {
                let pose = Se3::from_parts(
                    Translation3::from(centre),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                );
                v1::OrientedBox {
                    t_world_object: Some((&pose).into()),
                    size: Some(size.into()),
                    class_id: class.0,
                    class_name: class.1,
                    instance_id: id,
                    probability: 1.0,
                    class_probs: Vec::new(),
                }
            };
        match cmd {
            "make_wall" => {
                let (a, b) = (
                    Vector3::new(num("a_x")?, num("a_y")?, num("a_z")?),
                    Vector3::new(num("b_x")?, num("b_y")?, num("b_z")?),
                );
                let d = b - a;
                walls.insert(num("id")? as i64, (d.y.atan2(d.x), num("thickness")?));
                diag.skipped(path, "walls (not boxes)", 1);
            }
            "make_door" => diag.skipped(path, "doors (no taxonomy class)", 1),
            "make_window" => {
                let wall = ["wall_id", "wall0_id", "wall1_id"]
                    .iter()
                    .filter_map(|k| kv.get(k).and_then(|v| v.parse::<f64>().ok()))
                    .map(|v| v as i64)
                    .find(|&w| w >= 0 && walls.contains_key(&w));
                let Some(w) = wall else {
                    diag.skip_row(
                        Location::line(path, line),
                        "window without a known wall",
                        "make_window refers to no earlier make_wall; skipped",
                    )?;
                    continue;
                };
                let (yaw, thickness) = walls[&w];
                let centre =
                    Vector3::new(num("position_x")?, num("position_y")?, num("position_z")?);
                let size = Vector3::new(num("width")?, thickness, num("height")?);
                let id = num("id")? as i64;
                let window = make(centre, yaw, size, (28, ASE_CLASSES[28].to_string()), id);
                // Checked like every box the nodes get: NaN and negative sizes parse as numbers.
                if let Err(e) = window.to_obb() {
                    diag.skip_row(
                        Location::line(path, line),
                        "invalid box",
                        format!("make_window on wall {w}: {e}; skipped"),
                    )?;
                    continue;
                }
                boxes.push(window);
            }
            "make_bbox" => {
                let class_text = kv.get("class").copied().ok_or_else(|| {
                    FormatError::parse(
                        Location::cell(path, line, "class"),
                        "`make_bbox` without `class`",
                    )
                })?;
                let class = box_class(class_text, instance_classes);
                if class.0 < 0 {
                    diag.warn(
                        Location::cell(path, line, "class"),
                        format!("class `{class_text}` is not in the ASE taxonomy; imported with class_id -1"),
                    )?;
                }
                let centre =
                    Vector3::new(num("position_x")?, num("position_y")?, num("position_z")?);
                let size = Vector3::new(num("scale_x")?, num("scale_y")?, num("scale_z")?);
                let yaw = num("angle_z")?;
                if !(centre.iter().chain(size.iter()).all(|v| v.is_finite()) && yaw.is_finite())
                    || size.iter().any(|v| *v < 0.0)
                {
                    diag.skip_row(
                        Location::line(path, line),
                        "invalid box",
                        "make_bbox with a non-finite value or a negative scale; skipped",
                    )?;
                    continue;
                }
                let id = kv
                    .get("id")
                    .and_then(|v| v.parse::<f64>().ok())
                    .map_or(line as i64, |v| v as i64);
                boxes.push(make(centre, yaw, size, class, id));
            }
            other => {
                diag.skip_row(
                    Location::line(path, line),
                    "unknown command",
                    format!("unknown scene language command `{other}`; skipped"),
                )?;
            }
        }
    }
    let input = diag.input(path);
    input.rows += rows;
    input.used += boxes.len() as u64;
    Ok(boxes)
}

/// The class of a `make_bbox`: a taxonomy name, a category that maps onto one, an instance id
/// of `object_instances_to_classes.json`, or a numeric `sem_id`.
fn box_class(text: &str, instance_classes: &BTreeMap<String, String>) -> (i32, String) {
    if let Some(name) = instance_classes.get(text) {
        return match map_category(name) {
            Some((id, n)) => (id, n.to_string()),
            None => (-1, name.clone()),
        };
    }
    if let Ok(v) = text.parse::<f64>() {
        let id = v as i64;
        if (0..ASE_CLASSES.len() as i64).contains(&id) {
            return (id as i32, ASE_CLASSES[id as usize].to_string());
        }
        return (-1, text.to_string());
    }
    match ase_class_id(text)
        .map(|i| (i, ASE_CLASSES[i as usize]))
        .or_else(|| map_category(text))
    {
        Some((id, n)) => (id, n.to_string()),
        None => (-1, text.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by reading what the import_scene_language fuzz target checks (its oracle: every
    /// box passes `to_obb`): `make_window` boxes were never validated, so a NaN position or a
    /// negative wall thickness reached `gt/obbs`.
    #[test]
    fn invalid_windows_are_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ase_scene_language.txt");
        let wall = |id: u32, thickness: &str| {
            format!(
                "make_wall, id={id}, a_x=0, a_y=0, a_z=0, b_x=4, b_y=0, b_z=0, height=2.5, thickness={thickness}\n"
            )
        };
        let window = |id: u32, wall: u32, x: &str| {
            format!(
                "make_window, id={id}, wall0_id={wall}, position_x={x}, position_y=0, position_z=1.5, width=1, height=1\n"
            )
        };
        let text = [
            wall(0, "0.1"),
            wall(1, "-5"),
            window(10, 0, "nan"),
            window(11, 1, "1"),
            window(12, 0, "1"),
        ]
        .concat();
        std::fs::write(&path, text).unwrap();
        let mut diag = Diagnostics::new(false);
        let boxes = scene_language_boxes(&path, &BTreeMap::new(), &mut diag).unwrap();
        assert_eq!(
            boxes.iter().map(|b| b.instance_id).collect::<Vec<_>>(),
            [12]
        );
        let w: Vec<String> = diag.warnings().iter().map(|w| w.to_string()).collect();
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(
            w[0].contains(":3:") && w[0].contains("make_window on wall 0"),
            "{w:?}"
        );
        assert!(
            w[1].contains(":4:") && w[1].contains("make_window on wall 1"),
            "{w:?}"
        );
        let strict = scene_language_boxes(&path, &BTreeMap::new(), &mut Diagnostics::new(true));
        assert!(strict.is_err());
    }
}
