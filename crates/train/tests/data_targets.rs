//! Scene loading, snippets, augmentation and voxel targets on a simulated scene, checked with
//! independent computations: poses against the simulator's own, points against the SLAM
//! cameras that observed them, box targets decoded with the heads' decoding, occupancy against
//! the simulator's GT boxes (the mesh) and depth maps.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use candle_core::{DType, Device, IndexOp, Tensor};
use egovox_evl::config::EvlConfig;
use egovox_evl::net3d::{DecodeConfig, voxel_to_obbs};
use egovox_geom::{Obb, PoseTw, iou_3d};
use egovox_sim::{SimConfig, SimOutput, simulate};
use egovox_train::data::{
    Augmentation, GeometricAugment, PhotometricAugment, SceneData, Snippet, Stream, TargetBuilder,
    TargetConfig, Targets, VoxelGrid, YawConvention,
};
use nalgebra::{Point3, Rotation3, Vector2, Vector3};

const SEED: u64 = 8;
const SECONDS: f64 = 2.0;
const END_FRAME: usize = 19;

/// The scene, simulated once per test process into its own folder (nextest runs each test in
/// its own process, so a shared folder would be written concurrently).
fn fixture() -> &'static (PathBuf, SimOutput) {
    static FIXTURE: OnceLock<(PathBuf, SimOutput)> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("evl_data_{SEED}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut cfg = SimConfig::new(SEED, SECONDS);
        cfg.threads = 2;
        let t = Instant::now();
        let out = simulate(&cfg, &dir).expect("simulate the fixture scene");
        println!(
            "simulated {} frames in {:.2} s",
            out.poses.len(),
            t.elapsed().as_secs_f64()
        );
        (dir, out)
    })
}

fn lite() -> EvlConfig {
    EvlConfig::builtin("lite").expect("lite config")
}

fn snippet() -> (SceneData, Snippet) {
    let (dir, _) = fixture();
    let t = Instant::now();
    let scene = SceneData::open(dir).expect("open scene");
    let t_open = t.elapsed();
    let t = Instant::now();
    let s = scene.snippet(END_FRAME, 10, &Stream::ALL).expect("snippet");
    println!(
        "scene open {:.1} ms, snippet load {:.1} ms",
        t_open.as_secs_f64() * 1e3,
        t.elapsed().as_secs_f64() * 1e3
    );
    (scene, s)
}

fn targets(s: &Snippet, cfg: &EvlConfig) -> (VoxelGrid, Targets) {
    let grid = VoxelGrid::for_snippet(s, &cfg.lifter).expect("grid");
    let builder = TargetBuilder::new(TargetConfig::from_evl(cfg));
    let t = Instant::now();
    let tg = builder.build(s, &grid).expect("targets");
    println!(
        "targets {:?}: {:.1} ms",
        grid.dims_dhw,
        t.elapsed().as_secs_f64() * 1e3
    );
    (grid, tg)
}

fn vec1(t: &Tensor) -> Vec<f32> {
    t.flatten_all()
        .unwrap()
        .to_dtype(DType::F32)
        .unwrap()
        .to_vec1()
        .unwrap()
}

fn pose_close(a: &PoseTw, b: &PoseTw, tol: f64) -> bool {
    (a.r - b.r).abs().max() < tol && (a.t - b.t).abs().max() < tol
}

