//! Camera models of Aria data: Fisheye624 (FisheyeRadTanThinPrism) and Linear (pinhole).
//!
//! Formulas and validity rules follow projectaria_tools (REFERENCE.md section 2) and reproduce
//! its golden vectors (`testdata/vectors/fisheye624/`): projection to < 1e-9 px, unprojection to
//! < 1e-14 rad and the same valid/invalid verdict on every case.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::GeomError;
use crate::se3::Se3;

/// Newton iterations of the unprojection (projectaria_tools: 50).
pub const UNPROJECT_MAX_ITERATIONS: usize = 50;
/// Newton step size at which the f64 unprojection stops (projectaria_tools: 1e-7).
pub const UNPROJECT_TOLERANCE: f64 = 1e-7;
/// theta is clamped to this value during unprojection: 0.999 * pi / 2.
pub const UNPROJECT_MAX_THETA: f64 = 0.999 * std::f64::consts::FRAC_PI_2;
/// Below this |(x/z, y/z)| the fisheye projection uses theta/r = 1.
const SMALL_RADIUS: f64 = 1e-9;

/// Which projection model a calibration uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CameraModelKind {
    /// Fisheye624: 15 parameters [f, cu, cv, k0..k5, p0, p1, s0..s3].
    #[serde(rename = "FISHEYE624")]
    Fisheye624,
    /// Linear pinhole: 4 parameters [fx, fy, cx, cy].
    #[serde(rename = "LINEAR")]
    Linear,
}

impl CameraModelKind {
    /// Number of projection parameters the model takes.
    pub fn num_params(self) -> usize {
        match self {
            CameraModelKind::Fisheye624 => 15,
            CameraModelKind::Linear => 4,
        }
    }

    /// Parses the stored model name ("FISHEYE624" or "LINEAR", case-insensitive).
    pub fn from_name(name: &str) -> Result<Self, GeomError> {
        match name.to_ascii_uppercase().as_str() {
            "FISHEYE624" => Ok(CameraModelKind::Fisheye624),
            "LINEAR" => Ok(CameraModelKind::Linear),
            _ => Err(GeomError::UnknownCameraModel {
                name: name.to_owned(),
            }),
        }
    }

    /// The stored model name ("FISHEYE624" or "LINEAR").
    pub fn name(self) -> &'static str {
        match self {
            CameraModelKind::Fisheye624 => "FISHEYE624",
            CameraModelKind::Linear => "LINEAR",
        }
    }
}

/// Intrinsics and extrinsics of one camera stream.
///
/// Build it with [`CameraCalibration::new`], which validates; the fields are public for reading.
/// A hand-built value with the wrong parameter count projects to NaN (and `project` to None)
/// rather than panicking.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalibration {
    /// Stream label, e.g. "camera-rgb".
    pub label: String,
    /// Projection model.
    pub kind: CameraModelKind,
    /// Projection parameters in the model's order (see [`CameraModelKind`]).
    pub params: Vec<f64>,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Radius (px) around the principal point inside which pixels are valid; 0 = no limit.
    pub valid_radius: f64,
    /// Largest angle (rad) from the optical axis of a projectable point; 0 = no limit.
    pub max_solid_angle: f64,
    /// Pose of the camera in the device frame.
    pub t_device_camera: Se3,
    /// Sensor serial number (may be empty).
    pub serial: String,
}

