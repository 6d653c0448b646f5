//! The scene view in Foxglove's well-known schemas (protobuf encoding).
//!
//! [`Channel`] is the fixed table of Foxglove topics egovox serves and records; [`Emitter`] turns
//! each input of a [`SceneView`] into the Foxglove messages it changes. Every emitted message
//! carries the whole state of its channel (a `SceneUpdate` deletes all entities of its topic and
//! re-adds them, a point cloud holds every point so far), so the latest message of each channel
//! is the current scene: a client that joins late needs only those ([`Emitter::snapshot`]).

use foxglove::Encode;
use foxglove::messages as fg;
use prost::Message;

use crate::view::{BoxView, Changed, SceneView, ViewInput};

/// Foxglove topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Channel {
    /// Tracked boxes (`SceneUpdate`): translucent cube, wireframe, label "class prob".
    SceneBoxes,
    /// Ground-truth boxes (`SceneUpdate`), wireframes.
    GtBoxes,
    /// Device trajectory (`SceneUpdate`, a line strip).
    Trajectory,
    /// Current RGB camera frustum (`SceneUpdate`, lines).
    Frustum,
    /// Fused mesh (`SceneUpdate`, a triangle list).
    Mesh,
    /// Latest local occupancy prediction (`VoxelGrid`).
    Occupancy,
    /// Semi-dense points so far (`PointCloud`).
    Points,
    /// Latest RGB image (`CompressedImage`).
    Image,
    /// world -> device -> cameras (`FrameTransforms`).
    Transforms,
}

impl Channel {
    pub const ALL: [Channel; 9] = [
        Channel::SceneBoxes,
        Channel::GtBoxes,
        Channel::Trajectory,
        Channel::Frustum,
        Channel::Mesh,
        Channel::Occupancy,
        Channel::Points,
        Channel::Image,
        Channel::Transforms,
    ];

    /// Topic name as a Foxglove client sees it.
    pub fn topic(self) -> &'static str {
        match self {
            Channel::SceneBoxes => "/scene/obbs",
            Channel::GtBoxes => "/gt/obbs",
            Channel::Trajectory => "/scene/trajectory",
            Channel::Frustum => "/scene/frustum",
            Channel::Mesh => "/scene/mesh",
            Channel::Occupancy => "/pred/occupancy",
            Channel::Points => "/sensor/points",
            Channel::Image => "/sensor/rgb/image",
            Channel::Transforms => "/tf",
        }
    }

    /// The channel of a Foxglove topic name.
    pub fn from_topic(topic: &str) -> Option<Channel> {
        Channel::ALL.into_iter().find(|c| c.topic() == topic)
    }

    /// Schema (name, encoding `protobuf`, FileDescriptorSet bytes).
    pub fn schema(self) -> foxglove::Schema {
        let schema = match self {
            Channel::SceneBoxes
            | Channel::GtBoxes
            | Channel::Trajectory
            | Channel::Frustum
            | Channel::Mesh => fg::SceneUpdate::get_schema(),
            Channel::Occupancy => fg::VoxelGrid::get_schema(),
            Channel::Points => fg::PointCloud::get_schema(),
            Channel::Image => fg::CompressedImage::get_schema(),
            Channel::Transforms => fg::FrameTransforms::get_schema(),
        };
        schema.expect("Foxglove's well-known schemas all have a schema")
    }
}

