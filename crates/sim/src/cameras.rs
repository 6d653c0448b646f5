//! The simulated Aria rig: RGB 240x240 (the ASE Fisheye624 calibration rescaled from 704) and
//! the two SLAM cameras at 320x240 (real ADT intrinsics and extrinsics rescaled from 640x480),
//! plus the per-pixel ray tables the renderer casts.
//!
//! Rendering straight through these calibrations with each camera's `T_device_camera`
//! reproduces Aria's sideways image orientation: the extrinsics already encode it.

use egovox_geom::{CameraCalibration, aria};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2};

pub use egovox_geom::Stream;

/// Synthetic serial number of a stream's camera (written as `camera_serial` in the observations).
pub fn serial(stream: Stream) -> &'static str {
    match stream {
        Stream::Rgb => "sim-camera-rgb",
        Stream::SlamLeft => "sim-camera-slam-left",
        Stream::SlamRight => "sim-camera-slam-right",
    }
}

/// Linear binning from the native sensor to the simulated image (RGB 1408 -> 240, SLAM
/// 640 -> 320): averaging `b x b` native pixels divides their independent noise by `b`.
pub fn native_binning(stream: Stream) -> f32 {
    match stream {
        Stream::Rgb => 1408.0 / 240.0,
        Stream::SlamLeft | Stream::SlamRight => 2.0,
    }
}

/// The calibration of one simulated stream, at the size the simulator renders.
pub fn calibration(stream: Stream) -> CameraCalibration {
    let (native, scale) = match stream {
        Stream::Rgb => (aria::ase_rgb_704(), 240.0 / 704.0),
        Stream::SlamLeft => (aria::adt_slam_left_640(), 0.5),
        Stream::SlamRight => (aria::adt_slam_right_640(), 0.5),
    };
    let mut cal = native.rescale(scale);
    cal.serial = serial(stream).to_owned();
    cal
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