impl CameraCalibration {
    /// Validates and builds a calibration: parameter count, finite values, positive focal and size.
    #[expect(
        clippy::too_many_arguments,
        reason = "mirrors the calibration record field by field"
    )]
    pub fn new(
        label: impl Into<String>,
        kind: CameraModelKind,
        params: Vec<f64>,
        width: u32,
        height: u32,
        valid_radius: f64,
        max_solid_angle: f64,
        t_device_camera: Se3,
        serial: impl Into<String>,
    ) -> Result<Self, GeomError> {
        let label = label.into();
        let expected = kind.num_params();
        if params.len() != expected {
            return Err(GeomError::ParamCount {
                label,
                kind,
                expected,
                got: params.len(),
            });
        }
        for (i, &v) in params.iter().enumerate() {
            if !v.is_finite() {
                return Err(GeomError::NonFinite {
                    what: format!("camera '{label}' parameter {i}"),
                    value: v,
                });
            }
        }
        let focals: &[f64] = match kind {
            CameraModelKind::Fisheye624 => &params[..1],
            CameraModelKind::Linear => &params[..2],
        };
        if let Some(&f) = focals.iter().find(|&&f| f <= 0.0) {
            return Err(GeomError::NonPositiveFocal { label, value: f });
        }
        if width == 0 || height == 0 {
            return Err(GeomError::EmptyImage {
                label,
                width,
                height,
            });
        }
        for (what, v) in [
            ("valid_radius", valid_radius),
            ("max_solid_angle", max_solid_angle),
        ] {
            if !v.is_finite() {
                return Err(GeomError::NonFinite {
                    what: format!("camera '{label}' {what}"),
                    value: v,
                });
            }
            if v < 0.0 {
                return Err(GeomError::NegativeLimit {
                    label,
                    what,
                    value: v,
                });
            }
        }
        let t = t_device_camera.translation.vector;
        let q = t_device_camera.rotation.quaternion().coords;
        if let Some(&v) = t.iter().chain(q.iter()).find(|v| !v.is_finite()) {
            return Err(GeomError::NonFinite {
                what: format!("camera '{label}' T_device_camera"),
                value: v,
            });
        }
        Ok(Self {
            label,
            kind,
            params,
            width,
            height,
            valid_radius,
            max_solid_angle,
            t_device_camera,
            serial: serial.into(),
        })
    }

    /// Pose of the device in the camera frame (inverse of `t_device_camera`).
    pub fn t_camera_device(&self) -> Se3 {
        self.t_device_camera.inverse()
    }

    /// Principal point (cu, cv) in pixels.
    pub fn principal_point(&self) -> Vector2<f64> {
        let p = &self.params;
        let (i, j) = match self.kind {
            CameraModelKind::Fisheye624 => (1, 2),
            CameraModelKind::Linear => (2, 3),
        };
        match (p.get(i), p.get(j)) {
            (Some(&cu), Some(&cv)) => Vector2::new(cu, cv),
            _ => Vector2::repeat(f64::NAN),
        }
    }

    /// Focal lengths (fx, fy) in pixels; Fisheye624 has a single focal, returned twice.
    pub fn focal(&self) -> Vector2<f64> {
        match (self.kind, self.params.as_slice()) {
            (CameraModelKind::Fisheye624, [f, ..]) => Vector2::new(*f, *f),
            (CameraModelKind::Linear, [fx, fy, ..]) => Vector2::new(*fx, *fy),
            _ => Vector2::repeat(f64::NAN),
        }
    }

    fn fisheye_params(&self) -> Option<&[f64; 15]> {
        self.params.as_slice().try_into().ok()
    }

    fn linear_params(&self) -> Option<&[f64; 4]> {
        self.params.as_slice().try_into().ok()
    }

    /// Projects a camera-frame point to pixels with no validity checks (projectaria_tools formula).
    pub fn project_no_checks(&self, p_cam: &Vector3<f64>) -> Vector2<f64> {
        match self.kind {
            CameraModelKind::Fisheye624 => match self.fisheye_params() {
                Some(p) => fisheye_project(p, p_cam),
                None => Vector2::repeat(f64::NAN),
            },
            CameraModelKind::Linear => match self.linear_params() {
                Some(&[fx, fy, cx, cy]) => {
                    Vector2::new(fx * p_cam.x / p_cam.z + cx, fy * p_cam.y / p_cam.z + cy)
                }
                None => Vector2::repeat(f64::NAN),
            },
        }
    }

    /// Whether a camera-frame point may be projected: finite, z > 0 and within `max_solid_angle`
    /// of the optical axis (when that is set).
    ///
    /// The golden vectors never separate these two rules (every rejected point behind the camera
    /// is also outside the cone or the image); z > 0 is kept even when the cone is wider than a
    /// hemisphere (Linear: pi) because the formulas mirror points behind the camera into the image.
    pub fn is_in_visible_cone(&self, p_cam: &Vector3<f64>) -> bool {
        if !(p_cam.x.is_finite() && p_cam.y.is_finite() && p_cam.z.is_finite()) || p_cam.z <= 0.0 {
            return false;
        }
        if self.max_solid_angle > 0.0 {
            let angle = p_cam.x.hypot(p_cam.y).atan2(p_cam.z);
            if angle > self.max_solid_angle {
                return false;
            }
        }
        true
    }

    /// Whether a pixel is valid: finite, in [-0.5, W-0.5] x [-0.5, H-0.5] (inclusive) and within
    /// `valid_radius` of the principal point (when that is set).
    pub fn is_pixel_valid(&self, px: &Vector2<f64>) -> bool {
        let (u, v) = (px.x, px.y);
        if !(u.is_finite() && v.is_finite()) {
            return false;
        }
        let in_image = u >= -0.5
            && u <= f64::from(self.width) - 0.5
            && v >= -0.5
            && v <= f64::from(self.height) - 0.5;
        if !in_image {
            return false;
        }
        if self.valid_radius > 0.0 {
            let d = px - self.principal_point();
            return d.norm_squared() <= self.valid_radius * self.valid_radius;
        }
        true
    }

    /// Projects a camera-frame point; None when it is behind the camera, outside the solid angle,
    /// outside the image or outside the valid radius (projectaria_tools verdict).
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if !self.is_in_visible_cone(p_cam) {
            return None;
        }
        let px = self.project_no_checks(p_cam);
        self.is_pixel_valid(&px).then_some(px)
    }

    /// Unprojects a pixel to a ray with z = 1, with no validity checks (Newton, projectaria_tools).
    pub fn unproject_no_checks(&self, px: &Vector2<f64>) -> Vector3<f64> {
        match self.kind {
            CameraModelKind::Fisheye624 => match self.fisheye_params() {
                Some(p) => fisheye_unproject(p, px),
                None => Vector3::repeat(f64::NAN),
            },
            CameraModelKind::Linear => match self.linear_params() {
                Some(&[fx, fy, cx, cy]) => Vector3::new((px.x - cx) / fx, (px.y - cy) / fy, 1.0),
                None => Vector3::repeat(f64::NAN),
            },
        }
    }

    /// Unprojects a valid pixel (see [`Self::is_pixel_valid`]) to a ray with z = 1; None otherwise.
    ///
    /// As in projectaria_tools only the pixel is checked, not the angle of the resulting ray.
    pub fn unproject(&self, px: &Vector2<f64>) -> Option<Vector3<f64>> {
        self.is_pixel_valid(px)
            .then(|| self.unproject_no_checks(px))
    }

    /// The calibration of the same camera with images resized by `s` (REFERENCE.md section 2).
    ///
    /// f' = f s, c' = s (c + 0.5) - 0.5, valid radius * s, width and height rounded; distortion,
    /// solid angle and pose unchanged. `s` should be positive and finite: the formulas are applied
    /// as they are (a size that does not fit a u32 saturates); use [`Self::try_rescale`] for an
    /// `s` that comes from outside.
    pub fn rescale(&self, s: f64) -> CameraCalibration {
        let mut params = self.params.clone();
        let (focal_count, centre) = match self.kind {
            CameraModelKind::Fisheye624 => (1, 1..3),
            CameraModelKind::Linear => (2, 2..4),
        };
        for f in params.iter_mut().take(focal_count) {
            *f *= s;
        }
        for c in params.iter_mut().take(centre.end).skip(centre.start) {
            *c = s * (*c + 0.5) - 0.5;
        }
        CameraCalibration {
            label: self.label.clone(),
            kind: self.kind,
            params,
            // `as` saturates (NaN -> 0), which is the documented behaviour for a bad `s`.
            width: (f64::from(self.width) * s).round() as u32,
            height: (f64::from(self.height) * s).round() as u32,
            valid_radius: self.valid_radius * s,
            max_solid_angle: self.max_solid_angle,
            t_device_camera: self.t_device_camera,
            serial: self.serial.clone(),
        }
    }

    /// [`Self::rescale`] that rejects a non-positive or non-finite `s` and one that empties or
    /// overflows the image size.
    pub fn try_rescale(&self, s: f64) -> Result<CameraCalibration, GeomError> {
        let fits = |v: f64| (1.0..=f64::from(u32::MAX)).contains(&v);
        let width = (f64::from(self.width) * s).round();
        let height = (f64::from(self.height) * s).round();
        if !(s.is_finite() && s > 0.0 && fits(width) && fits(height)) {
            return Err(GeomError::BadRescale {
                label: self.label.clone(),
                factor: s,
            });
        }
        Ok(self.rescale(s))
    }

    /// f32 projection with the checks of [`Self::project`], for hot paths (voxel lifting).
    ///
    /// Same formula evaluated in f32; agrees with the f64 path to ~1e-4 px on Aria cameras.
    pub fn project_f32(&self, p: [f32; 3]) -> Option<[f32; 2]> {
        let [x, y, z] = p;
        if !(x.is_finite() && y.is_finite() && z.is_finite()) || z <= 0.0 {
            return None;
        }
        if self.max_solid_angle > 0.0 && x.hypot(y).atan2(z) > self.max_solid_angle as f32 {
            return None;
        }
        let [u, v] = match self.kind {
            CameraModelKind::Fisheye624 => {
                let p = self.fisheye_params()?;
                let mut q = [0f32; 15];
                for (d, s) in q.iter_mut().zip(p) {
                    *d = *s as f32;
                }
                fisheye_project_f32(&q, x, y, z)
            }
            CameraModelKind::Linear => {
                let &[fx, fy, cx, cy] = self.linear_params()?;
                [fx as f32 * x / z + cx as f32, fy as f32 * y / z + cy as f32]
            }
        };
        if !(u.is_finite() && v.is_finite()) {
            return None;
        }
        let in_image =
            u >= -0.5 && u <= self.width as f32 - 0.5 && v >= -0.5 && v <= self.height as f32 - 0.5;
        if !in_image {
            return None;
        }
        if self.valid_radius > 0.0 {
            let c = self.principal_point();
            let (du, dv) = (u - c.x as f32, v - c.y as f32);
            let r = self.valid_radius as f32;
            if du * du + dv * dv > r * r {
                return None;
            }
        }
        Some([u, v])
    }
}