/// One encoded Foxglove message.
#[derive(Debug, Clone, PartialEq)]
pub struct Emitted {
    pub channel: Channel,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// How often the accumulating channels are re-sent (nanoseconds of log time), and the bound on a
/// mesh message.
#[derive(Debug, Clone, Copy)]
pub struct EmitOptions {
    pub trajectory_period_ns: u64,
    pub points_period_ns: u64,
    /// Largest `/scene/mesh` message (encoded bytes) for block surfaces; more goes in several.
    pub max_mesh_message_bytes: usize,
}

impl Default for EmitOptions {
    fn default() -> Self {
        Self {
            trajectory_period_ns: 500_000_000,
            points_period_ns: 1_000_000_000,
            max_mesh_message_bytes: 1 << 20,
        }
    }
}

/// A scene view and the Foxglove messages its inputs produce. See the module docs.
#[derive(Debug, Default)]
pub struct Emitter {
    view: SceneView,
    opts: EmitOptions,
    last_trajectory_ns: Option<u64>,
    last_points_ns: Option<u64>,
    /// The points changed since they were last sent.
    points_pending: bool,
    trajectory_pending: bool,
    last_log_ns: u64,
}

pub(crate) fn timestamp(ns: i64) -> Option<fg::Timestamp> {
    let ns = ns.max(0) as u64;
    Some(fg::Timestamp::new(
        (ns / 1_000_000_000).min(u32::MAX as u64) as u32,
        (ns % 1_000_000_000) as u32,
    ))
}

fn vec3(v: [f64; 3]) -> Option<fg::Vector3> {
    Some(fg::Vector3 {
        x: v[0],
        y: v[1],
        z: v[2],
    })
}

fn point(v: [f64; 3]) -> fg::Point3 {
    fg::Point3 {
        x: v[0],
        y: v[1],
        z: v[2],
    }
}

fn quat(wxyz: [f64; 4]) -> Option<fg::Quaternion> {
    Some(fg::Quaternion {
        w: wxyz[0],
        x: wxyz[1],
        y: wxyz[2],
        z: wxyz[3],
    })
}

fn color(rgb: [f32; 3], a: f64) -> Option<fg::Color> {
    Some(fg::Color {
        r: rgb[0] as f64,
        g: rgb[1] as f64,
        b: rgb[2] as f64,
        a,
    })
}

fn identity_pose() -> Option<fg::Pose> {
    Some(fg::Pose {
        position: vec3([0.0; 3]),
        orientation: quat([1.0, 0.0, 0.0, 0.0]),
    })
}

fn delete_all(stamp_ns: i64) -> Vec<fg::SceneEntityDeletion> {
    vec![fg::SceneEntityDeletion {
        timestamp: timestamp(stamp_ns),
        r#type: fg::scene_entity_deletion::Type::All as i32,
        id: String::new(),
    }]
}

fn entity(id: String, stamp_ns: i64) -> fg::SceneEntity {
    fg::SceneEntity {
        timestamp: timestamp(stamp_ns),
        frame_id: "world".into(),
        id,
        ..Default::default()
    }
}

/// The 12 edges of a box as a line list in the box frame.
fn box_edges(size: [f64; 3]) -> fg::LinePrimitive {
    let h = [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0];
    let corner = |i: usize| {
        point([
            if i & 1 == 0 { -h[0] } else { h[0] },
            if i & 2 == 0 { -h[1] } else { h[1] },
            if i & 4 == 0 { -h[2] } else { h[2] },
        ])
    };
    let pairs = [
        (0, 1),
        (2, 3),
        (4, 5),
        (6, 7),
        (0, 2),
        (1, 3),
        (4, 6),
        (5, 7),
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
    ];
    fg::LinePrimitive {
        r#type: fg::line_primitive::Type::LineList as i32,
        pose: identity_pose(),
        thickness: 2.0,
        scale_invariant: true,
        points: pairs
            .iter()
            .flat_map(|&(a, b)| [corner(a), corner(b)])
            .collect(),
        ..Default::default()
    }
}

/// A `SceneUpdate` replacing every box of the topic: per box a translucent cube (tracked boxes
/// only), its wireframe and a label; metadata carries id, class and probability.
pub fn boxes_update(boxes: &[BoxView], stamp_ns: i64, gt: bool) -> fg::SceneUpdate {
    let entities = boxes
        .iter()
        .map(|b| {
            let pose = Some(fg::Pose {
                position: vec3(b.center),
                orientation: quat(b.rotation),
            });
            let mut e = entity(
                format!("{}-{}", if gt { "gt" } else { "track" }, b.id),
                stamp_ns,
            );
            let (rgb, alpha) = if gt {
                ([0.85, 0.85, 0.85], 1.0)
            } else {
                (b.color, 1.0)
            };
            let mut lines = box_edges(b.size);
            lines.pose = pose;
            lines.color = color(rgb, alpha);
            e.lines.push(lines);
            if !gt {
                e.cubes.push(fg::CubePrimitive {
                    pose,
                    size: vec3(b.size),
                    color: color(b.color, 0.25),
                });
            }
            let top = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                b.rotation[0],
                b.rotation[1],
                b.rotation[2],
                b.rotation[3],
            )) * nalgebra::Vector3::new(0.0, 0.0, b.size[2] / 2.0 + 0.05);
            e.texts.push(fg::TextPrimitive {
                pose: Some(fg::Pose {
                    position: vec3([
                        b.center[0] + top.x,
                        b.center[1] + top.y,
                        b.center[2] + top.z,
                    ]),
                    orientation: quat([1.0, 0.0, 0.0, 0.0]),
                }),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: color(rgb, 1.0),
                text: if gt {
                    b.class.clone()
                } else {
                    format!("{} {:.2}", b.class, b.prob)
                },
            });
            e.metadata = vec![
                kv("id", b.id.to_string()),
                kv("class", b.class.clone()),
                kv("probability", format!("{:.3}", b.prob)),
            ];
            e
        })
        .collect();
    fg::SceneUpdate {
        deletions: delete_all(stamp_ns),
        entities,
    }
}

