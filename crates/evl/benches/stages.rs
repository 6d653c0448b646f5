//! Per-stage wall times and GFLOP/s of the EVL `cpu`, `lite` and `release` models on one snippet.
//!
//! Input: 10 frames of 240x240 RGB (cameras, poses and semi-dense points) of a simulated scene,
//! batch 1. `cpu` runs `CpuEvl` (trained weights from `models/evl-cpu.safetensors` when present,
//! else its seeded init) with both heads; `lite` and `release` chain the released modules
//! (DINOv2 ViT-B/14, DPT, lifter, masks, inverted-bottleneck FPN neck, fused heads, decoding) of
//! their builtin configs with rule-built weights (`weights::rule_tensor`), which change neither
//! the FLOPs nor the times of the dense stages. Each stage: median, min and max of N timed runs after one warm-up run. FLOPs come
//! from `egovox_evl::flops` (2 per multiply-add; elementwise ops not counted).
//!
//! Usage: `cargo bench -p egovox-evl --bench stages -- [--stage-reps N] [--cpu-reps N]
//! [--lite-reps N] [--release-reps N] [--only cpu|lite|release]`; `EGOVOX_STAGE_REPS=N` is the
//! same as `--stage-reps N` (default: 9 runs for cpu, 3 for lite, 1 for release). `release`
//! (96^3 grid, a 2.3 GB per-frame lifted volume, about a minute a run on two cores) runs only
//! when asked for (`--only release` or `--release-reps N`). Cargo's own `--bench` argument is
//! ignored.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::VarBuilder;
use candle_nn::var_builder::SimpleBackend;
use egovox_evl::config::{EncoderConfig, EvlConfig, UpsamplerConfig};
use egovox_evl::cpu::CpuEvl;
use egovox_evl::dpt::Dpt;
use egovox_evl::flops;
use egovox_evl::lifter::{Lifter, LifterInput};
use egovox_evl::net3d::{Evl3d, NECK_WIDTHS, Net3dConfig, simple_nms3d, voxel_to_obbs};
use egovox_evl::snippet::{Snippet, VoxelGrid};
use egovox_evl::vit::DinoV2;
use egovox_evl::weights::rule_tensor;
use egovox_geom::PoseTw;
use egovox_geom::Stream;
use egovox_train::data::{SceneData, SnippetOptions};

const SCENE_SEED: u64 = 8;
const FRAMES: usize = 10;
/// The snippet's last frame (the scene has 20).
const END_FRAME: usize = 19;

struct Opts {
    cpu_reps: usize,
    lite_reps: usize,
    /// Runs of `release`; None: not run unless `--only release`.
    release_reps: Option<usize>,
    only: Option<String>,
}

fn parse_opts() -> Result<Opts> {
    let mut opts = Opts {
        cpu_reps: 9,
        lite_reps: 3,
        release_reps: None,
        only: None,
    };
    if let Ok(v) = std::env::var("EGOVOX_STAGE_REPS") {
        let n = v.parse().context("EGOVOX_STAGE_REPS must be a count")?;
        (opts.cpu_reps, opts.lite_reps) = (n, n);
    }
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut count = || -> Result<usize> {
            let v = it.next().with_context(|| format!("{a} needs a value"))?;
            v.parse().with_context(|| format!("{a} {v}: not a count"))
        };
        match a.as_str() {
            "--stage-reps" => {
                let n = count()?;
                (opts.cpu_reps, opts.lite_reps) = (n, n);
            }
            "--cpu-reps" => opts.cpu_reps = count()?,
            "--lite-reps" => opts.lite_reps = count()?,
            "--release-reps" => opts.release_reps = Some(count()?),
            "--only" => {
                let v = it.next().context("--only needs cpu, lite or release")?;
                if !["cpu", "lite", "release"].contains(&v.as_str()) {
                    bail!("--only {v}: expected cpu, lite or release");
                }
                opts.only = Some(v.clone());
            }
            _ => {} // `--bench` from cargo
        }
    }
    opts.cpu_reps = opts.cpu_reps.max(1);
    opts.lite_reps = opts.lite_reps.max(1);
    Ok(opts)
}

