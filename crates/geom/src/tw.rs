//! The pose and camera as the EFM3D reference stores them in its tensors (efm3d's `PoseTW` and
//! `CameraTW`), for the voxel lifter and the model's data, which must follow the reference to
//! the last guard.
//!
//! [`PoseTw`] keeps the 3x3 rotation as given (a float32 matrix from a checkpoint's data or a
//! snippet tensor is used exactly, not re-orthonormalised into a quaternion as [`Se3`] would).
//! [`CameraTw`] is the same Fisheye624 model as [`CameraCalibration`], in the reference's layout
//! (separate x and y focals and valid radii, the rig-to-camera pose) and with the reference's
//! `fisheye624_project` guards (z, x/z and y/z kept away from 0) and validity rule (pixel in
//! `[0, W-1] x [0, H-1]`, strictly inside the valid radius, z > 0), which differ from
//! projectaria_tools' verdicts that [`CameraCalibration::project`] follows. Both projections
//! agree on the projectaria_tools golden vectors (tests/fisheye624.rs).

use nalgebra::{Matrix3, Vector3};

use crate::camera::{CameraCalibration, CameraModelKind};
use crate::error::GeomError;
use crate::se3::{Se3, se3_from_matrix3x4};
use crate::stream::Stream;

/// A rigid transform `x -> r x + t` in f64, kept as a matrix (efm3d's `PoseTW`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseTw {
    /// Rotation, as given.
    pub r: Matrix3<f64>,
    /// Translation.
    pub t: Vector3<f64>,
}

impl PoseTw {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    /// From a PoseTW 12-vector: `R` row-major (9) then `t` (3).
    pub fn from_row12(v: &[f32]) -> Result<Self, GeomError> {
        if v.len() != 12 {
            return Err(GeomError::Layout {
                what: "a PoseTW row",
                expected: 12,
                got: v.len(),
            });
        }
        let f = |i: usize| f64::from(v[i]);
        Ok(Self {
            r: Matrix3::new(f(0), f(1), f(2), f(3), f(4), f(5), f(6), f(7), f(8)),
            t: Vector3::new(f(9), f(10), f(11)),
        })
    }

    /// The PoseTW 12-vector (`R` row-major then `t`).
    pub fn to_row12(&self) -> [f64; 12] {
        let r = &self.r;
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            self.t.x,
            self.t.y,
            self.t.z,
        ]
    }

    /// The pose of an [`Se3`] (its rotation as a matrix).
    pub fn from_se3(t: &Se3) -> Self {
        Self {
            r: t.rotation.to_rotation_matrix().into_inner(),
            t: t.translation.vector,
        }
    }

    /// The [`Se3`] of this pose; fails when the matrix is not a rotation.
    pub fn to_se3(&self) -> Result<Se3, GeomError> {
        let (m, t) = (&self.r, &self.t);
        se3_from_matrix3x4(&[
            [m[(0, 0)], m[(0, 1)], m[(0, 2)], t.x],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)], t.y],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)], t.z],
        ])
    }

    /// `self * other`.
    pub fn compose(&self, other: &PoseTw) -> PoseTw {
        PoseTw {
            r: self.r * other.r,
            t: self.r * other.t + self.t,
        }
    }

    /// The inverse transform (`R^T`, `-R^T t`).
    pub fn inverse(&self) -> PoseTw {
        let rt = self.r.transpose();
        PoseTw {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// Applies the transform to a point.
    pub fn transform(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }
}

/// One CameraTW row: size, focal, principal point, valid radius, `T_camera_rig`, Fisheye624
/// distortion `[k0..k5, p0, p1, s0..s3]` (efm3d's `CameraTW`).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraTw {
    /// Image width, px.
    pub width: f64,
    /// Image height, px.
    pub height: f64,
    /// Focal lengths (x, y), px.
    pub f: [f64; 2],
    /// Principal point (x, y), px.
    pub c: [f64; 2],
    /// Valid radius around the principal point (x, y), px.
    pub valid_radius: [f64; 2],
    /// The rig (device) in the camera frame.
    pub t_camera_rig: PoseTw,
    /// Fisheye624 distortion: radial `k0..k5`, tangential `p0, p1`, thin prism `s0..s3`.
    pub dist: [f64; 12],
}

