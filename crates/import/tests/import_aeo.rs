//! Import of an AEO-layout sequence: `testdata/aria/aeo_like`, written from the real ADT clip
//! by `make_aeo_like.py` (the world rotated to z-up in Python, files named and ordered as efm3d
//! reads AEO), with the clip's VRS as `main.vrs`.
//!
//! The check is against the ADT importer on the clip itself, a different reader of the same
//! data (named columns, ADT's Y-up world rotated in Rust): frames, calibrations, poses, boxes and
//! visibility agree. The VRS part needs projectaria-tools (see `import_adt.rs`);
//! `EGOVOX_SKIP_PYTHON=1` imports the boxes only.

mod import_support;

use std::collections::{BTreeMap, BTreeSet, HashMap};

use egovox_aria::FormatError;
use egovox_import::{ImportError, ImportOptions, import_adt, import_aeo};
use egovox_proto::v1;
use import_support::{adt_dir, aeo_like_sequence, by_topic, decode_all, python_with_projectaria};

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}

fn same_pose(a: &v1::Pose, b: &v1::Pose, what: &str) {
    for (x, y) in [(a.tx, b.tx), (a.ty, b.ty), (a.tz, b.tz)] {
        close(x, y, 1e-9, what);
    }
    let s = (a.qw * b.qw + a.qx * b.qx + a.qy * b.qy + a.qz * b.qz).signum();
    for (x, y) in [(a.qw, b.qw), (a.qx, b.qx), (a.qy, b.qy), (a.qz, b.qz)] {
        close(x * s, y, 1e-9, what);
    }
}

fn boxes_only() -> ImportOptions {
    ImportOptions {
        no_images: true,
        ..import_support::options()
    }
}

/// The AEO prototypes the script gave the clip's objects (scene/instances.csv), read here on
/// its own, and the EFM class ids efm3d's aeo_to_efm.csv gives them.
fn expected_classes(seq: &std::path::Path) -> HashMap<i64, i32> {
    let efm: HashMap<&str, i32> = [
        ("Chair", 3),
        ("Couch", 1),
        ("Table", 0),
        ("Bed", 4),
        ("WallArt", 21),
        ("Plant", 13),
        ("Window", 28),
        ("Mirror", 22),
        ("Lamp", 16),
    ]
    .into();
    let text = std::fs::read_to_string(seq.join("scene/instances.csv")).unwrap();
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let (uid, proto) = l.split_once(',')?;
            Some((uid.parse().ok()?, *efm.get(proto)?))
        })
        .collect()
}

#[test]
fn aeo_boxes_and_visibility_match_the_adt_reader() {
    let dir = tempfile::tempdir().unwrap();
    let seq = aeo_like_sequence(dir.path());
    let (aeo, adt) = (dir.path().join("aeo.mcap"), dir.path().join("adt.mcap"));
    let report = import_aeo(&seq, &aeo, &boxes_only()).unwrap();
    import_adt(&adt_dir(), &adt, &boxes_only()).unwrap();
    let text = report.to_text();
    eprintln!("{text}");
    assert_eq!(report.kind, "aeo");
    // Renamed headers: read by position, said once per file.
    assert!(text.contains("columns read by position"), "{text}");
    assert!(text.contains("outside aeo_to_efm left out"), "{text}");

    let (ta, td) = (by_topic(&aeo), by_topic(&adt));
    let a: Vec<v1::Boxes> = decode_all(&ta, "gt/obbs");
    let d: Vec<v1::Boxes> = decode_all(&td, "gt/obbs");
    let classes = expected_classes(&seq);
    assert_eq!(classes.len(), 54);
    assert_eq!(a.len(), d.len(), "one message per dynamic timestamp");
    for (ma, md) in a.iter().zip(&d) {
        let t = ma.header.as_ref().unwrap().stamp_ns;
        assert_eq!(t, md.header.as_ref().unwrap().stamp_ns);
        // The ADT boxes of the objects AEO's mapping keeps, by instance.
        let want: BTreeMap<i64, &v1::OrientedBox> = md
            .boxes
            .iter()
            .filter(|b| classes.contains_key(&b.instance_id))
            .map(|b| (b.instance_id, b))
            .collect();
        let got: BTreeMap<i64, &v1::OrientedBox> =
            ma.boxes.iter().map(|b| (b.instance_id, b)).collect();
        assert_eq!(
            got.len(),
            54,
            "every kept object has a box and a pose ({t})"
        );
        assert_eq!(
            got.keys().collect::<Vec<_>>(),
            want.keys().collect::<Vec<_>>(),
            "{t}"
        );
        for (id, g) in &got {
            let w = want[id];
            same_pose(
                g.t_world_object.as_ref().unwrap(),
                w.t_world_object.as_ref().unwrap(),
                "box pose",
            );
            assert_eq!(g.size, w.size, "{id}");
            assert_eq!(g.class_id, classes[id], "{id}");
            assert_eq!(g.class_id, w.class_id, "ADT's own mapping agrees for {id}");
        }
    }

    // Visibility: per timestamp, the union over the three per-camera files equals ADT's.
    let va: Vec<v1::Visibility> = decode_all(&ta, "gt/visible");
    let vd: Vec<v1::Visibility> = decode_all(&td, "gt/visible");
    let sets = |v: &[v1::Visibility]| -> BTreeMap<i64, BTreeSet<i64>> {
        v.iter()
            .map(|m| {
                let t = m.header.as_ref().unwrap().stamp_ns;
                (t, m.instance_ids.iter().copied().collect())
            })
            .collect()
    };
    assert!(!va.is_empty());
    assert_eq!(sets(&va), sets(&vd));
}

