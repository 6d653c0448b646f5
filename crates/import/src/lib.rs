//! Importers of real Project Aria data into egovox recordings, and the export of boxes to efm3d's
//! CSV format. This crate joins the two below it: `egovox-aria` reads the formats,
//! `egovox-recording` writes the MCAP; it never talks to the bus or runs a model.
//!
//! Five source layouts, each written as one MCAP recording of egovox.v1 messages in a z-up world
//! (gravity -z), poses `T_a_b`, quaternions (w, x, y, z):
//!
//! * [`ImportKind::Ase`]: an Aria Synthetic Environments scene folder (also what egovox's
//!   simulator writes): RGB JPEGs kept byte for byte, ray-distance depth, semi-dense points and
//!   observations, GT boxes from `gt_scene_obbs.csv` or the scene language, `gt_mesh.ply`.
//! * [`ImportKind::Mps`]: MPS SLAM outputs (closed-loop trajectory, semi-dense points and
//!   observations, online calibration), optionally with the recording's VRS for images.
//! * [`ImportKind::Adt`]: an Aria Digital Twin sequence: trajectory and object poses rotated from
//!   ADT's Y-up world to z-up ([`egovox_aria::trajectory::r_zup_yup`]), GT boxes, GT depth when present, and
//!   the images of `video.vrs` with their factory calibrations.
//! * [`ImportKind::Aeo`]: an Aria Everyday Objects sequence (`main.vrs`, MPS outputs, GT boxes
//!   and 2D boxes as efm3d's `load_obbs_gt` reads them; classes by efm3d's `aeo_to_efm`).
//! * [`ImportKind::Atek`]: the ATEK WebDataset shards of one sequence (EFM preprocessing, read
//!   by `egovox_aria`): overlapping samples merged into one stream, GT boxes in the EFM taxonomy.
//!
//! VRS is read by the official `projectaria-tools` Python package through
//! `tools/vrs_export.py` ([`egovox_aria::vrs`]). Bad input is an error naming file, line and column, or
//! a warning when a row can be skipped; every skipped row is counted in the [`ImportReport`].

mod adt;
mod aeo;
mod ase;
mod atek;
mod export;
#[cfg(feature = "fuzzing")]
#[doc(hidden)]
pub mod fuzzing;
mod gt_objects;
pub mod images;
mod mps;
pub mod report;
mod sink;

use std::path::{Path, PathBuf};

use egovox_aria::trajectory::{PoseAt, Trajectory};
use egovox_aria::{Diagnostics, FormatError, Location, PythonConfig, calib, ply, points};
use egovox_geom::{CameraCalibration, Se3};
use egovox_proto::v1;
use egovox_recording::{RecordingError, WriterOptions};
use nalgebra::Vector3;

pub use adt::import_adt;
pub use aeo::import_aeo;
pub use ase::import_ase;
pub use atek::import_atek;
pub use export::{ExportRows, ExportSummary, export_obbs};
pub use mps::import_mps;
pub use report::ImportReport;

/// Everything that stops an import: the input is unreadable or malformed (the readers' error,
/// naming file, line and column), or the output recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// An input file is missing, unreadable or malformed, or the options contradict the data.
    #[error(transparent)]
    Input(#[from] FormatError),
    /// Writing the output recording failed.
    #[error(transparent)]
    Recording(#[from] RecordingError),
}

/// Which source layout to import.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ImportKind {
    /// Aria Synthetic Environments scene folder (or the egovox simulator's output).
    Ase,
    /// MPS SLAM output folder.
    Mps,
    /// Aria Digital Twin sequence folder.
    Adt,
    /// Aria Everyday Objects sequence folder.
    Aeo,
    /// ATEK WebDataset shards of one sequence (EFM preprocessing).
    Atek,
}

impl ImportKind {
    /// `ase`, `mps`, `adt`, `aeo` or `atek`.
    pub fn name(self) -> &'static str {
        match self {
            ImportKind::Ase => "ase",
            ImportKind::Mps => "mps",
            ImportKind::Adt => "adt",
            ImportKind::Aeo => "aeo",
            ImportKind::Atek => "atek",
        }
    }
}

