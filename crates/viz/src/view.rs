//! The scene as a viewer shows it, kept up to date from the bus topics.
//!
//! [`SceneView`] takes the decoded messages of the scene-state and sensor topics one at a time
//! (`apply`) and keeps what a display needs: the tracked and ground-truth boxes, the device
//! trajectory and camera frustum, the fused mesh, the latest occupancy volume, the accumulated
//! semi-dense points, the latest RGB image, running metrics and node statistics. Every part has a
//! version that changes when the part does, so a client fetches only what changed. Invalid input
//! is rejected with a reason (the caller counts it); what was accepted before is kept.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::Arc;

use egovox_geom::{CameraCalibration, Se3, VoxelGridSpec};
use egovox_proto::mesh::{BlockIndex, MeshBlockSet};
use egovox_proto::{taxonomy, v1};
use nalgebra::{Point3, Vector2, Vector3};

/// Trajectory points closer than this to the previous one are not kept (m).
const TRAJECTORY_STEP_M: f64 = 0.02;
/// Most trajectory points kept; beyond it every other point is dropped.
const TRAJECTORY_MAX: usize = 50_000;
/// Most semi-dense points kept (distinct uids); later new uids are ignored and counted.
pub const POINTS_MAX: usize = 400_000;
/// Most points one message may carry (an Aria frame observes a few thousand).
pub const POINTS_PER_MESSAGE_MAX: usize = 1_000_000;
/// Far plane of the drawn camera frustum (m).
const FRUSTUM_DEPTH_M: f64 = 0.6;
/// RGB arrivals remembered for the snippet latency (a snippet ends at one of them).
const ARRIVALS_KEPT: usize = 256;
/// Snippet latencies kept for the percentiles.
const LATENCIES_KEPT: usize = 512;

/// One box as drawn.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BoxView {
    /// Track id (scene boxes), instance id (GT), or the index in the message.
    pub id: i64,
    pub class_id: i32,
    pub class: String,
    pub prob: f32,
    pub center: [f64; 3],
    /// Object-to-world rotation, w x y z.
    pub rotation: [f64; 4],
    pub size: [f64; 3],
    /// Display colour of the class, RGB in 0..1.
    pub color: [f32; 3],
}

/// A camera's latest pose and the frustum drawn for it.
#[derive(Debug, Clone)]
pub struct CameraView {
    pub stream: String,
    pub stamp_ns: i64,
    pub t_world_device: Se3,
    pub t_device_camera: Se3,
    /// Frustum in the world: optical centre and far-plane corners in order around the image.
    pub frustum: Option<Frustum>,
}

/// Four rays of a camera cut at a fixed depth, in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Frustum {
    pub origin: [f64; 3],
    pub corners: [[f64; 3]; 4],
}

/// The fused surface.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshView {
    pub stamp_ns: i64,
    /// xyz per vertex.
    pub vertices: Vec<f32>,
    /// Unit normal per vertex (computed from the faces when the message has none).
    pub normals: Vec<f32>,
    /// Three vertex indices per triangle.
    pub indices: Vec<u32>,
    pub source: String,
}

impl MeshView {
    pub fn triangles(&self) -> usize {
        self.indices.len() / 3
    }
}

/// The fused surface as the view keeps it: blocks from `scene/mesh/blocks` (with normals and the
/// view version at which each last changed), or, for streams without blocks, the latest whole
/// `scene/mesh`.
#[derive(Debug, Default)]
pub struct Surface {
    blocks: MeshBlockSet,
    /// Unit normal per vertex of each block (normals of the block's own triangles).
    normals: BTreeMap<BlockIndex, Vec<f32>>,
    /// Mesh version at which each block (present or removed) last changed.
    changed_at: BTreeMap<BlockIndex, u64>,
    /// The blocks changed by the last update, and whether it replaced everything.
    last_changes: Vec<BlockIndex>,
    last_full: bool,
    /// Mesh version of the last full update.
    full_at: u64,
    from_blocks: bool,
    whole: Option<Arc<MeshView>>,
    /// (update, part, parts) of the last block message applied.
    last_part: Option<(u64, u32, u32)>,
    /// A block message went missing since the last full update: the blocks may be out of date.
    stale: bool,
}

/// One block of the surface, for drawing.
#[derive(Debug, Clone, Copy)]
pub struct BlockView<'a> {
    pub index: BlockIndex,
    /// x,y,z per vertex; empty when the block was removed.
    pub vertices: &'a [f32],
    pub normals: &'a [f32],
    pub indices: &'a [u32],
}

impl Surface {
    /// Notes whether `u` follows the last message applied without a gap.
    fn check_sequence(&mut self, u: &v1::MeshUpdate) {
        let follows = match self.last_part {
            _ if u.full && u.part == 0 => true,
            None => false,
            Some((update, part, parts)) => {
                (u.update == update && u.part == part + 1)
                    || (u.update == update + 1 && u.part == 0 && part + 1 == parts)
            }
        };
        if u.full && u.part == 0 {
            self.stale = false;
        } else if !follows {
            self.stale = true;
        }
        self.last_part = Some((u.update, u.part, u.parts));
    }

    /// Whether a block message went missing since the last full update (ask the fuser's
    /// queryable for the whole surface).
    pub fn is_stale(&self) -> bool {
        self.stale
    }

