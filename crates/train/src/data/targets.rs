//! Dense EVL training targets on the voxel grid of a snippet.
//!
//! Inputs: a [`Snippet`] (visible GT boxes, RGB GT ray-distance depth, poses) and a
//! [`VoxelGrid`] (`T_world_voxel` = the lifter's `voxel_pose` of the last RGB camera, D x H x W
//! voxels over the extent). Outputs ([`Targets`]), laid out like the heads' outputs with the
//! flat index `d*H*W + h*W + w` and (D, H, W) = (z, y, x): centerness `(1, D, H, W)` (Gaussian
//! splats, 1 at each centre voxel), box regression `(7, D, H, W)` = sizes (m), offsets (m, centre
//! = voxel centre - offset), yaw (rad) + mask `(1, D, H, W)`, class ids `(D, H, W)` u32 + mask,
//! occupancy `(1, D, H, W)` (free 0, surface 0.5, occupied 1) + mask, and the GT boxes in the
//! voxel frame. Box yaw is reduced by the box symmetries as [`YawConvention`] says.

use std::f64::consts::{FRAC_PI_2, PI};
use std::sync::{Arc, Mutex};

use candle_core::{Device, Tensor};
use egovox_geom::{CameraCalibration, Obb, PoseTw, Se3};
use nalgebra::{Matrix3, Translation3, UnitQuaternion, Vector2, Vector3};
use rayon::prelude::*;

use super::DataError;
use egovox_evl::config::EvlConfig;
use egovox_evl::snippet::{Snippet, VoxelGrid};

/// How a box's yaw about the voxel z axis is reduced by its symmetries.
///
/// A box is unchanged by a half turn about its z axis, and a quarter turn equals the same box
/// with its x and y sizes swapped. The targets pick one representative of each box.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum YawConvention {
    /// `yaw` in `[-pi/4, pi/4]`, swapping the x and y sizes for each quarter turn removed: every
    /// box has one target, well inside the head's `1.6 * tanh` range.
    QuarterTurn,
    /// `yaw` in `[-pi/2, pi/2]`, sizes as given (only the half-turn symmetry is used).
    HalfTurn,
}

/// Settings of target building.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetConfig {
    /// Gaussian sigma of the centerness splat (voxels; released EVL `splat_sigma`).
    pub splat_sigma: f64,
    /// Box and class targets are set on voxels within this Chebyshev distance (voxels) of a box
    /// centre's voxel whose offsets the head can reach.
    pub box_radius: usize,
    /// Largest centre offset the head can express (m; released EVL: 2 * voxel_m).
    pub offset_max_m: f64,
    pub yaw: YawConvention,
    /// Every n-th pixel in u and v is cast for the occupancy target.
    pub pixel_stride: usize,
}

impl TargetConfig {
    /// Targets for a model config: its splat sigma and offset range, a 1-voxel box radius,
    /// [`YawConvention::QuarterTurn`] and every 2nd pixel.
    pub fn from_evl(cfg: &EvlConfig) -> Self {
        Self {
            splat_sigma: cfg.decoding.splat_sigma as f64,
            box_radius: 1,
            offset_max_m: 2.0 * cfg.voxel_m(),
            yaw: YawConvention::QuarterTurn,
            pixel_stride: 2,
        }
    }
}

/// A GT box in the voxel frame.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelBox {
    /// `T_voxel_object` (the scene's object frame) and sizes.
    pub obb: Obb,
    /// Centre in the voxel frame (m).
    pub centre: Vector3<f64>,
    /// Sizes of the yaw representative (m): x, y as [`YawConvention`] orders them, z up.
    pub size: Vector3<f64>,
    /// Yaw representative about the voxel z axis (rad).
    pub yaw: f64,
    /// Angle between the box's most vertical axis and voxel z (rad; 0 for gravity-aligned
    /// boxes, for which `size` + `yaw` describe the box exactly).
    pub tilt: f64,
    pub sem_id: u32,
    pub instance: i64,
    /// `(d, h, w)` of the voxel holding the centre; None when the centre is outside the grid.
    pub centre_voxel: Option<[usize; 3]>,
}

