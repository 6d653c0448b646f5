//! Live snippets: the last T frames of every stream a model consumes, assembled from a stream of
//! camera frames and point observations (what the lifter node keeps).
//!
//! Inputs: decoded camera frames ([`LiveFrame`]: planar f32 image in [0, 1], calibration, device
//! pose, capture time) per [`Stream`], and semi-dense point observations per capture time.
//! Output: a [`Snippet`] of the newest `t_frames` RGB frames, each other stream's frame nearest
//! in time (within `match_tolerance_ns`), and the points observed at each frame (most certain
//! first, at most `max_points_per_frame`), exactly the layout `SceneData::snippet_with` builds
//! from scene folders, so a model trained on folders runs on the live stream unchanged.
//! Frames that go back in time, or whose image does not match the calibration, are refused with
//! a [`LiveError`]; the window keeps what it had.

use std::collections::VecDeque;

use candle_core::{Device, Tensor};
use egovox_geom::{CameraCalibration, CameraTw, PoseTw, Se3};

use crate::snippet::{Snippet, StreamSnippet, VoxelGrid};
use egovox_geom::Stream;

/// Why an input was refused or no snippet can be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LiveError {
    #[error("stream `{0}` is not one this window keeps")]
    UnknownStream(String),
    #[error("{stream} frame at {time_ns} ns is not after the previous one ({last_ns} ns)")]
    NotMonotonic {
        stream: String,
        time_ns: i64,
        last_ns: i64,
    },
    #[error("{stream} frame: {detail}")]
    BadFrame { stream: String, detail: String },
    #[error("points at {time_ns} ns: {detail}")]
    BadPoints { time_ns: i64, detail: String },
    #[error("not ready: {0}")]
    NotReady(String),
    #[error("{0}")]
    Model(String),
}

/// One decoded camera frame.
#[derive(Debug, Clone)]
pub struct LiveFrame {
    pub time_ns: i64,
    /// Planar `C x H x W` f32 in [0, 1] (C = 3 for RGB, 1 for SLAM).
    pub planes: Vec<f32>,
    pub calibration: CameraCalibration,
    pub t_world_device: Se3,
}

/// Points observed at one capture time.
#[derive(Debug, Clone)]
struct PointFrame {
    time_ns: i64,
    /// World points, most certain first.
    xyz: Vec<[f32; 3]>,
}

/// Settings of a [`SnippetWindow`].
#[derive(Debug, Clone, PartialEq)]
pub struct WindowConfig {
    /// Streams in model order; RGB must be among them (it anchors the grid and the clock).
    pub streams: Vec<Stream>,
    pub t_frames: usize,
    pub max_points_per_frame: usize,
    /// Largest time difference of frames (and points) matched to an RGB frame.
    pub match_tolerance_ns: i64,
}

impl WindowConfig {
    pub fn new(streams: Vec<Stream>, t_frames: usize) -> Self {
        Self {
            streams,
            t_frames,
            max_points_per_frame: crate::snippet::DEFAULT_MAX_POINTS_PER_FRAME,
            // half a frame at 10 Hz
            match_tolerance_ns: 50_000_000,
        }
    }
}

/// The last frames of every stream and the recent point observations.
#[derive(Debug, Clone)]
pub struct SnippetWindow {
    pub cfg: WindowConfig,
    frames: Vec<(Stream, VecDeque<LiveFrame>)>,
    points: VecDeque<PointFrame>,
}

impl SnippetWindow {
    pub fn new(cfg: WindowConfig) -> Result<Self, LiveError> {
        if !cfg.streams.contains(&Stream::Rgb) {
            return Err(LiveError::Model(
                "the model must consume the RGB stream (it anchors the voxel grid)".into(),
            ));
        }
        if cfg.t_frames == 0 {
            return Err(LiveError::Model("snippets need at least one frame".into()));
        }
        let frames = cfg.streams.iter().map(|&s| (s, VecDeque::new())).collect();
        Ok(Self {
            cfg,
            frames,
            points: VecDeque::new(),
        })
    }