    fn note_changes(&mut self, changed: Vec<BlockIndex>, full: bool, version: u64) {
        self.from_blocks = true;
        self.whole = None;
        if full {
            self.changed_at.clear();
            self.normals.clear();
            self.full_at = version;
        }
        for k in &changed {
            self.changed_at.insert(*k, version);
            match self.blocks.block(k) {
                Some(b) => {
                    self.normals
                        .insert(*k, vertex_normals(&b.vertices, &b.indices));
                }
                None => {
                    self.normals.remove(k);
                }
            }
        }
        self.last_changes = changed;
        self.last_full = full;
    }

    /// Whether block updates drive the surface.
    pub fn from_blocks(&self) -> bool {
        self.from_blocks
    }

    /// Triangles of the surface.
    pub fn triangles(&self) -> usize {
        if self.from_blocks {
            self.blocks.num_triangles()
        } else {
            self.whole.as_ref().map_or(0, |m| m.triangles())
        }
    }

    /// Blocks holding surface.
    pub fn num_blocks(&self) -> usize {
        self.blocks.len()
    }

    fn view_of(&self, k: BlockIndex) -> BlockView<'_> {
        match (self.blocks.block(&k), self.normals.get(&k)) {
            (Some(b), Some(n)) => BlockView {
                index: k,
                vertices: &b.vertices,
                normals: n,
                indices: &b.indices,
            },
            _ => BlockView {
                index: k,
                vertices: &[],
                normals: &[],
                indices: &[],
            },
        }
    }

    /// The blocks the last update changed (removed ones empty), and whether it was full.
    pub fn last_changes(&self) -> (Vec<BlockView<'_>>, bool) {
        let v = self.last_changes.iter().map(|k| self.view_of(*k)).collect();
        (v, self.last_full)
    }

    /// Every block holding surface.
    pub fn all_blocks(&self) -> Vec<BlockView<'_>> {
        self.blocks
            .blocks()
            .map(|(k, _)| self.view_of(*k))
            .collect()
    }

    /// The blocks changed after mesh version `since` (removed ones empty), and whether the
    /// receiver must drop what it holds first (a full update came after `since`).
    pub fn changed_since(&self, since: u64) -> (Vec<BlockView<'_>>, bool) {
        let reset = since < self.full_at;
        let v = self
            .changed_at
            .iter()
            .filter(|(_, v)| reset || **v > since)
            .map(|(k, _)| self.view_of(*k))
            .filter(|b| !(reset && b.indices.is_empty()))
            .collect();
        (v, reset)
    }

    /// The whole surface as one mesh.
    pub fn whole(&self) -> Option<Arc<MeshView>> {
        if !self.from_blocks {
            return self.whole.clone();
        }
        let (vertices, indices) = self.blocks.joined();
        let normals = self.normals.values().flatten().copied().collect();
        Some(Arc::new(MeshView {
            stamp_ns: self.blocks.stamp_ns(),
            vertices,
            normals,
            indices,
            source: self.blocks.source().to_string(),
        }))
    }
}

/// The latest local occupancy prediction.
#[derive(Debug, Clone)]
pub struct OccupancyView {
    pub stamp_ns: i64,
    pub grid: VoxelGridSpec,
    /// One value per voxel, x fastest (`VoxelGridSpec::linear_index`).
    pub values: Vec<f32>,
}

/// The latest RGB image, as the camera sent it.
#[derive(Debug, Clone)]
pub struct ImageView {
    pub stamp_ns: i64,
    pub stream: String,
    pub encoding: v1::ImageEncoding,
    pub width: u32,
    pub height: u32,
    pub data: Arc<Vec<u8>>,
}

impl ImageView {
    /// The image as a compressed file: JPEG and PNG as sent, raw pixels encoded to PNG.
    /// Returns the format name (`jpeg` or `png`) and the bytes.
    pub fn compressed(&self) -> Result<(&'static str, Arc<Vec<u8>>), String> {
        match self.encoding {
            v1::ImageEncoding::Jpeg => Ok(("jpeg", self.data.clone())),
            v1::ImageEncoding::Png => Ok(("png", self.data.clone())),
            v1::ImageEncoding::Mono8 | v1::ImageEncoding::Rgb8 => {
                let (color, channels) = if self.encoding == v1::ImageEncoding::Mono8 {
                    (image::ExtendedColorType::L8, 1)
                } else {
                    (image::ExtendedColorType::Rgb8, 3)
                };
                let need = self.width as usize * self.height as usize * channels;
                if self.data.len() != need {
                    return Err(format!(
                        "{}x{} image with {} bytes, {need} expected",
                        self.width,
                        self.height,
                        self.data.len()
                    ));
                }
                let mut out = Vec::new();
                image::ImageEncoder::write_image(
                    image::codecs::png::PngEncoder::new(&mut out),
                    &self.data,
                    self.width,
                    self.height,
                    color,
                )
                .map_err(|e| format!("PNG encoding: {e}"))?;
                Ok(("png", Arc::new(out)))
            }
            v1::ImageEncoding::Unspecified => Err("image without encoding".into()),
        }
    }
}