/// Dense targets of one snippet (CPU tensors, f32 unless noted).
#[derive(Debug, Clone)]
pub struct Targets {
    pub grid: VoxelGrid,
    /// `(1, D, H, W)` centerness in [0, 1].
    pub centerness: Tensor,
    /// `(7, D, H, W)`: size x, y, z (m), offset x, y, z (m), yaw (rad); 0 where unmasked.
    pub boxes: Tensor,
    /// `(1, D, H, W)` 1 where `boxes` holds a target.
    pub box_mask: Tensor,
    /// `(D, H, W)` u32 class ids (`sem_id`); 0 where unmasked.
    pub class_ids: Tensor,
    /// `(D, H, W)` 1 where `class_ids` holds a target (the box voxels).
    pub class_mask: Tensor,
    /// `(1, D, H, W)` occupancy: 0 free, 0.5 surface, 1 occupied (one voxel behind).
    pub occupancy: Tensor,
    /// `(1, D, H, W)` 1 where a ray observed the voxel.
    pub occupancy_mask: Tensor,
    /// The snippet's visible GT boxes in the voxel frame (also those centred outside the grid).
    pub voxel_boxes: Vec<VoxelBox>,
}

/// The yaw representative of a box rotation `r_voxel_object` with sizes `size`.
///
/// The object axis closest to voxel z becomes the box's z axis (sizes permuted with it, a
/// cyclic permutation so the frame stays right-handed, flipped to point up); yaw is the angle
/// of the new x axis in the voxel xy plane, then reduced by `conv`. Returns (yaw, sizes, tilt).
pub fn canonical_yaw_size(
    r_voxel_object: &Matrix3<f64>,
    size: &Vector3<f64>,
    conv: YawConvention,
) -> (f64, Vector3<f64>, f64) {
    let up = (0..3)
        .max_by(|&a, &b| {
            r_voxel_object[(2, a)]
                .abs()
                .total_cmp(&r_voxel_object[(2, b)].abs())
        })
        .unwrap_or(2);
    // cyclic order (i, j, up) keeps det = +1
    let (i, j) = ((up + 1) % 3, (up + 2) % 3);
    let mut x = r_voxel_object.column(i).into_owned();
    let mut z = r_voxel_object.column(up).into_owned();
    if z.z < 0.0 {
        // a half turn about the new y axis: flips x and z, sizes unchanged
        x = -x;
        z = -z;
    }
    let mut s = Vector3::new(size[i], size[j], size[up]);
    let tilt = z.z.clamp(-1.0, 1.0).acos();
    let mut yaw = x.y.atan2(x.x);
    match conv {
        YawConvention::HalfTurn => {
            yaw -= (yaw / PI).round() * PI;
        }
        YawConvention::QuarterTurn => {
            let m = (yaw / FRAC_PI_2).round();
            yaw -= m * FRAC_PI_2;
            if (m as i64).rem_euclid(2) == 1 {
                s.swap_rows(0, 1);
            }
        }
    }
    (yaw, s, tilt)
}

/// Unit camera-frame rays of every `stride`-th pixel of a calibration (those it unprojects).
#[derive(Debug, Clone)]
pub struct OccupancyRays {
    pub stride: usize,
    /// `(pixel index v*W + u, unit ray in the camera frame)`.
    pub rays: Vec<(u32, Vector3<f64>)>,
}

impl OccupancyRays {
    /// Unprojects the pixel centres `(u, v)` for `u, v` multiples of `stride`.
    pub fn new(cal: &CameraCalibration, stride: usize) -> Self {
        let stride = stride.max(1);
        let (w, h) = (cal.width as usize, cal.height as usize);
        let rays = (0..h)
            .step_by(stride)
            .flat_map(|v| (0..w).step_by(stride).map(move |u| (u, v)))
            .filter_map(|(u, v)| {
                let ray = cal.unproject(&Vector2::new(u as f64, v as f64))?;
                let n = ray.norm();
                (n.is_finite() && n > 0.0).then(|| ((v * w + u) as u32, ray / n))
            })
            .collect();
        Self { stride, rays }
    }
}

