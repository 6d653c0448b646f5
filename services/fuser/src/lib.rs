//! Fuser node: one global surface for the whole stream, published on `scene/mesh`.
//!
//! Source `occupancy` (default) fuses every local occupancy volume of `pred/occupancy` into a
//! block-sparse global grid with the released EVL update rule; source `gt-depth` integrates the
//! ground-truth depth frames of `gt/depth/{stream}` into a TSDF (the paper's GT-depth surface
//! baseline). Every `mesh_every` inputs, at the end of the stream, and for the `scene/mesh`
//! queryable (the latest mesh, so a late viewer gets it at once), marching cubes turns the grid
//! into a mesh. Malformed inputs are rejected and counted; the grid keeps what it fused. This crate
//! holds no fusion math.

use std::sync::{Arc, Mutex};

use anyhow::Context;
use egovox_bus::{Input, NodeContext};
use egovox_geom::{CameraCalibration, VoxelGridSpec};
use egovox_proto::{depth::decode_depth_mm, volume::decode_volume_f32};
use egovox_proto::{topics, v1};
use egovox_scene::{DepthKind, Mesh, OccupancyConfig, OccupancyFusion, TsdfConfig, TsdfFusion};

/// What the fuser fuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceSource {
    /// `pred/occupancy` volumes (the EVL occupancy head).
    Occupancy,
    /// `gt/depth/{stream}` frames through a TSDF.
    GtDepth,
}

impl SurfaceSource {
    /// The `Mesh.source` label.
    pub fn label(self) -> &'static str {
        match self {
            SurfaceSource::Occupancy => "occupancy",
            SurfaceSource::GtDepth => "tsdf",
        }
    }
}

/// Fuser node options (one to one with `egovox node fuser` flags).
#[derive(Debug, Clone)]
pub struct FuserConfig {
    pub source: SurfaceSource,
    /// Depth stream of the GT-depth source.
    pub depth_stream: String,
    pub occupancy: OccupancyConfig,
    pub tsdf: TsdfConfig,
    /// Publish a mesh after this many fused inputs.
    pub mesh_every: u64,
    /// Return at the end of the replayed stream.
    pub stop_on_eos: bool,
    /// The node whose relayed clock paces this one (the occupancy node), or the replayer's.
    pub upstream: Option<String>,
}

impl Default for FuserConfig {
    fn default() -> Self {
        Self {
            source: SurfaceSource::Occupancy,
            depth_stream: "rgb".into(),
            occupancy: OccupancyConfig::default(),
            tsdf: TsdfConfig::default(),
            mesh_every: 10,
            stop_on_eos: false,
            upstream: None,
        }
    }
}

/// What the fuser did, returned when it stops.
#[derive(Debug, Clone, Default)]
pub struct FuserSummary {
    pub fused: u64,
    pub rejected: u64,
    pub meshes_published: u64,
    /// Global grid memory at the end (bytes).
    pub grid_bytes: usize,
    /// The final mesh (also published last).
    pub mesh: Mesh,
}

enum Fusion {
    Occupancy(OccupancyFusion),
    Tsdf(TsdfFusion),
}

impl Fusion {
    fn mesh(&self) -> Mesh {
        match self {
            Fusion::Occupancy(f) => f.mesh(),
            Fusion::Tsdf(f) => f.mesh(),
        }
    }

    fn grid_bytes(&self) -> usize {
        match self {
            Fusion::Occupancy(f) => f.grid().memory_bytes(),
            Fusion::Tsdf(f) => f.grid().memory_bytes(),
        }
    }
}

enum In {
    Volume(v1::Volume),
    Depth(v1::DepthFrame),
}

/// The wire form of a mesh.
pub fn mesh_message(mesh: &Mesh, source: &str, stamp_ns: i64, seq: u64) -> v1::Mesh {
    v1::Mesh {
        header: Some(v1::Header {
            stamp_ns,
            seq,
            recording_id: String::new(),
        }),
        vertices: mesh.vertices.iter().flatten().copied().collect(),
        indices: mesh.triangles.iter().flatten().copied().collect(),
        normals: mesh
            .normals
            .as_ref()
            .map(|n| n.iter().flatten().copied().collect())
            .unwrap_or_default(),
        colors_rgb: Vec::new(),
        grid: None,
        source: source.to_string(),
    }
}

fn fuse_volume(fusion: &mut OccupancyFusion, vol: &v1::Volume) -> Result<(), String> {
    if vol.channels != 1 {
        return Err(format!(
            "occupancy volume has {} channels, expected 1",
            vol.channels
        ));
    }
    let grid = vol.grid.as_ref().ok_or("volume without grid")?;
    let spec = VoxelGridSpec::try_from(grid).map_err(|e| e.to_string())?;
    let values = decode_volume_f32(vol).map_err(|e| e.to_string())?;
    if let Some(v) = values.iter().find(|v| !(0.0..=1.0).contains(*v)) {
        return Err(format!("occupancy {v} outside [0, 1]"));
    }
    fusion.fuse(&spec, &values).map_err(|e| e.to_string())?;
    Ok(())
}

