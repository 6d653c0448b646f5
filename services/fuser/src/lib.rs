//! Fuser node: one global surface for the whole stream.
//!
//! Source `occupancy` (default) fuses every local occupancy volume of `pred/occupancy` into a
//! block-sparse global grid with the released EVL update rule; source `gt-depth` integrates the
//! ground-truth depth frames of `gt/depth/{stream}` into a TSDF (the paper's GT-depth surface
//! baseline). Every `mesh_every` inputs marching cubes re-extracts the 8^3 blocks the fused inputs
//! changed, and the blocks whose surface differs go out on `scene/mesh/blocks`
//! (`egovox.v1.MeshUpdate`, split so that no message exceeds `max_message_bytes`); the first update
//! is `full`. At the end of the stream the whole surface also goes out once on `scene/mesh`, welded
//! into one mesh. Queryables give a late subscriber the current surface at once: `scene/mesh/blocks`
//! (every block, `full`) and `scene/mesh` (one mesh). Malformed inputs are rejected and counted;
//! the grid keeps what it fused. This crate holds no fusion math.

use std::sync::{Arc, Mutex};

use anyhow::Context;
use egovox_bus::{Input, NodeContext};
use egovox_geom::{CameraCalibration, VoxelGridSpec};
use egovox_proto::mesh::{BlockIndex, MeshBlockSet, UpdateInfo, split_update};
use egovox_proto::{Message, depth::decode_depth_mm, volume::decode_volume_f32};
use egovox_proto::{topics, v1};
use egovox_scene::{
    BLOCK_SIDE, BlockKey, DepthKind, IncrementalMesher, Mesh, OccupancyConfig, OccupancyFusion,
    TsdfConfig, TsdfFusion,
};
use rayon::prelude::*;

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
    /// Publish the changed mesh blocks after this many fused inputs.
    pub mesh_every: u64,
    /// Largest `scene/mesh/blocks` message (encoded bytes); bigger updates are split.
    pub max_message_bytes: usize,
    /// Error bound (m) of the display simplification of the blocks sent (flat regions lose the
    /// marching-cubes density); 0 sends the blocks as extracted. The whole mesh on `scene/mesh`
    /// is never simplified.
    pub simplify_m: f64,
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
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            simplify_m: DEFAULT_SIMPLIFY_M,
            stop_on_eos: false,
            upstream: None,
        }
    }
}

impl FuserConfig {
    /// Refuses settings the fuser cannot run with, naming the setting.
    pub fn check(&self) -> anyhow::Result<()> {
        if !(self.simplify_m.is_finite() && self.simplify_m >= 0.0) {
            anyhow::bail!(
                "fuser simplify_m (--mesh-simplify-m) must be a distance >= 0 in metres, got {}",
                self.simplify_m
            );
        }
        if self.max_message_bytes == 0 {
            anyhow::bail!("fuser max_message_bytes (--max-mesh-message-bytes) must be > 0");
        }
        Ok(())
    }
}

/// Default bound of a `scene/mesh/blocks` message: 1 MiB.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 1 << 20;
/// Default error bound of the blocks' display simplification: 1 cm (a quarter of a 4 cm voxel).
pub const DEFAULT_SIMPLIFY_M: f64 = 0.01;

/// What the fuser did, returned when it stops.
#[derive(Debug, Clone, Default)]
pub struct FuserSummary {
    pub fused: u64,
    pub rejected: u64,
    /// Mesh updates sent on `scene/mesh/blocks` (one update may take several messages).
    pub meshes_published: u64,
    /// `scene/mesh/blocks` messages and their encoded bytes, and the largest one.
    pub mesh_messages: u64,
    pub mesh_bytes: u64,
    pub max_mesh_message_bytes: u64,
    /// Blocks sent over all updates (replaced or removed).
    pub blocks_sent: u64,
    /// Triangles extracted in the blocks sent, and sent after simplification.
    pub triangles_extracted: u64,
    pub triangles_sent: u64,
    /// Bytes of the whole mesh on `scene/mesh` at the end.
    pub full_mesh_bytes: u64,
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
    fn mesher(&self) -> IncrementalMesher {
        IncrementalMesher::new(match self {
            Fusion::Occupancy(f) => f.mesh_params(),
            Fusion::Tsdf(f) => f.mesh_params(),
        })
    }