/// Rule-built weights for any key a module asks for (no manifest needed).
struct RuleWeights;

impl SimpleBackend for RuleWeights {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        rule_tensor(name, s.dims(), dev)
            .map_err(candle_core::Error::wrap)?
            .to_dtype(dtype)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("the weight rule needs the shape of `{name}`")
    }

    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

/// The simulated scene, made once under the cargo target's tmp folder (a process that loses a
/// race to create it uses the winner's copy).
fn scene_dir() -> Result<PathBuf> {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("evl_stages_{SCENE_SEED}"));
    let dir = root.join("scene_000");
    if dir.join("trajectory.csv").exists() {
        return Ok(dir);
    }
    std::fs::create_dir_all(&root)?;
    let tmp = root.join(format!("tmp_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let cfg = egovox_sim::SimConfig::new(SCENE_SEED, 2.0);
    egovox_sim::simulate(&cfg, &tmp).context("simulate the benchmark scene")?;
    if std::fs::rename(&tmp, &dir).is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    Ok(dir)
}

fn rgb_snippet() -> Result<Snippet> {
    let scene = SceneData::open(scene_dir()?)?;
    let opts = SnippetOptions {
        t_frames: FRAMES,
        streams: vec![Stream::Rgb],
        load_depth: false,
        ..SnippetOptions::default()
    };
    Ok(scene.snippet_with(END_FRAME, &opts)?)
}

/// One row of the table: the timed runs of a stage and its FLOPs (`None`: not counted).
struct Stage {
    name: &'static str,
    flops: Option<u64>,
    note: String,
    secs: Vec<f64>,
}

impl Stage {
    fn new(name: &'static str, flops: Option<u64>) -> Self {
        Self {
            name,
            flops,
            note: String::new(),
            secs: Vec::new(),
        }
    }
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        })
}

/// Prints the markdown table of one config; `totals` are the per-run snippet times.
fn print_table(config: &str, stages: &[Stage], totals: &[f64]) {
    println!("| config | stage | median ms | min-max ms | GFLOP | GFLOP/s | notes |");
    println!("|---|---|---|---|---|---|---|");
    let gflop = |f: Option<u64>| f.map(|f| f as f64 / 1e9);
    for s in stages {
        let med = median(&s.secs);
        let (lo, hi) = min_max(&s.secs);
        let (g, rate) = match gflop(s.flops) {
            Some(g) => (format!("{g:.2}"), format!("{:.1}", g / med)),
            None => ("-".into(), "-".into()),
        };
        println!(
            "| {config} | {} | {:.1} | {:.1}-{:.1} | {g} | {rate} | {} |",
            s.name,
            med * 1e3,
            lo * 1e3,
            hi * 1e3,
            s.note
        );
    }
    let total_flops: u64 = stages.iter().filter_map(|s| s.flops).sum();
    let med = median(totals);
    let (lo, hi) = min_max(totals);
    let g = total_flops as f64 / 1e9;
    println!(
        "| {config} | **total per snippet** | **{:.1}** | {:.1}-{:.1} | {g:.2} | {:.1} | sum of stage medians {:.1} ms |",
        med * 1e3,
        lo * 1e3,
        hi * 1e3,
        g / med,
        stages.iter().map(|s| median(&s.secs)).sum::<f64>() * 1e3
    );
    println!();
}

fn secs(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64()
}

/// Semi-dense points of the snippet (rows without NaN), over all frames.
fn num_points(snippet: &Snippet) -> usize {
    snippet
        .points_world
        .iter()
        .flatten()
        .filter(|p| p.iter().all(|c| !c.is_nan()))
        .count()
}

