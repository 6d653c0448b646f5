//! MPS closed-loop trajectories (`closed_loop_trajectory.csv`, ADT `aria_trajectory.csv`, ASE
//! `trajectory.csv`), the rotation of Y-up worlds to egovox's z-up world, and device poses at
//! arbitrary times (slerp of the rotation, lerp of the translation between the two bracketing
//! samples).

use std::path::{Path, PathBuf};

use egovox_geom::Se3;
use egovox_geom::se3::{so3_exp, so3_log};
use nalgebra::{Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::csv::CsvReader;
use crate::diagnostics::Diagnostics;
use crate::error::{FormatError, Location};

/// Standard gravity, m/s^2.
pub const GRAVITY: f64 = 9.81;

/// The rotation that takes a Y-up world (ADT: gravity (0, -9.81, 0)) to egovox's z-up world.
///
/// R_zup_yup is +90 degrees about x: (x, y, z) -> (x, -z, y). It maps +y (up) to +z and gravity
/// (0, -9.81, 0) to (0, 0, -9.81), keeps x, and is proper (det +1). Quaternion (w, x, y, z) =
/// (cos 45deg, sin 45deg, 0, 0). Every ADT pose is imported as `T_zup = R_zup_yup * T_yup`.
pub fn r_zup_yup() -> UnitQuaternion<f64> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    UnitQuaternion::new_unchecked(Quaternion::new(h, h, 0.0, 0.0))
}

/// [`r_zup_yup`] as an exact matrix: rows (1, 0, 0), (0, 0, -1), (0, 1, 0).
pub fn r_zup_yup_matrix() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0))
}

/// The rotation of a world frame as a pose (no translation).
pub fn rotation_pose(r: UnitQuaternion<f64>) -> Se3 {
    Se3::from_parts(Translation3::identity(), r)
}

/// Interpolates two poses: slerp of the rotations (shortest arc), lerp of the translations;
/// `s` = 0 gives `a`, 1 gives `b`.
pub fn interpolate_pose(a: &Se3, b: &Se3, s: f64) -> Se3 {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let mut d = a.rotation.inverse() * b.rotation;
    if d.quaternion().w < 0.0 {
        d = UnitQuaternion::new_unchecked(-d.into_inner());
    }
    let r = a.rotation * so3_exp(&(so3_log(&d) * s));
    Se3::from_parts(Translation3::from(t), r)
}

/// One trajectory row.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectorySample {
    /// Device time, nanoseconds (`tracking_timestamp_us` * 1000).
    pub t_ns: i64,
    /// Device pose in the (z-up) world.
    pub t_world_device: Se3,
    /// Gravity in world coordinates, m/s^2 ((0, 0, -9.81) when the file has no gravity columns).
    pub gravity_world: Vector3<f64>,
    /// Line of the row in the file.
    pub line: u64,
    /// 0-based index of the data row (ASE: the frame index).
    pub row: u64,
}

/// A device trajectory sorted by time, without duplicate timestamps.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// The file it was read from.
    pub path: PathBuf,
    /// Samples in increasing time.
    pub samples: Vec<TrajectorySample>,
}

/// The device pose a trajectory gives for one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseAt {
    /// Interpolated between the two samples around the time (or exactly at one).
    Interpolated {
        /// Device pose.
        pose: Se3,
        /// Gravity in world coordinates, from the nearer sample.
        gravity: Vector3<f64>,
    },
    /// Outside the trajectory by at most the tolerance: the first or last pose.
    Clamped {
        /// The end pose used.
        pose: Se3,
        /// Gravity of that sample.
        gravity: Vector3<f64>,
        /// How far outside the trajectory the time is, nanoseconds.
        outside_ns: i64,
    },
    /// Outside the trajectory by more than the tolerance.
    OutOfRange {
        /// How far outside, nanoseconds.
        outside_ns: i64,
    },
    /// Inside the trajectory but between samples farther apart than allowed.
    Gap {
        /// The distance between the bracketing samples, nanoseconds.
        gap_ns: i64,
    },
}

impl PoseAt {
    /// The pose and gravity, when there is one.
    pub fn pose(&self) -> Option<(Se3, Vector3<f64>)> {
        match *self {
            PoseAt::Interpolated { pose, gravity } | PoseAt::Clamped { pose, gravity, .. } => {
                Some((pose, gravity))
            }
            _ => None,
        }
    }
}

impl Trajectory {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Time of the first sample.
    pub fn start_ns(&self) -> Option<i64> {
        self.samples.first().map(|s| s.t_ns)
    }

