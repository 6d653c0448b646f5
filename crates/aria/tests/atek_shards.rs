//! ATEK shards written by ATEK's own code (`testdata/atek`, made by `make_shards.py`), read here
//! and compared with an independent reading by Python's tarfile + torch.load
//! (`read_expected.py` -> `expected.json`).

use std::path::PathBuf;

use egovox_aria::atek::AtekSample;
use egovox_aria::wds::{list_shards, read_shard};
use serde_json::Value;

fn atek_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../testdata/atek"))
}

fn expected() -> Value {
    let p = atek_dir().join("expected.json");
    serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap()
}

fn f64s(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(f64s).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        other => panic!("not numbers: {other}"),
    }
}

fn i64s(v: &Value) -> Vec<i64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_i64().unwrap())
        .collect()
}

/// Equal up to `tol` plus the last bit that a JSON round trip may change.
fn close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let ulp = 4.0 * f64::EPSILON * x.abs().max(y.abs());
        assert!((x - y).abs() <= tol + ulp, "{what}[{i}]: {x} vs {y}");
    }
}

fn samples() -> Vec<AtekSample> {
    let exp = expected();
    let seq = exp["shards"][0].as_str().unwrap();
    let seq_dir = atek_dir().join(seq).parent().unwrap().to_path_buf();
    let mut out = Vec::new();
    for shard in list_shards(&seq_dir).unwrap() {
        let r = read_shard(&shard).unwrap();
        assert!(r.error.is_none(), "{}: {:?}", shard.display(), r.error);
        for s in &r.samples {
            out.push(AtekSample::parse(s).unwrap());
        }
    }
    out
}

#[test]
fn every_sample_matches_the_python_reading() {
    let exp = expected();
    let samples = samples();
    let keys: Vec<&str> = samples.iter().map(|s| s.key.as_str()).collect();
    let want: Vec<&str> = exp["sample_keys"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k.as_str().unwrap())
        .collect();
    assert_eq!(keys, want);
    for s in &samples {
        let e = &exp["samples"][&s.key];
        assert_eq!(s.sequence_name.as_deref(), e["sequence_name"].as_str());
        // Cameras.
        assert_eq!(s.cameras.len(), e["cameras"].as_object().unwrap().len());
        for c in &s.cameras {
            let ec = &e["cameras"][&c.label];
            assert_eq!(
                c.timestamps_ns,
                i64s(&ec["capture_timestamps_ns"]),
                "{}",
                c.label
            );
            assert_eq!(c.frame_ids, i64s(&ec["frame_ids"]));
            close(
                &c.projection_params,
                &f64s(&ec["projection_params"]),
                0.0,
                "params",
            );
            close(
                &c.t_device_camera,
                &f64s(&ec["T_device_camera"]),
                0.0,
                "T_device_camera",
            );
            close(
                &[c.valid_radius],
                &f64s(&ec["camera_valid_radius"]),
                0.0,
                "radius",
            );
            close(
                &c.exposure_s,
                &f64s(&ec["exposure_durations_s"]),
                0.0,
                "exposure",
            );
            close(&c.gains, &f64s(&ec["gains"]), 0.0, "gains");
            assert_eq!(
                c.jpeg.len() as i64,
                ec["num_jpeg_members"].as_i64().unwrap()
            );
            assert_eq!(
                c.jpeg[0].len() as i64,
                ec["first_frame_jpeg"]["bytes"].as_i64().unwrap()
            );
            assert_eq!(
                c.jpeg.last().unwrap().len() as i64,
                ec["last_frame_jpeg"]["bytes"].as_i64().unwrap()
            );
        }
        // Trajectory.
        let t = s.trajectory.as_ref().expect("trajectory");
        let et = &e["trajectory"];
        assert_eq!(t.timestamps_ns, i64s(&et["mtd#capture_timestamps_ns"]));
        let poses: Vec<f64> = t.ts_world_device.iter().flatten().copied().collect();
        close(
            &poses,
            &f64s(&et["mtd#ts_world_device"]),
            0.0,
            "ts_world_device",
        );
        close(
            &t.gravity_in_world,
            &f64s(&et["mtd#gravity_in_world"]),
            0.0,
            "gravity",
        );
        // Semi-dense points.
        let p = s.semidense.as_ref().expect("points");
        let ep = &e["semidense"];
        assert_eq!(p.timestamps_ns, i64s(&ep["msdpd#capture_timestamps_ns"]));
        assert_eq!(p.non_finite, 0);
        for (i, (f, ef)) in p
            .frames
            .iter()
            .zip(ep["frames"].as_array().unwrap())
            .enumerate()
        {
            assert_eq!(
                f.xyz_world.len() as i64,
                ef["num_points"].as_i64().unwrap(),
                "frame {i}"
            );
            if let Some(first) = f.xyz_world.first() {
                let got: Vec<f64> = first.iter().map(|v| f64::from(*v)).collect();
                close(&got, &f64s(&ef["first_point_world"]), 0.0, "first point");
                close(
                    &[f64::from(f.dist_std[0])],
                    &f64s(&ef["first_dist_std"]),
                    0.0,
                    "dist_std",
                );
                close(
                    &[f64::from(f.inv_dist_std[0])],
                    &f64s(&ef["first_inv_dist_std"]),
                    0.0,
                    "inv_dist_std",
                );
            }
        }
        close(
            &p.volume_min,
            &f64s(&ep["msdpd#points_volumn_min"]),
            0.0,
            "vmin",
        );
        close(
            &p.volume_max,
            &f64s(&ep["msdpd#points_volumn_max"]),
            0.0,
            "vmax",
        );
        // Ground truth.
        let eg = e["gt_data"]["efm_gt"].as_object().unwrap();
        assert_eq!(s.gt.len(), eg.len());
        for g in &s.gt {
            let eg_t = &eg[&g.t_ns.to_string()];
            for (cam, objects) in &g.cameras {
                let ec = &eg_t[cam];
                let ids: Vec<i64> = objects.iter().map(|o| o.instance_id).collect();
                assert_eq!(ids, i64s(&ec["instance_ids"]), "{} {cam}", g.t_ns);
                let cats: Vec<i64> = objects.iter().map(|o| o.category_id).collect();
                assert_eq!(cats, i64s(&ec["category_ids"]));
                let names: Vec<&str> = objects.iter().map(|o| o.category_name.as_str()).collect();
                let enames: Vec<&str> = ec["category_names"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_str().unwrap())
                    .collect();
                assert_eq!(names, enames);
                let dims: Vec<f64> = objects.iter().flat_map(|o| o.dimensions).collect();
                close(&dims, &f64s(&ec["object_dimensions"]), 0.0, "dims");
                let poses: Vec<f64> = objects.iter().flat_map(|o| o.t_world_object).collect();
                close(&poses, &f64s(&ec["ts_world_object"]), 0.0, "poses");
            }
        }
        assert!(s.unread.is_empty(), "unread members: {:?}", s.unread);
    }
}

