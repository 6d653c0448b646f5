//! Calibrations of real Aria cameras that egovox uses as references: the ASE RGB camera
//! (REFERENCE.md section 2) and the SLAM cameras of the Aria Digital Twin sample clip
//! (1WM103600M1292, factory calibration). Native sizes; `rescale` them as needed.

use crate::{CameraCalibration, CameraModelKind, Se3, se3_from_wxyz_t};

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

/// ADT left SLAM camera valid radius at 640x480 (px).
const ADT_SLAM_VALID_RADIUS: f64 = 330.0;
/// ADT SLAM cameras' maximum angle from the optical axis (rad).
const ADT_SLAM_MAX_SOLID_ANGLE: f64 = 1.4;

fn pose(q: [f64; 4], t: [f64; 3]) -> Se3 {
    // The constants above are unit quaternions; normalisation inside keeps this infallible.
    se3_from_wxyz_t(q[0], q[1], q[2], q[3], t).unwrap_or_else(|_| Se3::identity())
}

fn fisheye(
    label: &str,
    params: [f64; 15],
    size: (u32, u32),
    radius: f64,
    angle: f64,
    t: Se3,
) -> CameraCalibration {
    CameraCalibration {
        label: label.to_owned(),
        kind: CameraModelKind::Fisheye624,
        params: params.to_vec(),
        width: size.0,
        height: size.1,
        valid_radius: radius,
        max_solid_angle: angle,
        t_device_camera: t,
        serial: String::new(),
    }
}

/// The ASE RGB camera at 704x704 (valid radius 353.75 px, max solid angle 1 rad).
pub fn ase_rgb_704() -> CameraCalibration {
    let t = pose(ASE_RGB_T_DEVICE_CAMERA.0, ASE_RGB_T_DEVICE_CAMERA.1);
    fisheye("camera-rgb", ASE_RGB_704_PARAMS, (704, 704), 353.75, 1.0, t)
}

/// The ADT left SLAM camera at 640x480; it is the device frame (identity extrinsics).
pub fn adt_slam_left_640() -> CameraCalibration {
    fisheye(
        "camera-slam-left",
        ADT_SLAM_LEFT_640_PARAMS,
        (640, 480),
        ADT_SLAM_VALID_RADIUS,
        ADT_SLAM_MAX_SOLID_ANGLE,
        Se3::identity(),
    )
}

/// The ADT right SLAM camera at 640x480.
pub fn adt_slam_right_640() -> CameraCalibration {
    let t = pose(
        ADT_SLAM_RIGHT_T_DEVICE_CAMERA.0,
        ADT_SLAM_RIGHT_T_DEVICE_CAMERA.1,
    );
    fisheye(
        "camera-slam-right",
        ADT_SLAM_RIGHT_640_PARAMS,
        (640, 480),
        ADT_SLAM_VALID_RADIUS,
        ADT_SLAM_MAX_SOLID_ANGLE,
        t,
    )
}
