//! The cpu EVL model and its training on a simulated scene: forward shapes and activations,
//! strict safetensors round trips, gradients of the losses against finite differences,
//! overfitting one snippet, and deterministic resume. `measure_default_cpu_model` (ignored)
//! prints per-stage timings of the default `cpu` config.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use egovox_evl::config::{Aggregation, EncoderConfig, EvlConfig};
use egovox_evl::cpu::{CpuEvl, CpuEvlError};
use egovox_sim::{SimConfig, simulate};
use egovox_train::data::{SceneData, SnippetOptions, Stream};
use egovox_train::train::{
    CheckpointPaths, LossConfig, LossWeights, Sample, TrainConfig, Trainer, TrainingData,
    compute_losses,
};

const SEED: u64 = 8;
const END_FRAME: usize = 19;

/// The scene (`.../evl_cpu_8/scene_000`), simulated once and shared by all test processes and
/// runs: each process simulates into its own folder and renames it into place, so the shared
/// folder is only ever seen complete (a process that loses the race uses the winner's copy).
fn scene_dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("evl_cpu_{SEED}"));
        let dir = root.join("scene_000");
        if dir.join("trajectory.csv").exists() {
            return dir;
        }
        std::fs::create_dir_all(&root).expect("fixture root");
        let tmp = root.join(format!("tmp_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let mut cfg = SimConfig::new(SEED, 2.0);
        cfg.threads = 2;
        simulate(&cfg, &tmp).expect("simulate the fixture scene");
        if std::fs::rename(&tmp, &dir).is_err() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        dir
    })
}

/// 16^3 grid, F = 8, mean + std over RGB and the left SLAM camera.
fn tiny() -> EvlConfig {
    let mut cfg = EvlConfig::builtin("cpu").expect("cpu config");
    cfg.name = "tiny".into();
    if let EncoderConfig::SmallCnn(c) = &mut cfg.encoder {
        c.channels = vec![8, 8, 8];
        c.out_dim = 8;
    }
    cfg.lifter.voxel_size_dhw = [16, 16, 16];
    cfg.lifter.free_space_samples = 4;
    cfg.neck.widths = vec![8, 12, 16];
    cfg.neck.out_dim = 8;
    cfg.heads.hidden_dim = 8;
    cfg.aggregation = Aggregation::MeanStd;
    cfg.streams = vec![Stream::Rgb, Stream::SlamLeft];
    cfg.validate().expect("tiny config");
    cfg
}

fn train_cfg(steps: usize) -> TrainConfig {
    TrainConfig {
        steps,
        base_lr: 5e-3,
        warmup_steps: 0,
        t_frames: 4,
        max_points_per_frame: 2000,
        checkpoint_every: 0,
        augment: false,
        seed: 3,
        ..TrainConfig::default()
    }
}

fn sample(trainer: &Trainer) -> Sample {
    let scene = SceneData::open(scene_dir()).expect("open scene");
    let opts = SnippetOptions {
        t_frames: trainer.cfg.t_frames,
        streams: trainer.model.streams(),
        max_points_per_frame: trainer.cfg.max_points_per_frame,
        load_depth: true,
    };
    trainer
        .sample_at(&scene, 0, END_FRAME, &opts, 0)
        .expect("sample")
}

fn vec1(t: &Tensor) -> Vec<f32> {
    t.flatten_all()
        .unwrap()
        .to_dtype(DType::F32)
        .unwrap()
        .to_vec1()
        .unwrap()
}

fn params(model: &CpuEvl) -> Vec<(String, Vec<f32>)> {
    model
        .named_vars()
        .into_iter()
        .map(|(k, v)| (k, vec1(v.as_tensor())))
        .collect()
}

#[test]
fn configs_keep_their_meaning_with_the_new_fields() {
    // released configs: mean over RGB only, so the neck input is unchanged
    let lite = EvlConfig::builtin("lite").unwrap();
    assert_eq!(lite.aggregation, Aggregation::Mean);
    assert_eq!(lite.streams, vec![Stream::Rgb]);
    assert_eq!(lite.neck_input_dim(), 34);
    let cpu = EvlConfig::builtin("cpu").unwrap();
    assert_eq!(cpu.aggregation, Aggregation::MeanStd);
    assert_eq!(cpu.neck_input_dim(), 2 * 16 + 2);
    let mut bad = cpu.clone();
    bad.streams = vec![Stream::SlamLeft, Stream::Rgb];
    let err = bad.validate().expect_err("the grid is anchored at RGB");
    assert!(err.to_string().contains("must start with `rgb`"), "{err}");
    // the DINOv2 configs are not cpu models
    let err = CpuEvl::new(&lite, 0).err().expect("not a small_cnn config");
    assert!(err.to_string().contains("small_cnn"), "{err}");
}

