//! Writers of the scene folder: every file of the ASE-like layout (see the crate docs).

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use egovox_geom::{CameraCalibration, Se3, se3_from_wxyz_t, se3_to_wxyz_t};
use flate2::Compression;
use flate2::write::GzEncoder;
use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

use crate::cameras::Stream;
use crate::error::SimError;
use crate::geometry::BOX_TRIANGLES;
use crate::points::SemiDensePoint;
use crate::scene::Scene;
use crate::trajectory::Trajectory;

/// Header of MPS `closed_loop_trajectory.csv` (the columns written to `trajectory.csv`).
pub const TRAJECTORY_HEADER: &str = "graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,tz_world_device,qx_world_device,qy_world_device,qz_world_device,qw_world_device,device_linear_velocity_x_device,device_linear_velocity_y_device,device_linear_velocity_z_device,angular_velocity_x_device,angular_velocity_y_device,angular_velocity_z_device,gravity_x_world,gravity_y_world,gravity_z_world,quality_score";
/// Header of efm3d's OBB CSV files.
pub const OBB_HEADER: &str = "time_ns,tx_world_object,ty_world_object,tz_world_object,qw_world_object,qx_world_object,qy_world_object,qz_world_object,scale_x,scale_y,scale_z,name,instance,sem_id,prob";
/// Header of MPS `semidense_points.csv.gz`.
pub const POINTS_HEADER: &str = "uid,graph_uid,px_world,py_world,pz_world,inv_dist_std,dist_std";
/// Header of MPS `semidense_observations.csv.gz`.
pub const OBSERVATIONS_HEADER: &str = "uid,frame_tracking_timestamp_us,camera_serial,u,v";
/// Header of `obb_visibility.csv`.
pub const VISIBILITY_HEADER: &str =
    "frame,time_ns,instance,rgb_pixels,slam_left_pixels,slam_right_pixels,visible";
/// Offset from device time to the synthetic UTC time (ns).
pub const UTC_OFFSET_NS: i64 = 1_700_000_000_000_000_000;

fn create(what: &'static str, path: &Path) -> Result<BufWriter<File>, SimError> {
    File::create(path)
        .map(BufWriter::new)
        .map_err(|e| SimError::write(what, path, e))
}

fn write_all(what: &'static str, path: &Path, bytes: &[u8]) -> Result<(), SimError> {
    std::fs::write(path, bytes).map_err(|e| SimError::write(what, path, e))
}

/// Deterministic MPS-style graph uid of a scene.
pub fn graph_uid(seed: u64) -> String {
    let h = crate::noise::hash_words(&[seed, 0x6a9]);
    let g = crate::noise::mix64(h);
    format!(
        "{:08x}-{:04x}-{:04x}-{:04x}-{:012x}",
        h >> 32,
        (h >> 16) & 0xffff,
        h & 0xffff,
        g >> 48,
        g & 0xffff_ffff_ffff
    )
}

/// Formats the trajectory as MPS CSV text and returns the poses exactly as a reader parses them
/// back (the renderer uses these, so files and images agree to the last bit).
pub fn trajectory_csv(traj: &Trajectory, seed: u64) -> (String, Vec<Se3>) {
    let uid = graph_uid(seed);
    let mut text = String::with_capacity(traj.samples.len() * 256);
    text.push_str(TRAJECTORY_HEADER);
    text.push('\n');
    let mut poses = Vec::with_capacity(traj.samples.len());
    let n = traj.samples.len();
    for (i, s) in traj.samples.iter().enumerate() {
        let pose = s.t_world_device;
        let (mut q, t) = se3_to_wxyz_t(&pose);
        if q[0] < 0.0 {
            q = q.map(|v| -v);
        }
        let fmt = |v: f64| format!("{v:.9}");
        let (tx, ty, tz) = (fmt(t[0]), fmt(t[1]), fmt(t[2]));
        let (qw, qx, qy, qz) = (fmt(q[0]), fmt(q[1]), fmt(q[2]), fmt(q[3]));
        let parse = |s: &str| s.parse::<f64>().unwrap_or(f64::NAN);
        poses.push(
            se3_from_wxyz_t(
                parse(&qw),
                parse(&qx),
                parse(&qy),
                parse(&qz),
                [parse(&tx), parse(&ty), parse(&tz)],
            )
            .unwrap_or(pose),
        );
        // Velocities by differences of neighbouring frames, in the device frame.
        let (a, b) = if i + 1 < n {
            (i, i + 1)
        } else {
            (i.saturating_sub(1), i)
        };
        let (pa, pb) = (&traj.samples[a], &traj.samples[b]);
        let dt = ((pb.t_ns - pa.t_ns) as f64 * 1e-9).max(1e-9);
        let vw = (pb.t_world_device.translation.vector - pa.t_world_device.translation.vector) / dt;
        let vd = pose.rotation.inverse() * vw;
        let dq: UnitQuaternion<f64> =
            pa.t_world_device.rotation.inverse() * pb.t_world_device.rotation;
        let w = if a == b {
            Vector3::zeros()
        } else {
            dq.scaled_axis() / dt
        };
        let _ = writeln!(
            text,
            "{uid},{},{},{tx},{ty},{tz},{qx},{qy},{qz},{qw},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},0.000000,0.000000,-9.810000,1.0",
            s.t_ns / 1000,
            s.t_ns + UTC_OFFSET_NS,
            vd.x,
            vd.y,
            vd.z,
            w.x,
            w.y,
            w.z
        );
    }
    (text, poses)
}

