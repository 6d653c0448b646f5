//! The driver: scene -> trajectory -> per-frame rendering of the three cameras (in parallel,
//! one frame per worker) -> sensor images, GT depth and instances -> semi-dense points -> files.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use egovox_geom::{CameraCalibration, Se3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::cameras::{RayTable, Stream, calibration};
use crate::error::SimError;
use crate::noise::{SmoothSignal, hash_words};
use crate::output::{self, FrameVisibility, stream_folders};
use crate::points::{Candidate, PointTracker, SemiDensePoint, detect};
use crate::render::render_view;
use crate::scene::{Scene, generate_scene};
use crate::sensor::{expose, exposure_gain};
use crate::trajectory::{FIRST_FRAME_NS, FRAME_PERIOD_NS, Trajectory, generate_trajectory};

/// First seed reserved for held-out evaluation.
pub const HELD_OUT_FIRST_SEED: u64 = 1_000_000;
/// Seeds 0..=999 are for demos and documentation: in neither split (train starts here).
pub const FIRST_SPLIT_SEED: u64 = 1_000;

/// A data split with its own seed range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// Seeds 1_000..=499_999 (0..=999 are kept for demos and documentation).
    Train,
    /// Seeds 500_000..=999_999.
    Val,
}

impl Split {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
        }
    }

    /// Inclusive seed range of the split.
    pub fn seed_range(self) -> (u64, u64) {
        match self {
            Split::Train => (FIRST_SPLIT_SEED, 499_999),
            Split::Val => (500_000, HELD_OUT_FIRST_SEED - 1),
        }
    }

    /// Seeds of scenes `start .. start + count` of the split; errors when they leave its range.
    pub fn seeds(self, start: u64, count: u64) -> Result<std::ops::Range<u64>, SimError> {
        let (lo, hi) = self.seed_range();
        let first = lo.checked_add(start);
        let end = first.and_then(|f| f.checked_add(count));
        match (first, end) {
            (Some(f), Some(e)) if e <= hi + 1 => Ok(f..e),
            _ => Err(SimError::SplitRange {
                split: self.name(),
                lo,
                hi,
                start,
                count,
            }),
        }
    }
}

/// Settings of one simulated scene.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Scene seed (layout, furniture, textures, trajectory, noise all derive from it).
    pub seed: u64,
    /// Sequence length (s); frames = round(10 * seconds).
    pub seconds: f64,
    /// Worker threads (1 = single-threaded; the output does not depend on it).
    pub threads: usize,
    /// Allow seeds >= [`HELD_OUT_FIRST_SEED`].
    pub allow_held_out: bool,
}

impl SimConfig {
    /// A config with all cores.
    pub fn new(seed: u64, seconds: f64) -> Self {
        Self {
            seed,
            seconds,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            allow_held_out: false,
        }
    }

