//! Deterministic synthetic recordings for end-to-end tests and the shipped sample.
//!
//! A person walks a 2 m circle in a z-up room at head height (1.6 m) wearing an Aria with the
//! real ADT calibrations. Every camera frame's image is a moving gradient whose first 8 bytes tag
//! the stream and frame index ([`read_image_tag`]), so a test can check content after a trip
//! through the pipeline. The same spec always produces the same bytes: no clock, no randomness.

mod aria_calibration;

use std::collections::BTreeMap;
use std::path::Path;

use egovox_proto::topics;
use egovox_proto::v1;
use serde::{Deserialize, Serialize};

pub use aria_calibration::{ADT_RGB_240, ADT_SLAM_LEFT_640, ADT_SLAM_RIGHT_640, AriaCalibration};

use crate::error::RecordingError;
use crate::writer::{RecordingWriter, WriteSummary, WriterOptions};

/// Pixel layout of a synthetic stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PixelFormat {
    /// 8-bit grey.
    Mono8,
    /// 8-bit RGB.
    Rgb8,
}

impl PixelFormat {
    /// Bytes per pixel.
    pub fn channels(self) -> u32 {
        match self {
            PixelFormat::Mono8 => 1,
            PixelFormat::Rgb8 => 3,
        }
    }

    fn proto(self) -> v1::ImageEncoding {
        match self {
            PixelFormat::Mono8 => v1::ImageEncoding::Mono8,
            PixelFormat::Rgb8 => v1::ImageEncoding::Rgb8,
        }
    }
}

/// Which Aria camera a synthetic stream imitates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AriaCamera {
    /// The RGB camera.
    Rgb,
    /// The left SLAM camera.
    SlamLeft,
    /// The right SLAM camera.
    SlamRight,
}

impl AriaCamera {
    /// Its calibration at native resolution.
    pub fn calibration(self) -> &'static AriaCalibration {
        match self {
            AriaCamera::Rgb => &ADT_RGB_240,
            AriaCamera::SlamLeft => &ADT_SLAM_LEFT_640,
            AriaCamera::SlamRight => &ADT_SLAM_RIGHT_640,
        }
    }
}

/// One synthetic camera stream.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamSpec {
    /// Stream name on the bus (`rgb`, `slam-left`, ...); the topic is `sensor/{name}/frame`.
    pub name: String,
    /// Image width; the calibration is rescaled by `width / native width`.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Pixel format.
    pub format: PixelFormat,
    /// Camera whose calibration and extrinsics the stream carries.
    pub camera: AriaCamera,
}

impl StreamSpec {
    /// The default Aria streams: rgb 240x240 RGB8, slam-left and slam-right 320x240 MONO8.
    pub fn aria_defaults() -> Vec<StreamSpec> {
        vec![
            StreamSpec {
                name: "rgb".into(),
                width: 240,
                height: 240,
                format: PixelFormat::Rgb8,
                camera: AriaCamera::Rgb,
            },
            StreamSpec {
                name: "slam-left".into(),
                width: 320,
                height: 240,
                format: PixelFormat::Mono8,
                camera: AriaCamera::SlamLeft,
            },
            StreamSpec {
                name: "slam-right".into(),
                width: 320,
                height: 240,
                format: PixelFormat::Mono8,
                camera: AriaCamera::SlamRight,
            },
        ]
    }
}

/// What [`write_test_recording`] writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TestRecordingSpec {
    /// Length in seconds; the frame count is `round(seconds * rate_hz)`.
    pub seconds: f64,
    /// Frame rate shared by all streams (default 10 Hz).
    pub rate_hz: f64,
    /// Recording id, in every header and the metadata record.
    pub recording_id: String,
    /// Camera streams, in publication order (default: the Aria rgb and SLAM streams).
    pub streams: Vec<StreamSpec>,
    /// Whether `sensor/points` carries semi-dense points after each frame time.
    pub with_points: bool,
    /// Semi-dense points per observation.
    pub points_per_frame: usize,
    /// Whether `gt/obbs` carries ground-truth boxes once at the start.
    pub with_gt_boxes: bool,
    /// Log time of the first frame, nanoseconds.
    pub start_ns: u64,
    /// Writer layout (the recording id above replaces the one here).
    pub writer: WriterOptions,
}

