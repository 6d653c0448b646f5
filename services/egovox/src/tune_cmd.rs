//! `egovox tune tracker`: the tracker's thresholds for one model, searched on simulated
//! **train** scenes (never the val split the tables report).
//!
//! ```text
//! egovox tune tracker --data DIR [--count N] [--strides 0.1,0.5,1.0] [--model-config C --weights W]
//!                     --work DIR [--out FILE]
//! egovox tune tracker --data DIR ... --work DIR --evaluate released --evaluate FILE ...
//! ```
//!
//! Each scene runs once per stride through the demo graph in lockstep (no surface chain), with
//! the recorder keeping `pred/obbs` and `gt/obbs` (`WORK/stride-<s>/<scene>/recording.mcap`,
//! kept for the next call). Every candidate setting then replays those per-snippet detections
//! through the tracker offline (the tracker node's own `ObbTracker`, so the result is what the
//! node would publish), and the sequence's tracked boxes (every confirmed track) are scored
//! against its GT scene (each GT box where it was last seen) with the EFM3D mAP. The score of a
//! setting is the mean sequence mAP over scenes and strides; the best is written as JSON (by
//! default beside the weights, `<weights stem>.tracker.json`, which the graph loads with the
//! model). `--evaluate` scores named settings (`released`, `paper`, `any-rate` or a file) on the
//! scenes instead and prints one row per setting and stride: the val table.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use egovox_metrics::{DetectionEvalConfig, GroundTruth, evaluate_sequence};
use egovox_proto::{topics, v1};
use egovox_recording::{ReadFilter, RecordingReader, TopicFilter};
use egovox_scene::{ObbTracker, TrackerConfig};

use crate::cli::{BusArgs, ModelArgs, PipelineArgs, SurfaceArg, ViewerAddrs};

/// Flags of `egovox tune tracker`.
#[derive(clap::Args, Debug)]
pub struct TuneTrackerArgs {
    /// Scene folders (`egovox sim --split train --count N --out DIR`).
    #[arg(long)]
    pub data: PathBuf,
    /// The first N scenes of DIR.
    #[arg(long, default_value_t = 8)]
    pub count: usize,
    /// Snippet strides (s) to run and score at, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.5,1.0")]
    pub strides: Vec<f64>,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Where the runs are kept (reused by the next call).
    #[arg(long)]
    pub work: PathBuf,
    /// Where the best setting goes (default: beside the weights, `<stem>.tracker.json`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Score these settings instead of searching: `released`, `paper`, `any-rate` or a JSON
    /// file (repeatable).
    #[arg(long)]
    pub evaluate: Vec<String>,
}

/// Subcommands of `egovox tune`.
#[derive(clap::Subcommand, Debug)]
pub enum TuneCommand {
    /// Search the tracker's thresholds on train scenes (or score given settings).
    Tracker(Box<TuneTrackerArgs>),
}

/// One recorded run: a scene at a stride.
struct Run {
    scene: String,
    stride: f64,
    /// `pred/obbs` messages in order.
    snippets: Vec<v1::Boxes>,
    /// The GT scene: each GT box where it was last seen.
    ground_truth: Vec<GroundTruth>,
    /// The run's snippet-level mAP (the evaluator's; the tracker does not change it).
    snippet_map: Option<f64>,
}

