//! `egovox run` and `egovox demo`: the pipeline's nodes in one process on one zenoh session.
//!
//! The graph: replayer -> lifter -> detector -> tracker, detector -> fuser on the occupancy the
//! detector computes from the same 3D net pass (with `--occupancy-node`: lifter -> occupancy ->
//! fuser, the 3D net run a second time; or the fuser on the recording's GT depth), and the
//! recorder on the data topics. In lockstep each
//! node follows the clock its upstream relays, and the replayer is paced by the recorder, the
//! tracker and the fuser (the ends of the chains). `demo` adds a live progress line (replay
//! position, snippets, boxes of the last snippet, tracked boxes) and a final summary; with
//! `--out DIR` it writes DIR/scene_obbs.csv (efm3d format) and DIR/mesh.ply; `--foxglove` adds
//! DIR/foxglove.mcap, and `--view` serves the scene live (Foxglove WebSocket and the web page)
//! and keeps serving it after the run until Ctrl-C.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use std::sync::{Arc, Mutex};

use anyhow::{Context, bail};
use egovox_bus::{Bus, NodeContext, ShutdownToken};
use egovox_metrics::{ASE_CLASSES, Report, Runtime};
use egovox_proto::{topics, v1};
use egovox_recording::RecordingReader;
use egovox_replayer::{ReplayHandle, ReplayStatus, ReplayerConfig};

use crate::cli::{PipelineArgs, SurfaceArg};

/// The shipped default recording: `recordings/sim-demo.mcap` (a 60 s simulated scene) from the
/// working directory, else from the source tree the binary was built from.
pub(crate) fn default_recording() -> PathBuf {
    let here = PathBuf::from("recordings/sim-demo.mcap");
    if here.exists() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recordings/sim-demo.mcap")
}

/// Prints unless `quiet` (the bench runs the graph many times and reports itself).
macro_rules! say {
    ($quiet:expr, $($t:tt)*) => {
        if !$quiet {
            println!($($t)*);
        }
    };
}

/// The topics the recorder of a run records by default: the data and what the chains make of it
/// (not the lifted volumes: tens of MB each).
const RECORDED: [&str; 4] = ["sensor/**", "gt/**", "pred/**", "scene/**"];

/// Called about every 100 ms while the replay runs, with its status and the bus; returns true
/// to end the replay there (as if the recording ended).
pub type Monitor = Box<dyn FnMut(&ReplayStatus, &Bus) -> bool + Send>;

/// How [`run_graph`] runs and what it prints.
#[derive(Default)]
pub struct GraphOptions {
    /// The shipped recording when none is given, and a live progress line.
    pub demo: bool,
    /// Print nothing (the bench and the soak report themselves).
    pub quiet: bool,
    /// Start the recording over at its end until the monitor ends the replay.
    pub looping: bool,
    /// Topics the recorder records; None = [`RECORDED`].
    pub record_topics: Option<Vec<String>>,
    /// Where the run's files go when the command line names no `--out`.
    pub default_out: Option<PathBuf>,
    pub monitor: Option<Monitor>,
    /// Replay only up to this many seconds after the recording's start.
    pub end_s: Option<f64>,
}

/// `egovox run` / `egovox demo`: runs the graph and prints its summary.
pub async fn run_pipeline(args: PipelineArgs, demo: bool) -> anyhow::Result<()> {
    let opts = GraphOptions {
        demo,
        ..Default::default()
    };
    run_graph(args, opts).await.map(|_| ())
}

/// A node task of the graph.
type Task<T> = tokio::task::JoinHandle<anyhow::Result<T>>;

/// A model node's summary line and its cost.
type ModelNodeReport = (String, ModelCost);

/// What a model node spent, per snippet, as the report's runtime section holds it.
enum ModelCost {
    Lift { ms: f64, volumes: u64, dropped: u64 },
    Detect { ms: f64 },
    Occupancy { ms: f64 },
}