/// A node's latest statistics, as shown in the status panel.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NodeRow {
    pub node: String,
    pub state: String,
    pub received: u64,
    pub published: u64,
    pub dropped: u64,
    pub rejected: u64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
}

/// Version counters of the parts of the view; a part's counter changes when the part does.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Versions {
    pub boxes: u64,
    pub gt: u64,
    pub trajectory: u64,
    pub mesh: u64,
    pub occupancy: u64,
    pub points: u64,
    pub image: u64,
}

/// One decoded input of the view, by topic.
#[derive(Debug, Clone)]
pub enum ViewInput {
    /// `sensor/{stream}/frame`
    Frame(v1::CameraFrame),
    /// `sensor/points`
    Points(v1::PointObservations),
    /// `scene/obbs`
    SceneBoxes(v1::Boxes),
    /// `gt/obbs`
    GtBoxes(v1::Boxes),
    /// `pred/obbs`: one per snippet (counted, timed; the tracked scene is what is drawn)
    PredBoxes(v1::Boxes),
    /// `scene/mesh`: the whole surface (drawn only while no block update came)
    Mesh(v1::Mesh),
    /// `scene/mesh/blocks`: changed blocks of the surface
    MeshBlocks(v1::MeshUpdate),
    /// `pred/occupancy`
    Occupancy(v1::Volume),
    /// `eval/metrics`
    Metrics(v1::Metrics),
    /// `stats/{node}`
    Status(v1::NodeStatus),
}

impl ViewInput {
    /// Decodes a payload by the topic it came on; None for topics the view does not use.
    pub fn decode(topic: &str, payload: &[u8]) -> Option<Result<Self, prost::DecodeError>> {
        use prost::Message;
        let parts: Vec<&str> = topic.trim_matches('/').split('/').collect();
        Some(match parts.as_slice() {
            ["sensor", _, "frame"] => v1::CameraFrame::decode(payload).map(Self::Frame),
            ["sensor", "points"] => v1::PointObservations::decode(payload).map(Self::Points),
            ["scene", "obbs"] => v1::Boxes::decode(payload).map(Self::SceneBoxes),
            ["gt", "obbs"] => v1::Boxes::decode(payload).map(Self::GtBoxes),
            ["pred", "obbs"] => v1::Boxes::decode(payload).map(Self::PredBoxes),
            ["scene", "mesh"] => v1::Mesh::decode(payload).map(Self::Mesh),
            ["scene", "mesh", "blocks"] => v1::MeshUpdate::decode(payload).map(Self::MeshBlocks),
            ["pred", "occupancy"] => v1::Volume::decode(payload).map(Self::Occupancy),
            ["eval", "metrics"] => v1::Metrics::decode(payload).map(Self::Metrics),
            ["stats", _] => v1::NodeStatus::decode(payload).map(Self::Status),
            _ => return None,
        })
    }
}

/// What changed when an input was applied (drives what a Foxglove client is sent).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Changed {
    Nothing,
    /// A camera frame: image (RGB), camera pose, maybe the trajectory.
    Frame {
        rgb: bool,
        trajectory: bool,
    },
    Points,
    SceneBoxes,
    GtBoxes,
    Snippet,
    Mesh,
    Occupancy,
    Metrics,
    Status,
}

/// The state of everything a viewer draws. See the module docs.
#[derive(Debug, Default)]
pub struct SceneView {
    boxes: Vec<BoxView>,
    gt: Vec<BoxView>,
    trajectory: Vec<[f64; 3]>,
    cameras: BTreeMap<String, CameraView>,
    surface: Surface,
    occupancy: Option<Arc<OccupancyView>>,
    points: PointStore,
    image: Option<ImageView>,
    versions: Versions,
    frames: u64,
    snippets: u64,
    first_rgb_ns: Option<i64>,
    last_rgb_ns: Option<i64>,
    /// (RGB capture time, arrival wall time) of recent frames.
    arrivals: VecDeque<(i64, i64)>,
    /// Arrival wall times of recent RGB frames, for the frame rate.
    rgb_walls: VecDeque<i64>,
    latencies_ms: VecDeque<f64>,
    last_latency_ms: Option<f64>,
    metrics: BTreeMap<String, f64>,
    nodes: BTreeMap<String, NodeRow>,
    ended: bool,
}

/// Semi-dense points by uid, in arrival order.
#[derive(Debug, Default)]
struct PointStore {
    xyz: Vec<[f32; 3]>,
    index: HashMap<u64, usize>,
    ignored: u64,
}

/// Display colour of a class: hues spread by the golden angle, so neighbours differ.
pub fn class_color(class_id: i32) -> [f32; 3] {
    let h = (class_id.max(0) as f32 * 0.618_034).fract();
    hsv_to_rgb(h, 0.65, 0.95)
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> [f32; 3] {
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - f * s), v * (1.0 - (1.0 - f) * s));
    match i as i32 % 6 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// Percentile (0..=100) of unsorted values by nearest rank; None when empty.
fn percentile(values: &VecDeque<f64>, p: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().collect();
    v.sort_by(f64::total_cmp);
    egovox_metrics::stats::nearest_rank(&v, p / 100.0)
}

