//! The CSV readers of the Aria importers. The first byte picks the format; the rest is the file
//! (for ADT: `3d_bounding_box.csv`, `scene_objects.csv` and `instances.json`; for AEO: the same
//! two under `scene/`, `scene/instances.csv` and the RGB 2D boxes; split at NUL bytes). The readers only take paths, so the input goes through a scratch file.
//!
//! Checked beyond "no panic": what a reader returns satisfies what it promises (boxes that pass
//! validation, trajectories sorted by time with valid poses, filtered points, sorted
//! observations), and the library code the importers run on it next does not fail either.

#![no_main]

use std::collections::HashSet;

use egovox_aria::points::{self, EFM3D_MAX_DIST_STD, EFM3D_MAX_INV_DIST_STD};
use egovox_aria::trajectory::{r_zup_yup_matrix, read_mps_trajectory};
use egovox_aria::{Diagnostics, obb_csv, read_obb_csv};
use egovox_fuzz::{remove_file, scratch_subdir, selector, split_parts, write_file};
use egovox_import::fuzzing;
use libfuzzer_sys::fuzz_target;

fn obb(data: &[u8]) {
    let dir = scratch_subdir("obb");
    let path = write_file(&dir, "boxes.csv", data);
    if let Ok(rows) = read_obb_csv(&path) {
        for r in &rows {
            assert!(
                r.obb.to_obb().is_ok(),
                "line {}: invalid box returned",
                r.line
            );
        }
        let n = rows.len();
        let groups = obb_csv::group_by_time(rows);
        assert_eq!(groups.iter().map(|(_, b)| b.len()).sum::<usize>(), n);
        assert!(
            groups.windows(2).all(|w| w[0].0 < w[1].0),
            "groups out of order"
        );
    }
}

fn trajectory(data: &[u8]) {
    let dir = scratch_subdir("trajectory");
    let path = write_file(&dir, "closed_loop_trajectory.csv", data);
    let mut diag = Diagnostics::new(false);
    let Ok(mut traj) = read_mps_trajectory(&path, &mut diag) else {
        return;
    };
    assert!(!traj.is_empty());
    assert!(
        traj.samples.windows(2).all(|w| w[0].t_ns < w[1].t_ns),
        "unsorted"
    );
    let times: Vec<i64> = traj.samples.iter().map(|s| s.t_ns).collect();
    // Every lookup the importers make: at, between and outside the samples, and the extremes.
    let mut queries = vec![i64::MIN, -1, 0, 1, i64::MAX];
    for w in times.windows(2) {
        queries.push(((i128::from(w[0]) + i128::from(w[1])) / 2) as i64);
    }
    for &t in &times {
        queries.extend([t, t.saturating_sub(1), t.saturating_add(1)]);
    }
    for q in queries {
        for (tol, gap) in [(20_000_000, 1_000_000_000), (0, 0), (i64::MAX, i64::MAX)] {
            if let Some((pose, g)) = traj.pose_at(q, tol, gap).pose() {
                assert!(pose.translation.vector.iter().all(|v| v.is_finite()));
                assert!(pose.rotation.coords.iter().all(|v| v.is_finite()));
                assert!(g.iter().all(|v| v.is_finite()));
            }
        }
    }
    // ADT rotates its Y-up world.
    traj.rotate_world(&r_zup_yup_matrix());
    let _ = traj.pose_at(times[0], 0, 0);
}

fn semidense(data: &[u8], name: &str) {
    let dir = scratch_subdir("points");
    let path = write_file(&dir, name, data);
    let mut diag = Diagnostics::new(false);
    let Ok(cloud) = points::read_semidense_points(&path, &mut diag) else {
        return;
    };
    let n = cloud.len();
    assert!(cloud.xyz.len() == n && cloud.inv_dist_std.len() == n && cloud.dist_std.len() == n);
    assert_eq!(
        cloud.uid.iter().collect::<HashSet<_>>().len(),
        n,
        "duplicate uids"
    );
    for i in 0..n {
        assert_eq!(cloud.find(cloud.uid[i]), Some(i));
        assert!(f64::from(cloud.inv_dist_std[i]) <= EFM3D_MAX_INV_DIST_STD * 1.0001);
        assert!(f64::from(cloud.dist_std[i]) <= EFM3D_MAX_DIST_STD * 1.0001);
    }
    let _ = points::global_points(&cloud, None);
}

