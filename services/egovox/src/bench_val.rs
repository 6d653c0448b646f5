//! `egovox bench --split val --count N --out DIR`: the whole pipeline in lockstep over N simulated
//! val scenes, and docs/BENCHMARK.md in the layout of the paper's tables.
//!
//! The scenes (simulated into `DIR/scenes` unless `--data` names a folder of scene folders) run
//! through `egovox benchmark --sim` once per variant, into `DIR/runs/<variant>/` with the imports
//! shared in `DIR/recordings/`: evl-cpu (detection and occupancy fusion), evl-cpu with the point
//! mask or the free-space mask zeroed at inference, and GT-depth TSDF fusion without the model; the semi-dense points are scored against the GT
//! mesh directly (Acc and Prec only, as in the paper). Metrics are the evaluator's per scene,
//! averaged over scenes; runtime is the lockstep per-snippet stage times and the real-time
//! factor of the evl-cpu runs. The markdown states the command, the data and what the paper
//! reports on ASE/ADT/AEO for the same rows.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use egovox_metrics::{
    DetectionSummary, Report, SurfaceEvalConfig, SurfaceMetrics, TriangleBvh, points_to_surface,
    read_ply_mesh,
};
use nalgebra::Point3;

use crate::benchmark_cmd::{BenchmarkArgs, GraphVariant, run_datasets};
use crate::cli::ModelArgs;
use egovox_metrics::benchmark::BenchmarkResults;

/// One configuration of the graph.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Variant {
    EvlCpu,
    NoPoints,
    NoFreeSpace,
    GtDepth,
}

impl Variant {
    const ALL: [Variant; 4] = [
        Variant::EvlCpu,
        Variant::NoPoints,
        Variant::NoFreeSpace,
        Variant::GtDepth,
    ];

    fn name(self) -> &'static str {
        match self {
            Variant::EvlCpu => "evl-cpu",
            Variant::NoPoints => "evl-cpu, point mask zeroed",
            Variant::NoFreeSpace => "evl-cpu, free-space mask zeroed",
            Variant::GtDepth => "GT-depth TSDF",
        }
    }

    /// How the graph runs for this variant.
    fn graph(self) -> GraphVariant {
        GraphVariant {
            no_model: self == Variant::GtDepth,
            no_points: self == Variant::NoPoints,
            no_free_space: self == Variant::NoFreeSpace,
            gt_depth_surface: self == Variant::GtDepth,
        }
    }

    fn dir(self) -> &'static str {
        match self {
            Variant::EvlCpu => "evl-cpu",
            Variant::NoPoints => "no-points",
            Variant::NoFreeSpace => "no-free-space",
            Variant::GtDepth => "gt-depth",
        }
    }
}

/// Settings of the val benchmark.
pub struct ValBench {
    pub count: u64,
    pub seconds: f64,
    pub out: PathBuf,
    pub data: Option<PathBuf>,
    pub doc: PathBuf,
    pub model: ModelArgs,
    pub command_line: String,
}

/// The scene folders: `--data`'s (as `egovox benchmark --sim` lists them), or N val scenes
/// simulated into OUT/scenes. Returns the folder holding them and the scenes.
fn scene_dirs(b: &ValBench) -> anyhow::Result<(PathBuf, Vec<PathBuf>)> {
    let root = match &b.data {
        Some(d) => d.clone(),
        None => {
            let root = b.out.join("scenes");
            for k in 0..b.count {
                let seed = egovox_sim::Split::Val.seed_range().0 + k;
                let dir = root.join(format!("scene_{seed}"));
                if !dir.join("sim_metadata.json").exists() {
                    let cfg = egovox_sim::SimConfig::new(seed, b.seconds);
                    egovox_sim::simulate(&cfg, &dir)
                        .with_context(|| format!("simulating scene {seed}"))?;
                }
            }
            root
        }
    };
    let mut dirs: Vec<PathBuf> = crate::benchmark_cmd::sim_sequences(&root)?
        .into_iter()
        .filter_map(|(_, d)| d)
        .collect();
    dirs.truncate(b.count as usize);
    if dirs.is_empty() {
        bail!(
            "no scene folder (with a trajectory.csv) in {}",
            root.display()
        );
    }
    Ok((root, dirs))
}

