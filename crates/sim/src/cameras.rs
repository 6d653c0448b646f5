//! The simulated Aria rig: RGB 240x240 (the ASE Fisheye624 calibration rescaled from 704) and
//! the two SLAM cameras at 320x240 (real ADT intrinsics and extrinsics rescaled from 640x480),
//! plus the per-pixel ray tables the renderer casts.
//!
//! Rendering straight through these calibrations with each camera's `T_device_camera`
//! reproduces Aria's sideways image orientation: the extrinsics already encode it.

use egovox_geom::{CameraCalibration, CameraModelKind, Se3, se3_from_wxyz_t};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2};

/// Which stream a camera is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stream {
    /// `camera-rgb`, 240x240 colour.
    Rgb,
    /// `camera-slam-left`, 320x240 grey (the device frame).
    SlamLeft,
    /// `camera-slam-right`, 320x240 grey.
    SlamRight,
}

impl Stream {
    /// All streams in output order.
    pub const ALL: [Stream; 3] = [Stream::Rgb, Stream::SlamLeft, Stream::SlamRight];

    /// Aria label.
    pub fn label(self) -> &'static str {
        match self {
            Stream::Rgb => "camera-rgb",
            Stream::SlamLeft => "camera-slam-left",
            Stream::SlamRight => "camera-slam-right",
        }
    }

    /// Synthetic serial number (written as `camera_serial` in the observations).
    pub fn serial(self) -> &'static str {
        match self {
            Stream::Rgb => "sim-camera-rgb",
            Stream::SlamLeft => "sim-camera-slam-left",
            Stream::SlamRight => "sim-camera-slam-right",
        }
    }

    /// Index 0..3 in [`Stream::ALL`].
    pub fn index(self) -> usize {
        match self {
            Stream::Rgb => 0,
            Stream::SlamLeft => 1,
            Stream::SlamRight => 2,
        }
    }
}

/// ASE RGB Fisheye624 parameters at 704x704 (REFERENCE.md section 2).
pub const ASE_RGB_704_PARAMS: [f64; 15] = [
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
/// ASE RGB T_device_camera rotation (w, x, y, z) and translation (m).
#[expect(
    clippy::excessive_precision,
    reason = "digits as published (REFERENCE.md section 2)"
)]
pub const ASE_RGB_T_DEVICE_CAMERA: ([f64; 4], [f64; 3]) = (
    [
        0.9441858687689326,
        0.32640934382849085,
        0.029274992008313648,
        0.033361059956531547,
    ],
    [
        -0.007530096566173914,
        -0.010908549841580260,
        -0.003598063315542823,
    ],
);

/// ADT left SLAM Fisheye624 parameters at 640x480.
pub const ADT_SLAM_LEFT_640_PARAMS: [f64; 15] = [
    241.0924812381835,
    316.6383122025797,
    237.0248677681421,
    -0.02556123097687011,
    0.09847331936104091,
    -0.06750086779081803,
    0.009484251398731337,
    0.002331757393673257,
    -0.0005746307420191288,
    0.001146236083742114,
    -0.001498851487358559,
    -0.00123337629770084,
    -0.0001196746852568052,
    0.002285696451761395,
    -5.648804313856532e-05,
];
/// ADT right SLAM Fisheye624 parameters at 640x480.
pub const ADT_SLAM_RIGHT_640_PARAMS: [f64; 15] = [
    241.0794006560098,
    317.8779842776632,
    238.2045722980715,
    -0.02534979127436547,
    0.09753838193062647,
    -0.06689939727565536,
    0.009687761670493508,
    0.002042581073899968,
    -0.0005031942332718731,
    0.001744406294412929,
    -0.001044008737194999,
    -0.001334316595204881,
    -6.986144768824731e-05,
    0.002315182367423934,
    0.0001963854025410266,
];
/// ADT right SLAM T_device_camera rotation (w, x, y, z) and translation (m).
pub const ADT_SLAM_RIGHT_T_DEVICE_CAMERA: ([f64; 4], [f64; 3]) = (
    [
        0.7868006326388833,
        0.6165445004524356,
        0.00679830987936722,
        0.027774564329505584,
    ],
    [
        0.005676756063494369,
        -0.1121530885719574,
        -0.08683891768170658,
    ],
);

fn pose(q: [f64; 4], t: [f64; 3]) -> Se3 {
    // The constants above are unit quaternions; normalisation inside keeps this infallible.
    se3_from_wxyz_t(q[0], q[1], q[2], q[3], t).unwrap_or_else(|_| Se3::identity())
}

