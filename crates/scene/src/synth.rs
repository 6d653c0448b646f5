//! Analytic scenes with exact depth and exact surface distance, for tests and benchmarks:
//! an axis-aligned room with solid axis-aligned boxes in it, rendered by ray casting.

use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

use egovox_geom::Se3;

use crate::tsdf::{CameraRays, DepthKind};

/// An axis-aligned box by its corners.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: Vector3<f64>,
    /// Upper corner.
    pub max: Vector3<f64>,
}

impl Aabb {
    /// Exact signed distance (negative inside).
    pub fn sdf(&self, p: &Point3<f64>) -> f64 {
        let c = (self.min + self.max) * 0.5;
        let half = (self.max - self.min) * 0.5;
        let q = (p.coords - c).abs() - half;
        let outside = q.map(|v| v.max(0.0)).norm();
        outside + q.max().min(0.0)
    }
}

/// A closed room (seen from inside) containing solid boxes.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxRoom {
    /// The room's inner walls, floor and ceiling.
    pub room: Aabb,
    /// Solid objects inside the room.
    pub objects: Vec<Aabb>,
}

impl BoxRoom {
    /// A 5 m x 4 m x 2.6 m room with a table-sized box, a cabinet against a wall and a cube.
    pub fn ase_like() -> Self {
        let b = |min: [f64; 3], max: [f64; 3]| Aabb {
            min: Vector3::from(min),
            max: Vector3::from(max),
        };
        Self {
            room: b([0.0, 0.0, 0.0], [5.0, 4.0, 2.6]),
            objects: vec![
                b([1.0, 1.0, 0.0], [2.2, 1.8, 0.75]),
                b([4.4, 0.5, 0.0], [5.0, 1.7, 1.9]),
                b([3.0, 2.8, 0.0], [3.5, 3.3, 0.5]),
            ],
        }
    }

