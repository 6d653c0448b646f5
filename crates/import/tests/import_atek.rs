//! Import of ATEK shards written by ATEK's own code (`testdata/atek`: egovox's simulator scene
//! seed 1, 3 s, through ATEK 1.0.0's EFM eval preprocessing; see its README), compared frame by
//! frame with the shards themselves, with Python's reading of them (`expected.json`: PIL's
//! decoded pixel means) and with the source scene (regenerated from its seed and imported as an
//! ASE folder): poses and calibrations within 1e-6, points, and GT boxes frame-independently.

mod import_support;

use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;

use egovox_aria::atek::AtekSample;
use egovox_aria::wds;
use egovox_geom::{CameraCalibration, iou_3d};
use egovox_import::{ImportOptions, import_ase, import_atek};
use egovox_proto::v1;
use import_support::{by_topic, decode_all};
use serde_json::Value;

const STREAMS: [(&str, &str); 3] = [
    ("rgb", "camera-rgb"),
    ("slam-left", "camera-slam-left"),
    ("slam-right", "camera-slam-right"),
];

fn seq_dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../testdata/atek/sim_seed1"
    ))
}

fn expected() -> Value {
    let p = seq_dir().parent().unwrap().join("expected.json");
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

fn shard_samples() -> Vec<AtekSample> {
    wds::list_shards(&seq_dir())
        .unwrap()
        .iter()
        .flat_map(|s| wds::read_shard(s).unwrap().samples)
        .map(|s| AtekSample::parse(&s).unwrap())
        .collect()
}

fn frames(rec: &std::path::Path, stream: &str) -> Vec<(u64, v1::CameraFrame)> {
    let topics = by_topic(rec);
    let topic = format!("sensor/{stream}/frame");
    let msgs: Vec<v1::CameraFrame> = decode_all(&topics, &topic);
    topics[&topic]
        .iter()
        .map(|m| m.log_time_ns)
        .zip(msgs)
        .collect()
}

fn mean(pixels: &[u8]) -> f64 {
    pixels.iter().map(|p| f64::from(*p)).sum::<f64>() / pixels.len() as f64
}

#[test]
fn atek_shards_import_as_one_stream_equal_to_the_source_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("atek.mcap");
    let report = import_atek(&seq_dir(), &rec, &ImportOptions::default()).unwrap();
    assert_eq!(report.warning_count, 0, "{}", report.to_text());
    let samples = shard_samples();
    assert_eq!(samples.len(), 2);

    // Every frame once, in time order, with the shard's own JPEG bytes.
    let exp = expected();
    for (stream, label) in STREAMS {
        let got = frames(&rec, stream);
        let mut want: BTreeMap<i64, &Vec<u8>> = BTreeMap::new();
        for s in &samples {
            let c = s.cameras.iter().find(|c| c.label == label).unwrap();
            for (t, j) in c.timestamps_ns.iter().zip(&c.jpeg) {
                want.entry(*t).or_insert(j);
            }
        }
        assert_eq!(got.len(), 30, "{stream}: frames 0..29 once each");
        assert_eq!(got.len(), want.len());
        for ((log, f), (t, jpeg)) in got.iter().zip(&want) {
            assert_eq!(*log as i64, *t);
            assert_eq!(f.header.as_ref().unwrap().stamp_ns, *t);
            assert_eq!(&f.image.as_ref().unwrap().data, *jpeg, "{stream} {t}");
        }
        // Decoded pixels against PIL's decoding of the same JPEGs (first and last frame of
        // each sample): libjpeg-turbo and the Rust decoder may round differently.
        for s in &samples {
            let ec = &exp["samples"][&s.key]["cameras"][label];
            let c = s.cameras.iter().find(|c| c.label == label).unwrap();
            for (which, t) in [
                ("first_frame_jpeg", c.timestamps_ns[0]),
                ("last_frame_jpeg", *c.timestamps_ns.last().unwrap()),
            ] {
                let f = &got.iter().find(|(l, _)| *l as i64 == t).unwrap().1;
                let img = image::load_from_memory(&f.image.as_ref().unwrap().data).unwrap();
                let px = if label == "camera-rgb" {
                    img.to_rgb8().into_raw()
                } else {
                    img.to_luma8().into_raw()
                };
                let pil = ec[which]["mean"].as_f64().unwrap();
                assert!(
                    (mean(&px) - pil).abs() < 0.05,
                    "{label} {which}: mean {} vs PIL {pil}",
                    mean(&px)
                );
                assert_eq!(img.width() as i64, ec[which]["width"].as_i64().unwrap());
            }
        }
    }

    // The source scene, imported from its own folder.
    let scene = tmp.path().join("scene_1");
    let mut cfg = egovox_sim::SimConfig::new(1, 3.0);
    cfg.threads = 2;
    egovox_sim::simulate(&cfg, &scene).unwrap();
    let ase = tmp.path().join("ase.mcap");
    import_ase(&scene, &ase, &ImportOptions::default()).unwrap();
    for (stream, _) in STREAMS {
        let a = frames(&rec, stream);
        let b = frames(&ase, stream);
        assert_eq!(a.len(), b.len(), "{stream}");
        for ((ta, fa), (tb, fb)) in a.iter().zip(&b) {
            assert_eq!(ta, tb);
            let pa = fa.t_world_device.as_ref().unwrap().to_se3().unwrap();
            let pb = fb.t_world_device.as_ref().unwrap().to_se3().unwrap();
            let dt = (pa.translation.vector - pb.translation.vector).norm();
            let dr = (pa.rotation.inverse() * pb.rotation).angle();
            assert!(
                dt < 1e-6 && dr < 1e-6,
                "{stream} {ta}: pose off by {dt} m, {dr} rad"
            );
            let ca = CameraCalibration::try_from(fa.calibration.as_ref().unwrap()).unwrap();
            let cb = CameraCalibration::try_from(fb.calibration.as_ref().unwrap()).unwrap();
            assert_eq!((ca.width, ca.height), (cb.width, cb.height));
            for (x, y) in ca.params.iter().zip(&cb.params) {
                assert!((x - y).abs() < 1e-6, "{stream}: params {x} vs {y}");
            }
            let ext = ca.t_device_camera.inverse() * cb.t_device_camera;
            assert!(ext.translation.vector.norm() < 1e-6 && ext.rotation.angle() < 1e-6);
            // ATEK stores the valid radius as float32.
            assert!((ca.valid_radius - cb.valid_radius).abs() < 1e-4 * cb.valid_radius);
        }
    }

    // Points: ATEK keeps every observed point of a frame (no EFM3D filter); the source scene's
    // filtered points of the same frame are among them.
    let pa: Vec<v1::PointObservations> = decode_all(&by_topic(&rec), "sensor/points");
    let pb: Vec<v1::PointObservations> = decode_all(&by_topic(&ase), "sensor/points");
    let by_time = |v: &[v1::PointObservations]| -> BTreeMap<i64, HashSet<[u32; 3]>> {
        v.iter()
            .map(|p| {
                let set = p
                    .xyz_world
                    .chunks_exact(3)
                    .map(|c| [c[0].to_bits(), c[1].to_bits(), c[2].to_bits()])
                    .collect();
                (p.header.as_ref().unwrap().stamp_ns, set)
            })
            .collect()
    };
    let (sa, sb) = (by_time(&pa), by_time(&pb));
    assert_eq!(sa.len(), 30, "one points message per frame");
    let mut compared = 0;
    for (t, b) in &sb {
        let a = sa.get(t).unwrap_or_else(|| panic!("no ATEK points at {t}"));
        let missing = b.difference(a).count();
        assert_eq!(
            missing,
            0,
            "{t}: {missing} of the source's {} points missing",
            b.len()
        );
        compared += b.len();
    }
    assert!(compared > 1000, "{compared} points compared");
    // No point is listed twice in a frame (ATEK lists points seen by both SLAM cameras twice).
    for p in &pa {
        let n = p.xyz_world.len() / 3;
        let t = p.header.as_ref().unwrap().stamp_ns;
        assert_eq!(sa[&t].len(), n, "{t}: repeated points");
    }

    // GT boxes: every instance ATEK saw is one box of the source scene (frame-independent:
    // 3D IoU of the boxes), in the EFM taxonomy.
    let ga: Vec<v1::Boxes> = decode_all(&by_topic(&rec), "gt/obbs");
    let gb: Vec<v1::Boxes> = decode_all(&by_topic(&ase), "gt/obbs");
    assert_eq!(ga.len(), 1);
    let seen: HashSet<i64> = samples
        .iter()
        .flat_map(|s| &s.gt)
        .flat_map(|g| g.cameras.values().flatten())
        .map(|o| o.instance_id)
        .collect();
    assert_eq!(ga[0].boxes.len(), seen.len());
    let scene_boxes = &gb.last().unwrap().boxes;
    for b in &ga[0].boxes {
        let src = scene_boxes
            .iter()
            .find(|s| s.instance_id == b.instance_id)
            .unwrap_or_else(|| panic!("instance {} not in the scene", b.instance_id));
        let iou = iou_3d(&b.to_obb().unwrap(), &src.to_obb().unwrap());
        assert!(iou > 0.9999, "instance {}: IoU {iou}", b.instance_id);
        assert_eq!(
            (b.class_id, b.class_name.as_str()),
            (src.class_id, src.class_name.as_str()),
            "instance {}",
            b.instance_id
        );
    }
}