impl CameraTw {
    /// From the 34-value CameraTW layout
    /// `[w, h, fx, fy, cx, cy, gain, exposure_s, valid_r_x, valid_r_y, T_camera_rig(12), dist(12)]`.
    pub fn from_row34(v: &[f32]) -> Result<Self, GeomError> {
        if v.len() != 34 {
            return Err(GeomError::Layout {
                what: "a Fisheye624 CameraTW row",
                expected: 34,
                got: v.len(),
            });
        }
        let f = |i: usize| f64::from(v[i]);
        let mut dist = [0.0; 12];
        for (k, d) in dist.iter_mut().enumerate() {
            *d = f(22 + k);
        }
        Ok(Self {
            width: f(0),
            height: f(1),
            f: [f(2), f(3)],
            c: [f(4), f(5)],
            valid_radius: [f(8), f(9)],
            t_camera_rig: PoseTw::from_row12(&v[10..22])?,
            dist,
        })
    }

    /// The CameraTW of a Fisheye624 calibration: `T_camera_rig` = `T_camera_device`; the valid
    /// radius is the calibration's (the images are black outside it), or EFM3D's convention
    /// (RGB 760/1408 x width, SLAM 0.5 x width) when the calibration has none.
    pub fn from_calibration(cal: &CameraCalibration, stream: Stream) -> Result<Self, GeomError> {
        if cal.kind != CameraModelKind::Fisheye624 {
            return Err(GeomError::UnsupportedModel {
                label: cal.label.clone(),
                kind: cal.kind,
                needed: CameraModelKind::Fisheye624,
            });
        }
        if cal.params.len() != 15 {
            return Err(GeomError::ParamCount {
                label: cal.label.clone(),
                kind: cal.kind,
                expected: 15,
                got: cal.params.len(),
            });
        }
        let p = &cal.params;
        let (w, h) = (f64::from(cal.width), f64::from(cal.height));
        let r = if cal.valid_radius > 0.0 {
            cal.valid_radius
        } else {
            match stream {
                Stream::Rgb => 760.0 / 1408.0 * w,
                Stream::SlamLeft | Stream::SlamRight => 0.5 * w,
            }
        };
        let mut dist = [0.0; 12];
        dist.copy_from_slice(&p[3..15]);
        Ok(Self {
            width: w,
            height: h,
            f: [p[0], p[0]],
            c: [p[1], p[2]],
            valid_radius: [r, r],
            t_camera_rig: PoseTw::from_se3(&cal.t_camera_device()),
            dist,
        })
    }

    /// The camera for an image resized by `(sx, sy)` (reference `CameraTW.scale`):
    /// f * s, c' = (c + 0.5) * s - 0.5, size and valid radius * s.
    pub fn scale(&self, sx: f64, sy: f64) -> Self {
        Self {
            width: self.width * sx,
            height: self.height * sy,
            f: [self.f[0] * sx, self.f[1] * sy],
            c: [(self.c[0] + 0.5) * sx - 0.5, (self.c[1] + 0.5) * sy - 0.5],
            valid_radius: [self.valid_radius[0] * sx, self.valid_radius[1] * sy],
            t_camera_rig: self.t_camera_rig,
            dist: self.dist,
        }
    }

    /// Fisheye624 projection of a camera-frame point (reference `fisheye624_project`, including
    /// its guards against z = 0 and a, b = 0); no validity checks (see [`Self::is_valid`]).
    pub fn project(&self, p: &Vector3<f64>) -> [f64; 2] {
        const EPS: f64 = 1e-9;
        let sign_plus = |x: f64| if x < 0.0 { -1.0 } else { 1.0 };
        let z = if p.z.abs() < EPS {
            EPS * sign_plus(p.z)
        } else {
            p.z
        };
        let guard = |x: f64| if x.abs() < EPS { EPS * sign_plus(x) } else { x };
        let a = guard(p.x / z);
        let b = guard(p.y / z);
        // the reference's `torch.norm` (a square root of the sum; `hypot` is several times slower)
        let r = (a * a + b * b).sqrt();
        let th = r.atan();
        let (ca, cb) = if r < EPS { (1.0, 1.0) } else { (a / r, b / r) };
        let th2 = th * th;
        let mut th_k = th;
        let mut pow = th * th2;
        for k in &self.dist[..6] {
            th_k += k * pow;
            pow *= th2;
        }
        let (xr, yr) = (th_k * ca, th_k * cb);
        let [p0, p1, s0, s1, s2, s3] = [
            self.dist[6],
            self.dist[7],
            self.dist[8],
            self.dist[9],
            self.dist[10],
            self.dist[11],
        ];
        let rd2 = xr * xr + yr * yr;
        let rd4 = rd2 * rd2;
        let u = xr + ((2.0 * xr * xr + rd2) * p0 + 2.0 * xr * yr * p1) + (s0 * rd2 + s1 * rd4);
        let v = yr + ((2.0 * yr * yr + rd2) * p1 + 2.0 * xr * yr * p0) + (s2 * rd2 + s3 * rd4);
        [u * self.f[0] + self.c[0], v * self.f[1] + self.c[1]]
    }