fn kv(key: &str, value: String) -> fg::KeyValuePair {
    fg::KeyValuePair {
        key: key.into(),
        value,
    }
}

/// The device trajectory as one line strip.
pub fn trajectory_update(view: &SceneView, stamp_ns: i64) -> fg::SceneUpdate {
    let mut e = entity("trajectory".into(), stamp_ns);
    e.lines.push(fg::LinePrimitive {
        r#type: fg::line_primitive::Type::LineStrip as i32,
        pose: identity_pose(),
        thickness: 2.0,
        scale_invariant: true,
        points: view.trajectory().iter().map(|&p| point(p)).collect(),
        color: color([1.0, 0.85, 0.1], 1.0),
        ..Default::default()
    });
    fg::SceneUpdate {
        deletions: delete_all(stamp_ns),
        entities: vec![e],
    }
}

/// The RGB camera's frustum: rays from the optical centre and the far rectangle.
pub fn frustum_update(view: &SceneView, stamp_ns: i64) -> fg::SceneUpdate {
    let mut entities = Vec::new();
    if let Some(f) = view.rgb_camera().and_then(|c| c.frustum) {
        let mut pts = Vec::with_capacity(16);
        for i in 0..4 {
            pts.push(point(f.origin));
            pts.push(point(f.corners[i]));
            pts.push(point(f.corners[i]));
            pts.push(point(f.corners[(i + 1) % 4]));
        }
        let mut e = entity("frustum".into(), stamp_ns);
        e.lines.push(fg::LinePrimitive {
            r#type: fg::line_primitive::Type::LineList as i32,
            pose: identity_pose(),
            thickness: 2.0,
            scale_invariant: true,
            points: pts,
            color: color([0.2, 0.9, 1.0], 1.0),
            ..Default::default()
        });
        entities.push(e);
    }
    fg::SceneUpdate {
        deletions: delete_all(stamp_ns),
        entities,
    }
}

/// Which blocks of the surface a mesh message carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshScope {
    /// The blocks the last update changed (what every subscriber is sent live).
    LastChange,
    /// The whole surface (what a client subscribing now is sent).
    All,
}

/// Foxglove entity id of a surface block.
pub fn block_entity_id(index: [i32; 3]) -> String {
    format!("mesh/{}/{}/{}", index[0], index[1], index[2])
}

fn mesh_color() -> Option<fg::Color> {
    color([0.72, 0.76, 0.82], 1.0)
}

fn triangle_list(vertices: &[f32], indices: &[u32]) -> fg::TriangleListPrimitive {
    fg::TriangleListPrimitive {
        pose: identity_pose(),
        points: vertices
            .chunks_exact(3)
            .map(|v| point([v[0] as f64, v[1] as f64, v[2] as f64]))
            .collect(),
        color: mesh_color(),
        colors: Vec::new(),
        indices: indices.to_vec(),
    }
}

