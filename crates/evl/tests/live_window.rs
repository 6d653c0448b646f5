//! The live path against the training path: a simulated scene imported into MCAP, its messages
//! decoded and pushed through a `SnippetWindow`, gives the snippet `SceneData` builds from the
//! scene folder (same images, poses, cameras and points), so the model sees on the bus what it
//! was trained on. Also: the window's refusals, and the voxel -> world box transform.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use candle_core::Tensor;
use egovox_evl::live::{
    LiveError, SnippetWindow, WindowConfig, decode_frame, grid_spec, voxel_grid, world_boxes,
};
use egovox_evl::net3d::{DecodeConfig, voxel_to_obbs};
use egovox_evl::snippet::VoxelGrid;
use egovox_geom::Stream;
use egovox_import::{ImportOptions, import_ase};
use egovox_proto::v1;
use egovox_recording::RecordingReader;
use egovox_sim::{SimConfig, simulate};
use egovox_train::data::{SceneData, SnippetOptions};
use nalgebra::Vector3;

const SEED: u64 = 8;

/// Scene folder and its MCAP import, made once per test process in its own folder.
fn fixture() -> &'static (PathBuf, PathBuf) {
    static F: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    F.get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("evl_live_{SEED}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let scene = root.join("scene");
        let mut cfg = SimConfig::new(SEED, 2.0);
        cfg.threads = 2;
        simulate(&cfg, &scene).expect("simulate");
        let mcap = root.join("scene.mcap");
        import_ase(&scene, &mcap, &ImportOptions::default()).expect("import");
        (scene, mcap)
    })
}

fn stream_of(name: &str) -> Option<Stream> {
    Stream::ALL.into_iter().find(|s| s.name() == name)
}