fn fuse_depth(fusion: &mut TsdfFusion, frame: &v1::DepthFrame) -> Result<(), String> {
    let cal = frame
        .calibration
        .as_ref()
        .ok_or("depth frame without calibration")?;
    let cal = CameraCalibration::try_from(cal).map_err(|e| e.to_string())?;
    if (cal.width, cal.height) != (frame.width, frame.height) {
        return Err(format!(
            "calibration is {}x{}, depth is {}x{}",
            cal.width, cal.height, frame.width, frame.height
        ));
    }
    let pose = frame
        .t_world_device
        .as_ref()
        .ok_or("depth frame without pose")?
        .to_se3()
        .map_err(|e| e.to_string())?;
    let kind = match v1::DepthKind::try_from(frame.kind) {
        Ok(v1::DepthKind::RayDistance) => DepthKind::RayDistance,
        Ok(v1::DepthKind::ZDepth) => DepthKind::ZDepth,
        _ => return Err(format!("unknown depth kind {}", frame.kind)),
    };
    let mm = decode_depth_mm(frame).map_err(|e| e.to_string())?;
    let t_world_camera = pose * cal.t_device_camera;
    fusion
        .integrate_mm(&mm, kind, &cal, &t_world_camera)
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// Runs the fuser until shutdown (or the end of the stream with `stop_on_eos`).
pub async fn run(ctx: NodeContext, cfg: FuserConfig) -> anyhow::Result<FuserSummary> {
    let mut fusion = match cfg.source {
        SurfaceSource::Occupancy => Fusion::Occupancy(
            OccupancyFusion::new(cfg.occupancy.clone()).context("occupancy fusion settings")?,
        ),
        SurfaceSource::GtDepth => {
            Fusion::Tsdf(TsdfFusion::new(cfg.tsdf.clone()).context("TSDF fusion settings")?)
        }
    };
    let label = cfg.source.label();
    let publisher = ctx.publisher::<v1::Mesh>(topics::SCENE_MESH).await?;
    let latest = Arc::new(Mutex::new(mesh_message(&Mesh::default(), label, 0, 0)));
    let served = latest.clone();
    let _queryable = ctx
        .bus()
        .serve::<v1::SceneQuery, v1::Mesh>(topics::SCENE_MESH, move |_| {
            served.lock().unwrap_or_else(|e| e.into_inner()).clone()
        })
        .await?;

    let mut inbox = ctx.inbox_following::<In>(cfg.upstream.as_deref()).await?;
    let input_topic = match cfg.source {
        SurfaceSource::Occupancy => {
            inbox.subscribe(topics::PRED_OCCUPANCY, In::Volume).await?;
            topics::PRED_OCCUPANCY.to_string()
        }
        SurfaceSource::GtDepth => {
            let t = topics::gt_depth_topic(&cfg.depth_stream);
            inbox.subscribe(&t, In::Depth).await?;
            t
        }
    };
    inbox.relay_clock().await?;
    ctx.announce().await?;
    let out = MeshOutput {
        publisher,
        latest,
        label,
    };

    let mut summary = FuserSummary::default();
    let mut since_mesh = 0u64;
    let mut last_stamp = 0i64;
    let mut last_log = 0u64;
    while let Some(input) = inbox.next().await {
        let received = match input {
            Input::Message(m) => m,
            Input::EndOfStream(_) if cfg.stop_on_eos => break,
            Input::EndOfStream(_) => continue,
        };
        let (stamp, result) = match (&mut fusion, &received.value) {
            (Fusion::Occupancy(f), In::Volume(v)) => {
                (v.header.as_ref().map(|h| h.stamp_ns), fuse_volume(f, v))
            }
            (Fusion::Tsdf(f), In::Depth(d)) => {
                (d.header.as_ref().map(|h| h.stamp_ns), fuse_depth(f, d))
            }
            _ => (None, Err("input of the other source".to_string())),
        };
        if let Err(reason) = result {
            summary.rejected += 1;
            ctx.reject(&input_topic, &reason);
            continue;
        }
        summary.fused += 1;
        last_stamp = stamp.unwrap_or(last_stamp);
        last_log = received.log_time_ns.unwrap_or(last_log);
        since_mesh += 1;
        if since_mesh >= cfg.mesh_every.max(1) {
            since_mesh = 0;
            out.publish(&fusion, last_stamp, last_log, &mut summary)
                .await?;
        }
    }
    out.publish(&fusion, last_stamp, last_log, &mut summary)
        .await?;
    summary.grid_bytes = fusion.grid_bytes();
    // the end of stream goes on to the nodes that follow this one after the final outputs
    inbox.finish().await;
    ctx.close().await;
    Ok(summary)
}

/// Publishes meshes of the fusion and keeps the latest for the queryable.
struct MeshOutput {
    publisher: egovox_bus::Publisher<v1::Mesh>,
    latest: Arc<Mutex<v1::Mesh>>,
    label: &'static str,
}

impl MeshOutput {
    async fn publish(
        &self,
        fusion: &Fusion,
        stamp_ns: i64,
        log_ns: u64,
        summary: &mut FuserSummary,
    ) -> anyhow::Result<()> {
        let mesh = fusion.mesh();
        summary.meshes_published += 1;
        let msg = mesh_message(&mesh, self.label, stamp_ns, summary.meshes_published);
        *self.latest.lock().unwrap_or_else(|e| e.into_inner()) = msg.clone();
        self.publisher.put(&msg, log_ns).await?;
        summary.mesh = mesh;
        Ok(())
    }
}