/// Runs `egovox tune`.
pub async fn run(cmd: TuneCommand) -> anyhow::Result<()> {
    let TuneCommand::Tracker(args) = cmd;
    if args.strides.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        bail!("--strides must be positive seconds, got {:?}", args.strides);
    }
    let scenes: Vec<PathBuf> = crate::benchmark_cmd::sim_sequences(&args.data)?
        .into_iter()
        .filter_map(|(_, d)| d)
        .take(args.count)
        .collect();
    if scenes.is_empty() {
        bail!(
            "no scene folder (with a trajectory.csv) in {}",
            args.data.display()
        );
    }
    let mut runs = Vec::new();
    for &stride in &args.strides {
        for scene in &scenes {
            runs.push(record_run(&args, scene, stride).await?);
        }
    }
    let eval = DetectionEvalConfig::default();
    if !args.evaluate.is_empty() {
        println!(
            "| setting | stride (s) | snippet mAP | sequence mAP | sequence mAP@0.25 | tracks per scene |"
        );
        println!("|---|---|---|---|---|---|");
        for name in &args.evaluate {
            let cfg = named_setting(name)?;
            for &stride in &args.strides {
                let rows: Vec<&Run> = runs.iter().filter(|r| r.stride == stride).collect();
                let (map, map25, tracks) = score(&cfg, &rows, &eval)?;
                let snip: Vec<f64> = rows.iter().filter_map(|r| r.snippet_map).collect();
                let snip = (!snip.is_empty()).then(|| snip.iter().sum::<f64>() / snip.len() as f64);
                println!(
                    "| {name} | {stride} | {} | {map:.3} | {map25:.3} | {:.1} |",
                    snip.map_or_else(|| "-".into(), |m| format!("{m:.3}")),
                    tracks as f64 / rows.len() as f64
                );
            }
        }
        return Ok(());
    }
    let grid = candidates();
    eprintln!(
        "tune tracker: {} settings x {} runs ({} scenes at strides {:?})",
        grid.len(),
        runs.len(),
        scenes.len(),
        args.strides
    );
    let all: Vec<&Run> = runs.iter().collect();
    let mut best: Option<(f64, TrackerConfig)> = None;
    let baseline = score(&TrackerConfig::released(), &all, &eval)?.0;
    for cfg in grid {
        let (map, _, _) = score(&cfg, &all, &eval)?;
        if best.as_ref().is_none_or(|(b, _)| map > *b) {
            best = Some((map, cfg));
        }
    }
    let (map, cfg) = best.context("no candidate settings")?;
    println!(
        "best mean sequence mAP {map:.3} (released settings: {baseline:.3}) over {} runs",
        all.len()
    );
    for &stride in &args.strides {
        let rows: Vec<&Run> = runs.iter().filter(|r| r.stride == stride).collect();
        let (m, _, _) = score(&cfg, &rows, &eval)?;
        let (r, _, _) = score(&TrackerConfig::released(), &rows, &eval)?;
        println!("  stride {stride} s: {m:.3} (released {r:.3})");
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.model.weights_path().with_extension("tracker.json"));
    let json = serde_json::to_string_pretty(&cfg).context("serialising the setting")?;
    std::fs::write(&out, json + "\n").with_context(|| format!("writing {}", out.display()))?;
    println!("written to {}", out.display());
    Ok(())
}

/// `released`, `paper`, `any-rate` or a settings file.
fn named_setting(name: &str) -> anyhow::Result<TrackerConfig> {
    Ok(match name {
        "released" => TrackerConfig::released(),
        "paper" => TrackerConfig::paper(),
        "any-rate" => TrackerConfig::any_rate(),
        file => TrackerConfig::from_json_file(Path::new(file))?,
    })
}

/// The search grid: confirmation (by count as released, or in time), birth probability,
/// association IoU and the class-agnostic NMS.
fn candidates() -> Vec<TrackerConfig> {
    let mut v = Vec::new();
    let confirmations: Vec<(Option<f64>, u64)> = vec![
        (None, 0),
        (Some(0.0), 1),
        (Some(0.0), 2),
        (Some(0.3), 2),
        (Some(0.5), 2),
        (Some(1.0), 2),
        (Some(1.0), 3),
        (Some(2.0), 3),
    ];
    for (after, min_obs) in confirmations {
        for birth in [0.3f32, 0.4, 0.5] {
            for iou in [0.1, 0.2] {
                for nms_any in [None, Some(0.15)] {
                    let mut c = TrackerConfig::released();
                    c.confirm_after_s = after;
                    if after.is_some() {
                        c.confirm_min_observations = min_obs;
                    }
                    c.min_birth_prob = birth;
                    c.min_assoc_iou = iou;
                    c.nms_iou_any_class = nms_any;
                    v.push(c);
                }
            }
        }
    }
    v
}