/// The boxes of a message, each checked; invalid boxes come back as reasons.
fn box_views(msg: &v1::Boxes, use_index_ids: bool) -> (Vec<BoxView>, Vec<String>) {
    let mut out = Vec::with_capacity(msg.boxes.len());
    let mut bad = Vec::new();
    for (i, b) in msg.boxes.iter().enumerate() {
        let obb = match b.to_obb() {
            Ok(o) => o,
            Err(e) => {
                bad.push(format!("box {i}: {e}"));
                continue;
            }
        };
        let q = obb.t_world_object.rotation;
        let t = obb.t_world_object.translation.vector;
        let class = if b.class_name.is_empty() {
            taxonomy::ASE_CLASSES
                .get(b.class_id.max(0) as usize)
                .copied()
                .unwrap_or("object")
                .to_string()
        } else {
            b.class_name.clone()
        };
        out.push(BoxView {
            id: if use_index_ids {
                i as i64
            } else {
                b.instance_id
            },
            class_id: b.class_id,
            class,
            prob: b.probability,
            center: [t.x, t.y, t.z],
            rotation: [q.w, q.i, q.j, q.k],
            size: [obb.size.x, obb.size.y, obb.size.z],
            color: class_color(b.class_id),
        });
    }
    (out, bad)
}

/// Frustum of a camera at `t_world_camera`: rays through four pixels on the image diagonals,
/// inside the valid radius of a fisheye (its image corners are not valid pixels).
pub fn frustum(cal: &CameraCalibration, t_world_camera: &Se3) -> Option<Frustum> {
    let pp = cal.principal_point();
    let (w, h) = (cal.width as f64, cal.height as f64);
    let (mut hx, mut hy) = (w / 2.0, h / 2.0);
    if cal.valid_radius > 0.0 {
        let r = cal.valid_radius * std::f64::consts::FRAC_1_SQRT_2 * 0.95;
        hx = hx.min(r);
        hy = hy.min(r);
    }
    let pixels = [
        Vector2::new(pp.x - hx, pp.y - hy),
        Vector2::new(pp.x + hx, pp.y - hy),
        Vector2::new(pp.x + hx, pp.y + hy),
        Vector2::new(pp.x - hx, pp.y + hy),
    ];
    let mut corners = [[0.0; 3]; 4];
    for (c, px) in corners.iter_mut().zip(pixels) {
        let ray: Vector3<f64> = cal.unproject_no_checks(&px);
        let n = ray.norm();
        if !n.is_finite() || n == 0.0 {
            return None;
        }
        let p = t_world_camera.transform_point(&Point3::from(ray * (FRUSTUM_DEPTH_M / n)));
        *c = [p.x, p.y, p.z];
    }
    let o = t_world_camera.translation.vector;
    Some(Frustum {
        origin: [o.x, o.y, o.z],
        corners,
    })
}

/// Per-vertex normals: area-weighted face normals summed at each vertex, normalised.
pub fn vertex_normals(vertices: &[f32], indices: &[u32]) -> Vec<f32> {
    let mut n = vec![0.0f32; vertices.len()];
    let v = |i: u32| {
        let i = i as usize * 3;
        Vector3::new(vertices[i], vertices[i + 1], vertices[i + 2])
    };
    for tri in indices.chunks_exact(3) {
        let (a, b, c) = (v(tri[0]), v(tri[1]), v(tri[2]));
        let face = (b - a).cross(&(c - a));
        for &i in tri {
            let i = i as usize * 3;
            n[i] += face.x;
            n[i + 1] += face.y;
            n[i + 2] += face.z;
        }
    }
    for c in n.chunks_exact_mut(3) {
        let len = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
        if len > 0.0 {
            c.iter_mut().for_each(|x| *x /= len);
        } else {
            c.copy_from_slice(&[0.0, 0.0, 1.0]);
        }
    }
    n
}

fn state_name(state: i32) -> String {
    match v1::NodeState::try_from(state) {
        Ok(v1::NodeState::Starting) => "starting",
        Ok(v1::NodeState::Running) => "running",
        Ok(v1::NodeState::Stopping) => "stopping",
        Ok(v1::NodeState::Stopped) => "stopped",
        Ok(v1::NodeState::Failed) => "failed",
        _ => "unknown",
    }
    .to_string()
}

impl SceneView {
    pub fn new() -> Self {
        Self::default()
    }