    /// Distance from `o` along the unit direction `d` to the first surface; None if it escapes.
    pub fn cast(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
        // Leaving the room: nearest wall ahead on each axis.
        let mut t_hit = f64::INFINITY;
        for a in 0..3 {
            if d[a] > 0.0 {
                t_hit = t_hit.min((self.room.max[a] - o[a]) / d[a]);
            } else if d[a] < 0.0 {
                t_hit = t_hit.min((self.room.min[a] - o[a]) / d[a]);
            }
        }
        for b in &self.objects {
            // Slab test.
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for a in 0..3 {
                if d[a] == 0.0 {
                    if o[a] < b.min[a] || o[a] > b.max[a] {
                        t0 = f64::INFINITY;
                    }
                    continue;
                }
                let (ta, tb) = ((b.min[a] - o[a]) / d[a], (b.max[a] - o[a]) / d[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
            if t0 <= t1 && t0 > 0.0 {
                t_hit = t_hit.min(t0);
            }
        }
        (t_hit.is_finite() && t_hit > 0.0).then_some(t_hit)
    }

    /// Distance from a point to the nearest surface of the scene (walls or objects).
    pub fn surface_distance(&self, p: &Point3<f64>) -> f64 {
        self.objects
            .iter()
            .map(|b| b.sdf(p).abs())
            .fold(self.room.sdf(p).abs(), f64::min)
    }

    /// Renders a depth image (m; 0 where a pixel has no ray or no hit) of a camera at
    /// `t_world_camera`, with the given precomputed rays.
    pub fn render(&self, rays: &CameraRays, t_world_camera: &Se3, kind: DepthKind) -> Vec<f32> {
        let o = Point3::from(t_world_camera.translation.vector);
        rays.rays
            .iter()
            .map(|r| {
                if r[0].is_nan() {
                    return 0.0;
                }
                let rc = Vector3::new(f64::from(r[0]), f64::from(r[1]), f64::from(r[2]));
                let d = t_world_camera.rotation * rc;
                match self.cast(&o, &d) {
                    Some(t) => match kind {
                        DepthKind::RayDistance => t as f32,
                        DepthKind::ZDepth => (t * rc.z) as f32,
                    },
                    None => 0.0,
                }
            })
            .collect()
    }

    /// `n` camera poses (z forward, x right, y down) walking a circle of radius 0.8 m around the
    /// room centre at 1.4-1.6 m height, turning twice around while pitching down and up.
    pub fn orbit_poses(&self, n: usize) -> Vec<Se3> {
        let c = (self.room.min + self.room.max) * 0.5;
        (0..n)
            .map(|i| {
                let s = i as f64 / n as f64;
                let a = 2.0 * std::f64::consts::PI * s;
                let pos = Vector3::new(
                    c.x + 0.8 * a.cos(),
                    c.y + 0.8 * a.sin(),
                    1.5 + 0.1 * (3.0 * a).sin(),
                );
                let yaw = 2.0 * a + 0.3;
                let pitch = -0.35 + 0.3 * (5.0 * a).sin();
                let f = Vector3::new(
                    yaw.cos() * pitch.cos(),
                    yaw.sin() * pitch.cos(),
                    pitch.sin(),
                );
                look_along(pos, f)
            })
            .collect()
    }
}

impl BoxRoom {
    /// Signed distance to the nearest solid (outside the room or inside an object): positive in
    /// free space, negative inside solids.
    pub fn free_distance(&self, p: &Point3<f64>) -> f64 {
        self.objects
            .iter()
            .map(|b| b.sdf(p))
            .fold(-self.room.sdf(p), f64::min)
    }

    /// An EVL-like local occupancy volume of this scene on `spec` ([D, H, W] = z, y, x order):
    /// a linear ramp of one local voxel across surfaces, 0 in free space, 1 in solids.
    pub fn occupancy_volume(&self, spec: &egovox_geom::VoxelGridSpec) -> Vec<f32> {
        let h = spec.voxel_size().min();
        (0..spec.num_voxels())
            .map(|i| {
                let [x, y, z] = spec.voxel_index_from_linear(i).unwrap_or([0; 3]);
                let d = self.free_distance(&spec.voxel_center_world(x, y, z));
                (0.5 - d / h).clamp(0.0, 1.0) as f32
            })
            .collect()
    }
}

/// The EVL voxel frame of a camera pose: at the camera centre, z up, y along the camera's
/// forward direction projected on the horizontal plane, x to the right.
pub fn evl_voxel_frame(t_world_camera: &Se3) -> Se3 {
    let f = t_world_camera.rotation * Vector3::z();
    let fwd = Vector3::new(f.x, f.y, 0.0)
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::y);
    let right = fwd.cross(&Vector3::z());
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, fwd, Vector3::z()]));
    Se3::from_parts(
        t_world_camera.translation,
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Camera pose at `pos` looking along `forward` with the image x axis horizontal.
pub fn look_along(pos: Vector3<f64>, forward: Vector3<f64>) -> Se3 {
    let f = forward.normalize();
    let right = f.cross(&Vector3::z()).normalize();
    let down = f.cross(&right);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, f]));
    Se3::from_parts(pos.into(), UnitQuaternion::from_rotation_matrix(&r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn casting_hits_walls_and_objects() {
        let s = BoxRoom::ase_like();
        let o = Point3::new(2.5, 1.0, 1.3);
        assert!(
            (s.cast(&o, &Vector3::x()).unwrap() - 1.9).abs() < 1e-12,
            "cabinet front"
        );
        assert!((s.cast(&o, &-Vector3::x()).unwrap() - 2.5).abs() < 1e-12);
        assert!((s.cast(&o, &Vector3::z()).unwrap() - 1.3).abs() < 1e-12);
        let down = Point3::new(1.5, 1.5, 1.3);
        assert!(
            (s.cast(&down, &-Vector3::z()).unwrap() - 0.55).abs() < 1e-12,
            "table top"
        );
        assert!((s.surface_distance(&Point3::new(2.5, 2.0, 0.1)) - 0.1).abs() < 1e-12);
        assert!((s.surface_distance(&Point3::new(1.5, 1.5, 0.8)) - 0.05).abs() < 1e-12);
        let p = look_along(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.0, 1.0, 0.0));
        let fwd = p.rotation * Vector3::z();
        let down = p.rotation * Vector3::y();
        assert!((fwd - Vector3::y()).norm() < 1e-12 && (down + Vector3::z()).norm() < 1e-12);
    }
}
