//! Voxel grid geometry: an axis-aligned box in a voxel frame, split into `dims[0] x dims[1] x dims[2]` cells.
//!
//! Linear indices run x fastest, then y, then z (EVL tensors D,H,W = z,y,x: `d*H*W + h*W + w`).

use nalgebra::{Point3, Vector3};

use crate::error::GeomError;
use crate::se3::Se3;

/// EVL voxel-frame extent (released code): x in [-2, 2], y in [0, 4], z in [-2, 2] metres.
pub const EVL_EXTENT_MIN: [f64; 3] = [-2.0, 0.0, -2.0];
/// Upper corner of [`EVL_EXTENT_MIN`]'s box.
pub const EVL_EXTENT_MAX: [f64; 3] = [2.0, 4.0, 2.0];

/// A regular voxel grid placed in the world by `t_world_voxel`.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelGridSpec {
    /// Pose of the voxel frame in the world.
    pub t_world_voxel: Se3,
    /// Number of voxels along x, y, z.
    pub dims: [usize; 3],
    /// Lower corner of the grid in the voxel frame (m).
    pub extent_min: Vector3<f64>,
    /// Upper corner of the grid in the voxel frame (m).
    pub extent_max: Vector3<f64>,
}

const AXES: [&str; 3] = ["x", "y", "z"];

impl VoxelGridSpec {
    /// Validates (every dim > 0, finite extent with min < max on every axis) and builds a grid.
    pub fn new(
        t_world_voxel: Se3,
        dims: [usize; 3],
        extent_min: Vector3<f64>,
        extent_max: Vector3<f64>,
    ) -> Result<Self, GeomError> {
        if dims.contains(&0) {
            return Err(GeomError::EmptyGrid { dims });
        }
        for (a, axis) in AXES.iter().enumerate() {
            let (min, max) = (extent_min[a], extent_max[a]);
            // Written so that NaN fails too.
            if !(min.is_finite() && max.is_finite() && min < max) {
                return Err(GeomError::BadExtent { axis, min, max });
            }
        }
        Ok(Self {
            t_world_voxel,
            dims,
            extent_min,
            extent_max,
        })
    }

    /// The released EVL grid: n^3 voxels over x in [-2, 2], y in [0, 4], z in [-2, 2] (n = 96 default).
    pub fn evl_default(t_world_voxel: Se3, n: usize) -> Result<Self, GeomError> {
        Self::new(
            t_world_voxel,
            [n; 3],
            Vector3::from(EVL_EXTENT_MIN),
            Vector3::from(EVL_EXTENT_MAX),
        )
    }

    /// Side lengths of one voxel along x, y, z (m).
    pub fn voxel_size(&self) -> Vector3<f64> {
        (self.extent_max - self.extent_min).component_div(&Vector3::new(
            self.dims[0] as f64,
            self.dims[1] as f64,
            self.dims[2] as f64,
        ))
    }

