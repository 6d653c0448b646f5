//! Import of tiny ASE-layout folders the tests write themselves: the real ASE layout (no
//! calibration file) and the egovox simulator's variant (calibration.json, SLAM folders, GT
//! OBB CSV, mesh, observations).

mod import_support;

use std::io::Write;
use std::path::Path;

use egovox_import::{ImportOptions, import_ase};
use egovox_proto::v1;
use image::ImageEncoder;
use import_support::{by_topic, decode_all};

const T0_US: i64 = 1_000_000;
const SIZE: u32 = 64;

/// MPS trajectory rows at 10 Hz walking along x at 1.5 m height, looking along +x.
pub fn write_trajectory(path: &Path, rows: usize) {
    let mut s = String::from(
        "graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,tz_world_device,qx_world_device,qy_world_device,qz_world_device,qw_world_device,gravity_x_world,gravity_y_world,gravity_z_world,quality_score\n",
    );
    for i in 0..rows {
        s.push_str(&format!(
            "g,{},-1,{},0.0,1.5,0.0,0.0,0.0,1.0,0,0,-9.81,1\n",
            T0_US + 100_000 * i as i64,
            0.1 * i as f64
        ));
    }
    std::fs::write(path, s).unwrap();
}

fn jpeg(w: u32, h: u32, seed: u8) -> Vec<u8> {
    let px: Vec<u8> = (0..w * h * 3)
        .map(|i| (i as u8).wrapping_mul(seed))
        .collect();
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80)
        .write_image(&px, w, h, image::ExtendedColorType::Rgb8)
        .unwrap();
    out
}

fn png(w: u32, h: u32, data: &[u8], color: image::ExtendedColorType) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(data, w, h, color)
        .unwrap();
    out
}

fn depth_png(w: u32, h: u32, base: u16) -> (Vec<u8>, Vec<u8>) {
    let vals: Vec<u16> = (0..w * h).map(|i| base + i as u16).collect();
    let ne: Vec<u8> = vals.iter().flat_map(|v| v.to_ne_bytes()).collect();
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    (png(w, h, &ne, image::ExtendedColorType::L16), le)
}

fn gz(path: &Path, text: &str) {
    let f = std::fs::File::create(path).unwrap();
    let mut e = flate2::write::GzEncoder::new(f, flate2::Compression::fast());
    e.write_all(text.as_bytes()).unwrap();
    e.finish().unwrap();
}

