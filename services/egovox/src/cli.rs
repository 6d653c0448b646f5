//! Command-line flags. Each node's flags map one to one onto its library config.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use egovox_bus::{BusConfig, Pace, SessionMode};

#[derive(Parser, Debug)]
#[command(
    name = "egovox",
    version,
    about = "Live 3D egocentric perception over zenoh"
)]
pub struct Cli {
    /// More logging (-v debug, -vv trace); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Publish a recording on the bus (the replayer node).
    Replay(ReplayArgs),
    /// Record bus topics into an MCAP file (the recorder node).
    Record(RecordArgs),
    /// Serve the live scene to Foxglove and on a web page (the viewer node).
    View(ViewArgs),
    /// A zenoh router inside egovox: the hub containers and remote nodes connect to.
    Router(RouterArgs),
    /// Exit 0 when the named nodes are alive on the bus (liveliness tokens), 1 otherwise.
    Health(HealthArgs),
    /// Run one node as its own process.
    Node {
        #[command(subcommand)]
        node: NodeCommand,
    },
    /// Describe a recording: topics, schemas, counts, time range.
    Inspect {
        recording: PathBuf,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Run a pipeline (replayer, recorder, ...) in one process on one zenoh session.
    Run(PipelineArgs),
    /// Run the pipeline on the shipped recording with a live progress line and a final summary.
    Demo(PipelineArgs),
    /// efm3d's infer.py: import any Aria input (VRS + MPS, ATEK shards, ASE/ADT folder) or take a
    /// recording, and run the demo graph over it in lockstep into an output folder.
    Infer(Box<crate::infer_cmd::InferArgs>),
    /// efm3d's eval.py: every sequence of a downloaded dataset (ASE as ATEK shards + meshes, ADT)
    /// through the graph in lockstep, per-sequence JSON and the paper's tables (resumable,
    /// shardable; `merge` joins shards).
    Benchmark(Box<crate::benchmark_cmd::BenchmarkArgs>),
    /// Tune a model's companions on simulated train scenes: `tune tracker` searches the
    /// tracker's thresholds (or scores given settings) from recorded per-snippet detections.
    #[command(subcommand)]
    Tune(crate::tune_cmd::TuneCommand),
    /// Loop a recording through the whole pipeline for a set time, sampling RSS, CPU, per-stage
    /// latency and drops; writes DIR/soak.json and DIR/soak.png.
    Soak(Box<crate::soak::SoakArgs>),
    /// Write a synthetic recording of frames with known content (for tests and samples).
    MakeRecording {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        #[arg(long)]
        no_points: bool,
        #[arg(long)]
        no_gt: bool,
    },
    /// Train the cpu EVL model on simulated scenes.
    Train(crate::train_cmd::TrainArgs),
    /// EFM3D benchmark metrics of files: 3D detection mAP (OBB CSV) or mesh accuracy/completeness (PLY).
    Eval(crate::eval_cmd::EvalArgs),
    /// Import an Aria dataset folder (ASE, MPS, ADT; VRS images) into an MCAP recording.
    Import(crate::import_cmd::ImportArgs),
    /// Export a channel of a recording to a file format of the reference tools.
    Export(crate::import_cmd::ExportArgs),
    /// EVL weights files: inspect one, or write a full-size checkpoint from the weight rule.
    Model {
        #[command(subcommand)]
        cmd: crate::model_cmd::ModelCommand,
    },
    /// Simulate ASE-like egocentric scenes with ground truth (one seed, or a train/val split).
    Sim(crate::sim_cmd::SimArgs),
    /// Measure the foundation: replay drift, recorder throughput, bus throughput and latency.
    Bench(crate::bench::BenchArgs),
    /// Control a running replayer through its queryable.
    Control {
        #[command(subcommand)]
        op: ControlOp,
        #[command(flatten)]
        bus: BusArgs,
    },
}

#[derive(Subcommand, Debug)]
pub enum NodeCommand {
    /// The replayer node.
    Replayer(ReplayArgs),
    /// The recorder node.
    Recorder(RecordArgs),
    /// The lifter node: camera frames and points -> lifted volumes (every --stride).
    Lifter(LifterArgs),
    /// The detector node: lifted volumes -> world boxes on pred/obbs.
    Detector(DetectorArgs),
    /// The occupancy node: lifted volumes -> local occupancy on pred/occupancy.
    Occupancy(OccupancyArgs),
    /// The tracker node: pred/obbs -> scene/obbs (and its queryable).
    Tracker(TrackerArgs),
    /// The evaluator node: EFM3D metrics on eval/metrics, report files at the end of the stream.
    Evaluator(EvaluatorArgs),
    /// The fuser node: pred/occupancy or gt/depth/{stream} -> scene/mesh (and its queryable).
    Fuser(FuserArgs),
    /// The viewer node: the scene to Foxglove (WebSocket) and the built-in web page.
    Viewer(ViewArgs),
}

/// The EVL model a node runs.
#[derive(Args, Debug, Clone, Default)]
pub struct ModelArgs {
    /// Model config (default crates/evl/configs/cpu.json).
    #[arg(long)]
    pub model_config: Option<PathBuf>,
    /// Model weights: safetensors or efm3d's torch checkpoint (`model_lite.pth`,
    /// `model_release.pth`) as released (default models/evl-cpu.safetensors).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// DINOv2 ViT-B/14 weights (reference layout, e.g. `dinov2_vitb14_reg4_pretrain.pth`) for a
    /// lite/release checkpoint that does not hold them.
    #[arg(long)]
    pub backbone_weights: Option<PathBuf>,
    /// Tracker settings (JSON, the keys of `egovox_scene::TrackerConfig`; absent keys take the
    /// released values). Default: `<weights stem>.tracker.json` beside the weights when there is
    /// one (tuned for that model), else the released settings with confirmation in time.
    #[arg(long)]
    pub tracker_config: Option<PathBuf>,
}

/// `rel` under the working directory when it exists there, else under the source tree.
fn shipped(rel: &str) -> PathBuf {
    let here = PathBuf::from(rel);
    if here.exists() {
        return here;
    }
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

impl ModelArgs {
    pub fn config_path(&self) -> PathBuf {
        self.model_config
            .clone()
            .unwrap_or_else(|| shipped("crates/evl/configs/cpu.json"))
    }
    pub fn weights_path(&self) -> PathBuf {
        self.weights
            .clone()
            .unwrap_or_else(|| shipped("models/evl-cpu.safetensors"))
    }
    /// The tracker settings file that goes with the model: `--tracker-config`, else the one
    /// beside the weights, when there is one.
    pub fn tracker_config_path(&self) -> Option<PathBuf> {
        if let Some(p) = &self.tracker_config {
            return Some(p.clone());
        }
        let beside = self.weights_path().with_extension("tracker.json");
        beside.is_file().then_some(beside)
    }

    /// The tracker settings: [`Self::tracker_config_path`]'s, else
    /// [`egovox_scene::TrackerConfig::any_rate`]; a bad file is an error naming it and the key.
    pub fn tracker(&self) -> anyhow::Result<egovox_scene::TrackerConfig> {
        match self.tracker_config_path() {
            Some(p) => Ok(egovox_scene::TrackerConfig::from_json_file(&p)?),
            None => Ok(egovox_scene::TrackerConfig::any_rate()),
        }
    }

    /// The config, weights and backbone files.
    pub fn files(&self) -> egovox_evl::model::ModelFiles {
        egovox_evl::model::ModelFiles {
            config: self.config_path(),
            weights: self.weights_path(),
            backbone: self.backbone_weights.clone(),
        }
    }
}

/// Flags of `node lifter`.
#[derive(Args, Debug)]
pub struct LifterArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Seconds of RGB capture time between lifted volumes.
    #[arg(long, default_value_t = 0.5)]
    pub stride: f64,
    /// Frames per snippet.
    #[arg(long, default_value_t = 10)]
    pub frames: usize,
    /// zstd-compress the published volumes.
    #[arg(long)]
    pub compress: bool,
    /// Zero the point mask (ablation).
    #[arg(long)]
    pub no_points: bool,
    /// Zero the free-space mask (ablation).
    #[arg(long)]
    pub no_free_space: bool,
    #[arg(long)]
    pub stop_on_eos: bool,
    #[arg(long, default_value = "lockstep")]
    pub pace: Pace,
    #[arg(long, default_value = "lifter")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Flags of `node detector`.
#[derive(Args, Debug)]
pub struct DetectorArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Detection threshold (default: the model config's).
    #[arg(long)]
    pub det_thresh: Option<f32>,
    /// Also publish pred/occupancy from the same 3D net pass (instead of an occupancy node).
    #[arg(long)]
    pub occupancy: bool,
    /// Node whose relayed clock paces this one.
    #[arg(long, default_value = "lifter")]
    pub follow: String,
    #[arg(long)]
    pub stop_on_eos: bool,
    #[arg(long, default_value = "lockstep")]
    pub pace: Pace,
    #[arg(long, default_value = "detector")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Flags of `node occupancy`.
#[derive(Args, Debug)]
pub struct OccupancyArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Node whose relayed clock paces this one.
    #[arg(long, default_value = "lifter")]
    pub follow: String,
    #[arg(long)]
    pub stop_on_eos: bool,
    #[arg(long, default_value = "lockstep")]
    pub pace: Pace,
    #[arg(long, default_value = "occupancy")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Flags of `node evaluator`.
#[derive(Args, Debug)]
pub struct EvaluatorArgs {
    /// Write report.json, report.md and the plots here at the end of the stream.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Nodes whose relayed clocks pace this one (repeatable, e.g. tracker and fuser).
    #[arg(long)]
    pub follow: Vec<String>,
    /// Publish running metrics every N snippets.
    #[arg(long, default_value_t = 10)]
    pub every: u64,
    #[arg(long)]
    pub stop_on_eos: bool,
    #[arg(long, default_value = "lockstep")]
    pub pace: Pace,
    #[arg(long, default_value = "evaluator")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Flags of `node tracker`.
#[derive(Args, Debug)]
pub struct TrackerArgs {
    /// Snapshot file: restored at start when present, written every --snapshot-every updates.
    #[arg(long)]
    pub state: Option<PathBuf>,
    #[arg(long, default_value_t = 10)]
    pub snapshot_every: u64,
    /// The paper's tracker settings.
    #[arg(long, conflicts_with_all = ["tracker_config", "released"])]
    pub paper: bool,
    /// The released settings (confirmation by count, made for 10 snippets a second).
    #[arg(long, conflicts_with = "tracker_config")]
    pub released: bool,
    /// Tracker settings file (JSON; absent keys take the released values). Default: the one
    /// beside the shipped model's weights, as the demo graph uses it.
    #[arg(long)]
    pub tracker_config: Option<PathBuf>,
    /// Write the final scene in efm3d's OBB CSV format here.
    #[arg(long)]
    pub out_csv: Option<PathBuf>,
    /// Node whose relayed clock paces this one (e.g. detector); default the replayer's clock.
    #[arg(long)]
    pub follow: Option<String>,
    /// Finish when the replayer reaches the end of its stream.
    #[arg(long)]
    pub stop_on_eos: bool,
    #[arg(long, default_value = "lockstep")]
    pub pace: Pace,
    /// Node name.
    #[arg(long, default_value = "tracker")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// What `node fuser` fuses.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum FuserSourceArg {
    /// Local occupancy volumes on pred/occupancy.
    Occupancy,
    /// GT depth frames on gt/depth/{--depth-stream}, through a TSDF.
    GtDepth,
}

/// Flags of `node fuser`.
#[derive(Args, Debug)]
pub struct FuserArgs {
    #[arg(long, value_enum, default_value = "occupancy")]
    pub source: FuserSourceArg,
    #[arg(long, default_value = "rgb")]
    pub depth_stream: String,
    /// Global voxel size (m).
    #[arg(long, default_value_t = 0.04)]
    pub voxel_m: f64,
    /// TSDF truncation (m).
    #[arg(long, default_value_t = 0.12)]
    pub truncation_m: f64,
    /// Publish the changed mesh blocks after this many fused inputs.
    #[arg(long, default_value_t = 10)]
    pub mesh_every: u64,
    /// Largest scene/mesh/blocks message (bytes); bigger updates go in several.
    #[arg(long, default_value_t = egovox_fuser::DEFAULT_MAX_MESSAGE_BYTES)]
    pub max_mesh_message_bytes: usize,
    /// Error bound (m) of the display simplification of the blocks sent; 0 sends them as
    /// extracted (scene/mesh at the end is never simplified).
    #[arg(long, default_value_t = egovox_fuser::DEFAULT_SIMPLIFY_M)]
    pub mesh_simplify_m: f64,
    /// Write the final mesh as binary PLY here.
    #[arg(long)]
    pub out_ply: Option<PathBuf>,
    /// Node whose relayed clock paces this one (e.g. occupancy); default the replayer's clock.
    #[arg(long)]
    pub follow: Option<String>,
    #[arg(long)]
    pub stop_on_eos: bool,
    #[arg(long, default_value = "lockstep")]
    pub pace: Pace,
    #[arg(long, default_value = "fuser")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

#[derive(Subcommand, Debug)]
pub enum ControlOp {
    Status,
    Pause,
    Resume,
    /// Publish the next N messages while paused.
    Step {
        #[arg(default_value_t = 1)]
        n: u32,
    },
    /// Jump to SECONDS after the recording's start.
    Seek {
        seconds: f64,
    },
    /// Set the rate multiplier (0 = as fast as possible).
    Rate {
        rate: f64,
    },
}

/// How this process joins the zenoh network.
#[derive(Args, Debug, Clone)]
pub struct BusArgs {
    /// Key prefix of every topic.
    #[arg(long, default_value = "egovox")]
    pub namespace: String,
    /// zenoh session mode.
    #[arg(long, value_enum, default_value = "peer")]
    pub mode: ModeArg,
    /// Endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// zenoh JSON5 configuration file; the flags above apply on top.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Enable multicast scouting (off by default).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// Enable zenoh shared memory for large payloads between local processes.
    #[arg(long)]
    pub shm: bool,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy)]
pub enum ModeArg {
    Peer,
    Client,
    Router,
}

impl BusArgs {
    /// An embedded peer of its own (namespace `<prefix>-<pid>`, no endpoints, no scouting), for
    /// commands that run the graph in-process many times (bench, benchmark).
    pub fn private(prefix: &str) -> Self {
        Self {
            namespace: format!("{prefix}-{}", std::process::id()),
            mode: ModeArg::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            zenoh_config: None,
            multicast_scouting: false,
            shm: false,
        }
    }

    pub fn to_config(&self) -> BusConfig {
        BusConfig {
            namespace: self.namespace.clone(),
            mode: match self.mode {
                ModeArg::Peer => SessionMode::Peer,
                ModeArg::Client => SessionMode::Client,
                ModeArg::Router => SessionMode::Router,
            },
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            config_file: self.zenoh_config.clone(),
            multicast_scouting: self.multicast_scouting,
            shared_memory: self.shm,
        }
    }
}

#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// MCAP recording to publish.
    pub recording: PathBuf,
    /// Rate multiplier (0 = as fast as possible).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Start over at the end (log times keep increasing).
    #[arg(long = "loop")]
    pub looping: bool,
    /// Start S seconds into the recording.
    #[arg(long)]
    pub start: Option<f64>,
    /// Stop S seconds into the recording.
    #[arg(long)]
    pub end: Option<f64>,
    /// Topic patterns to publish (`*` one level, `**` any); default all.
    #[arg(long, num_args = 1..)]
    pub topics: Vec<String>,
    /// Start paused; resume with `egovox control resume`.
    #[arg(long)]
    pub paused: bool,
    #[arg(long, default_value = "realtime")]
    pub pace: Pace,
    /// Nodes to wait for before publishing (and, in lockstep, whose progress paces the replay).
    #[arg(long = "wait-for", num_args = 1..)]
    pub wait_for: Vec<String>,
    /// Lockstep window in seconds of log time.
    #[arg(long, default_value_t = 1.0)]
    pub window: f64,
    /// Seconds to wait for nodes and progress before failing.
    #[arg(long, default_value_t = 30.0)]
    pub timeout: f64,
    /// Node name.
    #[arg(long, default_value = "replayer")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

impl ReplayArgs {
    pub fn to_config(&self) -> egovox_replayer::ReplayerConfig {
        egovox_replayer::ReplayerConfig {
            recording: self.recording.clone(),
            rate: self.rate,
            looping: self.looping,
            start_s: self.start,
            end_s: self.end,
            topics: self.topics.clone(),
            paused: self.paused,
            pace: self.pace,
            wait_for: self.wait_for.clone(),
            window_s: self.window,
            timeout_s: self.timeout,
        }
    }
}

#[derive(Args, Debug, Clone)]
pub struct RecordArgs {
    /// Output MCAP file.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Topic patterns to record (zenoh wildcards); default the data topics.
    #[arg(long, num_args = 1..)]
    pub topics: Vec<String>,
    /// Finish when the replayer reaches the end of its stream.
    #[arg(long)]
    pub stop_on_eos: bool,
    /// Nodes whose relayed clocks pace the recorder (repeatable: the ends of the chains, e.g.
    /// tracker and fuser), so their last outputs are recorded; default the replayer's clock.
    #[arg(long)]
    pub follow: Vec<String>,
    #[arg(long, default_value = "lockstep")]
    pub pace: Pace,
    /// Node name.
    #[arg(long, default_value = "recorder")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

impl RecordArgs {
    pub fn to_config(&self) -> egovox_recorder::RecorderConfig {
        let mut cfg = egovox_recorder::RecorderConfig {
            out: self.out.clone(),
            stop_on_eos: self.stop_on_eos,
            upstreams: self.follow.clone(),
            ..Default::default()
        };
        if !self.topics.is_empty() {
            cfg.topics = self.topics.clone();
        }
        cfg
    }
}

/// Flags of `run` and `demo`.
#[derive(Args, Debug, Clone)]
pub struct PipelineArgs {
    /// Recording to replay (default: the shipped recordings/sim-demo.mcap).
    #[arg(long)]
    pub recording: Option<PathBuf>,
    /// Output folder (the recorded run goes to DIR/recording.mcap); default out/demo (the soak:
    /// out/soak).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value = "realtime")]
    pub pace: Pace,
    /// Rate multiplier (0 = as fast as possible).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Do not record the run.
    #[arg(long)]
    pub no_record: bool,
    /// What the fuser fuses into DIR/mesh.ply: the model's occupancy, the recording's GT depth
    /// (TSDF), or nothing.
    #[arg(long, value_enum, default_value = "occupancy")]
    pub surface: SurfaceArg,
    /// Run the occupancy head in its own node, with its own pass of the 3D net (as in a graph of
    /// separate processes). By default the detector runs the 3D net once for both heads and
    /// publishes pred/occupancy itself.
    #[arg(long)]
    pub occupancy_node: bool,
    /// Error bound (m) of the display simplification of the fused surface's blocks sent to
    /// viewers and recorded; 0 sends them as extracted (the final mesh is never simplified).
    #[arg(long, default_value_t = egovox_fuser::DEFAULT_SIMPLIFY_M)]
    pub mesh_simplify_m: f64,
    /// Sample-to-mesh distance of the surface metrics: `exact` or `efm3d` (efm3d eval.py's
    /// approximation, for tables beside efm3d's own).
    #[arg(long, default_value = "exact")]
    pub surface_distance: egovox_metrics::SurfaceDistance,
    /// Run without the model (no lifter, detector, occupancy or tracker).
    #[arg(long)]
    pub no_model: bool,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Seconds of RGB capture time between snippets.
    #[arg(long, default_value_t = 0.5)]
    pub stride: f64,
    /// Zero the lifter's point mask (inference ablation).
    #[arg(long)]
    pub no_points: bool,
    /// Zero the lifter's free-space mask (inference ablation).
    #[arg(long)]
    pub no_free_space: bool,
    /// Serve the live scene to Foxglove (--ws) and on the built-in web page (--http); after the
    /// run the viewer keeps serving until Ctrl-C.
    #[arg(long)]
    pub view: bool,
    #[command(flatten)]
    pub viewer: ViewerAddrs,
    /// Also write DIR/foxglove.mcap: the recorded run in Foxglove schemas.
    #[arg(long)]
    pub foxglove: bool,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Where the viewer listens.
#[derive(Args, Debug, Clone)]
pub struct ViewerAddrs {
    /// Foxglove WebSocket address (protocol foxglove.websocket.v1).
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub ws: std::net::SocketAddr,
    /// Web page address.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// Messages queued per Foxglove client before the oldest is dropped.
    #[arg(long, default_value_t = 256)]
    pub backlog: usize,
}

impl ViewerAddrs {
    /// Any free loopback ports (for runs without `--view`, where the viewer is not started).
    pub fn unbound() -> Self {
        Self {
            ws: std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
            http: std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
            backlog: 256,
        }
    }

    pub fn to_config(&self) -> egovox_viewer::ViewerConfig {
        egovox_viewer::ViewerConfig {
            ws_addr: self.ws,
            http_addr: self.http,
            backlog: self.backlog,
            stop_on_eos: false,
        }
    }
}

/// Flags of `egovox router`.
#[derive(Args, Debug, Clone)]
pub struct RouterArgs {
    /// Endpoints to listen on (repeatable); default tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Other routers to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// zenoh JSON5 configuration file (TLS, access control, ...); the flags apply on top.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Key prefix of the router's own health and stats topics.
    #[arg(long, default_value = "egovox")]
    pub namespace: String,
    /// Node name (health/{name}, stats/{name}).
    #[arg(long, default_value = "router")]
    pub name: String,
}

/// Flags of `egovox health`.
#[derive(Args, Debug, Clone)]
pub struct HealthArgs {
    /// Nodes that must be alive.
    #[arg(required = true)]
    pub nodes: Vec<String>,
    /// Seconds to wait for their liveliness tokens.
    #[arg(long, default_value_t = 3.0)]
    pub timeout: f64,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Flags of `egovox view`.
#[derive(Args, Debug, Clone)]
pub struct ViewArgs {
    #[command(flatten)]
    pub addrs: ViewerAddrs,
    /// Stop at the end of the replayed stream instead of serving until Ctrl-C.
    #[arg(long)]
    pub stop_on_eos: bool,
    #[arg(long, default_value = "realtime")]
    pub pace: Pace,
    /// Node name.
    #[arg(long, default_value = "viewer")]
    pub name: String,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Surface source of the pipeline's fuser.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceArg {
    /// Occupancy fusion of the occupancy node's local volumes (pred/occupancy).
    Occupancy,
    /// TSDF fusion of `gt/depth/rgb` (the paper's GT-depth surface baseline).
    GtDepth,
    /// No fuser.
    None,
}
