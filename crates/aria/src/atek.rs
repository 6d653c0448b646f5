//! ATEK's EFM samples: what ATEK's `efm` sample builder writes into WebDataset shards and what
//! efm3d's `EfmModelAdaptor` loads (`testdata/atek/README.md` lists every member as ATEK 1.0.0
//! writes it).
//!
//! Per sample (20 frames at 10 Hz by default), with `<cam>` one of `camera-rgb`,
//! `camera-slam-left`, `camera-slam-right`:
//!
//! | member | content |
//! |---|---|
//! | `mfcd#<cam>+images_{i}.jpeg` | frame i, JPEG, stored as Aria stores it (rotated) |
//! | `mfcd#<cam>+capture_timestamps_ns.pth` | int64 (T), device time |
//! | `mfcd#<cam>+projection_params.pth` | float64 (15), Fisheye624 `fx fy cx cy k0..k5 p0 p1 s0..s3` (one focal) or (16) |
//! | `mfcd#<cam>+t_device_camera.pth` | 3x4 `[R | t]` |
//! | `mfcd#<cam>+camera_valid_radius.pth`, `+exposure_durations_s`, `+gains`, `+frame_ids` | (1), (T), (T), (T) |
//! | `mfcd#<cam>+camera_label.txt`, `+camera_model_name.txt` | `camera-rgb`, `CameraModelType.FISHEYE624` |
//! | `mtd#ts_world_device.pth`, `mtd#capture_timestamps_ns.pth`, `mtd#gravity_in_world.pth` | (T, 3, 4), (T), (3) |
//! | `msdpd#points_world+stacked.pth` + `msdpd#points_world_lengths.pth` | (N, 3) of all frames, (T) points per frame |
//! | `msdpd#points_dist_std+stacked.pth`, `msdpd#points_inv_dist_std+stacked.pth` | (N) |
//! | `msdpd#capture_timestamps_ns.pth` | (T) |
//! | `gt_data.json` + `gt_data#efm_gt+<t_ns>+<cam>+{instance_ids,category_ids,object_dimensions,ts_world_object}.pth` | per frame time and camera, the visible boxes: (K), (K), (K, 3) full sizes, (K, 3, 4); the names are in the JSON |
//!
//! Parsing checks every length against the frame count and names the member of any problem.

use std::collections::BTreeMap;

use crate::torch::{self, Tensor};
use crate::wds::WdsSample;

/// The camera model name ATEK writes for Fisheye624 cameras.
pub const FISHEYE624_MODEL_NAME: &str = "CameraModelType.FISHEYE624";

/// One camera's frames and calibration in a sample.
#[derive(Debug, Clone, PartialEq)]
pub struct AtekCamera {
    /// `camera-rgb`, `camera-slam-left`, ...
    pub label: String,
    /// Fisheye624 parameters: 15 (`f cx cy` + 12 distortion) or 16 (`fx fy cx cy` + 12).
    pub projection_params: Vec<f64>,
    /// `[R | t]` of the camera in the device frame, row-major 3x4.
    pub t_device_camera: [f64; 12],
    /// Radius (px) of the valid image circle.
    pub valid_radius: f64,
    /// Capture time of each frame, device clock, ns.
    pub timestamps_ns: Vec<i64>,
    /// Frame index of each frame in the source recording.
    pub frame_ids: Vec<i64>,
    /// Exposure of each frame, seconds.
    pub exposure_s: Vec<f64>,
    /// Analogue gain of each frame.
    pub gains: Vec<f64>,
    /// The JPEG bytes of each frame, as stored.
    pub jpeg: Vec<Vec<u8>>,
}

/// The device trajectory at the sample's frame times.
#[derive(Debug, Clone, PartialEq)]
pub struct AtekTrajectory {
    pub timestamps_ns: Vec<i64>,
    /// `[R | t]` of the device in the world, row-major 3x4, per time.
    pub ts_world_device: Vec<[f64; 12]>,
    pub gravity_in_world: [f64; 3],
}

/// The semi-dense points of one frame time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AtekPoints {
    pub xyz_world: Vec<[f32; 3]>,
    pub dist_std: Vec<f32>,
    pub inv_dist_std: Vec<f32>,
}