/// Acc (mean distance, m) and Prec@5cm of the scene's semi-dense points against its GT mesh.
fn points_surface(scene: &Path) -> anyhow::Result<(f64, f64)> {
    let data = egovox_train::data::SceneData::open(scene)
        .with_context(|| format!("opening {}", scene.display()))?;
    let mesh = read_ply_mesh(&scene.join("gt_mesh.ply"))?;
    let bvh = TriangleBvh::build(&mesh);
    let pts: Vec<Point3<f64>> = data
        .points
        .xyz
        .iter()
        .map(|p| Point3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    points_to_surface(&pts, &bvh, &SurfaceEvalConfig::default())
        .with_context(|| format!("{}: no semi-dense points", scene.display()))
}

/// A value read from a report.
type Field = fn(&Report) -> Option<f64>;

/// Mean over `reports` of the values `get` finds (reports without one are left out).
fn mean_of(reports: &[Report], get: impl Fn(&Report) -> Option<f64>) -> Option<f64> {
    let vals: Vec<f64> = reports.iter().filter_map(get).collect();
    (!vals.is_empty()).then(|| vals.iter().sum::<f64>() / vals.len() as f64)
}

/// `field` of the snippet-level detection summary.
fn snippet(field: fn(&DetectionSummary) -> Option<f64>) -> impl Fn(&Report) -> Option<f64> {
    move |r| r.detection.snippet.as_ref().and_then(field)
}

/// `field` of the sequence-level detection summary.
fn sequence(field: fn(&DetectionSummary) -> Option<f64>) -> impl Fn(&Report) -> Option<f64> {
    move |r| r.detection.sequence.as_ref().and_then(field)
}

/// `field` of the surface metrics.
fn surface(field: fn(&SurfaceMetrics) -> f64) -> impl Fn(&Report) -> Option<f64> {
    move |r| r.surface.as_ref().map(field)
}

fn f3(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.3}"))
}

/// Runs the benchmark and writes the markdown: each variant is `egovox benchmark --sim` over the
/// scenes (the same per-sequence runs, results and tables, one output folder per variant,
/// imports shared), then the val tables from the runs' reports.
pub async fn run(b: ValBench) -> anyhow::Result<()> {
    std::fs::create_dir_all(&b.out).with_context(|| format!("creating {}", b.out.display()))?;
    let (root, scenes) = scene_dirs(&b)?;
    let mut points = Vec::new();
    for scene in &scenes {
        points.push(points_surface(scene)?);
    }
    let mut reports: Vec<Vec<Report>> = vec![Vec::new(); Variant::ALL.len()];
    let mut sim_tables = String::new();
    for (vi, v) in Variant::ALL.iter().enumerate() {
        eprintln!(
            "bench --split val: {} over {} scenes",
            v.name(),
            scenes.len()
        );
        let out = b.out.join("runs").join(v.dir());
        let args = BenchmarkArgs {
            cmd: None,
            ase: None,
            ase_meshes: None,
            adt: None,
            adt_meshes: None,
            sim: Some(root.clone()),
            aeo: None,
            num_seqs: Some(scenes.len()),
            num_snips: None,
            shard: None,
            model: b.model.clone(),
            stride: 0.5,
            surface_distance: Default::default(),
            out: Some(out.clone()),
        };
        let md = run_datasets(&args, v.graph(), Some(&b.out.join("recordings"))).await?;
        if *v == Variant::EvlCpu {
            sim_tables = md;
        }
        let results = BenchmarkResults::read(std::slice::from_ref(&out))?;
        if let Some(k) = results.skipped.first() {
            bail!(
                "{} on {}: {} (see {})",
                v.name(),
                k.sequence,
                k.reason,
                out.display()
            );
        }
        for scene in &scenes {
            let name = scene.file_name().unwrap_or_default().to_string_lossy();
            let path = out.join("sim").join(name.as_ref()).join("report.json");
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            let report: Report = serde_json::from_str(&text)
                .with_context(|| format!("{} is not a report", path.display()))?;
            reports[vi].push(report);
        }
    }
    let mut md = markdown(&b, &scenes, &reports, &points);
    md.push_str(
        "\n## The evl-cpu runs in `egovox benchmark --sim`'s tables\n\nThe evl-cpu runs above as \
         `egovox benchmark --sim` reports them (its sequence mAP is one evaluation of all \
         scenes' tracked boxes, one group per scene; the table above averages the per-scene \
         values):\n",
    );
    // Its sections (after the title and header), one heading level down.
    let tables = sim_tables.split_once("\n## ").map_or("", |(_, t)| t);
    md.push_str("\n### ");
    md.push_str(&tables.replace("\n## ", "\n### "));
    let local = b.out.join("BENCHMARK.md");
    std::fs::write(&local, &md).with_context(|| format!("writing {}", local.display()))?;
    if let Some(dir) = b.doc.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&b.doc, &md).with_context(|| format!("writing {}", b.doc.display()))?;
    println!("{md}");
    eprintln!("written to {} and {}", local.display(), b.doc.display());
    Ok(())
}