    /// Applies one input received at `wall_ns` (the viewer's clock: frame rate and snippet
    /// latency are measured where the viewer sees them). Returns what changed and the reasons
    /// for anything rejected (a message can be partly applied: invalid boxes are skipped).
    pub fn apply(&mut self, input: ViewInput, wall_ns: i64) -> (Changed, Vec<String>) {
        match input {
            ViewInput::Frame(f) => match self.apply_frame(&f, wall_ns) {
                Ok(c) => (c, Vec::new()),
                Err(e) => (Changed::Nothing, vec![e]),
            },
            ViewInput::Points(p) => match self.apply_points(&p) {
                Ok(()) => (Changed::Points, Vec::new()),
                Err(e) => (Changed::Nothing, vec![e]),
            },
            ViewInput::SceneBoxes(b) => {
                let (boxes, bad) = box_views(&b, false);
                self.boxes = boxes;
                self.versions.boxes += 1;
                (Changed::SceneBoxes, bad)
            }
            ViewInput::GtBoxes(b) => {
                let (boxes, bad) = box_views(&b, false);
                self.gt = boxes;
                self.versions.gt += 1;
                (Changed::GtBoxes, bad)
            }
            ViewInput::PredBoxes(b) => {
                self.snippets += 1;
                self.time_snippet(b.window_end_ns, wall_ns);
                (Changed::Snippet, Vec::new())
            }
            ViewInput::Mesh(m) => match self.apply_mesh(&m) {
                Ok(true) => (Changed::Mesh, Vec::new()),
                Ok(false) => (Changed::Nothing, Vec::new()),
                Err(e) => (Changed::Nothing, vec![e]),
            },
            ViewInput::MeshBlocks(u) => match self.surface.blocks.apply(&u) {
                Ok(changed) => {
                    self.surface.check_sequence(&u);
                    self.versions.mesh += 1;
                    self.surface
                        .note_changes(changed, u.full && u.part == 0, self.versions.mesh);
                    (Changed::Mesh, Vec::new())
                }
                Err(e) => (Changed::Nothing, vec![e]),
            },
            ViewInput::Occupancy(v) => match self.apply_occupancy(&v) {
                Ok(()) => (Changed::Occupancy, Vec::new()),
                Err(e) => (Changed::Nothing, vec![e]),
            },
            ViewInput::Metrics(m) => {
                let bad: Vec<String> = m
                    .values
                    .iter()
                    .filter(|(_, v)| !v.is_finite())
                    .map(|(k, v)| format!("metric {k} = {v}"))
                    .collect();
                self.metrics = m
                    .values
                    .into_iter()
                    .filter(|(_, v)| v.is_finite())
                    .collect();
                (Changed::Metrics, bad)
            }
            ViewInput::Status(s) => {
                if s.node.is_empty() {
                    return (
                        Changed::Nothing,
                        vec!["node status without a node name".into()],
                    );
                }
                self.nodes.insert(
                    s.node.clone(),
                    NodeRow {
                        node: s.node.clone(),
                        state: state_name(s.state),
                        received: s.received,
                        published: s.published,
                        dropped: s.dropped,
                        rejected: s.rejected,
                        latency_p50_ms: s.latency_p50_ms,
                        latency_p99_ms: s.latency_p99_ms,
                    },
                );
                (Changed::Status, Vec::new())
            }
        }
    }

    fn apply_frame(&mut self, f: &v1::CameraFrame, wall_ns: i64) -> Result<Changed, String> {
        let stamp_ns = f
            .header
            .as_ref()
            .map(|h| h.stamp_ns)
            .ok_or("frame without header")?;
        let t_world_device = f
            .t_world_device
            .as_ref()
            .ok_or("frame without t_world_device")?
            .to_se3()
            .map_err(|e| format!("t_world_device: {e}"))?;
        let cal = f.calibration.as_ref().ok_or("frame without calibration")?;
        let cal = CameraCalibration::try_from(cal).map_err(|e| format!("calibration: {e}"))?;
        let rgb = f.stream == "rgb";
        if rgb && self.last_rgb_ns.is_some_and(|t| stamp_ns < t) {
            return Err(format!(
                "RGB frame at {stamp_ns} ns goes back in time (last {} ns)",
                self.last_rgb_ns.unwrap_or_default()
            ));
        }
        let t_world_camera = t_world_device * cal.t_device_camera;
        self.cameras.insert(
            f.stream.clone(),
            CameraView {
                stream: f.stream.clone(),
                stamp_ns,
                t_world_device,
                t_device_camera: cal.t_device_camera,
                frustum: frustum(&cal, &t_world_camera),
            },
        );
        self.frames += 1;
        if !rgb {
            return Ok(Changed::Frame {
                rgb: false,
                trajectory: false,
            });
        }
        self.first_rgb_ns.get_or_insert(stamp_ns);
        self.last_rgb_ns = Some(stamp_ns);
        self.arrivals.push_back((stamp_ns, wall_ns));
        if self.arrivals.len() > ARRIVALS_KEPT {
            self.arrivals.pop_front();
        }
        self.rgb_walls.push_back(wall_ns);
        while self
            .rgb_walls
            .front()
            .is_some_and(|&w| wall_ns - w > 2_000_000_000)
        {
            self.rgb_walls.pop_front();
        }
        if let Some(img) = &f.image {
            let encoding = v1::ImageEncoding::try_from(img.encoding)
                .map_err(|_| format!("unknown image encoding {}", img.encoding))?;
            if img.data.is_empty() || img.width == 0 || img.height == 0 {
                return Err(format!(
                    "empty image ({}x{}, {} bytes)",
                    img.width,
                    img.height,
                    img.data.len()
                ));
            }
            self.image = Some(ImageView {
                stamp_ns,
                stream: f.stream.clone(),
                encoding,
                width: img.width,
                height: img.height,
                data: Arc::new(img.data.clone()),
            });
            self.versions.image += 1;
        }
        let p = t_world_device.translation.vector;
        let p = [p.x, p.y, p.z];
        let moved = self.trajectory.last().is_none_or(|q| {
            let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() >= TRAJECTORY_STEP_M
        });
        if moved {
            self.trajectory.push(p);
            if self.trajectory.len() > TRAJECTORY_MAX {
                let kept: Vec<[f64; 3]> = self.trajectory.iter().step_by(2).copied().collect();
                self.trajectory = kept;
            }
            self.versions.trajectory += 1;
        }
        Ok(Changed::Frame {
            rgb: true,
            trajectory: moved,
        })
    }

