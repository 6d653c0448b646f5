//! Snippets of a scene folder: T consecutive frames read into an [`egovox_evl::snippet::Snippet`].
//!
//! Input: a [`SceneData`] and the snippet's last frame. Output: the snippet with, per stream,
//! the images of those frames read and checked against the calibration's size, the points
//! observed at each frame, the GT boxes visible in any frame and, when asked, the RGB
//! ray-distance depth in metres (0 = no depth).

use std::path::Path;

use candle_core::{Device, Tensor};
use egovox_geom::{CameraCalibration, CameraTw, PoseTw};
use rayon::prelude::*;

use egovox_evl::snippet::{DEFAULT_MAX_POINTS_PER_FRAME, Snippet, StreamSnippet, planar_f32};

use super::scene::{SceneCamera, SceneData};
use super::{DataError, Stream};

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
        let ts_world_rig: Vec<PoseTw> = frames
            .iter()
            .map(|&f| PoseTw::from_se3(&self.ts_world_device[f]))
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
    let tw = CameraTw::from_calibration(cal, cam.stream)?;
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
