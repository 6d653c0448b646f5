//! `egovox infer INPUT [--out DIR]`: efm3d's `infer.py` as one command. INPUT is any source
//! egovox reads: an MCAP recording, a folder of ATEK WebDataset shards, an ASE (or egovox sim)
//! scene folder, an ADT sequence folder, or an Aria VRS file with its MPS output laid out as MPS
//! writes it (`mps_<name>_vrs/slam/` beside `<name>.vrs`, or `--mps DIR`). Anything that is not
//! a recording is imported first into DIR/input.mcap (never beside the input; kept, and reused by
//! the next run unless `--reimport`), then the demo graph runs over it in lockstep (every snippet
//! processed) with the chosen model and writes its files into DIR.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use egovox_bus::Pace;
use egovox_import::{self as import, ImportKind, ImportOptions};

use crate::cli::{BusArgs, ModelArgs, PipelineArgs, SurfaceArg, ViewerAddrs};

/// Flags of `egovox infer`.
#[derive(Args, Debug, Clone)]
pub struct InferArgs {
    /// A recording (.mcap), an ATEK shard folder, an ASE / ADT folder, or an Aria .vrs file.
    pub input: PathBuf,
    /// Output folder: the import (input.mcap), the recorded run, scene_obbs.csv, mesh.ply,
    /// report.json / report.md (default out/infer/<input name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The MPS output of a VRS input (default: `mps_<name>_vrs` beside it, then its parent).
    #[arg(long)]
    pub mps: Option<PathBuf>,
    /// Import again even when DIR/input.mcap exists.
    #[arg(long)]
    pub reimport: bool,
    /// lockstep processes every snippet (as infer.py does); realtime replays at capture speed.
    #[arg(long, default_value = "lockstep")]
    pub pace: Pace,
    /// Replay rate (0 = as fast as the nodes go).
    #[arg(long, default_value_t = 0.0)]
    pub rate: f64,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Seconds of RGB capture time between snippets (infer.py's --snip_stride is 0.1).
    #[arg(long, default_value_t = 0.5)]
    pub stride: f64,
    /// What DIR/mesh.ply is fused from.
    #[arg(long, value_enum, default_value = "occupancy")]
    pub surface: SurfaceArg,
    /// Sample-to-mesh distance of the surface metrics: `exact` or `efm3d`.
    #[arg(long, default_value = "exact")]
    pub surface_distance: egovox_metrics::SurfaceDistance,
    /// Serve the live scene to Foxglove and on the web page while it runs.
    #[arg(long)]
    pub view: bool,
    #[command(flatten)]
    pub viewer: ViewerAddrs,
    /// Also write DIR/foxglove.mcap.
    #[arg(long)]
    pub foxglove: bool,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// What an INPUT is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum InferInput {
    /// An MCAP recording, replayed as it is.
    Recording(PathBuf),
    /// A folder the importers read.
    Folder(ImportKind, PathBuf),
    /// A VRS file with its MPS `slam/` folder.
    Vrs { vrs: PathBuf, mps: PathBuf },
}

/// Recognises an INPUT by its files; the error says what was looked for.
pub fn classify(input: &Path, mps: Option<&Path>) -> anyhow::Result<InferInput> {
    if !input.exists() {
        bail!("input not found: {}", input.display());
    }
    let ext = input
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    if input.is_file() {
        return match ext.as_deref() {
            Some("mcap") => Ok(InferInput::Recording(input.to_path_buf())),
            Some("vrs") => Ok(InferInput::Vrs {
                vrs: input.to_path_buf(),
                mps: find_mps(input, mps)?,
            }),
            _ => bail!(
                "{}: not a recording (.mcap) or an Aria VRS file (.vrs)",
                input.display()
            ),
        };
    }
    let has = |name: &str| input.join(name).exists();
    let has_tar = std::fs::read_dir(input)
        .with_context(|| format!("reading {}", input.display()))?
        .filter_map(Result::ok)
        .any(|e| e.path().extension().is_some_and(|x| x == "tar"));
    let kind = if has_tar {
        ImportKind::Atek
    } else if has("trajectory.csv") && has("rgb") {
        ImportKind::Ase
    } else if has("video.vrs") && (has("aria_trajectory.csv") || has("3d_bounding_box.csv")) {
        ImportKind::Adt
    } else if has("main.vrs") {
        ImportKind::Aeo
    } else if has("closed_loop_trajectory.csv") || has("slam") {
        bail!(
            "{}: MPS output holds no images; give the recording's .vrs file (its MPS folder is \
             found beside it, or name it with --mps)",
            input.display()
        );
    } else {
        bail!(
            "{}: not a known layout (ATEK shards *.tar; ASE trajectory.csv + rgb/; ADT video.vrs + \
             aria_trajectory.csv; AEO main.vrs + MPS; or pass a .mcap or .vrs file)",
            input.display()
        );
    };
    Ok(InferInput::Folder(kind, input.to_path_buf()))
}

/// The MPS `slam/` folder of a VRS file: `--mps`, else `mps_<stem>_vrs/slam` beside it, else
/// `slam/` beside it.
fn find_mps(vrs: &Path, given: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(m) = given {
        if !m.is_dir() {
            bail!("--mps {}: not a folder", m.display());
        }
        return Ok(m.to_path_buf());
    }
    let dir = vrs.parent().unwrap_or(Path::new("."));
    let stem = vrs
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().to_string());
    for c in [
        dir.join(format!("mps_{stem}_vrs")).join("slam"),
        dir.join("mps").join("slam"),
        dir.join("slam"),
    ] {
        if c.join("closed_loop_trajectory.csv").is_file() {
            return Ok(c);
        }
    }
    bail!(
        "{}: no MPS output found (looked for closed_loop_trajectory.csv in {d}/mps_{stem}_vrs/slam, \
         {d}/mps/slam and {d}/slam); name it with --mps",
        vrs.display(),
        d = dir.display(),
    )
}