/// radial(theta) = 1 + k0 th^2 + ... + k5 th^12, and d/dtheta of theta * radial(theta).
fn radial_and_derivative(k: &[f64], theta: f64) -> (f64, f64) {
    let t2 = theta * theta;
    let mut radial = 1.0;
    let mut derivative = 1.0;
    let mut power = t2;
    for (i, &ki) in k.iter().enumerate() {
        radial += ki * power;
        derivative += (2 * i + 3) as f64 * ki * power;
        power *= t2;
    }
    (radial, derivative)
}

/// Tangential + thin-prism distortion of (xr, yr), with its 2x2 Jacobian [[du/dx, du/dy], [dv/dx, dv/dy]].
fn tangential_prism(p: &[f64; 15], xr: f64, yr: f64) -> ([f64; 2], [[f64; 2]; 2]) {
    let (p0, p1) = (p[9], p[10]);
    let (s0, s1, s2, s3) = (p[11], p[12], p[13], p[14]);
    let rd2 = xr * xr + yr * yr;
    let u = xr + (2.0 * xr * xr + rd2) * p0 + 2.0 * xr * yr * p1 + s0 * rd2 + s1 * rd2 * rd2;
    let v = yr + (2.0 * yr * yr + rd2) * p1 + 2.0 * xr * yr * p0 + s2 * rd2 + s3 * rd2 * rd2;
    let du_prism = 2.0 * (s0 + 2.0 * s1 * rd2);
    let dv_prism = 2.0 * (s2 + 2.0 * s3 * rd2);
    let cross = 2.0 * (xr * p1 + yr * p0);
    let jac = [
        [
            1.0 + 6.0 * xr * p0 + 2.0 * yr * p1 + du_prism * xr,
            cross + du_prism * yr,
        ],
        [
            cross + dv_prism * xr,
            1.0 + 2.0 * xr * p0 + 6.0 * yr * p1 + dv_prism * yr,
        ],
    ];
    ([u, v], jac)
}