#[test]
fn a_truncated_shard_keeps_its_complete_samples() {
    let exp = expected();
    let seq = exp["shards"][0].as_str().unwrap();
    let bytes = std::fs::read(atek_dir().join(seq)).unwrap();
    let n_samples = exp["sample_keys"].as_array().unwrap().len();
    // Cut the file in the middle of its last sample.
    let cut = bytes.len() - bytes.len() / (2 * n_samples);
    let r = egovox_aria::wds::read_shard_from(&bytes[..cut]);
    assert!(r.error.is_some(), "a cut tar must report an error");
    assert_eq!(r.samples.len(), n_samples - 1);
    for s in &r.samples {
        AtekSample::parse(s).unwrap();
    }
}

#[test]
fn a_sample_missing_a_member_names_it() {
    let seq_dir = atek_dir().join("sim_seed1");
    let shard = &list_shards(&seq_dir).unwrap()[0];
    let mut sample = read_shard(shard).unwrap().samples.remove(0);
    sample.fields.remove("mfcd#camera-slam-left+images_3.jpeg");
    let e = AtekSample::parse(&sample).unwrap_err();
    assert_eq!(e.member, "mfcd#camera-slam-left+images_3.jpeg");
    assert_eq!(e.detail, "missing");

    let mut sample = read_shard(shard).unwrap().samples.remove(0);
    sample.fields.insert(
        "mfcd#camera-rgb+camera_model_name.txt".into(),
        b"CameraModelType.LINEAR".to_vec(),
    );
    let e = AtekSample::parse(&sample).unwrap_err();
    assert!(e.to_string().contains("CameraModelType.LINEAR"), "{e}");

    let mut sample = read_shard(shard).unwrap().samples.remove(0);
    let ts = sample.fields["mfcd#camera-rgb+capture_timestamps_ns.pth"].clone();
    sample.fields.insert(
        "mfcd#camera-slam-right+capture_timestamps_ns.pth".into(),
        ts[..ts.len() / 2].to_vec(),
    );
    let e = AtekSample::parse(&sample).unwrap_err();
    assert_eq!(e.member, "mfcd#camera-slam-right+capture_timestamps_ns.pth");
}