/// Occupancy codes while casting; merged with `max`, so surface > occupied > free.
const OCC_FREE: u8 = 1;
const OCC_OCCUPIED: u8 = 2;
const OCC_SURFACE: u8 = 3;

/// Builds [`Targets`]; keeps the unprojected rays of each calibration it has seen.
#[derive(Debug)]
pub struct TargetBuilder {
    pub cfg: TargetConfig,
    rays: Mutex<Vec<(CameraCalibration, Arc<OccupancyRays>)>>,
}

impl TargetBuilder {
    pub fn new(cfg: TargetConfig) -> Self {
        Self {
            cfg,
            rays: Mutex::new(Vec::new()),
        }
    }

    fn rays_for(&self, cal: &CameraCalibration) -> Arc<OccupancyRays> {
        let stride = self.cfg.pixel_stride.max(1);
        // A poisoned lock only means another thread panicked while pushing: the list is valid.
        let mut cache = self.rays.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, r)) = cache.iter().find(|(c, r)| c == cal && r.stride == stride) {
            return r.clone();
        }
        let r = Arc::new(OccupancyRays::new(cal, stride));
        cache.push((cal.clone(), r.clone()));
        r
    }

    /// The targets of a snippet on a grid (occupancy only where the snippet has depth).
    pub fn build(&self, snippet: &Snippet, grid: &VoxelGrid) -> Result<Targets, DataError> {
        let [nd, nh, nw] = grid.dims_dhw;
        let n = grid.num_voxels();
        if n == 0 {
            return Err(DataError::Request("empty voxel grid".into()));
        }
        let t_voxel_world = grid.t_world_voxel.inverse();
        let voxel_boxes = voxel_boxes(snippet, grid, &t_voxel_world, self.cfg.yaw);

        let (centerness, boxes, box_mask, class_ids) = self.box_targets(grid, &voxel_boxes);
        let occ = match (&snippet.depth, &snippet.rgb_calibration) {
            (Some(depth), Some(cal)) => {
                let cams = snippet
                    .ts_world_rgb_camera()
                    .ok_or_else(|| DataError::Request("no RGB camera".into()))?;
                self.occupancy_codes(grid, &t_voxel_world, depth, cal, &cams)?
            }
            _ => vec![0u8; n],
        };
        let occ_value: Vec<f32> = occ
            .iter()
            .map(|&c| match c {
                OCC_SURFACE => 0.5,
                OCC_OCCUPIED => 1.0,
                _ => 0.0,
            })
            .collect();
        let occ_mask: Vec<f32> = occ.iter().map(|&c| f32::from(c > 0)).collect();

        let dev = Device::Cpu;
        let shape1 = (1, nd, nh, nw);
        Ok(Targets {
            grid: *grid,
            centerness: Tensor::from_vec(centerness, shape1, &dev)?,
            boxes: Tensor::from_vec(boxes, (7, nd, nh, nw), &dev)?,
            class_mask: Tensor::from_vec(box_mask.clone(), (nd, nh, nw), &dev)?,
            box_mask: Tensor::from_vec(box_mask, shape1, &dev)?,
            class_ids: Tensor::from_vec(class_ids, (nd, nh, nw), &dev)?,
            occupancy: Tensor::from_vec(occ_value, shape1, &dev)?,
            occupancy_mask: Tensor::from_vec(occ_mask, shape1, &dev)?,
            voxel_boxes,
        })
    }

    /// Centerness, box regression (7 planes), box mask and class ids, flat.
    fn box_targets(
        &self,
        grid: &VoxelGrid,
        voxel_boxes: &[VoxelBox],
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<u32>) {
        let n = grid.num_voxels();
        let dims = grid.dims_dhw;
        let vm = grid.voxel_m();
        let mut cent = vec![0f32; n];
        let mut boxes = vec![0f32; 7 * n];
        let mut mask = vec![0f32; n];
        let mut class = vec![0u32; n];
        // squared distance (voxel units) of the box that owns each box voxel
        let mut owner_d2 = vec![f64::INFINITY; n];
        let sigma = self.cfg.splat_sigma;
        let splat_r = (3.0 * sigma).ceil() as i64;
        let box_r = self.cfg.box_radius as i64;
        let window = |c: [usize; 3], r: i64| {
            let lo_hi = move |k: usize| {
                let c = c[k] as i64;
                (
                    (c - r).max(0) as usize,
                    ((c + r).min(dims[k] as i64 - 1)) as usize,
                )
            };
            let (d0, d1) = lo_hi(0);
            let (h0, h1) = lo_hi(1);
            let (w0, w1) = lo_hi(2);
            (d0..=d1)
                .flat_map(move |d| (h0..=h1).flat_map(move |h| (w0..=w1).map(move |w| [d, h, w])))
        };
        for b in voxel_boxes {
            let Some(c) = b.centre_voxel else {
                continue;
            };
            for v in window(c, splat_r) {
                let d2: f64 = (0..3).map(|k| (v[k] as f64 - c[k] as f64).powi(2)).sum();
                let val = if sigma > 0.0 {
                    (-d2 / (2.0 * sigma * sigma)).exp()
                } else if d2 == 0.0 {
                    1.0
                } else {
                    0.0
                };
                let i = grid.flat(v);
                cent[i] = cent[i].max(val as f32);
            }
            for v in window(c, box_r) {
                let offset = grid.centre(v) - b.centre;
                let reachable = (0..3).all(|k| offset[k].abs() < self.cfg.offset_max_m);
                // nearest centre wins, in voxel units like the splat
                let d2: f64 = (0..3).map(|k| (offset[k] / vm[k]).powi(2)).sum();
                let i = grid.flat(v);
                if !reachable || d2 >= owner_d2[i] {
                    continue;
                }
                owner_d2[i] = d2;
                let vals = [
                    b.size.x, b.size.y, b.size.z, offset.x, offset.y, offset.z, b.yaw,
                ];
                for (ch, val) in vals.iter().enumerate() {
                    boxes[ch * n + i] = *val as f32;
                }
                mask[i] = 1.0;
                class[i] = b.sem_id;
            }
        }
        (cent, boxes, mask, class)
    }

    /// Per-voxel occupancy codes from the depth maps (0 = unobserved).
    fn occupancy_codes(
        &self,
        grid: &VoxelGrid,
        t_voxel_world: &PoseTw,
        depth: &Tensor,
        cal: &CameraCalibration,
        ts_world_cam: &[PoseTw],
    ) -> Result<Vec<u8>, DataError> {
        let (t, h, w) = depth.dims3()?;
        if (w, h) != (cal.width as usize, cal.height as usize) || t != ts_world_cam.len() {
            return Err(DataError::Request(format!(
                "depth is {t}x{h}x{w}, but the snippet has {} frames of {}x{} RGB",
                ts_world_cam.len(),
                cal.width,
                cal.height
            )));
        }
        let depth: Vec<f32> = depth.flatten_all()?.to_vec1()?;
        let rays = self.rays_for(cal);
        let n = grid.num_voxels();
        let caster = RayCaster::new(grid);
        let codes = ts_world_cam
            .par_iter()
            .enumerate()
            .fold(
                || vec![0u8; n],
                |mut acc, (k, t_wc)| {
                    let t_vc = t_voxel_world.compose(t_wc);
                    let map = &depth[k * h * w..(k + 1) * h * w];
                    for (px, ray) in &rays.rays {
                        let d = f64::from(map[*px as usize]);
                        if d > 0.0 && d.is_finite() {
                            caster.cast(&t_vc.t, &(t_vc.r * ray), d, &mut acc);
                        }
                    }
                    acc
                },
            )
            .reduce(
                || vec![0u8; n],
                |mut a, b| {
                    for (x, y) in a.iter_mut().zip(&b) {
                        *x = (*x).max(*y);
                    }
                    a
                },
            );
        Ok(codes)
    }
}

