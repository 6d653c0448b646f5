//! `egovox benchmark`: efm3d's `eval.py` over a downloaded dataset, every sequence through the
//! whole graph in lockstep (the demo's graph), and the paper's tables.
//!
//! ```text
//! egovox benchmark [--ase DIR [--ase-meshes DIR]] [--adt DIR [--adt-meshes DIR]] [--aeo DIR] [--sim DIR]
//!                  [--num-seqs N] [--num-snips M] [--shard K/N]
//!                  [--model-config C --weights W] [--surface-distance exact|efm3d] --out OUT
//! egovox benchmark merge OUT... --out DIR
//! ```
//!
//! ASE: `DIR/<id>/shards-*.tar` (ATEK's `efm_eval` preprocessing, efm3d's `data/ase_eval`), the
//! sequence list from `ase_splits.json` (`test_sequences`) in DIR or beside it when present, else
//! every shard folder in name order; meshes `scene_ply_<id>.ply` in `--ase-meshes` (default
//! `ase_mesh` beside DIR). ADT: `DIR/<seq>/` sequence folders (video.vrs, aria_trajectory.csv,
//! ...; VRS through projectaria-tools), the list from `adt_sequences.txt` when present, meshes
//! `<seq>/gt_mesh.ply` in `--adt-meshes` (default `adt_mesh` beside DIR; rotated to z-up with the
//! poses); its table is the surface one, as in the paper. AEO: `DIR/<seq>/main.vrs` with its MPS
//! outputs and GT (efm3d's `data/aeo`, [`ImportKind::Aeo`]), the list from `aeo_sequences.txt`
//! when present, no mesh; its table is the sequence-level detection one. `--sim DIR`: egovox's
//! simulated scene folders (`scene_*`, each with its own mesh and visibility). Per sequence, OUT/<dataset>/<seq>/ holds the import (input.mcap, kept), the
//! run's files (scene_obbs.csv, mesh.ply, report.json), gt_scene_obbs.csv and result.json; a
//! sequence with a result.json is skipped, so an interrupted run resumes, and one that fails gets
//! skipped.json with the reason and the run goes on. `--shard K/N` (K from 0) runs every N-th
//! sequence from the K-th, for array jobs; `merge` builds BENCHMARK.md from several OUTs.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use egovox_import::{self as import, ImportKind, ImportOptions};
use egovox_metrics::benchmark::{
    BenchmarkResults, GT_OBBS_FILE, RESULT_FILE, SKIPPED_FILE, SequenceResult, SkippedSequence,
    benchmark_markdown,
};
use egovox_metrics::{DetectionEvalConfig, SurfaceDistance};

use crate::cli::{BusArgs, ModelArgs, PipelineArgs, SurfaceArg, ViewerAddrs};