/// The fused surface as Foxglove scene updates. A surface kept by blocks goes as one entity per
/// block (`mesh/x/y/z`): changed blocks replace their entity, removed ones are deleted by id, and
/// the messages are split so that none exceeds `max_bytes` (a single block larger than that goes
/// alone). `All`, and a change that replaced the whole surface, first delete every entity. A
/// surface from whole `scene/mesh` messages goes as one entity `mesh`, in one message.
pub fn mesh_updates(
    view: &SceneView,
    stamp_ns: i64,
    scope: MeshScope,
    max_bytes: usize,
) -> Vec<fg::SceneUpdate> {
    let surface = view.surface();
    if !surface.from_blocks() {
        let mut entities = Vec::new();
        if let Some(m) = view.mesh() {
            let mut e = entity("mesh".into(), stamp_ns);
            e.triangles.push(triangle_list(&m.vertices, &m.indices));
            entities.push(e);
        }
        return vec![fg::SceneUpdate {
            deletions: delete_all(stamp_ns),
            entities,
        }];
    }
    let (blocks, reset) = match scope {
        MeshScope::All => (surface.all_blocks(), true),
        MeshScope::LastChange => surface.last_changes(),
    };
    let mut out = vec![fg::SceneUpdate {
        deletions: if reset {
            delete_all(stamp_ns)
        } else {
            Vec::new()
        },
        entities: Vec::new(),
    }];
    let mut size = prost::Message::encoded_len(&out[0]);
    for b in blocks {
        let id = block_entity_id(b.index);
        let (entity, deletion) = if b.indices.is_empty() {
            let d = fg::SceneEntityDeletion {
                timestamp: timestamp(stamp_ns),
                r#type: fg::scene_entity_deletion::Type::MatchingId as i32,
                id,
            };
            (None, Some(d))
        } else {
            let mut e = entity(id, stamp_ns);
            e.triangles.push(triangle_list(b.vertices, b.indices));
            (Some(e), None)
        };
        let n = entity.as_ref().map_or(0, prost::Message::encoded_len)
            + deletion.as_ref().map_or(0, prost::Message::encoded_len)
            + 6;
        let last = out.last_mut().expect("one message");
        if size + n > max_bytes && !(last.entities.is_empty() && last.deletions.is_empty()) {
            out.push(fg::SceneUpdate::default());
            size = 0;
        }
        size += n;
        let last = out.last_mut().expect("one message");
        last.entities.extend(entity);
        last.deletions.extend(deletion);
    }
    out
}

fn field(
    name: &str,
    offset: u32,
    ty: fg::packed_element_field::NumericType,
) -> fg::PackedElementField {
    fg::PackedElementField {
        name: name.into(),
        offset,
        r#type: ty as i32,
    }
}

/// The semi-dense points (x, y, z float32) in the world frame.
pub fn point_cloud(view: &SceneView, stamp_ns: i64) -> fg::PointCloud {
    use fg::packed_element_field::NumericType::Float32;
    let mut data = Vec::with_capacity(view.points().len() * 12);
    for p in view.points() {
        for c in p {
            data.extend_from_slice(&c.to_le_bytes());
        }
    }
    fg::PointCloud {
        timestamp: timestamp(stamp_ns),
        frame_id: "world".into(),
        pose: identity_pose(),
        point_stride: 12,
        fields: vec![
            field("x", 0, Float32),
            field("y", 4, Float32),
            field("z", 8, Float32),
        ],
        data: data.into(),
    }
}

