//! MPS SLAM output folders (`closed_loop_trajectory.csv`, `semidense_points.csv.gz`,
//! `semidense_observations.csv.gz`, `online_calibration.jsonl`), optionally with the
//! recording's VRS file for images.
//!
//! | input | topic |
//! |---|---|
//! | VRS frames (`--vrs`) + trajectory pose at the frame time + nearest online calibration | `sensor/{rgb,slam-left,slam-right}/frame` (JPEG) |
//! | without VRS: online calibration lines + trajectory | image-less `sensor/{stream}/frame` (pose and calibration only) |
//! | `semidense_points.csv.gz` (EFM3D filter) + observations grouped by `frame_tracking_timestamp_us` | `sensor/points` per frame time |
//! | points without observations | `sensor/points` once, the whole filtered set, at the trajectory start |
//!
//! The MPS world is gravity-aligned with gravity along -z, so poses are imported unchanged (a
//! warning says so when the trajectory's gravity column disagrees by more than 1 degree).

use std::path::{Path, PathBuf};

use egovox_geom::CameraCalibration;
use egovox_proto::{topics, v1};

use crate::ImportError;
use crate::ase::{account_points, read_points};
use crate::report::ImportReport;
use crate::sink::{Plan, SceneItem, Sink, prio, stream_rank};
use crate::{ImportKind, ImportOptions, camera_frame, encode_frame, frame_pose, source_dir};
use egovox_aria::Diagnostics;
use egovox_aria::calib::{
    self, CameraGeometry, OnlineCalibration, default_geometry, label_of_stream,
    read_online_calibration, stream_of_label,
};
use egovox_aria::points::{self, Observation, PointCloud};
use egovox_aria::trajectory::{PoseAt, Trajectory, gravity_tilt_deg, read_mps_trajectory};
use egovox_aria::vrs::{VrsDevice, VrsExport, VrsFrame, VrsSource};
use egovox_aria::{FormatError, Location};

/// An online calibration is used for frames at most this far from its time; farther frames take
/// the factory calibration.
const ONLINE_CALIBRATION_MAX_AGE_NS: i64 = 1_000_000_000;

enum Item {
    PoseFrame {
        line: usize,
        camera: usize,
    },
    Points(std::ops::Range<usize>),
    GlobalPoints,
    /// Ground truth of a layout built on MPS (AEO's boxes and visibility).
    Scene(SceneItem),
}

/// Calibrations of a recording: online ones by time, the factory ones as a fallback.
pub(crate) struct Calibrations {
    pub(crate) online: Vec<OnlineCalibration>,
    pub(crate) factory: Vec<CameraCalibration>,
}

impl Calibrations {
    /// The calibration of `stream` for a frame at `t_ns`: the nearest online calibration within
    /// [`ONLINE_CALIBRATION_MAX_AGE_NS`], else the factory one.
    pub(crate) fn for_frame(&self, stream: &str, t_ns: i64) -> Option<(&CameraCalibration, bool)> {
        let i = self.online.partition_point(|o| o.t_ns < t_ns);
        let mut best: Option<(&CameraCalibration, i64)> = None;
        for j in [i.wrapping_sub(1), i] {
            let Some(o) = self.online.get(j) else {
                continue;
            };
            let dt = (o.t_ns - t_ns).abs();
            if dt > ONLINE_CALIBRATION_MAX_AGE_NS {
                continue;
            }
            if let Some((_, c)) = o.cameras.iter().find(|(s, _)| *s == stream)
                && best.is_none_or(|(_, d)| dt < d)
            {
                best = Some((c, dt));
            }
        }
        if let Some((c, _)) = best {
            return Some((c, true));
        }
        let label = label_of_stream(stream)?;
        self.factory
            .iter()
            .find(|c| c.label == label)
            .map(|c| (c, false))
    }

    /// The stream of a camera serial number.
    pub(crate) fn stream_of_serial(&self, serial: &str) -> Option<&'static str> {
        if serial.is_empty() {
            return None;
        }
        for o in &self.online {
            if let Some((s, _)) = o.cameras.iter().find(|(_, c)| c.serial == serial) {
                return Some(s);
            }
        }
        self.factory
            .iter()
            .find(|c| c.serial == serial)
            .and_then(|c| stream_of_label(&c.label))
    }
}