/// Semi-dense points per frame time.
#[derive(Debug, Clone, PartialEq)]
pub struct AtekSemidense {
    pub timestamps_ns: Vec<i64>,
    pub frames: Vec<AtekPoints>,
    /// Bounds of all points of the sample (`points_volumn_min` / `_max`).
    pub volume_min: [f64; 3],
    pub volume_max: [f64; 3],
    /// Points left out because a coordinate was not finite.
    pub non_finite: usize,
}

/// One ground-truth box seen by one camera at one time.
#[derive(Debug, Clone, PartialEq)]
pub struct AtekObject {
    pub instance_id: i64,
    pub category_id: i64,
    /// ATEK's category name (efm3d maps it with `atek_to_efm.csv`).
    pub category_name: String,
    /// Full box sizes along the object axes, metres.
    pub dimensions: [f64; 3],
    /// `[R | t]` of the object in the world, row-major 3x4.
    pub t_world_object: [f64; 12],
}

/// The boxes visible at one frame time, per camera label.
#[derive(Debug, Clone, PartialEq)]
pub struct AtekGtFrame {
    pub t_ns: i64,
    pub cameras: BTreeMap<String, Vec<AtekObject>>,
}

/// One parsed sample.
#[derive(Debug, Clone, PartialEq)]
pub struct AtekSample {
    pub key: String,
    pub sequence_name: Option<String>,
    pub cameras: Vec<AtekCamera>,
    pub trajectory: Option<AtekTrajectory>,
    pub semidense: Option<AtekSemidense>,
    /// Ground truth per frame time (empty when the sample has none).
    pub gt: Vec<AtekGtFrame>,
    /// Names of members this parser does not read (RGB depth, 2D boxes, ...).
    pub unread: Vec<String>,
}

/// A problem with one member (or the sample as a whole when `member` is empty).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("sample `{sample}`{}: {detail}", member_suffix(.member))]
pub struct SampleError {
    pub sample: String,
    pub member: String,
    pub detail: String,
}

fn member_suffix(m: &str) -> String {
    if m.is_empty() {
        String::new()
    } else {
        format!(", member `{m}`")
    }
}

/// Reads the members of a sample, recording which were used.
struct Members<'a> {
    sample: &'a WdsSample,
    used: Vec<&'a str>,
}

impl<'a> Members<'a> {
    fn err(&self, member: &str, detail: impl Into<String>) -> SampleError {
        SampleError {
            sample: self.sample.key.clone(),
            member: member.to_string(),
            detail: detail.into(),
        }
    }

    fn get(&mut self, member: &str) -> Result<&'a [u8], SampleError> {
        match self.sample.fields.get_key_value(member) {
            Some((k, v)) => {
                self.used.push(k.as_str());
                Ok(v.as_slice())
            }
            None => Err(self.err(member, "missing")),
        }
    }

    fn has(&self, member: &str) -> bool {
        self.sample.fields.contains_key(member)
    }

    fn text(&mut self, member: &str) -> Result<String, SampleError> {
        let b = self.get(member)?;
        String::from_utf8(b.to_vec())
            .map(|s| s.trim().to_string())
            .map_err(|_| self.err(member, "not UTF-8 text"))
    }

    fn tensor(&mut self, member: &str) -> Result<Tensor, SampleError> {
        let b = self.get(member)?;
        torch::load_tensor(b).map_err(|e| self.err(member, e.to_string()))
    }

    /// A tensor of the given shape (`None` = any extent), as f64.
    fn f64s(&mut self, member: &str, shape: &[Option<usize>]) -> Result<Vec<f64>, SampleError> {
        let t = self.tensor(member)?;
        t.expect_shape(shape)
            .map_err(|e| self.err(member, e.to_string()))?;
        let v = t.to_f64();
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(self.err(member, format!("element {i} is {}", v[i])));
        }
        Ok(v)
    }

    fn i64s(&mut self, member: &str, shape: &[Option<usize>]) -> Result<Vec<i64>, SampleError> {
        let t = self.tensor(member)?;
        t.expect_shape(shape)
            .map_err(|e| self.err(member, e.to_string()))?;
        t.to_i64().map_err(|e| self.err(member, e.to_string()))
    }
}

