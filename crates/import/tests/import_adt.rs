//! Import of the real ADT test clip (`testdata/aria/adt_test_sequence`).
//!
//! The VRS part needs `python3` with projectaria-tools; without it these tests fail with the
//! pip command, unless `EGOVOX_SKIP_PYTHON=1`, which imports the boxes only.

mod import_support;

use egovox_aria::{FormatError, PythonConfig};
use egovox_import::{ImportError, ImportOptions, import_adt};
use egovox_proto::v1;
use egovox_recording::testgen::{ADT_RGB_240, ADT_SLAM_LEFT_640};
use import_support::{adt_dir, by_topic, decode_all, python_with_projectaria};

/// Objects of the clip with both a 3D box (3d_bounding_box.csv) and a pose (scene_objects.csv):
/// 349 (pandas: `len(set(bb.object_uid) & set(so.object_uid))`; the 350th instance is the person).
const OBJECTS_WITH_BOX_AND_POSE: usize = 349;
/// Distinct timestamps of the dynamic objects in scene_objects.csv (one gt/obbs message each).
const DYNAMIC_TIMESTAMPS: [i64; 6] = [
    87551170910700,
    87551204238700,
    87551237566700,
    87551270894700,
    87551304222700,
    87551337550700,
];

fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}

/// Quaternions q and -q are the same rotation.
fn assert_same_rotation(p: &v1::Pose, wxyz: [f64; 4], tol: f64, what: &str) {
    let s = if p.qw * wxyz[0] + p.qx * wxyz[1] + p.qy * wxyz[2] + p.qz * wxyz[3] < 0.0 {
        -1.0
    } else {
        1.0
    };
    for (a, b) in [p.qw, p.qx, p.qy, p.qz].iter().zip(wxyz) {
        assert_close(*a * s, b, tol, what);
    }
}

fn boxes_only() -> ImportOptions {
    ImportOptions {
        no_images: true,
        ..import_support::options()
    }
}

#[test]
fn adt_boxes_match_projectaria_tools() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("adt-boxes.mcap");
    let report = import_adt(&adt_dir(), &out, &boxes_only()).unwrap();
    assert_eq!(report.count("gt/obbs"), 6, "{}", report.to_text());
    assert_eq!(report.input("3d_bounding_box.csv").unwrap().used, 349);
    let topics = by_topic(&out);
    let boxes: Vec<v1::Boxes> = decode_all(&topics, "gt/obbs");
    let stamps: Vec<i64> = boxes
        .iter()
        .map(|b| b.header.as_ref().unwrap().stamp_ns)
        .collect();
    assert_eq!(stamps, DYNAMIC_TIMESTAMPS);
    for b in &boxes {
        assert_eq!(b.boxes.len(), OBJECTS_WITH_BOX_AND_POSE);
        assert_eq!(b.frame_id, "world");
    }

    // Expected values from projectaria-tools (tests/python/aria_reference_values.py):
    // AriaDigitalTwinDataProvider's T_scene_object and aabb at the box time, the aabb centre
    // mapped to the scene, then +90 degrees about x into the z-up world.
    let tv = boxes[0]
        .boxes
        .iter()
        .find(|b| b.instance_id == 4541398132583473)
        .expect("the TV unit (static)");
    assert_eq!(tv.class_name, "tv stand");
    assert_eq!(tv.class_id, -1);
    let p = tv.t_world_object.unwrap();
    let s = tv.size.unwrap();
    assert_close(p.tx, -0.17432934897688593, 1e-12, "tv centre x");
    assert_close(p.ty, 1.6072955295999907, 1e-12, "tv centre y");
    assert_close(p.tz, 0.2731274793326103, 1e-12, "tv centre z");
    assert_close(s.x, 1.4918780326843262, 1e-12, "tv size x");
    assert_close(s.y, 0.5380357801932399, 1e-12, "tv size y");
    assert_close(s.z, 0.380172252655029, 1e-12, "tv size z");
    assert_same_rotation(
        &p,
        [
            0.5058295943768083,
            0.5008140459640851,
            0.494983652153439,
            0.4983100409569532,
        ],
        1e-12,
        "tv rotation",
    );
    // Its object y axis (ADT up) is world z after the z-up rotation.
    let r = p.to_se3().unwrap().rotation * nalgebra::Vector3::y();
    assert!(r.z > 0.9999, "{r}");

    // A dynamic object (the bedroom door) at its second timestamp.
    let door = boxes[1]
        .boxes
        .iter()
        .find(|b| b.instance_id == 4709930779068635)
        .expect("the bedroom door (dynamic)");
    let p = door.t_world_object.unwrap();
    assert_close(p.tx, 0.6475521408311328, 1e-12, "door centre x");
    assert_close(p.ty, 0.4136879756524451, 1e-12, "door centre y");
    assert_close(p.tz, 1.0535035223261766, 1e-12, "door centre z");
    assert_close(
        door.size.unwrap().y,
        2.0143969058990483,
        1e-12,
        "door height",
    );
    assert_same_rotation(
        &p,
        [
            0.6653817521671956,
            0.6667478907877048,
            -0.2350543402978696,
            -0.23971614697427643,
        ],
        1e-12,
        "door rotation",
    );
    // Mapped categories: ADT "dining chair" is the ASE chair (sem_id 3).
    assert!(
        boxes[0]
            .boxes
            .iter()
            .any(|b| b.class_id == 3 && b.class_name == "chair")
    );
}