/// Imports an MPS folder (the `slam/` folder or its parent) into `out`.
pub fn import_mps(
    src: &Path,
    out: &Path,
    options: &ImportOptions,
) -> Result<ImportReport, ImportError> {
    options.validate()?;
    source_dir(src)?;
    let slam = if src
        .join("slam")
        .join("closed_loop_trajectory.csv")
        .is_file()
    {
        src.join("slam")
    } else {
        src.to_path_buf()
    };
    let source = MpsSource {
        src,
        trajectory: slam.join("closed_loop_trajectory.csv"),
        slam,
        vrs: options.vrs.clone(),
        kind: ImportKind::Mps,
    };
    import_mps_source(&source, out, options, |_, _| Ok(Vec::new()))
}

/// Where an import built on MPS outputs reads from.
pub(crate) struct MpsSource<'a> {
    /// The folder the user named (recording id and metadata).
    pub(crate) src: &'a Path,
    /// The folder of the semi-dense points, observations and online calibration.
    pub(crate) slam: PathBuf,
    /// The closed-loop trajectory.
    pub(crate) trajectory: PathBuf,
    /// The recording's VRS file, for images (read unless the options say no images).
    pub(crate) vrs: Option<PathBuf>,
    /// The layout, for the recording id, metadata and report.
    pub(crate) kind: ImportKind,
}

/// Imports MPS outputs (and images from the VRS) with the ground truth `scene` builds from the
/// trajectory (its items are written in time order with the rest).
pub(crate) fn import_mps_source(
    source: &MpsSource<'_>,
    out: &Path,
    options: &ImportOptions,
    scene: impl FnOnce(&Trajectory, &mut Diagnostics) -> Result<Vec<(i64, SceneItem)>, FormatError>,
) -> Result<ImportReport, ImportError> {
    let (src, dir) = (source.src, &source.slam);
    let mut diag = Diagnostics::new(options.strict);
    let traj_path = &source.trajectory;
    if !traj_path.is_file() {
        return Err(FormatError::MissingFile {
            path: traj_path.clone(),
            what: "the MPS closed-loop trajectory".into(),
        }
        .into());
    }
    let traj = read_mps_trajectory(traj_path, &mut diag)?;
    check_gravity(&traj, &mut diag)?;

    let labels: Vec<&str> = calib::camera_labels().to_vec();
    let mut vrs = match (&source.vrs, options.no_images) {
        (Some(p), false) => Some(VrsExport::spawn(p, None, &labels, &options.python, false)?),
        (Some(_), true) => {
            diag.note("--no-images: the VRS file is not read");
            None
        }
        _ => None,
    };
    let device = vrs.as_ref().map(|v| v.device.clone());
    let oc_path = dir.join("online_calibration.jsonl");
    let online = if oc_path.is_file() {
        let geometry = |stream: &str, params: &[f64]| -> CameraGeometry {
            let factory = device
                .as_ref()
                .and_then(|d| label_of_stream(stream).and_then(|l| d.calibration(l)));
            match factory {
                Some(c) => (c.width, c.height, c.valid_radius, c.max_solid_angle),
                None => default_geometry(stream, params),
            }
        };
        if device.is_none() {
            diag.note(
                "online calibration without VRS: image sizes and validity limits are Aria defaults (RGB 1408 or 2880 square with radius 707.5/1408 x width and 1.0 rad; SLAM 640x480, 330 px, 1.4 rad)",
            );
        }
        read_online_calibration(&oc_path, &mut diag, &geometry)?
    } else {
        diag.note("no online_calibration.jsonl: frames use the VRS factory calibration");
        Vec::new()
    };
    let cals = Calibrations {
        online,
        factory: device
            .as_ref()
            .map(|d| d.calibrations.clone())
            .unwrap_or_default(),
    };

    let (cloud, obs, serials) = read_points(dir, &mut diag)?;
    let start_ns = traj.samples[0].t_ns;
    let mut plan: Plan<Item> = Plan::new();
    for (t, item) in scene(&traj, &mut diag)? {
        plan.push(t, prio::SCENE, Item::Scene(item));
    }
    if let Some(cloud) = &cloud {
        if obs.is_empty() {
            plan.push(start_ns, prio::POINTS, Item::GlobalPoints);
            diag.note(format!(
                "no semidense_observations.csv.gz: the {} filtered points are published once, at the trajectory start, without a camera centre",
                cloud.len()
            ));
        } else {
            for g in points::group_by_time(&obs) {
                plan.push(obs[g.start].t_ns, prio::POINTS, Item::Points(g));
            }
        }
    }
    if vrs.is_none() {
        if options.pose_only_frames && !cals.online.is_empty() {
            let mut outside = 0u64;
            for (li, line) in cals.online.iter().enumerate() {
                for (ci, (stream, _)) in line.cameras.iter().enumerate() {
                    match traj.pose_at(
                        line.t_ns,
                        options.pose_tolerance_ns,
                        options.max_pose_gap_ns,
                    ) {
                        PoseAt::Interpolated { .. } | PoseAt::Clamped { .. } => plan.push(
                            line.t_ns,
                            prio::FRAME + stream_rank(stream),
                            Item::PoseFrame {
                                line: li,
                                camera: ci,
                            },
                        ),
                        _ => outside += 1,
                    }
                }
            }
            diag.skipped(&oc_path, "outside the trajectory (no pose frame)", outside);
            diag.note(
                "no VRS: sensor/*/frame messages carry pose and online calibration only (no image), one per online calibration line and camera inside the trajectory",
            );
        } else {
            diag.note("no VRS: no camera frames");
        }
    }

    let id = options.recording_id_for(src, source.kind);
    let sink = Sink::create(out, options.writer.clone(), &id, source.kind.name(), src)?;
    let mut w = Writer {
        dir: dir.clone(),
        sink,
        diag,
        traj: &traj,
        cals: &cals,
        cloud: cloud.unwrap_or_default(),
        obs: &obs,
        serials: &serials,
        options,
        unknown_camera_groups: 0,
        factory_frames: 0,
    };
    let mut planned = plan.into_sorted();
    if let Some(v) = vrs.as_mut() {
        let vrs_path = v.path().to_path_buf();
        while let Some(frame) = v.next_frame()? {
            let key = (
                frame.t_ns,
                prio::FRAME + stream_rank(stream_of_label(&frame.label).unwrap_or("")),
            );
            while planned.peek().is_some_and(|(t, p, _, _)| (*t, *p) <= key) {
                let (t, _, _, item) = planned.next().expect("peeked");
                w.emit(t, item)?;
            }
            w.vrs_frame(&vrs_path, frame)?;
        }
    }
    for (t, _, _, item) in planned {
        w.emit(t, item)?;
    }
    if w.unknown_camera_groups > 0 {
        w.diag.note(format!(
            "{} point observation groups have no single known camera: camera centre = device origin, stream empty, no pixel coordinates",
            w.unknown_camera_groups
        ));
    }
    if w.factory_frames > 0 {
        w.diag.note(format!(
            "{} frames had no online calibration within 1 s and use the VRS factory calibration",
            w.factory_frames
        ));
    }
    let summary = w.sink.finish()?;
    Ok(ImportReport::new(
        w.diag,
        source.kind.name(),
        src,
        out,
        summary,
    ))
}