/// A real-ASE-like folder: 3 frames, depth, one instance map, points, scene language.
/// Returns the JPEG bytes and the expected depth bytes of each frame.
pub fn write_ase(dir: &Path) -> (Vec<Vec<u8>>, Vec<Vec<u8>>) {
    for d in ["rgb", "depth", "instances"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    write_trajectory(&dir.join("trajectory.csv"), 3);
    let mut jpgs = Vec::new();
    let mut depths = Vec::new();
    for i in 0..3 {
        let j = jpeg(SIZE, SIZE, 3 + i as u8);
        std::fs::write(dir.join(format!("rgb/vignette{i:07}.jpg")), &j).unwrap();
        jpgs.push(j);
        let (p, le) = depth_png(SIZE, SIZE, 1000 * (i + 1) as u16);
        std::fs::write(dir.join(format!("depth/depth{i:07}.png")), p).unwrap();
        depths.push(le);
    }
    let inst = vec![0u8; (SIZE * SIZE * 2) as usize];
    std::fs::write(
        dir.join("instances/instance0000000.png"),
        png(SIZE, SIZE, &inst, image::ExtendedColorType::L16),
    )
    .unwrap();
    std::fs::write(
        dir.join("ase_scene_language.txt"),
        "make_wall, id=0, a_x=-2, a_y=-2, a_z=0, b_x=2, b_y=-2, b_z=0, height=2.5, thickness=0.1\n\
         make_door, id=1000, wall0_id=0, wall1_id=0, position_x=0, position_y=-2, position_z=1, width=0.9, height=2\n\
         make_window, id=2000, wall0_id=0, wall1_id=0, position_x=1, position_y=-2, position_z=1.5, width=1.2, height=1\n\
         make_bbox, id=7, class=chair, position_x=1.0, position_y=0.5, position_z=0.45, angle_z=1.5707963267948966, scale_x=0.5, scale_y=0.6, scale_z=0.9\n\
         make_bbox, id=8, class=spaceship, position_x=-1, position_y=1, position_z=0.5, angle_z=0, scale_x=1, scale_y=1, scale_z=1\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("object_instances_to_classes.json"),
        "{\"7\": \"chair\"}",
    )
    .unwrap();
    gz(
        &dir.join("semidense_points.csv.gz"),
        "uid,graph_uid,px_world,py_world,pz_world,inv_dist_std,dist_std\n\
         1,g,1.0,2.0,3.0,0.001,0.01\n\
         2,g,1.5,2.5,0.5,0.004,0.04\n\
         3,g,0.0,0.0,0.0,0.006,0.01\n\
         4,g,-1.0,0.5,2.0,0.002,0.02\n",
    );
    (jpgs, depths)
}

#[test]
fn ase_folder_imports_frames_depth_boxes_and_points() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("scene0");
    let (jpgs, depths) = write_ase(&src);
    let out = dir.path().join("ase.mcap");
    let report = import_ase(&src, &out, &ImportOptions::default()).unwrap();
    let text = report.to_text();
    assert_eq!(report.count("sensor/rgb/frame"), 3, "{text}");
    assert_eq!(report.count("gt/depth/rgb"), 3);
    assert_eq!(report.count("gt/obbs"), 1);
    assert_eq!(report.count("sensor/points"), 1);
    assert_eq!(report.topics.len(), 4, "{text}");
    // The unknown class is a warning naming the line; instances are counted as not imported.
    assert_eq!(report.warning_count, 1, "{text}");
    assert_eq!(report.warnings[0].line, Some(5));
    assert!(report.warnings[0].message.contains("spaceship"));
    let inst = report.input("instances").unwrap();
    assert_eq!(inst.skipped_total(), 1);

    let topics = by_topic(&out);
    let frames: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/rgb/frame");
    for (i, f) in frames.iter().enumerate() {
        let h = f.header.as_ref().unwrap();
        assert_eq!(h.stamp_ns, (T0_US + 100_000 * i as i64) * 1000);
        assert_eq!(h.seq, i as u64);
        assert_eq!(h.recording_id, "ase-scene0");
        let img = f.image.as_ref().unwrap();
        assert_eq!(img.encoding, v1::ImageEncoding::Jpeg as i32);
        assert_eq!(img.data, jpgs[i], "JPEG bytes are kept as they are");
        assert_eq!((img.width, img.height), (SIZE, SIZE));
        let c = f.calibration.as_ref().unwrap();
        // The ASE RGB calibration (704x704) rescaled by 64/704.
        let s = f64::from(SIZE) / 704.0;
        assert!((c.params[0] - 297.6375381033778 * s).abs() < 1e-12);
        assert!((c.params[1] - (s * (357.6599197217746 + 0.5) - 0.5)).abs() < 1e-12);
        assert!((c.valid_radius - 353.75 * s).abs() < 1e-12);
        assert_eq!(
            (c.width, c.height, c.label.as_str()),
            (SIZE, SIZE, "camera-rgb")
        );
        let p = f.t_world_device.unwrap();
        assert_eq!((p.tx, p.tz, p.qw), (0.1 * i as f64, 1.5, 1.0));
        assert_eq!(f.gravity_world.unwrap().z, -9.81);
    }
    let depth: Vec<v1::DepthFrame> = decode_all(&topics, "gt/depth/rgb");
    for (i, d) in depth.iter().enumerate() {
        assert_eq!(d.kind, v1::DepthKind::RayDistance as i32);
        assert_eq!(d.encoding, v1::DepthEncoding::U16Mm as i32);
        assert_eq!(d.data, depths[i]);
        assert_eq!(d.calibration.as_ref().unwrap().width, SIZE);
    }
    let boxes: Vec<v1::Boxes> = decode_all(&topics, "gt/obbs");
    let b = &boxes[0].boxes;
    assert_eq!(b.len(), 3, "window + 2 boxes; wall and door are not boxes");
    let window = b.iter().find(|x| x.instance_id == 2000).unwrap();
    assert_eq!(
        (window.class_id, window.class_name.as_str()),
        (28, "window")
    );
    assert_eq!(window.size.unwrap().y, 0.1, "window depth = wall thickness");
    let chair = b.iter().find(|x| x.instance_id == 7).unwrap();
    assert_eq!((chair.class_id, chair.class_name.as_str()), (3, "chair"));
    let p = chair.t_world_object.unwrap();
    assert_eq!((p.tx, p.ty, p.tz), (1.0, 0.5, 0.45));
    assert!((p.qw - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12 && (p.qz - p.qw).abs() < 1e-12);
    assert_eq!(chair.size.unwrap().z, 0.9);
    let unknown = b.iter().find(|x| x.instance_id == 8).unwrap();
    assert_eq!(
        (unknown.class_id, unknown.class_name.as_str()),
        (-1, "spaceship")
    );
    let pts: Vec<v1::PointObservations> = decode_all(&topics, "sensor/points");
    assert_eq!(pts[0].uid, vec![1, 2, 4], "uid 3 fails the EFM3D filter");
    assert!(pts[0].camera_center_world.is_none());
}

#[test]
fn ase_resize_reencodes_and_rescales() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("scene1");
    write_ase(&src);
    let out = dir.path().join("ase-small.mcap");
    let options = ImportOptions {
        resize_rgb: Some(32),
        ..ImportOptions::default()
    };
    import_ase(&src, &out, &options).unwrap();
    let frames: Vec<v1::CameraFrame> = decode_all(&by_topic(&out), "sensor/rgb/frame");
    let img = frames[0].image.as_ref().unwrap();
    assert_eq!((img.width, img.height), (32, 32));
    let decoded = image::load_from_memory(&img.data).unwrap();
    assert_eq!((decoded.width(), decoded.height()), (32, 32));
    let c = frames[0].calibration.as_ref().unwrap();
    let s = 32.0 / 704.0;
    assert!((c.params[0] - 297.6375381033778 * s).abs() < 1e-12);
}