/// The latest occupancy prediction: one float32 `occupancy` per cell, x fastest.
pub fn voxel_grid(view: &SceneView) -> Option<fg::VoxelGrid> {
    use fg::packed_element_field::NumericType::Float32;
    let occ = view.occupancy()?;
    let g = &occ.grid;
    let origin = g.t_world_voxel * nalgebra::Translation3::from(g.extent_min);
    let q = origin.rotation;
    let t = origin.translation.vector;
    let size = g.voxel_size();
    let [nx, ny, _] = g.dims;
    let mut data = Vec::with_capacity(occ.values.len() * 4);
    for v in &occ.values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    Some(fg::VoxelGrid {
        timestamp: timestamp(occ.stamp_ns),
        frame_id: "world".into(),
        pose: Some(fg::Pose {
            position: vec3([t.x, t.y, t.z]),
            orientation: quat([q.w, q.i, q.j, q.k]),
        }),
        row_count: ny as u32,
        column_count: nx as u32,
        cell_size: vec3([size.x, size.y, size.z]),
        slice_stride: (4 * nx * ny) as u32,
        row_stride: (4 * nx) as u32,
        cell_stride: 4,
        fields: vec![field("occupancy", 0, Float32)],
        data: data.into(),
    })
}

/// The latest RGB image; None without one (or when raw pixels cannot be encoded).
pub fn compressed_image(view: &SceneView) -> Option<fg::CompressedImage> {
    let img = view.image()?;
    let (format, data) = img.compressed().ok()?;
    Some(fg::CompressedImage {
        timestamp: timestamp(img.stamp_ns),
        frame_id: format!("camera-{}", img.stream),
        data: data.as_ref().clone().into(),
        format: format.into(),
    })
}

/// world -> device (latest RGB pose) and device -> each camera seen.
pub fn frame_transforms(view: &SceneView) -> Option<fg::FrameTransforms> {
    let rgb = view.rgb_camera()?;
    let tf = |parent: &str, child: String, t: &egovox_geom::Se3| {
        let q = t.rotation;
        let v = t.translation.vector;
        fg::FrameTransform {
            timestamp: timestamp(rgb.stamp_ns),
            parent_frame_id: parent.into(),
            child_frame_id: child,
            translation: vec3([v.x, v.y, v.z]),
            rotation: quat([q.w, q.i, q.j, q.k]),
        }
    };
    let mut transforms = vec![tf("world", "device".into(), &rgb.t_world_device)];
    for (stream, cam) in view.cameras() {
        transforms.push(tf(
            "device",
            format!("camera-{stream}"),
            &cam.t_device_camera,
        ));
    }
    Some(fg::FrameTransforms { transforms })
}

impl Emitter {
    pub fn new(opts: EmitOptions) -> Self {
        Self {
            opts,
            ..Default::default()
        }
    }

    /// The latest log time applied (stamps snapshots for clients that join late).
    pub fn last_log_ns(&self) -> u64 {
        self.last_log_ns
    }

    pub fn view(&self) -> &SceneView {
        &self.view
    }

    pub fn view_mut(&mut self) -> &mut SceneView {
        &mut self.view
    }

    /// Applies `input` (logged at `log_time_ns`, received at `wall_ns`) and returns the Foxglove
    /// messages it produces, and the reasons for anything rejected.
    pub fn apply(
        &mut self,
        input: ViewInput,
        log_time_ns: u64,
        wall_ns: i64,
    ) -> (Vec<Emitted>, Vec<String>) {
        self.apply_for(input, log_time_ns, wall_ns, |_| true)
    }