    /// Frames kept per stream: the snippet plus slack for matching the other streams.
    fn capacity(&self) -> usize {
        self.cfg.t_frames + 2
    }

    fn queue(&self, stream: Stream) -> Option<&VecDeque<LiveFrame>> {
        self.frames
            .iter()
            .find(|(s, _)| *s == stream)
            .map(|(_, q)| q)
    }

    /// Adds a frame of `stream`; refuses frames not after the stream's last one and images whose
    /// size does not match the calibration.
    pub fn push_frame(&mut self, stream: Stream, frame: LiveFrame) -> Result<(), LiveError> {
        let cap = self.capacity();
        let name = stream.name().to_string();
        let want =
            stream.channels() * (frame.calibration.width * frame.calibration.height) as usize;
        if frame.planes.len() != want {
            return Err(LiveError::BadFrame {
                stream: name,
                detail: format!(
                    "{} values, the {}x{} calibration needs {want}",
                    frame.planes.len(),
                    frame.calibration.width,
                    frame.calibration.height
                ),
            });
        }
        if let Some(v) = frame.planes.iter().find(|v| !(0.0..=1.0).contains(*v)) {
            return Err(LiveError::BadFrame {
                stream: name,
                detail: format!("pixel value {v} outside [0, 1]"),
            });
        }
        CameraTw::from_calibration(&frame.calibration, stream).map_err(|e| {
            LiveError::BadFrame {
                stream: name.clone(),
                detail: e.to_string(),
            }
        })?;
        let Some((_, q)) = self.frames.iter_mut().find(|(s, _)| *s == stream) else {
            return Err(LiveError::UnknownStream(name));
        };
        if let Some(last) = q.back() {
            if frame.time_ns <= last.time_ns {
                return Err(LiveError::NotMonotonic {
                    stream: name,
                    time_ns: frame.time_ns,
                    last_ns: last.time_ns,
                });
            }
            if (last.calibration.width, last.calibration.height)
                != (frame.calibration.width, frame.calibration.height)
            {
                // A new image size starts the window of this stream afresh.
                q.clear();
            }
        }
        q.push_back(frame);
        while q.len() > cap {
            q.pop_front();
        }
        Ok(())
    }

    /// Adds the points observed at `time_ns`, ordered most certain first as the training data
    /// orders them: by `inv_dist_std` (1/m, lower is more certain), then by `uid`. Either array may
    /// be empty (then that key is not used); non-finite points are dropped.
    pub fn push_points(
        &mut self,
        time_ns: i64,
        xyz: &[[f32; 3]],
        inv_dist_std: &[f32],
        uid: &[u64],
    ) -> Result<(), LiveError> {
        let bad = |detail: String| LiveError::BadPoints { time_ns, detail };
        for (name, n) in [("inv_dist_std", inv_dist_std.len()), ("uid", uid.len())] {
            if n != 0 && n != xyz.len() {
                return Err(bad(format!("{} points but {n} {name} values", xyz.len())));
            }
        }
        if let Some(last) = self.points.back()
            && time_ns <= last.time_ns
        {
            return Err(bad(format!(
                "not after the previous observations ({} ns)",
                last.time_ns
            )));
        }
        let mut order: Vec<usize> = (0..xyz.len())
            .filter(|&i| xyz[i].iter().all(|c| c.is_finite()))
            .collect();
        order.sort_by(|&a, &b| {
            let by_std = match inv_dist_std.is_empty() {
                true => std::cmp::Ordering::Equal,
                false => inv_dist_std[a].total_cmp(&inv_dist_std[b]),
            };
            let by_uid = match uid.is_empty() {
                true => std::cmp::Ordering::Equal,
                false => uid[a].cmp(&uid[b]),
            };
            by_std.then(by_uid)
        });
        order.truncate(self.cfg.max_points_per_frame);
        self.points.push_back(PointFrame {
            time_ns,
            xyz: order.iter().map(|&i| xyz[i]).collect(),
        });
        // keep about the span of the kept frames
        while self.points.len() > 4 * self.capacity() {
            self.points.pop_front();
        }
        Ok(())
    }