fn bench_cpu(snippet: &Snippet, reps: usize) -> Result<()> {
    let cfg = EvlConfig::builtin("cpu")?;
    let EncoderConfig::SmallCnn(enc) = &cfg.encoder else {
        bail!("the cpu config must use the small CNN");
    };
    let mut model = CpuEvl::new(&cfg, 0)?;
    model.set_inference(true);
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/evl-cpu.safetensors");
    let source = if weights.exists() {
        model.load(&weights)?;
        "trained (models/evl-cpu.safetensors)"
    } else {
        "seeded init (no trained model found)"
    };
    let grid = VoxelGrid::for_snippet(snippet, &cfg.lifter)?;
    let images = &snippet
        .stream(Stream::Rgb)
        .context("the snippet has no RGB")?
        .images;
    let (t, c_img, h, w) = images.dims4()?;
    let dims = cfg.lifter.voxel_size_dhw;
    let vox: usize = dims.iter().product();
    let (enc_flops, fmap) = flops::small_cnn(enc, c_img, t, h, w);
    if fmap != (h / model.encoder_stride(), w / model.encoder_stride()) {
        bail!("the FLOP count assumes a {fmap:?} feature map");
    }
    let widths = &cfg.neck.widths;
    let heads = flops::evl_head_outputs(cfg.heads.num_classes);
    let mut stages = [
        Stage::new("encode (CNN)", Some(enc_flops)),
        Stage::new("lift", None),
        Stage::new("masks", None),
        Stage::new(
            "3D net (U-Net)",
            Some(flops::unet3d(cfg.neck_input_dim(), widths, dims)),
        ),
        Stage::new(
            "heads (all 4)",
            Some(flops::dense_heads(
                widths[0],
                cfg.heads.hidden_dim,
                &heads,
                vox,
            )),
        ),
        Stage::new("decode", None),
    ];
    println!(
        "cpu: {t} frames {h}x{w} RGB, grid {dims:?}, F={} ({:?}), weights: {source}",
        cfg.lifted_feature_dim(),
        cfg.aggregation
    );
    let mut totals = Vec::new();
    let mut boxes = 0;
    for rep in 0..=reps {
        let t0 = Instant::now();
        let out = model.forward(snippet, &grid)?;
        let t1 = Instant::now();
        let (_, dets) = model.decode(&out.heads)?;
        let decode = secs(t1);
        if rep == 0 {
            continue; // warm-up
        }
        totals.push(secs(t0));
        boxes = dets[0].num_valid();
        let st = out.times;
        for (s, v) in stages
            .iter_mut()
            .zip([st.encode, st.lift, st.masks, st.net3d, st.heads, decode])
        {
            s.secs.push(v);
        }
    }
    let samples = (t * vox) as f64;
    stages[1].note = format!(
        "{t} x {vox} projections + 4-tap gathers of {} ch: {:.1} M samples/s",
        cfg.lifted_feature_dim(),
        samples / median(&stages[1].secs) / 1e6
    );
    stages[2].note = format!(
        "{} points, {} free-space samples per ray",
        num_points(snippet),
        cfg.lifter.free_space_samples
    );
    stages[5].note = format!("NMS + top-{}: {boxes} boxes", cfg.decoding.top_k);
    print_table("cpu", &stages, &totals);
    Ok(())
}