#[test]
fn adt_clip_imports_real_images_calibrations_and_poses() {
    if !python_with_projectaria() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("adt.mcap");
    let report = import_adt(&adt_dir(), &out, &import_support::options()).unwrap();
    let text = report.to_text();
    for t in [
        "sensor/rgb/frame",
        "sensor/slam-left/frame",
        "sensor/slam-right/frame",
    ] {
        assert_eq!(report.count(t), 3, "{t}: {text}");
    }
    assert_eq!(report.count("gt/obbs"), 6);
    assert!(
        !report.topics.keys().any(|t| t.starts_with("gt/depth")),
        "the clip has no depth"
    );
    // RGB frame 0 is 0.097 ms before the first trajectory sample: clamped, with a warning.
    assert_eq!(report.warning_count, 1, "{text}");
    assert!(
        report.warnings[0]
            .message
            .contains("outside the trajectory")
    );

    let topics = by_topic(&out);
    let rgb: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/rgb/frame");
    let left: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/slam-left/frame");
    for (frames, w, h, colour) in [(&rgb, 1408, 1408, true), (&left, 640, 480, false)] {
        for f in frames.iter() {
            let img = f.image.as_ref().unwrap();
            assert_eq!(img.encoding, v1::ImageEncoding::Jpeg as i32);
            assert_eq!((img.width, img.height), (w, h));
            let decoded = image::load_from_memory(&img.data).unwrap();
            assert_eq!((decoded.width(), decoded.height()), (w, h));
            assert_eq!(decoded.color().has_color(), colour);
            let cal = f.calibration.as_ref().unwrap();
            assert_eq!((cal.width, cal.height), (w, h));
            assert_eq!(cal.model, v1::CameraModel::Fisheye624 as i32);
            assert_eq!(f.gravity_world.unwrap().z, -9.81);
        }
    }
    // The factory calibration is the one testgen's ADT constants were taken from.
    let cal = left[0].calibration.as_ref().unwrap();
    assert_eq!(cal.label, "camera-slam-left");
    for (a, b) in cal.params.iter().zip(ADT_SLAM_LEFT_640.params) {
        assert_close(*a, b, 1e-12, "slam-left params");
    }
    assert_eq!(cal.valid_radius, 330.0);
    assert_eq!(cal.serial, "0072510f1b0c07010700000826070001");
    let rgb_cal = rgb[0].calibration.as_ref().unwrap();
    assert_eq!(rgb_cal.valid_radius, 707.5);
    assert_eq!(rgb_cal.max_solid_angle, 1.0);

    // Device pose at RGB frame 1 (capture 87551204152300 ns) from projectaria-tools
    // (tests/python/aria_reference_values.py): the provider's poses at aria_trajectory.csv rows
    // 0 and 1, sophus.interpolate at s = 0.9974285885741718, then the z-up rotation. sophus
    // interpolates on SE(3) (a screw motion); egovox slerps the rotation and lerps the
    // translation, which agree to 1e-8 m over this 33 ms step.
    let f1 = &rgb[1];
    assert_eq!(f1.header.as_ref().unwrap().stamp_ns, 87551204152300);
    assert_eq!(f1.exposure_ns, 8_671_000);
    let p = f1.t_world_device.unwrap();
    assert_close(p.tx, 0.09478964419522629, 2e-8, "pose tx");
    assert_close(p.ty, -2.409127736294912, 2e-8, "pose ty");
    assert_close(p.tz, 1.5555755013048063, 2e-8, "pose tz");
    assert_same_rotation(
        &p,
        [
            -0.5150273333160846,
            0.21966507810894156,
            -0.7802292767352195,
            -0.2788124371722894,
        ],
        1e-12,
        "pose rotation",
    );
    // Messages come in log-time order with the boxes before the frames of the same time.
    let r = egovox_recording::RecordingReader::open(&out).unwrap();
    let order: Vec<String> = r.messages().map(|m| m.unwrap().topic.to_string()).collect();
    assert_eq!(order[0], "sensor/rgb/frame");
    assert_eq!(order[1], "gt/obbs");
}

#[test]
fn adt_resize_rescales_calibrations_like_efm3d() {
    if !python_with_projectaria() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("adt-small.mcap");
    let options = ImportOptions {
        resize_rgb: Some(240),
        resize_slam: Some((320, 240)),
        ..import_support::options()
    };
    import_adt(&adt_dir(), &out, &options).unwrap();
    let topics = by_topic(&out);
    let rgb: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/rgb/frame");
    let img = rgb[0].image.as_ref().unwrap();
    assert_eq!((img.width, img.height), (240, 240));
    let cal = rgb[0].calibration.as_ref().unwrap();
    // testgen's ADT_RGB_240 is the same factory calibration rescaled by 240/1408.
    for (a, b) in cal.params.iter().zip(ADT_RGB_240.params) {
        assert_close(*a, b, 1e-9, "rgb 240 params");
    }
    let left: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/slam-left/frame");
    let c = left[0].calibration.as_ref().unwrap();
    assert_eq!((c.width, c.height, c.valid_radius), (320, 240, 165.0));
    let decoded = image::load_from_memory(&left[0].image.as_ref().unwrap().data).unwrap();
    assert_eq!((decoded.width(), decoded.height()), (320, 240));
}