fn fisheye_project(p: &[f64; 15], pt: &Vector3<f64>) -> Vector2<f64> {
    let (f, cu, cv) = (p[0], p[1], p[2]);
    let a = pt.x / pt.z;
    let b = pt.y / pt.z;
    let r = a.hypot(b);
    // atan, not atan2: the formula only serves z > 0.
    let theta = r.atan();
    let (radial, _) = radial_and_derivative(&p[3..9], theta);
    let scale = if r < SMALL_RADIUS {
        radial
    } else {
        radial * theta / r
    };
    let ([u, v], _) = tangential_prism(p, scale * a, scale * b);
    Vector2::new(f * u + cu, f * v + cv)
}

fn fisheye_unproject(p: &[f64; 15], px: &Vector2<f64>) -> Vector3<f64> {
    let (f, cu, cv) = (p[0], p[1], p[2]);
    let target = [(px.x - cu) / f, (px.y - cv) / f];
    // Newton on the tangential / thin-prism part, starting at the distorted point.
    let (mut xr, mut yr) = (target[0], target[1]);
    for _ in 0..UNPROJECT_MAX_ITERATIONS {
        let ([u, v], j) = tangential_prism(p, xr, yr);
        let (eu, ev) = (target[0] - u, target[1] - v);
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        if det == 0.0 || !det.is_finite() {
            break;
        }
        let dx = (j[1][1] * eu - j[0][1] * ev) / det;
        let dy = (-j[1][0] * eu + j[0][0] * ev) / det;
        xr += dx;
        yr += dy;
        if dx.hypot(dy) < UNPROJECT_TOLERANCE {
            break;
        }
    }
    let rd = xr.hypot(yr);
    if rd == 0.0 {
        return Vector3::new(0.0, 0.0, 1.0);
    }
    // Newton on theta for theta * radial(theta) = rd, theta kept below 0.999 * pi / 2.
    let k = &p[3..9];
    let mut theta = rd;
    for _ in 0..UNPROJECT_MAX_ITERATIONS {
        let (radial, dg) = radial_and_derivative(k, theta);
        let step = (rd - theta * radial) / dg;
        if !step.is_finite() {
            break;
        }
        theta += step;
        if theta.abs() >= UNPROJECT_MAX_THETA {
            theta = UNPROJECT_MAX_THETA.copysign(theta);
        }
        if step.abs() < UNPROJECT_TOLERANCE {
            break;
        }
    }
    let s = theta.tan() / rd;
    Vector3::new(s * xr, s * yr, 1.0)
}