impl Default for TestRecordingSpec {
    fn default() -> Self {
        Self {
            seconds: 3.0,
            rate_hz: 10.0,
            recording_id: "testgen".into(),
            streams: StreamSpec::aria_defaults(),
            with_points: true,
            points_per_frame: 300,
            with_gt_boxes: true,
            start_ns: 1_000_000_000,
            writer: WriterOptions::default(),
        }
    }
}

/// Log-time offset between consecutive streams of one frame, so the order is total.
pub const STREAM_OFFSET_NS: u64 = 1_000_000;
/// World points the semi-dense observations are drawn from.
const WORLD_POINTS: u64 = 4096;

impl TestRecordingSpec {
    /// Frames per stream.
    pub fn frame_count(&self) -> u64 {
        (self.seconds * self.rate_hz).round().max(0.0) as u64
    }

    /// Nanoseconds between frames.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// Log time of frame `frame` of the stream at `stream_index`: the frame time plus
    /// `stream_index` milliseconds.
    pub fn frame_time_ns(&self, stream_index: usize, frame: u64) -> u64 {
        self.start_ns + frame * self.period_ns() + stream_index as u64 * STREAM_OFFSET_NS
    }

    /// Log time of the points observed at frame `frame` (after every stream's frame).
    pub fn points_time_ns(&self, frame: u64) -> u64 {
        self.frame_time_ns(self.streams.len(), frame)
    }

    /// Messages per topic that [`write_test_recording`] writes.
    pub fn expected_counts(&self) -> BTreeMap<String, u64> {
        let n = self.frame_count();
        let mut m: BTreeMap<String, u64> = self
            .streams
            .iter()
            .map(|s| (topics::camera_frame_topic(&s.name), n))
            .collect();
        if self.with_points {
            m.insert(topics::POINTS.to_string(), n);
        }
        if self.with_gt_boxes {
            m.insert(topics::GT_OBBS.to_string(), 1);
        }
        m
    }

    fn validate(&self) -> Result<(), RecordingError> {
        let bad = |reason: String| Err(RecordingError::InvalidSpec { reason });
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return bad(format!("rate_hz {} is not in (0, 1000]", self.rate_hz));
        }
        if !(self.seconds.is_finite() && self.seconds >= 0.0) {
            return bad(format!(
                "seconds {} is negative or not finite",
                self.seconds
            ));
        }
        if self.points_per_frame as u64 > WORLD_POINTS {
            return bad(format!(
                "points_per_frame {} exceeds {WORLD_POINTS}",
                self.points_per_frame
            ));
        }
        for s in &self.streams {
            if s.width == 0 || s.height == 0 || s.name.is_empty() || s.name.contains('/') {
                return bad(format!(
                    "stream `{}` needs a name without `/` and a non-zero size",
                    s.name
                ));
            }
        }
        Ok(())
    }
}