    /// Applies a world rotation to every sample: `T_new_device = R * T_old_device`. Vectors are
    /// rotated with the matrix (exact for axis permutations such as [`r_zup_yup`]).
    pub fn rotate_world(&mut self, r: &Rotation3<f64>) {
        let q = UnitQuaternion::from_rotation_matrix(r);
        for s in &mut self.samples {
            let t = r * s.t_world_device.translation.vector;
            s.t_world_device =
                Se3::from_parts(Translation3::from(t), q * s.t_world_device.rotation);
            s.gravity_world = r * s.gravity_world;
        }
    }

    /// The device pose at `t_ns`: interpolated between the bracketing samples when they are at
    /// most `max_gap_ns` apart; the end pose when `t_ns` is outside by at most `tolerance_ns`.
    pub fn pose_at(&self, t_ns: i64, tolerance_ns: i64, max_gap_ns: i64) -> PoseAt {
        let s = &self.samples;
        let (Some(first), Some(last)) = (s.first(), s.last()) else {
            return PoseAt::OutOfRange {
                outside_ns: i64::MAX,
            };
        };
        let end = |sample: &TrajectorySample, outside_ns: i64| {
            if outside_ns == 0 {
                PoseAt::Interpolated {
                    pose: sample.t_world_device,
                    gravity: sample.gravity_world,
                }
            } else if outside_ns <= tolerance_ns {
                PoseAt::Clamped {
                    pose: sample.t_world_device,
                    gravity: sample.gravity_world,
                    outside_ns,
                }
            } else {
                PoseAt::OutOfRange { outside_ns }
            }
        };
        // Times are any i64 a file holds: differences saturate instead of overflowing.
        if t_ns <= first.t_ns {
            return end(first, first.t_ns.saturating_sub(t_ns));
        }
        if t_ns >= last.t_ns {
            return end(last, t_ns.saturating_sub(last.t_ns));
        }
        // First sample strictly after t; it exists and is not the first one here.
        let i = s.partition_point(|x| x.t_ns <= t_ns);
        let (a, b) = (&s[i - 1], &s[i]);
        if a.t_ns == t_ns {
            return PoseAt::Interpolated {
                pose: a.t_world_device,
                gravity: a.gravity_world,
            };
        }
        let gap = b.t_ns.saturating_sub(a.t_ns);
        if gap > max_gap_ns {
            return PoseAt::Gap { gap_ns: gap };
        }
        let f = (i128::from(t_ns) - i128::from(a.t_ns)) as f64
            / (i128::from(b.t_ns) - i128::from(a.t_ns)) as f64;
        PoseAt::Interpolated {
            pose: interpolate_pose(&a.t_world_device, &b.t_world_device, f),
            gravity: if f < 0.5 {
                a.gravity_world
            } else {
                b.gravity_world
            },
        }
    }
}