    /// Total number of voxels.
    pub fn num_voxels(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Centre of voxel (i, j, k) in the voxel frame: min + (index + 0.5) * size.
    pub fn voxel_center_local(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        let s = self.voxel_size();
        Point3::from(
            self.extent_min
                + Vector3::new(
                    (i as f64 + 0.5) * s.x,
                    (j as f64 + 0.5) * s.y,
                    (k as f64 + 0.5) * s.z,
                ),
        )
    }

    /// Centre of voxel (i, j, k) in the world frame.
    pub fn voxel_center_world(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        self.t_world_voxel
            .transform_point(&self.voxel_center_local(i, j, k))
    }

    /// Voxel containing a voxel-frame point; cells are half-open [lo, hi), so the upper faces of
    /// the grid are outside. None outside the grid or for a non-finite point.
    pub fn local_to_voxel_index(&self, p_local: &Point3<f64>) -> Option<[usize; 3]> {
        let s = self.voxel_size();
        let mut idx = [0usize; 3];
        for a in 0..3 {
            let f = ((p_local[a] - self.extent_min[a]) / s[a]).floor();
            // Also false for NaN.
            if !(f >= 0.0 && f < self.dims[a] as f64) {
                return None;
            }
            idx[a] = f as usize;
        }
        Some(idx)
    }

    /// Voxel containing a world point (see [`Self::local_to_voxel_index`]).
    pub fn world_to_voxel_index(&self, p_world: &Point3<f64>) -> Option<[usize; 3]> {
        self.local_to_voxel_index(&self.t_world_voxel.inverse_transform_point(p_world))
    }

    /// Linear index of voxel (i, j, k): `i + dims[0] * (j + dims[1] * k)`; None outside the grid.
    pub fn linear_index(&self, i: usize, j: usize, k: usize) -> Option<usize> {
        let [nx, ny, nz] = self.dims;
        (i < nx && j < ny && k < nz).then(|| i + nx * (j + ny * k))
    }

    /// Inverse of [`Self::linear_index`]; None for an index >= [`Self::num_voxels`].
    pub fn voxel_index_from_linear(&self, index: usize) -> Option<[usize; 3]> {
        let [nx, ny, _] = self.dims;
        (index < self.num_voxels()).then(|| [index % nx, (index / nx) % ny, index / (nx * ny)])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::se3_exp;
    use nalgebra::Vector6;

    #[test]
    fn evl_default_geometry() {
        let g = VoxelGridSpec::evl_default(Se3::identity(), 96).unwrap();
        assert_eq!(g.num_voxels(), 96 * 96 * 96);
        let s = g.voxel_size();
        assert!((s - Vector3::repeat(4.0 / 96.0)).norm() < 1e-15);
        let c = g.voxel_center_local(0, 0, 0);
        assert!(
            (c.coords - Vector3::new(-2.0 + 2.0 / 96.0, 2.0 / 96.0, -2.0 + 2.0 / 96.0)).norm()
                < 1e-15
        );
        let c = g.voxel_center_local(95, 95, 95);
        assert!(
            (c.coords - Vector3::new(2.0 - 2.0 / 96.0, 4.0 - 2.0 / 96.0, 2.0 - 2.0 / 96.0)).norm()
                < 1e-14
        );
        let g48 = VoxelGridSpec::evl_default(Se3::identity(), 48).unwrap();
        assert!((g48.voxel_size().x - 4.0 / 48.0).abs() < 1e-15);
    }

    #[test]
    fn rejects_empty_dims_and_extent() {
        let e = VoxelGridSpec::new(
            Se3::identity(),
            [4, 0, 4],
            Vector3::zeros(),
            Vector3::repeat(1.0),
        )
        .unwrap_err();
        assert!(e.to_string().contains("[4, 0, 4]"), "{e}");
        let e = VoxelGridSpec::new(
            Se3::identity(),
            [4; 3],
            Vector3::zeros(),
            Vector3::new(1.0, 0.0, 1.0),
        )
        .unwrap_err();
        assert!(matches!(e, GeomError::BadExtent { axis: "y", .. }), "{e}");
        let e = VoxelGridSpec::new(
            Se3::identity(),
            [4; 3],
            Vector3::new(f64::NAN, 0.0, 0.0),
            Vector3::repeat(1.0),
        )
        .unwrap_err();
        assert!(matches!(e, GeomError::BadExtent { axis: "x", .. }), "{e}");
        assert!(VoxelGridSpec::evl_default(Se3::identity(), 0).is_err());
    }

    #[test]
    fn index_round_trips_in_world() {
        let t = se3_exp(&Vector6::new(1.0, -2.0, 0.5, 0.2, -0.3, 1.1));
        let g = VoxelGridSpec::new(
            t,
            [5, 7, 3],
            Vector3::new(-1.0, 0.0, -0.5),
            Vector3::new(1.5, 2.0, 0.7),
        )
        .unwrap();
        let mut seen = 0;
        for k in 0..3 {
            for j in 0..7 {
                for i in 0..5 {
                    let lin = g.linear_index(i, j, k).unwrap();
                    assert_eq!(lin, seen, "x fastest, then y, then z");
                    seen += 1;
                    assert_eq!(g.voxel_index_from_linear(lin), Some([i, j, k]));
                    let w = g.voxel_center_world(i, j, k);
                    assert_eq!(g.world_to_voxel_index(&w), Some([i, j, k]));
                }
            }
        }
        assert_eq!(seen, g.num_voxels());
        assert_eq!(g.linear_index(5, 0, 0), None);
        assert_eq!(g.voxel_index_from_linear(g.num_voxels()), None);
    }

    #[test]
    fn outside_and_boundaries() {
        let g = VoxelGridSpec::evl_default(Se3::identity(), 4).unwrap();
        assert_eq!(
            g.local_to_voxel_index(&Point3::new(-2.0, 0.0, -2.0)),
            Some([0, 0, 0])
        );
        assert_eq!(g.local_to_voxel_index(&Point3::new(2.0, 1.0, 0.0)), None);
        assert_eq!(
            g.local_to_voxel_index(&Point3::new(1.999, 3.999, 1.999)),
            Some([3, 3, 3])
        );
        assert_eq!(g.local_to_voxel_index(&Point3::new(0.0, -1e-12, 0.0)), None);
        assert_eq!(
            g.local_to_voxel_index(&Point3::new(f64::NAN, 1.0, 0.0)),
            None
        );
        assert_eq!(
            g.local_to_voxel_index(&Point3::new(0.0, f64::INFINITY, 0.0)),
            None
        );
    }
}