    /// Reference validity of a projection: `0 <= u <= W-1`, `0 <= v <= H-1`, strictly inside
    /// the valid radius (per axis), and the point in front of the camera.
    pub fn is_valid(&self, uv: [f64; 2], z: f64) -> bool {
        let in_image =
            uv[0] >= 0.0 && uv[0] <= self.width - 1.0 && uv[1] >= 0.0 && uv[1] <= self.height - 1.0;
        let du = (uv[0] - self.c[0]) / self.valid_radius[0];
        let dv = (uv[1] - self.c[1]) / self.valid_radius[1];
        in_image && du * du + dv * dv < 1.0 && z > 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_rows_round_trip_and_compose() {
        let rows: [f32; 12] = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 2.0, 3.0];
        let p = PoseTw::from_row12(&rows).unwrap();
        let back: Vec<f32> = p.to_row12().iter().map(|&x| x as f32).collect();
        assert_eq!(back, rows);
        let q = p.compose(&p.inverse());
        assert!((q.r - Matrix3::identity()).abs().max() < 1e-12);
        assert!(q.t.abs().max() < 1e-12);
        let x = Vector3::new(0.5, -0.25, 2.0);
        let se3 = p.to_se3().unwrap();
        assert!(
            (se3 * nalgebra::Point3::from(x))
                .coords
                .metric_distance(&p.transform(&x))
                < 1e-12
        );
        let again = PoseTw::from_se3(&se3);
        assert!((again.r - p.r).abs().max() < 1e-12 && again.t == p.t);
        let err = PoseTw::from_row12(&rows[..11]).unwrap_err();
        assert_eq!(err.to_string(), "a PoseTW row has 12 values, got 11");
        let mut bad = rows;
        bad[0] = 2.0;
        assert!(PoseTw::from_row12(&bad).unwrap().to_se3().is_err());
    }

    #[test]
    fn camera_row_and_scale_follow_the_reference() {
        let mut row = [0f32; 34];
        row[..6].copy_from_slice(&[640.0, 480.0, 300.0, 310.0, 319.5, 239.5]);
        row[8..10].copy_from_slice(&[320.0, 320.0]);
        row[10..22].copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        let cam = CameraTw::from_row34(&row).unwrap();
        assert_eq!(cam.f, [300.0, 310.0]);
        // The optical axis lands on the principal point, and halving the image keeps it there
        // (pixel centres: c' = (c + 0.5) s - 0.5).
        let axis = Vector3::new(0.0, 0.0, 1.0);
        let uv = cam.project(&axis);
        assert!(
            (uv[0] - 319.5).abs() < 1e-6 && (uv[1] - 239.5).abs() < 1e-6,
            "{uv:?}"
        );
        assert!(cam.is_valid(uv, 1.0));
        assert!(!cam.is_valid(uv, -1.0), "behind the camera");
        let half = cam.scale(0.5, 0.5);
        assert_eq!(half.c, [159.5, 119.5]);
        let uv = half.project(&axis);
        assert!((uv[0] - 159.5).abs() < 1e-6, "{uv:?}");
        // Points on the guards (z = 0, on the axis) stay finite.
        for p in [Vector3::new(0.0, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0)] {
            let uv = cam.project(&p);
            assert!(uv[0].is_finite() && uv[1].is_finite(), "{p:?}: {uv:?}");
        }
        let err = CameraTw::from_row34(&row[..30]).unwrap_err();
        assert!(err.to_string().contains("34 values, got 30"), "{err}");
    }
}
