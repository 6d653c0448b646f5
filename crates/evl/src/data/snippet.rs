//! Snippets: T consecutive frames of a scene with everything EVL consumes or is trained on.
//!
//! Input: a [`SceneData`] and the snippet's last frame. Output: a [`Snippet`] with, per stream,
//! images `(T, C, H, W)` f32 in [0, 1] (RGB 3 channels, SLAM 1) and one [`CameraTw`] per frame;
//! `T_world_snippet` (the first frame's rig, as in the reference) and `T_snippet_rig` per frame
//! as lifter [`Pose`]s; the world points observed at each frame (EFM3D-filtered, most certain
//! first, at most N); the GT boxes visible in any frame; and the RGB ray-distance depth in
//! metres `(T, H, W)` (0 = no depth). The rig is the device frame (left SLAM camera).

use std::path::Path;

use candle_core::{Device, Tensor};
use egovox_geom::{CameraCalibration, CameraModelKind, Se3};
use rayon::prelude::*;

use super::scene::{SceneBox, SceneCamera, SceneData};
use super::{DataError, Stream};
use crate::lifter::{CameraTw, LifterInput, Pose};

/// EFM3D keeps at most this many points per frame.
pub const DEFAULT_MAX_POINTS_PER_FRAME: usize = 20_000;

/// What a snippet holds.
#[derive(Debug, Clone, PartialEq)]
pub struct SnippetOptions {
    /// Frames per snippet (EFM3D: 10 = 1 s at 10 Hz).
    pub t_frames: usize,
    /// Image streams to load, in this order.
    pub streams: Vec<Stream>,
    /// Points kept per frame (the most certain ones).
    pub max_points_per_frame: usize,
    /// Whether to read the RGB GT depth maps (needed for occupancy targets).
    pub load_depth: bool,
}

impl Default for SnippetOptions {
    fn default() -> Self {
        Self {
            t_frames: 10,
            streams: Stream::ALL.to_vec(),
            max_points_per_frame: DEFAULT_MAX_POINTS_PER_FRAME,
            load_depth: true,
        }
    }
}

/// The frames of one camera stream in a snippet.
#[derive(Debug, Clone)]
pub struct StreamSnippet {
    pub stream: Stream,
    /// `(T, C, H, W)` f32 in [0, 1], stored orientation (sideways, like Aria).
    pub images: Tensor,
    /// The calibration at the image size.
    pub calibration: CameraCalibration,
    /// One CameraTW per frame (the calibration is fixed over a scene).
    pub cams: Vec<CameraTw>,
}

/// T consecutive frames of a scene.
#[derive(Debug, Clone)]
pub struct Snippet {
    /// Scene frame indices, ascending and consecutive.
    pub frames: Vec<usize>,
    pub times_ns: Vec<i64>,
    /// `T_world_snippet` = `T_world_rig` of the first frame.
    pub t_world_snippet: Pose,
    /// `T_snippet_rig` per frame (shared by all streams: they are captured together).
    pub ts_snippet_rig: Vec<Pose>,
    pub streams: Vec<StreamSnippet>,
    /// World points observed at each frame, most certain first.
    pub points_world: Vec<Vec<[f32; 3]>>,
    /// GT boxes visible in any frame of the snippet, world frame, in scene order.
    pub boxes: Vec<SceneBox>,
    /// `(T, H, W)` RGB ray distance (m), 0 where there is none; when loaded.
    pub depth: Option<Tensor>,
    /// The RGB calibration (of the depth maps and of the voxel anchor), when the scene has RGB.
    pub rgb_calibration: Option<CameraCalibration>,
}

/// The lifter pose of an SE(3) transform.
pub fn pose_from_se3(t: &Se3) -> Pose {
    Pose {
        r: t.rotation.to_rotation_matrix().into_inner(),
        t: t.translation.vector,
    }
}

/// The CameraTW of a Fisheye624 calibration: `T_camera_rig` = `T_camera_device`; the valid
/// radius is the calibration's (the images are black outside it), or EFM3D's convention
/// (RGB 760/1408 x width, SLAM 0.5 x width) when the calibration has none.
pub fn camera_tw(cal: &CameraCalibration, stream: Stream) -> Result<CameraTw, DataError> {
    if cal.kind != CameraModelKind::Fisheye624 || cal.params.len() != 15 {
        return Err(DataError::Request(format!(
            "camera `{}`: EVL needs a Fisheye624 calibration, got {} with {} parameters",
            cal.label,
            cal.kind.name(),
            cal.params.len()
        )));
    }
    let p = &cal.params;
    let (w, h) = (f64::from(cal.width), f64::from(cal.height));
    let r = if cal.valid_radius > 0.0 {
        cal.valid_radius
    } else {
        match stream {
            Stream::Rgb => 760.0 / 1408.0 * w,
            Stream::SlamLeft | Stream::SlamRight => 0.5 * w,
        }
    };
    let mut dist = [0.0; 12];
    dist.copy_from_slice(&p[3..15]);
    Ok(CameraTw {
        width: w,
        height: h,
        f: [p[0], p[0]],
        c: [p[1], p[2]],
        valid_radius: [r, r],
        t_camera_rig: pose_from_se3(&cal.t_camera_device()),
        dist,
    })
}