#[test]
fn damaged_shards_keep_their_good_samples() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("seq");
    std::fs::create_dir(&src).unwrap();
    let bytes = std::fs::read(seq_dir().join("shards-0000.tar")).unwrap();
    // Shard 0: cut inside its second sample; shard 1: not a tar at all.
    std::fs::write(src.join("shards-0000.tar"), &bytes[..bytes.len() * 3 / 4]).unwrap();
    std::fs::write(src.join("shards-0001.tar"), b"this is not a tar file").unwrap();
    let rec = tmp.path().join("out.mcap");
    let report = import_atek(&src, &rec, &ImportOptions::default()).unwrap();
    let text = report.to_text();
    assert!(report.warning_count >= 1, "{text}");
    assert!(text.contains("shards-0000.tar"), "{text}");
    assert_eq!(
        frames(&rec, "rgb").len(),
        20,
        "the first sample's 20 frames"
    );

    // Strict: the first damage is an error naming the shard.
    let strict = ImportOptions {
        strict: true,
        ..Default::default()
    };
    let e = import_atek(&src, &tmp.path().join("s.mcap"), &strict).unwrap_err();
    assert!(e.to_string().contains("shards-0000.tar"), "{e}");

    // A folder without shards.
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let e = import_atek(
        &empty,
        &tmp.path().join("e.mcap"),
        &ImportOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("no ATEK WebDataset shards"), "{e}");

    // A dataset root with sequence folders says so.
    let root = tmp.path().join("ase_eval");
    std::fs::create_dir_all(root.join("81022")).unwrap();
    std::fs::copy(
        seq_dir().join("shards-0000.tar"),
        root.join("81022/shards-0000.tar"),
    )
    .unwrap();
    let e = import_atek(&root, &tmp.path().join("r.mcap"), &ImportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("1 sub-folders hold some"), "{e}");
}
