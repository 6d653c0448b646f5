//! Fusion of per-snippet local occupancy volumes into the global block grid (released EVL rule).
//!
//! Per snippet every global voxel centre strictly inside the local grid samples it trilinearly;
//! local voxels with occupancy >= 0.99, non-finite values and a 1-voxel border are unusable, and a
//! sample touching any unusable voxel is dropped. Then `v <- (v*w + 2*s) / (w + 2)`,
//! `w <- w + 1.5` (unobserved voxels: v = 1.0, w = 0). Mesh: iso 0.5 on voxels with w >= 5.

use std::collections::BTreeSet;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use egovox_geom::VoxelGridSpec;

use crate::error::SceneError;
use crate::grid::{BLOCK_SIDE, BLOCK_VOXELS, BlockGrid, BlockKey, local_index};
use crate::mcubes::{Inside, McParams, McVoxel, marching_cubes};
use crate::mesh::Mesh;

/// One global occupancy voxel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OccupancyVoxel {
    /// Fused occupancy in [0, 1] (> 0.5 occupied).
    pub value: f32,
    /// Accumulated observation weight.
    pub weight: f32,
}

impl McVoxel for OccupancyVoxel {
    fn value(&self) -> f32 {
        self.value
    }
    fn weight(&self) -> f32 {
        self.weight
    }
}

/// Most global blocks the world bounding box of one local volume may cover (a fused volume
/// adds at most this many blocks, 4 KiB each). The released EVL grid (4 m, any rotation) covers
/// at most about 12,000 blocks of 0.04 m voxels, 91,000 of 0.02 m voxels.
pub const MAX_FUSED_BLOCKS: u64 = 1 << 17;

/// Settings of [`OccupancyFusion`]; defaults are the released EVL values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OccupancyConfig {
    /// Global voxel size (m): 0.04 default, 0.08 for the lite model.
    pub voxel_m: f64,
    /// World position of the lower corner of global voxel (0, 0, 0).
    pub origin: [f64; 3],
    /// Value of a never-observed voxel.
    pub init_value: f32,
    /// Weight of a new sample in the average (2).
    pub sample_weight: f32,
    /// Weight added per observation (1.5).
    pub weight_increment: f32,
    /// Cap on the accumulated weight (released: 9999999, i.e. none in practice).
    pub max_weight: f32,
    /// Local voxels at or above this occupancy are not trusted (0.99).
    pub surface_threshold: f32,
    /// Local voxels this close to the local grid's faces are not trusted (1).
    pub border_voxels: usize,
    /// Mesh iso-level (0.5).
    pub mesh_iso: f32,
    /// Minimum weight of every corner of a meshed cube (5).
    pub mesh_min_weight: f32,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        Self {
            voxel_m: 0.04,
            origin: [0.0; 3],
            init_value: 1.0,
            sample_weight: 2.0,
            weight_increment: 1.5,
            max_weight: 9_999_999.0,
            surface_threshold: 0.99,
            border_voxels: 1,
            mesh_iso: 0.5,
            mesh_min_weight: 5.0,
        }
    }
}

impl OccupancyConfig {
    /// The settings used with the lite model (8 cm voxels).
    pub fn lite() -> Self {
        Self {
            voxel_m: 0.08,
            ..Self::default()
        }
    }
}

/// What one [`OccupancyFusion::fuse`] call did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FuseStats {
    /// Global voxels that received a sample.
    pub updated_voxels: usize,
    /// Blocks that were allocated by this call.
    pub new_blocks: usize,
}

/// Global occupancy volume fused from local EVL predictions.
#[derive(Clone)]
pub struct OccupancyFusion {
    config: OccupancyConfig,
    grid: BlockGrid<OccupancyVoxel>,
    /// Blocks written since the last [`OccupancyFusion::take_touched`].
    touched: BTreeSet<BlockKey>,
}

