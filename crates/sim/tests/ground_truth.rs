//! Ground-truth consistency of a simulated scene, checked against the files with independent
//! code: depth vs a ray cast of gt_mesh.ply, instance masks vs the GT boxes, semi-dense points vs
//! the mesh surface and their stds, point density on textured objects vs walls, file formats.

mod common;

use std::collections::BTreeMap;

use common::{
    TriangleBvh, camera_ray, col, fixture, read_calibrations, read_csv, read_gz,
    read_ply_triangles, read_png_u16, read_trajectory,
};
use egovox_geom::se3_from_wxyz_t;
use egovox_sim::geometry::SurfaceKind;
use nalgebra::Vector3;

#[test]
fn depth_equals_a_ray_cast_of_the_gt_mesh() {
    let (dir, out) = fixture();
    let bvh = TriangleBvh::new(read_ply_triangles(&dir.join("gt_mesh.ply")));
    let poses = read_trajectory(dir);
    assert_eq!(poses.len(), out.poses.len());
    let cams = read_calibrations(dir);
    let (mut agree, mut total) = (0usize, 0usize);
    for &frame in &[0usize, poses.len() - 1] {
        for (cal, depth_dir, _) in &cams {
            let (w, h, depth) =
                read_png_u16(&dir.join(depth_dir).join(format!("depth{frame:07}.png")));
            assert_eq!((w, h), (cal.width as usize, cal.height as usize));
            let t_wc = poses[frame] * cal.t_device_camera;
            let o = t_wc.translation.vector;
            for v in 0..h {
                for u in 0..w {
                    let stored = depth[v * w + u];
                    let Some(ray) = camera_ray(cal, u, v) else {
                        assert_eq!(stored, 0, "invalid pixel ({u}, {v}) has depth");
                        continue;
                    };
                    total += 1;
                    let d = t_wc.rotation * ray;
                    if let Some(t) = bvh.cast(&o, &d)
                        && (t * 1000.0 - f64::from(stored)).abs() <= 1.0
                    {
                        agree += 1;
                    }
                }
            }
        }
    }
    let frac = agree as f64 / total as f64;
    println!(
        "depth agreement with the GT mesh: {:.3} % of {total} pixels",
        100.0 * frac
    );
    assert!(frac >= 0.99, "{frac}");
}