fn fisheye_project_f32(p: &[f32; 15], x: f32, y: f32, z: f32) -> [f32; 2] {
    let a = x / z;
    let b = y / z;
    let r = a.hypot(b);
    let theta = r.atan();
    let t2 = theta * theta;
    let mut radial = 1.0f32;
    let mut power = t2;
    for &ki in &p[3..9] {
        radial += ki * power;
        power *= t2;
    }
    let scale = if r < 1e-6 { radial } else { radial * theta / r };
    let (xr, yr) = (scale * a, scale * b);
    let rd2 = xr * xr + yr * yr;
    let u =
        xr + (2.0 * xr * xr + rd2) * p[9] + 2.0 * xr * yr * p[10] + p[11] * rd2 + p[12] * rd2 * rd2;
    let v =
        yr + (2.0 * yr * yr + rd2) * p[10] + 2.0 * xr * yr * p[9] + p[13] * rd2 + p[14] * rd2 * rd2;
    [p[0] * u + p[1], p[0] * v + p[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ase_rgb() -> CameraCalibration {
        // REFERENCE.md section 2: ASE RGB calibration (704x704).
        let params = vec![
            297.6375381033778,
            357.6599197217746,
            349.1922497127481,
            0.3650890375644368,
            -0.1738082418112771,
            -0.7534945484033189,
            2.434788882752295,
            -2.57786220300886,
            0.8788483538598834,
            0.0008005198595407136,
            -0.000294237814554143,
            0.0,
            0.0,
            0.0,
            0.0,
        ];
        CameraCalibration::new(
            "camera-rgb",
            CameraModelKind::Fisheye624,
            params,
            704,
            704,
            353.75,
            1.0,
            Se3::identity(),
            "",
        )
        .unwrap()
    }

    fn pinhole(max_solid_angle: f64) -> CameraCalibration {
        CameraCalibration::new(
            "pinhole",
            CameraModelKind::Linear,
            vec![100.0, 100.0, 999.5, 999.5],
            2000,
            2000,
            0.0,
            max_solid_angle,
            Se3::identity(),
            "",
        )
        .unwrap()
    }

    #[test]
    fn optical_axis_maps_to_principal_point() {
        let c = ase_rgb();
        let px = c.project(&Vector3::new(0.0, 0.0, 2.0)).unwrap();
        assert_eq!(px, c.principal_point());
        assert_eq!(
            c.unproject_no_checks(&c.principal_point()),
            Vector3::new(0.0, 0.0, 1.0)
        );
        let f = c.project_f32([0.0, 0.0, 1.0]).unwrap();
        assert!((f64::from(f[0]) - px.x).abs() < 1e-4);
        // Just off axis: the theta/r := 1 branch and the general one agree.
        let a = c.project_no_checks(&Vector3::new(1e-10, 0.0, 1.0));
        let b = c.project_no_checks(&Vector3::new(1e-8, 0.0, 1.0));
        assert!(((b.x - a.x) / (1e-8 - 1e-10) - c.params[0]).abs() < 1e-3);
    }

    #[test]
    fn solid_angle_and_behind_camera_are_checked_on_their_own() {
        // No golden case isolates these checks (see the golden tests): the pixel of each point
        // here is inside the image, so only the cone rejects it.
        let c = pinhole(0.5);
        let inside = Vector3::new(0.5f64.tan() * 0.99, 0.0, 1.0);
        let outside = Vector3::new(0.5f64.tan() * 1.01, 0.0, 1.0);
        assert!(c.is_pixel_valid(&c.project_no_checks(&outside)));
        assert!(c.project(&inside).is_some());
        assert!(c.project(&outside).is_none());
        assert!(c.project_f32([outside.x as f32, 0.0, 1.0]).is_none());
        // Without a solid-angle limit, z > 0 still applies (a point behind projects mirrored).
        let c = pinhole(0.0);
        assert!(c.project(&outside).is_some());
        let behind = Vector3::new(0.1, 0.1, -1.0);
        assert!(c.is_pixel_valid(&c.project_no_checks(&behind)));
        assert!(c.project(&behind).is_none());
        assert!(c.project_f32([0.1, 0.1, -1.0]).is_none());
        assert!(c.project(&Vector3::new(f64::NAN, 0.0, 1.0)).is_none());
    }

    #[test]
    fn pixel_bounds_are_inclusive_half_pixel() {
        let c = pinhole(0.0);
        assert!(c.is_pixel_valid(&Vector2::new(-0.5, -0.5)));
        assert!(c.is_pixel_valid(&Vector2::new(1999.5, 1999.5)));
        assert!(!c.is_pixel_valid(&Vector2::new(-0.5000001, 10.0)));
        assert!(!c.is_pixel_valid(&Vector2::new(10.0, 1999.5000001)));
        let r = ase_rgb();
        let pp = r.principal_point();
        // Both inside the image; only the valid radius (353.75) separates them.
        assert!(r.is_pixel_valid(&(pp + Vector2::new(-353.7499, 0.0))));
        assert!(!r.is_pixel_valid(&(pp + Vector2::new(-353.7501, 0.0))));
        assert!(r.unproject(&(pp + Vector2::new(0.0, 353.76))).is_none());
    }

    #[test]
    fn unproject_clamps_theta_beyond_the_model() {
        // Far outside the image the polynomial cannot be inverted; theta saturates, no NaN.
        let c = ase_rgb();
        let ray = c.unproject_no_checks(&Vector2::new(5000.0, 349.0));
        assert!(ray.iter().all(|v| v.is_finite()));
        assert!(ray.x.hypot(ray.y).atan() <= UNPROJECT_MAX_THETA + 1e-12);
    }

    #[test]
    fn hand_built_calibration_with_wrong_count_does_not_panic() {
        let mut c = ase_rgb();
        c.params.pop();
        assert!(c.project(&Vector3::new(0.0, 0.0, 1.0)).is_none());
        assert!(c.unproject_no_checks(&Vector2::new(1.0, 1.0)).x.is_nan());
        assert!(c.project_f32([0.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn t_camera_device_is_the_inverse() {
        let mut c = ase_rgb();
        c.t_device_camera = crate::se3::se3_from_wxyz_t(
            0.9441858687689326,
            0.32640934382849085,
            0.029274992008313648,
            0.03336105995653155,
            [
                -0.007530096566173914,
                -0.01090854984158026,
                -0.003598063315542823,
            ],
        )
        .unwrap();
        let id = c.t_camera_device() * c.t_device_camera;
        assert!(id.translation.vector.norm() < 1e-15 && id.rotation.angle() < 1e-15);
    }

    #[test]
    fn model_names_round_trip() {
        for k in [CameraModelKind::Fisheye624, CameraModelKind::Linear] {
            assert_eq!(CameraModelKind::from_name(k.name()), Ok(k));
        }
        let e = CameraModelKind::from_name("SPHERICAL").unwrap_err();
        assert!(e.to_string().contains("SPHERICAL"));
    }
}