/// `variant` (`lite` or `release`): the released modules of its builtin config, stage by stage.
fn bench_released(variant: &str, snippet: &Snippet, reps: usize) -> Result<()> {
    let cfg = EvlConfig::builtin(variant)?;
    let EncoderConfig::Dinov2(vit_cfg) = &cfg.encoder else {
        bail!("the {variant} config must use DINOv2");
    };
    let UpsamplerConfig::Dpt {
        hidden_dim,
        out_dim,
    } = cfg.upsampler
    else {
        bail!("the {variant} config must use the DPT");
    };
    let dev = Device::Cpu;
    let t_build = Instant::now();
    let vb = VarBuilder::from_backend(Box::new(RuleWeights), DType::F32, dev.clone());
    let vit = DinoV2::new(vit_cfg, vb.pp("backbone2d.image_tokenizer.model.model"))?;
    let dpt = Dpt::new(
        vit_cfg.embed_dim,
        hidden_dim,
        out_dim,
        vb.pp("backbone3d.head"),
    )?;
    let net = Evl3d::load(vb.clone(), Net3dConfig::from_evl_config(&cfg)?)?;
    let lifter = Lifter::new(&cfg.lifter);
    let build_s = secs(t_build);

    let rgb = snippet
        .stream(Stream::Rgb)
        .context("the snippet has no RGB")?;
    let (t, _, h, w) = rgb.images.dims4()?;
    let dims = cfg.lifter.voxel_size_dhw;
    let vox: usize = dims.iter().product();
    let vit_f = flops::dinov2(vit_cfg, t, h, w);
    let dpt_f = flops::dpt(
        vit_cfg.embed_dim,
        hidden_dim,
        out_dim,
        t,
        vit_f.grid.0,
        vit_f.grid.1,
    );
    let neck_f = flops::inv_resnet_fpn3d(
        cfg.neck_input_dim(),
        &NECK_WIDTHS,
        cfg.neck.expansion as f64,
        dims,
    );
    let heads_f = flops::dense_heads(
        NECK_WIDTHS[0],
        cfg.heads.hidden_dim,
        &flops::evl_head_outputs(cfg.heads.num_classes),
        vox,
    );
    let mut stages = [
        Stage::new("encode (ViT-B/14)", Some(vit_f.total())),
        Stage::new("upsample (DPT)", Some(dpt_f.total())),
        Stage::new("lift", None),
        Stage::new("masks", None),
        Stage::new("3D net (neck)", Some(neck_f)),
        Stage::new("heads (all 4, fused)", Some(heads_f)),
        Stage::new("decode", None),
    ];
    stages[0].note = format!(
        "{} tokens/frame; incl. {:.2} GFLOP resize matmuls",
        1 + vit_cfg.num_register_tokens + vit_f.grid.0 * vit_f.grid.1,
        vit_f.resample as f64 / 1e9
    );
    stages[1].note = format!(
        "run frame by frame; incl. {:.1} GFLOP dense bilinear resizes",
        dpt_f.resample as f64 / 1e9
    );
    println!(
        "{variant}: {t} frames {h}x{w} RGB, grid {dims:?}, F={out_dim}, weights: rule-built \
         ({build_s:.1} s to generate)"
    );

    let no_points: Vec<Vec<[f32; 3]>> = vec![Vec::new(); t];
    let mut totals = Vec::new();
    let mut boxes = 0;
    for rep in 0..=reps {
        let mut times = [0f64; 7];
        let t_all = Instant::now();

        let t0 = Instant::now();
        let feats = vit.forward(&rgb.images)?;
        times[0] = secs(t0);
        if feats[0].dims() != [t, vit_cfg.embed_dim, vit_f.grid.0, vit_f.grid.1] {
            bail!(
                "ViT features {:?} differ from the FLOP count's grid",
                feats[0].dims()
            );
        }

        // The DPT runs frame by frame (its 256-channel maps at 144^2 and 288^2 stay small).
        let t0 = Instant::now();
        let maps = (0..t)
            .map(|f| {
                let fs = feats
                    .iter()
                    .map(|x| x.narrow(0, f, 1))
                    .collect::<candle_core::Result<Vec<_>>>()?;
                dpt.forward(&fs)
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        let feat2d = Tensor::cat(&maps, 0)?;
        times[1] = secs(t0);
        if feat2d.dims() != [t, out_dim, dpt_f.out_hw.0, dpt_f.out_hw.1] {
            bail!(
                "DPT output {:?} differs from the FLOP count's",
                feat2d.dims()
            );
        }

        // Projection, sampling and the masked mean; the masks are timed on their own below
        // (the lifter computes nothing for empty point sets).
        let t0 = Instant::now();
        let lifted = lifter.forward(&LifterInput {
            feat2d: &feat2d,
            cams: &rgb.cams,
            t_world_snippet: snippet.t_world_snippet,
            ts_snippet_rig: &snippet.ts_snippet_rig,
            points_world: &no_points,
        })?;
        times[2] = secs(t0);

        let t0 = Instant::now();
        let t_voxel_world = lifted.t_world_voxel.inverse();
        let ts_world_cam: Vec<PoseTw> = lifted
            .ts_world_rig
            .iter()
            .zip(&rgb.cams)
            .map(|(wr, cam)| wr.compose(&cam.t_camera_rig.inverse()))
            .collect();
        let (point_mask, free_mask) = rayon::join(
            || lifter.point_mask(&snippet.points_world, &t_voxel_world),
            || lifter.free_mask(&snippet.points_world, &ts_world_cam, &t_voxel_world),
        );
        let [nd, nh, nw] = dims;
        let volume = Tensor::cat(
            &[
                lifted.voxel_feat.narrow(0, 0, out_dim)?,
                Tensor::from_vec(point_mask, (1, nd, nh, nw), &dev)?,
                Tensor::from_vec(free_mask, (1, nd, nh, nw), &dev)?,
            ],
            0,
        )?
        .unsqueeze(0)?;
        times[3] = secs(t0);

        let t0 = Instant::now();
        let neck = net.neck.forward_all(&volume)?;
        times[4] = secs(t0);

        let t0 = Instant::now();
        let heads = net.heads.forward(&neck.fpn1)?;
        times[5] = secs(t0);

        let t0 = Instant::now();
        let nms = simple_nms3d(&heads.cent_pr, net.cfg.decode.nms_radius)?;
        let obbs = voxel_to_obbs(&nms, &heads.bbox_pr, &heads.clas_pr, &net.cfg.decode)?;
        times[6] = secs(t0);

        let total = secs(t_all);
        eprintln!(
            "  {variant} run {rep}{}: {total:.1} s",
            if rep == 0 { " (warm-up)" } else { "" }
        );
        if rep == 0 {
            continue;
        }
        totals.push(total);
        boxes = obbs[0].num_valid();
        for (s, v) in stages.iter_mut().zip(times) {
            s.secs.push(v);
        }
    }
    stages[2].note = format!(
        "{t} x {vox} projections + 4-tap gathers of {out_dim} ch: {:.1} M samples/s",
        (t * vox) as f64 / median(&stages[2].secs) / 1e6
    );
    stages[3].note = format!(
        "{} points, {} free-space samples per ray",
        num_points(snippet),
        cfg.lifter.free_space_samples
    );
    stages[6].note = format!(
        "NMS + top-{}: {boxes} boxes (rule weights)",
        cfg.decoding.top_k
    );
    print_table(variant, &stages, &totals);
    if let Some(mb) = peak_rss_mb() {
        println!("peak RSS of the process so far: {mb:.0} MB");
    }
    Ok(())
}

/// The process's peak resident set (`VmHWM` of /proc/self/status), MB; None off Linux.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn main() -> Result<()> {
    // As the egovox binary does for the cpu model: candle's elementwise ops run on the calling
    // thread instead of candle's spinning pool (services/egovox/src/main.rs says why), unless
    // only the released variants run (they are faster with the pool). A value set is kept.
    let released_only = std::env::args()
        .collect::<Vec<_>>()
        .windows(2)
        .any(|w| w[0] == "--only" && w[1] != "cpu");
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() && !released_only {
        // SAFETY: the first thing main does, before any other thread exists.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    let opts = parse_opts()?;
    let started = Instant::now();
    let load_start = egovox_metrics::host::load_average();
    let snippet = rgb_snippet()?;
    println!(
        "EVL per-stage benchmark: {} rayon threads, {} CPUs, CANDLE_NUM_THREADS={}, load average \
         {load_start} at start; median of N runs after 1 warm-up (cpu N={}, lite N={}, release N={})",
        rayon::current_num_threads(),
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        std::env::var("CANDLE_NUM_THREADS").unwrap_or_default(),
        opts.cpu_reps,
        opts.lite_reps,
        opts.release_reps.unwrap_or(1)
    );
    println!(
        "GFLOP: 2 per multiply-add of convs, linears and matmuls (attention QK^T and AV included); \
         elementwise ops not counted; '-': gathers/scatters/comparisons, no FLOP count"
    );
    println!();
    let want = |name: &str| opts.only.as_deref().is_none_or(|o| o == name);
    if want("cpu") {
        bench_cpu(&snippet, opts.cpu_reps)?;
    }
    if want("lite") {
        bench_released("lite", &snippet, opts.lite_reps)?;
    }
    if opts.only.as_deref() == Some("release") || opts.release_reps.is_some() {
        bench_released("release", &snippet, opts.release_reps.unwrap_or(1).max(1))?;
    }
    println!(
        "load average {} at the end; took {:.0} s",
        egovox_metrics::host::load_average(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