fn observations(data: &[u8]) {
    let dir = scratch_subdir("observations");
    let path = write_file(&dir, "semidense_observations.csv", data);
    let mut diag = Diagnostics::new(false);
    let Ok((obs, serials)) = points::read_observations(&path, &mut diag) else {
        return;
    };
    assert!(
        obs.windows(2)
            .all(|w| (w[0].t_ns, w[0].uid, w[0].camera) <= (w[1].t_ns, w[1].uid, w[1].camera)),
        "observations unsorted"
    );
    assert!(obs.iter().all(|o| (o.camera as usize) < serials.len()));
    // The importers group observations by time and build one message per group, against a
    // point cloud holding the uids seen here.
    let cloud_csv: String =
        std::iter::once("uid,px_world,py_world,pz_world,inv_dist_std,dist_std\n".to_string())
            .chain(
                obs.iter()
                    .step_by(2)
                    .map(|o| format!("{},1,2,3,0.001,0.01\n", o.uid)),
            )
            .collect();
    let cloud_path = write_file(&dir, "semidense_points.csv", cloud_csv.as_bytes());
    let Ok(cloud) = points::read_semidense_points(&cloud_path, &mut diag) else {
        return;
    };
    let groups = points::group_by_time(&obs);
    assert_eq!(groups.iter().map(|g| g.len()).sum::<usize>(), obs.len());
    for (k, g) in groups.into_iter().enumerate() {
        let cap = k % 4;
        let (msg, st) = points::frame_points(&cloud, &obs[g.clone()], cap, "rgb", None, None);
        assert!(
            msg.uid.len() <= cap,
            "{} points over the cap {cap}",
            msg.uid.len()
        );
        assert_eq!(msg.xyz_world.len(), 3 * msg.uid.len());
        assert!(st.used + st.unknown + st.merged <= g.len() as u64 + st.capped);
    }
}

fn adt(data: &[u8]) {
    let dir = scratch_subdir("adt");
    let parts = split_parts(data, 3);
    write_file(&dir, "3d_bounding_box.csv", parts[0]);
    match parts.get(1) {
        Some(p) => {
            write_file(&dir, "scene_objects.csv", p);
        }
        None => remove_file(&dir, "scene_objects.csv"),
    }
    match parts.get(2) {
        Some(p) => {
            write_file(&dir, "instances.json", p);
        }
        None => remove_file(&dir, "instances.json"),
    }
    let mut diag = Diagnostics::new(false);
    if let Ok(groups) = fuzzing::adt_boxes(&dir, 0, &mut diag) {
        for (t, boxes) in &groups {
            for b in boxes {
                assert!(b.to_obb().is_ok(), "time {t}: invalid ADT box {b:?}");
            }
        }
    }
}

fn aeo(data: &[u8]) {
    let dir = scratch_subdir("aeo");
    std::fs::create_dir_all(dir.join("scene")).expect("cannot create the scene sub-folder");
    let parts = split_parts(data, 4);
    let names = [
        "scene/3d_bounding_box.csv",
        "scene/scene_objects.csv",
        "scene/instances.csv",
        "sensor_0_2d_bounding_box.csv",
    ];
    for (i, name) in names.iter().enumerate() {
        match parts.get(i) {
            Some(p) => {
                write_file(&dir, name, p);
            }
            None => remove_file(&dir, name),
        }
    }
    let mut diag = Diagnostics::new(false);
    if let Ok((groups, visible)) = fuzzing::aeo_ground_truth(&dir, 0, &mut diag) {
        for (t, boxes) in &groups {
            for b in boxes {
                assert!(b.to_obb().is_ok(), "time {t}: invalid AEO box {b:?}");
                assert!(b.class_id >= 0, "time {t}: AEO box without an EFM class");
            }
        }
        assert!(
            visible.windows(2).all(|w| w[0].0 < w[1].0),
            "visibility out of order"
        );
        for (_, ids) in &visible {
            assert!(
                ids.windows(2).all(|w| w[0] < w[1]),
                "visible ids not sorted and unique"
            );
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((sel, rest)) = selector(data) else {
        return;
    };
    match sel % 7 {
        0 => obb(rest),
        1 => trajectory(rest),
        2 => semidense(rest, "semidense_points.csv"),
        // The shipped format is gzip-compressed.
        3 => semidense(rest, "semidense_points.csv.gz"),
        4 => observations(rest),
        5 => adt(rest),
        _ => aeo(rest),
    }
});