impl std::str::FromStr for ImportKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "ase" => Ok(ImportKind::Ase),
            "mps" => Ok(ImportKind::Mps),
            "adt" => Ok(ImportKind::Adt),
            "aeo" => Ok(ImportKind::Aeo),
            "atek" => Ok(ImportKind::Atek),
            other => Err(format!(
                "unknown import kind `{other}` (ase, mps, adt, aeo, atek)"
            )),
        }
    }
}

/// How an import runs. `Default` is what `egovox import` does without flags.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportOptions {
    /// Recording id in every header (default: the source folder's name).
    pub recording_id: Option<String>,
    /// VRS recording for images: MPS imports it only when given; ADT defaults to `video.vrs`,
    /// AEO to `main.vrs`.
    pub vrs: Option<PathBuf>,
    /// ADT depth VRS (default: `depth_images.vrs` in the sequence folder, when present).
    pub depth_vrs: Option<PathBuf>,
    /// Import no images even when a VRS file is there (ADT: boxes only).
    pub no_images: bool,
    /// Resize RGB frames to N x N (calibration rescaled); None keeps the native size.
    pub resize_rgb: Option<u32>,
    /// Resize SLAM frames to W x H (same factor on both axes); None keeps the native size.
    pub resize_slam: Option<(u32, u32)>,
    /// JPEG quality of re-encoded images (VRS frames, resized images), 1-100 (default 90).
    pub jpeg_quality: u8,
    /// Re-encode every stored frame (JPEG or PNG) as JPEG at `jpeg_quality`; false keeps the
    /// source bytes of frames that are not resized.
    pub reencode_jpeg: bool,
    /// Keep the GT depth of every Nth frame of each stream (1 = all; ASE counts trajectory rows,
    /// other layouts the depth frames of the stream).
    pub depth_every: u32,
    /// Streams whose GT depth is imported (`rgb`, `slam-left`, `slam-right`); None = all.
    pub depth_streams: Option<Vec<String>>,
    /// Payload encoding of GT depth frames (raw u16 or 16-bit PNG; both lossless).
    pub depth_encoding: v1::DepthEncoding,
    /// Turn every warning into an error.
    pub strict: bool,
    /// At most this many points per `PointObservations` (EFM3D: 20,000).
    pub max_points_per_frame: usize,
    /// A frame at most this far outside the trajectory takes the end pose (default 20 ms);
    /// farther ones are skipped.
    pub pose_tolerance_ns: i64,
    /// Frames between trajectory samples farther apart than this are skipped (default 100 ms).
    pub max_pose_gap_ns: i64,
    /// MPS without VRS: write image-less `CameraFrame`s (pose + online calibration) at the
    /// online calibration times (default true).
    pub pose_only_frames: bool,
    /// Python interpreter and exporter location for VRS.
    pub python: PythonConfig,
    /// Output layout (the recording id above replaces the one here).
    pub writer: WriterOptions,
    /// A GT mesh (PLY) for `gt/mesh` where the source has none of its own (ATEK shards: the
    /// ASE eval mesh `scene_ply_<id>.ply`; ADT: `adt_mesh/<seq>/gt_mesh.ply`, rotated to z-up
    /// with the poses).
    pub gt_mesh: Option<PathBuf>,
}

impl Default for ImportOptions {
    fn default() -> Self {
        Self {
            recording_id: None,
            vrs: None,
            depth_vrs: None,
            no_images: false,
            resize_rgb: None,
            resize_slam: None,
            jpeg_quality: 90,
            reencode_jpeg: false,
            depth_every: 1,
            depth_streams: None,
            depth_encoding: v1::DepthEncoding::U16Mm,
            strict: false,
            max_points_per_frame: points::EFM3D_MAX_POINTS_PER_FRAME,
            pose_tolerance_ns: 20_000_000,
            max_pose_gap_ns: 100_000_000,
            pose_only_frames: true,
            python: PythonConfig::default(),
            writer: WriterOptions::default(),
            gt_mesh: None,
        }
    }
}

impl ImportOptions {
    /// The resize target of a stream, when one is set.
    pub fn target_size(&self, stream: &str) -> Option<(u32, u32)> {
        if stream == "rgb" {
            self.resize_rgb.map(|n| (n, n))
        } else {
            self.resize_slam
        }
    }