/// Runs `egovox infer`.
pub async fn run(args: InferArgs) -> anyhow::Result<()> {
    let input = classify(&args.input, args.mps.as_deref())?;
    let name = args
        .input
        .file_stem()
        .map_or_else(|| "input".to_string(), |n| n.to_string_lossy().to_string());
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/infer").join(&name));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let recording = match &input {
        InferInput::Recording(r) => r.clone(),
        InferInput::Folder(..) | InferInput::Vrs { .. } => {
            let rec = out.join("input.mcap");
            if rec.is_file() && !args.reimport {
                println!(
                    "using the import of an earlier run: {} (--reimport to redo it)",
                    rec.display()
                );
            } else {
                import_input(&input, &rec).await?;
            }
            rec
        }
    };
    let pipeline = PipelineArgs {
        recording: Some(recording),
        out: Some(out),
        pace: args.pace,
        rate: args.rate,
        no_record: false,
        surface: args.surface,
        occupancy_node: false,
        mesh_simplify_m: egovox_fuser::DEFAULT_SIMPLIFY_M,
        surface_distance: args.surface_distance,
        no_model: false,
        model: args.model,
        stride: args.stride,
        no_points: false,
        no_free_space: false,
        view: args.view,
        viewer: args.viewer,
        foxglove: args.foxglove,
        bus: args.bus,
    };
    crate::demo::run_pipeline(pipeline, true).await
}