/// Writes the recording `spec` describes to `path`, messages in log-time order.
///
/// Topics: `gt/obbs` (once, at `start_ns`, before frame 0), `sensor/{stream}/frame` per stream
/// and frame, `sensor/points` after each frame's images.
pub fn write_test_recording(
    path: impl AsRef<Path>,
    spec: &TestRecordingSpec,
) -> Result<WriteSummary, RecordingError> {
    spec.validate()?;
    let mut options = spec.writer.clone();
    options.recording_id = Some(spec.recording_id.clone());
    options
        .metadata
        .insert("generator".into(), "egovox-recording testgen".into());
    options
        .metadata
        .insert("seconds".into(), format!("{}", spec.seconds));
    options
        .metadata
        .insert("rate_hz".into(), format!("{}", spec.rate_hz));
    let mut w = RecordingWriter::create(path, options)?;
    let header = |stamp_ns: u64, seq: u64| {
        Some(v1::Header {
            stamp_ns: stamp_ns as i64,
            seq,
            recording_id: spec.recording_id.clone(),
        })
    };

    if spec.with_gt_boxes {
        let boxes = v1::Boxes {
            header: header(spec.start_ns, 0),
            boxes: gt_boxes(),
            window_start_ns: 0,
            window_end_ns: 0,
            frame_id: "world".into(),
            grid: None,
        };
        w.write_message(topics::GT_OBBS, spec.start_ns, spec.start_ns, &boxes)?;
    }

    let calibrations: Vec<v1::CameraCalibration> =
        spec.streams.iter().map(stream_calibration).collect();
    let mut frame_msg = v1::CameraFrame::default();
    for k in 0..spec.frame_count() {
        let t_s = (k * spec.period_ns()) as f64 * 1e-9;
        let pose = t_world_device(t_s);
        for (i, s) in spec.streams.iter().enumerate() {
            let t = spec.frame_time_ns(i, k);
            let data =
                std::mem::take(&mut frame_msg.image.get_or_insert_with(Default::default).data);
            frame_msg.header = header(t, k);
            frame_msg.stream = s.name.clone();
            frame_msg.image = Some(v1::Image {
                encoding: s.format.proto() as i32,
                width: s.width,
                height: s.height,
                data: fill_image_pattern(
                    data,
                    i as u8,
                    k as u32,
                    s.width,
                    s.height,
                    s.format.channels(),
                ),
            });
            frame_msg.calibration = Some(calibrations[i].clone());
            frame_msg.t_world_device = Some(pose.to_proto());
            frame_msg.gravity_world = Some(v1::Vec3 {
                x: 0.0,
                y: 0.0,
                z: -9.81,
            });
            frame_msg.exposure_ns = match s.camera {
                AriaCamera::Rgb => 8_000_000,
                _ => 2_000_000,
            };
            w.write_message(&topics::camera_frame_topic(&s.name), t, t, &frame_msg)?;
        }
        if spec.with_points {
            let t = spec.points_time_ns(k);
            let points = point_observations(spec, k, &pose, header(t, k));
            w.write_message(topics::POINTS, t, t, &points)?;
        }
    }
    w.finish()
}

/// Tag stored in the first 8 bytes of every synthetic image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageTag {
    /// Index of the stream in the spec.
    pub stream_index: u8,
    /// Frame index.
    pub frame: u32,
}

const TAG_MAGIC: [u8; 2] = *b"EV";

/// The synthetic image of (stream, frame): a diagonal gradient moving 4 pixels per frame,
/// offset per stream and channel, with [`ImageTag`] bytes `E V stream 0 frame(u32 LE)` first.
pub fn image_pattern(
    stream_index: u8,
    frame: u32,
    width: u32,
    height: u32,
    channels: u32,
) -> Vec<u8> {
    fill_image_pattern(Vec::new(), stream_index, frame, width, height, channels)
}

fn fill_image_pattern(
    mut buf: Vec<u8>,
    stream_index: u8,
    frame: u32,
    width: u32,
    height: u32,
    channels: u32,
) -> Vec<u8> {
    buf.clear();
    let len = width as usize * height as usize * channels as usize;
    buf.reserve(len);
    let shift = frame.wrapping_mul(4).wrapping_add(stream_index as u32 * 40);
    for y in 0..height {
        for x in 0..width {
            let base = x.wrapping_add(y).wrapping_add(shift);
            for c in 0..channels {
                buf.push(base.wrapping_add(c * 85) as u8);
            }
        }
    }
    let tag = [TAG_MAGIC[0], TAG_MAGIC[1], stream_index, 0];
    let f = frame.to_le_bytes();
    for (i, b) in tag.iter().chain(f.iter()).enumerate().take(len) {
        buf[i] = *b;
    }
    buf
}

/// Reads the tag of a synthetic image; `None` when the bytes do not start with one.
pub fn read_image_tag(data: &[u8]) -> Option<ImageTag> {
    if data.len() < 8 || data[..2] != TAG_MAGIC || data[3] != 0 {
        return None;
    }
    Some(ImageTag {
        stream_index: data[2],
        frame: u32::from_le_bytes([data[4], data[5], data[6], data[7]]),
    })
}

/// A rigid pose: unit quaternion (w, x, y, z) and translation, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation (w, x, y, z).
    pub q: [f64; 4],
    /// Translation.
    pub t: [f64; 3],
}

impl Pose {
    /// The protobuf pose.
    pub fn to_proto(&self) -> v1::Pose {
        let [qw, qx, qy, qz] = self.q;
        let [tx, ty, tz] = self.t;
        v1::Pose {
            qw,
            qx,
            qy,
            qz,
            tx,
            ty,
            tz,
        }
    }

