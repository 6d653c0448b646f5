//! Writes the seed corpora of the fuzz targets in `fuzz/`:
//! `cargo run -p egovox-import --example fuzz_seeds -- fuzz/seeds`.
//!
//! One folder per target, a few small valid inputs each (the fuzzer mutates from there): MCAP
//! files in every chunk compression and without chunks, one encoded message per topic, and the
//! Aria text formats with their real column names.

use std::io::Write;
use std::path::Path;

use egovox_geom::{CameraCalibration, CameraModelKind, Se3};
use egovox_proto::depth::encode_depth_mm;
use egovox_proto::volume::encode_volume_f32;
use egovox_proto::{Message, v1};
use egovox_recording::{Compression, RecordingWriter, WriterOptions};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn put(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join(name), bytes)?;
    Ok(())
}

/// A seed of a target whose first byte picks the format (or topic).
fn put_sel(dir: &Path, name: &str, sel: u8, bytes: &[u8]) -> Result<()> {
    let mut v = vec![sel];
    v.extend_from_slice(bytes);
    put(dir, name, &v)
}

/// Small chunked files with tiny schemas: several chunks, interleaved times, three channels.
fn small_mcap(dir: &Path, scratch: &Path, compression: Compression) -> Result<()> {
    let name = match compression {
        Compression::None => "small-none.mcap".to_string(),
        c => format!("small-{}.mcap", c.mcap_name()),
    };
    let path = scratch.join(&name);
    let options = WriterOptions::default()
        .with_chunk_size(120)
        .with_compression(compression)
        .with_recording_id("seed");
    let mut w = RecordingWriter::create(&path, options)?;
    w.add_channel(
        "sensor/rgb/frame",
        "egovox.v1.CameraFrame",
        "protobuf",
        b"s",
        "protobuf",
    )?;
    w.add_channel("gt/obbs", "egovox.v1.Boxes", "protobuf", b"t", "protobuf")?;
    w.add_channel("stats/x", "", "", b"", "json")?;
    for i in 0..12u64 {
        // Times go back and forth, so chunks overlap and the merge has work to do.
        let t = 1_000 + (i % 4) * 300 + i;
        w.write(
            "sensor/rgb/frame",
            "egovox.v1.CameraFrame",
            t,
            t,
            &[i as u8; 9],
        )?;
        if i % 3 == 0 {
            w.write("gt/obbs", "egovox.v1.Boxes", t + 5, t + 5, b"box")?;
        }
        if i % 5 == 0 {
            w.write("stats/x", "", t + 7, t + 7, b"{}")?;
        }
    }
    w.finish()?;
    put(dir, &name, &std::fs::read(&path)?)
}

fn rec(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
    out.push(opcode);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
}

fn s32(out: &mut Vec<u8>, b: &[u8]) {
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b);
}

/// Messages outside chunks and no summary (valid MCAP that only a linear scan reads).
fn unchunked_mcap() -> Vec<u8> {
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    let mut f = MAGIC.to_vec();
    let mut b = Vec::new();
    s32(&mut b, b"");
    s32(&mut b, b"seed");
    rec(&mut f, 0x01, &b);
    let mut b = 1u16.to_le_bytes().to_vec();
    s32(&mut b, b"egovox.v1.Progress");
    s32(&mut b, b"protobuf");
    s32(&mut b, b"p");
    rec(&mut f, 0x03, &b);
    for (id, topic) in [(1u16, &b"progress/a"[..]), (2, b"sensor/points")] {
        let mut b = id.to_le_bytes().to_vec();
        b.extend_from_slice(&1u16.to_le_bytes());
        s32(&mut b, topic);
        s32(&mut b, b"protobuf");
        s32(&mut b, b"");
        rec(&mut f, 0x04, &b);
    }
    for i in 0..6u64 {
        let mut b = (1 + (i % 2) as u16).to_le_bytes().to_vec();
        b.extend_from_slice(&(i as u32).to_le_bytes());
        b.extend_from_slice(&(100 + 10 * (5 - i)).to_le_bytes());
        b.extend_from_slice(&(100 + i).to_le_bytes());
        b.extend_from_slice(&[i as u8; 3]);
        rec(&mut f, 0x05, &b);
    }
    rec(&mut f, 0x0F, &0u32.to_le_bytes());
    rec(&mut f, 0x02, &[0u8; 20]);
    f.extend_from_slice(MAGIC);
    f
}