fn v3(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

fn snippet_images_cameras_and_poses_match_the_simulator() {
    let (_, out) = fixture();
    let (scene, s) = snippet();
    assert_eq!(scene.num_frames(), out.poses.len());
    assert_eq!(s.frames, (END_FRAME - 9..=END_FRAME).collect::<Vec<_>>());
    let rgb = s.stream(Stream::Rgb).expect("rgb");
    let left = s.stream(Stream::SlamLeft).expect("slam-left");
    assert_eq!(rgb.images.dims(), &[10, 3, 240, 240]);
    assert_eq!(left.images.dims(), &[10, 1, 240, 320]);
    assert_eq!(
        s.stream(Stream::SlamRight).expect("right").images.dims(),
        &[10, 1, 240, 320]
    );
    let px = vec1(&rgb.images);
    assert!(px.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(
        px.iter().sum::<f32>() / px.len() as f32 > 0.05,
        "images are not black"
    );
    assert_eq!(s.depth.as_ref().expect("depth").dims(), &[10, 240, 240]);

    // CameraTW rows follow the calibration; T_camera_rig = T_device_camera^-1
    for (k, stream) in Stream::ALL.iter().enumerate() {
        let cal = &out.calibrations[k];
        let cam = &s.stream(*stream).unwrap().cams[0];
        assert_eq!(cam.width, f64::from(cal.width));
        // calibration.json holds the parameters to within an ulp or so
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
        assert!(close(&cam.f, &[cal.params[0], cal.params[0]]));
        assert!(close(&cam.c, &cal.params[1..3]));
        assert!(close(&cam.dist, &cal.params[3..]));
        assert!((cam.valid_radius[0] - cal.valid_radius).abs() < 1e-9);
        let p = Vector3::new(0.3, -0.2, 1.5);
        let via_tw = cam.t_camera_rig.transform(&p);
        let via_cal = cal.t_camera_device() * Point3::from(p);
        assert!((via_tw - via_cal.coords).norm() < 1e-12);
        // the CameraTW projection equals the calibration's
        let uv = cam.project(&p);
        let uv_cal = cal.project_no_checks(&p);
        assert!((uv[0] - uv_cal.x).abs() < 1e-9 && (uv[1] - uv_cal.y).abs() < 1e-9);
    }

    // snippet frame = first rig; the last RGB camera = trajectory pose * T_device_camera
    assert!(pose_close(&s.ts_snippet_rig[0], &PoseTw::identity(), 1e-12));
    let sim_cam = out.poses[END_FRAME] * out.calibrations[0].t_device_camera;
    let cam = s.t_world_camera(Stream::Rgb, 9).expect("camera");
    let expect = PoseTw {
        r: sim_cam.rotation.to_rotation_matrix().into_inner(),
        t: sim_cam.translation.vector,
    };
    // trajectory.csv holds the poses rounded to 1e-9
    assert!(pose_close(&cam, &expect, 1e-6), "{cam:?} vs {expect:?}");
    let grid = VoxelGrid::for_snippet(&s, &lite().lifter).expect("grid");
    assert!((grid.t_world_voxel.t - expect.t).norm() < 1e-6);
    assert!((grid.t_world_voxel.r.column(2) - Vector3::z()).norm() < 1e-9);

    // GT boxes: exactly those the simulator saw in RGB (>= 12 px) in one of the 10 frames
    let mut visible: Vec<i64> = out.visibility[END_FRAME - 9..=END_FRAME]
        .iter()
        .flat_map(|(_, rows)| {
            rows.iter()
                .filter(|(_, c)| c[0] >= 12)
                .map(|(i, _)| i64::from(*i))
        })
        .collect();
    visible.sort_unstable();
    visible.dedup();
    let got: Vec<i64> = s.boxes.iter().map(|b| b.instance).collect();
    assert_eq!(got, visible);
    assert!(!got.is_empty());
}

fn points_are_seen_by_a_slam_camera_of_their_frame_and_fill_the_grid() {
    let (_, out) = fixture();
    let (scene, s) = snippet();
    let (mut total, mut seen) = (0usize, 0usize);
    for (k, pts) in s.points_world.iter().enumerate() {
        let t_wd = out.poses[s.frames[k]];
        for p in pts {
            total += 1;
            let pw = Point3::from(v3(p));
            let ok = out.calibrations[1..].iter().any(|cal| {
                let pc = (t_wd * cal.t_device_camera).inverse() * pw;
                // observations carry 0.5 px noise: allow a pixel beyond the valid area
                cal.is_in_visible_cone(&pc.coords) && {
                    let uv = cal.project_no_checks(&pc.coords);
                    uv.x > -1.5
                        && uv.y > -1.5
                        && uv.x < f64::from(cal.width) + 0.5
                        && uv.y < f64::from(cal.height) + 0.5
                }
            });
            seen += usize::from(ok);
        }
    }
    assert!(total > 500, "{total} points");
    assert!(seen as f64 >= 0.99 * total as f64, "{seen} of {total}");
    // the EFM3D filter and the per-frame budget hold
    for f in &s.frames {
        for &i in &scene.frame_points[*f] {
            assert!(scene.points.inv_dist_std[i as usize] <= 0.005);
            assert!(scene.points.dist_std[i as usize] <= 0.05);
        }
    }
    let capped = scene.snippet_with(
        END_FRAME,
        &egovox_train::data::SnippetOptions {
            max_points_per_frame: 7,
            streams: vec![Stream::Rgb],
            load_depth: false,
            ..Default::default()
        },
    );
    let capped = capped.expect("snippet");
    assert!(capped.points_world.iter().all(|p| p.len() <= 7));
    assert!(capped.depth.is_none());
    // most points of the last frame are inside its voxel grid (4 m in front of the camera)
    let grid = VoxelGrid::for_snippet(&s, &lite().lifter).expect("grid");
    let t_vw = grid.t_world_voxel.inverse();
    let last = s.points_world.last().unwrap();
    let inside = last
        .iter()
        .filter(|p| grid.voxel_of(&t_vw.transform(&v3(p))).is_some())
        .count();
    println!("{inside} of {} last-frame points in the grid", last.len());
    assert!(
        inside as f64 >= 0.5 * last.len() as f64,
        "{inside} of {}",
        last.len()
    );
}

/// Decodes the box target at a voxel with the heads' decoding: centre = voxel centre - offset,
/// yaw about voxel z.
fn decode_at(tg: &Targets, v: [usize; 3]) -> (Vector3<f64>, Vector3<f64>, f64) {
    let b: Vec<f32> = tg
        .boxes
        .i((.., v[0], v[1], v[2]))
        .unwrap()
        .to_vec1()
        .unwrap();
    let c = |ch: usize| f64::from(b[ch]);
    let centre = tg.grid.centre(v) - Vector3::new(c(3), c(4), c(5));
    (centre, Vector3::new(c(0), c(1), c(2)), c(6))
}

// nextest runs each test in its own process and each process simulates the scene, so related
// checks share a test.
#[test]
fn scene_loading_snippets_and_errors() {
    snippet_images_cameras_and_poses_match_the_simulator();
    points_are_seen_by_a_slam_camera_of_their_frame_and_fill_the_grid();
    bad_files_are_rejected_with_file_and_line();
    a_folder_without_calibration_gets_the_ase_rgb_camera();
}

#[test]
fn box_targets_in_both_yaw_conventions() {
    centerness_peaks_at_box_centres_and_box_targets_decode_to_the_gt_boxes();
    half_turn_yaw_convention_keeps_sizes_and_decodes_too();
}

fn centerness_peaks_at_box_centres_and_box_targets_decode_to_the_gt_boxes() {
    let (_, s) = snippet();
    let cfg = lite();
    let (grid, tg) = targets(&s, &cfg);
    let [nd, nh, nw] = grid.dims_dhw;
    assert_eq!(tg.centerness.dims(), &[1, nd, nh, nw]);
    assert_eq!(tg.boxes.dims(), &[7, nd, nh, nw]);
    assert_eq!(tg.box_mask.dims(), &[1, nd, nh, nw]);
    assert_eq!(tg.class_ids.dims(), &[nd, nh, nw]);
    assert_eq!(tg.class_ids.dtype(), DType::U32);
    assert_eq!(tg.occupancy.dims(), &[1, nd, nh, nw]);
    let cent = vec1(&tg.centerness);
    let mask = vec1(&tg.box_mask);
    let class: Vec<u32> = tg.class_ids.flatten_all().unwrap().to_vec1().unwrap();
    let t_vw = grid.t_world_voxel.inverse();
    let vm = grid.voxel_m()[0];

    let in_grid: Vec<_> = tg
        .voxel_boxes
        .iter()
        .filter(|b| b.centre_voxel.is_some())
        .collect();
    assert!(
        in_grid.len() >= 2,
        "{} boxes centred in the grid",
        in_grid.len()
    );
    for b in &in_grid {
        // the voxel holding the world centre, computed here from T_world_voxel
        let sb = s.boxes.iter().find(|x| x.instance == b.instance).unwrap();
        let c = t_vw.transform(&sb.obb.t_world_object.translation.vector);
        let e = grid.extent;
        let v = [
            ((c.z - e[4]) / vm).floor() as usize,
            ((c.y - e[2]) / vm).floor() as usize,
            ((c.x - e[0]) / vm).floor() as usize,
        ];
        assert_eq!(b.centre_voxel, Some(v));
        let i = grid.flat(v);
        assert_eq!(cent[i], 1.0, "instance {}", b.instance);
        assert_eq!(mask[i], 1.0);
        assert_eq!(class[i], sb.sem_id);
        let (centre, size, yaw) = decode_at(&tg, v);
        assert!((centre - c).norm() < 1e-4, "{centre} vs {c}");
        assert!(yaw.abs() <= std::f64::consts::FRAC_PI_4 + 1e-9, "{yaw}");
        let decoded = Obb::from_center_size_yaw(centre, size, yaw);
        let iou = iou_3d(&decoded, &b.obb);
        assert!(iou > 0.999, "instance {}: IoU {iou}", b.instance);
    }
    // every box voxel decodes to one of the GT boxes
    let mut checked = 0;
    for d in 0..nd {
        for h in 0..nh {
            for w in 0..nw {
                if mask[grid.flat([d, h, w])] == 0.0 {
                    continue;
                }
                let (centre, size, yaw) = decode_at(&tg, [d, h, w]);
                let decoded = Obb::from_center_size_yaw(centre, size, yaw);
                let best = in_grid
                    .iter()
                    .map(|b| iou_3d(&decoded, &b.obb))
                    .fold(0.0, f64::max);
                assert!(best > 0.999, "voxel {d},{h},{w}: IoU {best}");
                checked += 1;
            }
        }
    }
    assert!(checked >= 8 * in_grid.len(), "{checked} box voxels");

    // the released decoding on the targets (one-hot classes) gives back the boxes
    let dims = (1, 1, nd, nh, nw);
    let n = grid.num_voxels();
    let mut onehot = vec![0f32; 29 * n];
    for (i, &c) in class.iter().enumerate() {
        onehot[c as usize * n + i] = 1.0;
    }
    let dev = Device::Cpu;
    let clas = Tensor::from_vec(onehot, (1, 29, nd, nh, nw), &dev).unwrap();
    let mut dcfg = DecodeConfig::evl(grid.extent, vm);
    dcfg.det_thresh = 0.99;
    let det = voxel_to_obbs(
        &tg.centerness.reshape(dims).unwrap(),
        &tg.boxes.unsqueeze(0).unwrap(),
        &clas,
        &dcfg,
    )
    .expect("decode");
    let boxes = det[0].boxes();
    assert_eq!(boxes.len(), in_grid.len());
    for db in &boxes {
        let c = Vector3::new(db.centre[0], db.centre[1], db.centre[2]).cast::<f64>();
        let b = in_grid
            .iter()
            .min_by(|a, b| (a.centre - c).norm().total_cmp(&(b.centre - c).norm()))
            .unwrap();
        assert!((b.centre - c).norm() < 1e-4);
        assert_eq!(db.sem_id as u32, b.sem_id);
        let size = Vector3::new(db.size[0], db.size[1], db.size[2]).cast::<f64>();
        let iou = iou_3d(
            &Obb::from_center_size_yaw(c, size, f64::from(db.yaw)),
            &b.obb,
        );
        assert!(iou > 0.999, "{iou}");
    }
}

fn half_turn_yaw_convention_keeps_sizes_and_decodes_too() {
    let (_, s) = snippet();
    let cfg = lite();
    let grid = VoxelGrid::for_snippet(&s, &cfg.lifter).unwrap();
    let mut tc = TargetConfig::from_evl(&cfg);
    tc.yaw = YawConvention::HalfTurn;
    let tg = TargetBuilder::new(tc).build(&s, &grid).unwrap();
    for b in tg.voxel_boxes.iter().filter(|b| b.centre_voxel.is_some()) {
        assert!(b.yaw.abs() <= std::f64::consts::FRAC_PI_2 + 1e-9);
        assert!(b.yaw.abs() < 1.6, "inside the head's yaw range");
        let sb = s.boxes.iter().find(|x| x.instance == b.instance).unwrap();
        assert_eq!(b.size, sb.obb.size, "z-up boxes keep their sizes");
        let (centre, size, yaw) = decode_at(&tg, b.centre_voxel.unwrap());
        let iou = iou_3d(&Obb::from_center_size_yaw(centre, size, yaw), &b.obb);
        assert!(iou > 0.999, "{iou}");
    }
}

/// Prints the best of 5 runs of snippet loading and target building (lite and release grids).
fn timings(s: &Snippet) {
    let (dir, _) = fixture();
    let scene = SceneData::open(dir).expect("open");
    let best = |f: &mut dyn FnMut()| {
        (0..5)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .fold(f64::INFINITY, f64::min)
    };
    let load = best(&mut || {
        scene.snippet(END_FRAME, 10, &Stream::ALL).expect("snippet");
    });
    let mut line = format!("best of 5: snippet load (3 streams + depth) {load:.1} ms");
    for name in ["lite", "release"] {
        let cfg = EvlConfig::builtin(name).expect("config");
        let grid = VoxelGrid::for_snippet(s, &cfg.lifter).expect("grid");
        let builder = TargetBuilder::new(TargetConfig::from_evl(&cfg));
        let ms = best(&mut || {
            builder.build(s, &grid).expect("targets");
        });
        line += &format!(", targets {:?} {ms:.1} ms", grid.dims_dhw);
    }
    println!("{line}");
}

/// Signed distance of a point to an oriented box (negative inside).
fn box_sdf(b: &Obb, p: &Vector3<f64>) -> f64 {
    let q = b.t_world_object.inverse_transform_point(&Point3::from(*p));
    let d = q.coords.abs() - b.size * 0.5;
    let outside = d.map(|x| x.max(0.0)).norm();
    outside + d.max().min(0.0)
}

#[test]
fn occupancy_surface_voxels_lie_on_the_mesh_and_free_voxels_before_it() {
    let (_, out) = fixture();
    let (_, s) = snippet();
    let cfg = lite();
    let (grid, tg) = targets(&s, &cfg);
    timings(&s);
    let occ = vec1(&tg.occupancy);
    let mask = vec1(&tg.occupancy_mask);
    let prims: Vec<Obb> = out.scene.prims.iter().map(|p| p.obb()).collect();
    let vm = grid.voxel_m()[0];
    let [nd, nh, nw] = grid.dims_dhw;
    let depth = vec1(s.depth.as_ref().unwrap());
    let cal = s.rgb_calibration.as_ref().unwrap();
    let cams = s.ts_world_rgb_camera().unwrap();
    // centre, corners and edge/face midpoints of a voxel
    let lattice: Vec<Vector3<f64>> = (0..27)
        .map(|i| {
            let f = |k: usize| (((i / 3usize.pow(k as u32)) % 3) as f64 - 1.0) * 0.5 * vm;
            Vector3::new(f(0), f(1), f(2))
        })
        .collect();
    let (mut surface, mut surface_near, mut surface_far) = (0usize, 0usize, 0usize);
    let (mut free, mut free_deep, mut free_before) = (0usize, 0usize, 0usize);
    let mut occupied = 0usize;
    for d in 0..nd {
        for h in 0..nh {
            for w in 0..nw {
                let i = grid.flat([d, h, w]);
                if mask[i] == 0.0 {
                    assert_eq!(occ[i], 0.0);
                    continue;
                }
                let c = grid.t_world_voxel.transform(&grid.centre([d, h, w]));
                // distance to the mesh (box surfaces) and whether the centre is inside a solid
                let sdf = prims
                    .iter()
                    .map(|b| box_sdf(b, &c))
                    .fold(f64::INFINITY, f64::min);
                let to_mesh = prims
                    .iter()
                    .map(|b| box_sdf(b, &c).abs())
                    .fold(f64::INFINITY, f64::min);
                match occ[i] {
                    0.5 => {
                        surface += 1;
                        // the surface point is inside the voxel: centre within half a diagonal
                        surface_near += usize::from(to_mesh <= 0.87 * vm + 2e-3);
                        surface_far += usize::from(to_mesh > 1.0 * vm * 3f64.sqrt());
                    }
                    0.0 => {
                        free += 1;
                        free_deep += usize::from(sdf < -vm);
                        // some point of the voxel is seen by a frame in front of its depth
                        let before = cams.iter().enumerate().any(|(k, t_wc)| {
                            let t_cw = t_wc.inverse();
                            lattice.iter().any(|o| {
                                let pc = t_cw.transform(&(c + grid.t_world_voxel.r * o));
                                let Some(uv) = cal.project(&pc) else {
                                    return false;
                                };
                                let u = (uv.x.round().max(0.0) as usize).min(239);
                                let v = (uv.y.round().max(0.0) as usize).min(239);
                                let dd = f64::from(depth[(k * 240 + v) * 240 + u]);
                                dd > 0.0 && pc.norm() < dd + 0.25 * vm
                            })
                        });
                        free_before += usize::from(before);
                    }
                    1.0 => occupied += 1,
                    other => panic!("occupancy value {other}"),
                }
            }
        }
    }
    println!(
        "occupancy: {surface} surface ({surface_near} within half a diagonal, {surface_far} \
         beyond a diagonal), {free} free ({free_deep} deep in solids, {free_before} seen before \
         the depth), {occupied} occupied"
    );
    assert!(surface > 500 && free > 5000 && occupied > 200);
    assert!(surface_near as f64 >= 0.99 * surface as f64);
    assert_eq!(surface_far, 0);
    assert!((free_deep as f64) < 0.002 * free as f64);
    assert!(free_before as f64 >= 0.995 * free as f64);
    // an unprojected pixel's depth point lands in a surface voxel
    let t_vw = grid.t_world_voxel.inverse();
    let k = 9;
    let (u, v) = (120usize, 120usize);
    let ray = cal
        .unproject(&Vector2::new(u as f64, v as f64))
        .unwrap()
        .normalize();
    let dd = f64::from(depth[(k * 240 + v) * 240 + u]);
    let p = t_vw.transform(&cams[k].transform(&(ray * dd)));
    if let Some(vx) = grid.voxel_of(&p) {
        assert_eq!(occ[grid.flat(vx)], 0.5);
    }
}

#[test]
fn world_motion_leaves_the_voxel_frame_unchanged_and_grid_yaw_rotates_boxes_and_points() {
    let (_, s) = snippet();
    let cfg = lite();
    let (grid, tg) = targets(&s, &cfg);
    let aug = Augmentation {
        seed: 17,
        photometric: Some(PhotometricAugment::default()),
        geometric: Some(GeometricAugment {
            max_voxel_yaw: 0.6,
            ..GeometricAugment::default()
        }),
    };
    let mut a = s.clone();
    let rec = aug.apply(&mut a, 3).expect("augment");
    assert!(rec.world_yaw.abs() > 1e-3 && rec.voxel_yaw.abs() > 1e-3);
    // world coordinates moved
    assert!((a.t_world_snippet.t - s.t_world_snippet.t).norm() > 1e-3);
    // deterministic
    let mut b = s.clone();
    assert_eq!(aug.apply(&mut b, 3).unwrap(), rec);
    let img_a = vec1(&a.stream(Stream::Rgb).unwrap().images);
    let img_b = vec1(&b.stream(Stream::Rgb).unwrap().images);
    assert_eq!(img_a, img_b);
    let img_s = vec1(&s.stream(Stream::Rgb).unwrap().images);
    assert_ne!(img_a, img_s);
    assert!(img_a.iter().all(|v| (0.0..=1.0).contains(v)));
    let mut c = s.clone();
    assert_ne!(aug.apply(&mut c, 4).unwrap(), rec);

    // the voxel frame follows the camera: identical voxel-frame boxes, points and targets
    let (grid_a, tg_a) = targets(&a, &cfg);
    for (x, y) in tg.voxel_boxes.iter().zip(&tg_a.voxel_boxes) {
        assert!((x.centre - y.centre).norm() < 1e-9);
        assert!((x.yaw - y.yaw).abs() < 1e-9);
        assert_eq!(x.centre_voxel, y.centre_voxel);
    }
    let (pv, pv_a) = (grid.t_world_voxel.inverse(), grid_a.t_world_voxel.inverse());
    for (p, q) in s
        .points_world
        .iter()
        .flatten()
        .zip(a.points_world.iter().flatten())
    {
        assert!((pv.transform(&v3(p)) - pv_a.transform(&v3(q))).norm() < 1e-4);
    }
    assert_eq!(vec1(&tg.centerness), vec1(&tg_a.centerness));

    // a grid turned about its z axis sees boxes and points turned by -yaw, consistently
    let turned = grid_a.rotated_about_z(rec.voxel_yaw);
    let tg_t = TargetBuilder::new(TargetConfig::from_evl(&cfg))
        .build(&a, &turned)
        .unwrap();
    let rz_inv = Rotation3::from_axis_angle(&Vector3::z_axis(), -rec.voxel_yaw);
    let pt = turned.t_world_voxel.inverse();
    for p in a.points_world.iter().flatten() {
        let expect = rz_inv * pv_a.transform(&v3(p));
        assert!((pt.transform(&v3(p)) - expect).norm() < 1e-9);
    }
    let mut moved = 0;
    for (x, y) in tg_a.voxel_boxes.iter().zip(&tg_t.voxel_boxes) {
        assert!((rz_inv * x.centre - y.centre).norm() < 1e-9);
        // same box, so the decoded representative is the turned box
        let turned_box =
            Obb::from_center_size_yaw(rz_inv * x.centre, x.size, x.yaw - rec.voxel_yaw);
        let iou = iou_3d(
            &turned_box,
            &Obb::from_center_size_yaw(y.centre, y.size, y.yaw),
        );
        assert!(iou > 0.9999, "{iou}");
        moved += usize::from((x.yaw - y.yaw).abs() > 1e-3);
        if let Some(v) = y.centre_voxel {
            let (centre, size, yaw) = decode_at(&tg_t, v);
            assert!((centre - y.centre).norm() < 1e-4);
            let iou = iou_3d(&Obb::from_center_size_yaw(centre, size, yaw), &y.obb);
            assert!(iou > 0.999, "{iou}");
        }
    }
    assert!(moved > 0);
}

fn bad_files_are_rejected_with_file_and_line() {
    let (dir, _) = fixture();
    let bad =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("evl_data_bad_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&bad);
    std::fs::create_dir_all(&bad).unwrap();
    for f in ["calibration.json", "trajectory.csv", "gt_scene_obbs.csv"] {
        std::fs::copy(dir.join(f), bad.join(f)).unwrap();
    }
    let vis = std::fs::read_to_string(dir.join("obb_visibility.csv")).unwrap();
    let mut lines: Vec<String> = vis.lines().map(str::to_string).collect();
    lines[2] = lines[2].replacen(',', ",x", 2);
    std::fs::write(bad.join("obb_visibility.csv"), lines.join("\n")).unwrap();
    let err = SceneData::open(&bad)
        .expect_err("bad visibility row")
        .to_string();
    assert!(
        err.contains("line 3") && err.contains("obb_visibility.csv"),
        "{err}"
    );

    std::fs::write(bad.join("obb_visibility.csv"), "frame,instance\n0,1\n").unwrap();
    let err = SceneData::open(&bad)
        .expect_err("no visible column")
        .to_string();
    assert!(err.contains("visible") && err.contains("line 1"), "{err}");
    std::fs::remove_file(bad.join("obb_visibility.csv")).unwrap();

    // without visibility files every box counts as visible
    let scene = SceneData::open(&bad).expect("open");
    assert!(scene.visible.iter().all(|v| v.len() == scene.boxes.len()));
    // images are read per snippet, in parallel: a missing folder is an error naming the earliest
    // frame's file, every time
    let first = format!("vignette{:07}.jpg", END_FRAME - 9);
    for _ in 0..8 {
        let err = scene
            .snippet(END_FRAME, 10, &[Stream::Rgb])
            .expect_err("no images")
            .to_string();
        assert!(err.contains(&first), "{err}");
    }

    std::fs::write(bad.join("trajectory.csv"), "tracking_timestamp_us\n1\n").unwrap();
    let err = SceneData::open(&bad)
        .expect_err("bad trajectory")
        .to_string();
    assert!(err.contains("trajectory.csv"), "{err}");
}

fn a_folder_without_calibration_gets_the_ase_rgb_camera() {
    let (dir, out) = fixture();
    let ase =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("evl_data_ase_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&ase);
    std::fs::create_dir_all(&ase).unwrap();
    for f in ["rgb", "depth", "trajectory.csv", "semidense_points.csv.gz"] {
        std::os::unix::fs::symlink(dir.join(f), ase.join(f)).unwrap();
    }
    let scene = SceneData::open(&ase).expect("open an ASE-like folder");
    assert_eq!(scene.cameras.len(), 1);
    let cal = &scene.camera(Stream::Rgb).unwrap().calibration;
    // the simulator's RGB camera is the ASE 704x704 calibration rescaled to 240
    let sim = &out.calibrations[0];
    assert_eq!((cal.width, cal.height), (240, 240));
    assert!(
        cal.params
            .iter()
            .zip(&sim.params)
            .all(|(a, b)| (a - b).abs() < 1e-9)
    );
    assert!(
        (cal.t_device_camera.translation.vector - sim.t_device_camera.translation.vector).norm()
            < 1e-12
    );
    assert!(scene.boxes.is_empty() && scene.frame_points.iter().all(Vec::is_empty));
    let s = scene
        .snippet(END_FRAME, 10, &[Stream::Rgb])
        .expect("snippet");
    assert_eq!(
        s.stream(Stream::Rgb).unwrap().images.dims(),
        &[10, 3, 240, 240]
    );
    assert!(s.depth.is_some());
    let err = scene
        .snippet(END_FRAME, 10, &[Stream::SlamLeft])
        .expect_err("no SLAM camera")
        .to_string();
    assert!(err.contains("slam-left"), "{err}");
}
