//! Conversions between wire messages and the geometry types of `egovox-geom`.
//!
//! Decoding a message never validates it; these conversions do. Every error names the field, so
//! a node can reject a bad message with a useful log line and keep serving.

use egovox_geom::{CameraCalibration, CameraModelKind, GeomError, Obb, Se3, VoxelGridSpec};
use egovox_geom::{se3_from_wxyz_t, se3_to_wxyz_t};
use nalgebra::Vector3;

use crate::v1;

/// A message that decoded but does not describe valid geometry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConvertError {
    #[error("{field} is missing")]
    Missing { field: &'static str },
    #[error("{field}: {source}")]
    Geom {
        field: &'static str,
        source: GeomError,
    },
    #[error("{field}: unknown camera model {value}")]
    UnknownModel { field: &'static str, value: i32 },
    #[error("{field}: {detail}")]
    Invalid { field: &'static str, detail: String },
}

fn geom(field: &'static str) -> impl FnOnce(GeomError) -> ConvertError {
    move |source| ConvertError::Geom { field, source }
}

impl From<&Se3> for v1::Pose {
    fn from(t: &Se3) -> Self {
        let ([qw, qx, qy, qz], [tx, ty, tz]) = se3_to_wxyz_t(t);
        v1::Pose {
            qw,
            qx,
            qy,
            qz,
            tx,
            ty,
            tz,
        }
    }
}

impl v1::Pose {
    /// The rigid transform, rejecting NaNs and non-unit quaternions (norm off by > 1e-3).
    pub fn to_se3(&self) -> Result<Se3, GeomError> {
        se3_from_wxyz_t(
            self.qw,
            self.qx,
            self.qy,
            self.qz,
            [self.tx, self.ty, self.tz],
        )
    }
}

impl From<Vector3<f64>> for v1::Vec3 {
    fn from(v: Vector3<f64>) -> Self {
        v1::Vec3 {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

impl From<&v1::Vec3> for Vector3<f64> {
    fn from(v: &v1::Vec3) -> Self {
        Vector3::new(v.x, v.y, v.z)
    }
}

fn required_pose(p: &Option<v1::Pose>, field: &'static str) -> Result<Se3, ConvertError> {
    p.as_ref()
        .ok_or(ConvertError::Missing { field })?
        .to_se3()
        .map_err(geom(field))
}

impl From<&CameraCalibration> for v1::CameraCalibration {
    fn from(c: &CameraCalibration) -> Self {
        v1::CameraCalibration {
            label: c.label.clone(),
            model: match c.kind {
                CameraModelKind::Fisheye624 => v1::CameraModel::Fisheye624 as i32,
                CameraModelKind::Linear => v1::CameraModel::Linear as i32,
            },
            params: c.params.clone(),
            width: c.width,
            height: c.height,
            valid_radius: c.valid_radius,
            max_solid_angle: c.max_solid_angle,
            t_device_camera: Some((&c.t_device_camera).into()),
            serial: c.serial.clone(),
        }
    }
}

impl TryFrom<&v1::CameraCalibration> for CameraCalibration {
    type Error = ConvertError;
    /// Validates the model, parameter count and values, image size and pose.
    fn try_from(c: &v1::CameraCalibration) -> Result<Self, ConvertError> {
        let kind = match v1::CameraModel::try_from(c.model) {
            Ok(v1::CameraModel::Fisheye624) => CameraModelKind::Fisheye624,
            Ok(v1::CameraModel::Linear) => CameraModelKind::Linear,
            _ => {
                return Err(ConvertError::UnknownModel {
                    field: "calibration.model",
                    value: c.model,
                });
            }
        };
        let t = required_pose(&c.t_device_camera, "calibration.t_device_camera")?;
        CameraCalibration::new(
            c.label.clone(),
            kind,
            c.params.clone(),
            c.width,
            c.height,
            c.valid_radius,
            c.max_solid_angle,
            t,
            c.serial.clone(),
        )
        .map_err(geom("calibration"))
    }
}

impl v1::OrientedBox {
    /// The oriented box, rejecting bad poses and negative or non-finite sizes.
    pub fn to_obb(&self) -> Result<Obb, ConvertError> {
        let t = required_pose(&self.t_world_object, "box.t_world_object")?;
        let size: Vector3<f64> = self
            .size
            .as_ref()
            .ok_or(ConvertError::Missing { field: "box.size" })?
            .into();
        if !self.probability.is_finite() || !(0.0..=1.0).contains(&self.probability) {
            return Err(ConvertError::Invalid {
                field: "box.probability",
                detail: format!("must be in [0, 1], got {}", self.probability),
            });
        }
        Obb::new(t, size).map_err(geom("box"))
    }

    /// A wire box from geometry and labels.
    pub fn from_obb(
        obb: &Obb,
        class_id: i32,
        class_name: &str,
        instance_id: i64,
        probability: f32,
    ) -> Self {
        v1::OrientedBox {
            t_world_object: Some((&obb.t_world_object).into()),
            size: Some(obb.size.into()),
            class_id,
            class_name: class_name.to_string(),
            instance_id,
            probability,
            class_probs: Vec::new(),
        }
    }
}

impl From<&VoxelGridSpec> for v1::GridSpec {
    fn from(g: &VoxelGridSpec) -> Self {
        v1::GridSpec {
            t_world_voxel: Some((&g.t_world_voxel).into()),
            nx: g.dims[0] as u32,
            ny: g.dims[1] as u32,
            nz: g.dims[2] as u32,
            extent_min: Some(g.extent_min.into()),
            extent_max: Some(g.extent_max.into()),
        }
    }
}

impl TryFrom<&v1::GridSpec> for VoxelGridSpec {
    type Error = ConvertError;
    fn try_from(g: &v1::GridSpec) -> Result<Self, ConvertError> {
        let t = required_pose(&g.t_world_voxel, "grid.t_world_voxel")?;
        let min = g.extent_min.as_ref().ok_or(ConvertError::Missing {
            field: "grid.extent_min",
        })?;
        let max = g.extent_max.as_ref().ok_or(ConvertError::Missing {
            field: "grid.extent_max",
        })?;
        VoxelGridSpec::new(
            t,
            [g.nx as usize, g.ny as usize, g.nz as usize],
            min.into(),
            max.into(),
        )
        .map_err(geom("grid"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn pose() -> Se3 {
        Se3::from_parts(
            Translation3::new(1.0, -2.0, 0.5),
            UnitQuaternion::from_euler_angles(0.1, -0.4, 2.0),
        )
    }

    #[test]
    fn pose_roundtrip() {
        let p = pose();
        let back = v1::Pose::from(&p).to_se3().unwrap();
        assert!((back.to_homogeneous() - p.to_homogeneous()).norm() < 1e-12);
    }

    #[test]
    fn non_unit_quaternion_and_nan_are_rejected() {
        let mut w = v1::Pose::from(&pose());
        w.qw *= 1.5;
        assert!(w.to_se3().is_err());
        let mut n = v1::Pose::from(&pose());
        n.tx = f64::NAN;
        assert!(n.to_se3().is_err());
    }

    #[test]
    fn calibration_roundtrip_and_wrong_param_count() {
        let params = vec![
            300.0, 120.0, 120.0, 0.3, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let cal = CameraCalibration::new(
            "camera-rgb",
            CameraModelKind::Fisheye624,
            params,
            240,
            240,
            120.0,
            1.0,
            pose(),
            "s",
        )
        .unwrap();
        let wire = v1::CameraCalibration::from(&cal);
        let back = CameraCalibration::try_from(&wire).unwrap();
        assert_eq!(back.params, cal.params);
        assert_eq!((back.width, back.height), (240, 240));
        let mut bad = wire.clone();
        bad.params.truncate(12);
        let err = CameraCalibration::try_from(&bad).unwrap_err().to_string();
        assert!(err.contains("12"), "{err}");
        let mut unknown = wire;
        unknown.model = 99;
        assert!(matches!(
            CameraCalibration::try_from(&unknown),
            Err(ConvertError::UnknownModel { .. })
        ));
    }

    #[test]
    fn box_and_grid_roundtrip() {
        let obb = Obb::new(pose(), Vector3::new(0.5, 1.0, 2.0)).unwrap();
        let wire = v1::OrientedBox::from_obb(&obb, 3, "chair", 7, 0.9);
        let back = wire.to_obb().unwrap();
        assert!((back.size - obb.size).norm() < 1e-12);
        let mut neg = wire.clone();
        neg.size = Some(v1::Vec3 {
            x: -1.0,
            y: 1.0,
            z: 1.0,
        });
        assert!(neg.to_obb().is_err());
        let mut p = wire;
        p.probability = f32::NAN;
        assert!(p.to_obb().is_err());

        let grid = VoxelGridSpec::evl_default(pose(), 48).unwrap();
        let back = VoxelGridSpec::try_from(&v1::GridSpec::from(&grid)).unwrap();
        assert_eq!(back.dims, [48, 48, 48]);
        assert!((back.extent_max - grid.extent_max).norm() < 1e-12);
        let mut empty = v1::GridSpec::from(&grid);
        empty.nx = 0;
        assert!(VoxelGridSpec::try_from(&empty).is_err());
    }
}