fn mcap_seeds(root: &Path) -> Result<()> {
    let dir = root.join("mcap_reader");
    let scratch = std::env::temp_dir().join(format!("egovox-fuzz-seeds-{}", std::process::id()));
    std::fs::create_dir_all(&scratch)?;
    for c in [Compression::Zstd, Compression::Lz4, Compression::None] {
        small_mcap(&dir, &scratch, c)?;
    }
    put(&dir, "unchunked.mcap", &unchunked_mcap())?;
    std::fs::remove_dir_all(&scratch)?;
    Ok(())
}

fn pose(tx: f64) -> v1::Pose {
    v1::Pose {
        qw: 1.0,
        tx,
        ..Default::default()
    }
}

fn header() -> Option<v1::Header> {
    Some(v1::Header {
        stamp_ns: 1_000,
        seq: 1,
        recording_id: "seed".into(),
    })
}

fn grid(n: u32) -> v1::GridSpec {
    v1::GridSpec {
        t_world_voxel: Some(pose(0.0)),
        nx: n,
        ny: n,
        nz: n,
        extent_min: Some(v1::Vec3 {
            x: -0.2,
            y: -0.2,
            z: -0.2,
        }),
        extent_max: Some(v1::Vec3 {
            x: 0.2,
            y: 0.2,
            z: 0.2,
        }),
    }
}

fn pinhole(w: u32, h: u32) -> Result<v1::CameraCalibration> {
    let c = CameraCalibration::new(
        "camera-rgb",
        CameraModelKind::Linear,
        vec![4.0, 4.0, f64::from(w) / 2.0, f64::from(h) / 2.0],
        w,
        h,
        0.0,
        0.0,
        Se3::identity(),
        "seed",
    )?;
    Ok(v1::CameraCalibration::from(&c))
}