#[test]
fn missing_python_names_the_pip_command() {
    let dir = tempfile::tempdir().unwrap();
    let options = ImportOptions {
        python: PythonConfig {
            python: Some(dir.path().join("no-such-python3")),
            tools_dir: None,
        },
        ..import_support::options()
    };
    let err = import_adt(&adt_dir(), &dir.path().join("x.mcap"), &options).unwrap_err();
    assert!(
        matches!(err, ImportError::Input(FormatError::PythonMissing { .. })),
        "{err}"
    );
    assert!(
        err.to_string().contains("pip install projectaria-tools"),
        "{err}"
    );

    // An interpreter without the module: the exporter exits 3 and says so.
    let fake = dir.path().join("fake-python.sh");
    std::fs::write(
        &fake,
        "#!/bin/sh\necho 'vrs_export: cannot import projectaria-tools (No module named projectaria_tools)' >&2\nexit 3\n",
    )
    .unwrap();
    std::fs::set_permissions(&fake, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let options = ImportOptions {
        python: PythonConfig {
            python: Some(fake),
            tools_dir: None,
        },
        ..import_support::options()
    };
    let err = import_adt(&adt_dir(), &dir.path().join("y.mcap"), &options).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, ImportError::Input(FormatError::PythonMissing { .. })),
        "{msg}"
    );
    assert!(
        msg.contains("No module named projectaria_tools") && msg.contains("pip install"),
        "{msg}"
    );
}

/// `gt/visible` from `2d_bounding_box.csv`: per timestamp the objects with a visible 2D box
/// (read here independently, line by line), each of them a `gt/obbs` box.
#[test]
fn adt_visibility_comes_from_the_2d_boxes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("adt-visible.mcap");
    import_adt(&adt_dir(), &out, &boxes_only()).unwrap();
    let topics = by_topic(&out);
    let vis: Vec<v1::Visibility> = decode_all(&topics, "gt/visible");
    let text = std::fs::read_to_string(adt_dir().join("2d_bounding_box.csv")).unwrap();
    let mut want: std::collections::BTreeMap<i64, std::collections::BTreeSet<i64>> =
        std::collections::BTreeMap::new();
    for line in text.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        let (uid, t, ratio): (i64, i64, f64) = (
            c[1].parse().unwrap(),
            c[2].parse().unwrap(),
            c[7].parse().unwrap(),
        );
        let set = want.entry(t).or_default();
        if ratio > 0.0 {
            set.insert(uid);
        }
    }
    assert_eq!(vis.len(), want.len());
    for v in &vis {
        let t = v.header.as_ref().unwrap().stamp_ns;
        let ids: std::collections::BTreeSet<i64> = v.instance_ids.iter().copied().collect();
        assert_eq!(ids, want[&t], "{t}");
    }
    let boxes: Vec<v1::Boxes> = decode_all(&topics, "gt/obbs");
    let known: std::collections::HashSet<i64> =
        boxes[0].boxes.iter().map(|b| b.instance_id).collect();
    let seen: usize = vis.iter().map(|v| v.instance_ids.len()).sum();
    let boxed = vis
        .iter()
        .flat_map(|v| &v.instance_ids)
        .filter(|i| known.contains(i))
        .count();
    assert!(
        seen > 100 && boxed * 10 >= seen * 9,
        "{boxed} of {seen} visible objects have a GT box"
    );
}

/// `--gt-mesh` on ADT: the mesh is rotated from ADT's Y-up world like the poses.
#[test]
fn adt_gt_mesh_is_rotated_to_z_up() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("gt_mesh.ply");
    std::fs::write(
        &ply,
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n1 2 3\n0 0 0\n0 1 0\n3 0 1 2\n",
    )
    .unwrap();
    let out = dir.path().join("adt-mesh.mcap");
    let options = ImportOptions {
        gt_mesh: Some(ply),
        ..boxes_only()
    };
    let report = import_adt(&adt_dir(), &out, &options).unwrap();
    assert_eq!(report.count("gt/mesh"), 1);
    let meshes: Vec<v1::Mesh> = decode_all(&by_topic(&out), "gt/mesh");
    // (x, y, z) -> (x, -z, y): (1, 2, 3) -> (1, -3, 2); the Y-up "up" (0, 1, 0) -> (0, 0, 1).
    assert_eq!(&meshes[0].vertices[..3], &[1.0, -3.0, 2.0]);
    assert_eq!(&meshes[0].vertices[6..9], &[0.0, 0.0, 1.0]);
}