#[test]
fn forward_shapes_activations_and_decoding() {
    let cfg = tiny();
    let trainer = Trainer::new(CpuEvl::new(&cfg, 1).unwrap(), train_cfg(1)).unwrap();
    let s = sample(&trainer);
    let model = &trainer.model;
    let out = model.forward(&s.snippet, &s.grid).expect("forward");
    assert_eq!(out.volume.dims(), &[1, 2 * 8 + 2, 16, 16, 16]);
    let h = &out.heads;
    assert_eq!(h.occ_pr.dims(), &[1, 1, 16, 16, 16]);
    assert_eq!(h.cent_pr.dims(), &[1, 1, 16, 16, 16]);
    assert_eq!(h.bbox_pr.dims(), &[1, 7, 16, 16, 16]);
    assert_eq!(h.clas_pr.dims(), &[1, 29, 16, 16, 16]);
    // counts: at most T frames x 2 streams, and some voxels are seen by both streams
    let counts = vec1(&out.counts);
    let max = counts.iter().cloned().fold(0.0, f32::max);
    assert!(max > 4.0 && max <= 8.0, "max count {max}");
    // the std channels are >= sqrt(eps); the point mask marks some voxels
    let std = vec1(&out.volume.narrow(1, 8, 8).unwrap());
    assert!(std.iter().all(|v| *v >= 0.0099), "std below its floor");
    let pm = vec1(&out.volume.narrow(1, 16, 1).unwrap());
    assert!(pm.contains(&1.0) && pm.iter().all(|v| *v == 0.0 || *v == 1.0));
    // released activations: centerness bias -5, sizes in [0.1, 6], yaw within 1.6
    let cent = vec1(&h.cent_pr);
    let mean_cent = cent.iter().sum::<f32>() / cent.len() as f32;
    assert!(
        mean_cent < 0.05,
        "centerness starts near sigmoid(-5): {mean_cent}"
    );
    let b = vec1(&h.bbox_pr.narrow(1, 0, 3).unwrap());
    assert!(b.iter().all(|v| (0.1..=6.0).contains(v)));
    let yaw = vec1(&h.bbox_pr.narrow(1, 6, 1).unwrap());
    assert!(yaw.iter().all(|v| v.abs() <= 1.6));
    let cls_sum = vec1(&h.clas_pr.sum(1).unwrap());
    assert!(cls_sum.iter().all(|v| (v - 1.0).abs() < 1e-4));
    let (nms, dets) = model.decode(h).expect("decode");
    assert_eq!(nms.dims(), &[1, 1, 16, 16, 16]);
    assert_eq!(dets.len(), 1);
    // an untrained model is below the 0.2 threshold everywhere
    assert_eq!(dets[0].num_valid(), 0);

    // The inference lifting (sums drawn sample by sample, no graph) gives the training path's
    // volume: the same seed builds the same weights, and both streams are summed.
    let mut inference = CpuEvl::new(&cfg, 1).unwrap();
    inference.set_inference(true);
    let lifted = inference
        .lift_volume(&s.snippet, &s.grid, Default::default())
        .expect("inference lift");
    assert_eq!(vec1(&lifted.counts), counts);
    let (a, b) = (vec1(&lifted.volume), vec1(&out.volume));
    assert_eq!(a.len(), b.len());
    let err = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max);
    assert!(err < 1e-4, "inference lift differs by {err}");
}