fn proto_seeds(root: &Path) -> Result<()> {
    let dir = root.join("proto_decode");
    // Selector bytes: the index in the target's topic table.
    let frame = v1::CameraFrame {
        header: header(),
        stream: "rgb".into(),
        image: Some(v1::Image {
            encoding: v1::ImageEncoding::Mono8 as i32,
            width: 4,
            height: 4,
            data: (0..16).collect(),
        }),
        calibration: Some(pinhole(4, 4)?),
        t_world_device: Some(pose(0.5)),
        gravity_world: Some(v1::Vec3 {
            z: -9.81,
            ..Default::default()
        }),
        exposure_ns: 1,
    };
    put_sel(&dir, "00-frame.bin", 0, &frame.encode_to_vec())?;
    let points = v1::PointObservations {
        header: header(),
        uid: vec![1, 2],
        xyz_world: vec![0.0, 1.0, 2.0, 1.0, 1.0, 1.0],
        inv_dist_std: vec![0.001, 0.002],
        dist_std: vec![0.01, 0.02],
        camera_center_world: Some(v1::Vec3::default()),
        stream: "rgb".into(),
        uv: vec![1.0, 2.0, 3.0, 4.0],
    };
    put_sel(&dir, "03-points.bin", 3, &points.encode_to_vec())?;
    let mm: Vec<u16> = (0..16).map(|i| 500 + 10 * i).collect();
    for (name, enc) in [
        ("04-depth-raw.bin", v1::DepthEncoding::U16Mm),
        ("04-depth-png.bin", v1::DepthEncoding::PngU16Mm),
    ] {
        let depth = v1::DepthFrame {
            header: header(),
            stream: "rgb".into(),
            kind: v1::DepthKind::RayDistance as i32,
            encoding: enc as i32,
            width: 4,
            height: 4,
            data: encode_depth_mm(&mm, 4, 4, enc)?,
            calibration: Some(pinhole(4, 4)?),
            t_world_device: Some(pose(0.0)),
        };
        put_sel(&dir, name, 4, &depth.encode_to_vec())?;
    }
    let b = v1::OrientedBox {
        t_world_object: Some(pose(1.0)),
        size: Some(v1::Vec3 {
            x: 0.5,
            y: 0.4,
            z: 0.3,
        }),
        class_id: 3,
        class_name: "chair".into(),
        instance_id: 7,
        probability: 0.9,
        class_probs: vec![0.1, 0.9],
    };
    let boxes = v1::Boxes {
        header: header(),
        boxes: vec![b.clone(), b],
        window_start_ns: 0,
        window_end_ns: 10,
        frame_id: "world".into(),
        grid: Some(grid(4)),
    };
    put_sel(&dir, "07-boxes.bin", 7, &boxes.encode_to_vec())?;
    let mesh = v1::Mesh {
        header: header(),
        vertices: vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        indices: vec![0, 1, 2],
        normals: vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
        colors_rgb: vec![255; 9],
        grid: Some(grid(2)),
        source: "seed".into(),
    };
    put_sel(&dir, "10-mesh.bin", 10, &mesh.encode_to_vec())?;
    let values: Vec<f32> = (0..64).map(|i| (i % 8) as f32 / 8.0).collect();
    for (name, sel, compress) in [
        ("11-lifted.bin", 11, false),
        ("12-occupancy-zstd.bin", 12, true),
    ] {
        let v = encode_volume_f32(
            header().unwrap_or_default(),
            grid(4),
            1,
            &values,
            "seed",
            compress,
        )?;
        put_sel(&dir, name, sel, &v.encode_to_vec())?;
    }
    let metrics = v1::Metrics {
        header: header(),
        values: [("map".to_string(), 0.5)].into_iter().collect(),
        report_json: "{}".into(),
    };
    put_sel(&dir, "13-metrics.bin", 13, &metrics.encode_to_vec())?;
    let status = v1::NodeStatus {
        header: header(),
        node: "lifter".into(),
        state: v1::NodeState::Running as i32,
        received: 3,
        topics: vec![v1::TopicStats {
            key: "lifted".into(),
            received: 1,
            ..Default::default()
        }],
        ..Default::default()
    };
    put_sel(&dir, "14-status.bin", 14, &status.encode_to_vec())?;
    let progress = v1::Progress {
        header: header(),
        node: "lifter".into(),
        log_time_ns: 5,
        messages: 2,
        end_of_stream: true,
    };
    put_sel(&dir, "15-progress.bin", 15, &progress.encode_to_vec())?;
    let clock = v1::ReplayClock {
        header: header(),
        log_time_ns: 5,
        messages: 2,
        end_of_stream: false,
    };
    put_sel(&dir, "16-clock.bin", 16, &clock.encode_to_vec())?;
    let cmd = v1::ReplayCommand {
        op: v1::ReplayOp::Seek as i32,
        steps: 1,
        seek_s: 2.5,
        rate: 1.0,
    };
    put_sel(&dir, "18-command.bin", 18, &cmd.encode_to_vec())?;
    Ok(())
}

fn gzip(text: &str) -> Result<Vec<u8>> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(text.as_bytes())?;
    Ok(e.finish()?)
}

const OBB_CSV: &str = "time_ns,tx_world_object,ty_world_object,tz_world_object,qw_world_object,qx_world_object,qy_world_object,qz_world_object,scale_x,scale_y,scale_z,name,instance,sem_id,prob\n\
1000,1,2,0.5,1,0,0,0,0.5,0.6,0.9,chair,7,3,0.9\n\
1000,-1,0.5,0.2,0.7071068,0,0,0.7071068,1,1,1,\"table, big\",8,5,1\n\
2000,1,2,0.5,1,0,0,0,0.5,0.6,0.9,chair,7,3,0.8\n";

const TRAJECTORY_CSV: &str = "graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,tz_world_device,qx_world_device,qy_world_device,qz_world_device,qw_world_device,gravity_x_world,gravity_y_world,gravity_z_world\n\
g,149202610,1686767222002923694,0.000292,-0.006403,0.01,0.1,0.2,0.3,0.9273618,0,0,-9.81\n\
g,149203610,1686767222003923694,0.001292,-0.005403,0.02,0.1,0.2,0.3,0.9273618,0,0,-9.81\n\
g,149204610,1686767222004923694,0.002292,-0.004403,0.03,0.1,0.2,0.3,0.9273618,0,0,-9.81\n";

const POINTS_CSV: &str = "uid,graph_uid,px_world,py_world,pz_world,inv_dist_std,dist_std\n\
25,g,-2.009920,-1.545991,-1.272240,0.004649,0.031433\n\
33,g,-2.011727,-1.592280,-1.280932,0.008103,0.066485\n\
34,g,0.5,0.25,1.5,0.001,0.002\n";