impl ModelCost {
    fn add_to(self, r: &mut Runtime) {
        match self {
            Self::Lift {
                ms,
                volumes,
                dropped,
            } => {
                r.lift_ms_per_snippet = Some(ms);
                r.lifted_snippets = Some(volumes);
                r.lifter_dropped = Some(dropped);
            }
            Self::Detect { ms } => r.detect_ms_per_snippet = Some(ms),
            Self::Occupancy { ms } => r.occupancy_ms_per_snippet = Some(ms),
        }
    }
}

/// The nodes of a run, started and announced, before the replayer starts.
struct Nodes {
    model_nodes: Vec<Task<ModelNodeReport>>,
    tracker: Option<Task<egovox_tracker::TrackerSummary>>,
    fuser: Option<Task<egovox_fuser::FuserSummary>>,
    recorder: Option<Task<egovox_recorder::RecordSummary>>,
    evaluator: Task<egovox_evaluator::EvaluatorSummary>,
    /// The nodes that pace the replayer in lockstep (the ends of the chains and the sinks).
    sinks: Vec<String>,
    /// Every node the replayer waits for before its first tick.
    all: Vec<String>,
}

/// What the nodes of a run returned once the stream ended.
struct Finished {
    record: Option<egovox_recorder::RecordSummary>,
    node_lines: Vec<String>,
    /// The model nodes' costs.
    runtime: Runtime,
    scene: Option<egovox_tracker::TrackerSummary>,
    surface: Option<egovox_fuser::FuserSummary>,
    eval: egovox_evaluator::EvaluatorSummary,
}