#[test]
fn semi_dense_points_lie_on_the_mesh_within_three_stds() {
    let (dir, out) = fixture();
    let bvh = TriangleBvh::new(read_ply_triangles(&dir.join("gt_mesh.ply")));
    let text = read_gz(&dir.join("semidense_points.csv.gz"));
    let (h, rows) = read_csv(&text);
    assert_eq!(
        h.join(","),
        "uid,graph_uid,px_world,py_world,pz_world,inv_dist_std,dist_std"
    );
    assert_eq!(rows.len(), out.points.len());
    assert!(rows.len() > 500, "{} points", rows.len());
    let c = [
        col(&h, "px_world"),
        col(&h, "py_world"),
        col(&h, "pz_world"),
    ];
    let (ci, cd) = (col(&h, "inv_dist_std"), col(&h, "dist_std"));
    let (mut within, mut good, mut good_within) = (0usize, 0usize, 0usize);
    let mut uids = Vec::new();
    for r in &rows {
        uids.push(r[0].parse::<u64>().unwrap());
        let p = Vector3::new(
            r[c[0]].parse().unwrap(),
            r[c[1]].parse().unwrap(),
            r[c[2]].parse().unwrap(),
        );
        let (inv, ds): (f64, f64) = (r[ci].parse().unwrap(), r[cd].parse().unwrap());
        assert!(inv > 0.0 && ds > 0.0);
        let d = bvh.distance(&p);
        // Written with 6 decimals: allow the rounding.
        let ok = d <= 3.0 * ds + 2e-6;
        within += usize::from(ok);
        if ds <= 0.05 {
            good += 1;
            good_within += usize::from(ok);
        }
    }
    let mut sorted = uids.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted, uids, "uids unique and sorted");
    let frac = within as f64 / rows.len() as f64;
    println!(
        "points within 3 dist_std of the mesh: {:.2} % of {}; with dist_std <= 5 cm: {:.2} % of {good}",
        100.0 * frac,
        rows.len(),
        100.0 * good_within as f64 / good.max(1) as f64
    );
    assert!(frac >= 0.95, "{frac}");
    assert!(good > 100, "only {good} well-constrained points");

    // Observations reference existing points and SLAM serials, at frame times.
    let text = read_gz(&dir.join("semidense_observations.csv.gz"));
    let (h, rows) = read_csv(&text);
    assert_eq!(
        h.join(","),
        "uid,frame_tracking_timestamp_us,camera_serial,u,v"
    );
    let frame_us: Vec<i64> = out
        .trajectory
        .samples
        .iter()
        .map(|s| s.t_ns / 1000)
        .collect();
    for r in &rows {
        let uid: u64 = r[0].parse().unwrap();
        assert!(sorted.binary_search(&uid).is_ok());
        assert!(frame_us.contains(&r[1].parse().unwrap()));
        assert!(r[2] == "sim-camera-slam-left" || r[2] == "sim-camera-slam-right");
    }
    assert!(rows.len() >= 2 * sorted.len());

    // Honest stds: the distance error along the host ray (first observation), measured against
    // a ray cast of the mesh, divided by dist_std, is standard normal.
    let poses = read_trajectory(dir);
    let cams = read_calibrations(dir);
    let first_us = frame_us[0];
    let mut host: BTreeMap<u64, (usize, String)> = BTreeMap::new();
    for r in &rows {
        let uid: u64 = r[0].parse().unwrap();
        let us: i64 = r[1].parse().unwrap();
        host.entry(uid)
            .or_insert((((us - first_us) / 100_000) as usize, r[2].clone()));
    }
    let (mut n, mut within1, mut within3, mut sum2) = (0usize, 0usize, 0usize, 0.0f64);
    for r in read_csv(&read_gz(&dir.join("semidense_points.csv.gz"))).1 {
        let uid: u64 = r[0].parse().unwrap();
        let p = Vector3::new(
            r[c[0]].parse().unwrap(),
            r[c[1]].parse().unwrap(),
            r[c[2]].parse().unwrap(),
        );
        let ds: f64 = r[cd].parse().unwrap();
        let (frame, serial) = &host[&uid];
        let cal = &cams.iter().find(|c| &c.0.serial == serial).unwrap().0;
        let centre = (poses[*frame] * cal.t_device_camera).translation.vector;
        let d_est = (p - centre).norm();
        let Some(d_gt) = bvh.cast(&centre, &((p - centre) / d_est)) else {
            continue;
        };
        let z = (d_est - d_gt) / ds;
        n += 1;
        within1 += usize::from(z.abs() <= 1.0);
        within3 += usize::from(z.abs() <= 3.0);
        sum2 += z * z;
    }
    let (f1, f3, rms) = (
        within1 as f64 / n as f64,
        within3 as f64 / n as f64,
        (sum2 / n as f64).sqrt(),
    );
    println!(
        "distance error / dist_std along the host ray: {:.1} % within 1, {:.2} % within 3, rms {rms:.2} ({n} points)",
        100.0 * f1,
        100.0 * f3
    );
    assert!((0.6..=0.8).contains(&f1) && f3 >= 0.98 && (0.8..=1.25).contains(&rms));
}

/// A box as plain arrays: rotation transposed (rows = box axes), centre, half size + tolerance.
type BoxFrame = ([[f64; 3]; 3], [f64; 3], [f64; 3]);

