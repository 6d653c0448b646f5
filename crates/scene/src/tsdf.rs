//! TSDF fusion of depth frames (KinectFusion / 3DMatch running average) on the block grid.
//!
//! Per frame: blocks within the truncation band of the observed surface are found by walking
//! each pixel's ray segment [r - trunc, r + trunc] through the block grid, then every voxel of
//! those blocks is projected into the image (f32 Fisheye624 or pinhole), the nearest pixel's depth
//! gives `sdf = depth - distance` (along the ray for ray-distance depth, along z for z-depth),
//! voxels with `sdf < -trunc` are skipped and the others average `min(sdf, trunc)` with weight 1.
//! Unprojected pixel rays are computed once per calibration.

use std::collections::{BTreeSet, HashSet};

use nalgebra::{Point3, Vector2, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use egovox_geom::{CameraCalibration, CameraModelKind, Se3};

use crate::error::SceneError;
use crate::grid::{BLOCK_SIDE, BlockGrid, BlockKey, IntBuildHasher, MAX_BLOCK_INDEX, local_index};
use crate::mcubes::{Inside, McParams, McVoxel, marching_cubes};
use crate::mesh::Mesh;

/// What a depth value measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DepthKind {
    /// Distance from the camera centre along the pixel's ray (Aria / ASE ground-truth depth).
    RayDistance,
    /// Distance along the optical axis (ADT depth, pinhole RGB-D sensors).
    ZDepth,
}

/// One TSDF voxel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TsdfVoxel {
    /// Truncated signed distance (m), positive in front of the surface, in [-trunc, trunc].
    pub sdf: f32,
    /// Number of observations (capped at `max_weight`).
    pub weight: f32,
}

impl McVoxel for TsdfVoxel {
    fn value(&self) -> f32 {
        self.sdf
    }
    fn weight(&self) -> f32 {
        self.weight
    }
}

/// Settings of [`TsdfFusion`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TsdfConfig {
    /// Voxel size (m).
    pub voxel_m: f64,
    /// Truncation distance (m); also the half-width of the band in which blocks are allocated.
    pub truncation_m: f64,
    /// World position of the lower corner of voxel (0, 0, 0).
    pub origin: [f64; 3],
    /// Depths below this are ignored (m).
    pub min_depth_m: f32,
    /// Depths above this are ignored (m).
    pub max_depth_m: f32,
    /// Cap on the per-voxel weight (a moving average beyond it).
    pub max_weight: f32,
    /// Minimum observations of every corner of a meshed cube (2).
    pub mesh_min_weight: f32,
    /// Every n-th pixel (in x and y) is walked to find blocks; 1 = all pixels.
    pub alloc_pixel_stride: usize,
}

impl Default for TsdfConfig {
    fn default() -> Self {
        Self {
            voxel_m: 0.04,
            truncation_m: 0.12,
            origin: [0.0; 3],
            min_depth_m: 0.05,
            max_depth_m: 10.0,
            max_weight: 1000.0,
            mesh_min_weight: 2.0,
            alloc_pixel_stride: 1,
        }
    }
}

/// What one integration did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IntegrateStats {
    /// Pixels with a usable depth.
    pub valid_pixels: usize,
    /// Blocks within the truncation band of this frame.
    pub touched_blocks: usize,
    /// Blocks allocated by this frame.
    pub new_blocks: usize,
    /// Voxels that received an observation.
    pub updated_voxels: usize,
}

/// Unit viewing rays of every pixel of a camera (camera frame), computed once.
#[derive(Debug, Clone)]
pub struct CameraRays {
    calib: CameraCalibration,
    /// Unit ray per pixel, row-major; NaN for pixels outside the valid area.
    pub rays: Vec<[f32; 3]>,
}

impl CameraRays {
    /// Unprojects the centre of every pixel (f64 Newton, then normalised to f32).
    pub fn new(calib: &CameraCalibration) -> Self {
        let (w, h) = (calib.width as usize, calib.height as usize);
        let rays = (0..w * h)
            .into_par_iter()
            .map(|i| {
                let px = Vector2::new((i % w) as f64, (i / w) as f64);
                match calib.unproject(&px) {
                    Some(r) if r.iter().all(|v| v.is_finite()) => {
                        let n = r.normalize();
                        [n.x as f32, n.y as f32, n.z as f32]
                    }
                    _ => [f32::NAN; 3],
                }
            })
            .collect();
        Self {
            calib: calib.clone(),
            rays,
        }
    }