    /// Whether the GT depth of `stream`'s frame number `index` is imported.
    pub fn keeps_depth(&self, stream: &str, index: u64) -> bool {
        let listed = self
            .depth_streams
            .as_ref()
            .is_none_or(|l| l.iter().any(|s| s == stream));
        listed && index.is_multiple_of(u64::from(self.depth_every.max(1)))
    }

    fn validate(&self) -> Result<(), FormatError> {
        let bad = |detail: String| Err(FormatError::Options { detail });
        if self.resize_rgb == Some(0) || self.resize_slam.is_some_and(|(w, h)| w == 0 || h == 0) {
            return bad("resize targets must be at least 1 pixel".into());
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return bad(format!(
                "JPEG quality {} is not in 1..=100",
                self.jpeg_quality
            ));
        }
        if self.depth_every == 0 {
            return bad("depth-every must be at least 1".into());
        }
        if let Some(l) = &self.depth_streams
            && let Some(bad_name) = l
                .iter()
                .find(|s| !["rgb", "slam-left", "slam-right"].contains(&s.as_str()))
        {
            return bad(format!(
                "unknown depth stream `{bad_name}` (known: rgb, slam-left, slam-right)"
            ));
        }
        if self.depth_encoding == v1::DepthEncoding::Unspecified {
            return bad("depth encoding must be raw u16 or PNG".into());
        }
        if self.max_points_per_frame == 0 {
            return bad("max points per frame must be positive".into());
        }
        if self.pose_tolerance_ns < 0 || self.max_pose_gap_ns <= 0 {
            return bad("pose tolerance must be >= 0 and the maximum gap > 0".into());
        }
        Ok(())
    }

    fn recording_id_for(&self, src: &Path, kind: ImportKind) -> String {
        self.recording_id.clone().unwrap_or_else(|| {
            let name = src
                .canonicalize()
                .ok()
                .and_then(|p| p.file_name().map(|n| n.to_string_lossy().to_string()))
                .unwrap_or_else(|| "import".into());
            format!("{}-{name}", kind.name())
        })
    }
}

/// Imports `src` (a folder of the given layout) into the recording `out`.
pub fn import(
    kind: ImportKind,
    src: &Path,
    out: &Path,
    options: &ImportOptions,
) -> Result<ImportReport, ImportError> {
    match kind {
        ImportKind::Ase => import_ase(src, out, options),
        ImportKind::Mps => import_mps(src, out, options),
        ImportKind::Adt => import_adt(src, out, options),
        ImportKind::Aeo => import_aeo(src, out, options),
        ImportKind::Atek => import_atek(src, out, options),
    }
}

/// Checks that the source folder exists.
fn source_dir(src: &Path) -> Result<(), FormatError> {
    if src.is_dir() {
        Ok(())
    } else {
        Err(FormatError::MissingFile {
            path: src.to_path_buf(),
            what: "the source folder".into(),
        })
    }
}

/// The pose of a frame at `t_ns`, with a warning when it was clamped; None (with a warning) when
/// the trajectory does not cover the time. `at` names the frame in messages.
fn frame_pose(
    traj: &Trajectory,
    t_ns: i64,
    at: &Location,
    what: &str,
    options: &ImportOptions,
    diag: &mut Diagnostics,
) -> Result<Option<(Se3, Vector3<f64>)>, FormatError> {
    match traj.pose_at(t_ns, options.pose_tolerance_ns, options.max_pose_gap_ns) {
        PoseAt::Interpolated { pose, gravity } => Ok(Some((pose, gravity))),
        PoseAt::Clamped {
            pose,
            gravity,
            outside_ns,
        } => {
            diag.warn(
                at.clone(),
                format!(
                    "{what} at {t_ns} ns is {:.3} ms outside the trajectory {}; the nearest trajectory pose is used",
                    outside_ns as f64 * 1e-6,
                    traj.path.display()
                ),
            )?;
            Ok(Some((pose, gravity)))
        }
        PoseAt::OutOfRange { outside_ns } => {
            diag.warn(
                at.clone(),
                format!(
                    "{what} at {t_ns} ns is {:.3} ms outside the trajectory {} (tolerance {:.1} ms); skipped",
                    outside_ns as f64 * 1e-6,
                    traj.path.display(),
                    options.pose_tolerance_ns as f64 * 1e-6
                ),
            )?;
            Ok(None)
        }
        PoseAt::Gap { gap_ns } => {
            diag.warn(
                at.clone(),
                format!(
                    "{what} at {t_ns} ns falls in a {:.1} ms gap of the trajectory {} (maximum {:.1} ms); skipped",
                    gap_ns as f64 * 1e-6,
                    traj.path.display(),
                    options.max_pose_gap_ns as f64 * 1e-6
                ),
            )?;
            Ok(None)
        }
    }
}