const OBSERVATIONS_CSV: &str = "uid,frame_tracking_timestamp_us,camera_serial,u,v\n\
25,149202610,0072510f1b2107010500001910150001,100.5,200.25\n\
34,149202610,0072510f1b2107010500001910150001,10,20\n\
34,149202610,0072510f1b2107010800000000000000,11,21\n\
25,149203610,0072510f1b2107010500001910150001,101,201\n";

const ADT_BOXES_CSV: &str = "object_uid,timestamp[ns],p_local_obj_xmin[m],p_local_obj_xmax[m],p_local_obj_ymin[m],p_local_obj_ymax[m],p_local_obj_zmin[m],p_local_obj_zmax[m]\n\
4885175544866890,-1,-0.021268121898174,0.02109894528985,-2.8991098588000005e-05,0.11419678479433099,-0.021358804777265,0.020813398063182997\n\
5066554293445225,1000,-0.03,0.03,-0.03,0.03,0,0.07\n";

const ADT_POSES_CSV: &str = "object_uid,timestamp[ns],t_wo_x[m],t_wo_y[m],t_wo_z[m],q_wo_w,q_wo_x,q_wo_y,q_wo_z\n\
4885175544866890,-1,2.0189145089252998,1.5131054305736003,-0.001297323245375,0.72332507116672,0.001098315803556,-0.0006018518573259999,-0.6905065335667699\n\
5066554293445225,1000,2.8550050258636004,1.5489364862441999,-1.9055820703506001,0.50001299895024,0.49767187749102004,0.50006515301496,0.5022395304787101\n";

const ADT_INSTANCES: &str = r#"{"4885175544866890": {"instance_name": "Hook_4", "category": "hook"}, "5066554293445225": {"category": "chair"}}"#;

const CALIBRATION_JSON: &str = r#"{"cameras": [{"label": "camera-rgb", "model": "linear", "params": [120, 120, 119.5, 119.5], "width": 240, "height": 240, "valid_radius": 0, "max_solid_angle": 0, "T_device_camera": {"q_wxyz": [1, 0, 0, 0], "t": [0, 0, 0]}, "image_folder": "rgb"}, {"label": "camera-slam-left", "model": "Fisheye624", "params": [150, 160, 120, 0.3, -0.1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], "width": 320, "height": 240, "T_device_camera": [1, 0, 0, 0, 0.1, 0, 0]}]}"#;

const ONLINE_JSONL: &str = r#"{"tracking_timestamp_us": 148502610, "CameraCalibrations": [{"Label": "camera-slam-left", "Projection": {"Name": "FisheyeRadTanThinPrism", "Params": [241.6, 316.6, 237.9, -0.02, 0.1, -0.07, 0.008, 0.03, -0.003, 0.0009, -0.0001, -0.0003, 0.0004, 0.0001, 0.00002]}, "T_Device_Camera": {"Translation": [0, 0, 0], "UnitQuaternion": [1, [0, 0, 0]]}, "SerialNumber": "0072510f1b2107010500001910150001"}, {"Label": "camera-et-left", "Projection": {"Name": "KannalaBrandtK3", "Params": [1]}}]}
{"tracking_timestamp_us": 148503610, "CameraCalibrations": [{"Label": "camera-rgb", "Projection": {"Name": "FisheyeRadTanThinPrism", "Params": [610.9, 715.1, 716.7, 0.4, -0.5, 0.1, 1.5, -2.2, 0.6, 0.0003, -0.0002, -0.0004, 0.0003, 0.0003, -0.00001]}, "T_Device_Camera": {"Translation": [-0.004, -0.011, -0.005], "UnitQuaternion": [0.8, [0.6, 0.0, 0.0]]}, "SerialNumber": "1WM093701M1276"}]}
"#;

const FACTORY_JSON: &str = r#"[{"label": "camera-rgb", "model": "Fisheye624", "params": [610.9, 715.1, 716.7, 0.4, -0.5, 0.1, 1.5, -2.2, 0.6, 0.0003, -0.0002, -0.0004, 0.0003, 0.0003, -0.00001], "q_device_camera_wxyz": [0.8, 0.6, 0.0, 0.0], "t_device_camera": [-0.004, -0.011, -0.005], "width": 1408, "height": 1408, "valid_radius": 707.5, "max_solid_angle": 1.0, "serial": "1WM"}, {"label": "camera-et-left", "model": "KannalaBrandtK3"}]"#;

