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

/// How often the accumulating channels are re-sent (nanoseconds of log time).
#[derive(Debug, Clone, Copy)]
pub struct EmitOptions {
    pub trajectory_period_ns: u64,
    pub points_period_ns: u64,
}

impl Default for EmitOptions {
    fn default() -> Self {
        Self {
            trajectory_period_ns: 500_000_000,
            points_period_ns: 1_000_000_000,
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

/// The fused mesh as one indexed triangle list.
pub fn mesh_update(view: &SceneView, stamp_ns: i64) -> fg::SceneUpdate {
    let mut entities = Vec::new();
    if let Some(m) = view.mesh() {
        let mut e = entity("mesh".into(), stamp_ns);
        e.triangles.push(fg::TriangleListPrimitive {
            pose: identity_pose(),
            points: m
                .vertices
                .chunks_exact(3)
                .map(|v| point([v[0] as f64, v[1] as f64, v[2] as f64]))
                .collect(),
            color: color([0.72, 0.76, 0.82], 1.0),
            colors: Vec::new(),
            indices: m.indices.clone(),
        });
        entities.push(e);
    }
    fg::SceneUpdate {
        deletions: delete_all(stamp_ns),
        entities,
    }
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
            .filter_map(|c| self.snapshot(c, log_time_ns))
            .collect();
        (out, bad)
    }

    /// The current message of `channel` (what a client subscribing now is sent), stamped
    /// `log_time_ns`; None while the view has nothing for it.
    pub fn snapshot(&self, channel: Channel, log_time_ns: u64) -> Option<Emitted> {
        let stamp = log_time_ns as i64;
        let v = &self.view;
        let data = match channel {
            Channel::SceneBoxes => boxes_update(v.boxes(), stamp, false).encode_to_vec(),
            Channel::GtBoxes => boxes_update(v.gt_boxes(), stamp, true).encode_to_vec(),
            Channel::Trajectory => trajectory_update(v, stamp).encode_to_vec(),
            Channel::Frustum => frustum_update(v, stamp).encode_to_vec(),
            Channel::Mesh => mesh_update(v, stamp).encode_to_vec(),
            Channel::Occupancy => voxel_grid(v)?.encode_to_vec(),
            Channel::Points => point_cloud(v, stamp).encode_to_vec(),
            Channel::Image => compressed_image(v)?.encode_to_vec(),
            Channel::Transforms => frame_transforms(v)?.encode_to_vec(),
        };
        Some(Emitted {
            channel,
            log_time_ns,
            data,
        })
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
}
