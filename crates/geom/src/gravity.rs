//! Gravity alignment of a camera pose: the frame the EVL voxel grid is anchored in.
//!
//! Two conventions exist (REFERENCE.md section 4):
//! - released EVL code (egovox default, [`gravity_aligned_t_world_voxel`]): z up (against gravity),
//!   y = camera forward projected on the horizontal plane, x = y x z (right), origin at the camera;
//! - EFM3D paper ([`paper_gravity_aligned_rotation`]): R_wg = [g, normalize(d_z x g), normalize(d_z)]
//!   with d_z = r_z - (g . r_z) g, i.e. x along gravity (down), y = d_z x g (left), z = forward.
//!
//! They are the same frame up to an axis relabelling: with the released axes (x_r, y_r, z_r),
//! the paper's columns are [-z_r, -x_r, y_r].

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::error::GeomError;
use crate::se3::Se3;

/// Gravity in the egovox world frame (z up), m/s^2.
pub const DEFAULT_GRAVITY_WORLD: [f64; 3] = [0.0, 0.0, -9.81];

/// Below this horizontal length of the unit optical axis the camera counts as looking straight up/down.
const VERTICAL_VIEW_EPS: f64 = 1e-6;

/// Unit vector along gravity (pointing down), or an error for a zero or non-finite vector.
fn gravity_direction(gravity_world: &Vector3<f64>) -> Result<Vector3<f64>, GeomError> {
    let n = gravity_world.norm();
    if !n.is_finite() || n <= f64::MIN_POSITIVE {
        return Err(GeomError::InvalidGravity {
            gravity: [gravity_world.x, gravity_world.y, gravity_world.z],
        });
    }
    Ok(gravity_world / n)
}

/// Unit horizontal "forward" of a camera rotation, given the unit gravity direction `g`.
///
/// Normally the optical axis r_z with its vertical part removed. When the camera looks straight
/// up or down (r_z parallel to g) that is undefined, and the camera's y axis projected is used
/// instead, signed so the result is the limit of the normal case for a pure pitch: looking down
/// the image top (-y) points forward, looking up the image bottom (+y) does.
fn horizontal_forward(r_world_camera: &Matrix3<f64>, g: &Vector3<f64>) -> Vector3<f64> {
    let r_z = r_world_camera.column(2).into_owned();
    let d_z = r_z - g * g.dot(&r_z);
    let n = d_z.norm();
    if n > VERTICAL_VIEW_EPS {
        return d_z / n;
    }
    let r_y = r_world_camera.column(1).into_owned();
    let d_y = r_y - g * g.dot(&r_y);
    // up . r_z = -(g . r_z): +1 looking up, -1 looking down.
    let sign = if g.dot(&r_z) <= 0.0 { 1.0 } else { -1.0 };
    // r_y is orthogonal to r_z, hence horizontal to within VERTICAL_VIEW_EPS here: norm ~ 1.
    d_y * (sign / d_y.norm())
}

/// Released EVL gravity alignment: T_world_voxel with z up, y = horizontal camera forward, x = right.
///
/// The origin is the camera centre. `gravity_world` is gravity in world coordinates (any
/// magnitude); see [`DEFAULT_GRAVITY_WORLD`]. Never returns NaN for a finite pose, including a
/// camera looking straight up or down (see the module doc and the fallback on the camera y axis).
pub fn gravity_aligned_t_world_voxel(
    t_world_camera: &Se3,
    gravity_world: &Vector3<f64>,
) -> Result<Se3, GeomError> {
    let g = gravity_direction(gravity_world)?;
    Ok(aligned_with_direction(t_world_camera, &g))
}

/// [`gravity_aligned_t_world_voxel`] with the egovox world gravity (0, 0, -9.81).
pub fn gravity_aligned_t_world_voxel_default(t_world_camera: &Se3) -> Se3 {
    aligned_with_direction(t_world_camera, &-Vector3::z())
}