#[test]
fn visible_boxes_contain_their_instance_pixels() {
    let (dir, out) = fixture();
    let poses = read_trajectory(dir);
    let cams = read_calibrations(dir);
    // GT boxes from the CSV (independent of the in-memory scene).
    let text = std::fs::read_to_string(dir.join("gt_scene_obbs.csv")).unwrap();
    let (h, rows) = read_csv(&text);
    let f = |r: &Vec<String>, n: &str| -> f64 { r[col(&h, n)].parse().unwrap() };
    let mut boxes = BTreeMap::new();
    for r in &rows {
        let pose = se3_from_wxyz_t(
            f(r, "qw_world_object"),
            f(r, "qx_world_object"),
            f(r, "qy_world_object"),
            f(r, "qz_world_object"),
            [
                f(r, "tx_world_object"),
                f(r, "ty_world_object"),
                f(r, "tz_world_object"),
            ],
        )
        .unwrap();
        let size = Vector3::new(f(r, "scale_x"), f(r, "scale_y"), f(r, "scale_z"));
        boxes.insert(r[col(&h, "instance")].parse::<u16>().unwrap(), (pose, size));
    }
    assert_eq!(boxes.len(), out.scene.objects.len());
    // Box frames as plain arrays: local = R^T (p - c).
    let frames_of: BTreeMap<u16, BoxFrame> = boxes
        .iter()
        .map(|(&id, (pose, size))| {
            let r = pose.rotation.to_rotation_matrix();
            let m = r.matrix();
            let t = pose.translation.vector;
            (
                id,
                (
                    std::array::from_fn(|i| std::array::from_fn(|j| m[(j, i)])),
                    [t.x, t.y, t.z],
                    [
                        size.x / 2.0 + 0.01,
                        size.y / 2.0 + 0.01,
                        size.z / 2.0 + 0.01,
                    ],
                ),
            )
        })
        .collect();
    let (mut inside_all, mut total_all, mut worst, mut checked) = (0usize, 0usize, 1.0f64, 0usize);
    for (cal, depth_dir, inst_dir) in &cams {
        let (w, hh) = (cal.width as usize, cal.height as usize);
        let rays: Vec<Option<[f64; 3]>> = (0..w * hh)
            .map(|k| camera_ray(cal, k % w, k / w).map(|r| [r.x, r.y, r.z]))
            .collect();
        for (frame, pose) in poses.iter().enumerate() {
            let (_, _, depth) =
                read_png_u16(&dir.join(depth_dir).join(format!("depth{frame:07}.png")));
            let (_, _, inst) =
                read_png_u16(&dir.join(inst_dir).join(format!("instance{frame:07}.png")));
            let t_wc = pose * cal.t_device_camera;
            let rm = t_wc.rotation.to_rotation_matrix();
            let m = rm.matrix();
            let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
            let o = [t_wc.translation.x, t_wc.translation.y, t_wc.translation.z];
            let mut counts: BTreeMap<u16, (usize, usize)> = BTreeMap::new();
            for k in 0..w * hh {
                if inst[k] == 0 {
                    continue;
                }
                let ray = rays[k].expect("instance pixel has a ray");
                let dist = f64::from(depth[k]) / 1000.0;
                let p: [f64; 3] = std::array::from_fn(|i| {
                    o[i] + dist * (r[i][0] * ray[0] + r[i][1] * ray[1] + r[i][2] * ray[2])
                });
                let (rt, c, half) = &frames_of[&inst[k]];
                let q = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
                let inside = (0..3).all(|a| {
                    (rt[a][0] * q[0] + rt[a][1] * q[1] + rt[a][2] * q[2]).abs() <= half[a]
                });
                let e = counts.entry(inst[k]).or_default();
                e.0 += usize::from(inside);
                e.1 += 1;
            }
            for (_, (i, n)) in counts {
                inside_all += i;
                total_all += n;
                // Visibility rule of the RGB stream (12 px), applied to every stream here.
                if n >= 12 {
                    checked += 1;
                    worst = worst.min(i as f64 / n as f64);
                }
            }
        }
    }
    println!(
        "instance pixels inside their GT box: {:.3} % of {total_all}; worst visible box {:.3} % over {checked} (frame, stream, box)",
        100.0 * inside_all as f64 / total_all as f64,
        100.0 * worst
    );
    assert!(checked > 20);
    assert!(worst >= 0.95, "{worst}");
}

