//! `egovox import KIND SRC -o OUT.mcap` and `egovox export obbs REC.mcap --topic T -o boxes.csv`:
//! flags mapped onto `egovox_import`. Both commands are synchronous file work (the VRS
//! path also runs `python3 tools/vrs_export.py`); call them from a blocking context.

use std::path::PathBuf;

use anyhow::Context;
use egovox_aria::PythonConfig;
use egovox_import::{self as import, ImportKind, ImportOptions};
use egovox_proto::v1;

/// Source layouts of `egovox import`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImportKindArg {
    /// Aria Synthetic Environments scene folder (also egovox's simulator output).
    Ase,
    /// MPS SLAM output folder (optionally with --vrs for images).
    Mps,
    /// Aria Digital Twin sequence folder (images from its video.vrs).
    Adt,
    /// Aria Everyday Objects sequence folder (main.vrs, MPS outputs, GT as efm3d reads it).
    Aeo,
    /// A folder of ATEK WebDataset shards of one sequence (shards-0000.tar, ...).
    Atek,
}

impl From<ImportKindArg> for ImportKind {
    fn from(k: ImportKindArg) -> Self {
        match k {
            ImportKindArg::Ase => ImportKind::Ase,
            ImportKindArg::Mps => ImportKind::Mps,
            ImportKindArg::Adt => ImportKind::Adt,
            ImportKindArg::Aeo => ImportKind::Aeo,
            ImportKindArg::Atek => ImportKind::Atek,
        }
    }
}