/// Writes `trajectory.csv`.
pub fn write_text(what: &'static str, path: &Path, text: &str) -> Result<(), SimError> {
    write_all(what, path, text.as_bytes())
}

/// The SceneScript text (`ase_scene_language.txt`).
pub fn scene_language(scene: &Scene) -> String {
    let mut s = String::new();
    for w in &scene.walls {
        let _ = writeln!(
            s,
            "make_wall, id={}, a_x={:.6}, a_y={:.6}, a_z=0.000000, b_x={:.6}, b_y={:.6}, b_z=0.000000, height={:.6}, thickness={:.6}",
            w.id, w.a[0], w.a[1], w.b[0], w.b[1], w.height, w.thickness
        );
    }
    for d in &scene.doors {
        let _ = writeln!(
            s,
            "make_door, id={}, wall0_id={}, wall1_id={}, position_x={:.6}, position_y={:.6}, position_z={:.6}, width={:.6}, height={:.6}",
            d.id, d.wall, d.wall, d.center[0], d.center[1], d.center[2], d.width, d.height
        );
    }
    for w in &scene.windows {
        let _ = writeln!(
            s,
            "make_window, id={}, wall0_id={}, wall1_id={}, position_x={:.6}, position_y={:.6}, position_z={:.6}, width={:.6}, height={:.6}",
            w.id, w.wall, w.wall, w.center[0], w.center[1], w.center[2], w.width, w.height
        );
    }
    for o in &scene.objects {
        if o.class == crate::taxonomy::ObjectClass::Window {
            continue;
        }
        let c = o.obb.t_world_object.translation.vector;
        let _ = writeln!(
            s,
            "make_bbox, id={}, class={}, position_x={:.6}, position_y={:.6}, position_z={:.6}, angle_z={:.6}, scale_x={:.6}, scale_y={:.6}, scale_z={:.6}",
            o.instance,
            o.class.name(),
            c.x,
            c.y,
            c.z,
            o.yaw,
            o.obb.size.x,
            o.obb.size.y,
            o.obb.size.z
        );
    }
    s
}

/// `object_instances_to_classes.json`: instance id -> class name, ids in numeric order.
pub fn instances_json(scene: &Scene) -> String {
    let mut s = String::from("{\n");
    for (k, o) in scene.objects.iter().enumerate() {
        let comma = if k + 1 < scene.objects.len() { "," } else { "" };
        let _ = writeln!(s, "  \"{}\": \"{}\"{comma}", o.instance, o.class.name());
    }
    s.push_str("}\n");
    s
}

fn obb_row(s: &mut String, t_ns: i64, o: &crate::scene::SceneObject) {
    let (q, t) = se3_to_wxyz_t(&o.obb.t_world_object);
    let _ = writeln!(
        s,
        "{t_ns},{:.6},{:.6},{:.6},{:.9},{:.9},{:.9},{:.9},{:.6},{:.6},{:.6},{},{},{},1.0",
        t[0],
        t[1],
        t[2],
        q[0],
        q[1],
        q[2],
        q[3],
        o.obb.size.x,
        o.obb.size.y,
        o.obb.size.z,
        o.class.name(),
        o.instance,
        o.class.sem_id()
    );
}

/// `gt_scene_obbs.csv`: every instance once (static scene; time_ns = first frame).
pub fn gt_obbs_csv(scene: &Scene, t_ns: i64) -> String {
    let mut s = String::from(OBB_HEADER);
    s.push('\n');
    for o in &scene.objects {
        obb_row(&mut s, t_ns, o);
    }
    s
}