    /// Capture time of the newest RGB frame.
    pub fn latest_time_ns(&self) -> Option<i64> {
        self.queue(Stream::Rgb)?.back().map(|f| f.time_ns)
    }

    /// The frame of `stream` nearest to `t` within the tolerance.
    fn nearest(&self, stream: Stream, t: i64) -> Option<&LiveFrame> {
        self.queue(stream)?
            .iter()
            .filter(|f| (f.time_ns - t).abs() <= self.cfg.match_tolerance_ns)
            .min_by_key(|f| (f.time_ns - t).abs())
    }

    /// The snippet of the newest `t_frames` RGB frames, or why there is none yet.
    pub fn snippet(&self) -> Result<Snippet, LiveError> {
        let t = self.cfg.t_frames;
        let rgb = self
            .queue(Stream::Rgb)
            .ok_or_else(|| LiveError::NotReady("no RGB stream".into()))?;
        if rgb.len() < t {
            return Err(LiveError::NotReady(format!(
                "{} of {t} RGB frames",
                rgb.len()
            )));
        }
        let anchor: Vec<&LiveFrame> = rgb.iter().skip(rgb.len() - t).collect();
        let times: Vec<i64> = anchor.iter().map(|f| f.time_ns).collect();
        let ts_world_rig: Vec<_> = anchor
            .iter()
            .map(|f| PoseTw::from_se3(&f.t_world_device))
            .collect();
        let t_world_snippet = ts_world_rig[0];
        let t_snippet_world = t_world_snippet.inverse();
        let ts_snippet_rig = ts_world_rig
            .iter()
            .map(|p| t_snippet_world.compose(p))
            .collect();

        let mut streams = Vec::with_capacity(self.cfg.streams.len());
        for &s in &self.cfg.streams {
            let frames: Vec<&LiveFrame> = if s == Stream::Rgb {
                anchor.clone()
            } else {
                times
                    .iter()
                    .map(|&tn| {
                        self.nearest(s, tn).ok_or_else(|| {
                            LiveError::NotReady(format!("no {} frame near {tn} ns", s.name()))
                        })
                    })
                    .collect::<Result<_, _>>()?
            };
            let cal = frames[t - 1].calibration.clone();
            if frames
                .iter()
                .any(|f| (f.calibration.width, f.calibration.height) != (cal.width, cal.height))
            {
                return Err(LiveError::NotReady(format!(
                    "the {} image size changed within the window",
                    s.name()
                )));
            }
            let tw = CameraTw::from_calibration(&cal, s).map_err(|e| LiveError::BadFrame {
                stream: s.name().into(),
                detail: e.to_string(),
            })?;
            let (c, h, w) = (s.channels(), cal.height as usize, cal.width as usize);
            let mut flat = Vec::with_capacity(t * c * h * w);
            for f in &frames {
                flat.extend_from_slice(&f.planes);
            }
            let images = Tensor::from_vec(flat, (t, c, h, w), &Device::Cpu)
                .map_err(|e| LiveError::Model(e.to_string()))?;
            streams.push(StreamSnippet {
                stream: s,
                images,
                calibration: cal,
                cams: vec![tw; t],
            });
        }

        let points_world = times
            .iter()
            .map(|&tn| {
                self.points
                    .iter()
                    .filter(|p| (p.time_ns - tn).abs() <= self.cfg.match_tolerance_ns)
                    .min_by_key(|p| (p.time_ns - tn).abs())
                    .map(|p| p.xyz.clone())
                    .unwrap_or_default()
            })
            .collect();
        let rgb_calibration = streams
            .iter()
            .find(|s| s.stream == Stream::Rgb)
            .map(|s| s.calibration.clone());
        Ok(Snippet {
            frames: (0..t).collect(),
            times_ns: times,
            t_world_snippet,
            ts_snippet_rig,
            streams,
            points_world,
            boxes: Vec::new(),
            depth: None,
            rgb_calibration,
        })
    }
}

