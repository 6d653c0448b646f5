//! `egovox`: the one binary. Every node is a subcommand (`replay`, `record`, or `node NAME`),
//! `run` starts several nodes in one process on one shared zenoh session, `demo` runs the
//! pipeline on the shipped recording with a live progress line, and `inspect` describes a
//! recording. Library crates do the work; this file only parses flags and wires nodes together.

mod bench;
mod bench_val;
mod benchmark_cmd;
mod cli;
mod demo;
mod eval_cmd;
mod heap;
mod import_cmd;
mod infer_cmd;
mod model_cmd;
mod sim_cmd;
mod soak;
mod train_cmd;
mod tune_cmd;

use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use egovox_bus::{Bus, NodeContext, ShutdownToken};
use egovox_proto::v1;

use cli::{Cli, Command, ControlOp, FuserSourceArg, NodeCommand};

#[global_allocator]
static ALLOCATOR: heap::Counting = heap::Counting;

/// candle runs large elementwise ops on a thread pool of its own whose idle workers spin before
/// they park. Beside the cpu model's own parallel work (the crate's kernels on rayon) that
/// spinning takes the cores the compute needs: `egovox demo --pace lockstep --stride 0.1` ran at
/// a real-time factor of 1.20 with the pool and 1.40 without it. The released models' ViT and DPT
/// do large elementwise work that the pool speeds up (a `lite` snippet: 13.7 s with it, 15.3-15.8 s
/// without; docs/BENCHMARKS.md). So unless `CANDLE_NUM_THREADS` is set, a command line whose
/// `--model-config` names a released (DINOv2) model keeps the pool, and any other runs those ops
/// on the calling thread (`CANDLE_NUM_THREADS=1`: a pool without workers).
fn inline_candle_elementwise() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_some() {
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    let released = released_model_named(&args);
    if !released {
        // SAFETY: the first thing main does, before any other thread exists.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
}

/// Whether a command line's `--model-config FILE` (or `--model-config=FILE`) is a config of a
/// released model (a DINOv2 encoder); false without one or when the file does not load (the
/// command reports that itself).
fn released_model_named(args: &[String]) -> bool {
    let config =
        args.iter()
            .enumerate()
            .find_map(|(i, a)| match a.strip_prefix("--model-config") {
                Some("") => args.get(i + 1).cloned(),
                Some(v) => v.strip_prefix('=').map(String::from),
                None => None,
            });
    config.is_some_and(|c| {
        egovox_evl::config::EvlConfig::load(&c)
            .is_ok_and(|cfg| matches!(cfg.encoder, egovox_evl::config::EncoderConfig::Dinov2(_)))
    })
}

fn main() -> std::process::ExitCode {
    heap::limit_arenas();
    inline_candle_elementwise();
    let cli = Cli::parse();
    init_tracing(cli.verbose);
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match runtime.block_on(dispatch(cli.command)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn init_tracing(verbose: u8) {
    let default = match verbose {
        0 => "info,zenoh=warn",
        1 => "debug,zenoh=info",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

async fn dispatch(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Replay(a) => run_node(NodeCommand::Replayer(a)).await,
        Command::Record(a) => run_node(NodeCommand::Recorder(a)).await,
        Command::View(a) => run_node(NodeCommand::Viewer(a)).await,
        Command::Router(a) => run_router(a).await,
        Command::Health(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let r = bus
                .wait_for_nodes(&a.nodes, Duration::from_secs_f64(a.timeout.max(0.0)))
                .await;
            close(bus).await;
            match r {
                Ok(()) => {
                    println!("alive: {}", a.nodes.join(", "));
                    Ok(())
                }
                Err(e) => {
                    eprintln!("not healthy: {e}");
                    std::process::exit(1);
                }
            }
        }
        Command::Node { node } => run_node(node).await,
        Command::Inspect { recording, json } => {
            let report = egovox_recording::inspect(&recording)?;
            if json {
                println!("{}", report.to_json()?);
            } else {
                print!("{}", report.to_table());
            }
            Ok(())
        }
        Command::Run(a) => demo::run_pipeline(a, false).await,
        Command::Demo(a) => demo::run_pipeline(a, true).await,
        Command::Infer(a) => infer_cmd::run(*a).await,
        Command::Benchmark(a) => benchmark_cmd::run(*a).await,
        Command::Tune(c) => tune_cmd::run(c).await,
        Command::Soak(a) => soak::run(*a).await,
        Command::MakeRecording {
            out,
            seconds,
            no_points,
            no_gt,
        } => {
            let spec = egovox_recording::testgen::TestRecordingSpec {
                seconds,
                with_points: !no_points,
                with_gt_boxes: !no_gt,
                ..Default::default()
            };
            let s = egovox_recording::testgen::write_test_recording(&out, &spec)?;
            println!(
                "wrote {} messages ({} bytes) to {}",
                s.messages,
                s.file_bytes,
                out.display()
            );
            Ok(())
        }
        Command::Bench(a) => bench::run(a).await,
        // File work plus child processes: keep it off the async workers.
        Command::Eval(a) => blocking(move || eval_cmd::run(a)).await,
        Command::Train(a) => blocking(move || train_cmd::run(a)).await,
        Command::Import(a) => blocking(move || import_cmd::run(a)).await,
        Command::Export(a) => blocking(move || import_cmd::run_export(a)).await,
        Command::Model { cmd } => blocking(move || model_cmd::run(cmd)).await,
        Command::Sim(a) => blocking(move || sim_cmd::run(a)).await,
        Command::Control { op, bus } => {
            let bus = Bus::open(&bus.to_config()).await?;
            let cmd = match op {
                ControlOp::Status => v1::ReplayCommand {
                    op: v1::ReplayOp::Status as i32,
                    ..Default::default()
                },
                ControlOp::Pause => v1::ReplayCommand {
                    op: v1::ReplayOp::Pause as i32,
                    ..Default::default()
                },
                ControlOp::Resume => v1::ReplayCommand {
                    op: v1::ReplayOp::Resume as i32,
                    ..Default::default()
                },
                ControlOp::Step { n } => v1::ReplayCommand {
                    op: v1::ReplayOp::Step as i32,
                    steps: n,
                    ..Default::default()
                },
                ControlOp::Seek { seconds } => v1::ReplayCommand {
                    op: v1::ReplayOp::Seek as i32,
                    seek_s: seconds,
                    ..Default::default()
                },
                ControlOp::Rate { rate } => v1::ReplayCommand {
                    op: v1::ReplayOp::Rate as i32,
                    rate,
                    ..Default::default()
                },
            };
            let replies: Vec<v1::ReplayState> = bus
                .query(
                    egovox_proto::topics::CONTROL_REPLAY,
                    &cmd,
                    Duration::from_secs(5),
                )
                .await?;
            if replies.is_empty() {
                anyhow::bail!(
                    "no replayer answered on {}",
                    bus.key(egovox_proto::topics::CONTROL_REPLAY)
                );
            }
            for r in replies {
                if !r.error.is_empty() {
                    anyhow::bail!("replayer refused: {}", r.error);
                }
                println!(
                    "paused={} rate={} position={:.3}s published={} finished={}",
                    r.paused,
                    r.rate,
                    (r.position_ns - r.start_ns) as f64 / 1e9,
                    r.published,
                    r.finished
                );
            }
            Ok(())
        }
    }
}

async fn blocking(f: impl FnOnce() -> anyhow::Result<()> + Send + 'static) -> anyhow::Result<()> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| anyhow::anyhow!("worker thread failed: {e}"))?
}

/// Runs one node as its own process until it finishes or SIGINT/SIGTERM.
async fn run_node(node: NodeCommand) -> anyhow::Result<()> {
    let shutdown = ShutdownToken::new();
    egovox_bus::shutdown_on_signals(shutdown.clone());
    match node {
        NodeCommand::Replayer(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let s = egovox_replayer::run(ctx, a.to_config()).await?;
            eprintln!(
                "replayed {} messages in {:.2} s (lateness p50 {:.2} ms, p99 {:.2} ms)",
                s.published, s.wall_s, s.lateness_ms_p50, s.lateness_ms_p99
            );
            close(bus).await;
        }
        NodeCommand::Lifter(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let mut cfg =
                egovox_lifter::LifterNodeConfig::new(a.model.config_path(), a.model.weights_path());
            if !(a.stride.is_finite() && a.stride > 0.0) {
                anyhow::bail!("--stride must be positive seconds, got {}", a.stride);
            }
            cfg.backbone_weights = a.model.backbone_weights.clone();
            cfg.stride_ns = (a.stride * 1e9).round() as i64;
            cfg.t_frames = a.frames;
            cfg.compress = a.compress;
            cfg.ablation = egovox_evl::cpu::InputAblation {
                no_points: a.no_points,
                no_free_space: a.no_free_space,
            };
            cfg.stop_on_eos = a.stop_on_eos;
            let s = egovox_lifter::run(ctx, cfg)
                .await
                .context("lifter failed")?;
            eprintln!(
                "lifter: {} frames, {} point messages, {} rejected; {} volumes ({:.0} ms each)",
                s.frames,
                s.point_messages,
                s.rejected,
                s.volumes,
                1e3 * s.lift_s / s.volumes.max(1) as f64
            );
            close(bus).await;
        }
        NodeCommand::Detector(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let mut cfg = egovox_detector::DetectorNodeConfig::new(
                a.model.config_path(),
                a.model.weights_path(),
            );
            cfg.backbone_weights = a.model.backbone_weights.clone();
            cfg.det_thresh = a.det_thresh;
            cfg.occupancy = a.occupancy;
            cfg.upstream = Some(a.follow.clone());
            cfg.stop_on_eos = a.stop_on_eos;
            let s = egovox_detector::run(ctx, cfg)
                .await
                .context("detector failed")?;
            eprintln!(
                "detector: {} snippets, {} boxes, {} occupancy volumes, {} rejected ({:.0} ms each)",
                s.volumes,
                s.boxes,
                s.occupancy_volumes,
                s.rejected,
                1e3 * s.compute_s / s.volumes.max(1) as f64
            );
            close(bus).await;
        }
        NodeCommand::Occupancy(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let mut cfg = egovox_occupancy::OccupancyNodeConfig::new(
                a.model.config_path(),
                a.model.weights_path(),
            );
            cfg.backbone_weights = a.model.backbone_weights.clone();
            cfg.upstream = Some(a.follow.clone());
            cfg.stop_on_eos = a.stop_on_eos;
            let s = egovox_occupancy::run(ctx, cfg)
                .await
                .context("occupancy node failed")?;
            eprintln!(
                "occupancy: {} volumes, {} rejected ({:.0} ms each)",
                s.volumes,
                s.rejected,
                1e3 * s.compute_s / s.volumes.max(1) as f64
            );
            close(bus).await;
        }
        NodeCommand::Evaluator(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let cfg = egovox_evaluator::EvaluatorConfig {
                out_dir: a.out_dir.clone(),
                upstreams: a.follow.clone(),
                every: a.every,
                stop_on_eos: a.stop_on_eos,
                ..Default::default()
            };
            let s = egovox_evaluator::run(ctx, cfg)
                .await
                .context("evaluator failed")?;
            println!("{}", s.report.to_json());
            close(bus).await;
        }
        NodeCommand::Tracker(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let cfg = egovox_tracker::TrackerNodeConfig {
                tracker: match (&a.tracker_config, a.paper, a.released) {
                    (Some(p), _, _) => egovox_scene::TrackerConfig::from_json_file(p)?,
                    (None, true, _) => egovox_scene::TrackerConfig::paper(),
                    (None, false, true) => egovox_scene::TrackerConfig::released(),
                    // What the demo graph runs with the shipped model.
                    (None, false, false) => cli::ModelArgs::default().tracker()?,
                },
                state: a.state.clone(),
                snapshot_every: a.snapshot_every,
                stop_on_eos: a.stop_on_eos,
                upstream: a.follow.clone(),
            };
            let s = egovox_tracker::run(ctx, cfg)
                .await
                .context("tracker failed")?;
            if let Some(path) = &a.out_csv {
                write_scene_csv(path, &s.scene)?;
            }
            eprintln!(
                "tracker: {} updates, {} detections ({} boxes and {} messages rejected), {} scene boxes",
                s.updates,
                s.detections,
                s.rejected_boxes,
                s.rejected_messages,
                s.scene.boxes.len()
            );
            close(bus).await;
        }
        NodeCommand::Fuser(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let cfg = egovox_fuser::FuserConfig {
                source: match a.source {
                    FuserSourceArg::Occupancy => egovox_fuser::SurfaceSource::Occupancy,
                    FuserSourceArg::GtDepth => egovox_fuser::SurfaceSource::GtDepth,
                },
                depth_stream: a.depth_stream.clone(),
                occupancy: egovox_scene::OccupancyConfig {
                    voxel_m: a.voxel_m,
                    ..Default::default()
                },
                tsdf: egovox_scene::TsdfConfig {
                    voxel_m: a.voxel_m,
                    truncation_m: a.truncation_m,
                    ..Default::default()
                },
                mesh_every: a.mesh_every,
                max_message_bytes: a.max_mesh_message_bytes,
                simplify_m: a.mesh_simplify_m,
                stop_on_eos: a.stop_on_eos,
                upstream: a.follow.clone(),
            };
            let s = egovox_fuser::run(ctx, cfg).await.context("fuser failed")?;
            if let Some(path) = &a.out_ply {
                s.mesh
                    .write_ply(path, egovox_scene::PlyFormat::Binary)
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
            eprintln!(
                "fuser: {} inputs fused, {} rejected; mesh {} triangles",
                s.fused,
                s.rejected,
                s.mesh.triangles.len()
            );
            close(bus).await;
        }
        NodeCommand::Viewer(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let mut cfg = a.addrs.to_config();
            cfg.stop_on_eos = a.stop_on_eos;
            let listeners = egovox_viewer::Listeners::bind(&cfg).await?;
            // One line with both addresses, for people and for scripts (ports may be 0 = any).
            println!(
                "viewer: web page http://{} | Foxglove ws://{}",
                listeners.http_addr(),
                listeners.ws_addr()
            );
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let s = egovox_viewer::run(ctx, cfg, listeners)
                .await
                .context("viewer failed")?;
            eprintln!("{s}");
            close(bus).await;
        }
        NodeCommand::Recorder(a) => {
            let bus = Bus::open(&a.bus.to_config()).await?;
            let ctx = NodeContext::new(&bus, &a.name, a.pace, shutdown).await?;
            let s = egovox_recorder::run(ctx, a.to_config())
                .await
                .context("recorder failed")?;
            eprintln!(
                "recorded {} messages ({} bytes) to {}",
                s.messages,
                s.bytes,
                s.path.display()
            );
            close(bus).await;
        }
    }
    Ok(())
}

/// `egovox router`: zenoh in router mode, with its own liveliness token and stats, until a signal.
async fn run_router(a: cli::RouterArgs) -> anyhow::Result<()> {
    // Flags win; then the config file's endpoints; loopback 7447 when neither says.
    let listen = if !a.listen.is_empty() {
        a.listen.clone()
    } else if a.zenoh_config.is_some() {
        Vec::new()
    } else {
        vec!["tcp/127.0.0.1:7447".to_string()]
    };
    let cfg = egovox_bus::BusConfig {
        namespace: a.namespace.clone(),
        mode: egovox_bus::SessionMode::Router,
        connect: a.connect.clone(),
        listen: listen.clone(),
        config_file: a.zenoh_config.clone(),
        multicast_scouting: false,
        shared_memory: false,
    };
    let bus = Bus::open(&cfg).await?;
    let shutdown = egovox_bus::ShutdownToken::new();
    egovox_bus::shutdown_on_signals(shutdown.clone());
    let ctx = NodeContext::new(&bus, &a.name, egovox_bus::Pace::Realtime, shutdown.clone()).await?;
    ctx.announce().await?;
    let shown = if listen.is_empty() {
        "the endpoints of the config file".to_string()
    } else {
        listen.join(", ")
    };
    println!(
        "router {} listening on {shown} (zenoh id {})",
        a.name,
        bus.session().zid()
    );
    shutdown.cancelled().await;
    ctx.close().await;
    close(bus).await;
    Ok(())
}

async fn close(bus: Bus) {
    if let Err(e) = bus.session().close().await {
        tracing::debug!(error = %e, "session close");
    }
}

/// The scene boxes in efm3d's OBB CSV format, all rows at the scene's stamp.
pub fn write_scene_csv(
    path: &std::path::Path,
    scene: &egovox_proto::v1::Boxes,
) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let t = scene.header.as_ref().map_or(0, |h| h.stamp_ns);
    egovox_aria::write_obb_rows(
        std::io::BufWriter::new(file),
        scene.boxes.iter().map(|b| (t, b)),
    )
    .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::released_model_named;

    #[test]
    fn released_models_are_told_from_the_command_line() {
        let configs = concat!(env!("CARGO_MANIFEST_DIR"), "/../../crates/evl/configs");
        let args = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let lite = format!("{configs}/lite.json");
        let cpu = format!("{configs}/cpu.json");
        assert!(released_model_named(&args(&[
            "egovox",
            "demo",
            "--model-config",
            &lite
        ])));
        assert!(released_model_named(&args(&[
            "egovox",
            "demo",
            &format!("--model-config={lite}")
        ])));
        assert!(!released_model_named(&args(&[
            "egovox",
            "demo",
            "--model-config",
            &cpu
        ])));
        assert!(!released_model_named(&args(&["egovox", "demo"])));
        assert!(!released_model_named(&args(&[
            "egovox",
            "demo",
            "--model-config"
        ])));
        assert!(!released_model_named(&args(&[
            "egovox",
            "demo",
            "--model-config",
            "/no/such/config.json"
        ])));
    }
}