    fn apply_points(&mut self, p: &v1::PointObservations) -> Result<(), String> {
        let n = p.uid.len();
        if n > POINTS_PER_MESSAGE_MAX {
            return Err(format!(
                "{n} points in one message (at most {POINTS_PER_MESSAGE_MAX})"
            ));
        }
        if p.xyz_world.len() != 3 * n {
            return Err(format!(
                "{} uids but {} coordinates (3 per point expected)",
                n,
                p.xyz_world.len()
            ));
        }
        if let Some(i) = p.xyz_world.iter().position(|v| !v.is_finite()) {
            return Err(format!("point {} has a non-finite coordinate", i / 3));
        }
        let store = &mut self.points;
        for (uid, xyz) in p.uid.iter().zip(p.xyz_world.chunks_exact(3)) {
            let xyz = [xyz[0], xyz[1], xyz[2]];
            match store.index.get(uid) {
                Some(&i) => store.xyz[i] = xyz,
                None if store.xyz.len() < POINTS_MAX => {
                    store.index.insert(*uid, store.xyz.len());
                    store.xyz.push(xyz);
                }
                None => store.ignored += 1,
            }
        }
        self.versions.points += 1;
        Ok(())
    }

    /// A whole mesh: kept unless block updates drive the surface (then ignored, Ok(false)).
    fn apply_mesh(&mut self, m: &v1::Mesh) -> Result<bool, String> {
        egovox_proto::mesh::check_triangles(&m.vertices, &m.indices)
            .map_err(|why| format!("mesh {why}"))?;
        if self.surface.from_blocks {
            return Ok(false);
        }
        let normals =
            if m.normals.len() == m.vertices.len() && m.normals.iter().all(|v| v.is_finite()) {
                m.normals.clone()
            } else {
                vertex_normals(&m.vertices, &m.indices)
            };
        self.surface.whole = Some(Arc::new(MeshView {
            stamp_ns: m.header.as_ref().map_or(0, |h| h.stamp_ns),
            vertices: m.vertices.clone(),
            normals,
            indices: m.indices.clone(),
            source: m.source.clone(),
        }));
        self.versions.mesh += 1;
        Ok(true)
    }

    fn apply_occupancy(&mut self, v: &v1::Volume) -> Result<(), String> {
        if v.channels != 1 {
            return Err(format!(
                "occupancy with {} channels, 1 expected",
                v.channels
            ));
        }
        let grid = v.grid.as_ref().ok_or("occupancy without grid")?;
        let grid = VoxelGridSpec::try_from(grid).map_err(|e| format!("occupancy grid: {e}"))?;
        let values = egovox_proto::volume::decode_volume_f32(v).map_err(|e| e.to_string())?;
        self.occupancy = Some(Arc::new(OccupancyView {
            stamp_ns: v.header.as_ref().map_or(0, |h| h.stamp_ns),
            grid,
            values,
        }));
        self.versions.occupancy += 1;
        Ok(())
    }

    /// A snippet ending at RGB capture time `window_end_ns` came out at `wall_ns`: its latency is
    /// the time since that frame reached the viewer.
    fn time_snippet(&mut self, window_end_ns: i64, wall_ns: i64) {
        let arrival = self
            .arrivals
            .iter()
            .rev()
            .find(|(stamp, _)| (stamp - window_end_ns).abs() <= 1_000_000);
        if let Some(&(_, arrived)) = arrival {
            let ms = (wall_ns - arrived).max(0) as f64 / 1e6;
            self.last_latency_ms = Some(ms);
            self.latencies_ms.push_back(ms);
            if self.latencies_ms.len() > LATENCIES_KEPT {
                self.latencies_ms.pop_front();
            }
        }
    }

    /// The stream ended (the replayer's end of stream reached the viewer).
    pub fn mark_ended(&mut self) {
        self.ended = true;
    }