    /// The calibration these rays belong to.
    pub fn calibration(&self) -> &CameraCalibration {
        &self.calib
    }
}

/// f32 projection with precomputed parameters and the validity rules of `CameraCalibration::project`.
#[derive(Debug, Clone)]
struct Projector {
    fisheye: bool,
    p: [f32; 15],
    width: f32,
    height: f32,
    centre: [f32; 2],
    radius2: f32,
    tan_max2: f32,
}

impl Projector {
    fn new(c: &CameraCalibration) -> Self {
        let mut p = [0f32; 15];
        for (d, s) in p.iter_mut().zip(&c.params) {
            *d = *s as f32;
        }
        let pp = c.principal_point();
        let tan_max2 = if c.max_solid_angle > 0.0 && c.max_solid_angle < std::f64::consts::FRAC_PI_2
        {
            (c.max_solid_angle.tan().powi(2)) as f32
        } else {
            f32::INFINITY
        };
        Self {
            fisheye: c.kind == CameraModelKind::Fisheye624,
            p,
            width: c.width as f32,
            height: c.height as f32,
            centre: [pp.x as f32, pp.y as f32],
            radius2: if c.valid_radius > 0.0 {
                (c.valid_radius * c.valid_radius) as f32
            } else {
                f32::INFINITY
            },
            tan_max2,
        }
    }

    /// Scalar projection, the reference the row version is tested against.
    #[cfg(test)]
    fn project(&self, x: f32, y: f32, z: f32) -> Option<[f32; 2]> {
        if z.is_nan() || z <= 0.0 {
            return None;
        }
        let (a, b) = (x / z, y / z);
        let r2 = a * a + b * b;
        if r2 > self.tan_max2 {
            return None;
        }
        let p = &self.p;
        let (u, v) = if self.fisheye {
            let r = r2.sqrt();
            let th = atan_nonneg(r);
            let t2 = th * th;
            let radial = 1.0
                + t2 * (p[3] + t2 * (p[4] + t2 * (p[5] + t2 * (p[6] + t2 * (p[7] + t2 * p[8])))));
            let s = if r < 1e-6 { radial } else { radial * th / r };
            let (xr, yr) = (s * a, s * b);
            let rd2 = xr * xr + yr * yr;
            let u = xr
                + (2.0 * xr * xr + rd2) * p[9]
                + 2.0 * xr * yr * p[10]
                + p[11] * rd2
                + p[12] * rd2 * rd2;
            let v = yr
                + (2.0 * yr * yr + rd2) * p[10]
                + 2.0 * xr * yr * p[9]
                + p[13] * rd2
                + p[14] * rd2 * rd2;
            (p[0] * u + p[1], p[0] * v + p[2])
        } else {
            (p[0] * a + p[2], p[1] * b + p[3])
        };
        let inside = u >= -0.5 && u <= self.width - 0.5 && v >= -0.5 && v <= self.height - 0.5;
        let (du, dv) = (u - self.centre[0], v - self.centre[1]);
        (inside && du * du + dv * dv <= self.radius2).then_some([u, v])
    }
}

impl Projector {
    /// Projects 8 camera-frame points at once without branches (so the loop vectorises); lanes
    /// that fail a validity rule of [`Projector::project`] get `valid[i] = false`.
    #[inline]
    fn project_row(
        &self,
        pts: &[[f32; 3]; BLOCK_SIDE],
        uv: &mut [[f32; 2]; BLOCK_SIDE],
        valid: &mut [bool; BLOCK_SIDE],
    ) {
        let p = &self.p;
        for i in 0..BLOCK_SIDE {
            let [x, y, z] = pts[i];
            let front = z > 0.0;
            let inv_z = 1.0 / if front { z } else { 1.0 };
            let (a, b) = (x * inv_z, y * inv_z);
            let r2 = a * a + b * b;
            let (u, v) = if self.fisheye {
                let r = r2.sqrt();
                let th = atan_nonneg(r);
                let t2 = th * th;
                let radial = 1.0
                    + t2 * (p[3]
                        + t2 * (p[4] + t2 * (p[5] + t2 * (p[6] + t2 * (p[7] + t2 * p[8])))));
                let s = if r < 1e-6 { radial } else { radial * th / r };
                let (xr, yr) = (s * a, s * b);
                let rd2 = xr * xr + yr * yr;
                let u = xr
                    + (2.0 * xr * xr + rd2) * p[9]
                    + 2.0 * xr * yr * p[10]
                    + p[11] * rd2
                    + p[12] * rd2 * rd2;
                let v = yr
                    + (2.0 * yr * yr + rd2) * p[10]
                    + 2.0 * xr * yr * p[9]
                    + p[13] * rd2
                    + p[14] * rd2 * rd2;
                (p[0] * u + p[1], p[0] * v + p[2])
            } else {
                (p[0] * a + p[2], p[1] * b + p[3])
            };
            let (du, dv) = (u - self.centre[0], v - self.centre[1]);
            valid[i] = front
                & (r2 <= self.tan_max2)
                & (u >= -0.5)
                & (u <= self.width - 0.5)
                & (v >= -0.5)
                & (v <= self.height - 0.5)
                & (du * du + dv * dv <= self.radius2);
            uv[i] = [u, v];
        }
    }
}