/// Flags of `egovox benchmark`.
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchmarkArgs {
    #[command(subcommand)]
    pub cmd: Option<BenchmarkCommand>,
    /// ASE eval data: a folder of sequence folders of ATEK shards (efm3d's data/ase_eval).
    #[arg(long)]
    pub ase: Option<PathBuf>,
    /// ASE eval meshes, `scene_ply_<id>.ply` (default: `ase_mesh` beside --ase).
    #[arg(long)]
    pub ase_meshes: Option<PathBuf>,
    /// ADT eval sequences: a folder of ADT sequence folders (efm3d's data/adt; VRS read through
    /// projectaria-tools).
    #[arg(long)]
    pub adt: Option<PathBuf>,
    /// ADT meshes, `<seq>/gt_mesh.ply` (default: `adt_mesh` beside --adt).
    #[arg(long)]
    pub adt_meshes: Option<PathBuf>,
    /// Simulated scenes: a folder of ASE-layout scene folders (`egovox sim --split val`), each
    /// with its own GT mesh and visibility.
    #[arg(long)]
    pub sim: Option<PathBuf>,
    /// AEO eval sequences: a folder of AEO sequence folders (efm3d's data/aeo; main.vrs read
    /// through projectaria-tools).
    #[arg(long)]
    pub aeo: Option<PathBuf>,
    /// The first N sequences of each dataset's list.
    #[arg(long)]
    pub num_seqs: Option<usize>,
    /// At most M snippets per sequence (the replay stops after the M-th snippet's window).
    #[arg(long)]
    pub num_snips: Option<usize>,
    /// Run every N-th sequence starting at the K-th (K = 0..N-1), e.g. an array job's index.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Seconds of RGB time between snippets (efm3d's eval uses 0.1).
    #[arg(long, default_value_t = 0.5)]
    pub stride: f64,
    /// Sample-to-mesh distance of the surface metrics (`efm3d` for tables beside efm3d's).
    #[arg(long, default_value = "exact")]
    pub surface_distance: SurfaceDistance,
    /// Output folder (per-sequence results and BENCHMARK.md).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Subcommands of `egovox benchmark`.
#[derive(clap::Subcommand, Debug)]
pub enum BenchmarkCommand {
    /// Build BENCHMARK.md from the per-sequence results of several output folders (shards).
    Merge {
        /// Output folders of `egovox benchmark` runs.
        #[arg(required = true)]
        outs: Vec<PathBuf>,
        /// Where BENCHMARK.md goes.
        #[arg(long)]
        out: PathBuf,
    },
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (k, n) = s
        .split_once('/')
        .ok_or_else(|| format!("`{s}` is not K/N (e.g. 0/10)"))?;
    let k: usize = k
        .trim()
        .parse()
        .map_err(|_| format!("`{k}` is not a shard index"))?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("`{n}` is not a shard count"))?;
    if n == 0 || k >= n {
        return Err(format!("shard {k}/{n}: K must be in 0..N"));
    }
    Ok((k, n))
}

/// A dataset's sequences: each with its folder (None when a list names one that is not there).
type Sequences = Vec<(String, Option<PathBuf>)>;

/// The sub-folders of `dir` that `is_seq` accepts, by name, in name order.
fn folders_where(dir: &Path, is_seq: impl Fn(&Path) -> bool) -> anyhow::Result<Sequences> {
    let mut v: Sequences = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir() && is_seq(p))
        .map(|p| {
            let name = p
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().to_string());
            (name, Some(p))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// Sequences named by a list, each with its folder under `dir` when `is_seq` accepts it.
fn listed(dir: &Path, names: Vec<String>, is_seq: impl Fn(&Path) -> bool) -> Sequences {
    names
        .into_iter()
        .map(|name| {
            let d = dir.join(&name);
            let found = is_seq(&d).then_some(d);
            (name, found)
        })
        .collect()
}

/// `name` in `dir` or beside it (its parent), when there is one.
fn list_file(dir: &Path, name: &str) -> Option<PathBuf> {
    [dir.join(name), dir.join("..").join(name)]
        .into_iter()
        .find(|p| p.is_file())
}

/// Whether a folder holds WebDataset shards.
fn has_shards(d: &Path) -> bool {
    std::fs::read_dir(d).is_ok_and(|r| {
        r.filter_map(Result::ok)
            .any(|e| e.path().extension().is_some_and(|x| x == "tar"))
    })
}

/// The sequences of an ASE eval folder: `ase_splits.json`'s `test_sequences` when the folder or
/// its parent has one, else every sub-folder with shards.
fn ase_sequences(dir: &Path) -> anyhow::Result<Sequences> {
    let Some(p) = list_file(dir, "ase_splits.json") else {
        return folders_where(dir, has_shards);
    };
    let v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?,
    )
    .with_context(|| format!("{} is not JSON", p.display()))?;
    let names = v["test_sequences"]
        .as_array()
        .with_context(|| format!("{}: no `test_sequences` list", p.display()))?
        .iter()
        .map(|s| s.as_str().map_or_else(|| s.to_string(), str::to_string))
        .collect();
    Ok(listed(dir, names, has_shards))
}