/// Warns once when the trajectory's gravity is not along -z.
pub(crate) fn check_gravity(traj: &Trajectory, diag: &mut Diagnostics) -> Result<(), FormatError> {
    if let Some(s) = traj
        .samples
        .iter()
        .find(|s| gravity_tilt_deg(&s.gravity_world) > 1.0)
    {
        diag.warn(
            Location::line(&traj.path, s.line),
            format!(
                "gravity ({:.3}, {:.3}, {:.3}) is {:.1} degrees off -z: the world is not z-up (poses imported as they are)",
                s.gravity_world.x,
                s.gravity_world.y,
                s.gravity_world.z,
                gravity_tilt_deg(&s.gravity_world)
            ),
        )?;
    }
    Ok(())
}

struct Writer<'a> {
    dir: PathBuf,
    sink: Sink,
    diag: Diagnostics,
    traj: &'a Trajectory,
    cals: &'a Calibrations,
    cloud: PointCloud,
    obs: &'a [Observation],
    serials: &'a [String],
    options: &'a ImportOptions,
    unknown_camera_groups: u64,
    factory_frames: u64,
}

impl Writer<'_> {
    fn emit(&mut self, t: i64, item: Item) -> Result<(), ImportError> {
        match item {
            Item::PoseFrame { line, camera } => {
                let oc = &self.cals.online[line];
                let (stream, cal) = &oc.cameras[camera];
                let path = self.dir.join("online_calibration.jsonl");
                let at = Location::line(&path, oc.line);
                let Some((pose, gravity)) = frame_pose(
                    self.traj,
                    t,
                    &at,
                    "calibration",
                    self.options,
                    &mut self.diag,
                )?
                else {
                    return Ok(());
                };
                let topic = topics::camera_frame_topic(stream);
                let header = self.sink.header(&topic, t);
                let msg = camera_frame(header, stream, None, cal, &pose, &gravity, 0, None);
                self.sink.write(&topic, t, &msg)?;
            }
            Item::Points(range) => {
                let group = &self.obs[range];
                let one = group.iter().all(|o| o.camera == group[0].camera);
                let serial = &self.serials[group[0].camera as usize];
                let stream = if one {
                    self.cals.stream_of_serial(serial)
                } else {
                    None
                };
                let pose = self
                    .traj
                    .pose_at(
                        t,
                        self.options.pose_tolerance_ns,
                        self.options.max_pose_gap_ns,
                    )
                    .pose();
                let centre =
                    pose.map(
                        |(p, _)| match stream.and_then(|s| self.cals.for_frame(s, t)) {
                            Some((c, _)) => {
                                p * nalgebra::Point3::from(c.t_device_camera.translation.vector)
                            }
                            None => p * nalgebra::Point3::origin(),
                        },
                    );
                if stream.is_none() {
                    self.unknown_camera_groups += 1;
                }
                let header = self.sink.header(topics::POINTS, t);
                let (msg, st) = points::frame_points(
                    &self.cloud,
                    group,
                    self.options.max_points_per_frame,
                    stream.unwrap_or(""),
                    centre,
                    header,
                );
                account_points(&self.dir, &mut self.diag, st);
                self.sink.write(topics::POINTS, t, &msg)?;
            }
            Item::GlobalPoints => {
                let header = self.sink.header(topics::POINTS, t);
                self.sink.write(
                    topics::POINTS,
                    t,
                    &points::global_points(&self.cloud, header),
                )?;
            }
            Item::Scene(item) => item.write(&mut self.sink, t)?,
        }
        Ok(())
    }

    fn vrs_frame(&mut self, vrs: &Path, frame: VrsFrame) -> Result<(), ImportError> {
        let Some(stream) = stream_of_label(&frame.label) else {
            return Ok(());
        };
        let at = Location::file(vrs).with_column(format!("{} frame {}", frame.label, frame.index));
        self.diag.input(vrs).rows += 1;
        let Some((cal, online)) = self.cals.for_frame(stream, frame.t_ns) else {
            self.diag.skip_row(
                at,
                "no calibration",
                format!("no calibration for `{}`; frame skipped", frame.label),
            )?;
            return Ok(());
        };
        if !online {
            self.factory_frames += 1;
        }
        let cal = cal.clone();
        let Some((pose, gravity)) = frame_pose(
            self.traj,
            frame.t_ns,
            &at,
            "frame",
            self.options,
            &mut self.diag,
        )?
        else {
            self.diag.skipped(vrs, "outside the trajectory", 1);
            return Ok(());
        };
        write_vrs_frame(
            &mut self.sink,
            vrs,
            stream,
            &frame,
            &cal,
            &pose,
            &gravity,
            self.options,
        )?;
        self.diag.input(vrs).used += 1;
        Ok(())
    }
}