fn mat34(v: &[f64]) -> [f64; 12] {
    let mut m = [0.0; 12];
    m.copy_from_slice(&v[..12]);
    m
}

fn vec3(v: &[f64]) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

/// The camera labels of a sample: every `mfcd#<label>+capture_timestamps_ns.pth`.
fn camera_labels(sample: &WdsSample) -> Vec<String> {
    sample
        .fields
        .keys()
        .filter_map(|k| {
            k.strip_prefix("mfcd#")?
                .strip_suffix("+capture_timestamps_ns.pth")
        })
        .map(str::to_string)
        .collect()
}

impl AtekSample {
    /// Parses one WebDataset sample. Every problem names the sample and the member.
    pub fn parse(sample: &WdsSample) -> Result<AtekSample, SampleError> {
        let mut m = Members {
            sample,
            used: Vec::new(),
        };
        let sequence_name = if m.has("sequence_name.txt") {
            Some(m.text("sequence_name.txt")?)
        } else {
            None
        };
        let labels = camera_labels(sample);
        if labels.is_empty() {
            return Err(m.err(
                "",
                "no camera (no `mfcd#<camera>+capture_timestamps_ns.pth` member)",
            ));
        }
        let mut cameras = Vec::with_capacity(labels.len());
        for label in &labels {
            cameras.push(parse_camera(&mut m, label)?);
        }
        let trajectory = if m.has("mtd#ts_world_device.pth") {
            Some(parse_trajectory(&mut m)?)
        } else {
            None
        };
        let semidense = if m.has("msdpd#points_world+stacked.pth") {
            Some(parse_semidense(&mut m)?)
        } else {
            None
        };
        let gt = if m.has("gt_data.json") {
            parse_gt(&mut m)?
        } else {
            Vec::new()
        };
        let used: std::collections::HashSet<&str> = m.used.iter().copied().collect();
        let unread = sample
            .fields
            .keys()
            .filter(|k| !used.contains(k.as_str()))
            .cloned()
            .collect();
        Ok(AtekSample {
            key: sample.key.clone(),
            sequence_name,
            cameras,
            trajectory,
            semidense,
            gt,
            unread,
        })
    }
}

fn parse_camera(m: &mut Members, label: &str) -> Result<AtekCamera, SampleError> {
    let f = |field: &str| format!("mfcd#{label}+{field}");
    let model_member = f("camera_model_name.txt");
    let model = m.text(&model_member)?;
    if model != FISHEYE624_MODEL_NAME {
        return Err(m.err(
            &model_member,
            format!("camera model `{model}`; egovox reads {FISHEYE624_MODEL_NAME} cameras (ATEK's default, `undistort_to_linear_cam: false`)"),
        ));
    }
    let label_member = f("camera_label.txt");
    if m.has(&label_member) {
        let written = m.text(&label_member)?;
        if written != label {
            return Err(m.err(
                &label_member,
                format!("says `{written}` for the members of `{label}`"),
            ));
        }
    }
    // Other text members of the camera (origin label) are descriptive.
    let origin = f("origin_camera_label.txt");
    if m.has(&origin) {
        m.text(&origin)?;
    }
    let timestamps_ns = m.i64s(&f("capture_timestamps_ns.pth"), &[None])?;
    let n = timestamps_ns.len();
    if n == 0 {
        return Err(m.err(&f("capture_timestamps_ns.pth"), "no frames"));
    }
    if let Some(i) = timestamps_ns.windows(2).position(|w| w[1] <= w[0]) {
        return Err(m.err(
            &f("capture_timestamps_ns.pth"),
            format!(
                "timestamps not increasing at frame {}: {} then {}",
                i + 1,
                timestamps_ns[i],
                timestamps_ns[i + 1]
            ),
        ));
    }
    let pp_member = f("projection_params.pth");
    let projection_params = m.f64s(&pp_member, &[None])?;
    if !matches!(projection_params.len(), 15 | 16) {
        return Err(m.err(
            &pp_member,
            format!(
                "{} parameters; Fisheye624 has 15 (one focal) or 16",
                projection_params.len()
            ),
        ));
    }
    let t_device_camera = mat34(&m.f64s(&f("t_device_camera.pth"), &[Some(3), Some(4)])?);
    let vr_member = f("camera_valid_radius.pth");
    let valid_radius = if m.has(&vr_member) {
        let v = m.f64s(&vr_member, &[Some(1)])?;
        v[0]
    } else {
        0.0
    };
    let per_frame_f64 = |m: &mut Members, field: &str| -> Result<Vec<f64>, SampleError> {
        let member = f(field);
        if m.has(&member) {
            m.f64s(&member, &[Some(n)])
        } else {
            Ok(vec![0.0; n])
        }
    };
    let exposure_s = per_frame_f64(m, "exposure_durations_s.pth")?;
    let gains = per_frame_f64(m, "gains.pth")?;
    let fid_member = f("frame_ids.pth");
    let frame_ids = if m.has(&fid_member) {
        m.i64s(&fid_member, &[Some(n)])?
    } else {
        vec![-1; n]
    };
    let mut jpeg = Vec::with_capacity(n);
    for i in 0..n {
        jpeg.push(m.get(&f(&format!("images_{i}.jpeg")))?.to_vec());
    }
    let extra = f(&format!("images_{n}.jpeg"));
    if m.has(&extra) {
        return Err(m.err(
            &extra,
            format!("more images than the {n} capture timestamps"),
        ));
    }
    Ok(AtekCamera {
        label: label.to_string(),
        projection_params,
        t_device_camera,
        valid_radius,
        timestamps_ns,
        frame_ids,
        exposure_s,
        gains,
        jpeg,
    })
}