fn markdown(
    b: &ValBench,
    scenes: &[PathBuf],
    reports: &[Vec<Report>],
    points: &[(f64, f64)],
) -> String {
    let names: Vec<String> = scenes
        .iter()
        .filter_map(|s| s.file_name().map(|n| n.to_string_lossy().to_string()))
        .collect();
    let mut s = String::new();
    s.push_str("# egovox benchmark: the EFM3D tables on simulated val scenes\n\n");
    s.push_str(&format!(
        "Produced by `{}` ({} scenes: {}; 10 Hz, lockstep, the whole pipeline per run: replayer, \
         lifter, detector, occupancy, tracker, fuser, evaluator). Numbers are per-scene metrics \
         averaged over the scenes. The data differ from the paper's: these are egovox's own \
         simulated scenes (crates/sim), much simpler than ASE, and evl-cpu is a 275k-parameter \
         model trained on 48 of them on a 2-core CPU (models/README.md); the paper's rows are \
         EVL with DINOv2 features trained on 10k ASE sequences. Compare trends, not values.\n\n",
        b.command_line,
        names.len(),
        names.join(", ")
    ));
    let r = |v: Variant| &reports[Variant::ALL.iter().position(|x| *x == v).unwrap_or(0)];
    s.push_str("## 3D object detection (mAP over IoU 0.05:0.05:0.50)\n\n");
    s.push_str("| model | snippet mAP | sequence mAP | snippet mAP@0.25 | sequence mAP@0.25 | paper: ASE snippet / ASE sequence / AEO sequence |\n|---|---|---|---|---|---|\n");
    for (v, paper) in [
        (Variant::EvlCpu, "EVL: 0.40 / 0.75 / 0.22"),
        (
            Variant::NoPoints,
            "EVL trained without the point mask: 0.36 / 0.69 (ASE)",
        ),
        (
            Variant::NoFreeSpace,
            "EVL trained without the free-space mask: 0.38 / 0.72 (ASE)",
        ),
    ] {
        let rr = r(v);
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {paper} |\n",
            v.name(),
            f3(mean_of(rr, snippet(|d| d.map))),
            f3(mean_of(rr, sequence(|d| d.map))),
            f3(mean_of(rr, snippet(|d| d.map_25))),
            f3(mean_of(rr, sequence(|d| d.map_25))),
        ));
    }
    s.push_str(
        "\nThe two ablation rows zero a mask at inference in the model trained with both; the \
         paper's ablations are models trained without the input, so the rows measure how much \
         evl-cpu relies on each mask rather than what training without it would give.\n",
    );
    // per class, evl-cpu
    let mut classes: std::collections::BTreeMap<String, (Vec<f64>, Vec<f64>)> = Default::default();
    for rep in r(Variant::EvlCpu) {
        for (level, k) in [(&rep.detection.snippet, 0), (&rep.detection.sequence, 1)] {
            if let Some(d) = level {
                for (name, c) in &d.per_class {
                    if let Some(ap) = c.ap {
                        let e = classes.entry(name.clone()).or_default();
                        if k == 0 {
                            e.0.push(ap);
                        } else {
                            e.1.push(ap);
                        }
                    }
                }
            }
        }
    }
    s.push_str("\n### evl-cpu per class (AP averaged over the scenes that have the class)\n\n| class | snippet AP | sequence AP | scenes |\n|---|---|---|---|\n");
    let avg = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    for (name, (sn, sq)) in &classes {
        s.push_str(&format!(
            "| {name} | {} | {} | {} |\n",
            f3(avg(sn)),
            f3(avg(sq)),
            sn.len().max(sq.len())
        ));
    }
    s.push_str("\n## Surface reconstruction (Acc, Comp in m; Prec, Recal at 5 cm)\n\n");
    s.push_str("| method | Acc | Comp | Prec | Recal | paper ASE: Acc / Comp / Prec / Recal | paper ADT |\n|---|---|---|---|---|---|---|\n");
    for (v, paper, adt) in [
        (
            Variant::GtDepth,
            "GT-Depth-Fisheye: 0.011 / 0.473 / 0.945 / 0.568",
            "0.060 / 1.392 / 0.793 / 0.360",
        ),
        (
            Variant::EvlCpu,
            "EVL: 0.057 / 0.877 / 0.822 / 0.405",
            "0.182 / 3.105 / 0.594 / 0.106",
        ),
    ] {
        let rr = r(v);
        let label = match v {
            Variant::GtDepth => "GT-depth TSDF fusion",
            _ => "evl-cpu occupancy fusion",
        };
        s.push_str(&format!(
            "| {label} | {} | {} | {} | {} | {paper} | {adt} |\n",
            f3(mean_of(rr, surface(|m| m.acc))),
            f3(mean_of(rr, surface(|m| m.comp))),
            f3(mean_of(rr, surface(|m| m.prec))),
            f3(mean_of(rr, surface(|m| m.recal))),
        ));
    }
    let n = points.len().max(1) as f64;
    s.push_str(&format!(
        "| semi-dense points | {:.3} | - | {:.3} | - | 0.034 / - / 0.943 / - | 0.122 / - / 0.720 / - |\n",
        points.iter().map(|p| p.0).sum::<f64>() / n,
        points.iter().map(|p| p.1).sum::<f64>() / n
    ));
    s.push_str("\n## Runtime (lockstep, as fast as the machine allows)\n\n| stage | ms per snippet |\n|---|---|\n");
    let rr = r(Variant::EvlCpu);
    let stages: [(Field, &str); 3] = [
        (
            |r| r.runtime.lift_ms_per_snippet,
            "lifter: encode + lift + masks",
        ),
        (
            |r| r.runtime.detect_ms_per_snippet,
            "detector: 3D net + the four heads + decoding (the occupancy from the same pass)",
        ),
        (
            |r| r.runtime.occupancy_ms_per_snippet,
            "occupancy node: 3D net + occupancy head (`--occupancy-node` only)",
        ),
    ];
    for (get, label) in stages {
        s.push_str(&format!(
            "| {label} | {} |\n",
            mean_of(rr, get).map_or("-".into(), |v| format!("{v:.0}"))
        ));
    }
    s.push_str(&format!(
        "\nReal-time factor of the evl-cpu runs (recording seconds per wall second, all nodes \
         sharing the machine, one snippet every 0.5 s): {}. The paper reports no runtime.\n",
        mean_of(rr, |r| r.runtime.realtime_factor).map_or("-".into(), |v| format!("{v:.2}"))
    ));
    s
}