/// Decodes a `CameraFrame` of `stream` (JPEG, PNG, MONO8 or RGB8; converted to the stream's
/// channels) with its calibration and device pose.
pub fn decode_frame(
    msg: &egovox_proto::v1::CameraFrame,
    stream: Stream,
) -> Result<LiveFrame, LiveError> {
    use egovox_proto::v1;
    let bad = |detail: String| LiveError::BadFrame {
        stream: stream.name().into(),
        detail,
    };
    let time_ns = msg
        .header
        .as_ref()
        .map(|h| h.stamp_ns)
        .ok_or_else(|| bad("no header".into()))?;
    let cal = msg
        .calibration
        .as_ref()
        .ok_or_else(|| bad("no calibration".into()))?;
    let calibration = CameraCalibration::try_from(cal).map_err(|e| bad(e.to_string()))?;
    let t_world_device = msg
        .t_world_device
        .as_ref()
        .ok_or_else(|| bad("no device pose".into()))?
        .to_se3()
        .map_err(|e| bad(format!("device pose: {e}")))?;
    let img = msg.image.as_ref().ok_or_else(|| bad("no image".into()))?;
    let (w, h) = (img.width, img.height);
    if (w, h) != (calibration.width, calibration.height) {
        return Err(bad(format!(
            "{w}x{h} image, but the calibration is {}x{}",
            calibration.width, calibration.height
        )));
    }
    let raw = |channels: u32| -> Result<image::DynamicImage, LiveError> {
        // In 128 bits: the sizes come from the message and u32 products overflow.
        let need = u128::from(w) * u128::from(h) * u128::from(channels);
        if img.data.len() as u128 != need {
            return Err(bad(format!(
                "{} bytes of raw pixels, {w}x{h}x{channels} needs {need}",
                img.data.len()
            )));
        }
        let d = img.data.clone();
        let out = if channels == 1 {
            image::GrayImage::from_raw(w, h, d).map(image::DynamicImage::ImageLuma8)
        } else {
            image::RgbImage::from_raw(w, h, d).map(image::DynamicImage::ImageRgb8)
        };
        out.ok_or_else(|| bad("raw pixels do not fill the image".into()))
    };
    let decoded = match v1::ImageEncoding::try_from(img.encoding) {
        Ok(v1::ImageEncoding::Jpeg) if !jpeg_is_complete(&img.data) => {
            return Err(bad(format!(
                "JPEG of {} bytes without its end-of-image marker (truncated)",
                img.data.len()
            )));
        }
        Ok(v1::ImageEncoding::Jpeg) | Ok(v1::ImageEncoding::Png) => {
            image::load_from_memory(&img.data).map_err(|e| bad(format!("image: {e}")))?
        }
        Ok(v1::ImageEncoding::Mono8) => raw(1)?,
        Ok(v1::ImageEncoding::Rgb8) => raw(3)?,
        _ => return Err(bad(format!("unknown image encoding {}", img.encoding))),
    };
    if (decoded.width(), decoded.height()) != (w, h) {
        return Err(bad(format!(
            "the encoded image is {}x{}, the message says {w}x{h}",
            decoded.width(),
            decoded.height()
        )));
    }
    let planes = crate::snippet::planar_f32(decoded, stream);
    Ok(LiveFrame {
        time_ns,
        planes,
        calibration,
        t_world_device,
    })
}