    /// Like [`Emitter::apply`], encoding only the channels `wanted` (those with subscribers:
    /// a large mesh costs real time to encode); the view itself is always updated.
    pub fn apply_for(
        &mut self,
        input: ViewInput,
        log_time_ns: u64,
        wall_ns: i64,
        wanted: impl Fn(Channel) -> bool,
    ) -> (Vec<Emitted>, Vec<String>) {
        let (changed, bad) = self.view.apply(input, wall_ns);
        self.last_log_ns = self.last_log_ns.max(log_time_ns);
        let mut due_now = Vec::new();
        match changed {
            Changed::Frame {
                rgb: true,
                trajectory,
            } => {
                due_now.extend([Channel::Image, Channel::Transforms, Channel::Frustum]);
                self.trajectory_pending |= trajectory;
                if self.trajectory_pending
                    && due(
                        self.last_trajectory_ns,
                        log_time_ns,
                        self.opts.trajectory_period_ns,
                    )
                {
                    due_now.push(Channel::Trajectory);
                    self.last_trajectory_ns = Some(log_time_ns);
                    self.trajectory_pending = false;
                }
            }
            Changed::Points => {
                self.points_pending = true;
                if due(self.last_points_ns, log_time_ns, self.opts.points_period_ns) {
                    due_now.push(Channel::Points);
                    self.last_points_ns = Some(log_time_ns);
                    self.points_pending = false;
                }
            }
            Changed::SceneBoxes => due_now.push(Channel::SceneBoxes),
            Changed::GtBoxes => due_now.push(Channel::GtBoxes),
            Changed::Mesh => due_now.push(Channel::Mesh),
            Changed::Occupancy => due_now.push(Channel::Occupancy),
            Changed::Frame { rgb: false, .. }
            | Changed::Nothing
            | Changed::Snippet
            | Changed::Metrics
            | Changed::Status => {}
        }
        let out = due_now
            .into_iter()
            .filter(|c| wanted(*c))
            .flat_map(|c| self.encode(c, log_time_ns, MeshScope::LastChange))
            .collect();
        (out, bad)
    }

    /// The current messages of `channel` (what a client subscribing now is sent), stamped
    /// `log_time_ns`; empty while the view has nothing for it. One message, except for a mesh
    /// kept by blocks that is larger than the mesh message bound.
    pub fn snapshot(&self, channel: Channel, log_time_ns: u64) -> Vec<Emitted> {
        self.encode(channel, log_time_ns, MeshScope::All)
    }

    fn encode(&self, channel: Channel, log_time_ns: u64, scope: MeshScope) -> Vec<Emitted> {
        let stamp = log_time_ns as i64;
        let v = &self.view;
        let data = match channel {
            Channel::Mesh => {
                return mesh_updates(v, stamp, scope, self.opts.max_mesh_message_bytes)
                    .into_iter()
                    .map(|u| Emitted {
                        channel,
                        log_time_ns,
                        data: u.encode_to_vec(),
                    })
                    .collect();
            }
            Channel::SceneBoxes => Some(boxes_update(v.boxes(), stamp, false).encode_to_vec()),
            Channel::GtBoxes => Some(boxes_update(v.gt_boxes(), stamp, true).encode_to_vec()),
            Channel::Trajectory => Some(trajectory_update(v, stamp).encode_to_vec()),
            Channel::Frustum => Some(frustum_update(v, stamp).encode_to_vec()),
            Channel::Occupancy => voxel_grid(v).map(|m| m.encode_to_vec()),
            Channel::Points => Some(point_cloud(v, stamp).encode_to_vec()),
            Channel::Image => compressed_image(v).map(|m| m.encode_to_vec()),
            Channel::Transforms => frame_transforms(v).map(|m| m.encode_to_vec()),
        };
        data.map(|data| Emitted {
            channel,
            log_time_ns,
            data,
        })
        .into_iter()
        .collect()
    }

    /// The accumulating channels not sent since they last changed (call at the end of a stream).
    pub fn flush(&mut self, log_time_ns: u64) -> Vec<Emitted> {
        let stamp = log_time_ns as i64;
        let mut out = Vec::new();
        if self.trajectory_pending {
            out.push(Emitted {
                channel: Channel::Trajectory,
                log_time_ns,
                data: trajectory_update(&self.view, stamp).encode_to_vec(),
            });
            self.trajectory_pending = false;
        }
        if self.points_pending {
            out.push(Emitted {
                channel: Channel::Points,
                log_time_ns,
                data: point_cloud(&self.view, stamp).encode_to_vec(),
            });
            self.points_pending = false;
        }
        out
    }
}

fn due(last: Option<u64>, now: u64, period: u64) -> bool {
    last.is_none_or(|l| now.saturating_sub(l) >= period || now < l)
}

#[cfg(test)]
mod tests {
    use super::*;
    use egovox_proto::v1;

