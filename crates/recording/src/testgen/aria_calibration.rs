//! Real Aria camera calibrations for synthetic recordings.
//!
//! The numbers come from the Aria Digital Twin (ADT) sample clip calibration, as stored in
//! `testdata/vectors/fisheye624/adt_camera_rgb_240.json` (RGB already rescaled from 1408 to 240
//! pixels) and `adt_camera_slam_left.json` / `adt_camera_slam_right.json` (640x480; the SLAM values are
//! `egovox_geom::aria`'s, the one home of the reference calibrations). Rotations of
//! `T_device_camera` are the JSON matrices converted to unit quaternions (w, x, y, z).

/// One Aria camera's Fisheye624 calibration at its native resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AriaCalibration {
    /// Aria label, e.g. `camera-rgb`.
    pub label: &'static str,
    /// Width the parameters are for.
    pub width: u32,
    /// Height the parameters are for.
    pub height: u32,
    /// Fisheye624 `[f, cu, cv, k0..k5, p0, p1, s0..s3]`.
    pub params: [f64; 15],
    /// Valid image radius around the principal point, pixels.
    pub valid_radius: f64,
    /// Maximum angle from the optical axis, radians.
    pub max_solid_angle: f64,
    /// Rotation of `T_device_camera`, quaternion (w, x, y, z).
    pub q_device_camera: [f64; 4],
    /// Translation of `T_device_camera`, metres.
    pub t_device_camera: [f64; 3],
}

/// ADT RGB camera at 240x240.
pub const ADT_RGB_240: AriaCalibration = AriaCalibration {
    label: "camera-rgb",
    width: 240,
    height: 240,
    params: [
        104.13767179562343,
        121.47980126882678,
        121.75250777039474,
        0.4060356696288849,
        -0.489948419647729,
        0.1745652818132035,
        1.132983686620576,
        -1.701635218233742,
        0.6511555293441647,
        0.0006211469747214578,
        1.932200015697112e-05,
        -1.485525650871087e-05,
        0.0002601225712292815,
        -0.0006582109778598294,
        3.761395141407565e-05,
    ],
    valid_radius: 120.5965909090909,
    max_solid_angle: 1.0,
    q_device_camera: [
        0.94426112424187,
        0.3241397857173833,
        0.0402122625965168,
        0.04107678781790648,
    ],
    t_device_camera: [
        -0.004280716004834114,
        -0.01184173316010912,
        -0.005113984064522773,
    ],
};

/// ADT left SLAM camera at 640x480 (the device frame: identity pose).
pub const ADT_SLAM_LEFT_640: AriaCalibration = AriaCalibration {
    label: "camera-slam-left",
    width: 640,
    height: 480,
    params: egovox_geom::aria::ADT_SLAM_LEFT_640_PARAMS,
    valid_radius: 330.0,
    max_solid_angle: 1.4,
    q_device_camera: [1.0, 0.0, 0.0, 0.0],
    t_device_camera: [0.0, -4.163336342344337e-17, -1.040834085586084e-17],
};

/// ADT right SLAM camera at 640x480.
pub const ADT_SLAM_RIGHT_640: AriaCalibration = AriaCalibration {
    label: "camera-slam-right",
    width: 640,
    height: 480,
    params: egovox_geom::aria::ADT_SLAM_RIGHT_640_PARAMS,
    valid_radius: 330.0,
    max_solid_angle: 1.4,
    q_device_camera: egovox_geom::aria::ADT_SLAM_RIGHT_T_DEVICE_CAMERA.0,
    t_device_camera: egovox_geom::aria::ADT_SLAM_RIGHT_T_DEVICE_CAMERA.1,
};

impl AriaCalibration {
    /// The calibration for an image `scale` times the native size: focal length and valid
    /// radius scale by `scale`, the principal point as `c' = scale * (c + 0.5) - 0.5` (pixel
    /// centres at integer coordinates); distortion coefficients are unitless and stay.
    pub fn scaled(&self, scale: f64) -> ([f64; 15], f64) {
        let mut p = self.params;
        p[0] *= scale;
        p[1] = scale * (p[1] + 0.5) - 0.5;
        p[2] = scale * (p[2] + 0.5) - 0.5;
        (p, self.valid_radius * scale)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rotation matrix of a (w, x, y, z) quaternion.
    fn rot(q: [f64; 4]) -> [[f64; 3]; 3] {
        let [w, x, y, z] = q;
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }

    #[test]
    fn quaternions_reproduce_the_adt_rotation_matrices() {
        // Rotation rows of T_device_camera exactly as in the ADT JSON files.
        let rgb = [
            [
                0.9933913428788629,
                -0.05150563932787005,
                0.10257099497790176,
            ],
            [0.10364321605285445, 0.7864921936353031, -0.6088416157893202],
            [-0.04931251017288326, 0.6154487781027405, 0.7866327465039152],
        ];
        let right = [
            [
                0.9983647131181805,
                -0.035323168434458076,
                0.0449463388075607,
            ],
            [0.05208901070843935, 0.2382029050763259, -0.9698175658218483],
            [0.023550680751715503, 0.970572846202154, 0.23965332388928173],
        ];
        for (cal, m) in [(ADT_RGB_240, rgb), (ADT_SLAM_RIGHT_640, right)] {
            let r = rot(cal.q_device_camera);
            for i in 0..3 {
                for j in 0..3 {
                    assert!(
                        (r[i][j] - m[i][j]).abs() < 1e-12,
                        "{} [{i}][{j}]",
                        cal.label
                    );
                }
            }
        }
        assert_eq!(rot(ADT_SLAM_LEFT_640.q_device_camera)[1][1], 1.0);
    }

    #[test]
    fn slam_rescale_to_320x240() {
        // Expected values computed independently (Python) from the 640x480 JSON numbers.
        let (p, r) = ADT_SLAM_LEFT_640.scaled(0.5);
        assert!((p[0] - 120.54624061909175).abs() < 1e-12);
        assert!((p[1] - 158.06915610128985).abs() < 1e-12);
        assert!((p[2] - 118.26243388407104).abs() < 1e-12);
        assert_eq!(p[3..], ADT_SLAM_LEFT_640.params[3..]);
        assert_eq!(r, 165.0);
        let (p, _) = ADT_SLAM_RIGHT_640.scaled(0.5);
        assert!((p[0] - 120.5397003280049).abs() < 1e-12);
        assert!((p[1] - 158.6889921388316).abs() < 1e-12);
        assert!((p[2] - 118.85228614903575).abs() < 1e-12);
    }
}