impl OccupancyFusion {
    /// An empty global volume.
    pub fn new(config: OccupancyConfig) -> Result<Self, SceneError> {
        for (what, v) in [
            ("occupancy sample_weight", config.sample_weight),
            ("occupancy weight_increment", config.weight_increment),
            ("occupancy max_weight", config.max_weight),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SceneError::Config {
                    what,
                    reason: format!("must be positive and finite, got {v}"),
                });
            }
        }
        let grid = BlockGrid::new(
            config.voxel_m,
            Vector3::from(config.origin),
            OccupancyVoxel {
                value: config.init_value,
                weight: 0.0,
            },
        )?;
        Ok(Self {
            config,
            grid,
            touched: BTreeSet::new(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &OccupancyConfig {
        &self.config
    }

    /// The fused grid.
    pub fn grid(&self) -> &BlockGrid<OccupancyVoxel> {
        &self.grid
    }

    /// Fuses one local volume.
    ///
    /// `occupancy` holds `spec.num_voxels()` values in [0, 1], laid out like an EVL tensor
    /// `[D, H, W]` with D = z, H = y, W = x: the value of local voxel (x, y, z) is at
    /// `z * (ny * nx) + y * nx + x` (`VoxelGridSpec::linear_index`). Voxel (x, y, z) is centred
    /// at `extent_min + (index + 0.5) * voxel_size` in the local frame, placed in the world by
    /// `spec.t_world_voxel`.
    pub fn fuse(
        &mut self,
        spec: &VoxelGridSpec,
        occupancy: &[f32],
    ) -> Result<FuseStats, SceneError> {
        let [nx, ny, nz] = spec.dims;
        if occupancy.len() != spec.num_voxels() {
            return Err(SceneError::VolumeSize {
                dims: spec.dims,
                expected: spec.num_voxels(),
                got: occupancy.len(),
            });
        }
        let sampler = LocalSampler::new(spec, occupancy, &self.config);
        let Some(sampler) = sampler else {
            return Ok(FuseStats::default());
        };
        let keys = self.candidate_blocks(spec, &sampler)?;
        let h = self.grid.voxel_m();
        let origin = self.grid.origin();
        let samples: Vec<(BlockKey, Box<[f32; BLOCK_VOXELS]>, usize)> = keys
            .par_iter()
            .filter_map(|&key| {
                let first = key.first_voxel();
                let p0 = Point3::from(
                    origin
                        + Vector3::new(
                            f64::from(first[0]) + 0.5,
                            f64::from(first[1]) + 0.5,
                            f64::from(first[2]) + 0.5,
                        ) * h,
                );
                let mut out = Box::new([f32::NAN; BLOCK_VOXELS]);
                let n = sampler.sample_block(&p0, h, &mut out);
                (n > 0).then_some((key, out, n))
            })
            .collect();
        let (k, inc, wmax) = (
            self.config.sample_weight,
            self.config.weight_increment,
            self.config.max_weight,
        );
        let mut stats = FuseStats::default();
        let before = self.grid.num_blocks();
        for (key, s, n) in samples {
            stats.updated_voxels += n;
            self.touched.insert(key);
            let block = self.grid.block_or_insert(key);
            for (v, &x) in block.iter_mut().zip(s.iter()) {
                if !x.is_nan() {
                    v.value = (v.value * v.weight + k * x) / (v.weight + k);
                    v.weight = (v.weight + inc).min(wmax);
                }
            }
        }
        stats.new_blocks = self.grid.num_blocks() - before;
        tracing::debug!(
            dims = ?[nx, ny, nz],
            updated = stats.updated_voxels,
            new_blocks = stats.new_blocks,
            "fused local occupancy"
        );
        Ok(stats)
    }

    /// Blocks whose voxels may sample the local grid: those overlapping its world bounding box
    /// and whose bounding sphere reaches the usable part of the grid.
    fn candidate_blocks(
        &self,
        spec: &VoxelGridSpec,
        sampler: &LocalSampler,
    ) -> Result<Vec<BlockKey>, SceneError> {
        let (lo, hi) = (spec.extent_min, spec.extent_max);
        let mut wmin = Vector3::repeat(f64::INFINITY);
        let mut wmax = Vector3::repeat(f64::NEG_INFINITY);
        for c in 0..8 {
            let p = Point3::new(
                if c & 1 == 0 { lo.x } else { hi.x },
                if c & 2 == 0 { lo.y } else { hi.y },
                if c & 4 == 0 { lo.z } else { hi.z },
            );
            let w = spec.t_world_voxel.transform_point(&p);
            wmin = wmin.inf(&w.coords);
            wmax = wmax.sup(&w.coords);
        }
        let (Some(a), Some(b)) = (
            self.grid.voxel_of(&Point3::from(wmin)),
            self.grid.voxel_of(&Point3::from(wmax)),
        ) else {
            return Ok(Vec::new());
        };
        let bs = BLOCK_SIDE as i32;
        // A grid a message places kilometres wide would otherwise be enumerated block by block.
        let blocks: u128 = (0..3)
            .map(|k| (i64::from(b[k].div_euclid(bs)) - i64::from(a[k].div_euclid(bs)) + 1) as u128)
            .product();
        if blocks > u128::from(MAX_FUSED_BLOCKS) {
            return Err(SceneError::VolumeTooLarge {
                dims: spec.dims,
                blocks,
                limit: MAX_FUSED_BLOCKS,
            });
        }
        let h = self.grid.voxel_m();
        let side = h * BLOCK_SIDE as f64;
        // Block half-diagonal in local index units (the local grid may be anisotropic).
        let radius = 0.5 * side * 3f64.sqrt() / spec.voxel_size().min();
        let mut keys = Vec::new();
        for z in a[2].div_euclid(bs)..=b[2].div_euclid(bs) {
            for y in a[1].div_euclid(bs)..=b[1].div_euclid(bs) {
                for x in a[0].div_euclid(bs)..=b[0].div_euclid(bs) {
                    let key = BlockKey::new(x, y, z);
                    let f = (key.first_voxel().map(f64::from)).map(|v| v + 0.5 * BLOCK_SIDE as f64);
                    let centre =
                        Point3::from(self.grid.origin() + Vector3::new(f[0], f[1], f[2]) * h);
                    if sampler.near_usable(&centre, radius) {
                        keys.push(key);
                    }
                }
            }
        }
        Ok(keys)
    }

    /// The blocks written since the last call (sorted), for an [`crate::IncrementalMesher`].
    pub fn take_touched(&mut self) -> Vec<BlockKey> {
        std::mem::take(&mut self.touched).into_iter().collect()
    }

    /// Marching-cubes settings of the fused surface (iso `mesh_iso`, corners with weight >=
    /// `mesh_min_weight`).
    pub fn mesh_params(&self) -> McParams {
        McParams {
            iso: self.config.mesh_iso,
            min_weight: self.config.mesh_min_weight,
            inside: Inside::Above,
        }
    }

    /// Triangle mesh of the fused surface.
    pub fn mesh(&self) -> Mesh {
        marching_cubes(&self.grid, &self.mesh_params())
    }
}

/// Trilinear sampling of a local volume at world points, in local index units (voxel centres at
/// integers).
struct LocalSampler<'a> {
    dims: [usize; 3],
    values: &'a [f32],
    /// cell_ok[cell] = all 8 corners of the cell with lower corner `cell` are usable.
    cell_ok: Vec<bool>,
    /// Index coordinates f = m * p_world + b (f64 for the per-block origin).
    m: nalgebra::Matrix3<f64>,
    b: Vector3<f64>,
}

impl<'a> LocalSampler<'a> {
    fn new(spec: &VoxelGridSpec, values: &'a [f32], cfg: &OccupancyConfig) -> Option<Self> {
        let [nx, ny, nz] = spec.dims;
        let border = cfg.border_voxels;
        if [nx, ny, nz].iter().any(|&n| n < 2 + 2 * border) {
            return None;
        }
        let usable = |x: usize, y: usize, z: usize| {
            let inner = |i: usize, n: usize| i >= border && i + border < n;
            let v = values[x + nx * (y + ny * z)];
            inner(x, nx)
                && inner(y, ny)
                && inner(z, nz)
                && v.is_finite()
                && v < cfg.surface_threshold
        };
        let mut ok_voxel = vec![false; values.len()];
        for z in 0..nz {
            for y in 0..ny {
                for x in 0..nx {
                    ok_voxel[x + nx * (y + ny * z)] = usable(x, y, z);
                }
            }
        }
        let (cx, cy, cz) = (nx - 1, ny - 1, nz - 1);
        let mut cell_ok = vec![false; cx * cy * cz];
        for z in 0..cz {
            for y in 0..cy {
                for x in 0..cx {
                    cell_ok[x + cx * (y + cy * z)] = (0..8).all(|c| {
                        ok_voxel[(x + (c & 1)) + nx * ((y + ((c >> 1) & 1)) + ny * (z + (c >> 2)))]
                    });
                }
            }
        }
        let t_voxel_world = spec.t_world_voxel.inverse();
        let inv_s = spec.voxel_size().map(|s| 1.0 / s);
        let r = t_voxel_world.rotation.to_rotation_matrix().into_inner();
        let m = nalgebra::Matrix3::from_diagonal(&inv_s) * r;
        let b = (t_voxel_world.translation.vector - spec.extent_min).component_mul(&inv_s)
            - Vector3::repeat(0.5);
        Some(Self {
            dims: spec.dims,
            values,
            cell_ok,
            m,
            b,
        })
    }

    /// Whether a ball (index-unit radius) around a world point can reach a usable cell.
    fn near_usable(&self, p: &Point3<f64>, radius: f64) -> bool {
        let f = self.m * p.coords + self.b;
        (0..3).all(|a| f[a] >= -radius && f[a] <= (self.dims[a] - 1) as f64 + radius)
    }

    /// Samples the 512 voxel centres of a block whose first centre is `p0`; NaN where no sample.
    /// Returns the number of samples.
    fn sample_block(&self, p0: &Point3<f64>, h: f64, out: &mut [f32; BLOCK_VOXELS]) -> usize {
        let f0 = self.m * p0.coords + self.b;
        let step = |a: usize| -> [f32; 3] {
            let c = self.m.column(a) * h;
            [c.x as f32, c.y as f32, c.z as f32]
        };
        let (sx, sy, sz) = (step(0), step(1), step(2));
        let [nx, ny, _] = self.dims;
        let (cx, cy) = (nx - 1, ny - 1);
        let lim = self.dims.map(|n| (n - 1) as i32);
        let mut count = 0;
        for lz in 0..BLOCK_SIDE {
            for ly in 0..BLOCK_SIDE {
                for lx in 0..BLOCK_SIDE {
                    let (x, y, z) = (lx as f32, ly as f32, lz as f32);
                    let f = [
                        f0.x as f32 + x * sx[0] + y * sy[0] + z * sz[0],
                        f0.y as f32 + x * sx[1] + y * sy[1] + z * sz[1],
                        f0.z as f32 + x * sx[2] + y * sy[2] + z * sz[2],
                    ];
                    // Index coordinates of a grid far finer than the global one overflow f32
                    // and saturate in the cast: neither may pass as an index.
                    if f.iter().any(|v| !v.is_finite()) {
                        continue;
                    }
                    // floor without the library call: a non-negative coordinate's truncation is
                    // its floor, and a negative one is outside (the check below) either way
                    let i = f.map(|v| if v >= 0.0 { v as i32 } else { -1 });
                    if (0..3).any(|a| i[a] < 0 || i[a] >= lim[a]) {
                        continue;
                    }
                    let (ix, iy, iz) = (i[0] as usize, i[1] as usize, i[2] as usize);
                    if !self.cell_ok[ix + cx * (iy + cy * iz)] {
                        continue;
                    }
                    let t = [f[0] - i[0] as f32, f[1] - i[1] as f32, f[2] - i[2] as f32];
                    let at = |dx: usize, dy: usize, dz: usize| {
                        self.values[(ix + dx) + nx * ((iy + dy) + ny * (iz + dz))]
                    };
                    // Lerp form a + t (b - a): a constant field comes back bit-exact.
                    let lerp = |a: f32, b: f32, t: f32| a + t * (b - a);
                    let c00 = lerp(at(0, 0, 0), at(1, 0, 0), t[0]);
                    let c10 = lerp(at(0, 1, 0), at(1, 1, 0), t[0]);
                    let c01 = lerp(at(0, 0, 1), at(1, 0, 1), t[0]);
                    let c11 = lerp(at(0, 1, 1), at(1, 1, 1), t[0]);
                    let c0 = lerp(c00, c10, t[1]);
                    let c1 = lerp(c01, c11, t[1]);
                    out[local_index(lx, ly, lz)] = lerp(c0, c1, t[2]);
                    count += 1;
                }
            }
        }
        count
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use egovox_geom::{Se3, se3_exp};
    use nalgebra::Vector6;

    fn spec(t: Se3, n: usize) -> VoxelGridSpec {
        VoxelGridSpec::evl_default(t, n).unwrap()
    }

    /// Independent count (f64) of global voxel centres whose local index coordinates lie in
    /// [border, n - 1 - border) on every axis (the trilinear cell is then fully usable), as
    /// (surely inside, possibly inside) with a 1e-4 voxel margin for f32 rounding in the fusion.
    fn expected_updates(f: &OccupancyFusion, s: &VoxelGridSpec) -> (usize, usize) {
        let g = f.grid();
        let h = g.voxel_m();
        // The test grids stay within 5.5 m of the world origin.
        let r = (5.5 / h) as i32;
        let (mut sure, mut maybe) = (0, 0);
        let vs = s.voxel_size();
        for z in -r..r {
            for y in -r..r {
                for x in -r..r {
                    let p = g.voxel_center([x, y, z]);
                    let l = s.t_world_voxel.inverse_transform_point(&p);
                    let inside = |m: f64| {
                        (0..3).all(|a| {
                            let fi = (l[a] - s.extent_min[a]) / vs[a] - 0.5;
                            fi >= 1.0 + m && fi < (s.dims[a] - 2) as f64 - m
                        })
                    };
                    sure += usize::from(inside(1e-4));
                    maybe += usize::from(inside(-1e-4));
                }
            }
        }
        (sure, maybe)
    }

    /// Found by the proto_decode fuzz target: a 4x4x4 `pred/occupancy` grid 1e8 m long made the
    /// fusion enumerate billions of global blocks (out of memory).
    #[test]
    fn absurd_grid_extent_is_rejected() {
        let huge = VoxelGridSpec::new(
            Se3::identity(),
            [4, 4, 4],
            Vector3::new(-0.2, -107_376_614.275, -0.2),
            Vector3::new(0.2, 0.2, 0.2),
        )
        .unwrap();
        let mut f = OccupancyFusion::new(OccupancyConfig::lite()).unwrap();
        let e = f.fuse(&huge, &[0.5; 64]).unwrap_err().to_string();
        assert!(
            e.contains("spans 671103844 global blocks") && e.contains("131072"),
            "{e}"
        );
        assert_eq!(f.grid().num_blocks(), 0);
        // The released grid at the finest voxel size the limit is sized for still fuses.
        let cfg = OccupancyConfig {
            voxel_m: 0.02,
            ..OccupancyConfig::default()
        };
        let t = se3_exp(&Vector6::new(0.0, 0.0, 0.0, 0.6, 0.5, 0.7));
        let s = spec(t, 16);
        let mut f = OccupancyFusion::new(cfg).unwrap();
        assert!(
            f.fuse(&s, &vec![0.3; s.num_voxels()])
                .unwrap()
                .updated_voxels
                > 0
        );
    }

    /// Found by the proto_decode fuzz target: a grid 1.7e-78 m thin along y put index
    /// coordinates at i32::MAX after the cast, and `i + 1` overflowed.
    #[test]
    fn degenerate_thin_grid_fuses_nothing() {
        let thin = VoxelGridSpec::new(
            Se3::identity(),
            [4, 4, 4],
            Vector3::new(-0.2, -1.727_233_711_018_889e-78, -0.2),
            Vector3::new(3.051_757_812_5e-6, 8.691_694_759_796e-312, 0.0),
        )
        .unwrap();
        let mut f = OccupancyFusion::new(OccupancyConfig::lite()).unwrap();
        let st = f.fuse(&thin, &[0.5; 64]).unwrap();
        assert_eq!((st.updated_voxels, f.grid().num_blocks()), (0, 0));
    }

    #[test]
    fn constant_field_is_exact_and_weights_follow_the_rule() {
        let t = se3_exp(&Vector6::new(0.3, -0.2, 0.1, 0.05, -0.1, 0.7));
        let s = spec(t, 48);
        let cfg = OccupancyConfig {
            voxel_m: 0.1,
            ..OccupancyConfig::default()
        };
        let mut f = OccupancyFusion::new(cfg).unwrap();
        let st = f.fuse(&s, &vec![0.3; s.num_voxels()]).unwrap();
        let (sure, maybe) = expected_updates(&f, &s);
        assert!(
            sure <= st.updated_voxels && st.updated_voxels <= maybe,
            "{sure} <= {} <= {maybe}",
            st.updated_voxels
        );
        assert!(maybe - sure < 10);
        let mut seen = 0;
        for (_, b) in f.grid().iter_sorted() {
            for v in b.iter() {
                if v.weight > 0.0 {
                    assert_eq!(v.value, 0.3f32);
                    assert_eq!(v.weight, 1.5);
                    seen += 1;
                } else {
                    assert_eq!(v.value, 1.0);
                }
            }
        }
        assert_eq!(seen, st.updated_voxels);
        // Second snippet, same place: v = (0.3 * 1.5 + 2 * 0.7) / 3.5, w = 3.
        f.fuse(&s, &vec![0.7; s.num_voxels()]).unwrap();
        let want = (0.3f32 * 1.5 + 2.0 * 0.7) / 3.5;
        for (_, b) in f.grid().iter_sorted() {
            for v in b.iter().filter(|v| v.weight > 0.0) {
                assert!((v.value - want).abs() < 1e-6, "{}", v.value);
                assert_eq!(v.weight, 3.0);
            }
        }
    }

    #[test]
    fn linear_field_is_interpolated_and_masks_apply() {
        // occupancy = 0.01 * x_index (< 0.99 for x < 99): trilinear sampling reproduces it.
        let s = spec(Se3::identity(), 40);
        let [nx, ny, _] = s.dims;
        let mut occ: Vec<f32> = (0..s.num_voxels())
            .map(|i| 0.02 * (i % nx) as f32)
            .collect();
        // A saturated voxel removes every sample whose cell touches it.
        let hole = [20usize, 20, 20];
        occ[hole[0] + nx * (hole[1] + ny * hole[2])] = 0.995;
        let mut f = OccupancyFusion::new(OccupancyConfig::default()).unwrap();
        f.fuse(&s, &occ).unwrap();
        let vs = s.voxel_size().x;
        let mut checked = 0;
        for (key, b) in f.grid().iter_sorted() {
            let first = key.first_voxel();
            for lz in 0..BLOCK_SIDE {
                for ly in 0..BLOCK_SIDE {
                    for lx in 0..BLOCK_SIDE {
                        let v = b[local_index(lx, ly, lz)];
                        let g = [
                            first[0] + lx as i32,
                            first[1] + ly as i32,
                            first[2] + lz as i32,
                        ];
                        let p = f.grid().voxel_center(g);
                        let fi = (p.coords - s.extent_min).map(|c| c / vs - 0.5);
                        let near_hole = (0..3).all(|a| (fi[a] - hole[a] as f64).abs() < 1.0);
                        if near_hole {
                            assert_eq!(v.weight, 0.0, "sample next to a saturated voxel at {g:?}");
                        } else if v.weight > 0.0 {
                            assert!((f64::from(v.value) - 0.02 * fi.x).abs() < 1e-5);
                            checked += 1;
                        }
                    }
                }
            }
        }
        assert!(checked > 1000);
        let e = f.fuse(&s, &occ[1..]).unwrap_err().to_string();
        assert!(e.contains("64000"), "{e}");
    }

    #[test]
    fn fused_box_meshes_where_observed_often_enough() {
        // A solid box inside free space, observed four times: the mesh encloses the box.
        let s = spec(Se3::identity(), 48);
        let vs = s.voxel_size().x;
        let occ: Vec<f32> = (0..s.num_voxels())
            .map(|i| {
                let idx = s.voxel_index_from_linear(i).unwrap();
                let c = s.voxel_center_local(idx[0], idx[1], idx[2]);
                let inside = c.x.abs() < 0.5 && (c.y - 2.0).abs() < 0.5 && c.z.abs() < 0.5;
                if inside { 0.98 } else { 0.0 }
            })
            .collect();
        let mut f = OccupancyFusion::new(OccupancyConfig::default()).unwrap();
        for _ in 0..3 {
            f.fuse(&s, &occ).unwrap();
        }
        assert_eq!(
            f.mesh().num_triangles(),
            0,
            "weight 4.5 < 5: nothing meshed yet"
        );
        f.fuse(&s, &occ).unwrap();
        let m = f.mesh();
        assert!(m.is_watertight());
        // Iso 0.5 sits halfway between the 0.98 and 0.0 voxels of the local grid (~1 m box).
        let vol = m.volume();
        assert!((vol - 1.0).abs() < 0.25, "volume {vol} (local voxel {vs})");
    }
}