/// Imports a folder or VRS input into `rec` (a blocking task: file work and maybe Python).
async fn import_input(input: &InferInput, rec: &Path) -> anyhow::Result<()> {
    let (kind, src, options) = match input {
        InferInput::Folder(kind, src) => (*kind, src.clone(), ImportOptions::default()),
        InferInput::Vrs { vrs, mps } => (
            ImportKind::Mps,
            mps.clone(),
            ImportOptions {
                vrs: Some(vrs.clone()),
                // The VRS comes through projectaria-tools ($EGOVOX_PYTHON, $EGOVOX_TOOLS_DIR).
                python: egovox_aria::PythonConfig::from_env(),
                ..Default::default()
            },
        ),
        InferInput::Recording(_) => return Ok(()),
    };
    println!(
        "importing {} ({}) into {}",
        src.display(),
        kind.name(),
        rec.display()
    );
    let rec_path = rec.to_path_buf();
    let partial = rec.with_extension("mcap.partial");
    let target = partial.clone();
    let report = tokio::task::spawn_blocking(move || import::import(kind, &src, &target, &options))
        .await
        .context("the import task failed")?
        .with_context(|| format!("importing into {}", rec_path.display()))?;
    // A finished import only: an interrupted one never looks like a cached one.
    std::fs::rename(&partial, rec)
        .with_context(|| format!("moving the import to {}", rec.display()))?;
    for (topic, n) in &report.topics {
        println!("  {topic:<22} {n:>7}");
    }
    if report.warning_count > 0 {
        println!(
            "  {} warnings (egovox import {} prints them)",
            report.warning_count,
            kind.name()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_are_recognised_by_their_files() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let rec = d.join("a.mcap");
        std::fs::write(&rec, b"").unwrap();
        assert_eq!(classify(&rec, None).unwrap(), InferInput::Recording(rec));

        let atek = d.join("seq");
        std::fs::create_dir(&atek).unwrap();
        std::fs::write(atek.join("shards-0000.tar"), b"").unwrap();
        assert_eq!(
            classify(&atek, None).unwrap(),
            InferInput::Folder(ImportKind::Atek, atek)
        );

        let ase = d.join("scene");
        std::fs::create_dir_all(ase.join("rgb")).unwrap();
        std::fs::write(ase.join("trajectory.csv"), b"").unwrap();
        assert_eq!(
            classify(&ase, None).unwrap(),
            InferInput::Folder(ImportKind::Ase, ase)
        );

        let vrs = d.join("rec1.vrs");
        std::fs::write(&vrs, b"").unwrap();
        let e = classify(&vrs, None).unwrap_err().to_string();
        assert!(e.contains("mps_rec1_vrs"), "{e}");
        let slam = d.join("mps_rec1_vrs/slam");
        std::fs::create_dir_all(&slam).unwrap();
        std::fs::write(slam.join("closed_loop_trajectory.csv"), b"").unwrap();
        assert_eq!(
            classify(&vrs, None).unwrap(),
            InferInput::Vrs {
                vrs: vrs.clone(),
                mps: slam.clone()
            }
        );

        let aeo = d.join("aeo_seq00");
        std::fs::create_dir_all(aeo.join("mps/slam")).unwrap();
        std::fs::write(aeo.join("main.vrs"), b"").unwrap();
        assert_eq!(
            classify(&aeo, None).unwrap(),
            InferInput::Folder(ImportKind::Aeo, aeo.clone())
        );
        // Its VRS alone finds the MPS folder beside it (mps/slam, as the downloader writes it).
        std::fs::write(aeo.join("mps/slam/closed_loop_trajectory.csv"), b"").unwrap();
        assert_eq!(
            classify(&aeo.join("main.vrs"), None).unwrap(),
            InferInput::Vrs {
                vrs: aeo.join("main.vrs"),
                mps: aeo.join("mps/slam")
            }
        );

        let mps_only = d.join("mps_rec1_vrs");
        let e = classify(&mps_only, None).unwrap_err().to_string();
        assert!(e.contains("no images"), "{e}");
        let empty = d.join("empty");
        std::fs::create_dir(&empty).unwrap();
        assert!(
            classify(&empty, None)
                .unwrap_err()
                .to_string()
                .contains("not a known layout")
        );
        assert!(
            classify(&d.join("nope"), None)
                .unwrap_err()
                .to_string()
                .contains("not found")
        );
    }
}