#[test]
fn ase_depth_thinning_png_depth_and_jpeg_reencoding() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("scene2");
    let (jpgs, depths) = write_ase(&src);
    let out = dir.path().join("ase-thin.mcap");
    let options = ImportOptions {
        depth_every: 2,
        depth_encoding: v1::DepthEncoding::PngU16Mm,
        reencode_jpeg: true,
        jpeg_quality: 50,
        ..ImportOptions::default()
    };
    let report = import_ase(&src, &out, &options).unwrap();
    let text = report.to_text();
    assert_eq!(
        report.count("gt/depth/rgb"),
        2,
        "frames 0 and 2 of 3: {text}"
    );
    let depth_input = report.input("depth").unwrap();
    assert_eq!(depth_input.skipped_total(), 1, "{text}");
    let topics = by_topic(&out);
    let depth: Vec<v1::DepthFrame> = decode_all(&topics, "gt/depth/rgb");
    for (d, want) in depth.iter().zip([&depths[0], &depths[2]]) {
        assert_eq!(d.encoding, v1::DepthEncoding::PngU16Mm as i32);
        let mm = egovox_proto::depth::decode_depth_mm(d).unwrap();
        let want: Vec<u16> = want
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        assert_eq!(mm, want, "PNG depth is lossless");
    }
    let frames: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/rgb/frame");
    let img = frames[0].image.as_ref().unwrap();
    assert_ne!(img.data, jpgs[0], "re-encoded at quality 50");
    assert_eq!((img.width, img.height), (SIZE, SIZE));

    // Depth of one stream only; a stream name that does not exist is refused.
    let options = ImportOptions {
        depth_streams: Some(vec!["slam-left".into()]),
        ..ImportOptions::default()
    };
    let report = import_ase(&src, &dir.path().join("no-depth.mcap"), &options).unwrap();
    assert_eq!(report.count("gt/depth/rgb"), 0);
    let options = ImportOptions {
        depth_streams: Some(vec!["depth-cam".into()]),
        ..ImportOptions::default()
    };
    let err = import_ase(&src, &dir.path().join("bad.mcap"), &options).unwrap_err();
    assert!(err.to_string().contains("depth-cam"), "{err}");
}