/// Released-code alignment for a unit gravity direction `g`.
fn aligned_with_direction(t_world_camera: &Se3, g: &Vector3<f64>) -> Se3 {
    let r_wc = t_world_camera.rotation.to_rotation_matrix().into_inner();
    let z = -g;
    let y = horizontal_forward(&r_wc, g);
    let x = y.cross(&z);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Se3::from_parts(
        Translation3::from(t_world_camera.translation.vector),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// EFM3D paper gravity alignment: R_wg = [g, normalize(d_z x g), normalize(d_z)], d_z = r_z - (g.r_z) g.
///
/// `g` is the unit gravity direction (down), so the paper's frame has x down, y left and z the
/// horizontal camera forward; it differs from the released code's frame (x right, y forward,
/// z up) only by relabelling axes: columns [-z_r, -x_r, y_r]. The same straight-up/down fallback
/// as the released variant applies. Only the rotation is defined by the paper; its origin is the
/// camera centre as in the released code.
pub fn paper_gravity_aligned_rotation(
    t_world_camera: &Se3,
    gravity_world: &Vector3<f64>,
) -> Result<Rotation3<f64>, GeomError> {
    let g = gravity_direction(gravity_world)?;
    let r_wc = t_world_camera.rotation.to_rotation_matrix().into_inner();
    let d = horizontal_forward(&r_wc, &g);
    let y = d.cross(&g).normalize();
    Ok(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        g, y, d,
    ])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::se3_exp;
    use nalgebra::{Point3, Vector6};

    /// A camera at `c` looking along world +x with image-down = world -z (level Aria-like pose).
    fn level_camera(c: Vector3<f64>) -> Se3 {
        let z_c = Vector3::x();
        let y_c = -Vector3::z();
        let x_c = y_c.cross(&z_c);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_c, y_c, z_c]));
        Se3::from_parts(
            Translation3::from(c),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    fn rot_cols(p: &Se3) -> [Vector3<f64>; 3] {
        let m = p.rotation.to_rotation_matrix().into_inner();
        [m.column(0).into(), m.column(1).into(), m.column(2).into()]
    }

    fn assert_orthonormal(m: &Matrix3<f64>) {
        assert!(m.iter().all(|v| v.is_finite()));
        assert!((m.transpose() * m - Matrix3::identity()).abs().max() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn level_camera_gives_forward_y_right_x() {
        let cam = level_camera(Vector3::new(1.0, 2.0, 1.5));
        let t = gravity_aligned_t_world_voxel(&cam, &Vector3::from(DEFAULT_GRAVITY_WORLD)).unwrap();
        let [x, y, z] = rot_cols(&t);
        assert!((z - Vector3::z()).norm() < 1e-12);
        assert!((y - Vector3::x()).norm() < 1e-12);
        // Camera right (camera x) is world -y here.
        assert!((x - (-Vector3::y())).norm() < 1e-12);
        assert!((x - rot_cols(&cam)[0]).norm() < 1e-12);
        assert_eq!(t.translation.vector, Vector3::new(1.0, 2.0, 1.5));
        // A point 1 m ahead of the camera lands at voxel-frame (0, 1, 0).
        let p = t.inverse_transform_point(&Point3::new(2.0, 2.0, 1.5));
        assert!((p.coords - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn pitch_and_roll_are_removed_yaw_kept() {
        let base = level_camera(Vector3::new(0.3, -0.7, 1.2));
        for (roll, pitch, yaw) in [(0.3, -0.5, 1.0), (-1.0, 0.8, -2.5), (0.0, 1.4, 0.2)] {
            // Roll about the optical axis, pitch about camera x, then yaw about world z.
            let local = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch)
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
            let world = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
            let cam = Se3::from_parts(base.translation, world * base.rotation * local);
            let t = gravity_aligned_t_world_voxel(&cam, &Vector3::new(0.0, 0.0, -9.81)).unwrap();
            assert_orthonormal(t.rotation.to_rotation_matrix().matrix());
            let [_, y, z] = rot_cols(&t);
            assert!((z - Vector3::z()).norm() < 1e-12);
            let expect_y = world * Vector3::x();
            assert!(
                (y - expect_y).norm() < 1e-9,
                "roll {roll} pitch {pitch} yaw {yaw}: {y:?}"
            );
            // Same result as the default-gravity helper.
            let d = gravity_aligned_t_world_voxel_default(&cam);
            assert!(d.rotation.angle_to(&t.rotation) < 1e-12);
        }
    }

    #[test]
    fn straight_up_and_down_fall_back_without_nan() {
        let base = level_camera(Vector3::zeros());
        for pitch in [std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2] {
            let cam = Se3::from_parts(
                base.translation,
                base.rotation * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch),
            );
            let t = gravity_aligned_t_world_voxel(&cam, &Vector3::new(0.0, 0.0, -9.81)).unwrap();
            let m = t.rotation.to_rotation_matrix().into_inner();
            assert_orthonormal(&m);
            let [_, y, z] = rot_cols(&t);
            assert!((z - Vector3::z()).norm() < 1e-12);
            // Limit of pitching a level camera: forward stays world +x.
            assert!((y - Vector3::x()).norm() < 1e-9, "pitch {pitch}: {y:?}");
            // Continuity with a camera tilted just short of vertical.
            let near = Se3::from_parts(
                base.translation,
                base.rotation * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch * 0.999),
            );
            let tn = gravity_aligned_t_world_voxel(&near, &Vector3::new(0.0, 0.0, -9.81)).unwrap();
            assert!(tn.rotation.angle_to(&t.rotation) < 1e-9);
            let r = paper_gravity_aligned_rotation(&cam, &Vector3::new(0.0, 0.0, -9.81)).unwrap();
            assert_orthonormal(r.matrix());
        }
    }

    #[test]
    fn other_gravity_direction() {
        // ADT-like Y-up world: gravity (0, -9.81, 0).
        let cam = se3_exp(&Vector6::new(0.1, 0.2, 0.3, 0.4, -1.1, 0.7));
        let t = gravity_aligned_t_world_voxel(&cam, &Vector3::new(0.0, -9.81, 0.0)).unwrap();
        let [_, y, z] = rot_cols(&t);
        assert!((z - Vector3::y()).norm() < 1e-12);
        assert!(y.y.abs() < 1e-12);
        // y is the optical axis with its vertical part removed: same direction.
        let r_z = rot_cols(&cam)[2];
        let d = Vector3::new(r_z.x, 0.0, r_z.z).normalize();
        assert!((y - d).norm() < 1e-12);
        assert!(matches!(
            gravity_aligned_t_world_voxel(&cam, &Vector3::zeros()),
            Err(GeomError::InvalidGravity { .. })
        ));
        assert!(paper_gravity_aligned_rotation(&cam, &Vector3::new(f64::NAN, 0.0, 1.0)).is_err());
    }

    #[test]
    fn paper_variant_is_a_relabelling_of_the_released_one() {
        let g = Vector3::new(0.1, -0.2, -9.7);
        for xi in [
            Vector6::new(0.0, 0.0, 0.0, 0.3, 0.2, 0.1),
            Vector6::new(1.0, -2.0, 0.5, -1.2, 2.0, 0.4),
        ] {
            let cam = se3_exp(&xi);
            let rel = gravity_aligned_t_world_voxel(&cam, &g).unwrap();
            let [xr, yr, zr] = rot_cols(&rel);
            let paper = paper_gravity_aligned_rotation(&cam, &g)
                .unwrap()
                .into_inner();
            assert_orthonormal(&paper);
            let gd = g.normalize();
            assert!((paper.column(0) - gd).norm() < 1e-12);
            assert!((paper.column(0) - (-zr)).norm() < 1e-12);
            assert!((paper.column(1) - (-xr)).norm() < 1e-12);
            assert!((paper.column(2) - yr).norm() < 1e-12);
            // The paper's formula, literally.
            let r_z = rot_cols(&cam)[2];
            let d = r_z - gd * gd.dot(&r_z);
            assert!((paper.column(1) - d.cross(&gd).normalize()).norm() < 1e-12);
            assert!((paper.column(2) - d.normalize()).norm() < 1e-12);
        }
    }
}
