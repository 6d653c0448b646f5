//! MPS / ASE semi-dense points (`semidense_points.csv.gz`, legacy `global_points.csv.gz`) and
//! their per-frame observations (`semidense_observations.csv.gz`), turned into
//! `PointObservations` messages.

use std::collections::HashMap;
use std::path::Path;

use egovox_proto::v1;
use nalgebra::{Point3, Vector3};

use crate::csv::CsvReader;
use crate::diagnostics::Diagnostics;
use crate::error::FormatError;

/// EFM3D keeps points with `inv_dist_std` at most this (1/m).
pub const EFM3D_MAX_INV_DIST_STD: f64 = 0.005;
/// EFM3D keeps points with `dist_std` at most this (m).
pub const EFM3D_MAX_DIST_STD: f64 = 0.05;
/// EFM3D keeps at most this many points per frame (the most certain: smallest inv_dist_std).
pub const EFM3D_MAX_POINTS_PER_FRAME: usize = 20_000;

/// The points that passed the filter, indexed by uid.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Point ids in file order.
    pub uid: Vec<u64>,
    /// World positions, metres.
    pub xyz: Vec<[f32; 3]>,
    /// Inverse-distance standard deviation, 1/m.
    pub inv_dist_std: Vec<f32>,
    /// Distance standard deviation, m.
    pub dist_std: Vec<f32>,
    index: HashMap<u64, u32>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.uid.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.uid.is_empty()
    }

    /// Index of a uid.
    pub fn find(&self, uid: u64) -> Option<usize> {
        self.index.get(&uid).map(|&i| i as usize)
    }
}

/// Reads semi-dense points, keeping those that pass EFM3D's filter (`inv_dist_std <= 0.005`
/// and `dist_std <= 0.05`). Rows with non-finite values or a repeated uid are skipped with a
/// warning; filtered points are counted under `EFM3D filter`.
pub fn read_semidense_points(
    path: &Path,
    diag: &mut Diagnostics,
) -> Result<PointCloud, FormatError> {
    let mut r = CsvReader::open(path)?;
    let c_uid = r.column("uid")?;
    let c_xyz = [
        r.column_any(&["px_world", "x_world"])?,
        r.column_any(&["py_world", "y_world"])?,
        r.column_any(&["pz_world", "z_world"])?,
    ];
    let c_inv = r.column("inv_dist_std")?;
    let c_dist = r.column("dist_std")?;
    let mut pc = PointCloud::default();
    let (mut rows, mut filtered) = (0u64, 0u64);
    'rows: while r.next_row()? {
        rows += 1;
        let uid = r.u64(c_uid)?;
        let mut v = [0f64; 5];
        for (k, &c) in c_xyz.iter().chain([&c_inv, &c_dist]).enumerate() {
            v[k] = r.f64(c)?;
            if !v[k].is_finite() {
                diag.skip_row(
                    r.at(c),
                    "non-finite value",
                    format!("`{}` is not finite; point {uid} skipped", r.str(c)),
                )?;
                continue 'rows;
            }
        }
        let (inv, dist) = (v[3] as f32, v[4] as f32);
        // Compared in f64, as the CSV text reads (EFM3D filters the float64 pandas columns).
        if !(v[3] <= EFM3D_MAX_INV_DIST_STD && v[4] <= EFM3D_MAX_DIST_STD) {
            filtered += 1;
            continue;
        }
        if pc.index.contains_key(&uid) {
            diag.skip_row(
                r.at(c_uid),
                "duplicate uid",
                format!("point uid {uid} appears twice; the later row is skipped"),
            )?;
            continue;
        }
        pc.index.insert(uid, pc.uid.len() as u32);
        pc.uid.push(uid);
        pc.xyz.push([v[0] as f32, v[1] as f32, v[2] as f32]);
        pc.inv_dist_std.push(inv);
        pc.dist_std.push(dist);
    }
    diag.skipped(
        path,
        "EFM3D filter (inv_dist_std > 0.005 or dist_std > 0.05)",
        filtered,
    );
    let input = diag.input(path);
    input.rows += rows;
    input.used += pc.len() as u64;
    Ok(pc)
}