    fn validate(&self) -> Result<(), SimError> {
        if self.seed >= HELD_OUT_FIRST_SEED && !self.allow_held_out {
            return Err(SimError::HeldOutSeed {
                seed: self.seed,
                first: HELD_OUT_FIRST_SEED,
            });
        }
        if !(self.seconds.is_finite() && self.seconds >= 0.1 && self.seconds <= 3600.0) {
            return Err(SimError::Config {
                what: "seconds",
                message: format!("{} is not in [0.1, 3600]", self.seconds),
            });
        }
        if self.threads == 0 {
            return Err(SimError::Config {
                what: "threads",
                message: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// What a simulation produced, besides the files.
#[derive(Debug)]
pub struct SimOutput {
    /// The scene.
    pub scene: Scene,
    /// The trajectory (as generated; the files hold it rounded to 1e-9).
    pub trajectory: Trajectory,
    /// Device poses exactly as written to `trajectory.csv` (and used for rendering).
    pub poses: Vec<Se3>,
    /// Camera calibrations in [`Stream::ALL`] order.
    pub calibrations: [CameraCalibration; 3],
    /// Triangulated semi-dense points.
    pub points: Vec<SemiDensePoint>,
    /// Per frame: (time_ns, instance pixel counts).
    pub visibility: Vec<(i64, FrameVisibility)>,
    /// (box, face) pairs that at least one SLAM pixel saw during the sequence.
    pub seen_slam_faces: BTreeSet<(u32, u8)>,
    /// Wall time of the frame loop (render, encode, write; s).
    pub frame_loop_seconds: f64,
    /// Wall time of the whole simulation (s).
    pub total_seconds: f64,
}

impl SimOutput {
    /// Frames per second of the frame loop (all three streams with depth, instances, features).
    pub fn frames_per_second(&self) -> f64 {
        self.poses.len() as f64 / self.frame_loop_seconds.max(1e-9)
    }
}

struct FrameResult {
    candidates: Vec<Candidate>,
    visibility: FrameVisibility,
    seen_faces: Vec<(u32, u8)>,
}

struct Context<'a> {
    scene: &'a Scene,
    tables: [RayTable; 3],
    cals: &'a [CameraCalibration; 3],
    poses: &'a [Se3],
    drift: [SmoothSignal; 3],
    dirs: [[PathBuf; 3]; 3],
    seed: u64,
    n_instances: usize,
}

fn process_frame(ctx: &Context<'_>, i: usize) -> Result<FrameResult, SimError> {
    let mut candidates = Vec::new();
    let mut seen_faces = Vec::new();
    let mut counts = vec![[0u32; 3]; ctx.n_instances + 1];
    let t = i as f64 * 0.1;
    for s in Stream::ALL {
        let k = s.index();
        let table = &ctx.tables[k];
        let t_world_camera = ctx.poses[i] * ctx.cals[k].t_device_camera;
        let view = render_view(ctx.scene, table, &t_world_camera, 1);
        let gain = exposure_gain(&view, table, ctx.drift[k].at(t));
        let img = expose(&view, table, s, gain, ctx.seed, i);
        let [img_dir, depth_dir, inst_dir] = &ctx.dirs[k];
        let (w, h) = (view.width, view.height);
        if s == Stream::Rgb {
            output::write_jpeg_rgb(
                &img_dir.join(format!("vignette{i:07}.jpg")),
                w,
                h,
                &img.bytes,
            )?;
        } else {
            output::write_png_u8(
                "SLAM PNG",
                &img_dir.join(format!("frame{i:07}.png")),
                w,
                h,
                &img.bytes,
            )?;
            candidates.extend(detect(&view, &img.clean_grey, s));
            seen_faces.extend(view.hits.iter().flatten().map(|h| (h.prim, h.face)));
        }
        output::write_png_u16(
            "depth PNG",
            &depth_dir.join(format!("depth{i:07}.png")),
            w,
            h,
            &view.depth_mm,
        )?;
        output::write_png_u16(
            "instance PNG",
            &inst_dir.join(format!("instance{i:07}.png")),
            w,
            h,
            &view.instance,
        )?;
        for &id in &view.instance {
            if id > 0 && usize::from(id) <= ctx.n_instances {
                counts[usize::from(id)][k] += 1;
            }
        }
    }
    let visibility = counts
        .iter()
        .enumerate()
        .filter(|(_, c)| c.iter().any(|&v| v > 0))
        .map(|(id, c)| (id as u16, *c))
        .collect();
    seen_faces.sort_unstable();
    seen_faces.dedup();
    Ok(FrameResult {
        candidates,
        visibility,
        seen_faces,
    })
}

fn mkdir(path: &Path) -> Result<(), SimError> {
    std::fs::create_dir_all(path).map_err(|e| SimError::write("scene folder", path, e))
}

/// Simulates one scene into `out_dir` (created; existing files are overwritten).
pub fn simulate(cfg: &SimConfig, out_dir: &Path) -> Result<SimOutput, SimError> {
    cfg.validate()?;
    let started = Instant::now();
    let scene = generate_scene(cfg.seed)?;
    let trajectory = generate_trajectory(&scene, cfg.seconds, cfg.seed)?;
    let cals = Stream::ALL.map(calibration);
    mkdir(out_dir)?;
    let dirs = Stream::ALL.map(|s| {
        let (img, _, dep, ins) = stream_folders(s);
        [out_dir.join(img), out_dir.join(dep), out_dir.join(ins)]
    });
    for d in dirs.iter().flatten() {
        mkdir(d)?;
    }

    let (traj_text, poses) = output::trajectory_csv(&trajectory, cfg.seed);
    output::write_text(
        "trajectory.csv",
        &out_dir.join("trajectory.csv"),
        &traj_text,
    )?;
    output::write_text(
        "ase_scene_language.txt",
        &out_dir.join("ase_scene_language.txt"),
        &output::scene_language(&scene),
    )?;
    output::write_text(
        "object_instances_to_classes.json",
        &out_dir.join("object_instances_to_classes.json"),
        &output::instances_json(&scene),
    )?;
    output::write_text(
        "gt_scene_obbs.csv",
        &out_dir.join("gt_scene_obbs.csv"),
        &output::gt_obbs_csv(&scene, FIRST_FRAME_NS),
    )?;
    output::write_gt_mesh(&scene, &out_dir.join("gt_mesh.ply"))?;
    let cal_path = out_dir.join("calibration.json");
    let cal_text = output::calibration_json(&cals).map_err(|e| SimError::Encode {
        what: "calibration JSON",
        message: e.to_string(),
        path: cal_path.clone(),
    })?;
    output::write_text("calibration.json", &cal_path, &cal_text)?;

    let mut drng = ChaCha8Rng::seed_from_u64(hash_words(&[cfg.seed, 0xe4905e]));
    let drift = std::array::from_fn(|_| SmoothSignal::new(&mut drng, 2, 0.03, 0.25, 0.15));
    let ctx = Context {
        scene: &scene,
        tables: cals.clone().map(|c| RayTable::new(&c)),
        cals: &cals,
        poses: &poses,
        drift,
        dirs,
        seed: cfg.seed,
        n_instances: scene.objects.len(),
    };
    let n = poses.len();
    let loop_start = Instant::now();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<FrameResult, SimError>>>> =
        Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..cfg.threads.min(n.max(1)) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let r = process_frame(&ctx, i);
                    let failed = r.is_err();
                    if let Ok(mut v) = results.lock() {
                        v[i] = Some(r);
                    }
                    if failed {
                        // Stop handing out frames; the first error by frame order is returned.
                        next.store(n, Ordering::Relaxed);
                    }
                }
            });
        }
    });
    let frame_loop_seconds = loop_start.elapsed().as_secs_f64();
    let results = results.into_inner().unwrap_or_else(|p| p.into_inner());

    let mut tracker = PointTracker::new(cfg.seed, cals[1].params[0]);
    let mut visibility = Vec::with_capacity(n);
    let mut seen_slam_faces = BTreeSet::new();
    for (i, r) in results.into_iter().enumerate() {
        let Some(r) = r else {
            continue;
        };
        let r = r?;
        let cams = std::array::from_fn(|k| (cals[k].clone(), poses[i] * cals[k].t_device_camera));
        tracker.add_frame(i as u32, &r.candidates, &cams);
        visibility.push((FIRST_FRAME_NS + i as i64 * FRAME_PERIOD_NS, r.visibility));
        seen_slam_faces.extend(r.seen_faces);
    }
    let points = tracker.finish();
    output::write_points(&out_dir.join("semidense_points.csv.gz"), cfg.seed, &points)?;
    output::write_observations(
        &out_dir.join("semidense_observations.csv.gz"),
        &points,
        |f| FIRST_FRAME_NS + i64::from(f) * FRAME_PERIOD_NS,
    )?;
    let (vis, vis_obbs) = output::visibility_csvs(&scene, &visibility);
    output::write_text(
        "obb_visibility.csv",
        &out_dir.join("obb_visibility.csv"),
        &vis,
    )?;
    output::write_text(
        "visible_obbs.csv",
        &out_dir.join("visible_obbs.csv"),
        &vis_obbs,
    )?;
    let meta_path = out_dir.join("sim_metadata.json");
    let meta = serde_json::to_string_pretty(&Metadata {
        generator: concat!("egovox-sim ", env!("CARGO_PKG_VERSION")),
        seed: cfg.seed,
        held_out: cfg.seed >= HELD_OUT_FIRST_SEED,
        seconds: cfg.seconds,
        num_frames: n,
        first_frame_ns: FIRST_FRAME_NS,
        frame_period_ns: FRAME_PERIOD_NS,
        num_rooms: scene.rooms.len(),
        num_objects: scene.objects.len(),
        num_points: points.len(),
        instance_ids: "0 = walls, floor, ceiling and invalid pixels; objects 1..N as in object_instances_to_classes.json",
        depth: "uint16 millimetres along the pixel ray (not z-depth); 0 = pixel outside the valid image circle",
    })
    .map_err(|e| SimError::Encode {
        what: "metadata JSON",
        message: e.to_string(),
        path: meta_path.clone(),
    })?;
    output::write_text("sim_metadata.json", &meta_path, &(meta + "\n"))?;
    tracing::info!(
        seed = cfg.seed,
        rooms = scene.rooms.len(),
        objects = scene.objects.len(),
        frames = n,
        points = points.len(),
        fps = n as f64 / frame_loop_seconds.max(1e-9),
        dir = %out_dir.display(),
        "synthetic scene written"
    );
    Ok(SimOutput {
        scene,
        trajectory,
        poses,
        calibrations: cals,
        points,
        visibility,
        seen_slam_faces,
        frame_loop_seconds,
        total_seconds: started.elapsed().as_secs_f64(),
    })
}

#[derive(Serialize)]
struct Metadata {
    generator: &'static str,
    seed: u64,
    held_out: bool,
    seconds: f64,
    num_frames: usize,
    first_frame_ns: i64,
    frame_period_ns: i64,
    num_rooms: usize,
    num_objects: usize,
    num_points: usize,
    instance_ids: &'static str,
    depth: &'static str,
}