#[test]
fn save_load_round_trip_and_strict_keys() {
    let cfg = tiny();
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("evl_cpu_io_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let a = CpuEvl::new(&cfg, 1).unwrap();
    let b = CpuEvl::new(&cfg, 2).unwrap();
    assert_ne!(
        params(&a),
        params(&b),
        "different seeds give different weights"
    );
    assert_eq!(
        params(&a),
        params(&CpuEvl::new(&cfg, 1).unwrap()),
        "init is deterministic"
    );
    let path = dir.join("a.safetensors");
    a.save(&path).unwrap();
    b.load(&path).unwrap();
    assert_eq!(params(&a), params(&b));

    // a model without SLAM streams has no grey stem: loading its file must name that key
    let mut rgb_only = cfg.clone();
    rgb_only.streams = vec![Stream::Rgb];
    let c = CpuEvl::new(&rgb_only, 1).unwrap();
    let c_path = dir.join("c.safetensors");
    c.save(&c_path).unwrap();
    let before = params(&b);
    let err = b.load(&c_path).expect_err("missing key");
    let msg = err.to_string();
    assert!(
        matches!(&err, CpuEvlError::Checkpoint { key, .. } if key == "encoder.stem_grey.weight"),
        "{msg}"
    );
    assert!(
        msg.contains("missing") && msg.contains("c.safetensors"),
        "{msg}"
    );
    assert_eq!(params(&b), before, "a failed load changes nothing");

    // ... and loading the full file into the RGB-only model names it as unexpected
    let err = c.load(&path).expect_err("unexpected key");
    assert!(
        err.to_string()
            .contains("`encoder.stem_grey.weight`: not a parameter"),
        "{err}"
    );

    // a shape mismatch names the first mismatched key
    let mut wide = cfg.clone();
    wide.heads.hidden_dim = 16;
    let err = CpuEvl::new(&wide, 1)
        .unwrap()
        .load(&path)
        .expect_err("shape");
    assert!(
        matches!(&err, CpuEvlError::Checkpoint { key, .. } if key == "bbox_head.conv1.bias"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The loss of `trainer`'s model on `s` with only `weights` active.
fn loss_with(trainer: &Trainer, s: &Sample, weights: LossWeights) -> f64 {
    let out = trainer.model.forward(&s.snippet, &s.grid).unwrap();
    let cfg = LossConfig {
        weights,
        ..LossConfig::default()
    };
    f64::from(
        compute_losses(&out.heads, &s.targets, &cfg)
            .unwrap()
            .total
            .to_scalar::<f32>()
            .unwrap(),
    )
}

#[test]
fn loss_gradients_match_finite_differences() {
    let cfg = tiny();
    let trainer = Trainer::new(CpuEvl::new(&cfg, 5).unwrap(), train_cfg(1)).unwrap();
    let s = sample(&trainer);
    assert!(
        vec1(&s.targets.box_mask).iter().any(|v| *v > 0.0),
        "the snippet has box targets"
    );
    let zero = LossWeights {
        occupancy: 0.0,
        tv: 0.0,
        centerness: 0.0,
        class: 0.0,
        iou: 0.0,
        box_l1: 0.0,
    };
    // (term, parameter, element indices, relative tolerance); the box IoU is piecewise smooth
    // (overlaps clamp at 0, the faces switch at max/min), so a finite step crosses kinks at
    // some voxels and its tolerance is wider.
    let cases: [(LossWeights, &str, &[usize], f64); 4] = [
        (
            LossWeights {
                centerness: 1.0,
                ..zero
            },
            "cent_head.conv2.bias",
            &[0],
            0.01,
        ),
        (
            LossWeights {
                centerness: 1.0,
                ..zero
            },
            "cent_head.conv2.weight",
            &[0, 3],
            0.01,
        ),
        (
            LossWeights { iou: 1.0, ..zero },
            "bbox_head.conv2.bias",
            &[0, 1, 2, 3, 4],
            0.06,
        ),
        (
            LossWeights {
                occupancy: 1.0,
                tv: 1.0,
                ..zero
            },
            "occ_head.conv2.bias",
            &[0],
            0.01,
        ),
    ];
    let vars: HashMap<String, candle_core::Var> = trainer.model.named_vars().into_iter().collect();
    for (weights, name, elems, tol) in cases {
        let var = &vars[name];
        let out = trainer.model.forward(&s.snippet, &s.grid).unwrap();
        let lc = LossConfig {
            weights,
            ..LossConfig::default()
        };
        let grads = compute_losses(&out.heads, &s.targets, &lc)
            .unwrap()
            .total
            .backward()
            .unwrap();
        let analytic = vec1(grads.get(var).expect("gradient"));
        let orig = var.as_tensor().copy().unwrap();
        let base = vec1(&orig);
        for &i in elems {
            let eps = 1e-2f32;
            let eval = |d: f32| {
                let mut v = base.clone();
                v[i] += d;
                var.set(&Tensor::from_vec(v, orig.shape(), &Device::Cpu).unwrap())
                    .unwrap();
                loss_with(&trainer, &s, weights)
            };
            let numeric = (eval(eps) - eval(-eps)) / (2.0 * f64::from(eps));
            var.set(&orig).unwrap();
            let a = f64::from(analytic[i]);
            let err = (a - numeric).abs() / numeric.abs().max(1e-4);
            println!("{name}[{i}]: analytic {a:.6e} numeric {numeric:.6e} rel err {err:.3e}");
            assert!(err < tol, "{name}[{i}]: analytic {a} vs numeric {numeric}");
        }
    }
}

#[test]
fn loss_decreases_when_overfitting_one_snippet() {
    let cfg = tiny();
    let mut trainer = Trainer::new(CpuEvl::new(&cfg, 7).unwrap(), train_cfg(20)).unwrap();
    let s = sample(&trainer);
    let mut totals = Vec::new();
    let t = Instant::now();
    for _ in 0..20 {
        let r = trainer.train_step(&s).expect("step");
        assert!(r.grad_norm.is_finite());
        totals.push(r.terms.total);
    }
    println!("20 steps in {:.2} s: {totals:?}", t.elapsed().as_secs_f64());
    let first = totals[0];
    let last = totals[totals.len() - 1];
    assert!(last < 0.5 * first, "loss {first} -> {last}");
    let h = trainer.history.last().unwrap();
    assert!(h.centerness < trainer.history[0].centerness);
    assert!(h.occupancy < trainer.history[0].occupancy);
}

#[test]
fn resumed_training_equals_uninterrupted_training() {
    let cfg = tiny();
    let scene_root = scene_dir().parent().unwrap().to_path_buf();
    let data = TrainingData::open(&scene_root).expect("scenes");
    let mut tc = train_cfg(4);
    tc.augment = true;
    let out_dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("evl_cpu_resume_{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).unwrap();

    let mut full = Trainer::new(CpuEvl::new(&cfg, 9).unwrap(), tc.clone()).unwrap();
    let paths_full = CheckpointPaths::new(&out_dir.join("full.safetensors"));
    full.run(&data, &paths_full, false).expect("run");

    let paths = CheckpointPaths::new(&out_dir.join("half.safetensors"));
    let mut first = Trainer::new(CpuEvl::new(&cfg, 9).unwrap(), tc.clone()).unwrap();
    first
        .run_until(&data, &paths, 2, false)
        .expect("first half");
    let mut second = Trainer::new(CpuEvl::new(&cfg, 9).unwrap(), tc).unwrap();
    second.resume(&paths).expect("resume");
    assert_eq!(second.step, 2);
    second.run(&data, &paths, false).expect("second half");

    assert_eq!(full.history, second.history);
    assert_eq!(params(&full.model), params(&second.model));
    assert!(paths.loss_png.exists() && paths.model.exists());
    let png = image::open(&paths.loss_png).expect("loss curve");
    assert_eq!((png.width(), png.height()), (900, 600));
    let _ = std::fs::remove_dir_all(&out_dir);
}

/// `--no-points` / `--no-free-space` reach the training forward pass (the step's losses equal
/// those of the ablated forward, and differ from the full model's), and a checkpoint refuses to
/// resume under another ablation.
#[test]
fn ablated_training_uses_the_ablated_forward_and_keeps_it_on_resume() {
    use egovox_evl::cpu::InputAblation;
    let cfg = tiny();
    let scene_root = scene_dir().parent().unwrap().to_path_buf();
    let data = TrainingData::open(&scene_root).expect("scenes");
    let no_points = InputAblation {
        no_points: true,
        no_free_space: false,
    };
    let mut tc = train_cfg(2);
    tc.ablation = no_points;
    let mut ablated = Trainer::new(CpuEvl::new(&cfg, 9).unwrap(), tc.clone()).unwrap();
    let s = sample(&ablated);
    let expect = {
        let fwd = ablated
            .model
            .forward_ablated(&s.snippet, &s.grid, no_points)
            .unwrap();
        compute_losses(&fwd.heads, &s.targets, &tc.loss)
            .unwrap()
            .terms()
            .unwrap()
    };
    let full = {
        let fwd = ablated.model.forward(&s.snippet, &s.grid).unwrap();
        compute_losses(&fwd.heads, &s.targets, &tc.loss)
            .unwrap()
            .terms()
            .unwrap()
    };
    let got = ablated.train_step(&s).expect("step").terms;
    assert_eq!(got, expect);
    assert_ne!(got.total, full.total, "the point mask changes the loss");

    let out_dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("evl_cpu_ablation_{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).unwrap();
    let paths = CheckpointPaths::new(&out_dir.join("abl.safetensors"));
    let mut first = Trainer::new(CpuEvl::new(&cfg, 9).unwrap(), tc.clone()).unwrap();
    first.run_until(&data, &paths, 1, false).expect("one step");
    let mut same = Trainer::new(CpuEvl::new(&cfg, 9).unwrap(), tc.clone()).unwrap();
    same.resume(&paths).expect("same ablation resumes");
    tc.ablation = InputAblation::default();
    let mut other = Trainer::new(CpuEvl::new(&cfg, 9).unwrap(), tc).unwrap();
    let e = other.resume(&paths).unwrap_err().to_string();
    assert!(e.contains("no_points: true"), "{e}");
    let _ = std::fs::remove_dir_all(&out_dir);
}

/// Per-stage wall times of the default `cpu` config (release: `cargo test --release -p
/// egovox-evl --test cpu_model -- --ignored --nocapture`).
#[test]
#[ignore]
fn measure_default_cpu_model() {
    let rgb = EvlConfig::builtin("cpu").unwrap();
    let mut all = rgb.clone();
    all.streams = vec![Stream::Rgb, Stream::SlamLeft, Stream::SlamRight];
    for cfg in [rgb, all] {
        measure(&cfg);
    }
}

fn measure(cfg: &EvlConfig) {
    let tc = TrainConfig {
        augment: false,
        steps: 10,
        ..TrainConfig::default()
    };
    let mut trainer = Trainer::new(CpuEvl::new(cfg, 1).unwrap(), tc).unwrap();
    println!(
        "cpu model, streams {:?}, grid {:?}: {} parameters, {} rayon threads",
        cfg.streams,
        cfg.lifter.voxel_size_dhw,
        trainer.model.num_parameters(),
        rayon::current_num_threads()
    );
    let s = sample(&trainer);
    for stream in [Stream::Rgb, Stream::SlamLeft, Stream::SlamRight] {
        if let Some(st) = s.snippet.stream(stream) {
            println!("  {}: {:?}", stream.name(), st.images.dims());
        }
    }
    for rep in 0..3 {
        let t = Instant::now();
        let out = trainer.model.forward(&s.snippet, &s.grid).unwrap();
        let fwd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (_, dets) = trainer.model.decode(&out.heads).unwrap();
        let dec = t.elapsed().as_secs_f64();
        let st = out.times;
        println!(
            "  forward #{rep}: encode {:.1} ms, lift {:.1} ms, masks {:.1} ms, 3D net {:.1} ms, \
             heads {:.1} ms, decode {:.1} ms; total {:.1} ms ({} boxes)",
            st.encode * 1e3,
            st.lift * 1e3,
            st.masks * 1e3,
            st.net3d * 1e3,
            st.heads * 1e3,
            dec * 1e3,
            (fwd + dec) * 1e3,
            dets[0].num_valid()
        );
    }
    for rep in 0..2 {
        let t = Instant::now();
        let r = trainer.train_step(&s).unwrap();
        println!(
            "  train step #{rep}: {:.1} ms (loss {:.4})",
            t.elapsed().as_secs_f64() * 1e3,
            r.terms.total
        );
    }
    let data = TrainingData::open(scene_dir().parent().unwrap()).unwrap();
    let t = Instant::now();
    let _ = trainer.sample(&data, 0).unwrap();
    println!(
        "  sample (snippet load + targets): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
}