/// atan for r >= 0 (Abramowitz & Stegun 4.4.49 on [0, 1], atan(r) = pi/2 - atan(1/r) above);
/// within 1e-6 rad of `f32::atan`, several times cheaper on the per-voxel path.
#[inline]
fn atan_nonneg(r: f32) -> f32 {
    let (x, flip) = if r > 1.0 { (1.0 / r, true) } else { (r, false) };
    let x2 = x * x;
    let p = x
        * (0.999_999_3
            + x2 * (-0.333_298_56
                + x2 * (0.199_465_36
                    + x2 * (-0.139_085_34
                        + x2 * (0.096_420_04
                            + x2 * (-0.055_909_886
                                + x2 * (0.021_861_23 + x2 * -0.004_054_058)))))));
    if flip {
        std::f32::consts::FRAC_PI_2 - p
    } else {
        p
    }
}

/// TSDF volume fused from depth frames.
#[derive(Clone)]
pub struct TsdfFusion {
    config: TsdfConfig,
    grid: BlockGrid<TsdfVoxel>,
    rays: Option<CameraRays>,
    /// Blocks written since the last [`TsdfFusion::take_touched`].
    touched: BTreeSet<BlockKey>,
}

impl TsdfFusion {
    /// An empty volume.
    pub fn new(config: TsdfConfig) -> Result<Self, SceneError> {
        if !(config.truncation_m.is_finite() && config.truncation_m > 0.0) {
            return Err(SceneError::Config {
                what: "TSDF truncation_m",
                reason: format!("must be positive and finite, got {}", config.truncation_m),
            });
        }
        if config.max_weight.is_nan() || config.max_weight < 1.0 || config.alloc_pixel_stride == 0 {
            return Err(SceneError::Config {
                what: "TSDF max_weight / alloc_pixel_stride",
                reason: format!(
                    "need max_weight >= 1 and stride >= 1, got {} and {}",
                    config.max_weight, config.alloc_pixel_stride
                ),
            });
        }
        let empty = TsdfVoxel {
            sdf: config.truncation_m as f32,
            weight: 0.0,
        };
        let grid = BlockGrid::new(config.voxel_m, Vector3::from(config.origin), empty)?;
        Ok(Self {
            config,
            grid,
            rays: None,
            touched: BTreeSet::new(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &TsdfConfig {
        &self.config
    }

    /// The fused grid.
    pub fn grid(&self) -> &BlockGrid<TsdfVoxel> {
        &self.grid
    }

    /// Integrates a depth image in millimetres (u16, 0 = no depth), row-major, camera-sized.
    pub fn integrate_mm(
        &mut self,
        depth_mm: &[u16],
        kind: DepthKind,
        calib: &CameraCalibration,
        t_world_camera: &Se3,
    ) -> Result<IntegrateStats, SceneError> {
        let depth_m: Vec<f32> = depth_mm.iter().map(|&d| f32::from(d) * 1e-3).collect();
        self.integrate(&depth_m, kind, calib, t_world_camera)
    }

    /// Integrates a depth image in metres (row-major, `calib.width * calib.height` values; values
    /// outside [min_depth_m, max_depth_m] or non-finite mean no depth). `t_world_camera` is the
    /// pose of the camera (T_world_device * T_device_camera).
    pub fn integrate(
        &mut self,
        depth_m: &[f32],
        kind: DepthKind,
        calib: &CameraCalibration,
        t_world_camera: &Se3,
    ) -> Result<IntegrateStats, SceneError> {
        let (w, h) = (calib.width as usize, calib.height as usize);
        if depth_m.len() != w * h {
            return Err(SceneError::DepthSize {
                label: calib.label.clone(),
                width: calib.width,
                height: calib.height,
                got: depth_m.len(),
            });
        }
        // A pose from a message can put the camera anywhere; block keys must stay indexable.
        let limit_m = f64::from(MAX_BLOCK_INDEX) * self.grid.voxel_m() * BLOCK_SIDE as f64;
        let c = t_world_camera.translation.vector - self.grid.origin();
        if !c.iter().all(|v| v.abs() < limit_m) {
            let p = t_world_camera.translation.vector;
            return Err(SceneError::CameraOutOfRange {
                label: calib.label.clone(),
                position: [p.x, p.y, p.z],
                voxel_m: self.grid.voxel_m(),
                limit_m,
            });
        }
        if self.rays.as_ref().is_none_or(|r| r.calibration() != calib) {
            self.rays = Some(CameraRays::new(calib));
        }
        let mut stats = IntegrateStats::default();
        let keys = match &self.rays {
            Some(rays) => self.touched_blocks(depth_m, kind, rays, t_world_camera, &mut stats),
            None => Vec::new(),
        };
        stats.touched_blocks = keys.len();
        // Blocks leave the map while they are updated in parallel, then go back.
        let empty = self.grid.empty_value();
        let mut work = Vec::with_capacity(keys.len());
        for k in &keys {
            let block = self.grid.take_block(k).unwrap_or_else(|| {
                stats.new_blocks += 1;
                Box::new([empty; crate::grid::BLOCK_VOXELS])
            });
            work.push((*k, block));
        }
        let frame = FrameView {
            depth: depth_m,
            width: w,
            kind,
            proj: Projector::new(calib),
            t_camera_world: t_world_camera.inverse(),
            h: self.grid.voxel_m(),
            origin: self.grid.origin(),
            trunc: self.config.truncation_m as f32,
            min_d: self.config.min_depth_m,
            max_d: self.config.max_depth_m,
            max_w: self.config.max_weight,
        };
        stats.updated_voxels = work
            .par_iter_mut()
            .map(|(key, block)| frame.integrate_block(*key, block))
            .sum();
        for (k, b) in work {
            self.grid.put_block(k, b);
        }
        self.touched.extend(keys.iter().copied());
        tracing::debug!(
            valid_pixels = stats.valid_pixels,
            touched = stats.touched_blocks,
            new_blocks = stats.new_blocks,
            updated = stats.updated_voxels,
            "integrated depth frame"
        );
        Ok(stats)
    }

    /// Keys (sorted) of the blocks crossed by the truncation band of every usable pixel.
    fn touched_blocks(
        &self,
        depth_m: &[f32],
        kind: DepthKind,
        rays: &CameraRays,
        t_world_camera: &Se3,
        stats: &mut IntegrateStats,
    ) -> Vec<BlockKey> {
        let (w, h) = (rays.calib.width as usize, rays.calib.height as usize);
        let stride = self.config.alloc_pixel_stride;
        let rot = t_world_camera.rotation.to_rotation_matrix().into_inner();
        let centre = t_world_camera.translation.vector;
        let block_m = self.grid.voxel_m() * BLOCK_SIDE as f64;
        let origin = self.grid.origin();
        let q0 = ((centre - origin) / block_m).map(|v| v as f32);
        let trunc = self.config.truncation_m as f32;
        let inv_block = (1.0 / block_m) as f32;
        let r32 = rot.map(|v| v as f32);
        let mut set: HashSet<BlockKey, IntBuildHasher> = HashSet::default();
        let mut last = None;
        for v in (0..h).step_by(stride) {
            for u in (0..w).step_by(stride) {
                let i = v * w + u;
                let d = depth_m[i];
                let ray = rays.rays[i];
                if !(d >= self.config.min_depth_m && d <= self.config.max_depth_m)
                    || ray[0].is_nan()
                {
                    continue;
                }
                stats.valid_pixels += 1;
                let r = match kind {
                    DepthKind::RayDistance => d,
                    DepthKind::ZDepth => d / ray[2],
                };
                let dw = r32 * Vector3::new(ray[0], ray[1], ray[2]);
                let t0 = (r - trunc).max(0.0) * inv_block;
                let t1 = (r + trunc) * inv_block;
                let (a, b) = (q0 + dw * t0, q0 + dw * t1);
                // Depth that reaches past the indexable blocks (huge max_depth_m) is dropped.
                if !a
                    .iter()
                    .chain(b.iter())
                    .all(|v| v.abs() < PIXEL_REACH_BLOCKS)
                {
                    continue;
                }
                let (ka, kb) = (cell_of(&a), cell_of(&b));
                if ka == kb {
                    // Most bands lie in one block, the same as the previous pixel's: skip the hash.
                    if last != Some(ka) {
                        set.insert(ka);
                        last = Some(ka);
                    }
                } else {
                    walk_blocks(a, b, &mut set);
                    last = None;
                }
            }
        }
        let mut keys: Vec<BlockKey> = set.into_iter().collect();
        keys.sort_unstable();
        keys
    }

    /// The blocks written since the last call (sorted), for an [`crate::IncrementalMesher`].
    pub fn take_touched(&mut self) -> Vec<BlockKey> {
        std::mem::take(&mut self.touched).into_iter().collect()
    }

    /// Marching-cubes settings of the zero level set (corners with >= `mesh_min_weight`
    /// observations).
    pub fn mesh_params(&self) -> McParams {
        McParams {
            iso: 0.0,
            min_weight: self.config.mesh_min_weight,
            inside: Inside::Below,
        }
    }

    /// Triangle mesh of the zero level set.
    pub fn mesh(&self) -> Mesh {
        marching_cubes(&self.grid, &self.mesh_params())
    }

    /// Interpolation-free read of the voxel containing a world point.
    pub fn voxel_at(&self, p: &Point3<f64>) -> Option<TsdfVoxel> {
        self.grid
            .voxel_of(p)
            .and_then(|v| self.grid.voxel(v).copied())
    }
}

/// How far (block units, f32) a depth band may lie from the grid origin: below
/// [`MAX_BLOCK_INDEX`] by more than the f32 spacing there, so a neighbour key still fits.
const PIXEL_REACH_BLOCKS: f32 = (MAX_BLOCK_INDEX - 64) as f32;

/// The block cell containing a point in block units.
#[inline]
fn cell_of(p: &Vector3<f32>) -> BlockKey {
    BlockKey::new(p.x.floor() as i32, p.y.floor() as i32, p.z.floor() as i32)
}

/// Adds every block cell crossed by the segment a -> b (block units) to `set` (3D DDA).
fn walk_blocks(a: Vector3<f32>, b: Vector3<f32>, set: &mut HashSet<BlockKey, IntBuildHasher>) {
    let mut cell = [a.x.floor() as i32, a.y.floor() as i32, a.z.floor() as i32];
    let end = [b.x.floor() as i32, b.y.floor() as i32, b.z.floor() as i32];
    let d = b - a;
    let mut step = [0i32; 3];
    let mut t_max = [f32::INFINITY; 3];
    let mut t_delta = [f32::INFINITY; 3];
    for k in 0..3 {
        if d[k] > 0.0 {
            step[k] = 1;
            t_max[k] = ((cell[k] + 1) as f32 - a[k]) / d[k];
            t_delta[k] = 1.0 / d[k];
        } else if d[k] < 0.0 {
            step[k] = -1;
            t_max[k] = (cell[k] as f32 - a[k]) / d[k];
            t_delta[k] = -1.0 / d[k];
        }
    }
    set.insert(BlockKey::new(cell[0], cell[1], cell[2]));
    // A segment crosses at most |end - start| cells per axis; the bound guards against rounding.
    let bound = (0..3).map(|k| (end[k] - cell[k]).abs()).sum::<i32>() + 3;
    for _ in 0..bound {
        if cell == end {
            break;
        }
        let k = if t_max[0] <= t_max[1] && t_max[0] <= t_max[2] {
            0
        } else if t_max[1] <= t_max[2] {
            1
        } else {
            2
        };
        if t_max[k] > 1.0 {
            break;
        }
        cell[k] += step[k];
        t_max[k] += t_delta[k];
        set.insert(BlockKey::new(cell[0], cell[1], cell[2]));
    }
}

/// Everything one block update needs from the frame.
struct FrameView<'a> {
    depth: &'a [f32],
    width: usize,
    kind: DepthKind,
    proj: Projector,
    t_camera_world: Se3,
    h: f64,
    origin: Vector3<f64>,
    trunc: f32,
    min_d: f32,
    max_d: f32,
    max_w: f32,
}

impl FrameView<'_> {
    fn integrate_block(&self, key: BlockKey, block: &mut crate::grid::Block<TsdfVoxel>) -> usize {
        let first = key.first_voxel();
        let p0 = Point3::from(
            self.origin
                + Vector3::new(
                    f64::from(first[0]) + 0.5,
                    f64::from(first[1]) + 0.5,
                    f64::from(first[2]) + 0.5,
                ) * self.h,
        );
        let c0 = self
            .t_camera_world
            .transform_point(&p0)
            .coords
            .map(|v| v as f32);
        let r = self
            .t_camera_world
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .map(|v| (v * self.h) as f32);
        let (sx, sy, sz) = (
            r.column(0).into_owned(),
            r.column(1).into_owned(),
            r.column(2).into_owned(),
        );
        let mut updated = 0;
        let mut pts = [[0.0f32; 3]; BLOCK_SIDE];
        let mut uv = [[0.0f32; 2]; BLOCK_SIDE];
        let mut valid = [false; BLOCK_SIDE];
        for lz in 0..BLOCK_SIDE {
            for ly in 0..BLOCK_SIDE {
                let row = c0 + sy * ly as f32 + sz * lz as f32;
                for (lx, p) in pts.iter_mut().enumerate() {
                    let pc = row + sx * lx as f32;
                    *p = [pc.x, pc.y, pc.z];
                }
                self.proj.project_row(&pts, &mut uv, &mut valid);
                for lx in 0..BLOCK_SIDE {
                    if !valid[lx] {
                        continue;
                    }
                    let [u, v] = uv[lx];
                    // Pixel centres are at integers; [-0.5, W - 0.5] is inside.
                    let ui = ((u + 0.5) as usize).min(self.width - 1);
                    let vi = (v + 0.5) as usize;
                    let Some(&d) = self.depth.get(vi * self.width + ui) else {
                        continue;
                    };
                    if !(d >= self.min_d && d <= self.max_d) {
                        continue;
                    }
                    let [x, y, z] = pts[lx];
                    let dist = match self.kind {
                        DepthKind::RayDistance => (x * x + y * y + z * z).sqrt(),
                        DepthKind::ZDepth => z,
                    };
                    let sdf = d - dist;
                    if sdf < -self.trunc {
                        continue;
                    }
                    let obs = sdf.min(self.trunc);
                    let vox = &mut block[local_index(lx, ly, lz)];
                    let w = vox.weight;
                    vox.sdf = (vox.sdf * w + obs) / (w + 1.0);
                    vox.weight = (w + 1.0).min(self.max_w);
                    updated += 1;
                }
            }
        }
        updated
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::BoxRoom;
    use egovox_geom::aria::ase_rgb_704;
    use rand::{Rng, SeedableRng};

    fn camera() -> CameraCalibration {
        ase_rgb_704().rescale(240.0 / 704.0)
    }

    /// Found by the proto_decode fuzz target: a 4x4 pinhole with fx = 2.2e-308 has rays with
    /// z = 0, so z-depth became infinite, the band's block keys saturated to i32::MIN and
    /// `first_voxel` overflowed. Depth beyond the indexable blocks is dropped; a camera placed
    /// beyond them is an error.
    #[test]
    fn depth_beyond_the_grid_is_not_integrated() {
        let calib = CameraCalibration::new(
            "camera-rgb",
            CameraModelKind::Linear,
            vec![
                2.225_073_858_507_201_4e-308,
                1.610_287_192_474_268_2e-231,
                8.896_277_978_750_902e-169,
                1.099_516_454_584_911_3e-308,
            ],
            4,
            4,
            0.0,
            0.0,
            Se3::identity(),
            "seed",
        )
        .unwrap();
        let mm = [
            500, 510, 522, 2322, 540, 550, 561, 570, 580, 514, 27726, 22626, 514, 630, 640, 650,
        ];
        let mut f = TsdfFusion::new(TsdfConfig::default()).unwrap();
        let st = f
            .integrate_mm(&mm, DepthKind::ZDepth, &calib, &Se3::identity())
            .unwrap();
        assert_eq!((st.touched_blocks, f.grid().num_blocks()), (0, 0));
        let far = Se3::from_parts(
            nalgebra::Translation3::new(1e30, 0.0, -3.0),
            nalgebra::UnitQuaternion::identity(),
        );
        let e = f
            .integrate_mm(&[1000; 16], DepthKind::ZDepth, &camera_4x4(), &far)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("1.000e30") && e.contains("from the grid origin"),
            "{e}"
        );
        // Just inside the reach it integrates.
        let limit = f64::from(MAX_BLOCK_INDEX) * f.grid().voxel_m() * BLOCK_SIDE as f64;
        let edge = Se3::from_parts(
            nalgebra::Translation3::new(limit - 1.0, 0.0, 0.0),
            nalgebra::UnitQuaternion::identity(),
        );
        f.integrate_mm(&[1000; 16], DepthKind::ZDepth, &camera_4x4(), &edge)
            .unwrap();
        let _ = f.mesh();
    }

    fn camera_4x4() -> CameraCalibration {
        let p = vec![2.0, 2.0, 1.5, 1.5];
        CameraCalibration::new(
            "c",
            CameraModelKind::Linear,
            p,
            4,
            4,
            0.0,
            0.0,
            Se3::identity(),
            "",
        )
        .unwrap()
    }

    #[test]
    fn fast_atan_is_accurate() {
        let worst = (0..200_000)
            .map(|i| {
                let r = i as f32 * 1e-4;
                (atan_nonneg(r) - r.atan()).abs()
            })
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "max error {worst}");
    }

    #[test]
    fn f32_projector_agrees_with_geom() {
        let c = camera();
        let proj = Projector::new(&c);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut both = 0;
        for _ in 0..20000 {
            let p = [
                rng.random_range(-3.0f32..3.0),
                rng.random_range(-3.0f32..3.0),
                rng.random_range(-0.5f32..3.0),
            ];
            let a = proj.project(p[0], p[1], p[2]);
            let b = c.project_f32(p);
            match (a, b) {
                (Some(a), Some(b)) => {
                    assert!((a[0] - b[0]).abs() < 2e-3 && (a[1] - b[1]).abs() < 2e-3);
                    both += 1;
                }
                (None, None) => {}
                // Only within rounding of a validity boundary.
                (a, b) => {
                    let q = a.or(b).unwrap_or([0.0; 2]);
                    let pp = c.principal_point();
                    let r = ((f64::from(q[0]) - pp.x).hypot(f64::from(q[1]) - pp.y)
                        - c.valid_radius)
                        .abs();
                    let ang = (f64::from(p[0])
                        .hypot(f64::from(p[1]))
                        .atan2(f64::from(p[2]))
                        - 1.0)
                        .abs();
                    assert!(r < 1e-2 || ang < 1e-5, "verdicts differ at {p:?}");
                }
            }
        }
        assert!(both > 3000);
    }

    #[test]
    fn row_projection_matches_scalar() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for c in [camera(), crate::bench::pinhole_240()] {
            let proj = Projector::new(&c);
            for _ in 0..2000 {
                let pts: [[f32; 3]; BLOCK_SIDE] = std::array::from_fn(|_| {
                    [
                        rng.random_range(-3.0..3.0),
                        rng.random_range(-3.0..3.0),
                        rng.random_range(-1.0..3.0),
                    ]
                });
                let (mut uv, mut ok) = ([[0.0; 2]; BLOCK_SIDE], [false; BLOCK_SIDE]);
                proj.project_row(&pts, &mut uv, &mut ok);
                for i in 0..BLOCK_SIDE {
                    let s = proj.project(pts[i][0], pts[i][1], pts[i][2]);
                    assert_eq!(s.is_some(), ok[i], "{:?}", pts[i]);
                    if let Some(s) = s {
                        assert!((s[0] - uv[i][0]).abs() < 1e-3 && (s[1] - uv[i][1]).abs() < 1e-3);
                    }
                }
            }
        }
    }