/// Per-frame pixel counts of each instance in the three streams: (instance, [rgb, left, right]).
pub type FrameVisibility = Vec<(u16, [u32; 3])>;

/// Minimum RGB mask pixels for a box to count as visible (ASE: 100 px at 704x704, scaled to 240).
pub const MIN_VISIBLE_RGB_PIXELS: u32 = 12;

/// `obb_visibility.csv` and `visible_obbs.csv` (efm3d OBB rows of the visible boxes per frame).
pub fn visibility_csvs(scene: &Scene, frames: &[(i64, FrameVisibility)]) -> (String, String) {
    let mut vis = String::from(VISIBILITY_HEADER);
    vis.push('\n');
    let mut obbs = String::from(OBB_HEADER);
    obbs.push('\n');
    for (i, (t_ns, rows)) in frames.iter().enumerate() {
        for &(inst, c) in rows {
            let visible = c[0] >= MIN_VISIBLE_RGB_PIXELS;
            let _ = writeln!(
                vis,
                "{i},{t_ns},{inst},{},{},{},{}",
                c[0],
                c[1],
                c[2],
                u8::from(visible)
            );
            if visible && let Some(o) = scene.object(inst) {
                obb_row(&mut obbs, *t_ns, o);
            }
        }
    }
    (vis, obbs)
}

/// `gt_mesh.ply`: binary little-endian PLY, 8 vertices and 12 triangles per box.
pub fn write_gt_mesh(scene: &Scene, path: &Path) -> Result<(), SimError> {
    let nv = scene.prims.len() * 8;
    let nf = scene.prims.len() * 12;
    let mut bytes = Vec::with_capacity(256 + nv * 12 + nf * 13);
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment egovox-sim ground-truth mesh: every wall piece, floor, ceiling and object part as a closed box\nelement vertex {nv}\nproperty float x\nproperty float y\nproperty float z\nelement face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
    );
    bytes.extend_from_slice(header.as_bytes());
    for p in &scene.prims {
        for c in p.corners() {
            for v in [c.x, c.y, c.z] {
                bytes.extend_from_slice(&(v as f32).to_le_bytes());
            }
        }
    }
    for k in 0..scene.prims.len() {
        let base = (k * 8) as i32;
        for tri in BOX_TRIANGLES {
            bytes.push(3);
            for v in tri {
                bytes.extend_from_slice(&(base + v as i32).to_le_bytes());
            }
        }
    }
    write_all("gt_mesh.ply", path, &bytes)
}

#[derive(Serialize)]
struct PoseJson {
    q_wxyz: [f64; 4],
    t: [f64; 3],
}

#[derive(Serialize)]
struct CameraJson<'a> {
    label: &'a str,
    serial: &'a str,
    model: &'static str,
    params: &'a [f64],
    width: u32,
    height: u32,
    valid_radius: f64,
    max_solid_angle: f64,
    #[serde(rename = "T_device_camera")]
    t_device_camera: PoseJson,
    image_folder: &'static str,
    image_pattern: &'static str,
    depth_folder: &'static str,
    instance_folder: &'static str,
}

#[derive(Serialize)]
struct CalibrationJson<'a> {
    device_frame: &'static str,
    cameras: Vec<CameraJson<'a>>,
}

/// Folders of a stream: (image folder, image file pattern, depth folder, instance folder).
pub fn stream_folders(stream: Stream) -> (&'static str, &'static str, &'static str, &'static str) {
    match stream {
        Stream::Rgb => ("rgb", "vignette%07d.jpg", "depth", "instances"),
        Stream::SlamLeft => (
            "slam_left",
            "frame%07d.png",
            "slam_left_depth",
            "slam_left_instances",
        ),
        Stream::SlamRight => (
            "slam_right",
            "frame%07d.png",
            "slam_right_depth",
            "slam_right_instances",
        ),
    }
}

/// `calibration.json` of the three cameras.
pub fn calibration_json(cals: &[CameraCalibration; 3]) -> Result<String, serde_json::Error> {
    let cameras = Stream::ALL
        .iter()
        .zip(cals)
        .map(|(&s, c)| {
            let (q, t) = se3_to_wxyz_t(&c.t_device_camera);
            let (img, pat, dep, ins) = stream_folders(s);
            CameraJson {
                label: &c.label,
                serial: &c.serial,
                model: c.kind.name(),
                params: &c.params,
                width: c.width,
                height: c.height,
                valid_radius: c.valid_radius,
                max_solid_angle: c.max_solid_angle,
                t_device_camera: PoseJson { q_wxyz: q, t },
                image_folder: img,
                image_pattern: pat,
                depth_folder: dep,
                instance_folder: ins,
            }
        })
        .collect();
    let mut s = serde_json::to_string_pretty(&CalibrationJson {
        device_frame: "camera-slam-left",
        cameras,
    })?;
    s.push('\n');
    Ok(s)
}