/// Whether JPEG bytes start with SOI and end with EOI (trailing zero padding allowed): decoders
/// fill a truncated scan with grey instead of failing.
fn jpeg_is_complete(data: &[u8]) -> bool {
    let end = data.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    data.starts_with(&[0xFF, 0xD8]) && data[..end].ends_with(&[0xFF, 0xD9])
}

/// The bus form of a voxel grid.
pub fn grid_spec(grid: &VoxelGrid) -> Result<egovox_geom::VoxelGridSpec, LiveError> {
    let p = &grid.t_world_voxel;
    let q = nalgebra::UnitQuaternion::from_matrix(&p.r);
    let t = Se3::from_parts(nalgebra::Translation3::from(p.t), q);
    let e = grid.extent;
    let [nd, nh, nw] = grid.dims_dhw;
    egovox_geom::VoxelGridSpec::new(
        t,
        [nw, nh, nd],
        nalgebra::Vector3::new(e[0], e[2], e[4]),
        nalgebra::Vector3::new(e[1], e[3], e[5]),
    )
    .map_err(|e| LiveError::Model(format!("voxel grid: {e}")))
}

/// The model-side voxel grid of a bus grid.
pub fn voxel_grid(spec: &egovox_geom::VoxelGridSpec) -> VoxelGrid {
    let (lo, hi) = (spec.extent_min, spec.extent_max);
    VoxelGrid {
        t_world_voxel: PoseTw::from_se3(&spec.t_world_voxel),
        dims_dhw: [spec.dims[2], spec.dims[1], spec.dims[0]],
        extent: [lo.x, hi.x, lo.y, hi.y, lo.z, hi.z],
    }
}

/// A decoded box in the world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldBox {
    pub obb: egovox_geom::Obb,
    pub class_id: u32,
    pub prob: f32,
    pub class_probs: Vec<f32>,
}

/// The decoded boxes of a snippet (voxel frame) moved into the world by `T_world_voxel`.
pub fn world_boxes(dets: &crate::net3d::ObbDetections, grid: &VoxelGrid) -> Vec<WorldBox> {
    let p = &grid.t_world_voxel;
    let t_world_voxel = Se3::from_parts(
        nalgebra::Translation3::from(p.t),
        nalgebra::UnitQuaternion::from_matrix(&p.r),
    );
    crate::net3d::detections_from_rows(dets)
        .into_iter()
        .zip(&dets.class_probs)
        .map(|(d, probs)| WorldBox {
            obb: egovox_geom::Obb {
                t_world_object: t_world_voxel * d.obb.t_world_object,
                size: d.obb.size,
            },
            class_id: d.class_id,
            prob: d.score as f32,
            class_probs: probs.clone(),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use egovox_proto::v1;

    /// Found by review of the proto_decode fuzz target's path: width x height x channels of a
    /// raw frame was a u32 product, 2^32 for a 65536 x 65536 MONO8 frame (a panic with overflow
    /// checks; 0 without, so an empty payload passed the length check).
    #[test]
    fn raw_frame_sizes_do_not_overflow() {
        let (w, h) = (65_536, 65_536);
        let cal = CameraCalibration::new(
            "camera-rgb",
            egovox_geom::CameraModelKind::Linear,
            vec![100.0, 100.0, 32_768.0, 32_768.0],
            w,
            h,
            0.0,
            0.0,
            egovox_geom::Se3::identity(),
            "",
        )
        .unwrap();
        let msg = v1::CameraFrame {
            header: Some(v1::Header::default()),
            image: Some(v1::Image {
                encoding: v1::ImageEncoding::Mono8 as i32,
                width: w,
                height: h,
                data: Vec::new(),
            }),
            calibration: Some(v1::CameraCalibration::from(&cal)),
            t_world_device: Some(v1::Pose {
                qw: 1.0,
                ..Default::default()
            }),
            ..Default::default()
        };
        let e = decode_frame(&msg, Stream::SlamLeft)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("0 bytes of raw pixels, 65536x65536x1 needs 4294967296"),
            "{e}"
        );
    }
}