/// Runs the graph on a recording until its end (or until the monitor ends a looping replay);
/// returns the evaluation report (with the runtime section).
pub async fn run_graph(args: PipelineArgs, mut opts: GraphOptions) -> anyhow::Result<Report> {
    let (demo, quiet) = (opts.demo, opts.quiet);
    let recording = match &args.recording {
        Some(r) => r.clone(),
        None if demo => default_recording(),
        None => bail!("egovox run needs --recording FILE"),
    };
    let out_dir = args
        .out
        .clone()
        .or_else(|| opts.default_out.clone())
        .unwrap_or_else(|| PathBuf::from("out/demo"));
    if !recording.exists() {
        bail!("recording not found: {}", recording.display());
    }
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let out_file = out_dir.join("recording.mcap");

    let shutdown = ShutdownToken::new();
    egovox_bus::shutdown_on_signals(shutdown.clone());
    let bus = Bus::open(&args.bus.to_config()).await?;
    if args.foxglove && args.no_record {
        bail!("--foxglove converts the recorded run: drop --no-record");
    }
    let viewer = start_viewer(&args, &bus, &shutdown).await?;
    if args.surface == SurfaceArg::Occupancy && args.no_model {
        bail!(
            "--surface occupancy needs the model (drop --no-model or pick --surface gt-depth|none)"
        );
    }
    let model = load_model(&args)?;
    let record_topics = opts
        .record_topics
        .clone()
        .unwrap_or_else(|| RECORDED.map(String::from).to_vec());
    let recorded =
        egovox_recording::TopicFilter::globs(&record_topics).context("the recorder's topics")?;
    let nodes = start_nodes(
        &args,
        &bus,
        &shutdown,
        &model,
        &out_file,
        &out_dir,
        record_topics,
    )
    .await?;
    let live = LiveCounts::subscribe(&bus, Arc::new(egovox_bus::NodeStats::new("demo"))).await?;

    // Every node must be up before the first tick: a tick relayed to a node that is still
    // loading its model would be lost, and the chain behind it would never report progress.
    let mut all_nodes = nodes.all.clone();
    if viewer.is_some() {
        all_nodes.push("viewer".to_string());
    }
    bus.wait_for_nodes(&all_nodes, Duration::from_secs(60))
        .await
        .context("waiting for the pipeline's nodes")?;
    let handle = ReplayHandle::default();
    let replay_cfg = ReplayerConfig {
        recording: recording.clone(),
        rate: args.rate,
        pace: args.pace,
        looping: opts.looping,
        end_s: opts.end_s,
        wait_for: nodes.sinks.clone(),
        // A lockstep stall is an error after this long without progress from the sinks. The
        // released variants spend tens of seconds per snippet on a CPU (docs/BENCHMARKS.md), so
        // their snippets get ten minutes; the cpu model's the replayer's default.
        timeout_s: match model.as_deref() {
            Some(egovox_evl::model::EvlModel::Released(_)) => 600.0,
            _ => ReplayerConfig::default().timeout_s,
        },
        ..Default::default()
    };
    let ctx = NodeContext::new(&bus, "replayer", args.pace, shutdown.clone()).await?;
    let replayer = tokio::spawn(egovox_replayer::run_with_handle(
        ctx,
        replay_cfg,
        handle.clone(),
    ));

    let started = Instant::now();
    follow_replay(
        &replayer, &handle, &bus, &mut opts, &recording, &live, started,
    )
    .await;
    let replay = replayer.await.context("replayer task")??;
    let done = nodes.finish().await?;
    let wall = started.elapsed().as_secs_f64();

    print_run(
        quiet, demo, &args, &recording, wall, &replay, &done, &recorded,
    )?;
    print_live_counts(quiet, &live);
    if let Some(t) = &done.scene {
        let path = out_dir.join("scene_obbs.csv");
        crate::write_scene_csv(&path, &t.scene)?;
        let mut per_class: std::collections::BTreeMap<&str, usize> = Default::default();
        for b in &t.scene.boxes {
            *per_class.entry(b.class_name.as_str()).or_default() += 1;
        }
        let classes: Vec<String> = per_class.iter().map(|(c, n)| format!("{c} {n}")).collect();
        say!(
            quiet,
            "  scene (tracker): {} updates, {} detections; {} tracked boxes ({}); written to {}",
            t.updates,
            t.detections,
            t.scene.boxes.len(),
            classes.join(", "),
            path.display()
        );
    }
    let mut report = run_report(&args, wall, &replay, done.runtime, &done.eval);
    report.runtime.snippet_latency_ms = live.latency();
    let files = report
        .write(
            &out_dir,
            done.eval.snippet_metrics.as_ref(),
            done.eval.surface.as_ref(),
            &ASE_CLASSES,
        )
        .with_context(|| format!("writing the report into {}", out_dir.display()))?;
    if !quiet {
        print!("{}", report.to_lines());
    }
    say!(
        quiet,
        "  report: {}",
        files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    if let Some(f) = &done.surface {
        write_surface(quiet, &args, f, &out_dir)?;
    }
    if args.foxglove {
        let path = out_dir.join("foxglove.mcap");
        let s = egovox_viz::export_foxglove(&out_file, &path)
            .with_context(|| format!("exporting {} for Foxglove", out_file.display()))?;
        if !quiet {
            crate::import_cmd::print_foxglove_export(&s);
        }
    }
    if let Some(v) = viewer {
        say!(
            quiet,
            "viewer: the run is over; still serving its scene until Ctrl-C"
        );
        shutdown.cancelled().await;
        let s = v.await.context("viewer task")??;
        say!(quiet, "{s}");
    }
    if let Err(e) = bus.session().close().await {
        tracing::debug!(error = %e, "session close");
    }
    Ok(report)
}

/// With `--view`: binds the viewer's ports (a port in use is an error before anything starts)
/// and starts the viewer node.
async fn start_viewer(
    args: &PipelineArgs,
    bus: &Bus,
    shutdown: &ShutdownToken,
) -> anyhow::Result<Option<Task<egovox_viewer::ViewerSummary>>> {
    if !args.view {
        return Ok(None);
    }
    let cfg = args.viewer.to_config();
    let listeners = egovox_viewer::Listeners::bind(&cfg).await?;
    println!(
        "viewer: web page http://{} | Foxglove ws://{}",
        listeners.http_addr(),
        listeners.ws_addr()
    );
    let ctx = NodeContext::new(bus, "viewer", args.pace, shutdown.clone()).await?;
    Ok(Some(tokio::spawn(egovox_viewer::run(ctx, cfg, listeners))))
}

/// The model, loaded once before anything starts (a missing or mismatched weight file names
/// the first bad key) and shared by the three model nodes; None with `--no-model`.
fn load_model(args: &PipelineArgs) -> anyhow::Result<Option<Arc<egovox_evl::model::EvlModel>>> {
    if args.no_model {
        return Ok(None);
    }
    let (model_config, weights) = (args.model.config_path(), args.model.weights_path());
    let files = args.model.files();
    let t0 = std::time::Instant::now();
    let m = egovox_evl::model::EvlModel::load(&files).with_context(|| {
        format!(
            "model {} with {}",
            model_config.display(),
            weights.display()
        )
    })?;
    println!(
        "model: `{}` ({:.1} M parameters) from {} in {:.1} s",
        m.variant(),
        m.num_parameters() as f64 / 1e6,
        weights.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(Some(Arc::new(m)))
}

/// Starts every node of the graph but the replayer (and the viewer): the model chain (lifter,
/// detector, tracker), the surface chain (occupancy and fuser, or the fuser on GT depth), the
/// recorder and the evaluator, each following the clock of the node before it.
async fn start_nodes(
    args: &PipelineArgs,
    bus: &Bus,
    shutdown: &ShutdownToken,
    model: &Option<Arc<egovox_evl::model::EvlModel>>,
    out_file: &Path,
    out_dir: &Path,
    record_topics: Vec<String>,
) -> anyhow::Result<Nodes> {
    // The fuser's settings are refused before any node starts.
    egovox_fuser::FuserConfig {
        simplify_m: args.mesh_simplify_m,
        ..Default::default()
    }
    .check()?;
    let node = |name: &'static str| NodeContext::new(bus, name, args.pace, shutdown.clone());
    let (model_config, weights) = (args.model.config_path(), args.model.weights_path());
    let mut sinks = Vec::new();
    let mut all = Vec::new();
    let mut model_nodes = Vec::new();
    let mut tracker = None;
    // One 3D net pass for the boxes and the surface unless the occupancy node is asked for.
    let shared_trunk = args.surface == SurfaceArg::Occupancy && !args.occupancy_node;
    if model.is_some() {
        let ctx = node("lifter").await?;
        let mut cfg = egovox_lifter::LifterNodeConfig::new(model_config.clone(), weights.clone());
        cfg.preloaded = model.clone();
        cfg.stride_ns = (args.stride * 1e9).round() as i64;
        cfg.ablation = egovox_evl::cpu::InputAblation {
            no_points: args.no_points,
            no_free_space: args.no_free_space,
        };
        cfg.stop_on_eos = true;
        model_nodes.push(tokio::spawn(async move {
            let s = egovox_lifter::run(ctx, cfg).await?;
            let ms = 1e3 * s.lift_s / s.volumes.max(1) as f64;
            anyhow::Ok((
                format!(
                    "lifter: {} frames, {} point messages, {} rejected, {} dropped; {} volumes, \
                     {ms:.0} ms each; encoder ran on {} frames, {} reused",
                    s.frames,
                    s.point_messages,
                    s.rejected,
                    s.dropped,
                    s.volumes,
                    s.encoded_frames,
                    s.reused_frames
                ),
                ModelCost::Lift {
                    ms,
                    volumes: s.volumes,
                    dropped: s.dropped,
                },
            ))
        }));
        let ctx = node("detector").await?;
        let mut cfg =
            egovox_detector::DetectorNodeConfig::new(model_config.clone(), weights.clone());
        cfg.preloaded = model.clone();
        cfg.occupancy = shared_trunk;
        cfg.stop_on_eos = true;
        model_nodes.push(tokio::spawn(async move {
            let s = egovox_detector::run(ctx, cfg).await?;
            let ms = 1e3 * s.compute_s / s.volumes.max(1) as f64;
            let occupancy = match shared_trunk {
                true => format!(
                    " (and {} occupancy volumes from the same 3D net pass)",
                    s.occupancy_volumes
                ),
                false => String::new(),
            };
            anyhow::Ok((
                format!(
                    "detector: {} snippets, {} boxes, {} rejected; {ms:.0} ms each{occupancy}",
                    s.volumes, s.boxes, s.rejected
                ),
                ModelCost::Detect { ms },
            ))
        }));
        let ctx = node("tracker").await?;
        let cfg = egovox_tracker::TrackerNodeConfig {
            tracker: args.model.tracker()?,
            stop_on_eos: true,
            upstream: Some("detector".into()),
            ..Default::default()
        };
        sinks.push("tracker".to_string());
        tracker = Some(tokio::spawn(egovox_tracker::run(ctx, cfg)));
        all.extend(["lifter".to_string(), "detector".to_string()]);
    }
    let fuser = match args.surface {
        SurfaceArg::Occupancy => {
            // the occupancy comes from the detector's 3D net pass, or from its own node
            let upstream = if shared_trunk {
                "detector"
            } else {
                let ctx = node("occupancy").await?;
                let mut cfg = egovox_occupancy::OccupancyNodeConfig::new(
                    model_config.clone(),
                    weights.clone(),
                );
                cfg.preloaded = model.clone();
                cfg.stop_on_eos = true;
                model_nodes.push(tokio::spawn(async move {
                    let s = egovox_occupancy::run(ctx, cfg).await?;
                    let ms = 1e3 * s.compute_s / s.volumes.max(1) as f64;
                    anyhow::Ok((
                        format!(
                            "occupancy: {} volumes, {} rejected; {ms:.0} ms each",
                            s.volumes, s.rejected
                        ),
                        ModelCost::Occupancy { ms },
                    ))
                }));
                all.push("occupancy".to_string());
                "occupancy"
            };
            let ctx = node("fuser").await?;
            let cfg = egovox_fuser::FuserConfig {
                source: egovox_fuser::SurfaceSource::Occupancy,
                stop_on_eos: true,
                upstream: Some(upstream.into()),
                simplify_m: args.mesh_simplify_m,
                ..Default::default()
            };
            sinks.push("fuser".to_string());
            Some(tokio::spawn(egovox_fuser::run(ctx, cfg)))
        }
        SurfaceArg::GtDepth => {
            let ctx = node("fuser").await?;
            let cfg = egovox_fuser::FuserConfig {
                source: egovox_fuser::SurfaceSource::GtDepth,
                stop_on_eos: true,
                simplify_m: args.mesh_simplify_m,
                ..Default::default()
            };
            sinks.push("fuser".to_string());
            Some(tokio::spawn(egovox_fuser::run(ctx, cfg)))
        }
        SurfaceArg::None => None,
    };
    // The evaluator follows the ends of the chains, so its end of stream comes after theirs.
    let mut ends: Vec<String> = Vec::new();
    if tracker.is_some() {
        ends.push("tracker".into());
    }
    if fuser.is_some() {
        ends.push("fuser".into());
    }
    let recorder = if args.no_record {
        None
    } else {
        let ctx = node("recorder").await?;
        // The data and what the chains make of it (not the lifted volumes: tens of MB); the
        // recorder follows the ends of the chains, so their last outputs are in the file.
        let cfg = egovox_recorder::RecorderConfig {
            out: out_file.to_path_buf(),
            stop_on_eos: true,
            topics: record_topics,
            upstreams: ends.clone(),
            ..Default::default()
        };
        sinks.push("recorder".to_string());
        Some(tokio::spawn(egovox_recorder::run(ctx, cfg)))
    };
    let evaluator = {
        let ctx = node("evaluator").await?;
        let cfg = egovox_evaluator::EvaluatorConfig {
            out_dir: Some(out_dir.to_path_buf()),
            upstreams: ends,
            stop_on_eos: true,
            surface: egovox_metrics::SurfaceEvalConfig {
                distance: args.surface_distance,
                ..Default::default()
            },
            ..Default::default()
        };
        sinks.push("evaluator".to_string());
        tokio::spawn(egovox_evaluator::run(ctx, cfg))
    };
    let mut all_nodes = sinks.clone();
    all_nodes.extend(all);
    Ok(Nodes {
        model_nodes,
        tracker,
        fuser,
        recorder,
        evaluator,
        sinks,
        all: all_nodes,
    })
}

impl Nodes {
    /// Waits for every node to end and collects what they returned.
    async fn finish(self) -> anyhow::Result<Finished> {
        let record = match self.recorder {
            Some(r) => Some(r.await.context("recorder task")??),
            None => None,
        };
        let mut node_lines = Vec::new();
        let mut runtime = Runtime::default();
        for n in self.model_nodes {
            let (line, cost) = n.await.context("model node task")??;
            node_lines.push(line);
            cost.add_to(&mut runtime);
        }
        let scene = match self.tracker {
            Some(t) => Some(t.await.context("tracker task")??),
            None => None,
        };
        let surface = match self.fuser {
            Some(f) => Some(f.await.context("fuser task")??),
            None => None,
        };
        let eval = self.evaluator.await.context("evaluator task")??;
        Ok(Finished {
            record,
            node_lines,
            runtime,
            scene,
            surface,
            eval,
        })
    }
}

/// Until the replayer ends: calls the monitor about every 100 ms (stopping the replay when it
/// says so) and, for the demo, keeps the progress bar (or, off a terminal, a line a second).
async fn follow_replay(
    replayer: &Task<egovox_replayer::ReplaySummary>,
    handle: &ReplayHandle,
    bus: &Bus,
    opts: &mut GraphOptions,
    recording: &Path,
    live: &LiveCounts,
    started: Instant,
) {
    let demo = opts.demo;
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = (demo && tty).then(|| progress_bar(recording));
    let mut last_line = Instant::now();
    let mut stopped = false;
    while !replayer.is_finished() {
        tokio::time::sleep(Duration::from_millis(100)).await;
        if let Some(m) = opts.monitor.as_mut()
            && !stopped
            && m(&handle.status(), bus)
        {
            handle.stop();
            stopped = true;
        }
        if !demo {
            continue;
        }
        let s = handle.status();
        let line = format!(
            "t={:.1}s lateness p99 {:.1} ms{}",
            s.position_ns.saturating_sub(s.start_ns) as f64 / 1e9,
            s.lateness_ms[1],
            live.line()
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
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
}

/// The run's summary lines: replay, topics replayed and recorded (the recorded file read back
/// must be complete), and the model nodes' lines.
#[expect(
    clippy::too_many_arguments,
    reason = "one argument per part of the summary"
)]
fn print_run(
    quiet: bool,
    demo: bool,
    args: &PipelineArgs,
    recording: &Path,
    wall: f64,
    replay: &egovox_replayer::ReplaySummary,
    done: &Finished,
    recorded: &egovox_recording::TopicFilter,
) -> anyhow::Result<()> {
    let record = &done.record;
    say!(
        quiet,
        "egovox {} — {}",
        if demo { "demo" } else { "run" },
        recording.display()
    );
    say!(
        quiet,
        "  pace {:?}, rate {}, wall {:.2} s for {:.2} s of recording (real-time factor {:.2})",
        args.pace,
        args.rate,
        wall,
        replay.recording_s,
        replay.recording_s / wall.max(1e-9)
    );
    say!(
        quiet,
        "  replayed {} messages; realtime lateness p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        replay.published,
        replay.lateness_ms_p50,
        replay.lateness_ms_p99,
        replay.lateness_ms_max
    );
    say!(
        quiet,
        "  {:<24} {:>10} {:>10}",
        "topic",
        "replayed",
        "recorded"
    );
    for (topic, n) in &replay.per_topic {
        let rec = record
            .as_ref()
            .and_then(|r| r.per_topic.get(topic))
            .copied();
        say!(
            quiet,
            "  {:<24} {:>10} {:>10}",
            topic,
            n,
            rec.map_or("-".into(), |r| r.to_string())
        );
    }
    if let Some(r) = &record {
        let lost: u64 = replay
            .per_topic
            .iter()
            .filter(|(t, _)| recorded.matches(t))
            .map(|(t, n)| n.saturating_sub(r.per_topic.get(t).copied().unwrap_or(0)))
            .sum();
        say!(
            quiet,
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
    for l in &done.node_lines {
        say!(quiet, "  {l}");
    }
    Ok(())
}

/// What the demo's status line counted: boxes per snippet, and malformed boxes messages.
fn print_live_counts(quiet: bool, live: &LiveCounts) {
    let per_snippet = live.per_snippet();
    if !per_snippet.is_empty() {
        let shown: Vec<String> = per_snippet.iter().map(|n| n.to_string()).collect();
        say!(quiet, "  detections per snippet: {}", shown.join(" "));
    }
    if let Some(l) = live.latency() {
        say!(
            quiet,
            "  snippet latency (newest frame replayed -> boxes on {}): p50 {:.0} ms, p99 {:.0} ms, max {:.0} ms over {} snippets",
            topics::PRED_OBBS,
            l.p50,
            l.p99,
            l.max,
            l.count
        );
    }
    let malformed = live.decode_errors();
    if malformed > 0 {
        say!(
            quiet,
            "  {malformed} messages on {} / {} did not decode as boxes (not counted above)",
            topics::PRED_OBBS,
            topics::SCENE_OBBS
        );
    }
}

/// The report of a run: the evaluator's metrics with the run's runtime section.
fn run_report(
    args: &PipelineArgs,
    wall: f64,
    replay: &egovox_replayer::ReplaySummary,
    models: Runtime,
    eval: &egovox_evaluator::EvaluatorSummary,
) -> Report {
    let mut report = eval.report.clone();
    report.runtime = Runtime {
        evaluated_snippets: eval.report.runtime.evaluated_snippets,
        unevaluated: eval.report.runtime.unevaluated,
        wall_s: Some(wall),
        recording_s: Some(replay.recording_s),
        realtime_factor: Some(replay.recording_s / wall.max(1e-9)),
        pace: Some(format!("{:?}", args.pace).to_lowercase()),
        rate: Some(args.rate),
        ..models
    };
    report
}

/// Writes the fused mesh to `out_dir/mesh.ply` and says what the fuser did.
fn write_surface(
    quiet: bool,
    args: &PipelineArgs,
    f: &egovox_fuser::FuserSummary,
    out_dir: &Path,
) -> anyhow::Result<()> {
    let path = out_dir.join("mesh.ply");
    f.mesh
        .write_ply(&path, egovox_scene::PlyFormat::Binary)
        .with_context(|| format!("cannot write {}", path.display()))?;
    say!(
        quiet,
        "  surface ({}): {} inputs fused, {} rejected; mesh {} vertices, {} triangles, {:.1} m^2; grid {:.1} MB; {} block updates in {} messages, {:.1} MB, largest {:.2} MB, {} of {} triangles after simplification (whole mesh {:.1} MB); written to {}",
        match args.surface {
            SurfaceArg::Occupancy => "occupancy fusion",
            _ => "GT-depth TSDF",
        },
        f.fused,
        f.rejected,
        f.mesh.vertices.len(),
        f.mesh.triangles.len(),
        f.mesh.area(),
        f.grid_bytes as f64 / 1e6,
        f.meshes_published,
        f.mesh_messages,
        f.mesh_bytes as f64 / 1e6,
        f.max_mesh_message_bytes as f64 / 1e6,
        f.triangles_sent,
        f.triangles_extracted,
        f.full_mesh_bytes as f64 / 1e6,
        path.display()
    );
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

/// What the progress line shows of the model's outputs, fed by subscriptions of its own.
#[derive(Default)]
struct LiveState {
    /// Boxes of every `pred/obbs` message so far.
    per_snippet: Vec<usize>,
    tracked: usize,
    /// When each recent RGB frame arrived, by its stamp (a snippet's boxes carry the stamp of
    /// its newest RGB frame).
    rgb_arrivals: std::collections::BTreeMap<i64, Instant>,
    /// Snippet latencies so far, ms.
    latencies_ms: Vec<f64>,
}

/// RGB arrivals older than this behind the newest snippet are forgotten (a snippet whose frame
/// is older was dropped or never comes).
const ARRIVALS_KEPT_NS: i64 = 30_000_000_000;

impl LiveState {
    /// A snippet's boxes arrived: its latency from its newest frame's arrival.
    fn snippet_arrived(&mut self, stamp_ns: i64, at: Instant) {
        if let Some(t0) = self.rgb_arrivals.remove(&stamp_ns) {
            self.latencies_ms
                .push(at.saturating_duration_since(t0).as_secs_f64() * 1e3);
        }
        self.rgb_arrivals = self
            .rgb_arrivals
            .split_off(&stamp_ns.saturating_sub(ARRIVALS_KEPT_NS));
    }
}

struct LiveCounts {
    state: Arc<Mutex<LiveState>>,
    stats: Arc<egovox_bus::NodeStats>,
    _subs: Vec<egovox_bus::Watch>,
}

impl LiveCounts {
    /// Subscribes with counts in `stats` (malformed boxes are counted there as decode errors).
    async fn subscribe(bus: &Bus, stats: Arc<egovox_bus::NodeStats>) -> anyhow::Result<Self> {
        let state: Arc<Mutex<LiveState>> = Arc::default();
        let mut subs = Vec::new();
        for (topic, tracked) in [(topics::PRED_OBBS, false), (topics::SCENE_OBBS, true)] {
            let st = state.clone();
            let sub = bus
                .watch(topic, stats.clone(), move |_topic, m: v1::Boxes| {
                    let at = Instant::now();
                    let mut s = st.lock().unwrap_or_else(|e| e.into_inner());
                    if tracked {
                        s.tracked = m.boxes.len();
                    } else {
                        s.per_snippet.push(m.boxes.len());
                        if let Some(h) = &m.header {
                            s.snippet_arrived(h.stamp_ns, at);
                        }
                    }
                })
                .await
                .with_context(|| format!("subscribing to {topic}"))?;
            subs.push(sub);
        }
        let rgb = topics::camera_frame_topic("rgb");
        let st = state.clone();
        let sub = bus
            .watch(&rgb, stats.clone(), move |_topic, m: v1::CameraFrame| {
                let at = Instant::now();
                if let Some(h) = &m.header {
                    let mut s = st.lock().unwrap_or_else(|e| e.into_inner());
                    s.rgb_arrivals.insert(h.stamp_ns, at);
                }
            })
            .await
            .with_context(|| format!("subscribing to {rgb}"))?;
        subs.push(sub);
        Ok(Self {
            state,
            stats,
            _subs: subs,
        })
    }

    /// Messages on the watched topics that did not decode as boxes.
    fn decode_errors(&self) -> u64 {
        self.stats
            .topics()
            .iter()
            .filter(|(t, _)| t.ends_with(topics::PRED_OBBS) || t.ends_with(topics::SCENE_OBBS))
            .map(|(_, c)| c.decode_errors)
            .sum()
    }

    fn line(&self) -> String {
        let s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        match s.per_snippet.last() {
            Some(last) => format!(
                " | snippets {} boxes {last} tracked {}",
                s.per_snippet.len(),
                s.tracked
            ),
            None => String::new(),
        }
    }

    /// Snippet latency percentiles (None before any snippet).
    fn latency(&self) -> Option<egovox_metrics::LatencySummary> {
        let mut v = self
            .state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .latencies_ms
            .clone();
        if v.is_empty() {
            return None;
        }
        let [p50, p99, max] = egovox_metrics::stats::p50_p99_max(&mut v);
        Some(egovox_metrics::LatencySummary {
            p50,
            p99,
            max,
            count: v.len() as u64,
        })
    }

    fn per_snippet(&self) -> Vec<usize> {
        self.state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .per_snippet
            .clone()
    }
}