    fn scene(n: usize) -> v1::Boxes {
        v1::Boxes {
            boxes: (0..n)
                .map(|i| v1::OrientedBox {
                    t_world_object: Some(v1::Pose {
                        qw: 1.0,
                        tx: i as f64,
                        ty: 2.0,
                        tz: 0.5,
                        ..Default::default()
                    }),
                    size: Some(v1::Vec3 {
                        x: 1.0,
                        y: 0.5,
                        z: 0.8,
                    }),
                    class_id: 2,
                    class_name: "chair".into(),
                    instance_id: 7 + i as i64,
                    probability: 0.9,
                    class_probs: vec![],
                })
                .collect(),
            ..Default::default()
        }
    }

    #[test]
    fn scene_boxes_become_one_entity_per_track() {
        let mut e = Emitter::new(EmitOptions::default());
        let (out, bad) = e.apply(ViewInput::SceneBoxes(scene(2)), 1_000, 0);
        assert!(bad.is_empty());
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].channel, Channel::SceneBoxes);
        let u = fg::SceneUpdate::decode(out[0].data.as_slice()).unwrap();
        assert_eq!(u.deletions.len(), 1);
        assert_eq!(u.entities.len(), 2);
        let ent = &u.entities[1];
        assert_eq!(ent.id, "track-8");
        assert_eq!(ent.frame_id, "world");
        let cube = &ent.cubes[0];
        let p = cube.pose.unwrap().position.unwrap();
        assert_eq!((p.x, p.y, p.z), (1.0, 2.0, 0.5));
        assert_eq!(cube.size.unwrap().y, 0.5);
        assert_eq!(ent.texts[0].text, "chair 0.90");
        assert_eq!(ent.lines[0].points.len(), 24);
        assert!((ent.texts[0].pose.unwrap().position.unwrap().z - 0.95).abs() < 1e-12);
    }

    #[test]
    fn points_are_rate_limited_and_flushed() {
        let mut e = Emitter::new(EmitOptions::default());
        let pts = |uid: u64| {
            ViewInput::Points(v1::PointObservations {
                uid: vec![uid],
                xyz_world: vec![uid as f32, 0.0, 0.0],
                ..Default::default()
            })
        };
        assert_eq!(e.apply(pts(1), 0, 0).0.len(), 1);
        assert!(e.apply(pts(2), 500_000_000, 0).0.is_empty());
        let flushed = e.flush(600_000_000);
        assert_eq!(flushed.len(), 1);
        let pc = fg::PointCloud::decode(flushed[0].data.as_slice()).unwrap();
        assert_eq!(pc.data.len(), 24);
        assert_eq!(f32::from_le_bytes(pc.data[12..16].try_into().unwrap()), 2.0);
        assert!(e.flush(700_000_000).is_empty());
    }

    #[test]
    fn every_channel_has_a_protobuf_schema() {
        for c in Channel::ALL {
            let s = c.schema();
            assert_eq!(s.encoding, "protobuf");
            assert!(s.name.starts_with("foxglove."), "{}", s.name);
            assert!(!s.data.is_empty());
            assert_eq!(Channel::from_topic(c.topic()), Some(c));
        }
    }

    fn mesh_block(x: i32, tris: usize) -> v1::MeshBlock {
        v1::MeshBlock {
            x,
            y: 0,
            z: 1,
            vertices: (0..tris * 9).map(|i| (i % 7) as f32 * 0.1).collect(),
            indices: (0..tris as u32 * 3).collect(),
        }
    }

    fn mesh_update(update: u64, blocks: Vec<v1::MeshBlock>, full: bool) -> ViewInput {
        ViewInput::MeshBlocks(v1::MeshUpdate {
            blocks,
            update,
            part: 0,
            parts: 1,
            full,
            source: "occupancy".into(),
            ..Default::default()
        })
    }

    #[test]
    fn mesh_blocks_become_bounded_entity_updates() {
        let mut e = Emitter::new(EmitOptions {
            max_mesh_message_bytes: 20_000,
            ..Default::default()
        });
        // A full first update of 30 blocks: split under the bound, everything deleted first.
        let blocks: Vec<v1::MeshBlock> = (0..30).map(|x| mesh_block(x, 40)).collect();
        let (out, bad) = e.apply(mesh_update(1, blocks, true), 1_000, 0);
        assert!(bad.is_empty());
        assert!(out.len() > 3, "{} messages", out.len());
        let mut ids = Vec::new();
        for (k, m) in out.iter().enumerate() {
            assert_eq!(m.channel, Channel::Mesh);
            assert!(
                m.data.len() <= 20_000,
                "message {k}: {} bytes",
                m.data.len()
            );
            let u = fg::SceneUpdate::decode(m.data.as_slice()).unwrap();
            let all = fg::scene_entity_deletion::Type::All as i32;
            assert_eq!(u.deletions.iter().any(|d| d.r#type == all), k == 0);
            ids.extend(u.entities.iter().map(|x| x.id.clone()));
        }
        assert_eq!(ids.len(), 30);
        assert_eq!(ids[3], "mesh/3/0/1");
        assert_eq!(e.view().mesh_triangles(), 30 * 40);
        // A change: one block replaced, one removed, nothing else sent.
        let removed = v1::MeshBlock {
            x: 4,
            y: 0,
            z: 1,
            ..Default::default()
        };
        let (out, _) = e.apply(
            mesh_update(2, vec![mesh_block(2, 5), removed], false),
            2_000,
            0,
        );
        assert_eq!(out.len(), 1);
        let u = fg::SceneUpdate::decode(out[0].data.as_slice()).unwrap();
        assert_eq!(u.entities.len(), 1);
        assert_eq!(u.entities[0].id, "mesh/2/0/1");
        assert_eq!(u.entities[0].triangles[0].indices.len(), 15);
        assert_eq!(u.deletions.len(), 1);
        assert_eq!(u.deletions[0].id, "mesh/4/0/1");
        assert_eq!(
            u.deletions[0].r#type,
            fg::scene_entity_deletion::Type::MatchingId as i32
        );
        assert_eq!(e.view().mesh_triangles(), 28 * 40 + 5);
        // A late subscriber gets every block.
        let snap = e.snapshot(Channel::Mesh, 3_000);
        let n: usize = snap
            .iter()
            .map(|m| {
                fg::SceneUpdate::decode(m.data.as_slice())
                    .unwrap()
                    .entities
                    .len()
            })
            .sum();
        assert_eq!(n, 29);
        // Once blocks drive the surface, a whole scene/mesh is not drawn on top of them.
        let whole = ViewInput::Mesh(v1::Mesh {
            vertices: vec![0., 0., 0., 1., 0., 0., 0., 1., 0.],
            indices: vec![0, 1, 2],
            ..Default::default()
        });
        let (out, bad) = e.apply(whole, 4_000, 0);
        assert!(out.is_empty() && bad.is_empty());
        assert_eq!(e.view().mesh_triangles(), 28 * 40 + 5);
    }

    #[test]
    fn a_missing_block_message_marks_the_surface_stale() {
        let mut e = Emitter::new(EmitOptions::default());
        e.apply(mesh_update(1, vec![mesh_block(0, 1)], true), 0, 0);
        e.apply(mesh_update(2, vec![mesh_block(1, 1)], false), 0, 0);
        assert!(!e.view().surface().is_stale());
        e.apply(mesh_update(4, vec![mesh_block(2, 1)], false), 0, 0);
        assert!(e.view().surface().is_stale(), "update 3 never came");
        e.apply(mesh_update(5, vec![mesh_block(2, 1)], true), 0, 0);
        assert!(!e.view().surface().is_stale(), "a full update mends it");
        // A malformed block message is rejected whole.
        let mut bad = mesh_block(7, 1);
        bad.indices[0] = 99;
        let (_, why) = e.apply(mesh_update(6, vec![bad], false), 0, 0);
        assert_eq!(why.len(), 1);
        assert!(why[0].contains("mesh block (7, 0, 1)"), "{}", why[0]);
        assert_eq!(e.view().surface().num_blocks(), 1);
    }
}