/// Flags of `egovox import`.
#[derive(clap::Args, Debug)]
pub struct ImportArgs {
    /// Source layout.
    #[arg(value_enum)]
    pub kind: ImportKindArg,
    /// Source folder (ASE scene, MPS `slam/` or its parent, ADT or AEO sequence, ATEK shards).
    pub src: PathBuf,
    /// Output recording (.mcap).
    #[arg(short, long)]
    pub out: PathBuf,
    /// VRS recording with the images (MPS: optional; ADT: default SRC/video.vrs; AEO:
    /// SRC/main.vrs).
    #[arg(long)]
    pub vrs: Option<PathBuf>,
    /// ADT depth VRS (default SRC/depth_images.vrs when present).
    #[arg(long)]
    pub depth_vrs: Option<PathBuf>,
    /// Import no images even when a VRS file is there.
    #[arg(long)]
    pub no_images: bool,
    /// Resize RGB frames to N x N with an area filter (calibration rescaled).
    #[arg(long, value_name = "N")]
    pub resize_rgb: Option<u32>,
    /// Resize SLAM frames to WxH with an area filter (same factor on both axes).
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    pub resize_slam: Option<(u32, u32)>,
    /// JPEG quality of re-encoded images (1-100).
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    /// Re-encode every frame (PNG or JPEG) as JPEG at --jpeg-quality (default: keep the bytes).
    #[arg(long)]
    pub reencode_jpeg: bool,
    /// Keep the GT depth of every Nth frame of each stream.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub depth_every: u32,
    /// Streams whose GT depth is imported, comma-separated (default: all).
    #[arg(long, value_delimiter = ',', value_name = "STREAMS")]
    pub depth_streams: Option<Vec<String>>,
    /// zstd level of the output's chunks (1-22; 19 for files that ship, 3 is fast).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(i32).range(1..=22))]
    pub zstd_level: i32,
    /// Store GT depth as 16-bit PNG (lossless, about 2.5x smaller) instead of raw u16.
    #[arg(long)]
    pub depth_png: bool,
    /// Recording id (default: KIND-<source folder name>).
    #[arg(long)]
    pub recording_id: Option<String>,
    /// Treat every warning (skipped row, clamped pose, unknown label) as an error.
    #[arg(long)]
    pub strict: bool,
    /// At most this many points per sensor/points message (EFM3D: 20000).
    #[arg(long, default_value_t = 20_000)]
    pub max_points_per_frame: usize,
    /// Frames at most this far outside the trajectory take its end pose (ms).
    #[arg(long, default_value_t = 20.0)]
    pub pose_tolerance_ms: f64,
    /// Frames in a trajectory gap longer than this are skipped (ms).
    #[arg(long, default_value_t = 100.0)]
    pub max_pose_gap_ms: f64,
    /// MPS without VRS: do not write the image-less pose/calibration frames.
    #[arg(long)]
    pub no_pose_frames: bool,
    /// Python interpreter with projectaria-tools (default $EGOVOX_PYTHON or python3).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Folder holding vrs_export.py (default $EGOVOX_TOOLS_DIR, else a tools/ folder above the
    /// binary or the current directory, else the source tree's).
    #[arg(long)]
    pub tools_dir: Option<PathBuf>,
    /// GT mesh (PLY) for gt/mesh, for sources without one (ATEK: ase_mesh/scene_ply_<id>.ply).
    #[arg(long)]
    pub gt_mesh: Option<PathBuf>,
    /// Also write the import report as JSON to this file.
    #[arg(long)]
    pub report_json: Option<PathBuf>,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}` is not WxH (e.g. 320x240)"))?;
    let n = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|_| format!("`{v}` in `{s}` is not a size"))
    };
    Ok((n(w)?, n(h)?))
}

fn ms_to_ns(ms: f64, flag: &str) -> anyhow::Result<i64> {
    anyhow::ensure!(
        ms.is_finite() && ms >= 0.0,
        "--{flag} must be a non-negative number of ms"
    );
    Ok((ms * 1e6).round() as i64)
}

/// Runs `egovox import`: imports, prints the summary (topics, inputs, notes, warnings).
pub fn run(args: ImportArgs) -> anyhow::Result<()> {
    let options = ImportOptions {
        recording_id: args.recording_id.clone(),
        vrs: args.vrs.clone(),
        depth_vrs: args.depth_vrs.clone(),
        no_images: args.no_images,
        resize_rgb: args.resize_rgb,
        resize_slam: args.resize_slam,
        jpeg_quality: args.jpeg_quality,
        reencode_jpeg: args.reencode_jpeg,
        depth_every: args.depth_every,
        depth_streams: args.depth_streams.clone(),
        depth_encoding: if args.depth_png {
            v1::DepthEncoding::PngU16Mm
        } else {
            v1::DepthEncoding::U16Mm
        },
        strict: args.strict,
        max_points_per_frame: args.max_points_per_frame,
        pose_tolerance_ns: ms_to_ns(args.pose_tolerance_ms, "pose-tolerance-ms")?,
        max_pose_gap_ns: ms_to_ns(args.max_pose_gap_ms, "max-pose-gap-ms")?,
        pose_only_frames: !args.no_pose_frames,
        python: PythonConfig::from_env().overridden(args.python.clone(), args.tools_dir.clone()),
        writer: egovox_recording::WriterOptions {
            compression_level: args.zstd_level,
            ..Default::default()
        },
        gt_mesh: args.gt_mesh.clone(),
    };
    let kind: ImportKind = args.kind.into();
    let report = import::import(kind, &args.src, &args.out, &options).with_context(|| {
        format!(
            "importing {} {} into {}",
            kind.name(),
            args.src.display(),
            args.out.display()
        )
    })?;
    print!("{}", report.to_text());
    if let Some(p) = &args.report_json {
        let json =
            serde_json::to_string_pretty(&report).context("serialising the import report")?;
        std::fs::write(p, json).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// What `egovox export` writes.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportWhat {
    /// A Boxes topic as efm3d's OBB CSV (time_ns, pose, scale, name, instance, sem_id, prob).
    Obbs,
    /// The scene and sensor topics in Foxglove's well-known schemas, as an MCAP that opens in
    /// Foxglove with a 3D panel (layout: docs/foxglove-layout.json).
    Foxglove,
}

/// Flags of `egovox export`.
#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// What to export.
    #[arg(value_enum)]
    pub what: ExportWhat,
    /// The recording to read.
    pub recording: PathBuf,
    /// Topic carrying egovox.v1.Boxes (obbs).
    #[arg(long, default_value = "gt/obbs")]
    pub topic: String,
    /// Output file (CSV for obbs, MCAP for foxglove).
    #[arg(short, long)]
    pub out: PathBuf,
    /// obbs: one row per instance, its last box (the scene at the end), instead of every box of
    /// every message.
    #[arg(long)]
    pub scene: bool,
}

/// Runs `egovox export`.
pub fn run_export(args: ExportArgs) -> anyhow::Result<()> {
    match args.what {
        ExportWhat::Foxglove => {
            let s = egovox_viz::export_foxglove(&args.recording, &args.out)
                .with_context(|| format!("exporting {} for Foxglove", args.recording.display()))?;
            print_foxglove_export(&s);
        }
        ExportWhat::Obbs => {
            let rows = if args.scene {
                import::ExportRows::LatestPerInstance
            } else {
                import::ExportRows::Every
            };
            let s = import::export_obbs(&args.recording, &args.topic, &args.out, rows)
                .with_context(|| {
                    format!("exporting `{}` of {}", args.topic, args.recording.display())
                })?;
            println!(
                "wrote {} boxes of {} messages on `{}` to {}",
                s.rows,
                s.messages,
                args.topic,
                s.path.display()
            );
        }
    }
    Ok(())
}

/// The summary lines of a Foxglove export.
pub fn print_foxglove_export(s: &egovox_viz::ExportSummary) {
    println!(
        "wrote {} (Foxglove schemas) from {}: {} messages used, {} on other topics, {} rejected; {} tracked boxes at the end",
        s.output.display(),
        s.input.display(),
        s.used,
        s.skipped,
        s.rejected,
        s.final_tracks
    );
    for (topic, n) in &s.written {
        println!("  {topic:<20} {n:>6}");
    }
    for e in &s.first_errors {
        println!("  rejected: {e}");
    }
}
