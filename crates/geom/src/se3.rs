//! Rigid poses: construction from stored forms, and the SE(3) exponential and logarithm.
//!
//! Poses are written `t_a_b`: they map points in frame b into frame a.

use nalgebra::{
    Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};

use crate::error::GeomError;

/// The pose type of egovox: a rigid transform in f64.
pub type Se3 = Isometry3<f64>;

/// Accepted deviation of a stored quaternion's norm from 1 before it is rejected.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Accepted largest entry of |R^T R - I| for a stored rotation matrix before it is rejected.
pub const ROTATION_ORTHOGONALITY_TOLERANCE: f64 = 1e-3;

/// Below this rotation angle (rad) the exp/log coefficients use their Taylor series.
const SMALL_ANGLE: f64 = 1e-2;

fn check_finite(what: &str, value: f64) -> Result<(), GeomError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(GeomError::NonFinite {
            what: what.to_owned(),
            value,
        })
    }
}

/// Builds a pose from a Hamilton quaternion (w, x, y, z) and a translation, renormalising the quaternion.
pub fn se3_from_wxyz_t(w: f64, x: f64, y: f64, z: f64, t: [f64; 3]) -> Result<Se3, GeomError> {
    for (what, v) in [
        ("quaternion w", w),
        ("quaternion x", x),
        ("quaternion y", y),
        ("quaternion z", z),
        ("translation x", t[0]),
        ("translation y", t[1]),
        ("translation z", t[2]),
    ] {
        check_finite(what, v)?;
    }
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(GeomError::QuaternionNorm {
            norm,
            tolerance: QUATERNION_NORM_TOLERANCE,
        });
    }
    let rotation = UnitQuaternion::new_normalize(q);
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        rotation,
    ))
}

/// Splits a pose into its quaternion ([w, x, y, z], as stored, sign untouched) and translation.
pub fn se3_to_wxyz_t(pose: &Se3) -> ([f64; 4], [f64; 3]) {
    let q = pose.rotation.quaternion();
    let t = pose.translation.vector;
    ([q.w, q.i, q.j, q.k], [t.x, t.y, t.z])
}

/// Builds a pose from a row-major 3x4 matrix [R | t], projecting R onto the nearest rotation.
///
/// Rejects non-finite entries, reflections and matrices that are not orthonormal within
/// [`ROTATION_ORTHOGONALITY_TOLERANCE`].
pub fn se3_from_matrix3x4(m: &[[f64; 4]; 3]) -> Result<Se3, GeomError> {
    for (r, row) in m.iter().enumerate() {
        for (c, &v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(GeomError::NonFinite {
                    what: format!("3x4 pose matrix entry ({r}, {c})"),
                    value: v,
                });
            }
        }
    }
    let r = Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    );
    let determinant = r.determinant();
    let orthogonality_error = (r.transpose() * r - Matrix3::identity()).abs().max();
    if determinant <= 0.0 || orthogonality_error > ROTATION_ORTHOGONALITY_TOLERANCE {
        return Err(GeomError::NotARotation {
            determinant,
            orthogonality_error,
        });
    }
    // Shepperd's method; nalgebra's iterative `from_matrix` starts at identity and stalls at
    // exactly 180-degree rotations.
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        nearest_rotation(&r),
    ));
    Ok(Isometry3::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        rotation,
    ))
}

/// Nearest rotation in the Frobenius norm (polar decomposition via SVD), for a matrix close to one.
fn nearest_rotation(r: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = r.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let mut d = Matrix3::identity();
            if (u * v_t).determinant() < 0.0 {
                d[(2, 2)] = -1.0;
            }
            u * d * v_t
        }
        // Unreachable when both factors are requested; keep the input rather than panic.
        _ => *r,
    }
}

/// The skew-symmetric matrix `[v]x` with `[v]x w = v x w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rotation vector (axis * angle, angle in [0, pi]) of a unit quaternion, accurate near 0 and pi.
pub fn so3_log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    // q and -q are the same rotation; w >= 0 keeps the angle in [0, pi].
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n < 1e-8 {
        // atan(n/w) ~ n/w - (n/w)^3/3, and w ~ 1 here.
        v * (2.0 / w) * (1.0 - n * n / (3.0 * w * w))
    } else {
        v * (2.0 * n.atan2(w) / n)
    }
}

/// Unit quaternion of a rotation vector (axis * angle).
pub fn so3_exp(omega: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta = omega.norm();
    let half = 0.5 * theta;
    let k = if theta < SMALL_ANGLE {
        // sin(theta/2)/theta
        0.5 - theta * theta / 48.0 + theta.powi(4) / 3840.0
    } else {
        half.sin() / theta
    };
    UnitQuaternion::new_normalize(Quaternion::new(
        half.cos(),
        k * omega.x,
        k * omega.y,
        k * omega.z,
    ))
}