    pub fn ended(&self) -> bool {
        self.ended
    }
    pub fn versions(&self) -> Versions {
        self.versions
    }
    pub fn boxes(&self) -> &[BoxView] {
        &self.boxes
    }
    pub fn gt_boxes(&self) -> &[BoxView] {
        &self.gt
    }
    pub fn trajectory(&self) -> &[[f64; 3]] {
        &self.trajectory
    }
    /// Latest pose of each camera stream seen.
    pub fn cameras(&self) -> &BTreeMap<String, CameraView> {
        &self.cameras
    }
    /// The RGB camera's latest pose, if any RGB frame arrived.
    pub fn rgb_camera(&self) -> Option<&CameraView> {
        self.cameras.get("rgb")
    }
    /// The whole surface as one mesh (the blocks joined, with their normals), None before any.
    pub fn mesh(&self) -> Option<Arc<MeshView>> {
        self.surface.whole()
    }
    /// The surface by blocks.
    pub fn surface(&self) -> &Surface {
        &self.surface
    }
    /// Forgets that a block message went missing (after asking for the whole surface).
    pub fn clear_mesh_stale(&mut self) {
        self.surface.stale = false;
    }
    /// Triangles of the surface.
    pub fn mesh_triangles(&self) -> usize {
        self.surface.triangles()
    }
    pub fn occupancy(&self) -> Option<&Arc<OccupancyView>> {
        self.occupancy.as_ref()
    }
    /// Semi-dense points, xyz in the world.
    pub fn points(&self) -> &[[f32; 3]] {
        &self.points.xyz
    }
    /// New point uids ignored because [`POINTS_MAX`] were kept.
    pub fn points_ignored(&self) -> u64 {
        self.points.ignored
    }
    pub fn image(&self) -> Option<&ImageView> {
        self.image.as_ref()
    }
    pub fn metrics(&self) -> &BTreeMap<String, f64> {
        &self.metrics
    }
    pub fn nodes(&self) -> &BTreeMap<String, NodeRow> {
        &self.nodes
    }
    /// Camera frames of every stream applied.
    pub fn frames(&self) -> u64 {
        self.frames
    }
    /// RGB frames per second over the last 2 s of the viewer's clock, at `wall_ns`.
    pub fn rgb_fps(&self, wall_ns: i64) -> f64 {
        let recent: Vec<i64> = self
            .rgb_walls
            .iter()
            .copied()
            .filter(|&w| wall_ns - w <= 2_000_000_000)
            .collect();
        match (recent.first(), recent.last()) {
            (Some(&a), Some(&b)) if recent.len() >= 2 && b > a => {
                (recent.len() - 1) as f64 / ((b - a) as f64 / 1e9)
            }
            _ => 0.0,
        }
    }
    /// Detection snippets (`pred/obbs` messages) seen.
    pub fn snippets(&self) -> u64 {
        self.snippets
    }
    /// Last, median and 99th-percentile snippet latency (ms).
    pub fn snippet_latency_ms(&self) -> (Option<f64>, Option<f64>, Option<f64>) {
        (
            self.last_latency_ms,
            percentile(&self.latencies_ms, 50.0),
            percentile(&self.latencies_ms, 99.0),
        )
    }
    /// Seconds of RGB capture time since the first frame.
    pub fn stream_time_s(&self) -> f64 {
        match (self.first_rgb_ns, self.last_rgb_ns) {
            (Some(a), Some(b)) => (b - a) as f64 / 1e9,
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use egovox_geom::CameraModelKind;

    fn header(stamp_ns: i64) -> Option<v1::Header> {
        Some(v1::Header {
            stamp_ns,
            seq: 0,
            recording_id: String::new(),
        })
    }

    fn pose(x: f64, y: f64, z: f64) -> v1::Pose {
        v1::Pose {
            qw: 1.0,
            tx: x,
            ty: y,
            tz: z,
            ..Default::default()
        }
    }

    fn linear_cal() -> v1::CameraCalibration {
        let cal = CameraCalibration::new(
            "camera-rgb",
            CameraModelKind::Linear,
            vec![100.0, 100.0, 64.0, 48.0],
            128,
            96,
            0.0,
            0.0,
            Se3::identity(),
            "",
        )
        .unwrap();
        (&cal).into()
    }

    fn frame(stamp_ns: i64, x: f64) -> v1::CameraFrame {
        v1::CameraFrame {
            header: header(stamp_ns),
            stream: "rgb".into(),
            image: Some(v1::Image {
                encoding: v1::ImageEncoding::Mono8 as i32,
                width: 2,
                height: 2,
                data: vec![0, 64, 128, 255],
            }),
            calibration: Some(linear_cal()),
            t_world_device: Some(pose(x, 0.0, 1.5)),
            gravity_world: None,
            exposure_ns: 0,
        }
    }

    fn boxes(n: usize) -> v1::Boxes {
        let b = (0..n)
            .map(|i| v1::OrientedBox {
                t_world_object: Some(pose(i as f64, 1.0, 0.5)),
                size: Some(v1::Vec3 {
                    x: 0.5,
                    y: 0.4,
                    z: 0.9,
                }),
                class_id: 3,
                class_name: String::new(),
                instance_id: 10 + i as i64,
                probability: 0.8,
                class_probs: vec![],
            })
            .collect();
        v1::Boxes {
            header: header(0),
            boxes: b,
            ..Default::default()
        }
    }

    #[test]
    fn frames_build_trajectory_frustum_image_and_rate() {
        let mut v = SceneView::new();
        for i in 0..11 {
            let (c, bad) = v.apply(
                ViewInput::Frame(frame(i * 100_000_000, i as f64 * 0.015)),
                i * 100_000_000,
            );
            assert!(bad.is_empty(), "{bad:?}");
            assert!(matches!(c, Changed::Frame { rgb: true, .. }));
        }
        // 1.5 cm steps: every other frame is 3 cm from the last kept point
        assert_eq!(v.trajectory().len(), 6);
        assert!((v.rgb_fps(1_000_000_000) - 10.0).abs() < 1e-9);
        assert!((v.stream_time_s() - 1.0).abs() < 1e-12);
        let f = v.rgb_camera().unwrap().frustum.unwrap();
        let o = f.origin;
        assert!((o[0] - 0.15).abs() < 1e-12 && o[1] == 0.0 && o[2] == 1.5);
        // a linear camera's corner rays: (-64, -48) px at f = 100 -> direction (-0.64, -0.48, 1)
        let d = [
            f.corners[0][0] - o[0],
            f.corners[0][1],
            f.corners[0][2] - 1.5,
        ];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((n - FRUSTUM_DEPTH_M).abs() < 1e-9);
        assert!((d[0] / d[2] + 0.64).abs() < 1e-9 && (d[1] / d[2] + 0.48).abs() < 1e-9);
        let (format, png) = v.image().unwrap().compressed().unwrap();
        assert_eq!(format, "png");
        assert_eq!(&png[1..4], b"PNG");
        // time going backwards is rejected and changes nothing
        let before = v.versions();
        let (_, bad) = v.apply(ViewInput::Frame(frame(50, 5.0)), 2_000_000_000);
        assert_eq!(bad.len(), 1, "{bad:?}");
        assert_eq!(v.versions(), before);
    }

    #[test]
    fn bad_boxes_are_skipped_one_by_one() {
        let mut v = SceneView::new();
        let mut msg = boxes(3);
        msg.boxes[1].t_world_object.as_mut().unwrap().qw = f64::NAN;
        let (c, bad) = v.apply(ViewInput::SceneBoxes(msg), 0);
        assert_eq!(c, Changed::SceneBoxes);
        assert_eq!(bad.len(), 1);
        assert!(bad[0].starts_with("box 1"), "{bad:?}");
        let ids: Vec<i64> = v.boxes().iter().map(|b| b.id).collect();
        assert_eq!(ids, vec![10, 12]);
        assert_eq!(v.boxes()[1].center, [2.0, 1.0, 0.5]);
        assert_eq!(v.boxes()[0].class, taxonomy::ASE_CLASSES[3]);
    }

    #[test]
    fn points_accumulate_by_uid_and_reject_nan() {
        let mut v = SceneView::new();
        let p = |uids: Vec<u64>, xyz: Vec<f32>| v1::PointObservations {
            uid: uids,
            xyz_world: xyz,
            ..Default::default()
        };
        v.apply(
            ViewInput::Points(p(vec![1, 2], vec![0., 0., 0., 1., 1., 1.])),
            0,
        );
        v.apply(
            ViewInput::Points(p(vec![2, 3], vec![2., 2., 2., 3., 3., 3.])),
            0,
        );
        assert_eq!(v.points(), &[[0., 0., 0.], [2., 2., 2.], [3., 3., 3.]]);
        let (_, bad) = v.apply(ViewInput::Points(p(vec![4], vec![f32::NAN, 0., 0.])), 0);
        assert_eq!(bad.len(), 1);
        let (_, bad) = v.apply(ViewInput::Points(p(vec![4, 5], vec![0., 0., 0.])), 0);
        assert_eq!(bad.len(), 1);
        let n = POINTS_PER_MESSAGE_MAX + 1;
        let (_, bad) = v.apply(ViewInput::Points(p(vec![7; n], vec![0.0; 3 * n])), 0);
        assert!(bad[0].contains("points in one message"), "{bad:?}");
        assert_eq!(v.points().len(), 3);
    }

    #[test]
    fn snippet_latency_is_measured_from_the_last_frame_of_the_window() {
        let mut v = SceneView::new();
        v.apply(ViewInput::Frame(frame(1_000_000_000, 0.0)), 5_000_000_000);
        let pred = v1::Boxes {
            window_end_ns: 1_000_000_000,
            ..Default::default()
        };
        v.apply(ViewInput::PredBoxes(pred), 5_150_000_000);
        assert_eq!(v.snippets(), 1);
        assert_eq!(
            v.snippet_latency_ms(),
            (Some(150.0), Some(150.0), Some(150.0))
        );
    }

    #[test]
    fn meshes_are_validated_and_get_normals() {
        let mut v = SceneView::new();
        let mesh = v1::Mesh {
            vertices: vec![0., 0., 0., 1., 0., 0., 0., 1., 0.],
            indices: vec![0, 1, 2],
            ..Default::default()
        };
        v.apply(ViewInput::Mesh(mesh.clone()), 0);
        let m = v.mesh().unwrap();
        assert_eq!(m.triangles(), 1);
        assert_eq!(&m.normals[..3], &[0.0, 0.0, 1.0]);
        let mut bad = mesh;
        bad.indices = vec![0, 1, 3];
        let (_, why) = v.apply(ViewInput::Mesh(bad), 0);
        assert_eq!(why, vec!["mesh index 3 >= 3 vertices".to_string()]);
        assert_eq!(v.versions().mesh, 1);
    }

    #[test]
    fn topics_decode_to_inputs() {
        use prost::Message;
        let payload = boxes(2).encode_to_vec();
        assert!(matches!(
            ViewInput::decode("scene/obbs", &payload),
            Some(Ok(ViewInput::SceneBoxes(_)))
        ));
        assert!(matches!(
            ViewInput::decode("gt/obbs", &payload),
            Some(Ok(ViewInput::GtBoxes(_)))
        ));
        assert!(ViewInput::decode("lifted", &payload).is_none());
        assert!(matches!(
            ViewInput::decode("sensor/rgb/frame", &[0xff, 0xff]),
            Some(Err(_))
        ));
    }
}