/// The calibration of one simulated stream, at the size the simulator renders.
pub fn calibration(stream: Stream) -> CameraCalibration {
    let (params, w, h, radius, angle, t_dc, scale) = match stream {
        Stream::Rgb => (
            ASE_RGB_704_PARAMS,
            704,
            704,
            353.75,
            1.0,
            pose(ASE_RGB_T_DEVICE_CAMERA.0, ASE_RGB_T_DEVICE_CAMERA.1),
            240.0 / 704.0,
        ),
        Stream::SlamLeft => (
            ADT_SLAM_LEFT_640_PARAMS,
            640,
            480,
            330.0,
            1.4,
            Se3::identity(),
            0.5,
        ),
        Stream::SlamRight => (
            ADT_SLAM_RIGHT_640_PARAMS,
            640,
            480,
            330.0,
            1.4,
            pose(
                ADT_SLAM_RIGHT_T_DEVICE_CAMERA.0,
                ADT_SLAM_RIGHT_T_DEVICE_CAMERA.1,
            ),
            0.5,
        ),
    };
    let native = CameraCalibration {
        label: stream.label().to_owned(),
        kind: CameraModelKind::Fisheye624,
        params: params.to_vec(),
        width: w,
        height: h,
        valid_radius: radius,
        max_solid_angle: angle,
        t_device_camera: t_dc,
        serial: stream.serial().to_owned(),
    };
    native.rescale(scale)
}

/// Rotation from the device frame to the walker's head frame (x forward, y left, z up) such
/// that the RGB camera looks straight ahead with image +x pointing down (Aria's sideways
/// mounting: rotate the stored image 90 degrees clockwise to make it upright).
pub fn r_head_device() -> UnitQuaternion<f64> {
    // Columns: RGB camera axes in the head frame: x = down, y = left, z = forward.
    let r_head_rgb = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        0.0, 1.0, 0.0, //
        -1.0, 0.0, 0.0,
    ));
    let r_device_rgb = calibration(Stream::Rgb).t_device_camera.rotation;
    UnitQuaternion::from_rotation_matrix(&r_head_rgb) * r_device_rgb.inverse()
}

/// Per-pixel unit rays of a camera (camera frame), fixed for the whole sequence.
#[derive(Debug, Clone)]
pub struct RayTable {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Unit ray per pixel (row-major); None where the pixel is invalid (outside the valid
    /// radius or beyond the maximum angle).
    pub rays: Vec<Option<[f32; 3]>>,
    /// Normalised radius from the principal point (0 at centre, 1 at the valid radius), for vignetting.
    pub radius: Vec<f32>,
}

impl RayTable {
    /// Unprojects every pixel centre (integer coordinates) once.
    pub fn new(cal: &CameraCalibration) -> Self {
        let (w, h) = (cal.width as usize, cal.height as usize);
        let pp = cal.principal_point();
        let mut rays = Vec::with_capacity(w * h);
        let mut radius = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let px = Vector2::new(u as f64, v as f64);
                let ray = pixel_ray(cal, &px);
                rays.push(ray);
                let r = (px - pp).norm() / cal.valid_radius.max(1.0);
                radius.push(r as f32);
            }
        }
        Self {
            width: w,
            height: h,
            rays,
            radius,
        }
    }
}

/// The unit camera-frame ray of a pixel when the pixel is valid and its ray lies inside the
/// camera's visible cone; the exact rule the GT depth uses.
pub fn pixel_ray(cal: &CameraCalibration, px: &Vector2<f64>) -> Option<[f32; 3]> {
    let ray = cal.unproject(px)?;
    if !ray.iter().all(|v| v.is_finite()) || !cal.is_in_visible_cone(&ray) {
        return None;
    }
    let n = ray.normalize();
    Some([n.x as f32, n.y as f32, n.z as f32])
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn rescaled_sizes_and_radii() {
        let rgb = calibration(Stream::Rgb);
        assert_eq!((rgb.width, rgb.height), (240, 240));
        assert!((rgb.valid_radius - 353.75 * 240.0 / 704.0).abs() < 1e-12);
        let s = 240.0 / 704.0;
        assert!((rgb.params[1] - (s * (357.6599197217746 + 0.5) - 0.5)).abs() < 1e-12);
        let left = calibration(Stream::SlamLeft);
        assert_eq!((left.width, left.height), (320, 240));
        assert!((left.params[0] - 120.54624061909175).abs() < 1e-12);
        assert_eq!(left.valid_radius, 165.0);
    }

    #[test]
    fn rgb_looks_forward_with_world_up_to_the_left_of_the_image() {
        let r = r_head_device();
        let rgb = calibration(Stream::Rgb);
        let r_head_rgb = r * rgb.t_device_camera.rotation;
        let z = r_head_rgb * Vector3::z();
        let x = r_head_rgb * Vector3::x();
        assert!((z - Vector3::x()).norm() < 1e-9);
        assert!((x + Vector3::z()).norm() < 1e-9);
        // The SLAM cameras look to the left and to the right of forward.
        let left = r * Vector3::z();
        let right = r * (calibration(Stream::SlamRight).t_device_camera.rotation * Vector3::z());
        assert!(left.y > 0.3 && left.x > 0.5, "{left:?}");
        assert!(right.y < -0.3 && right.x > 0.5, "{right:?}");
    }
}
