//! Snippets: T consecutive frames with everything EVL consumes, the model's input.
//!
//! A [`Snippet`] holds, per stream, images `(T, C, H, W)` f32 in [0, 1] (RGB 3 channels, SLAM 1)
//! and one [`CameraTw`] per frame; `T_world_snippet` (the first frame's rig, as in the
//! reference) and `T_snippet_rig` per frame as [`PoseTw`]s; the world points observed at
//! each frame (EFM3D-filtered, most certain first, at most N); the GT boxes visible in any frame
//! (empty live); and the RGB ray-distance depth in metres `(T, H, W)` when there is one. The rig
//! is the device frame (left SLAM camera). [`VoxelGrid`] is the grid a snippet is lifted into.
//! The live window ([`crate::live`]) builds snippets from the bus; `egovox-train` builds them
//! from scene folders.

use candle_core::Tensor;
use egovox_geom::{CameraCalibration, CameraTw, Obb, PoseTw, Stream};
use nalgebra::{Rotation3, Vector3};

use crate::config::LifterConfig;
use crate::lifter::{LifterError, LifterInput, voxel_pose};

/// Why a snippet cannot be used as asked.
#[derive(Debug, thiserror::Error)]
pub enum SnippetError {
    /// A request that does not fit the snippet (stream, frame count, camera model).
    #[error("{0}")]
    Request(String),
    #[error(transparent)]
    Geom(#[from] egovox_geom::GeomError),
    #[error(transparent)]
    Lifter(#[from] LifterError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// EFM3D keeps at most this many points per frame.
pub const DEFAULT_MAX_POINTS_PER_FRAME: usize = 20_000;

/// A ground-truth box of the scene (efm3d OBB CSV row).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneBox {
    /// `T_world_object` and full side lengths (m).
    pub obb: Obb,
    /// Instance id (`instance` column).
    pub instance: i64,
    /// Class id in `0..NUM_CLASSES`.
    pub sem_id: u32,
    /// Class name (`name` column).
    pub name: String,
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
    pub t_world_snippet: PoseTw,
    /// `T_snippet_rig` per frame (shared by all streams: they are captured together).
    pub ts_snippet_rig: Vec<PoseTw>,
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

/// A decoded image as planar `C x H x W` f32 in [0, 1] with the stream's channels (RGB 3,
/// SLAM 1 grey), converting from whatever colour type it was stored in.
pub fn planar_f32(img: image::DynamicImage, stream: Stream) -> Vec<f32> {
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
    pub fn ts_world_rig(&self) -> Vec<PoseTw> {
        self.ts_snippet_rig
            .iter()
            .map(|p| self.t_world_snippet.compose(p))
            .collect()
    }

    /// `T_world_camera` of a loaded stream at snippet frame `k`.
    pub fn t_world_camera(&self, stream: Stream, k: usize) -> Option<PoseTw> {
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
    pub fn ts_world_rgb_camera(&self) -> Option<Vec<PoseTw>> {
        let t_rig_cam = PoseTw::from_se3(&self.rgb_calibration.as_ref()?.t_device_camera);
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
    ) -> Result<LifterInput<'a>, SnippetError> {
        let s = self.stream(stream).ok_or_else(|| {
            SnippetError::Request(format!("stream `{}` is not in the snippet", stream.name()))
        })?;
        let (t, ..) = feat2d.dims4()?;
        if t != self.len() {
            return Err(SnippetError::Request(format!(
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

/// The voxel grid of a snippet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelGrid {
    /// `T_world_voxel`.
    pub t_world_voxel: PoseTw,
    /// Voxels along (D, H, W) = (z, y, x).
    pub dims_dhw: [usize; 3],
    /// `[x_min, x_max, y_min, y_max, z_min, z_max]` in the voxel frame (m).
    pub extent: [f64; 6],
}

impl VoxelGrid {
    /// A grid at `t_world_voxel` with the lifter's size and extent.
    pub fn new(t_world_voxel: PoseTw, cfg: &LifterConfig) -> Self {
        Self {
            t_world_voxel,
            dims_dhw: cfg.voxel_size_dhw,
            extent: cfg.voxel_extent,
        }
    }

    /// The released EVL grid: gravity aligned at the RGB camera of the snippet's last frame.
    pub fn for_snippet(snippet: &Snippet, cfg: &LifterConfig) -> Result<Self, SnippetError> {
        let cams = snippet.ts_world_rgb_camera().ok_or_else(|| {
            SnippetError::Request("the voxel grid is anchored at the RGB camera: no RGB".into())
        })?;
        let last = cams
            .last()
            .ok_or_else(|| SnippetError::Request("empty snippet".into()))?;
        Ok(Self::new(voxel_pose(last)?, cfg))
    }

    /// The same grid turned by `yaw` (rad) about its own z axis through its origin (the anchor
    /// camera's centre); this is what varies the boxes' yaws in the voxel frame.
    pub fn rotated_about_z(&self, yaw: f64) -> Self {
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).into_inner();
        Self {
            t_world_voxel: self.t_world_voxel.compose(&PoseTw {
                r: rz,
                t: Vector3::zeros(),
            }),
            ..*self
        }
    }

    /// Voxel side lengths along x, y, z (m).
    pub fn voxel_m(&self) -> [f64; 3] {
        let e = self.extent;
        let [d, h, w] = self.dims_dhw;
        [
            (e[1] - e[0]) / w as f64,
            (e[3] - e[2]) / h as f64,
            (e[5] - e[4]) / d as f64,
        ]
    }

    /// Number of voxels.
    pub fn num_voxels(&self) -> usize {
        self.dims_dhw.iter().product()
    }

    /// `(d, h, w)` of the voxel containing a voxel-frame point (`floor((p - min) / voxel_m)`,
    /// the lifter's binning); None outside the grid or for NaN.
    pub fn voxel_of(&self, p: &Vector3<f64>) -> Option<[usize; 3]> {
        let e = self.extent;
        let vm = self.voxel_m();
        let [nd, nh, nw] = self.dims_dhw;
        let g = [
            ((p.z - e[4]) / vm[2]).floor(),
            ((p.y - e[2]) / vm[1]).floor(),
            ((p.x - e[0]) / vm[0]).floor(),
        ];
        let inside = |v: f64, n: usize| v >= 0.0 && v < n as f64;
        (inside(g[0], nd) && inside(g[1], nh) && inside(g[2], nw))
            .then(|| [g[0] as usize, g[1] as usize, g[2] as usize])
    }

    /// Flat index `d*H*W + h*W + w`.
    pub fn flat(&self, [d, h, w]: [usize; 3]) -> usize {
        (d * self.dims_dhw[1] + h) * self.dims_dhw[2] + w
    }

    /// Centre of a voxel in the voxel frame (m).
    pub fn centre(&self, [d, h, w]: [usize; 3]) -> Vector3<f64> {
        let e = self.extent;
        let vm = self.voxel_m();
        Vector3::new(
            e[0] + (w as f64 + 0.5) * vm[0],
            e[2] + (h as f64 + 0.5) * vm[1],
            e[4] + (d as f64 + 0.5) * vm[2],
        )
    }
}