/// One dataset of a benchmark run.
struct Dataset {
    /// `ase` or `adt` (the folder under OUT and the table).
    name: &'static str,
    /// How its sequences are imported.
    kind: ImportKind,
    dir: PathBuf,
    /// Where the GT meshes are (AEO has none).
    meshes: Option<PathBuf>,
    sequences: Sequences,
}

impl Dataset {
    /// The GT mesh of a sequence, as efm3d names it.
    fn mesh(&self, sequence: &str) -> Option<PathBuf> {
        let meshes = self.meshes.as_ref()?;
        Some(match self.kind {
            // ADT's own folder; simulated scenes carry theirs (imported with the scene).
            ImportKind::Adt | ImportKind::Ase => meshes.join(sequence).join("gt_mesh.ply"),
            _ => meshes.join(format!("scene_ply_{sequence}.ply")),
        })
    }
}

/// `name` beside `dir` (in its parent).
fn beside(dir: &Path, name: &str) -> PathBuf {
    dir.parent().unwrap_or(Path::new(".")).join(name)
}

/// The sequences of an ADT or AEO eval folder: the list file (`adt_sequences.txt`,
/// `aeo_sequences.txt`: one name per line) in the folder or beside it when present, else every
/// sub-folder with the recording (`video.vrs`, `main.vrs`).
fn listed_sequences(dir: &Path, list: &str, recording: &str) -> anyhow::Result<Sequences> {
    let is_seq = |d: &Path| d.join(recording).is_file();
    let Some(p) = list_file(dir, list) else {
        return folders_where(dir, is_seq);
    };
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    let names = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(str::to_string)
        .collect();
    Ok(listed(dir, names, is_seq))
}

/// The scenes of a simulated split: every sub-folder with a `trajectory.csv`.
pub(crate) fn sim_sequences(dir: &Path) -> anyhow::Result<Sequences> {
    folders_where(dir, |d| d.join("trajectory.csv").is_file())
}

/// How the graph runs on each sequence: the benchmark's own configuration (`Default`), or one of
/// the variants `egovox bench --split val` compares (masks zeroed, GT-depth fusion).
#[derive(Clone, Copy, Debug, Default)]
pub struct GraphVariant {
    /// Run no model (GT-depth fusion only).
    pub no_model: bool,
    /// Zero the point mask at inference.
    pub no_points: bool,
    /// Zero the free-space mask at inference.
    pub no_free_space: bool,
    /// Fuse GT depth instead of the occupancy predictions.
    pub gt_depth_surface: bool,
}

/// Runs `egovox benchmark` (or its merge).
pub async fn run(args: BenchmarkArgs) -> anyhow::Result<()> {
    if let Some(BenchmarkCommand::Merge { outs, out }) = &args.cmd {
        let md = write_tables(
            outs,
            out,
            &format!("Merged from {} output folders.", outs.len()),
        )?;
        println!("{md}");
        return Ok(());
    }
    let md = run_datasets(&args, GraphVariant::default(), None).await?;
    println!("{md}");
    Ok(())
}