fn image_err(path: &Path, detail: impl Into<String>) -> DataError {
    DataError::Image {
        path: path.to_path_buf(),
        detail: detail.into(),
    }
}

fn decode(path: &Path) -> Result<image::DynamicImage, DataError> {
    let reader = image::ImageReader::open(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let reader = reader
        .with_guessed_format()
        .map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    reader.decode().map_err(|e| image_err(path, e.to_string()))
}

/// One image as planar `C x H x W` f32 in [0, 1], checked against the calibration's size.
fn read_image(path: &Path, stream: Stream, cal: &CameraCalibration) -> Result<Vec<f32>, DataError> {
    let img = decode(path)?;
    if (img.width(), img.height()) != (cal.width, cal.height) {
        return Err(image_err(
            path,
            format!(
                "{}x{} image, but the calibration is {}x{}",
                img.width(),
                img.height(),
                cal.width,
                cal.height
            ),
        ));
    }
    Ok(planar_f32(img, stream))
}

/// A decoded image as planar `C x H x W` f32 in [0, 1] with the stream's channels (RGB 3,
/// SLAM 1 grey), converting from whatever colour type it was stored in.
pub(crate) fn planar_f32(img: image::DynamicImage, stream: Stream) -> Vec<f32> {
    let hw = (img.width() * img.height()) as usize;
    match stream {
        Stream::Rgb => {
            let rgb = img.into_rgb8();
            let mut out = vec![0f32; 3 * hw];
            for (i, px) in rgb.pixels().enumerate() {
                for c in 0..3 {
                    out[c * hw + i] = f32::from(px.0[c]) / 255.0;
                }
            }
            out
        }
        Stream::SlamLeft | Stream::SlamRight => img
            .into_luma8()
            .into_raw()
            .into_iter()
            .map(|v| f32::from(v) / 255.0)
            .collect(),
    }
}

/// A ray-distance depth map (uint16 mm) in metres.
fn read_depth(path: &Path, cal: &CameraCalibration) -> Result<Vec<f32>, DataError> {
    let img = decode(path)?;
    if (img.width(), img.height()) != (cal.width, cal.height) {
        return Err(image_err(
            path,
            format!(
                "{}x{} depth map, but the calibration is {}x{}",
                img.width(),
                img.height(),
                cal.width,
                cal.height
            ),
        ));
    }
    // Only a 16-bit grey PNG holds millimetres; converting another type would rescale values.
    let image::DynamicImage::ImageLuma16(d) = img else {
        return Err(image_err(path, "depth must be a 16-bit grey PNG (mm)"));
    };
    Ok(d.into_raw()
        .into_iter()
        .map(|mm| f32::from(mm) * 1e-3)
        .collect())
}

impl SceneData {
    /// The snippet of `t_frames` frames ending at `end_frame`, with these image streams,
    /// depth and the EFM3D point budget (see [`SnippetOptions`]).
    pub fn snippet(
        &self,
        end_frame: usize,
        t_frames: usize,
        streams: &[Stream],
    ) -> Result<Snippet, DataError> {
        self.snippet_with(
            end_frame,
            &SnippetOptions {
                t_frames,
                streams: streams.to_vec(),
                ..SnippetOptions::default()
            },
        )
    }

    /// The snippet ending at `end_frame` with explicit options.
    pub fn snippet_with(
        &self,
        end_frame: usize,
        opts: &SnippetOptions,
    ) -> Result<Snippet, DataError> {
        let n = self.num_frames();
        if opts.t_frames == 0 || end_frame >= n || end_frame + 1 < opts.t_frames {
            return Err(DataError::Request(format!(
                "a snippet of {} frames ending at frame {end_frame} does not fit the {n} frames of {}",
                opts.t_frames,
                self.dir.display()
            )));
        }
        let frames: Vec<usize> = (end_frame + 1 - opts.t_frames..=end_frame).collect();
        let t = frames.len();
        let ts_world_rig: Vec<Pose> = frames
            .iter()
            .map(|&f| pose_from_se3(&self.ts_world_device[f]))
            .collect();
        let t_world_snippet = ts_world_rig[0];
        let t_snippet_world = t_world_snippet.inverse();
        let ts_snippet_rig = ts_world_rig
            .iter()
            .map(|p| t_snippet_world.compose(p))
            .collect();

        let mut streams = Vec::with_capacity(opts.streams.len());
        for &s in &opts.streams {
            let cam = self.camera(s).ok_or_else(|| DataError::Missing {
                what: format!("camera `{}` (not in the scene's calibration)", s.name()),
                path: self.dir.clone(),
            })?;
            streams.push(load_stream(cam, &frames)?);
        }

        let rgb = self.camera(Stream::Rgb);
        let depth = match rgb {
            Some(cam) if opts.load_depth => {
                let cal = &cam.calibration;
                let maps = frames
                    .par_iter()
                    .map(|&f| match cam.depth_path(f) {
                        Some(p) => read_depth(&p, cal),
                        None => Err(DataError::Missing {
                            what: "RGB depth folder".into(),
                            path: self.dir.join("depth"),
                        }),
                    })
                    .collect::<Vec<_>>();
                let maps = first_error_in_order(maps)?;
                let flat: Vec<f32> = maps.concat();
                let (h, w) = (cal.height as usize, cal.width as usize);
                Some(Tensor::from_vec(flat, (t, h, w), &Device::Cpu)?)
            }
            _ => None,
        };

        let points_world = frames
            .iter()
            .map(|&f| {
                self.frame_points[f]
                    .iter()
                    .take(opts.max_points_per_frame)
                    .map(|&i| self.points.xyz[i as usize])
                    .collect()
            })
            .collect();

        let mut box_ids: Vec<usize> = frames
            .iter()
            .flat_map(|&f| self.visible[f].iter().copied())
            .collect();
        box_ids.sort_unstable();
        box_ids.dedup();
        let boxes = box_ids.iter().map(|&i| self.boxes[i].clone()).collect();

        Ok(Snippet {
            times_ns: frames.iter().map(|&f| self.times_ns[f]).collect(),
            frames,
            t_world_snippet,
            ts_snippet_rig,
            streams,
            points_world,
            boxes,
            depth,
            rgb_calibration: rgb.map(|c| c.calibration.clone()),
        })
    }
}

/// The values of frames read in parallel, or the error of the earliest failing frame (rayon's own
/// `collect` into a `Result` returns whichever error some thread saw first, so a folder missing
/// all its images would name a different file from run to run).
fn first_error_in_order<T>(per_frame: Vec<Result<T, DataError>>) -> Result<Vec<T>, DataError> {
    per_frame.into_iter().collect()
}

fn load_stream(cam: &SceneCamera, frames: &[usize]) -> Result<StreamSnippet, DataError> {
    let cal = &cam.calibration;
    let tw = camera_tw(cal, cam.stream)?;
    let planes = frames
        .par_iter()
        .map(|&f| read_image(&cam.image_path(f), cam.stream, cal))
        .collect::<Vec<_>>();
    let planes = first_error_in_order(planes)?;
    let (c, h, w) = (
        cam.stream.channels(),
        cal.height as usize,
        cal.width as usize,
    );
    let images = Tensor::from_vec(planes.concat(), (frames.len(), c, h, w), &Device::Cpu)?;
    Ok(StreamSnippet {
        stream: cam.stream,
        images,
        calibration: cal.clone(),
        cams: vec![tw; frames.len()],
    })
}

impl Snippet {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the snippet has no frames (never true for a sampled snippet).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The frames of a stream, when it was loaded.
    pub fn stream(&self, stream: Stream) -> Option<&StreamSnippet> {
        self.streams.iter().find(|s| s.stream == stream)
    }

    /// `T_world_rig` per frame.
    pub fn ts_world_rig(&self) -> Vec<Pose> {
        self.ts_snippet_rig
            .iter()
            .map(|p| self.t_world_snippet.compose(p))
            .collect()
    }

    /// `T_world_camera` of a loaded stream at snippet frame `k`.
    pub fn t_world_camera(&self, stream: Stream, k: usize) -> Option<Pose> {
        let s = self.stream(stream)?;
        let cam = s.cams.get(k)?;
        let rig = self.ts_snippet_rig.get(k)?;
        Some(
            self.t_world_snippet
                .compose(rig)
                .compose(&cam.t_camera_rig.inverse()),
        )
    }

    /// `T_world_camera` of the RGB camera at every frame (also when RGB images were not
    /// loaded), from the scene's RGB calibration.
    pub fn ts_world_rgb_camera(&self) -> Option<Vec<Pose>> {
        let t_rig_cam = pose_from_se3(&self.rgb_calibration.as_ref()?.t_device_camera);
        Some(
            self.ts_world_rig()
                .iter()
                .map(|p| p.compose(&t_rig_cam))
                .collect(),
        )
    }

    /// The lifter input of one loaded stream for its feature maps `feat2d (T, C, Hf, Wf)`.
    pub fn lifter_input<'a>(
        &'a self,
        stream: Stream,
        feat2d: &'a Tensor,
    ) -> Result<LifterInput<'a>, DataError> {
        let s = self.stream(stream).ok_or_else(|| {
            DataError::Request(format!("stream `{}` is not in the snippet", stream.name()))
        })?;
        let (t, ..) = feat2d.dims4()?;
        if t != self.len() {
            return Err(DataError::Request(format!(
                "{t} feature maps for a snippet of {} frames",
                self.len()
            )));
        }
        Ok(LifterInput {
            feat2d,
            cams: &s.cams,
            t_world_snippet: self.t_world_snippet,
            ts_snippet_rig: &self.ts_snippet_rig,
            points_world: &self.points_world,
        })
    }
}