fn parse_trajectory(m: &mut Members) -> Result<AtekTrajectory, SampleError> {
    let timestamps_ns = m.i64s("mtd#capture_timestamps_ns.pth", &[None])?;
    let n = timestamps_ns.len();
    let poses = m.f64s("mtd#ts_world_device.pth", &[Some(n), Some(3), Some(4)])?;
    let gravity = m.f64s("mtd#gravity_in_world.pth", &[Some(3)])?;
    Ok(AtekTrajectory {
        timestamps_ns,
        ts_world_device: poses.chunks_exact(12).map(mat34).collect(),
        gravity_in_world: vec3(&gravity),
    })
}

fn parse_semidense(m: &mut Members) -> Result<AtekSemidense, SampleError> {
    let timestamps_ns = m.i64s("msdpd#capture_timestamps_ns.pth", &[None])?;
    let n = timestamps_ns.len();
    let lengths = m.i64s("msdpd#points_world_lengths.pth", &[Some(n)])?;
    let xyz_t = m.tensor("msdpd#points_world+stacked.pth")?;
    xyz_t
        .expect_shape(&[None, Some(3)])
        .map_err(|e| m.err("msdpd#points_world+stacked.pth", e.to_string()))?;
    let total = xyz_t.shape[0];
    if lengths.iter().any(|l| *l < 0) || lengths.iter().sum::<i64>() != total as i64 {
        return Err(m.err(
            "msdpd#points_world_lengths.pth",
            format!(
                "lengths sum to {} but `msdpd#points_world+stacked.pth` holds {total} points",
                lengths.iter().sum::<i64>()
            ),
        ));
    }
    let xyz = xyz_t.to_f64();
    let dist_std = m.f64s("msdpd#points_dist_std+stacked.pth", &[Some(total)])?;
    let inv_dist_std = m.f64s("msdpd#points_inv_dist_std+stacked.pth", &[Some(total)])?;
    let bound = |m: &mut Members, member: &str| -> Result<[f64; 3], SampleError> {
        if m.has(member) {
            Ok(vec3(&m.f64s(member, &[Some(3)])?))
        } else {
            Ok([f64::NAN; 3])
        }
    };
    let volume_min = bound(m, "msdpd#points_volumn_min.pth")?;
    let volume_max = bound(m, "msdpd#points_volumn_max.pth")?;
    let mut frames = Vec::with_capacity(n);
    let mut at = 0usize;
    let mut non_finite = 0usize;
    for &len in &lengths {
        let len = len as usize;
        let mut f = AtekPoints::default();
        for i in at..at + len {
            let p = [xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]];
            if p.iter().any(|c| !c.is_finite()) {
                non_finite += 1;
                continue;
            }
            f.xyz_world.push([p[0] as f32, p[1] as f32, p[2] as f32]);
            f.dist_std.push(dist_std[i] as f32);
            f.inv_dist_std.push(inv_dist_std[i] as f32);
        }
        at += len;
        frames.push(f);
    }
    Ok(AtekSemidense {
        timestamps_ns,
        frames,
        volume_min,
        volume_max,
        non_finite,
    })
}