#[test]
fn textured_objects_get_more_points_per_square_metre_than_walls() {
    let (_, out) = fixture();
    let scene = &out.scene;
    // Faces the SLAM cameras saw, and their areas.
    let seen = &out.seen_slam_faces;
    let face_area = |prim: u32, face: u8| {
        let h = scene.prims[prim as usize].half;
        let a = usize::from(face / 2);
        4.0 * h[(a + 1) % 3] * h[(a + 2) % 3]
    };
    let (mut wall_area, mut obj_area) = (0.0, 0.0);
    for &(prim, face) in seen {
        match scene.prims[prim as usize].kind {
            SurfaceKind::Wall => wall_area += face_area(prim, face),
            SurfaceKind::Object => obj_area += face_area(prim, face),
            _ => {}
        }
    }
    let (mut on_walls, mut on_objects) = (0usize, 0usize);
    for pt in &out.points {
        match scene.prims[pt.prim as usize].kind {
            SurfaceKind::Wall => on_walls += 1,
            SurfaceKind::Object => on_objects += 1,
            _ => {}
        }
    }
    let wall_density = on_walls as f64 / wall_area;
    let obj_density = on_objects as f64 / obj_area;
    println!(
        "points per m^2 of seen faces: objects {obj_density:.1} ({on_objects} on {obj_area:.1} m^2), walls {wall_density:.1} ({on_walls} on {wall_area:.1} m^2)"
    );
    assert!(obj_density > 2.0 * wall_density);
}

#[test]
fn files_follow_the_documented_formats() {
    let (dir, out) = fixture();
    let scene = &out.scene;
    let obbs = std::fs::read_to_string(dir.join("gt_scene_obbs.csv")).unwrap();
    assert_eq!(
        obbs.lines().next().unwrap(),
        "time_ns,tx_world_object,ty_world_object,tz_world_object,qw_world_object,qx_world_object,qy_world_object,qz_world_object,scale_x,scale_y,scale_z,name,instance,sem_id,prob"
    );
    let (h, rows) = read_csv(&obbs);
    for r in &rows {
        let name = &r[col(&h, "name")];
        let sem: u8 = r[col(&h, "sem_id")].parse().unwrap();
        assert_eq!(egovox_sim::ASE_CLASS_NAMES[usize::from(sem)], name);
    }
    let lang = std::fs::read_to_string(dir.join("ase_scene_language.txt")).unwrap();
    let count = |cmd: &str| {
        lang.lines()
            .filter(|l| l.starts_with(&format!("{cmd}, ")))
            .count()
    };
    assert_eq!(count("make_wall"), scene.walls.len());
    assert_eq!(count("make_door"), scene.doors.len());
    assert_eq!(count("make_window"), scene.windows.len());
    assert_eq!(
        count("make_bbox") + scene.windows.len(),
        scene.objects.len()
    );
    assert!(scene.doors.len() + 1 >= scene.rooms.len());
    for l in lang.lines().filter(|l| l.starts_with("make_wall")) {
        for key in [
            "id=",
            "a_x=",
            "a_y=",
            "a_z=",
            "b_x=",
            "b_y=",
            "b_z=",
            "height=",
            "thickness=",
        ] {
            assert!(l.contains(key), "{l}");
        }
    }
    let classes: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("object_instances_to_classes.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(classes.as_object().unwrap().len(), scene.objects.len());
    let traj = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    assert!(traj.starts_with("graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,"));
    assert_eq!(traj.lines().count(), out.poses.len() + 1);
    let vis = std::fs::read_to_string(dir.join("obb_visibility.csv")).unwrap();
    assert!(vis.lines().count() > out.poses.len());
    // Every frame of every stream is there.
    for i in 0..out.poses.len() {
        for f in [
            format!("rgb/vignette{i:07}.jpg"),
            format!("slam_left/frame{i:07}.png"),
            format!("slam_right/frame{i:07}.png"),
            format!("depth/depth{i:07}.png"),
            format!("instances/instance{i:07}.png"),
            format!("slam_left_depth/depth{i:07}.png"),
            format!("slam_right_instances/instance{i:07}.png"),
        ] {
            assert!(dir.join(&f).is_file(), "{f}");
        }
    }
    let rgb = image::open(dir.join("rgb/vignette0000000.jpg")).unwrap();
    assert_eq!((rgb.width(), rgb.height()), (240, 240));
    let slam = image::open(dir.join("slam_left/frame0000000.png")).unwrap();
    assert_eq!((slam.width(), slam.height()), (320, 240));
    assert!(matches!(slam, image::DynamicImage::ImageLuma8(_)));
    // The floor plan renders.
    let png = dir.join("top_down.png");
    egovox_sim::render_top_down(dir, &png).unwrap();
    let img = image::open(&png).unwrap();
    assert!(img.width() > 200 && img.height() > 200);
}