/// The snippet's visible GT boxes in the voxel frame of `grid` (also those centred outside it),
/// yaw representatives by [`YawConvention::QuarterTurn`].
pub fn voxel_boxes_of(snippet: &Snippet, grid: &VoxelGrid) -> Vec<VoxelBox> {
    voxel_boxes(
        snippet,
        grid,
        &grid.t_world_voxel.inverse(),
        YawConvention::QuarterTurn,
    )
}

fn voxel_boxes(
    snippet: &Snippet,
    grid: &VoxelGrid,
    t_voxel_world: &PoseTw,
    conv: YawConvention,
) -> Vec<VoxelBox> {
    let t_vw = Se3::from_parts(
        Translation3::from(t_voxel_world.t),
        UnitQuaternion::from_matrix(&t_voxel_world.r),
    );
    snippet
        .boxes
        .iter()
        .map(|b| {
            let t_vo = t_vw * b.obb.t_world_object;
            let centre = t_vo.translation.vector;
            let r = t_vo.rotation.to_rotation_matrix().into_inner();
            let (yaw, size, tilt) = canonical_yaw_size(&r, &b.obb.size, conv);
            VoxelBox {
                obb: Obb {
                    t_world_object: t_vo,
                    size: b.obb.size,
                },
                centre,
                size,
                yaw,
                tilt,
                sem_id: b.sem_id,
                instance: b.instance,
                centre_voxel: grid.voxel_of(&centre),
            }
        })
        .collect()
}