/// One observation of a point by a camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Frame time, nanoseconds.
    pub t_ns: i64,
    /// Point id.
    pub uid: u64,
    /// Index into the serial table returned with the observations.
    pub camera: u32,
    /// Pixel column.
    pub u: f32,
    /// Pixel row.
    pub v: f32,
}

/// Reads `semidense_observations.csv.gz` (uid, frame_tracking_timestamp_us, camera_serial, u,
/// v), sorted by (time, uid); also returns the camera serial table. Non-finite pixels are
/// skipped with a warning.
pub fn read_observations(
    path: &Path,
    diag: &mut Diagnostics,
) -> Result<(Vec<Observation>, Vec<String>), FormatError> {
    let mut r = CsvReader::open(path)?;
    let c_uid = r.column("uid")?;
    let c_t = r.column("frame_tracking_timestamp_us")?;
    let c_cam = r.column("camera_serial")?;
    let c_u = r.column("u")?;
    let c_v = r.column("v")?;
    let mut serials: Vec<String> = Vec::new();
    let mut out = Vec::new();
    let mut rows = 0u64;
    while r.next_row()? {
        rows += 1;
        let uid = r.u64(c_uid)?;
        let t_us = r.i64(c_t)?;
        let (u, v) = (r.f64(c_u)?, r.f64(c_v)?);
        if !(u.is_finite() && v.is_finite()) {
            diag.skip_row(
                r.here(),
                "non-finite value",
                format!("pixel ({u}, {v}) of point {uid} is not finite; observation skipped"),
            )?;
            continue;
        }
        let serial = r.str(c_cam);
        let camera = match serials.iter().position(|s| s == serial) {
            Some(i) => i,
            None => {
                serials.push(serial.to_string());
                serials.len() - 1
            }
        } as u32;
        out.push(Observation {
            t_ns: t_us.saturating_mul(1000),
            uid,
            camera,
            u: u as f32,
            v: v as f32,
        });
    }
    out.sort_by_key(|o| (o.t_ns, o.uid, o.camera));
    diag.input(path).rows += rows;
    Ok((out, serials))
}

/// Observations of one frame time.
pub fn group_by_time(obs: &[Observation]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=obs.len() {
        if i == obs.len() || obs[i].t_ns != obs[start].t_ns {
            if i > start {
                out.push(start..i);
            }
            start = i;
        }
    }
    out
}

/// What became of the observations of one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GroupStats {
    /// Observations whose point is in the message.
    pub used: u64,
    /// Observations of points the EFM3D filter removed (or absent from the points file).
    pub unknown: u64,
    /// Observations of a point already in the message (seen by another camera).
    pub merged: u64,
    /// Points over the per-frame cap.
    pub capped: u64,
}