    /// Applies the pose to a point.
    pub fn transform(&self, p: [f64; 3]) -> [f64; 3] {
        let r = rotation_matrix(self.q);
        let mut out = self.t;
        for (i, o) in out.iter_mut().enumerate() {
            *o += r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2];
        }
        out
    }
}

/// Head height of the walking trajectory, metres.
pub const HEAD_HEIGHT_M: f64 = 1.6;
const WALK_RADIUS_M: f64 = 2.0;
const WALK_SPEED_M_S: f64 = 0.6;

/// `T_world_device` at `t_s` seconds: walking counter-clockwise on a 2 m circle at 0.6 m/s with
/// a 1.8 Hz head bob of 1.5 cm and a gentle yaw sway, cameras looking along the path (device
/// z forward, y down, world z up).
pub fn t_world_device(t_s: f64) -> Pose {
    let theta = WALK_SPEED_M_S / WALK_RADIUS_M * t_s;
    let bob = 0.015 * (2.0 * std::f64::consts::PI * 1.8 * t_s).sin();
    let t = [
        WALK_RADIUS_M * theta.cos(),
        WALK_RADIUS_M * theta.sin(),
        HEAD_HEIGHT_M + bob,
    ];
    let yaw =
        theta + std::f64::consts::FRAC_PI_2 + 0.15 * (2.0 * std::f64::consts::PI * 0.2 * t_s).sin();
    let (s, c) = yaw.sin_cos();
    // Columns: device x, y, z axes in world coordinates.
    let x = [s, -c, 0.0];
    let y = [0.0, 0.0, -1.0];
    let z = [c, s, 0.0];
    let r = [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]];
    Pose {
        q: quaternion_from_matrix(r),
        t,
    }
}