/// Encodes one VRS camera frame (resized when asked) and writes it as a `CameraFrame`.
#[expect(
    clippy::too_many_arguments,
    reason = "the frame and everything it is written with"
)]
pub(crate) fn write_vrs_frame(
    sink: &mut Sink,
    vrs: &Path,
    stream: &str,
    frame: &VrsFrame,
    cal: &CameraCalibration,
    pose: &egovox_geom::Se3,
    gravity: &nalgebra::Vector3<f64>,
    options: &ImportOptions,
) -> Result<(), ImportError> {
    debug_assert_eq!(frame.source, VrsSource::Video);
    let (image, cal) = encode_frame(
        &frame.data,
        (frame.width, frame.height, frame.channels),
        cal,
        options.target_size(stream),
        options.jpeg_quality,
        vrs,
    )?;
    let topic = topics::camera_frame_topic(stream);
    let header = sink.header(&topic, frame.t_ns);
    let msg: v1::CameraFrame = camera_frame(
        header,
        stream,
        Some(image),
        &cal,
        pose,
        gravity,
        frame.exposure_ns,
        None,
    );
    sink.write(&topic, frame.t_ns, &msg)
}

/// The factory calibrations of a VRS device by stream.
pub(crate) fn factory_of(device: &VrsDevice, stream: &str) -> Option<CameraCalibration> {
    label_of_stream(stream)
        .and_then(|l| device.calibration(l))
        .cloned()
}