/// Mean sequence mAP (and mAP@0.25) of `cfg` over `runs`, and the tracks it reports in all.
fn score(
    cfg: &TrackerConfig,
    runs: &[&Run],
    eval: &DetectionEvalConfig,
) -> anyhow::Result<(f64, f64, usize)> {
    let (mut sum, mut sum25, mut tracks) = (0.0, 0.0, 0usize);
    for r in runs {
        let mut tracker = ObbTracker::new(cfg.clone())?;
        for msg in &r.snippets {
            let stamp = msg.header.as_ref().map_or(0, |h| h.stamp_ns);
            let (dets, _) = egovox_tracker::detections(msg, cfg.num_classes);
            tracker.update(stamp, &dets)?;
        }
        let scene: Vec<egovox_metrics::Detection> = tracker
            .sequence_tracks()
            .iter()
            .map(|t| egovox_metrics::Detection {
                obb: t.obb,
                class_id: t.class_id,
                score: f64::from(t.prob),
            })
            .collect();
        tracks += scene.len();
        let m = evaluate_sequence(&scene, &r.ground_truth, eval)
            .with_context(|| format!("scoring {} at stride {}", r.scene, r.stride))?;
        sum += m.map.unwrap_or(0.0);
        sum25 += m.map_25.unwrap_or(0.0);
    }
    let n = runs.len().max(1) as f64;
    Ok((sum / n, sum25 / n, tracks))
}

/// Runs (or reuses) one scene at one stride and reads back its detections and GT scene.
async fn record_run(args: &TuneTrackerArgs, scene: &Path, stride: f64) -> anyhow::Result<Run> {
    let name = scene
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().to_string());
    let rec = args.work.join("recordings").join(format!("{name}.mcap"));
    if !rec.is_file() {
        std::fs::create_dir_all(rec.parent().unwrap_or(&args.work))?;
        let partial = rec.with_extension("mcap.partial");
        let (src, dst) = (scene.to_path_buf(), partial.clone());
        let options = crate::benchmark_cmd::sim_import_options();
        tokio::task::spawn_blocking(move || egovox_import::import_ase(&src, &dst, &options))
            .await
            .context("the import task failed")?
            .with_context(|| format!("importing {}", scene.display()))?;
        std::fs::rename(&partial, &rec)?;
    }
    let out = args.work.join(format!("stride-{stride}")).join(&name);
    let recorded = out.join("recording.mcap");
    if !out.join("report.json").is_file() {
        eprintln!("tune tracker: running {name} at stride {stride} s");
        let pipeline = PipelineArgs {
            recording: Some(rec.clone()),
            out: Some(out.clone()),
            pace: egovox_bus::Pace::Lockstep,
            rate: 0.0,
            no_record: false,
            surface: SurfaceArg::None,
            occupancy_node: false,
            mesh_simplify_m: egovox_fuser::DEFAULT_SIMPLIFY_M,
            surface_distance: Default::default(),
            no_model: false,
            model: args.model.clone(),
            stride,
            no_points: false,
            no_free_space: false,
            view: false,
            viewer: ViewerAddrs::unbound(),
            foxglove: false,
            bus: BusArgs::private("egovox-tune"),
        };
        let opts = crate::demo::GraphOptions {
            quiet: true,
            record_topics: Some(vec![topics::PRED_OBBS.into(), topics::GT_OBBS.into()]),
            ..Default::default()
        };
        crate::demo::run_graph(pipeline, opts)
            .await
            .with_context(|| format!("running {name} at stride {stride} s"))?;
    }
    let mut run = read_run(&recorded, name, stride)?;
    let report_path = out.join("report.json");
    let text = std::fs::read_to_string(&report_path)
        .with_context(|| format!("reading {}", report_path.display()))?;
    let report: egovox_metrics::Report = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a report", report_path.display()))?;
    run.snippet_map = report.detection.snippet.and_then(|d| d.map);
    Ok(run)
}

