//! `egovox run` and `egovox demo`: the pipeline's nodes in one process on one zenoh session.
//!
//! For now the pipeline is replayer -> recorder; the model, tracker, fuser and evaluator nodes
//! join it as they are built. `demo` adds a live progress line and a final summary.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use egovox_bus::{Bus, NodeContext, ShutdownToken};
use egovox_recording::RecordingReader;
use egovox_replayer::{ReplayHandle, ReplayerConfig};

use crate::cli::{PipelineArgs, SurfaceArg};

/// The shipped default recording: `recordings/sim-demo.mcap` (a 60 s simulated scene) from the
/// working directory, else from the source tree the binary was built from.
fn default_recording() -> PathBuf {
    let here = PathBuf::from("recordings/sim-demo.mcap");
    if here.exists() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recordings/sim-demo.mcap")
}

pub async fn run_pipeline(args: PipelineArgs, demo: bool) -> anyhow::Result<()> {
    let recording = match &args.recording {
        Some(r) => r.clone(),
        None if demo => default_recording(),
        None => bail!("egovox run needs --recording FILE"),
    };
    if !recording.exists() {
        bail!("recording not found: {}", recording.display());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let out_file = args.out.join("recording.mcap");

    let shutdown = ShutdownToken::new();
    egovox_bus::shutdown_on_signals(shutdown.clone());
    let bus = Bus::open(&args.bus.to_config()).await?;
    let mut sinks = Vec::new();

    let recorder = if args.no_record {
        None
    } else {
        let ctx = NodeContext::new(&bus, "recorder", args.pace, shutdown.clone()).await?;
        let cfg = egovox_recorder::RecorderConfig {
            out: out_file.clone(),
            stop_on_eos: true,
            ..Default::default()
        };
        sinks.push("recorder".to_string());
        Some(tokio::spawn(egovox_recorder::run(ctx, cfg)))
    };

    let fuser = match args.surface {
        SurfaceArg::GtDepth => {
            let ctx = NodeContext::new(&bus, "fuser", args.pace, shutdown.clone()).await?;
            let cfg = egovox_fuser::FuserConfig {
                source: egovox_fuser::SurfaceSource::GtDepth,
                stop_on_eos: true,
                ..Default::default()
            };
            sinks.push("fuser".to_string());
            Some(tokio::spawn(egovox_fuser::run(ctx, cfg)))
        }
        SurfaceArg::None => None,
    };

    let handle = ReplayHandle::default();
    let replay_cfg = ReplayerConfig {
        recording: recording.clone(),
        rate: args.rate,
        pace: args.pace,
        wait_for: sinks,
        ..Default::default()
    };
    let ctx = NodeContext::new(&bus, "replayer", args.pace, shutdown.clone()).await?;
    let replayer = tokio::spawn(egovox_replayer::run_with_handle(
        ctx,
        replay_cfg,
        handle.clone(),
    ));

    let started = Instant::now();
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = (demo && tty).then(|| progress_bar(&recording));
    let mut last_line = Instant::now();
    while !replayer.is_finished() {
        tokio::time::sleep(Duration::from_millis(100)).await;
        if !demo {
            continue;
        }
        let s = handle.status();
        let line = format!(
            "t={:.1}s lateness p99 {:.1} ms",
            s.position_ns.saturating_sub(s.start_ns) as f64 / 1e9,
            s.lateness_ms[1]
        );
        match &bar {
            Some(bar) => {
                bar.set_length(s.total.max(1));
                bar.set_position(s.published);
                bar.set_message(line);
            }
            // Not a terminal (CI, pipes): one plain line a second.
            None if last_line.elapsed() >= Duration::from_secs(1) => {
                last_line = Instant::now();
                eprintln!(
                    "[{:>6.1}s] {}/{} messages {line}",
                    started.elapsed().as_secs_f64(),
                    s.published,
                    s.total
                );
            }
            None => {}
        }
    }
    let replay = replayer.await.context("replayer task")??;
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let record = match recorder {
        Some(r) => Some(r.await.context("recorder task")??),
        None => None,
    };
    let surface = match fuser {
        Some(f) => Some(f.await.context("fuser task")??),
        None => None,
    };
    let wall = started.elapsed().as_secs_f64();
    if let Err(e) = bus.session().close().await {
        tracing::debug!(error = %e, "session close");
    }

    println!(
        "egovox {} — {}",
        if demo { "demo" } else { "run" },
        recording.display()
    );
    println!(
        "  pace {:?}, rate {}, wall {:.2} s for {:.2} s of recording",
        args.pace, args.rate, wall, replay.recording_s
    );
    println!(
        "  replayed {} messages; realtime lateness p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        replay.published, replay.lateness_ms_p50, replay.lateness_ms_p99, replay.lateness_ms_max
    );
    println!("  {:<24} {:>10} {:>10}", "topic", "replayed", "recorded");
    for (topic, n) in &replay.per_topic {
        let rec = record
            .as_ref()
            .and_then(|r| r.per_topic.get(topic))
            .copied();
        println!(
            "  {:<24} {:>10} {:>10}",
            topic,
            n,
            rec.map_or("-".into(), |r| r.to_string())
        );
    }
    if let Some(r) = &record {
        let lost = replay.published.saturating_sub(r.messages);
        println!(
            "  recorded {} messages ({} bytes) to {}; lost {lost}",
            r.messages,
            r.bytes,
            r.path.display()
        );
        // Read it back: the output must be a complete, indexed MCAP file.
        let back = RecordingReader::open(&r.path)?;
        if back.recovery().is_some() || back.message_count() != r.messages {
            bail!("recorded file {} is incomplete", r.path.display());
        }
    }
    if let Some(f) = &surface {
        let path = args.out.join("mesh.ply");
        f.mesh
            .write_ply(&path, egovox_scene::PlyFormat::Binary)
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!(
            "  surface (GT-depth TSDF): {} depth frames fused, {} rejected; mesh {} vertices, {} triangles, {:.1} m^2; grid {:.1} MB; written to {}",
            f.fused,
            f.rejected,
            f.mesh.vertices.len(),
            f.mesh.triangles.len(),
            f.mesh.area(),
            f.grid_bytes as f64 / 1e6,
            path.display()
        );
    }
    Ok(())
}

fn progress_bar(recording: &Path) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(1);
    bar.set_draw_target(indicatif::ProgressDrawTarget::stderr_with_hz(10));
    let style = indicatif::ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} msgs {msg}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_prefix(recording.display().to_string());
    bar
}