fn parse_gt(m: &mut Members) -> Result<Vec<AtekGtFrame>, SampleError> {
    let json_b = m.get("gt_data.json")?;
    let json: serde_json::Value = serde_json::from_slice(json_b)
        .map_err(|e| m.err("gt_data.json", format!("not JSON: {e}")))?;
    let Some(efm) = json.get("efm_gt") else {
        // Other GT kinds (obb2, ...) are not read.
        return Ok(Vec::new());
    };
    let efm = efm
        .as_object()
        .ok_or_else(|| m.err("gt_data.json", "`efm_gt` is not an object"))?;
    let mut frames = Vec::with_capacity(efm.len());
    for (t_str, per_cam) in efm {
        let t_ns: i64 = t_str.parse().map_err(|_| {
            m.err(
                "gt_data.json",
                format!("`efm_gt` key `{t_str}` is not a timestamp in ns"),
            )
        })?;
        let per_cam = per_cam
            .as_object()
            .ok_or_else(|| m.err("gt_data.json", format!("`efm_gt.{t_str}` is not an object")))?;
        let mut cameras = BTreeMap::new();
        for (cam, entry) in per_cam {
            let names: Vec<String> = entry
                .get("category_names")
                .and_then(|v| v.as_array())
                .ok_or_else(|| {
                    m.err(
                        "gt_data.json",
                        format!("`efm_gt.{t_str}.{cam}.category_names` is missing"),
                    )
                })?
                .iter()
                .map(|v| v.as_str().unwrap_or("").to_string())
                .collect();
            let k = names.len();
            let f = |field: &str| format!("gt_data#efm_gt+{t_str}+{cam}+{field}.pth");
            let instance_ids = m.i64s(&f("instance_ids"), &[Some(k)])?;
            let category_ids = m.i64s(&f("category_ids"), &[Some(k)])?;
            let dims = m.f64s(&f("object_dimensions"), &[Some(k), Some(3)])?;
            let poses = m.f64s(&f("ts_world_object"), &[Some(k), Some(3), Some(4)])?;
            let objects = (0..k)
                .map(|i| AtekObject {
                    instance_id: instance_ids[i],
                    category_id: category_ids[i],
                    category_name: names[i].clone(),
                    dimensions: vec3(&dims[3 * i..]),
                    t_world_object: mat34(&poses[12 * i..]),
                })
                .collect();
            cameras.insert(cam.clone(), objects);
        }
        frames.push(AtekGtFrame { t_ns, cameras });
    }
    frames.sort_by_key(|f| f.t_ns);
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_labels_come_from_timestamp_members() {
        let mut s = WdsSample {
            key: "k".into(),
            ..Default::default()
        };
        for k in [
            "mfcd#camera-rgb+capture_timestamps_ns.pth",
            "mfcd#camera-slam-left+capture_timestamps_ns.pth",
            "mfcd#camera-rgb-depth+images.pth",
        ] {
            s.fields.insert(k.into(), Vec::new());
        }
        assert_eq!(camera_labels(&s), ["camera-rgb", "camera-slam-left"]);
    }

    #[test]
    fn a_sample_without_cameras_is_an_error() {
        let s = WdsSample {
            key: "k".into(),
            ..Default::default()
        };
        let e = AtekSample::parse(&s).unwrap_err();
        assert!(e.to_string().contains("no camera"), "{e}");
    }
}