    /// Re-extracts the blocks changed since the last call; the keys whose surface changed.
    fn update_mesh(&mut self, mesher: &mut IncrementalMesher) -> Vec<BlockKey> {
        match self {
            Fusion::Occupancy(f) => {
                mesher.mark_changed(f.take_touched());
                mesher.update(f.grid())
            }
            Fusion::Tsdf(f) => {
                mesher.mark_changed(f.take_touched());
                mesher.update(f.grid())
            }
        }
    }

    fn block_m(&self) -> f64 {
        let voxel = match self {
            Fusion::Occupancy(f) => f.grid().voxel_m(),
            Fusion::Tsdf(f) => f.grid().voxel_m(),
        };
        voxel * BLOCK_SIDE as f64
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
    cfg.check()?;
    let mut fusion = match cfg.source {
        SurfaceSource::Occupancy => Fusion::Occupancy(
            OccupancyFusion::new(cfg.occupancy.clone()).context("occupancy fusion settings")?,
        ),
        SurfaceSource::GtDepth => {
            Fusion::Tsdf(TsdfFusion::new(cfg.tsdf.clone()).context("TSDF fusion settings")?)
        }
    };
    let label = cfg.source.label();
    let blocks_out = ctx
        .publisher::<v1::MeshUpdate>(topics::SCENE_MESH_BLOCKS)
        .await?;
    let mesh_out = ctx.publisher::<v1::Mesh>(topics::SCENE_MESH).await?;
    // The surface as sent, for the queryables.
    let sent: Arc<Mutex<SentSurface>> = Arc::default();
    let served = sent.clone();
    let _mesh_queryable = ctx
        .bus()
        .serve::<v1::SceneQuery, v1::Mesh>(topics::SCENE_MESH, move |_| {
            let s = served.lock().unwrap_or_else(|e| e.into_inner());
            s.set.to_mesh(s.header.clone())
        })
        .await?;
    let served = sent.clone();
    let _blocks_queryable = ctx
        .bus()
        .serve::<v1::SceneQuery, v1::MeshUpdate>(topics::SCENE_MESH_BLOCKS, move |_| {
            served
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .full_update()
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
    let mut out = MeshOutput {
        blocks_out,
        mesh_out,
        sent,
        label,
        mesher: fusion.mesher(),
        block_m: fusion.block_m(),
        max_bytes: cfg.max_message_bytes,
        simplify_m: cfg.simplify_m,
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
            out.publish_blocks(&mut fusion, last_stamp, last_log, &mut summary)
                .await?;
        }
    }
    out.publish_blocks(&mut fusion, last_stamp, last_log, &mut summary)
        .await?;
    out.publish_mesh(last_stamp, last_log, &mut summary).await?;
    summary.grid_bytes = fusion.grid_bytes();
    // the end of stream goes on to the nodes that follow this one after the final outputs
    inbox.finish().await;
    ctx.close().await;
    Ok(summary)
}

/// The blocks as last sent, and the header they went with.
#[derive(Default)]
struct SentSurface {
    set: MeshBlockSet,
    header: Option<v1::Header>,
    info: UpdateInfo,
}

impl SentSurface {
    /// Every block in one `full` update (the blocks queryable's reply).
    fn full_update(&self) -> v1::MeshUpdate {
        let blocks = self
            .set
            .blocks()
            .map(|(k, b)| block_message(*k, b.vertices.clone(), b.indices.clone()));
        v1::MeshUpdate {
            header: self.header.clone(),
            blocks: blocks.collect(),
            source: self.info.source.clone(),
            block_m: self.info.block_m,
            update: self.info.update,
            part: 0,
            parts: 1,
            full: true,
            total_blocks: self.set.len() as u64,
            total_triangles: self.set.num_triangles() as u64,
        }
    }
}

fn block_message(key: BlockIndex, vertices: Vec<f32>, indices: Vec<u32>) -> v1::MeshBlock {
    v1::MeshBlock {
        x: key[0],
        y: key[1],
        z: key[2],
        vertices,
        indices,
    }
}

/// Extracts the changed blocks and publishes them; the whole mesh at the end.
struct MeshOutput {
    blocks_out: egovox_bus::Publisher<v1::MeshUpdate>,
    mesh_out: egovox_bus::Publisher<v1::Mesh>,
    sent: Arc<Mutex<SentSurface>>,
    label: &'static str,
    mesher: IncrementalMesher,
    block_m: f64,
    max_bytes: usize,
    simplify_m: f64,
}

impl MeshOutput {
    async fn publish_blocks(
        &mut self,
        fusion: &mut Fusion,
        stamp_ns: i64,
        log_ns: u64,
        summary: &mut FuserSummary,
    ) -> anyhow::Result<()> {
        let changed = fusion.update_mesh(&mut self.mesher);
        let first = summary.meshes_published == 0;
        if changed.is_empty() && !first {
            return Ok(());
        }
        summary.meshes_published += 1;
        let mesher = &self.mesher;
        let simplify_m = self.simplify_m;
        let blocks: Vec<v1::MeshBlock> = changed
            .par_iter()
            .map(|k| {
                let key = [k.x, k.y, k.z];
                match mesher.block(k) {
                    Some(b) => {
                        let (v, t) = b.simplified(*k, simplify_m);
                        block_message(key, v.into_flattened(), t.into_flattened())
                    }
                    None => block_message(key, Vec::new(), Vec::new()),
                }
            })
            .collect();
        summary.triangles_extracted += changed
            .iter()
            .filter_map(|k| mesher.block(k))
            .map(|b| b.triangles.len() as u64)
            .sum::<u64>();
        summary.triangles_sent += blocks
            .iter()
            .map(|b| b.indices.len() as u64 / 3)
            .sum::<u64>();
        let header = v1::Header {
            stamp_ns,
            seq: summary.meshes_published,
            recording_id: String::new(),
        };
        // The surface as sent, for the queryables and the totals of the messages.
        let whole = v1::MeshUpdate {
            header: Some(header.clone()),
            blocks,
            source: self.label.to_string(),
            update: summary.meshes_published,
            parts: 1,
            full: first,
            ..Default::default()
        };
        let info = {
            let mut sent = self.sent.lock().unwrap_or_else(|e| e.into_inner());
            sent.set
                .apply(&whole)
                .map_err(|e| anyhow::anyhow!("own mesh update: {e}"))?;
            let info = UpdateInfo {
                header: Some(header),
                source: whole.source.clone(),
                block_m: self.block_m,
                update: summary.meshes_published,
                full: first,
                total_blocks: sent.set.len() as u64,
                total_triangles: sent.set.num_triangles() as u64,
            };
            sent.header.clone_from(&info.header);
            sent.info = info.clone();
            info
        };
        let parts = split_update(whole.blocks, &info, self.max_bytes);
        summary.blocks_sent += changed.len() as u64;
        for p in &parts {
            let n = p.encoded_len() as u64;
            summary.mesh_messages += 1;
            summary.mesh_bytes += n;
            summary.max_mesh_message_bytes = summary.max_mesh_message_bytes.max(n);
            self.blocks_out.put(p, log_ns).await?;
        }
        Ok(())
    }

    /// The whole surface, welded, on `scene/mesh`.
    async fn publish_mesh(
        &mut self,
        stamp_ns: i64,
        log_ns: u64,
        summary: &mut FuserSummary,
    ) -> anyhow::Result<()> {
        let mesh = self.mesher.mesh();
        let msg = mesh_message(&mesh, self.label, stamp_ns, summary.meshes_published);
        summary.full_mesh_bytes = msg.encoded_len() as u64;
        self.mesh_out.put(&msg, log_ns).await?;
        summary.mesh = mesh;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_settings_are_refused_by_name() {
        assert!(FuserConfig::default().check().is_ok());
        for bad in [-0.01, f64::NAN, f64::INFINITY] {
            let cfg = FuserConfig {
                simplify_m: bad,
                ..FuserConfig::default()
            };
            let e = cfg.check().unwrap_err().to_string();
            assert!(e.contains("--mesh-simplify-m"), "{e}");
        }
        let cfg = FuserConfig {
            max_message_bytes: 0,
            ..FuserConfig::default()
        };
        let e = cfg.check().unwrap_err().to_string();
        assert!(e.contains("--max-mesh-message-bytes"), "{e}");
    }
}