/// Runs every sequence of the datasets `args` names with `variant` and writes OUT/BENCHMARK.md;
/// returns its text. `imports`: one folder for the imported recordings (`<dataset>-<seq>.mcap`),
/// shared by runs of several variants; None keeps each in its sequence folder.
pub async fn run_datasets(
    args: &BenchmarkArgs,
    variant: GraphVariant,
    imports: Option<&Path>,
) -> anyhow::Result<String> {
    let out = args
        .out
        .clone()
        .context("egovox benchmark needs --out DIR")?;
    let mut datasets: Vec<Dataset> = Vec::new();
    if let Some(ase) = &args.ase {
        datasets.push(Dataset {
            name: "ase",
            kind: ImportKind::Atek,
            dir: ase.clone(),
            meshes: Some(
                args.ase_meshes
                    .clone()
                    .unwrap_or_else(|| beside(ase, "ase_mesh")),
            ),
            sequences: ase_sequences(ase)?,
        });
    }
    if let Some(adt) = &args.adt {
        datasets.push(Dataset {
            name: "adt",
            kind: ImportKind::Adt,
            dir: adt.clone(),
            meshes: Some(
                args.adt_meshes
                    .clone()
                    .unwrap_or_else(|| beside(adt, "adt_mesh")),
            ),
            sequences: listed_sequences(adt, "adt_sequences.txt", "video.vrs")?,
        });
    }
    if let Some(aeo) = &args.aeo {
        datasets.push(Dataset {
            name: "aeo",
            kind: ImportKind::Aeo,
            dir: aeo.clone(),
            meshes: None,
            sequences: listed_sequences(aeo, "aeo_sequences.txt", "main.vrs")?,
        });
    }
    if let Some(sim) = &args.sim {
        datasets.push(Dataset {
            name: "sim",
            kind: ImportKind::Ase,
            dir: sim.clone(),
            meshes: Some(sim.clone()),
            sequences: sim_sequences(sim)?,
        });
    }
    if datasets.is_empty() {
        bail!("name a dataset: --ase DIR, --adt DIR, --aeo DIR and/or --sim DIR");
    }
    let started = Instant::now();
    let mut ran = 0usize;
    // On a terminal, a bar over all sequences (with its ETA) whose message follows the replay
    // of the current one; elsewhere (CI, logs) one line per sequence.
    let bar = std::io::IsTerminal::is_terminal(&std::io::stderr()).then(|| {
        let n: usize = datasets
            .iter()
            .map(|d| {
                let k = args
                    .num_seqs
                    .map_or(d.sequences.len(), |n| n.min(d.sequences.len()));
                args.shard.map_or(k, |(s, n)| (k + n - 1 - s) / n)
            })
            .sum();
        let bar = indicatif::ProgressBar::new(n as u64);
        let style = indicatif::ProgressStyle::with_template(
            "[{elapsed_precise}] {bar:30} {pos}/{len} sequences, ETA {eta} | {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        bar.set_style(style);
        bar
    });
    for mut ds in datasets {
        if let Some(n) = args.num_seqs {
            ds.sequences.truncate(n);
        }
        if ds.sequences.is_empty() {
            bail!("{}: no sequences found", ds.dir.display());
        }
        let mine: Sequences = match args.shard {
            Some((k, n)) => ds
                .sequences
                .iter()
                .enumerate()
                .filter(|(i, _)| i % n == k)
                .map(|(_, s)| s.clone())
                .collect(),
            None => ds.sequences.clone(),
        };
        let total = mine.len();
        for (i, (name, dir)) in mine.iter().enumerate() {
            let tag = format!("[{}/{total}] {}/{name}", i + 1, ds.name);
            let seq_out = out.join(ds.name).join(name);
            let say = |line: String| match &bar {
                Some(b) => b.println(line),
                None => eprintln!("{line}"),
            };
            if seq_out.join(RESULT_FILE).is_file() {
                say(format!("{tag}: done earlier, skipped"));
                if let Some(b) = &bar {
                    b.inc(1);
                }
                continue;
            }
            std::fs::create_dir_all(&seq_out)
                .with_context(|| format!("creating {}", seq_out.display()))?;
            let _ = std::fs::remove_file(seq_out.join(SKIPPED_FILE));
            let t0 = Instant::now();
            let outcome = match dir {
                Some(d) => {
                    let run = SequenceRun {
                        args,
                        ds: &ds,
                        name,
                        src: d,
                        out: &seq_out,
                        variant,
                        imports,
                    };
                    run_sequence(run, bar.clone()).await
                }
                None => Err(anyhow::anyhow!(
                    "in the sequence list but not in {}",
                    ds.dir.display()
                )),
            };
            ran += 1;
            let eta = started.elapsed().as_secs_f64() / ran as f64 * (total - i - 1) as f64;
            match outcome {
                Ok(r) => {
                    write_json(&seq_out.join(RESULT_FILE), &r)?;
                    say(format!(
                        "{tag}: {} snippets, snippet mAP {}, sequence mAP {}, acc {} ({:.0} s; ETA {:.0} s)",
                        r.snippets,
                        f3(r.snippet_map),
                        f3(r.sequence_map),
                        f3(r.surface.map(|m| m.acc)),
                        t0.elapsed().as_secs_f64(),
                        eta
                    ));
                }
                Err(e) => {
                    let reason = format!("{e:#}");
                    say(format!("{tag}: skipped: {reason}"));
                    write_json(
                        &seq_out.join(SKIPPED_FILE),
                        &SkippedSequence {
                            dataset: ds.name.into(),
                            sequence: name.clone(),
                            reason,
                        },
                    )?;
                }
            }
            if let Some(b) = &bar {
                b.inc(1);
            }
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let data: Vec<String> = [&args.ase, &args.adt, &args.aeo, &args.sim]
        .into_iter()
        .flatten()
        .map(|d| d.display().to_string())
        .collect();
    let header = format!(
        "`egovox benchmark` over {} (model {} with {}; stride {} s; lockstep; surface distance \
         {}{}).",
        data.join(", "),
        args.model.config_path().display(),
        args.model.weights_path().display(),
        args.stride,
        args.surface_distance.name(),
        args.shard.map_or_else(String::new, |(k, n)| format!(
            "; shard {k}/{n}: merge the shards with `egovox benchmark merge`"
        ))
    );
    write_tables(std::slice::from_ref(&out), &out, &header)
}

fn f3(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.3}"))
}

fn write_json<T: serde::Serialize>(path: &Path, v: &T) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Reads the results of `outs` and writes `dir/BENCHMARK.md`; returns its text.
fn write_tables(outs: &[PathBuf], dir: &Path, header: &str) -> anyhow::Result<String> {
    let results = BenchmarkResults::read(outs).context("reading the per-sequence results")?;
    let md = benchmark_markdown(&results, header, &DetectionEvalConfig::default())?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join("BENCHMARK.md");
    std::fs::write(&path, &md).with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "{} sequences done, {} skipped; tables in {}",
        results.done.len(),
        results.skipped.len(),
        path.display()
    );
    Ok(md)
}

/// How simulated scenes are imported for runs: they carry GT depth for every frame of every
/// camera, and every 5th RGB depth frame, PNG-compressed, is enough for GT-depth fusion while
/// keeping the import small.
pub(crate) fn sim_import_options() -> ImportOptions {
    ImportOptions {
        depth_every: 5,
        depth_streams: Some(vec!["rgb".to_string()]),
        depth_encoding: egovox_proto::v1::DepthEncoding::PngU16Mm,
        ..Default::default()
    }
}

/// One sequence of a benchmark run.
struct SequenceRun<'a> {
    args: &'a BenchmarkArgs,
    ds: &'a Dataset,
    /// The sequence's name.
    name: &'a str,
    /// Its folder.
    src: &'a Path,
    /// Its output folder.
    out: &'a Path,
    variant: GraphVariant,
    /// Where imports are kept when not in `out` (see [`run_datasets`]).
    imports: Option<&'a Path>,
}