#[test]
fn aeo_frames_and_poses_match_the_adt_reader() {
    if !python_with_projectaria() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let seq = aeo_like_sequence(dir.path());
    let (aeo, adt) = (dir.path().join("aeo.mcap"), dir.path().join("adt.mcap"));
    let report = import_aeo(&seq, &aeo, &import_support::options()).unwrap();
    import_adt(&adt_dir(), &adt, &import_support::options()).unwrap();
    let text = report.to_text();
    for t in [
        "sensor/rgb/frame",
        "sensor/slam-left/frame",
        "sensor/slam-right/frame",
    ] {
        assert_eq!(report.count(t), 3, "{t}: {text}");
        let a: Vec<v1::CameraFrame> = decode_all(&by_topic(&aeo), t);
        let d: Vec<v1::CameraFrame> = decode_all(&by_topic(&adt), t);
        for (fa, fd) in a.iter().zip(&d) {
            let what = format!("{t} at {}", fa.header.as_ref().unwrap().stamp_ns);
            assert_eq!(
                fa.header.as_ref().unwrap().stamp_ns,
                fd.header.as_ref().unwrap().stamp_ns
            );
            assert_eq!(fa.image, fd.image, "{what}: image bytes");
            assert_eq!(
                fa.calibration, fd.calibration,
                "{what}: factory calibration"
            );
            assert_eq!(fa.exposure_ns, fd.exposure_ns);
            same_pose(
                fa.t_world_device.as_ref().unwrap(),
                fd.t_world_device.as_ref().unwrap(),
                &what,
            );
            let (ga, gd) = (fa.gravity_world.unwrap(), fd.gravity_world.unwrap());
            close(ga.z, -9.81, 1e-12, "gravity");
            close(gd.z, -9.81, 1e-12, "gravity");
        }
    }
}

#[test]
fn aeo_bad_folders_name_what_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let seq = aeo_like_sequence(dir.path());
    let out = dir.path().join("x.mcap");

    // No main.vrs: the error names it and the way out.
    std::fs::rename(seq.join("main.vrs"), dir.path().join("moved.vrs")).unwrap();
    let e = import_aeo(&seq, &out, &import_support::options())
        .err()
        .unwrap();
    let msg = e.to_string();
    assert!(
        matches!(e, ImportError::Input(FormatError::MissingFile { .. })),
        "{msg}"
    );
    assert!(
        msg.contains("main.vrs") && msg.contains("--no-images"),
        "{msg}"
    );

    // No instance list: boxes cannot have classes.
    let inst = seq.join("scene/instances.csv");
    std::fs::rename(&inst, dir.path().join("instances.csv")).unwrap();
    let msg = import_aeo(&seq, &out, &boxes_only())
        .err()
        .unwrap()
        .to_string();
    assert!(
        msg.contains("scene/instances.csv") && msg.contains("instance list"),
        "{msg}"
    );
    std::fs::rename(dir.path().join("instances.csv"), &inst).unwrap();

    // An empty trajectory file is not taken (efm3d's non-empty rule); none left: an error
    // listing where it looked.
    std::fs::write(seq.join("mps/slam/closed_loop_trajectory.csv"), "").unwrap();
    let msg = import_aeo(&seq, &out, &boxes_only())
        .err()
        .unwrap()
        .to_string();
    assert!(
        msg.contains("closed_loop_framerate_trajectory.csv") && msg.contains("mps/slam"),
        "{msg}"
    );
}

/// Without the SLAM 2D files the RGB file alone gives the visibility, as in efm3d.
#[test]
fn aeo_rgb_only_2d_boxes() {
    let dir = tempfile::tempdir().unwrap();
    let seq = aeo_like_sequence(dir.path());
    std::fs::remove_file(seq.join("sensor_2_2d_bounding_box.csv")).unwrap();
    let out = dir.path().join("rgb.mcap");
    let report = import_aeo(&seq, &out, &boxes_only()).unwrap();
    assert!(
        report.to_text().contains("RGB camera only"),
        "{}",
        report.to_text()
    );
    let text = std::fs::read_to_string(seq.join("sensor_0_2d_bounding_box.csv")).unwrap();
    let mut want: BTreeMap<i64, BTreeSet<i64>> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        want.entry(c[1].parse().unwrap())
            .or_default()
            .insert(c[0].parse().unwrap());
    }
    let vis: Vec<v1::Visibility> = decode_all(&by_topic(&out), "gt/visible");
    let got: BTreeMap<i64, BTreeSet<i64>> = vis
        .iter()
        .map(|m| {
            let t = m.header.as_ref().unwrap().stamp_ns;
            (t, m.instance_ids.iter().copied().collect())
        })
        .collect();
    assert_eq!(got, want);
}