    #[test]
    fn block_walk_covers_the_segment() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..500 {
            let a = Vector3::new(
                rng.random_range(-3.0f32..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            let b = a + Vector3::new(
                rng.random_range(-2.0f32..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
            );
            let mut set = HashSet::default();
            walk_blocks(a, b, &mut set);
            let mut dense = HashSet::<BlockKey, IntBuildHasher>::default();
            for k in 0..=2000 {
                let p = a + (b - a) * (k as f32 / 2000.0);
                dense.insert(BlockKey::new(
                    p.x.floor() as i32,
                    p.y.floor() as i32,
                    p.z.floor() as i32,
                ));
            }
            assert!(dense.is_subset(&set), "walk missed a block");
            // 4 cells at most beyond the ones a dense sampling sees (corner grazes).
            assert!(set.len() <= dense.len() + 4);
        }
    }

    fn fuse_room(kind: DepthKind, frames: usize) -> (TsdfFusion, BoxRoom) {
        let calib = camera();
        let scene = BoxRoom::ase_like();
        let rays = CameraRays::new(&calib);
        let mut f = TsdfFusion::new(TsdfConfig {
            voxel_m: 0.03,
            truncation_m: 0.09,
            ..TsdfConfig::default()
        })
        .unwrap();
        for pose in scene.orbit_poses(frames) {
            let depth = scene.render(&rays, &pose, kind);
            let st = f.integrate(&depth, kind, &calib, &pose).unwrap();
            assert!(st.valid_pixels > 20000 && st.updated_voxels > 0);
        }
        (f, scene)
    }

    fn accuracy(m: &Mesh, scene: &BoxRoom) -> (f64, f64) {
        let mut d: Vec<f64> = m
            .vertices
            .iter()
            .map(|v| {
                scene.surface_distance(&Point3::new(
                    f64::from(v[0]),
                    f64::from(v[1]),
                    f64::from(v[2]),
                ))
            })
            .collect();
        d.sort_by(f64::total_cmp);
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        (mean, d[d.len() * 95 / 100])
    }

    #[test]
    fn box_room_mesh_is_accurate_ray_distance() {
        let (f, scene) = fuse_room(DepthKind::RayDistance, 24);
        let m = f.mesh();
        assert!(m.num_triangles() > 10000);
        let (mean, p95) = accuracy(&m, &scene);
        assert!(mean < 0.02, "mean accuracy {mean} m");
        assert!(p95 < 0.04, "95th percentile {p95} m");
        // Sparse: every block lies near a surface (truncation + block diagonal).
        let reach = f.config().truncation_m + 0.03 * 8.0 * 3f64.sqrt();
        for (k, _) in f.grid().iter_sorted() {
            let c = f.grid().voxel_center(k.first_voxel().map(|v| v + 4));
            assert!(
                scene.surface_distance(&c) < reach,
                "block {k:?} far from surfaces"
            );
        }
    }

    #[test]
    fn box_room_mesh_is_accurate_z_depth() {
        let (f, scene) = fuse_room(DepthKind::ZDepth, 12);
        let (mean, _) = accuracy(&f.mesh(), &scene);
        assert!(mean < 0.02, "mean accuracy {mean} m");
    }

    #[test]
    fn mm_input_and_size_errors() {
        let calib = camera();
        let scene = BoxRoom::ase_like();
        let rays = CameraRays::new(&calib);
        let pose = scene.orbit_poses(4)[1];
        let depth = scene.render(&rays, &pose, DepthKind::RayDistance);
        let mm: Vec<u16> = depth.iter().map(|d| (d * 1000.0).round() as u16).collect();
        let mut a = TsdfFusion::new(TsdfConfig::default()).unwrap();
        let mut b = a.clone();
        let sa = a
            .integrate(&depth, DepthKind::RayDistance, &calib, &pose)
            .unwrap();
        let sb = b
            .integrate_mm(&mm, DepthKind::RayDistance, &calib, &pose)
            .unwrap();
        assert_eq!(sa.touched_blocks, sb.touched_blocks);
        assert!(sa.updated_voxels.abs_diff(sb.updated_voxels) * 100 < sa.updated_voxels);
        let e = a
            .integrate(&depth[1..], DepthKind::RayDistance, &calib, &pose)
            .unwrap_err()
            .to_string();
        assert!(e.contains("240x240") && e.contains("57599"), "{e}");
        assert!(
            TsdfFusion::new(TsdfConfig {
                truncation_m: 0.0,
                ..TsdfConfig::default()
            })
            .is_err()
        );
    }
}