/// Feeds every message up to and including the RGB frame `rgb_index` into a window.
fn window_until(mcap: &Path, rgb_index: usize, streams: &[Stream]) -> SnippetWindow {
    let reader = RecordingReader::open(mcap).expect("open mcap");
    let mut w = SnippetWindow::new(WindowConfig::new(streams.to_vec(), 10)).expect("window");
    let mut rgb_seen = 0;
    let mut pending_points: Vec<v1::PointObservations> = Vec::new();
    for m in reader.messages() {
        let m = m.expect("message");
        if m.topic.as_ref() == "sensor/points" {
            pending_points.push(m.decode().expect("points"));
            continue;
        }
        let Some(stream) = m
            .topic
            .strip_prefix("sensor/")
            .and_then(|t| t.strip_suffix("/frame"))
            .and_then(stream_of)
        else {
            continue;
        };
        if stream == Stream::Rgb && rgb_seen > rgb_index {
            break;
        }
        if !streams.contains(&stream) {
            continue;
        }
        let msg: v1::CameraFrame = m.decode().expect("frame");
        w.push_frame(stream, decode_frame(&msg, stream).expect("decode"))
            .expect("push frame");
        if stream == Stream::Rgb {
            rgb_seen += 1;
        }
    }
    for p in pending_points {
        let t = p.header.as_ref().unwrap().stamp_ns;
        let xyz: Vec<[f32; 3]> = p
            .xyz_world
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        // only the observations up to the window's newest frame
        if w.latest_time_ns().is_some_and(|last| t <= last) {
            w.push_points(t, &xyz, &p.inv_dist_std, &p.uid)
                .expect("push points");
        }
    }
    w
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

#[test]
fn live_snippet_equals_the_folder_snippet() {
    let (scene_dir, mcap) = fixture();
    let streams = [Stream::Rgb, Stream::SlamLeft, Stream::SlamRight];
    let end = 15;
    let live = window_until(mcap, end, &streams)
        .snippet()
        .expect("snippet");
    let scene = SceneData::open(scene_dir).expect("scene");
    let folder = scene
        .snippet_with(
            end,
            &SnippetOptions {
                t_frames: 10,
                streams: streams.to_vec(),
                load_depth: false,
                ..SnippetOptions::default()
            },
        )
        .expect("folder snippet");

    // images: the importer keeps the encoded bytes, so decoding gives the same pixels
    for s in streams {
        let (a, b) = (live.stream(s).unwrap(), folder.stream(s).unwrap());
        assert_eq!(a.images.dims(), b.images.dims(), "{}", s.name());
        assert_eq!(
            max_abs_diff(&a.images, &b.images),
            0.0,
            "{} pixels",
            s.name()
        );
        assert_eq!(a.cams.len(), b.cams.len());
        for (ca, cb) in a.cams.iter().zip(&b.cams) {
            assert_eq!(ca.f, cb.f);
            assert_eq!(ca.c, cb.c);
            assert_eq!(ca.dist, cb.dist);
            assert!((ca.t_camera_rig.t - cb.t_camera_rig.t).norm() < 1e-9);
        }
    }
    // poses: the world poses of every frame (the importer writes f64 quaternions)
    let (pa, pb) = (live.ts_world_rig(), folder.ts_world_rig());
    assert_eq!(pa.len(), 10);
    for (a, b) in pa.iter().zip(&pb) {
        assert!((a.t - b.t).norm() < 1e-6, "{:?} vs {:?}", a.t, b.t);
        assert!((a.r - b.r).abs().max() < 1e-6);
    }
    // points: the same points per frame in the same order
    assert_eq!(live.points_world.len(), folder.points_world.len());
    let total: usize = folder.points_world.iter().map(Vec::len).sum();
    assert!(total > 100, "the fixture observes points ({total})");
    for (k, (a, b)) in live
        .points_world
        .iter()
        .zip(&folder.points_world)
        .enumerate()
    {
        assert_eq!(a.len(), b.len(), "points of frame {k}");
        for (p, q) in a.iter().zip(b) {
            for c in 0..3 {
                assert!((p[c] - q[c]).abs() < 1e-5, "frame {k}: {p:?} vs {q:?}");
            }
        }
    }
    // the grid anchored on the live snippet is the training grid
    let cfg = egovox_evl::config::EvlConfig::builtin("cpu").unwrap();
    let ga = VoxelGrid::for_snippet(&live, &cfg.lifter).unwrap();
    let gb = VoxelGrid::for_snippet(&folder, &cfg.lifter).unwrap();
    assert!((ga.t_world_voxel.t - gb.t_world_voxel.t).norm() < 1e-6);
    assert!((ga.t_world_voxel.r - gb.t_world_voxel.r).abs().max() < 1e-6);
}

#[test]
fn window_refuses_bad_frames_and_keeps_what_it_had() {
    let (_, mcap) = fixture();
    let mut w = window_until(mcap, 9, &[Stream::Rgb]);
    let before = w.snippet().expect("ten frames").times_ns;
    let reader = RecordingReader::open(mcap).unwrap();
    let first: v1::CameraFrame = reader
        .messages()
        .map(|m| m.unwrap())
        .find(|m| m.topic.as_ref() == "sensor/rgb/frame")
        .unwrap()
        .decode()
        .unwrap();
    // back in time
    let old = decode_frame(&first, Stream::Rgb).unwrap();
    assert!(matches!(
        w.push_frame(Stream::Rgb, old.clone()),
        Err(LiveError::NotMonotonic { .. })
    ));
    // truncated image bytes
    let mut broken = first.clone();
    if let Some(img) = broken.image.as_mut() {
        img.data.truncate(img.data.len() / 3);
    }
    assert!(decode_frame(&broken, Stream::Rgb).is_err());
    // calibration with the wrong parameter count
    let mut badcal = first.clone();
    if let Some(c) = badcal.calibration.as_mut() {
        c.params.truncate(7);
    }
    assert!(decode_frame(&badcal, Stream::Rgb).is_err());
    // NaN pixels never come from decoding, but a hand-made frame is checked too
    let mut nan = old;
    nan.time_ns = i64::MAX;
    nan.planes[0] = f32::NAN;
    assert!(w.push_frame(Stream::Rgb, nan).is_err());
    // a stream the window does not keep
    assert!(matches!(
        w.push_frame(
            Stream::SlamLeft,
            decode_frame(&first, Stream::SlamLeft).unwrap()
        ),
        Err(LiveError::UnknownStream(_) | LiveError::BadFrame { .. })
    ));
    // points going back in time
    let t0 = before[0];
    w.push_points(t0 + 1, &[[0.0, 0.0, 1.0]], &[], &[]).ok();
    assert!(w.push_points(t0, &[[0.0, 0.0, 1.0]], &[], &[]).is_err());
    assert!(
        w.push_points(i64::MAX - 1, &[[0.0, 0.0, 1.0]], &[0.1, 0.2], &[])
            .is_err()
    );
    assert_eq!(
        w.snippet().unwrap().times_ns,
        before,
        "the window kept its frames"
    );
}

#[test]
fn grid_round_trips_and_boxes_move_into_the_world() {
    let (scene_dir, _) = fixture();
    let scene = SceneData::open(scene_dir).unwrap();
    let snip = scene.snippet(9, 10, &[Stream::Rgb]).unwrap();
    let cfg = egovox_evl::config::EvlConfig::builtin("cpu").unwrap();
    let grid = VoxelGrid::for_snippet(&snip, &cfg.lifter).unwrap();
    let back = voxel_grid(&grid_spec(&grid).unwrap());
    assert_eq!(back.dims_dhw, grid.dims_dhw);
    assert_eq!(back.extent, grid.extent);
    assert!((back.t_world_voxel.t - grid.t_world_voxel.t).norm() < 1e-12);
    assert!((back.t_world_voxel.r - grid.t_world_voxel.r).abs().max() < 1e-9);

    // one confident voxel with a known box: centre = voxel centre - offset, in the voxel frame
    let [d, h, w] = grid.dims_dhw;
    let n = d * h * w;
    let (vd, vh, vw) = (3usize, 20usize, 9usize);
    let idx = vd * h * w + vh * w + vw;
    let mut cent = vec![0f32; n];
    cent[idx] = 0.9;
    let mut bbox = vec![0f32; 7 * n];
    let vals = [0.5f32, 0.4, 0.8, 0.05, -0.02, 0.03, 0.3];
    for (c, v) in vals.iter().enumerate() {
        bbox[c * n + idx] = *v;
    }
    let k = 29;
    let mut clas = vec![0f32; k * n];
    clas[7 * n + idx] = 1.0;
    let dev = candle_core::Device::Cpu;
    let dets = voxel_to_obbs(
        &Tensor::from_vec(cent, (1, 1, d, h, w), &dev).unwrap(),
        &Tensor::from_vec(bbox, (1, 7, d, h, w), &dev).unwrap(),
        &Tensor::from_vec(clas, (1, k, d, h, w), &dev).unwrap(),
        &DecodeConfig::evl(grid.extent, cfg.voxel_m()),
    )
    .unwrap();
    let boxes = world_boxes(&dets[0], &grid);
    assert_eq!(boxes.len(), 1);
    let b = &boxes[0];
    assert_eq!(b.class_id, 7);
    assert!((b.prob - 0.9).abs() < 1e-6);
    let vm = cfg.voxel_m();
    let e = grid.extent;
    let centre_voxel = Vector3::new(
        e[0] + (vw as f64 + 0.5) * vm - 0.05,
        e[2] + (vh as f64 + 0.5) * vm + 0.02,
        e[4] + (vd as f64 + 0.5) * vm - 0.03,
    );
    let expect = grid.t_world_voxel.transform(&centre_voxel);
    let got = b.obb.t_world_object.translation.vector;
    assert!((got - expect).norm() < 1e-5, "{got:?} vs {expect:?}");
    assert!((b.obb.size - Vector3::new(0.5, 0.4, 0.8)).norm() < 1e-6);
    // the box x axis is the voxel x axis turned by the yaw about voxel z
    let x_world = b.obb.t_world_object.rotation * Vector3::x();
    let x_expect = grid.t_world_voxel.r * Vector3::new(0.3f64.cos(), 0.3f64.sin(), 0.0);
    assert!((x_world - x_expect).norm() < 1e-5);
}

/// The lifter node's cached path: snippets one frame apart (the reference's 0.1 s stride) lifted
/// with one feature cache give exactly the volumes of lifting each snippet on its own, while
/// the encoder runs on each frame once.
#[test]
fn cached_encoder_features_give_the_same_volumes() {
    use egovox_evl::cpu::InputAblation;
    use egovox_evl::feature_cache::FrameFeatureCache;
    use egovox_evl::model::{EvlModel, ModelFiles};

    let (scene_dir, _) = fixture();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = EvlModel::load(&ModelFiles {
        config: root.join("crates/evl/configs/cpu.json"),
        weights: root.join("models/evl-cpu.safetensors"),
        backbone: None,
    })
    .expect("the shipped cpu model");
    let scene = SceneData::open(scene_dir).expect("scene");
    let options = SnippetOptions {
        t_frames: 10,
        streams: vec![Stream::Rgb, Stream::SlamLeft, Stream::SlamRight],
        load_depth: false,
        ..SnippetOptions::default()
    };
    let mut cache = FrameFeatureCache::new(20);
    let ends = 9..16;
    for end in ends.clone() {
        let snippet = scene.snippet_with(end, &options).expect("snippet");
        let grid = VoxelGrid::for_snippet(&snippet, &model.cfg().lifter).expect("grid");
        let plain = model
            .lift_volume(&snippet, &grid, InputAblation::default())
            .expect("lift");
        let cached = model
            .lift_volume_cached(&snippet, &grid, InputAblation::default(), &mut cache)
            .expect("cached lift");
        let (a, b): (Vec<f32>, Vec<f32>) = (
            plain.volume.flatten_all().unwrap().to_vec1().unwrap(),
            cached.volume.flatten_all().unwrap().to_vec1().unwrap(),
        );
        assert_eq!(a.len(), b.len());
        let same = a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(
            same,
            "snippet ending at frame {end}: max |d| {}",
            max_abs_diff(&plain.volume, &cached.volume)
        );
        assert_eq!(max_abs_diff(&plain.counts, &cached.counts), 0.0, "counts");
    }
    // The cpu model encodes RGB only: 10 frames for the first snippet, then 1 new frame per
    // snippet, the other 9 reused.
    let n = ends.len() as u64;
    assert_eq!(cache.misses, 10 + (n - 1));
    assert_eq!(cache.hits, 9 * (n - 1));
}