/// Builds the `PointObservations` of one frame: the distinct filtered points observed, the most
/// certain `cap` of them (smallest `inv_dist_std`), ordered by uid. Pixel coordinates are kept
/// when one camera made every observation; `stream` and `camera_center` describe that camera.
pub fn frame_points(
    cloud: &PointCloud,
    obs: &[Observation],
    cap: usize,
    stream: &str,
    camera_center: Option<Point3<f64>>,
    header: Option<v1::Header>,
) -> (v1::PointObservations, GroupStats) {
    let mut st = GroupStats::default();
    let one_camera = obs.windows(2).all(|w| w[0].camera == w[1].camera);
    // Observations are sorted by uid within a time: duplicates are adjacent.
    let mut picked: Vec<(usize, f32, f32)> = Vec::with_capacity(obs.len());
    let mut last_uid = None;
    for o in obs {
        if last_uid == Some(o.uid) {
            st.merged += 1;
            continue;
        }
        match cloud.find(o.uid) {
            Some(i) => {
                last_uid = Some(o.uid);
                picked.push((i, o.u, o.v));
            }
            None => st.unknown += 1,
        }
    }
    if picked.len() > cap {
        picked.sort_by(|a, b| {
            cloud.inv_dist_std[a.0]
                .total_cmp(&cloud.inv_dist_std[b.0])
                .then(cloud.uid[a.0].cmp(&cloud.uid[b.0]))
        });
        st.capped = (picked.len() - cap) as u64;
        picked.truncate(cap);
        picked.sort_by_key(|p| cloud.uid[p.0]);
    }
    st.used = obs.len() as u64 - st.unknown - st.merged;
    let mut msg = v1::PointObservations {
        header,
        camera_center_world: camera_center.map(|c| Vector3::new(c.x, c.y, c.z).into()),
        stream: stream.to_string(),
        ..Default::default()
    };
    for &(i, u, v) in &picked {
        msg.uid.push(cloud.uid[i]);
        msg.xyz_world.extend_from_slice(&cloud.xyz[i]);
        msg.inv_dist_std.push(cloud.inv_dist_std[i]);
        msg.dist_std.push(cloud.dist_std[i]);
        if one_camera {
            msg.uv.push(u);
            msg.uv.push(v);
        }
    }
    (msg, st)
}

/// The whole filtered point set as one message (no observations available). It has no
/// observing camera: `camera_center_world` is absent and `stream` is empty.
pub fn global_points(cloud: &PointCloud, header: Option<v1::Header>) -> v1::PointObservations {
    let mut msg = v1::PointObservations {
        header,
        uid: cloud.uid.clone(),
        inv_dist_std: cloud.inv_dist_std.clone(),
        dist_std: cloud.dist_std.clone(),
        ..Default::default()
    };
    msg.xyz_world = cloud.xyz.iter().flatten().copied().collect();
    msg
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> PointCloud {
        let mut pc = PointCloud::default();
        for (uid, inv) in [(10u64, 0.004f32), (11, 0.001), (12, 0.002)] {
            pc.index.insert(uid, pc.uid.len() as u32);
            pc.uid.push(uid);
            pc.xyz.push([uid as f32, 0.0, 0.0]);
            pc.inv_dist_std.push(inv);
            pc.dist_std.push(0.01);
        }
        pc
    }

    fn obs(t_ns: i64, uid: u64, camera: u32) -> Observation {
        Observation {
            t_ns,
            uid,
            camera,
            u: uid as f32,
            v: 1.0,
        }
    }

    #[test]
    fn cap_keeps_the_most_certain_points_in_uid_order() {
        let o = [obs(5, 10, 0), obs(5, 11, 0), obs(5, 12, 0), obs(5, 99, 0)];
        let (msg, st) = frame_points(&cloud(), &o, 2, "slam-left", None, None);
        assert_eq!(msg.uid, vec![11, 12]);
        assert_eq!(msg.uv, vec![11.0, 1.0, 12.0, 1.0]);
        assert_eq!(
            st,
            GroupStats {
                used: 3,
                unknown: 1,
                merged: 0,
                capped: 1
            }
        );
    }

    #[test]
    fn groups_split_on_time_and_duplicates_merge() {
        let mut o = vec![obs(7, 11, 1), obs(5, 10, 0), obs(7, 11, 0), obs(5, 12, 0)];
        o.sort_by_key(|x| (x.t_ns, x.uid, x.camera));
        let g = group_by_time(&o);
        assert_eq!(g, vec![0..2, 2..4]);
        let (msg, st) = frame_points(&cloud(), &o[g[1].clone()], 10, "", None, None);
        assert_eq!(msg.uid, vec![11]);
        assert!(msg.uv.is_empty(), "two cameras: no pixel coordinates");
        assert_eq!((st.used, st.merged), (1, 1));
    }
}