/// The `pred/obbs` messages and the GT scene of a recorded run.
fn read_run(path: &Path, scene: String, stride: f64) -> anyhow::Result<Run> {
    let reader =
        RecordingReader::open(path).with_context(|| format!("opening {}", path.display()))?;
    let filter = ReadFilter::new().topics(TopicFilter::predicate(|t| {
        t == topics::PRED_OBBS || t == topics::GT_OBBS
    }));
    let mut snippets = Vec::new();
    let mut latest: Vec<(i64, v1::OrientedBox)> = Vec::new();
    for m in reader.read(filter) {
        let m = m.with_context(|| format!("reading {}", path.display()))?;
        let boxes: v1::Boxes = m.decode().with_context(|| {
            format!("{}: message {} on {}", path.display(), m.sequence, m.topic)
        })?;
        if &*m.topic == topics::PRED_OBBS {
            snippets.push(boxes);
        } else {
            for b in boxes.boxes {
                match latest.iter_mut().find(|(id, _)| *id == b.instance_id) {
                    Some(slot) => slot.1 = b,
                    None => latest.push((b.instance_id, b)),
                }
            }
        }
    }
    if snippets.is_empty() {
        bail!("{}: no pred/obbs messages", path.display());
    }
    let mut ground_truth = Vec::new();
    for (_, b) in latest {
        let Ok(class_id) = u32::try_from(b.class_id) else {
            continue;
        };
        let obb = b
            .to_obb()
            .map_err(|e| anyhow::anyhow!("{}: GT box {}: {e}", path.display(), b.instance_id))?;
        ground_truth.push(GroundTruth { obb, class_id });
    }
    Ok(Run {
        scene,
        stride,
        snippets,
        ground_truth,
        snippet_map: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use egovox_geom::Obb;
    use nalgebra::Vector3;

    /// Four snippets a second apart, each detecting the two GT boxes exactly: confirmation in
    /// time reports both (mAP 1), the released count rule (six matches) reports none (mAP 0).
    #[test]
    fn scores_follow_the_tracker_settings() {
        let gt: Vec<(Obb, u32)> = vec![
            (
                Obb::from_center_size_yaw(Vector3::new(1.0, 0.0, 0.5), Vector3::repeat(1.0), 0.0),
                3,
            ),
            (
                Obb::from_center_size_yaw(
                    Vector3::new(-2.0, 1.0, 0.4),
                    Vector3::new(2.0, 1.0, 0.8),
                    0.3,
                ),
                0,
            ),
        ];
        let snippets = (0..4)
            .map(|k| v1::Boxes {
                header: Some(v1::Header {
                    stamp_ns: k * 1_000_000_000,
                    seq: k as u64,
                    recording_id: String::new(),
                }),
                boxes: gt
                    .iter()
                    .map(|(o, c)| v1::OrientedBox::from_obb(o, *c as i32, "", -1, 0.9))
                    .collect(),
                ..Default::default()
            })
            .collect();
        let run = Run {
            scene: "s".into(),
            stride: 1.0,
            snippets,
            ground_truth: gt
                .iter()
                .map(|(obb, class_id)| GroundTruth {
                    obb: *obb,
                    class_id: *class_id,
                })
                .collect(),
            snippet_map: None,
        };
        let eval = DetectionEvalConfig::default();
        let (map, _, tracks) = score(&TrackerConfig::any_rate(), &[&run], &eval).unwrap();
        assert_eq!((map, tracks), (1.0, 2));
        let (map, _, tracks) = score(&TrackerConfig::released(), &[&run], &eval).unwrap();
        assert_eq!((map, tracks), (0.0, 0));
        assert!(candidates().iter().all(|c| c.validate().is_ok()));
        assert!(named_setting("no-such-file.json").is_err());
    }
}