const INSTANCE_CLASSES: &str = r#"{"7": "chair", "8": "table", "9": 3}"#;

const SCENE_LANGUAGE: &str = "make_wall, id=0, a_x=0, a_y=0, a_z=0, b_x=4, b_y=0, b_z=0, height=2.5, thickness=0.1\n\
make_door, id=1, wall0_id=0, position_x=1, position_y=0, position_z=1, width=0.9, height=2\n\
make_window, id=2, wall0_id=0, position_x=3, position_y=0, position_z=1.5, width=1, height=1\n\
make_bbox, id=7, class=chair, position_x=1.0, position_y=0.5, position_z=0.45, angle_z=1.5707963267948966, scale_x=0.5, scale_y=0.6, scale_z=0.9\n\
make_bbox, id=8, class=7, position_x=-1, position_y=1, position_z=0.5, angle_z=0, scale_x=1, scale_y=1, scale_z=1\n";

const PLY_ASCII: &str = "ply\nformat ascii 1.0\ncomment seed\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0 0 0 1 255 0 0\n1 0 0 0 0 1 0 255 0\n1 1 0 0 0 1 0 0 255\n0 1 0 0 0 1 9 9 9\n3 0 1 2\n4 0 1 2 3\n";

fn ply_binary(big: bool) -> Vec<u8> {
    let fmt = if big {
        "binary_big_endian"
    } else {
        "binary_little_endian"
    };
    let mut b = format!("ply\nformat {fmt} 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n").into_bytes();
    for v in [[0.0f64, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 2.5]] {
        for c in v {
            b.extend_from_slice(&if big {
                c.to_be_bytes()
            } else {
                c.to_le_bytes()
            });
        }
    }
    b.push(3);
    for i in [0u32, 1, 2] {
        b.extend_from_slice(&if big {
            i.to_be_bytes()
        } else {
            i.to_le_bytes()
        });
    }
    b
}

fn text_seeds(root: &Path) -> Result<()> {
    let csv = root.join("import_csv");
    put_sel(&csv, "0-obbs.csv", 0, OBB_CSV.as_bytes())?;
    put_sel(&csv, "1-trajectory.csv", 1, TRAJECTORY_CSV.as_bytes())?;
    put_sel(&csv, "2-points.csv", 2, POINTS_CSV.as_bytes())?;
    put_sel(&csv, "3-points.csv.gz", 3, &gzip(POINTS_CSV)?)?;
    put_sel(&csv, "4-observations.csv", 4, OBSERVATIONS_CSV.as_bytes())?;
    let adt = format!("{ADT_BOXES_CSV}\0{ADT_POSES_CSV}\0{ADT_INSTANCES}");
    put_sel(&csv, "5-adt.bin", 5, adt.as_bytes())?;

    let json = root.join("import_json");
    put_sel(&json, "0-calibration.json", 0, CALIBRATION_JSON.as_bytes())?;
    put_sel(&json, "1-online.jsonl", 1, ONLINE_JSONL.as_bytes())?;
    put_sel(&json, "2-online.jsonl.gz", 2, &gzip(ONLINE_JSONL)?)?;
    put_sel(&json, "3-instances.json", 3, INSTANCE_CLASSES.as_bytes())?;
    put_sel(&json, "4-factory.json", 4, FACTORY_JSON.as_bytes())?;

    let ase = root.join("import_scene_language");
    put(&ase, "scene.txt", SCENE_LANGUAGE.as_bytes())?;
    put(
        &ase,
        "scene-with-classes.bin",
        format!("{SCENE_LANGUAGE}\0{INSTANCE_CLASSES}").as_bytes(),
    )?;

    let ply = root.join("import_ply");
    put(&ply, "ascii.ply", PLY_ASCII.as_bytes())?;
    put(&ply, "binary-le.ply", &ply_binary(false))?;
    put(&ply, "binary-be.ply", &ply_binary(true))?;
    Ok(())
}

fn main() -> Result<()> {
    let root = std::env::args()
        .nth(1)
        .ok_or("usage: fuzz_seeds OUT_DIR (e.g. fuzz/seeds)")?;
    let root = Path::new(&root);
    mcap_seeds(root)?;
    proto_seeds(root)?;
    text_seeds(root)?;
    println!("seeds written to {}", root.display());
    Ok(())
}
