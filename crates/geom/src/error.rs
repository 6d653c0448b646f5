//! The one error type of this crate.

use crate::camera::CameraModelKind;

/// Everything that can be wrong with geometry given to this crate; each message names what and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeomError {
    /// A value that must be finite is NaN or infinite.
    #[error("{what} is not finite: {value}")]
    NonFinite {
        /// Which quantity (e.g. "quaternion w", "camera 'rgb' parameter 3").
        what: String,
        /// The offending value.
        value: f64,
    },
    /// A quaternion whose norm is too far from 1 to be a rotation stored with rounding noise.
    #[error("quaternion norm {norm} is off unit length by more than {tolerance}")]
    QuaternionNorm {
        /// The norm found.
        norm: f64,
        /// The accepted deviation from 1.
        tolerance: f64,
    },
    /// A 3x3 block that is not a proper rotation (not orthonormal or a reflection).
    #[error(
        "matrix is not a rotation: determinant {determinant}, max |R^T R - I| entry {orthogonality_error}"
    )]
    NotARotation {
        /// det(R).
        determinant: f64,
        /// Largest absolute entry of R^T R - I.
        orthogonality_error: f64,
    },
    /// A camera calibration with the wrong number of projection parameters.
    #[error("camera '{label}': {kind:?} expects {expected} parameters, got {got}")]
    ParamCount {
        /// Camera label.
        label: String,
        /// Camera model.
        kind: CameraModelKind,
        /// Number the model needs.
        expected: usize,
        /// Number given.
        got: usize,
    },
    /// A focal length that is zero or negative.
    #[error("camera '{label}': focal length must be positive, got {value}")]
    NonPositiveFocal {
        /// Camera label.
        label: String,
        /// The focal length given.
        value: f64,
    },
    /// An image with zero width or height.
    #[error("camera '{label}': image size must be positive, got {width}x{height}")]
    EmptyImage {
        /// Camera label.
        label: String,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// A negative valid radius or maximum solid angle.
    #[error("camera '{label}': {what} must be >= 0 (0 = none), got {value}")]
    NegativeLimit {
        /// Camera label.
        label: String,
        /// "valid_radius" or "max_solid_angle".
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// A camera model name that is neither FISHEYE624 nor LINEAR.
    #[error("unknown camera model '{name}' (expected FISHEYE624 or LINEAR)")]
    UnknownCameraModel {
        /// The name given.
        name: String,
    },
    /// A rescale factor that is not a positive finite number or gives an empty image.
    #[error("camera '{label}': cannot rescale by {factor}")]
    BadRescale {
        /// Camera label.
        label: String,
        /// The factor given.
        factor: f64,
    },
    /// A gravity vector that is zero or not finite.
    #[error("gravity vector {gravity:?} has no direction")]
    InvalidGravity {
        /// The vector given, [x, y, z].
        gravity: [f64; 3],
    },
    /// A voxel grid with an empty axis.
    #[error("voxel grid dims {dims:?} must all be > 0")]
    EmptyGrid {
        /// Voxel counts along x, y, z.
        dims: [usize; 3],
    },
    /// A voxel grid whose extent is empty or not finite along one axis.
    #[error("voxel grid extent along {axis} must satisfy min < max, got [{min}, {max}]")]
    BadExtent {
        /// "x", "y" or "z".
        axis: &'static str,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// A box size that is negative.
    #[error("box size {size:?} must be >= 0 along every axis")]
    NegativeBoxSize {
        /// Full side lengths [x, y, z].
        size: [f64; 3],
    },
    /// A flat tensor row with the wrong number of values for its layout.
    #[error("{what} has {expected} values, got {got}")]
    Layout {
        /// The layout (e.g. "a PoseTW row").
        what: &'static str,
        /// Values the layout has.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A camera model this use does not support.
    #[error("camera '{label}': needs a {} calibration, got {}", needed.name(), kind.name())]
    UnsupportedModel {
        /// Camera label.
        label: String,
        /// The model given.
        kind: CameraModelKind,
        /// The model needed.
        needed: CameraModelKind,
    },
}