/// A camera frame message.
#[expect(
    clippy::too_many_arguments,
    reason = "one argument per CameraFrame field"
)]
fn camera_frame(
    header: Option<v1::Header>,
    stream: &str,
    image: Option<v1::Image>,
    calibration: &CameraCalibration,
    t_world_device: &Se3,
    gravity_world: &Vector3<f64>,
    exposure_ns: i64,
    serial: Option<&str>,
) -> v1::CameraFrame {
    let mut cal = v1::CameraCalibration::from(calibration);
    if let Some(s) = serial {
        cal.serial = s.to_string();
    }
    v1::CameraFrame {
        header,
        stream: stream.to_string(),
        image,
        calibration: Some(cal),
        t_world_device: Some(t_world_device.into()),
        gravity_world: Some((*gravity_world).into()),
        exposure_ns,
    }
}

/// A GT mesh file for `gt/mesh` (header still to set), counted as one input row read and used.
fn read_gt_mesh(path: &Path, diag: &mut Diagnostics) -> Result<v1::Mesh, FormatError> {
    let msg = ply::read_ply(path)?;
    diag.input(path).rows += 1;
    diag.input(path).used += 1;
    Ok(msg)
}

/// The stored form of an encoded frame (JPEG or PNG bytes) of `stream`: the bytes as they are,
/// with the calibration rescaled to their size; or, when the options resize the stream or ask for
/// re-encoding, decoded, resized and JPEG-encoded. `at` names the frame in errors.
fn stored_image(
    bytes: Vec<u8>,
    calibration: &CameraCalibration,
    stream: &str,
    options: &ImportOptions,
    at: &Path,
) -> Result<(v1::Image, CameraCalibration), FormatError> {
    let img_err = |detail: String| FormatError::Image {
        path: at.to_path_buf(),
        detail,
    };
    let (encoding, w, h) = images::sniff(&bytes).map_err(img_err)?;
    let target = options.target_size(stream);
    let resize = target.is_some_and(|tgt| tgt != (w, h));
    if resize || options.reencode_jpeg {
        let (px, w, h, c) = images::decode_u8(&bytes).map_err(img_err)?;
        return encode_frame(
            &px,
            (w, h, c),
            calibration,
            target,
            options.jpeg_quality,
            at,
        );
    }
    let cal = calib::rescale_to(calibration, w, h).map_err(img_err)?;
    let image = v1::Image {
        encoding: encoding as i32,
        width: w,
        height: h,
        data: bytes,
    };
    Ok((image, cal))
}

/// Turns raw 8-bit pixels into a stored image: resized (area filter) to `target` when given,
/// then JPEG-encoded. Returns the image and the calibration for its size.
fn encode_frame(
    pixels: &[u8],
    (w, h, channels): (u32, u32, u32),
    calibration: &CameraCalibration,
    target: Option<(u32, u32)>,
    quality: u8,
    at: &Path,
) -> Result<(v1::Image, CameraCalibration), FormatError> {
    let img_err = |detail: String| FormatError::Image {
        path: at.to_path_buf(),
        detail,
    };
    let native = calib::rescale_to(calibration, w, h).map_err(img_err)?;
    let (pixels, w, h, cal) = match target {
        Some((tw, th)) if (tw, th) != (w, h) => {
            let cal = calib::rescale_to(&native, tw, th).map_err(img_err)?;
            (
                std::borrow::Cow::Owned(images::area_resize(pixels, w, h, channels, tw, th)),
                tw,
                th,
                cal,
            )
        }
        _ => (std::borrow::Cow::Borrowed(pixels), w, h, native),
    };
    let data = images::encode_jpeg(&pixels, w, h, channels, quality).map_err(img_err)?;
    Ok((
        v1::Image {
            encoding: v1::ImageEncoding::Jpeg as i32,
            width: w,
            height: h,
            data,
        },
        cal,
    ))
}