/// One sequence: import (cached, with its GT mesh), GT scene CSV, the graph in lockstep, the
/// result.
async fn run_sequence(
    run: SequenceRun<'_>,
    bar: Option<indicatif::ProgressBar>,
) -> anyhow::Result<SequenceResult> {
    let SequenceRun {
        args,
        ds,
        name,
        src: shards,
        out,
        variant,
        imports,
    } = run;
    let t0 = Instant::now();
    let rec = match imports {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            dir.join(format!("{}-{name}.mcap", ds.name))
        }
        None => out.join("input.mcap"),
    };
    let mesh = ds.mesh(name);
    let kind = ds.kind;
    if !rec.is_file() {
        let base = if kind == ImportKind::Ase {
            sim_import_options()
        } else {
            ImportOptions::default()
        };
        let options = ImportOptions {
            // A scene folder imports its own gt_mesh.ply.
            gt_mesh: mesh.filter(|m| kind != ImportKind::Ase && m.is_file()),
            // ADT and AEO images come through projectaria-tools ($EGOVOX_PYTHON,
            // $EGOVOX_TOOLS_DIR).
            python: egovox_aria::PythonConfig::from_env(),
            ..base
        };
        let partial = rec.with_extension("mcap.partial");
        let (src, target) = (shards.to_path_buf(), partial.clone());
        tokio::task::spawn_blocking(move || import::import(kind, &src, &target, &options))
            .await
            .context("the import task failed")?
            .with_context(|| format!("importing {}", shards.display()))?;
        std::fs::rename(&partial, &rec)?;
    }
    // The GT scene for the joint sequence-level mAP, each object where it is last seen: ASE's
    // and AEO's boxes (ADT is a surface benchmark in EFM3D, and its boxes move).
    if matches!(kind, ImportKind::Atek | ImportKind::Ase | ImportKind::Aeo) {
        import::export_obbs(
            &rec,
            "gt/obbs",
            &out.join(GT_OBBS_FILE),
            import::ExportRows::LatestPerInstance,
        )
        .context("writing the GT scene boxes")?;
    }
    let pipeline = PipelineArgs {
        recording: Some(rec.clone()),
        out: Some(out.to_path_buf()),
        pace: egovox_bus::Pace::Lockstep,
        rate: 0.0,
        no_record: true,
        surface: if variant.gt_depth_surface {
            SurfaceArg::GtDepth
        } else {
            SurfaceArg::Occupancy
        },
        occupancy_node: false,
        mesh_simplify_m: egovox_fuser::DEFAULT_SIMPLIFY_M,
        surface_distance: args.surface_distance,
        no_model: variant.no_model,
        model: args.model.clone(),
        stride: args.stride,
        no_points: variant.no_points,
        no_free_space: variant.no_free_space,
        view: false,
        viewer: ViewerAddrs::unbound(),
        foxglove: false,
        bus: BusArgs::private("egovox-benchmark"),
    };
    // --num-snips: replay only the first M snippets' windows (the first snippet needs 10
    // frames, 0.9 s after the first; each next one `stride` more), with half a frame to spare.
    let end_s = args
        .num_snips
        .map(|m| 0.95 + args.stride * m.saturating_sub(1) as f64);
    // The bar's message follows this sequence's replay (messages replayed of the total).
    let seq_name = format!("{}/{name}", ds.name);
    let monitor: Option<crate::demo::Monitor> = bar.map(|b| {
        let f: crate::demo::Monitor = Box::new(move |st, _| {
            b.set_message(format!(
                "{seq_name}: {}/{} messages",
                st.published, st.total
            ));
            false
        });
        f
    });
    let opts = crate::demo::GraphOptions {
        quiet: true,
        end_s,
        monitor,
        ..Default::default()
    };
    let report = crate::demo::run_graph(pipeline, opts).await?;
    let (snippet, sequence) = (&report.detection.snippet, &report.detection.sequence);
    Ok(SequenceResult {
        dataset: ds.name.into(),
        sequence: name.to_string(),
        snippets: report.runtime.evaluated_snippets,
        snippet_map: snippet.as_ref().and_then(|d| d.map),
        snippet_map_25: snippet.as_ref().and_then(|d| d.map_25),
        sequence_map: sequence.as_ref().and_then(|d| d.map),
        sequence_map_25: sequence.as_ref().and_then(|d| d.map_25),
        surface: report.surface,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}