/// Writes a 16-bit grey PNG (depth in mm or instance ids).
pub fn write_png_u16(
    what: &'static str,
    path: &Path,
    w: usize,
    h: usize,
    data: &[u16],
) -> Result<(), SimError> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_ne_bytes()).collect();
    encode_png(what, path, w, h, &bytes, ExtendedColorType::L16)
}

/// Writes an 8-bit grey PNG.
pub fn write_png_u8(
    what: &'static str,
    path: &Path,
    w: usize,
    h: usize,
    data: &[u8],
) -> Result<(), SimError> {
    encode_png(what, path, w, h, data, ExtendedColorType::L8)
}

fn encode_png(
    what: &'static str,
    path: &Path,
    w: usize,
    h: usize,
    bytes: &[u8],
    color: ExtendedColorType,
) -> Result<(), SimError> {
    let mut buf = Vec::with_capacity(bytes.len() / 2);
    PngEncoder::new_with_quality(&mut buf, CompressionType::Fast, FilterType::Sub)
        .write_image(bytes, w as u32, h as u32, color)
        .map_err(|e| SimError::Encode {
            what,
            message: e.to_string(),
            path: path.to_owned(),
        })?;
    write_all(what, path, &buf)
}

/// Writes an RGB JPEG (quality 92).
pub fn write_jpeg_rgb(path: &Path, w: usize, h: usize, rgb: &[u8]) -> Result<(), SimError> {
    let mut buf = Vec::with_capacity(rgb.len() / 4);
    JpegEncoder::new_with_quality(&mut buf, 92)
        .write_image(rgb, w as u32, h as u32, ExtendedColorType::Rgb8)
        .map_err(|e| SimError::Encode {
            what: "RGB JPEG",
            message: e.to_string(),
            path: path.to_owned(),
        })?;
    write_all("RGB JPEG", path, &buf)
}

fn gz_writer(what: &'static str, path: &Path) -> Result<GzEncoder<BufWriter<File>>, SimError> {
    // No file name and mtime 0 in the gzip header: identical bytes on every run.
    Ok(flate2::GzBuilder::new()
        .mtime(0)
        .write(create(what, path)?, Compression::new(6)))
}

/// `semidense_points.csv.gz` (uid order).
pub fn write_points(path: &Path, seed: u64, points: &[SemiDensePoint]) -> Result<(), SimError> {
    let what = "semidense_points.csv.gz";
    let uid = graph_uid(seed);
    let mut w = gz_writer(what, path)?;
    let mut s = String::from(POINTS_HEADER);
    s.push('\n');
    for p in points {
        let _ = writeln!(
            s,
            "{},{uid},{:.6},{:.6},{:.6},{:.6},{:.6}",
            p.uid, p.position[0], p.position[1], p.position[2], p.inv_dist_std, p.dist_std
        );
    }
    w.write_all(s.as_bytes())
        .and_then(|_| w.finish())
        .and_then(|mut f| f.flush())
        .map_err(|e| SimError::write(what, path, e))
}

/// `semidense_observations.csv.gz`, ordered by frame, camera, uid.
pub fn write_observations(
    path: &Path,
    points: &[SemiDensePoint],
    frame_ns: impl Fn(u32) -> i64,
) -> Result<(), SimError> {
    let what = "semidense_observations.csv.gz";
    let mut rows: Vec<(u32, usize, u64, f32, f32)> = points
        .iter()
        .flat_map(|p| {
            p.observations
                .iter()
                .map(move |o| (o.frame, o.stream.index(), p.uid, o.u, o.v))
        })
        .collect();
    rows.sort_by_key(|a| (a.0, a.1, a.2));
    let mut s = String::from(OBSERVATIONS_HEADER);
    s.push('\n');
    for (frame, cam, uid, u, v) in rows {
        let _ = writeln!(
            s,
            "{uid},{},{},{u:.3},{v:.3}",
            frame_ns(frame) / 1000,
            crate::cameras::serial(Stream::ALL[cam])
        );
    }
    let mut w = gz_writer(what, path)?;
    w.write_all(s.as_bytes())
        .and_then(|_| w.finish())
        .and_then(|mut f| f.flush())
        .map_err(|e| SimError::write(what, path, e))
}