/// Rotation matrix of a unit quaternion (w, x, y, z).
fn rotation_matrix(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Unit quaternion (w, x, y, z, w >= 0) of a rotation matrix (Shepperd's method).
fn quaternion_from_matrix(r: [[f64; 3]; 3]) -> [f64; 4] {
    let trace = r[0][0] + r[1][1] + r[2][2];
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
        ]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [
            (r[2][1] - r[1][2]) / s,
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
        ]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [
            (r[0][2] - r[2][0]) / s,
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
        ]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [
            (r[1][0] - r[0][1]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
        ]
    };
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt() * sign;
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

fn stream_calibration(s: &StreamSpec) -> v1::CameraCalibration {
    let cal = s.camera.calibration();
    let scale = s.width as f64 / cal.width as f64;
    let (params, valid_radius) = cal.scaled(scale);
    let [qw, qx, qy, qz] = cal.q_device_camera;
    let [tx, ty, tz] = cal.t_device_camera;
    v1::CameraCalibration {
        label: cal.label.into(),
        model: v1::CameraModel::Fisheye624 as i32,
        params: params.to_vec(),
        width: s.width,
        height: s.height,
        valid_radius,
        max_solid_angle: cal.max_solid_angle,
        t_device_camera: Some(v1::Pose {
            qw,
            qx,
            qy,
            qz,
            tx,
            ty,
            tz,
        }),
        serial: String::new(),
    }
}

/// SplitMix64: a fixed hash so point positions depend only on their uid.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(h: u64, shift: u32) -> f64 {
    ((h >> shift) & 0xFFFF) as f64 / 65535.0
}

/// World position of point `uid`: on the walls and floor of an 8 x 8 x 3 m room around the path.
fn world_point(uid: u64) -> [f64; 3] {
    let h = mix(uid);
    let (a, b) = (unit(h, 8) * 8.0 - 4.0, unit(h, 24) * 3.0);
    match h % 5 {
        0 => [4.0, a, b],
        1 => [-4.0, a, b],
        2 => [a, 4.0, b],
        3 => [a, -4.0, b],
        _ => [a, unit(h, 40) * 8.0 - 4.0, 0.0],
    }
}

fn point_observations(
    spec: &TestRecordingSpec,
    frame: u64,
    pose: &Pose,
    header: Option<v1::Header>,
) -> v1::PointObservations {
    let n = spec.points_per_frame;
    let center = pose.transform(ADT_RGB_240.t_device_camera);
    let mut obs = v1::PointObservations {
        header,
        uid: Vec::with_capacity(n),
        xyz_world: Vec::with_capacity(3 * n),
        inv_dist_std: Vec::with_capacity(n),
        dist_std: Vec::with_capacity(n),
        camera_center_world: Some(v1::Vec3 {
            x: center[0],
            y: center[1],
            z: center[2],
        }),
        stream: "rgb".into(),
        uv: Vec::new(),
    };
    let first = frame * (n as u64 / 2 + 1);
    for j in 0..n as u64 {
        let uid = (first + j) % WORLD_POINTS;
        let p = world_point(uid);
        let d =
            ((p[0] - center[0]).powi(2) + (p[1] - center[1]).powi(2) + (p[2] - center[2]).powi(2))
                .sqrt();
        let dist_std = 0.005 + 0.01 * d * d;
        obs.uid.push(uid);
        obs.xyz_world.extend(p.iter().map(|&v| v as f32));
        obs.dist_std.push(dist_std as f32);
        obs.inv_dist_std.push((dist_std / (d * d).max(1e-6)) as f32);
    }
    obs
}

fn gt_boxes() -> Vec<v1::OrientedBox> {
    let yaw = |deg: f64| {
        let h = deg.to_radians() / 2.0;
        (h.cos(), h.sin())
    };
    let make = |name: &str, class_id: i32, instance: i64, c: [f64; 3], size: [f64; 3], deg: f64| {
        let (qw, qz) = yaw(deg);
        v1::OrientedBox {
            t_world_object: Some(v1::Pose {
                qw,
                qx: 0.0,
                qy: 0.0,
                qz,
                tx: c[0],
                ty: c[1],
                tz: c[2],
            }),
            size: Some(v1::Vec3 {
                x: size[0],
                y: size[1],
                z: size[2],
            }),
            class_id,
            class_name: name.into(),
            instance_id: instance,
            probability: 1.0,
            class_probs: Vec::new(),
        }
    };
    vec![
        make("table", 1, 1, [0.0, 0.0, 0.375], [1.2, 0.8, 0.75], 0.0),
        make("chair", 2, 2, [0.9, 0.6, 0.45], [0.5, 0.5, 0.9], 30.0),
        make("sofa", 3, 3, [3.2, 0.0, 0.4], [2.0, 0.9, 0.8], 90.0),
        make("lamp", 4, 4, [-3.0, 3.0, 0.8], [0.4, 0.4, 1.6], 0.0),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_tag_roundtrip_and_motion() {
        let a = image_pattern(2, 17, 320, 240, 1);
        assert_eq!(a.len(), 320 * 240);
        assert_eq!(
            read_image_tag(&a),
            Some(ImageTag {
                stream_index: 2,
                frame: 17
            })
        );
        let b = image_pattern(2, 18, 320, 240, 1);
        assert_ne!(a[1000], b[1000], "the gradient moves between frames");
        assert_eq!(b[1000], a[1000].wrapping_add(4));
        assert_eq!(read_image_tag(b"garbage!"), None);
    }

    #[test]
    fn trajectory_is_at_head_height_and_orthonormal() {
        for i in 0..50 {
            let p = t_world_device(i as f64 * 0.37);
            assert!((p.t[2] - HEAD_HEIGHT_M).abs() <= 0.015 + 1e-12);
            let r = (p.t[0].powi(2) + p.t[1].powi(2)).sqrt();
            assert!((r - 2.0).abs() < 1e-9);
            let n: f64 = p.q.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-12);
            // Device y (image down) maps to world -z.
            let down = rotation_matrix(p.q);
            assert!((down[2][1] + 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn quaternion_conversion_roundtrips() {
        for q in [
            ADT_RGB_240.q_device_camera,
            ADT_SLAM_RIGHT_640.q_device_camera,
            [0.0, 0.0, 1.0, 0.0],
        ] {
            let back = quaternion_from_matrix(rotation_matrix(q));
            for i in 0..4 {
                assert!((back[i] - q[i]).abs() < 1e-12, "{q:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn invalid_specs_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let spec = TestRecordingSpec {
            rate_hz: 0.0,
            ..Default::default()
        };
        let e = write_test_recording(dir.path().join("x.mcap"), &spec).unwrap_err();
        assert!(e.to_string().contains("rate_hz"), "{e}");
    }
}