/// The simulator's extras: calibration.json, a SLAM stream with depth, observations, the GT
/// OBB CSV and a mesh.
#[test]
fn simulator_layout_imports_slam_obbs_mesh_and_observations() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("sim");
    write_ase(&src);
    let params = |f: f64, cu: f64, cv: f64| {
        let mut p = vec![f, cu, cv];
        p.extend([0.0; 12]);
        p
    };
    let cal = serde_json::json!({
        "device_frame": "camera-slam-left",
        "cameras": [
            {"label": "camera-rgb", "serial": "rgb-serial", "model": "FISHEYE624",
             "params": params(30.0, 31.5, 31.5), "width": 64, "height": 64,
             "valid_radius": 30.0, "max_solid_angle": 1.0,
             "T_device_camera": {"q_wxyz": [1.0, 0.0, 0.0, 0.0], "t": [0.0, -0.01, 0.0]},
             "image_folder": "rgb", "image_pattern": "vignette%07d.jpg",
             "depth_folder": "depth", "instance_folder": "instances"},
            {"label": "camera-slam-left", "serial": "left-serial", "model": "FISHEYE624",
             "params": params(20.0, 15.5, 11.5), "width": 32, "height": 24,
             "valid_radius": 16.0, "max_solid_angle": 1.4,
             "T_device_camera": {"q_wxyz": [1.0, 0.0, 0.0, 0.0], "t": [0.0, 0.0, 0.0]},
             "image_folder": "slam_left", "image_pattern": "frame%07d.png",
             "depth_folder": "slam_left_depth", "instance_folder": "slam_left_instances"}
        ]
    });
    std::fs::write(src.join("calibration.json"), cal.to_string()).unwrap();
    for d in ["slam_left", "slam_left_depth"] {
        std::fs::create_dir_all(src.join(d)).unwrap();
    }
    let mut slam_pngs = Vec::new();
    for i in 0..3u8 {
        let grey: Vec<u8> = (0..32 * 24).map(|k| (k as u8).wrapping_add(i)).collect();
        let p = png(32, 24, &grey, image::ExtendedColorType::L8);
        std::fs::write(src.join(format!("slam_left/frame{i:07}.png")), &p).unwrap();
        slam_pngs.push(p);
        let (d, _) = depth_png(32, 24, 500);
        std::fs::write(src.join(format!("slam_left_depth/depth{i:07}.png")), d).unwrap();
    }
    let t = |i: i64| T0_US + 100_000 * i;
    gz(
        &src.join("semidense_observations.csv.gz"),
        &format!(
            "uid,frame_tracking_timestamp_us,camera_serial,u,v\n\
             1,{0},left-serial,10.5,5.25\n2,{0},left-serial,3,4\n3,{0},left-serial,1,1\n\
             1,{1},left-serial,11,6\n1,{1},rgb-serial,20,20\n4,{1},rgb-serial,2,2\n\
             2,{2},rgb-serial,7,8\n",
            t(0),
            t(1),
            t(2)
        ),
    );
    std::fs::write(
        src.join("gt_scene_obbs.csv"),
        format!(
            "time_ns,tx_world_object,ty_world_object,tz_world_object,qw_world_object,qx_world_object,qy_world_object,qz_world_object,scale_x,scale_y,scale_z,name,instance,sem_id,prob\n\
             {},1,2,0.5,1,0,0,0,0.4,0.5,1.0,lamp,5,16,1.0\n",
            t(0) * 1000
        ),
    )
    .unwrap();
    std::fs::write(
        src.join("gt_mesh.ply"),
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
    )
    .unwrap();
    std::fs::write(src.join("notes.txt"), "x\n").unwrap();

    let out = dir.path().join("sim.mcap");
    let report = import_ase(&src, &out, &ImportOptions::default()).unwrap();
    let text = report.to_text();
    for (topic, n) in [
        ("sensor/rgb/frame", 3),
        ("sensor/slam-left/frame", 3),
        ("gt/depth/rgb", 3),
        ("gt/depth/slam-left", 3),
        ("sensor/points", 3),
        ("gt/obbs", 1),
        ("gt/mesh", 1),
    ] {
        assert_eq!(report.count(topic), n, "{topic}: {text}");
    }
    assert!(
        report.notes.iter().any(|n| n.contains("notes.txt")),
        "{text}"
    );
    let topics = by_topic(&out);
    let slam: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/slam-left/frame");
    let img = slam[1].image.as_ref().unwrap();
    assert_eq!(img.encoding, v1::ImageEncoding::Png as i32);
    assert_eq!(img.data, slam_pngs[1]);
    assert_eq!(slam[1].calibration.as_ref().unwrap().serial, "left-serial");
    let rgb: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/rgb/frame");
    assert_eq!(
        rgb[0].calibration.as_ref().unwrap().params[0],
        30.0,
        "calibration.json wins"
    );
    let boxes: Vec<v1::Boxes> = decode_all(&topics, "gt/obbs");
    assert_eq!(boxes[0].boxes[0].class_name, "lamp");
    assert_eq!(boxes[0].header.as_ref().unwrap().stamp_ns, t(0) * 1000);
    let mesh: Vec<v1::Mesh> = decode_all(&topics, "gt/mesh");
    assert_eq!((mesh[0].vertices.len(), mesh[0].indices.len()), (9, 3));

    let pts: Vec<v1::PointObservations> = decode_all(&topics, "sensor/points");
    // Frame 0: left camera only, uid 3 filtered; pixels kept; centre = slam-left = device.
    assert_eq!(pts[0].uid, vec![1, 2]);
    assert_eq!(pts[0].stream, "slam-left");
    assert_eq!(pts[0].uv, vec![10.5, 5.25, 3.0, 4.0]);
    let c = pts[0].camera_center_world.unwrap();
    assert_eq!((c.x, c.y, c.z), (0.0, 0.0, 1.5));
    // Frame 1: two cameras, uid 1 merged: no pixels, no stream, device centre.
    assert_eq!(pts[1].uid, vec![1, 4]);
    assert_eq!(pts[1].stream, "");
    assert!(pts[1].uv.is_empty());
    // Frame 2: rgb camera: its centre is 1 cm below the device (t_device_camera y = -0.01).
    assert_eq!(pts[2].stream, "rgb");
    let c = pts[2].camera_center_world.unwrap();
    assert!(
        (c.y - -0.01).abs() < 1e-12 && (c.x - 0.2).abs() < 1e-12,
        "{c:?}"
    );
    let obs = report.input("semidense_observations.csv.gz").unwrap();
    assert_eq!((obs.rows, obs.used), (7, 5));
    assert_eq!(
        obs.skipped_total(),
        2,
        "one filtered point, one merged observation"
    );
}