/// The left Jacobian V of SO(3): t = V * rho in the SE(3) exponential.
pub fn so3_left_jacobian(omega: &Vector3<f64>) -> Matrix3<f64> {
    let theta = omega.norm();
    let w = hat(omega);
    let (a, b) = if theta < SMALL_ANGLE {
        let t2 = theta * theta;
        (
            0.5 - t2 / 24.0 + t2 * t2 / 720.0,
            1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0,
        )
    } else {
        let s = (0.5 * theta).sin();
        (
            2.0 * s * s / (theta * theta),
            (theta - theta.sin()) / (theta * theta * theta),
        )
    };
    Matrix3::identity() + w * a + w * w * b
}

/// Inverse of [`so3_left_jacobian`], in closed form.
pub fn so3_left_jacobian_inverse(omega: &Vector3<f64>) -> Matrix3<f64> {
    let theta = omega.norm();
    let w = hat(omega);
    let c = if theta < SMALL_ANGLE {
        let t2 = theta * theta;
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    } else {
        let half = 0.5 * theta;
        (1.0 - half * half.cos() / half.sin()) / (theta * theta)
    };
    Matrix3::identity() - w * 0.5 + w * w * c
}

/// SE(3) logarithm: the twist [rho (translation part), omega (rotation vector)] with exp(twist) = pose.
pub fn se3_log(pose: &Se3) -> Vector6<f64> {
    let omega = so3_log(&pose.rotation);
    let rho = so3_left_jacobian_inverse(&omega) * pose.translation.vector;
    Vector6::new(rho.x, rho.y, rho.z, omega.x, omega.y, omega.z)
}