/// Reads an MPS-format trajectory CSV.
///
/// Required columns: `tracking_timestamp_us`, `tx/ty/tz_world_device`,
/// `qx/qy/qz/qw_world_device` (x, y, z, w order); optional `gravity_{x,y,z}_world`; any other
/// columns are ignored. Rows with NaN/infinite values or a quaternion whose norm is off 1 by more
/// than 1e-3 are skipped with a warning; a row repeating the previous timestamp is skipped with a
/// warning; a timestamp smaller than the previous one is an error ([`FormatError::Unsorted`]):
/// rows are never reordered. Text that is not a number is an error.
pub fn read_mps_trajectory(path: &Path, diag: &mut Diagnostics) -> Result<Trajectory, FormatError> {
    let mut r = CsvReader::open(path)?;
    let ts = r.column("tracking_timestamp_us")?;
    let cols: Vec<usize> = [
        "tx_world_device",
        "ty_world_device",
        "tz_world_device",
        "qx_world_device",
        "qy_world_device",
        "qz_world_device",
        "qw_world_device",
    ]
    .iter()
    .map(|c| r.column(c))
    .collect::<Result<_, _>>()?;
    let grav: Option<Vec<usize>> = ["gravity_x_world", "gravity_y_world", "gravity_z_world"]
        .iter()
        .map(|c| r.find(c))
        .collect();
    let mut samples: Vec<TrajectorySample> = Vec::new();
    let mut rows = 0u64;
    'rows: while r.next_row()? {
        let row = rows;
        rows += 1;
        let line = r.line();
        let t_us = r.i64(ts)?;
        let mut v = [0.0f64; 7];
        for (k, &c) in cols.iter().enumerate() {
            v[k] = r.f64(c)?;
            if !v[k].is_finite() {
                diag.skip_row(
                    r.at(c),
                    "non-finite value",
                    format!("`{}` is not finite; row skipped", r.str(c)),
                )?;
                continue 'rows;
            }
        }
        let mut g = Vector3::new(0.0, 0.0, -GRAVITY);
        if let Some(gc) = &grav {
            for (k, &c) in gc.iter().enumerate() {
                g[k] = r.f64(c)?;
                if !g[k].is_finite() {
                    diag.skip_row(
                        r.at(c),
                        "non-finite value",
                        format!("`{}` is not finite; row skipped", r.str(c)),
                    )?;
                    continue 'rows;
                }
            }
        }
        let pose = match egovox_geom::se3_from_wxyz_t(v[6], v[3], v[4], v[5], [v[0], v[1], v[2]]) {
            Ok(p) => p,
            Err(e) => {
                diag.skip_row(
                    r.at(cols[6]),
                    "invalid quaternion",
                    format!("{e}; row skipped"),
                )?;
                continue;
            }
        };
        let t_ns = t_us.checked_mul(1000).ok_or_else(|| {
            FormatError::parse(
                r.at(ts),
                format!("timestamp {t_us} us overflows nanoseconds"),
            )
        })?;
        if let Some(prev) = samples.last() {
            if t_ns == prev.t_ns {
                diag.skip_row(
                    r.at(ts),
                    "duplicate timestamp",
                    format!(
                        "timestamp {t_us} us repeats line {}; row skipped",
                        prev.line
                    ),
                )?;
                continue;
            }
            if t_ns < prev.t_ns {
                return Err(FormatError::Unsorted {
                    at: Location::cell(path, line, "tracking_timestamp_us"),
                    detail: format!(
                        "timestamp {t_us} us is before {} us of line {}: trajectories must be sorted by time",
                        prev.t_ns / 1000,
                        prev.line
                    ),
                });
            }
        }
        samples.push(TrajectorySample {
            t_ns,
            t_world_device: pose,
            gravity_world: g,
            line,
            row,
        });
    }
    let input = diag.input(path);
    input.rows += rows;
    input.used += samples.len() as u64;
    if samples.is_empty() {
        return Err(FormatError::Empty {
            path: path.to_path_buf(),
            detail: "the trajectory has no valid rows".into(),
        });
    }
    Ok(Trajectory {
        path: path.to_path_buf(),
        samples,
    })
}

/// The angle (degrees) between a gravity vector and egovox's -z.
pub fn gravity_tilt_deg(g: &Vector3<f64>) -> f64 {
    let n = g.norm();
    if n == 0.0 {
        return 180.0;
    }
    (-g.z / n).clamp(-1.0, 1.0).acos().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zup_rotation_maps_y_up_to_z_up() {
        let r = r_zup_yup();
        assert!((r * Vector3::y() - Vector3::z()).norm() < 1e-15);
        assert!((r * Vector3::new(0.0, -9.81, 0.0) - Vector3::new(0.0, 0.0, -9.81)).norm() < 1e-12);
        assert!((r * Vector3::x() - Vector3::x()).norm() < 1e-15);
        assert!((r * Vector3::z() + Vector3::y()).norm() < 1e-15);
        let m = r_zup_yup_matrix();
        assert_eq!(
            m * Vector3::new(0.0, -9.81, 0.0),
            Vector3::new(0.0, 0.0, -9.81)
        );
        assert!((UnitQuaternion::from_rotation_matrix(&m).angle_to(&r)).abs() < 1e-15);
    }

    #[test]
    fn interpolation_is_slerp_and_lerp() {
        let a = Se3::from_parts(
            Translation3::new(0.0, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2),
        );
        let b = Se3::from_parts(
            Translation3::new(2.0, -4.0, 1.0),
            // Same rotation family, stored with the opposite sign.
            UnitQuaternion::new_unchecked(
                -UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0).into_inner(),
            ),
        );
        let m = interpolate_pose(&a, &b, 0.25);
        assert!((m.translation.vector - Vector3::new(0.5, -1.0, 0.25)).norm() < 1e-12);
        let yaw = m.rotation.euler_angles().2;
        assert!((yaw - 0.4).abs() < 1e-12, "{yaw}");
        let e = interpolate_pose(&a, &b, 1.0);
        assert!(e.rotation.angle_to(&b.rotation) < 1e-12);
    }
}