/// Voxel traversal of rays (Amanatides & Woo) in grid units.
struct RayCaster {
    /// Grid minimum and voxel size per axis x, y, z.
    min: [f64; 3],
    vm: [f64; 3],
    /// Voxels along x, y, z.
    n: [i64; 3],
    /// Flat-index strides along x, y, z.
    stride: [usize; 3],
}

impl RayCaster {
    fn new(grid: &VoxelGrid) -> Self {
        let e = grid.extent;
        let [nd, nh, nw] = grid.dims_dhw;
        Self {
            min: [e[0], e[2], e[4]],
            vm: grid.voxel_m(),
            n: [nw as i64, nh as i64, nd as i64],
            stride: [1, nw, nw * nh],
        }
    }

    /// Marks the voxels of the ray `o + s * dir` (voxel frame, unit `dir`, surface at `s = dist`):
    /// free before the voxel holding the surface point, surface there, occupied in the next.
    fn cast(&self, o: &Vector3<f64>, dir: &Vector3<f64>, dist: f64, codes: &mut [u8]) {
        // grid coordinates: g(s) = g0 + s * gd
        let g0: [f64; 3] = std::array::from_fn(|k| (o[k] - self.min[k]) / self.vm[k]);
        let gd: [f64; 3] = std::array::from_fn(|k| dir[k] / self.vm[k]);
        let (mut s_in, mut s_out) = (0.0f64, f64::INFINITY);
        for k in 0..3 {
            let nk = self.n[k] as f64;
            if gd[k].abs() < 1e-12 {
                if g0[k] < 0.0 || g0[k] >= nk {
                    return;
                }
                continue;
            }
            let (a, b) = ((0.0 - g0[k]) / gd[k], (nk - g0[k]) / gd[k]);
            s_in = s_in.max(a.min(b));
            s_out = s_out.min(a.max(b));
        }
        // the surface is in front of the grid, or the ray misses it
        if s_in >= s_out || s_in > dist {
            return;
        }
        let mut v = [0i64; 3];
        let mut step = [0i64; 3];
        let mut s_next = [f64::INFINITY; 3];
        let mut s_delta = [f64::INFINITY; 3];
        for k in 0..3 {
            let g = g0[k] + s_in * gd[k];
            v[k] = (g.floor() as i64).clamp(0, self.n[k] - 1);
            if gd[k] > 1e-12 {
                step[k] = 1;
                s_delta[k] = 1.0 / gd[k];
                s_next[k] = ((v[k] + 1) as f64 - g0[k]) / gd[k];
            } else if gd[k] < -1e-12 {
                step[k] = -1;
                s_delta[k] = -1.0 / gd[k];
                s_next[k] = (v[k] as f64 - g0[k]) / gd[k];
            }
        }
        // the flat index moves by +-stride[k] per step, so it is updated, not recomputed
        let mut i = v[0] as usize * self.stride[0]
            + v[1] as usize * self.stride[1]
            + v[2] as usize * self.stride[2];
        let delta: [isize; 3] = std::array::from_fn(|k| step[k] as isize * self.stride[k] as isize);
        let mut surface_seen = false;
        loop {
            let k = if s_next[0] <= s_next[1] && s_next[0] <= s_next[2] {
                0
            } else if s_next[1] <= s_next[2] {
                1
            } else {
                2
            };
            let c = &mut codes[i];
            if surface_seen {
                *c = (*c).max(OCC_OCCUPIED);
                return;
            }
            if s_next[k] > dist {
                *c = OCC_SURFACE;
                surface_seen = true;
            } else if *c == 0 {
                *c = OCC_FREE;
            }
            v[k] += step[k];
            if v[k] < 0 || v[k] >= self.n[k] {
                return;
            }
            i = i.wrapping_add_signed(delta[k]);
            s_next[k] += s_delta[k];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn grid(n: usize) -> VoxelGrid {
        VoxelGrid {
            t_world_voxel: PoseTw::identity(),
            dims_dhw: [n, n, n],
            extent: [-2.0, 2.0, 0.0, 4.0, -2.0, 2.0],
        }
    }

    #[test]
    fn quarter_turn_yaw_swaps_sizes() {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 1.2).into_inner();
        let s = Vector3::new(1.0, 2.0, 3.0);
        let (yaw, size, tilt) = canonical_yaw_size(&r, &s, YawConvention::QuarterTurn);
        assert!((yaw - (1.2 - FRAC_PI_2)).abs() < 1e-12, "{yaw}");
        assert_eq!(size, Vector3::new(2.0, 1.0, 3.0));
        assert!(tilt.abs() < 1e-9);
        let (yaw, size, _) = canonical_yaw_size(&r, &s, YawConvention::HalfTurn);
        assert!((yaw - 1.2).abs() < 1e-12);
        assert_eq!(size, s);
    }

    #[test]
    fn a_box_lying_on_its_side_gets_its_vertical_axis_as_z() {
        // object x axis points up: rotation of -90 deg about y, then a yaw of 0.3
        let r = (Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), -FRAC_PI_2))
        .into_inner();
        let (yaw, size, tilt) =
            canonical_yaw_size(&r, &Vector3::new(3.0, 1.0, 2.0), YawConvention::HalfTurn);
        assert!(tilt < 1e-9);
        assert_eq!(size.z, 3.0);
        // the rotated box's corners match the representative's corners
        let a = Obb::from_center_size_yaw(Vector3::zeros(), size, yaw);
        let b = Obb {
            t_world_object: Se3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_matrix(&r),
            ),
            size: Vector3::new(3.0, 1.0, 2.0),
        };
        assert!(egovox_geom::iou_3d(&a, &b) > 0.9999);
    }

    #[test]
    fn ray_marks_free_then_surface_then_occupied() {
        let g = grid(40); // 0.1 m voxels
        let caster = RayCaster::new(&g);
        let mut codes = vec![0u8; g.num_voxels()];
        // along +y from the origin, surface at 1.05 m: voxels y 0..9 free, 10 surface, 11 occupied
        caster.cast(
            &Vector3::new(0.05, 0.0, 0.05),
            &Vector3::new(0.0, 1.0, 0.0),
            1.05,
            &mut codes,
        );
        let at = |h: usize| codes[g.flat([20, h, 20])];
        for h in 0..10 {
            assert_eq!(at(h), OCC_FREE, "h {h}");
        }
        assert_eq!(at(10), OCC_SURFACE);
        assert_eq!(at(11), OCC_OCCUPIED);
        assert_eq!(at(12), 0);
        assert_eq!(codes.iter().filter(|&&c| c > 0).count(), 12);
    }
}