/// SE(3) exponential of a twist [rho, omega]: rotation exp(omega), translation V(omega) * rho.
pub fn se3_exp(twist: &Vector6<f64>) -> Se3 {
    let rho = Vector3::new(twist[0], twist[1], twist[2]);
    let omega = Vector3::new(twist[3], twist[4], twist[5]);
    let t = so3_left_jacobian(&omega) * rho;
    Isometry3::from_parts(Translation3::from(t), so3_exp(&omega))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn pose_close(a: &Se3, b: &Se3, tol: f64) -> bool {
        let dr = a.rotation.angle_to(&b.rotation);
        let dt = (a.translation.vector - b.translation.vector).norm();
        dr <= tol && dt <= tol
    }

    fn sample_twists() -> Vec<Vector6<f64>> {
        let mut out = Vec::new();
        let axes = [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(0.3, -0.5, 0.8).normalize(),
            Vector3::new(-1.0, 2.0, 0.5).normalize(),
        ];
        let angles = [
            0.0,
            1e-12,
            1e-7,
            1e-3,
            0.009,
            0.011,
            0.5,
            1.0,
            2.0,
            3.0,
            PI - 1e-6,
        ];
        for axis in axes {
            for &angle in &angles {
                let w = axis * angle;
                out.push(Vector6::new(0.4, -1.2, 2.5, w.x, w.y, w.z));
            }
        }
        out
    }

    #[test]
    fn wxyz_round_trip_and_renormalises() {
        let p = se3_from_wxyz_t(
            0.9441858687689326,
            0.32640934382849085,
            0.029274992008313648,
            0.03336105995653155,
            [1.0, 2.0, 3.0],
        )
        .unwrap();
        let (q, t) = se3_to_wxyz_t(&p);
        assert!((q[0] - 0.9441858687689326).abs() < 1e-12);
        assert!((q[1] - 0.32640934382849085).abs() < 1e-12);
        assert_eq!(t, [1.0, 2.0, 3.0]);
        let p = se3_from_wxyz_t(1.0005, 0.0, 0.0, 0.0, [0.0; 3]).unwrap();
        assert!((p.rotation.quaternion().norm() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn wxyz_rejects_bad_norm_and_nan() {
        let e = se3_from_wxyz_t(1.1, 0.0, 0.0, 0.0, [0.0; 3]).unwrap_err();
        assert!(matches!(e, GeomError::QuaternionNorm { norm, .. } if (norm - 1.1).abs() < 1e-12));
        assert!(e.to_string().contains("1.1"), "{e}");
        let e = se3_from_wxyz_t(f64::NAN, 0.0, 0.0, 0.0, [0.0; 3]).unwrap_err();
        assert!(e.to_string().contains("quaternion w"), "{e}");
        let e = se3_from_wxyz_t(1.0, 0.0, 0.0, 0.0, [0.0, f64::INFINITY, 0.0]).unwrap_err();
        assert!(e.to_string().contains("translation y"), "{e}");
    }

    #[test]
    fn matrix3x4_round_trip_orthonormalises_and_rejects() {
        let p = se3_exp(&Vector6::new(0.1, 0.2, 0.3, 0.4, -0.5, 0.6));
        let r = p.rotation.to_rotation_matrix();
        let mut m = [[0.0; 4]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().take(3).enumerate() {
                *v = r[(i, j)];
            }
            row[3] = p.translation.vector[i];
        }
        assert!(pose_close(&se3_from_matrix3x4(&m).unwrap(), &p, 1e-14));
        // Small noise is projected away.
        let mut noisy = m;
        noisy[0][1] += 1e-5;
        let q = se3_from_matrix3x4(&noisy).unwrap();
        let rm = q.rotation.to_rotation_matrix();
        let err = (rm.matrix().transpose() * rm.matrix() - Matrix3::identity())
            .abs()
            .max();
        assert!(err < 1e-14);
        assert!(pose_close(&q, &p, 1e-5));
        // A reflection and a scaled matrix are not rotations.
        let mut refl = m;
        for row in refl.iter_mut() {
            row[0] = -row[0];
        }
        assert!(matches!(
            se3_from_matrix3x4(&refl),
            Err(GeomError::NotARotation { .. })
        ));
        let mut scaled = m;
        for row in scaled.iter_mut() {
            for v in row.iter_mut().take(3) {
                *v *= 1.1;
            }
        }
        let e = se3_from_matrix3x4(&scaled).unwrap_err();
        assert!(e.to_string().contains("not a rotation"), "{e}");
        // Half turns are not lost (nalgebra's iterative projection would return identity here).
        let half_turn = [
            [-1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        let h = se3_from_matrix3x4(&half_turn).unwrap();
        assert!((h.rotation.angle() - PI).abs() < 1e-12);
        assert!((h.rotation * Vector3::x() + Vector3::x()).norm() < 1e-12);
        let mut nan = m;
        nan[2][3] = f64::NAN;
        assert!(
            se3_from_matrix3x4(&nan)
                .unwrap_err()
                .to_string()
                .contains("(2, 3)")
        );
    }

    #[test]
    fn exp_log_round_trips() {
        for xi in sample_twists() {
            let p = se3_exp(&xi);
            let back = se3_log(&p);
            assert!((back - xi).norm() < 1e-9, "xi {xi:?} back {back:?}");
            assert!(pose_close(&se3_exp(&back), &p, 1e-12));
        }
    }

    #[test]
    fn log_near_and_at_pi() {
        for angle in [PI - 1e-9, PI, PI + 1e-9] {
            let axis = Vector3::new(0.2, 0.9, -0.3).normalize();
            let p = Isometry3::from_parts(
                Translation3::new(0.5, -0.25, 2.0),
                UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle),
            );
            let xi = se3_log(&p);
            let omega = Vector3::new(xi[3], xi[4], xi[5]);
            assert!((omega.norm() - PI).abs() < 2e-9, "angle {}", omega.norm());
            assert!(omega.cross(&axis).norm() < 1e-8);
            assert!(pose_close(&se3_exp(&xi), &p, 1e-9));
        }
    }

    #[test]
    fn exp_is_a_screw_motion_not_separate_parts() {
        // Rotation pi/2 about z with rho = x: t = V rho = (sin t / t, (1 - cos t) / t, 0).
        let th = PI / 2.0;
        let p = se3_exp(&Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, th));
        let t = p.translation.vector;
        assert!((t - Vector3::new(th.sin() / th, (1.0 - th.cos()) / th, 0.0)).norm() < 1e-15);
        // Tiny rotations: translation ~ rho + omega x rho / 2.
        let p = se3_exp(&Vector6::new(1.0, 2.0, 3.0, 1e-9, 0.0, 0.0));
        let expect = Vector3::new(1.0, 2.0, 3.0)
            + Vector3::new(1e-9, 0.0, 0.0).cross(&Vector3::new(1.0, 2.0, 3.0)) * 0.5;
        assert!((p.translation.vector - expect).norm() < 1e-15);
        // Pure translation.
        let p = se3_exp(&Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0));
        assert_eq!(p.translation.vector, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(se3_log(&p), Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0));
    }

    #[test]
    fn jacobian_inverse_is_inverse_across_branch() {
        for theta in [0.0, 1e-6, 0.0099, 0.0101, 1.0, 3.0] {
            let omega = Vector3::new(0.6, 0.0, 0.8) * theta;
            let prod = so3_left_jacobian(&omega) * so3_left_jacobian_inverse(&omega);
            assert!(
                (prod - Matrix3::identity()).abs().max() < 1e-13,
                "theta {theta}"
            );
        }
    }

    #[test]
    fn exp_of_sum_matches_composition_for_commuting_twists() {
        // Twists along the same screw axis commute: exp(a xi) exp(b xi) = exp((a+b) xi).
        let xi = Vector6::new(0.3, -0.2, 0.5, 0.1, 0.7, -0.4);
        let lhs = se3_exp(&(xi * 0.3)) * se3_exp(&(xi * 0.9));
        assert!(pose_close(&lhs, &se3_exp(&(xi * 1.2)), 1e-13));
    }
}
